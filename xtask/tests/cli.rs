//! The labeler- and data-facing commands on tiny datasets: what they write, and the clear errors (never a
//! panic, never a silent change) they give on bad arguments and bad folders.

use std::path::Path;
use std::process::{Command, Output};

use indicatif::ProgressBar;
use less_core::sim::{self, Flavour, Profile, SequenceSpec, SimConfig};

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask")).args(args).output().expect("xtask runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A failed run with a message that contains every one of `words` and is not a panic.
fn fails_with(o: &Output, words: &[&str]) {
    let err = stderr(o);
    assert!(!o.status.success(), "succeeded: {err}");
    assert!(!err.contains("panicked"), "a panic, not an error: {err}");
    for w in words {
        assert!(err.contains(w), "message lacks {w:?}: {err}");
    }
}

/// The quick SemanticKITTI-like benchmark with training sequence 00 (`train` scans) and validation 08 (2).
fn tiny(root: &Path, train: usize) {
    let mut cfg = SimConfig::preset(Flavour::Kitti, Profile::Quick);
    cfg.train = vec![SequenceSpec { id: "00".into(), scans: train }];
    cfg.val = vec![SequenceSpec { id: "08".into(), scans: 2 }];
    sim::simulate(&cfg, root, &ProgressBar::hidden()).unwrap();
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    v.sort();
    v
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn calibrate_rejects_out_of_range_flags_without_panicking() {
    for (flag, value) in [("--every", "0"), ("--every", "-4"), ("--drive", "inf"), ("--drive", "NaN"), ("--drive", "-1")] {
        // `--flag=value`, so that clap takes a negative number as the value, not as a flag.
        let arg = format!("{flag}={value}");
        let o = xtask(&["calibrate", "--worlds", "1", &arg]);
        fails_with(&o, &[flag, "["]);
    }
    fails_with(&xtask(&["calibrate", "--worlds", "0"]), &["--worlds"]);
}

#[test]
fn table1_refuses_missing_and_unlabelled_split_sequences() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("data");
    tiny(&root, 2);
    let out = d.path().join("reports");
    let table1 = |root: &Path| {
        xtask(&["reproduce", "table1", "--kitti-root", s(root), "--nuscenes-root", s(root), "--out", s(&out), "--no-pdf"])
    };
    // Validation sequence 08 without labels: an error naming it, not a table without it.
    let labels = root.join("sequences/08/labels");
    let aside = d.path().join("labels-08");
    std::fs::rename(&labels, &aside).unwrap();
    fails_with(&table1(&root), &["sequence 08", "labels"]);
    // A labels file instead of the folder is an error too.
    std::fs::write(&labels, "").unwrap();
    fails_with(&table1(&root), &["labels", "not a folder"]);
    std::fs::remove_file(&labels).unwrap();
    std::fs::rename(&aside, &labels).unwrap();
    // Without less-dataset.toml the root is real SemanticKITTI, whose split names 00-10: all but 00 and 08
    // are missing, and the message names them and the root.
    std::fs::remove_file(root.join("less-dataset.toml")).unwrap();
    fails_with(&table1(&root), &["01, 02, 03, 04, 05, 06, 07, 09, 10", s(&root)]);
}

#[test]
fn eval_and_predict_name_every_missing_split_sequence() {
    let d = tempfile::tempdir().unwrap();
    tiny(d.path(), 2);
    std::fs::remove_file(d.path().join("less-dataset.toml")).unwrap();
    let preds = d.path().join("preds");
    let o = xtask(&["eval", "--dataset", s(d.path()), "--predictions", s(&preds), "--split", "train"]);
    fails_with(&o, &["01, 02, 03, 04, 05, 06, 07, 09, 10", s(d.path())]);
    let o = xtask(&["predict", "--run", s(&preds), "--dataset", s(d.path()), "--split", "train", "--out", s(&preds)]);
    fails_with(&o, &["01, 02, 03, 04, 05, 06, 07, 09, 10"]);
}

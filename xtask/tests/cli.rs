//! The labeler- and data-facing commands on tiny datasets: what they write, and the clear errors (never a
//! panic, never a silent change) they give on bad arguments and bad folders.

use std::path::Path;
use std::process::{Command, Output};

use indicatif::ProgressBar;
use less_core::sim::{self, Flavour, RunProfile, SequenceSpec, SimConfig};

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
    let mut cfg = SimConfig::preset(Flavour::Kitti, RunProfile::Quick);
    cfg.train = vec![SequenceSpec::new("00", train)];
    cfg.val = vec![SequenceSpec::new("08", 2)];
    sim::simulate(&cfg, root, &ProgressBar::hidden()).unwrap();
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    v.sort();
    v
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn presegment_names_labels_after_the_scan_files() {
    let d = tempfile::tempdir().unwrap();
    tiny(d.path(), 3);
    // A gap in the numbering, as in a folder where a scan was dropped: 000000, 000002, 000003.
    let seq = d.path().join("sequences/00");
    for (from, to) in [("000002", "000003"), ("000001", "000002")] {
        std::fs::rename(seq.join(format!("velodyne/{from}.bin")), seq.join(format!("velodyne/{to}.bin"))).unwrap();
        std::fs::rename(seq.join(format!("labels/{from}.label")), seq.join(format!("labels/{to}.label"))).unwrap();
    }
    let out = d.path().join("preseg");
    let o = xtask(&["presegment", "--dataset", s(d.path()), "--sequence", "00", "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let labels = out.join("sequences/00/labels");
    assert_eq!(names(&labels), ["000000.label", "000002.label", "000003.label"]);
    // Each output file belongs to the scan of the same name: same point count and the same semantics.
    for stem in ["000000", "000002", "000003"] {
        let truth = std::fs::read(seq.join(format!("labels/{stem}.label"))).unwrap();
        let ours = std::fs::read(labels.join(format!("{stem}.label"))).unwrap();
        assert_eq!(truth.len(), ours.len(), "{stem}");
        let sem = |b: &[u8]| b.chunks_exact(4).map(|c| u16::from_le_bytes([c[0], c[1]])).collect::<Vec<_>>();
        assert_eq!(sem(&truth), sem(&ours), "{stem}: the semantic half is the ground truth of that scan");
    }
}

#[test]
fn presegment_refuses_to_write_over_the_ground_truth() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("data");
    tiny(&root, 2);
    let truth = root.join("sequences/08/labels");
    let before: Vec<Vec<u8>> = names(&truth).iter().map(|n| std::fs::read(truth.join(n)).unwrap()).collect();
    let link = d.path().join("link");
    std::os::unix::fs::symlink(&root, &link).unwrap();
    let dotdot = root.join("sequences/../");
    for out in [root.clone(), dotdot, link] {
        let o = xtask(&["presegment", "--dataset", s(&root), "--sequence", "08", "--out", s(&out)]);
        fails_with(&o, &["--out", "ground truth"]);
    }
    let after: Vec<Vec<u8>> = names(&truth).iter().map(|n| std::fs::read(truth.join(n)).unwrap()).collect();
    assert_eq!(before, after, "the labels are untouched");
    // Another folder is fine.
    let o = xtask(&["presegment", "--dataset", s(&root), "--sequence", "08", "--out", s(&d.path().join("elsewhere"))]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn calibrate_rejects_out_of_range_flags_without_panicking() {
    for (flag, value) in
        [("--every", "0"), ("--every", "-4"), ("--drive", "inf"), ("--drive", "NaN"), ("--drive", "-1")]
    {
        // `--flag=value`, so that clap takes a negative number as the value, not as a flag.
        let arg = format!("{flag}={value}");
        let o = xtask(&["calibrate", "--worlds", "1", &arg]);
        fails_with(&o, &[flag, "["]);
    }
    fails_with(&xtask(&["calibrate", "--worlds", "0"]), &["--worlds"]);
}

/// `calibrate` prints each class's share of points on moving objects beside SemanticKITTI's (the moving-*
/// content over the class's, from paper/semantickitti-facts.toml); stuff classes, which never move, show none.
#[test]
fn calibrate_prints_the_moving_share_beside_semantickittis() {
    let o = xtask(&["calibrate", "--worlds", "1", "--drive", "4", "--every", "4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let row = |class: &str| -> Vec<String> {
        let line = out
            .lines()
            .find(|l| l.split_whitespace().next() == Some(class))
            .unwrap_or_else(|| panic!("no {class} row: {out}"));
        line.split_whitespace().map(str::to_string).collect()
    };
    let header = out.lines().find(|l| l.starts_with("class")).expect("a header");
    assert!(header.contains("moving%") && header.contains("real mov%"), "{header}");
    // class, ours %, real %, instances, largest %, moving %, real moving %
    let (car, truck, person, road) = (row("car"), row("truck"), row("person"), row("road"));
    assert_eq!(car[6], "4.2");
    assert_eq!(truck[6], "4.7");
    assert_eq!(person[6], "47.6");
    assert_eq!(&road[5..7], ["-", "-"]);
    let moving: f64 = car[5].parse().expect("two scans of a drive see cars");
    assert!((0.0..=100.0).contains(&moving), "{moving}");
}

#[test]
fn render_needs_a_png_name() {
    let d = tempfile::tempdir().unwrap();
    tiny(d.path(), 2);
    let out = d.path().join("bev");
    let o = xtask(&["render", "--dataset", s(d.path()), "--sequence", "08", "--scan", "0", "--out", s(&out)]);
    fails_with(&o, &["needs the extension .png (got none)", s(&out)]);
    let png = d.path().join("bev.png");
    let o = xtask(&["render", "--dataset", s(d.path()), "--sequence", "08", "--scan", "0", "--out", s(&png)]);
    assert!(o.status.success() && png.is_file(), "{}", stderr(&o));
}

#[test]
fn table1_refuses_missing_and_unlabelled_split_sequences() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("data");
    tiny(&root, 2);
    let out = d.path().join("reports");
    let table1 = |root: &Path| {
        xtask(&[
            "reproduce",
            "table1",
            "--kitti-root",
            s(root),
            "--nuscenes-root",
            s(root),
            "--out",
            s(&out),
            "--no-pdf",
        ])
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

#[test]
fn predict_refuses_teacher_flags_for_a_single_scan_run() {
    let d = tempfile::tempdir().unwrap();
    tiny(d.path(), 2);
    // The flags are checked against the run's config.json before any weights are read.
    let run = d.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("config.json"), r#"{"config": {"train": {}}}"#).unwrap();
    let out = d.path().join("preds");
    for flag in [&["--single-scan"][..], &["--other-points", "1000"]] {
        let mut args = vec!["predict", "--run", s(&run), "--dataset", s(d.path()), "--out", s(&out)];
        args.extend_from_slice(flag);
        fails_with(&xtask(&args), &[flag[0], "single-scan", s(&run)]);
    }
}

#[test]
fn simulate_into_a_half_written_folder_says_so() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("ds");
    std::fs::create_dir_all(out.join("sequences/00")).unwrap();
    std::fs::write(out.join(less_core::dataset::INCOMPLETE_FILE), b"").unwrap();
    fails_with(
        &xtask(&["simulate", "--profile", "quick", "--out", s(&out)]),
        &["stopped half-way", "delete the folder"],
    );
}

#[test]
fn seeds_are_refused_for_a_learning_curve_whose_file_sets_them() {
    let o = xtask(&["reproduce", "curve", "--seeds", "3", "--profile", "quick", "--out", "/nonexistent/less-out"]);
    fails_with(&o, &["--seeds 3", "`curve`", "seeds = N", "sweep"]);
    fails_with(&xtask(&["reproduce", "table4", "--seeds", "0"]), &["--seeds"]);
}

#[test]
fn plan_lists_every_run_trains_nothing_and_counts_shared_rows_once() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let out_s = out.to_str().unwrap();
    let stdout = |o: &Output| String::from_utf8_lossy(&o.stdout).into_owned();
    let line = |text: &str, target: &str| -> Vec<String> {
        let l = text
            .lines()
            .find(|l| l.split_whitespace().next() == Some(target))
            .unwrap_or_else(|| panic!("no {target} in {text}"));
        l.split_whitespace().map(String::from).collect()
    };
    let o = xtask(&[
        "reproduce",
        "table4",
        "table7",
        "table1",
        "--profile",
        "quick",
        "--seeds",
        "2",
        "--plan",
        "--out",
        out_s,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    // table4: 8 rows x 2 seeds; table7's 3 rows are table4's "+ prototypes", teacher and distillation.
    // The last column: seeds with every row stored (none yet).
    assert_eq!(line(&text, "table4"), ["table4", "8", "2", "16", "0", "0", "16", "0"]);
    assert_eq!(line(&text, "table7"), ["table7", "3", "2", "6", "0", "0", "6", "0"]);
    assert_eq!(line(&text, "table1"), ["table1", "trains", "nothing"]);
    assert!(text.contains("distinct runs: 16, stored 0, to score from stored weights 0, to train 16"), "{text}");
    assert!(!out.join("runs").exists(), "planning trains nothing");
}

/// A run folder holding only what `errors` reads: a nuScenes-sized confusion (16 classes) built from
/// (prediction, truth, count) triples, and a config naming the scored scans.
fn scored_run(dir: &Path, cells: &[(usize, usize, u64)], every: u64) {
    std::fs::create_dir_all(dir).unwrap();
    let n = 17;
    let mut counts = vec![0u64; n * n];
    for &(p, t, k) in cells {
        counts[p * n + t] += k;
    }
    std::fs::write(dir.join("confusion.json"), serde_json::json!({ "n": n, "counts": counts }).to_string()).unwrap();
    let config = serde_json::json!({ "config": { "identity": "synthetic:abc", "eval_every": every } });
    std::fs::write(dir.join("config.json"), config.to_string()).unwrap();
}

#[test]
fn errors_rank_where_one_run_loses_to_another_from_their_stored_confusions() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    // nuScenes classes: 1 barrier, 3 bus, 4 car, 11 drivable-surface. Both find 90 of 100 car points; A also
    // calls 50 bus points car (B 5), so A's car IoU is 90/150 against 90/105. B calls 55 bus points barrier.
    let common = [(4, 4, 90), (11, 4, 10), (11, 11, 500), (3, 3, 40), (1, 1, 20)];
    scored_run(&a, &[&common[..], &[(4, 3, 50)]].concat(), 20);
    scored_run(&b, &[&common[..], &[(4, 3, 5), (1, 3, 55)]].concat(), 20);
    let o = xtask(&["errors", "--run", s(&a), "--against", s(&b), "--top", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let lines: Vec<&str> = out.lines().collect();
    // The class A loses most on comes first (car -25.7; bus and barrier gain), with its false positives by
    // true class and its misses by prediction.
    assert_eq!(lines[1], "mIoU 18.9 / 15.7 (+3.3)", "{out}");
    assert_eq!(lines[2], "car: IoU 60.0 / 85.7 (-25.7), 100 points", "{out}");
    assert_eq!(lines[3], "  predicted on other classes' points: 50 / 5: bus 50 / 5", "{out}");
    assert_eq!(lines[4], "  its points predicted as: 10 / 10: drivable-surface 10 / 10", "{out}");
    let car = 2;
    let barrier = lines.iter().position(|l| l.starts_with("barrier:")).unwrap();
    assert!(barrier > car, "barrier gains in A, so it comes after car: {out}");
    // Alone, a run lists its own counts.
    let o = xtask(&["errors", "--run", s(&a)]);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("car: IoU 60.0, 100 points"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );

    // A reader that has gone (`| head`): an error or a clean finish, never a panic.
    let mut child = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["errors", "--run", s(&a), "--against", s(&b)])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));

    // Scored on other scans: refused, naming both folders.
    let c = dir.path().join("c");
    scored_run(&c, &common, 10);
    fails_with(&xtask(&["errors", "--run", s(&a), "--against", s(&c)]), &[s(&a), s(&c), "different validation scans"]);
    // A folder without a stored confusion: refused, naming the file.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails_with(&xtask(&["errors", "--run", s(&empty)]), &["confusion.json", "finished training run"]);
    // A matrix that is not n x n: refused, naming the file.
    std::fs::write(empty.join("confusion.json"), r#"{"n": 3, "counts": [1, 2]}"#).unwrap();
    fails_with(&xtask(&["errors", "--run", s(&empty)]), &["confusion.json", "2 counts for n = 3"]);
}

//! Folders owned by one process at a time: a second `reproduce` into a report folder in use stops at once,
//! naming the holder; two sweeps into one folder at once both finish, each run trained once, with the
//! numbers of a sweep that ran alone.

use std::path::Path;
use std::process::{Command, Stdio};

const EXPERIMENT: &str = r#"
target = "lock-test"
title = "t"
paper_ref = "none"
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti" }
[learning]
budget = { share = 0.001 }
steps = { quick = 6, default = 6, full = 6 }
train = { batch = 1, max_points = 8000, checkpoint_every = 1, terms = { sparse = true, propagated = false, weak = false, proto = false } }
[[rows]]
name = "random points"
labels = "random-points"
[[rows]]
name = "random points, lr 2e-3"
labels = "random-points"
set = { "train.lr" = 2e-3 }
"#;

fn xtask() -> Command {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
}

#[test]
fn a_second_reproduce_into_a_folder_in_use_is_refused_naming_the_holder() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("reports");
    // This test process holds the folder, as a running `reproduce` would.
    let held = less_core::runs::FolderLock::try_take(&out).unwrap();
    let o = xtask()
        .args(["reproduce", "table1", "--profile", "quick", "--no-pdf", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("in use by process") && err.contains(&std::process::id().to_string()), "{err}");
    assert!(!out.join("table1.md").exists(), "nothing written");
    drop(held);
}

/// `(run folder, metrics.json bytes, segments in timings.json)` of every run, sorted by folder.
fn runs(out: &Path) -> Vec<(String, Vec<u8>, usize)> {
    let mut v: Vec<_> = std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            let t: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(p.join("timings.json")).unwrap()).unwrap();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(p.join("metrics.json")).unwrap(),
                t["segments"].as_array().unwrap().len(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn two_sweeps_into_one_folder_train_each_run_once_with_the_numbers_of_one_alone() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT).unwrap();
    let sweep = |out: &Path| {
        let mut c = xtask();
        c.args(["sweep", file.to_str().unwrap(), "--profile", "quick", "--out", out.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        c
    };
    let alone = dir.path().join("alone");
    assert!(sweep(&alone).status().unwrap().success());
    let shared = dir.path().join("shared");
    let a = sweep(&shared).spawn().unwrap();
    let b = sweep(&shared).spawn().unwrap();
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    let (ra, rb) = (runs(&alone), runs(&shared));
    assert_eq!(rb.len(), 2);
    assert!(rb.iter().all(|r| r.2 == 1), "each run trained in one segment, by one process");
    let strip = |v: Vec<(String, Vec<u8>, usize)>| v.into_iter().map(|(k, m, _)| (k, m)).collect::<Vec<_>>();
    assert_eq!(strip(rb), strip(ra), "the same runs with the same metrics as the sweep that ran alone");
    // No temporary file is left behind.
    let leftovers: Vec<_> = walk(&shared).into_iter().filter(|p| p.to_string_lossy().ends_with(".tmp")).collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

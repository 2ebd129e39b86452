//! A sweep killed mid-training and started again finishes with every run done once: finished runs are not
//! recomputed, the interrupted one resumes from its checkpoint, and every task is recorded.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const EXPERIMENT: &str = r#"
target = "sweep-test"
title = "t"
paper_ref = "none"
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti" }
[learning]
budget = { share = 0.001 }
steps = { quick = 24, default = 24, full = 24 }
train = { batch = 1, max_points = 8000, checkpoint_every = 2, terms = { sparse = true, propagated = false, weak = false, proto = false } }
[[rows]]
name = "random points"
labels = "random-points"
"#;

fn sweep(file: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
    c.args(["sweep", file.to_str().unwrap(), "--set", "train.lr=1e-3,2e-3", "--profile", "quick", "--out", out.to_str().unwrap()]);
    c
}

/// Run folders and whether each has finished.
fn runs(out: &Path) -> Vec<(std::path::PathBuf, bool)> {
    let Ok(rd) = std::fs::read_dir(out.join("runs")) else { return vec![] };
    let mut v: Vec<_> = rd.map(|e| e.unwrap().path()).map(|p| { let done = p.join("metrics.json").is_file(); (p, done) }).collect();
    v.sort();
    v
}

#[test]
fn a_killed_sweep_resumes_and_runs_everything_once() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT).unwrap();
    let out = dir.path().join("sweep");
    let mut child = sweep(&file, &out).stderr(std::process::Stdio::null()).spawn().unwrap();
    // Kill it once the first run has finished and the second has checkpointed part of its steps.
    let start = Instant::now();
    let killed_at = loop {
        let r = runs(&out);
        let partial = r.iter().find(|(p, done)| !done && p.join("checkpoint.json").is_file());
        if r.iter().any(|(_, d)| *d) && partial.is_some() {
            break partial.unwrap().0.clone();
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("the sweep ended ({st}) before it could be interrupted");
        }
        assert!(start.elapsed() < Duration::from_secs(900), "no progress");
        std::thread::sleep(Duration::from_millis(50));
    };
    child.kill().unwrap();
    child.wait().unwrap();
    let finished: Vec<_> = runs(&out).into_iter().filter(|(_, d)| *d).map(|(p, _)| p).collect();
    assert_eq!(finished.len(), 1);
    let before = std::fs::read(finished[0].join("metrics.json")).unwrap();
    let mtime = std::fs::metadata(finished[0].join("metrics.json")).unwrap().modified().unwrap();
    assert!(!out.join("tasks/p0001-s000.json").exists(), "the interrupted task has no record");

    let st = sweep(&file, &out).stderr(std::process::Stdio::null()).status().unwrap();
    assert!(st.success());
    // The finished run was reused, byte for byte and untouched.
    assert_eq!(std::fs::read(finished[0].join("metrics.json")).unwrap(), before);
    assert_eq!(std::fs::metadata(finished[0].join("metrics.json")).unwrap().modified().unwrap(), mtime);
    // Both runs are finished, and the interrupted one trained each step exactly once.
    let all = runs(&out);
    assert_eq!(all.len(), 2);
    assert!(all.iter().all(|(_, d)| *d));
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(killed_at.join("checkpoint.json")).unwrap()).unwrap();
    let steps: Vec<u64> = state["log"].as_array().unwrap().iter().map(|e| e["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, (0..24).collect::<Vec<u64>>());
    // Both tasks are recorded and merged.
    for t in ["p0000-s000", "p0001-s000"] {
        assert!(out.join(format!("tasks/{t}.json")).is_file(), "{t}");
    }
    let md = std::fs::read_to_string(out.join("sweep.md")).unwrap();
    assert!(md.contains("2 of 2 tasks finished") && md.contains("train.lr=0.001") && md.contains("train.lr=0.002"), "{md}");
}

#[test]
fn vary_labels_moves_the_campaign_seed_and_a_folder_holds_one_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT.replace("quick = 24", "quick = 2")).unwrap();
    let out = dir.path().join("sweep");
    let run = |extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
        c.args(["sweep", file.to_str().unwrap(), "--seeds", "2", "--profile", "quick", "--out", out.to_str().unwrap()]).args(extra);
        c.output().unwrap()
    };
    let o = run(&["--vary-labels"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Seed +1 trained with training seed 1 and campaign seed 1; seed +0 with both 0.
    let mut seeds: Vec<(i64, i64)> = runs(&out)
        .iter()
        .map(|(p, _)| {
            let c: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p.join("config.json")).unwrap()).unwrap();
            (c["config"]["train"]["seed"].as_i64().unwrap(), c["config"]["campaign"]["seed"].as_i64().unwrap())
        })
        .collect();
    seeds.sort();
    assert_eq!(seeds, vec![(0, 0), (1, 1)]);
    let md = std::fs::read_to_string(out.join("sweep.md")).unwrap();
    assert!(md.contains("each seed labels the data anew"), "{md}");
    // The same folder, asked for a sweep that keeps the labels, refuses to merge the other sweep's records.
    let o = run(&[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("recorded by another sweep") && err.contains("p0000-s000.json"), "{err}");
}

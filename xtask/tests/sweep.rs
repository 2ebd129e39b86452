//! A sweep killed mid-training (SIGKILL at a random step) and started again finishes with every run done
//! once and with the very metrics of a sweep never killed, byte for byte: finished runs are not recomputed,
//! the interrupted one resumes exactly from its checkpoint, every task is recorded, and the resume shows in
//! the run's timings. A task record made from another version of the file is recomputed, not reported.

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
    c.args([
        "sweep",
        file.to_str().unwrap(),
        "--set",
        "train.lr=1e-3,2e-3",
        "--profile",
        "quick",
        "--out",
        out.to_str().unwrap(),
    ]);
    c
}

/// Run folders and whether each has finished.
fn runs(out: &Path) -> Vec<(std::path::PathBuf, bool)> {
    let Ok(rd) = std::fs::read_dir(out.join("runs")) else { return vec![] };
    let mut v: Vec<_> = rd
        .map(|e| e.unwrap().path())
        .map(|p| {
            let done = p.join("metrics.json").is_file();
            (p, done)
        })
        .collect();
    v.sort();
    v
}

/// The steps logged in a run folder's checkpoint.
fn logged_steps(run: &Path) -> Option<Vec<usize>> {
    less_core::checkpoint::checkpoint_log(run).ok().flatten().map(|(_, log)| log.iter().map(|e| e.step).collect())
}

/// `(run folder name, metrics.json bytes)` of every run, sorted.
fn metrics(out: &Path) -> Vec<(String, Vec<u8>)> {
    runs(out)
        .iter()
        .map(|(p, _)| {
            (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(p.join("metrics.json")).unwrap())
        })
        .collect()
}

#[test]
fn a_killed_sweep_resumes_exactly_and_runs_everything_once() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT).unwrap();
    // The reference: the same sweep, never interrupted.
    let reference = dir.path().join("reference");
    assert!(sweep(&file, &reference).stderr(std::process::Stdio::null()).status().unwrap().success());
    let out = dir.path().join("sweep");
    let mut child = sweep(&file, &out).stderr(std::process::Stdio::null()).spawn().unwrap();
    // SIGKILL once the first run has finished and the second has checkpointed at least `at` of its 24 steps
    // (`at` random, so the kill lands at a different step from run to run).
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos() as usize;
    let at = 2 + nanos % 19;
    let start = Instant::now();
    let killed_at = loop {
        let r = runs(&out);
        let partial = r.iter().find(|(p, done)| !done && logged_steps(p).is_some_and(|s| s.len() >= at));
        if let Some(p) = partial.filter(|_| r.iter().any(|(_, d)| *d)) {
            break p.0.clone();
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("the sweep ended ({st}) before it could be interrupted");
        }
        assert!(start.elapsed() < Duration::from_secs(900), "no progress");
        std::thread::sleep(Duration::from_millis(20));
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
    // Both runs are finished, the interrupted one trained each step exactly once, and every run's metrics
    // equal the uninterrupted sweep's, byte for byte.
    let all = runs(&out);
    assert_eq!(all.len(), 2);
    assert!(all.iter().all(|(_, d)| *d));
    assert_eq!(logged_steps(&killed_at).unwrap(), (0..24).collect::<Vec<usize>>());
    assert_eq!(metrics(&out), metrics(&reference), "killed after {at}+ steps and resumed");
    // The resumed run's timings hold both segments.
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(killed_at.join("timings.json")).unwrap()).unwrap();
    assert_eq!(t["resumes"], 1, "{t}");
    assert_eq!(t["segments"].as_array().unwrap().len(), 2, "{t}");
    let untouched: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(finished[0].join("timings.json")).unwrap()).unwrap();
    assert_eq!(untouched["resumes"], 0);
    // Both tasks are recorded and merged.
    for t in ["p0000-s000", "p0001-s000"] {
        assert!(out.join(format!("tasks/{t}.json")).is_file(), "{t}");
    }
    let md = std::fs::read_to_string(out.join("sweep.md")).unwrap();
    assert!(
        md.contains("2 of 2 tasks finished") && md.contains("train.lr=0.001") && md.contains("train.lr=0.002"),
        "{md}"
    );
}

/// Editing the file and sweeping into the same folder recomputes the tasks: a record is matched by the
/// resolved task, not by its grid point, so the old numbers are never reported as the new file's.
#[test]
fn a_record_of_another_version_of_the_file_is_recomputed() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    let short = EXPERIMENT.replace("quick = 24", "quick = 2");
    std::fs::write(&file, &short).unwrap();
    let out = dir.path().join("sweep");
    let run = |extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
        c.args(["sweep", file.to_str().unwrap(), "--profile", "quick", "--out", out.to_str().unwrap()]).args(extra);
        c.output().unwrap()
    };
    let record = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(out.join("tasks/p0000-s000.json")).unwrap()).unwrap()
    };
    assert!(run(&[]).status.success());
    let first = record();
    // The learning rate of the base changes; the grid point (the base) does not.
    std::fs::write(&file, short.replace("batch = 1,", "batch = 1, lr = 3e-3,")).unwrap();
    let o = run(&["--aggregate"]);
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("another version") && err.contains("p0000-s000.json"),
        "merging only leaves the stale record out: {err}"
    );
    let o = run(&[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let second = record();
    assert_ne!(first["key"], second["key"]);
    assert_ne!(first["rows"][0]["run"], second["rows"][0]["run"], "a new run for the new file");
    let config: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("runs").join(second["rows"][0]["run"].as_str().unwrap()).join("config.json"))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(config["config"]["train"]["lr"], 3e-3);
    // Unchanged again: the record is reused.
    let o = run(&[]);
    assert!(
        o.status.success() && !String::from_utf8_lossy(&o.stderr).contains("task 1/1"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(record()["key"], second["key"]);
}

/// `--seeds 0` is an error, not one seed.
#[test]
fn zero_seeds_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["sweep", file.to_str().unwrap(), "--seeds", "0"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--seeds"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn vary_labels_moves_the_campaign_seed_and_a_folder_holds_one_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT.replace("quick = 24", "quick = 2")).unwrap();
    let out = dir.path().join("sweep");
    let run = |extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
        c.args(["sweep", file.to_str().unwrap(), "--seeds", "2", "--profile", "quick", "--out", out.to_str().unwrap()])
            .args(extra);
        c.output().unwrap()
    };
    let o = run(&["--vary-labels"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Seed +1 trained with training seed 1 and campaign seed 1; seed +0 with both 0.
    let mut seeds: Vec<(i64, i64)> = runs(&out)
        .iter()
        .map(|(p, _)| {
            let c: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(p.join("config.json")).unwrap()).unwrap();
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

#[test]
fn seeds_that_share_their_labels_in_one_process_train_as_in_separate_ones() {
    // One process labels the data once for both seeds of a point; two processes, one seed each, label it
    // twice. The runs must be the same, byte for byte.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT.replace("quick = 24", "quick = 2")).unwrap();
    let sweep = |out: &Path, extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
        c.args(["sweep", file.to_str().unwrap(), "--profile", "quick", "--out", out.to_str().unwrap()]).args(extra);
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let shared = dir.path().join("shared");
    sweep(&shared, &["--seeds", "2"]);
    let apart = dir.path().join("apart");
    sweep(&apart, &["--seeds", "1"]);
    // Seed +1 of the shared sweep is training seed 1: the same run as a one-seed sweep of a file saying so.
    let seed1 = dir.path().join("seed1.toml");
    std::fs::write(
        &seed1,
        EXPERIMENT
            .replace("quick = 24", "quick = 2")
            .replace("checkpoint_every = 2,", "checkpoint_every = 2, seed = 1,"),
    )
    .unwrap();
    let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
    let o = c
        .args(["sweep", seed1.to_str().unwrap(), "--profile", "quick", "--out", apart.join("one").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut both = metrics(&apart);
    both.extend(metrics(&apart.join("one")));
    both.sort();
    assert_eq!(both.len(), 2);
    assert_eq!(metrics(&shared), both);
}

/// A file's claims are decided in the sweep report at every grid point, over that point's seeds and named
/// after it, with the seed count the verdict rests on (two seeds: never held).
#[test]
fn a_sweep_decides_the_files_claims_per_point() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("exp.toml");
    let claim = r#"
[[rows]]
name = "random scans"
labels = "random-scans"
[[claims]]
text = "random points beat random scans"
compare = { kind = "beats", better = "random points", worse = ["random scans"] }
"#;
    std::fs::write(&file, EXPERIMENT.replace("quick = 24", "quick = 2") + claim).unwrap();
    let out = dir.path().join("sweep");
    let o = sweep(&file, &out).args(["--seeds", "2"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("sweep.md")).unwrap();
    let claims: Vec<&str> = md.lines().filter(|l| l.contains("random points beat random scans")).collect();
    assert_eq!(claims.len(), 2, "{md}");
    for (line, lr) in claims.iter().zip(["train.lr=0.001", "train.lr=0.002"]) {
        assert!(line.contains(lr) && line.contains("no clear effect"), "{line}");
    }
    let evidence: Vec<&str> = md.lines().filter(|l| l.contains("Evidence:")).collect();
    assert!(evidence.len() == 2 && evidence.iter().all(|l| l.contains("n = 2")), "{md}");
}

//! `bench train --file`: every fully supervised row of an experiment file timed side by side.

use std::process::Command;

fn xtask() -> Command {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
}

const FILE: &str = r#"
target = "recipe"
title = "two widths"
paper_ref = "none"

[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti" }

[learning]
budget = { share = 0.01 }
steps = { quick = 3, default = 600, full = 60000 }
train = { batch = 1, max_points = 4000, seed = 0, terms = { sparse = true, propagated = false, weak = false, proto = false } }

[[rows]]
name = "width 8"
labels = "dense"
set = { "train.net.width" = 8 }

[[rows]]
name = "width 16 + Lovász"
labels = "dense"
set = { "train.terms.lovasz" = true }

[[rows]]
name = "random points"
labels = "random-points"
"#;

#[test]
fn bench_train_times_every_dense_row_of_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("widths.toml");
    std::fs::write(&file, FILE).unwrap();
    let o = xtask()
        .args(["bench", "train", "--file", file.to_str().unwrap(), "--profile", "quick", "--repeats", "1"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("random points: skipped"), "the sparse row is named as skipped: {text}");
    for name in ["width 8", "width 16 + Lovász"] {
        let line = text
            .lines()
            .find(|l| l.starts_with(name) && !l.contains("skipped"))
            .unwrap_or_else(|| panic!("no line for {name}: {text}"));
        let cols: Vec<&str> = line[name.len()..].split_whitespace().collect();
        let ms: f64 = cols[0].parse().unwrap();
        let (steps, minutes): (usize, f64) = (cols[2].parse().unwrap(), cols[3].parse().unwrap());
        assert!(ms > 0.0 && ms.is_finite(), "{line}");
        // The file's quick steps, and the minutes they take at the measured pace (printed to 0.01 min).
        assert_eq!(steps, 3, "{line}");
        assert!((minutes - 3.0 * ms / 60_000.0).abs() <= 0.006, "{line}");
    }

    // --dataset would be ignored beside the file's own datasets: refused.
    let o = xtask()
        .args(["bench", "train", "--file", file.to_str().unwrap(), "--dataset", "/tmp", "--profile", "quick"])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--dataset does not apply"));

    // A file with nothing to time says so and names itself.
    let sparse = FILE.split("[[rows]]").next().unwrap().to_string()
        + "[[rows]]\nname = \"random points\"\nlabels = \"random-points\"\n";
    std::fs::write(&file, sparse).unwrap();
    let o = xtask().args(["bench", "train", "--file", file.to_str().unwrap(), "--profile", "quick"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("widths.toml") && err.contains("no fully supervised"), "{err}");
}

#[test]
fn bench_train_file_runs_the_pytorch_twin_of_each_row_with_its_settings() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("widths.toml");
    std::fs::write(&file, FILE).unwrap();
    // A stand-in interpreter: it records the arguments it is given and answers as the twin does, 250 ms a step.
    let log = dir.path().join("args.txt");
    let fake = dir.path().join("fake-python");
    std::fs::write(&fake, format!("#!/bin/sh\necho \"$@\" >> {}\necho '{{\"torch\": \"9.9-fake\", \"threads\": 2, \"step_s\": 0.25, \"forward_s\": 0.05}}'\n", log.display())).unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let args = [
        "bench",
        "train",
        "--file",
        file.to_str().unwrap(),
        "--profile",
        "quick",
        "--repeats",
        "1",
        "--python",
        fake.to_str().unwrap(),
    ];
    let o = xtask().args(args).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("torch 9.9-fake (2 threads)"), "{text}");
    for name in ["width 8", "width 16 + Lovász"] {
        let line = text.lines().find(|l| l.starts_with(name) && !l.contains("skipped")).unwrap();
        let cols: Vec<f64> = line[name.len()..].split_whitespace().map(|c| c.parse().unwrap()).collect();
        // ms/step, points/s, steps, minutes, peak MiB, PyTorch ms, ratio.
        assert_eq!(cols.len(), 7, "{line}");
        assert_eq!(cols[5], 250.0, "{line}");
        assert!((cols[6] - cols[0] / 250.0).abs() <= 0.006, "the ratio is ours over PyTorch's: {line}");
    }
    // One call per timed row, in order, each with that row's width, batch and loss terms.
    let calls = std::fs::read_to_string(&log).unwrap();
    let calls: Vec<&str> = calls.lines().collect();
    assert_eq!(calls.len(), 2, "{calls:?}");
    assert!(
        calls[0].contains("--width 8 ") && calls[0].contains("--terms ce") && !calls[0].contains("lovasz"),
        "{}",
        calls[0]
    );
    assert!(calls[1].contains("--width 16 ") && calls[1].contains("--terms ce,lovasz"), "{}", calls[1]);
    for c in &calls {
        assert!(
            c.contains("--samples 1 ") && c.contains("--range-bins 64 --azimuth-bins 256") && c.contains("--steps 1 "),
            "{c}"
        );
    }

    // An interpreter that cannot run the twin leaves our timings and says why, per row.
    let args = [
        "bench",
        "train",
        "--file",
        file.to_str().unwrap(),
        "--profile",
        "quick",
        "--repeats",
        "1",
        "--python",
        "/nonexistent/python",
    ];
    let o = xtask().args(args).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{text}");
    assert!(text.lines().any(|l| l.starts_with("width 8") && l.trim_end().ends_with("n/a")), "{text}");
    assert!(text.contains("PyTorch: width 8: could not start `/nonexistent/python`"), "{text}");
}

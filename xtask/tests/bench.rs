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
    let o = xtask().args(["bench", "train", "--file", file.to_str().unwrap(), "--profile", "quick", "--repeats", "1"]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("random points: skipped"), "the sparse row is named as skipped: {text}");
    for name in ["width 8", "width 16 + Lovász"] {
        let line = text.lines().find(|l| l.starts_with(name) && !l.contains("skipped")).unwrap_or_else(|| panic!("no line for {name}: {text}"));
        let cols: Vec<&str> = line[name.len()..].split_whitespace().collect();
        let ms: f64 = cols[0].parse().unwrap();
        let (steps, minutes): (usize, f64) = (cols[2].parse().unwrap(), cols[3].parse().unwrap());
        assert!(ms > 0.0 && ms.is_finite(), "{line}");
        // The file's quick steps, and the minutes they take at the measured pace (printed to 0.01 min).
        assert_eq!(steps, 3, "{line}");
        assert!((minutes - 3.0 * ms / 60_000.0).abs() <= 0.006, "{line}");
    }

    // --dataset would be ignored beside the file's own datasets: refused.
    let o = xtask().args(["bench", "train", "--file", file.to_str().unwrap(), "--dataset", "/tmp", "--profile", "quick"]).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--dataset does not apply"));

    // A file with nothing to time says so and names itself.
    let sparse = FILE.split("[[rows]]").next().unwrap().to_string() + "[[rows]]\nname = \"random points\"\nlabels = \"random-points\"\n";
    std::fs::write(&file, sparse).unwrap();
    let o = xtask().args(["bench", "train", "--file", file.to_str().unwrap(), "--profile", "quick"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("widths.toml") && err.contains("no fully supervised"), "{err}");
}

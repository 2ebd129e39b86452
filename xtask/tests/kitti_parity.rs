//! Parity with the SemanticKITTI development kit: its own `evaluate_semantics.py`, run on predictions that
//! `predict` wrote for a small synthetic dataset in the SemanticKITTI layout, scores them as `eval` does.
//!
//! The kit is not on a package registry: the test runs where `SEMANTIC_KITTI_API` names a clone of
//! github.com/PRBonn/semantic-kitti-api and `python3` has numpy and pyyaml, and says why it skipped otherwise.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use indicatif::ProgressBar;
use less_core::campaign::{run_less, CampaignConfig};
use less_core::dataset::{Dataset, DatasetError};
use less_core::labels::derive;
use less_core::sim::{self, Flavour, RunProfile, SequenceSpec, SimConfig};
use less_core::train::{train, TrainConfig, TrainScan};
use less_core::LabelSpace;

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask")).args(args).output().expect("xtask runs")
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The kit's folder, or why the comparison is skipped.
fn kit() -> Result<PathBuf, String> {
    let dir = std::env::var_os("SEMANTIC_KITTI_API")
        .map(PathBuf::from)
        .ok_or("SEMANTIC_KITTI_API (a clone of PRBonn/semantic-kitti-api) is not set")?;
    if !dir.join("evaluate_semantics.py").is_file() {
        return Err(format!("{} holds no evaluate_semantics.py", dir.display()));
    }
    match Command::new("python3").args(["-c", "import numpy, yaml"]).output() {
        Err(e) => Err(format!("no python3 ({e})")),
        Ok(o) if !o.status.success() => Err(format!(
            "python3 lacks numpy or pyyaml: {}",
            String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("")
        )),
        Ok(_) => Ok(dir),
    }
}

#[test]
fn the_semantickitti_kit_scores_our_predictions_as_eval_does() {
    let kit = match kit() {
        Ok(k) => k,
        Err(why) => {
            eprintln!("skipped: the comparison with the SemanticKITTI kit needs it: {why}");
            return;
        }
    };
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("data");
    let mut cfg = SimConfig::preset(Flavour::Kitti, RunProfile::Quick);
    cfg.train = vec![SequenceSpec::new("00", 3)];
    cfg.val = vec![SequenceSpec::new("08", 3)];
    sim::simulate(&cfg, &root, &ProgressBar::hidden()).unwrap();
    let ds = Dataset::open(&root).unwrap();

    // A tiny model trained on LESS labels of sequence 00.
    let seq = ds.sequence("00").unwrap();
    let mut scans = Vec::new();
    run_less::<DatasetError>(
        &seq,
        LabelSpace::SemanticKitti,
        &CampaignConfig::default(),
        &ProgressBar::hidden(),
        |a| {
            let comp = a.components.as_ref().unwrap();
            for l in derive(&a.cloud, Some((&comp.id, comp.len())), &a.clicks) {
                scans.push(TrainScan::new(seq.read_scan(l.scan)?.points, l));
            }
            Ok(())
        },
    )
    .unwrap();
    #[derive(serde::Serialize)]
    struct Key {
        train: TrainConfig,
    }
    let key = Key { train: TrainConfig::tiny(4) };
    let run = less_core::runs::RunStore::new(d.path().join("runs"))
        .get_or_run("train", &key, 0, |dir| -> Result<f64, Box<dyn std::error::Error>> {
            train(&scans, 19, &key.train, dir, &ProgressBar::hidden())?;
            Ok(0.0)
        })
        .unwrap()
        .dir;

    let preds = d.path().join("predictions");
    ok(&xtask(&["predict", "--run", s(&run), "--dataset", s(&root), "--split", "valid", "--out", s(&preds)]));
    // A 4-step model predicts nearly one class; every third point takes its own true raw id instead (a
    // moving-* id where the point is on a moving object; the next class every ninth), so most classes have
    // true and false positives and negatives, and raw ids that the learning map merges are both read.
    let space = LabelSpace::SemanticKitti;
    let lut = space.lut();
    let val = ds.sequence("08").unwrap();
    for i in 0..val.len() {
        let path = preds.join(format!("sequences/08/predictions/{}.label", val.scan_name(i)));
        let mut words: Vec<u32> =
            std::fs::read(&path).unwrap().chunks(4).map(|b| u32::from_le_bytes(b.try_into().unwrap())).collect();
        for (k, l) in val.read_scan(i).unwrap().labels.unwrap().iter().enumerate() {
            let t = lut[(l & 0xFFFF) as usize];
            if k % 3 == 0 && t != 0 {
                words[k] = if k % 9 == 0 { space.learning_map_inv(t % 19 + 1) as u32 } else { l & 0xFFFF };
            }
        }
        std::fs::write(&path, words.iter().flat_map(|w| w.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    }
    let report = d.path().join("eval.json");
    ok(&xtask(&["eval", "--dataset", s(&root), "--predictions", s(&preds), "--split", "valid", "--json", s(&report)]));
    let ours: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/parity/semantic_kitti.py");
    let o = Command::new("python3").arg(&script).args([s(&kit), s(&root), s(&preds), "valid"]).output().unwrap();
    assert!(o.status.success(), "the kit failed: {}", String::from_utf8_lossy(&o.stderr));
    let theirs: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let close = |a: f64, b: f64, what: &str| assert!((a - b).abs() < 1e-12, "{what}: ours {a} vs the kit's {b}");
    close(ours["scores"]["miou"].as_f64().unwrap(), theirs["iou_mean"].as_f64().unwrap(), "mIoU");
    close(ours["scores"]["accuracy"].as_f64().unwrap(), theirs["accuracy_mean"].as_f64().unwrap(), "accuracy");
    for c in 1..=19u8 {
        let name = space.class_name(c);
        close(
            ours["scores"]["iou"][c as usize].as_f64().unwrap(),
            theirs[format!("iou_{name}")].as_f64().unwrap(),
            name,
        );
    }
    eprintln!("the kit's mIoU {} equals ours", theirs["iou_mean"]);
}

//! Real nuScenes in the devkit layout through the command line: Table 1 counts what a fixture wrote,
//! `presegment`, `predict` and `eval` run on it, and the submission passes the devkit's own checks.

#[path = "../../less-core/tests/common/nuscenes_fixture.rs"]
mod fixture;

use std::path::Path;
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

fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    err
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

#[test]
fn table1_on_a_devkit_root_counts_what_the_fixture_wrote() {
    let d = tempfile::tempdir().unwrap();
    let (nus, kitti, out) = (d.path().join("nuscenes"), d.path().join("kitti"), d.path().join("reports"));
    let w = fixture::write(&nus);
    let mut cfg = SimConfig::preset(Flavour::Kitti, RunProfile::Quick);
    cfg.train = vec![SequenceSpec::new("00", 2)];
    cfg.val = vec![SequenceSpec::new("08", 2)];
    sim::simulate(&cfg, &kitti, &ProgressBar::hidden()).unwrap();
    ok(&xtask(&[
        "reproduce",
        "table1",
        "--kitti-root",
        s(&kitti),
        "--nuscenes-root",
        s(&nus),
        "--out",
        s(&out),
        "--no-pdf",
    ]));
    let space = LabelSpace::Nuscenes;
    let mut want = vec![0u64; space.num_classes() + 1];
    for (name, n) in &w.class_points {
        want[if *name == "ignore" { 0 } else { space.class_id(name).unwrap() as usize }] = *n;
    }
    let mut seen = Vec::new();
    for e in std::fs::read_dir(out.join("runs")).unwrap() {
        let dir = e.unwrap().path();
        let c = json(&dir.join("config.json"));
        if c["target"] != "table1" || c["config"]["identity"] != format!("disk:{}", nus.display()).as_str() {
            continue;
        }
        let scenes: Vec<String> =
            c["config"]["sequences"].as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_string()).collect();
        let m = json(&dir.join("metrics.json"));
        let got: Vec<u64> = m["per_class"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
        // Every scene sees the same world from the same drive.
        let n = scenes.len() as u64;
        assert_eq!(got, want.iter().map(|w| w * n).collect::<Vec<_>>(), "{scenes:?}");
        assert_eq!(m["scans"], n * fixture::KEY_FRAMES as u64);
        seen.extend(scenes);
    }
    seen.sort();
    assert_eq!(seen, fixture::SCENES, "one run for the training split, one for validation");
    // Real roots are named as the real datasets, never as the synthetic flavours they stand in for.
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    assert!(md.contains("nuScenes-lidarseg (ours)") && md.contains("SemanticKITTI (ours)"), "{md}");
    assert!(!md.contains("-like"), "{md}");
}

/// A tiny model trained on LESS labels of the fixture's training scene, stored as a run folder.
fn tiny_run(ds: &Dataset, runs: &Path) -> std::path::PathBuf {
    let seq = ds.sequence("scene-0061").unwrap();
    let mut scans = Vec::new();
    run_less::<DatasetError>(&seq, LabelSpace::Nuscenes, &CampaignConfig::default(), &ProgressBar::hidden(), |a| {
        let comp = a.components.as_ref().unwrap();
        for l in derive(&a.cloud, Some((&comp.id, comp.len())), &a.clicks) {
            scans.push(TrainScan::new(seq.read_scan(l.scan)?.points, l));
        }
        Ok(())
    })
    .unwrap();
    assert!(!scans.is_empty());
    #[derive(serde::Serialize)]
    struct Key {
        identity: String,
        train: TrainConfig,
    }
    let key = Key { identity: format!("disk:{}", ds.root.display()), train: TrainConfig::tiny(4) };
    let store = less_core::runs::RunStore::new(runs);
    let done = store
        .get_or_run("train", &key, 0, |dir| -> Result<f64, Box<dyn std::error::Error>> {
            train(&scans, 16, &key.train, dir, &ProgressBar::hidden())?;
            Ok(0.0)
        })
        .unwrap();
    done.dir
}

#[test]
fn presegment_predict_and_eval_run_on_a_devkit_root() {
    let d = tempfile::tempdir().unwrap();
    let nus = d.path().join("nuscenes");
    let w = fixture::write(&nus);
    let ds = Dataset::open(&nus).unwrap();

    // Pre-segmentation labels are named after each key frame's token.
    let pre = d.path().join("preseg");
    ok(&xtask(&["presegment", "--dataset", s(&nus), "--sequence", "scene-0061", "--out", s(&pre)]));
    for t in &w.key_tokens[0] {
        let f = pre.join(format!("sequences/scene-0061/labels/{t}.label"));
        assert_eq!(std::fs::metadata(&f).unwrap().len(), 4 * w.points_per_frame as u64, "{}", f.display());
    }

    // A submission: one u8 per point in 1..=16 for every validation key frame, and the meta block.
    let run = tiny_run(&ds, &d.path().join("runs"));
    let sub = d.path().join("submission");
    let err = ok(&xtask(&["predict", "--run", s(&run), "--dataset", s(&nus), "--split", "valid", "--out", s(&sub)]));
    assert!(err.contains("submission.json"), "{err}");
    let meta = json(&sub.join("mini_val/submission.json"));
    assert_eq!(
        meta,
        serde_json::json!({"meta": {"use_camera": false, "use_lidar": true, "use_radar": false, "use_map": false, "use_external": false}})
    );
    let lut = LabelSpace::Nuscenes.lut();
    let mut conf = less_core::eval::Confusion::new(16);
    for (scene, i, t) in (1..3).flat_map(|k| w.key_tokens[k].iter().enumerate().map(move |(i, t)| (k, i, t))) {
        let seq = ds.sequence(fixture::SCENES[scene]).unwrap();
        let pred = std::fs::read(sub.join(format!("lidarseg/mini_val/{t}_lidarseg.bin"))).unwrap();
        assert_eq!(pred.len(), w.points_per_frame);
        assert!(pred.iter().all(|c| (1..=16).contains(c)));
        let truth: Vec<u8> =
            seq.read_scan(i).unwrap().labels.unwrap().iter().map(|&l| lut[(l & 0xFFFF) as usize]).collect();
        conf.add(&pred, &truth);
    }
    assert_eq!(std::fs::read_dir(sub.join("lidarseg/mini_val")).unwrap().count(), 2 * fixture::KEY_FRAMES);

    // eval reads the submission back and reports the devkit's metric on it.
    let report = d.path().join("eval.json");
    ok(&xtask(&["eval", "--dataset", s(&nus), "--predictions", s(&sub), "--split", "valid", "--json", s(&report)]));
    let e = json(&report);
    let want = conf.devkit_scores();
    assert_eq!(e["devkit"]["miou"].as_f64().unwrap(), want.miou);
    assert_eq!(e["scores"]["miou"].as_f64().unwrap(), conf.scores().miou);

    // A prediction of 0 (ignore) is a malformed submission, named.
    let bad = sub.join(format!("lidarseg/mini_val/{}_lidarseg.bin", w.key_tokens[1][2]));
    let mut bytes = std::fs::read(&bad).unwrap();
    bytes[7] = 0;
    std::fs::write(&bad, bytes).unwrap();
    let o = xtask(&["eval", "--dataset", s(&nus), "--predictions", s(&sub), "--split", "valid"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains(s(&bad)) && err.contains("1..=16") && !err.contains("panicked"),
        "{err}"
    );
}

/// Python with the nuScenes devkit, or why the comparison with it is skipped.
fn devkit_python() -> Result<&'static str, String> {
    match Command::new("python3").args(["-c", "import nuscenes.eval.lidarseg.evaluate"]).output() {
        Err(e) => Err(format!("no python3 ({e})")),
        Ok(o) if !o.status.success() => Err(format!(
            "python3 has no nuScenes devkit (pip install nuscenes-devkit): {}",
            String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("")
        )),
        Ok(_) => Ok("python3"),
    }
}

/// The devkit's coarse class names in its index order (LidarsegClassMapper.get_coarse2idx), 1..=16.
const DEVKIT_CLASSES: [&str; 16] = [
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
];

#[test]
fn the_devkit_validates_our_submission_and_scores_it_as_eval_does() {
    let python = match devkit_python() {
        Ok(p) => p,
        Err(why) => {
            eprintln!("skipped: the comparison with the nuScenes devkit needs it: {why}");
            return;
        }
    };
    let d = tempfile::tempdir().unwrap();
    let nus = d.path().join("nuscenes");
    fixture::write(&nus);
    let ds = Dataset::open(&nus).unwrap();
    let run = tiny_run(&ds, &d.path().join("runs"));
    // The fixture holds all of mini_val (the devkit evaluates only whole eval sets).
    for (split, set) in [("valid", "mini_val")] {
        let sub = d.path().join(format!("submission-{split}"));
        ok(&xtask(&["predict", "--run", s(&run), "--dataset", s(&nus), "--split", split, "--out", s(&sub)]));
        // A 4-step model predicts nearly one class; every third point takes its true class instead (or the
        // next class, every ninth), so that most classes have true and false positives and negatives.
        let lut = LabelSpace::Nuscenes.lut();
        for scene in &ds.info.val {
            let seq = ds.sequence(scene).unwrap();
            for i in 0..seq.len() {
                let path = sub.join(format!("lidarseg/{set}/{}_lidarseg.bin", seq.tokens[i]));
                let mut pred = std::fs::read(&path).unwrap();
                for (k, l) in seq.read_scan(i).unwrap().labels.unwrap().iter().enumerate() {
                    let t = lut[(l & 0xFFFF) as usize];
                    if k % 3 == 0 && t != 0 {
                        pred[k] = if k % 9 == 0 { t % 16 + 1 } else { t };
                    }
                }
                std::fs::write(&path, pred).unwrap();
            }
        }
        let report = d.path().join(format!("eval-{split}.json"));
        ok(&xtask(&["eval", "--dataset", s(&nus), "--predictions", s(&sub), "--split", split, "--json", s(&report)]));
        let ours = json(&report);
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/parity/nuscenes_lidarseg.py");
        let o = Command::new(python).arg(&script).args([s(&nus), fixture::VERSION, s(&sub), set]).output().unwrap();
        assert!(o.status.success(), "the devkit refused the submission: {}", String::from_utf8_lossy(&o.stderr));
        let theirs: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        // The same confusion matrix; only the order of summing 16 numbers may differ.
        let close = |a: &serde_json::Value, b: &serde_json::Value, what: &str| match (a.as_f64(), b.as_f64()) {
            (Some(x), Some(y)) => assert!((x - y).abs() < 1e-12, "{split} {what}: ours {x} vs the devkit's {y}"),
            _ => assert!(a.is_null() && b.is_null(), "{split} {what}: ours {a} vs the devkit's {b}"),
        };
        close(&ours["devkit"]["miou"], &theirs["miou"], "mIoU");
        close(&ours["devkit"]["fw_iou"], &theirs["freq_weighted_iou"], "FW-IoU");
        for (k, name) in DEVKIT_CLASSES.iter().enumerate() {
            close(&ours["devkit"]["iou"][k], &theirs["iou_per_class"][*name], name);
        }
        eprintln!("{split}: the devkit's mIoU {} equals ours", theirs["miou"]);
    }
}

/// `simulate --layout nuscenes` writes the nuScenes-like benchmark in the devkit layout: opened by the reader
/// of real nuScenes it holds the scans, labels, poses, times and sweeps of the same benchmark in the
/// SemanticKITTI layout.
#[test]
fn simulate_writes_the_nuscenes_like_benchmark_in_the_devkit_layout() {
    let d = tempfile::tempdir().unwrap();
    let (kitti_layout, devkit) = (d.path().join("kitti-layout"), d.path().join("devkit"));
    let args = ["simulate", "--profile", "quick", "--flavour", "nuscenes", "--sweeps", "--out"];
    ok(&xtask(&[&args[..], &[s(&kitti_layout)]].concat()));
    ok(&xtask(&[&args[..], &[s(&devkit), "--layout", "nuscenes"]].concat()));
    let (a, b) = (Dataset::open(&kitti_layout).unwrap(), Dataset::open(&devkit).unwrap());
    assert!(matches!(b.layout, less_core::dataset::Layout::Nuscenes(_)));
    assert_eq!((a.info.train.len(), a.info.val.len()), (b.info.train.len(), b.info.val.len()));
    assert_eq!(b.info.train[0], "scene-0001", "the first scene of the official train list");
    let pairs = a.info.train.iter().zip(&b.info.train).chain(a.info.val.iter().zip(&b.info.val));
    for (id, scene) in pairs {
        for (x, y) in [
            (a.sequence(id).unwrap(), b.sequence(scene).unwrap()),
            (a.sweeps(id).unwrap().unwrap(), b.sweeps(scene).unwrap().unwrap()),
        ] {
            assert_eq!(x.len(), y.len(), "{id} / {scene}");
            assert!(x.times.iter().zip(&y.times).all(|(p, q)| (p - q).abs() < 1e-6), "{id}: times");
            assert!(x.poses.iter().zip(&y.poses).all(|(p, q)| (p - q).abs().max() < 1e-9), "{id}: poses");
            for i in [0, x.len() / 2, x.len() - 1] {
                let (p, q) = (x.read_scan(i).unwrap(), y.read_scan(i).unwrap());
                assert_eq!(
                    p.labels.map(|l| l.iter().map(|w| w & 0xFFFF).collect::<Vec<_>>()),
                    q.labels,
                    "{id} scan {i}: labels"
                );
                assert_eq!(p.points.len(), q.points.len());
                for (u, v) in p.points.iter().zip(&q.points) {
                    assert_eq!(u[..3], v[..3], "{id} scan {i}: coordinates");
                    assert!((u[3] - v[3]).abs() < 1e-6, "{id} scan {i}: remission {} vs {}", u[3], v[3]);
                }
            }
        }
    }
    // Table 1's counts agree (instance ids aside: lidarseg files hold none).
    let pb = ProgressBar::hidden();
    let (sa, sb) = (
        less_core::stats::class_stats(&a, &a.info.val, &pb).unwrap(),
        less_core::stats::class_stats(&b, &b.info.val, &pb).unwrap(),
    );
    assert_eq!((sa.scans, sa.points, &sa.per_class), (sb.scans, sb.points, &sb.per_class));
    // A second write into the same folder is refused.
    let o = xtask(&[&args[..], &[s(&devkit), "--layout", "nuscenes"]].concat());
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("already holds"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

//! Training on LESS labels of a tiny synthetic dataset: the loss falls, a seed fixes the run, an interrupted
//! run resumes from its checkpoint bit-identically, and the model beats chance on a validation scan.

use indicatif::ProgressBar;
use less_core::campaign::{run_less, CampaignConfig};
use less_core::dataset::DatasetError;
use less_core::labels::derive;
use less_core::train::{evaluate, train, train_until, TrainConfig, TrainScan};
use less_core::LabelSpace;

mod common;

/// Validation scans: points and their training ids.
type ValScans = Vec<(Vec<[f32; 4]>, Vec<u8>)>;

fn data() -> (tempfile::TempDir, Vec<TrainScan>, ValScans) {
    let (dir, _, scans, val) = data_and_dataset();
    (dir, scans, val)
}

fn data_and_dataset() -> (tempfile::TempDir, less_core::dataset::Dataset, Vec<TrainScan>, ValScans) {
    let (dir, ds) = common::quick_kitti(&[("00", 10)], &[("08", 2)]);
    let seq = ds.sequence("00").unwrap();
    let space = LabelSpace::SemanticKitti;
    let mut scans = Vec::new();
    run_less::<DatasetError>(&seq, space, &CampaignConfig::default(), &ProgressBar::hidden(), |a| {
        let comp = a.components.as_ref().unwrap();
        for l in derive(&a.cloud, Some((&comp.id, comp.len())), &a.clicks) {
            let points = seq.read_scan(l.scan)?.points;
            scans.push(TrainScan::new(points, l));
        }
        Ok(())
    })
    .unwrap();
    let lut = space.lut();
    let val = ds.sequence("08").unwrap();
    let val_scans = (0..val.len())
        .map(|i| {
            let s = val.read_scan(i).unwrap();
            let t = s.labels.unwrap().iter().map(|&w| lut[(w & 0xFFFF) as usize]).collect();
            (s.points, t)
        })
        .collect();
    (dir, ds, scans, val_scans)
}

fn cfg(steps: usize) -> TrainConfig {
    TrainConfig { decay_at: 0.8, ..TrainConfig::tiny(steps) }
}

#[test]
fn training_learns_is_seeded_and_resumes() {
    let (_d, scans, val) = data();
    assert_eq!(scans.len(), 10);
    let runs = tempfile::tempdir().unwrap();
    let a = train(&scans, 19, &cfg(40), &runs.path().join("a"), &ProgressBar::hidden()).unwrap();
    let first: f64 = a.log[..5].iter().map(|l| l.loss).sum::<f64>() / 5.0;
    let last: f64 = a.log[35..].iter().map(|l| l.loss).sum::<f64>() / 5.0;
    assert!(last < 0.7 * first, "loss fell only from {first:.3} to {last:.3}");
    assert!(a.log.iter().all(|l| l.sparse > 0.0 && l.weak >= 0.0 && l.proto > 0.0));
    // Same seed, same losses, bit for bit.
    let b = train(&scans, 19, &cfg(40), &runs.path().join("b"), &ProgressBar::hidden()).unwrap();
    assert_eq!(a.log, b.log);
    // Interrupted after 20 steps, then resumed to 40: the first 20 steps are kept, not redone.
    let c20 = train_until(&scans, 19, &cfg(40), &runs.path().join("c"), 20, &ProgressBar::hidden()).unwrap();
    assert_eq!(c20.log, a.log[..20].to_vec());
    let c = train(&scans, 19, &cfg(40), &runs.path().join("c"), &ProgressBar::hidden()).unwrap();
    assert_eq!(c.log.len(), 40);
    // The resumed run is the uninterrupted one, bit for bit: every loss after the resume and every weight
    // (Adam's moments and update count travel in the checkpoint).
    assert_eq!(c.log, a.log);
    let weights = |t: &less_core::train::Trained| -> Vec<(String, Vec<f32>)> {
        let data = t.params.varmap.data().lock().unwrap();
        let mut v: Vec<_> = data
            .iter()
            .map(|(n, var)| (n.clone(), var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()))
            .collect();
        v.sort_by(|x, y| x.0.cmp(&y.0));
        v
    };
    assert_eq!(weights(&c), weights(&a));
    // Interrupted at a step that is no multiple of the checkpoint interval, twice, then finished.
    for until in [7, 23] {
        train_until(&scans, 19, &cfg(40), &runs.path().join("d"), until, &ProgressBar::hidden()).unwrap();
    }
    let d = train(&scans, 19, &cfg(40), &runs.path().join("d"), &ProgressBar::hidden()).unwrap();
    assert_eq!(d.log, a.log);
    assert_eq!(weights(&d), weights(&a));
    // After 40 steps on 0.1% clicks the model is far from good, but it must beat predicting the most common
    // class everywhere (whose mIoU over present classes is that class's share over their count).
    let s = evaluate(&a.model, &cfg(40).net, &val, 19).unwrap().scores();
    let mut baseline = less_core::eval::Confusion::new(19);
    let major = (1..=19).max_by_key(|&c| s.support[c]).unwrap() as u8;
    for (_, t) in &val {
        baseline.add(&vec![major; t.len()], t);
    }
    let b = baseline.scores();
    assert!(
        s.miou_present > 1.5 * b.miou_present,
        "mIoU {:.3} vs majority-class baseline {:.3}",
        s.miou_present,
        b.miou_present
    );
}

/// A run folder's model writes predictions in the submission layout; scoring them from disk gives the same
/// confusion matrix as scoring the model in memory, and an unfinished run is refused.
#[test]
fn predictions_round_trip_through_the_submission_layout() {
    use less_core::runs::RunStore;
    use less_core::train::{load_run, run_teacher, write_predictions, Inference};
    use std::num::NonZeroUsize;
    let (_d, ds, scans, val) = data_and_dataset();
    let runs = tempfile::tempdir().unwrap();
    let store = RunStore::new(runs.path());
    #[derive(serde::Serialize)]
    struct Key {
        train: TrainConfig,
    }
    let key = Key { train: cfg(5) };
    let done = store
        .get_or_run("train", &key, 0, |dir| -> Result<f64, Box<dyn std::error::Error>> {
            let t = train(&scans, 19, &key.train, dir, &ProgressBar::hidden())?;
            Ok(evaluate(&t.model, &key.train.net, &val, 19)?.scores().miou)
        })
        .unwrap();
    let (loaded_cfg, model) = load_run(&done.dir, 19).unwrap();
    assert_eq!(loaded_cfg, key.train);
    let in_memory = evaluate(&model, &loaded_cfg.net, &val, 19).unwrap();
    assert_eq!(in_memory.scores().miou, done.metrics, "the loaded weights are the trained ones");
    let out = tempfile::tempdir().unwrap();
    let n = write_predictions(
        &ds,
        &model,
        &loaded_cfg.net,
        Inference::SingleScan,
        &["08".to_string()],
        NonZeroUsize::MIN,
        out.path(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(n, val.len());
    let first = out.path().join("sequences/08/predictions/000000.label");
    let raw = std::fs::read(&first).unwrap();
    assert_eq!(raw.len(), 4 * val[0].0.len(), "one u32 per point");
    let from_disk = less_core::eval::evaluate_predictions(&ds, out.path(), &["08".to_string()]).unwrap();
    assert_eq!(from_disk, in_memory);
    // A single-scan run names no teacher.
    assert_eq!(run_teacher(&done.dir).unwrap(), None);

    // A teacher's scans are each fused with their neighbours and only the scan's own points are written,
    // equal to predicting the fused cloud in memory; with `every` 2 only scan 0 of the two is written.
    let seq = ds.sequence("08").unwrap();
    let tcfg = less_core::distill::TeacherConfig { half_window: 1, step_s: 0.1, other_points: 500, seed: 3 };
    let read: Vec<Vec<[f32; 4]>> = (0..seq.len()).map(|i| seq.read_scan(i).unwrap().points).collect();
    let m = less_core::distill::multi_scan(
        &seq.poses,
        &seq.times,
        0,
        |k| less_core::distill::ScanRef { points: &read[k], labels: None },
        &tcfg,
    );
    assert!(m.points.len() > m.center && m.scans == vec![0, 1], "scan 0 fuses scan 1: {:?}", m.scans);
    let mut want = model.predict(&loaded_cfg.net.batch(&[&m.points], &candle_core::Device::Cpu).unwrap()).unwrap();
    want.truncate(m.center);
    let fused_out = tempfile::tempdir().unwrap();
    let every = NonZeroUsize::new(2).unwrap();
    let n = write_predictions(
        &ds,
        &model,
        &loaded_cfg.net,
        Inference::MultiScan(&tcfg),
        &["08".to_string()],
        every,
        fused_out.path(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(n, 1);
    let dir = fused_out.path().join("sequences/08/predictions");
    assert!(!dir.join("000001.label").exists(), "every 2nd scan only");
    let raw = std::fs::read(dir.join("000000.label")).unwrap();
    let got: Vec<u8> = raw
        .chunks(4)
        .map(|b| LabelSpace::SemanticKitti.lut()[u32::from_le_bytes(b.try_into().unwrap()) as usize])
        .collect();
    assert_eq!(got, want, "the centre scan's points, predicted from the fused cloud");
    // The teacher settings are read back from a run's config.json; a malformed one is named.
    let fake = tempfile::tempdir().unwrap();
    let json = serde_json::json!({ "config": { "teacher": tcfg, "train": key.train } });
    std::fs::write(fake.path().join("config.json"), json.to_string()).unwrap();
    assert_eq!(run_teacher(fake.path()).unwrap(), Some(tcfg));
    std::fs::write(fake.path().join("config.json"), r#"{"config": {"teacher": {"half_window": "two"}}}"#).unwrap();
    let err = run_teacher(fake.path()).unwrap_err().to_string();
    assert!(err.contains("config.json") && err.contains("config.teacher"), "{err}");
    // A dataset of another label space is refused with the class counts, not a tensor shape.
    let err = load_run(&done.dir, 16).err().unwrap().to_string();
    assert!(err.contains("trained for 19 classes") && err.contains("the dataset has 16"), "{err}");
    assert!(err.contains("Nuscenes") && err.contains(&done.dir.display().to_string()), "{err}");
    // Without metrics.json the run is unfinished: refused, naming the folder.
    std::fs::remove_file(done.dir.join("metrics.json")).unwrap();
    let err = load_run(&done.dir, 19).err().unwrap().to_string();
    assert!(err.contains(&done.dir.display().to_string()) && err.contains("not finished"), "{err}");
}

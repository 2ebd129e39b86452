//! Scoring predictions in the benchmark's submission layout on a tiny synthetic dataset.

use less_core::classes::{label_word, semantic};
use less_core::dataset::kitti;
use less_core::eval::{bootstrap_iou, evaluate_predictions, evaluate_split, EvalError, EVERY_SCAN};

mod common;

#[test]
fn perfect_predictions_score_one_and_bad_files_are_named() {
    let (_dir, ds) = common::quick_kitti(&[("00", 2)], &[("08", 3)]);
    let seq = ds.sequence("08").unwrap();
    let space = ds.info.label_space;
    let lut = space.lut();
    let pred_root = tempfile::tempdir().unwrap();
    let pdir = pred_root.path().join("sequences/08/predictions");
    std::fs::create_dir_all(&pdir).unwrap();
    // Predictions as a network writes them: training ids mapped back to raw ids, no instances.
    for i in 0..seq.len() {
        let scan = seq.read_scan(i).unwrap();
        let words: Vec<u32> = scan
            .labels
            .unwrap()
            .iter()
            .map(|&w| label_word(space.learning_map_inv(lut[semantic(w) as usize]), 0))
            .collect();
        kitti::write_labels(&pdir.join(format!("{i:06}.label")), &words).unwrap();
    }
    let s = evaluate_predictions(&ds, pred_root.path(), &["08".to_string()]).unwrap().scores();
    assert!((s.miou_present - 1.0).abs() < 1e-12, "{s:?}");
    assert!((s.accuracy - 1.0).abs() < 1e-12);
    // Everything predicted as road: road IoU = road share, others 0.
    let road = space.class_id("road").unwrap();
    for i in 0..seq.len() {
        let n = seq.read_scan(i).unwrap().len();
        kitti::write_labels(&pdir.join(format!("{i:06}.label")), &vec![label_word(space.learning_map_inv(road), 0); n])
            .unwrap();
    }
    let ev = evaluate_split(&ds, pred_root.path(), &["08".to_string()], EVERY_SCAN).unwrap();
    let s = ev.confusion.scores();
    let labelled: u64 = s.support.iter().sum();
    // One count per scan, summing to the split's: every labelled point of class c is in truth[c].
    assert_eq!(ev.per_scan.len(), seq.len());
    for c in 1..s.support.len() {
        assert_eq!(ev.per_scan.iter().map(|k| k.truth[c]).sum::<u64>(), s.support[c]);
    }
    let road_tp: u64 = ev.per_scan.iter().map(|k| k.tp[road as usize]).sum();
    assert_eq!(road_tp, s.support[road as usize], "every road point is predicted road");
    // The interval of road's IoU holds its value; classes never predicted stay at 0.
    let ci = bootstrap_iou(&ev.per_scan, 500, 0, 0.95);
    let [lo, hi] = ci.iou[road as usize];
    assert!(lo <= s.iou[road as usize] + 1e-12 && s.iou[road as usize] <= hi + 1e-12, "{lo} {hi}");
    let car = space.class_id("car").unwrap() as usize;
    assert_eq!(ci.iou[car], [0.0, 0.0]);
    assert!((s.iou[road as usize] - s.support[road as usize] as f64 / labelled as f64).abs() < 1e-12);
    assert!(s.miou < 0.2);
    // A prediction one point short is an error naming the file.
    let f = pdir.join("000001.label");
    let words = kitti::read_labels(&f, seq.read_scan(1).unwrap().len()).unwrap();
    kitti::write_labels(&f, &words[1..]).unwrap();
    let err = evaluate_predictions(&ds, pred_root.path(), &["08".to_string()]).unwrap_err();
    assert!(err.to_string().contains("000001.label"), "{err}");
    // Every second scan: scans 0 and 2, counted as the full evaluation counted them; scan 1 is not read.
    let two = std::num::NonZeroUsize::new(2).unwrap();
    let half = evaluate_split(&ds, pred_root.path(), &["08".to_string()], two).unwrap();
    assert_eq!(half.per_scan.len(), 2);
    assert_eq!(half.per_scan[0].tp, ev.per_scan[0].tp);
    assert_eq!(half.per_scan[1].truth, ev.per_scan[2].truth);
    assert_ne!(half.per_scan[1].truth, ev.per_scan[1].truth);
    // A missing folder is named too.
    std::fs::remove_dir_all(&pdir).unwrap();
    let err = evaluate_predictions(&ds, pred_root.path(), &["08".to_string()]).unwrap_err();
    assert!(matches!(err, EvalError::Predictions { .. }) && err.to_string().contains("predictions"), "{err}");
}

/// A one-sequence dataset ("08") written by hand: one scan per entry of `labels`, one point per word.
fn hand_made(labels: &[Vec<u32>]) -> (tempfile::TempDir, less_core::dataset::Dataset) {
    use less_core::dataset::{Calib, Dataset, SequenceWriter};
    use nalgebra::Matrix4;
    let dir = tempfile::tempdir().unwrap();
    let calib = Calib { tr: Matrix4::identity(), projections: vec![] };
    let mut w = SequenceWriter::create(dir.path(), "08", calib).unwrap();
    for (i, l) in labels.iter().enumerate() {
        let scan = less_core::Scan { points: vec![[1.0, 0.0, 0.0, 0.5]; l.len()], labels: Some(l.clone()) };
        w.write_scan(i, &scan).unwrap();
    }
    w.finish(&vec![Matrix4::identity(); labels.len()], &(0..labels.len()).map(|i| i as f64 * 0.1).collect::<Vec<_>>())
        .unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    (dir, ds)
}

fn predict(root: &std::path::Path, words: &[Vec<u32>]) {
    let pdir = root.join("sequences/08/predictions");
    std::fs::create_dir_all(&pdir).unwrap();
    for (i, w) in words.iter().enumerate() {
        kitti::write_labels(&pdir.join(format!("{i:06}.label")), w).unwrap();
    }
}

#[test]
fn prediction_ids_outside_the_learning_map_are_a_malformed_submission() {
    // car, road, unlabelled, other-structure (52: in the map, mapped to ignore).
    let (_d, ds) = hand_made(&[vec![10, 40, 0, 52]]);
    let preds = tempfile::tempdir().unwrap();
    let seqs = ["08".to_string()];
    // 7 is no SemanticKITTI id: before, it became "ignore" without a word.
    predict(preds.path(), &[vec![10, 7, 40, 7 | (5 << 16)]]);
    let err = evaluate_predictions(&ds, preds.path(), &seqs).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, EvalError::Predictions { .. }), "{err:?}");
    assert!(msg.contains("000000.label") && msg.contains("raw id 7") && msg.contains("point 1"), "{msg}");
    assert!(msg.contains("2 of 4"), "{msg}");
    // Mapped ids, the ignore ones included, are fine; the instance half is not looked at.
    predict(preds.path(), &[vec![10, 40 | (9 << 16), 0, 99]]);
    let s = evaluate_predictions(&ds, preds.path(), &seqs).unwrap().scores();
    assert_eq!(s.support.iter().sum::<u64>(), 2);
    assert_eq!(s.accuracy, 1.0);
}

#[test]
fn counts_per_raw_id_split_a_class_into_the_labels_it_merges() {
    // Two scans: parked cars (10), moving cars (252), a moving bus (257, other-vehicle), road (40), other-object
    // (99, ignored); the moving car and the bus are half mistaken for cars and road.
    let (_d, ds) = hand_made(&[vec![10, 10, 252, 252, 257, 40], vec![252, 257, 99, 40]]);
    let preds = tempfile::tempdir().unwrap();
    predict(preds.path(), &[vec![10, 10, 10, 40, 10, 40], vec![10, 20, 10, 40]]);
    let ev = evaluate_split(&ds, preds.path(), &["08".to_string()], EVERY_SCAN).unwrap();
    let space = ds.info.label_space;
    let (car, road, ov) = ["car", "road", "other-vehicle"].map(|c| space.class_id(c).unwrap() as usize).into();
    let at = |raw: u16, k: usize| ev.by_raw[&raw][k];
    assert_eq!(ev.by_raw.keys().copied().collect::<Vec<_>>(), vec![10, 40, 99, 252, 257]);
    assert_eq!(
        (at(10, car), at(252, car), at(252, road), at(257, car), at(257, ov), at(40, road), at(99, car)),
        (2, 2, 1, 1, 1, 2, 1)
    );
    // Each raw id's counts sum to its points; the merged class's truth is the sum over its raw ids.
    assert_eq!(ev.by_raw.values().map(|v| v.iter().sum::<u64>()).sum::<u64>(), 10);
    assert_eq!(ev.confusion.scores().support[car], 5);
}

#[test]
fn ground_truth_ids_outside_the_learning_map_are_an_error() {
    let (_d, ds) = hand_made(&[vec![10, 40, 300, 300, 1]]);
    let preds = tempfile::tempdir().unwrap();
    predict(preds.path(), &[vec![10, 40, 40, 40, 40]]);
    let err = evaluate_predictions(&ds, preds.path(), &["08".to_string()]).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("labels/000000.label") && msg.contains("raw id 300") && msg.contains("2 of 5"), "{msg}");
}

#[test]
fn nothing_to_score_is_an_error_not_nan() {
    let preds = tempfile::tempdir().unwrap();
    let seqs = ["08".to_string()];
    // Every ground-truth point is unlabelled (0) or outlier (1): no labelled point.
    let (_d, ds) = hand_made(&[vec![0, 1, 0]]);
    predict(preds.path(), &[vec![10, 10, 10]]);
    let err = evaluate_predictions(&ds, preds.path(), &seqs).unwrap_err();
    assert!(matches!(err, EvalError::Empty { .. }) && err.to_string().contains("no labelled"), "{err}");
    // A labelled sequence without scans.
    let (d, ds) = hand_made(&[]);
    std::fs::create_dir_all(d.path().join("sequences/08/labels")).unwrap();
    let err = evaluate_predictions(&ds, preds.path(), &seqs).unwrap_err();
    assert!(matches!(err, EvalError::Empty { .. }) && err.to_string().contains("no scans"), "{err}");
    assert!(err.to_string().contains(&d.path().display().to_string()), "{err}");
    // Without labels/ at all the sequence is named as unlabelled.
    std::fs::remove_dir(d.path().join("sequences/08/labels")).unwrap();
    let err = evaluate_predictions(&ds, preds.path(), &seqs).unwrap_err();
    assert!(err.to_string().contains("sequence 08 has no labels/"), "{err}");
}

//! Scoring predictions in the benchmark's submission layout on a tiny synthetic dataset.

use less_core::classes::{label_word, semantic};
use less_core::dataset::kitti;
use less_core::eval::{evaluate_predictions, EvalError};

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
        let words: Vec<u32> = scan.labels.unwrap().iter().map(|&w| label_word(space.learning_map_inv(lut[semantic(w) as usize]), 0)).collect();
        kitti::write_labels(&pdir.join(format!("{i:06}.label")), &words).unwrap();
    }
    let s = evaluate_predictions(&ds, pred_root.path(), &["08".to_string()]).unwrap().scores();
    assert!((s.miou_present - 1.0).abs() < 1e-12, "{s:?}");
    assert!((s.accuracy - 1.0).abs() < 1e-12);
    // Everything predicted as road: road IoU = road share, others 0.
    let road = space.class_id("road").unwrap();
    for i in 0..seq.len() {
        let n = seq.read_scan(i).unwrap().len();
        kitti::write_labels(&pdir.join(format!("{i:06}.label")), &vec![label_word(space.learning_map_inv(road), 0); n]).unwrap();
    }
    let s = evaluate_predictions(&ds, pred_root.path(), &["08".to_string()]).unwrap().scores();
    let labelled: u64 = s.support.iter().sum();
    assert!((s.iou[road as usize] - s.support[road as usize] as f64 / labelled as f64).abs() < 1e-12);
    assert!(s.miou < 0.2);
    // A prediction one point short is an error naming the file.
    let f = pdir.join("000001.label");
    let words = kitti::read_labels(&f, seq.read_scan(1).unwrap().len()).unwrap();
    kitti::write_labels(&f, &words[1..]).unwrap();
    let err = evaluate_predictions(&ds, pred_root.path(), &["08".to_string()]).unwrap_err();
    assert!(err.to_string().contains("000001.label"), "{err}");
    // A missing folder is named too.
    std::fs::remove_dir_all(&pdir).unwrap();
    let err = evaluate_predictions(&ds, pred_root.path(), &["08".to_string()]).unwrap_err();
    assert!(matches!(err, EvalError::Predictions { .. }) && err.to_string().contains("predictions"), "{err}");
}

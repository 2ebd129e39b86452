//! The multi-scan teacher and the distillation fine-tune on a tiny synthetic dataset: the teacher trains on
//! fused clouds with a time channel, and the student fine-tuned against it starts from its own trained
//! weights and carries the distillation term.

use indicatif::ProgressBar;
use less_core::campaign::{run_less, CampaignConfig};
use less_core::dataset::DatasetError;
use less_core::distill::{multi_scan, ScanRef, TeacherConfig};
use less_core::labels::derive;
use less_core::train::{train, train_with, Start, Teacher, TrainConfig, TrainScan};
use less_core::LabelSpace;

mod common;

fn cfg(steps: usize) -> TrainConfig {
    TrainConfig { checkpoint_every: 5, ..TrainConfig::tiny(steps) }
}

#[test]
fn a_teacher_trains_on_fused_clouds_and_the_student_distils_from_it() {
    let (_d, ds) = common::quick_kitti(&[("00", 12)], &[("08", 1)]);
    let seq = ds.sequence("00").unwrap();
    let mut student = Vec::new();
    run_less::<DatasetError>(
        &seq,
        LabelSpace::SemanticKitti,
        &CampaignConfig::default(),
        &ProgressBar::hidden(),
        |a| {
            let comp = a.components.as_ref().unwrap();
            for l in derive(&a.cloud, Some((&comp.id, comp.len())), &a.clicks) {
                student.push(TrainScan::new(seq.read_scan(l.scan)?.points, l));
            }
            Ok(())
        },
    )
    .unwrap();
    student.sort_by_key(|s| s.labels.scan);
    // The teacher's inputs: every scan with its neighbours 0.5 s away (10 Hz: 5 scans), 2000 other points.
    let tcfg = TeacherConfig { other_points: 2000, ..Default::default() };
    let fused: Vec<TrainScan> = (0..seq.len())
        .map(|t| {
            let m = multi_scan(
                &seq.poses,
                &seq.times,
                t,
                |k| ScanRef { points: &student[k].points, labels: Some(&student[k].labels) },
                &tcfg,
            );
            assert_eq!(m.center, student[t].points.len());
            TrainScan::fused(m, t)
        })
        .collect();
    let n0 = student[0].points.len();
    assert_eq!(fused[0].points.len(), n0 + 2000, "scan 0 has neighbours 0.5 s and 1 s later");
    assert!(fused[0].time[..n0].iter().all(|&t| t == 0.0));
    let later: Vec<f32> = fused[0].time[n0..].to_vec();
    assert!(later.iter().all(|&t| (t - 0.5).abs() < 1e-3 || (t - 1.0).abs() < 1e-3), "time offsets of scans 5 and 10");
    assert!(later.iter().any(|&t| (t - 0.5).abs() < 1e-3) && later.iter().any(|&t| (t - 1.0).abs() < 1e-3));
    let runs = tempfile::tempdir().unwrap();
    let teacher_run = train(&fused, 19, &cfg(10), &runs.path().join("teacher"), &ProgressBar::hidden()).unwrap();
    assert!(teacher_run.log.iter().all(|l| l.loss.is_finite() && l.sparse > 0.0));
    // The student before distillation, finished (metrics.json marks a finished run).
    let before_dir = runs.path().join("before");
    let before = train(&student, 19, &cfg(10), &before_dir, &ProgressBar::hidden()).unwrap();
    std::fs::write(before_dir.join("metrics.json"), "{}").unwrap();
    let others: Vec<Vec<[f32; 5]>> = fused
        .iter()
        .zip(&student)
        .map(|(f, s)| {
            (s.points.len()..f.points.len())
                .map(|i| {
                    let p = f.points[i];
                    [p[0], p[1], p[2], p[3], f.time[i]]
                })
                .collect()
        })
        .collect();
    let teacher = Teacher { model: teacher_run.model, net: cfg(10).net, others, temperature: 4.0 };
    let mut fine = cfg(4);
    fine.lr = 1e-4;
    fine.lr_final = 1e-4;
    let after = train_with(
        &student,
        19,
        &fine,
        &runs.path().join("after"),
        4,
        &Start { init: Some(&before_dir), teacher: Some(&teacher) },
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert!(after.log.iter().all(|l| l.distill > 0.0), "the distillation term is on: {:?}", after.log);
    // It starts from the trained student, not from scratch: its first losses are the trained student's level.
    let fresh = train(&student, 19, &cfg(1), &runs.path().join("fresh"), &ProgressBar::hidden()).unwrap();
    let trained_sparse = before.log[5..].iter().map(|l| l.sparse).sum::<f64>() / 5.0;
    assert!(
        after.log[0].sparse < fresh.log[0].sparse,
        "fine-tune {:.3} vs fresh {:.3}",
        after.log[0].sparse,
        fresh.log[0].sparse
    );
    assert!(
        after.log[0].sparse < 1.5 * trained_sparse + 0.5,
        "{:.3} vs trained {:.3}",
        after.log[0].sparse,
        trained_sparse
    );
    // A start from an unfinished run is refused.
    std::fs::remove_file(before_dir.join("metrics.json")).unwrap();
    let err = train_with(
        &student,
        19,
        &fine,
        &runs.path().join("again"),
        1,
        &Start { init: Some(&before_dir), teacher: None },
        &ProgressBar::hidden(),
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("not finished"), "{err}");
}

//! What a trained row measured (its scores on the validation sequences, label counts and quality, a learning
//! curve), as stored in its run folder's `metrics.json` and `curve.json`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Context, Result};
use crate::eval::Scores;
use crate::labels::LabelQuality;
use crate::train::ScanSet;

/// What a trained row measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RowMetrics {
    pub scores: Scores,
    /// Points with a sparse (clicked or, for dense labels, ground-truth) label.
    pub sparse_points: u64,
    pub propagated_points: u64,
    pub weak_points: u64,
    pub training_points: u64,
    /// Mean loss of the last 20 steps.
    pub final_loss: f64,
    pub steps: usize,
    /// Sparse and propagated labels per class (index = training id; 0 unused).
    #[serde(default)]
    pub sparse_per_class: Vec<u64>,
    #[serde(default)]
    pub propagated_per_class: Vec<u64>,
    /// The training labels against the ground truth (single-scan rows; none for multi-scan rows).
    #[serde(default)]
    pub quality: Option<crate::labels::LabelQuality>,
    /// 95% percentile bootstrap intervals of every class IoU and of mIoU over the validation scans
    /// ([`crate::eval::bootstrap_iou`], 2000 resamples, seed 0). Runs trained before it have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intervals: Option<crate::eval::Intervals>,
    /// The learning curve of a row with `eval_at`: its evaluations as it trained, the last at its end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curve: Option<Curve>,
    /// The run folder's name (its key), filled when the run is loaded; for `predict --run`.
    #[serde(skip)]
    pub run: String,
}

impl RowMetrics {
    pub fn sparse_share(&self) -> f64 {
        self.sparse_points as f64 / self.training_points.max(1) as f64
    }

    /// A share of the row's label quality (`f`, e.g. correct propagated labels) in percent; none for rows
    /// without a quality record or with nothing to share.
    pub fn quality_percent(&self, f: impl Fn(&LabelQuality) -> Option<f64>) -> Option<f64> {
        self.quality.as_ref().and_then(f).map(|v| 100.0 * v)
    }
}

/// A row's learning curve: its evaluations after the `eval_at` shares of its steps, and the wall time of the
/// training segments between them (evaluation excluded).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub points: Vec<CurvePoint>,
    pub segments: Vec<CurveSegment>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub step: usize,
    pub scores: Scores,
    pub intervals: crate::eval::Intervals,
}

/// Steps trained in one uninterrupted call and the seconds it took.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurveSegment {
    pub steps: usize,
    pub seconds: f64,
}

const CURVE_FILE: &str = "curve.json";

impl Curve {
    pub(super) fn load(dir: &Path) -> Result<Curve> {
        let path = dir.join(CURVE_FILE);
        if !path.is_file() {
            return Ok(Curve::default());
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("parsing {} (delete it to evaluate the run's curve again)", path.display()))
    }

    pub(super) fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join(CURVE_FILE);
        let tmp = dir.join(format!("{CURVE_FILE}.tmp"));
        std::fs::write(&tmp, serde_json::to_string_pretty(self)?)
            .with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))
    }

    /// Mean wall seconds per training step over the recorded segments. A segment killed before its end is
    /// not recorded, and the steps it had checkpointed are counted in no segment, so the mean over what was
    /// recorded stands in for those steps.
    pub fn seconds_per_step(&self) -> f64 {
        let (steps, s) = self.segments.iter().fold((0usize, 0.0), |(n, t), g| (n + g.steps, t + g.seconds));
        s / steps.max(1) as f64
    }

    /// Wall seconds per step of the fastest recorded segment of at least 10 steps (the mean when there is
    /// none): other work on the same cores only ever slows a segment, so the fastest is the closest to the
    /// run's own cost on an idle machine.
    pub fn fastest_seconds_per_step(&self) -> f64 {
        self.segments
            .iter()
            .filter(|g| g.steps >= 10)
            .map(|g| g.seconds / g.steps as f64)
            .reduce(f64::min)
            .unwrap_or_else(|| self.seconds_per_step())
    }
}

/// Sparse and propagated labels per training id (index 0, the ignore class, left 0).
pub(super) fn per_class_counts(scans: &dyn ScanSet, classes: usize) -> (Vec<u64>, Vec<u64>) {
    let (mut sparse, mut prop) = (vec![0u64; classes + 1], vec![0u64; classes + 1]);
    for j in 0..scans.len() {
        let s = scans.scan(j);
        for i in 0..s.points.len() {
            sparse[s.labels.sparse[i] as usize] += 1;
            prop[s.labels.propagated[i] as usize] += 1;
        }
    }
    sparse[0] = 0;
    prop[0] = 0;
    (sparse, prop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_curve_is_timed_by_its_fastest_segment_of_ten_steps_or_more() {
        let seg = |steps, seconds| CurveSegment { steps, seconds };
        // 75 steps slowed by a build, 75 idle, 3 steps after a resume (too few to time), 150 idle.
        let c = Curve { points: vec![], segments: vec![seg(75, 90.0), seg(75, 45.0), seg(3, 0.3), seg(150, 96.0)] };
        assert!((c.fastest_seconds_per_step() - 0.6).abs() < 1e-12);
        assert!((c.seconds_per_step() - 231.3 / 303.0).abs() < 1e-12);
        // Only short segments: the mean stands in.
        let c = Curve { points: vec![], segments: vec![seg(2, 3.0), seg(4, 3.0)] };
        assert!((c.fastest_seconds_per_step() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn labels_are_counted_per_class_without_the_ignore_class() {
        use crate::labels::TrainingLabels;
        use crate::train::TrainScan;
        let scan = |sparse: Vec<u8>, propagated: Vec<u8>| {
            let n = sparse.len();
            TrainScan::new(vec![[0.0; 4]; n], TrainingLabels { scan: 0, sparse, weak: vec![0; n], propagated })
        };
        let scans = vec![scan(vec![1, 0, 2, 2], vec![0, 3, 0, 0]), scan(vec![0, 0, 3], vec![1, 1, 0])];
        let (sparse, prop) = per_class_counts(&scans, 3);
        assert_eq!(sparse, vec![0, 1, 2, 1]);
        assert_eq!(prop, vec![0, 2, 0, 1]);
    }
}

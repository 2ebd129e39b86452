//! Segmentation metrics as the SemanticKITTI benchmark computes them (paper Sec. 4, every IoU table): one
//! confusion matrix accumulated over all points of all validation scans, the ignore class (0) removed from the
//! ground truth, per-class IoU = TP / (TP + FP + FN), and mIoU the mean over every class of the label space
//! (a class absent from both ground truth and predictions counts as IoU 0, as in the official evaluator).
//! Predictions of the ignore class on a labelled point count as false negatives of the true class.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::classes::{semantic, LabelSpace};
use crate::dataset::{kitti, Dataset, DatasetError};

/// Confusion counts: `counts[pred * n + truth]` over classes `0..n` (0 = ignore).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Confusion {
    pub n: usize,
    pub counts: Vec<u64>,
}

/// Per-class IoU (index 0 unused) and the means.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// IoU of classes `1..n` (index 0 is the ignore class and holds NaN, which JSON writes as null).
    #[serde(deserialize_with = "null_as_nan")]
    pub iou: Vec<f64>,
    /// The benchmark's mIoU: mean over all classes `1..n`.
    pub miou: f64,
    /// Mean over the classes that occur in the ground truth (differs from `miou` only when the validation
    /// data lacks a class, which real SemanticKITTI never does but short synthetic sequences may).
    pub miou_present: f64,
    /// The benchmark's accuracy: correct labelled points over labelled points not predicted as ignore.
    pub accuracy: f64,
    /// Labelled (non-ignore) points per class in the ground truth.
    pub support: Vec<u64>,
}

/// The nuScenes devkit's lidarseg scores ([`Confusion::devkit_scores`]).
#[derive(Clone, Debug, PartialEq)]
pub struct DevkitScores {
    /// IoU of classes `1..n`; NaN where the class is neither in the ground truth nor predicted (index 0 NaN).
    pub iou: Vec<f64>,
    /// Mean IoU over the classes that are not NaN (the challenge's ranking metric).
    pub miou: f64,
    /// Frequency-weighted IoU (reported by the devkit, not ranked).
    pub fw_iou: f64,
}

/// Reads back what serde_json wrote for NaN (null).
fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    let v: Vec<Option<f64>> = Vec::deserialize(d)?;
    Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
}

impl Confusion {
    /// An empty matrix for `num_classes` training classes plus ignore.
    pub fn new(num_classes: usize) -> Confusion {
        let n = num_classes + 1;
        Confusion { n, counts: vec![0; n * n] }
    }

    /// Add one scan's predictions and ground truth (training ids). Ids beyond the label space are a caller bug.
    pub fn add(&mut self, pred: &[u8], truth: &[u8]) {
        assert_eq!(pred.len(), truth.len(), "predictions and labels of one scan differ in length");
        for (&p, &t) in pred.iter().zip(truth) {
            self.counts[p as usize * self.n + t as usize] += 1;
        }
    }

    pub fn merge(&mut self, o: &Confusion) {
        assert_eq!(self.n, o.n);
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
    }

    fn at(&self, pred: usize, truth: usize) -> u64 {
        // Ground-truth ignore points are dropped entirely.
        if truth == 0 {
            0
        } else {
            self.counts[pred * self.n + truth]
        }
    }

    /// Where the errors of `class` (1..n) go: the true classes of the points predicted as it (its false
    /// positives, the points the benchmark drops, truth ignore, left out as [`Confusion::scores`] leaves
    /// them) and the predictions made on its own points (its false negatives, ignore included). Each list
    /// holds the classes with a non-zero count, largest first, ties in class order.
    pub fn errors(&self, class: usize) -> ClassErrors {
        assert!((1..self.n).contains(&class), "class {class} outside 1..{}", self.n);
        let ranked = |counts: Vec<(usize, u64)>| {
            let mut v: Vec<(usize, u64)> = counts.into_iter().filter(|&(_, k)| k > 0).collect();
            v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
            v
        };
        ClassErrors {
            false_positives: ranked((1..self.n).filter(|&t| t != class).map(|t| (t, self.at(class, t))).collect()),
            false_negatives: ranked((0..self.n).filter(|&p| p != class).map(|p| (p, self.at(p, class))).collect()),
        }
    }

    /// Scores as the nuScenes devkit's lidarseg evaluation computes them (`eval/lidarseg/utils.py`,
    /// `ConfusionMatrix`): the ignore row and column zeroed, IoU = TP / (TP + FP + FN) with the union cast to
    /// float32 first, NaN for a class neither in the ground truth nor predicted, mIoU the mean over the
    /// classes that are not NaN, and the frequency-weighted IoU.
    pub fn devkit_scores(&self) -> DevkitScores {
        let n = self.n;
        let mut iou = vec![f64::NAN; n];
        let (mut weighted, mut total) = (0.0f64, 0u64);
        for c in 1..n {
            let tp = self.at(c, c);
            let truth: u64 = (1..n).map(|p| self.at(p, c)).sum();
            let pred: u64 = (1..n).map(|t| self.at(c, t)).sum();
            let union = truth + pred - tp;
            if union > 0 {
                iou[c] = tp as f64 / (union as f32) as f64;
                weighted += truth as f64 * iou[c];
            }
            total += truth;
        }
        let valid: Vec<f64> = iou[1..].iter().copied().filter(|v| !v.is_nan()).collect();
        let miou = if valid.is_empty() { f64::NAN } else { valid.iter().sum::<f64>() / valid.len() as f64 };
        DevkitScores { iou, miou, fw_iou: weighted / total as f64 }
    }

    pub fn scores(&self) -> Scores {
        let n = self.n;
        let mut iou = vec![f64::NAN; n];
        let mut support = vec![0u64; n];
        let (mut sum, mut sum_present, mut present) = (0.0, 0.0, 0usize);
        let (mut tp_all, mut denom) = (0u64, 0u64);
        for c in 1..n {
            let tp = self.at(c, c);
            let fp: u64 = (0..n).map(|t| self.at(c, t)).sum::<u64>() - tp;
            let fn_: u64 = (0..n).map(|p| self.at(p, c)).sum::<u64>() - tp;
            support[c] = tp + fn_;
            let union = tp + fp + fn_;
            let v = if union == 0 { 0.0 } else { tp as f64 / union as f64 };
            iou[c] = v;
            sum += v;
            if support[c] > 0 {
                sum_present += v;
                present += 1;
            }
            tp_all += tp;
            denom += tp + fp;
        }
        Scores {
            iou,
            miou: sum / (n - 1).max(1) as f64,
            miou_present: if present > 0 { sum_present / present as f64 } else { f64::NAN },
            accuracy: if denom > 0 { tp_all as f64 / denom as f64 } else { f64::NAN },
            support,
        }
    }
}

/// One class's errors by the other class involved, largest first (see [`Confusion::errors`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ClassErrors {
    /// (true class, points predicted as the class).
    pub false_positives: Vec<(usize, u64)>,
    /// (predicted class, 0 for ignore; points of the class predicted as it).
    pub false_negatives: Vec<(usize, u64)>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{path}: {message}")]
    Predictions { path: PathBuf, message: String },
    /// Nothing to score: no scans, or no labelled (non-ignore) ground-truth point. Scores of nothing would be
    /// NaN accuracy and 0 mIoU, which read like a result.
    #[error("{path}: {message}")]
    Empty { path: PathBuf, message: String },
}

/// The first word of `words` whose raw id is outside the learning map, with how many such words there are.
fn unknown_ids(known: &[bool], words: &[u32]) -> Option<(usize, u16, usize)> {
    let mut first = None;
    let mut count = 0;
    for (i, &w) in words.iter().enumerate() {
        let raw = semantic(w);
        if !known[raw as usize] {
            count += 1;
            first.get_or_insert((i, raw));
        }
    }
    first.map(|(i, raw)| (i, raw, count))
}

/// Score predictions in the benchmark's submission layout, `PRED/sequences/NN/predictions/NNNNNN.label`
/// (raw label ids; the lower 16 bits are used, mapped through the learning map), against the labels of
/// `sequences` of `ds`. Every labelled scan needs a prediction of the same length.
///
/// A raw id outside the label space's learning map is an error, in a prediction (a malformed submission: a
/// network only writes mapped-back class ids) and in the ground truth (a label file of another vocabulary);
/// the ids the map sends to ignore (unlabelled, outlier, other-structure, other-object) are fine. Sequences
/// without scans or without any labelled point are an error too, since their scores would mean nothing.
pub fn evaluate_predictions(ds: &Dataset, predictions: &Path, sequences: &[String]) -> Result<Confusion, EvalError> {
    evaluate_split(ds, predictions, sequences, EVERY_SCAN).map(|e| e.confusion)
}

/// Evaluate every scan (the official protocol).
pub const EVERY_SCAN: std::num::NonZeroUsize = std::num::NonZeroUsize::MIN;

/// [`evaluate_predictions`] over every `every`-th scan of each sequence (scans 0, k, 2k, ...; 1 is the official
/// protocol), keeping each scan's counts too (for [`bootstrap_iou`]). A long validation drive read every k-th
/// scan covers as many places and objects at a k-th of the cost, since neighbouring scans at 10 Hz are
/// nearly the same; predictions of the scans in between are not needed.
pub fn evaluate_split(
    ds: &Dataset,
    predictions: &Path,
    sequences: &[String],
    every: std::num::NonZeroUsize,
) -> Result<Evaluation, EvalError> {
    let space: LabelSpace = ds.info.label_space;
    let lut = space.lut();
    let known = space.known_raw_ids();
    let mut conf = Confusion::new(space.num_classes());
    let mut per_scan = Vec::new();
    let mut by_raw = std::collections::BTreeMap::new();
    let mut scans = 0usize;
    // The nuScenes devkit layout: a submission folder of the eval set the scenes make up.
    let eval_set = match &ds.layout {
        crate::dataset::Layout::Nuscenes(index) => {
            Some(index.eval_set(sequences).ok_or_else(|| EvalError::Predictions {
                path: predictions.to_path_buf(),
                message: format!("scenes [{}] are not all of one eval set (train, val or test)", sequences.join(", ")),
            })?)
        }
        crate::dataset::Layout::Kitti => None,
    };
    for id in sequences {
        let seq = ds.sequence(id)?;
        let label_files = seq.labels()?;
        let dir = match eval_set {
            Some(set) => predictions.join("lidarseg").join(set),
            None => predictions.join("sequences").join(id).join("predictions"),
        };
        if !dir.is_dir() {
            return Err(EvalError::Predictions { path: dir, message: "missing predictions folder".into() });
        }
        for (i, lf) in label_files.iter().enumerate().step_by(every.get()) {
            let pf = match eval_set {
                Some(set) => crate::dataset::nuscenes::submission_scan_path(predictions, set, &seq.tokens[i]),
                None => dir.join(lf.file_name().expect("label files have names")),
            };
            if !pf.is_file() {
                return Err(EvalError::Predictions { path: pf, message: format!("no prediction for scan {i}") });
            }
            let n = seq.scan_len(i)?;
            let truth = seq.read_labels_of(lf, n)?;
            let pred = match eval_set {
                // Classes 1..=16 as written, as the raw ids the rest of the scoring maps back to them.
                Some(_) => crate::dataset::nuscenes::read_submission_scan(&pf, n)?
                    .into_iter()
                    .map(|c| space.learning_map_inv(c) as u32)
                    .collect(),
                None => kitti::read_labels(&pf, n)?,
            };
            if let Some((point, raw, count)) = unknown_ids(&known, &pred) {
                return Err(EvalError::Predictions {
                    path: pf,
                    message: format!(
                        "raw id {raw} (point {point}) is not in the {space:?} learning map; {count} of {n} points have such ids (a malformed submission)"
                    ),
                });
            }
            if let Some((point, raw, count)) = unknown_ids(&known, &truth) {
                return Err(DatasetError::mismatch(
                    lf,
                    format!(
                        "ground-truth raw id {raw} (point {point}) is not in the {space:?} learning map; {count} of {n} points have such ids"
                    ),
                )
                .into());
            }
            let t: Vec<u8> = truth.iter().map(|&w| lut[semantic(w) as usize]).collect();
            let p: Vec<u8> = pred.iter().map(|&w| lut[semantic(w) as usize]).collect();
            for (&w, &k) in truth.iter().zip(&p) {
                by_raw.entry(semantic(w)).or_insert_with(|| vec![0u64; space.num_classes() + 1])[k as usize] += 1;
            }
            let mut one = Confusion::new(space.num_classes());
            one.add(&p, &t);
            per_scan.push(ScanCounts::of(&one));
            conf.merge(&one);
            scans += 1;
        }
    }
    let names = sequences.join(", ");
    if scans == 0 {
        let message = format!("sequences [{names}] hold no scans to evaluate");
        return Err(EvalError::Empty { path: ds.root.clone(), message });
    }
    if conf.scores().support.iter().sum::<u64>() == 0 {
        let message =
            format!("the {scans} scans of sequences [{names}] have no labelled (non-ignore) point to evaluate");
        return Err(EvalError::Empty { path: ds.root.clone(), message });
    }
    Ok(Evaluation { confusion: conf, per_scan, by_raw })
}

/// A split's confusion matrix and the counts of each of its scans.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    pub confusion: Confusion,
    pub per_scan: Vec<ScanCounts>,
    /// Per ground-truth raw id (ignored ones included): points predicted as each training class (index 0:
    /// predicted ignore). Splits a class into the raw labels it merges, such as SemanticKITTI's parked `car`
    /// and `moving-car`, which the learning map makes one class.
    pub by_raw: std::collections::BTreeMap<u16, Vec<u64>>,
}

/// One scan's counts per class (index 0 unused): true positives, labelled points predicted as the class, and
/// labelled points of the class. IoU over any set of scans is `sum tp / (sum pred + sum truth - sum tp)`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScanCounts {
    pub tp: Vec<u64>,
    pub pred: Vec<u64>,
    pub truth: Vec<u64>,
}

impl ScanCounts {
    /// The counts of a confusion matrix (of one scan), with the benchmark's ignore rule.
    pub fn of(conf: &Confusion) -> ScanCounts {
        let n = conf.n;
        let mut c = ScanCounts { tp: vec![0; n], pred: vec![0; n], truth: vec![0; n] };
        for k in 1..n {
            c.tp[k] = conf.at(k, k);
            c.pred[k] = (0..n).map(|t| conf.at(k, t)).sum();
            c.truth[k] = (0..n).map(|p| conf.at(p, k)).sum();
        }
        c
    }
}

/// Resamples of the bootstrap intervals that `eval` prints and training runs store.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// Percentile bootstrap intervals of per-class IoU and mIoU over scans.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intervals {
    /// Coverage, e.g. 0.95.
    pub level: f64,
    /// Resamples drawn.
    pub resamples: usize,
    /// Scans resampled (each resample draws this many, with replacement).
    pub scans: usize,
    /// `[low, high]` of classes `1..n` (index 0 unused, `[NaN, NaN]`, which JSON writes as nulls).
    #[serde(deserialize_with = "null_pairs_as_nan")]
    pub iou: Vec<[f64; 2]>,
    /// `[low, high]` of the benchmark mIoU (mean over all classes; NaN without resamples).
    #[serde(deserialize_with = "null_pair_as_nan")]
    pub miou: [f64; 2],
}

fn pair(p: [Option<f64>; 2]) -> [f64; 2] {
    p.map(|x| x.unwrap_or(f64::NAN))
}

/// Reads back what serde_json wrote for NaN (null) in pairs.
fn null_pairs_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
    let v: Vec<[Option<f64>; 2]> = Vec::deserialize(d)?;
    Ok(v.into_iter().map(pair).collect())
}

fn null_pair_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    Ok(pair(<[Option<f64>; 2]>::deserialize(d)?))
}

/// The `level` percentile bootstrap interval of every class IoU and of mIoU: `resamples` times, draw as many
/// scans as there are with replacement, sum their counts and score them as [`Confusion::scores`] does (a
/// class with an empty union scores 0); the interval is the (1 - level) / 2 and (1 + level) / 2 quantiles of
/// the resampled values (linear between order statistics). Scans, not points, are resampled, because points
/// of one scan are not independent: a class seen in few scans gets a wide interval however many points those
/// scans hold. Resample r draws from ChaCha8 stream r of `seed`, so the result does not depend on threads.
pub fn bootstrap_iou(scans: &[ScanCounts], resamples: usize, seed: u64, level: f64) -> Intervals {
    use rand::{Rng, SeedableRng};
    use rayon::prelude::*;
    let n = scans.first().map_or(1, |s| s.tp.len());
    let m = scans.len();
    let samples: Vec<(Vec<f64>, f64)> = (0..resamples)
        .into_par_iter()
        .map(|r| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(r as u64);
            let (mut tp, mut pred, mut truth) = (vec![0u64; n], vec![0u64; n], vec![0u64; n]);
            for _ in 0..m {
                let s = &scans[rng.random_range(0..m)];
                for k in 1..n {
                    tp[k] += s.tp[k];
                    pred[k] += s.pred[k];
                    truth[k] += s.truth[k];
                }
            }
            let iou: Vec<f64> = (0..n)
                .map(|k| {
                    let union = pred[k] + truth[k] - tp[k];
                    if k == 0 || union == 0 {
                        0.0
                    } else {
                        tp[k] as f64 / union as f64
                    }
                })
                .collect();
            let miou = iou[1..].iter().sum::<f64>() / (n - 1).max(1) as f64;
            (iou, miou)
        })
        .collect();
    let quantiles = |mut v: Vec<f64>| -> [f64; 2] {
        if v.is_empty() {
            return [f64::NAN; 2];
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            let x = q * (v.len() - 1) as f64;
            let (i, f) = (x.floor() as usize, x - x.floor());
            if i + 1 < v.len() {
                v[i] + f * (v[i + 1] - v[i])
            } else {
                v[i]
            }
        };
        [at((1.0 - level) / 2.0), at((1.0 + level) / 2.0)]
    };
    let mut iou = vec![[f64::NAN; 2]];
    for k in 1..n {
        iou.push(quantiles(samples.iter().map(|s| s.0[k]).collect()));
    }
    Intervals { level, resamples, scans: m, iou, miou: quantiles(samples.iter().map(|s| s.1).collect()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The devkit's rule on four classes: class 1 is scored, class 2 is predicted but never labelled (IoU 0,
    /// counted), class 3 is neither (NaN, skipped), class 4 is labelled but never predicted (IoU 0); ignore
    /// truth is dropped.
    #[test]
    fn devkit_scores_skip_only_classes_neither_labelled_nor_predicted() {
        let truth = [1, 1, 1, 1, 4, 4, 0, 0];
        let pred = [1, 1, 1, 2, 1, 1, 2, 3];
        let mut c = Confusion::new(4);
        c.add(&pred, &truth);
        let d = c.devkit_scores();
        // Class 1: tp 3, labelled 4, predicted 5 -> 3 / 6. Class 2: 0 / 1. Class 4: 0 / 2.
        assert_eq!(d.iou[1], 0.5);
        assert_eq!((d.iou[2], d.iou[4]), (0.0, 0.0));
        assert!(d.iou[0].is_nan() && d.iou[3].is_nan());
        assert_eq!(d.miou, 0.5 / 3.0);
        // Frequency-weighted: (4 * 0.5 + 2 * 0) / 6 labelled points.
        assert_eq!(d.fw_iou, 2.0 / 6.0);
        // The benchmark's own mean counts class 3 as 0 over all four classes.
        assert_eq!(c.scores().miou, 0.5 / 4.0);
        // The union is rounded to float32 first, as numpy's `union.astype(np.float32)`: 2^24 + 1 is not a
        // float32, so a class of 2^24 + 1 points all predicted right scores (2^24 + 1) / 2^24.
        let mut big = Confusion::new(1);
        big.counts[3] = (1 << 24) + 1;
        assert_eq!(big.devkit_scores().iou[1], ((1u64 << 24) + 1) as f64 / (1u64 << 24) as f64);
    }

    /// Two classes plus ignore. Truth / prediction pairs:
    ///   class 1: 6 points, 4 predicted 1, 1 predicted 2, 1 predicted ignore (a false negative)
    ///   class 2: 4 points, 3 predicted 2, 1 predicted 1
    ///   ignore:  5 points predicted anything: dropped
    fn hand_made() -> Confusion {
        let truth = [1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 0, 0, 0, 0, 0];
        let pred = [1, 1, 1, 1, 2, 0, 2, 2, 2, 1, 1, 2, 0, 1, 2];
        let mut c = Confusion::new(2);
        c.add(&pred, &truth);
        c
    }

    #[test]
    fn iou_from_a_hand_made_confusion_matrix() {
        let s = hand_made().scores();
        // class 1: tp 4, fp 1 (the class-2 point), fn 2 -> 4/7; class 2: tp 3, fp 1, fn 1 -> 3/5.
        assert!((s.iou[1] - 4.0 / 7.0).abs() < 1e-12);
        assert!((s.iou[2] - 3.0 / 5.0).abs() < 1e-12);
        assert!((s.miou - (4.0 / 7.0 + 0.6) / 2.0).abs() < 1e-12);
        assert_eq!(s.support, vec![0, 6, 4]);
        // accuracy: 7 correct of the 9 labelled points not predicted ignore... the benchmark's denominator is
        // tp + fp over classes: (4 + 1) + (3 + 1) = 9.
        assert!((s.accuracy - 7.0 / 9.0).abs() < 1e-12);
    }

    #[test]
    fn scan_counts_score_like_the_confusion_matrix() {
        let k = ScanCounts::of(&hand_made());
        assert_eq!((k.tp[1], k.pred[1], k.truth[1]), (4, 5, 6));
        assert_eq!((k.tp[2], k.pred[2], k.truth[2]), (3, 4, 4));
        // One scan resampled is always itself: the interval is the point value.
        let b = bootstrap_iou(&[k], 200, 0, 0.95);
        assert_eq!(b.iou[1], [4.0 / 7.0; 2]);
        assert_eq!(b.iou[2], [3.0 / 5.0; 2]);
    }

    #[test]
    fn bootstrap_intervals_are_wide_for_a_class_seen_in_few_scans_and_do_not_depend_on_threads() {
        // 40 scans: class 1 in every scan with IoU 0.8 or 0.9 alternating; class 2 only in scans 0 and 1,
        // once perfect (10/10), once missed entirely (0/10).
        let mut scans = Vec::new();
        for i in 0..40 {
            let mut c = Confusion::new(2);
            let (tp, fp) = if i % 2 == 0 { (80, 20) } else { (90, 10) };
            c.add(&vec![1u8; tp], &vec![1u8; tp]);
            c.add(&vec![1u8; fp], &vec![0u8; fp]); // predictions on unlabelled points are dropped
            c.add(&vec![0u8; fp], &vec![1u8; fp]); // missed points of class 1
            if i == 0 {
                c.add(&[2u8; 10], &[2u8; 10]);
            }
            if i == 1 {
                c.add(&[1u8; 10], &[2u8; 10]);
            }
            scans.push(ScanCounts::of(&c));
        }
        let b = bootstrap_iou(&scans, 1000, 7, 0.95);
        let (w1, w2) = (b.iou[1][1] - b.iou[1][0], b.iou[2][1] - b.iou[2][0]);
        // Pooled: tp 3400 of 4000 labelled, 10 more predicted from class 2: 3400 / 4010.
        let pooled = 3400.0 / 4010.0;
        assert!(b.iou[1][0] < pooled && pooled < b.iou[1][1], "{:?} around {pooled}", b.iou[1]);
        assert!(w1 < 0.05 && w2 > 0.5, "class 1 width {w1}, class 2 width {w2}");
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| bootstrap_iou(&scans, 1000, 7, 0.95));
        // (Debug, not ==: the unused slot 0 is NaN.)
        assert_eq!(format!("{one:?}"), format!("{b:?}"), "one thread and many give the same intervals");
        // A run folder's metrics hold them as JSON (NaN as null) and must read back.
        let back: Intervals = serde_json::from_str(&serde_json::to_string(&b).unwrap()).unwrap();
        assert_eq!(format!("{back:?}"), format!("{b:?}"));
    }

    #[test]
    fn errors_rank_a_class_false_positives_by_true_class_and_its_misses_by_prediction() {
        let mut c = Confusion::new(3);
        // Class 1: 5 right; predicted on 3 points of class 2, 1 of class 3 and 4 unlabelled ones (dropped).
        c.add(&[1; 5], &[1; 5]);
        c.add(&[1, 1, 1, 1], &[2, 2, 2, 3]);
        c.add(&[1; 4], &[0; 4]);
        // Its own points missed: 2 as class 3, 2 as ignore, 1 as class 2 (a tie broken in class order).
        c.add(&[3, 3, 0, 0, 2], &[1; 5]);
        let e = c.errors(1);
        assert_eq!(e.false_positives, vec![(2, 3), (3, 1)]);
        assert_eq!(e.false_negatives, vec![(0, 2), (3, 2), (2, 1)]);
        // They add up to what the IoU counts: tp 5, fp 4, fn 5.
        let (fp, fn_): (u64, u64) =
            (e.false_positives.iter().map(|x| x.1).sum(), e.false_negatives.iter().map(|x| x.1).sum());
        assert!((c.scores().iou[1] - 5.0 / (5 + fp + fn_) as f64).abs() < 1e-12);
        // Class 3: predicted on two points of class 1; its one point went to class 1. Class 2 was predicted
        // on a point of class 1 only, and all three of its points went to class 1.
        assert_eq!(c.errors(3), ClassErrors { false_positives: vec![(1, 2)], false_negatives: vec![(1, 1)] });
        assert_eq!(c.errors(2), ClassErrors { false_positives: vec![(1, 1)], false_negatives: vec![(1, 3)] });
    }

    #[test]
    fn scores_survive_a_json_round_trip() {
        // The ignore slot is NaN, which JSON writes as null; a run folder's metrics must read back.
        let mut c = Confusion::new(2);
        c.add(&[1, 2, 2], &[1, 2, 1]);
        let s = c.scores();
        let back: Scores = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert!(back.iou[0].is_nan());
        assert_eq!(back.iou[1..], s.iou[1..]);
        assert_eq!((back.miou, back.support), (s.miou, s.support));
    }

    #[test]
    fn absent_classes_count_as_zero_in_the_benchmark_mean_only() {
        let mut c = Confusion::new(3);
        c.add(&[1, 1, 2], &[1, 1, 2]);
        let s = c.scores();
        assert_eq!(s.iou[3], 0.0);
        assert!((s.miou - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.miou_present - 1.0).abs() < 1e-12);
        // Merging two halves equals adding everything at once.
        let mut a = Confusion::new(3);
        a.add(&[1], &[1]);
        let mut b = Confusion::new(3);
        b.add(&[1, 2], &[1, 2]);
        a.merge(&b);
        assert_eq!(a, c);
    }
}

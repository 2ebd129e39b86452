//! Training with the LESS labels (paper Sec. 3.5, supplement S.1): batches of scans drawn by a seeded RNG,
//! augmentation (rotation about z, flip, scaling), the joint loss with switchable terms, Adam with a learning
//! rate that drops from 1e-3 to 1e-4 at a stated share of the steps, momentum prototypes updated after every
//! step, safetensors checkpoints, and resumption from the last checkpoint. Labels come in fixed
//! ([`crate::labels::TrainingLabels`], derived once per experiment) and are never re-sampled.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{load_checkpoint, save_checkpoint, Resumable};
use crate::eval::Confusion;
use crate::labels::TrainingLabels;
use crate::nn::adam::{Adam, ParamsAdamW};
use crate::nn::loss::{class_weights, lovasz_softmax, weak_loss, weighted_ce, LossTerms, Prototypes};
use crate::nn::model::{Batch, PolarNet, PolarNetConfig, Segmenter};
use crate::nn::Params;
use crate::settings::{Checked, Ranges, MAX_COUNT};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error("{0}")]
    Invalid(String),
}

/// Data augmentation a LiDAR segmentation user expects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Augment {
    /// Uniform rotation about z.
    pub rotate: bool,
    /// Mirror y with probability 1/2.
    pub flip: bool,
    /// Uniform scaling factor range.
    pub scale: [f32; 2],
}

impl Default for Augment {
    fn default() -> Self {
        Augment { rotate: true, flip: true, scale: [0.95, 1.05] }
    }
}

/// How the learning rate moves over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum Schedule {
    /// `lr` until `decay_at` of the steps, then `lr_final` (supplement S.1: 1e-3, then 1e-4).
    #[default]
    Step,
    /// Linear warm-up from `lr_final` to `lr` over the first `warmup` share of the steps, then a half cosine
    /// from `lr` down to `lr_final` at the last step (the one-cycle shape of short-budget recipes).
    Cosine { warmup: f64 },
}

impl Schedule {
    fn is_step(&self) -> bool {
        *self == Schedule::Step
    }
}

/// Which points of a densely labelled scan a step keeps when it holds more than `max_points`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sampling {
    /// A uniform random subset.
    #[default]
    Uniform,
    /// Every class of the scan gets an equal share of the kept points (a class with fewer points keeps all
    /// of them and leaves its share to the others), so rare classes are seen at full density and the ground
    /// classes thinned: label-balanced sampling of the points, not of the loss.
    ClassBalanced,
}

impl Sampling {
    fn is_uniform(&self) -> bool {
        *self == Sampling::Uniform
    }
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub steps: usize,
    /// Scans per batch.
    pub batch: usize,
    pub lr: f64,
    pub lr_final: f64,
    /// Share of the steps after which the learning rate drops to `lr_final` (the step schedule).
    pub decay_at: f64,
    /// The learning-rate schedule (absent: the paper's step; the fields below are not serialised at their
    /// defaults, so configs that leave them out keep their run keys).
    #[serde(skip_serializing_if = "Schedule::is_step")]
    pub schedule: Schedule,
    /// Decoupled weight decay (AdamW); 0, the paper's Adam, by default.
    #[serde(skip_serializing_if = "is_zero")]
    pub weight_decay: f64,
    /// Points kept per scan and step (random subset; 0 = all), to bound the cost of a step.
    pub max_points: usize,
    /// How a densely labelled scan is thinned to `max_points`.
    #[serde(skip_serializing_if = "Sampling::is_uniform")]
    pub sampling: Sampling,
    /// For a multi-scan (teacher) cloud: the share of the points a step keeps that come from the centre scan,
    /// the rest from the other scans (supp. S.1's teacher input is 120k points of each: 0.5). Absent: uniform
    /// over the fused cloud, where the centre scan's ~122k points outweigh 40k of the others three to one.
    /// Single scans are unaffected.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub centre_share: Option<f64>,
    pub augment: Augment,
    pub terms: LossTerms,
    pub net: PolarNetConfig,
    pub proto_momentum: f64,
    pub proto_temperature: f64,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            steps: 2000,
            batch: 2,
            lr: 1e-3,
            lr_final: 1e-4,
            decay_at: 0.7,
            schedule: Schedule::Step,
            weight_decay: 0.0,
            max_points: 40_000,
            sampling: Sampling::Uniform,
            centre_share: None,
            augment: Augment::default(),
            terms: LossTerms::default(),
            net: PolarNetConfig::default(),
            proto_momentum: 0.99,
            proto_temperature: 0.1,
            checkpoint_every: 200,
            seed: 0,
        }
    }
}

impl TrainConfig {
    /// [`PolarNetConfig::tiny`] trained `steps` steps of one whole scan at lr 3e-3 (what a handful of steps
    /// needs to move the loss), checkpointed every 10 steps; the paper's other settings.
    pub fn tiny(steps: usize) -> Self {
        TrainConfig {
            steps,
            batch: 1,
            max_points: 0,
            checkpoint_every: 10,
            lr: 3e-3,
            net: PolarNetConfig::tiny(),
            ..Default::default()
        }
    }

    /// The optimiser, schedule, loss and sampling in words, for a report's notes (what a reader compares with
    /// supplement S.1's settings); the network is described by its own config.
    pub fn recipe_summary(&self) -> String {
        let schedule = match self.schedule {
            Schedule::Step => format!(
                "lr {:e} stepped to {:e} after {}% of the steps",
                self.lr,
                self.lr_final,
                (100.0 * self.decay_at).round()
            ),
            Schedule::Cosine { warmup } => format!(
                "one-cycle cosine: {}% linear warm-up to lr {:e}, a half cosine down to {:e} at the last step",
                (100.0 * warmup).round(),
                self.lr,
                self.lr_final
            ),
        };
        let optimiser = if self.weight_decay > 0.0 {
            format!("AdamW (weight decay {:e})", self.weight_decay)
        } else {
            "Adam".to_string()
        };
        let loss =
            if self.terms.lovasz { "weighted cross-entropy with Lovász-softmax" } else { "weighted cross-entropy" };
        let points = match (self.max_points, self.sampling) {
            (0, _) => "every point of each scan".to_string(),
            (n, Sampling::Uniform) => format!("{n} points per scan drawn uniformly"),
            (n, Sampling::ClassBalanced) => format!("{n} points per scan, an equal share per class"),
        };
        format!("{optimiser}, {schedule}; {loss}; batch {}, {points}", self.batch)
    }

    /// The learning rate of step `step` (0-based) under the schedule: the step schedule gives `lr` before
    /// `decay_at` of the steps and `lr_final` after (supplement S.1); the cosine one rises linearly from
    /// `lr_final` over the warm-up steps and falls along a half cosine to `lr_final` at the last step.
    pub fn lr_at(&self, step: usize) -> f64 {
        let n = self.steps.max(1) as f64;
        match self.schedule {
            Schedule::Step => {
                if (step as f64) < self.decay_at * n {
                    self.lr
                } else {
                    self.lr_final
                }
            }
            Schedule::Cosine { warmup } => {
                let warm = (warmup * n).round();
                let s = step as f64;
                if s < warm {
                    self.lr_final + (self.lr - self.lr_final) * (s + 1.0) / warm
                } else {
                    let rest = (n - 1.0 - warm).max(1.0);
                    let t = ((s - warm) / rest).min(1.0);
                    self.lr_final + 0.5 * (self.lr - self.lr_final) * (1.0 + (std::f64::consts::PI * t).cos())
                }
            }
        }
    }
}

impl Checked for Augment {
    fn check_ranges(&self, r: &mut Ranges) {
        r.positive("scale[0]", self.scale[0] as f64, "a scaling factor");
        r.positive("scale[1]", self.scale[1] as f64, "a scaling factor");
        r.require(
            "scale",
            self.scale[0] <= self.scale[1],
            format!("{:?}", self.scale),
            "must be [low, high] with low <= high",
        );
    }
}

impl Checked for TrainConfig {
    fn check_ranges(&self, r: &mut Ranges) {
        r.int("steps", self.steps, 1, MAX_COUNT, "training steps");
        // supp. S.1 trains with batches of a few scans; a batch of thousands is a typo, not a setting.
        r.int("batch", self.batch, 1, 1024, "scans per batch");
        r.positive("lr", self.lr, "a learning rate");
        r.positive("lr_final", self.lr_final, "a learning rate");
        r.share("decay_at", self.decay_at, false, false, "the share of the steps after which the rate drops");
        if let Schedule::Cosine { warmup } = self.schedule {
            r.within("schedule", |r| r.share("warmup", warmup, false, true, "the share of the steps spent warming up"));
        }
        r.require("lr_final", self.lr_final <= self.lr, self.lr_final, &format!("must not exceed lr = {}", self.lr));
        r.real(
            "weight_decay",
            self.weight_decay,
            (0.0, false),
            (1.0, true),
            "a decoupled weight decay per unit of learning rate",
        );
        r.int("max_points", self.max_points, 0, MAX_COUNT, "points per scan and step (0 = all)");
        if let Some(c) = self.centre_share {
            r.share(
                "centre_share",
                c,
                true,
                true,
                "the share of a multi-scan cloud's kept points from its centre scan",
            );
            r.require(
                "centre_share",
                self.sampling == Sampling::Uniform,
                c,
                "applies to uniform point sampling only (sampling = \"class-balanced\" is set)",
            );
        }
        r.within("augment", |r| self.augment.check_ranges(r));
        r.within("net", |r| self.net.check_ranges(r));
        r.share("proto_momentum", self.proto_momentum, false, true, "a momentum");
        r.positive("proto_temperature", self.proto_temperature, "a temperature");
        r.int("checkpoint_every", self.checkpoint_every, 1, MAX_COUNT, "steps between checkpoints");
    }
}

/// One training sample: a scan's points (sensor frame) and its fixed labels, or a fused multi-scan cloud
/// (the teacher's input) whose points also carry a time offset.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainScan {
    /// Shared, not copied, between the label sets of one training scan ([`crate::rows::LabelCache`] keeps
    /// one copy of a scan's points however many label sets hold it).
    pub points: std::sync::Arc<[[f32; 4]]>,
    /// Time offset of every point in seconds (the input's time channel); empty for a single scan (all 0).
    pub time: Vec<f32>,
    pub labels: TrainingLabels,
    /// The leading points that are the scan's own (all of them for a single scan; a fused cloud's centre
    /// scan comes first, then the other scans').
    pub centre: usize,
}

impl TrainScan {
    /// A single scan.
    pub fn new(points: impl Into<std::sync::Arc<[[f32; 4]]>>, labels: TrainingLabels) -> TrainScan {
        let points = points.into();
        let centre = points.len();
        TrainScan { points, time: Vec::new(), labels, centre }
    }

    /// A fused cloud of `(x, y, z, remission, time)` points (see [`crate::distill::multi_scan`]).
    pub fn fused(m: crate::distill::MultiScan, scan: usize) -> TrainScan {
        let points = m.points.iter().map(|p| [p[0], p[1], p[2], p[3]]).collect();
        let time = m.points.iter().map(|p| p[4]).collect();
        TrainScan {
            points,
            time,
            labels: TrainingLabels { scan, sparse: m.sparse, weak: m.weak, propagated: m.propagated },
            centre: m.center,
        }
    }

    fn time_of(&self, i: usize) -> f32 {
        self.time.get(i).copied().unwrap_or(0.0)
    }

    /// Only the other scans' points of a fused cloud (those after its centre scan's), with their time
    /// offsets and labels: what [`FusedScans`] keeps of each cloud.
    pub fn others_of(m: crate::distill::MultiScan, scan: usize) -> TrainScan {
        let c = m.center;
        let points = m.points[c..].iter().map(|p| [p[0], p[1], p[2], p[3]]).collect();
        let time = m.points[c..].iter().map(|p| p[4]).collect();
        let labels = TrainingLabels {
            scan,
            sparse: m.sparse[c..].to_vec(),
            weak: m.weak[c..].to_vec(),
            propagated: m.propagated[c..].to_vec(),
        };
        TrainScan { points, time, labels, centre: 0 }
    }
}

/// A teacher's training clouds held lean: for every centre scan of a single-scan set (shared, not copied),
/// only the points the other scans add to it ([`TrainScan::others_of`]). Cloud `t` is assembled when a step
/// asks for it, equal to [`TrainScan::fused`] of the [`crate::distill::multi_scan`] it came from: the centre
/// scan's points, labels and order verbatim first at time offset 0, then the others. The fused clouds of a
/// 2,500-scan training split would otherwise hold every centre scan a second time (about 8 GB).
pub struct FusedScans {
    centres: std::rc::Rc<Vec<TrainScan>>,
    others: Vec<TrainScan>,
}

impl FusedScans {
    /// `others[t]` must hold the other scans' points of centre scan `centres[t]`'s cloud.
    pub fn new(centres: std::rc::Rc<Vec<TrainScan>>, others: Vec<TrainScan>) -> Result<FusedScans, TrainError> {
        if centres.len() != others.len() {
            return Err(TrainError::Invalid(format!(
                "{} fused clouds for {} centre scans",
                others.len(),
                centres.len()
            )));
        }
        if let Some(t) = (0..others.len())
            .find(|&t| others[t].labels.scan != centres[t].labels.scan || centres[t].centre != centres[t].points.len())
        {
            return Err(TrainError::Invalid(format!(
                "fused cloud {t} does not belong to centre scan {t} (a single scan)"
            )));
        }
        Ok(FusedScans { centres, others })
    }

    /// Per centre scan, the points the teacher sees beside it: `(x, y, z, remission, time offset)`.
    pub fn other_points(&self) -> Vec<Vec<[f32; 5]>> {
        self.others
            .iter()
            .map(|o| o.points.iter().zip(&o.time).map(|(p, &t)| [p[0], p[1], p[2], p[3], t]).collect())
            .collect()
    }

    /// The single-scan set the clouds are centred on.
    pub fn centres(&self) -> &[TrainScan] {
        &self.centres
    }
}

impl ScanSet for FusedScans {
    fn len(&self) -> usize {
        self.others.len()
    }

    fn scan(&self, t: usize) -> std::borrow::Cow<'_, TrainScan> {
        let (c, o) = (&self.centres[t], &self.others[t]);
        let cat = |a: &[u8], b: &[u8]| [a, b].concat();
        let mut time = vec![0.0; c.points.len()];
        time.extend_from_slice(&o.time);
        std::borrow::Cow::Owned(TrainScan {
            // Collected straight into the shared buffer: one allocation and one copy per sample and step.
            points: c.points.iter().chain(o.points.iter()).copied().collect(),
            time,
            labels: TrainingLabels {
                scan: c.labels.scan,
                sparse: cat(&c.labels.sparse, &o.labels.sparse),
                weak: [c.labels.weak.as_slice(), o.labels.weak.as_slice()].concat(),
                propagated: cat(&c.labels.propagated, &o.labels.propagated),
            },
            centre: c.points.len(),
        })
    }
}

/// The training samples a trainer draws from, by index: scans held in memory, or clouds assembled when a step
/// asks for one (the teacher's fused clouds, [`crate::distill::FusedScans`], keep only the other scans' points
/// beside the centre scans they share with the student's set).
pub trait ScanSet {
    fn len(&self) -> usize;
    /// Sample `i` (`i < len()`).
    fn scan(&self, i: usize) -> std::borrow::Cow<'_, TrainScan>;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl ScanSet for [TrainScan] {
    fn len(&self) -> usize {
        <[TrainScan]>::len(self)
    }
    fn scan(&self, i: usize) -> std::borrow::Cow<'_, TrainScan> {
        std::borrow::Cow::Borrowed(&self[i])
    }
}

impl ScanSet for Vec<TrainScan> {
    fn len(&self) -> usize {
        Vec::len(self)
    }
    fn scan(&self, i: usize) -> std::borrow::Cow<'_, TrainScan> {
        std::borrow::Cow::Borrowed(&self[i])
    }
}

/// Per step: the total loss and each enabled term.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepLog {
    pub step: usize,
    pub loss: f64,
    pub sparse: f64,
    pub propagated: f64,
    pub weak: f64,
    pub proto: f64,
    #[serde(default)]
    pub distill: f64,
    #[serde(default)]
    pub lovasz: f64,
    pub points: usize,
}

/// The teacher of the distillation fine-tune (paper Sec. 3.6): a trained multi-scan model and, for every
/// student training scan (same order), the other scans' points around it in its frame, with their time
/// offsets (see [`crate::distill::multi_scan`]).
pub struct Teacher {
    pub model: Segmenter<PolarNet>,
    pub net: PolarNetConfig,
    pub others: Vec<Vec<[f32; 5]>>,
    /// Softening temperature T (supp. S.1: 4).
    pub temperature: f64,
}

impl Teacher {
    /// The teacher's log-probabilities at the kept points of every sample, in the student's row order.
    fn logits_at<S: ScanSet + ?Sized>(&self, samples: &[Sample], scans: &S) -> Result<Tensor, TrainError> {
        let dev = Device::Cpu;
        let mut clouds = Vec::with_capacity(samples.len());
        let mut rows = Vec::new();
        let mut off = 0u32;
        for s in samples {
            let scan = scans.scan(s.scan);
            let mut c: Vec<[f32; 5]> = s
                .keep
                .iter()
                .map(|&i| {
                    let p = scan.points[i];
                    [p[0], p[1], p[2], p[3], 0.0]
                })
                .collect();
            rows.extend(off..off + c.len() as u32);
            c.extend_from_slice(self.others.get(s.scan).map_or(&[][..], |v| v.as_slice()));
            off += c.len() as u32;
            clouds.push(c);
        }
        let refs: Vec<&[[f32; 5]]> = clouds.iter().map(|c| c.as_slice()).collect();
        let batch = self.net.batch(&refs, &dev)?;
        let lp = self.model.forward(&batch, false)?.log_probs.detach();
        let n = rows.len();
        Ok(lp.index_select(&Tensor::from_vec(rows, n, &dev)?, 0)?)
    }
}

/// The trained model and its training log.
pub struct Trained {
    pub model: Segmenter<PolarNet>,
    pub log: Vec<StepLog>,
    pub params: Params,
}

pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_path_buf(), source }
}

/// Build the network for `num_classes` under `cfg` (weights from `cfg.seed`).
pub fn build(
    cfg: &TrainConfig,
    num_classes: usize,
    device: &Device,
) -> Result<(Params, Segmenter<PolarNet>, Prototypes), TrainError> {
    let mut p = Params::new(cfg.seed, device.clone(), DType::F32);
    let backbone = PolarNet::new(&mut p, cfg.net.clone())?;
    let model = Segmenter::new(&mut p, backbone, num_classes, cfg.net.projection)?;
    let protos =
        Prototypes::new(p.normal_state((num_classes, cfg.net.projection))?, cfg.proto_momentum, cfg.proto_temperature);
    Ok((p, model, protos))
}

/// Per-class counts of a label type over all scans (class columns 0..C).
fn counts<S: ScanSet + ?Sized>(scans: &S, num_classes: usize, pick: impl Fn(&TrainingLabels, usize) -> u8) -> Vec<u64> {
    let mut c = vec![0u64; num_classes];
    for j in 0..scans.len() {
        let s = scans.scan(j);
        for i in 0..s.points.len() {
            let k = pick(&s.labels, i);
            if k > 0 {
                c[k as usize - 1] += 1;
            }
        }
    }
    c
}

/// One draw of the augmentation: rotation about z, mirror of y, scaling.
pub(crate) struct Transform {
    sin: f32,
    cos: f32,
    flip: bool,
    scale: f32,
}

impl Transform {
    pub(crate) fn draw(a: &Augment, rng: &mut ChaCha8Rng) -> Transform {
        let theta: f32 = if a.rotate { rng.random_range(0.0..std::f32::consts::TAU) } else { 0.0 };
        let flip = a.flip && rng.random_bool(0.5);
        let scale: f32 = if a.scale[1] > a.scale[0] { rng.random_range(a.scale[0]..a.scale[1]) } else { a.scale[0] };
        let (sin, cos) = theta.sin_cos();
        Transform { sin, cos, flip, scale }
    }

    /// The point moved, with its time channel appended.
    pub(crate) fn apply(&self, p: [f32; 4], time: f32) -> [f32; 5] {
        let (s, sn, cs) = (self.scale, self.sin, self.cos);
        let y = if self.flip { -p[1] } else { p[1] };
        [s * (cs * p[0] - sn * y), s * (sn * p[0] + cs * y), s * p[2], p[3], time]
    }
}

/// Points of one sample after subsampling and augmentation, with their labels.
struct Sample {
    /// Which training scan, and which of its points (sorted).
    scan: usize,
    keep: Vec<usize>,
    points: Vec<[f32; 5]>,
    sparse: Vec<u8>,
    propagated: Vec<u8>,
    weak: Vec<u32>,
}

/// `budget` of the points whose labels are `labels`, an equal share per label value present (unlabelled
/// points are one more group): groups smaller than their share keep every point, and what they leave is
/// shared by the larger ones, smallest first.
fn class_balanced(rng: &mut ChaCha8Rng, labels: &[u8], budget: usize) -> Vec<usize> {
    let mut groups: Vec<Vec<usize>> = vec![Vec::new(); 256];
    for (i, &l) in labels.iter().enumerate() {
        groups[l as usize].push(i);
    }
    let mut groups: Vec<Vec<usize>> = groups.into_iter().filter(|g| !g.is_empty()).collect();
    groups.sort_by_key(|g| (g.len(), g[0]));
    let mut left = budget;
    let mut keep = Vec::with_capacity(budget);
    let total = groups.len();
    for (k, g) in groups.iter().enumerate() {
        let share = left / (total - k);
        if g.len() <= share {
            keep.extend_from_slice(g);
            left -= g.len();
        } else {
            keep.extend(sample(rng, g.len(), share).into_iter().map(|j| g[j]));
            left -= share;
        }
    }
    keep
}

/// `count` random point indices of `scan`: uniform over its points, or, for a fused cloud and a
/// `centre_share`, that share of them from the centre scan and the rest from the other scans (each part
/// capped at what it holds). Without a share the draws are exactly those of a plain uniform sample.
fn uniform_pick(rng: &mut ChaCha8Rng, scan: &TrainScan, count: usize, centre_share: Option<f64>) -> Vec<usize> {
    let n = scan.points.len();
    match centre_share {
        Some(c) if scan.centre < n => {
            let others = n - scan.centre;
            let from_centre = ((c * count as f64).round() as usize).min(scan.centre);
            let from_others = (count - from_centre).min(others);
            let mut k = sample(rng, scan.centre, from_centre).into_vec();
            k.extend(sample(rng, others, from_others).into_iter().map(|j| scan.centre + j));
            k
        }
        _ => sample(rng, n, count).into_vec(),
    }
}

fn make_sample(index: usize, scan: &TrainScan, cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> Sample {
    let n = scan.points.len();
    let keep: Vec<usize> = if cfg.max_points > 0 && n > cfg.max_points {
        let sparse: Vec<usize> = (0..n).filter(|&i| scan.labels.sparse[i] != 0).collect();
        let mut k = if sparse.len() <= cfg.max_points / 2 {
            // Sparse labels are a tiny share (0.1%): keep them all, fill up with random points.
            let rest = cfg.max_points - sparse.len();
            let mut k = sparse;
            k.extend(
                uniform_pick(rng, scan, rest, cfg.centre_share).into_iter().filter(|&i| scan.labels.sparse[i] == 0),
            );
            k
        } else if cfg.sampling == Sampling::ClassBalanced {
            class_balanced(rng, &scan.labels.sparse, cfg.max_points)
        } else {
            // Dense labels (the 100% arm): a uniform subset.
            uniform_pick(rng, scan, cfg.max_points, cfg.centre_share)
        };
        k.sort_unstable();
        k.dedup();
        k
    } else {
        (0..n).collect()
    };
    let tf = Transform::draw(&cfg.augment, rng);
    let points = keep.iter().map(|&i| tf.apply(scan.points[i], scan.time_of(i))).collect();
    Sample {
        scan: index,
        points,
        sparse: keep.iter().map(|&i| scan.labels.sparse[i]).collect(),
        propagated: keep.iter().map(|&i| scan.labels.propagated[i]).collect(),
        weak: keep.iter().map(|&i| scan.labels.weak[i]).collect(),
        keep,
    }
}

/// The network, its optimiser, the prototypes and the loss weights: one training step at a time
/// ([`Trainer::step`]), so that the trainer loop and `bench train` run exactly the same step.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub num_classes: usize,
    pub params: Params,
    pub model: Segmenter<PolarNet>,
    pub protos: Prototypes,
    opt: Adam,
    w_sparse: Tensor,
    w_prop: Tensor,
    w_proto: Tensor,
    /// The scans a step draws from when some scans hold no label at all (random scans labels 0.1% of the
    /// scans, so drawing from every scan would leave nearly every step without a label); `None` when every
    /// scan holds one, and a step then draws from all of them exactly as before this list existed.
    labelled: Option<Vec<usize>>,
    device: Device,
}

/// The scans of `scans` that hold at least one sparse, propagated or weak label.
fn labelled_scans<S: ScanSet + ?Sized>(scans: &S) -> Vec<usize> {
    (0..scans.len())
        .filter(|&k| {
            let s = scans.scan(k);
            let l = &s.labels;
            l.sparse.iter().any(|&v| v > 0) || l.propagated.iter().any(|&v| v > 0) || l.weak.iter().any(|&v| v != 0)
        })
        .collect()
}

impl Trainer {
    /// A fresh network (weights from `cfg.seed`); the loss weights come from the label counts of `scans`.
    pub fn new<S: ScanSet + ?Sized>(
        scans: &S,
        num_classes: usize,
        cfg: &TrainConfig,
        device: &Device,
    ) -> Result<Trainer, TrainError> {
        let (params, model, protos) = build(cfg, num_classes, device)?;
        let w = |v: Vec<u64>| Tensor::new(class_weights(&v).as_slice(), device);
        let w_sparse = w(counts(scans, num_classes, |l, i| l.sparse[i]))?;
        let w_prop = w(counts(scans, num_classes, |l, i| l.propagated[i]))?;
        let w_proto =
            w(counts(scans, num_classes, |l, i| if l.sparse[i] != 0 { l.sparse[i] } else { l.propagated[i] }))?;
        let labelled = labelled_scans(scans);
        if labelled.is_empty() {
            return Err(TrainError::Invalid(format!("none of the {} training scans holds a label", scans.len())));
        }
        let labelled = (labelled.len() < scans.len()).then_some(labelled);
        let opt = Adam::new(
            params.trainable(),
            ParamsAdamW { lr: cfg.lr, weight_decay: cfg.weight_decay, ..Default::default() },
        )?;
        Ok(Trainer {
            cfg: cfg.clone(),
            num_classes,
            params,
            model,
            protos,
            opt,
            w_sparse,
            w_prop,
            w_proto,
            labelled,
            device: device.clone(),
        })
    }

    /// The learning rate of step `step` (see [`TrainConfig::lr_at`]).
    pub fn lr_at(&self, step: usize) -> f64 {
        self.cfg.lr_at(step)
    }

    /// The samples of step `step`: labelled scans drawn and subsampled by an RNG that depends only on (seed,
    /// step), so a resumed run draws the same batches.
    fn samples<S: ScanSet + ?Sized>(&self, step: usize, scans: &S) -> Vec<Sample> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed ^ 0x7EA1_5EED_0000);
        rng.set_stream(step as u64);
        let picks: Vec<usize> = (0..self.cfg.batch)
            .map(|_| match &self.labelled {
                None => rng.random_range(0..scans.len()),
                Some(l) => l[rng.random_range(0..l.len())],
            })
            .collect();
        picks.iter().map(|&k| make_sample(k, &scans.scan(k), &self.cfg, &mut rng)).collect()
    }

    /// One optimisation step: batch, forward, the enabled loss terms, backward, Adam, prototype update.
    pub fn step<S: ScanSet + ?Sized>(&mut self, step: usize, scans: &S) -> Result<StepLog, TrainError> {
        self.step_with(step, scans, None)
    }

    /// [`Trainer::step`] with the distillation term L_dis against `teacher` (paper Sec. 3.6): the teacher sees
    /// each sample's kept points, unaugmented, followed by the other scans around it, and its logits at the
    /// kept points are the targets of the student's.
    pub fn step_with<S: ScanSet + ?Sized>(
        &mut self,
        step: usize,
        scans: &S,
        teacher: Option<&Teacher>,
    ) -> Result<StepLog, TrainError> {
        let (cfg, dev, num_classes) = (&self.cfg, &self.device, self.num_classes);
        self.opt.set_learning_rate(self.lr_at(step));
        let samples = self.samples(step, scans);
        let clouds: Vec<&[[f32; 5]]> = samples.iter().map(|s| s.points.as_slice()).collect();
        let batch: Batch = cfg.net.batch(&clouds, dev)?;
        let (mut sp_i, mut sp_y, mut pr_i, mut pr_y, mut wk_i, mut wk_m, mut pt_i, mut pt_y) =
            (vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
        let mut off = 0u32;
        for s in &samples {
            for i in 0..s.points.len() {
                let g = off + i as u32;
                if s.sparse[i] > 0 {
                    sp_i.push(g);
                    sp_y.push(s.sparse[i] as u32 - 1);
                }
                if s.propagated[i] > 0 {
                    pr_i.push(g);
                    pr_y.push(s.propagated[i] as u32 - 1);
                }
                let lbl = if s.sparse[i] > 0 { s.sparse[i] } else { s.propagated[i] };
                if lbl > 0 {
                    pt_i.push(g);
                    pt_y.push(lbl as u32 - 1);
                }
                if s.weak[i] != 0 {
                    wk_i.push(g);
                    wk_m.extend((1..=num_classes).map(|k| ((s.weak[i] >> k) & 1) as f32));
                }
            }
            off += s.points.len() as u32;
        }
        let t = |v: &Vec<u32>| Tensor::from_vec(v.clone(), v.len(), dev);
        let out = self.model.forward(&batch, true)?;
        let mut total = out.log_probs.sum_all()?.affine(0.0, 0.0)?;
        let mut entry = StepLog { step, points: off as usize, ..Default::default() };
        if cfg.terms.sparse {
            let l = weighted_ce(&out.log_probs, &t(&sp_i)?, &t(&sp_y)?, &self.w_sparse)?;
            entry.sparse = l.to_scalar::<f32>()? as f64;
            total = (total + l)?;
        }
        if cfg.terms.lovasz {
            let l = lovasz_softmax(&out.log_probs, &t(&sp_i)?, &t(&sp_y)?)?;
            entry.lovasz = l.to_scalar::<f32>()? as f64;
            total = (total + l)?;
        }
        if cfg.terms.propagated {
            let l = weighted_ce(&out.log_probs, &t(&pr_i)?, &t(&pr_y)?, &self.w_prop)?;
            entry.propagated = l.to_scalar::<f32>()? as f64;
            total = (total + l)?;
        }
        if cfg.terms.weak && !wk_i.is_empty() {
            let mask = Tensor::from_vec(wk_m, (wk_i.len(), num_classes), dev)?;
            let l = weak_loss(&out.log_probs, &t(&wk_i)?, &mask)?;
            entry.weak = l.to_scalar::<f32>()? as f64;
            total = (total + l)?;
        }
        if cfg.terms.proto {
            let (idx, y) = (t(&pt_i)?, t(&pt_y)?);
            let l = self.protos.loss(&out.projection, &idx, &y, &self.w_proto)?;
            entry.proto = l.to_scalar::<f32>()? as f64;
            total = (total + l)?;
            self.protos.update(&out.projection, &idx, &y)?;
        }
        if let Some(t) = teacher {
            let u = t.logits_at(&samples, scans)?;
            let l = crate::distill::distill_loss(&out.log_probs, &u, t.temperature)?;
            entry.distill = l.to_scalar::<f32>()? as f64;
            total = (total + l)?;
        }
        entry.loss = total.to_scalar::<f32>()? as f64;
        if !entry.loss.is_finite() {
            return Err(TrainError::Invalid(format!("loss became {} at step {step}", entry.loss)));
        }
        self.opt.backward_step(&total)?;
        Ok(entry)
    }
}

/// Train on `scans` (labels fixed), checkpointing into `dir` and resuming from it when a checkpoint exists.
pub fn train<S: ScanSet + ?Sized>(
    scans: &S,
    num_classes: usize,
    cfg: &TrainConfig,
    dir: &Path,
    progress: &indicatif::ProgressBar,
) -> Result<Trained, TrainError> {
    train_until(scans, num_classes, cfg, dir, cfg.steps, progress)
}

/// [`train`], stopping after step `until` (at most `cfg.steps`) with a checkpoint, as an interrupted run
/// would; a later call resumes there. Resumption restores the weights, normalisation statistics, prototypes,
/// Adam's moments and update count, and the step (the position of every RNG stream: batches are drawn from
/// streams keyed by (seed, step)), so a resumed run is bit-identical with an uninterrupted one.
pub fn train_until<S: ScanSet + ?Sized>(
    scans: &S,
    num_classes: usize,
    cfg: &TrainConfig,
    dir: &Path,
    until: usize,
    progress: &indicatif::ProgressBar,
) -> Result<Trained, TrainError> {
    train_with(scans, num_classes, cfg, dir, until, &Start::default(), progress)
}

/// Where a training run starts and what it distils from.
#[derive(Default)]
pub struct Start<'a> {
    /// A finished run folder whose weights and prototypes a fresh run starts from (the distillation
    /// fine-tune starts from the student trained before it). Ignored when `dir` already holds a checkpoint.
    pub init: Option<&'a Path>,
    /// Adds L_dis against this teacher to every step.
    pub teacher: Option<&'a Teacher>,
}

/// [`train_until`] from a [`Start`].
pub fn train_with<S: ScanSet + ?Sized>(
    scans: &S,
    num_classes: usize,
    cfg: &TrainConfig,
    dir: &Path,
    until: usize,
    from: &Start<'_>,
    progress: &indicatif::ProgressBar,
) -> Result<Trained, TrainError> {
    if scans.is_empty() || cfg.batch == 0 || cfg.steps == 0 {
        return Err(TrainError::Invalid("training needs scans, a batch of at least 1 and at least one step".into()));
    }
    let dev = Device::Cpu;
    let mut tr = Trainer::new(scans, num_classes, cfg, &dev)?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut start = 0;
    let mut log = Vec::new();
    if let Some(st) =
        load_checkpoint(Resumable { params: &tr.params, protos: &mut tr.protos, opt: Some(&mut tr.opt) }, dir)?
    {
        start = st.step;
        log = st.log;
    } else if let Some(init) = from.init {
        if !init.join("metrics.json").is_file() {
            return Err(TrainError::Invalid(format!("{}: the run to start from has not finished", init.display())));
        }
        // The fine-tune starts from the other run's weights and prototypes with a fresh optimiser.
        if load_checkpoint(Resumable { params: &tr.params, protos: &mut tr.protos, opt: None }, init)?.is_none() {
            return Err(TrainError::Invalid(format!("{}: no checkpoint to start from", init.display())));
        }
    }
    progress.set_length(cfg.steps as u64);
    progress.set_position(start as u64);
    let t0 = std::time::Instant::now();
    let mut points_done = 0usize;
    let until = until.min(cfg.steps);
    for step in start..until {
        let entry = tr.step_with(step, scans, from.teacher)?;
        points_done += entry.points;
        progress.set_message(format!(
            "loss {:.3}, {:.0} points/s",
            entry.loss,
            points_done as f64 / t0.elapsed().as_secs_f64().max(1e-9)
        ));
        progress.inc(1);
        log.push(entry);
        if (step + 1) % cfg.checkpoint_every.max(1) == 0 || step + 1 == until {
            save_checkpoint(&tr.params, &tr.protos, &tr.opt, step + 1, &log, dir)?;
        }
    }
    Ok(Trained { model: tr.model, log, params: tr.params })
}

/// The network input of one single scan: every point, time channel 0, no augmentation.
fn scan_batch(cfg: &PolarNetConfig, points: &[[f32; 4]]) -> Result<crate::nn::model::Batch, TrainError> {
    let p5: Vec<[f32; 5]> = points.iter().map(|p| [p[0], p[1], p[2], p[3], 0.0]).collect();
    Ok(cfg.batch(&[&p5], &Device::Cpu)?)
}

/// Predicted training class (1-based) of every point of one scan (all points, no augmentation).
pub fn predict_points(
    model: &Segmenter<PolarNet>,
    cfg: &PolarNetConfig,
    points: &[[f32; 4]],
) -> Result<Vec<u8>, TrainError> {
    Ok(model.predict(&scan_batch(cfg, points)?)?)
}

/// `[n, C]` log-probabilities (row-major; column k - 1 = class k) of every point of one scan.
pub fn log_probs_points(
    model: &Segmenter<PolarNet>,
    cfg: &PolarNetConfig,
    points: &[[f32; 4]],
) -> Result<Vec<f32>, TrainError> {
    Ok(model.forward(&scan_batch(cfg, points)?, false)?.log_probs.flatten_all()?.to_vec1::<f32>()?)
}

/// Predictions for scans, accumulated into a confusion matrix against `truth`.
pub fn evaluate(
    model: &Segmenter<PolarNet>,
    cfg: &PolarNetConfig,
    scans: &[(Vec<[f32; 4]>, Vec<u8>)],
    num_classes: usize,
) -> Result<Confusion, TrainError> {
    let mut conf = Confusion::new(num_classes);
    for (pts, truth) in scans {
        conf.add(&predict_points(model, cfg, pts)?, truth);
    }
    Ok(conf)
}

/// The trained model of a finished run folder: the training config from its resolved `config.json`
/// (`config.train`) and the weights of its final checkpoint. A run without `metrics.json` is unfinished and
/// refused, since its checkpoint is an intermediate one.
pub fn load_run(dir: &Path, num_classes: usize) -> Result<(TrainConfig, Segmenter<PolarNet>), TrainError> {
    let cfg_path = dir.join("config.json");
    let text = std::fs::read_to_string(&cfg_path).map_err(io(&cfg_path))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| TrainError::Invalid(format!("{}: {e}", cfg_path.display())))?;
    let train = v.pointer("/config/train").ok_or_else(|| {
        TrainError::Invalid(format!(
            "{}: no `config.train`; is this the run folder of a trained row?",
            cfg_path.display()
        ))
    })?;
    let cfg: TrainConfig = serde_json::from_value(train.clone())
        .map_err(|e| TrainError::Invalid(format!("{}: config.train: {e}", cfg_path.display())))?;
    if !dir.join("metrics.json").is_file() {
        return Err(TrainError::Invalid(format!(
            "{}: the run has not finished (no metrics.json); resume it first",
            dir.display()
        )));
    }
    let ckpt = dir.join("checkpoint.safetensors");
    if !ckpt.is_file() {
        return Err(TrainError::Invalid(format!("{}: no checkpoint", ckpt.display())));
    }
    /// Classes of the checkpoint's classifier: the length of `classifier.bias` in the safetensors header (an
    /// 8-byte little-endian length, then JSON), read without loading any tensor.
    fn trained_classes(ckpt: &Path) -> Result<Option<usize>, TrainError> {
        use std::io::Read as _;
        // A header is a few kilobytes of JSON; anything near this is not a checkpoint of ours.
        const MAX_HEADER: u64 = 16 << 20;
        let bad = |m: String| TrainError::Invalid(format!("{}: {m}", ckpt.display()));
        let mut f = std::fs::File::open(ckpt).map_err(io(ckpt))?;
        let mut len = [0u8; 8];
        f.read_exact(&mut len).map_err(|e| bad(format!("no safetensors header: {e}")))?;
        let len = u64::from_le_bytes(len);
        if len > MAX_HEADER {
            return Err(bad(format!("safetensors header of {len} bytes; not a checkpoint")));
        }
        let mut header = Vec::with_capacity(len as usize);
        f.take(len).read_to_end(&mut header).map_err(io(ckpt))?;
        let v: serde_json::Value =
            serde_json::from_slice(&header).map_err(|e| bad(format!("safetensors header: {e}")))?;
        Ok(v.pointer("/classifier.bias/shape/0").and_then(|n| n.as_u64()).map(|n| n as usize))
    }
    let space_of = |n: usize| {
        crate::LabelSpace::with_classes(n).map_or_else(|| "no known label space".to_string(), |s| format!("{s:?}"))
    };
    if let Some(trained) = trained_classes(&ckpt)? {
        if trained != num_classes {
            return Err(TrainError::Invalid(format!(
                "run {} was trained for {trained} classes (label space {}), the dataset has {num_classes} (label space {}); predict a dataset of the run's label space",
                dir.display(),
                space_of(trained),
                space_of(num_classes)
            )));
        }
    }
    let (mut params, model, _) = build(&cfg, num_classes, &Device::Cpu)?;
    params.varmap.load(&ckpt).map_err(|e| TrainError::Invalid(format!("{}: {e}", ckpt.display())))?;
    Ok((cfg, model))
}

/// The multi-scan teacher settings a run folder was trained with (`config.teacher` of its `config.json`), or
/// `None` for a single-scan run. A teacher's model expects each scan fused with its neighbours: fed one scan
/// alone it sees an input it never trained on.
pub fn run_teacher(dir: &Path) -> Result<Option<crate::distill::TeacherConfig>, TrainError> {
    let cfg_path = dir.join("config.json");
    let text = std::fs::read_to_string(&cfg_path).map_err(io(&cfg_path))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| TrainError::Invalid(format!("{}: {e}", cfg_path.display())))?;
    match v.pointer("/config/teacher") {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(t) => serde_json::from_value(t.clone())
            .map(Some)
            .map_err(|e| TrainError::Invalid(format!("{}: config.teacher: {e}", cfg_path.display()))),
    }
}

/// What the model sees of each predicted scan.
#[derive(Clone, Copy, Debug)]
pub enum Inference<'a> {
    /// The scan alone, time channel 0: how a single-scan model is trained and scored.
    SingleScan,
    /// The scan fused with its neighbours as a multi-scan teacher is trained and scored
    /// ([`crate::distill::multi_scan`]); only the scan's own points are predicted.
    MultiScan(&'a crate::distill::TeacherConfig),
}

/// Write the model's predictions for every `every`-th scan of `sequences` (scans 0, k, 2k, ...; 1 writes
/// all, the benchmark's protocol) in the benchmark's submission layout: for the SemanticKITTI layout
/// `out/sequences/NN/predictions/XXXXXX.label`, one u32 per point holding the raw label id (the inverse
/// learning map of the predicted class); for the nuScenes devkit layout
/// `out/lidarseg/<eval_set>/<token>_lidarseg.bin`, one u8 class (1..=16) per point, every point predicted
/// (the caller writes `submission.json`, [`crate::dataset::nuscenes::write_submission_meta`]). Returns the
/// number of scans written.
pub fn write_predictions(
    ds: &crate::dataset::Dataset,
    model: &Segmenter<PolarNet>,
    cfg: &PolarNetConfig,
    input: Inference,
    sequences: &[String],
    every: std::num::NonZeroUsize,
    out: &Path,
    progress: &indicatif::ProgressBar,
) -> Result<usize, TrainError> {
    let space = ds.info.label_space;
    // The nuScenes devkit layout's submission names the eval set its scenes make up.
    let eval_set = match &ds.layout {
        crate::dataset::Layout::Nuscenes(index) => Some(index.eval_set(sequences).ok_or_else(|| {
            TrainError::Invalid(format!(
                "{}: scenes [{}] are not all of one eval set (train, val or test): one submission holds one",
                ds.root.display(),
                sequences.join(", ")
            ))
        })?),
        crate::dataset::Layout::Kitti => None,
    };
    let mut written = 0;
    for id in sequences {
        let seq = ds.sequence(id)?;
        let dir = out.join("sequences").join(id).join("predictions");
        if eval_set.is_none() {
            std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        }
        let scored: Vec<usize> = (0..seq.len()).step_by(every.get()).collect();
        progress.inc_length(scored.len() as u64);
        // The scans a teacher fuses, read once each and dropped once no later scored scan needs them.
        let mut held: BTreeMap<usize, Vec<[f32; 4]>> = BTreeMap::new();
        for &i in &scored {
            let pred = match input {
                Inference::SingleScan => predict_points(model, cfg, &seq.read_scan(i)?.points)?,
                Inference::MultiScan(tcfg) => {
                    let need = crate::distill::neighbours(&seq.times, i, tcfg);
                    let first = need.iter().copied().min().unwrap_or(i);
                    held.retain(|&k, _| k >= first);
                    for &k in &need {
                        if let std::collections::btree_map::Entry::Vacant(e) = held.entry(k) {
                            e.insert(seq.read_scan(k)?.points);
                        }
                    }
                    let m = crate::distill::multi_scan(
                        &seq.poses,
                        &seq.times,
                        i,
                        |k| crate::distill::ScanRef { points: &held[&k], labels: None },
                        tcfg,
                    );
                    let mut p = model.predict(&cfg.batch(&[&m.points], &Device::Cpu)?)?;
                    p.truncate(m.center);
                    p
                }
            };
            // A submission holds a class for every point of the scan, those the grid clamps included.
            let n = seq.scan_len(i)?;
            if pred.len() != n {
                return Err(TrainError::Invalid(format!(
                    "sequence {id} scan {i}: {} predictions for {n} points",
                    pred.len()
                )));
            }
            if let Some(set) = eval_set {
                let path = crate::dataset::nuscenes::submission_scan_path(out, set, &seq.tokens[i]);
                crate::dataset::nuscenes::write_submission_scan(&path, &pred)?;
            } else {
                let raw: Vec<u32> = pred.iter().map(|&k| space.learning_map_inv(k) as u32).collect();
                let path = dir.join(format!("{}.label", seq.scan_name(i)));
                crate::dataset::kitti::write_labels(&path, &raw)?;
            }
            written += 1;
            progress.inc(1);
        }
    }
    Ok(written)
}

#[cfg(test)]
mod recipe_tests {
    use super::*;

    #[test]
    fn the_step_schedule_drops_once_at_its_share() {
        let cfg = TrainConfig { steps: 10, lr: 1e-3, lr_final: 1e-4, decay_at: 0.7, ..Default::default() };
        let lr: Vec<f64> = (0..10).map(|s| cfg.lr_at(s)).collect();
        assert_eq!(lr[..7], [1e-3; 7]);
        assert_eq!(lr[7..], [1e-4; 3]);
    }

    #[test]
    fn the_cosine_schedule_warms_up_peaks_and_ends_at_its_floor() {
        let cfg = TrainConfig {
            steps: 101,
            lr: 1e-2,
            lr_final: 1e-4,
            schedule: Schedule::Cosine { warmup: 0.1 },
            ..Default::default()
        };
        // 10 warm-up steps rise linearly to the peak at step 9.
        assert!((cfg.lr_at(0) - (1e-4 + (1e-2 - 1e-4) * 0.1)).abs() < 1e-15);
        assert!((cfg.lr_at(9) - 1e-2).abs() < 1e-15);
        assert!((1..10).all(|s| cfg.lr_at(s) > cfg.lr_at(s - 1)));
        // Then a half cosine: the peak at step 10, half way at step 55, the floor at the last step.
        assert!((cfg.lr_at(10) - 1e-2).abs() < 1e-15);
        assert!((cfg.lr_at(55) - (1e-4 + 1e-2) / 2.0).abs() < 1e-12);
        assert!((cfg.lr_at(100) - 1e-4).abs() < 1e-15);
        assert!((11..101).all(|s| cfg.lr_at(s) < cfg.lr_at(s - 1)));
    }

    #[test]
    fn recipe_options_at_their_defaults_leave_the_config_as_it_was_serialised() {
        // Run keys hash the serialised config: the options must not appear until a file sets them.
        let v = serde_json::to_value(TrainConfig::default()).unwrap();
        for key in ["schedule", "weight_decay", "sampling"] {
            assert!(v.get(key).is_none(), "{key} is serialised at its default");
        }
        assert!(v["terms"].get("lovasz").is_none());
        let set = TrainConfig {
            schedule: Schedule::Cosine { warmup: 0.05 },
            weight_decay: 0.01,
            sampling: Sampling::ClassBalanced,
            ..Default::default()
        };
        let v = serde_json::to_value(&set).unwrap();
        assert_eq!(v["schedule"], serde_json::json!({ "kind": "cosine", "warmup": 0.05 }));
        assert_eq!(v["sampling"], "class-balanced");
        let back: TrainConfig = serde_json::from_value(v).unwrap();
        assert_eq!(back, set);
    }

    #[test]
    fn a_recipe_reads_as_its_settings() {
        assert_eq!(
            TrainConfig::default().recipe_summary(),
            "Adam, lr 1e-3 stepped to 1e-4 after 70% of the steps; weighted cross-entropy; batch 2, 40000 points per scan drawn uniformly"
        );
        let mut cfg = TrainConfig {
            lr: 1e-2,
            lr_final: 1e-5,
            schedule: Schedule::Cosine { warmup: 0.05 },
            weight_decay: 0.01,
            ..Default::default()
        };
        cfg.terms.lovasz = true;
        cfg.sampling = Sampling::ClassBalanced;
        assert_eq!(
            cfg.recipe_summary(),
            "AdamW (weight decay 1e-2), one-cycle cosine: 5% linear warm-up to lr 1e-2, a half cosine down to 1e-5 at the last step; \
             weighted cross-entropy with Lovász-softmax; batch 2, 40000 points per scan, an equal share per class"
        );
        cfg.max_points = 0;
        assert!(cfg.recipe_summary().ends_with("batch 2, every point of each scan"));
    }

    #[test]
    fn bad_recipe_settings_are_named() {
        let cfg = TrainConfig {
            lr: 1e-3,
            lr_final: 1e-2,
            weight_decay: 1.5,
            schedule: Schedule::Cosine { warmup: 1.0 },
            ..Default::default()
        };
        let mut r = Ranges::new();
        cfg.check_ranges(&mut r);
        let keys: Vec<String> = r.violations.iter().map(|v| v.key.clone()).collect();
        for k in ["lr_final", "weight_decay", "schedule.warmup"] {
            assert!(keys.iter().any(|x| x == k), "{k} not reported: {keys:?}");
        }
    }

    #[test]
    fn a_centre_share_splits_a_fused_clouds_sample_between_its_scans() {
        use rand::SeedableRng;
        // A fused cloud: 1,000 points of the centre scan (time 0), then 3,000 of two other scans.
        let fused = |sparse: Vec<u8>| TrainScan {
            points: (0..4000).map(|i| [i as f32, 0.0, 0.0, 0.5]).collect(),
            time: (0..4000).map(|i| if i < 1000 { 0.0 } else { 0.5 }).collect(),
            labels: TrainingLabels { scan: 0, sparse, weak: vec![0; 4000], propagated: vec![0; 4000] },
            centre: 1000,
        };
        let from_centre = |scan: &TrainScan, cfg: &TrainConfig| {
            let s = make_sample(0, scan, cfg, &mut ChaCha8Rng::seed_from_u64(3));
            (s.keep.iter().filter(|&&i| i < 1000).count(), s.keep.len())
        };
        let dense = fused(vec![1; 4000]);
        let uniform = TrainConfig { max_points: 400, ..Default::default() };
        let split = TrainConfig { centre_share: Some(0.5), ..uniform.clone() };
        // Uniform over the cloud, the centre scan gets about its quarter; with the share, exactly half.
        let (c, n) = from_centre(&dense, &uniform);
        assert!(n == 400 && (70..130).contains(&c), "uniform: {c} of {n} from the centre");
        assert_eq!(from_centre(&dense, &split), (200, 400));
        // Sparse clicks are all kept, and the fill is split the same way (a click at point 5 and one at 2,500).
        let mut clicks = vec![0u8; 4000];
        clicks[5] = 3;
        clicks[2500] = 9;
        let sparse = fused(clicks);
        let s = make_sample(0, &sparse, &split, &mut ChaCha8Rng::seed_from_u64(3));
        assert!(s.keep.contains(&5) && s.keep.contains(&2500));
        let centre_fill = s.keep.iter().filter(|&&i| i < 1000 && i != 5).count();
        assert!((198..=200).contains(&centre_fill), "{centre_fill} of the 398 filled points from the centre");
        // A single scan is unaffected by the share: the same draws as without it.
        let single = TrainScan::new(dense.points.clone(), dense.labels.clone());
        let a = make_sample(0, &single, &uniform, &mut ChaCha8Rng::seed_from_u64(3)).keep;
        assert_eq!(a, make_sample(0, &single, &split, &mut ChaCha8Rng::seed_from_u64(3)).keep);
        // Absent, it is not serialised (run keys stand); out of (0, 1) or with class-balanced sampling, refused.
        assert!(serde_json::to_value(&uniform).unwrap().get("centre_share").is_none());
        for bad in [
            TrainConfig { centre_share: Some(1.0), ..Default::default() },
            TrainConfig { centre_share: Some(0.5), sampling: Sampling::ClassBalanced, ..Default::default() },
        ] {
            let mut r = Ranges::new();
            bad.check_ranges(&mut r);
            assert!(r.violations.iter().any(|v| v.key == "centre_share"), "{bad:?}");
        }
    }

    #[test]
    fn steps_draw_only_scans_that_hold_a_label() {
        use rand::SeedableRng;
        // Twenty scans of 50 points, labelled as random scans label them: every point of scans 3 and 17, none
        // of the others.
        let set = |labelled: &dyn Fn(usize) -> bool| -> Vec<TrainScan> {
            (0..20)
                .map(|k| {
                    let sparse = vec![if labelled(k) { 1 + (k % 3) as u8 } else { 0 }; 50];
                    let labels = TrainingLabels { scan: k, sparse, weak: vec![0; 50], propagated: vec![0; 50] };
                    TrainScan::new((0..50).map(|i| [i as f32, k as f32, 0.0, 0.5]).collect::<Vec<_>>(), labels)
                })
                .collect()
        };
        let cfg = TrainConfig { batch: 2, max_points: 20, ..Default::default() };
        let few = set(&|k| k == 3 || k == 17);
        let t = Trainer::new(&few, 3, &cfg, &Device::Cpu).unwrap();
        let drawn: Vec<usize> = (0..100).flat_map(|step| t.samples(step, &few)).map(|s| s.scan).collect();
        assert!(drawn.iter().all(|&k| k == 3 || k == 17), "{drawn:?}");
        assert!(drawn.contains(&3) && drawn.contains(&17), "both labelled scans are drawn: {drawn:?}");
        // Every scan labelled: the draws are those of a uniform pick over all scans, as before the filter
        // (the committed runs of such sets stand bit for bit).
        let all = set(&|_| true);
        let t = Trainer::new(&all, 3, &cfg, &Device::Cpu).unwrap();
        for step in [0usize, 1, 57] {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7EA1_5EED_0000);
            rng.set_stream(step as u64);
            let first = rng.random_range(0..all.len());
            assert_eq!(t.samples(step, &all)[0].scan, first, "step {step}");
        }
        // No label anywhere: refused, not 600 steps of nothing.
        let none = set(&|_| false);
        let e = Trainer::new(&none, 3, &cfg, &Device::Cpu).err().expect("refused");
        assert!(e.to_string().contains("none of the 20 training scans holds a label"), "{e}");
    }

    #[test]
    fn class_balanced_sampling_gives_every_class_an_equal_share() {
        // 9,000 road (1), 900 car (10), 60 person (30) and 40 unlabelled points; keep 3,000.
        let mut labels = vec![1u8; 9000];
        labels.extend([10u8; 900]);
        labels.extend([30u8; 60]);
        labels.extend([0u8; 40]);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let keep = class_balanced(&mut rng, &labels, 3000);
        assert_eq!(keep.len(), 3000);
        let count = |c: u8| keep.iter().filter(|&&i| labels[i] == c).count();
        // The two small groups keep all 100 points; car keeps all 900 (under its share of 1,450 of the 2,900
        // left), and road the 2,000 that remain.
        assert_eq!((count(0), count(30)), (40, 60));
        assert_eq!(count(10), 900);
        assert_eq!(count(1), 2000);
        let mut sorted = keep.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 3000, "a point kept twice");
    }
}

#[cfg(test)]
mod fused_tests {
    use super::*;
    use crate::distill::{multi_scan, ScanRef, TeacherConfig};
    use nalgebra::Matrix4;

    /// Five labelled scans 0.5 s apart, each translated 1 m further along x, with distinct points and labels.
    fn sequence() -> (Vec<Matrix4<f64>>, Vec<f64>, Vec<TrainScan>) {
        let poses = (0..5).map(|k| Matrix4::new_translation(&nalgebra::Vector3::new(k as f64, 0.0, 0.0))).collect();
        let times = (0..5).map(|k| k as f64 * 0.5).collect();
        let scans = (0..5)
            .map(|k| {
                let n = 20 + k;
                let points: Vec<[f32; 4]> =
                    (0..n).map(|i| [i as f32 * 0.7, k as f32 * 3.1, 0.5 * i as f32, 0.1 * k as f32]).collect();
                let labels = TrainingLabels {
                    scan: k,
                    sparse: (0..n).map(|i| (i % 3) as u8).collect(),
                    weak: (0..n).map(|i| (i as u32) << 1).collect(),
                    propagated: (0..n).map(|i| ((i + k) % 4) as u8).collect(),
                };
                TrainScan::new(points, labels)
            })
            .collect();
        (poses, times, scans)
    }

    #[test]
    fn a_lean_fused_cloud_is_the_fused_cloud() {
        let (poses, times, scans) = sequence();
        let cfg = TeacherConfig { half_window: 2, step_s: 0.5, other_points: 30, seed: 3 };
        let fuse = |t: usize| {
            multi_scan(
                &poses,
                &times,
                t,
                |k| ScanRef { points: &scans[k].points, labels: Some(&scans[k].labels) },
                &cfg,
            )
        };
        let others: Vec<TrainScan> = (0..5).map(|t| TrainScan::others_of(fuse(t), t)).collect();
        let lean = FusedScans::new(std::rc::Rc::new(scans.clone()), others).unwrap();
        assert_eq!(ScanSet::len(&lean), 5);
        for t in 0..5 {
            let want = TrainScan::fused(fuse(t), t);
            assert!(want.points.len() > scans[t].points.len(), "scan {t} has neighbours");
            assert_eq!(*lean.scan(t), want, "cloud {t}");
            // What the distillation teacher adds to the student's scan: the same points with their times.
            let extra: Vec<[f32; 5]> = (want.centre..want.points.len())
                .map(|i| {
                    let p = want.points[i];
                    [p[0], p[1], p[2], p[3], want.time[i]]
                })
                .collect();
            assert_eq!(lean.other_points()[t], extra);
        }
        // A trainer draws the same samples from either: the first step's loss is the same, bit for bit.
        let fused: Vec<TrainScan> = (0..5).map(|t| TrainScan::fused(fuse(t), t)).collect();
        let cfg = TrainConfig { steps: 1, batch: 2, max_points: 25, centre_share: Some(0.5), ..Default::default() };
        let dev = Device::Cpu;
        let a = Trainer::new(&fused, 19, &cfg, &dev).unwrap().step(0, &fused).unwrap();
        let b = Trainer::new(&lean, 19, &cfg, &dev).unwrap().step(0, &lean).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn clouds_that_do_not_match_their_centre_scans_are_refused() {
        let (poses, times, scans) = sequence();
        let cfg = TeacherConfig { half_window: 1, step_s: 0.5, other_points: 0, seed: 0 };
        let others: Vec<TrainScan> = (0..5)
            .map(|t| {
                TrainScan::others_of(
                    multi_scan(&poses, &times, t, |k| ScanRef { points: &scans[k].points, labels: None }, &cfg),
                    t,
                )
            })
            .collect();
        assert!(FusedScans::new(std::rc::Rc::new(scans[..4].to_vec()), others.clone()).is_err());
        let mut shuffled = others;
        shuffled.swap(1, 2);
        let e = FusedScans::new(std::rc::Rc::new(scans), shuffled).err().expect("refused");
        assert!(e.to_string().contains("fused cloud 1"), "{e}");
    }
}

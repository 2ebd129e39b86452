//! A labeling campaign (paper Sec. 3.3-3.4, supplement S.1): the training sequences of a dataset cut into
//! sub-sequences of t scans, each fused, pre-segmented and annotated by a policy, with the clicks optionally
//! corrupted by label noise (supplement S.6). Every sub-sequence is handed to a callback with everything
//! derived from it, so statistics (Tables 5, S2, S3) and training labels come from one code path.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::annotate::{self, Clicks, LessRule};
use crate::dataset::{DatasetError, Sequence};
use crate::fuse::{fuse_sequence, subsequences, FusedCloud};
use crate::presegment::{self, ground_classes, presegment, Components, PresegConfig, IGNORED};
use crate::settings::Checked;
use crate::LabelSpace;

/// How one dataset is pre-segmented and annotated. Every field has the paper's SemanticKITTI value as its
/// default; experiment files state the nuScenes ones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CampaignConfig {
    /// Scans fused per sub-sequence (SemanticKITTI 0.1%: 5, 0.01%: 100; nuScenes: 40).
    pub fused_scans: usize,
    pub preseg: PresegConfig,
    pub rule: LessRule,
    /// Share of the clicks changed to a random other class before weak and propagated labels are derived.
    pub noise: f64,
    pub seed: u64,
}

impl Default for CampaignConfig {
    fn default() -> Self {
        CampaignConfig {
            fused_scans: 5,
            preseg: PresegConfig::default(),
            rule: LessRule::default(),
            noise: 0.0,
            seed: 0,
        }
    }
}

impl Checked for CampaignConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        r.int("fused_scans", self.fused_scans, 1, 100_000, "scans per sub-sequence");
        r.within("preseg", |r| self.preseg.check_ranges(r));
        r.within("rule", |r| self.rule.check_ranges(r));
        r.share("noise", self.noise, false, true, "the share of clicks flipped");
    }
}

/// Everything derived from one sub-sequence.
pub struct Annotated {
    pub sequence: String,
    pub scans: Range<usize>,
    pub cloud: FusedCloud,
    /// The LESS components, or the policy's partition (grid cells, superpoints; `timings` zero and no ground
    /// components), or `None` for policies without components (random points, random scans).
    pub components: Option<Components>,
    pub clicks: Clicks,
    /// Clicks changed by label noise.
    pub flipped: usize,
    /// Ground components against the ground truth: (true positives, predicted, truly ground), over points of a
    /// known class.
    pub ground_counts: (u64, u64, u64),
}

/// Ground-truth class of every point; a cloud without labels cannot be annotated by the simulated annotator.
pub fn truth<'a>(cloud: &'a FusedCloud, seq: &Sequence) -> Result<&'a [u8], DatasetError> {
    cloud.labels.as_deref().ok_or_else(|| {
        DatasetError::mismatch(
            &seq.dir,
            "the simulated annotator needs ground-truth labels, and this sequence has none".to_string(),
        )
    })
}

/// Ground components vs the ground-truth ground classes: (tp, predicted, truth) over labelled points.
pub fn ground_counts(labels: &[u8], comp: &Components, space: LabelSpace) -> (u64, u64, u64) {
    let is_ground = |i: usize| {
        let c = comp.id[i];
        c != IGNORED && comp.is_ground_component[c as usize]
    };
    presegment::ground_counts(labels, is_ground, ground_classes(space))
}

/// Run the LESS policy over `seq`, sub-sequence by sub-sequence, calling `f` for each.
pub fn run_less<E: From<DatasetError>>(
    seq: &Sequence,
    space: LabelSpace,
    cfg: &CampaignConfig,
    progress: &indicatif::ProgressBar,
    f: impl FnMut(Annotated) -> Result<(), E>,
) -> Result<(), E> {
    let click = |_: usize, cloud: &FusedCloud, components: &Components, key: u64| -> Result<(Clicks, usize), E> {
        let labels = truth(cloud, seq)?;
        let mut clicks =
            annotate::label_components(labels, &components.id, components.len(), space.num_classes(), &cfg.rule, key);
        let flipped = annotate::flip_noise(&mut clicks, cfg.noise, space.num_classes(), key);
        Ok((clicks, flipped))
    };
    run_components(seq, space, cfg, progress, click, f)
}

/// The LESS campaign with a person's clicks (`dataset::clicks`) in place of the simulated annotator: the same
/// sub-sequences, fused clouds and components as [`run_less`] (each pre-segmentation seeded alike), the clicks
/// read from the log's `records` (`log` names it in errors). Needs no ground truth and adds no simulated
/// noise; where the sequence has labels, the ground components are measured against them as in
/// [`run_less`].
pub fn run_human<E: From<DatasetError>>(
    seq: &Sequence,
    space: LabelSpace,
    cfg: &CampaignConfig,
    records: &[crate::dataset::clicks::ClickRecord],
    log: &std::path::Path,
    progress: &indicatif::ProgressBar,
    f: impl FnMut(Annotated) -> Result<(), E>,
) -> Result<(), E> {
    let click = |j: usize, cloud: &FusedCloud, _: &Components, _: u64| -> Result<(Clicks, usize), E> {
        Ok((crate::dataset::clicks::clicks_for(records, &seq.id, j, cloud, space.num_classes(), log)?, 0))
    };
    run_components(seq, space, cfg, progress, click, f)
}

/// The LESS campaign's loop: each sub-sequence of `seq` fused and pre-segmented (one seed per campaign seed,
/// sequence and sub-sequence, stable when other sequences are added), clicked by `click` (given the
/// sub-sequence's index, cloud, components and seed; it returns the clicks and how many noise flipped), its
/// ground components measured where the sequence has labels, and handed to `f`.
fn run_components<E: From<DatasetError>>(
    seq: &Sequence,
    space: LabelSpace,
    cfg: &CampaignConfig,
    progress: &indicatif::ProgressBar,
    mut click: impl FnMut(usize, &FusedCloud, &Components, u64) -> Result<(Clicks, usize), E>,
    mut f: impl FnMut(Annotated) -> Result<(), E>,
) -> Result<(), E> {
    let parts = subsequences(seq.len(), cfg.fused_scans.max(1));
    progress.inc_length(parts.len() as u64);
    for (j, scans) in parts.into_iter().enumerate() {
        let (cloud, components, key) = prepare(seq, space, cfg, j, scans.clone())?;
        let (clicks, flipped) = click(j, &cloud, &components, key)?;
        let ground_counts = cloud.labels.as_deref().map_or((0, 0, 0), |l| ground_counts(l, &components, space));
        f(Annotated {
            sequence: seq.id.clone(),
            scans,
            cloud,
            components: Some(components),
            clicks,
            flipped,
            ground_counts,
        })?;
        progress.inc(1);
    }
    Ok(())
}

/// Sub-sequence `j` of `seq` (its `scans`) as the LESS campaign sees it: fused, and pre-segmented under its own
/// seed (returned, for the annotator's draws). The annotation tool shows a person exactly these components.
pub fn prepare(
    seq: &Sequence,
    space: LabelSpace,
    cfg: &CampaignConfig,
    j: usize,
    scans: Range<usize>,
) -> Result<(FusedCloud, Components, u64), DatasetError> {
    let cloud = fuse_sequence(seq, scans, space)?;
    let key = subsequence_seed(cfg.seed, &seq.id, j);
    let pcfg = PresegConfig { seed: key, ..cfg.preseg.clone() };
    let components = presegment(&cloud, &pcfg);
    Ok((cloud, components, key))
}

/// Seed of sub-sequence `j` of sequence `id` under a campaign seed.
pub fn subsequence_seed(seed: u64, id: &str, j: usize) -> u64 {
    use sha2::{Digest, Sha256};
    let d = Sha256::digest(format!("{seed}:{id}:{j}").as_bytes());
    u64::from_le_bytes(d[..8].try_into().expect("8 bytes"))
}

/// An annotation policy (paper Table 6). Baselines spend the clicks LESS spends on the same sub-sequence
/// (random scans: on the same training set), so that policies are compared at equal budgets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "policy", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Policy {
    /// LESS: pre-segmentation and the LESS rule.
    Less,
    /// Random points, spread over the scans of a sub-sequence in proportion to their points.
    RandomPoints,
    /// Every point of randomly drawn scans of the training set.
    RandomScans,
    /// Square xy cells of the fused cloud as components, labeled with the LESS rule; the cell side is chosen
    /// by bisection in [min_cell_m, max_cell_m] to spend the budget.
    UniformGrid {
        #[serde(default = "default_min_cell")]
        min_cell_m: f32,
        #[serde(default = "default_max_cell")]
        max_cell_m: f32,
    },
    /// Superpoints from local geometric features ([`crate::geometric`]), labeled with the LESS rule; the
    /// merge threshold is chosen by bisection to spend the budget.
    Geometric {
        #[serde(default)]
        config: crate::geometric::GeometricConfig,
    },
}

/// The uniform grid's default cell-side range for the budget bisection, metres.
pub fn default_min_cell() -> f32 {
    0.25
}
pub fn default_max_cell() -> f32 {
    30.0
}

impl Policy {
    pub fn name(&self) -> &'static str {
        match self {
            Policy::Less => "LESS",
            Policy::RandomPoints => "random points",
            Policy::RandomScans => "random scans",
            Policy::UniformGrid { .. } => "uniform grid partition",
            Policy::Geometric { .. } => "geometric partition",
        }
    }
}

/// Bisection steps for partition granularity (a factor 2^-16 of the search interval).
const BISECTION_STEPS: usize = 16;

/// Clicks LESS spends on each sub-sequence of `seq` (the budgets the baselines must match).
pub fn less_budgets(seq: &Sequence, space: LabelSpace, cfg: &CampaignConfig) -> Result<Vec<usize>, DatasetError> {
    let mut out = Vec::new();
    let bar = indicatif::ProgressBar::hidden();
    run_less::<DatasetError>(seq, space, cfg, &bar, |a| {
        out.push(a.clicks.len());
        Ok(())
    })?;
    Ok(out)
}

/// Points of every scan of `seq`, from the file sizes (no scan is read).
pub fn scan_sizes(seq: &Sequence) -> Result<Vec<usize>, DatasetError> {
    (0..seq.len()).map(|i| seq.scan_len(i)).collect()
}

/// Scans of the whole training set drawn by the random-scans policy: (sequence, scan, points to label).
pub fn random_scan_plan(
    seqs: &[Sequence],
    budget: usize,
    seed: u64,
) -> Result<Vec<(String, usize, usize)>, DatasetError> {
    let mut index = Vec::new();
    let mut sizes = Vec::new();
    for s in seqs {
        for (i, n) in scan_sizes(s)?.into_iter().enumerate() {
            index.push((s.id.clone(), i));
            sizes.push(n);
        }
    }
    Ok(annotate::random_scans(&sizes, budget, seed)
        .into_iter()
        .map(|(k, take)| (index[k].0.clone(), index[k].1, take))
        .collect())
}

/// The clicks a baseline may spend on one sequence.
#[derive(Clone, Copy, Debug)]
pub struct Budget<'a> {
    /// LESS's clicks per sub-sequence ([`less_budgets`]).
    pub per_subsequence: &'a [usize],
    /// For random scans: the drawn scans of the training set ([`random_scan_plan`]).
    pub scan_plan: &'a [(String, usize, usize)],
}

/// Run `policy` over `seq` within `budget`, calling `f` for every sub-sequence.
pub fn run_policy<E: From<DatasetError>>(
    seq: &Sequence,
    space: LabelSpace,
    cfg: &CampaignConfig,
    policy: &Policy,
    budget: Budget<'_>,
    progress: &indicatif::ProgressBar,
    mut f: impl FnMut(Annotated) -> Result<(), E>,
) -> Result<(), E> {
    let (budgets, scan_plan) = (budget.per_subsequence, budget.scan_plan);
    if *policy == Policy::Less {
        return run_less(seq, space, cfg, progress, f);
    }
    let parts = subsequences(seq.len(), cfg.fused_scans.max(1));
    if budgets.len() != parts.len() && *policy != Policy::RandomScans {
        return Err(DatasetError::mismatch(
            &seq.dir,
            format!("{} budgets for {} sub-sequences", budgets.len(), parts.len()),
        )
        .into());
    }
    progress.inc_length(parts.len() as u64);
    let nc = space.num_classes();
    for (j, scans) in parts.into_iter().enumerate() {
        let cloud = fuse_sequence(seq, scans.clone(), space)?;
        let labels = truth(&cloud, seq)?;
        let key = subsequence_seed(cfg.seed, &seq.id, j);
        let (mut clicks, components) = match policy {
            Policy::Less => unreachable!("handled above"),
            Policy::RandomPoints => (annotate::random_points(labels, &cloud.scan_offsets, budgets[j], key), None),
            Policy::RandomScans => {
                let mut pairs = Clicks::default();
                for (k, &sid) in cloud.scan_ids.iter().enumerate() {
                    for (s, i, take) in scan_plan {
                        if *s == seq.id && *i == sid {
                            let c = annotate::scan_clicks(labels, cloud.scan_slice(k), *take, key, k as u64);
                            pairs.point.extend(c.point);
                            pairs.class.extend(c.class);
                        }
                    }
                }
                (pairs, None)
            }
            Policy::UniformGrid { min_cell_m, max_cell_m } => {
                let (c, _, ids, n) = annotate::matched_partition_clicks(
                    labels,
                    nc,
                    &cfg.rule,
                    budgets[j],
                    (*min_cell_m, *max_cell_m),
                    BISECTION_STEPS,
                    key,
                    |x| annotate::grid_partition(&cloud.xyz, x),
                );
                (c, Some(partition_components(ids, n)))
            }
            Policy::Geometric { config } => {
                let (_, graph) = crate::geometric::features_and_graph(&cloud.xyz, config);
                let (c, _, ids, n) = annotate::matched_partition_clicks(
                    labels,
                    nc,
                    &cfg.rule,
                    budgets[j],
                    graph.lambda_range(),
                    BISECTION_STEPS,
                    key,
                    |x| graph.partition(x),
                );
                (c, Some(partition_components(ids, n)))
            }
        };
        let flipped = annotate::flip_noise(&mut clicks, cfg.noise, nc, key);
        f(Annotated { sequence: seq.id.clone(), scans, cloud, components, clicks, flipped, ground_counts: (0, 0, 0) })?;
        progress.inc(1);
    }
    Ok(())
}

/// Run a policy that chooses its clicks itself (active labeling: a trained model picks the points) over
/// `seq`, `budgets[j]` clicks on sub-sequence `j`: `select(cloud, truth, budget, key)` returns the clicks of
/// one fused sub-sequence, then label noise is applied as for every policy. No components, so no weak or
/// propagated labels follow.
pub fn run_selected<E: From<DatasetError>>(
    seq: &Sequence,
    space: LabelSpace,
    cfg: &CampaignConfig,
    budgets: &[usize],
    progress: &indicatif::ProgressBar,
    mut select: impl FnMut(&FusedCloud, &[u8], usize, u64) -> Result<Clicks, E>,
    mut f: impl FnMut(Annotated) -> Result<(), E>,
) -> Result<(), E> {
    let parts = subsequences(seq.len(), cfg.fused_scans.max(1));
    if budgets.len() != parts.len() {
        return Err(DatasetError::mismatch(
            &seq.dir,
            format!("{} budgets for {} sub-sequences", budgets.len(), parts.len()),
        )
        .into());
    }
    progress.inc_length(parts.len() as u64);
    for (j, scans) in parts.into_iter().enumerate() {
        let cloud = fuse_sequence(seq, scans.clone(), space)?;
        let labels = truth(&cloud, seq)?;
        let key = subsequence_seed(cfg.seed, &seq.id, j);
        let mut clicks = select(&cloud, labels, budgets[j], key)?;
        let flipped = annotate::flip_noise(&mut clicks, cfg.noise, space.num_classes(), key);
        f(Annotated {
            sequence: seq.id.clone(),
            scans,
            cloud,
            components: None,
            clicks,
            flipped,
            ground_counts: (0, 0, 0),
        })?;
        progress.inc(1);
    }
    Ok(())
}

/// A policy's partition as [`Components`] (no ground cells, no timings).
fn partition_components(id: Vec<u32>, n: usize) -> Components {
    let mut sizes = vec![0u32; n];
    for &c in &id {
        if c != IGNORED {
            sizes[c as usize] += 1;
        }
    }
    Components { id, is_ground_component: vec![false; n], sizes, timings: Default::default() }
}

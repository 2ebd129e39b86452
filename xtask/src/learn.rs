//! The training targets' common runner (Fig. 2, Table 4): label the training sequences once per label
//! source, train one network per row of the experiment file in its own run folder (checkpoints inside, so an
//! interrupted training resumes; a finished row is never retrained), and score it on the validation sequences.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use less_core::campaign::{random_scan_plan, run_less, run_policy, scan_sizes, Budget, CampaignConfig};
use less_core::classes::semantic;
use less_core::dataset::{Dataset, DatasetError, Sequence};
use less_core::eval::Scores;
use less_core::experiment::{Experiment, LabelSource, RowSpec};
use less_core::labels::{derive, TrainingLabels};
use less_core::runs::RunStore;
use less_core::train::{evaluate, train, LabelBudget, Learning, TrainConfig, TrainScan};
use serde::{Deserialize, Serialize};

use crate::data::Resolved;
use crate::{progress, Ctx};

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
}

impl RowMetrics {
    pub fn sparse_share(&self) -> f64 {
        self.sparse_points as f64 / self.training_points.max(1) as f64
    }
}

/// A row's identity in the run store: everything its numbers depend on.
#[derive(Serialize)]
pub struct RowKey<'a> {
    pub dataset: &'a str,
    pub identity: &'a str,
    pub labels: LabelSource,
    pub budget: LabelBudget,
    pub campaign: &'a CampaignConfig,
    pub train: &'a TrainConfig,
}

/// The run store's target name for trained rows (shared by every training target, so the same row declared
/// by two experiment files is trained once).
pub const RUN_TARGET: &str = "train";

/// Training scans per label source, labelled once per invocation.
#[derive(Default)]
pub struct LabelCache {
    scans: HashMap<(LabelSource, String), std::rc::Rc<Vec<TrainScan>>>,
    /// Clicks LESS spent per training sequence and sub-sequence (the `less-clicks` budget).
    less_clicks: Option<Vec<Vec<usize>>>,
}

fn truth_of(seq: &Sequence, i: usize, lut: &[u8]) -> Result<(Vec<[f32; 4]>, Vec<u8>), DatasetError> {
    let s = seq.read_scan(i)?;
    let t = s.labels.as_deref().unwrap_or(&[]).iter().map(|&w| lut[semantic(w) as usize]).collect();
    Ok((s.points, t))
}

/// The training and validation sequences of a dataset.
pub struct Splits {
    pub ds: Dataset,
    pub train: Vec<Sequence>,
    pub val: Vec<Sequence>,
}

pub fn splits(r: &Resolved) -> Result<Splits> {
    let ds = Dataset::open(&r.root).with_context(|| format!("opening {}", r.name))?;
    let present = ds.sequence_ids();
    let pick = |ids: &[String]| -> Result<Vec<Sequence>> {
        ids.iter().filter(|s| present.contains(s)).map(|id| Ok(ds.sequence(id)?)).collect()
    };
    let (train, val) = (pick(&ds.info.train)?, pick(&ds.info.val)?);
    if train.is_empty() || val.is_empty() {
        bail!("{}: needs training and validation sequences", r.name);
    }
    Ok(Splits { ds, train, val })
}

impl LabelCache {
    /// LESS labels of every training scan, and the clicks LESS spent per sub-sequence.
    fn less(&mut self, sp: &Splits, cfg: &CampaignConfig) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (LabelSource::Less, String::new());
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let space = sp.ds.info.label_space;
        let pb = progress(0, "labelling (LESS)");
        let mut out = Vec::new();
        let mut clicks = Vec::new();
        for seq in &sp.train {
            let mut per_seq = Vec::new();
            run_less::<anyhow::Error>(seq, space, cfg, &pb, |a| {
                per_seq.push(a.clicks.len());
                let comp = a.components.as_ref().map(|c| (c.id.as_slice(), c.len()));
                for l in derive(&a.cloud, comp, &a.clicks) {
                    let points = seq.read_scan(l.scan)?.points;
                    out.push(TrainScan::new(points, l));
                }
                pb.inc(1);
                Ok(())
            })?;
            clicks.push(per_seq);
        }
        pb.finish_and_clear();
        self.less_clicks = Some(clicks);
        let rc = std::rc::Rc::new(out);
        self.scans.insert(key, rc.clone());
        Ok(rc)
    }

    /// The training scans with the labels of `source` under `budget`.
    pub fn get(&mut self, sp: &Splits, source: LabelSource, budget: LabelBudget, cfg: &CampaignConfig) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (source, format!("{budget:?}"));
        if source == LabelSource::Less {
            return self.less(sp, cfg);
        }
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let space = sp.ds.info.label_space;
        let lut = space.lut();
        let total_scans: usize = sp.train.iter().map(|s| s.len()).sum();
        let pb = progress(total_scans as u64, &format!("labelling ({source:?})"));
        let mut out = Vec::new();
        match source.policy() {
            None => {
                for seq in &sp.train {
                    for i in 0..seq.len() {
                        let (points, t) = truth_of(seq, i, &lut)?;
                        let n = t.len();
                        out.push(TrainScan::new(points, TrainingLabels { scan: i, sparse: t, weak: vec![0; n], propagated: vec![0; n] }));
                        pb.inc(1);
                    }
                }
            }
            Some(policy) => {
                let sizes: Vec<Vec<usize>> = sp.train.iter().map(scan_sizes).collect::<Result<_, _>>()?;
                let budgets: Vec<Vec<usize>> = match budget {
                    LabelBudget::Share(share) => sp
                        .train
                        .iter()
                        .zip(&sizes)
                        .map(|(seq, sizes)| {
                            less_core::fuse::subsequences(seq.len(), cfg.fused_scans)
                                .into_iter()
                                .map(|r| (share * sizes[r].iter().sum::<usize>() as f64).round() as usize)
                                .collect()
                        })
                        .collect(),
                    LabelBudget::LessClicks => {
                        if self.less_clicks.is_none() {
                            self.less(sp, cfg)?;
                        }
                        self.less_clicks.clone().expect("set by less()")
                    }
                };
                let total: usize = budgets.iter().flatten().sum();
                let plan = random_scan_plan(&sp.train, total, cfg.seed)?;
                for ((seq, _), budgets) in sp.train.iter().zip(&sizes).zip(&budgets) {
                    let budget = Budget { per_subsequence: budgets, scan_plan: &plan };
                    run_policy::<anyhow::Error>(seq, space, cfg, &policy, budget, &indicatif::ProgressBar::hidden(), |a| {
                        for l in derive(&a.cloud, None, &a.clicks) {
                            let points = seq.read_scan(l.scan)?.points;
                            out.push(TrainScan::new(points, l));
                            pb.inc(1);
                        }
                        Ok(())
                    })?;
                }
            }
        }
        pb.finish_and_clear();
        let rc = std::rc::Rc::new(out);
        self.scans.insert(key, rc.clone());
        Ok(rc)
    }
}

/// The validation scans with their ground truth (training ids).
fn validation(sp: &Splits) -> Result<Vec<(Vec<[f32; 4]>, Vec<u8>)>> {
    let lut = sp.ds.info.label_space.lut();
    let mut val = Vec::new();
    for seq in &sp.val {
        for i in 0..seq.len() {
            val.push(truth_of(seq, i, &lut)?);
        }
    }
    Ok(val)
}

/// Train and score one row (reusing its finished run when there is one).
pub fn run_row(ctx: &Ctx, r: &Resolved, sp: &Splits, exp: &Experiment, path: &Path, row: &RowSpec, cache: &mut LabelCache) -> Result<RowMetrics> {
    let learning: Learning = exp.row_learning(path, row)?;
    let mut tcfg = learning.train.clone();
    tcfg.steps = learning.steps_for(ctx.profile);
    let campaign = r.campaign.clone().unwrap_or_default();
    let key = RowKey { dataset: &r.name, identity: &r.identity, labels: row.labels, budget: learning.budget, campaign: &campaign, train: &tcfg };
    let store = RunStore::new(ctx.out.join("runs"));
    let outcome = store.get_or_run(RUN_TARGET, &key, tcfg.seed, |dir| -> Result<RowMetrics> {
        let scans = cache.get(sp, row.labels, learning.budget, &campaign)?;
        let count = |f: &dyn Fn(&TrainingLabels, usize) -> bool| -> u64 {
            scans.iter().map(|s| (0..s.points.len()).filter(|&i| f(&s.labels, i)).count() as u64).sum()
        };
        let sparse_points = count(&|l, i| l.sparse[i] > 0);
        let propagated_points = count(&|l, i| l.propagated[i] > 0);
        let weak_points = count(&|l, i| l.weak[i] != 0);
        let training_points: u64 = scans.iter().map(|s| s.points.len() as u64).sum();
        let space = sp.ds.info.label_space;
        let pb = progress(0, &format!("training `{}`", row.name));
        let trained = train(&scans, space.num_classes(), &tcfg, dir, &pb)?;
        pb.finish_and_clear();
        let scores = evaluate(&trained.model, &tcfg.net, &validation(sp)?, space.num_classes())?.scores();
        let tail = trained.log.iter().rev().take(20).map(|l| l.loss).sum::<f64>() / trained.log.len().clamp(1, 20) as f64;
        Ok(RowMetrics { scores, sparse_points, propagated_points, weak_points, training_points, final_loss: tail, steps: tcfg.steps })
    })?;
    if outcome.reused {
        eprintln!("{}: row `{}`: reusing run {}", exp.target, row.name, outcome.key);
    }
    Ok(outcome.metrics)
}

/// Every row of a training experiment, in file order.
pub fn run_rows(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path) -> Result<Vec<RowMetrics>> {
    if exp.rows.is_empty() {
        bail!("{}: a training target needs [[rows]]", path.display());
    }
    let sp = splits(r)?;
    let mut cache = LabelCache::default();
    exp.rows.iter().map(|row| run_row(ctx, r, &sp, exp, path, row, &mut cache)).collect()
}

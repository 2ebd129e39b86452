//! Training labels per label source, made once per process and shared by the rows that need them: dense
//! ground truth, LESS's labels (Sec. 3.2-3.4), the baseline policies under a budget (Table 6), active
//! selection from a pre-trained network, components chosen at random or by a model, and the multi-scan
//! clouds a teacher trains on (Sec. 3.6). Also the validation scans a row is scored on.

use std::collections::HashMap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Context, Result, RowData, RowEnv, RowError};
use crate::active::SelectionConfig;
use crate::annotate::Clicks;
use crate::campaign::{random_scan_plan, run_less, run_policy, run_selected, scan_sizes, Budget, CampaignConfig};
use crate::classes::semantic;
use crate::dataset::{DatasetError, Sequence};
use crate::distill::{multi_scan, ScanRef, TeacherConfig};
use crate::experiment::LabelSource;
use crate::inloop::{self, Choice, Part, ScoreConfig, Uncertainty};
use crate::labels::{derive, LabelQuality, TrainingLabels};
use crate::learning::LabelBudget;
use crate::nn::model::{PolarNet, PolarNetConfig, Segmenter};
use crate::train::{FusedScans, ScanSet, TrainScan};
use crate::LabelSpace;

/// The run-store name of an active selection's folder (`runs/<key>/selection-SEQ.json`, the clicks of each
/// sub-sequence before label noise); a cache of the selection, not a run: it holds no metrics.
const SELECTION_TARGET: &str = "active-selection";

/// Which components a LESS row under a `less-share` budget labels, as recorded in its run folder
/// (`selection.json`; a later model-in-the-loop round keeps them).
#[derive(Serialize, Deserialize)]
pub struct Selection {
    /// Clicks allowed: the share of LESS's clicks over the training set.
    pub budget: usize,
    pub clicks: usize,
    /// Clicks of the components kept from the model row's round.
    pub kept_clicks: usize,
    /// "random" or the model row's run key.
    pub chooser: String,
    /// Per sub-sequence of the training set (sequence by sequence), the labeled component ids.
    pub components: Vec<Vec<u32>>,
}

/// Who chooses the components of a `less-share` LESS row.
pub enum Chooser<'a> {
    /// Seeded uniform worths: LESS at a smaller budget.
    Random,
    /// A trained model's uncertainty and predicted rarity, keeping `kept` (an earlier round's components).
    Model {
        run: &'a str,
        model: &'a Segmenter<PolarNet>,
        net: &'a PolarNetConfig,
        score: &'a ScoreConfig,
        kept: Option<Vec<Vec<bool>>>,
    },
}

/// Training scans per label source, labelled once per invocation.
#[derive(Default)]
pub struct LabelCache {
    /// By (source, budget, campaign).
    scans: HashMap<(LabelSource, String, String), std::rc::Rc<Vec<TrainScan>>>,
    /// Multi-scan clouds (teacher inputs), per (label source, budget, teacher config, campaign).
    multi: HashMap<(LabelSource, String, String, String), std::rc::Rc<FusedScans>>,
    /// Clicks LESS spent per training sequence and sub-sequence (the `less-clicks` budget), per campaign.
    less_clicks: HashMap<String, Vec<Vec<usize>>>,
    /// LESS's pre-segmented sub-sequences of the training set (components and clicks), per campaign.
    parts: HashMap<String, std::rc::Rc<Vec<Part>>>,
    /// The training scans' points, one copy for all the label sets that hold them.
    shared: SharedPoints,
}

/// One copy of each training scan's points for every label set that holds the scan: a set made while another
/// holds it takes the same `Arc`; one made after every holder is gone reads the scan again. Two label sets of
/// the default benchmark's 2,500 scans held about 5 GB of points each before.
#[derive(Default)]
struct SharedPoints(HashMap<(String, String, usize), std::sync::Weak<[[f32; 4]]>>);

/// A scan's points, shared.
type Points = std::sync::Arc<[[f32; 4]]>;

impl SharedPoints {
    /// The live copy of scan `i` of sequence `seq` of the dataset `identity` names, if a label set holds it.
    fn live(&self, identity: &str, seq: &Sequence, i: usize) -> Option<Points> {
        self.0.get(&(identity.to_string(), seq.id.clone(), i)).and_then(std::sync::Weak::upgrade)
    }

    /// Scan `i` of `seq`: the live copy, else read.
    fn points(&mut self, identity: &str, seq: &Sequence, i: usize) -> Result<Points> {
        match self.live(identity, seq, i) {
            Some(p) => Ok(p),
            None => Ok(self.share(identity, seq, i, seq.read_scan(i)?.points)),
        }
    }

    /// Scan `i`'s points just read as `read`, or the live copy of them (`read` is dropped then).
    fn share(&mut self, identity: &str, seq: &Sequence, i: usize, read: Vec<[f32; 4]>) -> Points {
        if let Some(p) = self.live(identity, seq, i) {
            debug_assert!(*p == read[..], "a scan reads the same points each time");
            return p;
        }
        let p: Points = read.into();
        self.0.insert((identity.to_string(), seq.id.clone(), i), std::sync::Arc::downgrade(&p));
        p
    }
}

fn truth_of(seq: &Sequence, i: usize, lut: &[u8]) -> std::result::Result<(Vec<[f32; 4]>, Vec<u8>), DatasetError> {
    let s = seq.read_scan(i)?;
    let t = s.labels.as_deref().unwrap_or(&[]).iter().map(|&w| lut[semantic(w) as usize]).collect();
    Ok((s.points, t))
}

/// The training and validation sequences of a dataset, opened the first time a run reads a scan: rows whose
/// runs are all stored are reported without the data (and without generating the synthetic benchmark).
pub struct Splits<'a> {
    pub data: RowData<'a>,
    pub space: LabelSpace,
    opened: std::cell::OnceCell<Opened>,
}

struct Opened {
    train: Vec<Sequence>,
    val: Vec<Sequence>,
}

impl Splits<'_> {
    fn opened(&self) -> Result<&Opened> {
        if self.opened.get().is_none() {
            let ds = (self.data.open)().map_err(RowError::Data)?;
            // Training and validation need ground truth: a split sequence that is missing or unlabelled is an error.
            let pick = |ids: &[String], split: &str| -> Result<Vec<Sequence>> {
                ds.labelled_sequences(ids).with_context(|| format!("{}: the {split} sequences", self.data.name))
            };
            let (train, val) = (pick(&ds.info.train, "training")?, pick(&ds.info.val, "validation")?);
            if train.is_empty() || val.is_empty() {
                bail!("{}: needs training and validation sequences", self.data.name);
            }
            let _ = self.opened.set(Opened { train, val });
        }
        Ok(self.opened.get().expect("set above"))
    }

    pub fn train(&self) -> Result<&[Sequence]> {
        Ok(&self.opened()?.train)
    }

    pub fn val(&self) -> Result<&[Sequence]> {
        Ok(&self.opened()?.val)
    }
}

impl<'a> Splits<'a> {
    /// The splits of `data`, opened when a run first reads a scan.
    pub fn new(data: RowData<'a>) -> Splits<'a> {
        Splits { space: data.space, data, opened: std::cell::OnceCell::new() }
    }
}

/// The training scans of one annotated sub-sequence, labels derived from its clicks (and, for LESS and the
/// partition policies, from its components: weak and propagated labels; point and scan policies have none).
/// Returns how many scans it added.
fn push_labelled(
    out: &mut Vec<TrainScan>,
    shared: &mut SharedPoints,
    sp: &Splits,
    seq: &Sequence,
    a: &crate::campaign::Annotated,
) -> Result<usize> {
    let comp = a.components.as_ref().map(|c| (c.id.as_slice(), c.len()));
    let labels = derive(&a.cloud, comp, &a.clicks);
    let n = labels.len();
    for l in labels {
        out.push(TrainScan::new(shared.points(sp.data.identity, seq, l.scan)?, l));
    }
    Ok(n)
}

/// Labels a row still to run reads: its label source under a budget and a campaign (as the cache keys them:
/// the budget's `Debug` form, the campaign's JSON), and the teacher settings (JSON) when it reads a teacher's
/// fused clouds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Need {
    pub source: LabelSource,
    pub budget: String,
    pub campaign: String,
    pub teacher: Option<String>,
}

impl LabelCache {
    /// Drops every label set that none of `needs` reads, so a target's label sources are not all held at
    /// once: one set of single-scan labels for the 2,500 training scans of the default benchmark is about
    /// 5 GB, and Table 6 has six. (LESS's clicks per sub-sequence, a few kilobytes, are always kept: the
    /// budgets of the other sources are counted in them.)
    ///
    /// Each budget of a source is its own set (the clicks curve's random points at four shares are four), so
    /// sets are matched by budget too, except LESS's labels and an active selection: LESS's are the same under
    /// every budget (its rows on a share of its clicks choose among them), and an active set's key also names
    /// its pre-training, which a row's needs do not know.
    pub fn retain(&mut self, needs: &[Need]) {
        let reads = |source: &LabelSource, budget: Option<&str>, campaign: &str, teacher: Option<&str>| {
            needs.iter().any(|n| {
                n.source == *source
                    && n.campaign == campaign
                    && budget.is_none_or(|b| n.budget == b)
                    && teacher.is_none_or(|t| n.teacher.as_deref() == Some(t))
            })
        };
        self.scans.retain(|(source, budget, campaign), _| {
            let by_budget = !matches!(source, LabelSource::Less | LabelSource::Active);
            reads(source, by_budget.then_some(budget.as_str()), campaign, None)
        });
        self.multi
            .retain(|(source, budget, teacher, campaign), _| reads(source, Some(budget), campaign, Some(teacher)));
        self.parts.retain(|campaign, _| reads(&LabelSource::Less, None, campaign, None));
    }
}

impl LabelCache {
    /// Keeps `scans` under `key` and hands them out shared.
    fn keep(&mut self, key: (LabelSource, String, String), scans: Vec<TrainScan>) -> std::rc::Rc<Vec<TrainScan>> {
        let rc = std::rc::Rc::new(scans);
        self.scans.insert(key, rc.clone());
        rc
    }

    /// LESS labels of every training scan, and the clicks LESS spent per sub-sequence.
    fn less(&mut self, env: &RowEnv, sp: &Splits, cfg: &CampaignConfig) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (LabelSource::Less, String::new(), serde_json::to_string(cfg)?);
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let space = sp.space;
        let pb = (env.progress)(0, "labelling (LESS)");
        let mut out = Vec::new();
        let mut clicks = Vec::new();
        let mut parts = Vec::new();
        for (si, seq) in sp.train()?.iter().enumerate() {
            let mut per_seq = Vec::new();
            run_less::<RowError>(seq, space, cfg, &pb, |a| {
                per_seq.push(a.clicks.len());
                push_labelled(&mut out, &mut self.shared, sp, seq, &a)?;
                parts.push(Part::from_annotated(si, &a).expect("LESS has components"));
                Ok(())
            })?;
            clicks.push(per_seq);
        }
        pb.finish_and_clear();
        self.less_clicks.insert(key.2.clone(), clicks);
        self.parts.insert(key.2.clone(), std::rc::Rc::new(parts));
        Ok(self.keep(key, out))
    }

    /// The labels of a person's clicks (the click log in `dir`) on every training scan: the LESS campaign run
    /// from the log ([`crate::campaign::run_human`]). A torn last line of the log is left out (the tool never
    /// acknowledged that click); a record of a sequence outside the training split or of a sub-sequence the
    /// campaign does not make is an error, since it would otherwise be dropped unseen.
    /// With `seconds`, only the records made within that annotation time count ([`crate::dataset::clicks::within`]).
    fn human(
        &mut self,
        env: &RowEnv,
        sp: &Splits,
        dir: &std::path::Path,
        seconds: Option<u64>,
        cfg: &CampaignConfig,
        key: (LabelSource, String, String),
    ) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let path = dir.join(crate::dataset::clicks::LOG_FILE);
        // The clicks were made on the components of the campaign the tool wrote beside them: its seed, not the
        // row's (a row's seeds move the training, not a person's clicks), and its other settings must agree
        // with the row's, or the labels would be derived from components nobody looked at.
        let from_file;
        let cfg = match crate::dataset::clicks::read_campaign(dir)? {
            Some(file) => {
                let row = CampaignConfig { seed: file.seed, ..cfg.clone() };
                if let Some(what) = crate::dataset::clicks::components_differ(&file, &row) {
                    bail!(
                        "{}: the clicks were made on other components than this row's campaign cuts ({what})",
                        dir.join(crate::dataset::clicks::CAMPAIGN_FILE).display()
                    );
                }
                from_file = row;
                &from_file
            }
            None => cfg,
        };
        let (mut records, _torn, _) = crate::dataset::clicks::read_log(&path)?;
        if records.is_empty() {
            bail!("{}: the click log holds no clicks", path.display());
        }
        if let Some(s) = seconds {
            let n = crate::dataset::clicks::within(&records, s).len();
            if n == 0 {
                bail!(
                    "{}: no click was made within the first {s} s of annotation (the first at {:.1} s)",
                    path.display(),
                    records[0].time_ms as f64 / 1000.0
                );
            }
            records.truncate(n);
        }
        let train = sp.train()?;
        for r in &records {
            let Some(seq) = train.iter().find(|s| s.id == r.sequence) else {
                bail!(
                    "{}: a click on sequence {}, which is not in the training split ({})",
                    path.display(),
                    r.sequence,
                    train.iter().map(|s| s.id.as_str()).collect::<Vec<_>>().join(", ")
                );
            };
            let parts = crate::fuse::subsequences(seq.len(), cfg.fused_scans.max(1)).len();
            if r.subsequence >= parts {
                bail!(
                    "{}: a click on sub-sequence {} of sequence {}, which the campaign cuts into {parts}",
                    path.display(),
                    r.subsequence,
                    r.sequence
                );
            }
        }
        let pb = (env.progress)(0, "labelling (a person's clicks)");
        let mut out = Vec::new();
        for seq in train {
            crate::campaign::run_human::<RowError>(seq, sp.space, cfg, &records, &path, &pb, |a| {
                push_labelled(&mut out, &mut self.shared, sp, seq, &a)?;
                Ok(())
            })?;
        }
        pb.finish_and_clear();
        Ok(self.keep(key, out))
    }

    /// The clicks a budgeted policy may spend per training sequence and sub-sequence.
    fn budgets(
        &mut self,
        env: &RowEnv,
        sp: &Splits,
        budget: LabelBudget,
        cfg: &CampaignConfig,
    ) -> Result<Vec<Vec<usize>>> {
        Ok(match budget {
            LabelBudget::Share(share) => sp
                .train()?
                .iter()
                .map(|seq| {
                    let sizes = scan_sizes(seq)?;
                    Ok(crate::fuse::subsequences(seq.len(), cfg.fused_scans)
                        .into_iter()
                        .map(|r| (share * sizes[r].iter().sum::<usize>() as f64).round() as usize)
                        .collect())
                })
                .collect::<Result<_>>()?,
            LabelBudget::LessClicks => {
                let key = serde_json::to_string(cfg)?;
                if !self.less_clicks.contains_key(&key) {
                    self.less(env, sp, cfg)?;
                }
                self.less_clicks[&key].clone()
            }
            LabelBudget::LessShare(f) => self
                .budgets(env, sp, LabelBudget::LessClicks, cfg)?
                .into_iter()
                .map(|v| v.into_iter().map(|n| (f * n as f64).round() as usize).collect())
                .collect(),
        })
    }

    /// LESS's pre-segmented training sub-sequences under `cfg` and their LESS-labelled scans (same order).
    pub fn parts(
        &mut self,
        env: &RowEnv,
        sp: &Splits,
        cfg: &CampaignConfig,
    ) -> Result<(std::rc::Rc<Vec<Part>>, std::rc::Rc<Vec<TrainScan>>)> {
        let less = self.less(env, sp, cfg)?;
        Ok((self.parts[&serde_json::to_string(cfg)?].clone(), less))
    }

    /// LESS labels on the whole components `chooser` picks under `share` of LESS's clicks over the training
    /// set ([`inloop::choose`]), and what was picked. Not cached: each row chooses once, inside its run.
    pub fn components(
        &mut self,
        env: &RowEnv,
        sp: &Splits,
        cfg: &CampaignConfig,
        share: f64,
        chooser: Chooser<'_>,
    ) -> Result<(Vec<TrainScan>, Selection)> {
        let (parts, less) = self.parts(env, sp, cfg)?;
        let costs: Vec<Vec<u32>> = parts.iter().map(|p| p.costs()).collect();
        let total: usize = parts.iter().map(|p| p.clicks.len()).sum();
        let budget = (share * total as f64).round() as usize;
        // The LESS scans follow the parts: part j's scans are the next `scan_ids.len()` of them.
        let mut first = Vec::with_capacity(parts.len());
        let mut at = 0;
        for p in parts.iter() {
            first.push(at);
            at += p.scan_ids.len();
        }
        if at != less.len() {
            bail!("{} LESS scans for {at} scans in the sub-sequences", less.len());
        }
        let (worths, kept, chooser_name) = match chooser {
            Chooser::Random => (
                inloop::random_worths(&parts, crate::campaign::subsequence_seed(cfg.seed, "random-components", 0)),
                None,
                "random".to_string(),
            ),
            Chooser::Model { run, model, net, score, kept } => {
                let classes = sp.space.num_classes();
                let pb = (env.progress)(parts.len() as u64, "model in the loop: predicting the training scans");
                let mut unc = Vec::with_capacity(parts.len());
                let mut counts = vec![0u64; classes + 1];
                for (j, p) in parts.iter().enumerate() {
                    let mut u = Uncertainty::default();
                    for s in &less[first[j]..first[j] + p.scan_ids.len()] {
                        u.extend_from_log_probs(&crate::train::log_probs_points(model, net, &s.points)?, classes);
                    }
                    if u.entropy.len() != p.ids.len() {
                        bail!("sub-sequence {j}: {} predictions for {} fused points", u.entropy.len(), p.ids.len());
                    }
                    inloop::predicted_counts(p, &u, &mut counts);
                    unc.push(u);
                    pb.inc(1);
                }
                pb.finish_and_clear();
                let rarity = inloop::rarity(&counts);
                let worths = parts.iter().zip(&unc).map(|(p, u)| inloop::worths(p, u, &rarity, score)).collect();
                (worths, kept, run.to_string())
            }
        };
        let Choice { chosen, clicks, kept_clicks } = inloop::choose(&costs, &worths, kept.as_deref(), budget);
        let mut out = Vec::with_capacity(less.len());
        for (j, p) in parts.iter().enumerate() {
            for (k, l) in p.labels(&chosen[j]).into_iter().enumerate() {
                out.push(TrainScan::new(less[first[j] + k].points.clone(), l));
            }
        }
        Ok((
            out,
            Selection { budget, clicks, kept_clicks, chooser: chooser_name, components: inloop::to_lists(&chosen) },
        ))
    }

    /// The training scans labelled by active selection: on every sub-sequence, the points that
    /// [`crate::active::select`] picks from the features of the pre-trained `model`, at `budget`.
    pub fn active(
        &mut self,
        env: &RowEnv,
        sp: &Splits,
        budget: LabelBudget,
        cfg: &CampaignConfig,
        (pretrain, model, net): (&str, &Segmenter<PolarNet>, &PolarNetConfig),
        selection: &SelectionConfig,
    ) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (
            LabelSource::Active,
            format!("{budget:?} {pretrain} {}", serde_json::to_string(selection)?),
            serde_json::to_string(cfg)?,
        );
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let budgets = self.budgets(env, sp, budget, cfg)?;
        let space = sp.space;
        // The selection runs the pre-trained network over every training scan and clusters each
        // sub-sequence, minutes per sequence on 2 cores: its clicks are kept on disk, one file per sequence,
        // so a row killed during it, or another row on the same selection in another process (the
        // from-scratch row), takes what is done instead of selecting again.
        let dir = env.runs.join(crate::runs::run_key(SELECTION_TARGET, &(&key.1, &key.2, sp.data.identity), 0));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let _lock = crate::runs::FolderLock::wait(&dir, "the active selection folder")?;
        let pb = (env.progress)(0, "active selection (features, k-means)");
        let d = net.projection;
        let mut out = Vec::new();
        for (seq, budgets) in sp.train()?.iter().zip(&budgets) {
            let path = dir.join(format!("selection-{}.json", seq.id));
            let stored: Option<Vec<Clicks>> = match std::fs::read(&path) {
                Ok(bytes) => {
                    Some(serde_json::from_slice(&bytes).with_context(|| format!("reading {}", path.display()))?)
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
                Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
            };
            if let Some(s) = &stored {
                if s.len() != budgets.len() {
                    return Err(RowError::Invalid(format!(
                        "{}: {} sub-sequences selected, the sequence has {}; delete the file to select again",
                        path.display(),
                        s.len(),
                        budgets.len()
                    )));
                }
            }
            // The clicks this process selects (written once the sequence is done), and the next sub-sequence.
            let (mut made, mut next): (Vec<Clicks>, usize) = (Vec::new(), 0);
            let mut select = |cloud: &crate::fuse::FusedCloud,
                              truth: &[u8],
                              budget: usize,
                              key: u64|
             -> Result<Clicks> {
                let j = next;
                next += 1;
                if let Some(s) = &stored {
                    let c = &s[j];
                    if c.len() > budget || c.point.iter().any(|&p| p as usize >= cloud.len()) {
                        return Err(RowError::Invalid(format!(
                            "{}: sub-sequence {} holds clicks beyond its budget ({budget}) or its {} points; delete the file to select again",
                            path.display(),
                            j,
                            cloud.len()
                        )));
                    }
                    return Ok(c.clone());
                }
                let mut x = vec![0f32; cloud.len() * d];
                for k in 0..cloud.n_scans() {
                    let f = crate::active::features(model, net, &seq.read_scan(cloud.scan_ids[k])?.points)?;
                    for i in cloud.scan_slice(k) {
                        let j = cloud.index[i] as usize;
                        x[i * d..(i + 1) * d].copy_from_slice(&f[j * d..(j + 1) * d]);
                    }
                }
                let eligible: Vec<u32> = (0..cloud.len() as u32).filter(|&i| truth[i as usize] != 0).collect();
                let picked = crate::active::select(&x, d, &eligible, budget, selection, key)?;
                let c = Clicks::sorted(picked.iter().map(|&i| (i, truth[i as usize])).collect());
                made.push(c.clone());
                Ok(c)
            };
            run_selected::<RowError>(seq, space, cfg, budgets, &pb, &mut select, |a| {
                push_labelled(&mut out, &mut self.shared, sp, seq, &a)?;
                Ok(())
            })?;
            if stored.is_none() {
                crate::runs::write_atomic(&path, &serde_json::to_vec(&made)?)?;
            }
        }
        pb.finish_and_clear();
        Ok(self.keep(key, out))
    }

    /// The training scans with the labels of `source` under `budget`.
    pub fn get(
        &mut self,
        env: &RowEnv,
        sp: &Splits,
        source: &LabelSource,
        budget: LabelBudget,
        cfg: &CampaignConfig,
    ) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (source.clone(), format!("{budget:?}"), serde_json::to_string(cfg)?);
        if *source == LabelSource::Less {
            if let LabelBudget::LessShare(_) = budget.normalized() {
                bail!("LESS under a share of its clicks labels chosen components: LabelCache::components");
            }
            return self.less(env, sp, cfg);
        }
        if *source == LabelSource::Active {
            bail!("active labels need a pre-trained model: LabelCache::active");
        }
        match source {
            LabelSource::Clicks(dir) => return self.human(env, sp, dir, None, cfg, key),
            LabelSource::ClicksWithin { clicks, seconds } => {
                return self.human(env, sp, clicks, Some(*seconds), cfg, key)
            }
            _ => {}
        }
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let space = sp.space;
        let lut = space.lut();
        let total_scans: usize = sp.train()?.iter().map(|s| s.len()).sum();
        let pb = (env.progress)(total_scans as u64, &format!("labelling ({source:?})"));
        let mut out = Vec::new();
        match source.policy() {
            None => {
                for seq in sp.train()? {
                    for i in 0..seq.len() {
                        let (points, t) = truth_of(seq, i, &lut)?;
                        let n = t.len();
                        let points = self.shared.share(sp.data.identity, seq, i, points);
                        out.push(TrainScan::new(
                            points,
                            TrainingLabels { scan: i, sparse: t, weak: vec![0; n], propagated: vec![0; n] },
                        ));
                        pb.inc(1);
                    }
                }
            }
            Some(policy) => {
                let budgets = self.budgets(env, sp, budget, cfg)?;
                let total: usize = budgets.iter().flatten().sum();
                let plan = random_scan_plan(sp.train()?, total, cfg.seed)?;
                for (seq, budgets) in sp.train()?.iter().zip(&budgets) {
                    let budget = Budget { per_subsequence: budgets, scan_plan: &plan };
                    run_policy::<RowError>(seq, space, cfg, &policy, budget, &indicatif::ProgressBar::hidden(), |a| {
                        let n = push_labelled(&mut out, &mut self.shared, sp, seq, &a)?;
                        pb.inc(n as u64);
                        Ok(())
                    })?;
                }
            }
        }
        pb.finish_and_clear();
        Ok(self.keep(key, out))
    }
}

impl LabelCache {
    /// The teacher's training clouds: every labelled training scan (LESS or dense labels) fused with its
    /// neighbours in time, labels travelling with their points, in the order of [`LabelCache::get`]'s scans
    /// (each cloud keeps only the other scans' points beside the shared single scans: [`FusedScans`]).
    pub fn multi_scan(
        &mut self,
        env: &RowEnv,
        sp: &Splits,
        source: &LabelSource,
        budget: LabelBudget,
        tcfg: &TeacherConfig,
        cfg: &CampaignConfig,
    ) -> Result<std::rc::Rc<FusedScans>> {
        if !matches!(
            source,
            LabelSource::Less | LabelSource::Dense | LabelSource::Clicks(_) | LabelSource::ClicksWithin { .. }
        ) {
            bail!("multi-scan (teacher) rows need labels = \"less\", \"dense\" or a click log (every training scan labelled), not {source:?}");
        }
        let key = (source.clone(), format!("{budget:?}"), serde_json::to_string(tcfg)?, serde_json::to_string(cfg)?);
        if let Some(m) = self.multi.get(&key) {
            return Ok(m.clone());
        }
        let singles = self.get(env, sp, source, budget, cfg)?;
        let pb = (env.progress)(singles.len() as u64, "fusing teacher inputs");
        let mut others = Vec::with_capacity(singles.len());
        let mut start = 0;
        for seq in sp.train()? {
            // The scans of a sequence are contiguous and in scan order.
            let own = singles
                .get(start..start + seq.len())
                .with_context(|| format!("sequence {}: fewer labelled scans than the sequence holds", seq.id))?;
            if own.iter().enumerate().any(|(i, s)| s.labels.scan != i) {
                bail!("sequence {}: {source:?} labels are not in scan order", seq.id);
            }
            let fused: Vec<TrainScan> = (0..seq.len())
                .into_par_iter()
                .map(|t| {
                    let m = multi_scan(
                        &seq.poses,
                        &seq.times,
                        t,
                        |k| ScanRef { points: &own[k].points, labels: Some(&own[k].labels) },
                        tcfg,
                    );
                    pb.inc(1);
                    TrainScan::others_of(m, t)
                })
                .collect();
            others.extend(fused);
            start += seq.len();
        }
        pb.finish_and_clear();
        let rc = std::rc::Rc::new(FusedScans::new(singles, others)?);
        self.multi.insert(key, rc.clone());
        Ok(rc)
    }
}

/// Every `every`-th validation scan of each sequence as the teacher sees it, one at a time: fused with its
/// neighbours (no labels) into `f`, with the fused cloud's centre-scan point count and the centre scan's
/// ground truth. Only the scans the current cloud fuses are held in memory.
pub(super) fn for_validation_multi(
    sp: &Splits,
    tcfg: &TeacherConfig,
    every: usize,
    mut f: impl FnMut(&[[f32; 5]], usize, &[u8]) -> Result<()>,
) -> Result<()> {
    let lut = sp.space.lut();
    for seq in sp.val()? {
        let mut held: HashMap<usize, (Vec<[f32; 4]>, Vec<u8>)> = HashMap::new();
        for t in (0..seq.len()).step_by(every) {
            let needed = crate::distill::neighbours(&seq.times, t, tcfg);
            held.retain(|k, _| needed.contains(k));
            for &k in &needed {
                if let std::collections::hash_map::Entry::Vacant(e) = held.entry(k) {
                    e.insert(truth_of(seq, k, &lut)?);
                }
            }
            let m = multi_scan(&seq.poses, &seq.times, t, |k| ScanRef { points: &held[&k].0, labels: None }, tcfg);
            f(&m.points, m.center, &held[&t].1)?;
        }
    }
    Ok(())
}

/// Every `every`-th validation scan of each sequence with its ground truth (training ids), one at a time
/// into `f`: a full validation split (4,071 scans of about 120k points on SemanticKITTI) is never in memory.
pub(super) fn for_validation(
    sp: &Splits,
    every: usize,
    mut f: impl FnMut(&[[f32; 4]], &[u8]) -> Result<()>,
) -> Result<()> {
    let lut = sp.space.lut();
    for seq in sp.val()? {
        for i in (0..seq.len()).step_by(every) {
            let (points, truth) = truth_of(seq, i, &lut)?;
            f(&points, &truth)?;
        }
    }
    Ok(())
}

/// The training scans' labels against their ground truth. Single-scan label sets hold every scan of every
/// training sequence, sequence by sequence in scan order, so the scan numbers restart where a sequence does.
pub(super) fn label_quality(sp: &Splits, scans: &dyn ScanSet) -> Result<LabelQuality> {
    let lut = sp.space.lut();
    let mut q = LabelQuality::default();
    let (mut s, mut prev): (usize, Option<usize>) = (0, None);
    for j in 0..scans.len() {
        let t = scans.scan(j);
        if prev.is_some_and(|p| t.labels.scan <= p) {
            s += 1;
        }
        prev = Some(t.labels.scan);
        let seq = sp.train()?.get(s).with_context(|| "label quality: more label sequences than training sequences")?;
        let (_, truth) = truth_of(seq, t.labels.scan, &lut)?;
        if truth.len() != t.labels.sparse.len() {
            bail!(
                "sequence {} scan {}: {} labels for {} ground-truth points",
                seq.id,
                t.labels.scan,
                t.labels.sparse.len(),
                truth.len()
            );
        }
        q.add(&t.labels, &truth);
    }
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    impl LabelCache {
        /// How many label sets (single-scan and fused) the cache holds.
        fn held(&self) -> usize {
            self.scans.len() + self.multi.len()
        }
    }

    #[test]
    fn label_sets_share_one_copy_of_a_scans_points_while_one_holds_it() {
        use crate::dataset::{Calib, Dataset, SequenceWriter};
        let dir = tempfile::tempdir().unwrap();
        let mut w = SequenceWriter::create(
            dir.path(),
            "00",
            Calib { tr: nalgebra::Matrix4::identity(), projections: Vec::new() },
        )
        .unwrap();
        for k in 0..2 {
            let points: Vec<[f32; 4]> = (0..5 + k).map(|i| [i as f32, k as f32, 0.0, 0.5]).collect();
            w.write_scan(k, &crate::Scan { labels: Some(vec![40; points.len()]), points }).unwrap();
        }
        w.finish(&[nalgebra::Matrix4::identity(); 2], &[0.0, 0.1]).unwrap();
        let seq = Dataset::open(dir.path()).unwrap().sequence("00").unwrap();
        let mut shared = SharedPoints::default();
        let a = shared.points("synthetic:x", &seq, 1).unwrap();
        assert_eq!(a.len(), 6);
        // A second label set of the same scan: the same memory, whether it reads the scan or is given it.
        assert!(std::sync::Arc::ptr_eq(&a, &shared.points("synthetic:x", &seq, 1).unwrap()));
        let read = seq.read_scan(1).unwrap().points;
        assert!(std::sync::Arc::ptr_eq(&a, &shared.share("synthetic:x", &seq, 1, read)));
        // Another scan, or the same scan of another dataset, is its own copy.
        assert_eq!(shared.points("synthetic:x", &seq, 0).unwrap().len(), 5);
        let other = shared.points("synthetic:y", &seq, 1).unwrap();
        assert!(!std::sync::Arc::ptr_eq(&a, &other));
        // Once no label set holds it, nothing keeps it: the next one reads the scan again.
        drop(a);
        drop(other);
        assert!(shared.live("synthetic:x", &seq, 1).is_none());
        assert_eq!(*shared.points("synthetic:x", &seq, 1).unwrap(), seq.read_scan(1).unwrap().points[..]);
    }

    #[test]
    fn retain_keeps_what_a_later_row_reads_and_drops_the_rest() {
        let (a, b) = ("{\"campaign\":\"a\"}".to_string(), "{\"campaign\":\"b\"}".to_string());
        let teacher = "{\"half_window\":2}".to_string();
        let empty = || std::rc::Rc::new(Vec::<TrainScan>::new());
        let mut c = LabelCache::default();
        c.scans.insert((LabelSource::RandomPoints, "LessClicks".into(), a.clone()), empty());
        c.scans.insert((LabelSource::RandomPoints, "LessShare(0.25)".into(), a.clone()), empty());
        c.scans.insert((LabelSource::Less, String::new(), a.clone()), empty());
        c.scans.insert((LabelSource::Less, String::new(), b.clone()), empty());
        c.multi.insert(
            (LabelSource::Less, "LessClicks".into(), teacher.clone(), a.clone()),
            std::rc::Rc::new(FusedScans::new(empty(), vec![]).unwrap()),
        );
        c.less_clicks.insert(a.clone(), vec![vec![3, 4]]);
        c.parts.insert(a.clone(), std::rc::Rc::new(vec![]));
        c.parts.insert(b.clone(), std::rc::Rc::new(vec![]));
        assert_eq!(c.held(), 5);
        // The rows still to run read LESS's labels under campaign a (whatever the budget), its teacher's
        // clouds, and random points at a quarter of LESS's clicks (not at all of them).
        let need = |source, budget: &str, teacher: Option<&String>| Need {
            source,
            budget: budget.into(),
            campaign: a.clone(),
            teacher: teacher.cloned(),
        };
        let needs = vec![
            need(LabelSource::Less, "LessShare(0.5)", None),
            need(LabelSource::Less, "LessClicks", Some(&teacher)),
            need(LabelSource::RandomPoints, "LessShare(0.25)", None),
        ];
        c.retain(&needs);
        assert_eq!(c.held(), 3);
        assert!(c.scans.contains_key(&(LabelSource::RandomPoints, "LessShare(0.25)".into(), a.clone())));
        c.retain(&needs[..2]);
        assert_eq!(c.held(), 2);
        assert!(c.scans.contains_key(&(LabelSource::Less, String::new(), a.clone())));
        assert!(c.multi.contains_key(&(LabelSource::Less, "LessClicks".into(), teacher.clone(), a.clone())));
        assert_eq!(c.parts.keys().collect::<Vec<_>>(), [&a]);
        assert_eq!(c.less_clicks[&a], vec![vec![3, 4]], "the clicks per sub-sequence stay");
        // No teacher row left: its clouds go; nothing left to run: everything goes but the clicks.
        c.retain(&needs[..1]);
        assert_eq!(c.held(), 1);
        c.retain(&[]);
        assert_eq!((c.held(), c.parts.len(), c.less_clicks.len()), (0, 0, 1));
    }
}

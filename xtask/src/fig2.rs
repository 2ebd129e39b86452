//! Fig. 2, the pilot study (paper Sec. 3.1): the same network trained with 100% labels, with 0.1% random
//! points and with 0.1% random scans, per-class IoU on the validation sequence, common classes beside rare
//! ones. Each arm is a run folder (checkpoints inside, so an interrupted training resumes).

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use less_core::campaign::{random_scan_plan, run_policy, scan_sizes, Budget, CampaignConfig, Policy};
use less_core::classes::semantic;
use less_core::dataset::{Dataset, DatasetError, Sequence};
use less_core::eval::Scores;
use less_core::experiment::Experiment;
use less_core::labels::{derive, TrainingLabels};
use less_core::runs::RunStore;
use less_core::sim::Profile;
use less_core::train::{evaluate, train, TrainConfig, TrainScan};
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};
use serde::{Deserialize, Serialize};

use crate::data::{commit, resolve, Resolved};
use crate::{progress, workspace_root, Ctx};

const ARMS: [&str; 3] = ["100% labels", "0.1% random points", "0.1% random scans"];

#[derive(Clone, Debug, Serialize, Deserialize)]
struct ArmMetrics {
    scores: Scores,
    labelled_points: u64,
    training_points: u64,
    final_loss: f64,
}

#[derive(Serialize)]
struct ArmKey<'a> {
    dataset: &'a str,
    identity: &'a str,
    arm: &'a str,
    budget_share: f64,
    train: &'a TrainConfig,
}

fn truth_of(seq: &Sequence, i: usize, lut: &[u8]) -> Result<(Vec<[f32; 4]>, Vec<u8>), DatasetError> {
    let s = seq.read_scan(i)?;
    let t = s.labels.as_deref().unwrap_or(&[]).iter().map(|&w| lut[semantic(w) as usize]).collect();
    Ok((s.points, t))
}

/// The training scans of one arm, labels fixed here once.
fn training_scans(ds: &Dataset, seqs: &[Sequence], arm: &str, share: f64, seed: u64) -> Result<Vec<TrainScan>> {
    let space = ds.info.label_space;
    let pb = progress(seqs.iter().map(|s| s.len() as u64).sum(), &format!("labelling ({arm})"));
    let lut = space.lut();
    let mut out = Vec::new();
    if arm == ARMS[0] {
        for seq in seqs {
            for i in 0..seq.len() {
                let (points, t) = truth_of(seq, i, &lut)?;
                let n = t.len();
                out.push(TrainScan { points, labels: TrainingLabels { scan: i, sparse: t, weak: vec![0; n], propagated: vec![0; n] } });
                pb.inc(1);
            }
        }
        pb.finish_and_clear();
        return Ok(out);
    }
    let cfg = CampaignConfig { seed, ..Default::default() };
    let policy = if arm == ARMS[1] { Policy::RandomPoints } else { Policy::RandomScans };
    let sizes: Vec<Vec<usize>> = seqs.iter().map(scan_sizes).collect::<Result<_, _>>()?;
    let total: usize = sizes.iter().flatten().sum();
    let plan = random_scan_plan(seqs, (share * total as f64).round() as usize, seed)?;
    for (seq, sizes) in seqs.iter().zip(&sizes) {
        // Random points: the budget share of every sub-sequence's points.
        let parts = less_core::fuse::subsequences(seq.len(), cfg.fused_scans);
        let budgets: Vec<usize> =
            parts.iter().map(|r| (share * sizes[r.clone()].iter().sum::<usize>() as f64).round() as usize).collect();
        let budget = Budget { per_subsequence: &budgets, scan_plan: &plan };
        run_policy::<anyhow::Error>(seq, space, &cfg, &policy, budget, &indicatif::ProgressBar::hidden(), |a| {
            for l in derive(&a.cloud, None, &a.clicks) {
                let points = seq.read_scan(l.scan)?.points;
                out.push(TrainScan { points, labels: l });
                pb.inc(1);
            }
            Ok(())
        })?;
    }
    pb.finish_and_clear();
    Ok(out)
}

fn run_arm(ctx: &Ctx, r: &Resolved, exp: &Experiment, arm: &str) -> Result<ArmMetrics> {
    let learning = exp.learning.as_ref().context("fig2 needs a [learning] section")?;
    let mut tcfg = learning.train.clone();
    tcfg.steps = match ctx.profile {
        Profile::Quick => learning.steps.quick,
        Profile::Default => learning.steps.default,
        Profile::Full => learning.steps.full,
    };
    let ds = Dataset::open(&r.root).with_context(|| format!("opening {}", r.name))?;
    let present = ds.sequence_ids();
    let train_ids: Vec<&String> = ds.info.train.iter().filter(|s| present.contains(s)).collect();
    let val_ids: Vec<&String> = ds.info.val.iter().filter(|s| present.contains(s)).collect();
    if train_ids.is_empty() || val_ids.is_empty() {
        bail!("{}: needs training and validation sequences", r.name);
    }
    let key = ArmKey { dataset: &r.name, identity: &r.identity, arm, budget_share: learning.budget_share, train: &tcfg };
    let store = RunStore::new(ctx.out.join("runs"));
    let outcome = store.get_or_run("fig2", &key, tcfg.seed, |dir| -> Result<ArmMetrics> {
        let seqs: Vec<Sequence> = train_ids.iter().map(|id| ds.sequence(id)).collect::<Result<_, _>>()?;
        let scans = training_scans(&ds, &seqs, arm, learning.budget_share, tcfg.seed)?;
        let labelled: u64 = scans.iter().map(|s| s.labels.sparse.iter().filter(|&&k| k > 0).count() as u64).sum();
        let points: u64 = scans.iter().map(|s| s.points.len() as u64).sum();
        let space: LabelSpace = ds.info.label_space;
        let pb = progress(0, &format!("training {arm}"));
        let trained = train(&scans, space.num_classes(), &tcfg, dir, &pb)?;
        pb.finish_and_clear();
        let lut = space.lut();
        let mut val = Vec::new();
        for id in &val_ids {
            let seq = ds.sequence(id)?;
            for i in 0..seq.len() {
                val.push(truth_of(&seq, i, &lut)?);
            }
        }
        let scores = evaluate(&trained.model, &tcfg.net, &val, space.num_classes())?.scores();
        let tail = trained.log.iter().rev().take(20).map(|l| l.loss).sum::<f64>() / trained.log.len().clamp(1, 20) as f64;
        Ok(ArmMetrics { scores, labelled_points: labelled, training_points: points, final_loss: tail })
    })?;
    if outcome.reused {
        eprintln!("fig2: {arm}: reusing run {}", outcome.key);
    }
    Ok(outcome.metrics)
}

pub fn run(ctx: &Ctx) -> Result<()> {
    let path = workspace_root().join("experiments").join("fig2.toml");
    let exp = Experiment::load(&path)?;
    let resolved = resolve(&exp, ctx)?;
    let [r] = resolved.as_slice() else { bail!("{}: fig2 is measured on one dataset", path.display()) };
    let arms: Vec<ArmMetrics> = ARMS.iter().map(|a| run_arm(ctx, r, &exp, a)).collect::<Result<_>>()?;
    let common: Vec<String> = exp.paper_list(&path, "common")?;
    let rare: Vec<String> = exp.paper_list(&path, "rare")?;
    let paper_miou: Vec<f64> = exp.paper_list(&path, "miou")?;
    let space = LabelSpace::SemanticKitti;
    let names: Vec<String> = space.class_names().iter().map(|s| s.to_string()).collect();
    let mut cols = vec![Column::str("class", names.iter().cloned().chain(["mIoU".to_string()]))];
    for (a, m) in ARMS.iter().zip(&arms) {
        let v = (1..=names.len()).map(|c| Some(100.0 * m.scores.iou[c])).chain([Some(100.0 * m.scores.miou)]);
        cols.push(Column::f64(format!("{a} (ours)"), v, 1));
    }
    for (k, v) in paper_miou.iter().enumerate() {
        cols.push(Column::f64(format!("{} (paper mIoU)", ARMS[k]), (0..=names.len()).map(|i| if i == names.len() { Some(*v) } else { None }), 1));
    }
    let table = Table::new("fig2", "Per-class IoU (%) on the validation sequence; the paper states only the mIoUs.", cols)?;
    let shown: Vec<String> = common.iter().chain(&rare).cloned().collect();
    let series = ARMS
        .iter()
        .zip(&arms)
        .map(|(a, m)| (a.to_string(), shown.iter().map(|n| space.class_id(n).map(|c| 100.0 * m.scores.iou[c as usize])).collect()))
        .collect();
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    bar_chart(
        &BarChart { title: "Fig. 2: IoU of common and rare classes (%)".into(), categories: shown.clone(), series, y_label: "IoU %".into(), log_y: false },
        &ctx.out.join("figures/fig2.png"),
        &ctx.out.join("figures/fig2.svg"),
    )?;
    let miou = |k: usize| 100.0 * arms[k].scores.miou;
    let mean_iou = |k: usize, set: &[String]| {
        let v: Vec<f64> = set.iter().filter_map(|n| space.class_id(n)).map(|c| 100.0 * arms[k].scores.iou[c as usize]).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let claims = vec![
        Claim {
            text: "random points beat random scans at the same 0.1% budget (paper: 48.0 vs 35.6 mIoU)".into(),
            held: Some(miou(1) > miou(2)),
            evidence: format!("{:.1} vs {:.1}", miou(1), miou(2)),
        },
        Claim {
            text: "with 0.1% random points, common classes stay close to full labels while rare classes fall far behind".into(),
            held: Some((mean_iou(0, &common) - mean_iou(1, &common)) < (mean_iou(0, &rare) - mean_iou(1, &rare))),
            evidence: format!(
                "gap to 100% labels: common {:.1} points, rare {:.1} points",
                mean_iou(0, &common) - mean_iou(1, &common),
                mean_iou(0, &rare) - mean_iou(1, &rare)
            ),
        },
    ];
    let mut meta = BTreeMap::new();
    meta.insert("profile".into(), format!("{:?}", ctx.profile).to_lowercase());
    meta.insert("commit".into(), commit());
    for (a, m) in ARMS.iter().zip(&arms) {
        meta.insert(
            format!("arm: {a}"),
            format!("{} labelled of {} training points, final loss {:.3}, mIoU over present classes {:.1}", m.labelled_points, m.training_points, m.final_loss, 100.0 * m.scores.miou_present),
        );
    }
    Report {
        target: "fig2".into(),
        title: exp.title.clone(),
        summary: format!(
            "{}. The default backbone (a polar-grid network in the spirit of Cylinder3D, not Cylinder3D itself) trained \
             three times on the same training sequences with the same steps and seed: all labels, 0.1% of the points \
             drawn at random, and every point of randomly drawn scans up to 0.1%. mIoU is the benchmark's (all \
             classes, absent ones count 0). The paper's numbers are Cylinder3D on real SemanticKITTI.",
            exp.paper_ref
        ),
        tables: vec![table],
        claims,
        figures: vec![Figure { caption: "IoU of common and rare classes per arm.".into(), png: "figures/fig2.png".into(), svg: Some("figures/fig2.svg".into()) }],
        notes: if ctx.profile == Profile::Quick {
            vec!["The quick profile trains a few steps on seconds of data: a smoke test of the pipeline whose numbers \
                  say nothing about the method. Use the default profile for results."
                .into()]
        } else {
            vec![]
        },
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

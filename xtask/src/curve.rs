//! Learning curves (beyond the paper): fully supervised mIoU against training minutes and steps, per backbone
//! and dataset, over seeds, from the rows of `experiments/curve.toml` (SemanticKITTI-like) and
//! `experiments/curve-nuscenes.toml` trained by [`crate::learn`] with `eval_at` (each run evaluated from its
//! checkpoints as it trains, not one run per point).

use anyhow::{bail, Context, Result};
use less_report::{line_chart, Claim, Column, Figure, LineChart, Report, Table};

use crate::learn::{self, RowMetrics};
use crate::Ctx;

/// The experiment files, one per dataset.
const FILES: [&str; 2] = ["curve", "curve-nuscenes"];

/// The goal a backbone is measured against (the network study's, not the paper's): fully supervised mIoU
/// (%) on the SemanticKITTI-like data within this many training minutes per row, every class above 0 IoU.
const GOAL_MIOU: f64 = 60.0;
const GOAL_MINUTES: f64 = 5.0;

/// One dataset's rows over every seed: `runs[row][seed]`.
struct Measured {
    dataset: String,
    paper: String,
    rows: Vec<String>,
    runs: Vec<Vec<RowMetrics>>,
    space: less_core::LabelSpace,
    meta: std::collections::BTreeMap<String, String>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Sample standard deviation (0 for fewer than two values).
fn sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

fn measure(ctx: &Ctx, file: &str) -> Result<Measured> {
    let (path, exp, r) = learn::load_single(ctx, "experiments", file)?;
    if exp.target != "curve" {
        bail!("{}: target is `{}`, expected `curve`", path.display(), exp.target);
    }
    let seeds = exp.seeds.map_or(1, |s| s.get());
    let base = exp.learning.as_ref().map_or(0, |l| l.train.seed);
    let mut by_seed = Vec::new();
    for s in 0..seeds as u64 {
        let e = exp.with_overrides(&path, &[("train.seed".into(), toml::Value::Integer((base + s) as i64))])?;
        by_seed.push(learn::run_rows(ctx, &r, &e, &path)?);
    }
    for (row, m) in exp.rows.iter().zip(&by_seed[0]) {
        if m.curve.is_none() {
            bail!("{}: row `{}` has no learning curve: give [learning] an eval_at list", path.display(), row.name);
        }
    }
    let runs: Vec<Vec<RowMetrics>> = (0..exp.rows.len()).map(|k| by_seed.iter().map(|rows| rows[k].clone()).collect()).collect();
    let mut meta = learn::rows_meta(ctx, &exp, &by_seed[0], &r);
    for (row, per_seed) in exp.rows.iter().zip(&runs) {
        let keys: Vec<&str> = per_seed.iter().map(|m| m.run.as_str()).collect();
        meta.insert(format!("runs: {} ({})", row.name, r.name), keys.join(" "));
    }
    Ok(Measured { dataset: r.name.clone(), paper: r.paper.clone(), rows: exp.rows.iter().map(|r| r.name.clone()).collect(), runs, space: r.declared()?.space, meta })
}

/// Per row and evaluation step: the step, minutes (step x the run's mean seconds per step, mean over seeds)
/// and mIoU (%) per seed.
fn points(per_seed: &[RowMetrics]) -> Vec<(usize, f64, Vec<f64>)> {
    let curves: Vec<&learn::Curve> = per_seed.iter().filter_map(|m| m.curve.as_ref()).collect();
    let Some(first) = curves.first() else { return vec![] };
    first
        .points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let minutes = mean(&curves.iter().map(|c| p.step as f64 * c.seconds_per_step() / 60.0).collect::<Vec<_>>());
            let miou = curves.iter().filter_map(|c| c.points.get(i)).map(|q| 100.0 * q.scores.miou).collect();
            (p.step, minutes, miou)
        })
        .collect()
}

pub fn run(ctx: &Ctx) -> Result<()> {
    let measured: Vec<Measured> = FILES.iter().map(|f| measure(ctx, f)).collect::<Result<_>>()?;
    std::fs::create_dir_all(ctx.out.join("figures")).context("creating the figures folder")?;
    let mut tables = Vec::new();
    let mut figures = Vec::new();
    let mut claims = Vec::new();
    let mut meta = std::collections::BTreeMap::new();
    for m in &measured {
        let seeds = m.runs.first().map_or(0, Vec::len);
        let (mut name, mut step, mut minutes, mut mu, mut sdev, mut lo, mut hi, mut ci) =
            (vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
        let mut series = Vec::new();
        for (row, per_seed) in m.rows.iter().zip(&m.runs) {
            let pts = points(per_seed);
            for (k, (s, t, v)) in pts.iter().enumerate() {
                name.push(row.clone());
                step.push(Some(*s as f64));
                minutes.push(Some(*t));
                mu.push(Some(mean(v)));
                sdev.push(Some(sd(v)));
                lo.push(v.iter().copied().reduce(f64::min));
                hi.push(v.iter().copied().reduce(f64::max));
                // The first seed's bootstrap interval over validation scans: how tightly one run is measured.
                let b = per_seed[0].curve.as_ref().and_then(|c| c.points.get(k)).map(|p| p.intervals.miou);
                ci.push(b.map_or("-".into(), |[a, z]| format!("[{:.1}, {:.1}]", 100.0 * a, 100.0 * z)));
            }
            series.push((row.clone(), pts.iter().map(|(_, t, v)| (*t, mean(v))).collect()));
        }
        tables.push(Table::new(
            format!("points-{}", m.paper),
            format!(
                "{}: fully supervised mIoU (%) on the validation scans scored, against training steps and minutes, over {seeds} \
                 seed(s). Minutes are the step times this host measured for each run (evaluation excluded), mean over seeds; \
                 the interval is the first seed's 95% bootstrap interval over the validation scans.",
                m.dataset
            ),
            vec![
                Column::str("backbone", name),
                Column::f64("step", step, 0),
                Column::f64("minutes", minutes, 1),
                Column::f64("mIoU mean", mu, 1),
                Column::f64("sd over seeds", sdev, 1),
                Column::f64("min", lo, 1),
                Column::f64("max", hi, 1),
                Column::str("95% interval, seed 0", ci),
            ],
        )?);

        // Per class at the last step, mean over seeds.
        let classes = m.space.num_classes();
        let mut cols = vec![Column::str("class", (1..=classes as u8).map(|c| m.space.class_name(c).to_string()))];
        let mut at_zero = Vec::new();
        for (row, per_seed) in m.rows.iter().zip(&m.runs) {
            let per_class: Vec<f64> = (1..=classes).map(|c| mean(&per_seed.iter().map(|r| 100.0 * r.scores.iou[c]).collect::<Vec<_>>())).collect();
            at_zero.push((row.clone(), per_seed.iter().map(|r| (1..=classes).filter(|&c| r.scores.iou[c] <= 0.0).count()).max().unwrap_or(0)));
            cols.push(Column::f64(row.clone(), per_class.into_iter().map(Some), 1));
        }
        tables.push(Table::new(format!("classes-{}", m.paper), format!("{}: IoU (%) per class at the last step, mean over seeds.", m.dataset), cols)?);

        let png = format!("figures/curve-{}.png", m.paper);
        let svg = format!("figures/curve-{}.svg", m.paper);
        line_chart(
            &LineChart {
                title: format!("{}: mIoU against training minutes", m.dataset),
                series,
                x_label: "training minutes on this host (mean over seeds)".into(),
                y_label: "mIoU % (mean over seeds)".into(),
                log_x: false,
            },
            &ctx.out.join(&png),
            &ctx.out.join(&svg),
        )?;
        figures.push(Figure { caption: format!("{}: one line per backbone, mIoU (mean over seeds) at each evaluated step.", m.dataset), png, svg: Some(svg) });

        if m.paper == "semantickitti" {
            // Decided only over three seeds or more: the best mean within the budget, and no class at 0 in
            // any seed of that row.
            let mut best: Option<(String, f64, f64, usize)> = None;
            for ((row, per_seed), (_, zeros)) in m.rows.iter().zip(&m.runs).zip(&at_zero) {
                for (_, t, v) in points(per_seed) {
                    if t <= GOAL_MINUTES && best.as_ref().is_none_or(|b| mean(&v) > b.1) {
                        best = Some((row.clone(), mean(&v), t, *zeros));
                    }
                }
            }
            claims.push(Claim {
                text: format!(
                    "goal of the network study, not a claim of the paper: a backbone reaches {GOAL_MIOU}% fully supervised mIoU \
                     within {GOAL_MINUTES} training minutes, every class above 0 IoU (the paper's Cylinder3D: 65.9)"
                ),
                held: (seeds >= 3).then(|| best.as_ref().is_some_and(|b| b.1 >= GOAL_MIOU && b.3 == 0)),
                evidence: match &best {
                    Some((row, v, t, z)) => format!(
                        "best within {GOAL_MINUTES} min: {row}, {v:.1} at {t:.1} min; that row's last step has {z} class(es) at 0 IoU in its worst seed; {seeds} seed(s)"
                    ),
                    None => format!("no evaluated step within {GOAL_MINUTES} minutes"),
                },
            });
        }
        meta.extend(m.meta.iter().map(|(k, v)| (format!("{}: {k}", m.dataset), v.clone())));
    }
    meta.insert("profile".into(), format!("{:?}", ctx.profile).to_lowercase());
    meta.insert("commit".into(), crate::data::commit());
    let mut notes = learn::quick_note(ctx);
    notes.push(
        "Every row trains with the settings of the other training targets (the paper's Adam from lr 1e-3 to 1e-4 at 70% of \
         the steps, batch 2, 40,000 points per scan); the points before the last are checkpoints of the same run, taken \
         before its learning-rate step."
            .into(),
    );
    Report {
        target: "curve".into(),
        title: "Learning curves: fully supervised mIoU against training minutes, per backbone".into(),
        summary: "Beyond the paper: how much the fully supervised model learns per CPU-minute here, for the default polar \
                  backbone, a finer polar grid and a range-image grid. Every row is ours."
            .into(),
        tables,
        claims,
        figures,
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

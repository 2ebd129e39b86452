//! Learning curves (beyond the paper): fully supervised mIoU against training minutes and steps, per row
//! and dataset, over seeds, trained by [`crate::learn`] with `eval_at` (each run evaluated from its
//! checkpoints as it trains, not one run per point). Two targets share it: `curve`, one row per backbone
//! (`experiments/curve.toml`, SemanticKITTI-like, and `experiments/curve-nuscenes.toml`), and `recipe`, one
//! row per training-recipe choice on the default backbone (`experiments/recipe.toml`).

use anyhow::{bail, Context, Result};
use less_report::{line_chart, Claim, Column, Figure, LineChart, Report, Table};

use crate::ctx::Ctx;
use crate::learn::{self, RowMetrics};

/// A learning-curve target: its experiment files (one per dataset) and its words.
pub struct Spec {
    /// Its experiment files, one per dataset, are [`learn::training_files`]'s.
    pub target: &'static str,
    /// What a row is ("backbone", "recipe").
    pub row: &'static str,
    pub title: &'static str,
    pub summary: &'static str,
    pub note: &'static str,
}

pub const CURVE: Spec = Spec {
    target: "curve",
    row: "backbone",
    title: "Learning curves: fully supervised mIoU against training minutes, per backbone",
    summary: "Beyond the paper: how much the fully supervised model learns per CPU-minute here, for the default polar \
              backbone, a finer polar grid and a range-image grid. Every row is ours.",
    note: "Every row trains with the recipe the other training targets share (experiments/_base_/recipe.toml, chosen by the \
           recipe study: reports/recipe.md), batch 2, 40,000 points per scan; the points before the last are checkpoints of \
           the same run, taken before its learning rate has decayed, so they lie below what a run stopped there would reach.",
};

pub const RECIPE: Spec = Spec {
    target: "recipe",
    row: "recipe",
    title: "Training recipe: fully supervised mIoU against training minutes, one choice at a time",
    summary: "Beyond the paper: which optimiser schedule, loss and point sampling make the default backbone learn fastest in \
              short runs on 2 cores. One factor at a time around a base fixed before the runs; the paper's settings are \
              the first row. Every row is ours.",
    note: "Rows are chosen on the validation scans they are scored on (sequence 08, every 20th scan): the recipe that wins \
           here is selected, not tested, and the other targets' rows measure it afresh. Decoupled weight decay is not a row: \
           at a rate of 3e-3 over 600 steps a decay of 0.01 shrinks the weights by under 2% in all. Minutes compare \
           rows only roughly: a run's fastest segment still carries whatever else shared the 2 cores through it (builds, \
           tests, another run), and the runs were made over several sessions whose machines ran on different hosts (AMD \
           EPYC and Intel Xeon), so rows of the same arithmetic per step (the schedules and peak rates) differ by up to \
           1.5x in minutes; compare rows at equal steps, and time them side by side on one idle machine (`cargo xtask bench \
           train --file experiments/recipe.toml`; the README has its figures) before trading steps for minutes.",
};

/// One dataset's rows over the seeds stored: `runs[row][seed]` (every seed, unless `--stored` left some
/// out; rows with no stored seed are dropped).
struct Measured {
    dataset: String,
    paper: String,
    rows: Vec<String>,
    runs: Vec<Vec<RowMetrics>>,
    /// Seeds the experiment file asks for.
    seeds: u32,
    /// "row, seed N" of every run `--stored` found missing.
    missing: Vec<String>,
    space: less_core::LabelSpace,
    meta: std::collections::BTreeMap<String, String>,
    /// The file's `[goal]`, if it declares one.
    goal: Option<less_core::verdict::Goal>,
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

/// `None` when `--stored` found no run of any row of the file.
fn measure(ctx: &Ctx, spec: &Spec, file: &str) -> Result<Option<Measured>> {
    let (path, exp, r) = learn::load_single(ctx, "experiments", file)?;
    if exp.target != spec.target {
        bail!("{}: target is `{}`, expected `{}`", path.display(), exp.target, spec.target);
    }
    let seeds = learn::seed_count(ctx, &exp, learn::Seeding::Training);
    let base = exp.learning.as_ref().map_or(0, |l| l.train.seed);
    let mut runs: Vec<Vec<RowMetrics>> = vec![Vec::new(); exp.rows.len()];
    let mut missing = Vec::new();
    for s in 0..seeds as u64 {
        let e = learn::at_seed(ctx, &exp, &path, s, learn::Seeding::Training)?;
        let found: Vec<Option<RowMetrics>> = if ctx.stored_only {
            learn::stored_rows(ctx, &r, &e, &path)?
        } else {
            learn::run_rows(ctx, &r, &e, &path)?.into_iter().map(Some).collect()
        };
        for (k, m) in found.into_iter().enumerate() {
            match m {
                Some(m) => runs[k].push(m),
                None => missing.push(format!("{}, seed {}", exp.rows[k].name, base + s)),
            }
        }
    }
    let mut shown = exp.clone();
    let keep: Vec<bool> = runs.iter().map(|v| !v.is_empty()).collect();
    let mut it = keep.iter();
    shown.rows.retain(|_| *it.next().expect("one flag per row"));
    runs.retain(|v| !v.is_empty());
    if runs.is_empty() {
        return Ok(None);
    }
    for (row, m) in shown.rows.iter().zip(&runs) {
        if m[0].curve.is_none() {
            bail!("{}: row `{}` has no learning curve: give [learning] an eval_at list", path.display(), row.name);
        }
    }
    let first: Vec<RowMetrics> = runs.iter().map(|v| v[0].clone()).collect();
    let mut meta = learn::rows_meta(ctx, &shown, &path, &first, &r)?;
    for (row, per_seed) in shown.rows.iter().zip(&runs) {
        let keys: Vec<&str> = per_seed.iter().map(|m| m.run.as_str()).collect();
        meta.insert(format!("runs: {} ({})", row.name, r.name), keys.join(" "));
    }
    if !missing.is_empty() {
        meta.insert(format!("not stored yet ({})", r.name), missing.join("; "));
    }
    Ok(Some(Measured {
        dataset: r.name.clone(),
        paper: r.paper.clone(),
        rows: shown.rows.iter().map(|r| r.name.clone()).collect(),
        runs,
        seeds,
        missing,
        space: r.declared()?.space,
        meta,
        goal: exp.goal.clone(),
    }))
}

/// Per row and evaluation step: the step, minutes (step x the run's fastest seconds per step, mean over
/// seeds) and mIoU (%) per seed.
fn points(per_seed: &[RowMetrics]) -> Vec<(usize, f64, Vec<f64>)> {
    let curves: Vec<&learn::Curve> = per_seed.iter().filter_map(|m| m.curve.as_ref()).collect();
    let Some(first) = curves.first() else { return vec![] };
    first
        .points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let minutes =
                mean(&curves.iter().map(|c| p.step as f64 * c.fastest_seconds_per_step() / 60.0).collect::<Vec<_>>());
            let miou = curves.iter().filter_map(|c| c.points.get(i)).map(|q| 100.0 * q.scores.miou).collect();
            (p.step, minutes, miou)
        })
        .collect()
}

pub fn run(ctx: &Ctx, spec: &Spec) -> Result<()> {
    let (_, files, _) =
        learn::training_files(spec.target).with_context(|| format!("{} has no experiment files", spec.target))?;
    let found: Vec<Option<Measured>> = files.iter().map(|f| measure(ctx, spec, f)).collect::<Result<_>>()?;
    let measured: Vec<Measured> = found.into_iter().flatten().collect();
    if measured.is_empty() {
        bail!(
            "{}: no run of any row is stored yet in {} (run `cargo xtask reproduce {}` to train them)",
            spec.target,
            ctx.out.join("runs").display(),
            spec.target
        );
    }
    std::fs::create_dir_all(ctx.out.join("figures")).context("creating the figures folder")?;
    let mut tables = Vec::new();
    let mut figures = Vec::new();
    let mut claims = Vec::new();
    let mut meta = std::collections::BTreeMap::new();
    for m in &measured {
        // The fewest seeds any shown row rests on (every row has all of them unless --stored left some out).
        let seeds = m.runs.iter().map(Vec::len).min().unwrap_or(0);
        let (mut name, mut step, mut minutes, mut mu, mut sdev, mut lo, mut hi, mut ci, mut nseeds) =
            (vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
        let (mut series, mut errors) = (Vec::new(), Vec::new());
        for (row, per_seed) in m.rows.iter().zip(&m.runs) {
            let pts = points(per_seed);
            for (k, (s, t, v)) in pts.iter().enumerate() {
                name.push(row.clone());
                nseeds.push(Some(v.len() as f64));
                step.push(Some(*s as f64));
                minutes.push(Some(*t));
                mu.push(Some(mean(v)));
                sdev.push((v.len() > 1).then(|| sd(v)));
                lo.push(v.iter().copied().reduce(f64::min));
                hi.push(v.iter().copied().reduce(f64::max));
                // The first seed's bootstrap interval over validation scans: how tightly one run is measured.
                let b = per_seed[0].curve.as_ref().and_then(|c| c.points.get(k)).map(|p| p.intervals.miou);
                ci.push(b.map_or("-".into(), |[a, z]| format!("[{:.1}, {:.1}]", 100.0 * a, 100.0 * z)));
            }
            series.push((row.clone(), pts.iter().map(|(_, t, v)| (*t, mean(v))).collect()));
            // The 95% interval over seeds of each point's mean (none for one seed).
            errors.push(
                pts.iter().map(|(_, _, v)| less_core::verdict::MeanInterval::of(v).and_then(|m| m.interval)).collect(),
            );
        }
        tables.push(Table::new(
            format!("points-{}", m.paper),
            format!(
                "{}: fully supervised mIoU (%) on the validation scans scored, against training steps and minutes, over the \
                 seeds stored ({} asked for). Minutes are steps times the run's fastest measured seconds per step (its fastest \
                 training segment of at least 10 steps, evaluation excluded: builds or other runs on the same 2 cores only slow \
                 a segment), mean over seeds; the interval is the first seed's 95% bootstrap interval over the validation scans.",
                m.dataset, m.seeds
            ),
            vec![
                Column::str(spec.row, name),
                Column::f64("step", step, 0),
                Column::f64("minutes", minutes, 1),
                Column::f64("seeds", nseeds, 0),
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
            let per_class: Vec<f64> = (1..=classes)
                .map(|c| mean(&per_seed.iter().map(|r| 100.0 * r.scores.iou[c]).collect::<Vec<_>>()))
                .collect();
            at_zero.push((
                row.clone(),
                per_seed.iter().map(|r| (1..=classes).filter(|&c| r.scores.iou[c] <= 0.0).count()).max().unwrap_or(0),
            ));
            cols.push(Column::f64(row.clone(), per_class.into_iter().map(Some), 1));
        }
        tables.push(Table::new(
            format!("classes-{}", m.paper),
            format!("{}: IoU (%) per class at the last step, mean over seeds.", m.dataset),
            cols,
        )?);

        let png = format!("figures/{}-{}.png", spec.target, m.paper);
        let svg = format!("figures/{}-{}.svg", spec.target, m.paper);
        line_chart(
            &LineChart {
                title: format!("{}: mIoU against training minutes", m.dataset),
                series,
                x_label: "training minutes on this host at each run's fastest pace (mean over seeds)".into(),
                y_label: "mIoU % (mean over seeds)".into(),
                log_x: false,
                errors,
            },
            &ctx.out.join(&png),
            &ctx.out.join(&svg),
        )?;
        figures.push(Figure { caption: format!("{}: one line per {}, mIoU (mean over seeds) at each evaluated step; whiskers span its 95% interval over the seeds.", m.dataset, spec.row), png, svg: Some(svg) });

        if let Some(goal) = &m.goal {
            // Every evaluated point of every row, over its seeds, with the most classes at 0 IoU in one seed.
            let mut pts = Vec::new();
            for (row, per_seed) in m.rows.iter().zip(&m.runs) {
                let classes = m.space.num_classes();
                for (k, (_, minutes, miou)) in points(per_seed).into_iter().enumerate() {
                    let zeros = |c: &learn::Curve| {
                        c.points.get(k).map_or(0, |p| (1..=classes).filter(|&j| p.scores.iou[j] <= 0.0).count())
                    };
                    let zero_classes = per_seed.iter().filter_map(|r| r.curve.as_ref()).map(zeros).max().unwrap_or(0);
                    pts.push(less_core::verdict::GoalPoint { row: row.clone(), minutes, miou, zero_classes });
                }
            }
            let (verdict, best) = less_core::verdict::reaches(goal, &pts);
            let evidence = match best {
                Some(p) => {
                    let stat = less_core::verdict::MeanInterval::of(&p.miou).expect("a best point has values");
                    let iv =
                        stat.interval.map_or(String::new(), |[lo, hi]| format!(", 95% interval {lo:.1} to {hi:.1}"));
                    format!(
                        "best mean within {} min: {} at {:.1} min, {:.1}{iv} against {}, n = {}; {} class(es) at 0 IoU there in its worst seed",
                        goal.within_minutes, p.row, p.minutes, stat.mean, goal.miou, stat.n, p.zero_classes
                    )
                }
                None => format!("no evaluated step within {} minutes", goal.within_minutes),
            };
            claims.push(Claim { text: goal.text.clone(), held: verdict.held(), evidence, seeds: Some(seeds) });
        }
        meta.extend(m.meta.iter().map(|(k, v)| (format!("{}: {k}", m.dataset), v.clone())));
    }
    let missing: Vec<String> =
        measured.iter().flat_map(|m| m.missing.iter().map(move |x| format!("{} ({})", x, m.dataset))).collect();
    meta.insert("profile".into(), ctx.profile.name().to_string());
    meta.insert("commit".into(), crate::data::commit());
    let mut notes = learn::quick_note(ctx);
    notes.push(spec.note.into());
    if !missing.is_empty() {
        notes.push(format!(
            "Rendered with --stored from the runs finished so far; not stored yet, so not shown: {}. A claim over fewer than \
             three seeds is not decided.",
            missing.join("; ")
        ));
    }
    Report {
        target: spec.target.into(),
        title: spec.title.into(),
        summary: spec.summary.into(),
        tables,
        claims,
        figures,
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

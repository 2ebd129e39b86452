//! The clicks curve (beyond the paper, its future work of Sec. 5): mIoU against the clicks spent, for LESS
//! (random whole components below its full budget, by a random worth per click), random points and the model-in-the-loop
//! policy ([`less_core::inloop`]), from the rows of `experiments/clicks.toml` trained by [`crate::learn`]. With
//! `--clicks-log`, a person's log too: the full LESS model trained on the part of the log made within each
//! quarter of its annotation time (`labels = { clicks-within = ... }`), against annotator minutes.

use anyhow::{bail, Context, Result};
use less_core::dataset::clicks::{self, AnnotationCost};
use less_core::experiment::LabelSource;
use less_core::labels::LabelQuality;
use less_core::learning::LabelBudget;
use less_core::rows::Selection;
use less_report::{line_chart, Column, Figure, LineChart, Report, Table};

use crate::ctx::Ctx;
use crate::learn;

/// The three curves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Policy {
    Less,
    RandomPoints,
    InLoop,
    /// A person's clicks (`--clicks-log`), cut by annotation time.
    Human,
}

impl Policy {
    fn name(self) -> &'static str {
        match self {
            Policy::Less => "LESS (random components below all)",
            Policy::RandomPoints => "random points",
            Policy::InLoop => "model in the loop",
            Policy::Human => "a person's clicks",
        }
    }
}

/// The rows of a person's log: the file's full LESS row (its settings) on the clicks made within 1/4, 1/2, 3/4
/// and all of the log's annotation time, and what the log cost.
fn human_rows(
    exp: &less_core::experiment::Experiment,
    path: &std::path::Path,
    dir: &std::path::Path,
) -> Result<(Vec<less_core::experiment::RowSpec>, AnnotationCost)> {
    let log = dir.join(clicks::LOG_FILE);
    let (records, _, _) = clicks::read_log(&log).with_context(|| format!("--clicks-log {}", dir.display()))?;
    let cost = clicks::annotation_cost(&records)
        .with_context(|| format!("{}: the click log holds no clicks", log.display()))?;
    let Some(full) =
        exp.rows.iter().find(|r| r.labels == LabelSource::Less && r.inloop.is_none() && !r.set.contains_key("budget"))
    else {
        bail!("{}: --clicks-log trains like the full LESS row (labels = \"less\" at its own budget), and the file has none", path.display());
    };
    let total = (cost.seconds.ceil() as u64).max(1);
    let rows = (1..=4u64)
        .map(|q| {
            let seconds = (total * q).div_ceil(4);
            less_core::experiment::RowSpec {
                name: format!(
                    "a person's clicks, first {:.1} of {:.1} min",
                    seconds as f64 / 60.0,
                    total as f64 / 60.0
                ),
                labels: LabelSource::ClicksWithin { clicks: dir.to_path_buf(), seconds },
                paper_miou: None,
                ..full.clone()
            }
        })
        .collect();
    Ok((rows, cost))
}

pub fn run(ctx: &Ctx) -> Result<()> {
    let (path, mut exp, r) = learn::load_target(ctx, "clicks")?;
    let human = match &ctx.clicks_log {
        Some(dir) => {
            let (rows, cost) = human_rows(&exp, &path, dir)?;
            exp.rows.extend(rows);
            Some((dir.clone(), cost))
        }
        None => None,
    };
    let seeds = learn::seeds_for(ctx, &exp);
    let seeded = learn::run_seeds(ctx, &r, &exp, &path, seeds)?;
    let per_seed = &seeded.per_seed;
    let rows = per_seed[0].clone();
    let stat: Vec<_> = (0..rows.len()).map(|k| learn::over_seeds(per_seed, k, |m| 100.0 * m.scores.miou)).collect();
    let mut policy = Vec::new();
    let mut share = Vec::new();
    for row in &exp.rows {
        let budget = exp.row_learning(&path, row, ctx.profile)?.budget.normalized();
        policy.push(match (&row.labels, &row.inloop) {
            (LabelSource::Less, None) => Policy::Less,
            (LabelSource::Less, Some(_)) => Policy::InLoop,
            (LabelSource::RandomPoints, None) => Policy::RandomPoints,
            (LabelSource::ClicksWithin { .. }, None) => Policy::Human,
            _ => bail!(
                "{}: row `{}`: the clicks curve has LESS, random-points and model-in-the-loop rows only",
                path.display(),
                row.name
            ),
        });
        share.push(match budget {
            // A person's clicks are not a share of the simulated annotator's.
            _ if *policy.last().expect("pushed above") == Policy::Human => f64::NAN,
            LabelBudget::LessClicks => 1.0,
            LabelBudget::LessShare(f) => f,
            LabelBudget::Share(_) => {
                bail!("{}: row `{}`: the clicks curve's budgets are shares of LESS's clicks", path.display(), row.name)
            }
        });
    }
    // A person's rows by the annotation time they train on.
    let minutes: Vec<Option<f64>> = exp
        .rows
        .iter()
        .map(|r| match r.labels {
            LabelSource::ClicksWithin { seconds, .. } => Some(seconds as f64 / 60.0),
            _ => None,
        })
        .collect();
    let miou: Vec<f64> = stat.iter().map(|m| m.map_or(f64::NAN, |m| m.mean)).collect();
    let clicks: Vec<f64> = rows.iter().map(|m| m.sparse_points as f64).collect();
    let table = Table::new(
        "clicks",
        "mIoU on the validation sequence against the clicks spent on the training sequences, mean over the seeds (each \
         draws the clicks and the training anew; ± is the half-width of the 95% interval of the mean, none for one \
         seed; the label counts are seed 0's). Clicks are the points \
         with a sparse label. Below its full budget LESS labels random whole components, taken by a uniform random \
         worth per click (so cheap single-class components come first, as for the model); the model in the loop \
         keeps the round before it and adds the components its model scores highest per click. Weak labels equal \
         to propagated ones mean that only single-class components were labeled.",
        vec![
            Column::str("row", exp.rows.iter().map(|r| r.name.clone())),
            Column::str("policy", policy.iter().map(|p| p.name().to_string())),
            Column::f64("share of LESS's clicks", share.iter().map(|&s| s.is_finite().then_some(s)), 3),
            Column::f64("annotator minutes", minutes.iter().copied(), 1),
            Column::f64("clicks", clicks.iter().map(|&c| Some(c)), 0),
            Column::f64("weak labels", rows.iter().map(|m| Some(m.weak_points as f64)), 0),
            Column::f64("propagated labels", rows.iter().map(|m| Some(m.propagated_points as f64)), 0),
            Column::f64("propagated correct %", rows.iter().map(|m| m.quality_percent(|q| LabelQuality::share(q.propagated_correct, q.propagated))), 1),
            Column::f64("mIoU %", miou.iter().map(|&v| v.is_finite().then_some(v)), 1),
            Column::f64("± 95% over seeds", stat.iter().map(|m| learn::half_width(*m)), 1),
            Column::f64("seeds", stat.iter().map(|m| m.map(|m| m.n as f64)), 0),
        ],
    )?;

    // The curves: each policy's rows by share; the model in the loop starts from its first round's model row
    // and ends at LESS's full budget, where it labels every component as LESS does.
    let series_of = |p: Policy| -> Vec<usize> {
        let mut v: Vec<usize> = (0..rows.len()).filter(|&k| policy[k] == p).collect();
        v.sort_by(|&a, &b| share[a].total_cmp(&share[b]));
        v
    };
    let less_rows = series_of(Policy::Less);
    let mut loop_rows = series_of(Policy::InLoop);
    if let Some(first) = loop_rows.first().copied() {
        let seed = &exp.rows[first].inloop.as_ref().expect("an in-loop row").model;
        let seed = exp.rows.iter().position(|r| &r.name == seed).expect("checked at parse");
        loop_rows.insert(0, seed);
    }
    if let Some(&full) = less_rows.iter().find(|&&k| share[k] == 1.0) {
        if loop_rows.last().is_some_and(|&k| share[k] < 1.0) {
            loop_rows.push(full);
        }
    }
    let curves = [
        (Policy::Less, less_rows.clone()),
        (Policy::RandomPoints, series_of(Policy::RandomPoints)),
        (Policy::InLoop, loop_rows),
    ];
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    line_chart(
        &LineChart {
            title: "mIoU against clicks".into(),
            series: curves
                .iter()
                .map(|(p, ks)| (p.name().to_string(), ks.iter().map(|&k| (clicks[k], miou[k])).collect()))
                .collect(),
            x_label: "clicks on the training sequences (log scale)".into(),
            y_label: "mIoU %".into(),
            log_x: true,
            errors: curves.iter().map(|(_, ks)| ks.iter().map(|&k| learn::whisker(stat[k])).collect()).collect(),
        },
        &ctx.out.join("figures/clicks.png"),
        &ctx.out.join("figures/clicks.svg"),
    )?;

    let mut figures = vec![Figure {
        caption: "mIoU against clicks, one curve per policy; the model-in-the-loop curve starts at the model of its first round and ends at LESS's full budget. Points are means over the seeds; whiskers span their 95% intervals (none for one seed).".into(),
        png: "figures/clicks.png".into(),
        svg: Some("figures/clicks.svg".into()),
    }];
    let mut notes = learn::quick_note(ctx);
    if let Some((dir, cost)) = &human {
        let ks: Vec<(usize, f64)> = minutes.iter().enumerate().filter_map(|(k, m)| m.map(|m| (k, m))).collect();
        line_chart(
            &LineChart {
                title: "mIoU against annotator minutes".into(),
                series: vec![(Policy::Human.name().to_string(), ks.iter().map(|&(k, m)| (m, miou[k])).collect())],
                x_label: "annotation time, minutes (the tool's wall time)".into(),
                y_label: "mIoU %".into(),
                log_x: false,
                errors: vec![ks.iter().map(|&(k, _)| learn::whisker(stat[k])).collect()],
            },
            &ctx.out.join("figures/clicks-minutes.png"),
            &ctx.out.join("figures/clicks-minutes.svg"),
        )?;
        figures.push(Figure {
            caption: "mIoU against annotator minutes: the full LESS model trained on the clicks a person had made after each quarter of the log's time (means over the seeds, which move the training only: the clicks and their components are the log's).".into(),
            png: "figures/clicks-minutes.png".into(),
            svg: Some("figures/clicks-minutes.svg".into()),
        });
        notes.push(format!(
            "A person's log, {}: {:.1} min of annotation, {} records ({} clicks standing after the undos) on {} components; a median {:.1} s per click and {:.1} s per component. The time is the tool's wall time while it ran, idle time included.",
            dir.display(),
            cost.seconds / 60.0,
            cost.records,
            cost.effective_clicks,
            cost.components,
            cost.median_seconds_per_click,
            cost.median_seconds_per_component
        ));
    }

    // The claims as the file declares them (rows compared at the same share of LESS's clicks), decided over the
    // seeds.
    let claims = learn::compare_claims(&exp, per_seed, r.declared()?.space);

    let mut meta = learn::rows_meta(ctx, &exp, &path, &rows, &r)?;
    learn::seed_runs_meta(&mut meta, &exp, &seeded);
    for (row, m) in exp.rows.iter().zip(&rows) {
        let spath = ctx.out.join("runs").join(&m.run).join("selection.json");
        if spath.is_file() {
            let s: Selection = serde_json::from_str(&std::fs::read_to_string(&spath)?)
                .with_context(|| format!("parsing {}", spath.display()))?;
            meta.insert(
                format!("selection: {}", row.name),
                format!(
                    "{} of {} clicks ({} kept from the round before), chosen by {}",
                    s.clicks, s.budget, s.kept_clicks, s.chooser
                ),
            );
        }
    }
    Report {
        target: exp.target.clone(),
        title: exp.title.clone(),
        summary: format!(
            "{}. The paper names this as future work and reports no numbers, so every row is ours. The same backbone, \
             steps and seeds for every row; only the labels differ. Rows on LESS's components train the full LESS model \
             (weak and propagated labels, prototypes), random points their sparse labels.",
            exp.paper_ref
        ),
        tables: vec![table],
        claims,
        figures,
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

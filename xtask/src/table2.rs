//! Tables 2, 3 and S1 (paper Sec. 4.2): our fully supervised model and the full LESS model at the paper's
//! budgets, trained by [`crate::learn`] from `experiments/table2.toml` (SemanticKITTI-like) and
//! `experiments/table3.toml` (nuScenes-like, also Table S1), listed below the published methods. The
//! published rows are literature, marked as not run here; only the rows marked "ours" were measured.

use anyhow::{bail, Result};
use less_report::{bar_chart, BarChart, Column, Figure, Report, Table};
use serde::Deserialize;

use crate::ctx::Ctx;
use crate::learn::{self, RowMetrics};

/// A published row of the paper's table.
#[derive(Deserialize)]
struct Literature {
    method: String,
    annotation: String,
    miou: f64,
    #[serde(default)]
    iou: Vec<f64>,
}

const LITERATURE: &str = "paper (literature, not run here)";

pub fn run(ctx: &Ctx, target: &str) -> Result<()> {
    let (path, exp, r) = learn::load_target(ctx, target)?;
    let seeds = learn::seeds_for(ctx, &exp);
    let seeded = learn::run_seeds(ctx, &r, &exp, &path, seeds)?;
    let per_seed = &seeded.per_seed;
    let rows = per_seed[0].clone();
    // Row k's statistic over the seeds, in percent.
    let mean =
        |k: usize, f: &dyn Fn(&RowMetrics) -> f64| learn::over_seeds(per_seed, k, |m| 100.0 * f(m)).map(|m| m.mean);
    let space = r.declared()?.space;
    let classes = space.class_names();
    let annotation: Vec<String> = exp.paper_list(&path, "annotation")?;
    if annotation.len() != exp.rows.len() {
        bail!("{}: [paper].annotation needs one entry per row ({})", path.display(), exp.rows.len());
    }
    let per_class = target != "table3";
    let lit: Vec<Literature> =
        exp.paper_list(&path, if target == "tableS1" { "literature_per_class" } else { "literature" })?;
    if per_class {
        if let Some(l) = lit.iter().find(|l| l.iou.len() != classes.len()) {
            bail!(
                "{}: literature row `{}` has {} per-class values for {} classes",
                path.display(),
                l.method,
                l.iou.len(),
                classes.len()
            );
        }
    }
    let ours: Vec<(usize, &RowMetrics)> =
        exp.rows.iter().zip(&rows).enumerate().filter(|(_, (s, _))| !s.auxiliary).map(|(k, (_, m))| (k, m)).collect();

    let mut method: Vec<String> = lit.iter().map(|l| l.method.clone()).collect();
    let mut annot: Vec<String> = lit.iter().map(|l| l.annotation.clone()).collect();
    let mut source: Vec<String> = vec![LITERATURE.to_string(); lit.len()];
    let mut share: Vec<Option<f64>> = vec![None; lit.len()];
    let mut miou: Vec<Option<f64>> = lit.iter().map(|l| Some(l.miou)).collect();
    let mut half: Vec<Option<f64>> = vec![None; lit.len()];
    let mut iou: Vec<Vec<Option<f64>>> =
        (0..classes.len()).map(|c| lit.iter().map(|l| l.iou.get(c).copied()).collect()).collect();
    for &(k, m) in &ours {
        method.push(exp.rows[k].name.clone());
        annot.push(annotation[k].clone());
        source.push(format!("ours, run here ({})", r.name));
        share.push(Some(100.0 * m.sparse_share()));
        miou.push(mean(k, &|m| m.scores.miou));
        half.push(learn::half_width(learn::over_seeds(per_seed, k, |m| 100.0 * m.scores.miou)));
        for (c, col) in iou.iter_mut().enumerate() {
            col.push(mean(k, &|m| m.scores.iou[c + 1]));
        }
    }
    let mut cols = vec![
        Column::str("method", method),
        Column::str("annotation", annot),
        Column::str("source", source),
        Column::f64("labelled points % (ours)", share, 3),
        Column::f64("mIoU %", miou, 1),
        Column::f64("± 95% over seeds (ours)", half, 1),
    ];
    if per_class {
        for (c, name) in classes.iter().enumerate() {
            cols.push(Column::f64(*name, iou[c].clone(), 1));
        }
    }
    let caption = format!(
        "Validation mIoU{} (%). Rows marked \"{LITERATURE}\" are the paper's published numbers on the real dataset; \
         the rows marked \"ours\" were trained and scored here on the {} data, so the two kinds are not comparable \
         number for number; ours are means over {seeds} seed(s), each drawing the clicks and the training anew (± is \
         the half-width of the 95% interval of the mean mIoU, none for one seed). Our annotation column names the \
         paper's budget each row follows; the labelled share is what seed 0's campaign actually clicked.",
        if per_class { " and per-class IoU" } else { "" },
        r.name
    );
    let table = Table::new(target, caption, cols)?;

    // The claims of Sec. 4.2 as the file declares them, decided over the seeds.
    let claims = learn::compare_claims(&exp, per_seed, space);

    std::fs::create_dir_all(ctx.out.join("figures"))?;
    let figure = if target == "tableS1" {
        vec![]
    } else {
        let name = format!("{target}.png");
        bar_chart(
            &BarChart {
                title: format!(
                    "{}: mIoU (%) of our rows beside the paper's",
                    exp.title.split(':').next().unwrap_or(target)
                ),
                categories: ours.iter().map(|(k, _)| exp.rows[*k].name.clone()).collect(),
                series: vec![
                    ("ours".into(), ours.iter().map(|(k, _)| mean(*k, &|m| m.scores.miou)).collect()),
                    ("paper".into(), ours.iter().map(|(k, _)| exp.rows[*k].paper_miou).collect()),
                ],
                y_label: "mIoU %".into(),
                log_y: false,
                errors: vec![
                    ours.iter()
                        .map(|(k, _)| learn::whisker(learn::over_seeds(per_seed, *k, |m| 100.0 * m.scores.miou)))
                        .collect(),
                    vec![],
                ],
            },
            &ctx.out.join("figures").join(&name),
            &ctx.out.join(format!("figures/{target}.svg")),
        )?;
        vec![Figure { caption: "mIoU of our rows beside the paper's number for the same setting. Ours is the mean over the seeds; whiskers span its 95% interval (none for one seed).".into(), png: format!("figures/{name}"), svg: Some(format!("figures/{target}.svg")) }]
    };

    let mut meta = learn::rows_meta(ctx, &exp, &path, &rows, &r)?;
    learn::seed_runs_meta(&mut meta, &exp, &seeded);
    let mut notes = vec![
        "Only the rows marked \"ours\" were run here; every other row is copied from the paper (paper/tables.toml) for context.".to_string(),
        "The LESS rows are the full model: weak and propagated labels, prototypes, and the multi-scan distillation fine-tune (the auxiliary student and teacher rows are listed in the meta).".to_string(),
    ];
    notes.extend(learn::quick_note(ctx));
    Report {
        target: target.to_string(),
        title: learn::report_title(target, &exp.title),
        summary: format!(
            "{}. Our fully supervised model and LESS at the paper's budgets, below the published methods.",
            exp.paper_ref
        ),
        tables: vec![table],
        claims,
        figures: figure,
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

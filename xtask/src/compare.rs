//! Tables 2, 3 and S1 (paper Sec. 4.2): our fully supervised model and the full LESS model at the paper's
//! budgets, trained by [`crate::learn`] from `experiments/table2.toml` (SemanticKITTI-like) and
//! `experiments/table3.toml` (nuScenes-like, also Table S1), listed below the published methods. The
//! published rows are literature, marked as not run here; only the rows marked "ours" were measured.

use anyhow::{bail, Result};
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};
use serde::Deserialize;

use crate::learn::{self, RowMetrics};
use crate::Ctx;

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
    let file = if target == "table2" { "table2" } else { "table3" };
    let (path, exp, r) = learn::load_single(ctx, "experiments", file)?;
    let rows = learn::run_rows(ctx, &r, &exp, &path)?;
    let space = r.declared()?.space;
    let classes = space.class_names();
    let annotation: Vec<String> = exp.paper_list(&path, "annotation")?;
    if annotation.len() != exp.rows.len() {
        bail!("{}: [paper].annotation needs one entry per row ({})", path.display(), exp.rows.len());
    }
    let per_class = target != "table3";
    let lit: Vec<Literature> = exp.paper_list(&path, if target == "tableS1" { "literature_per_class" } else { "literature" })?;
    if per_class {
        if let Some(l) = lit.iter().find(|l| l.iou.len() != classes.len()) {
            bail!("{}: literature row `{}` has {} per-class values for {} classes", path.display(), l.method, l.iou.len(), classes.len());
        }
    }
    let ours: Vec<(usize, &RowMetrics)> = exp.rows.iter().zip(&rows).enumerate().filter(|(_, (s, _))| !s.auxiliary).map(|(k, (_, m))| (k, m)).collect();
    let pct = |v: f64| Some(100.0 * v);

    let mut method: Vec<String> = lit.iter().map(|l| l.method.clone()).collect();
    let mut annot: Vec<String> = lit.iter().map(|l| l.annotation.clone()).collect();
    let mut source: Vec<String> = vec![LITERATURE.to_string(); lit.len()];
    let mut share: Vec<Option<f64>> = vec![None; lit.len()];
    let mut miou: Vec<Option<f64>> = lit.iter().map(|l| Some(l.miou)).collect();
    let mut iou: Vec<Vec<Option<f64>>> = (0..classes.len()).map(|c| lit.iter().map(|l| l.iou.get(c).copied()).collect()).collect();
    for &(k, m) in &ours {
        method.push(exp.rows[k].name.clone());
        annot.push(annotation[k].clone());
        source.push(format!("ours, run here ({})", r.name));
        share.push(Some(100.0 * m.sparse_share()));
        miou.push(pct(m.scores.miou));
        for (c, col) in iou.iter_mut().enumerate() {
            col.push(pct(m.scores.iou[c + 1]));
        }
    }
    let mut cols = vec![
        Column::str("method", method),
        Column::str("annotation", annot),
        Column::str("source", source),
        Column::f64("labelled points % (ours)", share, 3),
        Column::f64("mIoU %", miou, 1),
    ];
    if per_class {
        for (c, name) in classes.iter().enumerate() {
            cols.push(Column::f64(*name, iou[c].clone(), 1));
        }
    }
    let caption = format!(
        "Validation mIoU{} (%). Rows marked \"{LITERATURE}\" are the paper's published numbers on the real dataset; \
         the rows marked \"ours\" were trained and scored here on the {} data, so the two kinds are not comparable \
         number for number. Our annotation column names the paper's budget each row follows; the labelled share is \
         what our campaign actually clicked.",
        if per_class { " and per-class IoU" } else { "" },
        r.name
    );
    let table = Table::new(target, caption, cols)?;

    // Claims on our rows: the ratios the paper's numbers show, with stated thresholds.
    let fully: Vec<f64> = lit.iter().filter(|l| l.annotation == "100%").filter(|l| {
        exp.paper.get("fully_supervised").and_then(|v| v.as_str()).is_some_and(|f| f == l.method)
    }).map(|l| l.miou).collect();
    let find = |a: &str| ours.iter().find(|(k, _)| annotation[*k] == a).map(|(_, m)| 100.0 * m.scores.miou);
    let paper_less = |a: &str| lit.iter().find(|l| l.method == "LESS" && l.annotation == a).map(|l| l.miou);
    let budgets: Vec<String> = ours.iter().map(|(k, _)| annotation[*k].clone()).filter(|a| a != "100%").collect();
    let mut claims = Vec::new();
    if let (Some(full), Some(low)) = (find("100%"), budgets.first()) {
        if let Some(ours_low) = find(low) {
            let paper_ratio = match (paper_less(low), fully.first()) {
                (Some(p), Some(f)) => format!("paper: {p:.1} vs {f:.1}, {:.0}%", 100.0 * p / f),
                _ => "paper: not stated".into(),
            };
            claims.push(Claim {
                text: format!("LESS at {low} keeps at least 90% of the fully supervised mIoU ({paper_ratio})"),
                held: Some(ours_low >= 0.9 * full),
                evidence: format!("ours: {ours_low:.1} vs {full:.1}, {:.0}%", 100.0 * ours_low / full.max(1e-9)),
                seeds: None,
            });
        }
    }
    if budgets.len() == 2 {
        let (a, b) = (&budgets[0], &budgets[1]);
        if let (Some(x), Some(y), Some(pa), Some(pb)) = (find(a), find(b), paper_less(a), paper_less(b)) {
            claims.push(Claim {
                text: format!("LESS at {a} and at {b} come in the paper's order ({a} {pa:.1}, {b} {pb:.1})"),
                held: Some((x > y) == (pa > pb)),
                evidence: format!("ours: {a} {x:.1}, {b} {y:.1}"),
                seeds: None,
            });
        }
    }

    std::fs::create_dir_all(ctx.out.join("figures"))?;
    let figure = if target == "tableS1" {
        vec![]
    } else {
        let name = format!("{target}.png");
        bar_chart(
            &BarChart {
                title: format!("{}: mIoU (%) of our rows beside the paper's", exp.title.split(':').next().unwrap_or(target)),
                categories: ours.iter().map(|(k, _)| exp.rows[*k].name.clone()).collect(),
                series: vec![
                    ("ours".into(), ours.iter().map(|(_, m)| pct(m.scores.miou)).collect()),
                    ("paper".into(), ours.iter().map(|(k, _)| exp.rows[*k].paper_miou).collect()),
                ],
                y_label: "mIoU %".into(),
                log_y: false,
            },
            &ctx.out.join("figures").join(&name),
            &ctx.out.join(format!("figures/{target}.svg")),
        )?;
        vec![Figure { caption: "mIoU of our rows beside the paper's number for the same setting.".into(), png: format!("figures/{name}"), svg: Some(format!("figures/{target}.svg")) }]
    };

    let meta = learn::rows_meta(ctx, &exp, &path, &rows, &r)?;
    let mut notes = vec![
        "Only the rows marked \"ours\" were run here; every other row is copied from the paper (paper/tables.toml) for context.".to_string(),
        "The LESS rows are the full model: weak and propagated labels, prototypes, and the multi-scan distillation fine-tune (the auxiliary student and teacher rows are listed in the meta).".to_string(),
    ];
    notes.extend(learn::quick_note(ctx));
    Report {
        target: target.to_string(),
        title: if target == "tableS1" { "Table S1: nuScenes validation per class".into() } else { exp.title.clone() },
        summary: format!("{}. Our fully supervised model and LESS at the paper's budgets, below the published methods.", exp.paper_ref),
        tables: vec![table],
        claims,
        figures: figure,
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

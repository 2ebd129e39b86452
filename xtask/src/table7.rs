//! Table 7 and Table S4, multi-scan distillation (paper Sec. 3.6 and 4.5): the rows of
//! `experiments/table7.toml` (single-scan student before, multi-scan teacher, single-scan student after the
//! distillation fine-tune) trained by [`crate::learn`]; Table 7 shows the mIoU and the bicycle IoU, Table S4
//! every class, each beside the paper's.


use anyhow::{bail, Result};
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};

use crate::learn::{self, RowMetrics};
use crate::Ctx;

pub fn run(ctx: &Ctx, target: &str) -> Result<()> {
    let (path, exp, r) = learn::load_single(ctx, "experiments", "table7")?;
    let r = &r;
    let rows = learn::run_rows(ctx, r, &exp, &path)?;
    if rows.len() != 3 {
        bail!("{}: table7 needs three rows (before, teacher, after), found {}", path.display(), rows.len());
    }
    let space = LabelSpace::SemanticKitti;
    let classes: Vec<String> = space.class_names().iter().map(|s| s.to_string()).collect();
    let pct = |v: f64| Some(100.0 * v);
    let names: Vec<String> = exp.rows.iter().map(|r| r.name.clone()).collect();
    let bicycle = space.class_id("bicycle").expect("a SemanticKITTI class") as usize;
    let paper_bicycle: Vec<f64> = exp.paper_list(&path, "bicycle")?;
    let paper_iou: Vec<Vec<f64>> = ["iou_before", "iou_teacher", "iou_after"].iter().map(|k| exp.paper_list(&path, k)).collect::<Result<_, _>>()?;
    let rare: Vec<String> = exp.paper_list(&path, "rare")?;
    let (table, figure) = if target == "table7" {
        let t = Table::new(
            "table7",
            "mIoU and bicycle IoU (%) on the validation sequence; the teacher is scored on the centre scan's points of \
             its fused input.",
            vec![
                Column::str("model", names.clone()),
                Column::f64("mIoU (ours)", rows.iter().map(|m| pct(m.scores.miou)), 1),
                Column::f64("mIoU (paper)", exp.rows.iter().map(|r| r.paper_miou), 1),
                Column::f64("bicycle (ours)", rows.iter().map(|m| pct(m.scores.iou[bicycle])), 1),
                Column::f64("bicycle (paper)", paper_bicycle.iter().map(|&v| Some(v)), 1),
            ],
        )?;
        (t, "table7")
    } else {
        let mut cols = vec![Column::str("class", classes.iter().cloned().chain(["mIoU".to_string()]))];
        for (k, (name, m)) in names.iter().zip(&rows).enumerate() {
            cols.push(Column::f64(format!("{name} (ours)"), (1..=classes.len()).map(|c| pct(m.scores.iou[c])).chain([pct(m.scores.miou)]), 1));
            cols.push(Column::f64(
                format!("{name} (paper)"),
                paper_iou[k].iter().map(|&v| Some(v)).chain([exp.rows[k].paper_miou]),
                1,
            ));
        }
        (Table::new("tableS4", "Per-class IoU (%) of the three models on the validation sequence.", cols)?, "tableS4")
    };
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    let shown: Vec<String> = if target == "table7" { vec!["mIoU".into(), "bicycle".into()] } else { classes.clone() };
    let value = |m: &RowMetrics, n: &str| if n == "mIoU" { pct(m.scores.miou) } else { space.class_id(n).map(|c| 100.0 * m.scores.iou[c as usize]) };
    bar_chart(
        &BarChart {
            title: format!("{}: single-scan before, teacher, after (%)", if target == "table7" { "Table 7" } else { "Table S4" }),
            categories: shown.clone(),
            series: names.iter().zip(&rows).map(|(n, m)| (n.clone(), shown.iter().map(|c| value(m, c)).collect())).collect(),
            y_label: "IoU %".into(),
            log_y: false,
        },
        &ctx.out.join(format!("figures/{figure}.png")),
        &ctx.out.join(format!("figures/{figure}.svg")),
    )?;
    let miou = |k: usize| 100.0 * rows[k].scores.miou;
    let rare_mean = |k: usize| learn::mean_iou(&rows[k], space, &rare);
    let claims = vec![
        Claim {
            text: "the multi-scan teacher beats the single-scan student (paper: 66.8 vs 64.9)".into(),
            held: Some(miou(1) > miou(0)),
            evidence: format!("{:.1} vs {:.1}", miou(1), miou(0)),
            seeds: None,
        },
        Claim {
            text: "distillation lifts the single-scan student (paper: 64.9 -> 66.0)".into(),
            held: Some(miou(2) > miou(0)),
            evidence: format!("{:.1} -> {:.1}", miou(0), miou(2)),
            seeds: None,
        },
        Claim {
            text: "the gain is largest on rare classes (paper: bicycle 45.6 -> 49.9)".into(),
            held: Some(rare_mean(2) > rare_mean(0) && rare_mean(2) - rare_mean(0) > miou(2) - miou(0)),
            evidence: format!("rare classes {:.1} -> {:.1}, all classes {:.1} -> {:.1}", rare_mean(0), rare_mean(2), miou(0), miou(2)),
            seeds: None,
        },
    ];
    let mut meta = learn::target_meta(ctx, &exp, &path, r)?;
    for (name, m) in names.iter().zip(&rows) {
        meta.insert(
            format!("row: {name}"),
            format!("{} training points, {} steps, final loss {:.3}; run {}, mIoU over present classes {:.1}", m.training_points, m.steps, m.final_loss,
                m.run, 100.0 * m.scores.miou_present),
        );
    }
    let mut notes = vec![
        "The teacher trains on fused clouds of five scans 0.5 s apart (every point of the centre scan, the other scans \
         voxel-subsampled to 40k points) with the time offset as an input channel; the student after is the student \
         before fine-tuned at lr 1e-4 with L_dis (T = 4) added to its losses."
            .to_string(),
    ];
    notes.extend(crate::learn::quick_note(ctx));
    Report {
        target: target.into(),
        title: if target == "table7" { exp.title.clone() } else { "Table S4: multi-scan distillation per class".into() },
        summary: format!("{}. Our polar-grid backbone on the synthetic SemanticKITTI-like data; the paper's numbers are Cylinder3D on SemanticKITTI.", exp.paper_ref),
        tables: vec![table],
        claims,
        figures: vec![Figure { caption: "Before, teacher, after.".into(), png: format!("figures/{figure}.png"), svg: Some(format!("figures/{figure}.svg")) }],
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

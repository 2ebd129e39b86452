//! Table 7 and Table S4, multi-scan distillation (paper Sec. 3.6 and 4.5): the rows of
//! `experiments/table7.toml` (single-scan student before, multi-scan teacher, single-scan student after the
//! distillation fine-tune) trained by [`crate::learn`]; Table 7 shows the mIoU and the bicycle IoU, Table S4
//! every class, each beside the paper's.

use anyhow::{bail, Result};
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Column, Figure, Report, Table};

use crate::ctx::Ctx;
use crate::learn::{self, RowMetrics};

pub fn run(ctx: &Ctx, target: &str) -> Result<()> {
    let (path, exp, r) = learn::load_target(ctx, target)?;
    let r = &r;
    let seeds = learn::seeds_for(ctx, &exp);
    let seeded = learn::run_seeds(ctx, r, &exp, &path, seeds)?;
    let per_seed = &seeded.per_seed;
    let rows = per_seed[0].clone();
    if rows.len() != 3 {
        bail!("{}: table7 needs three rows (before, teacher, after), found {}", path.display(), rows.len());
    }
    let space = LabelSpace::SemanticKitti;
    let classes: Vec<String> = space.class_names().iter().map(|s| s.to_string()).collect();
    // Row k's statistic over the seeds, in percent.
    let stat = |k: usize, f: &dyn Fn(&RowMetrics) -> f64| learn::over_seeds(per_seed, k, |m| 100.0 * f(m));
    let mean = |k: usize, f: &dyn Fn(&RowMetrics) -> f64| stat(k, f).map(|m| m.mean);
    let names: Vec<String> = exp.rows.iter().map(|r| r.name.clone()).collect();
    let bicycle = space.class_id("bicycle").expect("a SemanticKITTI class") as usize;
    let paper_bicycle: Vec<f64> = exp.paper_list(&path, "bicycle")?;
    let paper_iou: Vec<Vec<f64>> = ["iou_before", "iou_teacher", "iou_after"]
        .iter()
        .map(|k| exp.paper_list(&path, k))
        .collect::<Result<_, _>>()?;
    let (table, figure) = if target == "table7" {
        let t = Table::new(
            "table7",
            "mIoU and bicycle IoU (%) on the validation sequence, mean over the seeds (each draws the clicks and the \
             training anew; ± is the half-width of the 95% interval of the mean mIoU, none for one seed); the teacher \
             is scored on the centre scan's points of its fused input.",
            vec![
                Column::str("model", names.clone()),
                Column::f64("mIoU (ours)", (0..rows.len()).map(|k| mean(k, &|m| m.scores.miou)), 1),
                Column::f64(
                    "± 95% over seeds",
                    (0..rows.len()).map(|k| learn::half_width(stat(k, &|m| m.scores.miou))),
                    1,
                ),
                Column::f64("seeds", (0..rows.len()).map(|k| stat(k, &|m| m.scores.miou).map(|m| m.n as f64)), 0),
                Column::f64("mIoU (paper)", exp.rows.iter().map(|r| r.paper_miou), 1),
                Column::f64("bicycle (ours)", (0..rows.len()).map(|k| mean(k, &|m| m.scores.iou[bicycle])), 1),
                Column::f64("bicycle (paper)", paper_bicycle.iter().map(|&v| Some(v)), 1),
            ],
        )?;
        (t, "table7")
    } else {
        let mut cols = vec![Column::str("class", classes.iter().cloned().chain(["mIoU".to_string()]))];
        for (k, name) in names.iter().enumerate() {
            let iou = (1..=classes.len()).map(|c| mean(k, &|m| m.scores.iou[c]));
            cols.push(Column::f64(format!("{name} (ours)"), iou.chain([mean(k, &|m| m.scores.miou)]), 1));
            cols.push(Column::f64(
                format!("{name} (paper)"),
                paper_iou[k].iter().map(|&v| Some(v)).chain([exp.rows[k].paper_miou]),
                1,
            ));
        }
        (
            Table::new(
                "tableS4",
                "Per-class IoU (%) of the three models on the validation sequence, mean over the seeds.",
                cols,
            )?,
            "tableS4",
        )
    };
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    let shown: Vec<String> = if target == "table7" { vec!["mIoU".into(), "bicycle".into()] } else { classes.clone() };
    let value = |k: usize, n: &str| {
        if n == "mIoU" {
            stat(k, &|m| m.scores.miou)
        } else {
            space.class_id(n).and_then(|c| stat(k, &|m| m.scores.iou[c as usize]))
        }
    };
    bar_chart(
        &BarChart {
            title: format!(
                "{}: single-scan before, teacher, after (%)",
                if target == "table7" { "Table 7" } else { "Table S4" }
            ),
            categories: shown.clone(),
            series: names
                .iter()
                .enumerate()
                .map(|(k, n)| (n.clone(), shown.iter().map(|c| value(k, c).map(|m| m.mean)).collect()))
                .collect(),
            y_label: "IoU %".into(),
            log_y: false,
            errors: (0..names.len()).map(|k| shown.iter().map(|c| learn::whisker(value(k, c))).collect()).collect(),
        },
        &ctx.out.join(format!("figures/{figure}.png")),
        &ctx.out.join(format!("figures/{figure}.svg")),
    )?;
    // The claims of Sec. 4.5 as the file declares them, decided over the seeds.
    let claims = learn::compare_claims(&exp, per_seed, space);
    let mut meta = learn::target_meta(ctx, &exp, &path, r)?;
    learn::seed_runs_meta(&mut meta, &exp, &seeded);
    for (name, m) in names.iter().zip(&rows) {
        meta.insert(
            format!("row: {name}"),
            format!(
                "seed 0: {} training points, {} steps, final loss {:.3}; run {}, mIoU over present classes {:.1}",
                m.training_points,
                m.steps,
                m.final_loss,
                m.run,
                100.0 * m.scores.miou_present
            ),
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
        title: learn::report_title(target, &exp.title),
        summary: format!(
            "{}. Our polar-grid backbone on {}{} data; the paper's numbers are Cylinder3D on SemanticKITTI.",
            exp.paper_ref,
            if r.sim.is_some() { "the synthetic " } else { "" },
            r.name
        ),
        tables: vec![table],
        claims,
        figures: vec![Figure { caption: "Before, teacher, after: means over the seeds, whiskers spanning their 95% intervals (none for one seed).".into(), png: format!("figures/{figure}.png"), svg: Some(format!("figures/{figure}.svg")) }],
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

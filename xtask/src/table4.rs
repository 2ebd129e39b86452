//! Table 4, the ablation (paper Sec. 4.3): the rows of `ablations/table4.toml`, each an override of one base
//! experiment, trained at the same label budget by [`crate::learn`] and scored on the validation sequence,
//! with the paper's mIoU beside each row and the claims its text makes.

use anyhow::Result;
use less_core::experiment::LabelSource;
use less_report::{bar_chart, BarChart, Column, Figure, Report, Table};

use crate::ctx::Ctx;
use crate::learn;

fn mark(on: bool) -> &'static str {
    if on {
        "yes"
    } else {
        "-"
    }
}

pub fn run(ctx: &Ctx) -> Result<()> {
    let (path, exp, r) = learn::load_target(ctx, "table4")?;
    let r = &r;
    let seeds = learn::seeds_for(ctx, &exp);
    let seeded = learn::run_seeds(ctx, r, &exp, &path, seeds)?;
    let per_seed = &seeded.per_seed;
    let all = per_seed[0].clone();
    // The table's rows: every row but the auxiliary ones (the teacher the distillation row learns from).
    let shown: Vec<usize> = (0..exp.rows.len()).filter(|&k| !exp.rows[k].auxiliary).collect();
    let specs: Vec<&less_core::experiment::RowSpec> = shown.iter().map(|&k| &exp.rows[k]).collect();
    let rows: Vec<&learn::RowMetrics> = shown.iter().map(|&k| &all[k]).collect();
    // Each shown row's statistic over the seeds, in percent.
    let stat = |f: &dyn Fn(&learn::RowMetrics) -> f64| -> Vec<Option<less_core::verdict::MeanInterval>> {
        shown.iter().map(|&k| learn::over_seeds(per_seed, k, |m| 100.0 * f(m))).collect()
    };
    let miou = stat(&|m| m.scores.miou);
    let learnings: Vec<_> =
        specs.iter().map(|row| exp.row_learning(&path, row, ctx.profile)).collect::<Result<_, _>>()?;
    let pct = |v: f64| Some(100.0 * v);
    let n = rows.len();
    let flag = |f: &dyn Fn(usize) -> bool| (0..n).map(|k| mark(f(k)).to_string()).collect::<Vec<_>>();
    let terms = |k: usize| &learnings[k].train.terms;
    let preseg = |k: usize| specs[k].labels == LabelSource::Less;
    let cols = vec![
        Column::str("row", specs.iter().map(|r| r.name.clone())),
        Column::str("pre-seg", flag(&preseg)),
        Column::str("weak", flag(&|k| preseg(k) && terms(k).weak)),
        Column::str("propagated", flag(&|k| preseg(k) && terms(k).propagated)),
        Column::str("proto", flag(&|k| terms(k).proto)),
        Column::str("distill", flag(&|k| specs[k].distill.is_some())),
        Column::f64("sparse labels %", rows.iter().map(|m| pct(m.sparse_share())), 3),
        Column::f64("mIoU % (ours)", miou.iter().map(|m| m.map(|m| m.mean)), 1),
        Column::f64("± 95% over seeds", miou.iter().map(|m| learn::half_width(*m)), 1),
        Column::f64("seeds", miou.iter().map(|m| m.map(|m| m.n as f64)), 0),
        Column::f64("mIoU % (paper)", specs.iter().map(|r| r.paper_miou), 1),
    ];
    let table = Table::new(
        "table4",
        "Ablation on the validation sequence; every row spends the clicks LESS spends. The distillation row fine-tunes \
         the \"+ prototypes\" row against a multi-scan teacher (experiments/table7.toml has the same runs). mIoU is \
         the mean over the seeds, each of which draws the clicks and the training anew; ± is the half-width of its \
         95% Student-t interval (none for one seed).",
        cols,
    )?;
    let space = less_core::LabelSpace::SemanticKitti;
    let classes: Vec<String> = space.class_names().iter().map(|s| s.to_string()).collect();
    let mut per_class = vec![Column::str("class", classes.iter().cloned())];
    for (row, &k) in specs.iter().zip(&shown) {
        let iou =
            (1..=classes.len()).map(|c| learn::over_seeds(per_seed, k, |m| 100.0 * m.scores.iou[c]).map(|m| m.mean));
        per_class.push(Column::f64(row.name.clone(), iou, 1));
    }
    let per_class = Table::new(
        "per-class",
        "Per-class IoU (%) of each row on the validation sequence, mean over the seeds.",
        per_class,
    )?;
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    bar_chart(
        &BarChart {
            title: "Table 4: mIoU per ablation row (%)".into(),
            categories: specs.iter().map(|r| r.name.clone()).collect(),
            series: vec![
                ("ours".into(), miou.iter().map(|m| m.map(|m| m.mean)).collect()),
                ("paper".into(), specs.iter().map(|r| r.paper_miou).collect()),
            ],
            errors: vec![miou.iter().map(|m| learn::whisker(*m)).collect(), vec![]],
            y_label: "mIoU %".into(),
            log_y: false,
        },
        &ctx.out.join("figures/table4.png"),
        &ctx.out.join("figures/table4.svg"),
    )?;
    // The claims of Sec. 4.3 as the file declares them, decided over the seeds.
    let claims = learn::compare_claims(&exp, per_seed, space);
    let mut meta = learn::target_meta(ctx, &exp, &path, r)?;
    learn::seed_runs_meta(&mut meta, &exp, &seeded);
    for (row, m) in exp.rows.iter().zip(&all) {
        meta.insert(
            format!("row: {}", row.name),
            format!(
                "seed 0: {} sparse, {} propagated, {} weak of {} training points; {} steps; final loss {:.3}; run {}; mIoU over present classes {:.1}",
                m.sparse_points,
                m.propagated_points,
                m.weak_points,
                m.training_points,
                m.steps,
                m.final_loss,
                m.run,
                100.0 * m.scores.miou_present
            ),
        );
    }
    let mut notes = vec![
        "Our backbone is the default polar-grid network trained for the profile's steps on 2 CPU cores, not Cylinder3D \
         trained to convergence on a GPU; compare the order of the rows and the size of the gaps, not the digits."
            .to_string(),
    ];
    notes.extend(learn::quick_note(ctx));
    Report {
        target: "table4".into(),
        title: exp.title.clone(),
        summary: format!(
            "{}. Networks trained on the same training sequences with the same steps and seeds; they differ only in \
             their labels (random points, or LESS's pre-segmentation and clicks at the same budget), in the loss \
             terms switched on, and, for the last row, in a fine-tune against a multi-scan teacher. mIoU is the \
             benchmark's (all classes, absent ones count 0).",
            exp.paper_ref
        ),
        tables: vec![table, per_class],
        claims,
        figures: vec![Figure { caption: "mIoU per ablation row, ours beside the paper's. Ours is the mean over the seeds; whiskers span its 95% interval (none for one seed).".into(), png: "figures/table4.png".into(), svg: Some("figures/table4.svg".into()) }],
        notes,
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

//! Fig. 2, the pilot study (paper Sec. 3.1): the same network trained with 100% labels, with 0.1% random
//! points and with 0.1% random scans, per-class IoU on the validation sequence, common classes beside rare
//! ones. The arms are the rows of `experiments/fig2.toml`, trained by [`crate::learn`].

use anyhow::{Context, Result};
use less_core::experiment::LabelSource;
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Column, Figure, Report, Table};

use crate::ctx::Ctx;
use crate::learn::{self, RowMetrics};

pub fn run(ctx: &Ctx) -> Result<()> {
    let (path, exp, r) = learn::load_target(ctx, "fig2")?;
    let r = &r;
    let arm = |src: LabelSource| {
        exp.rows
            .iter()
            .position(|row| row.labels == src)
            .with_context(|| format!("{}: fig2 needs a row with labels {src:?}", path.display()))
    };
    let order = [arm(LabelSource::Dense)?, arm(LabelSource::RandomPoints)?, arm(LabelSource::RandomScans)?];
    let seeds = learn::seeds_for(ctx, &exp);
    let seeded = learn::run_seeds(ctx, r, &exp, &path, seeds)?;
    let per_seed = &seeded.per_seed;
    let all = per_seed[0].clone();
    let arms: Vec<&RowMetrics> = order.iter().map(|&k| &all[k]).collect();
    // Row k's statistic over the seeds, in percent.
    let stat = |k: usize, f: &dyn Fn(&RowMetrics) -> f64| learn::over_seeds(per_seed, k, |m| 100.0 * f(m));
    let mean = |k: usize, f: &dyn Fn(&RowMetrics) -> f64| stat(k, f).map(|m| m.mean);
    let names: Vec<&str> = order.iter().map(|&k| exp.rows[k].name.as_str()).collect();
    let common: Vec<String> = exp.paper_list(&path, "common")?;
    let rare: Vec<String> = exp.paper_list(&path, "rare")?;
    let paper_miou: Vec<f64> = exp.paper_list(&path, "miou")?;
    let space = LabelSpace::SemanticKitti;
    let classes: Vec<String> = space.class_names().iter().map(|s| s.to_string()).collect();
    let mut cols = vec![Column::str("class", classes.iter().cloned().chain(["mIoU".to_string()]))];
    for (a, &k) in names.iter().zip(&order) {
        let v = (1..=classes.len()).map(|c| mean(k, &|m| m.scores.iou[c])).chain([mean(k, &|m| m.scores.miou)]);
        cols.push(Column::f64(format!("{a} (ours)"), v, 1));
        let half = (0..classes.len()).map(|_| None).chain([learn::half_width(stat(k, &|m| m.scores.miou))]);
        cols.push(Column::f64(format!("{a} ± 95%"), half, 1));
    }
    for (k, v) in paper_miou.iter().enumerate() {
        cols.push(Column::f64(
            format!("{} (paper mIoU)", names[k]),
            (0..=classes.len()).map(|i| if i == classes.len() { Some(*v) } else { None }),
            1,
        ));
    }
    let table = Table::new(
        "fig2",
        format!(
            "Per-class IoU (%) on the validation sequence, mean over {seeds} seed(s) (each draws the clicks and the training \
             anew; ± is the half-width of the 95% interval of the mean mIoU, none for one seed); the paper states only the \
             mIoUs."
        ),
        cols,
    )?;
    let shown: Vec<String> = common.iter().chain(&rare).cloned().collect();
    let class_stat = |k: usize, n: &str| space.class_id(n).and_then(|c| stat(k, &|m| m.scores.iou[c as usize]));
    let series = names
        .iter()
        .zip(&order)
        .map(|(a, &k)| (a.to_string(), shown.iter().map(|n| class_stat(k, n).map(|m| m.mean)).collect()))
        .collect();
    let errors = order.iter().map(|&k| shown.iter().map(|n| learn::whisker(class_stat(k, n))).collect()).collect();
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    bar_chart(
        &BarChart {
            title: "Fig. 2: IoU of common and rare classes (%)".into(),
            categories: shown.clone(),
            series,
            y_label: "IoU %".into(),
            log_y: false,
            errors,
        },
        &ctx.out.join("figures/fig2.png"),
        &ctx.out.join("figures/fig2.svg"),
    )?;
    // The claims of Sec. 3.1 as the file declares them, decided over the seeds.
    let claims = learn::compare_claims(&exp, per_seed, space);
    // How many whole scans the random-scans budget buys here (SemanticKITTI's 19,130 training scans give 19).
    let n_scans = r.train_scans()?;
    let rs = arms[2];
    let per_scan = rs.training_points as f64 / n_scans.max(1) as f64;
    let scans_note = format!(
        "0.1% of our {n_scans} training scans is {:.1} scans' worth of points ({} points): the random-scans arm trains on \
         that, where the paper's arm had about 19 whole scans of SemanticKITTI. Its result says as much about the size \
         of our training set as about the policy.",
        rs.sparse_points as f64 / per_scan.max(1.0),
        rs.sparse_points
    );
    let mut meta = learn::target_meta(ctx, &exp, &path, r)?;
    learn::seed_runs_meta(&mut meta, &exp, &seeded);
    for (a, m) in names.iter().zip(&arms) {
        meta.insert(
            format!("arm: {a}"),
            format!(
                "seed 0: {} labelled of {} training points ({:.3}%), {} steps, final loss {:.3}; run {}, mIoU over present classes {:.1}",
                m.sparse_points,
                m.training_points,
                100.0 * m.sparse_share(),
                m.steps,
                m.final_loss,
                m.run,
                100.0 * m.scores.miou_present
            ),
        );
    }
    Report {
        target: "fig2".into(),
        title: exp.title.clone(),
        summary: format!(
            "{}. The default backbone (a polar-grid network in the spirit of Cylinder3D, not Cylinder3D itself) trained \
             three times on the same training sequences with the same steps and seeds: all labels, 0.1% of the points \
             drawn at random, and every point of randomly drawn scans up to 0.1%. mIoU is the benchmark's (all \
             classes, absent ones count 0). The paper's numbers are Cylinder3D on real SemanticKITTI.",
            exp.paper_ref
        ),
        tables: vec![table],
        claims,
        figures: vec![Figure { caption: "IoU of common and rare classes per arm, mean over the seeds; whiskers span its 95% interval (none for one seed).".into(), png: "figures/fig2.png".into(), svg: Some("figures/fig2.svg".into()) }],
        notes: {
            let mut notes = vec![scans_note];
            notes.extend(learn::quick_note(ctx));
            notes
        },
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

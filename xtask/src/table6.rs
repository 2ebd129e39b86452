//! Table 6 (annotation policies at one budget, paper Sec. 4.4) and the label-noise study (supplement S.6):
//! rows of `experiments/table6.toml` and `experiments/noise.toml` trained by [`crate::learn`].

use anyhow::{bail, Result};
use less_core::experiment::Experiment;
use less_core::labels::LabelQuality;
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};

use crate::ctx::Ctx;
use crate::data::Resolved;
use crate::learn::{self, RowMetrics};

/// Each row's mean mIoU (%) over the seeds of `per_seed`.
fn mean_miou(per_seed: &[Vec<RowMetrics>], n: usize) -> Vec<Option<less_core::verdict::MeanInterval>> {
    (0..n).map(|k| learn::over_seeds(per_seed, k, |m| 100.0 * m.scores.miou)).collect()
}

fn chart(
    ctx: &Ctx,
    name: &str,
    title: &str,
    exp: &Experiment,
    miou: &[Option<less_core::verdict::MeanInterval>],
) -> Result<Figure> {
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    bar_chart(
        &BarChart {
            title: title.into(),
            categories: exp.rows.iter().map(|r| r.name.clone()).collect(),
            series: vec![
                ("ours".into(), miou.iter().map(|m| m.map(|m| m.mean)).collect()),
                ("paper".into(), exp.rows.iter().map(|r| r.paper_miou).collect()),
            ],
            y_label: "mIoU %".into(),
            log_y: false,
            errors: vec![miou.iter().map(|m| learn::whisker(*m)).collect(), vec![]],
        },
        &ctx.out.join(format!("figures/{name}.png")),
        &ctx.out.join(format!("figures/{name}.svg")),
    )?;
    Ok(Figure { caption: "mIoU per row, ours beside the paper's. Ours is the mean over the seeds; whiskers span its 95% interval (none for one seed).".into(), png: format!("figures/{name}.png"), svg: Some(format!("figures/{name}.svg")) })
}

pub fn table6(ctx: &Ctx) -> Result<()> {
    let (path, exp, r) = learn::load_target(ctx, "table6")?;
    let r = &r;
    let seeds = learn::seeds_for(ctx, &exp);
    let seeded = learn::run_seeds(ctx, r, &exp, &path, seeds)?;
    let per_seed = &seeded.per_seed;
    let rows = per_seed[0].clone();
    let stat = mean_miou(per_seed, rows.len());
    let space = LabelSpace::SemanticKitti;
    let moto = space.class_id("motorcycle").expect("a SemanticKITTI class") as usize;
    let p_sparse: Vec<f64> = exp.paper_list(&path, "motorcycle_sparse")?;
    let p_prop: Vec<f64> = exp.paper_list(&path, "motorcycle_propagated")?;
    let p_iou: Vec<f64> = exp.paper_list(&path, "motorcycle_iou")?;
    let count = |v: &Vec<u64>| v.get(moto).map(|&c| c as f64);
    let table = Table::new(
        "table6",
        "Policies at LESS's click budget on the validation sequence. mIoU and motorcycle IoU are means over the seeds \
         (each draws the clicks and the training anew; ± is the half-width of the 95% interval of the mean mIoU, none \
         for one seed); the label counts and label quality are seed 0's, over our training sequences (the paper's \
         over SemanticKITTI's, about 20 times more scans). The last three columns are our diagnostic, \
         not the paper's: the share of the training labels that agree with the ground truth (a weak label agrees \
         when its allowed classes hold the true one) and the mean number of classes a weak label allows.",
        vec![
            Column::str("policy", exp.rows.iter().map(|r| r.name.clone())),
            Column::f64("mIoU % (ours)", stat.iter().map(|m| m.map(|m| m.mean)), 1),
            Column::f64("± 95% over seeds", stat.iter().map(|m| learn::half_width(*m)), 1),
            Column::f64("seeds", stat.iter().map(|m| m.map(|m| m.n as f64)), 0),
            Column::f64("mIoU % (paper)", exp.rows.iter().map(|r| r.paper_miou), 1),
            Column::f64("motorcycle sparse (ours)", rows.iter().map(|m| count(&m.sparse_per_class)), 0),
            Column::f64("motorcycle sparse (paper)", p_sparse.iter().map(|&v| v.is_finite().then_some(v)), 0),
            Column::f64("motorcycle propagated (ours)", rows.iter().map(|m| count(&m.propagated_per_class)), 0),
            Column::f64("motorcycle propagated (paper)", p_prop.iter().map(|&v| v.is_finite().then_some(v)), 0),
            Column::f64(
                "motorcycle IoU % (ours)",
                (0..rows.len()).map(|k| learn::over_seeds(per_seed, k, |m| 100.0 * m.scores.iou[moto]).map(|m| m.mean)),
                1,
            ),
            Column::f64("motorcycle IoU % (paper)", p_iou.iter().map(|&v| v.is_finite().then_some(v)), 1),
            Column::f64(
                "propagated correct % (ours)",
                rows.iter().map(|m| m.quality_percent(|q| LabelQuality::share(q.propagated_correct, q.propagated))),
                1,
            ),
            Column::f64(
                "weak holding the truth % (ours)",
                rows.iter().map(|m| m.quality_percent(|q| LabelQuality::share(q.weak_holding_truth, q.weak))),
                1,
            ),
            Column::f64(
                "classes per weak label (ours)",
                rows.iter().map(|m| {
                    m.quality.as_ref().and_then(|q| (q.weak > 0).then(|| q.weak_classes as f64 / q.weak as f64))
                }),
                2,
            ),
        ],
    )?;
    let miou: Vec<f64> = stat.iter().map(|m| m.map_or(f64::NAN, |m| m.mean)).collect();
    let names: Vec<&str> = exp.rows.iter().map(|r| r.name.as_str()).collect();
    let at = |n: &str| names.iter().position(|x| *x == n).map(|k| miou[k]);
    // The claims of Sec. 4.4 as the file declares them, decided over the seeds.
    let claims = learn::compare_claims(&exp, per_seed, space);
    let mut summary = "The same backbone, steps and seeds for every policy; only the labels differ (active labeling \
                       also starts from its contrastively pre-trained weights, as CSC does)."
        .to_string();
    if let (Some(a), Some(s)) = (at("active labeling"), at("active labeling, from scratch")) {
        summary.push_str(&format!(
            " Our extra row trains the same active clicks from scratch: {s:.1} mIoU, against {a:.1} from the pre-trained weights, \
             so {:.1} points of the active row come from the pre-training rather than from the choice of points.",
            a - s
        ));
    }
    write(ctx, &exp, &path, r, &seeded, table, claims, &summary, "Table 6: mIoU per annotation policy (%)")
}

/// The report of a target with one table and one mIoU chart.
#[allow(clippy::too_many_arguments)]
fn write(
    ctx: &Ctx,
    exp: &Experiment,
    path: &std::path::Path,
    r: &Resolved,
    seeded: &learn::Seeded,
    table: Table,
    claims: Vec<Claim>,
    summary: &str,
    chart_title: &str,
) -> Result<()> {
    let per_seed = &seeded.per_seed;
    let rows = &per_seed[0];
    let figure = chart(ctx, &exp.target, chart_title, exp, &mean_miou(per_seed, rows.len()))?;
    let mut meta = learn::rows_meta(ctx, exp, path, rows, r)?;
    learn::seed_runs_meta(&mut meta, exp, seeded);
    Report {
        target: exp.target.clone(),
        title: exp.title.clone(),
        summary: format!("{}. {summary}", exp.paper_ref),
        tables: vec![table],
        claims,
        figures: vec![figure],
        notes: learn::quick_note(ctx),
        meta,
    }
    .write(&ctx.out)?;
    Ok(())
}

pub fn noise(ctx: &Ctx) -> Result<()> {
    let (path, exp, r) = learn::load_target(ctx, "noise")?;
    let r = &r;
    let seeds = learn::seeds_for(ctx, &exp);
    let seeded = learn::run_seeds(ctx, r, &exp, &path, seeds)?;
    let per_seed = &seeded.per_seed;
    let n = per_seed[0].len();
    let drops: Vec<f64> = exp.paper_list(&path, "miou_drop")?;
    if n != drops.len() + 1 {
        bail!("{}: a noise-free row and one row per paper drop ({}) are needed", path.display(), drops.len());
    }
    let stat = mean_miou(per_seed, n);
    let miou: Vec<f64> = stat.iter().map(|m| m.map_or(f64::NAN, |m| m.mean)).collect();
    // Each row's loss against the noise-free row, paired by seed.
    let loss: Vec<Option<less_core::verdict::MeanInterval>> = (0..n)
        .map(|k| {
            let d: Vec<f64> = per_seed.iter().map(|rows| 100.0 * (rows[0].scores.miou - rows[k].scores.miou)).collect();
            less_core::verdict::MeanInterval::of(&d)
        })
        .collect();
    let table = Table::new(
        "noise",
        "mIoU with a share of the sparse clicks flipped to another class, mean over the seeds; the drop is against the \
         noise-free row of the same seed, with the half-width of its 95% interval (none for one seed).",
        vec![
            Column::str("labels", exp.rows.iter().map(|r| r.name.clone())),
            Column::f64("mIoU % (ours)", miou.iter().map(|&v| v.is_finite().then_some(v)), 1),
            Column::f64("drop (ours)", loss.iter().map(|m| m.map(|m| m.mean)), 1),
            Column::f64("drop ± 95%", loss.iter().map(|m| learn::half_width(*m)), 1),
            Column::f64("seeds", stat.iter().map(|m| m.map(|m| m.n as f64)), 0),
            Column::f64("drop (paper)", std::iter::once(Some(0.0)).chain(drops.iter().map(|&v| Some(v))), 1),
        ],
    )?;
    // The claims of supplement S.6 as the file declares them, decided over the seeds.
    let claims = learn::compare_claims(&exp, per_seed, LabelSpace::SemanticKitti);
    let summary = "The full LESS model trained on clicks of which a share was flipped before the weak and propagated labels were derived.";
    write(ctx, &exp, &path, r, &seeded, table, claims, summary, "Label noise: mIoU (%)")
}

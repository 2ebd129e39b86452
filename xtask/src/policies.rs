//! Table 6 (annotation policies at one budget, paper Sec. 4.4) and the label-noise study (supplement S.6):
//! rows of `experiments/table6.toml` and `experiments/noise.toml` trained by [`crate::learn`].

use anyhow::{bail, Result};
use less_core::experiment::Experiment;
use less_core::labels::LabelQuality;
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};

use crate::data::Resolved;
use crate::learn::{self, RowMetrics};
use crate::Ctx;

fn chart(ctx: &Ctx, name: &str, title: &str, exp: &Experiment, rows: &[RowMetrics]) -> Result<Figure> {
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    bar_chart(
        &BarChart {
            title: title.into(),
            categories: exp.rows.iter().map(|r| r.name.clone()).collect(),
            series: vec![
                ("ours".into(), rows.iter().map(|m| Some(100.0 * m.scores.miou)).collect()),
                ("paper".into(), exp.rows.iter().map(|r| r.paper_miou).collect()),
            ],
            y_label: "mIoU %".into(),
            log_y: false,
        },
        &ctx.out.join(format!("figures/{name}.png")),
        &ctx.out.join(format!("figures/{name}.svg")),
    )?;
    Ok(Figure { caption: "mIoU per row, ours beside the paper's.".into(), png: format!("figures/{name}.png"), svg: Some(format!("figures/{name}.svg")) })
}

pub fn table6(ctx: &Ctx) -> Result<()> {
    let (path, exp, r) = learn::load_single(ctx, "experiments", "table6")?;
    let r = &r;
    let rows = learn::run_rows(ctx, r, &exp, &path)?;
    let space = LabelSpace::SemanticKitti;
    let moto = space.class_id("motorcycle").expect("a SemanticKITTI class") as usize;
    let p_sparse: Vec<f64> = exp.paper_list(&path, "motorcycle_sparse")?;
    let p_prop: Vec<f64> = exp.paper_list(&path, "motorcycle_propagated")?;
    let p_iou: Vec<f64> = exp.paper_list(&path, "motorcycle_iou")?;
    let count = |v: &Vec<u64>| v.get(moto).map(|&c| c as f64);
    let table = Table::new(
        "table6",
        "Policies at LESS's click budget on the validation sequence; label counts are over our training sequences \
         (the paper's over SemanticKITTI's, about 20 times more scans). The last three columns are our diagnostic, \
         not the paper's: the share of the training labels that agree with the ground truth (a weak label agrees \
         when its allowed classes hold the true one) and the mean number of classes a weak label allows.",
        vec![
            Column::str("policy", exp.rows.iter().map(|r| r.name.clone())),
            Column::f64("mIoU % (ours)", rows.iter().map(|m| Some(100.0 * m.scores.miou)), 1),
            Column::f64("mIoU % (paper)", exp.rows.iter().map(|r| r.paper_miou), 1),
            Column::f64("motorcycle sparse (ours)", rows.iter().map(|m| count(&m.sparse_per_class)), 0),
            Column::f64("motorcycle sparse (paper)", p_sparse.iter().map(|&v| v.is_finite().then_some(v)), 0),
            Column::f64("motorcycle propagated (ours)", rows.iter().map(|m| count(&m.propagated_per_class)), 0),
            Column::f64("motorcycle propagated (paper)", p_prop.iter().map(|&v| v.is_finite().then_some(v)), 0),
            Column::f64("motorcycle IoU % (ours)", rows.iter().map(|m| Some(100.0 * m.scores.iou[moto])), 1),
            Column::f64("motorcycle IoU % (paper)", p_iou.iter().map(|&v| v.is_finite().then_some(v)), 1),
            Column::f64("propagated correct % (ours)", rows.iter().map(|m| m.quality_percent(|q| LabelQuality::share(q.propagated_correct, q.propagated))), 1),
            Column::f64("weak holding the truth % (ours)", rows.iter().map(|m| m.quality_percent(|q| LabelQuality::share(q.weak_holding_truth, q.weak))), 1),
            Column::f64("classes per weak label (ours)", rows.iter().map(|m| m.quality.as_ref().and_then(|q| (q.weak > 0).then(|| q.weak_classes as f64 / q.weak as f64))), 2),
        ],
    )?;
    let miou: Vec<f64> = rows.iter().map(|m| 100.0 * m.scores.miou).collect();
    let names: Vec<&str> = exp.rows.iter().map(|r| r.name.as_str()).collect();
    let at = |n: &str| names.iter().position(|x| *x == n).map(|k| miou[k]);
    let (Some(less), Some(scans)) = (at("LESS"), at("random scans")) else { bail!("{}: table6 needs rows `LESS` and `random scans`", path.display()) };
    // The paper's ranking claims are over the paper's policies (rows with a paper number), not our extra rows.
    let paper_rows: Vec<(&str, f64)> = names.iter().zip(&miou).zip(&exp.rows).filter(|(_, r)| r.paper_miou.is_some()).map(|((n, v), _)| (*n, *v)).collect();
    let best_other = paper_rows.iter().filter(|(n, _)| *n != "LESS").map(|(_, v)| *v).fold(f64::NEG_INFINITY, f64::max);
    let worst_other = paper_rows.iter().filter(|(n, _)| *n != "random scans").map(|(_, v)| *v).fold(f64::INFINITY, f64::min);
    let mut claims = vec![
        Claim { text: "LESS is first among the policies (paper: 64.9)".into(), held: Some(less > best_other), evidence: format!("LESS {less:.1}, best other {best_other:.1}"), seeds: None },
        Claim { text: "random scans are last (paper: 35.6)".into(), held: Some(scans < worst_other), evidence: format!("random scans {scans:.1}, worst other {worst_other:.1}"), seeds: None },
    ];
    if let (Some(active), Some(points)) = (at("active labeling"), at("random points")) {
        claims.push(Claim {
            text: "active labeling beats random points at the same budget (paper: 54.2 vs 48.1)".into(),
            held: Some(active > points),
            evidence: format!("active labeling {active:.1}, random points {points:.1}"),
            seeds: None,
        });
    }
    let mut summary = "The same backbone, steps and seed for every policy; only the labels differ (active labeling \
                       also starts from its contrastively pre-trained weights, as CSC does)."
        .to_string();
    if let (Some(a), Some(s)) = (at("active labeling"), at("active labeling, from scratch")) {
        summary.push_str(&format!(
            " Our extra row trains the same active clicks from scratch: {s:.1} mIoU, against {a:.1} from the pre-trained weights, \
             so {:.1} points of the active row come from the pre-training rather than from the choice of points.",
            a - s
        ));
    }
    write(ctx, &exp, &path, r, &rows, table, claims, &summary, "Table 6: mIoU per annotation policy (%)")
}

/// The report of a target with one table and one mIoU chart.
#[allow(clippy::too_many_arguments)]
fn write(ctx: &Ctx, exp: &Experiment, path: &std::path::Path, r: &Resolved, rows: &[RowMetrics], table: Table, claims: Vec<Claim>, summary: &str, chart_title: &str) -> Result<()> {
    let figure = chart(ctx, &exp.target, chart_title, exp, rows)?;
    Report {
        target: exp.target.clone(),
        title: exp.title.clone(),
        summary: format!("{}. {summary}", exp.paper_ref),
        tables: vec![table],
        claims,
        figures: vec![figure],
        notes: learn::quick_note(ctx),
        meta: learn::rows_meta(ctx, exp, path, rows, r)?,
    }
    .write(&ctx.out)?;
    Ok(())
}

pub fn noise(ctx: &Ctx) -> Result<()> {
    let (path, exp, r) = learn::load_single(ctx, "experiments", "noise")?;
    let r = &r;
    let rows = learn::run_rows(ctx, r, &exp, &path)?;
    let drops: Vec<f64> = exp.paper_list(&path, "miou_drop")?;
    if rows.len() != drops.len() + 1 {
        bail!("{}: a noise-free row and one row per paper drop ({}) are needed", path.display(), drops.len());
    }
    let miou: Vec<f64> = rows.iter().map(|m| 100.0 * m.scores.miou).collect();
    let table = Table::new(
        "noise",
        "mIoU with a share of the sparse clicks flipped to another class; the drop is against the noise-free row.",
        vec![
            Column::str("labels", exp.rows.iter().map(|r| r.name.clone())),
            Column::f64("mIoU % (ours)", miou.iter().map(|&v| Some(v)), 1),
            Column::f64("drop (ours)", miou.iter().map(|&v| Some(miou[0] - v)), 1),
            Column::f64("drop (paper)", std::iter::once(Some(0.0)).chain(drops.iter().map(|&v| Some(v))), 1),
        ],
    )?;
    let claims = vec![Claim {
        text: "LESS degrades gracefully: a small drop at 3% and 10% noise, larger at 10% (paper: 2.1 and 3.7)".into(),
        held: Some((1..miou.len()).all(|k| miou[0] - miou[k] < 10.0) && miou[0] - miou[miou.len() - 1] >= miou[0] - miou[1]),
        evidence: (1..miou.len()).map(|k| format!("{}: -{:.1}", exp.rows[k].name, miou[0] - miou[k])).collect::<Vec<_>>().join(", "),
        seeds: None,
    }];
    let summary = "The full LESS model trained on clicks of which a share was flipped before the weak and propagated labels were derived.";
    write(ctx, &exp, &path, r, &rows, table, claims, summary, "Label noise: mIoU (%)")
}

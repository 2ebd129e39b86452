//! Table 1: points per class normalised by bicycle, measured on our data beside the paper's figures.

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use less_core::experiment::{Check, Experiment};
use less_core::runs::RunStore;
use less_core::stats::{class_stats, ClassStats};
use less_core::{dataset::Dataset, LabelSpace};
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};
use serde::Serialize;

use crate::data::{commit, resolve, Resolved};
use crate::{progress, Ctx};

#[derive(Serialize)]
struct RunConfig<'a> {
    dataset: &'a str,
    identity: &'a str,
    sequences: &'a [String],
}

fn measure(ctx: &Ctx, r: &Resolved) -> Result<(ClassStats, LabelSpace, usize)> {
    let ds = Dataset::open(&r.root).with_context(|| format!("opening dataset {}", r.name))?;
    let seqs: Vec<String> = ds.info.train.iter().chain(&ds.info.val).cloned().collect();
    // Every split sequence is counted, so each must be on disk and labelled.
    ds.labelled_sequences(&seqs).with_context(|| format!("{}: the sequences of Table 1", r.name))?;
    if seqs.is_empty() {
        bail!("{}: the dataset's split names no sequences", r.name);
    }
    let store = RunStore::new(ctx.out.join("runs"));
    let cfg = RunConfig { dataset: &r.name, identity: &r.identity, sequences: &seqs };
    let outcome = store.get_or_run("table1", &cfg, 0, |_| -> Result<ClassStats> {
        let pb = progress(0, &format!("counting {}", r.name));
        let s = class_stats(&ds, &seqs, &pb)?;
        pb.finish_and_clear();
        Ok(s)
    })?;
    if outcome.reused {
        eprintln!("table1: {}: reusing run {}", r.name, outcome.key);
    }
    Ok((outcome.metrics, ds.info.label_space, seqs.len()))
}

/// Drives the style's expected mix is measured on (`cargo xtask calibrate` defaults).
const STYLE_DRIVES: usize = 16;
const STYLE_DRIVE_S: f64 = 60.0;
const STYLE_EVERY_S: f64 = 4.0;

/// The class mix the synthetic data's city style produces over many independent drives: what the generated
/// dataset would show if it were large. `None` for real data.
fn style_mix(ctx: &Ctx, r: &Resolved) -> Result<Option<ClassStats>> {
    let Some(cfg) = &r.sim else { return Ok(None) };
    let store = RunStore::new(ctx.out.join("runs"));
    let key = (cfg.hash(), STYLE_DRIVES, STYLE_DRIVE_S, STYLE_EVERY_S);
    let outcome = store.get_or_run("table1-style", &key, cfg.seed, |_| -> Result<ClassStats> {
        let pb = progress(0, &format!("sampling the {} style", r.name));
        let s = less_core::sim::calibrate::class_mix(cfg, STYLE_DRIVES, STYLE_DRIVE_S, STYLE_EVERY_S, &pb)?;
        pb.finish_and_clear();
        Ok(s)
    })?;
    Ok(Some(outcome.metrics))
}

fn ratio(stats: &ClassStats, space: LabelSpace, num: &str, den: &str) -> Option<f64> {
    let n = stats.count(space, num)? as f64;
    let d = stats.count(space, den)? as f64;
    (d > 0.0).then(|| n / d)
}

pub fn run(ctx: &Ctx) -> Result<()> {
    let path = ctx.experiment_file("experiments", "table1");
    let exp = Experiment::load(&path)?;
    let rows: Vec<String> = exp.paper_list(&path, "classes")?;
    let resolved = resolve(&exp, ctx)?;
    let mut measured = Vec::new();
    for r in &resolved {
        measured.push(measure(ctx, r)?);
    }

    // Main table: per paper row, ours and the paper's, for each dataset.
    let mut columns = vec![Column::str("class", rows.iter().cloned())];
    let mut series = Vec::new();
    for (r, (stats, space, _)) in resolved.iter().zip(&measured) {
        let names: Vec<String> = exp.paper_list(&path, &format!("classes_{}", r.paper))?;
        let paper: Vec<f64> = exp.paper_list(&path, &r.paper)?;
        if names.len() != rows.len() || paper.len() != rows.len() {
            bail!("{}: [paper] lists for {} must have {} entries", path.display(), r.paper, rows.len());
        }
        let bike = names.last().expect("bicycle is the last row");
        let ours: Vec<Option<f64>> = names.iter().map(|c| ratio(stats, *space, c, bike)).collect();
        columns.push(Column::f64(format!("{} (ours)", r.name), ours.clone(), 1));
        if let Some(mix) = style_mix(ctx, r)? {
            let expected: Vec<Option<f64>> = names.iter().map(|c| ratio(&mix, *space, c, bike)).collect();
            columns.push(Column::f64(format!("{} (style, {STYLE_DRIVES} drives)", r.name), expected, 1));
        }
        columns.push(Column::f64(format!("{} (paper)", r.paper), paper.iter().map(|v| Some(*v)), 0));
        series.push((format!("{} (ours)", r.name), ours));
        series.push((format!("{} (paper)", r.paper), paper.into_iter().map(Some).collect()));
    }
    let main = Table::new(
        "table1",
        "Points per class normalised by the number of bicycle points (paper: Table 1).",
        columns,
    )?;

    // Every class: share of all points, ours beside the official SemanticKITTI share.
    let mut tables = vec![main];
    for (r, (stats, space, _)) in resolved.iter().zip(&measured) {
        let names: Vec<String> = std::iter::once("ignore".to_string())
            .chain(space.class_names().iter().map(|s| s.to_string()))
            .collect();
        let total = stats.points.max(1) as f64;
        let share: Vec<Option<f64>> = stats.per_class.iter().map(|c| Some(100.0 * *c as f64 / total)).collect();
        let mut cols = vec![Column::str("class", names.iter().cloned()), Column::f64("share of points % (ours)", share, 3)];
        if r.paper == "semantickitti" {
            let official: BTreeMap<String, f64> = exp.paper_list(&path, "semantickitti_point_share")?;
            let off: Vec<Option<f64>> = names
                .iter()
                .map(|n| official.get(if n == "ignore" { "unlabeled" } else { n }).map(|v| 100.0 * v))
                .collect();
            cols.push(Column::f64("share % (official SemanticKITTI)", off, 3));
        }
        cols.push(Column::f64("instances", stats.instances.iter().map(|v| Some(*v as f64)), 0));
        let largest: Vec<Option<f64>> = stats
            .largest_instance
            .iter()
            .zip(&stats.per_class)
            .zip(&stats.instances)
            .map(|((l, c), i)| (*i > 0 && *c > 0).then(|| 100.0 * *l as f64 / *c as f64))
            .collect();
        cols.push(Column::f64("largest instance % of class", largest, 1));
        tables.push(Table::new(
            format!("shares-{}", r.paper),
            format!("{}: share of all points per class and how the points of things split over instances.", r.name),
            cols,
        )?);
    }

    let claims = check_claims(&exp, &resolved, &measured);
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    let chart = BarChart {
        title: "Points per class / bicycle points (log scale)".into(),
        categories: rows.clone(),
        series,
        y_label: "ratio to bicycle".into(),
        log_y: true,
    };
    bar_chart(&chart, &ctx.out.join("figures/table1.png"), &ctx.out.join("figures/table1.svg"))?;

    let mut meta = BTreeMap::new();
    meta.insert("profile".to_string(), format!("{:?}", ctx.profile).to_lowercase());
    meta.insert("commit".to_string(), commit());
    for (r, (stats, _, nseq)) in resolved.iter().zip(&measured) {
        meta.insert(
            format!("data: {}", r.name),
            format!(
                "{} ({nseq} sequences, {} scans, {:.0} points per scan)",
                r.identity.split(':').next().unwrap_or(""),
                stats.scans,
                stats.points as f64 / stats.scans.max(1) as f64
            ),
        );
    }
    let report = Report {
        target: "table1".into(),
        title: exp.title.clone(),
        summary: format!(
            "{}. Measured over every labelled scan of the train and validation sequences; the paper's figures are \
             from the real SemanticKITTI and nuScenes. The synthetic data is calibrated against these class shares \
             (never against a method's results), so agreement here says the benchmark is realistic in this one \
             respect, not that anything was reproduced. The \"style\" columns measure the same generator over {STYLE_DRIVES} \
             independent {STYLE_DRIVE_S} s drives (a scan every {STYLE_EVERY_S} s): the mix a large dataset would have. \
             The quick and default profiles hold a few drives of seconds each (under 1 km in all, see Meta), so \
             classes met a few times per kilometre (parked motorcycles and bicycles) deviate from the style by \
             sampling alone.",
            exp.paper_ref
        ),
        tables,
        claims,
        figures: vec![Figure {
            caption: "Points per class normalised by bicycle, ours beside the paper (log scale).".into(),
            png: "figures/table1.png".into(),
            svg: Some("figures/table1.svg".into()),
        }],
        notes: vec![],
        meta,
    };
    report.write(&ctx.out)?;
    Ok(())
}

fn check_claims(exp: &Experiment, resolved: &[Resolved], measured: &[(ClassStats, LabelSpace, usize)]) -> Vec<Claim> {
    exp.claims
        .iter()
        .map(|c| {
            let mut held = true;
            let mut evidence = Vec::new();
            for (r, (stats, space, _)) in resolved.iter().zip(measured) {
                match &c.check {
                    Check::RatioRange { numerator, denominator, min, max } => {
                        // Class names may differ per label space: "road" is "drivable-surface" in nuScenes.
                        let (n, d) = (translate(numerator, *space), translate(denominator, *space));
                        match ratio(stats, *space, &n, &d) {
                            Some(v) => {
                                held &= v >= *min && v <= *max;
                                evidence.push(format!("{}: {n}/{d} = {v:.1}", r.name));
                            }
                            None => {
                                held = false;
                                evidence.push(format!("{}: no {d} points", r.name));
                            }
                        }
                    }
                    Check::AllClassesPresent { min_points } => {
                        let missing: Vec<&str> = (1..=space.num_classes() as u8)
                            .filter(|id| stats.per_class[*id as usize] < *min_points)
                            .map(|id| space.class_name(id))
                            .collect();
                        held &= missing.is_empty();
                        evidence.push(if missing.is_empty() {
                            format!("{}: all {} classes have at least {min_points} points", r.name, space.num_classes())
                        } else {
                            format!("{}: too few points for {}", r.name, missing.join(", "))
                        });
                    }
                    Check::ManySmallInstances { class, min_instances, max_share } => {
                        let Some(id) = space.class_id(&translate(class, *space)) else {
                            held = false;
                            evidence.push(format!("{}: no class {class}", r.name));
                            continue;
                        };
                        let (n, c, l) = (
                            stats.instances[id as usize],
                            stats.per_class[id as usize],
                            stats.largest_instance[id as usize],
                        );
                        let share = if c > 0 { l as f64 / c as f64 } else { 1.0 };
                        held &= n >= *min_instances && share <= *max_share;
                        evidence.push(format!("{}: {n} instances, the largest holds {:.0}% of the points", r.name, 100.0 * share));
                    }
                    Check::StatRange { stat, .. } => {
                        held = false;
                        evidence.push(format!("table1 has no statistic `{stat}`"));
                    }
                }
            }
            Claim { text: c.text.clone(), held: Some(held), evidence: evidence.join("; ") }
        })
        .collect()
}

/// SemanticKITTI class names as the nuScenes label space spells them.
fn translate(name: &str, space: LabelSpace) -> String {
    match (space, name) {
        (LabelSpace::Nuscenes, "road") => "drivable-surface".into(),
        (LabelSpace::Nuscenes, "building") => "manmade".into(),
        (LabelSpace::Nuscenes, "person") => "pedestrian".into(),
        _ => name.into(),
    }
}


//! Table 1 and the benchmark report: points per class normalised by bicycle on the training split beside the
//! paper's figures, and per split the scans, points, instances and points of every class, whether the
//! validation split measures every class, and pictures of the data (see `crate::benchmark`).

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use less_core::experiment::{Check, Experiment};
use less_core::runs::RunStore;
use less_core::stats::{class_stats, ClassStats};
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};
use serde::Serialize;

use crate::ctx::Ctx;
use crate::data::{commit, resolve, Resolved};
use crate::progress::progress;

#[derive(Serialize)]
struct RunConfig<'a> {
    dataset: &'a str,
    identity: &'a str,
    sequences: &'a [String],
    /// What the counts hold: 2 adds the moving points per class (`ClassStats::moving`), so counts made
    /// before are not reused without them.
    counts: u32,
}

/// The version of the counts a Table 1 run stores (see [`RunConfig::counts`]).
const COUNTS: u32 = 2;

/// SemanticKITTI's share of each class's points on moving objects: the `content` of its moving raw ids over
/// the class's share, both from the development kit's `semantic-kitti.yaml` (`paper/`, read at build time).
pub(crate) fn official_moving_share() -> Result<BTreeMap<String, f64>> {
    let facts: toml::Table =
        include_str!("../../paper/semantickitti-facts.toml").parse().context("paper/semantickitti-facts.toml")?;
    let table = |name: &str| {
        facts
            .get(name)
            .and_then(|v| v.as_table())
            .with_context(|| format!("paper/semantickitti-facts.toml: no [{name}]"))
    };
    let (moving, shares) = (table("moving_content")?, table("point_share")?);
    let space = LabelSpace::SemanticKitti;
    let mut out: BTreeMap<String, f64> = BTreeMap::new();
    for (raw, v) in moving {
        let raw: u16 = raw
            .parse()
            .with_context(|| format!("paper/semantickitti-facts.toml [moving_content]: `{raw}` is no raw id"))?;
        let class = space.class_name(space.learning_map(raw)).to_string();
        *out.entry(class).or_insert(0.0) += v.as_float().context("[moving_content] holds numbers")?;
    }
    for (class, m) in out.iter_mut() {
        let total =
            shares.get(class).and_then(|v| v.as_float()).with_context(|| format!("[point_share] lacks {class}"))?;
        *m /= total;
    }
    Ok(out)
}

/// Counts of one dataset: its training split (Table 1's ratios, the calibrated mix) and its validation split
/// (which may hold more rare objects than the mix: the benchmark floors them so that every class is measured).
struct Measured {
    train: ClassStats,
    val: ClassStats,
    space: LabelSpace,
    train_seqs: usize,
    val_seqs: usize,
}

fn measure(ctx: &Ctx, r: &Resolved) -> Result<Measured> {
    let d = r.declared()?;
    if d.train.is_empty() || d.val.is_empty() {
        bail!("{}: the dataset's split needs training and validation sequences", r.name);
    }
    let train = measure_split(ctx, r, &d.train)?;
    let val = measure_split(ctx, r, &d.val)?;
    Ok(Measured { train, val, space: d.space, train_seqs: d.train.len(), val_seqs: d.val.len() })
}

fn measure_split(ctx: &Ctx, r: &Resolved, seqs: &[String]) -> Result<ClassStats> {
    let seqs = seqs.to_vec();
    let store = RunStore::new(ctx.out.join("runs"));
    let cfg = RunConfig { dataset: &r.name, identity: &r.identity, sequences: &seqs, counts: COUNTS };
    let outcome = store.get_or_run("table1", &cfg, 0, |_| -> Result<ClassStats> {
        let ds = r.open()?;
        // Every split sequence is counted, so each must be on disk and labelled.
        ds.labelled_sequences(&seqs).with_context(|| format!("{}: the sequences of Table 1", r.name))?;
        let pb = progress(0, &format!("counting {}", r.name));
        let s = class_stats(&ds, &seqs, &pb)?;
        pb.finish_and_clear();
        Ok(s)
    })?;
    if outcome.reused {
        eprintln!("table1: {}: reusing run {}", r.name, outcome.key);
    }
    Ok(outcome.metrics)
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
    let key = (cfg.hash(), STYLE_DRIVES, STYLE_DRIVE_S, STYLE_EVERY_S, COUNTS);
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

/// Real figures per split beside ours: scans of the labelled splits and points per scan (the datasets'
/// papers and devkits, paper/sensors-and-scenes.md).
fn real_split(paper: &str, split: &str) -> (&'static str, &'static str) {
    match (paper, split) {
        ("semantickitti", "train") => ("19,130 (sequences 00-07, 09, 10)", "about 120k"),
        ("semantickitti", _) => ("4,071 (sequence 08)", "about 120k"),
        ("nuscenes", "train") => ("28k key frames", "about 26k to 34k"),
        ("nuscenes", _) => ("6k key frames", "about 26k to 34k"),
        _ => ("", ""),
    }
}

/// What the validation split must hold on a profile for every class to be measured: distinct objects per
/// thing class and points per class. The default and full profiles ask 25 objects and 50,000 points; the
/// quick profile, a few scans long, asks its own floor of objects and 100 points.
fn measurability_bar(r: &Resolved, profile: less_core::sim::RunProfile) -> (usize, u64) {
    let floor = r.sim.as_ref().and_then(|c| c.val.iter().filter_map(|s| s.min_instances).min());
    match profile {
        less_core::sim::RunProfile::Quick => (floor.unwrap_or(1) as usize, less_core::sim::QUICK_VAL_MIN_POINTS),
        _ => (less_core::sim::VAL_MIN_INSTANCES as usize, less_core::sim::VAL_MIN_POINTS),
    }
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

    // Main table: per paper row, ours (training split) and the paper's, for each dataset.
    let mut columns = vec![Column::str("class", rows.iter().cloned())];
    let mut series = Vec::new();
    let mut notes = Vec::new();
    for (r, m) in resolved.iter().zip(&measured) {
        let (stats, space) = (&m.train, m.space);
        let names: Vec<String> = exp.paper_list(&path, &format!("classes_{}", r.paper))?;
        let paper: Vec<f64> = exp.paper_list(&path, &r.paper)?;
        if names.len() != rows.len() || paper.len() != rows.len() {
            bail!("{}: [paper] lists for {} must have {} entries", path.display(), r.paper, rows.len());
        }
        let bike = names.last().expect("bicycle is the last row");
        let ours: Vec<Option<f64>> = names.iter().map(|c| ratio(stats, space, c, bike)).collect();
        columns.push(Column::f64(format!("{} (ours)", r.name), ours.clone(), 1));
        if let Some(mix) = style_mix(ctx, r)? {
            let expected: Vec<Option<f64>> = names.iter().map(|c| ratio(&mix, space, c, bike)).collect();
            columns.push(Column::f64(format!("{} (style, {STYLE_DRIVES} drives)", r.name), expected, 1));
        }
        columns.push(Column::f64(format!("{} (paper)", r.paper), paper.iter().map(|v| Some(*v)), 0));
        // Within a factor of 2 of the paper's ratio: the calibration's own bar (class shares of real data).
        let off: Vec<String> = names
            .iter()
            .zip(&ours)
            .zip(&paper)
            .filter(|((_, o), p)| o.is_none_or(|o| !(o / **p <= 2.0 && **p / o <= 2.0)))
            .map(|((n, o), p)| format!("{n} {} (paper {p})", o.map_or("none".into(), |o| format!("{o:.1}"))))
            .collect();
        notes.push(if off.is_empty() {
            format!("{}: every Table 1 ratio of the training split is within a factor of 2 of the paper's.", r.name)
        } else {
            format!("{}: Table 1 ratios more than a factor of 2 from the paper's: {}.", r.name, off.join(", "))
        });
        series.push((format!("{} (ours)", r.name), ours));
        series.push((format!("{} (paper)", r.paper), paper.into_iter().map(Some).collect()));
    }
    let main = Table::new(
        "table1",
        "Points per class normalised by the number of bicycle points, training split (paper: Table 1).",
        columns,
    )?;

    let mut tables = vec![main];
    for (r, m) in resolved.iter().zip(&measured) {
        let space = m.space;
        // The splits: scans, points per scan, sequences, beside the real dataset's.
        let splits = [("train", &m.train, m.train_seqs), ("val", &m.val, m.val_seqs)];
        let per_scan = |s: &ClassStats| Some(s.points as f64 / s.scans.max(1) as f64);
        tables.push(Table::new(
            format!("splits-{}", r.paper),
            format!("{}: the splits, beside the real dataset's.", r.name),
            vec![
                Column::str("split", splits.iter().map(|s| s.0.to_string())),
                Column::f64("sequences", splits.iter().map(|s| Some(s.2 as f64)), 0),
                Column::f64("scans", splits.iter().map(|s| Some(s.1.scans as f64)), 0),
                Column::f64("points per scan", splits.iter().map(|s| per_scan(s.1)), 0),
                Column::str("scans (real)", splits.iter().map(|s| real_split(&r.paper, s.0).0.to_string())),
                Column::str("points per scan (real)", splits.iter().map(|s| real_split(&r.paper, s.0).1.to_string())),
            ],
        )?);
        // Every class: points and instances per split, share of the training points beside the official one.
        let names: Vec<String> =
            std::iter::once("ignore".to_string()).chain(space.class_names().iter().map(|s| s.to_string())).collect();
        let total = m.train.points.max(1) as f64;
        let share: Vec<Option<f64>> = m.train.per_class.iter().map(|c| Some(100.0 * *c as f64 / total)).collect();
        let thing = |id: usize| id > 0 && space.is_thing(id as u8);
        let inst = |s: &ClassStats| -> Vec<Option<f64>> {
            s.instances.iter().enumerate().map(|(id, v)| thing(id).then_some(*v as f64)).collect()
        };
        let mut cols = vec![
            Column::str("class", names.iter().cloned()),
            Column::f64("train points", m.train.per_class.iter().map(|v| Some(*v as f64)), 0),
            Column::f64("train instances", inst(&m.train), 0),
            Column::f64("val points", m.val.per_class.iter().map(|v| Some(*v as f64)), 0),
            Column::f64("val instances", inst(&m.val), 0),
            Column::f64("train share % (ours)", share, 3),
        ];
        if r.paper == "semantickitti" {
            let official: BTreeMap<String, f64> = exp.paper_list(&path, "semantickitti_point_share")?;
            let off: Vec<Option<f64>> = names
                .iter()
                .map(|n| official.get(if n == "ignore" { "unlabeled" } else { n }).map(|v| 100.0 * v))
                .collect();
            cols.push(Column::f64("share % (official SemanticKITTI)", off, 3));
        }
        let largest: Vec<Option<f64>> = m
            .train
            .largest_instance
            .iter()
            .zip(&m.train.per_class)
            .zip(&m.train.instances)
            .map(|((l, c), i)| (*i > 0 && *c > 0).then(|| 100.0 * *l as f64 / *c as f64))
            .collect();
        cols.push(Column::f64("largest train instance % of class", largest, 1));
        tables.push(Table::new(
            format!("shares-{}", r.paper),
            format!(
                "{}: points and distinct instances per class and split, and the share of the training points.",
                r.name
            ),
            cols,
        )?);
        // Moving objects: SemanticKITTI labels them apart (moving-car, ...) and its learning map folds them
        // into their class; a multi-scan teacher sees each smeared along its path.
        if space == LabelSpace::SemanticKitti {
            let official = official_moving_share()?;
            let moving: Vec<u8> =
                (1..=space.num_classes() as u8).filter(|c| official.contains_key(space.class_name(*c))).collect();
            let pct = |s: &ClassStats| -> Vec<Option<f64>> {
                moving
                    .iter()
                    .map(|&c| {
                        let (m, n) = (s.moving.get(c as usize).copied(), s.per_class[c as usize]);
                        m.filter(|_| n > 0).map(|m| 100.0 * m as f64 / n as f64)
                    })
                    .collect()
            };
            let mut cols = vec![
                Column::str("class", moving.iter().map(|&c| space.class_name(c).to_string())),
                Column::f64("moving % train (ours)", pct(&m.train), 1),
                Column::f64("moving % val (ours)", pct(&m.val), 1),
            ];
            if let Some(mix) = style_mix(ctx, r)? {
                cols.push(Column::f64(format!("moving % (style, {STYLE_DRIVES} drives)"), pct(&mix), 1));
            }
            cols.push(Column::f64(
                "moving % (official SemanticKITTI)",
                moving.iter().map(|&c| Some(100.0 * official[space.class_name(c)])),
                1,
            ));
            tables.push(Table::new(
                format!("moving-{}", r.paper),
                format!("{}: the share of each class's points on moving objects, beside the real dataset's.", r.name),
                cols,
            )?);
        }
        let (min_inst, min_points) = measurability_bar(r, ctx.profile);
        let short = m.val.shortfalls(space, min_inst, min_points);
        notes.push(if short.is_empty() {
            format!(
                "{}: the validation split measures every class: each of the {} classes has at least {min_points} points, each thing class at least {min_inst} distinct instances.",
                r.name,
                space.num_classes()
            )
        } else {
            format!(
                "{}: the validation split falls short of {min_inst} instances per thing class and {min_points} points per class: {}.",
                r.name,
                short.join("; ")
            )
        });
    }

    let claims = check_claims(&exp, &resolved, &measured);
    std::fs::create_dir_all(ctx.out.join("figures"))?;
    let chart = BarChart {
        title: "Points per class / bicycle points, training split (log scale)".into(),
        categories: rows.clone(),
        series,
        y_label: "ratio to bicycle".into(),
        log_y: true,
        errors: vec![],
    };
    bar_chart(&chart, &ctx.out.join("figures/table1.png"), &ctx.out.join("figures/table1.svg"))?;
    let mut figures = vec![Figure {
        caption: "Points per class normalised by bicycle, ours (training split) beside the paper (log scale).".into(),
        png: "figures/table1.png".into(),
        svg: Some("figures/table1.svg".into()),
    }];
    for r in &resolved {
        figures.extend(crate::benchmark::figures(ctx, r)?);
    }

    let mut meta = BTreeMap::new();
    meta.insert("profile".to_string(), ctx.profile.name().to_string());
    meta.insert("commit".to_string(), commit());
    for (r, m) in resolved.iter().zip(&measured) {
        meta.insert(
            format!("data: {}", r.name),
            format!(
                "{}; {} + {} sequences, {} + {} scans (train + val)",
                crate::data::describe(r),
                m.train_seqs,
                m.val_seqs,
                m.train.scans,
                m.val.scans
            ),
        );
    }
    let report = Report {
        target: "table1".into(),
        title: exp.title.clone(),
        summary: format!(
            "{} and the benchmark itself. Table 1's ratios are measured over every labelled scan of the training \
             split; the paper's figures are from the real SemanticKITTI and nuScenes. The synthetic data is \
             calibrated against these class shares (never against a method's results), so agreement here says \
             the benchmark is realistic in this one respect, not that anything was reproduced. The \"style\" \
             columns measure the same generator over {STYLE_DRIVES} independent {STYLE_DRIVE_S} s drives (a scan \
             every {STYLE_EVERY_S} s): the mix a large dataset would have. The validation drive is not part of \
             the calibrated mix: it also holds a floor of objects of every thing class, so that each class's \
             IoU rests on many objects (see the notes).",
            exp.paper_ref
        ),
        tables,
        claims,
        figures,
        notes,
        meta,
    };
    report.write(&ctx.out)?;
    Ok(())
}

/// Table 1's claims, checked on each dataset's training split (the calibrated mix).
fn check_claims(exp: &Experiment, resolved: &[Resolved], measured: &[Measured]) -> Vec<Claim> {
    crate::learn::data_claims(exp, resolved, |check, i| {
        let (stats, space) = (&measured[i].train, measured[i].space);
        Some(match check {
            Check::RatioRange { numerator, denominator, min, max } => {
                // Class names may differ per label space: "road" is "drivable-surface" in nuScenes.
                let (n, d) = (translate(numerator, space), translate(denominator, space));
                match ratio(stats, space, &n, &d) {
                    Some(v) => (v >= *min && v <= *max, format!("{n}/{d} = {v:.1}")),
                    None => (false, format!("no {d} points")),
                }
            }
            Check::AllClassesPresent { min_points } => {
                let missing: Vec<&str> = (1..=space.num_classes() as u8)
                    .filter(|id| stats.per_class[*id as usize] < *min_points)
                    .map(|id| space.class_name(id))
                    .collect();
                match missing.is_empty() {
                    true => (true, format!("all {} classes have at least {min_points} points", space.num_classes())),
                    false => (false, format!("too few points for {}", missing.join(", "))),
                }
            }
            Check::ManySmallInstances { class, min_instances, max_share } => {
                let Some(id) = space.class_id(&translate(class, space)) else {
                    return Some((false, format!("no class {class}")));
                };
                let (n, c, l) =
                    (stats.instances[id as usize], stats.per_class[id as usize], stats.largest_instance[id as usize]);
                let share = if c > 0 { l as f64 / c as f64 } else { 1.0 };
                (
                    n >= *min_instances && share <= *max_share,
                    format!("{n} instances, the largest holds {:.0}% of the points", 100.0 * share),
                )
            }
            Check::StatRange { stat, .. } => (false, format!("table1 has no statistic `{stat}`")),
        })
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_official_moving_shares_fold_the_moving_ids_into_their_classes() {
        let m = official_moving_share().unwrap();
        let near = |c: &str, want: f64| (m[c] - want).abs() < 5e-4;
        // moving-car over car; moving-bus and moving-other-vehicle over other-vehicle; riders all but always move.
        assert!(
            near("car", 0.04199) && near("truck", 0.04692) && near("other-vehicle", 0.08708) && near("person", 0.47573),
            "{m:?}"
        );
        assert!(m["bicyclist"] > 0.999 && m["motorcyclist"] > 0.999, "{m:?}");
        assert_eq!(
            m.keys().map(String::as_str).collect::<Vec<_>>(),
            ["bicyclist", "car", "motorcyclist", "other-vehicle", "person", "truck"]
        );
    }
}

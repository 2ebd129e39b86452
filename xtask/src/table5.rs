//! Tables 5, S2 and S3: what the LESS pre-segmentation and labeling policy produce on a dataset (share of
//! components by number of clicked categories, coverage of the three label types, per-class coverage). The
//! three targets share one run per dataset: a labeling campaign over the training sequences.

use std::collections::BTreeMap;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use less_core::campaign::{self, CampaignConfig};
use less_core::experiment::{Check, Experiment};
use less_core::labels::LabelCounts;
use less_core::runs::RunStore;
use less_core::LabelSpace;
use less_report::{bar_chart, BarChart, Claim, Column, Figure, Report, Table};
use serde::{Deserialize, Serialize};

use crate::ctx::Ctx;
use crate::data::{commit, resolve, Resolved};
use crate::progress::progress;

/// What one campaign over a dataset's training sequences measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CampaignMetrics {
    pub label_space: LabelSpace,
    pub sequences: Vec<String>,
    pub subsequences: usize,
    pub scans: usize,
    pub components: u64,
    pub ground_components: u64,
    /// Fused points that belong to some component.
    pub covered: u64,
    pub counts: LabelCounts,
    /// Ground components against the ground truth: true positives, predicted, truly ground points.
    pub ground: (u64, u64, u64),
    pub flipped: u64,
    /// Seconds in the pre-segmentation, and in everything else per sub-sequence (reading, fusing, annotating).
    pub other_s: f64,
    pub preseg_s: f64,
}

impl CampaignMetrics {
    fn pct(&self, x: u64, of: u64) -> f64 {
        if of == 0 {
            f64::NAN
        } else {
            100.0 * x as f64 / of as f64
        }
    }

    /// The statistics of Table 5, in its row order.
    pub fn table5(&self) -> Vec<(&'static str, f64)> {
        let c = &self.counts;
        let labeled = c.labeled_components();
        vec![
            ("one-category components", self.pct(c.components_by_classes[1], labeled)),
            ("two-category components", self.pct(c.components_by_classes[2], labeled)),
            ("components with more than two categories", self.pct(c.components_by_classes[3], labeled)),
            ("average number of categories per component", c.clicked_classes_sum as f64 / labeled.max(1) as f64),
            ("coverage of sparse labels", self.pct(c.sparse, c.points)),
            ("coverage of propagated labels", self.pct(c.propagated, c.points)),
            ("coverage of weak labels", self.pct(c.weak, c.points)),
        ]
    }

    pub fn ground_precision_recall(&self) -> (f64, f64) {
        less_core::presegment::precision_recall(self.ground)
    }
}

/// Bumped whenever `CampaignMetrics` or how it is computed changes, so older run folders are not reused.
const METRICS_VERSION: u32 = 3;

#[derive(Serialize)]
struct RunConfig<'a> {
    metrics_version: u32,
    dataset: &'a str,
    identity: &'a str,
    sequences: &'a [String],
    campaign: &'a CampaignConfig,
}

/// Run (or reuse) the LESS campaign over the training sequences of one resolved dataset.
pub fn campaign(ctx: &Ctx, r: &Resolved) -> Result<CampaignMetrics> {
    let cfg = r.campaign.clone().unwrap_or_default();
    if cfg.fused_scans == 0 {
        bail!("{}: campaign.fused_scans must be at least 1", r.name);
    }
    let seqs = r.present_train()?;
    if seqs.is_empty() {
        bail!(
            "{}: none of the training sequences ({:?}) is under {}/sequences",
            r.name,
            r.declared()?.train,
            r.root()?.display()
        );
    }
    let store = RunStore::new(ctx.out.join("runs"));
    let key = RunConfig {
        metrics_version: METRICS_VERSION,
        dataset: &r.name,
        identity: &r.identity,
        sequences: &seqs,
        campaign: &cfg,
    };
    let outcome = store.get_or_run("less-campaign", &key, cfg.seed, |_| -> Result<CampaignMetrics> {
        let ds = r.open()?;
        let space = ds.info.label_space;
        let pb = progress(0, &format!("annotating {}", r.name));
        let mut m = CampaignMetrics {
            label_space: space,
            sequences: seqs.clone(),
            subsequences: 0,
            scans: 0,
            components: 0,
            ground_components: 0,
            covered: 0,
            counts: LabelCounts::new(space.num_classes()),
            ground: (0, 0, 0),
            flipped: 0,
            other_s: 0.0,
            preseg_s: 0.0,
        };
        for id in &seqs {
            let seq = ds.sequence(id)?;
            pb.set_message(format!("sequence {id}"));
            let mut t_last = Instant::now();
            campaign::run_less::<anyhow::Error>(&seq, space, &cfg, &pb, |a| {
                let truth = a.cloud.labels.as_deref().expect("campaign checked labels");
                let comp = a.components.as_ref().expect("LESS has components");
                m.subsequences += 1;
                m.scans += a.cloud.n_scans();
                m.components += comp.len() as u64;
                m.ground_components += comp.n_ground() as u64;
                m.covered += comp.covered() as u64;
                m.counts.add(truth, Some((&comp.id, comp.len())), &a.clicks);
                m.ground.0 += a.ground_counts.0;
                m.ground.1 += a.ground_counts.1;
                m.ground.2 += a.ground_counts.2;
                m.flipped += a.flipped as u64;
                let el = t_last.elapsed().as_secs_f64();
                m.preseg_s += comp.timings.total_s;
                m.other_s += (el - comp.timings.total_s).max(0.0);
                t_last = Instant::now();
                Ok(())
            })?;
        }
        pb.finish_and_clear();
        Ok(m)
    })?;
    if outcome.reused {
        eprintln!("{}: reusing campaign run {}", r.name, outcome.key);
    }
    Ok(outcome.metrics)
}

fn load(ctx: &Ctx, target: &str) -> Result<(std::path::PathBuf, Experiment)> {
    let path = ctx.experiment_file("experiments", target);
    let exp = Experiment::load(&path)?;
    if exp.target != target {
        bail!("{}: target is `{}`, expected `{target}`", path.display(), exp.target);
    }
    Ok((path, exp))
}

fn meta(ctx: &Ctx, resolved: &[Resolved], metrics: &[CampaignMetrics]) -> BTreeMap<String, String> {
    let mut meta = BTreeMap::new();
    meta.insert("profile".to_string(), ctx.profile.name().to_string());
    meta.insert("commit".to_string(), commit());
    for (r, m) in resolved.iter().zip(metrics) {
        let (p, rc) = m.ground_precision_recall();
        let cfg = r.campaign.clone().unwrap_or_default();
        meta.insert(format!("dataset: {}", r.name), crate::data::describe(r));
        meta.insert(
            format!("data: {}", r.name),
            format!(
                "{} training sequences ({}), {} sub-sequences of {} scans, {:.0} fused points each, {} components \
                 ({} ground cells); ground components vs ground classes: precision {:.3}, recall {:.3}; \
                 pre-segmentation {:.1} s, reading, fusing and annotating {:.1} s",
                m.sequences.len(),
                m.sequences.join(" "),
                m.subsequences,
                cfg.fused_scans,
                m.counts.points as f64 / m.subsequences.max(1) as f64,
                m.components,
                m.ground_components,
                p,
                rc,
                m.preseg_s,
                m.other_s
            ),
        );
    }
    meta
}

/// Table 5's claims: statistic bounds, checked on each dataset's campaign.
fn stat_claims(exp: &Experiment, resolved: &[Resolved], stats: &[Vec<(String, f64)>]) -> Vec<Claim> {
    crate::learn::data_claims(exp, resolved, |check, i| {
        let Check::StatRange { stat, min, max } = check else { return None };
        Some(match stats[i].iter().find(|(n, _)| n == stat) {
            Some((_, v)) => (v.is_finite() && v >= min && v <= max, format!("{stat} = {v:.2}")),
            None => (false, format!("no statistic `{stat}`")),
        })
    })
}

pub fn table5(ctx: &Ctx) -> Result<()> {
    let (path, exp) = load(ctx, "table5")?;
    let rows: Vec<String> = exp.paper_list(&path, "statistics")?;
    let resolved = resolve(&exp, ctx)?;
    let metrics: Vec<CampaignMetrics> = resolved.iter().map(|r| campaign(ctx, r)).collect::<Result<_>>()?;
    let mut columns = vec![Column::str("statistic", rows.iter().cloned())];
    let mut stats = Vec::new();
    let mut series = Vec::new();
    for (r, m) in resolved.iter().zip(&metrics) {
        let ours: Vec<(String, f64)> = m.table5().into_iter().map(|(n, v)| (n.to_string(), v)).collect();
        if ours.iter().map(|(n, _)| n).ne(rows.iter()) {
            bail!(
                "{}: [paper] statistics must list, in order: {:?}",
                path.display(),
                ours.iter().map(|(n, _)| n).collect::<Vec<_>>()
            );
        }
        let paper: Vec<f64> = exp.paper_list(&path, &r.paper)?;
        if paper.len() != rows.len() {
            bail!("{}: [paper] {} must have {} entries", path.display(), r.paper, rows.len());
        }
        columns.push(Column::f64(format!("{} (ours)", r.name), ours.iter().map(|(_, v)| Some(*v)), 2));
        columns.push(Column::f64(format!("{} (paper)", r.paper), paper.iter().map(|v| Some(*v)), 2));
        // The chart shows the percentages (all rows but the mean).
        series.push((
            format!("{} (ours)", r.name),
            ours.iter().filter(|(n, _)| !n.starts_with("average")).map(|(_, v)| Some(*v)).collect(),
        ));
        series.push((
            format!("{} (paper)", r.paper),
            rows.iter().zip(&paper).filter(|(n, _)| !n.starts_with("average")).map(|(_, v)| Some(*v)).collect(),
        ));
        stats.push(ours);
    }
    let table = Table::new(
        "table5",
        "Pre-segmentation and label statistics (paper: Table 5), in % except the average.",
        columns,
    )?;
    // Not in the paper: how the pre-segmentation itself did, per dataset.
    let stat_names = [
        "sub-sequences",
        "fused points per sub-sequence",
        "components per sub-sequence",
        "ground cells per sub-sequence",
        "points in a component (%)",
        "ground precision (ground components vs ground classes)",
        "ground recall",
        "pre-segmentation speed (M points/s)",
    ];
    let mut pre_cols = vec![Column::str("pre-segmentation", stat_names.iter().map(|s| s.to_string()))];
    for (r, m) in resolved.iter().zip(&metrics) {
        let n = m.subsequences.max(1) as f64;
        let (p, rc) = m.ground_precision_recall();
        pre_cols.push(Column::f64(
            r.name.clone(),
            [
                m.subsequences as f64,
                m.counts.points as f64 / n,
                m.components as f64 / n,
                m.ground_components as f64 / n,
                100.0 * m.covered as f64 / m.counts.points.max(1) as f64,
                p,
                rc,
                m.counts.points as f64 / m.preseg_s.max(1e-9) / 1e6,
            ]
            .into_iter()
            .map(Some),
            3,
        ));
    }
    let pre = Table::new(
        "presegmentation",
        "The pre-segmentation itself (not in the paper): sizes, coverage, ground quality, speed on this machine.",
        pre_cols,
    )?;
    let figures = chart(
        ctx,
        "table5",
        "Table 5: components and label coverage (%)",
        rows.iter().filter(|n| !n.starts_with("average")).cloned().collect(),
        series,
        false,
    )?;
    let claims = stat_claims(&exp, &resolved, &stats);
    let report = Report {
        target: "table5".into(),
        title: exp.title.clone(),
        summary: format!(
            "{}. Every training sequence is cut into sub-sequences, fused, pre-segmented and labeled by the simulated \
             LESS annotator (one click per class holding more than the stated share of a component). Category counts \
             are the clicked classes of a component, over components with at least one click; coverages are shares \
             of all fused points.",
            exp.paper_ref
        ),
        tables: vec![table, pre],
        claims,
        figures,
        notes: vec![],
        meta: meta(ctx, &resolved, &metrics),
    };
    report.write(&ctx.out)?;
    Ok(())
}

/// Tables S2 (SemanticKITTI) and S3 (nuScenes): per class, sparse labels per point of the class (in units of
/// 0.1%) and the share of the class covered by propagated labels.
pub fn per_class(ctx: &Ctx, target: &str) -> Result<()> {
    let (path, exp) = load(ctx, target)?;
    let resolved = resolve(&exp, ctx)?;
    if resolved.len() != 1 {
        bail!("{}: {target} compares one dataset, found {}", path.display(), resolved.len());
    }
    let r = &resolved[0];
    let m = campaign(ctx, r)?;
    let space = m.label_space;
    let names: Vec<String> = space.class_names().iter().map(|s| s.to_string()).collect();
    let paper_sparse: Vec<f64> = exp.paper_list(&path, "sparse_x0_1pct")?;
    let paper_prop: Vec<f64> = exp.paper_list(&path, "propagated_pct")?;
    if paper_sparse.len() != names.len() || paper_prop.len() != names.len() {
        bail!("{}: the [paper] lists need one entry per class of {:?} ({})", path.display(), space, names.len());
    }
    let c = &m.counts;
    let per = |x: &[u64], k: usize, scale: f64| {
        let n = c.class_points[k + 1];
        (n > 0).then(|| scale * x[k + 1] as f64 / n as f64)
    };
    let sparse: Vec<Option<f64>> = (0..names.len()).map(|k| per(&c.class_sparse, k, 1000.0)).collect();
    let prop: Vec<Option<f64>> = (0..names.len()).map(|k| per(&c.class_propagated, k, 100.0)).collect();
    let table = Table::new(
        target,
        format!(
            "{}: per class, sparse labels per point of the class (x 0.1%) and propagated labels (% of the class).",
            r.name
        ),
        vec![
            Column::str("class", names.iter().cloned()),
            Column::f64("sparse x0.1% (ours)", sparse.clone(), 2),
            Column::f64("sparse x0.1% (paper)", paper_sparse.iter().map(|v| Some(*v)), 1),
            Column::f64("propagated % (ours)", prop.clone(), 1),
            Column::f64("propagated % (paper)", paper_prop.iter().map(|v| Some(*v)), 0),
        ],
    )?;
    let mut figures = chart(
        ctx,
        &format!("{target}-propagated"),
        &format!("{target}: propagated labels, % of each class"),
        names.clone(),
        vec![("ours".into(), prop.clone()), ("paper".into(), paper_prop.iter().map(|v| Some(*v)).collect())],
        false,
    )?;
    figures.extend(chart(
        ctx,
        &format!("{target}-sparse"),
        &format!("{target}: sparse labels per point of each class (x 0.1%)"),
        names.clone(),
        vec![("ours".into(), sparse.clone()), ("paper".into(), paper_sparse.iter().map(|v| Some(*v)).collect())],
        true,
    )?);
    // Claims: rare classes get relatively more clicks than common ones, large objects more propagation.
    let mut stats: Vec<(String, f64)> = Vec::new();
    let ratio = |a: &[&str], b: &[&str], v: &[Option<f64>]| {
        let mean = |s: &[&str]| {
            let x: Vec<f64> = s.iter().filter_map(|n| space.class_id(n)).filter_map(|id| v[id as usize - 1]).collect();
            x.iter().sum::<f64>() / x.len().max(1) as f64
        };
        mean(a) / mean(b)
    };
    let (rare, common, big) = match space {
        LabelSpace::SemanticKitti => (
            vec!["bicycle", "motorcyclist", "pole", "traffic-sign"],
            vec!["road", "sidewalk", "parking"],
            vec!["car", "truck", "other-vehicle", "building"],
        ),
        LabelSpace::Nuscenes => (
            vec!["bicycle", "pedestrian", "traffic-cone"],
            vec!["drivable-surface", "sidewalk", "other-flat"],
            vec!["bus", "car", "truck", "manmade"],
        ),
    };
    stats.push(("sparse rare / common".into(), ratio(&rare, &common, &sparse)));
    stats.push(("propagated large objects / ground".into(), ratio(&big, &common, &prop)));
    let claims = stat_claims(&exp, std::slice::from_ref(r), &[stats]);
    let report = Report {
        target: target.into(),
        title: exp.title.clone(),
        summary: format!(
            "{}. The same labeling campaign as Table 5, broken down by class: clicks per point of the class (in \
             units of 0.1%) and the share of the class's points that receive a propagated label (its component has \
             a single clicked class). Rare classes: {}; common ground classes: {}; large objects: {}.",
            exp.paper_ref,
            rare.join(", "),
            common.join(", "),
            big.join(", ")
        ),
        tables: vec![table],
        claims,
        figures,
        notes: vec![],
        meta: meta(ctx, &resolved, std::slice::from_ref(&m)),
    };
    report.write(&ctx.out)?;
    Ok(())
}

fn chart(
    ctx: &Ctx,
    name: &str,
    title: &str,
    categories: Vec<String>,
    series: Vec<(String, Vec<Option<f64>>)>,
    log_y: bool,
) -> Result<Vec<Figure>> {
    let dir = ctx.out.join("figures");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let png = format!("figures/{name}.png");
    let svg = format!("figures/{name}.svg");
    let c = BarChart {
        title: title.into(),
        categories,
        series,
        y_label: if log_y { "x 0.1% (log)".into() } else { "%".into() },
        log_y,
        errors: vec![],
    };
    bar_chart(&c, &ctx.out.join(&png), &ctx.out.join(&svg))?;
    Ok(vec![Figure { caption: title.into(), png, svg: Some(svg) }])
}

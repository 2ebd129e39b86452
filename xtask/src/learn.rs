//! The training targets' common runner: the row engine ([`less_core::rows`]) with this command line's
//! profile, run folder and progress bars, the data `data::resolve` found, and the report meta and claims every
//! training target writes.

use std::path::Path;

use anyhow::{bail, Result};
use less_core::experiment::Experiment;
use less_core::rows::{self, RowData, RowEnv, Splits};
pub use less_core::rows::{Curve, LabelCache, RowMetrics};

use crate::ctx::Ctx;
use crate::data::Resolved;
use crate::progress::progress;

/// The note every report over trained rows carries on the quick profile.
pub fn quick_note(ctx: &Ctx) -> Vec<String> {
    if ctx.profile == less_core::sim::RunProfile::Quick {
        vec!["The quick profile trains a few steps on seconds of data: a smoke test of the pipeline whose numbers say \
              nothing about the method. Use the default profile for results."
            .into()]
    } else {
        vec![]
    }
}

/// One line for the user, on stderr beside the progress bars.
fn note(line: &str) {
    eprintln!("{line}");
}

/// Where this invocation's rows run: its profile, `OUT/runs`, `--stored`, its progress bars.
fn env(ctx: &Ctx) -> RowEnv<'static> {
    RowEnv {
        profile: ctx.profile,
        runs: ctx.out.join("runs"),
        stored_only: ctx.stored_only,
        progress: &progress,
        note: &note,
    }
}

/// The rows' view of a resolved dataset, opened with `open` when a run first reads a scan.
fn row_data<'a>(r: &'a Resolved, open: &'a rows::Opener<'a>) -> Result<RowData<'a>> {
    Ok(RowData {
        name: &r.name,
        identity: &r.identity,
        space: r.declared()?.space,
        campaign: r.campaign.clone().unwrap_or_default(),
        open,
        same_training: r.same_training.as_deref(),
    })
}

/// `f` over the splits of a resolved dataset; it is opened (or generated) only when a run reads a scan.
fn with_splits<T>(r: &Resolved, f: impl FnOnce(&Splits) -> Result<T>) -> Result<T> {
    let open = || r.open().map_err(Into::into);
    f(&Splits::new(row_data(r, &open)?))
}

/// The experiment file `stem` of `folder` (or the user's file for that target) and the one dataset it is
/// measured on.
pub fn load_single(ctx: &Ctx, folder: &str, stem: &str) -> Result<(std::path::PathBuf, Experiment, Resolved)> {
    let path = ctx.experiment_file(folder, stem);
    let exp = Experiment::load(&path)?;
    let r = load_single_resolved(ctx, &exp, &path)?;
    Ok((path, exp, r))
}

/// A paper target's one experiment file ([`training_files`]) and the one dataset it is measured on.
pub fn load_target(ctx: &Ctx, target: &str) -> Result<(std::path::PathBuf, Experiment, Resolved)> {
    match training_files(target) {
        Some((folder, [stem], _)) => load_single(ctx, folder, stem),
        Some((_, stems, _)) => bail!("{target} trains from {} experiment files, not one", stems.len()),
        None => bail!("{target} trains nothing, so it has no training experiment file"),
    }
}

/// The one dataset a training experiment is measured on.
pub fn load_single_resolved(ctx: &Ctx, exp: &Experiment, path: &Path) -> Result<Resolved> {
    let mut resolved = crate::data::resolve(exp, ctx)?;
    if resolved.len() != 1 {
        bail!("{}: {} is measured on one dataset", path.display(), exp.target);
    }
    Ok(resolved.pop().expect("one dataset"))
}

/// The meta block of a report over trained rows: profile, commit, dataset, and per row its label counts,
/// steps, final loss, mIoU and run (auxiliary rows, absent from the tables, included).
pub fn rows_meta(
    ctx: &Ctx,
    exp: &Experiment,
    path: &Path,
    rows: &[RowMetrics],
    r: &Resolved,
) -> Result<std::collections::BTreeMap<String, String>> {
    let mut meta = target_meta(ctx, exp, path, r)?;
    for (row, m) in exp.rows.iter().zip(rows) {
        meta.insert(
            format!("row: {}", row.name),
            format!(
                "{} sparse, {} propagated, {} weak of {} training points; {} steps; final loss {:.3}; mIoU {:.1}{}; run {}",
                m.sparse_points,
                m.propagated_points,
                m.weak_points,
                m.training_points,
                m.steps,
                m.final_loss,
                100.0 * m.scores.miou,
                m.intervals.as_ref().map(|ci| format!(" over {} validation scans", ci.scans)).unwrap_or_default(),
                m.run
            ),
        );
    }
    Ok(meta)
}

/// Supplement S.1's training settings, as a report names them beside the recipe its rows trained with.
pub const PAPER_RECIPE: &str =
    "Adam, lr 1e-3 decayed to 1e-4; weighted cross-entropy; batch 12 single scans (8 multi-scan), every point of each scan";

/// The meta every training target's report opens with: profile, commit, dataset and `training recipe`, what
/// every row of `exp` starts from on `ctx.profile` (a row's own `set` may change it, as the fine-tunes' lr
/// 1e-4 does) beside supplement S.1's settings, so a reader sees each deviation from the paper in the report.
pub fn target_meta(
    ctx: &Ctx,
    exp: &Experiment,
    path: &Path,
    r: &Resolved,
) -> Result<std::collections::BTreeMap<String, String>> {
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("profile".into(), ctx.profile.name().to_string());
    meta.insert("commit".into(), crate::data::commit());
    meta.insert("dataset".into(), crate::data::describe(r));
    if let Some(l) = exp.base_learning(path, ctx.profile)? {
        meta.insert("training recipe".into(), format!("{} (supplement S.1: {PAPER_RECIPE})", l.train.recipe_summary()));
    }
    Ok(meta)
}

/// Seeds a training target trains every row with: `--seeds`, else the file's `seeds` on the default and
/// full profiles (the quick profile is a smoke test of one seed unless `--seeds` asks), else one.
pub fn seeds_for(ctx: &Ctx, exp: &Experiment) -> u32 {
    match ctx.seeds {
        Some(n) => n,
        None if ctx.profile == less_core::sim::RunProfile::Quick => 1,
        None => exp.seeds.map_or(1, |s| s.get()),
    }
}

/// How a target moves its rows from one seed to the next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seeding {
    /// The paper targets: seed offset `s` moves every row's training and campaign seeds
    /// ([`Experiment::with_seed`]), so the clicks are drawn anew; `seeds_for` says how many.
    Labels,
    /// The learning curves: seed `s` is the file's training seed plus `s`, the labels unchanged; the file's
    /// `seeds` says how many.
    Training,
}

/// How many seeds a target of `seeding` trains `exp` over.
pub fn seed_count(ctx: &Ctx, exp: &Experiment, seeding: Seeding) -> u32 {
    match seeding {
        Seeding::Labels => seeds_for(ctx, exp),
        Seeding::Training => exp.seeds.map_or(1, |s| s.get()),
    }
}

/// `exp` at seed `s` under `seeding` (seed 0 is the file as written).
pub fn at_seed(ctx: &Ctx, exp: &Experiment, path: &Path, s: u64, seeding: Seeding) -> Result<Experiment> {
    Ok(match seeding {
        Seeding::Labels => exp.with_seed(path, ctx.profile, s, true)?,
        Seeding::Training => {
            let base = exp.learning.as_ref().map_or(0, |l| l.train.seed);
            exp.with_overrides(path, &[("train.seed".into(), toml::Value::Integer((base + s) as i64))])?
        }
    })
}

/// A target's rows over its seeds: per seed offset, every row's metrics in file order.
pub struct Seeded {
    pub per_seed: Vec<Vec<RowMetrics>>,
    /// The seeds the target asked for; under `reproduce --stored`, fewer may be in `per_seed`.
    pub asked: u32,
    /// Under `reproduce --stored`: each seed offset left out, with how many of its rows' runs are stored.
    pub left_out: Vec<(u64, usize)>,
}

/// Every row of `exp` trained on seed offsets `0..seeds` ([`Seeding::Labels`]). Offset 0 is the file as
/// written, and a run of any offset is keyed like every other run, so runs are shared with other targets and
/// with `sweep`, and reused.
///
/// Under `reproduce --stored` nothing trains: a seed enters only when every row's run of it is stored (so
/// claims still pair whole seeds), the others are named in `left_out`, and a target with no such seed fails
/// with [`NothingStored`], which [`write_pending`] turns into its report.
pub fn run_seeds(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path, seeds: u32) -> Result<Seeded> {
    let mut out = Seeded { per_seed: Vec::new(), asked: seeds, left_out: Vec::new() };
    let mut stored: Vec<Vec<bool>> = Vec::new();
    for s in 0..seeds as u64 {
        if seeds > 1 {
            eprintln!("{}: seed +{s} of {seeds}", exp.target);
        }
        let at = at_seed(ctx, exp, path, s, Seeding::Labels)?;
        if !ctx.stored_only {
            out.per_seed.push(run_rows(ctx, r, &at, path)?);
            continue;
        }
        let rows = stored_rows(ctx, r, &at, path)?;
        stored.push(rows.iter().map(Option::is_some).collect());
        match rows.into_iter().collect::<Option<Vec<_>>>() {
            Some(all) => out.per_seed.push(all),
            None => {
                let have = stored[s as usize].iter().filter(|b| **b).count();
                eprintln!("{}: seed +{s} left out: {have} of {} runs stored", exp.target, exp.rows.len());
                out.left_out.push((s, have));
            }
        }
    }
    if out.per_seed.is_empty() {
        // The claims about trained rows, as `compare_claims` would decide them.
        let claims =
            exp.claims.iter().filter(|c| c.compare.is_some()).map(|c| (c.text.clone(), c.paper.clone())).collect();
        let rows = exp.rows.iter().map(|r| r.name.clone()).collect();
        return Err(NothingStored {
            title: exp.title.clone(),
            rows,
            claims,
            stored,
            meta: target_meta(ctx, exp, path, r)?,
        }
        .into());
    }
    Ok(out)
}

/// Under `reproduce --stored`, a training target none of whose seeds has every run stored: what its report
/// shows instead of numbers ([`write_pending`]).
#[derive(Debug)]
pub struct NothingStored {
    /// The experiment file's title.
    pub title: String,
    pub rows: Vec<String>,
    /// Each claim the file declares: its text and the paper's statement.
    pub claims: Vec<(String, Option<String>)>,
    /// Per seed offset, per row: whether its run is stored.
    pub stored: Vec<Vec<bool>>,
    pub meta: std::collections::BTreeMap<String, String>,
}

impl NothingStored {
    fn counts(&self) -> (usize, usize) {
        (self.stored.iter().flatten().filter(|b| **b).count(), self.stored.iter().map(Vec::len).sum())
    }
}

impl std::fmt::Display for NothingStored {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (have, all) = self.counts();
        write!(
            f,
            "{}: no seed has every run stored ({have} of {all} runs), so nothing to render over seeds",
            self.title
        )
    }
}

impl std::error::Error for NothingStored {}

/// The title of `target`'s report, for a target that shares its experiment file (titled `file_title`) with
/// another: Tables S1 and S4 show Table 3's and Table 7's rows per class.
pub fn report_title(target: &str, file_title: &str) -> String {
    match target {
        "tableS1" => "Table S1: nuScenes validation per class".into(),
        "tableS4" => "Table S4: multi-scan distillation per class".into(),
        _ => file_title.to_string(),
    }
}

/// `target`'s report while none of its seeds is stored in full: which runs are stored and which a plain
/// `reproduce` would train, and every claim of its file as not checked yet. It replaces any earlier report of
/// the target, so no verdict of an earlier benchmark or recipe stays on the front page.
pub fn write_pending(ctx: &Ctx, target: &str, p: &NothingStored) -> Result<()> {
    let (have, all) = p.counts();
    let mut cols = vec![less_report::Column::str("row", p.rows.iter().cloned())];
    for (s, stored) in p.stored.iter().enumerate() {
        cols.push(less_report::Column::str(
            format!("seed +{s}"),
            stored.iter().map(|b| if *b { "stored" } else { "to train" }),
        ));
    }
    let table = less_report::Table::new(
        "runs",
        "Each row's run of each seed: stored in the run folder, or not trained yet.",
        cols,
    )?;
    let claims = p
        .claims
        .iter()
        .map(|(text, paper)| {
            let paper = paper.as_ref().map(|s| format!("; paper: {s}")).unwrap_or_default();
            less_report::Claim::new(text.clone(), None, format!("not measured yet: {have} of {all} runs stored{paper}"))
        })
        .collect();
    less_report::Report {
        target: target.to_string(),
        title: report_title(target, &p.title),
        summary: format!(
            "Not measured yet on the {} profile: no seed has all its rows' runs stored ({have} of {all} runs are). \
             `cargo xtask reproduce {target}` trains the rest and resumes where it stopped; `--plan` lists them.",
            ctx.profile.name()
        ),
        tables: vec![table],
        claims,
        figures: vec![],
        notes: vec![],
        meta: {
            let mut meta = p.meta.clone();
            meta.insert("seeds".into(), format!("0 of {}; no seed has every run stored", p.stored.len()));
            meta
        },
    }
    .write(&ctx.out)?;
    Ok(())
}

/// A seeded target's meta: how many seeds, any left out under `reproduce --stored`, and per row its run of
/// each seed (`runs: <row>`, seed order).
pub fn seed_runs_meta(meta: &mut std::collections::BTreeMap<String, String>, exp: &Experiment, seeded: &Seeded) {
    let per_seed = &seeded.per_seed;
    let left: Vec<String> = seeded
        .left_out
        .iter()
        .map(|(s, have)| format!("seed +{s} ({have} of {} runs stored)", exp.rows.len()))
        .collect();
    let seeds = match left.as_slice() {
        [] => per_seed.len().to_string(),
        _ => format!("{} of {}; not stored yet, so left out: {}", per_seed.len(), seeded.asked, left.join(", ")),
    };
    meta.insert("seeds".into(), seeds);
    for (k, row) in exp.rows.iter().enumerate() {
        let runs: Vec<&str> = per_seed.iter().filter_map(|rows| rows.get(k)).map(|m| m.run.as_str()).collect();
        meta.insert(format!("runs: {}", row.name), runs.join(" "));
    }
}

/// The 95% interval over seeds of a mean (none for one seed), as a chart's error bar.
pub fn whisker(m: Option<less_core::verdict::MeanInterval>) -> Option<[f64; 2]> {
    m.and_then(|m| m.interval)
}

/// The half-width of a 95% interval over seeds (none for one seed), for a table's `±` column.
pub fn half_width(m: Option<less_core::verdict::MeanInterval>) -> Option<f64> {
    m.and_then(|m| m.interval).map(|[lo, hi]| (hi - lo) / 2.0)
}

/// The claims `exp` declares about its rows (`compare`, [`less_core::verdict`]), decided over the seeds of
/// `per_seed` (per seed offset, every row's metrics in file order) as report claims; claims with a `check`
/// are the label targets' and are skipped here.
pub fn compare_claims(
    exp: &Experiment,
    per_seed: &[Vec<RowMetrics>],
    space: less_core::LabelSpace,
) -> Vec<less_report::Claim> {
    rows::claims::decide(exp, per_seed, space)
        .into_iter()
        .map(|(c, check, out)| {
            let mut evidence = match check.metrics().as_slice() {
                [one] => format!("{} of {}", one.label(), out.evidence(check.unit())),
                _ => out.evidence(check.unit()),
            };
            if let Some(p) = &c.paper {
                evidence.push_str(&format!("; paper: {p}"));
            }
            less_report::Claim { text: c.text.clone(), held: out.verdict.held(), evidence, seeds: Some(out.seeds()) }
        })
        .collect()
}

/// The claims `exp` declares about its data or labels (a `check`, which no seed moves), each decided on every
/// dataset of `resolved` by `check(claim's check, dataset index)`: held where it holds on all of them, the
/// datasets' evidence joined. `check` answers `None` for a kind of check its target does not compute, and
/// such a claim (or one without a check) is reported as not checked.
pub fn data_claims(
    exp: &Experiment,
    resolved: &[Resolved],
    mut check: impl FnMut(&less_core::experiment::Check, usize) -> Option<(bool, String)>,
) -> Vec<less_report::Claim> {
    exp.claims
        .iter()
        .map(|c| {
            let not_checked = || less_report::Claim {
                text: c.text.clone(),
                held: None,
                evidence: "this target checks statistics only".into(),
                seeds: None,
            };
            let Some(kind) = &c.check else { return not_checked() };
            let mut held = true;
            let mut evidence = Vec::new();
            for (i, r) in resolved.iter().enumerate() {
                let Some((ok, ev)) = check(kind, i) else { return not_checked() };
                held &= ok;
                evidence.push(format!("{}: {ev}", r.name));
            }
            less_report::Claim { text: c.text.clone(), held: Some(held), evidence: evidence.join("; "), seeds: None }
        })
        .collect()
}

/// Row `k`'s statistic `f` over the seeds of `per_seed` (mean, sd and 95% interval).
pub use less_core::rows::claims::over_seeds;

/// Every row of a training experiment, in file order.
pub fn run_rows(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path) -> Result<Vec<RowMetrics>> {
    run_rows_cached(ctx, r, exp, path, &mut LabelCache::default())
}

/// [`run_rows`] with the labels (and a teacher's fused clouds) of `cache`, filled as rows need them: a sweep
/// keeps one across the seeds of its tasks, whose labels do not change with the training seed.
pub fn run_rows_cached(
    ctx: &Ctx,
    r: &Resolved,
    exp: &Experiment,
    path: &Path,
    cache: &mut LabelCache,
) -> Result<Vec<RowMetrics>> {
    if exp.rows.is_empty() {
        bail!("{}: a training target needs [[rows]]", path.display());
    }
    with_splits(r, |sp| Ok(rows::run_rows(&env(ctx), sp, exp, path, cache)?))
}

/// [`run_rows`] that leaves out (as `None`) the rows whose runs are not stored, under `reproduce --stored`;
/// every other error stops it.
pub fn stored_rows(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path) -> Result<Vec<Option<RowMetrics>>> {
    with_splits(r, |sp| Ok(rows::stored_rows(&env(ctx), sp, exp, path, &mut LabelCache::default())?))
}

/// The experiment files a reproduce target trains from (folder, file stems) and how it moves them over seeds;
/// `None` for a target that trains nothing (the registry, [`crate::targets`], says).
pub fn training_files(target: &str) -> Option<(&'static str, &'static [&'static str], Seeding)> {
    crate::targets::find(target)?.files.map(|f| (f.folder, f.stems, f.seeding))
}

/// One target's runs, as `reproduce --plan` lists them: every (row, seed) run key, in order.
pub struct TargetPlan {
    pub target: String,
    pub rows: usize,
    pub seeds: u32,
    pub keys: Vec<String>,
    /// Per seed offset, its rows' keys: the seeds a report over whole seeds can use once all are stored
    /// (one file's targets only; empty for the learning curves' two files).
    pub per_seed: Vec<Vec<String>>,
    /// Per key, the same row's run on the same training data under an earlier validation split, whose
    /// weights it scores when they are stored (`rows::same_training_keys`).
    pub earlier: Vec<Option<String>>,
}

/// The runs `target` trains or reuses under `ctx`, without training anything or reading any scan.
pub fn plan(ctx: &Ctx, target: &str) -> Result<Option<TargetPlan>> {
    let Some((folder, files, seeding)) = training_files(target) else { return Ok(None) };
    let mut p = TargetPlan {
        target: target.to_string(),
        rows: 0,
        seeds: 0,
        keys: Vec::new(),
        per_seed: Vec::new(),
        earlier: Vec::new(),
    };
    let open = || -> std::result::Result<less_core::dataset::Dataset, Box<dyn std::error::Error + Send + Sync>> {
        Err("planning reads no scan".into())
    };
    for file in files {
        let (path, exp, r) = load_single(ctx, folder, file)?;
        let seeds = seed_count(ctx, &exp, seeding);
        let data = row_data(&r, &open)?;
        for s in 0..seeds as u64 {
            let seeded = at_seed(ctx, &exp, &path, s, seeding)?;
            let keys = rows::run_keys(ctx.profile, &data, &seeded, &path)?;
            p.earlier.extend(rows::same_training_keys(ctx.profile, &data, &seeded, &path)?);
            p.keys.extend(keys.iter().cloned());
            if files.len() == 1 {
                p.per_seed.push(keys);
            }
        }
        p.rows += exp.rows.len();
        p.seeds = p.seeds.max(seeds);
    }
    Ok(Some(p))
}

/// `reproduce --plan`: per target, its runs and how many of them `OUT/runs` holds finished, then the distinct
/// runs over all the targets (a row two targets share is one run) and the time the stored ones took.
pub fn print_plan(ctx: &Ctx, targets: &[String]) -> Result<()> {
    let store = less_core::runs::RunStore::new(ctx.out.join("runs"));
    let finished = |k: &str| store.is_finished(k);
    let wall = |k: &str| store.timings(k).map(|t| t.wall_s);
    let mut all: Vec<String> = Vec::new();
    // Runs whose weights a stored run on the same training data already holds: scored, not trained.
    let mut scored: std::collections::BTreeSet<String> = Default::default();
    println!(
        "{:<9} {:>5} {:>6} {:>5} {:>7} {:>8} {:>9} {:>8}",
        "target", "rows", "seeds", "runs", "stored", "to score", "to train", "complete"
    );
    for t in targets {
        match plan(ctx, t)? {
            None => println!("{t:<9} trains nothing"),
            Some(p) => {
                let stored = p.keys.iter().filter(|k| finished(k)).count();
                // Seeds with every row stored: what `reproduce --stored` renders.
                let complete = match p.per_seed.is_empty() {
                    true => "-".to_string(),
                    false => p.per_seed.iter().filter(|keys| keys.iter().all(|k| finished(k))).count().to_string(),
                };
                let mut to_score = 0;
                for (k, e) in p.keys.iter().zip(&p.earlier) {
                    if !finished(k) && e.as_ref().is_some_and(|e| rows::has_weights(&ctx.out.join("runs").join(e))) {
                        scored.insert(k.clone());
                        to_score += 1;
                    }
                }
                let to_train = p.keys.len() - stored - to_score;
                println!(
                    "{:<9} {:>5} {:>6} {:>5} {:>7} {:>8} {:>9} {:>8}",
                    p.target,
                    p.rows,
                    p.seeds,
                    p.keys.len(),
                    stored,
                    to_score,
                    to_train,
                    complete
                );
                all.extend(p.keys);
            }
        }
    }
    all.sort();
    all.dedup();
    let stored: Vec<&String> = all.iter().filter(|k| finished(k)).collect();
    // Runs that trained: a run that scored another's weights took the scoring time only.
    let trained = |k: &str| !ctx.out.join("runs").join(k).join(rows::WEIGHTS_FROM_FILE).is_file();
    let mut secs: Vec<f64> = stored.iter().filter(|k| trained(k)).filter_map(|k| wall(k)).collect();
    secs.sort_by(f64::total_cmp);
    let to_score = all.iter().filter(|k| scored.contains(*k)).count();
    let todo = all.len() - stored.len() - to_score;
    print!(
        "distinct runs: {}, stored {}, to score from stored weights {to_score}, to train {todo}",
        all.len(),
        stored.len()
    );
    match secs.get(secs.len() / 2) {
        // The median, since a run trained beside other work, or resumed, takes longer than its own cost.
        Some(m) => println!(
            "; a stored run took {:.1} min (median of {}), so about {:.1} h to go",
            m / 60.0,
            secs.len(),
            todo as f64 * m / 3600.0
        ),
        None => println!(),
    }
    Ok(())
}

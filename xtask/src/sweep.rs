//! `cargo xtask sweep FILE --set key=a,b --seeds N [--shard i/N] [--jobs J] [--emit slurm]`: every row of a
//! training experiment file at every point of a grid of `[learning]` overrides and every seed
//! ([`less_core::sweep`] plans the tasks). Each task's rows are trained by [`crate::learn`], so a finished run
//! is never recomputed and an interrupted one resumes from its checkpoint; a task's record
//! (`OUT/tasks/*.json`) is written atomically once all its rows are done. Whatever tasks are recorded, from
//! any shard on any machine writing into the same folder, are merged into `OUT/sweep.{md,csv,parquet,json}`
//! (mean, sd and 95% interval over seeds per point and row, by polars).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use less_core::experiment::Experiment;
use less_core::sweep::{self, Axis, Shard, Task};
use less_report::aggregate;
use less_report::{Column, Report, Table};
use serde::{Deserialize, Serialize};

use crate::ctx::{default_cache, Ctx};
use crate::flags::{DataArgs, SweepArgs};
use crate::learn;

/// What the sweep command was asked.
pub struct Args {
    pub file: PathBuf,
    pub set: Vec<String>,
    pub seeds: u64,
    pub shard: Shard,
    pub jobs: usize,
    pub slurm: bool,
    /// Slurm array size (default: one array task per sweep task).
    pub array: Option<usize>,
    pub aggregate_only: bool,
    /// Seeds also move every row's campaign seed, so the labels are drawn anew per seed.
    pub vary_labels: bool,
    /// The words that repeat this sweep (for Slurm and for parallel jobs), without `--shard`/`--jobs`.
    pub command: Vec<String>,
}

/// One finished task: its identity, point, seed and every row's result.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskRecord {
    /// The hash of everything the task's numbers depend on ([`task_key`]): a record whose key differs from
    /// the task's was made from another version of the file and is recomputed, never reported as this one.
    #[serde(default)]
    pub key: String,
    pub point: usize,
    /// The point's overrides as `key=value`.
    pub overrides: Vec<(String, String)>,
    pub seed: u64,
    /// Whether the seed also moved the campaign seed (`--vary-labels`).
    #[serde(default)]
    pub vary_labels: bool,
    /// Class names of the label space, in the order of every row's `iou`.
    #[serde(default)]
    pub classes: Vec<String>,
    pub rows: Vec<RowRecord>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RowRecord {
    pub name: String,
    pub run: String,
    pub miou: f64,
    pub accuracy: f64,
    /// Per training class (index = training id - 1), %.
    pub iou: Vec<f64>,
}

/// A task's identity: the resolved experiment of the task (the whole file as parsed, the point's overrides
/// and the seed offset applied to every row), the dataset it is measured on and the profile. Not the grid
/// point's number or the row names: editing the file changes the key.
fn task_key(ctx: &Ctx, e: &Experiment, r: &crate::data::Resolved) -> String {
    less_core::runs::run_key("sweep-task", &(e, &r.name, &r.identity, format!("{:?}", ctx.profile)), 0)
}

fn task_path(out: &Path, t: Task) -> PathBuf {
    out.join("tasks").join(format!("p{:04}-s{:03}.json", t.point, t.seed))
}

/// The experiment of one task: the point's overrides on every row, then the task's seed offset
/// ([`Experiment::with_seed`]).
fn task_experiment(
    ctx: &Ctx,
    exp: &Experiment,
    path: &Path,
    point: &[(String, toml::Value)],
    seed: u64,
    vary_labels: bool,
) -> Result<Experiment> {
    Ok(exp.with_overrides(path, point)?.with_seed(path, ctx.profile, seed, vary_labels)?)
}

/// The sweep the command line asks for: its flags turned into [`Args`] (with the words that repeat it in a
/// Slurm task or a parallel job) and a context, then [`run`].
pub fn from_flags(flags: SweepArgs) -> Result<()> {
    let SweepArgs {
        file,
        set,
        seeds,
        vary_labels,
        shard,
        jobs,
        emit,
        array,
        aggregate,
        profile,
        out,
        data: DataArgs { kitti_root, nuscenes_root, cache },
    } = flags;
    let stem = file.file_stem().and_then(|s| s.to_str()).unwrap_or("sweep").to_string();
    let out = out.unwrap_or_else(|| PathBuf::from("reports").join("sweeps").join(stem));
    // The words that repeat this sweep elsewhere (Slurm tasks, parallel jobs): everything but the
    // shard and job split. Paths are made absolute, since a Slurm task runs in the workspace root,
    // not where the sweep was asked for.
    let absolute = |p: &Path| std::path::absolute(p).with_context(|| format!("resolving {}", p.display()));
    let out = absolute(&out)?;
    let file = if file.is_file() { absolute(&file)? } else { file };
    let mut command: Vec<String> = vec!["cargo".into(), "xtask".into(), "sweep".into(), file.display().to_string()];
    for s in &set {
        command.extend(["--set".to_string(), s.clone()]);
    }
    command.extend([
        "--seeds".into(),
        seeds.to_string(),
        "--profile".into(),
        less_core::sim::RunProfile::from(profile).name().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]);
    if vary_labels {
        command.push("--vary-labels".into());
    }
    for (flag, v) in [("--kitti-root", &kitti_root), ("--nuscenes-root", &nuscenes_root), ("--cache", &cache)] {
        if let Some(v) = v {
            command.extend([flag.to_string(), absolute(v)?.display().to_string()]);
        }
    }
    let shard = match shard {
        Some(s) => less_core::sweep::Shard::parse(&s).map_err(anyhow::Error::msg)?,
        None => less_core::sweep::Shard::ALL,
    };
    if jobs == 0 {
        bail!("--jobs needs at least 1");
    }
    let ctx = Ctx { kitti_root, nuscenes_root, ..Ctx::new(profile.into(), out, cache.unwrap_or_else(default_cache)) };
    let args = Args {
        file,
        set,
        seeds,
        shard,
        jobs,
        slurm: emit.is_some(),
        array,
        aggregate_only: aggregate,
        vary_labels,
        command,
    };
    run(&ctx, &args)?;
    Ok(())
}

pub fn run(ctx: &Ctx, a: &Args) -> Result<()> {
    let path = if a.file.is_file() { a.file.clone() } else { crate::ctx::workspace_root().join(&a.file) };
    let exp = Experiment::load(&path)?;
    if exp.rows.is_empty() {
        bail!("{}: a sweep needs a training experiment file (with [[rows]])", path.display());
    }
    let axes: Vec<Axis> =
        a.set.iter().map(|s| sweep::parse_axis(s).map_err(anyhow::Error::msg)).collect::<Result<_>>()?;
    let points = sweep::points(&axes);
    // Every point is checked before anything runs: a typo in a key or a value fails now.
    for p in &points {
        exp.with_overrides(&path, p).with_context(|| format!("sweep point {}", show(p)))?;
    }
    if a.seeds == 0 {
        bail!("--seeds needs at least 1");
    }
    let all = sweep::tasks(points.len(), a.seeds);
    std::fs::create_dir_all(ctx.out.join("tasks")).with_context(|| format!("creating {}", ctx.out.display()))?;
    if a.slurm {
        let n = a.array.unwrap_or(all.len()).clamp(1, all.len());
        let script = ctx.out.join("sweep.slurm.sh");
        let logs = ctx.out.join("logs");
        std::fs::create_dir_all(&logs)?;
        let text = sweep::slurm_script(
            &a.command,
            &crate::ctx::workspace_root().display().to_string(),
            n,
            &logs.display().to_string(),
        );
        std::fs::write(&script, text).with_context(|| format!("writing {}", script.display()))?;
        eprintln!("sweep: {} tasks in {n} array tasks; submit with `sbatch {}`", all.len(), script.display());
        return Ok(());
    }
    if !a.aggregate_only {
        if a.jobs > 1 {
            run_jobs(ctx, a)?;
        } else {
            let mine = a.shard.select(&all);
            let resolved = learn::load_single_resolved(ctx, &exp, &path)?;
            // The seeds of one grid point train on the same labels (LESS's take minutes on the default
            // profile, a teacher's fused clouds more): labelled once for them, unless each seed draws its own
            // (--vary-labels). A new point starts afresh, so that label sets of several points (a grid over
            // the budget, say) never pile up in memory.
            let mut cache = learn::LabelCache::default();
            let mut cached_point = None;
            for (k, t) in mine.iter().enumerate() {
                let record = task_path(&ctx.out, *t);
                let e = task_experiment(ctx, &exp, &path, &points[t.point], t.seed, a.vary_labels)?;
                let key = task_key(ctx, &e, &resolved);
                if let Some(old) = read_record(&record)? {
                    same_sweep(&old, &record, &points[t.point], a.vary_labels)?;
                    if old.key == key {
                        continue;
                    }
                    eprintln!(
                        "sweep: {} was recorded for another version of {} (key {:?}, now {key}); computing it again",
                        record.display(),
                        path.display(),
                        old.key
                    );
                }
                eprintln!(
                    "sweep: task {}/{} (point {}: {}, seed +{})",
                    k + 1,
                    mine.len(),
                    t.point,
                    show(&points[t.point]),
                    t.seed
                );
                if a.vary_labels || cached_point != Some(t.point) {
                    cache = learn::LabelCache::default();
                    cached_point = Some(t.point);
                }
                let rows = learn::run_rows_cached(ctx, &resolved, &e, &path, &mut cache)?;
                let space = resolved.declared()?.space;
                let rec = TaskRecord {
                    key,
                    point: t.point,
                    overrides: points[t.point].iter().map(|(k, v)| (k.clone(), v.to_string())).collect(),
                    seed: t.seed,
                    vary_labels: a.vary_labels,
                    classes: space.class_names().iter().map(|c| c.to_string()).collect(),
                    rows: e
                        .rows
                        .iter()
                        .zip(&rows)
                        .map(|(r, m)| RowRecord {
                            name: r.name.clone(),
                            run: m.run.clone(),
                            miou: 100.0 * m.scores.miou,
                            accuracy: 100.0 * m.scores.accuracy,
                            iou: (1..=space.num_classes()).map(|c| 100.0 * m.scores.iou[c]).collect(),
                        })
                        .collect(),
                };
                let tmp = less_core::runs::temp_path(&record);
                std::fs::write(&tmp, serde_json::to_string_pretty(&rec)?)
                    .with_context(|| format!("writing {}", tmp.display()))?;
                std::fs::rename(&tmp, &record).with_context(|| format!("writing {}", record.display()))?;
            }
        }
    }
    aggregate_folder(ctx, &exp, &path, &points, &all, a.vary_labels)
}

/// A folder holds one sweep: a record of another grid or seed policy is neither merged as this sweep's nor
/// overwritten by it.
fn same_sweep(rec: &TaskRecord, p: &Path, point: &[(String, toml::Value)], vary_labels: bool) -> Result<()> {
    let want: Vec<(String, String)> = point.iter().map(|(k, v)| (k.clone(), v.to_string())).collect();
    if rec.overrides != want || rec.vary_labels != vary_labels {
        bail!(
            "{}: recorded by another sweep (point {:?}, vary labels {}; this sweep: {:?}, {}); give this sweep its own --out",
            p.display(),
            rec.overrides,
            rec.vary_labels,
            want,
            vary_labels
        );
    }
    Ok(())
}

/// A task record, if one is there.
fn read_record(p: &Path) -> Result<Option<TaskRecord>> {
    if !p.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    Ok(Some(
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not a task record; delete it to recompute the task", p.display()))?,
    ))
}

/// `key=value key=value`, or `base` for the point without overrides.
fn show(p: &[(String, toml::Value)]) -> String {
    if p.is_empty() {
        "base".into()
    } else {
        p.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(" ")
    }
}

/// Run the shard as `jobs` child processes, each one sub-shard, the cores split between them.
fn run_jobs(ctx: &Ctx, a: &Args) -> Result<()> {
    let exe = std::env::current_exe()?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / a.jobs).max(1);
    let mut children = Vec::new();
    for j in 1..=a.jobs {
        let sub = a.shard.split(j, a.jobs);
        // `command` starts with `cargo xtask`; the child is this executable.
        let mut c = std::process::Command::new(&exe);
        c.args(&a.command[2..])
            .arg("--shard")
            .arg(format!("{}/{}", sub.index, sub.count))
            .env("RAYON_NUM_THREADS", threads.to_string());
        let log = ctx.out.join(format!("job-{j}.log"));
        let f = std::fs::File::create(&log)?;
        c.stdout(f.try_clone()?).stderr(f);
        children.push((j, log, c.spawn().with_context(|| format!("starting job {j}"))?));
    }
    let mut failed = Vec::new();
    for (j, log, mut ch) in children {
        if !ch.wait()?.success() {
            failed.push(format!("job {j} (log: {})", log.display()));
        }
    }
    if !failed.is_empty() {
        bail!("sweep: {} failed; finished runs are kept, run the sweep again to resume", failed.join(", "));
    }
    Ok(())
}

/// The claims the file declares, decided at every grid point over the seeds whose runs are all stored (a
/// claim on fewer than three is never held, [`less_core::verdict`]); with more than one point each claim is
/// named after its point.
fn point_claims(
    ctx: &Ctx,
    exp: &Experiment,
    path: &Path,
    points: &[Vec<(String, toml::Value)>],
    recs: &[TaskRecord],
    vary_labels: bool,
    resolved: &crate::data::Resolved,
) -> Result<Vec<less_report::Claim>> {
    if exp.claims.is_empty() {
        return Ok(Vec::new());
    }
    let space = resolved.declared()?.space;
    let mut out = Vec::new();
    for (p, point) in points.iter().enumerate() {
        let mut seeds: Vec<u64> = recs.iter().filter(|r| r.point == p).map(|r| r.seed).collect();
        seeds.sort_unstable();
        let mut per_seed = Vec::new();
        for s in seeds {
            let e = task_experiment(ctx, exp, path, point, s, vary_labels)?;
            if let Some(rows) = learn::stored_rows(ctx, resolved, &e, path)?.into_iter().collect::<Option<Vec<_>>>() {
                per_seed.push(rows);
            }
        }
        let at_point = exp.with_overrides(path, point)?;
        for mut c in learn::compare_claims(&at_point, &per_seed, space) {
            if points.len() > 1 {
                c.text = format!("{}: {}", show(point), c.text);
            }
            out.push(c);
        }
    }
    Ok(out)
}

/// Merge every recorded task into the sweep report.
fn aggregate_folder(
    ctx: &Ctx,
    exp: &Experiment,
    path: &Path,
    points: &[Vec<(String, toml::Value)>],
    all: &[Task],
    vary_labels: bool,
) -> Result<()> {
    let resolved = learn::load_single_resolved(ctx, exp, path)?;
    // Shards in other processes may write records and merge at the same time: one merges at a time.
    let _lock = less_core::runs::FolderLock::wait(&ctx.out, "the sweep folder")?;
    let mut recs = Vec::new();
    let mut stale = Vec::new();
    for t in all {
        let p = task_path(&ctx.out, *t);
        if let Some(rec) = read_record(&p)? {
            same_sweep(&rec, &p, &points[t.point], vary_labels)?;
            let e = task_experiment(ctx, exp, path, &points[t.point], t.seed, vary_labels)?;
            if rec.key != task_key(ctx, &e, &resolved) {
                stale.push(p.display().to_string());
                continue;
            }
            recs.push(rec);
        }
    }
    if !stale.is_empty() {
        eprintln!(
            "sweep: {} task record(s) were made from another version of {} and are left out until recomputed (run the sweep without --aggregate): {}",
            stale.len(),
            path.display(),
            stale.join(", ")
        );
    }
    if recs.is_empty() {
        eprintln!("sweep: no task has finished yet");
        return Ok(());
    }
    let (mut point, mut seed, mut row, mut miou, mut acc, mut run) = (vec![], vec![], vec![], vec![], vec![], vec![]);
    for r in &recs {
        for x in &r.rows {
            point.push(show(&points[r.point]));
            seed.push(Some(r.seed as f64));
            row.push(x.name.clone());
            miou.push(Some(x.miou));
            acc.push(Some(x.accuracy));
            run.push(x.run.clone());
        }
    }
    let runs = Table::new(
        "runs",
        "Every finished run: its point, seed offset, row and scores.",
        vec![
            Column::str("point", point),
            Column::f64("seed", seed, 0),
            Column::str("row", row),
            Column::f64("mIoU %", miou, 1),
            Column::f64("accuracy %", acc, 1),
            Column::str("run", run),
        ],
    )?;
    let df = runs.to_dataframe()?;
    let sum_path = ctx.out.join("sweep.csv");
    let summary = aggregate::summarize(&df, &["point", "row"], &["mIoU %", "accuracy %"], &sum_path)?;
    let table = aggregate::to_table(
        &summary,
        "summary",
        "Per point and row over the finished seeds: mean, sample standard deviation and the half-width of the 95% Student-t interval of the mean (none for one seed).",
        2,
        &sum_path,
    )?;
    // Per class, in long form (point, row, class), aggregated the same way.
    let (mut cp, mut cr, mut cc, mut cv) = (vec![], vec![], vec![], vec![]);
    for r in &recs {
        for x in &r.rows {
            for (name, v) in r.classes.iter().zip(&x.iou) {
                cp.push(show(&points[r.point]));
                cr.push(x.name.clone());
                cc.push(name.clone());
                cv.push(v.is_finite().then_some(*v));
            }
        }
    }
    let long = Table::new(
        "per-class-runs",
        "",
        vec![Column::str("point", cp), Column::str("row", cr), Column::str("class", cc), Column::f64("IoU %", cv, 1)],
    )?;
    let per_class = aggregate::summarize(&long.to_dataframe()?, &["point", "row", "class"], &["IoU %"], &sum_path)?;
    let per_class = aggregate::to_table(
        &per_class,
        "per-class",
        "Per point, row and class over the finished seeds: IoU mean, sd and 95% interval.",
        2,
        &sum_path,
    )?;
    let claims = point_claims(ctx, exp, path, points, &recs, vary_labels, &resolved)?;
    let done = recs.len();
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("experiment".into(), path.display().to_string());
    meta.insert("profile".into(), ctx.profile.name().to_string());
    meta.insert("tasks finished".into(), format!("{done} of {}", all.len()));
    meta.insert("commit".into(), crate::data::commit());
    Report {
        target: "sweep".into(),
        title: format!("Sweep over {}", exp.target),
        summary: format!("{} points x {} seeds of `{}`; {done} of {} tasks finished.", points.len(), all.len() / points.len().max(1), path.display(), all.len()),
        tables: vec![table, per_class, runs],
        claims,
        figures: vec![],
        notes: vec![if vary_labels {
            "Seeds move every row's training seed (weight initialisation, batches, augmentation) and its campaign seed (which points the annotator clicks, the random policies' draws, RANSAC): each seed labels the data anew.".into()
        } else {
            "Seeds move every row's training seed (weight initialisation, batches, augmentation); the labels are the same for every seed (`--vary-labels` draws them anew per seed).".into()
        }],
        meta,
    }
    .write(&ctx.out)?;
    eprintln!("sweep: {done} of {} tasks merged into {}", all.len(), ctx.out.join("sweep.md").display());
    Ok(())
}

//! The less runner: `cargo xtask <command>`. IO and errors with context live here; the pipeline is in
//! less-core, the files in less-report.

mod bench_annotate;
mod bench_nn;
mod benchmark;
mod clicks;
mod ctx;
mod curve;
mod data;
mod errors;
mod fig2;
mod flags;
mod index;
mod learn;
mod preseg;
mod progress;
mod sweep;
mod table1;
mod table2;
mod table4;
mod table5;
mod table6;
mod table7;
mod targets;
mod tools;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Parser;
use less_core::dataset::Dataset;
use less_core::sim::{self, Flavour, RunProfile, SimConfig};

use crate::ctx::{default_cache, synthetic, Ctx};
use crate::flags::{Cli, Cmd, ColorArg, DataArgs, FlavourArg};
use crate::progress::progress;
use crate::tools::{bench_open, bench_sim, calibrate, eval, predict, render};

// Training allocates and frees tensors of tens of megabytes every step; glibc returns such blocks to the
// kernel, so each new one costs a page fault per 4 KiB. mimalloc keeps and reuses them.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay`: entry 15 of the option enum of mimalloc 2 and 3 alike.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tell mimalloc never to hand freed memory back to the kernel: a training step frees and re-allocates the
/// same large tensors, and each purged page comes back zeroed by a page fault. Measured with `perf stat` over
/// `bench train --file` (12 steps of the default backbone): about 6,000 page faults a step with purging,
/// none after the first steps without. The documented default is checked first (10 ms in mimalloc 2, 1000 ms
/// in mimalloc 3, which libmimalloc-sys builds unless its `v2` feature is on), so a different numbering
/// leaves the allocator as it was.
fn keep_freed_memory() {
    // SAFETY: plain option getters and setters of the allocator, called before any thread starts.
    unsafe {
        if matches!(libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY), 10 | 1000) {
            libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
        }
    }
}

fn main() -> Result<()> {
    keep_freed_memory();
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Sweep {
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
        } => {
            let stem = file.file_stem().and_then(|s| s.to_str()).unwrap_or("sweep").to_string();
            let out = out.unwrap_or_else(|| PathBuf::from("reports").join("sweeps").join(stem));
            // The words that repeat this sweep elsewhere (Slurm tasks, parallel jobs): everything but the
            // shard and job split. Paths are made absolute, since a Slurm task runs in the workspace root,
            // not where the sweep was asked for.
            let absolute = |p: &Path| std::path::absolute(p).with_context(|| format!("resolving {}", p.display()));
            let out = absolute(&out)?;
            let file = if file.is_file() { absolute(&file)? } else { file };
            let mut command: Vec<String> =
                vec!["cargo".into(), "xtask".into(), "sweep".into(), file.display().to_string()];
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
            let ctx = Ctx {
                profile: profile.into(),
                seeds: None,
                out,
                cache: cache.unwrap_or_else(default_cache),
                kitti_root,
                nuscenes_root,
                files: Default::default(),
                stored_only: false,
                clicks_log: None,
            };
            let args = sweep::Args {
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
            sweep::run(&ctx, &args)?;
        }
        Cmd::Reproduce {
            targets,
            profile,
            seeds,
            out,
            data: DataArgs { kitti_root, nuscenes_root, cache },
            pdf,
            no_pdf,
            stored,
            plan,
            clicks_log,
        } => {
            let front_page = targets.iter().any(|t| t == "all") || pdf;
            let cache = cache.unwrap_or_else(default_cache);
            let mut list = Vec::new();
            let mut files = std::collections::BTreeMap::new();
            // The targets named one by one (a user's file by the target it declares), not through `all`.
            let mut named: Vec<String> = Vec::new();
            for t in &targets {
                if t.ends_with(".toml") || Path::new(t).is_file() {
                    // A user's experiment file: it runs the target it declares, from this file.
                    let path = PathBuf::from(t);
                    let exp = less_core::experiment::Experiment::load(&path)?;
                    if targets::find(&exp.target).is_none() {
                        let names: Vec<&str> = targets::TARGETS.iter().map(|t| t.name).collect();
                        bail!(
                            "{}: target = \"{}\" is no reproduce target; targets are: {}",
                            path.display(),
                            exp.target,
                            names.join(", ")
                        );
                    }
                    if out.is_none() {
                        bail!("{}: give --out for your own experiment file (the default folder, reports/, holds the paper targets' reports)", path.display());
                    }
                    list.push(exp.target.clone());
                    named.push(exp.target.clone());
                    files.insert(exp.target.clone(), path);
                    continue;
                }
                if t != "all" && targets::find(t).is_none() {
                    bail!("unknown target `{t}`; targets are: {}", targets::names());
                }
                if t == "all" {
                    list.extend(targets::TARGETS.iter().filter(|t| t.in_all).map(|t| t.name.to_string()));
                } else {
                    list.push(t.clone());
                    named.push(t.clone());
                }
            }
            if let Some(n) = seeds {
                if let Some(t) = list.iter().find(|t| targets::find(t).is_some_and(|t| t.file_seeded())) {
                    bail!("--seeds {n}: `{t}` takes its seeds from its experiment file (`seeds = N`, or `cargo xtask sweep <file> --seeds {n}`)");
                }
            }
            if stored {
                // `--stored` reads finished runs only; a target that trains nothing reads the data instead, so
                // `all` leaves those reports as they are and a named one is refused.
                let trains = |t: &String| learn::training_files(t).is_some();
                if let Some(t) = named.iter().find(|t| !trains(t)) {
                    bail!("--stored renders training targets from their finished runs; `{t}` trains nothing and reads the data, so run it without --stored");
                }
                list.retain(trains);
            }
            let out = out.unwrap_or_else(|| PathBuf::from("reports"));
            let ctx = Ctx {
                profile: profile.into(),
                seeds,
                out,
                cache,
                kitti_root,
                nuscenes_root,
                files,
                stored_only: stored,
                clicks_log,
            };
            if plan {
                return learn::print_plan(&ctx, &list);
            }
            // Two processes writing one report folder would overwrite each other's reports.
            let _lock = less_core::runs::FolderLock::try_take(&ctx.out)?;
            let mut wall: Vec<(String, f64)> = Vec::new();
            for t in list {
                let start = Instant::now();
                less_core::runs::take_used();
                let target = targets::find(&t).expect("every listed target is in the registry");
                let rendered = (target.run)(&ctx);
                if let Err(e) = rendered {
                    match e.downcast_ref::<learn::NothingStored>() {
                        Some(pending) if ctx.stored_only => {
                            eprintln!("{t}: {pending}; its report says what is stored");
                            learn::write_pending(&ctx, &t, pending)?;
                        }
                        _ => return Err(e),
                    }
                }
                index::stamp_sources(&ctx.out, &t, &less_core::runs::take_used())?;
                eprintln!("{t}: done in {:.1} s, written to {}", start.elapsed().as_secs_f64(), ctx.out.display());
                wall.push((t.clone(), start.elapsed().as_secs_f64()));
            }
            if front_page {
                eprintln!("index: {}", index::write_markdown(&ctx, &wall)?.display());
                if pdf || !no_pdf {
                    eprintln!("report: {}", index::write_pdf(&ctx, &wall)?.display());
                }
            }
        }
        Cmd::Simulate { profile, flavour, out, seed, sweeps, edition, layout } => {
            let edition = edition.unwrap_or(sim::SIM_VERSION);
            let Some(mut cfg) = SimConfig::preset_edition(flavour.into(), profile.into(), edition) else {
                bail!("--edition {edition}: this build generates editions {:?}", sim::EDITIONS);
            };
            cfg.sweeps = sweeps;
            if let Some(s) = seed {
                cfg.seed = s;
            }
            // Two writers of one dataset folder would interleave their scans.
            let _lock = less_core::runs::FolderLock::try_take(&out)?;
            if out.join(less_core::dataset::INCOMPLETE_FILE).exists() {
                bail!(
                    "{} holds a simulation that stopped half-way; delete the folder and simulate again",
                    out.display()
                );
            }
            if out.join("sequences").exists() {
                bail!("{} already holds a dataset (sequences/); choose an empty folder", out.display());
            }
            let pb = progress(0, "simulating");
            let start = Instant::now();
            match layout {
                FlavourArg::Kitti => {
                    sim::simulate(&cfg, &out, &pb)
                        .with_context(|| format!("writing the dataset to {}", out.display()))?;
                }
                FlavourArg::Nuscenes => {
                    if !matches!(flavour, FlavourArg::Nuscenes) {
                        bail!("--layout nuscenes writes the nuScenes-like flavour only (add --flavour nuscenes)");
                    }
                    let version = less_core::dataset::nuscenes::WRITTEN_VERSION;
                    if out.join(version).exists() {
                        bail!("{} already holds {version}/; choose an empty folder", out.display());
                    }
                    // Simulated in the SemanticKITTI layout beside OUT, then written in the devkit's.
                    let name = out.file_name().map_or("dataset".into(), |n| n.to_string_lossy().into_owned());
                    let staging = out.with_file_name(format!(".{name}.kitti-layout"));
                    if staging.exists() {
                        std::fs::remove_dir_all(&staging)
                            .with_context(|| format!("removing the leftover {}", staging.display()))?;
                    }
                    sim::simulate(&cfg, &staging, &pb)
                        .with_context(|| format!("writing the dataset to {}", staging.display()))?;
                    pb.finish_and_clear();
                    let src = Dataset::open(&staging)?;
                    let pb = progress(0, "writing the devkit layout");
                    let w = less_core::dataset::nuscenes::write_devkit(&src, &out, &pb)?;
                    std::fs::remove_dir_all(&staging).with_context(|| format!("removing {}", staging.display()))?;
                    eprintln!(
                        "{} scenes, {} key frames, {} sweeps in the nuScenes devkit layout ({})",
                        w.scenes.len(),
                        w.key_frames,
                        w.sweeps,
                        less_core::dataset::nuscenes::WRITTEN_VERSION
                    );
                }
            }
            pb.finish_and_clear();
            eprintln!("wrote {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
        }
        Cmd::Render { dataset, sequence, scan, extent, size, out, cache, color, fused } => {
            let root = match dataset {
                Some(d) => d,
                None => synthetic(Flavour::Kitti, RunProfile::Quick, &cache.unwrap_or_else(default_cache))?,
            };
            let view = preseg::View { dataset: &root, sequence: &sequence, scan, fused, extent, size, out: &out };
            match color {
                ColorArg::Semantic => render(&root, &sequence, scan, extent, size, &out)?,
                ColorArg::Component => preseg::render(&view, false)?,
                ColorArg::LabelType => preseg::render(&view, true)?,
            }
        }
        Cmd::Predict { run, dataset, profile, split, out, every, single_scan, other_points } => {
            let root = match dataset {
                Some(d) => d,
                None => synthetic(Flavour::Kitti, profile.into(), &default_cache())?,
            };
            let _lock = less_core::runs::FolderLock::try_take(&out)?;
            predict(&run, &root, &split, &out, every, single_scan, other_points)?
        }
        Cmd::Errors { run, against, top } => errors::run(&run, against.as_deref(), top)?,
        Cmd::Eval { dataset, predictions, split, json, every, by_raw } => {
            eval(&dataset, &predictions, &split, json.as_deref(), every, by_raw)?
        }
        Cmd::Annotate { dataset, profile, sequence, out, port, host, fused, seed } => {
            let root = match dataset {
                Some(d) => d,
                None => synthetic(Flavour::Kitti, profile.into(), &default_cache())?,
            };
            tools::annotate(&root, &sequence, &out, host, port, fused, seed)?
        }
        Cmd::Presegment { dataset, sequence, out, fused } => preseg::run(&dataset, &sequence, fused, &out)?,
        Cmd::Calibrate { flavour, worlds, drive, every, render, blocks, edition } => {
            calibrate(flavour.into(), worlds, drive, every, render, blocks, edition.unwrap_or(sim::SIM_VERSION))?
        }
        Cmd::Bench { what, sensor, scans, dataset, sequence, repeats, python, edition, file, profile } => match what
            .as_str()
        {
            "sim" => bench_sim(sensor, scans.unwrap_or(20), edition.unwrap_or(sim::SIM_VERSION))?,
            "conv" => bench_nn::conv(repeats.max(3))?,
            "select" => bench_nn::select(repeats.max(1))?,
            "train" if file.is_some() => {
                let file = file.expect("checked by the guard");
                if dataset.is_some() {
                    bail!("bench train --file times the rows on the file's own first dataset; --dataset does not apply (put the folder in the file's [[datasets]])");
                }
                let ctx = Ctx {
                    profile: profile.into(),
                    seeds: None,
                    out: PathBuf::new(),
                    cache: default_cache(),
                    kitti_root: None,
                    nuscenes_root: None,
                    files: Default::default(),
                    stored_only: false,
                    clicks_log: None,
                };
                bench_nn::train_rows(&file, &ctx, &sequence, repeats.max(1), python.as_deref())?
            }
            // The benchmarks of one sequence: of `--dataset`, else of the default synthetic data.
            "preseg" | "teacher" | "train" | "annotate" => {
                let root = match dataset {
                    Some(d) => d,
                    None => synthetic(Flavour::Kitti, RunProfile::Default, &default_cache())?,
                };
                match what.as_str() {
                    "preseg" => preseg::bench(&root, &sequence, scans.unwrap_or(5), repeats)?,
                    "teacher" => preseg::bench_teacher(&root, &sequence, scans.unwrap_or(20), repeats)?,
                    "annotate" => bench_annotate::run(&root, &sequence, scans.unwrap_or(5), repeats)?,
                    _ => bench_nn::train(&root, &sequence, repeats.max(3), python.as_deref().unwrap_or("python3"))?,
                }
            }
            "open" => {
                let root = dataset.context("bench open needs --dataset (a SemanticKITTI or nuScenes devkit root)")?;
                bench_open(&root, repeats.max(1))?
            }
            other => bail!(
                "unknown benchmark `{other}`; available: sim, preseg, teacher, annotate, conv, train, select, open"
            ),
        },
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_allocator_is_told_to_keep_freed_memory() {
        super::keep_freed_memory();
        // SAFETY: a plain option getter.
        let delay = unsafe { libmimalloc_sys::mi_option_get(super::MI_OPTION_PURGE_DELAY) };
        assert_eq!(delay, -1, "mimalloc's purge delay is {delay} ms: freed memory goes back to the kernel");
    }
}

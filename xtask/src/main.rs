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
mod reproduce;
mod sweep;
mod table1;
mod table2;
mod table4;
mod table5;
mod table6;
mod table7;
mod targets;
mod tools;

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Parser;
use less_core::sim::{self, Flavour, RunProfile};

use crate::ctx::{default_cache, synthetic, Ctx};
use crate::flags::{Cli, Cmd, ColorArg};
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
        Cmd::Sweep(args) => sweep::from_flags(args)?,
        Cmd::Reproduce(args) => reproduce::run(args)?,
        Cmd::Simulate(args) => tools::simulate(args)?,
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
                let ctx = Ctx::new(profile.into(), PathBuf::new(), default_cache());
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

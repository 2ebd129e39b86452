//! `cargo xtask reproduce`: the targets named on the command line (registry names, `all`, or a user's
//! experiment file) run one after another into one report folder, which a lock keeps to one process; then the
//! front page and the PDF over every report in it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Result};

use crate::ctx::{default_cache, Ctx};
use crate::flags::{DataArgs, ReproduceArgs};
use crate::{index, learn, targets};

pub fn run(args: ReproduceArgs) -> Result<()> {
    let ReproduceArgs {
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
    } = args;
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
        seeds,
        kitti_root,
        nuscenes_root,
        files,
        stored_only: stored,
        clicks_log,
        ..Ctx::new(profile.into(), out, cache)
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
    Ok(())
}

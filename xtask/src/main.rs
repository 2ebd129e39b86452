//! The less runner: `cargo xtask <command>`. IO and errors with context live here; the pipeline is in
//! less-core, the files in less-report.

mod annotation;
mod bench_nn;
mod clicks;
mod compare;
mod curve;
mod data;
mod errors;
mod fig2;
mod index;
mod learn;
mod policies;
mod preseg;
mod progress;
mod sweep;
mod benchmark;
mod table1;
mod table4;
mod table7;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
pub use progress::progress;
use less_core::dataset::Dataset;
use less_core::sim::{self, Flavour, Profile, SimConfig};

#[derive(Parser)]
#[command(name = "cargo xtask", about = "less: reproduce the LESS paper (ECCV 2022) on synthetic or real LiDAR data")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ProfileArg {
    Quick,
    Default,
    Full,
}

impl From<ProfileArg> for Profile {
    fn from(p: ProfileArg) -> Profile {
        match p {
            ProfileArg::Quick => Profile::Quick,
            ProfileArg::Default => Profile::Default,
            ProfileArg::Full => Profile::Full,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum EmitArg {
    Slurm,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FlavourArg {
    Kitti,
    Nuscenes,
}

impl From<FlavourArg> for Flavour {
    fn from(f: FlavourArg) -> Flavour {
        match f {
            FlavourArg::Kitti => Flavour::Kitti,
            FlavourArg::Nuscenes => Flavour::Nuscenes,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum SensorArg {
    Kitti64,
    Nusc32,
    Lite32,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ColorArg {
    Semantic,
    Component,
    LabelType,
}

/// Where the data of a run comes from (shared by `reproduce` and `sweep`).
#[derive(clap::Args)]
struct DataArgs {
    /// Use a real SemanticKITTI root (the folder holding `sequences/`) instead of the SemanticKITTI-like data.
    #[arg(long)]
    kitti_root: Option<PathBuf>,
    /// Use a real nuScenes root (the devkit's folder holding `v1.0-trainval` or `v1.0-mini`, `samples/`,
    /// `sweeps/` and `lidarseg/`) instead of the nuScenes-like data.
    #[arg(long)]
    nuscenes_root: Option<PathBuf>,
    /// Where generated datasets are cached (default: .cache/datasets in the workspace).
    #[arg(long)]
    cache: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run paper targets (table1, fig2, table2..table7, tableS1..tableS4, noise, clicks, all) and write their
    /// reports. A target may also be given as an experiment file (`my/table4.toml`): the target its `target`
    /// key names then runs from that file (with an explicit --out).
    Reproduce {
        #[arg(required = true)]
        targets: Vec<String>,
        #[arg(long, value_enum, default_value = "default")]
        profile: ProfileArg,
        /// Seeds per training row (default: the experiment file's `seeds` on the default and full profiles,
        /// one on quick). Each seed draws the clicks and the training anew; tables show the mean and 95%
        /// interval, and claims are decided over the seeds. Targets that train nothing ignore it; the learning
        /// curves (curve, recipe) take their seeds from their files.
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        seeds: Option<u32>,
        /// Where tables, figures and run folders go (default: reports). One process at a time: a second one
        /// into the same folder stops at once, naming the first.
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        data: DataArgs,
        /// Also write OUT/README.md and OUT/report.pdf over every report in OUT (on by default for `all`).
        #[arg(long)]
        pdf: bool,
        /// With `all`: skip report.pdf (README.md is still written).
        #[arg(long)]
        no_pdf: bool,
        /// Never train: render the training targets from the runs already finished in OUT/runs. A paper
        /// target keeps the seeds whose every row is stored and names the others; one with no such seed gets a
        /// report of what is stored, its claims not checked; the learning curves leave out each missing row
        /// and seed. With `all`, the targets that train nothing keep their reports.
        #[arg(long)]
        stored: bool,
        /// Train nothing: list each target's runs (rows x seeds) and how many OUT/runs holds finished, and the
        /// distinct runs over all the targets, which a later `reproduce` trains or reuses.
        #[arg(long)]
        plan: bool,
    },
    /// Train every row of a training experiment file over a grid of `[learning]` overrides and seeds, in
    /// shards, parallel jobs or a Slurm job array; finished runs are reused, interrupted ones resume, and
    /// OUT/sweep.{md,csv,parquet} merge every finished task (mean, sd, 95% interval over seeds).
    Sweep {
        /// An experiment file with [[rows]] (e.g. ablations/table4.toml).
        file: PathBuf,
        /// One grid axis: a dotted key of [learning] and comma-separated TOML values, e.g.
        /// `--set train.lr=1e-3,1e-4`; repeat for more axes (their cartesian product).
        #[arg(long = "set")]
        set: Vec<String>,
        /// Seeds per point (offsets 0..N added to every row's training seed).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
        seeds: u64,
        /// Add the seed offset to every row's campaign seed too: each seed draws its labels anew (the
        /// annotator's clicks, the random policies), not only the training's randomness.
        #[arg(long)]
        vary_labels: bool,
        /// Run only shard i of N (1-based), e.g. `--shard 2/8`.
        #[arg(long)]
        shard: Option<String>,
        /// Parallel jobs on this machine (child processes sharing the cores).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Instead of running, write a job script: `slurm` writes OUT/sweep.slurm.sh (a job array of shards).
        #[arg(long, value_enum)]
        emit: Option<EmitArg>,
        /// Slurm array size (default: one array task per sweep task).
        #[arg(long)]
        array: Option<usize>,
        /// Only merge the tasks finished so far into the sweep report.
        #[arg(long)]
        aggregate: bool,
        #[arg(long, value_enum, default_value = "default")]
        profile: ProfileArg,
        /// The sweep folder (default: reports/sweeps/<file stem>).
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        data: DataArgs,
    },
    /// Write a synthetic dataset in the SemanticKITTI layout to a folder of your choosing.
    Simulate {
        #[arg(long, value_enum, default_value = "default")]
        profile: ProfileArg,
        #[arg(long, value_enum, default_value = "kitti")]
        flavour: FlavourArg,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        seed: Option<u64>,
        /// nuScenes-like: also write the unlabelled 20 Hz sweeps between key frames under OUT/sweeps/.
        #[arg(long)]
        sweeps: bool,
        /// The benchmark edition to write (default: the current one), to compare editions byte for byte.
        #[arg(long)]
        edition: Option<u32>,
        /// The folder layout: SemanticKITTI's, or (nuScenes-like only) the nuScenes devkit's, which the reader
        /// of real nuScenes opens (`--nuscenes-root`).
        #[arg(long, value_enum, default_value = "kitti")]
        layout: FlavourArg,
    },
    /// Draw a bird's-eye view of one scan in the dataset's palette (PNG).
    Render {
        /// A SemanticKITTI-layout root; default: the quick SemanticKITTI-like dataset.
        #[arg(long)]
        dataset: Option<PathBuf>,
        #[arg(long, default_value = "08")]
        sequence: String,
        #[arg(long, default_value_t = 0)]
        scan: usize,
        /// Metres from the sensor to the image edge.
        #[arg(long, default_value_t = 50.0)]
        extent: f32,
        #[arg(long, default_value_t = 1200)]
        size: u32,
        #[arg(long, default_value = "reports/figures/bev.png")]
        out: PathBuf,
        #[arg(long)]
        cache: Option<PathBuf>,
        /// `semantic` (one scan, the dataset's palette), `component` or `label-type` (the fused sub-sequence
        /// holding the scan, pre-segmented; label types as in the paper's Fig. S1).
        #[arg(long, value_enum, default_value = "semantic")]
        color: ColorArg,
        /// Scans fused for `component` and `label-type` (default: the paper's, 5 or 40).
        #[arg(long)]
        fused: Option<usize>,
    },
    /// Pre-segment one sequence of any SemanticKITTI-layout folder and write its components as instance ids in
    /// `.label` files (OUT/sequences/NN/labels), plus a JSON summary.
    Presegment {
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long)]
        sequence: String,
        #[arg(long)]
        out: PathBuf,
        /// Scans per fused sub-sequence (default: 5 for SemanticKITTI, 40 for nuScenes).
        #[arg(long)]
        fused: Option<usize>,
    },
    /// Score predictions in the SemanticKITTI submission layout (PRED/sequences/NN/predictions/*.label, raw
    /// ids) against a dataset's labels, as the benchmark's evaluate_semantics.py does.
    Eval {
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long)]
        predictions: PathBuf,
        /// Which split's sequences: `valid` (default) or `train`.
        #[arg(long, default_value = "valid")]
        split: String,
        /// Also write the scores as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Score every k-th scan of each sequence (0, k, 2k, ...); 1, the default, is the official protocol.
        #[arg(long, default_value = "1")]
        every: std::num::NonZeroUsize,
        /// Also print, per raw ground-truth label (SemanticKITTI's `car` and `moving-car` are one class), its
        /// points, the share predicted as its class and what the rest was taken for.
        #[arg(long)]
        by_raw: bool,
    },
    /// Write a trained run's predictions in the SemanticKITTI submission layout
    /// (OUT/sequences/NN/predictions/*.label, raw ids), for `eval` or the benchmark's own tools.
    Predict {
        /// A finished run folder of a training target (e.g. reports/runs/<hash>).
        #[arg(long)]
        run: PathBuf,
        /// The dataset to predict; default: the synthetic benchmark of --profile.
        #[arg(long)]
        dataset: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "default")]
        profile: ProfileArg,
        /// Which split's sequences: `valid` (default), `train`, or `test` (sequences in neither).
        #[arg(long, default_value = "valid")]
        split: String,
        #[arg(long)]
        out: PathBuf,
        /// Predict every k-th scan of each sequence (0, k, 2k, ...), for `eval --every k`; 1, the default,
        /// writes every scan (the official protocol).
        #[arg(long, default_value = "1")]
        every: std::num::NonZeroUsize,
        /// Feed a multi-scan teacher's model one scan at a time (time channel 0) instead of each scan fused
        /// with its neighbours as it was trained: what the neighbours add, measured on the same weights.
        /// Refused for a single-scan run, which is always fed one scan.
        #[arg(long)]
        single_scan: bool,
        /// Points a multi-scan teacher keeps from the neighbouring scans at inference, instead of the number
        /// it was trained with (0 keeps them all): how its score depends on the density of its context.
        #[arg(long, conflicts_with = "single_scan")]
        other_points: Option<usize>,
    },
    /// Where a finished run's errors go, per class, from the confusion matrix its scoring stored (no data
    /// read, no model run): the classes its false positives come from and its false negatives go to, and
    /// with --against a second run scored on the same validation scans beside it, classes ordered by how
    /// much the first run loses.
    Errors {
        /// A finished run folder (e.g. reports/runs/<hash>).
        #[arg(long)]
        run: PathBuf,
        /// A second finished run, scored on the same validation scans, to compare with.
        #[arg(long)]
        against: Option<PathBuf>,
        /// Other classes listed per side of a class's errors.
        #[arg(long, default_value_t = 3)]
        top: usize,
    },
    /// Class mix of a city style over many independent drives, beside the real datasets' shares (for
    /// calibrating the simulator against the data, never against a method's results).
    Calibrate {
        #[arg(long, value_enum, default_value = "kitti")]
        flavour: FlavourArg,
        #[arg(long, default_value_t = 12)]
        worlds: usize,
        /// Seconds of each drive.
        #[arg(long, default_value_t = 60.0)]
        drive: f64,
        /// Seconds between sampled scans.
        #[arg(long, default_value_t = 4.0)]
        every: f64,
        /// Also draw bird's-eye views of a few sampled scans into this folder.
        #[arg(long)]
        render: Option<PathBuf>,
        /// Override the style's block weights (urban, residential, green, parking lot, plaza), e.g. `0,0,1,0,0`
        /// to measure one block kind alone.
        #[arg(long, value_delimiter = ',')]
        blocks: Option<Vec<f64>>,
        /// The benchmark edition whose style and models to sample (default: the current one).
        #[arg(long)]
        edition: Option<u32>,
    },
    /// Benchmarks: `sim` (rays and points per second of the ray caster), `preseg` (pre-segmentation of one
    /// fused sub-sequence of the default SemanticKITTI-like data, stage by stage), `teacher` (the multi-scan
    /// teacher's fused input per centre scan), `open` (opening `--dataset` and cutting its sequences: for a
    /// nuScenes devkit root, parsing its tables).
    Bench {
        what: String,
        #[arg(long, value_enum, default_value = "kitti64")]
        sensor: SensorArg,
        /// `sim`: scans to cast; `preseg`: scans to fuse; `teacher`: centre scans.
        #[arg(long)]
        scans: Option<usize>,
        /// `preseg`: a SemanticKITTI-layout folder instead of the default synthetic data.
        #[arg(long)]
        dataset: Option<PathBuf>,
        #[arg(long, default_value = "00")]
        sequence: String,
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// `train`: the Python interpreter whose torch runs the PyTorch twin of the network (default `python3`;
        /// with `--file`, the twin runs only when this is given).
        #[arg(long)]
        python: Option<String>,
        /// `sim`: the benchmark edition to cast (default: the current one), to compare editions on one host.
        #[arg(long)]
        edition: Option<u32>,
        /// `train`: time a step of every fully supervised row of this training experiment file instead (each
        /// row's own resolved settings, on its first dataset), one row after another in one process.
        #[arg(long)]
        file: Option<PathBuf>,
        /// `train --file`: the dataset profile whose settings and data the rows are timed on.
        #[arg(long, value_enum, default_value = "default")]
        profile: ProfileArg,
    },
}

/// The workspace root (xtask lives one level below it).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask has a parent").to_path_buf()
}

pub fn default_cache() -> PathBuf {
    workspace_root().join(".cache").join("datasets")
}

/// The synthetic dataset for a flavour and profile, generated into the cache on first use.
pub fn synthetic(flavour: Flavour, profile: Profile, cache: &Path) -> Result<PathBuf> {
    generate(&SimConfig::preset(flavour, profile), cache)
}

/// The dataset of `cfg` in the cache, generated on first use.
pub fn generate(cfg: &SimConfig, cache: &Path) -> Result<PathBuf> {
    let pb = progress(0, &format!("simulating {:?} (edition {})", cfg.flavour, cfg.edition));
    sim::ensure_dataset(cfg, cache, &pb)
        .with_context(|| format!("generating the {:?} dataset into {}", cfg.flavour, cache.display()))
}

/// Targets `all` leaves out: `curve` and `recipe` train 18 and 27 rows for hours on the default profile,
/// and join `all` when their default runs are committed.
const NOT_IN_ALL: [&str; 2] = ["curve", "recipe"];

/// Training targets whose seeds only their experiment file sets (`seeds = N`): `--seeds` is refused for them.
const FILE_SEEDED_TARGETS: [&str; 2] = ["curve", "recipe"];

/// Every `reproduce` target, `all` last.
const TARGETS: [&str; 17] = [
    "table1", "fig2", "table2", "table3", "table4", "table5", "table6", "table7", "tableS1", "tableS2", "tableS3", "tableS4",
    "noise", "clicks", "curve", "recipe", "all",
];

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
        Cmd::Sweep { file, set, seeds, vary_labels, shard, jobs, emit, array, aggregate, profile, out, data: DataArgs { kitti_root, nuscenes_root, cache } } => {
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
            command.extend(["--seeds".into(), seeds.to_string(), "--profile".into(), format!("{profile:?}").to_lowercase(), "--out".into(), out.display().to_string()]);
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
            let ctx = Ctx { profile: profile.into(), seeds: None, out, cache: cache.unwrap_or_else(default_cache), kitti_root, nuscenes_root, files: Default::default(), stored_only: false };
            let args = sweep::Args { file, set, seeds, shard, jobs, slurm: emit.is_some(), array, aggregate_only: aggregate, vary_labels, command };
            sweep::run(&ctx, &args)?;
        }
        Cmd::Reproduce { targets, profile, seeds, out, data: DataArgs { kitti_root, nuscenes_root, cache }, pdf, no_pdf, stored, plan } => {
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
                    if !TARGETS.iter().any(|n| *n == exp.target && *n != "all") {
                        let names: Vec<&str> = TARGETS.iter().copied().filter(|n| *n != "all").collect();
                        bail!("{}: target = \"{}\" is no reproduce target; targets are: {}", path.display(), exp.target, names.join(", "));
                    }
                    if out.is_none() {
                        bail!("{}: give --out for your own experiment file (the default folder, reports/, holds the paper targets' reports)", path.display());
                    }
                    list.push(exp.target.clone());
                    named.push(exp.target.clone());
                    files.insert(exp.target.clone(), path);
                    continue;
                }
                if !TARGETS.iter().any(|n| n == t) {
                    let names: Vec<&str> = TARGETS.to_vec();
                    bail!("unknown target `{t}`; targets are: {}", names.join(", "));
                }
                if t == "all" {
                    list.extend(TARGETS.iter().filter(|n| **n != "all" && !NOT_IN_ALL.contains(n)).map(|n| n.to_string()));
                } else {
                    list.push(t.clone());
                    named.push(t.clone());
                }
            }
            if let Some(n) = seeds {
                if let Some(t) = list.iter().find(|t| FILE_SEEDED_TARGETS.contains(&t.as_str())) {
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
            let ctx = Ctx { profile: profile.into(), seeds, out, cache, kitti_root, nuscenes_root, files, stored_only: stored };
            if plan {
                return learn::print_plan(&ctx, &list);
            }
            // Two processes writing one report folder would overwrite each other's reports.
            let _lock = less_core::runs::FolderLock::try_take(&ctx.out)?;
            let mut wall: Vec<(String, f64)> = Vec::new();
            for t in list {
                let start = Instant::now();
                less_core::runs::take_used();
                let rendered = match t.as_str() {
                    "table1" => table1::run(&ctx),
                    "fig2" => fig2::run(&ctx),
                    "table4" => table4::run(&ctx),
                    "table6" => policies::table6(&ctx),
                    "table7" | "tableS4" => table7::run(&ctx, &t),
                    "noise" => policies::noise(&ctx),
                    "clicks" => clicks::run(&ctx),
                    "curve" => curve::run(&ctx, &curve::CURVE),
                    "recipe" => curve::run(&ctx, &curve::RECIPE),
                    "table2" | "table3" | "tableS1" => compare::run(&ctx, &t),
                    "table5" => annotation::table5(&ctx),
                    "tableS2" | "tableS3" => annotation::per_class(&ctx, &t),
                    other => bail!("reproduce: target `{other}` has no runner"),
                };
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
                bail!("{} holds a simulation that stopped half-way; delete the folder and simulate again", out.display());
            }
            if out.join("sequences").exists() {
                bail!("{} already holds a dataset (sequences/); choose an empty folder", out.display());
            }
            let pb = progress(0, "simulating");
            let start = Instant::now();
            match layout {
                FlavourArg::Kitti => {
                    sim::simulate(&cfg, &out, &pb).with_context(|| format!("writing the dataset to {}", out.display()))?;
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
                        std::fs::remove_dir_all(&staging).with_context(|| format!("removing the leftover {}", staging.display()))?;
                    }
                    sim::simulate(&cfg, &staging, &pb).with_context(|| format!("writing the dataset to {}", staging.display()))?;
                    pb.finish_and_clear();
                    let src = Dataset::open(&staging)?;
                    let pb = progress(0, "writing the devkit layout");
                    let w = less_core::dataset::nuscenes::write_devkit(&src, &out, &pb)?;
                    std::fs::remove_dir_all(&staging).with_context(|| format!("removing {}", staging.display()))?;
                    eprintln!("{} scenes, {} key frames, {} sweeps in the nuScenes devkit layout ({})", w.scenes.len(), w.key_frames, w.sweeps, less_core::dataset::nuscenes::WRITTEN_VERSION);
                }
            }
            pb.finish_and_clear();
            eprintln!("wrote {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
        }
        Cmd::Render { dataset, sequence, scan, extent, size, out, cache, color, fused } => {
            let root = match dataset {
                Some(d) => d,
                None => synthetic(Flavour::Kitti, Profile::Quick, &cache.unwrap_or_else(default_cache))?,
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
        Cmd::Eval { dataset, predictions, split, json, every, by_raw } => eval(&dataset, &predictions, &split, json.as_deref(), every, by_raw)?,
        Cmd::Presegment { dataset, sequence, out, fused } => preseg::run(&dataset, &sequence, fused, &out)?,
        Cmd::Calibrate { flavour, worlds, drive, every, render, blocks, edition } => {
            calibrate(flavour.into(), worlds, drive, every, render, blocks, edition.unwrap_or(sim::SIM_VERSION))?
        }
        Cmd::Bench { what, sensor, scans, dataset, sequence, repeats, python, edition, file, profile } => match what.as_str() {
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
                };
                bench_nn::train_rows(&file, &ctx, &sequence, repeats.max(1), python.as_deref())?
            }
            // The benchmarks of one sequence: of `--dataset`, else of the default synthetic data.
            "preseg" | "teacher" | "train" => {
                let root = match dataset {
                    Some(d) => d,
                    None => synthetic(Flavour::Kitti, Profile::Default, &default_cache())?,
                };
                match what.as_str() {
                    "preseg" => preseg::bench(&root, &sequence, scans.unwrap_or(5), repeats)?,
                    "teacher" => preseg::bench_teacher(&root, &sequence, scans.unwrap_or(20), repeats)?,
                    _ => bench_nn::train(&root, &sequence, repeats.max(3), python.as_deref().unwrap_or("python3"))?,
                }
            }
            "open" => {
                let root = dataset.context("bench open needs --dataset (a SemanticKITTI or nuScenes devkit root)")?;
                bench_open(&root, repeats.max(1))?
            }
            other => bail!("unknown benchmark `{other}`; available: sim, preseg, teacher, conv, train, select, open"),
        },
    }
    Ok(())
}

/// Everything a reproduce target needs to know.
pub struct Ctx {
    pub profile: Profile,
    /// `reproduce --seeds`: seeds per training row, or `None` for the experiment file's ([`learn::seeds_for`]).
    pub seeds: Option<u32>,
    pub out: PathBuf,
    pub cache: PathBuf,
    pub kitti_root: Option<PathBuf>,
    pub nuscenes_root: Option<PathBuf>,
    /// Experiment files given on the command line, by the target they declare (they replace the shipped
    /// file of that target).
    pub files: std::collections::BTreeMap<String, PathBuf>,
    /// Use finished runs only: a row whose run is not stored fails with [`less_core::rows::NotStored`] instead of
    /// training (`reproduce --stored`).
    pub stored_only: bool,
}

impl Ctx {
    /// The experiment file of `stem` (a target's file name, e.g. `table7` for Tables 7 and S4): the one given
    /// on the command line, else the shipped `FOLDER/STEM.toml`.
    pub fn experiment_file(&self, folder: &str, stem: &str) -> PathBuf {
        self.files.get(stem).cloned().unwrap_or_else(|| workspace_root().join(folder).join(format!("{stem}.toml")))
    }
}

/// A scan's xy and its colours in the label space's palette (unlabelled scans are shaded by remission).
pub(crate) fn semantic_view(scan: &less_core::Scan, space: less_core::LabelSpace) -> (Vec<[f32; 2]>, Vec<[u8; 3]>) {
    let lut = space.lut();
    let xy = scan.points.iter().map(|p| [p[0], p[1]]).collect();
    let colors = match &scan.labels {
        Some(l) => l.iter().map(|&w| space.rgb(lut[(w & 0xFFFF) as usize])).collect(),
        None => scan.points.iter().map(|p| [(p[3] * 255.0) as u8; 3]).collect(),
    };
    (xy, colors)
}

fn render(root: &Path, sequence: &str, index: usize, extent: f32, size: u32, out: &Path) -> Result<()> {
    let ds = Dataset::open(root)?;
    let seq = ds.sequence(sequence)?;
    let scan = seq.read_scan(index)?;
    let (xy, colors) = semantic_view(&scan, ds.info.label_space);
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let title = format!("sequence {sequence}, scan {index}: {} points", scan.len());
    less_report::bev_image(&xy, &colors, extent, size, &title, out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn bench_sim(sensor: SensorArg, scans: usize, edition: u32) -> Result<()> {
    let profile = match sensor {
        SensorArg::Kitti64 => sim::SensorProfile::Kitti64,
        SensorArg::Nusc32 => sim::SensorProfile::Nusc32,
        SensorArg::Lite32 => sim::SensorProfile::Lite32,
    };
    let Some(mut cfg) = SimConfig::preset_edition(Flavour::Kitti, Profile::Default, edition) else {
        bail!("--edition {edition}: this build generates editions {:?}", sim::EDITIONS);
    };
    cfg.sensor = profile;
    let s = profile.sensor();
    let t0 = Instant::now();
    let drive = sim::Drive { duration_s: scans as f64 + 2.0, showcase: false, edition: cfg.edition, min_instances: None };
    let mut world = sim::World::generate(1, &cfg.style, &drive);
    let statics = sim::scene::Scene::new(std::mem::take(&mut world.statics));
    let build = t0.elapsed().as_secs_f64();
    let pb = progress(scans as u64, "ray casting");
    let t1 = Instant::now();
    let mut points = 0usize;
    for k in 0..scans {
        // One scan per second of the drive, so the scene changes from scan to scan.
        let t = k as f64;
        let pose = sim::sensor_pose(&world, &s, t);
        points += sim::cast_scan(&world, &statics, &s, cfg.flavour, &pose, t, k as u64).len();
        pb.inc(1);
    }
    pb.finish_and_clear();
    let el = t1.elapsed().as_secs_f64();
    let rays = (scans * s.rays_per_turn()) as f64;
    println!(
        "edition {edition}, sensor {:?}: {} beams x {} columns, {} threads",
        profile,
        s.elevations.len(),
        s.columns,
        rayon::current_num_threads()
    );
    println!("world: {} static primitives, {} agents, built in {:.2} s", statics.len(), world.agents.len(), build);
    println!("{scans} scans in {el:.2} s: {:.2} M rays/s, {:.2} M points/s, {:.0} points per scan", rays / el / 1e6, points as f64 / el / 1e6, points as f64 / scans as f64);
    Ok(())
}

/// `bench open`: how long opening a dataset root takes (for a nuScenes devkit root: parsing its tables and
/// resolving every scene's frames), then cutting every sequence from it.
fn bench_open(root: &Path, repeats: usize) -> Result<()> {
    for r in 0..repeats {
        let t0 = Instant::now();
        let ds = Dataset::open(root).with_context(|| format!("opening {}", root.display()))?;
        let open = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let ids = ds.sequence_ids();
        let scans: usize = ids.iter().map(|id| ds.sequence(id).map(|s| s.len())).sum::<Result<usize, _>>()?;
        let cut = t1.elapsed().as_secs_f64();
        println!("repeat {r}: opened in {open:.2} s ({}); {} sequences, {scans} scans, cut in {cut:.2} s", ds.info.source, ids.len());
    }
    Ok(())
}

fn calibrate(
    flavour: Flavour,
    worlds: usize,
    drive: f64,
    every: f64,
    render: Option<PathBuf>,
    blocks: Option<Vec<f64>>,
    edition: u32,
) -> Result<()> {
    // Checked before anything is drawn or sampled, so a bad flag fails at once.
    sim::calibrate::scans_per_drive(drive, every)?;
    if worlds == 0 {
        bail!("--worlds must be at least 1");
    }
    let Some(mut cfg) = SimConfig::preset_edition(flavour, Profile::Default, edition) else {
        bail!("--edition {edition}: this build generates editions {:?}", sim::EDITIONS);
    };
    if let Some(b) = blocks {
        if b.len() != 5 || b.iter().any(|w| !w.is_finite() || *w < 0.0) || b.iter().sum::<f64>() <= 0.0 {
            bail!("--blocks needs five non-negative weights with a positive sum, got {b:?}");
        }
        cfg.style.block_weights.copy_from_slice(&b);
    }
    let space = cfg.label_space();
    if let Some(dir) = &render {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for w in 0..worlds.min(4) {
            let d = sim::calibrate::drive(&cfg, w, drive)?;
            for t in [0.0, drive / 2.0] {
                let scan = sim::calibrate::sample_scan(&cfg, &d, t);
                let (xy, colors) = semantic_view(&scan, space);
                let out = dir.join(format!("drive{w}-t{t:.0}.png"));
                less_report::bev_image(&xy, &colors, 50.0, 900, &format!("drive {w}, t = {t} s: {} points", scan.len()), &out)?;
            }
        }
        eprintln!("wrote bird's-eye views to {}", dir.display());
    }
    let path = workspace_root().join("experiments/table1.toml");
    let exp = less_core::experiment::Experiment::load(&path)?;
    let (paper, official): (&str, Option<std::collections::BTreeMap<String, f64>>) = match flavour {
        Flavour::Kitti => ("semantickitti", Some(exp.paper_list(&path, "semantickitti_point_share")?)),
        Flavour::Nuscenes => ("nuscenes", None),
    };
    let pb = progress(0, "sampling drives");
    let t0 = Instant::now();
    let stats = sim::calibrate::class_mix(&cfg, worlds, drive, every, &pb)?;
    pb.finish_and_clear();
    let total = stats.points as f64;
    println!("{worlds} drives of {drive} s, a scan every {every} s: {} scans, {:.0} points/scan, {:.1} s", stats.scans, total / stats.scans as f64, t0.elapsed().as_secs_f64());
    // The share of a class's points on moving objects, beside SemanticKITTI's (nuScenes has no moving classes).
    let moving_real = if flavour == Flavour::Kitti { Some(table1::official_moving_share()?) } else { None };
    println!("{:<22} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}", "class", "ours %", "real %", "inst", "largest%", "moving%", "real mov%");
    for (id, name) in std::iter::once("unlabeled").chain(space.class_names().iter().copied()).enumerate() {
        let c = stats.per_class[id];
        let real = official.as_ref().and_then(|o| o.get(name)).map_or("-".to_string(), |v| format!("{:.3}", 100.0 * v));
        let largest = if stats.instances[id] > 0 { format!("{:.0}", 100.0 * stats.largest_instance[id] as f64 / c.max(1) as f64) } else { "-".into() };
        let real_m = moving_real.as_ref().and_then(|m| m.get(name));
        let moving = match &moving_real {
            Some(_) if c > 0 && (real_m.is_some() || stats.moving[id] > 0) => format!("{:.1}", 100.0 * stats.moving[id] as f64 / c as f64),
            _ => "-".into(),
        };
        let moving_real = real_m.map_or("-".to_string(), |v| format!("{:.1}", 100.0 * v));
        println!("{:<22} {:>9.3} {:>9} {:>8} {:>9} {:>9} {:>9}", name, 100.0 * c as f64 / total, real, stats.instances[id], largest, moving, moving_real);
    }
    let names: Vec<String> = exp.paper_list(&path, &format!("classes_{paper}"))?;
    let refs: Vec<f64> = exp.paper_list(&path, paper)?;
    let bike = stats.count(space, names.last().map_or("bicycle", |s| s.as_str())).unwrap_or(0).max(1) as f64;
    println!("\nTable 1 ratios (points / bicycle points): ours vs {paper}");
    for (name, r) in names.iter().zip(refs) {
        let ours = stats.count(space, name).unwrap_or(0) as f64 / bike;
        println!("{name:<22} {ours:>9.1} {r:>9.0}");
    }
    Ok(())
}

fn predict(
    run: &Path,
    dataset: &Path,
    split: &str,
    out: &Path,
    every: std::num::NonZeroUsize,
    single_scan: bool,
    other_points: Option<usize>,
) -> Result<()> {
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let present = ds.sequence_ids();
    let seqs: Vec<String> = match split {
        "valid" => ds.info.val.clone(),
        "train" => ds.info.train.clone(),
        // The test split: every sequence on disk that is neither training nor validation (SemanticKITTI: 11-21).
        "test" => present.iter().filter(|s| !ds.info.train.contains(s) && !ds.info.val.contains(s)).cloned().collect(),
        other => bail!("--split must be `valid`, `train` or `test`, got `{other}`"),
    };
    // A split sequence missing from disk is an error, not a smaller split.
    ds.split_sequences(&seqs).with_context(|| format!("the {split} split"))?;
    if seqs.is_empty() {
        bail!("{}: no {split} sequences on disk", dataset.display());
    }
    let mut teacher = less_core::train::run_teacher(run)?;
    match (&mut teacher, other_points) {
        (Some(t), Some(n)) => t.other_points = n,
        (None, Some(_)) => bail!("{}: --other-points is for a multi-scan teacher's run; this run is single-scan", run.display()),
        _ => {}
    }
    let input = match (&teacher, single_scan) {
        (Some(t), false) => less_core::train::Inference::MultiScan(t),
        (Some(_), true) => less_core::train::Inference::SingleScan,
        (None, true) => bail!("{}: --single-scan is for a multi-scan teacher's run; this run is single-scan already", run.display()),
        (None, false) => less_core::train::Inference::SingleScan,
    };
    let (cfg, model) = less_core::train::load_run(run, ds.info.label_space.num_classes())?;
    let pb = progress(0, "predicting");
    let n = less_core::train::write_predictions(&ds, &model, &cfg.net, input, &seqs, every, out, &pb)?;
    pb.finish_and_clear();
    if let less_core::dataset::Layout::Nuscenes(index) = &ds.layout {
        let set = index.eval_set(&seqs).context("the split's scenes make up one eval set")?;
        let meta = less_core::dataset::nuscenes::SubmissionMeta {
            use_camera: false,
            use_lidar: true,
            use_radar: false,
            use_map: false,
            use_external: !trained_on(run, dataset)?,
        };
        let path = less_core::dataset::nuscenes::write_submission_meta(out, set, &meta)?;
        let external = if meta.use_external { "true: the run was trained on other data" } else { "false" };
        eprintln!("wrote {} (use_external {external})", path.display());
    }
    let fed = match (&teacher, single_scan) {
        (Some(t), false) => format!(
            ", each fused with its neighbours (a multi-scan teacher: {} on each side, {} s apart, {} of their points)",
            t.half_window,
            t.step_s,
            if t.other_points == 0 { "all".to_string() } else { t.other_points.to_string() }
        ),
        (Some(_), true) => ", each alone (a multi-scan teacher fed single scans)".to_string(),
        (None, _) => String::new(),
    };
    eprintln!("wrote predictions for {n} scans of sequences {}{fed} to {}", seqs.join(" "), out.display());
    Ok(())
}

/// Whether the run in `run` was trained on the dataset at `root` (its `config.json` names the data as
/// `disk:PATH`; the synthetic benchmark and other folders are not it).
fn trained_on(run: &Path, root: &Path) -> Result<bool> {
    let path = run.join("config.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let Some(disk) = v.pointer("/config/identity").and_then(|i| i.as_str()).and_then(|i| i.strip_prefix("disk:")) else {
        return Ok(false);
    };
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    };
    Ok(same(Path::new(disk), root))
}

fn eval(dataset: &Path, predictions: &Path, split: &str, json: Option<&Path>, every: std::num::NonZeroUsize, by_raw: bool) -> Result<()> {
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let seqs = match split {
        "valid" => ds.info.val.clone(),
        "train" => ds.info.train.clone(),
        other => bail!("--split must be `valid` or `train`, got `{other}`"),
    };
    // Every sequence of the split must be on disk and labelled; the error names all that are not.
    ds.labelled_sequences(&seqs).with_context(|| format!("the {split} split"))?;
    let ev = less_core::eval::evaluate_split(&ds, predictions, &seqs, every)?;
    let (conf, s) = (&ev.confusion, ev.confusion.scores());
    let ci = less_core::eval::bootstrap_iou(&ev.per_scan, less_core::eval::BOOTSTRAP_RESAMPLES, 0, 0.95);
    let space = ds.info.label_space;
    println!(
        "{split} sequences {}: accuracy {:.3}, mIoU {:.3} [{:.3}, {:.3}] (over classes present: {:.3})",
        seqs.join(" "),
        s.accuracy,
        s.miou,
        ci.miou[0],
        ci.miou[1],
        s.miou_present
    );
    let which = if every.get() == 1 { String::new() } else { format!(", every {every}th scan of each sequence") };
    println!("[low, high]: 95% percentile bootstrap over the {} scans{which} ({} resamples of scans, seed 0)", ci.scans, ci.resamples);
    for c in 1..=space.num_classes() {
        let [lo, hi] = ci.iou[c];
        println!("IoU class {c:>2} [{}] = {:.3} [{lo:.3}, {hi:.3}] ({} points)", space.class_name(c as u8), s.iou[c], s.support[c]);
    }
    // nuScenes ranks by the devkit's mean, which skips a class neither labelled nor predicted.
    let devkit = (space == less_core::LabelSpace::Nuscenes).then(|| conf.devkit_scores());
    if let Some(d) = &devkit {
        println!("nuScenes-lidarseg devkit metric: mIoU {:.6}, frequency-weighted IoU {:.6}", d.miou, d.fw_iou);
    }
    // Per raw id: its points by predicted class, the share taken for its own class and the commonest other.
    let raw_rows: Vec<serde_json::Value> = ev
        .by_raw
        .iter()
        .map(|(&raw, counts)| {
            let own = space.learning_map(raw);
            let n: u64 = counts.iter().sum();
            let other = (0..counts.len()).filter(|&k| k != own as usize).max_by_key(|&k| (counts[k], std::cmp::Reverse(k)));
            serde_json::json!({
                "raw": raw,
                "name": space.raw_name(raw),
                "class": space.class_name(own),
                "points": n,
                "as_class": counts[own as usize] as f64 / n.max(1) as f64,
                "commonest_other": other.filter(|&k| counts[k] > 0).map(|k| (space.class_name(k as u8), counts[k] as f64 / n.max(1) as f64)),
                "predicted": counts,
            })
        })
        .collect();
    if by_raw {
        println!("per raw label: points, share predicted as its class, and the commonest other prediction");
        for r in &raw_rows {
            let name = r["name"].as_str().map_or(String::new(), |n| format!(" {n}"));
            let other = match r["commonest_other"].as_array() {
                Some(o) => format!(", else mostly {} ({:.1}%)", o[0].as_str().unwrap_or("?"), 100.0 * o[1].as_f64().unwrap_or(0.0)),
                None => String::new(),
            };
            println!(
                "raw {:>3}{name} [{}]: {} points, {:.1}% predicted {}{other}",
                r["raw"],
                r["class"].as_str().unwrap_or("?"),
                r["points"],
                100.0 * r["as_class"].as_f64().unwrap_or(0.0),
                r["class"].as_str().unwrap_or("?")
            );
        }
    }
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "split": split, "sequences": seqs, "every": every, "scores": s, "intervals": ci, "confusion": conf, "by_raw": raw_rows,
            "devkit": devkit.as_ref().map(|d| serde_json::json!({ "iou": d.iou[1..], "miou": d.miou, "fw_iou": d.fw_iou })),
        }))?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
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

//! The command line of `cargo xtask`: every command and its flags (clap derive). `main` parses them and
//! dispatches; nothing here runs anything.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use less_core::sim::{Flavour, RunProfile};

#[derive(Parser)]
#[command(name = "cargo xtask", about = "less: reproduce the LESS paper (ECCV 2022) on synthetic or real LiDAR data")]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) cmd: Cmd,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub(crate) enum ProfileArg {
    Quick,
    Default,
    Full,
}

impl From<ProfileArg> for RunProfile {
    fn from(p: ProfileArg) -> RunProfile {
        match p {
            ProfileArg::Quick => RunProfile::Quick,
            ProfileArg::Default => RunProfile::Default,
            ProfileArg::Full => RunProfile::Full,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub(crate) enum EmitArg {
    Slurm,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub(crate) enum FlavourArg {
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
pub(crate) enum SensorArg {
    Kitti64,
    Nusc32,
    Lite32,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub(crate) enum ColorArg {
    Semantic,
    Component,
    LabelType,
}

/// Where the data of a run comes from (shared by `reproduce` and `sweep`).
#[derive(clap::Args)]
pub(crate) struct DataArgs {
    /// Use a real SemanticKITTI root (the folder holding `sequences/`) instead of the SemanticKITTI-like data.
    #[arg(long)]
    pub(crate) kitti_root: Option<PathBuf>,
    /// Use a real nuScenes root (the devkit's folder holding `v1.0-trainval` or `v1.0-mini`, `samples/`,
    /// `sweeps/` and `lidarseg/`) instead of the nuScenes-like data.
    #[arg(long)]
    pub(crate) nuscenes_root: Option<PathBuf>,
    /// Where generated datasets are cached (default: .cache/datasets in the workspace).
    #[arg(long)]
    pub(crate) cache: Option<PathBuf>,
}

#[derive(Subcommand)]
pub(crate) enum Cmd {
    /// Run paper targets (table1, fig2, table2..table7, tableS1..tableS4, noise, clicks, all) and write their
    /// reports. A target may also be given as an experiment file (`my/table4.toml`): the target its `target`
    /// key names then runs from that file (with an explicit --out).
    Reproduce(ReproduceArgs),
    /// Train every row of a training experiment file over a grid of `[learning]` overrides and seeds, in
    /// shards, parallel jobs or a Slurm job array; finished runs are reused, interrupted ones resume, and
    /// OUT/sweep.{md,csv,parquet} merge every finished task (mean, sd, 95% interval over seeds).
    Sweep(SweepArgs),
    /// Write a synthetic dataset in the SemanticKITTI layout to a folder of your choosing.
    Simulate(SimulateArgs),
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
    /// Label a sequence by hand: a local web page shows each pre-segmented sub-sequence and takes one click per
    /// class present in each component (the LESS rule); the clicks go to LABELS/clicks.jsonl, synced click by
    /// click, and the sparse, weak and propagated labels derived from them to LABELS/sequences/NN/. Train on
    /// them with `labels = { clicks = "LABELS" }` in an experiment file. Restarting resumes the log.
    Annotate {
        /// The dataset (SemanticKITTI or nuScenes devkit layout); default: the synthetic benchmark of --profile.
        #[arg(long)]
        dataset: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "default")]
        profile: ProfileArg,
        #[arg(long)]
        sequence: String,
        /// The labels folder.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "8000")]
        port: u16,
        /// Address to listen on; any other than loopback requires the random token printed at start.
        #[arg(long, default_value = "127.0.0.1")]
        host: std::net::IpAddr,
        /// Scans per fused sub-sequence (default: 5 for SemanticKITTI, 40 for nuScenes).
        #[arg(long)]
        fused: Option<usize>,
        /// The campaign seed (the pre-segmentation's RANSAC draws); training from the labels uses it.
        #[arg(long, default_value = "0")]
        seed: u64,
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

/// The arguments of `reproduce`.
#[derive(clap::Args)]
pub(crate) struct ReproduceArgs {
    #[arg(required = true)]
    pub(crate) targets: Vec<String>,
    #[arg(long, value_enum, default_value = "default")]
    pub(crate) profile: ProfileArg,
    /// Seeds per training row (default: the experiment file's `seeds` on the default and full profiles,
    /// one on quick). Each seed draws the clicks and the training anew; tables show the mean and 95%
    /// interval, and claims are decided over the seeds. Targets that train nothing ignore it; the learning
    /// curves (curve, recipe) take their seeds from their files.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub(crate) seeds: Option<u32>,
    /// Where tables, figures and run folders go (default: reports). One process at a time: a second one
    /// into the same folder stops at once, naming the first.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) data: DataArgs,
    /// Also write OUT/README.md and OUT/report.pdf over every report in OUT (on by default for `all`).
    #[arg(long)]
    pub(crate) pdf: bool,
    /// With `all`: skip report.pdf (README.md is still written).
    #[arg(long)]
    pub(crate) no_pdf: bool,
    /// Never train: render the training targets from the runs already finished in OUT/runs. A paper
    /// target keeps the seeds whose every row is stored and names the others; one with no such seed gets a
    /// report of what is stored, its claims not checked; the learning curves leave out each missing row
    /// and seed. With `all`, the targets that train nothing keep their reports.
    #[arg(long)]
    pub(crate) stored: bool,
    /// Train nothing: list each target's runs (rows x seeds) and how many OUT/runs holds finished, and the
    /// distinct runs over all the targets, which a later `reproduce` trains or reuses.
    #[arg(long)]
    pub(crate) plan: bool,
    /// A person's labels folder (`cargo xtask annotate --out`): the clicks curve also trains the full LESS
    /// model on the part of its log made within each quarter of the annotation time, and plots mIoU against
    /// annotator minutes. The log must be of the target's training sequences.
    #[arg(long)]
    pub(crate) clicks_log: Option<PathBuf>,
}

/// The arguments of `sweep`.
#[derive(clap::Args)]
pub(crate) struct SweepArgs {
    /// An experiment file with [[rows]] (e.g. ablations/table4.toml).
    pub(crate) file: PathBuf,
    /// One grid axis: a dotted key of [learning] and comma-separated TOML values, e.g.
    /// `--set train.lr=1e-3,1e-4`; repeat for more axes (their cartesian product).
    #[arg(long = "set")]
    pub(crate) set: Vec<String>,
    /// Seeds per point (offsets 0..N added to every row's training seed).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub(crate) seeds: u64,
    /// Add the seed offset to every row's campaign seed too: each seed draws its labels anew (the
    /// annotator's clicks, the random policies), not only the training's randomness.
    #[arg(long)]
    pub(crate) vary_labels: bool,
    /// Run only shard i of N (1-based), e.g. `--shard 2/8`.
    #[arg(long)]
    pub(crate) shard: Option<String>,
    /// Parallel jobs on this machine (child processes sharing the cores).
    #[arg(long, default_value_t = 1)]
    pub(crate) jobs: usize,
    /// Instead of running, write a job script: `slurm` writes OUT/sweep.slurm.sh (a job array of shards).
    #[arg(long, value_enum)]
    pub(crate) emit: Option<EmitArg>,
    /// Slurm array size (default: one array task per sweep task).
    #[arg(long)]
    pub(crate) array: Option<usize>,
    /// Only merge the tasks finished so far into the sweep report.
    #[arg(long)]
    pub(crate) aggregate: bool,
    #[arg(long, value_enum, default_value = "default")]
    pub(crate) profile: ProfileArg,
    /// The sweep folder (default: reports/sweeps/<file stem>).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) data: DataArgs,
}

/// The arguments of `simulate`.
#[derive(clap::Args)]
pub(crate) struct SimulateArgs {
    #[arg(long, value_enum, default_value = "default")]
    pub(crate) profile: ProfileArg,
    #[arg(long, value_enum, default_value = "kitti")]
    pub(crate) flavour: FlavourArg,
    #[arg(long)]
    pub(crate) out: PathBuf,
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// nuScenes-like: also write the unlabelled 20 Hz sweeps between key frames under OUT/sweeps/.
    #[arg(long)]
    pub(crate) sweeps: bool,
    /// The benchmark edition to write (default: the current one), to compare editions byte for byte.
    #[arg(long)]
    pub(crate) edition: Option<u32>,
    /// The folder layout: SemanticKITTI's, or (nuScenes-like only) the nuScenes devkit's, which the reader
    /// of real nuScenes opens (`--nuscenes-root`).
    #[arg(long, value_enum, default_value = "kitti")]
    pub(crate) layout: FlavourArg,
}

//! What the commands share: the workspace and dataset cache folders, the synthetic datasets generated on first
//! use, and [`Ctx`], everything a reproduce target needs to know.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use less_core::sim::{self, Flavour, RunProfile, SimConfig};

use crate::progress::progress;

/// The workspace root (xtask lives one level below it).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask has a parent").to_path_buf()
}

pub fn default_cache() -> PathBuf {
    workspace_root().join(".cache").join("datasets")
}

/// The synthetic dataset for a flavour and profile, generated into the cache on first use.
pub fn synthetic(flavour: Flavour, profile: RunProfile, cache: &Path) -> Result<PathBuf> {
    generate(&SimConfig::preset(flavour, profile), cache)
}

/// The dataset of `cfg` in the cache, generated on first use.
pub fn generate(cfg: &SimConfig, cache: &Path) -> Result<PathBuf> {
    let pb = progress(0, &format!("simulating {:?} (edition {})", cfg.flavour, cfg.edition));
    sim::ensure_dataset(cfg, cache, &pb)
        .with_context(|| format!("generating the {:?} dataset into {}", cfg.flavour, cache.display()))
}

/// Everything a reproduce target needs to know.
pub struct Ctx {
    pub profile: RunProfile,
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
    /// `reproduce --clicks-log`: a person's labels folder, whose log the clicks curve also trains on by
    /// annotation time ([`crate::clicks`]).
    pub clicks_log: Option<PathBuf>,
}

impl Ctx {
    /// A context that trains what is missing, with the experiment files' seeds and shipped files, on synthetic
    /// data unless a root is set afterwards.
    pub fn new(profile: RunProfile, out: PathBuf, cache: PathBuf) -> Self {
        Ctx {
            profile,
            seeds: None,
            out,
            cache,
            kitti_root: None,
            nuscenes_root: None,
            files: Default::default(),
            stored_only: false,
            clicks_log: None,
        }
    }

    /// The experiment file of `stem` (a target's file name, e.g. `table7` for Tables 7 and S4): the one given
    /// on the command line, else the shipped `FOLDER/STEM.toml`.
    pub fn experiment_file(&self, folder: &str, stem: &str) -> PathBuf {
        self.files.get(stem).cloned().unwrap_or_else(|| workspace_root().join(folder).join(format!("{stem}.toml")))
    }
}

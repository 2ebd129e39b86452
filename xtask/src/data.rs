//! Datasets named by experiment files, resolved to folders: the synthetic benchmark of the chosen profile
//! (generated into the cache on first use), or a real dataset when `--kitti-root` / `--nuscenes-root` is given.

use std::cell::OnceCell;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use less_core::campaign::CampaignConfig;
use less_core::dataset::Dataset;
use less_core::experiment::{DataSource, Experiment};
use less_core::sim::{Flavour, SimConfig};
use less_core::LabelSpace;

use crate::ctx::{generate, workspace_root, Ctx};

/// A dataset as resolved for this run: its name, what the paper calls it, and where it lies.
///
/// The synthetic benchmark is generated only when something reads it ([`Resolved::root`]): a target whose runs
/// are all in the run store writes its report from them without the data, so a fresh clone's first
/// `reproduce` does not spend minutes generating datasets that no run reads.
pub struct Resolved {
    pub name: String,
    pub paper: String,
    /// What identifies the data in the run key: the simulator config hash or the folder.
    pub identity: String,
    /// How the experiment pre-segments and annotates this dataset (targets that annotate).
    pub campaign: Option<CampaignConfig>,
    /// The simulator config, when the data is the synthetic benchmark.
    pub sim: Option<SimConfig>,
    /// The identity of the earlier benchmark edition whose training drives these are, byte for byte
    /// (`SimConfig::same_training`): rows stored with their weights on it are scored, not trained again.
    pub same_training: Option<String>,
    location: Location,
    /// The dataset once opened: a devkit root's JSON tables take seconds to parse, and every row of a target
    /// opens its data, so they are parsed once per process ([`Dataset`] clones share them).
    opened: OnceCell<Dataset>,
}

enum Location {
    Disk(PathBuf),
    /// Generated into this cache folder on first use.
    Cache {
        cache: PathBuf,
        root: OnceCell<PathBuf>,
    },
}

/// The split a dataset declares, known without reading (or generating) its scans.
pub struct Declared {
    pub space: LabelSpace,
    pub train: Vec<String>,
    pub val: Vec<String>,
}

impl Resolved {
    /// The dataset's folder, generating the synthetic benchmark into the cache if it is not there yet.
    pub fn root(&self) -> Result<&Path> {
        match &self.location {
            Location::Disk(p) => Ok(p),
            Location::Cache { cache, root } => {
                if root.get().is_none() {
                    let cfg = self.sim.as_ref().expect("a cached dataset has its simulator config");
                    let _ = root.set(generate(cfg, cache)?);
                }
                Ok(root.get().expect("set above"))
            }
        }
    }

    /// Opens the dataset (generating it first where it is the synthetic benchmark and not yet in the cache).
    pub fn open(&self) -> Result<Dataset> {
        if let Some(ds) = self.opened.get() {
            return Ok(ds.clone());
        }
        let root = self.root()?;
        let ds = Dataset::open(root).with_context(|| format!("opening dataset {} ({})", self.name, root.display()))?;
        Ok(self.opened.get_or_init(|| ds).clone())
    }

    /// Label space and split of the dataset: from the simulator config for the synthetic benchmark (the same
    /// lists its generator writes into `less-dataset.toml`), else from the dataset on disk.
    pub fn declared(&self) -> Result<Declared> {
        match &self.sim {
            Some(cfg) => Ok(Declared {
                space: cfg.label_space(),
                train: cfg.train.iter().map(|s| s.id.clone()).collect(),
                val: cfg.val.iter().map(|s| s.id.clone()).collect(),
            }),
            None => {
                let ds = self.open()?;
                Ok(Declared { space: ds.info.label_space, train: ds.info.train, val: ds.info.val })
            }
        }
    }

    /// Scans in the training split: the config's counts for the synthetic benchmark (one labelled scan per
    /// `SequenceSpec::scans`), else counted on disk.
    pub fn train_scans(&self) -> Result<usize> {
        if let Some(cfg) = &self.sim {
            return Ok(cfg.train.iter().map(|s| s.scans).sum());
        }
        let ds = self.open()?;
        let seqs =
            ds.labelled_sequences(&ds.info.train).with_context(|| format!("{}: the training sequences", self.name))?;
        Ok(seqs.iter().map(|s| s.len()).sum())
    }

    /// The training sequences present on disk, in split order: for the synthetic benchmark every sequence its
    /// config declares (the generator writes them all).
    pub fn present_train(&self) -> Result<Vec<String>> {
        if self.sim.is_some() {
            return Ok(self.declared()?.train);
        }
        let ds = self.open()?;
        let present = ds.sequence_ids();
        Ok(ds.info.train.iter().filter(|s| present.contains(s)).cloned().collect())
    }
}

pub fn resolve(exp: &Experiment, ctx: &Ctx) -> Result<Vec<Resolved>> {
    let mut out = Vec::new();
    for d in &exp.datasets {
        let mut name = d.name.clone();
        let (location, identity, sim) = match &d.data {
            DataSource::Synthetic { flavour, edition } => {
                let real = match flavour {
                    Flavour::Kitti => ctx.kitti_root.clone(),
                    Flavour::Nuscenes => ctx.nuscenes_root.clone(),
                };
                match real {
                    Some(r) => {
                        // A real root stands in for the synthetic flavour: reports, and the run key, name the
                        // real dataset, so no table over real scans reads "-like".
                        name = real_name(*flavour).to_string();
                        (Location::Disk(r.clone()), format!("disk:{}", r.display()), None)
                    }
                    None => {
                        let edition = edition.unwrap_or(less_core::sim::SIM_VERSION);
                        let cfg = SimConfig::preset_edition(*flavour, ctx.profile, edition)
                            .with_context(|| format!("{}: benchmark edition {edition} is unknown", d.name))?;
                        let identity = format!("synthetic:{}", cfg.hash());
                        (Location::Cache { cache: ctx.cache.clone(), root: OnceCell::new() }, identity, Some(cfg))
                    }
                }
            }
            DataSource::Disk { root } => (Location::Disk(root.clone()), format!("disk:{}", root.display()), None),
        };
        let same_training = sim.as_ref().and_then(SimConfig::same_training).map(|e| format!("synthetic:{}", e.hash()));
        out.push(Resolved {
            name,
            paper: d.paper.clone(),
            identity,
            campaign: d.campaign.clone(),
            sim,
            same_training,
            location,
            opened: OnceCell::new(),
        });
    }
    Ok(out)
}

/// The name of the real dataset that `--kitti-root` / `--nuscenes-root` puts in place of a synthetic flavour.
fn real_name(flavour: Flavour) -> &'static str {
    match flavour {
        Flavour::Kitti => "SemanticKITTI",
        Flavour::Nuscenes => "nuScenes-lidarseg",
    }
}

/// A dataset as a report names it: its name, identity and, for the synthetic benchmark, its edition (marked
/// when it is not the current one, so a reader sees which results predate the current benchmark).
pub fn describe(r: &Resolved) -> String {
    let base = format!("{} ({})", r.name, r.identity);
    match &r.sim {
        Some(cfg) if cfg.edition == less_core::sim::SIM_VERSION => format!("{base}, benchmark edition {}", cfg.edition),
        Some(cfg) => format!(
            "{base}, benchmark edition {}: a previous benchmark ({}), not the current edition {}",
            cfg.edition,
            less_core::sim::edition_summary(cfg.edition),
            less_core::sim::SIM_VERSION
        ),
        None => base,
    }
}

/// The current commit, for report metadata.
pub fn commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(workspace_root())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

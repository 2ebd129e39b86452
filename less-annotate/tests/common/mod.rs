//! Shared by the tool's tests: a small SemanticKITTI-like dataset (quick profile) and a session over it.

use std::path::Path;

use indicatif::ProgressBar;
use less_annotate::SessionConfig;
use less_core::campaign::CampaignConfig;
use less_core::dataset::Dataset;
use less_core::sim::{self, Flavour, RunProfile, SequenceSpec, SimConfig};

/// The quick benchmark with one training drive of 6 scans (two sub-sequences of 3) and a validation one.
pub fn dataset() -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = SimConfig::preset(Flavour::Kitti, RunProfile::Quick);
    cfg.train = vec![SequenceSpec::new("00", 6)];
    cfg.val = vec![SequenceSpec::new("08", 2)];
    sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    (dir, ds)
}

/// The paper's SemanticKITTI campaign, three scans per sub-sequence.
pub fn campaign(seed: u64) -> CampaignConfig {
    CampaignConfig { fused_scans: 3, seed, ..CampaignConfig::default() }
}

pub fn session(ds: &Dataset, out: &Path, seed: u64) -> SessionConfig {
    SessionConfig { dataset: ds.clone(), sequence: "00".into(), out: out.to_path_buf(), campaign: campaign(seed) }
}

/// The u32 words of a label file.
pub fn words(path: &Path) -> Vec<u32> {
    std::fs::read(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

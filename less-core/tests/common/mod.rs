//! Shared by the integration tests: a small SemanticKITTI-like dataset (quick profile) in a temporary folder.

use indicatif::ProgressBar;
use less_core::dataset::Dataset;
use less_core::sim::{self, Flavour, RunProfile, SequenceSpec, SimConfig};

/// Simulate the quick SemanticKITTI-like benchmark with the given (sequence, scans) splits and open it. The
/// folder lives as long as the returned `TempDir`.
pub fn quick_kitti(train: &[(&str, usize)], val: &[(&str, usize)]) -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    let spec = |v: &[(&str, usize)]| v.iter().map(|&(id, scans)| SequenceSpec::new(id, scans)).collect();
    let mut cfg = SimConfig::preset(Flavour::Kitti, RunProfile::Quick);
    cfg.train = spec(train);
    cfg.val = spec(val);
    sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    (dir, ds)
}

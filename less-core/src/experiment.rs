//! Declarative experiment files (`experiments/*.toml`, `ablations/*.toml`): which data a paper table is
//! measured on, the paper's own numbers for it, and the claims to check. Unknown keys and unknown variants are
//! errors at parse time, with the file, line and column.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::sim::Flavour;

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// toml's message carries the line, the column and the offending text.
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// Where a dataset comes from: the embedded synthetic benchmark, or a SemanticKITTI-layout folder on disk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DataSource {
    Synthetic { flavour: Flavour },
    Disk { root: PathBuf },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetRef {
    /// Name used in tables, e.g. "SemanticKITTI-like".
    pub name: String,
    /// Which real dataset this one stands for ("semantickitti" or "nuscenes"): the paper column to compare to.
    pub paper: String,
    /// `{ source = "synthetic", flavour = "kitti" }` or `{ source = "disk", root = "/data/kitti" }`.
    pub data: DataSource,
    /// How this dataset is pre-segmented and annotated, for targets that annotate; omitted keys take the
    /// paper's SemanticKITTI values.
    #[serde(default)]
    pub campaign: Option<crate::campaign::CampaignConfig>,
}

/// A claim of the paper, checked against our numbers by a typed rule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimSpec {
    pub text: String,
    pub check: Check,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Check {
    /// points(numerator) / points(denominator) lies in [min, max] on every dataset.
    RatioRange { numerator: String, denominator: String, min: f64, max: f64 },
    /// Every class of the label space has at least `min_points` points on every dataset.
    AllClassesPresent { min_points: u64 },
    /// The class has at least `min_instances` instances on every dataset and no instance holds more than
    /// `max_share` of the class's points.
    ManySmallInstances { class: String, min_instances: usize, max_share: f64 },
    /// A named statistic of the target's table lies in [min, max] on every dataset.
    StatRange { stat: String, min: f64, max: f64 },
}

/// One experiment file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// The reproduce target this file serves ("table1", ...).
    pub target: String,
    pub title: String,
    /// Where in the paper the table is.
    pub paper_ref: String,
    pub datasets: Vec<DatasetRef>,
    /// The paper's numbers, as in shared/paper/tables.toml (free-form per target).
    #[serde(default)]
    pub paper: BTreeMap<String, toml::Value>,
    #[serde(default)]
    pub claims: Vec<ClaimSpec>,
    /// Training settings, for targets that train.
    #[serde(default)]
    pub learning: Option<crate::train::Learning>,
}

impl Experiment {
    pub fn parse(path: &Path, text: &str) -> Result<Experiment, ExperimentError> {
        toml::from_str(text).map_err(|e| ExperimentError::Parse { path: path.to_path_buf(), message: e.to_string() })
    }

    pub fn load(path: &Path) -> Result<Experiment, ExperimentError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ExperimentError::Io { path: path.to_path_buf(), source })?;
        Experiment::parse(path, &text)
    }

    /// A list of numbers or strings from the `[paper]` table, with a clear error when absent or mistyped.
    pub fn paper_list<T: serde::de::DeserializeOwned>(&self, path: &Path, key: &str) -> Result<T, ExperimentError> {
        let v = self.paper.get(key).ok_or_else(|| ExperimentError::Invalid {
            path: path.to_path_buf(),
            message: format!("[paper] has no `{key}`"),
        })?;
        v.clone().try_into().map_err(|e: toml::de::Error| ExperimentError::Invalid {
            path: path.to_path_buf(),
            message: format!("[paper].{key}: {e}"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
target = "table1"
title = "t"
paper_ref = "Table 1"
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti" }
[paper]
classes = ["road"]
[[claims]]
text = "road dominates"
check = { kind = "ratio-range", numerator = "road", denominator = "bicycle", min = 100.0, max = 5000.0 }
"#;

    #[test]
    fn parses_a_good_file() {
        let e = Experiment::parse(Path::new("x.toml"), GOOD).unwrap();
        assert_eq!(e.datasets[0].data, DataSource::Synthetic { flavour: Flavour::Kitti });
        let classes: Vec<String> = e.paper_list(Path::new("x.toml"), "classes").unwrap();
        assert_eq!(classes, vec!["road"]);
    }

    #[test]
    fn a_typo_in_a_key_names_file_line_and_column() {
        let bad = GOOD.replace("paper_ref", "paper_rfe");
        let err = Experiment::parse(Path::new("experiments/x.toml"), &bad).unwrap_err().to_string();
        assert!(err.contains("experiments/x.toml"), "{err}");
        assert!(err.contains("paper_rfe") && err.contains("line 4"), "{err}");
    }

    #[test]
    fn a_wrong_variant_lists_the_allowed_ones() {
        let bad = GOOD.replace("flavour = \"kitti\"", "flavour = \"kity\"");
        let err = Experiment::parse(Path::new("x.toml"), &bad).unwrap_err().to_string();
        assert!(err.contains("kity") && err.contains("kitti") && err.contains("nuscenes"), "{err}");
        let bad = GOOD.replace("ratio-range", "ratio-rnage");
        let err = Experiment::parse(Path::new("x.toml"), &bad).unwrap_err().to_string();
        assert!(err.contains("ratio-rnage") && err.contains("line"), "{err}");
    }
}

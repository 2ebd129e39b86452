//! The report JSON that `less_report::Report::write` produces, read with serde. The PDF crate is a separate
//! workspace (typst would otherwise change the features of dependencies shared with the main workspace and
//! rebuild polars and candle between `cargo test` and `cargo xtask`), so it reads the files rather than
//! sharing less-report's types. The runner's `reproduce all` renders every committed report with this
//! crate, which keeps the two in step.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The values of one column; `None` is "not available".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Values {
    Str(Vec<String>),
    F64(Vec<Option<f64>>),
}

impl Values {
    pub fn len(&self) -> usize {
        match self {
            Values::Str(v) => v.len(),
            Values::F64(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Column {
    pub name: String,
    pub values: Values,
    pub decimals: usize,
}

impl Column {
    pub fn str<S: Into<String>>(name: impl Into<String>, values: impl IntoIterator<Item = S>) -> Self {
        Column { name: name.into(), values: Values::Str(values.into_iter().map(Into::into).collect()), decimals: 0 }
    }

    pub fn f64(name: impl Into<String>, values: impl IntoIterator<Item = Option<f64>>, decimals: usize) -> Self {
        Column { name: name.into(), values: Values::F64(values.into_iter().collect()), decimals }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    pub name: String,
    pub caption: String,
    pub columns: Vec<Column>,
}

impl Table {
    pub fn new(name: impl Into<String>, caption: impl Into<String>, columns: Vec<Column>) -> Result<Self, String> {
        let t = Table { name: name.into(), caption: caption.into(), columns };
        t.validate()?;
        Ok(t)
    }

    pub fn n_rows(&self) -> usize {
        self.columns.first().map_or(0, |c| c.values.len())
    }

    /// Equal column lengths (a hand-edited file may break it).
    pub fn validate(&self) -> Result<(), String> {
        let rows = self.n_rows();
        match self.columns.iter().find(|c| c.values.len() != rows) {
            Some(c) => Err(format!("column `{}` has {} rows, column `{}` has {rows}", c.name, c.values.len(), self.columns[0].name)),
            None => Ok(()),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Claim {
    pub text: String,
    pub held: Option<bool>,
    pub evidence: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    pub caption: String,
    pub png: String,
    pub svg: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub target: String,
    pub title: String,
    pub summary: String,
    pub tables: Vec<Table>,
    pub claims: Vec<Claim>,
    pub figures: Vec<Figure>,
    pub notes: Vec<String>,
    pub meta: BTreeMap<String, String>,
}

/// Why a report file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// Not a report (other JSON, or broken).
    #[error("{path}: {source}")]
    Json { path: PathBuf, source: serde_json::Error },
}

impl Report {
    pub fn read_json(path: &Path) -> Result<Report, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io { path: path.to_path_buf(), source })?;
        serde_json::from_slice(&bytes).map_err(|source| ReadError::Json { path: path.to_path_buf(), source })
    }

    /// `<dir>/<target>.json`, as `less_report::Report::write` names it (for tests and tools).
    pub fn write_json(&self, dir: &Path) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join(format!("{}.json", self.target));
        std::fs::write(&path, serde_json::to_vec_pretty(self).expect("a report serialises"))?;
        Ok(path)
    }
}

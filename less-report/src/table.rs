//! Typed result tables and the report that bundles them with claims, figures and notes.

use std::collections::{BTreeMap, HashSet};
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use polars::prelude::{CsvWriter, DataFrame, ParquetWriter, SerWriter};
use serde::{Deserialize, Serialize};

use crate::fsutil::{write_atomic, write_bytes_atomic};
use crate::ReportError;

/// The values of one column. `None` means "not available": rendered "—" in markdown, an empty
/// field in CSV and `null` in JSON.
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

/// One named column; `decimals` only affects markdown (CSV and JSON keep full precision).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Column {
    pub name: String,
    pub values: Values,
    pub decimals: usize,
}

impl Column {
    /// A text column.
    pub fn str<S: Into<String>>(name: impl Into<String>, values: impl IntoIterator<Item = S>) -> Self {
        let values = values.into_iter().map(Into::into).collect();
        Self { name: name.into(), values: Values::Str(values), decimals: 0 }
    }

    /// A numeric column shown with `decimals` digits in markdown.
    pub fn f64(name: impl Into<String>, values: impl IntoIterator<Item = Option<f64>>, decimals: usize) -> Self {
        Self { name: name.into(), values: Values::F64(values.into_iter().collect()), decimals }
    }
}

/// A result table: named columns of equal length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    pub name: String,
    pub caption: String,
    pub columns: Vec<Column>,
}

impl Table {
    /// Builds a table and validates it.
    pub fn new(name: impl Into<String>, caption: impl Into<String>, columns: Vec<Column>) -> Result<Self, ReportError> {
        let table = Self { name: name.into(), caption: caption.into(), columns };
        table.validate()?;
        Ok(table)
    }

    /// Number of rows (0 for a table without columns).
    pub fn n_rows(&self) -> usize {
        self.columns.first().map_or(0, |c| c.values.len())
    }

    /// Checks what every output format needs: equal column lengths, distinct non-empty column
    /// names (CSV headers and polars both need them), and finite numbers. Non-finite values are
    /// refused rather than passed on because JSON has no NaN: serde_json would write `null` and the
    /// value would come back as "not available", silently changing the result. Use `None`.
    pub fn validate(&self) -> Result<(), ReportError> {
        let fail = |reason: String| ReportError::InvalidTable { table: self.name.clone(), reason };
        let rows = self.n_rows();
        let mut seen = HashSet::new();
        for col in &self.columns {
            if col.name.is_empty() {
                return Err(fail("a column has an empty name".into()));
            }
            if !seen.insert(col.name.as_str()) {
                return Err(fail(format!("column name `{}` appears twice", col.name)));
            }
            if col.values.len() != rows {
                return Err(fail(format!(
                    "column `{}` has {} rows, column `{}` has {rows}",
                    col.name,
                    col.values.len(),
                    self.columns[0].name
                )));
            }
            if let Values::F64(v) = &col.values {
                if let Some(row) = v.iter().position(|x| x.is_some_and(|x| !x.is_finite())) {
                    return Err(fail(format!(
                        "row {row} of column `{}` is {:?}; use None for values that are not available",
                        col.name,
                        v[row].unwrap()
                    )));
                }
            }
        }
        Ok(())
    }

    /// The table as a polars DataFrame: `Str` columns become String, `F64` columns nullable Float64.
    pub fn to_dataframe(&self) -> Result<DataFrame, ReportError> {
        self.validate()?;
        let columns = self
            .columns
            .iter()
            .map(|c| {
                let name = c.name.as_str().into();
                match &c.values {
                    Values::Str(v) => polars::prelude::Column::new(name, v),
                    Values::F64(v) => polars::prelude::Column::new(name, v),
                }
            })
            .collect();
        DataFrame::new(self.n_rows(), columns)
            .map_err(|e| ReportError::InvalidTable { table: self.name.clone(), reason: e.to_string() })
    }

    /// A GitHub markdown table (header, alignment row, rows); numbers right-aligned.
    pub fn to_markdown(&self) -> String {
        let mut out = String::new();
        if self.columns.is_empty() {
            return out;
        }
        let header: Vec<String> = self.columns.iter().map(|c| md_cell(&c.name)).collect();
        let align: Vec<&str> = self
            .columns
            .iter()
            .map(|c| match c.values {
                Values::Str(_) => ":---",
                Values::F64(_) => "---:",
            })
            .collect();
        md_row(&mut out, &header);
        md_row(&mut out, &align);
        for row in 0..self.n_rows() {
            let cells: Vec<String> = self
                .columns
                .iter()
                .map(|c| match &c.values {
                    Values::Str(v) => md_cell(&v[row]),
                    Values::F64(v) => v[row].map_or_else(|| "—".to_string(), |x| fmt_fixed(x, c.decimals)),
                })
                .collect();
            md_row(&mut out, &cells);
        }
        out
    }

    /// The same rows as the CSV, typed (nullable Float64 stays Float64), for analysis in polars or pandas.
    fn write_parquet(&self, path: &Path) -> Result<(), ReportError> {
        let mut df = self.to_dataframe()?;
        write_atomic(
            path,
            |w| ParquetWriter::new(w).finish(&mut df).map(|_| ()),
            |source| ReportError::Polars { path: path.to_path_buf(), source },
        )
    }

    fn write_csv(&self, path: &Path) -> Result<(), ReportError> {
        let mut df = self.to_dataframe()?;
        write_atomic(
            path,
            |w| CsvWriter::new(w).finish(&mut df),
            |source| ReportError::Polars { path: path.to_path_buf(), source },
        )
    }
}

/// A statement from the paper and whether this run reproduced it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Claim {
    pub text: String,
    /// `None`: no clear effect over the claim's seeds (see `seeds`), or not checked (missing data, run
    /// skipped).
    pub held: Option<bool>,
    pub evidence: String,
    /// The seeds a claim about trained rows rests on ([`less_core::verdict`]); `None` for a claim about the
    /// data or labels, which no seed moves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<usize>,
}

impl Claim {
    /// A claim about the data or the labels, decided (or not checked, with `held: None`) without seeds.
    pub fn new(text: impl Into<String>, held: Option<bool>, evidence: impl Into<String>) -> Claim {
        Claim { text: text.into(), held, evidence: evidence.into(), seeds: None }
    }

    /// The verdict as the reports print it.
    pub fn verdict(&self) -> &'static str {
        match (self.held, self.seeds) {
            (Some(true), _) => "held",
            (Some(false), _) => "did not hold",
            (None, Some(_)) => "no clear effect",
            (None, None) => "not checked",
        }
    }
}

/// A chart that belongs to the report; file names are relative to the report folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    pub caption: String,
    pub png: String,
    pub svg: Option<String>,
}

/// Everything one target (an experiment, an ablation) reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// File stem of every output: `<target>.md`, `<target>.csv`, `<target>.json`.
    pub target: String,
    pub title: String,
    pub summary: String,
    pub tables: Vec<Table>,
    pub claims: Vec<Claim>,
    pub figures: Vec<Figure>,
    pub notes: Vec<String>,
    pub meta: BTreeMap<String, String>,
}

impl Report {
    /// Writes `<target>.md`, `<target>.csv` (first table; absent without tables),
    /// `<target>-<table name>.csv` for further tables, a `.parquet` beside every CSV, and
    /// `<target>.json` into `dir` (created if
    /// missing), each atomically. Everything is validated before the first file is written, so an
    /// invalid report leaves `dir` untouched. Returns the written paths.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
        let md = dir.join(format!("{}.md", self.target));
        check_stem(&self.target, &md)?;
        let csvs = self.csv_paths(dir)?;
        for table in &self.tables {
            table.validate()?;
        }
        let json = serde_json::to_vec_pretty(self)
            .map_err(|source| ReportError::Json { path: dir.join(format!("{}.json", self.target)), source })?;

        fs::create_dir_all(dir).map_err(|e| ReportError::io(dir, e))?;
        let mut written = Vec::with_capacity(2 + csvs.len());

        write_bytes_atomic(&md, self.to_markdown().as_bytes())?;
        written.push(md);
        for (table, path) in self.tables.iter().zip(csvs) {
            table.write_csv(&path)?;
            let pq = path.with_extension("parquet");
            table.write_parquet(&pq)?;
            written.push(path);
            written.push(pq);
        }
        let json_path = dir.join(format!("{}.json", self.target));
        // The report this one replaces: its tables and figures that this one lacks are removed below, so that
        // no file of an earlier rendering stays beside the new one as if it were current.
        let previous = Self::read_json(&json_path).ok().filter(|r| r.target == self.target);
        write_bytes_atomic(&json_path, &json)?;
        written.push(json_path);
        if let Some(old) = previous {
            let keep: HashSet<PathBuf> = self.outputs(dir)?.into_iter().collect();
            for stale in old.outputs(dir)?.into_iter().filter(|p| !keep.contains(p)) {
                match fs::remove_file(&stale) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(ReportError::io(&stale, e)),
                    _ => {}
                }
            }
        }
        Ok(written)
    }

    /// Every file of this report in `dir`: the markdown and JSON, each table's CSV and Parquet, and the
    /// figures it names (which the caller draws before writing it).
    pub fn outputs(&self, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
        let mut out = vec![dir.join(format!("{}.md", self.target)), dir.join(format!("{}.json", self.target))];
        for csv in self.csv_paths(dir)? {
            out.push(csv.with_extension("parquet"));
            out.push(csv);
        }
        // A figure names a file inside `dir`; one that would lie outside it is not this report's to list.
        let inside =
            |p: &&String| Path::new(p.as_str()).components().all(|c| matches!(c, std::path::Component::Normal(_)));
        for f in &self.figures {
            out.extend(std::iter::once(&f.png).chain(&f.svg).filter(inside).map(|p| dir.join(p)));
        }
        Ok(out)
    }

    /// Reads a report written by [`Report::write`].
    pub fn read_json(path: &Path) -> Result<Self, ReportError> {
        let bytes = fs::read(path).map_err(|e| ReportError::io(path, e))?;
        serde_json::from_slice(&bytes).map_err(|source| ReportError::Json { path: path.to_path_buf(), source })
    }

    /// CSV file for each table, in order; refuses table names that would collide on disk.
    fn csv_paths(&self, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
        let mut seen = HashSet::new();
        let mut paths = Vec::with_capacity(self.tables.len());
        for (i, table) in self.tables.iter().enumerate() {
            let name = if i == 0 {
                format!("{}.csv", self.target)
            } else {
                format!("{}-{}.csv", self.target, file_safe(&table.name))
            };
            let path = dir.join(&name);
            if !seen.insert(name) {
                return Err(ReportError::input(
                    path,
                    format!("table `{}` maps to the same CSV file as an earlier table", table.name),
                ));
            }
            paths.push(path);
        }
        Ok(paths)
    }

    /// The markdown document: title, summary, tables, claims, figures, notes, meta.
    /// Empty sections are left out.
    pub fn to_markdown(&self) -> String {
        let mut out = String::new();
        // `write!` into a String cannot fail; the results are ignored on purpose.
        let _ = writeln!(out, "# {}\n", one_line(&self.title));
        if !self.summary.is_empty() {
            let _ = writeln!(out, "{}\n", self.summary.trim_end());
        }
        for table in &self.tables {
            let _ = writeln!(out, "## {}\n", one_line(&table.name));
            if !table.caption.is_empty() {
                let _ = writeln!(out, "{}\n", table.caption.trim_end());
            }
            let _ = writeln!(out, "{}", table.to_markdown());
        }
        if !self.claims.is_empty() {
            let _ = writeln!(out, "## Claims\n");
            for (i, claim) in self.claims.iter().enumerate() {
                let verdict = claim.verdict();
                let _ = write!(out, "{}. **{verdict}**: {}", i + 1, one_line(&claim.text));
                if claim.evidence.is_empty() {
                    out.push('\n');
                } else {
                    // A trailing backslash is CommonMark's hard line break: the evidence stays in
                    // the list item but on its own line.
                    let _ = writeln!(out, "\\\n   Evidence: {}", one_line(&claim.evidence));
                }
            }
            out.push('\n');
        }
        if !self.figures.is_empty() {
            let _ = writeln!(out, "## Figures\n");
            for fig in &self.figures {
                let caption = one_line(&fig.caption);
                let _ = writeln!(out, "![{}]({})\n", caption.replace(['[', ']'], ""), fig.png);
                match &fig.svg {
                    Some(svg) => {
                        let _ = writeln!(out, "*{caption}* ([SVG]({svg}))\n");
                    }
                    None => {
                        let _ = writeln!(out, "*{caption}*\n");
                    }
                }
            }
        }
        if !self.notes.is_empty() {
            let _ = writeln!(out, "## Notes\n");
            for note in &self.notes {
                let _ = writeln!(out, "- {}", one_line(note));
            }
            out.push('\n');
        }
        if !self.meta.is_empty() {
            let _ = writeln!(out, "## Meta\n");
            md_row(&mut out, &["key".to_string(), "value".to_string()]);
            md_row(&mut out, &[":---".to_string(), ":---".to_string()]);
            for (k, v) in &self.meta {
                md_row(&mut out, &[md_cell(k), md_cell(v)]);
            }
            out.push('\n');
        }
        // One trailing newline, not a blank line, at the end of the file.
        while out.ends_with("\n\n") {
            out.pop();
        }
        out
    }
}

/// Fixed-point with `decimals` digits; "-0.00" is shown as "0.00" because the sign of a value
/// that rounds to zero carries no information in a results table.
/// Fixed-point with `decimals` digits; "-0.00" is shown as "0.00" because the sign of a value that rounds
/// to zero carries no information.
pub(crate) fn fmt_fixed(x: f64, decimals: usize) -> String {
    // f64 carries ~17 significant digits; the cap only guards against absurd inputs.
    let decimals = decimals.min(40);
    let s = format!("{x:.decimals$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

fn md_row(out: &mut String, cells: &[impl AsRef<str>]) {
    out.push('|');
    for c in cells {
        out.push(' ');
        out.push_str(c.as_ref());
        out.push_str(" |");
    }
    out.push('\n');
}

/// A markdown table cell: pipes escaped, line breaks flattened (a raw newline ends the table).
fn md_cell(s: &str) -> String {
    one_line(s).replace('|', "\\|")
}

fn one_line(s: &str) -> String {
    s.split(['\n', '\r']).filter(|p| !p.is_empty()).collect::<Vec<_>>().join(" ")
}

/// Table names become part of a file name: keep `[A-Za-z0-9._-]`, replace the rest by `_`.
fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') { c } else { '_' }).collect()
}

/// The target is used as a file stem in `dir`; refuse anything that would escape it.
fn check_stem(stem: &str, path: &Path) -> Result<(), ReportError> {
    if stem.is_empty() || stem == "." || stem == ".." || stem.contains(['/', '\\', '\0']) {
        return Err(ReportError::input(path, format!("target `{stem}` is not a plain file name")));
    }
    Ok(())
}

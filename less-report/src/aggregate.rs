//! Aggregation over seeds with polars: for every group (a sweep point and a table row), the mean, the sample
//! standard deviation, the count and the half-width of the two-sided 95% Student-t interval of the mean,
//! t(0.975, n - 1) * sd / sqrt(n) (undefined, left null, for a single seed).

use std::path::Path;

use polars::prelude::*;

use crate::{Column, ReportError, Table};

fn pe(path: &Path) -> impl FnOnce(PolarsError) -> ReportError + '_ {
    move |source| ReportError::Polars { path: path.to_path_buf(), source }
}

/// The 0.975 quantile of Student's t: the library's, which the verdicts over seeds use too.
pub use less_core::verdict::t975;

/// Per group of the columns `by`, the columns `n`, `<value> mean`, `<value> sd` and `<value> ci95` over the
/// rows of `df`, for every column in `values`; groups in order of first appearance. `path` names the file
/// the result is for, in errors.
///
/// Eager polars (a stable partition, then each group's columns reduced): the tables are a few hundred rows,
/// and polars' lazy engine would pull its streaming executor, an async runtime and an HTTP stack into the
/// build for nothing.
pub fn summarize(df: &DataFrame, by: &[&str], values: &[&str], path: &Path) -> Result<DataFrame, ReportError> {
    let groups = df.partition_by_stable(by.iter().copied(), true).map_err(pe(path))?;
    let mut keys: Option<DataFrame> = None;
    let mut n: Vec<u32> = Vec::with_capacity(groups.len());
    // Per value: the means and the standard deviations of every group.
    let mut stats: Vec<(Vec<Option<f64>>, Vec<Option<f64>>)> = vec![(Vec::new(), Vec::new()); values.len()];
    for g in &groups {
        let first = g.select(by.iter().copied()).map_err(pe(path))?.slice(0, 1);
        match keys.as_mut() {
            Some(k) => {
                k.vstack_mut(&first).map_err(pe(path))?;
            }
            None => keys = Some(first),
        }
        n.push(u32::try_from(g.height()).unwrap_or(u32::MAX));
        for (v, (mean, sd)) in values.iter().zip(stats.iter_mut()) {
            let c = g.column(v).map_err(pe(path))?.cast(&DataType::Float64).map_err(pe(path))?;
            let c = c.f64().map_err(pe(path))?;
            mean.push(c.mean());
            sd.push(c.std(1));
        }
    }
    let mut out = match keys {
        Some(k) => k,
        // No rows: the key columns, empty, with their types.
        None => df.select(by.iter().copied()).map_err(pe(path))?.clear(),
    };
    out.with_column(polars::prelude::Column::new("n".into(), n.clone())).map_err(pe(path))?;
    for (v, (mean, sd)) in values.iter().zip(stats) {
        let ci: Vec<Option<f64>> = sd
            .iter()
            .zip(&n)
            .map(|(s, n)| match s {
                Some(s) if *n >= 2 => t975(*n as f64 - 1.0).map(|t| t * s / (*n as f64).sqrt()),
                _ => None,
            })
            .collect();
        out.with_column(polars::prelude::Column::new(format!("{v} mean").into(), mean)).map_err(pe(path))?;
        out.with_column(polars::prelude::Column::new(format!("{v} sd").into(), sd)).map_err(pe(path))?;
        out.with_column(polars::prelude::Column::new(format!("{v} ci95").into(), ci)).map_err(pe(path))?;
    }
    Ok(out)
}

/// A polars frame as a report [`Table`]: text columns as text, every other column cast to Float64 and shown
/// with `decimals` digits (`n`, counts, with none).
pub fn to_table(df: &DataFrame, name: &str, caption: &str, decimals: usize, path: &Path) -> Result<Table, ReportError> {
    let mut cols = Vec::new();
    for c in df.columns() {
        let cname = c.name().to_string();
        if c.dtype() == &DataType::String {
            let v: Vec<String> = c.str().map_err(pe(path))?.iter().map(|s| s.unwrap_or("").to_string()).collect();
            cols.push(Column::str(cname, v));
        } else {
            let f = c.cast(&DataType::Float64).map_err(pe(path))?;
            let v: Vec<Option<f64>> = f.f64().map_err(pe(path))?.iter().collect();
            let d = if c.dtype().is_integer() { 0 } else { decimals };
            cols.push(Column::f64(cname, v, d));
        }
    }
    Table::new(name, caption, cols)
}

/// Write `df` as CSV and Parquet (`stem.csv`, `stem.parquet`).
pub fn write_csv_parquet(df: &mut DataFrame, stem: &Path) -> Result<(), ReportError> {
    for (ext, parquet) in [("csv", false), ("parquet", true)] {
        let path = stem.with_extension(ext);
        let tmp = less_core::runs::temp_path(&path);
        let mut f = std::fs::File::create(&tmp).map_err(|e| ReportError::io(&tmp, e))?;
        if parquet {
            ParquetWriter::new(&mut f).finish(df).map_err(pe(&path))?;
        } else {
            CsvWriter::new(&mut f).finish(df).map_err(pe(&path))?;
        }
        std::fs::rename(&tmp, &path).map_err(|e| ReportError::io(&path, e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_against_hand_numbers() {
        // Point A: 20, 22, 24 (mean 22, sd 2, ci 4.303 * 2 / sqrt 3 = 4.9683); point B: one seed, 30.
        let df = df!(
            "point" => ["A", "A", "B", "A"],
            "row" => ["LESS", "LESS", "LESS", "LESS"],
            "miou" => [20.0, 22.0, 30.0, 24.0],
        )
        .unwrap();
        let s = summarize(&df, &["point", "row"], &["miou"], Path::new("x.csv")).unwrap();
        assert_eq!(s.height(), 2);
        let point: Vec<&str> = s.column("point").unwrap().str().unwrap().no_null_iter().collect();
        assert_eq!(point, vec!["A", "B"], "groups in order of first appearance");
        let get = |c: &str| -> Vec<Option<f64>> { s.column(c).unwrap().f64().unwrap().iter().collect() };
        assert_eq!(get("miou mean"), vec![Some(22.0), Some(30.0)]);
        assert!((get("miou sd")[0].unwrap() - 2.0).abs() < 1e-12);
        assert!((get("miou ci95")[0].unwrap() - 4.302_652_7 * 2.0 / 3f64.sqrt()).abs() < 1e-4);
        assert_eq!(get("miou ci95")[1], None, "one seed has no interval");
        let n: Vec<Option<u32>> = s.column("n").unwrap().u32().unwrap().iter().collect();
        assert_eq!(n, vec![Some(3), Some(1)]);
        let dir = tempfile::tempdir().unwrap();
        let t = to_table(&s, "summary", "c", 2, Path::new("x")).unwrap();
        assert_eq!(t.n_rows(), 2);
        assert!(t.to_markdown().contains("| A | LESS | 3 | 22.00 | 2.00 | 4.97 |"), "{}", t.to_markdown());
        let mut s = s;
        write_csv_parquet(&mut s, &dir.path().join("summary")).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("summary.csv")).unwrap();
        assert!(csv.starts_with("point,row,n,miou mean,miou sd,miou ci95"), "{csv}");
        assert!(dir.path().join("summary.parquet").is_file());
    }
}

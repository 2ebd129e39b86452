//! The report folder as one PDF: every `<target>.json` that [`Report::write`] left there becomes a section
//! (summary, tables, claims, charts as vectors, notes, meta), laid out by typst. The markup is generated
//! here ([`markup`]) and compiled by the typst wheel from PyPI ([`Typst`]); figures are read from the report
//! folder and never from outside it; the only fonts are DejaVu Sans and its bold face, embedded in the PDF.

mod markup;
mod typst;

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

pub use markup::{escape, string_literal};
pub use typst::{Typst, TYPST_VERSION};

use markup::{FigureFile, FigureSpan};
use typst::Compiled;

use crate::{Report, ReportError, ORDER};

/// What [`render`] produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rendered {
    /// One per report.
    pub sections: usize,
    pub pages: usize,
    /// Size of the PDF file.
    pub bytes: usize,
}

/// Renders every report in `reports_dir` into the PDF `out` (written atomically). `title` heads the first
/// page, followed by the `preamble` paragraphs (profile, seeds, commit, wall time) and the contents.
pub fn render(
    typst: &Typst,
    reports_dir: &Path,
    out: &Path,
    title: &str,
    preamble: &[String],
) -> Result<Rendered, ReportError> {
    let reports: Vec<Report> = load_reports(reports_dir)?.into_iter().map(|(_, r)| r).collect();
    let scratch = crate::fsutil::tmp_path(out);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| ReportError::io(parent, e))?;
    }
    let pages = compile(typst, reports_dir, &reports, title, preamble, &scratch)?;
    // The compiler wrote the PDF to the temporary name: made durable, then renamed into place.
    let bytes = std::fs::File::open(&scratch).and_then(|f| f.sync_all().and_then(|()| f.metadata())).map_err(|e| {
        let _ = fs::remove_file(&scratch);
        ReportError::io(&scratch, e)
    })?;
    crate::fsutil::commit(&scratch, out)?;
    Ok(Rendered { sections: reports.len(), pages, bytes: bytes.len() as usize })
}

/// Every `<dir>/*.json` that parses as a [`Report`], with its path, in report order ([`ORDER`], then the
/// rest by target name). Files that are not reports (other JSON, sub-folders) are skipped silently; a file
/// that cannot be read is an error naming it.
pub fn load_reports(dir: &Path) -> Result<Vec<(PathBuf, Report)>, ReportError> {
    let entries = fs::read_dir(dir).map_err(|e| ReportError::io(dir, e))?;
    let mut reports = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| ReportError::io(dir, e))?.path();
        if path.extension().and_then(|e| e.to_str()) != Some("json") || !path.is_file() {
            continue;
        }
        match Report::read_json(&path) {
            Ok(report) => reports.push((path, report)),
            // Not a report (run data, a manifest): not ours to render.
            Err(ReportError::Json { .. }) => continue,
            Err(e) => return Err(e),
        }
    }
    reports.sort_by(|(pa, a), (pb, b)| order_key(&a.target).cmp(&order_key(&b.target)).then_with(|| pa.cmp(pb)));
    Ok(reports)
}

/// Position in [`ORDER`], then the target name for the rest.
fn order_key(target: &str) -> (usize, &str) {
    match ORDER.iter().position(|t| *t == target) {
        Some(i) => (i, ""),
        None => (ORDER.len(), target),
    }
}

/// The typst markup [`render`] compiles, for inspection; figure files are looked up in `reports_dir`
/// (missing ones become a visible note).
pub fn to_markup(reports_dir: &Path, reports: &[Report], title: &str, preamble: &[String]) -> String {
    let files = locate_figures(reports_dir, reports);
    markup::document(reports, title, preamble, &files, &HashMap::new()).text
}

fn locate_figures(root: &Path, reports: &[Report]) -> Vec<Vec<FigureFile>> {
    reports.iter().map(|r| r.figures.iter().map(|f| markup::locate_figure(root, &r.target, f)).collect()).collect()
}

/// Compiles the document into `scratch` and returns its page count; a figure that typst cannot decode is
/// replaced by a note and the document compiled once more, so one broken chart does not cost the whole PDF.
fn compile(
    typst: &Typst,
    root: &Path,
    reports: &[Report],
    title: &str,
    preamble: &[String],
    scratch: &Path,
) -> Result<usize, ReportError> {
    let files = locate_figures(root, reports);
    let mut broken: HashMap<(usize, usize), String> = HashMap::new();
    loop {
        let doc = markup::document(reports, title, preamble, &files, &broken);
        let diagnostic = match typst.compile(&doc.text, root, scratch)? {
            Compiled::Pdf { pages } => return Ok(pages),
            Compiled::Failed(d) => d,
        };
        let new: Vec<_> = failed_figures(&doc.text, &doc.figures, &diagnostic)
            .into_iter()
            .filter(|(k, _, _)| !broken.contains_key(k))
            .collect();
        if new.is_empty() {
            return Err(ReportError::Typst {
                path: root.to_path_buf(),
                diagnostic: quote_markup(&doc.text, &diagnostic),
            });
        }
        for (key, path, message) in new {
            eprintln!(
                "warning: {}: figure {} could not be rendered: {message}",
                reports[key.0].target,
                root.join(&path).display()
            );
            broken.insert(key, message);
        }
    }
}

/// One error of a typst diagnostic: its message and where it points (`┌─ FILE:LINE:COLUMN`, 1-based line).
#[derive(Debug, PartialEq)]
struct Located {
    message: String,
    file: String,
    line: usize,
    column: usize,
}

/// The errors of typst's diagnostic text, each `error: MESSAGE` followed by its `┌─ FILE:LINE:COLUMN`.
fn parse_diagnostic(text: &str) -> Vec<Located> {
    let mut out = Vec::new();
    let mut message: Option<String> = None;
    for line in text.lines() {
        if let Some(m) = line.strip_prefix("error: ") {
            message = Some(m.trim().to_string());
        } else if let Some(at) = line.trim_start().strip_prefix("┌─ ") {
            let mut parts = at.trim().rsplitn(3, ':');
            let (column, line_no, file) = (parts.next(), parts.next(), parts.next());
            if let (Some(c), Some(l), Some(f), Some(m)) = (column, line_no, file, message.take()) {
                if let (Ok(line), Ok(column)) = (l.parse(), c.parse()) {
                    out.push(Located { message: m, file: f.to_string(), line, column });
                }
            }
        }
    }
    out
}

/// The figures an error points at: an error in the generated markup inside a figure's image call, or one
/// inside the image file itself (a malformed SVG).
fn failed_figures(text: &str, figures: &[FigureSpan], diagnostic: &str) -> Vec<((usize, usize), String, String)> {
    let mut out: Vec<((usize, usize), String, String)> = Vec::new();
    for err in parse_diagnostic(diagnostic) {
        let hit: Vec<&FigureSpan> = match figures.iter().filter(|f| same_file(&f.path, &err.file)).collect::<Vec<_>>() {
            in_file if !in_file.is_empty() => in_file,
            _ => match byte_offset(text, err.line, err.column) {
                Some(at) => figures.iter().filter(|f| f.range.start <= at && at < f.range.end).collect(),
                None => Vec::new(),
            },
        };
        for fig in hit {
            if !out.iter().any(|(k, _, _)| *k == fig.key) {
                out.push((fig.key, fig.path.clone(), err.message.clone()));
            }
        }
    }
    out
}

/// Whether a figure path (relative to the report folder) and a file named in a diagnostic are the same.
fn same_file(path: &str, file: &str) -> bool {
    let norm = |p: &str| p.trim_start_matches("./").trim_start_matches('/').to_string();
    norm(path) == norm(file)
}

/// The byte offset of a 1-based line and a 0-based column (in characters) of `text`.
fn byte_offset(text: &str, line: usize, column: usize) -> Option<usize> {
    let mut start = 0;
    for (i, l) in text.split_inclusive('\n').enumerate() {
        if i + 1 == line {
            return Some(start + l.char_indices().nth(column).map_or(l.len(), |(b, _)| b));
        }
        start += l.len();
    }
    None
}

/// The diagnostic, with each error in the generated markup (which exists only in memory) followed by the
/// line it points at, so the message can be read without the markup.
fn quote_markup(text: &str, diagnostic: &str) -> String {
    let mut s = diagnostic.trim_end().to_string();
    for err in parse_diagnostic(diagnostic).iter().filter(|e| !is_file_of_report(&e.file)) {
        if let Some(l) = text.lines().nth(err.line.saturating_sub(1)) {
            let l: String = l.chars().take(160).collect();
            s.push_str(&format!("\n  generated markup, line {}: `{l}`", err.line));
        }
    }
    s
}

/// A file of the report folder (a figure) rather than the generated markup, which typst names by a
/// placeholder of its own.
fn is_file_of_report(file: &str) -> bool {
    !file.ends_with(".typ")
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIAG: &str = "error: failed to parse SVG (unexpected end of stream)\n  ┌─ figures/bad.svg:1:0\n  │\n1 │ <svg\n  │ ^\n\nerror: file not found (searched at /r/figures/nope.svg)\n  ┌─ __typst_py_bytes__.typ:4:7\n  │\n4 │ #image(\"figures/nope.svg\")\n";

    #[test]
    fn diagnostics_are_parsed_into_file_line_and_column() {
        let got = parse_diagnostic(DIAG);
        assert_eq!(
            got,
            vec![
                Located {
                    message: "failed to parse SVG (unexpected end of stream)".into(),
                    file: "figures/bad.svg".into(),
                    line: 1,
                    column: 0
                },
                Located {
                    message: "file not found (searched at /r/figures/nope.svg)".into(),
                    file: "__typst_py_bytes__.typ".into(),
                    line: 4,
                    column: 7
                },
            ]
        );
    }

    #[test]
    fn errors_are_traced_to_the_figure_they_point_at() {
        let text = "a\nb\nc\n#image(\"figures/nope.svg\")\n";
        let call = text.find("image(").unwrap();
        let figures = vec![
            FigureSpan { range: call..text.len() - 1, key: (0, 1), path: "figures/nope.svg".into() },
            FigureSpan { range: 0..1, key: (2, 0), path: "figures/bad.svg".into() },
            FigureSpan { range: 2..3, key: (3, 0), path: "figures/fine.svg".into() },
        ];
        let hit = failed_figures(text, &figures, DIAG);
        let keys: Vec<(usize, usize)> = hit.iter().map(|(k, _, _)| *k).collect();
        assert_eq!(keys, vec![(2, 0), (0, 1)], "{hit:?}");
        assert_eq!(byte_offset(text, 4, 7), Some(text.find("(\"").unwrap() + 1), "0-based columns");
        assert_eq!(byte_offset(text, 9, 0), None);
        let quoted = quote_markup(text, DIAG);
        assert!(quoted.contains("generated markup, line 4: `#image(\"figures/nope.svg\")`"), "{quoted}");
    }
}

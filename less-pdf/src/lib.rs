//! The report folder as one PDF: every `<target>.json` that `less_report::Report::write` left
//! there becomes a section (summary, tables, claims, charts as vectors, notes, meta), laid out by
//! typst used as a library. The markup is generated in memory; figures are read from the report
//! folder; the only fonts are DejaVu Sans (the charts' font) and its bold face, compiled in and
//! embedded in the PDF, so no system fonts are needed.

mod markup;
pub mod report;
mod world;

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _};
use report::{ReadError, Report};
use typst::diag::{SourceDiagnostic, Warned};
use typst::WorldExt as _;
use typst_layout::PagedDocument;

pub use markup::{escape, format_number, string_literal};

use markup::{FigureFile, FigureSpan};
use world::ReportWorld;

/// Report targets in the order of the paper; anything else follows, alphabetically.
pub const ORDER: &[&str] = &[
    "table1", "fig2", "table2", "table3", "tableS1", "table4", "table5", "tableS2", "tableS3",
    "table6", "table7", "tableS4", "noise",
];

/// What [`render_document`] produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rendered {
    /// One per report.
    pub sections: usize,
    pub pages: usize,
    /// Size of the PDF file.
    pub bytes: usize,
}

/// Renders every report in `reports_dir` into the PDF `out` (written atomically: `out.tmp`, then
/// renamed) and returns the number of report sections. `title` heads the first page, followed by
/// the `preamble` paragraphs (profile, seeds, commit, wall time) and the table of contents.
pub fn render(
    reports_dir: &Path,
    out: &Path,
    title: &str,
    preamble: &[String],
) -> anyhow::Result<usize> {
    render_document(reports_dir, out, title, preamble).map(|r| r.sections)
}

/// [`render`], also telling the number of pages and the size of the file.
pub fn render_document(
    reports_dir: &Path,
    out: &Path,
    title: &str,
    preamble: &[String],
) -> anyhow::Result<Rendered> {
    let reports = load_reports(reports_dir)?;
    let reports: Vec<Report> = reports.into_iter().map(|(_, r)| r).collect();
    let pdf = compile_pdf(reports_dir, &reports, title, preamble)?;
    write_atomic(out, &pdf.bytes)?;
    Ok(Rendered {
        sections: reports.len(),
        pages: pdf.pages,
        bytes: pdf.bytes.len(),
    })
}

/// Every `<dir>/*.json` that parses as a [`Report`], with its path, in report order (see
/// [`ORDER`]). Files that are not reports (other JSON, sub-folders) are skipped silently; a file
/// that cannot be read is an error naming it.
pub fn load_reports(dir: &Path) -> anyhow::Result<Vec<(PathBuf, Report)>> {
    let entries = fs::read_dir(dir)
        .with_context(|| format!("cannot list the report folder {}", dir.display()))?;
    let mut reports = Vec::new();
    for entry in entries {
        let entry =
            entry.with_context(|| format!("cannot list the report folder {}", dir.display()))?;
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some("json") || !path.is_file() {
            continue;
        }
        match Report::read_json(&path) {
            Ok(report) => reports.push((path, report)),
            // Not a report (run data, a manifest): not ours to render.
            Err(ReadError::Json { .. }) => continue,
            Err(e) => {
                return Err(anyhow::Error::new(e).context(format!("cannot read {}", path.display())))
            }
        }
    }
    reports.sort_by(|(pa, a), (pb, b)| {
        order_key(&a.target)
            .cmp(&order_key(&b.target))
            .then_with(|| pa.cmp(pb))
    });
    Ok(reports)
}

/// Position in [`ORDER`], then the target name for the rest.
fn order_key(target: &str) -> (usize, &str) {
    match ORDER.iter().position(|t| *t == target) {
        Some(i) => (i, ""),
        None => (ORDER.len(), target),
    }
}

/// The typst markup [`render`] compiles, for inspection; figure files are looked up in
/// `reports_dir` (missing ones become a visible note).
pub fn to_markup(
    reports_dir: &Path,
    reports: &[Report],
    title: &str,
    preamble: &[String],
) -> String {
    let files = locate_figures(reports_dir, reports);
    markup::document(reports, title, preamble, &files, &HashMap::new()).text
}

struct Pdf {
    bytes: Vec<u8>,
    pages: usize,
}

fn locate_figures(root: &Path, reports: &[Report]) -> Vec<Vec<FigureFile>> {
    reports
        .iter()
        .map(|r| {
            r.figures
                .iter()
                .map(|f| markup::locate_figure(root, &r.target, f))
                .collect()
        })
        .collect()
}

/// Compiles the document; a figure whose file typst cannot decode is replaced by a note and the
/// document compiled once more, so one broken chart does not cost the whole PDF.
fn compile_pdf(
    root: &Path,
    reports: &[Report],
    title: &str,
    preamble: &[String],
) -> anyhow::Result<Pdf> {
    let files = locate_figures(root, reports);
    let mut broken: HashMap<(usize, usize), String> = HashMap::new();
    loop {
        let doc = markup::document(reports, title, preamble, &files, &broken);
        let world = ReportWorld::new(root.to_path_buf(), doc.text);
        let Warned { output, warnings } = typst::compile::<PagedDocument>(&world);
        for w in &warnings {
            eprintln!("warning: typst: {}", describe(&world, w));
        }
        let errors = match output {
            Ok(document) => {
                let pages = document.pages().len();
                return match typst_pdf::pdf(&document, &typst_pdf::PdfOptions::default()) {
                    Ok(bytes) => Ok(Pdf { bytes, pages }),
                    Err(errors) => bail!(
                        "PDF export of the reports in {} failed:\n{}",
                        root.display(),
                        describe_all(&world, &errors)
                    ),
                };
            }
            Err(errors) => errors,
        };
        let hit = failed_figures(&world, &doc.figures, &errors);
        let new: Vec<_> = hit
            .into_iter()
            .filter(|(k, _, _)| !broken.contains_key(k))
            .collect();
        if new.is_empty() {
            bail!(
                "typst could not lay out the reports in {}:\n{}",
                root.display(),
                describe_all(&world, &errors)
            );
        }
        for (key, path, message) in new {
            let report = &reports[key.0].target;
            eprintln!(
                "warning: {report}: figure {} could not be rendered: {message}",
                root.join(&path).display()
            );
            broken.insert(key, message);
        }
    }
}

/// Figures whose image call an error points at (directly or through its call trace).
fn failed_figures(
    world: &ReportWorld,
    figures: &[FigureSpan],
    errors: &[SourceDiagnostic],
) -> Vec<((usize, usize), String, String)> {
    let main = world.main_source().id();
    let mut out: Vec<((usize, usize), String, String)> = Vec::new();
    for error in errors {
        let mut ranges = Vec::new();
        match error.span.id() {
            Some(id) if id == main => ranges.extend(world.range(error.span)),
            // An error inside the image file itself (a malformed SVG) points into that file.
            Some(id) => {
                let file = id.vpath().get_without_slash();
                for fig in figures.iter().filter(|f| same_file(&f.path, file)) {
                    if !out.iter().any(|(k, _, _)| *k == fig.key) {
                        out.push((fig.key, fig.path.clone(), error.message.to_string()));
                    }
                }
            }
            None => {}
        }
        for point in &error.trace {
            if point.span.id() == Some(main) {
                ranges.extend(world.range(point.span));
            }
        }
        for range in ranges {
            if let Some(fig) = figures
                .iter()
                .find(|f| f.range.start <= range.start && range.end <= f.range.end)
            {
                if !out.iter().any(|(k, _, _)| *k == fig.key) {
                    out.push((fig.key, fig.path.clone(), error.message.to_string()));
                }
            }
        }
    }
    out
}

/// Whether the figure path (relative to the report folder) names the virtual file `vpath`.
fn same_file(path: &str, vpath: &str) -> bool {
    typst::syntax::VirtualPath::new(path).is_ok_and(|p| p.get_without_slash() == vpath)
}

fn describe_all(world: &ReportWorld, diags: &[SourceDiagnostic]) -> String {
    diags
        .iter()
        .map(|d| format!("  error: {}", describe(world, d)))
        .collect::<Vec<_>>()
        .join("\n")
}

/// A diagnostic with the line of generated markup it points at (the markup exists only in memory,
/// so its text is quoted) or the file it names.
fn describe(world: &ReportWorld, diag: &SourceDiagnostic) -> String {
    let mut s = diag.message.to_string();
    let main = world.main_source();
    match diag.span.id() {
        Some(id) if id == main.id() => {
            if let Some(range) = world.range(diag.span) {
                let lines = main.lines();
                if let Some((line, col)) = lines.byte_to_line_column(range.start) {
                    let text = main.text().lines().nth(line).unwrap_or("");
                    let text: String = text.chars().take(160).collect();
                    s.push_str(&format!(
                        " (generated markup, line {}, column {}: `{text}`)",
                        line + 1,
                        col + 1
                    ));
                }
            }
        }
        Some(id) => s.push_str(&format!(" (in {:?})", id.vpath())),
        None => {}
    }
    for hint in &diag.hints {
        s.push_str(&format!("\n    hint: {}", hint.v));
    }
    s
}

/// Writes `<out>.tmp` and renames it over `out`, creating the parent folder if needed.
fn write_atomic(out: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let mut tmp = out.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    if let Err(e) = fs::rename(&tmp, out) {
        let _ = fs::remove_file(&tmp);
        return Err(e)
            .with_context(|| format!("cannot rename {} to {}", tmp.display(), out.display()));
    }
    Ok(())
}

//! End to end: report JSON files in a temporary folder, rendered to a PDF by the typst wheel (installed into
//! the workspace's `.cache/` on first use, as `cargo xtask reproduce all` does).

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::sync::OnceLock;

use less_report::pdf::{self, Typst};
use less_report::{Claim, Column, Figure, Report, Table};

fn typst() -> &'static Typst {
    static TYPST: OnceLock<Typst> = OnceLock::new();
    TYPST.get_or_init(|| {
        let cache = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(".cache");
        Typst::install(&cache).unwrap_or_else(|e| panic!("{e}"))
    })
}

/// A small chart whose text asks for the generic family, as plotters' SVGs do.
const SVG: &str = r##"<svg xmlns="http://www.w3.org/2000/svg" width="320" height="160" viewBox="0 0 320 160">
<rect x="0" y="0" width="320" height="160" fill="#ffffff"/>
<rect x="40" y="40" width="60" height="100" fill="#1f77b4"/>
<rect x="140" y="80" width="60" height="60" fill="#ff7f0e"/>
<text x="20" y="24" font-family="sans-serif" font-size="14" fill="#000000">mIoU per policy</text>
</svg>
"##;

fn report(target: &str, title: &str) -> Report {
    Report {
        target: target.into(),
        title: title.into(),
        summary: String::new(),
        tables: vec![],
        claims: vec![],
        figures: vec![],
        notes: vec![],
        meta: BTreeMap::new(),
    }
}

fn full_report() -> Report {
    let table = Table::new(
        "table6",
        "Policies at *the same* budget; #budget = $5 [sic] <not a label> @not_a_ref",
        vec![
            Column::str("policy", ["LESS", "random_points", "= heading?"]),
            Column::f64("mIoU", [Some(24.213), None, Some(-0.0004)], 1),
            Column::f64("labels", [Some(62247.0), Some(62247.0), None], 0),
        ],
    )
    .unwrap();
    let mut meta = BTreeMap::new();
    meta.insert("commit".to_string(), "6d57c9f".to_string());
    meta.insert(
        "dataset".to_string(),
        "SemanticKITTI-like (synthetic:f8d58044613002517a91fa2ff4d68d2da98778a11d182b5b58aa06542e786817)".to_string(),
    );
    Report {
        target: "table6".into(),
        title: "Table 6: annotation policies # at the same budget".into(),
        summary:
            "First paragraph with `backticks`, a \\ backslash and 50% ~ tildes.\n\nSecond paragraph:\n- not a list"
                .into(),
        tables: vec![table],
        claims: vec![
            Claim {
                text: "LESS is first (paper: 64.9)".into(),
                held: Some(true),
                evidence: "LESS 24.2, best other 23.3".into(),
                seeds: None,
            },
            Claim { text: "random scans are last".into(), held: Some(false), evidence: String::new(), seeds: None },
            Claim { text: "an unchecked claim".into(), held: None, evidence: "no data".into(), seeds: None },
        ],
        figures: vec![
            Figure {
                caption: "mIoU per policy (SVG)".into(),
                png: "figures/table6.png".into(),
                svg: Some("figures/table6.svg".into()),
            },
            Figure {
                caption: "a figure whose files are gone".into(),
                png: "figures/gone.png".into(),
                svg: Some("figures/gone.svg".into()),
            },
        ],
        notes: vec!["a note with _underscores_ and *stars*".into()],
        meta,
    }
}

fn contains(haystack: &[u8], needle: &[u8]) -> bool {
    haystack.windows(needle.len()).any(|w| w == needle)
}

fn write_figure(dir: &Path, name: &str, body: &str) {
    fs::create_dir_all(dir.join("figures")).unwrap();
    fs::write(dir.join("figures").join(name), body).unwrap();
}

#[test]
fn renders_a_report_folder_to_pdf_with_embedded_font() {
    let dir = tempfile::tempdir().unwrap();
    full_report().write(dir.path()).unwrap();
    write_figure(dir.path(), "table6.svg", SVG);
    // Not reports: skipped without a word.
    fs::write(dir.path().join("manifest.json"), r#"{"runs": [1, 2, 3]}"#).unwrap();
    fs::write(dir.path().join("broken.json"), "{ not json").unwrap();
    fs::create_dir_all(dir.path().join("runs/abc")).unwrap();
    fs::write(dir.path().join("runs/abc/metrics.json"), "{}").unwrap();

    let out = dir.path().join("out/report.pdf");
    let preamble = vec!["profile: default; seeds 0, 1, 2".to_string(), "commit 6d57c9f, wall time 12 min".to_string()];
    let r = pdf::render(typst(), dir.path(), &out, "less: reproduction #1", &preamble).unwrap();
    assert_eq!(r.sections, 1);
    assert_eq!(r.pages, 2, "the title page and the section");

    let pdf = fs::read(&out).unwrap();
    assert!(pdf.starts_with(b"%PDF"), "not a PDF");
    assert!(pdf.len() > 5_000, "only {} bytes", pdf.len());
    assert!(contains(&pdf, b"FontFile") || contains(&pdf, b"/FontDescriptor"), "no embedded font");
    let left: Vec<_> = fs::read_dir(dir.path().join("out")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("report.pdf")], "temporary file left behind");
    // The same folder gives the same bytes: no date in the file, no machine font in the layout.
    assert!(!contains(&pdf, b"CreationDate") && !contains(&pdf, b"ModDate"), "the PDF carries a date");
    let again = dir.path().join("again.pdf");
    pdf::render(typst(), dir.path(), &again, "less: reproduction #1", &preamble).unwrap();
    assert!(fs::read(&again).unwrap() == pdf, "two renders of one folder differ");
}

#[test]
fn markup_escapes_report_text_and_notes_missing_figures() {
    let dir = tempfile::tempdir().unwrap();
    write_figure(dir.path(), "table6.svg", SVG);
    let markup = pdf::to_markup(dir.path(), &[full_report()], "T", &[]);
    assert!(markup.contains("= Table 6\\: annotation policies \\# at the same budget\n"));
    assert!(markup.contains("image(\"figures/table6.svg\")"));
    assert!(markup.contains("figure missing: figures\\/gone\\.svg"));
    assert!(markup.contains("[—]"), "None is shown as an em dash");
    assert!(markup.contains("[24\\.2]") && markup.contains("[0\\.0]"));
    assert!(
        markup.contains("strong[held]")
            && markup.contains("strong[did not hold]")
            && markup.contains("strong[not checked]")
    );
}

#[test]
fn reports_are_ordered_like_the_paper_then_alphabetically() {
    let dir = tempfile::tempdir().unwrap();
    for target in ["zeta", "noise", "table6", "alpha", "table1", "tableS2", "fig2"] {
        report(target, target).write(dir.path()).unwrap();
    }
    let order: Vec<String> = pdf::load_reports(dir.path()).unwrap().into_iter().map(|(_, r)| r.target).collect();
    assert_eq!(order, ["table1", "fig2", "tableS2", "table6", "noise", "alpha", "zeta"]);
}

#[test]
fn wide_long_tables_and_a_broken_figure_still_render() {
    let dir = tempfile::tempdir().unwrap();
    let columns: Vec<Column> = std::iter::once(Column::str("class", (0..80).map(|i| format!("class number {i}"))))
        .chain((0..13).map(|c| {
            Column::f64(
                format!("a long column name {c}"),
                (0..80).map(|i| if i % 7 == c % 7 { None } else { Some(123456.789 * (i as f64 + 1.0)) }),
                3,
            )
        }))
        .collect();
    let mut r = report("wide", "A wide, long table");
    r.tables.push(Table::new("wide", "14 columns, 80 rows", columns).unwrap());
    r.figures.push(Figure {
        caption: "not an SVG".into(),
        png: "figures/bad.png".into(),
        svg: Some("figures/bad.svg".into()),
    });
    r.write(dir.path()).unwrap();
    write_figure(dir.path(), "bad.svg", "this is not an svg file");

    let out = dir.path().join("wide.pdf");
    let rendered = pdf::render(typst(), dir.path(), &out, "wide", &[]).unwrap();
    assert_eq!(rendered.sections, 1);
    // Title page, then a table that has to continue over at least one more page.
    assert!(rendered.pages >= 3, "{} pages", rendered.pages);
    assert!(fs::read(&out).unwrap().starts_with(b"%PDF"));
}

#[test]
fn a_missing_folder_is_an_error_that_names_it() {
    let err = pdf::render(typst(), Path::new("/nonexistent/reports"), Path::new("/tmp/x.pdf"), "t", &[]).unwrap_err();
    assert!(format!("{err}").contains("/nonexistent/reports"), "{err}");
}

#[test]
fn a_report_with_an_invalid_table_still_renders() {
    // Hand-written JSON: `Report::write` would refuse the uneven columns, a hand edit would not.
    let json = r##"{
      "target": "odd", "title": "", "summary": "#set page(width: 1cm)\n\n]]] $ unbalanced",
      "tables": [{"name": "uneven", "caption": "", "columns": [
        {"name": "a", "values": {"str": ["x", "y"]}, "decimals": 0},
        {"name": "b", "values": {"f64": [1.0]}, "decimals": 2}]}],
      "claims": [], "figures": [{"caption": "outside", "png": "../secret.png", "svg": null}],
      "notes": ["line one\nline two"], "meta": {}
    }"##;
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("odd.json"), json).unwrap();
    let markup = pdf::to_markup(
        dir.path(),
        &pdf::load_reports(dir.path()).unwrap().into_iter().map(|(_, r)| r).collect::<Vec<_>>(),
        "t",
        &[],
    );
    assert!(markup.contains("= odd\n"), "an empty title falls back to the target");
    assert!(markup.contains("table not shown"));
    assert!(markup.contains("figure missing: \\.\\.\\/secret\\.png"));
    let out = dir.path().join("odd.pdf");
    let rendered = pdf::render(typst(), dir.path(), &out, "t", &[]).unwrap();
    assert_eq!(rendered.sections, 1);
    assert_eq!(rendered.pages, 2, "the summary's `#set page` is text, not a rule");
}

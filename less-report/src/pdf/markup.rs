//! Reports into typst markup. Every piece of text that comes from a report goes through [`escape`]
//! (markup) or [`string_literal`] (code), so no report can change the document's structure.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Component, Path};

use crate::table::fmt_fixed;
use crate::{Claim, Figure, Report, Table, Values};

use super::typst::FONT_FAMILY;

/// Escapes text for typst markup: the result shows exactly `text`, read as plain text.
///
/// Every ASCII character that markup gives a meaning to (at any position: `\ # $ * _ [ ] < > @ ~`,
/// backticks, quotes, `= - + / . :` which start headings, lists, comments, shorthands and links)
/// is prefixed with a backslash, which typst reads as "this character, literally". Line breaks and
/// other control characters become spaces, so the text stays on one line: a heading, a list item
/// or a table cell cannot be ended or split by what is inside it.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + text.len() / 8);
    for c in text.chars() {
        match c {
            '\\' | '#' | '$' | '*' | '_' | '[' | ']' | '<' | '>' | '@' | '~' | '`' | '\'' | '"' | '=' | '-' | '+'
            | '/' | '.' | ':' => {
                out.push('\\');
                out.push(c);
            }
            // Unicode line and paragraph separators end a line in typst, like `\n`.
            c if c.is_control() || c == '\u{2028}' || c == '\u{2029}' => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// A typst string literal (code mode) holding `text`.
pub fn string_literal(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '"' => out.push_str("\\\""),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{{{:x}}}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Paragraphs of `text` (split at blank lines), each escaped, separated by blank lines.
fn paragraphs(text: &str) -> String {
    let mut paras: Vec<String> = Vec::new();
    let mut current: Vec<&str> = Vec::new();
    for line in text.lines() {
        if line.trim().is_empty() {
            if !current.is_empty() {
                paras.push(escape(&current.join(" ")));
                current.clear();
            }
        } else {
            current.push(line.trim());
        }
    }
    if !current.is_empty() {
        paras.push(escape(&current.join(" ")));
    }
    paras.join("\n\n")
}

/// The cell text of one value, as in `Table::to_markdown` (None: an em dash).
fn cell_text(values: &Values, row: usize, decimals: usize) -> String {
    match values {
        Values::Str(v) => v.get(row).cloned().unwrap_or_default(),
        Values::F64(v) => match v.get(row).copied().flatten() {
            Some(x) => fmt_fixed(x, decimals),
            None => "—".to_string(),
        },
    }
}

/// Font size for a table with `columns` columns, small enough that ~12 columns fit a portrait
/// A4 page; `fit-table` in the preamble shrinks anything that still does not fit.
fn table_font_size(columns: usize) -> &'static str {
    match columns {
        0..=5 => "8.5pt",
        6..=7 => "8pt",
        8..=9 => "7.5pt",
        10..=12 => "6.5pt",
        _ => "6pt",
    }
}

/// Where a figure's image comes from, decided before typst runs.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum FigureFile {
    /// A path relative to the report folder that exists there.
    Found(String),
    /// Neither the SVG nor the PNG exists (or the path points outside the report folder).
    Missing(String),
}

/// Picks the SVG when it exists, else the PNG; warns about what is missing.
pub(crate) fn locate_figure(root: &Path, target: &str, fig: &Figure) -> FigureFile {
    let usable = |p: &str| !p.is_empty() && is_inside(p) && root.join(p).is_file();
    if let Some(svg) = fig.svg.as_deref() {
        if usable(svg) {
            return FigureFile::Found(svg.to_string());
        }
        if usable(&fig.png) {
            eprintln!("warning: {target}: figure SVG {} is missing, using the PNG", root.join(svg).display());
            return FigureFile::Found(fig.png.clone());
        }
    } else if usable(&fig.png) {
        return FigureFile::Found(fig.png.clone());
    }
    let named = fig.svg.as_deref().filter(|s| !s.is_empty()).unwrap_or(&fig.png).to_string();
    eprintln!("warning: {target}: figure missing: {}", root.join(&named).display());
    FigureFile::Missing(named)
}

/// A plain relative path that stays inside the report folder.
fn is_inside(path: &str) -> bool {
    Path::new(path).components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// Where in the markup one figure's image call sits, so a compile error there can be traced back.
#[derive(Debug, Clone)]
pub(crate) struct FigureSpan {
    pub range: Range<usize>,
    /// (report index, figure index)
    pub key: (usize, usize),
    pub path: String,
}

/// The generated document.
pub(crate) struct Markup {
    pub text: String,
    pub figures: Vec<FigureSpan>,
}

/// Page setup, fonts, styles and the two layout helpers every section uses.
fn preamble_rules(out: &mut String, title: &str) {
    let _ = write!(
        out,
        r##"#set document(title: [{title}], date: none)
#set page(paper: "a4", margin: (x: 2cm, top: 2cm, bottom: 2.2cm), numbering: "1 / 1")
#set text(font: "{FONT_FAMILY}", size: 9.5pt, lang: "en")
#set par(leading: 0.6em, spacing: 1em)
#show heading: set block(above: 1.4em, below: 0.8em)
#show heading.where(level: 1): set text(size: 15pt)
#show heading.where(level: 2): set text(size: 11.5pt)
#set figure(numbering: none, gap: 0.7em)
#show figure: set block(above: 1.2em, below: 1.4em)
#show figure.where(kind: table): set figure.caption(position: top)
#show figure.where(kind: table): set block(breakable: true)
#show figure.where(kind: table): set align(start)
#show figure.caption: set text(size: 8.5pt)
#show figure.caption: set align(start)
#set table(stroke: 0.4pt + luma(170), inset: (x: 4pt, y: 3pt), fill: (_, y) => if y == 0 {{ luma(232) }})
#show table.cell.where(y: 0): strong
#set list(spacing: 0.8em)
#set enum(spacing: 0.8em)

// Lays out a table so that it fits the text width without any cell overflowing: `mins[i]` are the
// pieces of column i that cannot be broken (words, whole numbers), `nats[i]` its whole cells;
// `make` builds the table from a `columns` value. Like a browser's table layout: natural widths
// when they fit, else each column between its minimum and natural width, else the minimum widths
// with the text made smaller to match (the table still breaks across pages).
#let fit-table(mins, nats, make) = layout(size => {{
  let pad = 8.6pt // cell inset (4pt each side) and stroke
  let widest(col) = calc.max(0pt, ..col.map(c => measure(c).width))
  let minw = mins.map(col => widest(col) + pad)
  let natw = nats.map(col => widest(col) + pad)
  let smin = minw.sum(default: 0pt)
  let snat = natw.sum(default: 0pt)
  let avail = size.width
  if snat <= avail {{
    make(natw.len())
  }} else if smin < avail {{
    let t = (avail - smin) / (snat - smin)
    make(minw.zip(natw).map(((a, b)) => a + (b - a) * t))
  }} else {{
    let n = minw.len()
    let f = (avail - n * pad) / (smin - n * pad)
    set text(size: f * 1em)
    make(minw.map(w => (w - pad) * f + pad))
  }}
}})

// A visible placeholder for something that could not be shown.
#let missing(body) = block(width: 100%, inset: 8pt, stroke: 0.6pt + rgb("#b42318"), text(fill: rgb("#b42318"), body))

// A chart at the full text width, or at most 17 cm tall.
#let chart(img) = layout(size => {{
  let wide = {{ set image(width: size.width); img }}
  if measure(wide).height > 17cm {{ set image(height: 17cm); img }} else {{ wide }}
}})

"##
    );
}

/// The whole document: title block, preamble, contents, then one section per report.
/// `figure_files[i][j]` is where figure `j` of report `i` comes from; `broken` holds figures that
/// failed to render in an earlier attempt, with typst's message.
pub(crate) fn document(
    reports: &[Report],
    title: &str,
    preamble: &[String],
    figure_files: &[Vec<FigureFile>],
    broken: &HashMap<(usize, usize), String>,
) -> Markup {
    let mut out = String::new();
    let mut figures = Vec::new();
    let title_text = escape(title);
    preamble_rules(&mut out, &title_text);
    // Invisible: tells the compiler script how many pages the document has.
    out.push_str("#context [#metadata(counter(page).final().first()) <less-page-count>]\n");

    let _ = writeln!(
        out,
        "#align(center, block(above: 2cm, below: 1.2cm, text(size: 22pt, weight: \"bold\")[{title_text}]))\n"
    );
    for line in preamble {
        let p = paragraphs(line);
        if !p.is_empty() {
            let _ = writeln!(out, "{p}\n");
        }
    }
    out.push_str("#v(0.8cm)\n#outline(title: [Contents], depth: 1)\n\n");

    for (i, report) in reports.iter().enumerate() {
        section(&mut out, &mut figures, i, report, figure_files.get(i).map_or(&[][..], |v| v.as_slice()), broken);
    }
    Markup { text: out, figures }
}

fn section(
    out: &mut String,
    spans: &mut Vec<FigureSpan>,
    index: usize,
    report: &Report,
    files: &[FigureFile],
    broken: &HashMap<(usize, usize), String>,
) {
    let heading = if report.title.trim().is_empty() { &report.target } else { &report.title };
    let _ = writeln!(out, "#pagebreak(weak: true)\n= {}\n", escape(heading.trim()));
    let summary = paragraphs(&report.summary);
    if !summary.is_empty() {
        let _ = writeln!(out, "{summary}\n");
    }
    for table in &report.tables {
        write_table(out, &report.target, table);
    }
    if !report.claims.is_empty() {
        out.push_str("== Claims\n\n");
        for claim in &report.claims {
            write_claim(out, claim);
        }
        out.push('\n');
    }
    if !report.figures.is_empty() {
        out.push_str("== Figures\n\n");
        for (j, fig) in report.figures.iter().enumerate() {
            let caption = escape(fig.caption.trim());
            let file = files
                .get(j)
                .cloned()
                .unwrap_or_else(|| FigureFile::Missing(fig.svg.clone().unwrap_or_else(|| fig.png.clone())));
            match (file, broken.get(&(index, j))) {
                (FigureFile::Found(path), None) => {
                    out.push_str("#figure(chart(");
                    let start = out.len();
                    let _ = write!(out, "image({})", string_literal(&path));
                    spans.push(FigureSpan { range: start..out.len(), key: (index, j), path });
                    let _ = writeln!(out, "), caption: [{caption}])\n");
                }
                (FigureFile::Found(path), Some(message)) => {
                    let _ = writeln!(
                        out,
                        "#figure(missing[figure could not be rendered: {} ({})], caption: [{caption}])\n",
                        escape(&path),
                        escape(message)
                    );
                }
                (FigureFile::Missing(path), _) => {
                    let _ =
                        writeln!(out, "#figure(missing[figure missing: {}], caption: [{caption}])\n", escape(&path));
                }
            }
        }
    }
    if !report.notes.is_empty() {
        out.push_str("== Notes\n\n");
        for note in &report.notes {
            let _ = writeln!(out, "- {}", escape(note.trim()));
        }
        out.push('\n');
    }
    if !report.meta.is_empty() {
        out.push_str("== Meta\n\n");
        out.push_str("#text(size: 8pt, table(columns: (auto, 1fr), table.header([key], [value]),\n");
        for (k, v) in &report.meta {
            let _ = writeln!(out, "  [{}], [{}],", escape(k), escape(v));
        }
        out.push_str("))\n\n");
    }
}

fn write_claim(out: &mut String, claim: &Claim) {
    let colour = match claim.held {
        Some(true) => "rgb(\"#1a7f37\")",
        Some(false) => "rgb(\"#b42318\")",
        None => "luma(100)",
    };
    let verdict = claim.verdict();
    let _ = write!(out, "+ #text(fill: {colour}, strong[{verdict}]): {}", escape(claim.text.trim()));
    if claim.evidence.trim().is_empty() {
        out.push('\n');
    } else {
        let _ = writeln!(out, " \\ #text(size: 0.9em)[Evidence: {}]", escape(claim.evidence.trim()));
    }
}

fn write_table(out: &mut String, target: &str, table: &Table) {
    let name = escape(table.name.trim());
    let caption = escape(table.caption.trim());
    let caption = if caption.is_empty() { format!("#strong[{name}]") } else { format!("#strong[{name}.] {caption}") };
    if let Err(e) = table.validate() {
        eprintln!("warning: {target}: table `{}` is not shown: {e}", table.name);
        let _ = writeln!(
            out,
            "#figure(kind: table, caption: [{caption}], missing[table not shown: {}])\n",
            escape(&e.to_string())
        );
        return;
    }
    if table.columns.is_empty() {
        let _ = writeln!(out, "#figure(kind: table, caption: [{caption}], missing[table has no columns])\n");
        return;
    }
    let n = table.columns.len();
    let align: Vec<&str> = table
        .columns
        .iter()
        .map(|c| match c.values {
            Values::Str(_) => "left",
            Values::F64(_) => "right",
        })
        .collect();
    // What `fit-table` measures: per column, the unbreakable pieces and the whole cells.
    let mut mins: Vec<Vec<String>> = Vec::with_capacity(n);
    let mut nats: Vec<Vec<String>> = Vec::with_capacity(n);
    for col in &table.columns {
        let header = col.name.trim();
        let mut min: Vec<String> = header.split_whitespace().map(|w| format!("strong[{}]", escape(w))).collect();
        let mut nat = vec![format!("strong[{}]", escape(header))];
        for row in 0..table.n_rows() {
            let cell = cell_text(&col.values, row, col.decimals);
            match col.values {
                Values::Str(_) => min.extend(cell.split_whitespace().map(|w| format!("[{}]", escape(w)))),
                Values::F64(_) => min.push(format!("[{}]", escape(&cell))),
            }
            nat.push(format!("[{}]", escape(&cell)));
        }
        min.sort();
        min.dedup();
        nat.sort();
        nat.dedup();
        mins.push(min);
        nats.push(nat);
    }
    let array = |items: &[String]| format!("({},)", items.join(", "));
    let _ = writeln!(out, "#figure(kind: table, caption: [{caption}], text(size: {}, fit-table(", table_font_size(n));
    let _ = writeln!(out, "  ({},),", mins.iter().map(|c| array(c)).collect::<Vec<_>>().join(", "));
    let _ = writeln!(out, "  ({},),", nats.iter().map(|c| array(c)).collect::<Vec<_>>().join(", "));
    let _ = writeln!(out, "  cols => table(\n  columns: cols,\n  align: ({},),", align.join(", "));
    out.push_str("  table.header(");
    for (k, col) in table.columns.iter().enumerate() {
        if k > 0 {
            out.push_str(", ");
        }
        let _ = write!(out, "[{}]", escape(col.name.trim()));
    }
    out.push_str("),\n");
    for row in 0..table.n_rows() {
        out.push_str("  ");
        for col in &table.columns {
            let _ = write!(out, "[{}], ", escape(&cell_text(&col.values, row, col.decimals)));
        }
        out.push('\n');
    }
    out.push_str("))))\n\n");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Column, Table};
    use typst_syntax::{parse, SyntaxKind, SyntaxNode};

    /// Every node kind in the tree below `node`.
    fn kinds(node: &SyntaxNode, out: &mut Vec<SyntaxKind>) {
        out.push(node.kind());
        for child in node.children() {
            kinds(child, out);
        }
    }

    #[test]
    fn escape_prefixes_markup_characters() {
        assert_eq!(escape("plain text, 42%"), "plain text, 42%");
        assert_eq!(escape("a*b_c"), "a\\*b\\_c");
        assert_eq!(escape("#let x = $y$"), "\\#let x \\= \\$y\\$");
        assert_eq!(escape("[a] <b> @c ~d `e`"), "\\[a\\] \\<b\\> \\@c \\~d \\`e\\`");
        assert_eq!(escape("back\\slash"), "back\\\\slash");
        assert_eq!(escape("0.5 -> 1"), "0\\.5 \\-\\> 1");
        assert_eq!(escape("two\nlines\r\nhere"), "two lines  here");
        assert_eq!(escape("mIoU — 24.2 ±0.3 ünïcode"), "mIoU — 24\\.2 ±0\\.3 ünïcode");
        assert_eq!(escape(""), "");
    }

    #[test]
    fn escaped_text_parses_as_plain_text() {
        let nasty = [
            "= not a heading",
            "- not a list",
            "+ not an enum",
            "/ not: a term",
            "1. not numbered",
            "// not a comment",
            "/* not a comment */",
            "*not bold* _not emph_",
            "#panic(\"boom\")",
            "$x^2$",
            "`raw` ```block```",
            "<label> @ref",
            "https://example.com/x?y=1",
            "a -- b --- c ... d ~ e -? f -1",
            "'quoted' \"double\"",
            "trailing backslash \\",
            "\\u{41} \\ \\#",
            "line\n\n= heading after blank line",
            "[unbalanced ] ] [",
        ];
        for s in nasty {
            let escaped = escape(s);
            let tree = parse(&escaped);
            let mut found = Vec::new();
            kinds(&tree, &mut found);
            for kind in found {
                assert!(
                    matches!(kind, SyntaxKind::Markup | SyntaxKind::Text | SyntaxKind::Escape | SyntaxKind::Space),
                    "{s:?} escaped to {escaped:?} parses with a {kind:?} node"
                );
            }
            assert!(tree.errors_and_warnings().0.is_empty(), "{s:?}: {:?}", tree.errors_and_warnings());
        }
    }

    #[test]
    fn string_literal_round_trips_through_typst() {
        let lit = string_literal("figures/a \"b\"\\c\n.svg");
        assert_eq!(lit, "\"figures/a \\\"b\\\"\\\\c\\n.svg\"");
        let tree = typst_syntax::parse_code(&lit);
        assert!(tree.errors_and_warnings().0.is_empty(), "{:?}", tree.errors_and_warnings());
    }

    #[test]
    fn numbers_are_formatted_like_markdown() {
        let table =
            Table::new("t", "", vec![Column::f64("x", [Some(1.23456), None, Some(-0.0001), Some(-2.5), Some(7.0)], 2)])
                .unwrap();
        // As less-report's markdown writes them.
        let want = ["1.23", "—", "0.00", "-2.50", "7.00"];
        for (row, w) in want.iter().enumerate() {
            assert_eq!(cell_text(&table.columns[0].values, row, 2), *w);
        }
        assert_eq!(cell_text(&table.columns[0].values, 1, 2), "—");
        assert_eq!(fmt_fixed(-0.0001, 2), "0.00");
        assert_eq!(fmt_fixed(2.5001, 0), "3");
        // Out of range rows never panic.
        assert_eq!(cell_text(&table.columns[0].values, 99, 2), "—");
    }
}

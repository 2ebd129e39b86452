//! The paper's numbers in the experiment files are copies of `paper/tables.toml` (and the official
//! SemanticKITTI shares of `paper/semantickitti-facts.toml`): every copy is checked against them here, so a
//! typo in a `paper_miou` or a `[paper]` array fails the tests instead of reaching a report. And nothing the
//! repository ships points to a file outside it.

use std::path::{Path, PathBuf};

use toml::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn load(path: &Path) -> toml::Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse().unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The sections of `paper/tables.toml` a target's numbers come from.
fn sections(target: &str) -> &'static [&'static str] {
    match target {
        "table1" => &["table1"],
        "fig2" => &["fig2"],
        "table2" => &["table2"],
        "table3" => &["table3", "tableS1"],
        "table4" => &["table4"],
        "table5" => &["table5"],
        "table6" => &["table6"],
        "table7" => &["table7", "tableS4"],
        "tableS2" => &["tableS2"],
        "tableS3" => &["tableS3"],
        "noise" => &["noise"],
        // The clicks curve is beyond the paper; its claims quote Table 6's ranking.
        "clicks" => &["table6"],
        _ => &[],
    }
}

fn number(v: &Value) -> Option<f64> {
    match v {
        Value::Float(f) => Some(*f),
        Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// Every number under `v`, depth first.
fn numbers(v: &Value, out: &mut Vec<f64>) {
    match v {
        Value::Array(a) => a.iter().for_each(|x| numbers(x, out)),
        Value::Table(t) => t.values().for_each(|x| numbers(x, out)),
        other => out.extend(number(other)),
    }
}

/// Every array of numbers under `v`.
fn arrays(v: &Value, out: &mut Vec<Vec<f64>>) {
    match v {
        Value::Array(a) => {
            let nums: Vec<f64> = a.iter().filter_map(number).collect();
            if !a.is_empty() && nums.len() == a.len() {
                out.push(nums);
            }
            a.iter().for_each(|x| arrays(x, out));
        }
        Value::Table(t) => t.values().for_each(|x| arrays(x, out)),
        _ => {}
    }
}

/// Every table with a `method` key (the literature rows) under `v`.
fn method_rows<'a>(v: &'a Value, out: &mut Vec<&'a toml::Table>) {
    match v {
        Value::Array(a) => a.iter().for_each(|x| method_rows(x, out)),
        Value::Table(t) => {
            if t.contains_key("method") {
                out.push(t);
            }
            t.values().for_each(|x| method_rows(x, out));
        }
        _ => {}
    }
}

/// The figures a claim quotes in its `paper` text ("Table 4: 59.3 -> 61.6", "mIoU from 48.1% to 59.3%"):
/// every number but one that names a section, table or figure ("Sec. 4.3", "Table 4").
fn quoted_figures(text: &str) -> Vec<f64> {
    let mut out = Vec::new();
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit() {
            let start = i;
            while i < b.len()
                && (b[i].is_ascii_digit() || (b[i] == b'.' && i + 1 < b.len() && b[i + 1].is_ascii_digit()))
            {
                i += 1;
            }
            let before = text[..start].trim_end();
            let names_a_part =
                ["Sec.", "Section", "Table", "Tables", "Fig.", "Figure", "S."].iter().any(|w| before.ends_with(w));
            // Digits inside a word ("Cylinder3D", "S3Net") are part of a name.
            let in_word = start > 0 && b[start - 1].is_ascii_alphabetic() || i < b.len() && b[i].is_ascii_alphabetic();
            if !names_a_part && !in_word {
                if let Ok(x) = text[start..i].parse::<f64>() {
                    out.push(x);
                }
            }
        } else {
            i += 1;
        }
    }
    out
}

fn same(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

fn same_numbers(a: Option<&Value>, b: Option<&Value>) -> bool {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    a.into_iter().for_each(|v| numbers(v, &mut x));
    b.into_iter().for_each(|v| numbers(v, &mut y));
    x.len() == y.len() && x.iter().zip(&y).all(|(p, q)| same(*p, *q))
}

/// What is wrong with the paper numbers of one experiment file, against the reference sections.
fn problems(file: &Path, exp: &toml::Table, tables: &toml::Table, facts: &toml::Table) -> (usize, Vec<String>) {
    let target = exp.get("target").and_then(Value::as_str).unwrap_or("");
    let name = file.file_name().unwrap().to_string_lossy().to_string();
    let mut copies: Vec<(String, Value)> = Vec::new();
    for row in exp.get("rows").and_then(Value::as_array).into_iter().flatten() {
        for (k, v) in row.as_table().into_iter().flatten() {
            if k.starts_with("paper_") && k != "paper_ref" {
                let row_name = row.get("name").and_then(Value::as_str).unwrap_or("?");
                copies.push((format!("row `{row_name}`: {k}"), v.clone()));
            }
        }
    }
    let mut paper = exp.get("paper").and_then(Value::as_table).cloned().unwrap_or_default();
    let mut bad = Vec::new();
    let mut checked = 0;
    // The official point shares are keyed by class: each must be the facts file's.
    if let Some(shares) = paper.remove("semantickitti_point_share") {
        let official = facts.get("point_share").and_then(Value::as_table).expect("facts: [point_share]");
        for (class, v) in shares.as_table().into_iter().flatten() {
            if !same_numbers(Some(v), official.get(class)) {
                bad.push(format!(
                    "{name}: [paper.semantickitti_point_share] {class} = {v}, facts file: {:?}",
                    official.get(class)
                ));
            }
            checked += 1;
        }
    }
    // Literature rows: the row of the same method and annotation, with the same mIoU and per-class IoU.
    let refs: Vec<&Value> = sections(target).iter().filter_map(|s| tables.get(*s)).collect();
    let mut ref_rows = Vec::new();
    refs.iter().for_each(|v| method_rows(v, &mut ref_rows));
    for key in ["literature", "literature_per_class"] {
        for row in paper.remove(key).as_ref().and_then(Value::as_array).into_iter().flatten() {
            let (m, a) = (row.get("method"), row.get("annotation"));
            let found = ref_rows.iter().any(|r| {
                r.get("method") == m
                    && r.get("annotation") == a
                    && same_numbers(r.get("miou"), row.get("miou"))
                    && (row.get("iou").is_none() || same_numbers(r.get("iou"), row.get("iou")))
            });
            if !found {
                bad.push(format!(
                    "{name}: [paper] {key}: no row of {:?} in paper/tables.toml matches {row}",
                    sections(target)
                ));
            }
            checked += 1;
        }
    }
    copies.extend(paper.into_iter().map(|(k, v)| (format!("[paper] {k}"), v)));
    // A claim's quoted statement: every figure in it, but the numbers of sections, tables and figures.
    for c in exp.get("claims").and_then(Value::as_array).into_iter().flatten() {
        let Some(text) = c.get("paper").and_then(Value::as_str) else { continue };
        let figures = quoted_figures(text);
        if !figures.is_empty() {
            let claim = c.get("text").and_then(Value::as_str).unwrap_or("?");
            copies.push((
                format!("claim `{claim}`: paper"),
                Value::Array(figures.into_iter().map(Value::Float).collect()),
            ));
        }
    }
    let mut pool = Vec::new();
    let mut pool_arrays = Vec::new();
    for v in &refs {
        numbers(v, &mut pool);
        arrays(v, &mut pool_arrays);
    }
    for (what, v) in &copies {
        let mut nums = Vec::new();
        numbers(v, &mut nums);
        if nums.is_empty() {
            continue; // names and words: nothing to compare
        }
        checked += 1;
        for x in nums.iter().filter(|x| !x.is_nan()) {
            if !pool.iter().any(|p| same(*p, *x)) {
                bad.push(format!("{name}: {what}: {x} is in none of {:?} of paper/tables.toml", sections(target)));
            }
        }
        // A whole row of figures (a table's column or a per-class row) must be one of the reference's, in order.
        let mut own = Vec::new();
        arrays(v, &mut own);
        for a in own.iter().filter(|a| a.len() >= 7 && a.iter().all(|x| !x.is_nan())) {
            if !pool_arrays.iter().any(|p| p.len() == a.len() && p.iter().zip(a).all(|(x, y)| same(*x, *y))) {
                bad.push(format!(
                    "{name}: {what}: the array {a:?} is not one of {:?} of paper/tables.toml",
                    sections(target)
                ));
            }
        }
    }
    (checked, bad)
}

#[test]
fn every_paper_number_in_the_experiment_files_is_the_papers() {
    let root = root();
    let tables = load(&root.join("paper/tables.toml"));
    let facts = load(&root.join("paper/semantickitti-facts.toml"));
    let mut files = Vec::new();
    for dir in ["experiments", "ablations"] {
        for e in std::fs::read_dir(root.join(dir)).unwrap() {
            let p = e.unwrap().path();
            let scratch = p.file_name().unwrap().to_string_lossy().starts_with("zz-");
            if p.extension().is_some_and(|x| x == "toml") && !scratch {
                files.push(p);
            }
        }
    }
    files.sort();
    let (mut checked, mut bad) = (0, Vec::new());
    let mut with_numbers = 0;
    for f in &files {
        let (n, b) = problems(f, &load(f), &tables, &facts);
        checked += n;
        with_numbers += (n > 0) as usize;
        bad.extend(b);
    }
    assert!(bad.is_empty(), "paper numbers that differ from paper/:\n{}", bad.join("\n"));
    // Twelve shipped files carry the paper's numbers (table1-7, S2, S3, fig2, noise, table4's ablation and
    // more): a walk that found none would prove nothing.
    assert!(with_numbers >= 12 && checked >= 60, "{with_numbers} files, {checked} copies checked");
}

#[test]
fn a_wrong_copy_is_caught() {
    let root = root();
    let tables = load(&root.join("paper/tables.toml"));
    let facts = load(&root.join("paper/semantickitti-facts.toml"));
    // The problems found in a shipped file with one edit made to it (none for an edit that is no change).
    let problems_after = |name: &str, from: &str, to: &str| -> Vec<String> {
        let file = root.join("experiments").join(name);
        let shipped = std::fs::read_to_string(&file).unwrap();
        let edited = shipped.replacen(from, to, 1);
        assert!(from == to || edited != shipped, "{name}: `{from}` not found");
        problems(&file, &edited.parse().unwrap(), &tables, &facts).1
    };
    assert_eq!(problems_after("table7.toml", "", ""), Vec::<String>::new());
    assert_eq!(
        quoted_figures("Sec. 4.3: \"from 48.1% to 59.3%\" (Table 4: 63.5 against 61.6, Cylinder3D)"),
        vec![48.1, 59.3, 63.5, 61.6]
    );
    let table4 = root.join("ablations/table4.toml");
    let shipped = std::fs::read_to_string(&table4).unwrap();
    let edited = shipped.replacen("paper = \"Table 4: 59.3 -> 61.6\"", "paper = \"Table 4: 59.3 -> 61.9\"", 1);
    assert_ne!(edited, shipped);
    let bad = problems(&table4, &edited.parse().unwrap(), &tables, &facts).1;
    assert!(
        bad.iter().any(|b| b.contains("claim `weak labels add to sparse labels`") && b.contains("61.9")),
        "{bad:?}"
    );
    // A typo'd mIoU, a per-class row with two figures swapped, a literature row with a wrong figure, a
    // point share off by ten.
    for (name, from, to, says) in [
        ("table7.toml", "paper_miou = 66.8", "paper_miou = 68.6", "68.6 is in none"),
        ("table7.toml", "iou_after = [97, 50, 73", "iou_after = [97, 73, 50", "is not one of"),
        (
            "table2.toml",
            "method = \"PolarNet\", annotation = \"100%\", miou = 53.6",
            "method = \"PolarNet\", annotation = \"100%\", miou = 57.0",
            "literature",
        ),
        ("table1.toml", "bicycle = 0.000166095", "bicycle = 0.00166095", "point_share] bicycle"),
    ] {
        let bad = problems_after(name, from, to);
        assert!(bad.iter().any(|b| b.contains(says)), "{name}: {to}: {bad:?}");
    }
}

/// Files the repository ships (sources, experiment files, documents, generated reports) name no path outside
/// it: a clone has no `../shared`.
#[test]
fn nothing_points_outside_the_repository() {
    let root = root();
    let mut stack = vec![root.clone()];
    let mut bad = Vec::new();
    let mut seen = 0;
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if p.is_dir() {
                // Build output, caches, git, and the run folders (configs and metrics, no prose).
                if !name.starts_with('.') && !["target", "runs"].contains(&name.as_str()) {
                    stack.push(p);
                }
                continue;
            }
            let ext = p.extension().map(|x| x.to_string_lossy().to_string()).unwrap_or_default();
            if !["rs", "toml", "md", "py", "sh", "typ"].contains(&ext.as_str()) || name.starts_with("zz") {
                continue;
            }
            seen += 1;
            let text = std::fs::read_to_string(&p).unwrap_or_default();
            for (i, line) in text.lines().enumerate() {
                // Written split so that this file does not match itself.
                if line.contains(concat!("shared", "/paper")) || line.contains(concat!("shared", "/notes")) {
                    bad.push(format!("{}:{}: {}", p.strip_prefix(&root).unwrap().display(), i + 1, line.trim()));
                }
            }
        }
    }
    assert!(seen > 100, "only {seen} files walked");
    assert!(bad.is_empty(), "paths outside the repository:\n{}", bad.join("\n"));
}

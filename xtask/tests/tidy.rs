//! Style the compiler does not enforce, checked over every Rust source of the workspace: each file opens
//! with its module doc (what it is for, and the paper section where it has one), and no comment names an
//! issue or a working session (comments say why the code is so, not when or for whom it changed).

use std::path::{Path, PathBuf};

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn workspace_sources() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut out = Vec::new();
    // Every workspace member, read from the workspace manifest, so a new crate is covered without a change here.
    let manifest: toml::Value = toml::from_str(&std::fs::read_to_string(root.join("Cargo.toml")).unwrap()).unwrap();
    let members: Vec<&str> =
        manifest["workspace"]["members"].as_array().unwrap().iter().map(|m| m.as_str().unwrap()).collect();
    assert!(members.contains(&"less-core") && members.len() >= 4, "{members:?}");
    for krate in members {
        for sub in ["src", "tests", "benches"] {
            let d = root.join(krate).join(sub);
            if d.is_dir() {
                sources(&d, &mut out);
            }
        }
    }
    out.sort();
    out
}

/// The comment of a line of Rust (`//`, `///` or `//!` to the end of the line), ignoring `//` inside a
/// string literal such as a URL.
fn comment(line: &str) -> Option<&str> {
    let mut in_str = false;
    let b = line.as_bytes();
    let mut i = 0;
    while i + 1 < b.len() {
        match b[i] {
            b'\\' if in_str => i += 1,
            b'"' => in_str = !in_str,
            b'/' if !in_str && b[i + 1] == b'/' => return Some(&line[i..]),
            _ => {}
        }
        i += 1;
    }
    None
}

/// Whether `text` names an issue or a session by number ("issue 16", "session 4", "Issue #3").
fn names_work_item(text: &str) -> bool {
    let lower = text.to_lowercase();
    ["issue", "session"].iter().any(|w| {
        lower.match_indices(w).any(|(i, _)| {
            let rest = lower[i + w.len()..].trim_start_matches('s').trim_start();
            let rest = rest.strip_prefix('#').unwrap_or(rest);
            rest.chars().next().is_some_and(|c| c.is_ascii_digit())
        })
    })
}

#[test]
fn every_source_opens_with_its_module_doc_and_no_comment_names_an_issue_or_session() {
    let files = workspace_sources();
    assert!(files.len() > 40, "found only {} sources", files.len());
    let mut problems = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        if !text.starts_with("//!") {
            problems.push(format!("{}: no module doc (`//!`) on its first line", f.display()));
        }
        // This file's own examples are the pattern it looks for.
        if f.ends_with("tests/tidy.rs") {
            continue;
        }
        for (n, line) in text.lines().enumerate() {
            if comment(line).is_some_and(names_work_item) {
                problems.push(format!(
                    "{}:{}: a comment names an issue or a session: {}",
                    f.display(),
                    n + 1,
                    line.trim()
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// Every experiment file (`experiments/`, `ablations/`; the shared `_base_` settings aside) names the target it
/// declares: a file without one is never run by `reproduce`, and its runs would land in no report.
#[test]
fn every_experiment_file_names_its_target() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    for dir in ["experiments", "ablations"] {
        for e in std::fs::read_dir(root.join(dir)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                files.push(p);
            }
        }
    }
    assert!(files.len() >= 15, "found only {} experiment files", files.len());
    let problems: Vec<String> = files
        .iter()
        .filter_map(|f| {
            let table: toml::Table =
                std::fs::read_to_string(f).unwrap().parse().unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            match table.get("target") {
                Some(toml::Value::String(t)) if !t.is_empty() => None,
                _ => Some(format!("{}: no `target = \"...\"`", f.display())),
            }
        })
        .collect();
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_checks_find_what_they_look_for() {
    assert_eq!(comment("let u = \"http://x\"; // why"), Some("// why"));
    assert_eq!(comment("let u = \"a // b\";"), None);
    assert!(names_work_item("// fixed in session 4"));
    assert!(names_work_item("/// see issues #12"));
    assert!(names_work_item("// Issue 3: ..."));
    assert!(!names_work_item("// the issue is the ground plane"));
    assert!(!names_work_item("// a session lasts hours"));
}

/// The workspace is in its one formatting (`rustfmt.toml`): `cargo fmt --all --check` finds nothing to change.
/// Where the toolchain has no rustfmt the test says so and passes; CI's toolchain has it.
#[test]
fn the_workspace_is_formatted_as_rustfmt_toml_says() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let o =
        std::process::Command::new(cargo).args(["fmt", "--all", "--", "--check"]).current_dir(&root).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() && err.contains("not installed") {
        eprintln!("SKIPPED: no rustfmt in this toolchain ({err})");
        return;
    }
    let files: Vec<&str> =
        std::str::from_utf8(&o.stdout).unwrap().lines().filter(|l| l.starts_with("Diff in")).collect();
    assert!(o.status.success(), "not formatted (run `cargo fmt --all`):\n{}\n{err}", files.join("\n"));
}

//! The front page of a report folder: `OUT/README.md` (every target's report with its claims, whether each
//! held, and the run's profile, seeds, commit and wall time) and `OUT/report.pdf`, laid out by typst
//! (`less_report::pdf`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use less_report::Report;

use crate::ctx::{workspace_root, Ctx};

use less_report::ORDER;

/// The reports of `dir` in paper order.
fn reports(dir: &Path) -> Vec<Report> {
    ORDER.iter().filter_map(|t| Report::read_json(&dir.join(format!("{t}.json"))).ok()).collect()
}

/// Record in `OUT/<target>.json` (and its markdown) the run folders the target was rendered from, each with
/// the SHA-256 of its metrics (meta keys `source: runs/<key>`), so that a test can tell when a committed
/// table no longer matches its runs. Targets that wrote no report of that name are left alone.
pub fn stamp_sources(out: &Path, target: &str, used: &[PathBuf]) -> Result<()> {
    let path = out.join(format!("{target}.json"));
    if !path.is_file() {
        return Ok(());
    }
    let mut report = Report::read_json(&path)?;
    report.meta.retain(|k, _| !k.starts_with("source: "));
    for dir in used {
        let key = dir.file_name().and_then(|s| s.to_str()).unwrap_or_default();
        let digest = less_core::runs::metrics_digest(dir)?;
        report.meta.insert(format!("source: runs/{key}"), digest[..16].to_string());
    }
    report.write(out)?;
    Ok(())
}

/// Seconds the run folders a report was rendered from took (`timings.json`), when it names any.
fn run_seconds(out: &Path, target: &str) -> Option<f64> {
    let report = Report::read_json(&out.join(format!("{target}.json"))).ok()?;
    let secs: Vec<f64> = report
        .meta
        .keys()
        .filter_map(|k| k.strip_prefix("source: "))
        .filter_map(|run| {
            let text = std::fs::read_to_string(out.join(run).join("timings.json")).ok()?;
            serde_json::from_str::<serde_json::Value>(&text).ok()?.get("wall_s")?.as_f64()
        })
        .collect();
    (!secs.is_empty()).then(|| secs.iter().sum())
}

/// The benchmark editions a report's data came from, as its meta names them ("benchmark edition N"), in
/// order; the previous edition marked.
fn editions(r: &Report) -> String {
    let mut found: Vec<u32> = r
        .meta
        .values()
        .filter_map(|v| v.split("benchmark edition ").nth(1))
        .filter_map(|rest| rest.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok())
        .collect();
    found.sort_unstable();
    found.dedup();
    found
        .iter()
        .map(|e| if *e == less_core::sim::SIM_VERSION { e.to_string() } else { format!("{e} (previous)") })
        .collect::<Vec<_>>()
        .join(", ")
}

/// How many of `claims` got each verdict, the empty ones left out: "2 held, 1 no clear effect".
fn verdict_counts(claims: &[less_report::Claim]) -> String {
    let counts: Vec<String> = ["held", "did not hold", "no clear effect", "not checked"]
        .iter()
        .filter_map(|v| match claims.iter().filter(|c| c.verdict() == *v).count() {
            0 => None,
            n => Some(format!("{n} {v}")),
        })
        .collect();
    if counts.is_empty() {
        "none".into()
    } else {
        counts.join(", ")
    }
}

/// The lines every front page starts with.
pub fn preamble(ctx: &Ctx, wall: &[(String, f64)]) -> Vec<String> {
    let total: f64 = wall.iter().map(|(_, s)| s).sum();
    vec![
        format!(
            "Profile: {}. Each training target trains its rows over the seeds its experiment file sets (`seeds`; one on the quick profile unless `--seeds` asks), and decides a claim about them only over three or more; the seeds column says what each report rests on.",
            ctx.profile.name()
        ),
        format!("Commit: {}.", crate::data::commit()),
        format!(
            "Wall time of this invocation: {:.1} min ({}); finished runs found in {} were reused, not re-measured.",
            total / 60.0,
            wall.iter().map(|(t, s)| format!("{t} {s:.0} s")).collect::<Vec<_>>().join(", "),
            ctx.out.join("runs").display()
        ),
        format!(
            "Wall time of the runs behind each target (the `timings.json` of its sources, summed; a run shared by targets counts for each): {}.",
            ORDER
                .iter()
                .filter_map(|t| run_seconds(&ctx.out, t).map(|s| format!("{t} {:.0} min", s / 60.0)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        "Every table puts our numbers beside the paper's; our data is the synthetic SemanticKITTI-like and nuScenes-like benchmark unless a real root was given, so the two are compared in kind (which setting wins, by how much), not number for number.".into(),
    ]
}

/// `OUT/README.md`: one entry per report with its claims.
pub fn write_markdown(ctx: &Ctx, wall: &[(String, f64)]) -> Result<PathBuf> {
    let mut s = String::from("# less: reproduction report\n\n");
    for line in preamble(ctx, wall) {
        s.push_str(&format!("{line}\n\n"));
    }
    s.push_str("The same content as one document: [report.pdf](report.pdf).\n\n");
    let rs = reports(&ctx.out);
    // Tables S1 and S4 show Tables 3 and 7's rows and claims again: a claim is counted once, by its text.
    let mut seen = std::collections::BTreeSet::new();
    let distinct: Vec<&less_report::Claim> =
        rs.iter().flat_map(|r| &r.claims).filter(|c| seen.insert(c.text.as_str())).collect();
    let count = |v: &str| distinct.iter().filter(|c| c.verdict() == v).count();
    let unclear = match count("no clear effect") {
        0 => String::new(),
        n => format!(", {n} showed no clear effect over their seeds"),
    };
    s.push_str(&format!(
        "**Claims of the paper checked here** (each counted once where two reports show it): {} held, {} did not hold{unclear}, {} could not be checked.\n\n",
        count("held"),
        count("did not hold"),
        count("not checked")
    ));
    let earlier: Vec<String> = less_core::sim::EDITIONS
        .iter()
        .filter(|e| **e != less_core::sim::SIM_VERSION)
        .map(|e| format!("{e} ({})", less_core::sim::edition_summary(*e)))
        .collect();
    s.push_str(&format!(
        "The benchmark column names the synthetic benchmark's edition each target was run on: the current one is {}; a target marked previous was run on an earlier edition, {}, and is re-run on the current edition with the work that follows.\n\n",
        less_core::sim::SIM_VERSION,
        earlier.join("; "),
    ));
    s.push_str("| target | report | benchmark | seeds | claims |\n|---|---|---|---|---|\n");
    for r in &rs {
        // A seeded report's seeds, up to any note on those left out; none for a target that trains nothing.
        let seeds = r.meta.get("seeds").map_or("-", |v| v.split(';').next().unwrap_or(v));
        s.push_str(&format!(
            "| `{}` | [{}]({}.md) | {} | {seeds} | {} |\n",
            r.target,
            r.title.replace('|', "\\|"),
            r.target,
            editions(r),
            verdict_counts(&r.claims)
        ));
    }
    for r in &rs {
        if r.claims.is_empty() {
            continue;
        }
        s.push_str(&format!("\n## {}\n\n", r.title));
        for c in &r.claims {
            let verdict = c.verdict();
            s.push_str(&format!("- **{verdict}**: {} ({})\n", c.text, c.evidence));
        }
    }
    let path = ctx.out.join("README.md");
    let tmp = less_core::runs::temp_path(&path);
    std::fs::write(&tmp, s).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path)?;
    Ok(path)
}

/// `OUT/report.pdf`. typst comes from PyPI into `.cache/typst-<version>/` of the workspace on first use.
pub fn write_pdf(ctx: &Ctx, wall: &[(String, f64)]) -> Result<PathBuf> {
    let out = ctx.out.join("report.pdf");
    let cache = workspace_root().join(".cache");
    let typst = less_report::pdf::Typst::install(&cache).with_context(|| {
        format!(
            "report.pdf was not written (`--no-pdf` skips it); the markdown reports in {} are complete",
            ctx.out.display()
        )
    })?;
    let title = "less: reproduction of LESS (ECCV 2022)";
    let r = less_report::pdf::render(&typst, &ctx.out, &out, title, &preamble(ctx, wall)).with_context(|| {
        format!("report.pdf was not written; the markdown reports in {} are complete", ctx.out.display())
    })?;
    eprintln!("report.pdf: {} sections, {} pages, {} bytes", r.sections, r.pages, r.bytes);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(meta: &[(&str, &str)]) -> Report {
        Report {
            target: "t".into(),
            title: "t".into(),
            summary: String::new(),
            tables: vec![],
            claims: vec![],
            figures: vec![],
            notes: vec![],
            meta: meta.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
        }
    }

    #[test]
    fn the_front_page_names_each_reports_benchmark_editions() {
        let current = less_core::sim::SIM_VERSION;
        let legacy = less_core::sim::LEGACY_EDITION;
        let r = report(&[
            ("dataset: a", &format!("A (synthetic:x), benchmark edition {current}")),
            ("dataset: b", &format!("B (synthetic:y), benchmark edition {legacy}: the previous benchmark")),
            ("data: c", &format!("C, benchmark edition {current}; 10 + 1 sequences")),
        ]);
        assert_eq!(editions(&r), format!("{legacy} (previous), {current}"));
        // Real data names no edition.
        assert_eq!(editions(&report(&[("dataset", "SemanticKITTI (disk:/data)")])), "");
    }
}

//! The committed reports match the runs they were rendered from: every report in `reports/` names its run
//! folders with the SHA-256 of their metrics (written by `cargo xtask reproduce`), those runs are committed
//! with the same metrics, and the markdown and CSV files are exactly what the report's JSON renders to. A
//! re-run whose metrics changed, a hand edit, or a stale markdown file fails here.

use std::path::Path;

use less_report::Report;

#[test]
fn committed_tables_match_their_runs() {
    let reports = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().join("reports");
    let mut checked = 0;
    for entry in std::fs::read_dir(&reports).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("json") {
            continue;
        }
        let Ok(report) = Report::read_json(&path) else { continue };
        let t = &report.target;
        let sources: Vec<(&String, &String)> = report.meta.iter().filter(|(k, _)| k.starts_with("source: ")).collect();
        // A report of a target none of whose runs is stored yet (`reproduce --stored`) rests on no run, and so
        // may decide nothing.
        let decides = report.claims.iter().any(|c| c.verdict() != "not checked");
        assert!(
            !sources.is_empty() || !decides,
            "{t}: no run sources recorded; re-render it with `cargo xtask reproduce {t}`"
        );
        for (k, digest) in sources {
            let dir = reports.join(k.trim_start_matches("source: "));
            let now = less_core::runs::metrics_digest(&dir).unwrap_or_else(|e| panic!("{t}: {e}"));
            assert_eq!(&now[..16], digest.as_str(), "{t}: {} changed since the report was rendered", dir.display());
        }
        // The files beside the JSON are its rendering.
        let tmp = tempfile::tempdir().unwrap();
        report.write(tmp.path()).unwrap();
        let md = std::fs::read_to_string(reports.join(format!("{t}.md"))).unwrap();
        assert_eq!(md, report.to_markdown(), "{t}.md differs from what {t}.json renders to");
        for f in std::fs::read_dir(tmp.path()).unwrap() {
            let f = f.unwrap().path();
            if f.extension().and_then(|e| e.to_str()) == Some("csv") {
                let name = f.file_name().unwrap();
                let committed =
                    std::fs::read(reports.join(name)).unwrap_or_else(|_| panic!("{t}: {name:?} is not committed"));
                assert_eq!(
                    committed,
                    std::fs::read(&f).unwrap(),
                    "{t}: {name:?} differs from what {t}.json renders to"
                );
            }
        }
        checked += 1;
    }
    assert!(checked >= 10, "only {checked} reports found in {}", reports.display());
}

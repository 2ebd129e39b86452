//! The files this crate writes, read back the way their consumers read them.

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::time::Instant;

use less_report::{
    bar_chart, bev_image, legend_image, line_chart, BarChart, Claim, Column, Figure, LineChart, Report, ReportError,
    Table, Values, BAR_CHART_SIZE,
};
use polars::prelude::{CsvReadOptions, ParquetReader, SerReader};

fn per_class() -> Table {
    Table::new(
        "per-class",
        "Per-class IoU (%) on the validation split.",
        vec![
            Column::str("class", ["car", "bicycle", "road"]),
            Column::f64("iou", [Some(91.234), None, Some(-0.001)], 2),
            Column::f64("points", [Some(1.0e6), Some(12.0), Some(3.5)], 0),
        ],
    )
    .unwrap()
}

fn report() -> Report {
    let summary = Table::new(
        "summary",
        "Mean IoU by labelling budget.",
        vec![Column::str("budget", ["0.1%", "1%"]), Column::f64("miou", [Some(61.0), Some(66.04)], 1)],
    )
    .unwrap();
    Report {
        target: "table1".into(),
        title: "Table 1: SemanticKITTI".into(),
        summary: "Reproduces the | main table.".into(),
        tables: vec![per_class(), summary],
        claims: vec![
            Claim {
                text: "LESS beats ContrastiveSceneContext".into(),
                held: Some(true),
                evidence: "66.0 vs 63.0".into(),
                seeds: None,
            },
            Claim {
                text: "0.1% is within 5 points of full".into(),
                held: Some(false),
                evidence: "gap 8.2".into(),
                seeds: None,
            },
            Claim { text: "runs in 2 h".into(), held: None, evidence: String::new(), seeds: None },
            Claim {
                text: "weak labels add".into(),
                held: None,
                evidence: "+0.40 points, 95% interval -1.10 to +1.90, n = 3".into(),
                seeds: Some(3),
            },
        ],
        figures: vec![Figure { caption: "IoU per class".into(), png: "iou.png".into(), svg: Some("iou.svg".into()) }],
        notes: vec!["Synthetic data; numbers are not comparable to the paper.".into()],
        meta: BTreeMap::from([("commit".to_string(), "abc123".to_string()), ("seed".to_string(), "7".to_string())]),
    }
}

#[test]
fn markdown_has_header_fixed_decimals_and_dash_for_missing() {
    let dir = tempfile::tempdir().unwrap();
    let written = report().write(dir.path()).unwrap();
    let names: Vec<_> = written.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(
        names,
        ["table1.md", "table1.csv", "table1.parquet", "table1-summary.csv", "table1-summary.parquet", "table1.json"]
    );

    let md = fs::read_to_string(dir.path().join("table1.md")).unwrap();
    assert!(md.starts_with("# Table 1: SemanticKITTI\n"), "{md}");
    assert!(md.contains("| class | iou | points |\n| :--- | ---: | ---: |\n"), "{md}");
    assert!(md.contains("| car | 91.23 | 1000000 |"), "{md}");
    assert!(md.contains("| bicycle | — | 12 |"), "{md}");
    // Rounds to zero: shown without a sign.
    assert!(md.contains("| road | 0.00 | 4 |"), "{md}");
    assert!(md.contains("| 1% | 66.0 |"), "{md}");
    assert!(md.contains("## Claims"));
    assert!(md.contains("1. **held**: LESS beats ContrastiveSceneContext"));
    assert!(md.contains("Evidence: 66.0 vs 63.0"));
    assert!(md.contains("2. **did not hold**"));
    assert!(md.contains("3. **not checked**"));
    // A comparison over seeds whose interval straddles the paper's threshold.
    assert!(md.contains("4. **no clear effect**: weak labels add"), "{md}");
    assert!(md.contains("![IoU per class](iou.png)"));
    assert!(md.contains("| seed | 7 |"));
    assert!(md.contains("- Synthetic data"));
    if let Ok(keep) = std::env::var("LESS_REPORT_KEEP") {
        for p in &written {
            fs::copy(p, Path::new(&keep).join(p.file_name().unwrap())).unwrap();
        }
    }
    // No temporary files left behind.
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 6);
}

#[test]
fn csv_round_trips_through_polars() {
    let dir = tempfile::tempdir().unwrap();
    report().write(dir.path()).unwrap();
    let df = CsvReadOptions::default()
        .with_has_header(true)
        .try_into_reader_with_file_path(Some(dir.path().join("table1.csv")))
        .unwrap()
        .finish()
        .unwrap();
    assert_eq!(df.shape(), (3, 3));
    let class: Vec<_> = df.column("class").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect();
    assert_eq!(class, ["car", "bicycle", "road"]);
    let iou: Vec<_> = df.column("iou").unwrap().f64().unwrap().iter().collect();
    assert_eq!(iou, [Some(91.234), None, Some(-0.001)]);
    let points: Vec<_> = df.column("points").unwrap().f64().unwrap().iter().collect();
    assert_eq!(points, [Some(1.0e6), Some(12.0), Some(3.5)]);

    // The DataFrame the CSV was written from equals the one read back.
    assert!(per_class().to_dataframe().unwrap().equals_missing(&df));
    // And so does the Parquet copy.
    let file = fs::File::open(dir.path().join("table1.parquet")).unwrap();
    let pq = ParquetReader::new(file).finish().unwrap();
    assert!(per_class().to_dataframe().unwrap().equals_missing(&pq));
}

#[test]
fn json_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let original = report();
    original.write(dir.path()).unwrap();
    let back = Report::read_json(&dir.path().join("table1.json")).unwrap();
    assert_eq!(back, original);
    let text = fs::read_to_string(dir.path().join("table1.json")).unwrap();
    assert!(text.contains("null"), "None is written as null");
}

#[test]
fn mismatched_columns_are_refused_before_writing() {
    let bad = Table {
        name: "bad".into(),
        caption: String::new(),
        columns: vec![Column::str("a", ["x", "y"]), Column::f64("b", [Some(1.0)], 1)],
    };
    let err = bad.validate().unwrap_err();
    assert!(matches!(err, ReportError::InvalidTable { .. }));
    assert!(err.to_string().contains("`b` has 1 rows"), "{err}");
    assert!(bad.to_dataframe().is_err());

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut r = report();
    r.tables.push(bad);
    assert!(r.write(&out).is_err());
    assert!(!out.exists(), "nothing may be written for an invalid report");

    let nan = Table::new("nan", "", vec![Column::f64("v", [Some(f64::NAN)], 1)]);
    assert!(nan.unwrap_err().to_string().contains("use None"));
}

#[test]
fn errors_name_the_path() {
    let missing = Path::new("/nonexistent/less/report.json");
    let err = Report::read_json(missing).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/less/report.json"), "{err}");
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes(b.try_into().unwrap());
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

/// The SemanticKITTI class names, as less-core lists them.
const KITTI: [&str; 19] = less_core::classes::KITTI_CLASSES;

#[test]
fn bar_chart_writes_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let categories: Vec<String> = KITTI.iter().map(|s| s.to_string()).collect();
    let series = |scale: f64| -> Vec<Option<f64>> {
        (0..19).map(|i| if i == 3 { None } else { Some(scale * (1.0 + i as f64).powi(2)) }).collect()
    };
    for log_y in [false, true] {
        let chart = BarChart {
            title: "Per-class IoU & friends".into(),
            categories: categories.clone(),
            series: vec![
                ("LESS 0.1%".into(), series(0.1)),
                ("LESS 1%".into(), series(0.2)),
                ("full".into(), {
                    let mut v = series(0.3);
                    v[0] = Some(0.0);
                    v
                }),
            ],
            y_label: "IoU (%)".into(),
            log_y,
            // Whiskers on the first series: one on the bar at category 0, none where a bar is missing.
            errors: vec![
                (0..categories.len())
                    .map(|i| Some([0.05 * (1.0 + i as f64).powi(2), 0.15 * (1.0 + i as f64).powi(2)]))
                    .collect(),
                vec![],
                vec![],
            ],
        };
        let (png, svg) = (dir.path().join(format!("bars-{log_y}.png")), dir.path().join(format!("bars-{log_y}.svg")));
        bar_chart(&chart, &png, &svg).unwrap();
        assert_eq!(png_size(&png), BAR_CHART_SIZE);
        let text = fs::read_to_string(&svg).unwrap();
        assert!(text.starts_with("<svg"));
        for c in KITTI {
            // plotters writes each label as its own `<text>` element: the name on a line of its own.
            assert!(text.contains(&format!("\n{c}\n</text>")), "{c} missing from SVG");
        }
        assert!(text.contains("Per-class IoU &amp; friends"));
        if let Ok(keep) = std::env::var("LESS_REPORT_KEEP") {
            fs::copy(&png, Path::new(&keep).join(png.file_name().unwrap())).unwrap();
            fs::copy(&svg, Path::new(&keep).join(svg.file_name().unwrap())).unwrap();
        }
    }

    let few = BarChart {
        title: String::new(),
        categories: vec!["0.1%".into(), "1%".into()],
        series: vec![("mIoU".into(), vec![Some(60.0), Some(65.0)])],
        y_label: String::new(),
        log_y: false,
        errors: vec![],
    };
    let (png, svg) = (dir.path().join("few.png"), dir.path().join("few.svg"));
    bar_chart(&few, &png, &svg).unwrap();
    assert_eq!(png_size(&png), BAR_CHART_SIZE);
    if let Ok(keep) = std::env::var("LESS_REPORT_KEEP") {
        fs::copy(&png, Path::new(&keep).join("few.png")).unwrap();
    }

    let bad = BarChart { series: vec![("x".into(), vec![Some(1.0)])], ..few.clone() };
    assert!(bar_chart(&bad, &png, &svg).is_err());
    // Error bars must match the series and categories, and run from low to high.
    let whiskers = BarChart { errors: vec![vec![Some([58.0, 62.0]), None]], ..few.clone() };
    bar_chart(&whiskers, &png, &svg).unwrap();
    let text = fs::read_to_string(&svg).unwrap();
    assert!(text.matches("<polyline").count() >= 3, "a whisker and its two caps");
    for (errors, what) in [
        (vec![vec![Some([58.0, 62.0])]], "1 error bars for 2 categories"),
        (vec![vec![None, None], vec![None, None]], "2 error-bar series for 1 series"),
        (vec![vec![Some([62.0, 58.0]), None]], "from 62 to 58"),
    ] {
        let err = bar_chart(&BarChart { errors, ..few.clone() }, &png, &svg).unwrap_err().to_string();
        assert!(err.contains(what), "{err}");
    }
}

#[test]
fn line_chart_draws_every_series_and_refuses_nothing_to_draw() {
    let dir = tempfile::tempdir().unwrap();
    for log_x in [false, true] {
        let chart = LineChart {
            title: "mIoU against clicks".into(),
            series: vec![
                ("LESS".into(), vec![(1e3, 10.0), (2e3, 14.0), (8e3, 20.0)]),
                ("random points".into(), vec![(1e3, 8.0), (f64::NAN, 3.0), (8e3, 17.0)]),
            ],
            x_label: "clicks".into(),
            y_label: "mIoU %".into(),
            log_x,
            // Whiskers on LESS's points; the top one reaches above every point, so the y axis makes room.
            errors: vec![vec![Some([9.0, 11.0]), None, Some([18.0, 26.0])], vec![]],
        };
        let (png, svg) = (dir.path().join(format!("lines-{log_x}.png")), dir.path().join(format!("lines-{log_x}.svg")));
        line_chart(&chart, &png, &svg).unwrap();
        assert_eq!(png_size(&png), BAR_CHART_SIZE);
        let text = fs::read_to_string(&svg).unwrap();
        for name in ["LESS", "random points", "clicks", "mIoU against clicks"] {
            assert!(text.contains(&format!("\n{name}\n</text>")), "{name} missing from SVG");
        }
        // Both series' colours (Tableau blue and orange) are drawn.
        let img = image::open(&png).unwrap().to_rgb8();
        for c in [[31u8, 119, 180], [255, 127, 14]] {
            assert!(img.pixels().filter(|p| p.0 == c).count() > 100, "{c:?} barely drawn");
        }
    }
    let empty = LineChart {
        title: String::new(),
        series: vec![("x".into(), vec![(f64::NAN, 1.0)])],
        x_label: String::new(),
        y_label: String::new(),
        log_x: false,
        errors: vec![],
    };
    let (png, svg) = (dir.path().join("empty.png"), dir.path().join("empty.svg"));
    assert!(line_chart(&empty, &png, &svg).is_err());
    assert!(!png.exists());
    let one = LineChart { series: vec![("x".into(), vec![(1.0, 1.0), (2.0, 2.0)])], ..empty };
    let err = line_chart(&LineChart { errors: vec![vec![Some([1.0, 2.0])]], ..one.clone() }, &png, &svg)
        .unwrap_err()
        .to_string();
    assert!(err.contains("1 error bars for 2 points"), "{err}");
    let err = line_chart(&LineChart { errors: vec![vec![None, Some([3.0, 1.0])]], ..one }, &png, &svg)
        .unwrap_err()
        .to_string();
    assert!(err.contains("from 3 to 1"), "{err}");
}

#[test]
fn bev_puts_forward_up_and_left_left() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("bev.png");
    let (red, green) = ([255, 0, 0], [0, 255, 0]);
    // 20 m extent on 400 px: 10 px per metre, sensor at (200, 200).
    let points = [[10.0, 0.0], [0.0, 10.0], [f32::NAN, 0.0], [500.0, 0.0]];
    let colors = [red, green, [0, 0, 255], [0, 0, 255]];
    bev_image(&points, &colors, 20.0, 400, "scan 0", &png).unwrap();
    assert_eq!(png_size(&png), (400, 400));
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.get_pixel(200, 100).0, red, "10 m forward is 100 px above the centre");
    assert_eq!(img.get_pixel(100, 200).0, green, "10 m left is 100 px left of the centre");
    assert_eq!(img.get_pixel(200, 300).0, [0, 0, 0], "background is black");
    // Title and scale bar are drawn in white somewhere.
    assert!(img.pixels().any(|p| p.0 == [255, 255, 255]));

    let mismatched = bev_image(&points, &colors[..1], 20.0, 400, "", &png);
    assert!(mismatched.is_err());

    // A name without .png is refused up front, saying what is expected, and nothing is written.
    for name in ["bev", "bev.svg", "bev.jpg"] {
        let out = dir.path().join(name);
        let err = bev_image(&points, &colors, 20.0, 400, "", &out).unwrap_err().to_string();
        assert!(err.contains("needs the extension .png") && err.contains(name), "{err}");
        assert!(!out.exists());
    }
    bev_image(&points, &colors, 20.0, 400, "", &dir.path().join("upper.PNG")).unwrap();
}

#[test]
fn bev_handles_a_full_scan_with_big_dots() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("big.png");
    let n = 600_000;
    // A spiral of points, coloured by angle.
    let points: Vec<[f32; 2]> = (0..n)
        .map(|i| {
            let t = i as f32 / n as f32;
            let (r, a) = (2.0 + 48.0 * t, t * 200.0);
            [r * a.cos(), r * a.sin()]
        })
        .collect();
    let colors: Vec<[u8; 3]> = (0..n).map(|i| [(i % 256) as u8, 128, 255 - (i % 256) as u8]).collect();
    let start = Instant::now();
    bev_image(&points, &colors, 50.0, 1600, "600k points", &png).unwrap();
    eprintln!("bev 600k points at 1600 px: {:?}", start.elapsed());
    assert_eq!(png_size(&png), (1600, 1600));

    // A single point at 1600 px covers 2x2 pixels.
    let one = dir.path().join("one.png");
    bev_image(&[[10.0, 0.0]], &[[255, 0, 0]], 20.0, 1600, "", &one).unwrap();
    let img = image::open(&one).unwrap().to_rgb8();
    let row = 800 - 400; // 40 px per metre
    for (x, y) in [(800, row), (801, row), (800, row + 1), (801, row + 1)] {
        assert_eq!(img.get_pixel(x, y).0, [255, 0, 0]);
    }
    if let Ok(keep) = std::env::var("LESS_REPORT_KEEP") {
        fs::copy(&png, Path::new(&keep).join("bev.png")).unwrap();
    }
}

#[test]
fn legend_lists_entries() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("legend.png");
    let entries: Vec<(String, [u8; 3])> =
        KITTI.iter().enumerate().map(|(i, s)| (s.to_string(), [(i * 13) as u8, 100, 200])).collect();
    legend_image(&entries, &png).unwrap();
    let (w, h) = png_size(&png);
    assert!(w > 100 && h == 20 + 24 * 19, "{w}x{h}");
    if let Ok(keep) = std::env::var("LESS_REPORT_KEEP") {
        fs::copy(&png, Path::new(&keep).join("legend.png")).unwrap();
    }
}

#[test]
fn values_serialise_with_lowercase_tags() {
    let json = serde_json::to_string(&Values::F64(vec![Some(1.5), None])).unwrap();
    assert_eq!(json, r#"{"f64":[1.5,null]}"#);
}

#[test]
fn a_rewritten_report_removes_the_tables_and_figures_it_no_longer_has() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let first = report();
    for f in ["iou.png", "iou.svg", "unrelated.png"] {
        fs::write(d.join(f), b"drawn").unwrap();
    }
    first.write(d).unwrap();
    for f in ["table1.csv", "table1-summary.csv", "table1-summary.parquet", "iou.png", "iou.svg"] {
        assert!(d.join(f).is_file(), "{f} written");
    }
    // The same target rendered again with one table and no figure: the other table's files and the figure go,
    // what the report never named stays.
    let mut second = report();
    second.tables.truncate(1);
    second.figures.clear();
    second.write(d).unwrap();
    for f in ["table1-summary.csv", "table1-summary.parquet", "iou.png", "iou.svg"] {
        assert!(!d.join(f).exists(), "{f} is stale and removed");
    }
    for f in ["table1.md", "table1.json", "table1.csv", "table1.parquet", "unrelated.png"] {
        assert!(d.join(f).is_file(), "{f} kept");
    }
    // A figure path that leaves the folder is never removed.
    let mut outside = report();
    outside.figures[0].png = "../iou.png".into();
    assert!(!outside.outputs(d).unwrap().iter().any(|p| p.ends_with("../iou.png")));
}

//! The annotation page in a real browser: headless Chromium driven over WebDriver (Debian's `chromium` and
//! `chromium-driver`, which `.ci/run` installs). Skipped, saying so, where either is missing, unless
//! `LESS_REQUIRE_BROWSER` is set (CI sets it).
//!
//! The screenshot goes to `target/artefacts/annotate.png` (CI keeps it), or to the path in
//! `LESS_SCREENSHOT` when set.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fantoccini::{ClientBuilder, Locator};
use less_core::dataset::clicks::{read_log, LOG_FILE};
use serde_json::{json, Value};

mod common;
use common::{dataset, session, words};

async fn state(c: &fantoccini::Client) -> Value {
    c.execute("return window.lessState ? window.lessState() : null;", vec![]).await.unwrap()
}

/// Polls the page's state until `ok` holds (30 s at most; a software-rendered page on 2 cores is slow).
async fn until(c: &fantoccini::Client, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let t = Instant::now();
    loop {
        let s = state(c).await;
        if ok(&s) {
            return s;
        }
        assert!(s.get("error").is_none_or(|e| e.is_null()), "the page shows an error while waiting for {what}: {s}");
        assert!(t.elapsed() < Duration::from_secs(60), "timed out waiting for {what}: {s}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn ready(c: &fantoccini::Client) -> Value {
    let t = Instant::now();
    while c.execute("return window.lessReady === true;", vec![]).await.unwrap() != json!(true) {
        let s = state(c).await;
        assert!(s.get("error").is_none_or(|e| e.is_null()), "the page shows an error: {s}");
        assert!(t.elapsed() < Duration::from_secs(60), "the points did not load: {s}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    state(c).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_labels_a_component_by_key_and_by_click_and_keeps_it_across_a_reload() {
    let Some((chromium, chromedriver)) = less_annotate::browser::find() else {
        // CI installs both and sets LESS_REQUIRE_BROWSER, so there a missing browser fails rather than skips.
        assert!(
            std::env::var_os("LESS_REQUIRE_BROWSER").is_none(),
            "LESS_REQUIRE_BROWSER is set but chromium or chromedriver is not on PATH"
        );
        eprintln!("SKIPPED: no chromium and chromedriver on PATH (Debian: apt-get install chromium chromium-driver; .ci/run installs them)");
        return;
    };
    let (_d, ds) = dataset();
    let labels = tempfile::tempdir().unwrap();
    let out = labels.path().to_path_buf();
    let server = less_annotate::bind(less_annotate::Options {
        session: session(&ds, &out, 0),
        host: [127, 0, 0, 1].into(),
        port: 0,
    })
    .unwrap();
    let url = server.url.clone();
    let running = server.spawn();
    let driver = less_annotate::browser::Driver::start(&chromedriver).expect("chromedriver");

    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({ "binary": chromium.display().to_string(), "args": less_annotate::browser::CHROMIUM_ARGS }),
    );
    let c = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&driver.url())
        .await
        .expect("a WebDriver session with headless chromium");

    c.goto(&url).await.unwrap();
    let s = ready(&c).await;
    let points = s["points"].as_u64().unwrap();
    assert!(points > 10_000 && s["components"].as_u64().unwrap() > 10, "{s}");
    assert_eq!(s["j"], 0);
    eprintln!("loaded {points} points in {:.0} ms", s["loadMs"].as_f64().unwrap());

    // Select a component with the keyboard: n moves to component 0, n again to 1.
    let canvas = c.find(Locator::Css("#view")).await.unwrap();
    canvas.send_keys("nn").await.unwrap();
    until(&c, "component 1 selected", |s| s["selected"] == 1).await;

    // Click the middle of the view after bringing a point of a non-ground object into it from 4 m: the page
    // picks that point (or one in front of it) and its component.
    let target = c
        .execute("const s = window.lessState(); let c = s.components - 1; return window.lessFirstPointOf(c);", vec![])
        .await
        .unwrap();
    c.execute("window.lessLookAt(arguments[0], 4);", vec![target]).await.unwrap();
    canvas.click().await.unwrap();
    let picked = until(&c, "a point picked", |s| s["pending"].as_i64().unwrap_or(-1) >= 0).await;
    let (scan1, point1) =
        (picked["pendingAt"][0].as_u64().unwrap() as usize, picked["pendingAt"][1].as_u64().unwrap() as u32);
    let comp1 = picked["selected"].as_i64().unwrap();
    assert!(comp1 >= 0, "the centre click picks a point of a component: {picked}");
    // Its class by keyboard: "1" is class 1 (car).
    canvas.send_keys("1").await.unwrap();
    until(&c, "the first click saved", |s| s["clicks"] == 1 && s["saving"] == false && s["pending"] == -1).await;
    let (records, _, _) = read_log(&out.join(LOG_FILE)).unwrap();
    assert_eq!(records.len(), 1);
    assert_eq!((records[0].scan, records[0].point, records[0].class, records[0].subsequence), (scan1, point1, 1, 0));

    // A second point, the class by clicking its swatch in the palette (class 9, road).
    let target = c.execute("return window.lessFirstPointOf(0);", vec![]).await.unwrap();
    c.execute("window.lessLookAt(arguments[0], 4);", vec![target]).await.unwrap();
    canvas.click().await.unwrap();
    let picked = until(&c, "a second point picked", |s| s["pending"].as_i64().unwrap_or(-1) >= 0).await;
    let (scan2, point2) =
        (picked["pendingAt"][0].as_u64().unwrap() as usize, picked["pendingAt"][1].as_u64().unwrap() as u32);
    c.find(Locator::Css("#class-9")).await.unwrap().click().await.unwrap();
    until(&c, "the second click saved", |s| s["clicks"] == 2 && s["saving"] == false).await;

    // A reload shows both clicks, read back from the server.
    c.refresh().await.unwrap();
    let s = ready(&c).await;
    assert_eq!(s["clicks"], 2, "{s}");
    // The screenshot from 30 m above the first click's point, its component selected with `n` presses.
    let first = c.execute("return window.lessFirstPointOf(arguments[0]);", vec![json!(comp1)]).await.unwrap();
    c.execute("window.lessLookAt(arguments[0], 30);", vec![first]).await.unwrap();
    let canvas = c.find(Locator::Css("#view")).await.unwrap();
    canvas.send_keys(&"n".repeat(comp1 as usize + 1)).await.unwrap();
    until(&c, "the first click's component selected", |s| s["selected"] == comp1).await;
    let shot = c.screenshot().await.unwrap();

    // Undo by keyboard takes back the palette click.
    canvas.send_keys("z").await.unwrap();
    until(&c, "the undo saved", |s| s["clicks"] == 1 && s["saving"] == false).await;
    c.close().await.unwrap();
    drop(driver);
    running.stop().unwrap();

    let (records, warning, _) = read_log(&out.join(LOG_FILE)).unwrap();
    assert!(warning.is_none());
    assert_eq!(records.len(), 3);
    assert_eq!((records[1].scan, records[1].point, records[1].class), (scan2, point2, 9));
    assert!(records[2].undo && (records[2].scan, records[2].point) == (scan2, point2));
    assert!(records.windows(2).all(|w| w[0].time_ms <= w[1].time_ms));
    // The files on disk carry the one remaining click: sparse at its point, propagated over its component.
    let seq = ds.sequence("00").unwrap();
    let name = seq.scan_name(scan1);
    let sparse = words(&out.join("sequences/00/sparse").join(format!("{name}.label")));
    let car = less_core::LabelSpace::SemanticKitti.learning_map_inv(1) as u32;
    assert_eq!(sparse[point1 as usize], car);
    assert_eq!(sparse.iter().filter(|&&w| w != 0).count(), 1);
    let prop = words(&out.join("sequences/00/labels").join(format!("{name}.label")));
    assert_eq!(prop[point1 as usize], car);
    let name2 = seq.scan_name(scan2);
    assert_eq!(
        words(&out.join("sequences/00/sparse").join(format!("{name2}.label")))[point2 as usize],
        0,
        "the undone click is gone"
    );

    let shot_path = std::env::var_os("LESS_SCREENSHOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/artefacts/annotate.png"));
    std::fs::create_dir_all(shot_path.parent().unwrap()).unwrap();
    std::fs::write(&shot_path, &shot).unwrap();
    assert!(shot.starts_with(b"\x89PNG"), "a PNG screenshot");
    eprintln!("screenshot: {}", shot_path.display());
}

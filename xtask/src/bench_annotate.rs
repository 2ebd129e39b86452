//! `cargo xtask bench annotate`: how long the annotation page takes to show a sub-sequence, measured in a
//! real browser (Debian's headless chromium over chromedriver, software WebGL) against the tool's own server
//! on loopback. The page's clock runs from asking for the sub-sequence to the first frame drawn and finished
//! (`gl.finish`), so it includes the server's fusion and pre-segmentation of a sub-sequence not yet prepared,
//! the transfer of its binary buffer, and the upload to the GPU.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use fantoccini::{ClientBuilder, Locator};
use less_core::dataset::Dataset;
use serde_json::{json, Value};

/// The page's state once it has drawn the sub-sequence it is loading (60 s at most).
async fn ready(c: &fantoccini::Client) -> Result<Value> {
    let t = Instant::now();
    loop {
        let s = c.execute("return window.lessReady === true ? window.lessState() : (window.lessState ? {waiting: true, error: window.lessState().error} : {waiting: true});", vec![]).await?;
        if let Some(e) = s.get("error").and_then(|e| e.as_str()) {
            bail!("the page shows an error: {e}");
        }
        if s.get("waiting").is_none() {
            return Ok(s);
        }
        if t.elapsed() > Duration::from_secs(60) {
            bail!("the page did not draw its sub-sequence within 60 s: {s}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn line(what: &str, s: &Value) -> String {
    format!(
        "{what}: {:.0} ms from the page's request to its first frame ({} points, {} components; the server fused and pre-segmented it in {:.0} ms, before or during the request)",
        s["loadMs"].as_f64().unwrap_or(f64::NAN),
        s["points"],
        s["components"],
        1000.0 * s["prepareS"].as_f64().unwrap_or(f64::NAN)
    )
}

/// Opens the page on sub-sequence 0 of `sequence` (fused `scans` at a time), then moves `repeats` times to the
/// next sub-sequence after a pause an annotator would spend on it (the server prepares the next one meanwhile).
pub fn run(root: &Path, sequence: &str, scans: usize, repeats: usize) -> Result<()> {
    let Some((chromium, chromedriver)) = less_annotate::browser::find() else {
        bail!(
            "bench annotate needs chromium and chromedriver on PATH (Debian: apt-get install chromium chromium-driver)"
        );
    };
    let dataset = Dataset::open(root).with_context(|| format!("opening {}", root.display()))?;
    let (_, preseg, rule) = crate::preseg::defaults(dataset.info.label_space);
    let campaign = less_core::campaign::CampaignConfig { fused_scans: scans.max(1), preseg, rule, noise: 0.0, seed: 0 };
    let labels = tempfile::tempdir()?;
    let session = less_annotate::SessionConfig {
        dataset,
        sequence: sequence.to_string(),
        out: labels.path().to_path_buf(),
        campaign,
    };
    let server = less_annotate::bind(less_annotate::Options { session, host: [127, 0, 0, 1].into(), port: 0 })?;
    let url = server.url.clone();
    let running = server.spawn();
    let driver = less_annotate::browser::Driver::start(&chromedriver)
        .with_context(|| format!("starting {}", chromedriver.display()))?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let lines = rt.block_on(async {
        let mut caps = serde_json::Map::new();
        caps.insert("goog:chromeOptions".into(), json!({ "binary": chromium.display().to_string(), "args": less_annotate::browser::CHROMIUM_ARGS }));
        let c = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new()).capabilities(caps).connect(&driver.url()).await.context("a WebDriver session with headless chromium")?;
        let mut lines = Vec::new();
        let t = Instant::now();
        c.goto(&url).await?;
        let s = ready(&c).await?;
        lines.push(format!(
            "{}; {:.0} ms from the navigation's start to that frame ({:.0} ms from the WebDriver navigation command, in a browser just started)",
            line("sub-sequence 1", &s),
            s["readyAt"].as_f64().unwrap_or(f64::NAN),
            t.elapsed().as_secs_f64() * 1000.0
        ));
        // The same address opened again (a reload): the browser warm, sub-sequence 1 prepared.
        c.refresh().await?;
        let s = ready(&c).await?;
        lines.push(format!("{}; {:.0} ms from the navigation's start", line("sub-sequence 1 again, after a reload", &s), s["readyAt"].as_f64().unwrap_or(f64::NAN)));
        let canvas = c.find(Locator::Css("#view")).await?;
        for k in 0..repeats {
            let s = c.execute("return window.lessState();", vec![]).await?;
            if s["j"].as_u64().unwrap_or(0) + 1 >= s["subsequences"].as_u64().unwrap_or(0) {
                break;
            }
            tokio::time::sleep(Duration::from_secs(3)).await;
            canvas.send_keys("]").await?;
            let s = ready(&c).await?;
            lines.push(line(&format!("sub-sequence {}, prepared while the one before was shown", k + 2), &s));
        }
        c.close().await?;
        anyhow::Ok(lines)
    })?;
    drop(driver);
    running.stop()?;
    for l in lines {
        println!("{l}");
    }
    println!("(the tool's target: a 5-scan kitti64 sub-sequence, about 600k points, in under 2 s)");
    Ok(())
}

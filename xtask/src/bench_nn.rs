//! `cargo xtask bench conv`: the im2col + matmul convolution against candle's own conv2d, forward and
//! forward + backward, on the shape PyTorch was once measured on for this project (PyTorch 2.15, 2 threads:
//! 4.9 ms forward, 10.2 ms forward + backward). `cargo xtask bench train`: a whole training step of the
//! default backbone, against the same network on candle's conv2d and in PyTorch.

use std::time::Instant;

use anyhow::Result;
use candle_core::{Device, Module, Tensor, Var};
use less_core::nn::conv::{Conv, Im2Col};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm-up
    let mut t = Vec::new();
    for _ in 0..reps {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64());
    }
    Ok(median(t))
}

pub fn conv(reps: usize) -> Result<()> {
    let dev = Device::Cpu;
    let (b, c, h, w, o) = (2, 32, 128, 128, 32);
    let flops = 2.0 * (b * h * w * 9 * c * o) as f64;
    let x_nhwc = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, h, w, c), &dev)?)?;
    let wt = Var::from_tensor(&(Tensor::randn(0f32, 1.0, (9 * c, o), &dev)? * 0.05)?)?;
    let ours =
        Conv { weight: wt.as_tensor().clone(), bias: None, op: Im2Col { k: 3, stride: 1, pad: 1, wrap_w: false } };
    let x_nchw = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, c, h, w), &dev)?)?;
    let wc = Var::from_tensor(&(Tensor::randn(0f32, 1.0, (o, c, 3, 3), &dev)? * 0.05)?)?;
    let f_ours = time(reps, || {
        ours.forward(x_nhwc.as_tensor())?;
        Ok(())
    })?;
    let fb_ours = time(reps, || {
        let y = ours.forward(x_nhwc.as_tensor())?;
        y.sqr()?.sum_all()?.backward()?;
        Ok(())
    })?;
    let f_candle = time(reps, || {
        x_nchw.as_tensor().conv2d(wc.as_tensor(), 1, 1, 1, 1)?;
        Ok(())
    })?;
    let fb_candle = time(reps, || {
        let y = x_nchw.as_tensor().conv2d(wc.as_tensor(), 1, 1, 1, 1)?;
        y.sqr()?.sum_all()?.backward()?;
        Ok(())
    })?;
    let cols = x_nhwc.as_tensor().apply_op1_no_bwd(&Im2Col { k: 3, stride: 1, pad: 1, wrap_w: false })?;
    let t_im2col = time(reps, || {
        x_nhwc.as_tensor().apply_op1_no_bwd(&Im2Col { k: 3, stride: 1, pad: 1, wrap_w: false })?;
        Ok(())
    })?;
    let t_mm = time(reps, || {
        cols.matmul(wt.as_tensor())?;
        Ok(())
    })?;
    let t_mm_t = time(reps, || {
        cols.t()?.matmul(&cols.matmul(wt.as_tensor())?)?;
        Ok(())
    })?;
    println!(
        "pieces: im2col {:.1} ms, matmul [{}x{}]x[{}x{o}] {:.1} ms, + weight-gradient matmul {:.1} ms",
        t_im2col * 1e3,
        b * h * w,
        9 * c,
        9 * c,
        t_mm * 1e3,
        t_mm_t * 1e3
    );
    println!(
        "3x3 conv [{b}, {c}, {h}, {w}] -> {o} channels, f32, {} threads, median of {reps}",
        rayon::current_num_threads()
    );
    let row = |name: &str, f: f64, fb: f64| {
        println!(
            "{name:<28} forward {:>7.1} ms ({:>5.1} GFLOP/s)   forward+backward {:>7.1} ms ({:>5.1} GFLOP/s)",
            f * 1e3,
            flops / f / 1e9,
            fb * 1e3,
            3.0 * flops / fb / 1e9
        )
    };
    row("im2col + matmul (less)", f_ours, fb_ours);
    row("candle conv2d", f_candle, fb_candle);
    println!(
        "speed-up over candle conv2d: forward {:.1}x, forward+backward {:.1}x",
        f_candle / f_ours,
        fb_candle / fb_ours
    );
    println!(
        "vs PyTorch 2.15 CPU as measured once on this shape (4.9 ms / 10.2 ms): {:.1}x / {:.1}x slower",
        f_ours / 4.9e-3,
        fb_ours / 10.2e-3
    );
    Ok(())
}

/// Peak resident memory of this process since the last reset, in bytes (Linux; None elsewhere).
fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
}

/// Reset the peak-memory mark (Linux: writing 5 to clear_refs), so each variant's peak is its own.
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

struct StepTiming {
    step: f64,
    forward: f64,
    points: usize,
    peak: Option<u64>,
    first_loss: f64,
}

fn time_trainer(
    scans: &[less_core::train::TrainScan],
    cfg: &less_core::train::TrainConfig,
    classes: usize,
    reps: usize,
) -> Result<StepTiming> {
    use less_core::train::Trainer;
    let dev = Device::Cpu;
    reset_peak();
    let mut tr = Trainer::new(scans, classes, cfg, &dev)?;
    let first = tr.step(0, scans)?;
    let mut t = Vec::new();
    for i in 0..reps {
        let s = Instant::now();
        tr.step(1 + i, scans)?;
        t.push(s.elapsed().as_secs_f64());
    }
    // Inference over the same number of points (running statistics, no graph).
    let clouds: Vec<Vec<[f32; 5]>> = scans
        .iter()
        .take(cfg.batch)
        .map(|s| s.points.iter().take(cfg.max_points).map(|p| [p[0], p[1], p[2], p[3], 0.0]).collect())
        .collect();
    let refs: Vec<&[[f32; 5]]> = clouds.iter().map(|c| c.as_slice()).collect();
    let batch = cfg.net.batch(&refs, &dev)?;
    let forward = time(reps, || {
        tr.model.forward(&batch, false)?;
        Ok(())
    })?;
    Ok(StepTiming { step: median(t), forward, points: first.points, peak: peak_rss(), first_loss: first.loss })
}

/// `cargo xtask bench train`: one training step (batch, forward, loss, backward, Adam) of the default
/// backbone on real scans of `sequence`, with the im2col convolution and with candle's conv2d, and the same
/// network in PyTorch (`xtask/bench/polarnet_torch.py`) when `python` can import torch.
pub fn train(root: &std::path::Path, sequence: &str, reps: usize, python: &str) -> Result<()> {
    use anyhow::Context;
    use less_core::dataset::Dataset;
    use less_core::nn::model::ConvImpl;
    use less_core::train::TrainConfig;
    let ds = Dataset::open(root).with_context(|| format!("opening {}", root.display()))?;
    let seq = ds.sequence(sequence)?;
    let space = ds.info.label_space;
    let lut = space.lut();
    let mut cfg = TrainConfig::default();
    let mut scans = Vec::new();
    for i in 0..cfg.batch.min(seq.len()) {
        scans.push(dense_scan(&seq, &lut, i)?.0);
    }
    cfg.steps = reps + 1;
    let classes = space.num_classes();
    let ours = time_trainer(&scans, &cfg, classes, reps)?;
    cfg.net.conv = ConvImpl::CandleConv2d;
    let candle = time_trainer(&scans, &cfg, classes, reps)?;
    let net = &cfg.net;
    println!(
        "default backbone: {}x{} polar grid, width {}, depth {}, batch {} x {} points, {} threads, median of {reps}",
        net.range_bins,
        net.azimuth_bins,
        net.width,
        net.depth,
        cfg.batch,
        cfg.max_points,
        rayon::current_num_threads()
    );
    println!("same weights, first-step loss: im2col {:.6}, candle conv2d {:.6}", ours.first_loss, candle.first_loss);
    let mib = |b: Option<u64>| b.map_or("n/a".to_string(), |b| format!("{:.0} MiB", b as f64 / 1048576.0));
    let row = |name: &str, t: &StepTiming| {
        println!(
            "{name:<24} step {:>7.1} ms  {:>9.0} points/s  {:>5.2} scans/s   inference {:>6.1} ms   peak memory {}",
            t.step * 1e3,
            t.points as f64 / t.step,
            cfg.batch as f64 / t.step,
            t.forward * 1e3,
            mib(t.peak)
        )
    };
    row("im2col + matmul (less)", &ours);
    row("candle conv2d", &candle);
    println!(
        "training step: {:.2}x faster than the same network on candle conv2d (target: at least 3x)",
        candle.step / ours.step
    );
    match torch_step(python, &cfg, ours.points, reps) {
        Ok(t) => {
            println!(
                "PyTorch {} (same network, {} threads): step {:.1} ms, inference {:.1} ms",
                t.version,
                t.threads,
                t.step * 1e3,
                t.forward * 1e3
            );
            println!(
                "training step vs PyTorch: {:.2}x its time (target: within 4x); inference {:.2}x",
                ours.step / t.step,
                ours.forward / t.forward
            );
        }
        Err(why) => println!("PyTorch: {why}"),
    }
    Ok(())
}

/// One training step of the PyTorch twin (`xtask/bench/polarnet_torch.py`), median of `reps`.
struct TorchTiming {
    version: String,
    threads: u64,
    step: f64,
    forward: f64,
}

/// Times the PyTorch twin of `cfg`'s network and loss terms on `points` random points in `cfg.batch`
/// samples, with as many threads as rayon has; the error says why it could not (in words, for the report).
fn torch_step(
    python: &str,
    cfg: &less_core::train::TrainConfig,
    points: usize,
    reps: usize,
) -> Result<TorchTiming, String> {
    let script = crate::ctx::workspace_root().join("xtask/bench/polarnet_torch.py");
    let net = &cfg.net;
    // The twin's cross-entropy stands for every weighted cross-entropy term: a fully supervised scan labels
    // every point sparse, so the propagated and weak terms select no point and cost nothing.
    let mut terms = vec!["ce"];
    if cfg.terms.lovasz {
        terms.push("lovasz");
    }
    if cfg.terms.proto {
        terms.push("proto");
    }
    let mut cmd = std::process::Command::new(python);
    cmd.arg(&script)
        .args(["--points", &points.to_string(), "--samples", &cfg.batch.to_string(), "--steps", &reps.to_string()])
        .args(["--threads", &rayon::current_num_threads().to_string()])
        .args(["--range-bins", &net.range_bins.to_string(), "--azimuth-bins", &net.azimuth_bins.to_string()])
        .args(["--width", &net.width.to_string(), "--depth", &net.depth.to_string()])
        .args(["--embedding", &net.embedding.to_string(), "--projection", &net.projection.to_string()])
        .args(["--terms", &terms.join(",")]);
    if !net.circular_azimuth {
        cmd.arg("--no-circular");
    }
    let out = cmd.output().map_err(|e| {
        format!("could not start `{python}` ({e}); pass --python with an interpreter that has torch to compare")
    })?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("no message");
        return Err(format!(
            "`{python}` could not run {} ({last}); pass --python with an interpreter that has torch to compare",
            script.display()
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let v = text
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .ok_or_else(|| format!("{} printed no JSON line", script.display()))?;
    let num = |k: &str| v[k].as_f64().ok_or_else(|| format!("{}: no number `{k}` in its output", script.display()));
    Ok(TorchTiming {
        version: v["torch"].as_str().unwrap_or("?").to_string(),
        threads: v["threads"].as_u64().unwrap_or(0),
        step: num("step_s")?,
        forward: num("forward_s")?,
    })
}

/// Scan `i` of `seq` as a fully supervised training scan (every point's class as its label), and whether it
/// had labels: an unlabelled scan gets class 1 everywhere, enough to time a step.
fn dense_scan(seq: &less_core::dataset::Sequence, lut: &[u8], i: usize) -> Result<(less_core::train::TrainScan, bool)> {
    use less_core::classes::semantic;
    let s = seq.read_scan(i)?;
    let t: Vec<u8> = s.labels.as_deref().unwrap_or(&[]).iter().map(|&w| lut[semantic(w) as usize]).collect();
    let n = s.points.len();
    let labelled = t.len() == n;
    let sparse = if labelled { t } else { vec![1; n] };
    let labels = less_core::labels::TrainingLabels { scan: i, sparse, weak: vec![0; n], propagated: vec![0; n] };
    Ok((less_core::train::TrainScan::new(s.points, labels), labelled))
}

/// `cargo xtask bench train --file FILE`: seconds per training step of every fully supervised row of a
/// training experiment file, each with its own resolved settings on `ctx.profile` (width, grid, batch, points
/// per scan, loss terms), on the same scans of the file's first dataset, timed one row after another in one
/// process. The runs' own timings carry whatever else shared the cores while they trained; this puts the rows
/// side by side on one machine at one moment, and gives each row's minutes at its step count.
pub fn train_rows(
    file: &std::path::Path,
    ctx: &crate::Ctx,
    sequence: &str,
    reps: usize,
    python: Option<&str>,
) -> Result<()> {
    use anyhow::{bail, Context};
    use less_core::experiment::{Experiment, LabelSource};
    let exp = Experiment::load(file)?;
    if exp.learning.is_none() {
        bail!("{}: not a training experiment file (it has no [learning] section)", file.display());
    }
    let mut rows = Vec::new();
    for row in &exp.rows {
        let learning = exp.row_learning(file, row, ctx.profile)?;
        // Only rows that train a single-scan model on every point: a multi-scan teacher reads other clouds,
        // and sparse rows' loss terms depend on labels this benchmark does not derive.
        if row.labels != LabelSource::Dense || row.distill.is_some() || learning.teacher.is_some() {
            println!("{}: skipped (only fully supervised single-scan rows are timed)", row.name);
            continue;
        }
        rows.push((row.name.clone(), learning));
    }
    if rows.is_empty() {
        bail!("{}: no fully supervised single-scan row (labels = \"dense\") to time", file.display());
    }
    let data = crate::data::resolve(&exp, ctx)?;
    let first = data.first().with_context(|| format!("{}: no [[datasets]]", file.display()))?;
    let ds = first.open()?;
    let seq = ds.sequence(sequence).with_context(|| format!("{}: sequence {sequence}", first.name))?;
    let space = ds.info.label_space;
    let lut = space.lut();
    let batch = rows.iter().map(|(_, l)| l.train.batch).max().unwrap_or(1);
    if seq.len() < batch {
        bail!("{}: sequence {sequence} holds {} scans, the largest batch asks for {batch}", first.name, seq.len());
    }
    let mut scans = Vec::new();
    for i in 0..batch {
        let (scan, labelled) = dense_scan(&seq, &lut, i)?;
        if !labelled {
            bail!("{}: scan {i} of sequence {sequence} has no labels to train on", first.name);
        }
        scans.push(scan);
    }
    println!(
        "{}: {} rows on {} ({:?} profile), sequence {sequence}, {} threads; median of {reps} steps after one warm-up step",
        file.display(),
        rows.len(),
        first.name,
        ctx.profile,
        rayon::current_num_threads()
    );
    let torch_head =
        if python.is_some() { format!(" {:>11} {:>10}", "PyTorch ms", "x PyTorch") } else { String::new() };
    println!(
        "{:<48} {:>9} {:>10} {:>6} {:>8} {:>8}{torch_head}",
        "row", "ms/step", "points/s", "steps", "minutes", "peak MiB"
    );
    let mut versions = std::collections::BTreeSet::new();
    let mut failures = Vec::new();
    for (name, learning) in &rows {
        let mut cfg = learning.train.clone();
        cfg.steps = reps + 1;
        let t = time_trainer(&scans, &cfg, space.num_classes(), reps)?;
        let steps = learning.steps.get(ctx.profile);
        // The twin runs after ours, never beside it: two processes would share the two cores.
        let torch = match python.map(|py| torch_step(py, &cfg, t.points, reps)) {
            None => String::new(),
            Some(Ok(pt)) => {
                versions.insert(format!("{} ({} threads)", pt.version, pt.threads));
                format!(" {:>11.1} {:>10.2}", pt.step * 1e3, t.step / pt.step)
            }
            Some(Err(why)) => {
                failures.push(format!("{name}: {why}"));
                format!(" {:>11} {:>10}", "n/a", "n/a")
            }
        };
        println!(
            "{name:<48} {:>9.1} {:>10.0} {steps:>6} {:>8.2} {:>8}{torch}",
            t.step * 1e3,
            t.points as f64 / t.step,
            steps as f64 * t.step / 60.0,
            t.peak.map_or("n/a".to_string(), |b| format!("{:.0}", b as f64 / 1048576.0))
        );
    }
    for v in &versions {
        println!("PyTorch twin: torch {v}, the same network, batch, points and loss terms on random inputs (xtask/bench/polarnet_torch.py)");
    }
    for f in &failures {
        println!("PyTorch: {f}");
    }
    Ok(())
}

/// `bench select`: the active-labeling selection of one sub-sequence at the default profile's size (5 fused
/// scans of about 120k points, 32-d unit features, LESS's mean of about 420 clicks), on seeded random
/// features; the k-means and the nearest-point search timed apart.
pub fn select(reps: usize) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let (n, d, budget) = (600_000usize, 32usize, 420usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut x = Vec::with_capacity(n * d);
    for _ in 0..n {
        let v: Vec<f32> = (0..d).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let norm = v.iter().map(|a| a * a).sum::<f32>().sqrt();
        x.extend(v.iter().map(|a| a / norm));
    }
    let eligible: Vec<u32> = (0..n as u32).collect();
    let cfg = less_core::active::SelectionConfig::default();
    let sample: Vec<f32> = x[..cfg.sample_points * d].to_vec();
    for r in 0..reps {
        let t0 = std::time::Instant::now();
        let centres = less_core::active::kmeans(&sample, d, budget, cfg.iterations, 7)?;
        let t1 = std::time::Instant::now();
        let picked = less_core::active::nearest_distinct(&x, d, &eligible, &centres)?;
        let t2 = std::time::Instant::now();
        println!(
            "run {r}: k-means of {} points into {budget} centres {:.0} ms; nearest distinct among {n} points {:.0} ms ({} picked)",
            cfg.sample_points,
            (t1 - t0).as_secs_f64() * 1e3,
            (t2 - t1).as_secs_f64() * 1e3,
            picked.len()
        );
    }
    Ok(())
}

//! The tools beside the reproduce targets: `simulate`, `render`, `bench sim` and `bench open`, `calibrate`, `predict`,
//! `eval`, and `annotate` (which only opens the campaign and hands it to `less-annotate`'s server).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use less_core::dataset::Dataset;
use less_core::sim::{self, Flavour, RunProfile, SimConfig};

use crate::ctx::workspace_root;
use crate::flags::{FlavourArg, SensorArg, SimulateArgs};
use crate::progress::progress;
use crate::table1;

/// A scan's xy and its colours in the label space's palette (unlabelled scans are shaded by remission).
pub(crate) fn semantic_view(scan: &less_core::Scan, space: less_core::LabelSpace) -> (Vec<[f32; 2]>, Vec<[u8; 3]>) {
    let lut = space.lut();
    let xy = scan.points.iter().map(|p| [p[0], p[1]]).collect();
    let colors = match &scan.labels {
        Some(l) => l.iter().map(|&w| space.rgb(lut[(w & 0xFFFF) as usize])).collect(),
        None => scan.points.iter().map(|p| [(p[3] * 255.0) as u8; 3]).collect(),
    };
    (xy, colors)
}

pub(crate) fn render(root: &Path, sequence: &str, index: usize, extent: f32, size: u32, out: &Path) -> Result<()> {
    let ds = Dataset::open(root)?;
    let seq = ds.sequence(sequence)?;
    let scan = seq.read_scan(index)?;
    let (xy, colors) = semantic_view(&scan, ds.info.label_space);
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let title = format!("sequence {sequence}, scan {index}: {} points", scan.len());
    less_report::bev_image(&xy, &colors, extent, size, &title, out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

pub(crate) fn bench_sim(sensor: SensorArg, scans: usize, edition: u32) -> Result<()> {
    let profile = match sensor {
        SensorArg::Kitti64 => sim::SensorModel::Kitti64,
        SensorArg::Nusc32 => sim::SensorModel::Nusc32,
        SensorArg::Lite32 => sim::SensorModel::Lite32,
    };
    let Some(mut cfg) = SimConfig::preset_edition(Flavour::Kitti, RunProfile::Default, edition) else {
        bail!("--edition {edition}: this build generates editions {:?}", sim::EDITIONS);
    };
    cfg.sensor = profile;
    let s = profile.sensor();
    let t0 = Instant::now();
    let drive =
        sim::Drive { duration_s: scans as f64 + 2.0, showcase: false, edition: cfg.edition, min_instances: None };
    let mut world = sim::World::generate(1, &cfg.style, &drive);
    let statics = sim::scene::Scene::new(std::mem::take(&mut world.statics));
    let build = t0.elapsed().as_secs_f64();
    let pb = progress(scans as u64, "ray casting");
    let t1 = Instant::now();
    let mut points = 0usize;
    for k in 0..scans {
        // One scan per second of the drive, so the scene changes from scan to scan.
        let t = k as f64;
        let pose = sim::sensor_pose(&world, &s, t);
        points += sim::cast_scan(&world, &statics, &s, cfg.flavour, &pose, t, k as u64).len();
        pb.inc(1);
    }
    pb.finish_and_clear();
    let el = t1.elapsed().as_secs_f64();
    let rays = (scans * s.rays_per_turn()) as f64;
    println!(
        "edition {edition}, sensor {:?}: {} beams x {} columns, {} threads",
        profile,
        s.elevations.len(),
        s.columns,
        rayon::current_num_threads()
    );
    println!("world: {} static primitives, {} agents, built in {:.2} s", statics.len(), world.agents.len(), build);
    println!(
        "{scans} scans in {el:.2} s: {:.2} M rays/s, {:.2} M points/s, {:.0} points per scan",
        rays / el / 1e6,
        points as f64 / el / 1e6,
        points as f64 / scans as f64
    );
    Ok(())
}

/// `bench open`: how long opening a dataset root takes (for a nuScenes devkit root: parsing its tables and
/// resolving every scene's frames), then cutting every sequence from it.
pub(crate) fn bench_open(root: &Path, repeats: usize) -> Result<()> {
    for r in 0..repeats {
        let t0 = Instant::now();
        let ds = Dataset::open(root).with_context(|| format!("opening {}", root.display()))?;
        let open = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let ids = ds.sequence_ids();
        let scans: usize = ids.iter().map(|id| ds.sequence(id).map(|s| s.len())).sum::<Result<usize, _>>()?;
        let cut = t1.elapsed().as_secs_f64();
        println!(
            "repeat {r}: opened in {open:.2} s ({}); {} sequences, {scans} scans, cut in {cut:.2} s",
            ds.info.source,
            ids.len()
        );
    }
    Ok(())
}

pub(crate) fn calibrate(
    flavour: Flavour,
    worlds: usize,
    drive: f64,
    every: f64,
    render: Option<PathBuf>,
    blocks: Option<Vec<f64>>,
    edition: u32,
) -> Result<()> {
    // Checked before anything is drawn or sampled, so a bad flag fails at once.
    sim::calibrate::scans_per_drive(drive, every)?;
    if worlds == 0 {
        bail!("--worlds must be at least 1");
    }
    let Some(mut cfg) = SimConfig::preset_edition(flavour, RunProfile::Default, edition) else {
        bail!("--edition {edition}: this build generates editions {:?}", sim::EDITIONS);
    };
    if let Some(b) = blocks {
        if b.len() != 5 || b.iter().any(|w| !w.is_finite() || *w < 0.0) || b.iter().sum::<f64>() <= 0.0 {
            bail!("--blocks needs five non-negative weights with a positive sum, got {b:?}");
        }
        cfg.style.block_weights.copy_from_slice(&b);
    }
    let space = cfg.label_space();
    if let Some(dir) = &render {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for w in 0..worlds.min(4) {
            let d = sim::calibrate::drive(&cfg, w, drive)?;
            for t in [0.0, drive / 2.0] {
                let scan = sim::calibrate::sample_scan(&cfg, &d, t);
                let (xy, colors) = semantic_view(&scan, space);
                let out = dir.join(format!("drive{w}-t{t:.0}.png"));
                less_report::bev_image(
                    &xy,
                    &colors,
                    50.0,
                    900,
                    &format!("drive {w}, t = {t} s: {} points", scan.len()),
                    &out,
                )?;
            }
        }
        eprintln!("wrote bird's-eye views to {}", dir.display());
    }
    let path = workspace_root().join("experiments/table1.toml");
    let exp = less_core::experiment::Experiment::load(&path)?;
    let (paper, official): (&str, Option<std::collections::BTreeMap<String, f64>>) = match flavour {
        Flavour::Kitti => ("semantickitti", Some(exp.paper_list(&path, "semantickitti_point_share")?)),
        Flavour::Nuscenes => ("nuscenes", None),
    };
    let pb = progress(0, "sampling drives");
    let t0 = Instant::now();
    let stats = sim::calibrate::class_mix(&cfg, worlds, drive, every, &pb)?;
    pb.finish_and_clear();
    let total = stats.points as f64;
    println!(
        "{worlds} drives of {drive} s, a scan every {every} s: {} scans, {:.0} points/scan, {:.1} s",
        stats.scans,
        total / stats.scans as f64,
        t0.elapsed().as_secs_f64()
    );
    // The share of a class's points on moving objects, beside SemanticKITTI's (nuScenes has no moving classes).
    let moving_real = if flavour == Flavour::Kitti { Some(table1::official_moving_share()?) } else { None };
    println!(
        "{:<22} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}",
        "class", "ours %", "real %", "inst", "largest%", "moving%", "real mov%"
    );
    for (id, name) in std::iter::once("unlabeled").chain(space.class_names().iter().copied()).enumerate() {
        let c = stats.per_class[id];
        let real = official.as_ref().and_then(|o| o.get(name)).map_or("-".to_string(), |v| format!("{:.3}", 100.0 * v));
        let largest = if stats.instances[id] > 0 {
            format!("{:.0}", 100.0 * stats.largest_instance[id] as f64 / c.max(1) as f64)
        } else {
            "-".into()
        };
        let real_m = moving_real.as_ref().and_then(|m| m.get(name));
        let moving = match &moving_real {
            Some(_) if c > 0 && (real_m.is_some() || stats.moving[id] > 0) => {
                format!("{:.1}", 100.0 * stats.moving[id] as f64 / c as f64)
            }
            _ => "-".into(),
        };
        let moving_real = real_m.map_or("-".to_string(), |v| format!("{:.1}", 100.0 * v));
        println!(
            "{:<22} {:>9.3} {:>9} {:>8} {:>9} {:>9} {:>9}",
            name,
            100.0 * c as f64 / total,
            real,
            stats.instances[id],
            largest,
            moving,
            moving_real
        );
    }
    let names: Vec<String> = exp.paper_list(&path, &format!("classes_{paper}"))?;
    let refs: Vec<f64> = exp.paper_list(&path, paper)?;
    let bike = stats.count(space, names.last().map_or("bicycle", |s| s.as_str())).unwrap_or(0).max(1) as f64;
    println!("\nTable 1 ratios (points / bicycle points): ours vs {paper}");
    for (name, r) in names.iter().zip(refs) {
        let ours = stats.count(space, name).unwrap_or(0) as f64 / bike;
        println!("{name:<22} {ours:>9.1} {r:>9.0}");
    }
    Ok(())
}

pub(crate) fn predict(
    run: &Path,
    dataset: &Path,
    split: &str,
    out: &Path,
    every: std::num::NonZeroUsize,
    single_scan: bool,
    other_points: Option<usize>,
) -> Result<()> {
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let present = ds.sequence_ids();
    let seqs: Vec<String> = match split {
        "valid" => ds.info.val.clone(),
        "train" => ds.info.train.clone(),
        // The test split: every sequence on disk that is neither training nor validation (SemanticKITTI: 11-21).
        "test" => present.iter().filter(|s| !ds.info.train.contains(s) && !ds.info.val.contains(s)).cloned().collect(),
        other => bail!("--split must be `valid`, `train` or `test`, got `{other}`"),
    };
    // A split sequence missing from disk is an error, not a smaller split.
    ds.split_sequences(&seqs).with_context(|| format!("the {split} split"))?;
    if seqs.is_empty() {
        bail!("{}: no {split} sequences on disk", dataset.display());
    }
    let mut teacher = less_core::train::run_teacher(run)?;
    match (&mut teacher, other_points) {
        (Some(t), Some(n)) => t.other_points = n,
        (None, Some(_)) => {
            bail!("{}: --other-points is for a multi-scan teacher's run; this run is single-scan", run.display())
        }
        _ => {}
    }
    let input = match (&teacher, single_scan) {
        (Some(t), false) => less_core::train::Inference::MultiScan(t),
        (Some(_), true) => less_core::train::Inference::SingleScan,
        (None, true) => {
            bail!("{}: --single-scan is for a multi-scan teacher's run; this run is single-scan already", run.display())
        }
        (None, false) => less_core::train::Inference::SingleScan,
    };
    let (cfg, model) = less_core::train::load_run(run, ds.info.label_space.num_classes())?;
    let pb = progress(0, "predicting");
    let n = less_core::train::write_predictions(&ds, &model, &cfg.net, input, &seqs, every, out, &pb)?;
    pb.finish_and_clear();
    if let less_core::dataset::Layout::Nuscenes(index) = &ds.layout {
        let set = index.eval_set(&seqs).context("the split's scenes make up one eval set")?;
        let meta = less_core::dataset::nuscenes::SubmissionMeta {
            use_camera: false,
            use_lidar: true,
            use_radar: false,
            use_map: false,
            use_external: !trained_on(run, dataset)?,
        };
        let path = less_core::dataset::nuscenes::write_submission_meta(out, set, &meta)?;
        let external = if meta.use_external { "true: the run was trained on other data" } else { "false" };
        eprintln!("wrote {} (use_external {external})", path.display());
    }
    let fed = match (&teacher, single_scan) {
        (Some(t), false) => format!(
            ", each fused with its neighbours (a multi-scan teacher: {} on each side, {} s apart, {} of their points)",
            t.half_window,
            t.step_s,
            if t.other_points == 0 { "all".to_string() } else { t.other_points.to_string() }
        ),
        (Some(_), true) => ", each alone (a multi-scan teacher fed single scans)".to_string(),
        (None, _) => String::new(),
    };
    eprintln!("wrote predictions for {n} scans of sequences {}{fed} to {}", seqs.join(" "), out.display());
    Ok(())
}

/// Whether the run in `run` was trained on the dataset at `root` (its `config.json` names the data as
/// `disk:PATH`; the synthetic benchmark and other folders are not it).
pub(crate) fn trained_on(run: &Path, root: &Path) -> Result<bool> {
    let path = run.join("config.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let Some(disk) = v.pointer("/config/identity").and_then(|i| i.as_str()).and_then(|i| i.strip_prefix("disk:"))
    else {
        return Ok(false);
    };
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    };
    Ok(same(Path::new(disk), root))
}

pub(crate) fn eval(
    dataset: &Path,
    predictions: &Path,
    split: &str,
    json: Option<&Path>,
    every: std::num::NonZeroUsize,
    by_raw: bool,
) -> Result<()> {
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let seqs = match split {
        "valid" => ds.info.val.clone(),
        "train" => ds.info.train.clone(),
        other => bail!("--split must be `valid` or `train`, got `{other}`"),
    };
    // Every sequence of the split must be on disk and labelled; the error names all that are not.
    ds.labelled_sequences(&seqs).with_context(|| format!("the {split} split"))?;
    let ev = less_core::eval::evaluate_split(&ds, predictions, &seqs, every)?;
    let (conf, s) = (&ev.confusion, ev.confusion.scores());
    let ci = less_core::eval::bootstrap_iou(&ev.per_scan, less_core::eval::BOOTSTRAP_RESAMPLES, 0, 0.95);
    let space = ds.info.label_space;
    println!(
        "{split} sequences {}: accuracy {:.3}, mIoU {:.3} [{:.3}, {:.3}] (over classes present: {:.3})",
        seqs.join(" "),
        s.accuracy,
        s.miou,
        ci.miou[0],
        ci.miou[1],
        s.miou_present
    );
    let which = if every.get() == 1 { String::new() } else { format!(", every {every}th scan of each sequence") };
    println!(
        "[low, high]: 95% percentile bootstrap over the {} scans{which} ({} resamples of scans, seed 0)",
        ci.scans, ci.resamples
    );
    for c in 1..=space.num_classes() {
        let [lo, hi] = ci.iou[c];
        println!(
            "IoU class {c:>2} [{}] = {:.3} [{lo:.3}, {hi:.3}] ({} points)",
            space.class_name(c as u8),
            s.iou[c],
            s.support[c]
        );
    }
    // nuScenes ranks by the devkit's mean, which skips a class neither labelled nor predicted.
    let devkit = (space == less_core::LabelSpace::Nuscenes).then(|| conf.devkit_scores());
    if let Some(d) = &devkit {
        println!("nuScenes-lidarseg devkit metric: mIoU {:.6}, frequency-weighted IoU {:.6}", d.miou, d.fw_iou);
    }
    // Per raw id: its points by predicted class, the share taken for its own class and the commonest other.
    let raw_rows: Vec<serde_json::Value> = ev
        .by_raw
        .iter()
        .map(|(&raw, counts)| {
            let own = space.learning_map(raw);
            let n: u64 = counts.iter().sum();
            let other = (0..counts.len()).filter(|&k| k != own as usize).max_by_key(|&k| (counts[k], std::cmp::Reverse(k)));
            serde_json::json!({
                "raw": raw,
                "name": space.raw_name(raw),
                "class": space.class_name(own),
                "points": n,
                "as_class": counts[own as usize] as f64 / n.max(1) as f64,
                "commonest_other": other.filter(|&k| counts[k] > 0).map(|k| (space.class_name(k as u8), counts[k] as f64 / n.max(1) as f64)),
                "predicted": counts,
            })
        })
        .collect();
    if by_raw {
        println!("per raw label: points, share predicted as its class, and the commonest other prediction");
        for r in &raw_rows {
            let name = r["name"].as_str().map_or(String::new(), |n| format!(" {n}"));
            let other = match r["commonest_other"].as_array() {
                Some(o) => format!(
                    ", else mostly {} ({:.1}%)",
                    o[0].as_str().unwrap_or("?"),
                    100.0 * o[1].as_f64().unwrap_or(0.0)
                ),
                None => String::new(),
            };
            println!(
                "raw {:>3}{name} [{}]: {} points, {:.1}% predicted {}{other}",
                r["raw"],
                r["class"].as_str().unwrap_or("?"),
                r["points"],
                100.0 * r["as_class"].as_f64().unwrap_or(0.0),
                r["class"].as_str().unwrap_or("?")
            );
        }
    }
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "split": split, "sequences": seqs, "every": every, "scores": s, "intervals": ci, "confusion": conf, "by_raw": raw_rows,
            "devkit": devkit.as_ref().map(|d| serde_json::json!({ "iou": d.iou[1..], "miou": d.miou, "fw_iou": d.fw_iou })),
        }))?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// `cargo xtask annotate`: the annotation tool on one sequence, with the paper's campaign for its label space.
pub fn annotate(
    root: &Path,
    sequence: &str,
    out: &Path,
    host: std::net::IpAddr,
    port: u16,
    fused: Option<usize>,
    seed: u64,
) -> Result<()> {
    let dataset = Dataset::open(root).with_context(|| format!("opening {}", root.display()))?;
    let (fused_default, preseg, rule) = crate::preseg::defaults(dataset.info.label_space);
    let campaign = less_core::campaign::CampaignConfig {
        fused_scans: fused.unwrap_or(fused_default),
        preseg,
        rule,
        noise: 0.0,
        seed,
    };
    if campaign.fused_scans == 0 {
        bail!("--fused must be at least 1");
    }
    let session =
        less_annotate::SessionConfig { dataset, sequence: sequence.to_string(), out: out.to_path_buf(), campaign };
    let server = less_annotate::bind(less_annotate::Options { session, host, port })?;
    if let Some(w) = &server.warning {
        eprintln!("warning: {w}");
    }
    println!("annotating sequence {sequence} of {} into {}", root.display(), out.display());
    println!("open {}", server.url);
    println!(
        "(every click is saved to {} before the page shows it saved; stop with Ctrl-C, restart to resume)",
        out.join(less_core::dataset::clicks::LOG_FILE).display()
    );
    server.run()?;
    Ok(())
}

/// `simulate`: one synthetic dataset written to a folder of the user's, in the SemanticKITTI layout or (the
/// nuScenes-like flavour) the devkit's.
pub fn simulate(args: SimulateArgs) -> Result<()> {
    let SimulateArgs { profile, flavour, out, seed, sweeps, edition, layout } = args;
    let edition = edition.unwrap_or(sim::SIM_VERSION);
    let Some(mut cfg) = SimConfig::preset_edition(flavour.into(), profile.into(), edition) else {
        bail!("--edition {edition}: this build generates editions {:?}", sim::EDITIONS);
    };
    cfg.sweeps = sweeps;
    if let Some(s) = seed {
        cfg.seed = s;
    }
    // Two writers of one dataset folder would interleave their scans.
    let _lock = less_core::runs::FolderLock::try_take(&out)?;
    if out.join(less_core::dataset::INCOMPLETE_FILE).exists() {
        bail!("{} holds a simulation that stopped half-way; delete the folder and simulate again", out.display());
    }
    if out.join("sequences").exists() {
        bail!("{} already holds a dataset (sequences/); choose an empty folder", out.display());
    }
    let pb = progress(0, "simulating");
    let start = Instant::now();
    match layout {
        FlavourArg::Kitti => {
            sim::simulate(&cfg, &out, &pb).with_context(|| format!("writing the dataset to {}", out.display()))?;
        }
        FlavourArg::Nuscenes => {
            if !matches!(flavour, FlavourArg::Nuscenes) {
                bail!("--layout nuscenes writes the nuScenes-like flavour only (add --flavour nuscenes)");
            }
            let version = less_core::dataset::nuscenes::WRITTEN_VERSION;
            if out.join(version).exists() {
                bail!("{} already holds {version}/; choose an empty folder", out.display());
            }
            // Simulated in the SemanticKITTI layout beside OUT, then written in the devkit's.
            let name = out.file_name().map_or("dataset".into(), |n| n.to_string_lossy().into_owned());
            let staging = out.with_file_name(format!(".{name}.kitti-layout"));
            if staging.exists() {
                std::fs::remove_dir_all(&staging)
                    .with_context(|| format!("removing the leftover {}", staging.display()))?;
            }
            sim::simulate(&cfg, &staging, &pb)
                .with_context(|| format!("writing the dataset to {}", staging.display()))?;
            pb.finish_and_clear();
            let src = Dataset::open(&staging)?;
            let pb = progress(0, "writing the devkit layout");
            let w = less_core::dataset::nuscenes::write_devkit(&src, &out, &pb)?;
            std::fs::remove_dir_all(&staging).with_context(|| format!("removing {}", staging.display()))?;
            eprintln!(
                "{} scenes, {} key frames, {} sweeps in the nuScenes devkit layout ({})",
                w.scenes.len(),
                w.key_frames,
                w.sweeps,
                less_core::dataset::nuscenes::WRITTEN_VERSION
            );
        }
    }
    pb.finish_and_clear();
    eprintln!("wrote {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
    Ok(())
}

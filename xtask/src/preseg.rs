//! Pre-segmentation for people who label: components of any SemanticKITTI-layout sequence written as instance
//! ids in `.label` files, bird's-eye views by component and by label type (the paper's Fig. S1), and the
//! pre-segmentation benchmark.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use less_core::annotate::{label_components, LessRule};
use less_core::campaign::{ground_counts, subsequence_seed};
use less_core::classes::{label_word, semantic};
use less_core::dataset::{kitti, Dataset};
use less_core::fuse::{fuse_sequence, subsequences, FusedCloud};
use less_core::labels::derive;
use less_core::presegment::{precision_recall, presegment, Components, PresegConfig, IGNORED};
use less_core::LabelSpace;
use serde::Serialize;

use crate::progress::progress;

/// The paper's defaults for a label space: fused scans of the 0.1% (nuScenes 0.2%) setting, pre-segmentation
/// and labeling rule (supplement S.1).
pub fn defaults(space: LabelSpace) -> (usize, PresegConfig, LessRule) {
    match space {
        LabelSpace::SemanticKitti => (5, PresegConfig::for_space(space), LessRule::default()),
        LabelSpace::Nuscenes => (40, PresegConfig::for_space(space), LessRule::nuscenes()),
    }
}

#[derive(Serialize)]
struct SubsequenceSummary {
    scans: [usize; 2],
    points: usize,
    components: usize,
    ground_components: usize,
    covered_points: usize,
    ground_precision: Option<f64>,
    ground_recall: Option<f64>,
    seconds: f64,
}

/// `cargo xtask presegment`: components of every sub-sequence of one sequence, as the instance half of
/// SemanticKITTI label words (component id + 1 within its sub-sequence; 0 = no component), the semantic half
/// keeping the ground truth where there is one. Writes `OUT/sequences/NN/labels/*.label` and
/// `OUT/presegment-NN.json`.
pub fn run(dataset: &Path, sequence: &str, fused: Option<usize>, out: &Path) -> Result<()> {
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let seq = ds.sequence(sequence)?;
    let space = ds.info.label_space;
    let (t, cfg, _) = defaults(space);
    let t = fused.unwrap_or(t);
    if t == 0 {
        bail!("--fused must be at least 1");
    }
    let dir = out.join("sequences").join(sequence).join("labels");
    let truth = seq.dir.join("labels");
    if resolved(&dir)? == resolved(&truth)? {
        bail!(
            "--out {}: its labels folder {} is the dataset's own {} (the ground truth); choose another --out",
            out.display(),
            dir.display(),
            truth.display()
        );
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let parts = subsequences(seq.len(), t);
    let pb = progress(parts.len() as u64, &format!("pre-segmenting sequence {sequence}"));
    let mut summary = Vec::new();
    for (j, scans) in parts.into_iter().enumerate() {
        let start = Instant::now();
        let cloud = fuse_sequence(&seq, scans.clone(), space)?;
        let pcfg = PresegConfig { seed: subsequence_seed(0, sequence, j), ..cfg.clone() };
        let comp = presegment(&cloud, &pcfg);
        if comp.len() >= u16::MAX as usize {
            bail!("sub-sequence {scans:?} has {} components, more than a 16-bit instance id holds; use fewer --fused scans", comp.len());
        }
        let raw: Option<Vec<u32>> = cloud.instances.clone();
        for k in 0..cloud.n_scans() {
            let r = cloud.scan_slice(k);
            let words: Vec<u32> = r
                .clone()
                .map(|i| {
                    let sem = raw.as_ref().map_or(0, |w| semantic(w[i]));
                    let c = comp.id[i];
                    label_word(sem, if c == IGNORED { 0 } else { (c + 1) as u16 })
                })
                .collect();
            // Named after the scan's own file (or nuScenes token), not its index: real folders may skip numbers.
            let path = dir.join(format!("{}.label", seq.scan_name(cloud.scan_ids[k])));
            kitti::write_labels(&path, &words)?;
        }
        let (p, rc) = match cloud.labels.as_deref() {
            Some(l) => {
                let (p, r) = precision_recall(ground_counts(l, &comp, space));
                (Some(p), Some(r))
            }
            None => (None, None),
        };
        summary.push(SubsequenceSummary {
            scans: [scans.start, scans.end],
            points: cloud.len(),
            components: comp.len(),
            ground_components: comp.n_ground(),
            covered_points: comp.covered(),
            ground_precision: p,
            ground_recall: rc,
            seconds: start.elapsed().as_secs_f64(),
        });
        pb.inc(1);
    }
    pb.finish_and_clear();
    let path = out.join(format!("presegment-{sequence}.json"));
    let json = serde_json::json!({ "dataset": dataset, "sequence": sequence, "fused_scans": t, "config": cfg, "subsequences": summary });
    std::fs::write(&path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let comps: usize = summary.iter().map(|s| s.components).sum();
    let pts: usize = summary.iter().map(|s| s.points).sum();
    let cov: usize = summary.iter().map(|s| s.covered_points).sum();
    eprintln!(
        "sequence {sequence}: {} sub-sequences of {t} scans, {comps} components covering {:.1}% of {pts} points; labels in {}, summary {}",
        summary.len(),
        100.0 * cov as f64 / pts.max(1) as f64,
        dir.display(),
        path.display()
    );
    Ok(())
}

/// `path` with links, `.` and `..` resolved, also where its tail does not exist yet: the longest existing
/// prefix is canonicalised and the rest appended, so two names of one folder compare equal before it is made.
fn resolved(path: &Path) -> Result<std::path::PathBuf> {
    let abs = std::path::absolute(path).with_context(|| format!("resolving {}", path.display()))?;
    let mut tail = Vec::new();
    let mut head = abs.as_path();
    loop {
        match head.canonicalize() {
            Ok(mut p) => {
                for c in tail.iter().rev() {
                    match c {
                        std::path::Component::ParentDir => {
                            p.pop();
                        }
                        std::path::Component::CurDir => {}
                        other => p.push(other),
                    }
                }
                return Ok(p);
            }
            Err(_) => match (head.parent(), head.components().next_back()) {
                (Some(parent), Some(last)) => {
                    tail.push(last);
                    head = parent;
                }
                _ => return Ok(abs),
            },
        }
    }
}

/// A colour per component id, spread over hues so that neighbours differ.
fn component_color(c: u32) -> [u8; 3] {
    if c == IGNORED {
        return [70, 70, 70];
    }
    let h = (c as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
    let hue = (h % 360) as f32;
    let (s, v) = (0.75f32, 0.95f32);
    let cc = v * s;
    let x = cc * (1.0 - ((hue / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (hue / 60.0) as u32 {
        0 => (cc, x, 0.0),
        1 => (x, cc, 0.0),
        2 => (0.0, cc, x),
        3 => (0.0, x, cc),
        4 => (x, 0.0, cc),
        _ => (cc, 0.0, x),
    };
    let m = v - cc;
    [((r + m) * 255.0) as u8, ((g + m) * 255.0) as u8, ((b + m) * 255.0) as u8]
}

/// Fused sub-sequence holding `scan`, with its components.
fn fused_around(
    dataset: &Path,
    sequence: &str,
    scan: usize,
    fused: Option<usize>,
) -> Result<(FusedCloud, Components, LabelSpace, LessRule)> {
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let seq = ds.sequence(sequence)?;
    let space = ds.info.label_space;
    let (t, cfg, rule) = defaults(space);
    let t = fused.unwrap_or(t).max(1);
    if scan >= seq.len() {
        bail!("sequence {sequence} has {} scans, no scan {scan}", seq.len());
    }
    let j = scan / t;
    let range = j * t..((j + 1) * t).min(seq.len());
    let cloud = fuse_sequence(&seq, range, space)?;
    let comp = presegment(&cloud, &PresegConfig { seed: subsequence_seed(0, sequence, j), ..cfg });
    Ok((cloud, comp, space, rule))
}

/// What to draw and where: the sub-sequence holding `scan`, `extent` metres around its first sensor origin.
pub struct View<'a> {
    pub dataset: &'a Path,
    pub sequence: &'a str,
    pub scan: usize,
    pub fused: Option<usize>,
    pub extent: f32,
    pub size: u32,
    pub out: &'a Path,
}

/// Bird's-eye view of a fused sub-sequence coloured by component (ground cells and object components alike;
/// ignored points grey) or by label type (Fig. S1: sparse red, propagated green, weak-only blue, none grey).
pub fn render(v: &View<'_>, by_type: bool) -> Result<()> {
    let View { dataset, sequence, scan, fused, extent, size, out } = *v;
    let (cloud, comp, space, rule) = fused_around(dataset, sequence, scan, fused)?;
    let mut xy: Vec<[f32; 2]> = cloud.xyz.iter().map(|p| [p[0], p[1]]).collect();
    let span = format!("sequence {sequence}, scans {}..{}", cloud.scan_ids[0], cloud.scan_ids[cloud.n_scans() - 1] + 1);
    let (colors, title): (Vec<[u8; 3]>, String) = if by_type {
        let Some(truth) = cloud.labels.as_deref() else {
            bail!("colouring by label type needs ground-truth labels to simulate the annotator")
        };
        let clicks = label_components(truth, &comp.id, comp.len(), space.num_classes(), &rule, 0);
        let labels = derive(&cloud, Some((&comp.id, comp.len())), &clicks);
        let mut col = Vec::with_capacity(cloud.len());
        for l in &labels {
            for i in 0..l.sparse.len() {
                col.push(if l.propagated[i] != 0 {
                    [60, 190, 80]
                } else if l.weak[i] != 0 {
                    [70, 120, 230]
                } else {
                    [70, 70, 70]
                });
            }
        }
        // Clicks drawn last and as 3x3 marks so that a 0.1% share is visible at all.
        let px = 2.0 * extent / size as f32;
        for &p in &clicks.point {
            let q = cloud.xyz[p as usize];
            for dx in -1..=1 {
                for dy in -1..=1 {
                    xy.push([q[0] + dx as f32 * px, q[1] + dy as f32 * px]);
                    col.push([230, 40, 40]);
                }
            }
        }
        (col, format!("{span}: {} clicks; propagated green, weak blue, sparse red", clicks.len()))
    } else {
        (
            comp.id.iter().map(|&c| component_color(c)).collect(),
            format!("{span}: {} components ({} ground cells)", comp.len(), comp.n_ground()),
        )
    };
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    less_report::bev_image(&xy, &colors, extent, size, &title, out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// Peak resident memory of this process (Linux `VmHWM`), in MiB.
fn peak_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// `cargo xtask bench preseg`: one fused sub-sequence of a `kitti64` dataset, stage by stage.
pub fn bench(dataset: &Path, sequence: &str, fused: usize, repeats: usize) -> Result<()> {
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let seq = ds.sequence(sequence)?;
    let space = ds.info.label_space;
    let (_, cfg, _) = defaults(space);
    let fused = fused.min(seq.len()).max(1);
    let before = peak_mib();
    let mut best = [f64::INFINITY; 5];
    let mut n = 0;
    let mut comps = 0;
    for _ in 0..repeats.max(1) {
        let t0 = Instant::now();
        let cloud = fuse_sequence(&seq, 0..fused, space)?;
        let fuse_s = t0.elapsed().as_secs_f64();
        let c = presegment(&cloud, &cfg);
        n = cloud.len();
        comps = c.len();
        let t = c.timings;
        for (b, v) in best.iter_mut().zip([fuse_s, t.ground_s, t.connect_s, t.subdivide_s, fuse_s + t.total_s]) {
            *b = b.min(v);
        }
    }
    let mps = |s: f64| n as f64 / s / 1e6;
    println!(
        "{fused} fused scans of sequence {sequence}: {n} points, {comps} components, {} threads, best of {repeats}",
        rayon::current_num_threads()
    );
    for (name, s) in
        ["read + fuse", "ground (RANSAC)", "connected components", "subdivide + filter", "total"].iter().zip(best)
    {
        println!("{name:<22} {:>8.1} ms {:>8.2} M points/s", s * 1e3, mps(s));
    }
    println!("pre-segmentation alone: {:.2} M points/s", mps(best[1] + best[2] + best[3]));
    if let (Some(a), Some(b)) = (before, peak_mib()) {
        println!(
            "peak resident memory {b:.0} MiB (before the first fusion {a:.0} MiB): {:.0} bytes per point",
            (b - a).max(0.0) * 1048576.0 / n.max(1) as f64
        );
    }
    Ok(())
}

/// `bench teacher`: the multi-scan teacher's input (`distill::multi_scan`) for the first `centres` scans of a
/// sequence, with the teacher settings of the shipped Table 7 (`experiments/table7.toml`'s teacher row on the
/// default profile), one centre after another on one thread, the scans read beforehand.
pub fn bench_teacher(dataset: &Path, sequence: &str, centres: usize, repeats: usize) -> Result<()> {
    use less_core::distill::{multi_scan, neighbours, ScanRef};
    let file = crate::ctx::workspace_root().join("experiments/table7.toml");
    let exp = less_core::experiment::Experiment::load(&file)?;
    let teachers =
        exp.rows.iter().map(|row| exp.row_learning(&file, row, less_core::sim::RunProfile::Default).map(|l| l.teacher));
    let cfg = teachers
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .flatten()
        .next()
        .with_context(|| format!("{}: no row has a teacher", file.display()))?;
    let ds = Dataset::open(dataset).with_context(|| format!("opening {}", dataset.display()))?;
    let seq = ds.sequence(sequence)?;
    let centres = centres.min(seq.len()).max(1);
    let mut held = std::collections::BTreeMap::new();
    for t in 0..centres {
        for k in neighbours(&seq.times, t, &cfg) {
            if let std::collections::btree_map::Entry::Vacant(e) = held.entry(k) {
                e.insert(seq.read_scan(k)?.points);
            }
        }
    }
    let mut best = f64::INFINITY;
    let mut points = 0;
    for _ in 0..repeats.max(1) {
        let t0 = Instant::now();
        points = 0;
        for t in 0..centres {
            let m = multi_scan(&seq.poses, &seq.times, t, |k| ScanRef { points: &held[&k], labels: None }, &cfg);
            points += m.points.len();
        }
        best = best.min(t0.elapsed().as_secs_f64());
    }
    let others: usize = held.values().map(Vec::len).sum::<usize>() / held.len().max(1);
    println!(
        "teacher inputs of {centres} centre scans of sequence {sequence} ({} neighbours on each side {} s apart, {} of their points kept; {others} points a scan, {points} fused points in all), best of {repeats}",
        cfg.half_window, cfg.step_s, cfg.other_points
    );
    println!("{:.1} ms per centre scan on one thread", best * 1e3 / centres as f64);
    Ok(())
}

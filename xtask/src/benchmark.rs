//! Pictures of the benchmark for its report: a validation scan from above and as the sensor's range image,
//! coloured by class, and close-ups of a car, a cyclist and a pedestrian as point clouds.

use std::collections::HashMap;

use anyhow::{Context, Result};
use less_core::classes::{instance, semantic};
use less_core::sim::SensorModel;
use less_core::{LabelSpace, Scan};
use less_report::Figure;

use crate::ctx::Ctx;
use crate::data::Resolved;

/// Half the side of the bird's-eye view, metres, and its size in pixels.
const BEV_EXTENT_M: f32 = 50.0;
const BEV_PX: u32 = 1400;
/// Pixels per beam in the range image.
const RANGE_ROW_PX: u32 = 4;
/// Close-ups come from objects in this range (m) of the sensor: far enough to be seen whole, near enough to be
/// densely sampled.
const CLOSEUP_RANGE_M: std::ops::Range<f32> = 6.0..20.0;
/// Validation scans searched for close-up objects: every this many.
const CLOSEUP_EVERY: usize = 10;

/// The sensor that took the dataset's scans: the simulator's own, or the real dataset's (HDL-64E for
/// SemanticKITTI, HDL-32E for nuScenes).
fn sensor_of(r: &Resolved, space: LabelSpace) -> less_core::sim::Sensor {
    match &r.sim {
        Some(cfg) => cfg.sensor.sensor(),
        None => match space {
            LabelSpace::SemanticKitti => SensorModel::Kitti64.sensor(),
            LabelSpace::Nuscenes => SensorModel::Nusc32.sensor(),
        },
    }
}

/// The three close-up classes of a label space: a car, a cyclist, a pedestrian.
fn closeup_classes(space: LabelSpace) -> [&'static str; 3] {
    match space {
        LabelSpace::SemanticKitti => ["car", "bicyclist", "person"],
        LabelSpace::Nuscenes => ["car", "bicycle", "pedestrian"],
    }
}

/// Range image cells of a scan: each point in the beam nearest its elevation and the column of its azimuth.
/// Points are in the sensor frame, so elevation and azimuth are the ray's own.
fn range_cells(scan: &Scan, space: LabelSpace, sensor: &less_core::sim::Sensor) -> Vec<Option<[u8; 3]>> {
    let (rows, cols) = (sensor.elevations.len(), sensor.columns);
    let lut = space.lut();
    let mut cells = vec![None; rows * cols];
    for (k, p) in scan.points.iter().enumerate() {
        let el = p[2].atan2(p[0].hypot(p[1]));
        let row = sensor
            .elevations
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - el).abs().total_cmp(&(b.1 - el).abs()))
            .map(|(i, _)| i)
            .unwrap_or(0);
        // Azimuth 0 (straight ahead) in the middle of the picture, left of the car on the left.
        let az = (-p[1]).atan2(p[0]);
        let col = (((az / std::f32::consts::TAU + 0.5) * cols as f32) as usize).min(cols - 1);
        let rgb = match &scan.labels {
            Some(l) => space.rgb(lut[semantic(l[k]) as usize]),
            None => [(p[3] * 255.0) as u8; 3],
        };
        cells[row * cols + col] = Some(rgb);
    }
    cells
}

/// The object of class `id` with the most points in `CLOSEUP_RANGE_M` in any searched scan: its points, its
/// scan index and its distance.
fn closeup_object(
    seq: &less_core::dataset::Sequence,
    space: LabelSpace,
    id: u8,
) -> Result<Option<(Vec<[f32; 4]>, usize, f32)>> {
    let lut = space.lut();
    let mut best: Option<(Vec<[f32; 4]>, usize, f32)> = None;
    for i in (0..seq.len()).step_by(CLOSEUP_EVERY) {
        let scan = seq.read_scan(i)?;
        let Some(labels) = &scan.labels else { return Ok(None) };
        let mut objects: HashMap<u16, Vec<[f32; 4]>> = HashMap::new();
        for (p, &w) in scan.points.iter().zip(labels) {
            if lut[semantic(w) as usize] == id && instance(w) != 0 && CLOSEUP_RANGE_M.contains(&p[0].hypot(p[1])) {
                objects.entry(instance(w)).or_default().push(*p);
            }
        }
        // Ties go to the smallest instance id, so the pick does not depend on hash order.
        let pick = objects.into_iter().max_by(|a, b| a.1.len().cmp(&b.1.len()).then(b.0.cmp(&a.0)));
        if let Some((_, pts)) = pick {
            if best.as_ref().is_none_or(|b| pts.len() > b.0.len()) {
                let n = pts.len() as f32;
                let c: [f32; 3] = std::array::from_fn(|a| pts.iter().map(|p| p[a]).sum::<f32>() / n);
                let dist = c[0].hypot(c[1]);
                best = Some((pts, i, dist));
            }
        }
    }
    Ok(best)
}

/// An object's points turned about z so that their main horizontal direction runs along x: the side view
/// then shows a car's or a bicycle's length, whichever way it stood.
fn along_principal_axis(pts: &[[f32; 4]]) -> Vec<[f32; 3]> {
    let n = pts.len().max(1) as f32;
    let (mx, my) = (pts.iter().map(|p| p[0]).sum::<f32>() / n, pts.iter().map(|p| p[1]).sum::<f32>() / n);
    let (mut cxx, mut cyy, mut cxy) = (0.0f32, 0.0f32, 0.0f32);
    for p in pts {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        cxx += dx * dx;
        cyy += dy * dy;
        cxy += dx * dy;
    }
    let angle = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let (s, c) = angle.sin_cos();
    pts.iter().map(|p| [c * p[0] + s * p[1], -s * p[0] + c * p[1], p[2]]).collect()
}

/// Scans searched for the pictured one: every this many of the validation drive.
const PICTURE_EVERY: usize = 50;

/// The validation scan pictured: of every `PICTURE_EVERY`-th scan, the one in which the most classes have at
/// least 50 points (the earliest on ties), so the pictures show the label space rather than one bus.
fn showcase_scan(seq: &less_core::dataset::Sequence, space: LabelSpace) -> Result<usize> {
    let lut = space.lut();
    let mut best = (0usize, 0usize);
    for i in (0..seq.len()).step_by(PICTURE_EVERY) {
        let scan = seq.read_scan(i)?;
        let Some(labels) = &scan.labels else { return Ok(0) };
        let mut counts = vec![0usize; space.num_classes() + 1];
        for &w in labels {
            counts[lut[semantic(w) as usize] as usize] += 1;
        }
        let classes = counts[1..].iter().filter(|&&c| c >= 50).count();
        if classes > best.1 {
            best = (i, classes);
        }
    }
    Ok(best.0)
}

/// Bumped when the pictures change, so that their stored runs are drawn again.
const FIGURES_VERSION: u32 = 1;

#[derive(serde::Serialize)]
struct FiguresKey<'a> {
    version: u32,
    dataset: &'a str,
    identity: &'a str,
}

/// The benchmark's pictures of dataset `r` as report figures in `figures/`. They are drawn into a run of their
/// own (keyed by the data's identity) and copied from there, so a report of stored runs needs no data.
pub fn figures(ctx: &Ctx, r: &Resolved) -> Result<Vec<Figure>> {
    let store = less_core::runs::RunStore::new(ctx.out.join("runs"));
    let key = FiguresKey { version: FIGURES_VERSION, dataset: &r.name, identity: &r.identity };
    let outcome = store.get_or_run("benchmark-figures", &key, 0, |dir| draw(r, dir))?;
    if outcome.reused {
        eprintln!("table1: {}: reusing pictures {}", r.name, outcome.key);
    }
    let figures_dir = ctx.out.join("figures");
    std::fs::create_dir_all(&figures_dir).with_context(|| format!("creating {}", figures_dir.display()))?;
    outcome
        .metrics
        .into_iter()
        .map(|f| {
            let (from, to) = (outcome.dir.join(&f.png), figures_dir.join(&f.png));
            std::fs::copy(&from, &to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
            Ok(Figure { png: format!("figures/{}", f.png), ..f })
        })
        .collect()
}

/// Draws the pictures into `dir`; each figure's `png` is its file name there.
fn draw(r: &Resolved, dir: &std::path::Path) -> Result<Vec<Figure>> {
    let ds = r.open()?;
    let space = ds.info.label_space;
    let Some(val) = ds.info.val.first() else { return Ok(vec![]) };
    let seq = ds.sequence(val)?;
    if seq.is_empty() {
        return Ok(vec![]);
    }
    let stem = format!("benchmark-{}", r.paper);
    let index = showcase_scan(&seq, space)?;
    let scan = seq.read_scan(index)?;
    let mut out = Vec::new();

    let (xy, colors) = crate::tools::semantic_view(&scan, space);
    let title = format!("{}, sequence {val}, scan {index}: {} points", r.name, scan.len());
    let bev = format!("{stem}-bev.png");
    less_report::bev_image(&xy, &colors, BEV_EXTENT_M, BEV_PX, &title, &dir.join(&bev))?;
    out.push(Figure { caption: format!("{}: a validation scan from above ({BEV_EXTENT_M} m each way), coloured by class: of every {PICTURE_EVERY}th scan, the one showing the most classes.", r.name), png: bev, svg: None });

    let legend = format!("{stem}-legend.png");
    let entries: Vec<(String, [u8; 3])> =
        (1..=space.num_classes() as u8).map(|id| (space.class_name(id).to_string(), space.rgb(id))).collect();
    less_report::legend_image(&entries, &dir.join(&legend))?;
    out.push(Figure {
        caption: format!("{}: the class colours (the official palette).", r.name),
        png: legend,
        svg: None,
    });

    let sensor = sensor_of(r, space);
    let cells = range_cells(&scan, space, &sensor);
    let range = format!("{stem}-range.png");
    let title = format!(
        "{}: the same scan as the sensor sees it, {} beams x {} columns (straight ahead in the middle)",
        r.name,
        sensor.elevations.len(),
        sensor.columns
    );
    less_report::range_image(sensor.elevations.len(), sensor.columns, &cells, RANGE_ROW_PX, &title, &dir.join(&range))?;
    out.push(Figure {
        caption: format!("{}: range image of the scan above, coloured by class (black: no return).", r.name),
        png: range,
        svg: None,
    });

    for class in closeup_classes(space) {
        let Some(id) = space.class_id(class) else { continue };
        let Some((pts, i, dist)) = closeup_object(&seq, space, id)? else { continue };
        let rgb = space.rgb(id);
        // Shaded by remission, so the surfaces' materials show.
        let colors: Vec<[u8; 3]> =
            pts.iter().map(|p| rgb.map(|c| (c as f32 * (0.45 + 0.55 * p[3].clamp(0.0, 1.0))) as u8)).collect();
        let xyz = along_principal_axis(&pts);
        let png = format!("{stem}-{class}.png");
        let title = format!("{class}: {} points at {dist:.1} m (sequence {val}, scan {i})", pts.len());
        less_report::closeup_views(&xyz, &colors, 500, &title, &dir.join(&png))?;
        out.push(Figure {
            caption: format!("{}: the {class} with the most points at {} to {} m in the validation drive, from the side and from above (turned so that its length runs across).", r.name, CLOSEUP_RANGE_M.start, CLOSEUP_RANGE_M.end),
            png,
            svg: None,
        });
    }
    Ok(out)
}

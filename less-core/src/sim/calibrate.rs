//! Calibration of a city style against the real datasets' class shares (the paper's Table 1 and the official
//! SemanticKITTI point shares): many independent drives, one scan every few seconds, so the measured mix is
//! that of the style and not of one street. Only the data's own statistics are compared here, never a method's
//! results.

use std::collections::HashMap;

use sha2::{Digest, Sha256};

use super::scene::Scene;
use super::{cast_scan, sensor_pose, SimConfig, World};
use crate::classes::{instance, semantic};
use crate::stats::ClassStats;

/// Calibration drive `w` of `drive_s` seconds: its world, the static scene and the seed of its scans.
pub fn drive(cfg: &SimConfig, w: usize, drive_s: f64) -> (World, Scene, u64) {
    let d = Sha256::digest(format!("calibrate:{}:{w}", cfg.seed).as_bytes());
    let seed = u64::from_le_bytes(d[..8].try_into().expect("8 bytes"));
    let mut world = World::generate(seed, &cfg.style, drive_s + 1.0, false);
    let statics = Scene::new(std::mem::take(&mut world.statics));
    (world, statics, seed)
}

/// The scan at time `t` of a calibration drive.
pub fn sample_scan(cfg: &SimConfig, drive: &(World, Scene, u64), t: f64) -> crate::scan::Scan {
    let (world, statics, seed) = drive;
    let sensor = cfg.sensor.sensor();
    let pose = sensor_pose(world, &sensor, t);
    cast_scan(world, statics, &sensor, cfg.flavour, &pose, t, seed.wrapping_add((t * 1000.0) as u64))
}

/// Class statistics of `worlds` drives of `drive_s` seconds under `cfg`'s style and sensor, sampling one scan
/// every `every_s` seconds. The showcase street is never used, whatever `cfg.showcase` says.
pub fn class_mix(cfg: &SimConfig, worlds: usize, drive_s: f64, every_s: f64, progress: &indicatif::ProgressBar) -> ClassStats {
    let space = cfg.label_space();
    let lut = space.lut();
    let n = space.num_classes() + 1;
    let per_world = (drive_s / every_s).floor() as usize + 1;
    progress.set_length((worlds * per_world) as u64);
    let mut stats = ClassStats { label_space: Some(space), per_class: vec![0; n], ..Default::default() };
    let mut inst_points: HashMap<(u8, usize, u16), u64> = HashMap::new();
    for w in 0..worlds {
        let d = drive(cfg, w, drive_s);
        for k in 0..per_world {
            let scan = sample_scan(cfg, &d, k as f64 * every_s);
            stats.scans += 1;
            stats.points += scan.len() as u64;
            for &word in scan.labels.as_deref().unwrap_or(&[]) {
                let c = lut[semantic(word) as usize];
                stats.per_class[c as usize] += 1;
                if instance(word) != 0 && c != 0 {
                    *inst_points.entry((c, w, instance(word))).or_insert(0) += 1;
                }
            }
            progress.inc(1);
        }
    }
    (stats.instances, stats.largest_instance) = crate::stats::instance_summary(inst_points, n);
    stats
}

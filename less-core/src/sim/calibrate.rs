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

/// Longest calibration drive: an hour. The world is built along the whole route, so its size grows with the
/// drive; an hour is far beyond the 60 s default and any KITTI sequence (under 8 minutes).
pub const MAX_DRIVE_S: f64 = 3600.0;

/// Shortest interval between sampled scans: 10 ms, a tenth of a 10 Hz sensor turn. Finer sampling only
/// repeats nearly the same scan, and the interval bounds how many scans a drive samples.
pub const MIN_EVERY_S: f64 = 0.01;

/// Sampling parameters out of range, named by their command-line flags (`cargo xtask calibrate`).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrateError {
    #[error("--drive {0}: the drive length must be a finite number of seconds in [0, {MAX_DRIVE_S}]")]
    Drive(f64),
    #[error("--every {0}: the interval between sampled scans must be a finite number of seconds in [{MIN_EVERY_S}, {MAX_DRIVE_S}]")]
    Every(f64),
    #[error("--worlds 0: at least one drive is needed")]
    Worlds,
}

/// Checks a drive length (seconds).
pub fn check_drive(drive_s: f64) -> Result<(), CalibrateError> {
    // Written as a positive range test so that NaN fails it too.
    if drive_s.is_finite() && (0.0..=MAX_DRIVE_S).contains(&drive_s) {
        Ok(())
    } else {
        Err(CalibrateError::Drive(drive_s))
    }
}

/// Scans sampled per drive of `drive_s` seconds at one every `every_s` seconds, after checking both.
pub fn scans_per_drive(drive_s: f64, every_s: f64) -> Result<usize, CalibrateError> {
    check_drive(drive_s)?;
    if !(every_s.is_finite() && (MIN_EVERY_S..=MAX_DRIVE_S).contains(&every_s)) {
        return Err(CalibrateError::Every(every_s));
    }
    // At most MAX_DRIVE_S / MIN_EVERY_S + 1 = 360,001: no overflow.
    Ok((drive_s / every_s).floor() as usize + 1)
}

/// Calibration drive `w` of `drive_s` seconds: its world, the static scene and the seed of its scans.
pub fn drive(cfg: &SimConfig, w: usize, drive_s: f64) -> Result<(World, Scene, u64), CalibrateError> {
    check_drive(drive_s)?;
    let d = Sha256::digest(format!("calibrate:{}:{w}", cfg.seed).as_bytes());
    let seed = u64::from_le_bytes(d[..8].try_into().expect("8 bytes"));
    let spec = super::Drive { duration_s: drive_s + 1.0, showcase: false, edition: cfg.edition, min_instances: None };
    let mut world = World::generate(seed, &cfg.style, &spec);
    let statics = Scene::new(std::mem::take(&mut world.statics));
    Ok((world, statics, seed))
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
pub fn class_mix(
    cfg: &SimConfig,
    worlds: usize,
    drive_s: f64,
    every_s: f64,
    progress: &indicatif::ProgressBar,
) -> Result<ClassStats, CalibrateError> {
    let per_world = scans_per_drive(drive_s, every_s)?;
    if worlds == 0 {
        return Err(CalibrateError::Worlds);
    }
    let space = cfg.label_space();
    let lut = space.lut();
    let n = space.num_classes() + 1;
    progress.set_length((worlds as u64).saturating_mul(per_world as u64));
    let mut stats =
        ClassStats { label_space: Some(space), per_class: vec![0; n], moving: vec![0; n], ..Default::default() };
    let mut inst_points: HashMap<(u8, usize, u16), u64> = HashMap::new();
    for w in 0..worlds {
        let d = drive(cfg, w, drive_s)?;
        for k in 0..per_world {
            let scan = sample_scan(cfg, &d, k as f64 * every_s);
            stats.scans += 1;
            stats.points += scan.len() as u64;
            for &word in scan.labels.as_deref().unwrap_or(&[]) {
                let c = lut[semantic(word) as usize];
                stats.per_class[c as usize] += 1;
                stats.moving[c as usize] += space.is_moving_raw(semantic(word)) as u64;
                if instance(word) != 0 && c != 0 {
                    *inst_points.entry((c, w, instance(word))).or_insert(0) += 1;
                }
            }
            progress.inc(1);
        }
    }
    (stats.instances, stats.largest_instance) = crate::stats::instance_summary(inst_points, n);
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{Flavour, RunProfile};

    #[test]
    fn out_of_range_sampling_is_an_error_naming_the_flag() {
        let cfg = SimConfig::preset(Flavour::Kitti, RunProfile::Quick);
        let pb = indicatif::ProgressBar::hidden();
        for (drive_s, every, flag) in [
            (60.0, 0.0, "--every"),
            (60.0, -1.0, "--every"),
            (60.0, f64::NAN, "--every"),
            (60.0, 1e-300, "--every"),
            (f64::INFINITY, 4.0, "--drive"),
            (f64::NAN, 4.0, "--drive"),
            (-1.0, 4.0, "--drive"),
            (1e9, 4.0, "--drive"),
        ] {
            let e = class_mix(&cfg, 1, drive_s, every, &pb).unwrap_err();
            let msg = e.to_string();
            assert!(msg.starts_with(flag) && msg.contains('['), "{drive_s} {every}: {msg}");
            if flag == "--drive" {
                assert!(drive(&cfg, 0, drive_s).is_err());
            }
        }
        assert_eq!(class_mix(&cfg, 0, 1.0, 1.0, &pb).unwrap_err(), CalibrateError::Worlds);
        assert_eq!(scans_per_drive(MAX_DRIVE_S, MIN_EVERY_S).unwrap(), 360_001);
        assert_eq!(scans_per_drive(60.0, 4.0).unwrap(), 16);
    }
}

//! Test fixtures of the pre-segmentation: a synthetic street scanned by a 64-beam spinning LiDAR (a small ray
//! caster of its own, so these tests do not depend on the simulator's editions), and small clouds by hand.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::IGNORED;
use crate::classes::{label_word, LabelSpace};
use crate::fuse::{fuse, FusedCloud};
use crate::scan::Scan;

#[derive(Clone, Copy)]
enum Shape {
    /// Axis-aligned box: min, max.
    Box([f64; 3], [f64; 3]),
    /// Vertical cylinder: centre x, y, radius, z min, z max.
    Cylinder(f64, f64, f64, f64, f64),
    /// Sphere: centre, radius.
    Sphere([f64; 3], f64),
}

/// Raw SemanticKITTI ids used by the street.
const ROAD: u16 = 40;
const SIDEWALK: u16 = 48;
const BUILDING: u16 = 50;
const CAR: u16 = 10;
const POLE: u16 = 80;
const TRUNK: u16 = 71;
const VEGETATION: u16 = 70;

fn hit(shape: &Shape, o: [f64; 3], dir: [f64; 3]) -> Option<f64> {
    match *shape {
        Shape::Box(lo, hi) => {
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for a in 0..3 {
                let inv = 1.0 / dir[a];
                let (mut ta, mut tb) = ((lo[a] - o[a]) * inv, (hi[a] - o[a]) * inv);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                t0 = t0.max(ta);
                t1 = t1.min(tb);
            }
            (t0 <= t1 && t0 > 0.0).then_some(t0)
        }
        Shape::Cylinder(cx, cy, r, z0, z1) => {
            let (px, py) = (o[0] - cx, o[1] - cy);
            let a = dir[0] * dir[0] + dir[1] * dir[1];
            let b = 2.0 * (px * dir[0] + py * dir[1]);
            let c = px * px + py * py - r * r;
            let disc = b * b - 4.0 * a * c;
            if a == 0.0 || disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let z = o[2] + t * dir[2];
            (t > 0.0 && z >= z0 && z <= z1).then_some(t)
        }
        Shape::Sphere(c, r) => {
            let p = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
            let b = p[0] * dir[0] + p[1] * dir[1] + p[2] * dir[2];
            let cc = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] - r * r;
            let disc = b * b - cc;
            if disc < 0.0 {
                return None;
            }
            let t = -b - disc.sqrt();
            (t > 0.0).then_some(t)
        }
    }
}

fn street(rng: &mut ChaCha8Rng) -> Vec<(Shape, u16)> {
    let mut s = Vec::new();
    // Buildings on both sides, with gaps.
    for side in [-1.0f64, 1.0] {
        let mut x = -120.0;
        while x < 160.0 {
            let len = rng.random_range(10.0..30.0);
            let (y0, depth, h) =
                (rng.random_range(12.0..16.0), rng.random_range(8.0..15.0), rng.random_range(6.0..20.0));
            let (ya, yb) = if side > 0.0 { (y0, y0 + depth) } else { (-y0 - depth, -y0) };
            s.push((Shape::Box([x, ya, 0.0], [x + len, yb, h]), BUILDING));
            x += len + rng.random_range(2.0..8.0);
        }
    }
    // Parked cars along the kerbs, poles and trees on the sidewalks.
    for side in [-1.0f64, 1.0] {
        let mut x = -100.0;
        while x < 140.0 {
            let y = side * rng.random_range(4.5..5.5);
            s.push((Shape::Box([x, y - 0.9, 0.25], [x + 4.4, y + 0.9, 1.5]), CAR));
            x += rng.random_range(6.0..14.0);
        }
        let mut x = -100.0;
        while x < 140.0 {
            let y = side * rng.random_range(8.0..10.0);
            if rng.random_bool(0.5) {
                s.push((Shape::Cylinder(x, y, 0.12, 0.0, 6.0), POLE));
            } else {
                s.push((Shape::Cylinder(x, y, 0.25, 0.0, 3.0), TRUNK));
                s.push((Shape::Sphere([x, y, 4.5], 2.0), VEGETATION));
            }
            x += rng.random_range(8.0..20.0);
        }
    }
    s
}

/// `n_scans` scans of a 64-beam sensor (elevation +2 to -24.8 deg, `azimuth_steps` per turn, 80 m range,
/// 1.73 m above a flat street with 12 cm kerb-high sidewalks) driving along x at 1 m per scan, fused. About
/// 130k points per scan at 2048 azimuth steps; SemanticKITTI raw labels.
pub(super) fn street_cloud(n_scans: usize, azimuth_steps: usize, seed: u64) -> FusedCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut shapes = street(&mut rng);
    for side in [-1.0f64, 1.0] {
        let (ya, yb) = if side > 0.0 { (7.0, 12.0) } else { (-12.0, -7.0) };
        shapes.push((Shape::Box([-200.0, ya, -1.0], [250.0, yb, 0.12]), SIDEWALK));
    }
    let poses: Vec<Isometry3<f64>> = (0..n_scans)
        .map(|k| {
            let yaw = 0.01 * k as f64;
            Isometry3::from_parts(
                Translation3::new(k as f64, 0.3 * k as f64 * 0.1, 1.73),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            )
        })
        .collect();
    let scans: Vec<Scan> = poses
        .par_iter()
        .enumerate()
        .map(|(k, pose)| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (0xA5A5 + k as u64));
            let o = pose.translation.vector;
            let o = [o.x, o.y, o.z];
            let near: Vec<&(Shape, u16)> = shapes.iter().collect();
            let mut points = Vec::new();
            let mut labels = Vec::new();
            for beam in 0..64 {
                let elev = (2.0 - 26.8 * beam as f64 / 63.0).to_radians();
                for a in 0..azimuth_steps {
                    let az = std::f64::consts::TAU * (a as f64 + 0.5) / azimuth_steps as f64;
                    let local = [elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin()];
                    let w = pose.rotation * nalgebra::Vector3::from(local);
                    let dir = [w.x, w.y, w.z];
                    let mut best = if dir[2] < 0.0 { (-o[2] / dir[2], ROAD) } else { (f64::INFINITY, 0) };
                    for (shape, label) in &near {
                        if let Some(t) = hit(shape, o, dir) {
                            if t < best.0 {
                                best = (t, *label);
                            }
                        }
                    }
                    if best.0 > 80.0 {
                        continue;
                    }
                    let r = best.0 + rng.random_range(-0.015..0.015);
                    points.push([(local[0] * r) as f32, (local[1] * r) as f32, (local[2] * r) as f32, 0.5]);
                    labels.push(label_word(best.1, 0));
                }
            }
            Scan { points, labels: Some(labels) }
        })
        .collect();
    let mats: Vec<_> = poses.iter().map(|p| p.to_homogeneous()).collect();
    let ids: Vec<usize> = (0..n_scans).collect();
    fuse(&scans, &mats, &ids, LabelSpace::SemanticKitti)
}

pub(super) fn norm(p: [f32; 3]) -> f32 {
    (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
}

/// A dense 1 cm grid box of `nx x ny x nz` points with its corner at `c`.
pub(super) fn grid_box(c: [f32; 3], nx: usize, ny: usize, nz: usize) -> Vec<[f32; 3]> {
    let mut v = Vec::new();
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                v.push([c[0] + 0.01 * i as f32, c[1] + 0.01 * j as f32, c[2] + 0.01 * k as f32]);
            }
        }
    }
    v
}

pub(super) fn n_labels(l: &[u32]) -> usize {
    l.iter().filter(|&&x| x != IGNORED).map(|&x| x as usize + 1).max().unwrap_or(0)
}

/// A fused cloud of one scan at the origin holding `xyz`.
pub(super) fn cloud_of(xyz: Vec<[f32; 3]>) -> FusedCloud {
    let n = xyz.len();
    let range = xyz.iter().map(|&p| norm(p)).collect();
    FusedCloud {
        xyz,
        scan: vec![0; n],
        index: (0..n as u32).collect(),
        range,
        labels: None,
        instances: None,
        scan_ids: vec![0],
        scan_offsets: vec![0, n],
        origin: [0.0; 3],
        origins: vec![[0.0; 3]],
    }
}

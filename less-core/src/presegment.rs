//! Steps (b)-(d) of the LESS pre-segmentation (paper Sec. 3.3; hyper-parameters in supplement S.1): a fused
//! cloud ([`crate::fuse`], step (a)) is cut into component proposals that annotators label coarsely.
//!
//! * (b) [`detect_ground`]: the scene is cut into a 5 m x 5 m grid in xy and RANSAC fits a plane per cell
//!   (threshold 0.2 m); the ground points of one cell form one component.
//! * (c) [`connect`]: the remaining points are joined into connected components of the graph whose edges are
//!   the pairs with `|u - v| < max(r_u, r_v) * d`, r being each point's range to its own sensor (d = 0.01 for
//!   SemanticKITTI, 0.02 for nuScenes).
//! * (d) [`subdivide`] cuts components wider than 2 m (in x or y) along a 2 m grid, and [`drop_small`] ignores
//!   components with no more than 100 (nuScenes: 10) points.
//!
//! [`presegment`] runs the three steps and numbers the components: ground cells first, then objects, each
//! group by smallest point index, so the output depends only on the cloud and the config (not on the thread
//! count). Memory is linear in the points; points are grouped by u64 cell keys with counting or radix sorts.

use std::sync::atomic::{AtomicU32, Ordering::Relaxed};
use std::time::Instant;

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::classes::LabelSpace;
use crate::fuse::FusedCloud;

/// Component id of a point that belongs to no component (dropped as small, or not a finite point).
pub const IGNORED: u32 = u32::MAX;

/// Hyper-parameters of the pre-segmentation. Defaults are the paper's SemanticKITTI values (supplement S.1,
/// `tables.toml` `[hyperparameters]`); [`PresegConfig::nuscenes`] gives the nuScenes ones.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PresegConfig {
    /// Side of the square xy cells in which one ground plane is fitted, metres (paper: 5 m x 5 m).
    pub cell_m: f32,
    /// RANSAC inlier distance to the plane, metres (paper: 0.2 m).
    pub ransac_threshold_m: f32,
    /// Plane hypotheses tried per cell (each from 3 random points of the cell).
    pub ransac_iterations: u32,
    /// Hypotheses whose normal is further than this from vertical are rejected, degrees. Not in the paper,
    /// whose RANSAC is unconstrained, but plain RANSAC happily fits walls and facades in cells with little
    /// ground: on 5 fused 64-beam scans it found ground with precision 0.61 / recall 0.78, and with a 30
    /// degree limit 0.91 / 0.98 at no cost (measured on this project's 2-core machine). Roads do not slope by 30 deg.
    pub max_tilt_deg: f32,
    /// A cell with fewer points than this gets no ground plane, and a plane supported by fewer inliers is not
    /// accepted: three points always span a plane, so a handful of points in a cell (a pole top, a lone
    /// far-away return) would otherwise be called ground.
    pub min_ground_points: u32,
    /// Adaptive connectivity factor: u and v are connected when `|u - v| < max(r_u, r_v) * d`.
    pub d: f32,
    /// Non-ground components wider than this in x or y are cut into pieces of this size, metres.
    pub max_component_m: f32,
    /// Components with no more than this many points are ignored (ground cells included, see
    /// [`presegment`]).
    pub min_points: u32,
    /// Seed of the RANSAC hypotheses (each cell draws from its own stream, keyed by the cell).
    pub seed: u64,
    /// When set, a hypothesis with more than this share of the cell's points lying further than
    /// `ransac_threshold_m` *below* it is rejected: ground is the lowest surface of a cell. Not in the paper,
    /// and off by default (`None`, the paper's RANSAC). Without it, a cell where a dense vertical structure
    /// (a fence, a hedge, the foot of a facade) has more points in one 0.4 m horizontal band than the cell has
    /// ground points gets that band as its "ground": a near-horizontal plane through the structure wins on
    /// inliers. Sparse far ground then falls out of the ground and, its rings being further apart than the
    /// adaptive distance, forms one component per ring.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_below_share: Option<f32>,
}

impl crate::settings::Checked for PresegConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        use crate::settings::MAX_COUNT;
        r.positive("cell_m", self.cell_m as f64, "a cell side in metres");
        r.positive("ransac_threshold_m", self.ransac_threshold_m as f64, "a distance in metres");
        r.int("ransac_iterations", self.ransac_iterations as usize, 1, 1_000_000, "plane hypotheses per cell");
        r.real(
            "max_tilt_deg",
            self.max_tilt_deg as f64,
            (0.0, true),
            (90.0, false),
            "an angle from vertical in degrees",
        );
        // Three points always span a plane: fewer than three cannot support one.
        r.int("min_ground_points", self.min_ground_points as usize, 3, MAX_COUNT, "points");
        r.positive("d", self.d as f64, "the adaptive connectivity factor");
        r.positive("max_component_m", self.max_component_m as f64, "a size in metres");
        r.int("min_points", self.min_points as usize, 0, MAX_COUNT, "points");
        if let Some(b) = self.max_below_share {
            r.share("max_below_share", b as f64, false, true, "a share of a cell's points");
        }
    }
}

impl Default for PresegConfig {
    fn default() -> Self {
        PresegConfig {
            cell_m: 5.0,
            ransac_threshold_m: 0.2,
            ransac_iterations: 100,
            max_tilt_deg: 30.0,
            min_ground_points: 10,
            d: 0.01,
            max_component_m: 2.0,
            min_points: 100,
            seed: 0,
            max_below_share: None,
        }
    }
}

impl PresegConfig {
    /// The SemanticKITTI values (the default).
    pub fn semantic_kitti() -> Self {
        Self::default()
    }

    /// The nuScenes values: sparser 32-beam points, so d = 0.02 and components of more than 10 points kept.
    pub fn nuscenes() -> Self {
        PresegConfig { d: 0.02, min_points: 10, ..Self::default() }
    }

    /// The paper's values for a label space.
    pub fn for_space(space: LabelSpace) -> Self {
        match space {
            LabelSpace::SemanticKitti => Self::semantic_kitti(),
            LabelSpace::Nuscenes => Self::nuscenes(),
        }
    }
}

/// Wall-clock seconds of each stage of [`presegment`] (fusing is timed by its caller).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimings {
    pub ground_s: f64,
    pub connect_s: f64,
    /// Subdivision, the small-component filter and the final numbering.
    pub subdivide_s: f64,
    pub total_s: f64,
}

/// Component proposals of a fused cloud.
#[derive(Clone, Debug)]
pub struct Components {
    /// Component of each fused point, dense `0..len()`, or [`IGNORED`].
    pub id: Vec<u32>,
    /// Per component: whether it is a ground cell (those come first).
    pub is_ground_component: Vec<bool>,
    /// Points per component.
    pub sizes: Vec<u32>,
    pub timings: StageTimings,
}

impl Components {
    /// Number of components.
    pub fn len(&self) -> usize {
        self.sizes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sizes.is_empty()
    }

    /// Number of ground components (ids `0..n_ground()`).
    pub fn n_ground(&self) -> usize {
        self.is_ground_component.iter().take_while(|&&g| g).count()
    }

    /// Points that belong to some component.
    pub fn covered(&self) -> usize {
        self.sizes.iter().map(|&s| s as usize).sum()
    }
}

/// Result of ground detection.
#[derive(Clone, Debug, PartialEq)]
pub struct Ground {
    /// Whether each point is a RANSAC inlier of its cell's ground plane.
    pub is_ground: Vec<bool>,
    /// Ground component of each point (dense `0..n_cells`, numbered by smallest point index), or `u32::MAX`
    /// for non-ground points.
    pub cell: Vec<u32>,
    /// Number of cells with ground points.
    pub n_cells: usize,
}

/// Training ids of the ground classes: SemanticKITTI road, parking, sidewalk, other-ground, terrain; nuScenes
/// driveable surface, other flat, sidewalk, terrain.
pub fn ground_classes(space: LabelSpace) -> &'static [u8] {
    match space {
        LabelSpace::SemanticKitti => &[9, 10, 11, 12, 17],
        LabelSpace::Nuscenes => &[11, 12, 13, 14],
    }
}

/// Ground detection against the ground truth: (true positives, predicted ground, truly ground) over the
/// points whose class is not ignore (0); `predicted(i)` says whether point i was called ground, and a point is
/// truly ground when its class is in `ground_classes`. Counts, so they add up over sub-sequences.
pub fn ground_counts(labels: &[u8], predicted: impl Fn(usize) -> bool, ground_classes: &[u8]) -> (u64, u64, u64) {
    let mut is_class = [false; 256];
    for &c in ground_classes {
        is_class[c as usize] = true;
    }
    let (mut tp, mut pred, mut truth) = (0u64, 0u64, 0u64);
    for (i, &l) in labels.iter().enumerate() {
        if l == 0 {
            continue;
        }
        let (t, g) = (is_class[l as usize], predicted(i));
        tp += (t && g) as u64;
        pred += g as u64;
        truth += t as u64;
    }
    (tp, pred, truth)
}

/// Precision and recall from [`ground_counts`]; an empty denominator gives 0.
pub fn precision_recall((tp, pred, truth): (u64, u64, u64)) -> (f64, f64) {
    let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    (ratio(tp, pred), ratio(tp, truth))
}

/// Precision and recall of `ground.is_ground` against the cloud's labels (see [`ground_counts`]). `None`
/// when the cloud has no labels.
pub fn ground_quality(cloud: &FusedCloud, ground: &Ground, ground_classes: &[u8]) -> Option<(f64, f64)> {
    let labels = cloud.labels.as_ref()?;
    Some(precision_recall(ground_counts(labels, |i| ground.is_ground[i], ground_classes)))
}

// ---------------------------------------------------------------------------------------------------------
// Sorting and keys

/// Stable LSD radix sort of `keys` on their low `bits` bits; returns the permutation (indices into `keys`)
/// and the sorted keys.
fn radix_sort(keys: &[u64], bits: u32) -> (Vec<u32>, Vec<u64>) {
    const RADIX: u32 = 11;
    const BUCKETS: usize = 1 << RADIX;
    let n = keys.len();
    let passes = bits.div_ceil(RADIX).max(1) as usize;
    // All histograms in one read of the keys.
    let mut hist = vec![[0u32; BUCKETS]; passes];
    for &k in keys {
        for (p, h) in hist.iter_mut().enumerate() {
            h[((k >> (p as u32 * RADIX)) as usize) & (BUCKETS - 1)] += 1;
        }
    }
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut cur_keys = keys.to_vec();
    let mut tmp_order = vec![0u32; n];
    let mut tmp_keys = vec![0u64; n];
    for (p, h) in hist.iter_mut().enumerate() {
        if h.iter().any(|&c| c as usize == n) {
            continue; // every key has the same digit here
        }
        let mut sum = 0u32;
        for c in h.iter_mut() {
            let v = *c;
            *c = sum;
            sum += v;
        }
        let shift = p as u32 * RADIX;
        for i in 0..n {
            let k = cur_keys[i];
            let b = ((k >> shift) as usize) & (BUCKETS - 1);
            let dst = h[b] as usize;
            h[b] += 1;
            tmp_keys[dst] = k;
            tmp_order[dst] = order[i];
        }
        std::mem::swap(&mut cur_keys, &mut tmp_keys);
        std::mem::swap(&mut order, &mut tmp_order);
    }
    (order, cur_keys)
}

/// Groups the indices of `keys` by key, skipping keys equal to `u64::MAX`, for keys up to `max_key`: returns
/// the indices in key order (by index within a key) and where each key's run starts (`runs + 1` entries).
/// A counting sort when the key range is small, a radix sort otherwise.
fn sorted_runs(keys: &[u64], max_key: u64) -> (Vec<u32>, Vec<usize>) {
    let n = keys.len();
    if max_key < (4 * n as u64).max(1 << 16) {
        let mut pos = vec![0u32; max_key as usize + 1];
        for &k in keys.iter().filter(|&&k| k != u64::MAX) {
            pos[k as usize] += 1;
        }
        let mut starts = Vec::new();
        let mut sum = 0u32;
        for c in pos.iter_mut() {
            let v = *c;
            if v > 0 {
                starts.push(sum as usize);
            }
            *c = sum;
            sum += v;
        }
        starts.push(sum as usize);
        let mut order = vec![0u32; sum as usize];
        for (i, &k) in keys.iter().enumerate() {
            if k != u64::MAX {
                let p = &mut pos[k as usize];
                order[*p as usize] = i as u32;
                *p += 1;
            }
        }
        (order, starts)
    } else {
        let valid: Vec<u32> = (0..n as u32).filter(|&i| keys[i as usize] != u64::MAX).collect();
        let vk: Vec<u64> = valid.iter().map(|&i| keys[i as usize]).collect();
        let (o, sorted) = radix_sort(&vk, bits_for(max_key));
        let mut starts: Vec<usize> = (0..sorted.len()).filter(|&s| s == 0 || sorted[s] != sorted[s - 1]).collect();
        starts.push(sorted.len());
        (o.into_iter().map(|o| valid[o as usize]).collect(), starts)
    }
}

/// Smallest number of bits that holds `v`.
fn bits_for(v: u64) -> u32 {
    64 - v.leading_zeros()
}

/// Maps points to 3-D cell keys of side `h`: coordinates relative to `min`, shifted by one so that every
/// neighbour of an occupied cell has a key too, packed x | y | z with z in the low bits.
#[derive(Clone, Copy, Debug)]
struct KeySpace {
    min: [f64; 3],
    inv_h: f64,
    bits: [u32; 3],
    /// No axis is clamped. Then, for two key spaces with the same `min` whose cell sides differ by a power of
    /// two, every cell of the finer one lies inside one cell of the coarser one: the products with the
    /// inverse sides differ by an exact power-of-two scaling, and truncation commutes with it.
    exact: bool,
}

/// At most 21 bits per axis (63 in all); coordinates beyond are clamped, which merges far cells (more
/// candidate pairs to test) but never separates neighbours: clamping does not increase index differences.
const MAX_AXIS_BITS: u32 = 21;

impl KeySpace {
    fn new(min: [f32; 3], max: [f32; 3], h: f64) -> KeySpace {
        let inv_h = 1.0 / h;
        let mut bits = [0; 3];
        let mut exact = true;
        for a in 0..3 {
            let cells = ((max[a] as f64 - min[a] as f64) * inv_h).floor();
            let w =
                if cells.is_finite() && cells < (1u64 << MAX_AXIS_BITS) as f64 { cells as u64 + 3 } else { u64::MAX };
            exact &= bits_for(w) <= MAX_AXIS_BITS;
            bits[a] = bits_for(w).clamp(2, MAX_AXIS_BITS);
        }
        KeySpace { min: min.map(|v| v as f64), inv_h, bits, exact }
    }

    fn total_bits(&self) -> u32 {
        self.bits.iter().sum()
    }

    /// Cell coordinate of `v` (>= the minimum, so truncation is floor; `as` saturates), shifted by one.
    #[inline]
    fn coord(&self, v: f32, a: usize) -> u64 {
        let c = ((v as f64 - self.min[a]) * self.inv_h).max(0.0) as u64;
        (c + 1).min((1u64 << self.bits[a]) - 2)
    }

    #[inline]
    fn key(&self, p: [f32; 3]) -> u64 {
        (self.coord(p[0], 0) << (self.bits[1] + self.bits[2]))
            | (self.coord(p[1], 1) << self.bits[2])
            | self.coord(p[2], 2)
    }

    /// Key step of +1 cell in x and in y (+1 in z is 1).
    fn steps(&self) -> (u64, u64) {
        (1 << (self.bits[1] + self.bits[2]), 1 << self.bits[2])
    }
}

// ---------------------------------------------------------------------------------------------------------
// (b) ground

/// `v.floor() as i64` without the libm call that baseline x86-64 makes of `floor`.
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    t - ((t as f64) > v) as i64
}

fn cell_rng(seed: u64, cx: i64, cy: i64) -> ChaCha8Rng {
    let mut s = [0u8; 32];
    s[..8].copy_from_slice(&seed.to_le_bytes());
    s[8..16].copy_from_slice(&cx.to_le_bytes());
    s[16..24].copy_from_slice(&cy.to_le_bytes());
    s[24..].copy_from_slice(b"lessgrnd");
    ChaCha8Rng::from_seed(s)
}

/// Points whose signed distance `d` to the plane `n . p + c = 0` (`pl = [nx, ny, nz, c]`) passes `keep`.
#[inline]
fn count_where(xs: &[f32], ys: &[f32], zs: &[f32], pl: [f32; 4], keep: impl Fn(f32) -> bool) -> u32 {
    const W: usize = 8;
    let n = xs.len();
    let (ys, zs) = (&ys[..n], &zs[..n]);
    let hit = |x: f32, y: f32, z: f32| keep(pl[0] * x + pl[1] * y + pl[2] * z + pl[3]) as u32;
    // Fixed-width lanes so that the loop is vectorised.
    let mut lanes = [0u32; W];
    for ((x, y), z) in xs.chunks_exact(W).zip(ys.chunks_exact(W)).zip(zs.chunks_exact(W)) {
        for l in 0..W {
            lanes[l] += hit(x[l], y[l], z[l]);
        }
    }
    let tail = n - n % W;
    lanes.iter().sum::<u32>() + (tail..n).map(|i| hit(xs[i], ys[i], zs[i])).sum::<u32>()
}

/// Points within `thr` of the plane.
#[inline]
fn count_inliers(xs: &[f32], ys: &[f32], zs: &[f32], pl: [f32; 4], thr: f32) -> u32 {
    count_where(xs, ys, zs, pl, |d| d.abs() <= thr)
}

/// Points further than `thr` below the plane (`pl`'s normal points up).
#[inline]
fn count_below(xs: &[f32], ys: &[f32], zs: &[f32], pl: [f32; 4], thr: f32) -> u32 {
    count_where(xs, ys, zs, pl, |d| d < -thr)
}

/// Whether a plane passes [`PresegConfig::max_below_share`] on these points (always, when it is unset).
fn low_enough(xs: &[f32], ys: &[f32], zs: &[f32], pl: [f32; 4], cfg: &PresegConfig) -> bool {
    match cfg.max_below_share {
        None => true,
        Some(share) => count_below(xs, ys, zs, pl, cfg.ransac_threshold_m) as f64 <= share as f64 * xs.len() as f64,
    }
}

/// Hypotheses are scored on at most this many points of a cell (an even stride through the cell's points);
/// the chosen plane's inliers are then counted, refined and selected on all points.
pub const RANSAC_SCORE_POINTS: usize = 1024;

/// The ground plane of one cell (local coordinates) by RANSAC, refined by least squares; see [`detect_ground`].
fn fit_ground(xs: &[f32], ys: &[f32], zs: &[f32], cfg: &PresegConfig, rng: &mut ChaCha8Rng) -> Option<[f32; 4]> {
    let n = xs.len();
    if n < 3 || n < cfg.min_ground_points as usize {
        return None;
    }
    let sub: Option<[Vec<f32>; 3]> = (n > RANSAC_SCORE_POINTS).then(|| {
        let pick =
            |v: &[f32]| (0..RANSAC_SCORE_POINTS).map(|k| v[(2 * k + 1) * n / (2 * RANSAC_SCORE_POINTS)]).collect();
        [pick(xs), pick(ys), pick(zs)]
    });
    let (sx, sy, sz) = match &sub {
        Some([a, b, c]) => (a.as_slice(), b.as_slice(), c.as_slice()),
        None => (xs, ys, zs),
    };
    let cos_tilt = (cfg.max_tilt_deg as f64).to_radians().cos();
    let thr = cfg.ransac_threshold_m;
    let p = |i: usize| Vector3::new(xs[i] as f64, ys[i] as f64, zs[i] as f64);
    let mut best: Option<([f32; 4], u32)> = None;
    for _ in 0..cfg.ransac_iterations {
        let i = rng.random_range(0..n);
        let mut j = rng.random_range(0..n - 1);
        j += (j >= i) as usize;
        let (a, b) = (i.min(j), i.max(j));
        let mut k = rng.random_range(0..n - 2);
        k += (k >= a) as usize;
        k += (k >= b) as usize;
        let (p1, u, v) = (p(i), p(j) - p(i), p(k) - p(i));
        let cross = u.cross(&v);
        let len = cross.norm();
        if len.is_nan() || len <= 1e-9 * u.norm() * v.norm() || len == 0.0 {
            continue; // collinear sample
        }
        let mut nrm = cross / len;
        if nrm.z < 0.0 {
            nrm = -nrm;
        }
        if nrm.z < cos_tilt {
            continue; // too steep to be ground
        }
        let pl = [nrm.x as f32, nrm.y as f32, nrm.z as f32, -nrm.dot(&p1) as f32];
        let score = count_inliers(sx, sy, sz, pl, thr);
        if best.is_none_or(|(_, c)| score > c) && low_enough(sx, sy, sz, pl, cfg) {
            best = Some((pl, score));
        }
    }
    let pl = best?.0;
    let count = if sub.is_some() { count_inliers(xs, ys, zs, pl, thr) } else { best?.1 };
    if count < cfg.min_ground_points.max(3) {
        return None;
    }
    // Least squares on the inliers: the normal is the covariance's eigenvector of the smallest eigenvalue.
    // Sums of 1, x, y, z, xx, xy, xz, yy, yz, zz over the inliers.
    let mut acc = [0f64; 10];
    for i in 0..n {
        let (x, y, z) = (xs[i], ys[i], zs[i]);
        let w = ((pl[0] * x + pl[1] * y + pl[2] * z + pl[3]).abs() <= thr) as u32 as f64;
        let (x, y, z) = (x as f64, y as f64, z as f64);
        let terms = [1.0, x, y, z, x * x, x * y, x * z, y * y, y * z, z * z];
        for (a, t) in acc.iter_mut().zip(terms) {
            *a += w * t;
        }
    }
    let m = acc[0];
    let mean = Vector3::new(acc[1], acc[2], acc[3]) / m;
    #[rustfmt::skip]
    let second = Matrix3::new(
        acc[4], acc[5], acc[6],
        acc[5], acc[7], acc[8],
        acc[6], acc[8], acc[9],
    ) / m;
    let cov = second - mean * mean.transpose();
    let eig = SymmetricEigen::new(cov);
    let imin = eig.eigenvalues.imin();
    let mut nrm: Vector3<f64> = eig.eigenvectors.column(imin).into_owned();
    if nrm.z < 0.0 {
        nrm = -nrm;
    }
    let len = nrm.norm();
    if len.is_finite() && len > 0.0 {
        nrm /= len;
        if nrm.z >= cos_tilt {
            let refined = [nrm.x as f32, nrm.y as f32, nrm.z as f32, -nrm.dot(&mean) as f32];
            if count_inliers(xs, ys, zs, refined, thr) >= count && low_enough(xs, ys, zs, refined, cfg) {
                return Some(refined);
            }
        }
    }
    Some(pl)
}

/// Ground detection (paper Sec. 3.3 (b)): points are binned into `cfg.cell_m` squares of the fused frame's
/// xy plane and each cell gets a RANSAC plane.
///
/// RANSAC: `ransac_iterations` hypotheses, each the plane through 3 distinct random points of the cell, from a
/// ChaCha8 stream seeded by `cfg.seed` and the cell's integer coordinates (so a cell's result does not depend
/// on the rest of the cloud or on threads). Hypotheses steeper than `max_tilt_deg` are skipped; the one with
/// most inliers (distance <= `ransac_threshold_m`, first one on ties) wins. In cells of more than
/// [`RANSAC_SCORE_POINTS`] points the hypotheses are scored on an even subsample of that many (a few percent
/// of noise on an inlier share; 100 full passes over the dense cells under the sensor would cost more than
/// all the rest of the pre-segmentation). The winner is refined by least squares on all its inliers (the
/// covariance's smallest eigenvector through their mean), which is kept only if still within the tilt limit
/// and with at least as many inliers; the cell's ground points are the final plane's inliers. Cells with
/// fewer than `min_ground_points` points, or whose plane has fewer inliers, have no ground. Non-finite points
/// are never ground.
pub fn detect_ground(cloud: &FusedCloud, cfg: &PresegConfig) -> Ground {
    let n = cloud.len();
    let mut ground = Ground { is_ground: vec![false; n], cell: vec![u32::MAX; n], n_cells: 0 };
    if !(cfg.cell_m > 0.0 && cfg.cell_m.is_finite()) || n == 0 {
        return ground;
    }
    let inv = 1.0 / cfg.cell_m as f64;
    let lim = (1i64 << 30) as f64;
    const NONE: [i32; 2] = [i32::MIN; 2];
    let cells: Vec<[i32; 2]> = cloud
        .xyz
        .par_iter()
        .map(|p| {
            if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
                return NONE;
            }
            [
                floor_i64((p[0] as f64 * inv).clamp(-lim, lim)) as i32,
                floor_i64((p[1] as f64 * inv).clamp(-lim, lim)) as i32,
            ]
        })
        .collect();
    let (mut lo, mut hi) = ([i32::MAX; 2], [i32::MIN; 2]);
    for c in cells.iter().filter(|c| **c != NONE) {
        lo = [lo[0].min(c[0]), lo[1].min(c[1])];
        hi = [hi[0].max(c[0]), hi[1].max(c[1])];
    }
    if lo[0] > hi[0] {
        return ground; // no finite point
    }
    let wy = (hi[1] as i64 - lo[1] as i64 + 1) as u64;
    let keys: Vec<u64> = cells
        .par_iter()
        .map(|c| {
            if *c == NONE {
                u64::MAX
            } else {
                (c[0] as i64 - lo[0] as i64) as u64 * wy + (c[1] as i64 - lo[1] as i64) as u64
            }
        })
        .collect();
    let (order, starts) = sorted_runs(&keys, (hi[0] as i64 - lo[0] as i64 + 1) as u64 * wy - 1);
    drop(keys);

    let mut flags = vec![false; order.len()];
    let mut parts: Vec<&mut [bool]> = Vec::with_capacity(starts.len() - 1);
    let mut rest = flags.as_mut_slice();
    for w in starts.windows(2) {
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(w[1] - w[0]);
        parts.push(head);
        rest = tail;
    }
    parts.into_par_iter().enumerate().for_each(|(c, out)| {
        let members = &order[starts[c]..starts[c + 1]];
        let [cx, cy] = cells[members[0] as usize];
        let r = cloud.xyz[members[0] as usize];
        let mut xs = Vec::with_capacity(members.len());
        let mut ys = Vec::with_capacity(members.len());
        let mut zs = Vec::with_capacity(members.len());
        for &i in members {
            let p = cloud.xyz[i as usize];
            xs.push(p[0] - r[0]);
            ys.push(p[1] - r[1]);
            zs.push(p[2] - r[2]);
        }
        let mut rng = cell_rng(cfg.seed, cx as i64, cy as i64);
        if let Some(pl) = fit_ground(&xs, &ys, &zs, cfg, &mut rng) {
            for (k, o) in out.iter_mut().enumerate() {
                let dist = pl[0] * xs[k] + pl[1] * ys[k] + pl[2] * zs[k] + pl[3];
                *o = dist.abs() <= cfg.ransac_threshold_m;
            }
        }
    });
    // Ground cells numbered by their smallest ground point index.
    let mut firsts: Vec<(u32, usize)> = Vec::new();
    for c in 0..starts.len() - 1 {
        if let Some(k) = (starts[c]..starts[c + 1]).find(|&k| flags[k]) {
            firsts.push((order[k], c));
        }
    }
    firsts.sort_unstable();
    for (id, &(_, c)) in firsts.iter().enumerate() {
        for k in starts[c]..starts[c + 1] {
            if flags[k] {
                let i = order[k] as usize;
                ground.is_ground[i] = true;
                ground.cell[i] = id as u32;
            }
        }
    }
    ground.n_cells = firsts.len();
    ground
}

// ---------------------------------------------------------------------------------------------------------
// (c) connected components

/// Union-find over elements `0..n`, shared between threads: a root is linked only under a smaller root (by
/// compare-and-swap), so parents only point to smaller ancestors (no cycles, whatever the interleaving);
/// path halving writes an ancestor with a plain store, which a race can only make less compressed.
struct UnionFind {
    parent: Vec<AtomicU32>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind { parent: (0..n as u32).into_par_iter().map(AtomicU32::new).collect() }
    }

    #[inline]
    fn parent(&self, x: u32) -> u32 {
        self.parent[x as usize].load(Relaxed)
    }

    #[inline]
    fn find(&self, mut x: u32) -> u32 {
        loop {
            let p = self.parent(x);
            if p == x {
                return x;
            }
            let gp = self.parent(p);
            if gp == p {
                return p;
            }
            self.parent[x as usize].store(gp, Relaxed);
            x = gp;
        }
    }

    /// Joins the sets of `a` and `b`; returns the (current) root of the union.
    #[inline]
    fn union(&self, mut a: u32, mut b: u32) -> u32 {
        loop {
            a = self.find(a);
            b = self.find(b);
            if a == b {
                return a;
            }
            let (hi, lo) = if a > b { (a, b) } else { (b, a) };
            if self.parent[hi as usize].compare_exchange(hi, lo, Relaxed, Relaxed).is_ok() {
                return lo;
            }
        }
    }
}

/// Range band of a point: `r <= 2^L` metres (band 0: r <= 1 m). Exact, from the f32 exponent.
#[inline]
fn band_of(r: f32) -> u32 {
    if r.is_nan() || r <= 1.0 {
        return 0;
    }
    let b = r.to_bits();
    let e = ((b >> 23) & 0xff) as i32 - 127;
    let frac = b & 0x7f_ffff;
    (e + (frac != 0) as i32).clamp(0, MAX_BAND as i32) as u32
}

/// Bands above this share its cell size (2^60 m: only to keep the arithmetic finite).
const MAX_BAND: u32 = 60;

/// The cell of band L is `2^L * d` times this, so that every threshold of the band is strictly below the cell
/// side whatever the rounding of the key arithmetic.
const CELL_MARGIN: f64 = 1.001;

/// Points of one range band sorted by their cell of side (largest threshold of the band); struct of arrays.
struct Grid {
    space: KeySpace,
    /// Sorted distinct cell keys and, `cells + 1` long, where each cell's points start.
    keys: Vec<u64>,
    start: Vec<u32>,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// Threshold `r * d` of each point.
    t: Vec<f32>,
    /// Original point index.
    id: Vec<u32>,
    /// Union-find element of this grid's first point: elements are grid positions, bands one after another,
    /// so that neighbouring points have neighbouring parent entries.
    base: u32,
    /// One-hash Bloom filter of the occupied cells dilated by one cell: a key not in it has no occupied
    /// neighbour (the test of points of lower bands against this one).
    bloom: Vec<u64>,
    bloom_bits: u32,
}

#[inline]
fn bloom_slot(key: u64, bits: u32) -> (usize, u64) {
    let h = key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> (64 - bits);
    ((h >> 6) as usize, 1u64 << (h & 63))
}

impl Grid {
    fn build(members: &[u32], xyz: &[[f32; 3]], t: &[f32], space: KeySpace, base: u32) -> Grid {
        let keys: Vec<u64> = members.iter().map(|&i| space.key(xyz[i as usize])).collect();
        let (order, sorted) = radix_sort(&keys, space.total_bits());
        drop(keys);
        let m = members.len();
        let (mut x, mut y, mut z, mut tt, mut id) = (
            Vec::with_capacity(m),
            Vec::with_capacity(m),
            Vec::with_capacity(m),
            Vec::with_capacity(m),
            Vec::with_capacity(m),
        );
        let mut cell_keys = Vec::new();
        let mut start = Vec::new();
        for (s, (&o, &k)) in order.iter().zip(&sorted).enumerate() {
            if cell_keys.last() != Some(&k) {
                cell_keys.push(k);
                start.push(s as u32);
            }
            let i = members[o as usize];
            let p = xyz[i as usize];
            x.push(p[0]);
            y.push(p[1]);
            z.push(p[2]);
            tt.push(t[i as usize]);
            id.push(i);
        }
        start.push(m as u32);
        let bloom_bits = bits_for((cell_keys.len() as u64 * 27 * 4).max(64) - 1).clamp(6, 40);
        let mut bloom = vec![0u64; 1usize << (bloom_bits - 6)];
        let (sx, sy) = space.steps();
        for &k in &cell_keys {
            let base = k - sx - sy - 1;
            for dx in 0..3 {
                for dy in 0..3 {
                    for dz in 0..3 {
                        let (w, b) = bloom_slot(base + dx * sx + dy * sy + dz, bloom_bits);
                        bloom[w] |= b;
                    }
                }
            }
        }
        Grid { space, keys: cell_keys, start, x, y, z, t: tt, id, base, bloom, bloom_bits }
    }

    fn cells(&self) -> usize {
        self.keys.len()
    }

    #[inline]
    fn may_neighbour(&self, key: u64) -> bool {
        let (w, b) = bloom_slot(key, self.bloom_bits);
        self.bloom[w] & b != 0
    }

    /// Cells with keys in `lo..=hi`, searching forward from cell `from`.
    #[inline]
    fn cell_run(&self, from: usize, lo: u64, hi: u64) -> std::ops::Range<usize> {
        let mut a = from;
        while a < self.keys.len() && self.keys[a] < lo {
            a += 1;
        }
        let mut b = a;
        while b < self.keys.len() && self.keys[b] <= hi {
            b += 1;
        }
        a..b
    }

    #[inline]
    fn points(&self, cell: usize) -> std::ops::Range<usize> {
        self.start[cell] as usize..self.start[cell + 1] as usize
    }

    #[inline]
    fn point(&self, i: usize) -> [f32; 4] {
        [self.x[i], self.y[i], self.z[i], self.t[i]]
    }
}

const BLOCK: usize = 32;

/// Hit flags (0/1) of point `p` against `len <= BLOCK` points of `g` from `from`, and whether any is set.
#[inline]
fn block_hits(g: &Grid, from: usize, len: usize, p: [f32; 4], hit: &mut [u8; BLOCK]) -> bool {
    let (bx, by, bz, bt) =
        (&g.x[from..from + len], &g.y[from..from + len], &g.z[from..from + len], &g.t[from..from + len]);
    let mut any = false;
    for k in 0..len {
        let (dx, dy, dz) = (bx[k] - p[0], by[k] - p[1], bz[k] - p[2]);
        let t = p[3].max(bt[k]);
        let h = dx * dx + dy * dy + dz * dz < t * t;
        hit[k] = h as u8;
        any |= h;
    }
    any
}

/// Tests point `p` (x, y, z, threshold; union-find element `pid`) against the points `range` of `g` and joins
/// every hit that is not yet in its set. `root` caches a recent root of `pid` (`u32::MAX` until needed).
#[inline]
fn join_hits(g: &Grid, range: std::ops::Range<usize>, p: [f32; 4], pid: u32, root: &mut u32, uf: &UnionFind) {
    let mut off = range.start;
    let mut hit = [0u8; BLOCK];
    while off < range.end {
        let len = BLOCK.min(range.end - off);
        if block_hits(g, off, len, p, &mut hit) {
            // Visit the set bytes eight at a time (bit 8j marks byte j).
            for (w, word) in hit[..len.next_multiple_of(8)].chunks_exact(8).enumerate() {
                let mut bits = u64::from_le_bytes(word.try_into().unwrap());
                while bits != 0 {
                    let k = w * 8 + (bits.trailing_zeros() / 8) as usize;
                    bits &= bits - 1;
                    if k >= len {
                        break;
                    }
                    let q = g.base + (off + k) as u32;
                    if *root == u32::MAX {
                        *root = uf.find(pid);
                    }
                    if uf.parent(q) != *root {
                        *root = uf.union(*root, q);
                    }
                }
            }
        }
        off += len;
    }
}

/// First point of `range` in `g` that `p` reaches, if any.
#[inline]
fn first_hit(g: &Grid, range: std::ops::Range<usize>, p: [f32; 4]) -> Option<usize> {
    let mut off = range.start;
    let mut hit = [0u8; BLOCK];
    while off < range.end {
        let len = BLOCK.min(range.end - off);
        if block_hits(g, off, len, p, &mut hit) {
            return hit[..len].iter().position(|&h| h != 0).map(|k| off + k);
        }
        off += len;
    }
    None
}

/// Every point of `xs` (grid `gx`) not yet in the set of `ys` (grid `gy`, known to lie in one set) gets one
/// edge into it, if any point of `ys` is in reach.
#[inline]
fn join_into_one(gx: &Grid, xs: std::ops::Range<usize>, gy: &Grid, ys: std::ops::Range<usize>, uf: &UnionFind) {
    let y0 = gy.base + ys.start as u32;
    for xi in xs {
        let xid = gx.base + xi as u32;
        if uf.find(xid) == uf.find(y0) {
            continue;
        }
        if let Some(q) = first_hit(gy, ys.clone(), gx.point(xi)) {
            uf.union(xid, gy.base + q as u32);
        }
    }
}

/// Joins the points `a` of grid `ga` with the points of cell `b` of grid `gb` wherever they are in reach.
/// `a_one` / `b_one` say that a side is known to lie in one set: then only one edge into it is needed, so a
/// side already in the other's set is skipped and the search stops at the first hit. Every pair that is
/// neither tested nor skipped this way is between points already in the same set, so the result is exact.
#[inline]
fn join_sets(ga: &Grid, a: std::ops::Range<usize>, a_one: bool, gb: &Grid, b: usize, b_one: bool, uf: &UnionFind) {
    let bp = gb.points(b);
    let (a0, b0) = (ga.base + a.start as u32, gb.base + bp.start as u32);
    match (a_one, b_one) {
        (true, true) => {
            if uf.find(a0) == uf.find(b0) {
                return;
            }
            for pi in a {
                if let Some(q) = first_hit(gb, bp.clone(), ga.point(pi)) {
                    uf.union(ga.base + pi as u32, gb.base + q as u32);
                    return;
                }
            }
        }
        (false, true) => join_into_one(ga, a, gb, bp, uf),
        (true, false) => join_into_one(gb, bp, ga, a, uf),
        (false, false) => {
            for pi in a {
                let mut root = u32::MAX;
                join_hits(gb, bp.clone(), ga.point(pi), ga.base + pi as u32, &mut root, uf);
            }
        }
    }
}

/// Chunks of about `n / (16 * threads)` (at least `min`) for parallel loops over cells.
fn chunks(n: usize, min: usize) -> (usize, usize) {
    let chunk = (n / (16 * rayon::current_num_threads())).max(min);
    (chunk, n.div_ceil(chunk))
}

/// Pairs within one band. First every cell against itself; a cell whose points then share one set is marked
/// (`one`). Then every cell against its 13 "forward" neighbours (+z in its own column, then the 4 columns
/// (0,+1), (+1,-1), (+1,0), (+1,+1) over z-1..=z+1, found with forward-only cursors) by [`join_sets`].
/// Returns the marks.
fn join_within(g: &Grid, uf: &UnionFind) -> Vec<bool> {
    let nc = g.cells();
    let mut one = vec![false; nc];
    if nc == 0 {
        return one;
    }
    let (chunk, _) = chunks(nc, 64);
    one.par_chunks_mut(chunk).enumerate().for_each(|(c, marks)| {
        for (k, mark) in marks.iter_mut().enumerate() {
            let r = g.points(c * chunk + k);
            for pi in r.clone() {
                let mut root = u32::MAX;
                join_hits(g, pi + 1..r.end, g.point(pi), g.base + pi as u32, &mut root, uf);
            }
            let r0 = uf.find(g.base + r.start as u32);
            *mark = r.clone().all(|pi| uf.find(g.base + pi as u32) == r0);
        }
    });
    let (sx, sy) = g.space.steps();
    // Offsets from a cell key to the z-1 cell of each forward column.
    let offs = [sy - 1, sx - sy - 1, sx - 1, sx + sy - 1];
    let one_ref = &one;
    (0..nc.div_ceil(chunk)).into_par_iter().for_each(|c| {
        let (lo, hi) = (c * chunk, ((c + 1) * chunk).min(nc));
        let first = g.keys[lo];
        let mut cur = offs.map(|o| g.keys.partition_point(|&k| k < first + o));
        for ci in lo..hi {
            let key = g.keys[ci];
            let a = g.points(ci);
            if ci + 1 < nc && g.keys[ci + 1] == key + 1 {
                join_sets(g, a.clone(), one_ref[ci], g, ci + 1, one_ref[ci + 1], uf);
            }
            for (j, &o) in offs.iter().enumerate() {
                let cells = g.cell_run(cur[j], key + o, key + o + 2);
                cur[j] = cells.start;
                for b in cells {
                    join_sets(g, a.clone(), one_ref[ci], g, b, one_ref[b], uf);
                }
            }
        }
    });
    one
}

/// Pairs between a lower band `low` and a higher band `high` (whose threshold is then the larger): the points
/// of each low cell, grouped by the high cell they fall in (usually all of them), are joined with the 27
/// cells around that high cell, unless the Bloom filter says there are none.
fn join_across(low: &Grid, low_one: &[bool], high: &Grid, high_one: &[bool], uf: &UnionFind) {
    let nc = low.cells();
    let (sx, sy) = high.space.steps();
    let (chunk, n_chunks) = chunks(nc, 64);
    (0..n_chunks).into_par_iter().for_each(|c| {
        for (ci, &low_one) in low_one.iter().enumerate().take(((c + 1) * chunk).min(nc)).skip(c * chunk) {
            let r = low.points(ci);
            let mut s = r.start;
            while s < r.end {
                let key = high.space.key([low.x[s], low.y[s], low.z[s]]);
                let mut e = s + 1;
                if low.space.exact {
                    e = r.end; // the low cell lies in one high cell
                    debug_assert_eq!(high.space.key([low.x[e - 1], low.y[e - 1], low.z[e - 1]]), key);
                } else {
                    while e < r.end && high.space.key([low.x[e], low.y[e], low.z[e]]) == key {
                        e += 1;
                    }
                }
                if high.may_neighbour(key) {
                    for dx in 0..3u64 {
                        for dy in 0..3u64 {
                            let col = key + dx * sx + dy * sy - sx - sy - 1;
                            let from = high.keys.partition_point(|&k| k < col);
                            for b in high.cell_run(from, col, col + 2) {
                                join_sets(low, s..e, low_one, high, b, high_one[b], uf);
                            }
                        }
                    }
                }
                s = e;
            }
        }
    });
}

/// Exact connected components of the points with `mask` set (paper Sec. 3.3 (c)): u and v are joined when
/// `|u - v| < max(r_u, r_v) * d` (strict, as in the paper), computed in f32 exactly as
/// `dx*dx + dy*dy + dz*dz < t*t` with `t = max(r_u, r_v) * d`.
///
/// Returns a dense label per point, `0..k` numbered by each component's smallest point index, and `u32::MAX`
/// for points not in the mask (and for non-finite points or ranges, which join nothing). Ranges are distances
/// (negative ones count as 0). `d <= 0` (or not finite) joins nothing.
///
/// Method: points are put in range bands `r in (2^(L-1), 2^L]` m; band L is hashed into cubic cells of side
/// `2^L * d` (slightly more), the band's largest threshold, as sorted u64 cell keys. A pair in the same band is
/// then in the same or adjacent cells and is tested once, from the lower cell of the two; a pair across bands
/// has the threshold of the higher band, so the lower point looks at the 27 cells around it in the higher
/// band's grid (after a Bloom-filter test that rejects the usual case of no such cell nearby). Cells are about
/// one threshold wide wherever a point's own sensor sees it, so a cell holds a handful of points. Only
/// connectivity is wanted, not every edge: a cell whose points are one set after its internal pairs is
/// handled as a whole, so a neighbouring cell (or point) already in its set is skipped and otherwise the
/// search stops at the first hit (`join_sets`). Hits are joined in a lock-free union-find shared by the
/// rayon tasks; the partition does not depend on the order of the unions, and the final numbering by smallest
/// index makes the labels identical for any thread count.
pub fn connect(xyz: &[[f32; 3]], range: &[f32], mask: &[bool], d: f32) -> Vec<u32> {
    let n = xyz.len();
    assert_eq!(range.len(), n, "connect: one range per point");
    assert_eq!(mask.len(), n, "connect: one mask flag per point");
    assert!(n < u32::MAX as usize, "connect: too many points for u32 labels");
    let valid = |i: usize| mask[i] && range[i].is_finite() && xyz[i].iter().all(|v| v.is_finite());
    let mut labels = vec![u32::MAX; n];
    if !(d > 0.0 && d.is_finite()) {
        // Nothing is joined: every valid point is its own component.
        let mut next = 0;
        for (i, l) in labels.iter_mut().enumerate() {
            if valid(i) {
                *l = next;
                next += 1;
            }
        }
        return labels;
    }
    let t: Vec<f32> = range.par_iter().map(|&r| r.max(0.0) * d).collect();
    // Bucket the valid points by band, in index order.
    let mut bands: Vec<Vec<u32>> = Vec::new();
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for i in 0..n {
        if !valid(i) {
            continue;
        }
        let b = band_of(range[i]) as usize;
        if bands.len() <= b {
            bands.resize_with(b + 1, Vec::new);
        }
        bands[b].push(i as u32);
        for a in 0..3 {
            lo[a] = lo[a].min(xyz[i][a]);
            hi[a] = hi[a].max(xyz[i][a]);
        }
    }
    let mut bases = Vec::with_capacity(bands.len());
    let mut m = 0u32;
    for b in &bands {
        bases.push(m);
        m += b.len() as u32;
    }
    let grids: Vec<Option<Grid>> = bands
        .par_iter()
        .enumerate()
        .map(|(b, members)| {
            (!members.is_empty()).then(|| {
                let h = (2f64).powi(b as i32) * d as f64 * CELL_MARGIN;
                Grid::build(members, xyz, &t, KeySpace::new(lo, hi, h), bases[b])
            })
        })
        .collect();
    drop(bands);
    let present: Vec<&Grid> = grids.iter().flatten().collect();
    let uf = UnionFind::new(m as usize);
    let one: Vec<Vec<bool>> = present.iter().map(|g| join_within(g, &uf)).collect();
    for (k, low) in present.iter().enumerate() {
        for (h, high) in present.iter().enumerate().skip(k + 1) {
            join_across(low, &one[k], high, &one[h], &uf);
        }
    }
    // Root element of each point, then components numbered by their smallest point index.
    let mut root_of = vec![u32::MAX; n];
    for g in &present {
        let roots: Vec<u32> = (g.base..g.base + g.id.len() as u32).into_par_iter().map(|e| uf.find(e)).collect();
        for (&i, r) in g.id.iter().zip(roots) {
            root_of[i as usize] = r;
        }
    }
    let mut label_of_root = vec![u32::MAX; m as usize];
    let mut next = 0u32;
    for (l, &r) in labels.iter_mut().zip(&root_of) {
        if r != u32::MAX {
            let lr = &mut label_of_root[r as usize];
            if *lr == u32::MAX {
                *lr = next;
                next += 1;
            }
            *l = *lr;
        }
    }
    labels
}

// ---------------------------------------------------------------------------------------------------------
// (d) subdivision and the small-component filter

/// Renumbers labels densely by smallest point index (first occurrence), keeping [`IGNORED`].
fn renumber_by_first(labels: &mut [u32], n_labels: usize) -> usize {
    let mut map = vec![u32::MAX; n_labels];
    let mut next = 0u32;
    for l in labels.iter_mut() {
        if *l == IGNORED {
            continue;
        }
        let m = &mut map[*l as usize];
        if *m == u32::MAX {
            *m = next;
            next += 1;
        }
        *l = *m;
    }
    next as usize
}

/// Subdivides large components (paper Sec. 3.3 (d); supplement: "subdivided along the xy axes to ensure each
/// component is within 2 m x 2 m"). `labels` are dense component labels (as from [`connect`]) or [`IGNORED`].
/// A component whose x or y extent exceeds `max_m` is cut by a `max_m` grid anchored at its own minimum x and
/// y, so every piece spans less than `max_m` in x and in y (pieces are grid squares: a piece may hold several
/// disjoint fragments of the component). Smaller components are kept whole. Returns dense labels numbered by
/// smallest point index. `max_m <= 0` subdivides nothing.
pub fn subdivide(xyz: &[[f32; 3]], labels: &[u32], max_m: f32) -> Vec<u32> {
    assert_eq!(xyz.len(), labels.len(), "subdivide: one label per point");
    let n_comp = labels.iter().filter(|&&l| l != IGNORED).map(|&l| l as usize + 1).max().unwrap_or(0);
    let mut out = labels.to_vec();
    if n_comp == 0 {
        return out;
    }
    let mut bb = vec![[f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY]; n_comp];
    for (p, &l) in xyz.iter().zip(labels) {
        if l != IGNORED {
            let b = &mut bb[l as usize];
            *b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
        }
    }
    let split = |b: &[f32; 4]| max_m > 0.0 && (b[2] - b[0] > max_m || b[3] - b[1] > max_m);
    if !bb.iter().any(split) {
        renumber_by_first(&mut out, n_comp);
        return out;
    }
    let m = max_m as f64;
    let piece = |v: f32, lo: f32| (((v as f64 - lo as f64) / m) as u64).min(u16::MAX as u64);
    let (mut wx, mut wy) = (0u64, 0u64);
    for b in bb.iter().filter(|b| split(b)) {
        wx = wx.max(piece(b[2], b[0]));
        wy = wy.max(piece(b[3], b[1]));
    }
    let (bx, by) = (bits_for(wx), bits_for(wy));
    // Only the points of split components are grouped by piece; the others keep their component.
    let members: Vec<u32> = (0..labels.len() as u32)
        .filter(|&i| labels[i as usize] != IGNORED && split(&bb[labels[i as usize] as usize]))
        .collect();
    let keys: Vec<u64> = members
        .par_iter()
        .map(|&i| {
            let (p, l) = (xyz[i as usize], labels[i as usize]);
            let b = &bb[l as usize];
            ((l as u64) << (bx + by)) | (piece(p[0], b[0]) << by) | piece(p[1], b[1])
        })
        .collect();
    let (order, starts) = sorted_runs(&keys, ((n_comp as u64) << (bx + by)) - 1);
    let pieces = starts.len() - 1;
    for (piece, w) in starts.windows(2).enumerate() {
        for &k in &order[w[0]..w[1]] {
            out[members[k as usize] as usize] = (n_comp + piece) as u32;
        }
    }
    renumber_by_first(&mut out, n_comp + pieces);
    out
}

/// Drops components with no more than `min_points` points (set to [`IGNORED`]) and renumbers the rest densely,
/// keeping their order. Returns the new labels and the size of each kept component.
pub fn drop_small(labels: &[u32], min_points: u32) -> (Vec<u32>, Vec<u32>) {
    let n_comp = labels.iter().filter(|&&l| l != IGNORED).map(|&l| l as usize + 1).max().unwrap_or(0);
    let mut sizes = vec![0u32; n_comp];
    for &l in labels.iter().filter(|&&l| l != IGNORED) {
        sizes[l as usize] += 1;
    }
    let mut map = vec![IGNORED; n_comp];
    let mut kept = Vec::new();
    for (c, &s) in sizes.iter().enumerate() {
        if s > min_points {
            map[c] = kept.len() as u32;
            kept.push(s);
        }
    }
    let out = labels.par_iter().map(|&l| if l == IGNORED { IGNORED } else { map[l as usize] }).collect();
    (out, kept)
}

/// The whole pre-segmentation of a fused cloud: [`detect_ground`], [`connect`] on the other points,
/// [`subdivide`] of the object components, and [`drop_small`].
///
/// Ground cells are whole components (the paper's 2 m subdivision is stated for non-ground components) but
/// are subject to the `min_points` rule like every component: the paper ignores "small components with no
/// more than 100 points" without exception, and a ground cell that small is a sliver at the edge of the
/// fused cloud. Numbering: ground cells first, then object pieces, each group by smallest point index.
pub fn presegment(cloud: &FusedCloud, cfg: &PresegConfig) -> Components {
    let t0 = Instant::now();
    let ground = detect_ground(cloud, cfg);
    let t1 = Instant::now();
    let mask: Vec<bool> = ground.is_ground.par_iter().map(|&g| !g).collect();
    let objects = connect(&cloud.xyz, &cloud.range, &mask, cfg.d);
    let t2 = Instant::now();
    let ((ground_ids, ground_sizes), (object_ids, object_sizes)) = rayon::join(
        || drop_small(&ground.cell, cfg.min_points),
        || drop_small(&subdivide(&cloud.xyz, &objects, cfg.max_component_m), cfg.min_points),
    );
    let g = ground_sizes.len() as u32;
    let id = ground_ids
        .par_iter()
        .zip(&object_ids)
        .map(|(&a, &b)| {
            if a != IGNORED {
                a
            } else if b != IGNORED {
                g + b
            } else {
                IGNORED
            }
        })
        .collect();
    let mut is_ground_component = vec![true; ground_sizes.len()];
    is_ground_component.resize(ground_sizes.len() + object_sizes.len(), false);
    let mut sizes = ground_sizes;
    sizes.extend(object_sizes);
    let t3 = Instant::now();
    let secs = |a: Instant, b: Instant| (b - a).as_secs_f64();
    Components {
        id,
        is_ground_component,
        sizes,
        timings: StageTimings {
            ground_s: secs(t0, t1),
            connect_s: secs(t1, t2),
            subdivide_s: secs(t2, t3),
            total_s: secs(t0, t3),
        },
    }
}

// ---------------------------------------------------------------------------------------------------------
// Synthetic street for benches

/// A synthetic fused cloud for benches and tests: a street scanned by a 64-beam spinning LiDAR.
pub mod bench {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rayon::prelude::*;

    use super::{presegment, PresegConfig, StageTimings};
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
    pub fn street_cloud(n_scans: usize, azimuth_steps: usize, seed: u64) -> FusedCloud {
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

    /// Median timings of `repeats` runs of [`presegment`] on `cloud`.
    pub fn time_presegment(cloud: &FusedCloud, cfg: &PresegConfig, repeats: usize) -> StageTimings {
        let mut runs: Vec<StageTimings> = (0..repeats.max(1)).map(|_| presegment(cloud, cfg).timings).collect();
        runs.sort_by(|a, b| a.total_s.total_cmp(&b.total_s));
        runs[runs.len() / 2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Labels by brute force: all pairs, the same f32 expression, numbered by smallest index.
    fn brute_force(xyz: &[[f32; 3]], range: &[f32], mask: &[bool], d: f32) -> Vec<u32> {
        let n = xyz.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        for u in 0..n {
            for v in u + 1..n {
                if !(mask[u] && mask[v]) {
                    continue;
                }
                let (dx, dy, dz) = (xyz[v][0] - xyz[u][0], xyz[v][1] - xyz[u][1], xyz[v][2] - xyz[u][2]);
                let t = range[u].max(range[v]) * d;
                if dx * dx + dy * dy + dz * dz < t * t {
                    let (a, b) = (find(&mut parent, u), find(&mut parent, v));
                    parent[a.max(b)] = a.min(b);
                }
            }
        }
        let mut labels = vec![u32::MAX; n];
        let mut next = 0;
        for i in 0..n {
            if mask[i] {
                let r = find(&mut parent, i);
                labels[i] = if r == i {
                    next += 1;
                    next - 1
                } else {
                    labels[r]
                };
            }
        }
        labels
    }

    fn norm(p: [f32; 3]) -> f32 {
        (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
    }

    /// A dense 1 cm grid box of `nx x ny x nz` points with its corner at `c`.
    fn grid_box(c: [f32; 3], nx: usize, ny: usize, nz: usize) -> Vec<[f32; 3]> {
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

    fn n_labels(l: &[u32]) -> usize {
        l.iter().filter(|&&x| x != IGNORED).map(|&x| x as usize + 1).max().unwrap_or(0)
    }

    #[test]
    fn two_boxes_split_one_cm_beyond_the_threshold_and_join_just_below_it() {
        let d = 0.01f32;
        let a = grid_box([10.0, 0.0, 0.0], 11, 11, 6);
        let a_max_x = a.iter().map(|p| p[0]).fold(f32::MIN, f32::max);
        let run = |gap: f32| {
            let b = grid_box([a_max_x + gap, 0.0, 0.0], 11, 11, 6);
            let xyz: Vec<[f32; 3]> = a.iter().chain(&b).copied().collect();
            let range: Vec<f32> = xyz.iter().map(|&p| norm(p)).collect();
            let tau_max = range.iter().fold(0f32, |m, &r| m.max(r)) * d;
            let labels = connect(&xyz, &range, &vec![true; xyz.len()], d);
            assert_eq!(labels, brute_force(&xyz, &range, &vec![true; xyz.len()], d));
            (n_labels(&labels), tau_max)
        };
        // The largest threshold of any pair is max range * d (about 0.104 m): 1 cm more separates the boxes.
        let (_, tau_max) = run(0.5);
        let (k, _) = run(tau_max + 0.01);
        assert_eq!(k, 2, "gap {} > every threshold", tau_max + 0.01);
        // The facing points at range r_u = 10.1 (y = z = 0) have threshold >= r_u * d: 1 mm less joins.
        let tau_face = norm([a_max_x, 0.0, 0.0]) * d;
        let (k, _) = run(tau_face - 0.001);
        assert_eq!(k, 1, "gap {} < threshold {tau_face}", tau_face - 0.001);
    }

    #[test]
    fn the_threshold_is_strict() {
        // d = 0.25 and r = 2 give t = 0.5 exactly; a pair exactly 0.5 apart is not joined.
        let xyz = [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 5.0, 0.0], [0.5f32.next_down(), 5.0, 0.0]];
        let labels = connect(&xyz, &[2.0; 4], &[true; 4], 0.25);
        assert_eq!(labels, vec![0, 1, 2, 2]);
    }

    #[test]
    fn the_adaptive_threshold_grows_with_range() {
        // Two pairs 15 cm apart: at 5 m the threshold is 5 cm, at 30 m it is 30 cm.
        let xyz = [[5.0, 0.0, 0.0], [5.0, 0.15, 0.0], [30.0, 0.0, 0.0], [30.0, 0.15, 0.0]];
        let range: Vec<f32> = xyz.iter().map(|&p| norm(p)).collect();
        let labels = connect(&xyz, &range, &[true; 4], 0.01);
        assert_eq!(labels, vec![0, 1, 2, 2]);
        // The max of the two ranges counts: a near point next to a far-seen one joins it.
        let labels = connect(&xyz[..2], &[5.0, 30.0], &[true; 2], 0.01);
        assert_eq!(labels, vec![0, 0]);
    }

    #[test]
    fn connect_equals_brute_force_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in 0..6 {
            let n = 2000;
            let mut xyz = Vec::with_capacity(n);
            let mut range = Vec::with_capacity(n);
            let d = if case % 2 == 0 { 0.01 } else { 0.02 };
            match case / 2 {
                // Uniform in a box, ranges unrelated to position (every pair of bands meets).
                0 => {
                    for _ in 0..n {
                        xyz.push([
                            rng.random_range(0.0..20.0),
                            rng.random_range(0.0..20.0),
                            rng.random_range(0.0..3.0),
                        ]);
                        range.push(rng.random_range(0.5..70.0) / (1.0 + (case % 2) as f32));
                    }
                }
                // Blobs at mixed distances from the sensor, ranges from the geometry.
                1 => {
                    let centres: Vec<[f32; 3]> = (0..25)
                        .map(|_| {
                            let r = rng.random_range(1.0f32..70.0);
                            let a = rng.random_range(0.0f32..std::f32::consts::TAU);
                            [r * a.cos(), r * a.sin(), rng.random_range(-1.0..2.0)]
                        })
                        .collect();
                    for i in 0..n {
                        let c = centres[i % centres.len()];
                        let s = 0.02 * norm(c);
                        let p = [
                            c[0] + rng.random_range(-s..s),
                            c[1] + rng.random_range(-s..s),
                            c[2] + rng.random_range(-s..s),
                        ];
                        xyz.push(p);
                        range.push(norm(p));
                    }
                }
                // Several sensors: ranges to one of three origins.
                _ => {
                    let origins = [[0.0f32, 0.0, 0.0], [3.0, 1.0, 0.0], [8.0, -2.0, 0.5]];
                    for i in 0..n {
                        let p =
                            [rng.random_range(-2.0..10.0), rng.random_range(-4.0..4.0), rng.random_range(-1.0..1.0)];
                        let o = origins[i % 3];
                        xyz.push(p);
                        range.push(norm([p[0] - o[0], p[1] - o[1], p[2] - o[2]]) * 3.0 / (1.0 + (case % 2) as f32));
                    }
                }
            }
            let mask: Vec<bool> = (0..n).map(|_| rng.random_bool(0.9)).collect();
            let got = connect(&xyz, &range, &mask, d);
            let want = brute_force(&xyz, &range, &mask, d);
            let k = n_labels(&want);
            let mut sizes = vec![0usize; k];
            want.iter().filter(|&&l| l != IGNORED).for_each(|&l| sizes[l as usize] += 1);
            let (largest, pairs) = (sizes.iter().max().copied().unwrap_or(0), sizes.iter().filter(|&&s| s > 1).count());
            assert!(
                largest < n / 2 && pairs > 20,
                "case {case}: {k} components, largest {largest}, {pairs} non-trivial"
            );
            assert_eq!(got, want, "case {case}");
        }
    }

    #[test]
    fn connect_is_exact_when_cell_keys_are_clamped() {
        // d = 1e-6 makes cells of micrometres: 200 m need more than 2^21 cells per axis, so keys are clamped
        // and lower bands are matched to higher ones point by point.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut xyz = Vec::new();
        for _ in 0..30 {
            let c: [f32; 3] = [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0), rng.random_range(0.0..1.0)];
            for _ in 0..50 {
                xyz.push(c.map(|v| v + rng.random_range(-2e-5..2e-5)));
            }
        }
        for k in 0..10 {
            xyz.push([100.0 + 10.0 * k as f32, 0.0, 0.0]);
        }
        let range: Vec<f32> = (0..xyz.len()).map(|_| rng.random_range(1.0..8.0)).collect();
        assert!(!KeySpace::new([0.0; 3], [190.0, 1.0, 1.0], 8e-6 * CELL_MARGIN).exact);
        let mask = vec![true; xyz.len()];
        let want = brute_force(&xyz, &range, &mask, 1e-6);
        assert!(n_labels(&want) > 40 && n_labels(&want) < xyz.len() - 200, "{} components", n_labels(&want));
        assert_eq!(connect(&xyz, &range, &mask, 1e-6), want);
    }

    #[test]
    fn connect_skips_masked_and_non_finite_points() {
        let xyz = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [f32::NAN, 0.0, 0.0], [0.02, 0.0, 0.0]];
        let labels = connect(&xyz, &[10.0, 10.0, 10.0, f32::INFINITY], &[true, true, true, true], 0.01);
        assert_eq!(labels, vec![0, 0, IGNORED, IGNORED]);
        let labels = connect(&xyz[..2], &[10.0; 2], &[false, true], 0.01);
        assert_eq!(labels, vec![IGNORED, 0]);
        assert_eq!(connect(&xyz[..2], &[10.0; 2], &[true; 2], 0.0), vec![0, 1]);
    }

    /// A 40 m x 40 m plane sloping 4 degrees along x, 15 cm grid, +-2 cm noise; and an 8 m high wall on it
    /// across cells x 20..25, y 10..30.
    fn slope_and_wall() -> (FusedCloud, usize) {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let slope = 4f32.to_radians().tan();
        let mut xyz = Vec::new();
        for i in 0..267 {
            for j in 0..267 {
                let (x, y) = (0.075 + 0.15 * i as f32, 0.075 + 0.15 * j as f32);
                xyz.push([x, y, slope * x - 1.7 + rng.random_range(-0.02..0.02)]);
            }
        }
        let n_plane = xyz.len();
        for j in 0..100 {
            for k in 0..40 {
                let (x, y) = (22.5 + rng.random_range(-0.02..0.02), 10.1 + 0.2 * j as f32);
                xyz.push([x, y, slope * 22.5 - 1.7 + 0.1 + 0.2 * k as f32]);
            }
        }
        (cloud_of(xyz), n_plane)
    }

    fn cloud_of(xyz: Vec<[f32; 3]>) -> FusedCloud {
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

    #[test]
    fn a_sloped_plane_is_ground_in_every_cell_and_a_wall_on_it_is_not() {
        let (cloud, n_plane) = slope_and_wall();
        let g = detect_ground(&cloud, &PresegConfig::default());
        let plane = g.is_ground[..n_plane].iter().filter(|&&x| x).count() as f64 / n_plane as f64;
        let wall_n = cloud.len() - n_plane;
        let wall = g.is_ground[n_plane..].iter().filter(|&&x| !x).count() as f64 / wall_n as f64;
        assert!(plane >= 0.98, "plane points ground: {plane}");
        assert!(wall >= 0.95, "wall points not ground: {wall}");
        assert_eq!(g.n_cells, 64, "every 5 m cell of the 40 m square has ground");
        // Ground components are cells: one id per cell, numbered by smallest point index.
        let mut seen = vec![false; g.n_cells];
        let mut next = 0;
        for &c in g.cell.iter().filter(|&&c| c != u32::MAX) {
            if !seen[c as usize] {
                assert_eq!(c, next);
                seen[c as usize] = true;
                next += 1;
            }
        }
    }

    #[test]
    fn the_tilt_limit_keeps_a_lone_wall_from_being_ground() {
        // A cell holding only a facade (x = 52.5 +- 2 cm): plain RANSAC calls most of it ground.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let xyz: Vec<[f32; 3]> = (0..24 * 40)
            .map(|i| [52.5 + rng.random_range(-0.02..0.02), 0.1 + 0.2 * (i % 24) as f32, -1.6 + 0.2 * (i / 24) as f32])
            .collect();
        let cloud = cloud_of(xyz);
        let g = detect_ground(&cloud, &PresegConfig::default());
        assert_eq!(g.n_cells, 0);
        let plain = detect_ground(&cloud, &PresegConfig { max_tilt_deg: 90.0, ..PresegConfig::default() });
        let share = plain.is_ground.iter().filter(|&&x| x).count() as f64 / cloud.len() as f64;
        assert!(share > 0.9, "plain RANSAC: {share} of the wall is ground");
    }

    #[test]
    fn a_dense_fence_over_sparse_ground_takes_the_ground_unless_planes_must_be_lowest() {
        // One 5 m cell: 300 ground points (z = -1.6, as far ground is sparse) and a 1 m fence along
        // y = 2.5 (z -1.6 .. -0.6) with 2000 points. A horizontal plane through the fence's middle holds
        // about 40% of the fence (800 points), more than the ground's 300 plus the fence's foot; a plane
        // tilted across the cell does better still, cutting the fence's band and a strip of the ground.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut xyz: Vec<[f32; 3]> = (0..300)
            .map(|_| [rng.random_range(0.1..4.9), rng.random_range(0.1..4.9), -1.6 + rng.random_range(-0.02..0.02)])
            .collect();
        xyz.extend(
            (0..2000).map(|_| {
                [rng.random_range(0.1..4.9), 2.5 + rng.random_range(-0.02..0.02), rng.random_range(-1.6..-0.6)]
            }),
        );
        let cloud = cloud_of(xyz);
        let ground_share = |g: &Ground| g.is_ground[..300].iter().filter(|&&x| x).count() as f64 / 300.0;
        let fence_mid =
            |g: &Ground| (300..2300).filter(|&i| g.is_ground[i] && cloud.xyz[i][2] > -1.2).count() as f64 / 2000.0;
        let paper = detect_ground(&cloud, &PresegConfig::default());
        assert!(ground_share(&paper) < 0.5, "the paper's RANSAC keeps {} of the ground", ground_share(&paper));
        assert!(fence_mid(&paper) > 0.2, "and takes {} of the fence as ground", fence_mid(&paper));
        let lowest = detect_ground(&cloud, &PresegConfig { max_below_share: Some(0.05), ..PresegConfig::default() });
        assert!(ground_share(&lowest) > 0.98, "with the guard: {} of the ground", ground_share(&lowest));
        assert_eq!(fence_mid(&lowest), 0.0, "and none of the fence above its foot");
    }

    #[test]
    fn small_cells_get_no_ground() {
        let xyz: Vec<[f32; 3]> = (0..9).map(|i| [0.5 * i as f32 / 9.0, 0.3, -1.7]).collect();
        let g = detect_ground(&cloud_of(xyz.clone()), &PresegConfig::default());
        assert_eq!(g.n_cells, 0);
        let mut more = xyz;
        more.push([0.2, 0.1, -1.7]);
        let g = detect_ground(&cloud_of(more), &PresegConfig::default());
        assert_eq!(g.n_cells, 1);
    }

    #[test]
    fn a_component_of_101_points_is_kept_and_one_of_100_dropped() {
        let labels: Vec<u32> = (0..201).map(|i| if i < 101 { 1 } else { 0 }).collect();
        let (out, sizes) = drop_small(&labels, 100);
        assert_eq!(sizes, vec![101]);
        assert!(out[..101].iter().all(|&l| l == 0) && out[101..].iter().all(|&l| l == IGNORED));
        // Through the whole pipeline (ground off): a 101-point and a 100-point blob at 10 m.
        let mut xyz = grid_box([10.0, 0.0, 0.0], 10, 10, 1);
        xyz.push([10.0, 0.0, 0.01]);
        xyz.extend(grid_box([10.0, 5.0, 0.0], 10, 10, 1));
        let cfg = PresegConfig { min_ground_points: u32::MAX, ..PresegConfig::default() };
        let c = presegment(&cloud_of(xyz), &cfg);
        assert_eq!(c.sizes, vec![101]);
        assert_eq!(c.is_ground_component, vec![false]);
        assert!(c.id[..101].iter().all(|&l| l == 0) && c.id[101..].iter().all(|&l| l == IGNORED));
    }

    #[test]
    fn subdivision_bounds_every_piece_to_2_m() {
        // A 9.95 m x 3 m wall (one component), an L of 4 m x 4 m, and a 1.5 m box left whole.
        let mut xyz = Vec::new();
        let mut labels = Vec::new();
        for i in 0..200 {
            for k in 0..30 {
                xyz.push([0.05 * i as f32, 0.1 * (k % 3) as f32 + 20.0, 0.1 * k as f32]);
                labels.push(0);
            }
        }
        for i in 0..80 {
            xyz.push([30.0 + 0.05 * i as f32, 0.0, 0.0]);
            xyz.push([30.0, 0.05 * i as f32, 0.0]);
            labels.extend([1, 1]);
        }
        for i in 0..30 {
            xyz.push([-10.0 + 0.05 * i as f32, -10.0 + 0.05 * i as f32, 0.0]);
            labels.push(2);
        }
        let out = subdivide(&xyz, &labels, 2.0);
        let k = n_labels(&out);
        let mut bb = vec![[f32::MAX, f32::MAX, f32::MIN, f32::MIN]; k];
        for (p, &l) in xyz.iter().zip(&out) {
            let b = &mut bb[l as usize];
            *b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
        }
        for b in &bb {
            assert!(b[2] - b[0] <= 2.0 && b[3] - b[1] <= 2.0, "piece {b:?}");
        }
        // Wall: x 0..9.95 in 5 pieces; L: pieces (0,0), (1,0), (0,1); box: whole.
        assert_eq!(k, 5 + 3 + 1);
        let box_labels: std::collections::BTreeSet<u32> = out[xyz.len() - 30..].iter().copied().collect();
        assert_eq!(box_labels.len(), 1);
        // Numbered by smallest point index, no piece mixes two components.
        assert_eq!(out[0], 0);
        for l in 0..k as u32 {
            let comps: std::collections::BTreeSet<u32> =
                out.iter().zip(&labels).filter(|(&o, _)| o == l).map(|(_, &c)| c).collect();
            assert_eq!(comps.len(), 1);
        }
        assert_eq!(subdivide(&xyz, &labels, 0.0), labels);
    }

    #[test]
    fn presegment_is_deterministic_across_runs_and_thread_counts() {
        let cloud = bench::street_cloud(2, 1024, 5);
        let cfg = PresegConfig::default();
        let a = presegment(&cloud, &cfg);
        let b = presegment(&cloud, &cfg);
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| presegment(&cloud, &cfg));
        let two = pool(2).install(|| presegment(&cloud, &cfg));
        for c in [&b, &one, &two] {
            assert_eq!(a.id, c.id);
            assert_eq!(a.sizes, c.sizes);
            assert_eq!(a.is_ground_component, c.is_ground_component);
        }
        assert!(a.n_ground() > 10 && a.len() > a.n_ground() + 10, "{} components, {} ground", a.len(), a.n_ground());
        // Dense ids, sizes that match, ground first.
        let mut counts = vec![0u32; a.len()];
        for &i in a.id.iter().filter(|&&i| i != IGNORED) {
            counts[i as usize] += 1;
        }
        assert_eq!(counts, a.sizes);
        assert!(a.sizes.iter().all(|&s| s > cfg.min_points));
        // Another seed changes the RANSAC draws but hardly the ground.
        let (g, h) = (detect_ground(&cloud, &cfg), detect_ground(&cloud, &PresegConfig { seed: 99, ..cfg.clone() }));
        assert_ne!(g, h);
        let same = g.is_ground.iter().zip(&h.is_ground).filter(|(x, y)| x == y).count() as f64 / cloud.len() as f64;
        // (Cells where a car roof or a canopy outnumbers the visible road can go either way.)
        assert!(same > 0.9, "{same}");
    }

    #[test]
    fn ground_quality_on_the_synthetic_street() {
        let cloud = bench::street_cloud(1, 512, 1);
        let g = detect_ground(&cloud, &PresegConfig::default());
        let (p, r) = ground_quality(&cloud, &g, ground_classes(LabelSpace::SemanticKitti)).unwrap();
        // The lowest 20 cm of every wall, pole and trunk are RANSAC inliers: precision stays below 1.
        assert!(p > 0.9 && r > 0.97, "precision {p} recall {r}");
        assert!(ground_quality(&cloud_of(vec![[0.0; 3]]), &g, &[9]).is_none());
    }

    #[test]
    fn ground_classes_are_the_flat_classes() {
        let k = LabelSpace::SemanticKitti;
        let names: Vec<&str> = ground_classes(k).iter().map(|&c| k.class_name(c)).collect();
        assert_eq!(names, ["road", "parking", "sidewalk", "other-ground", "terrain"]);
        let s = LabelSpace::Nuscenes;
        let names: Vec<&str> = ground_classes(s).iter().map(|&c| s.class_name(c)).collect();
        assert_eq!(names, ["drivable-surface", "other-flat", "sidewalk", "terrain"]);
    }

    #[test]
    fn config_defaults_and_serde() {
        let c = PresegConfig::default();
        assert_eq!((c.cell_m, c.ransac_threshold_m, c.d, c.max_component_m, c.min_points), (5.0, 0.2, 0.01, 2.0, 100));
        let n = PresegConfig::nuscenes();
        assert_eq!((n.d, n.min_points), (0.02, 10));
        let parsed: PresegConfig = toml::from_str("d = 0.02\nmin_points = 10").unwrap();
        assert_eq!(parsed, n);
        assert!(toml::from_str::<PresegConfig>("dd = 1").is_err());
    }

    #[test]
    fn radix_sort_is_stable_and_runs_group_keys() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for bits in [1, 11, 23, 40, 63] {
            let keys: Vec<u64> =
                (0..5000).map(|_| rng.random::<u64>() >> (64 - bits) >> rng.random_range(0..2)).collect();
            let mut want: Vec<u32> = (0..keys.len() as u32).collect();
            want.sort_by_key(|&i| keys[i as usize]);
            let (order, sorted) = radix_sort(&keys, bits);
            assert_eq!(order, want, "{bits} bits");
            assert!(sorted.iter().zip(&order).all(|(&k, &o)| k == keys[o as usize]));
            // The same grouping by counting sort (small keys) and by radix sort (large).
            let small: Vec<u64> =
                (0..5000).map(|_| if rng.random_bool(0.1) { u64::MAX } else { rng.random_range(0..5000) }).collect();
            let (o1, s1) = sorted_runs(&small, 4999);
            let big: Vec<u64> = small.iter().map(|&k| if k == u64::MAX { k } else { k << 40 }).collect();
            let (o2, s2) = sorted_runs(&big, 4999 << 40);
            assert_eq!((&o1, &s1), (&o2, &s2));
            assert!(
                o1.len() < keys.len()
                    && s1.len() > 100
                    && o1.windows(2).all(|w| small[w[0] as usize] <= small[w[1] as usize])
            );
        }
        assert_eq!(band_of(1.0), 0);
        assert_eq!(band_of(2.0), 1);
        assert_eq!(band_of(2.0f32.next_up()), 2);
        assert_eq!(band_of(0.3), 0);
    }

    /// `cargo test -p less-core --lib presegment::tests::timing -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn timing() {
        let cloud = bench::street_cloud(5, 2048, 0);
        let cfg = PresegConfig::default();
        let t = bench::time_presegment(&cloud, &cfg, 9);
        let best = (0..9).map(|_| presegment(&cloud, &cfg).timings.total_s).fold(f64::INFINITY, f64::min);
        println!("best of 9: {:.1} ms ({:.2} M points/s)", best * 1e3, cloud.len() as f64 / best / 1e6);
        let c = presegment(&cloud, &cfg);
        let g = detect_ground(&cloud, &cfg);
        let mask: Vec<bool> = g.is_ground.iter().map(|&g| !g).collect();
        let objects = connect(&cloud.xyz, &cloud.range, &mask, cfg.d);
        let t0 = std::time::Instant::now();
        let pieces = subdivide(&cloud.xyz, &objects, cfg.max_component_m);
        let t1 = std::time::Instant::now();
        let _ = drop_small(&pieces, cfg.min_points);
        let _ = drop_small(&g.cell, cfg.min_points);
        println!("subdivide {:?}, drop_small x2 {:?}", t1 - t0, t1.elapsed());
        let q = ground_quality(&cloud, &g, ground_classes(LabelSpace::SemanticKitti)).unwrap();
        println!(
            "{} points, {} threads: {t:?}; {:.2} M points/s; {} components ({} ground), {:.1}% covered; ground P/R {q:?}",
            cloud.len(),
            rayon::current_num_threads(),
            cloud.len() as f64 / t.total_s / 1e6,
            c.len(),
            c.n_ground(),
            100.0 * c.covered() as f64 / cloud.len() as f64,
        );
    }
}

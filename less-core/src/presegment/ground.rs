//! Step (b) of the pre-segmentation (paper Sec. 3.3, supplement S.1): a RANSAC ground plane per 5 m x 5 m
//! cell, with a tilt limit and, optionally, the rule that ground is the lowest surface; and how well a ground
//! detection matches the labelled ground classes.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::classes::LabelSpace;
use crate::fuse::FusedCloud;

use super::keys::*;
use super::*;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presegment::testing::cloud_of;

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
}

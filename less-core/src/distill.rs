//! Multi-scan distillation (paper Sec. 3.6, supplement S.1): the teacher sees a scan together with its
//! neighbours in time, the student one scan; the student is then fine-tuned to match the teacher's softened
//! predictions on its own points.
//!
//! * [`multi_scan`]: for scan t, the scans at t + i * 0.5 s (i in -2..=2 for SemanticKITTI, -3..=3 for
//!   nuScenes) brought into scan t's frame with the ego poses; every point of scan t is kept, in order, first;
//!   the other scans together are voxel-subsampled to a fixed size (the paper: 120k); each point carries its
//!   time offset in seconds as the input time channel, and its own scan's training labels.
//! * [`distill_loss`]: L_dis = -(T^2 / n) sum_i sum_c softmax(u_i / T)_c log softmax(v_i / T)_c, u the
//!   teacher's and v the student's logits on the student's points, T = 4.

use candle_core::{Result as CResult, Tensor, D};
use nalgebra::{Matrix4, Vector4};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::labels::TrainingLabels;

/// How the teacher's input is assembled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeacherConfig {
    /// Neighbours on each side (SemanticKITTI 2: five scans in all; nuScenes 3).
    pub half_window: usize,
    /// Time between fused scans, seconds (supp. S.1: 0.5 s).
    pub step_s: f64,
    /// Points kept from the other scans together (the paper: 120k on SemanticKITTI); 0 keeps them all.
    pub other_points: usize,
    pub seed: u64,
}

impl crate::settings::Checked for TeacherConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        // A teacher without neighbours is a single-scan model.
        r.int("half_window", self.half_window, 1, 1000, "neighbouring scans on each side");
        r.positive("step_s", self.step_s, "seconds between fused scans");
        r.int("other_points", self.other_points, 0, crate::settings::MAX_COUNT, "points of the other scans (0 = all)");
    }
}

impl Default for TeacherConfig {
    fn default() -> Self {
        TeacherConfig { half_window: 2, step_s: 0.5, other_points: 120_000, seed: 0 }
    }
}

/// The teacher's input for one scan: points `(x, y, z, remission, time offset s)` in the frame of the centre
/// scan, the centre scan's points first and in their original order, with every point's labels.
#[derive(Clone, Debug, PartialEq)]
pub struct MultiScan {
    pub points: Vec<[f32; 5]>,
    /// The first `center` points are the centre scan's, index for index.
    pub center: usize,
    pub sparse: Vec<u8>,
    pub weak: Vec<u32>,
    pub propagated: Vec<u8>,
    /// Sequence index of every fused scan (the centre first).
    pub scans: Vec<usize>,
}

/// One scan of a sequence as the teacher needs it.
pub struct ScanRef<'a> {
    pub points: &'a [[f32; 4]],
    pub labels: Option<&'a TrainingLabels>,
}

/// Scans fused for centre `t`: the scan nearest in time to `times[t] + i * step_s` for each i in
/// `-half_window..=half_window` (i = 0 is `t` itself), skipping offsets beyond the sequence and duplicates.
pub fn neighbours(times: &[f64], t: usize, cfg: &TeacherConfig) -> Vec<usize> {
    let mut out = vec![t];
    for i in -(cfg.half_window as i64)..=cfg.half_window as i64 {
        if i == 0 {
            continue;
        }
        let want = times[t] + i as f64 * cfg.step_s;
        // Times are sorted; the nearest scan to `want`, if `want` lies within the sequence (half a step of
        // slack at the ends).
        if want < times[0] - 0.5 * cfg.step_s || want > times[times.len() - 1] + 0.5 * cfg.step_s {
            continue;
        }
        let k = match times.binary_search_by(|x| x.total_cmp(&want)) {
            Ok(k) => k,
            Err(0) => 0,
            Err(k) if k >= times.len() => times.len() - 1,
            Err(k) => {
                if (times[k] - want).abs() < (want - times[k - 1]).abs() {
                    k
                } else {
                    k - 1
                }
            }
        };
        if !out.contains(&k) {
            out.push(k);
        }
    }
    out
}

/// The voxel of side `size` (m) that holds `p`, packed into one key (21 bits per axis, about 2 million voxels
/// on each, centred on the origin).
fn voxel_key(p: &[f32; 3], size: f32) -> u64 {
    let q = |v: f32| ((v / size).floor() as i64 + (1 << 20)).clamp(0, (1 << 21) - 1) as u64;
    (q(p[0]) << 42) | (q(p[1]) << 21) | q(p[2])
}

/// How many voxels of side `size` among `pts` hold a point. A radix sort of the bare keys: the bisection in
/// [`subsample`] asks this ten times per teacher input, where a comparison sort of (key, index) pairs took
/// most of the time of fusing a scan with its neighbours.
fn voxel_count(pts: &[[f32; 3]], size: f32) -> usize {
    let mut keys: Vec<u64> = pts.iter().map(|p| voxel_key(p, size)).collect();
    radsort::sort(&mut keys);
    keys.dedup();
    keys.len()
}

/// Occupied voxels of side `size` among `pts`: one point per voxel, the first in order (sorted indices).
fn voxel_pick(pts: &[[f32; 3]], size: f32) -> Vec<usize> {
    let mut keyed: Vec<(u64, u32)> = pts.iter().enumerate().map(|(i, p)| (voxel_key(p, size), i as u32)).collect();
    // Stable: within one voxel the points stay in index order, so the first kept is the voxel's first point.
    radsort::sort_by_key(&mut keyed, |k| k.0);
    keyed.dedup_by_key(|k| k.0);
    let mut idx: Vec<usize> = keyed.into_iter().map(|(_, i)| i as usize).collect();
    idx.sort_unstable();
    idx
}

/// Exactly `target` of `pts` (all of them when there are fewer): voxel subsampling with the smallest voxel
/// that leaves at least `target` voxels (found by bisection), then a seeded random subset of those.
fn subsample(pts: &[[f32; 3]], target: usize, seed: u64) -> Vec<usize> {
    if target == 0 || pts.len() <= target {
        return (0..pts.len()).collect();
    }
    // Voxel count falls as the voxel grows; keep the largest size that still has >= target voxels.
    // 10 halvings of the log-interval [2 cm, 5 m] pin the size to about 0.5%; the random trim after makes
    // the count exact.
    let (mut lo, mut hi) = (0.02f32, 5.0f32);
    let mut found = None;
    for _ in 0..10 {
        let mid = (lo * hi).sqrt();
        if voxel_count(pts, mid) >= target {
            found = Some(mid);
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let best = match found {
        Some(size) => voxel_pick(pts, size),
        None => (0..pts.len()).collect(),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut keep: Vec<usize> = sample(&mut rng, best.len(), target).into_iter().map(|k| best[k]).collect();
    keep.sort_unstable();
    keep
}

/// The teacher's input for centre scan `t` (see the module doc). `scan(k)` gives scan k's points and labels;
/// `poses[k]` maps scan k's sensor frame to the sequence frame; `times[k]` is its time stamp.
pub fn multi_scan<'a>(
    poses: &[Matrix4<f64>],
    times: &[f64],
    t: usize,
    scan: impl Fn(usize) -> ScanRef<'a>,
    cfg: &TeacherConfig,
) -> MultiScan {
    let ids = neighbours(times, t, cfg);
    let to_center = poses[t].try_inverse().unwrap_or_else(Matrix4::identity);
    let mut out =
        MultiScan { points: vec![], center: 0, sparse: vec![], weak: vec![], propagated: vec![], scans: ids.clone() };
    let push_labels = |out: &mut MultiScan, l: Option<&TrainingLabels>, i: usize| {
        out.sparse.push(l.map_or(0, |l| l.sparse[i]));
        out.weak.push(l.map_or(0, |l| l.weak[i]));
        out.propagated.push(l.map_or(0, |l| l.propagated[i]));
    };
    let c = scan(t);
    for (i, p) in c.points.iter().enumerate() {
        out.points.push([p[0], p[1], p[2], p[3], 0.0]);
        push_labels(&mut out, c.labels, i);
    }
    out.center = out.points.len();
    // The other scans in the centre frame, then subsampled together.
    let mut others: Vec<(usize, usize, [f32; 3])> = Vec::new();
    for &k in &ids[1..] {
        let m = to_center * poses[k];
        for (i, p) in scan(k).points.iter().enumerate() {
            let q = m * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            others.push((k, i, [q.x as f32, q.y as f32, q.z as f32]));
        }
    }
    let xyz: Vec<[f32; 3]> = others.iter().map(|o| o.2).collect();
    let seed = cfg.seed ^ (t as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for j in subsample(&xyz, cfg.other_points, seed) {
        let (k, i, q) = others[j];
        let s = scan(k);
        let dt = (times[k] - times[t]) as f32;
        out.points.push([q[0], q[1], q[2], s.points[i][3], dt]);
        push_labels(&mut out, s.labels, i);
    }
    out
}

/// L_dis over the student's points: `student` `[n, C]` and `teacher` `[n, C]` logits (log-probabilities work
/// as well: softmax ignores a per-row shift); the teacher carries no gradient. Scaled by T^2 so its gradient
/// keeps the size of the hard-label terms' (Hinton et al.).
pub fn distill_loss(student: &Tensor, teacher: &Tensor, temperature: f64) -> CResult<Tensor> {
    let n = student.dim(0)?;
    if n == 0 {
        return student.sum_all()?.affine(0.0, 0.0);
    }
    let p_teacher = candle_nn::ops::softmax(&(teacher.detach() / temperature)?, D::Minus1)?;
    let log_q = candle_nn::ops::log_softmax(&(student / temperature)?, D::Minus1)?;
    ((p_teacher * log_q)?.sum_all()? * (-temperature * temperature / n as f64))?.contiguous()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// The subsampling as first written, with a comparison sort of (key, index) pairs in every bisection step:
    /// the reference the faster one must equal index for index, since committed teacher runs were trained on
    /// its output.
    fn subsample_reference(pts: &[[f32; 3]], target: usize, seed: u64) -> Vec<usize> {
        fn pick(pts: &[[f32; 3]], size: f32) -> Vec<usize> {
            let mut keyed: Vec<(u64, u32)> =
                pts.iter().enumerate().map(|(i, p)| (voxel_key(p, size), i as u32)).collect();
            keyed.sort_unstable();
            keyed.dedup_by_key(|k| k.0);
            let mut idx: Vec<usize> = keyed.into_iter().map(|(_, i)| i as usize).collect();
            idx.sort_unstable();
            idx
        }
        if target == 0 || pts.len() <= target {
            return (0..pts.len()).collect();
        }
        let (mut lo, mut hi) = (0.02f32, 5.0f32);
        let mut best = (0..pts.len()).collect::<Vec<_>>();
        for _ in 0..10 {
            let mid = (lo * hi).sqrt();
            let p = pick(pts, mid);
            if p.len() >= target {
                best = p;
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut keep: Vec<usize> = sample(&mut rng, best.len(), target).into_iter().map(|k| best[k]).collect();
        keep.sort_unstable();
        keep
    }

    #[test]
    fn subsampling_equals_the_reference_index_for_index() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        use rand::Rng;
        for (n, spread, target) in [
            (20_000usize, 40.0f32, 5_000usize),
            (20_000, 40.0, 19_999),
            (5_000, 0.01, 100),
            (3_000, 400.0, 2_000),
            (10, 1.0, 3),
        ] {
            // Clustered clouds (many points per voxel at the coarse sizes) with duplicates among them.
            let mut pts: Vec<[f32; 3]> = (0..n)
                .map(|_| {
                    [rng.random_range(-spread..spread), rng.random_range(-spread..spread), rng.random_range(-2.0..2.0)]
                })
                .collect();
            for i in (0..n).step_by(7) {
                pts[i] = pts[i / 2];
            }
            for seed in [0u64, 11] {
                let got = subsample(&pts, target, seed);
                assert_eq!(got, subsample_reference(&pts, target, seed), "n {n}, spread {spread}, target {target}");
                assert_eq!(got.len(), target.min(n));
            }
        }
    }

    #[test]
    fn distillation_loss_matches_a_hand_computation() -> CResult<()> {
        let dev = Device::Cpu;
        let u = [[1.0f64, 2.0, 0.0], [0.5, 0.5, 3.0]];
        let v = [[0.0f64, 1.0, 1.0], [2.0, -1.0, 0.0]];
        let t = 4.0;
        let mut want = 0.0;
        for (ui, vi) in u.iter().zip(&v) {
            let zu: f64 = ui.iter().map(|x| (x / t).exp()).sum();
            let zv: f64 = vi.iter().map(|x| (x / t).exp()).sum();
            for c in 0..3 {
                let p = (ui[c] / t).exp() / zu;
                let lq = vi[c] / t - zv.ln();
                want += p * lq;
            }
        }
        want *= -t * t / 2.0;
        let got = distill_loss(&Tensor::new(&v, &dev)?, &Tensor::new(&u, &dev)?, t)?.to_scalar::<f64>()?;
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        Ok(())
    }

    #[test]
    fn the_gradient_vanishes_when_the_student_matches_the_teacher() -> CResult<()> {
        let dev = Device::Cpu;
        let u = Tensor::new(&[[1.0f64, 2.0, 0.0], [0.5, 0.5, 3.0]], &dev)?;
        // Equal up to a per-row shift: the same softened distribution.
        let v = Var::from_tensor(&(u.clone() + Tensor::new(&[[3.0f64], [-1.0]], &dev)?.broadcast_as((2, 3))?)?)?;
        let g = distill_loss(v.as_tensor(), &u, 4.0)?.backward()?;
        let gv = g.get(v.as_tensor()).expect("gradient").flatten_all()?.to_vec1::<f64>()?;
        assert!(gv.iter().all(|x| x.abs() < 1e-12), "{gv:?}");
        // And it does not vanish elsewhere; the teacher gets none.
        let w = Var::from_tensor(&Tensor::new(&[[0.0f64, 0.0, 0.0], [0.0, 0.0, 0.0]], &dev)?)?;
        let ut = Var::from_tensor(&u)?;
        let g = distill_loss(w.as_tensor(), ut.as_tensor(), 4.0)?.backward()?;
        let gw = g.get(w.as_tensor()).expect("gradient").flatten_all()?.to_vec1::<f64>()?;
        assert!(gw.iter().any(|x| x.abs() > 1e-3), "{gw:?}");
        assert!(g.get(ut.as_tensor()).is_none(), "the teacher is detached");
        Ok(())
    }

    fn translation(x: f64) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m[(0, 3)] = x;
        m
    }

    #[test]
    fn the_teacher_input_keeps_the_centre_scan_and_the_asked_size() {
        // 11 scans at 10 Hz, the sensor moving 1 m per scan along x; each scan sees a 40 x 40 grid of points
        // at fixed world positions, expressed in its own frame.
        let times: Vec<f64> = (0..11).map(|k| k as f64 * 0.1).collect();
        let poses: Vec<Matrix4<f64>> = (0..11).map(|k| translation(k as f64)).collect();
        let scans: Vec<Vec<[f32; 4]>> = (0..11)
            .map(|k| {
                (0..1600)
                    .map(|j| [(j % 40) as f32 * 0.5 - k as f32, (j / 40) as f32 * 0.5, -1.7, k as f32 / 10.0])
                    .collect()
            })
            .collect();
        let labels: Vec<TrainingLabels> = (0..11)
            .map(|k| TrainingLabels {
                scan: k,
                sparse: vec![k as u8 + 1; 1600],
                weak: vec![1 << (k + 1); 1600],
                propagated: vec![0; 1600],
            })
            .collect();
        let cfg = TeacherConfig { half_window: 2, step_s: 0.5, other_points: 1000, seed: 3 };
        let m = multi_scan(&poses, &times, 5, |k| ScanRef { points: &scans[k], labels: Some(&labels[k]) }, &cfg);
        // Scans 0, 5 (the centre) and 10; every centre point first and unchanged, with time 0.
        assert_eq!(m.scans, vec![5, 0, 10]);
        assert_eq!(m.center, 1600);
        for (a, b) in m.points[..1600].iter().zip(&scans[5]) {
            assert_eq!(&a[..4], &b[..]);
            assert_eq!(a[4], 0.0);
        }
        assert!(m.sparse[..1600].iter().all(|&s| s == 6));
        // The others: exactly the asked size, time offsets -0.5 s and +0.5 s, labels of their own scans.
        assert_eq!(m.points.len(), 1600 + 1000);
        for (p, &s) in m.points[1600..].iter().zip(&m.sparse[1600..]) {
            let dt = p[4];
            assert!(
                (dt + 0.5).abs() < 1e-6 && s == 1 || (dt - 0.5).abs() < 1e-6 && s == 11,
                "time {dt} with label {s}"
            );
        }
        // Moved into the centre frame: the world grid again (x in the centre frame is world x - 5).
        for p in &m.points[1600..] {
            let wx = p[0] + 5.0;
            assert!((wx * 2.0 - (wx * 2.0).round()).abs() < 1e-4 && (-0.01..19.6).contains(&wx), "x {}", p[0]);
        }
        // Deterministic for a seed.
        let again = multi_scan(&poses, &times, 5, |k| ScanRef { points: &scans[k], labels: Some(&labels[k]) }, &cfg);
        assert_eq!(m, again);
    }

    #[test]
    fn neighbours_are_clipped_at_the_sequence_ends() {
        let times: Vec<f64> = (0..11).map(|k| k as f64 * 0.1).collect();
        let cfg = TeacherConfig::default();
        assert_eq!(neighbours(&times, 0, &cfg), vec![0, 5, 10]);
        assert_eq!(neighbours(&times, 10, &cfg), vec![10, 0, 5]);
        // nuScenes key frames at 2 Hz with three on each side.
        let t2: Vec<f64> = (0..20).map(|k| k as f64 * 0.5).collect();
        let cfg = TeacherConfig { half_window: 3, ..Default::default() };
        assert_eq!(neighbours(&t2, 10, &cfg), vec![10, 7, 8, 9, 11, 12, 13]);
    }

    #[test]
    fn voxel_subsampling_keeps_all_when_small_and_spreads_when_large() {
        let pts: Vec<[f32; 3]> = (0..100).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert_eq!(subsample(&pts, 200, 0).len(), 100);
        // Duplicated points: voxels favour distinct places, so no position is taken twice.
        let mut dup = pts.clone();
        dup.extend(pts.iter().cloned());
        let keep = subsample(&dup, 100, 0);
        assert_eq!(keep.len(), 100);
        let mut xs: Vec<i64> = keep.iter().map(|&i| dup[i][0] as i64).collect();
        xs.sort_unstable();
        xs.dedup();
        assert_eq!(xs.len(), 100, "each place once");
    }
}

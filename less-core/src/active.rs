//! Active labeling, the ContrastiveSceneContext baseline of Table 6 (paper Sec. 4.4, after Hou et al.,
//! CVPR 2021). First the network is pre-trained without labels: two overlapping scans of a sequence are moved
//! into one frame with the poses, every kept point of one is matched to its nearest neighbour in the other
//! within a radius, and PointInfoNCE pulls the features of matched points together against the other matches.
//! Then, on every sub-sequence, the learned features of its labelled points are clustered by k-means with as
//! many centres as the clicks LESS spends there, and the point nearest each centre is labeled. The policy
//! trains on these sparse labels only (it has no components, so no weak or propagated labels).

use std::path::Path;

use candle_core::{DType, Device, Tensor, D};
use nalgebra::{Matrix4, Point3};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{load_checkpoint, save_checkpoint, Resumable};
use crate::learning::ProfileSteps;
use crate::nn::adam::{Adam, ParamsAdamW};
use crate::nn::loss::l2_normalize;
use crate::nn::model::{PolarNet, PolarNetConfig, Segmenter};
use crate::train::{build, io, Augment, StepLog, TrainConfig, TrainError, Transform};

/// The unsupervised pre-training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContrastiveConfig {
    /// A pair is two scans `g` apart, `g` uniform in 1..=max_gap_scans (10 at 10 Hz: up to 1 s of driving,
    /// where most of the two scans' surfaces are seen by both).
    pub max_gap_scans: usize,
    /// A point's positive is its nearest neighbour in the other scan within this radius, metres (supp. S.1:
    /// overlap is measured at a 0.3 m voxel).
    pub match_radius_m: f32,
    /// Pairs whose matched share of kept points is below this are redrawn (supp. S.1: at least 30% overlap),
    /// up to `draws` times; the best-overlapping draw is used when none reaches it.
    pub min_overlap: f64,
    pub draws: usize,
    /// Matched pairs per step (CSC: 4092 on ScanNet).
    pub pairs: usize,
    /// InfoNCE temperature (CSC: 0.4).
    pub temperature: f64,
    pub lr: f64,
    /// Points kept per scan and step (a random subset, as in training).
    pub max_points: usize,
    /// Drawn independently for the two scans of a pair, so that matched points are seen differently.
    pub augment: Augment,
    pub checkpoint_every: usize,
}

impl Default for ContrastiveConfig {
    fn default() -> Self {
        ContrastiveConfig {
            max_gap_scans: 10,
            match_radius_m: 0.3,
            min_overlap: 0.3,
            draws: 8,
            pairs: 2048,
            temperature: 0.4,
            lr: 1e-3,
            max_points: 40_000,
            augment: Augment::default(),
            checkpoint_every: 100,
        }
    }
}

impl crate::settings::Checked for ContrastiveConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        use crate::settings::MAX_COUNT;
        r.int("max_gap_scans", self.max_gap_scans, 1, 100_000, "scans between the two of a pair");
        r.positive("match_radius_m", self.match_radius_m as f64, "a radius in metres");
        r.share("min_overlap", self.min_overlap, false, false, "a share of matched points");
        r.int("draws", self.draws, 1, 10_000, "draws per pair");
        r.int("pairs", self.pairs, 1, MAX_COUNT, "matched pairs per step");
        r.positive("temperature", self.temperature, "a temperature");
        r.positive("lr", self.lr, "a learning rate");
        r.int("max_points", self.max_points, 0, MAX_COUNT, "points per scan and step (0 = all)");
        r.within("augment", |r| self.augment.check_ranges(r));
        r.int("checkpoint_every", self.checkpoint_every, 1, MAX_COUNT, "steps between checkpoints");
    }
}

impl crate::settings::Checked for SelectionConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        r.int("sample_points", self.sample_points, 1, crate::settings::MAX_COUNT, "points");
        r.int("iterations", self.iterations, 0, 100_000, "Lloyd iterations");
    }
}

impl crate::settings::Checked for ActiveConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        r.within("steps", |r| self.steps.check_ranges(r));
        r.within("contrastive", |r| self.contrastive.check_ranges(r));
        r.within("selection", |r| self.selection.check_ranges(r));
    }
}

/// The feature-space selection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectionConfig {
    /// k-means runs on a seeded sample of at most this many labelled points per sub-sequence (at least four
    /// per centre); the point nearest each centre is then searched among all labelled points.
    pub sample_points: usize,
    /// Lloyd iterations after the k-means++ seeding.
    pub iterations: usize,
}

impl Default for SelectionConfig {
    fn default() -> Self {
        SelectionConfig { sample_points: 20_000, iterations: 10 }
    }
}

/// The `active` section of a `[learning]` block: how the active-labeling policy pre-trains and selects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActiveConfig {
    /// Pre-training steps per profile.
    pub steps: ProfileSteps,
    #[serde(default)]
    pub contrastive: ContrastiveConfig,
    #[serde(default)]
    pub selection: SelectionConfig,
    /// Start the supervised training from the pre-trained weights (CSC's protocol) rather than from scratch.
    #[serde(default = "yes")]
    pub fine_tune: bool,
}

fn yes() -> bool {
    true
}

/// For every point of `a` (one frame), the index of its nearest point of `b` (same frame) within `radius`.
/// Ties go to the lower index of `b`; the result does not depend on the thread count.
pub fn match_points(a: &[[f32; 3]], b: &[[f32; 3]], radius: f32) -> Vec<Option<u32>> {
    let cell = |p: &[f32; 3]| -> [i32; 3] {
        [(p[0] / radius).floor() as i32, (p[1] / radius).floor() as i32, (p[2] / radius).floor() as i32]
    };
    let mut grid: Vec<([i32; 3], u32)> = b.iter().enumerate().map(|(j, p)| (cell(p), j as u32)).collect();
    grid.sort_unstable();
    let r2 = radius * radius;
    a.par_iter()
        .map(|p| {
            let c = cell(p);
            let mut best: Option<(f32, u32)> = None;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let k = [c[0] + dx, c[1] + dy, c[2] + dz];
                        let lo = grid.partition_point(|e| e.0 < k);
                        for &(kk, j) in &grid[lo..] {
                            if kk != k {
                                break;
                            }
                            let q = &b[j as usize];
                            let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                            if d2 <= r2 && best.is_none_or(|(bd, bj)| d2 < bd || (d2 == bd && j < bj)) {
                                best = Some((d2, j));
                            }
                        }
                    }
                }
            }
            best.map(|(_, j)| j)
        })
        .collect()
}

/// PointInfoNCE over matched rows: row i of `za` and row i of `zb` are a positive pair, every other row of
/// `zb` a negative: -(1/n) sum_i log softmax_j(cos(za_i, zb_j) / T)_i.
pub fn info_nce(za: &Tensor, zb: &Tensor, temperature: f64) -> candle_core::Result<Tensor> {
    let n = za.dim(0)?;
    if n == 0 {
        return za.sum_all()?.affine(0.0, 0.0);
    }
    let (a, b) = (l2_normalize(za)?, l2_normalize(zb)?);
    let logits = (a.matmul(&b.t()?)? / temperature)?;
    let lp = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
    let diag = Tensor::arange(0u32, n as u32, za.device())?.unsqueeze(1)?;
    lp.gather(&diag, 1)?.mean_all()?.neg()
}

/// The scans the pre-training draws pairs from: per sequence, its LiDAR poses (into one frame) and a reader
/// of its scans' points (sensor frame).
pub struct PairSource<'a> {
    pub poses: Vec<&'a [Matrix4<f64>]>,
    pub read: &'a dyn Fn(usize, usize) -> Result<Vec<[f32; 4]>, TrainError>,
}

/// The pre-trained network and its log (the InfoNCE loss in `loss`, the matched pairs in `points`).
pub struct Pretrained {
    pub model: Segmenter<PolarNet>,
    pub log: Vec<StepLog>,
}

/// Which pair step `step` uses: (sequence, scan a, scan b).
fn draw_pair(lens: &[usize], max_gap: usize, rng: &mut ChaCha8Rng) -> (usize, usize, usize) {
    let total: usize = lens.iter().sum();
    let mut r = rng.random_range(0..total);
    let mut s = 0;
    while r >= lens[s] {
        r -= lens[s];
        s += 1;
    }
    let g = rng.random_range(1..=max_gap.max(1)).min(lens[s] - 1);
    let b = if r + g < lens[s] { r + g } else { r - g };
    (s, r, b)
}

fn to_frame(pose: &Matrix4<f64>, p: [f32; 4]) -> [f32; 3] {
    let q = pose.transform_point(&Point3::new(p[0] as f64, p[1] as f64, p[2] as f64));
    [q.x as f32, q.y as f32, q.z as f32]
}

/// Contrastive pre-training of the network `train` describes (its `net`, `seed` and class count, so that the
/// supervised run can start from these weights) for `steps` steps, checkpointing into `dir` and resuming
/// from it. Every step draws one pair of scans from an RNG keyed by (seed, step).
pub fn pretrain(
    src: &PairSource<'_>,
    num_classes: usize,
    train: &TrainConfig,
    cfg: &ContrastiveConfig,
    steps: usize,
    dir: &Path,
    progress: &indicatif::ProgressBar,
) -> Result<Pretrained, TrainError> {
    let lens: Vec<usize> = src.poses.iter().map(|p| p.len()).collect();
    if steps == 0 || lens.iter().all(|&n| n < 2) {
        return Err(TrainError::Invalid(
            "contrastive pre-training needs sequences of at least two scans and at least one step".into(),
        ));
    }
    // A sequence of one scan has no pair: it is never drawn.
    let lens: Vec<usize> = lens.iter().map(|&n| if n < 2 { 0 } else { n }).collect();
    let dev = Device::Cpu;
    let (params, model, mut protos) = build(train, num_classes, &dev)?;
    let mut opt = Adam::new(params.trainable(), ParamsAdamW { lr: cfg.lr, weight_decay: 0.0, ..Default::default() })?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let (mut start, mut log) = (0, Vec::new());
    if let Some(st) = load_checkpoint(Resumable { params: &params, protos: &mut protos, opt: Some(&mut opt) }, dir)? {
        (start, log) = (st.step, st.log);
    }
    progress.set_length(steps as u64);
    progress.set_position(start as u64);
    for step in start..steps {
        let mut rng = ChaCha8Rng::seed_from_u64(train.seed ^ 0xC5C0_0000_0000);
        rng.set_stream(step as u64);
        let keep = |n: usize, rng: &mut ChaCha8Rng| -> Vec<usize> {
            let mut k = if cfg.max_points > 0 && n > cfg.max_points {
                sample(rng, n, cfg.max_points).into_vec()
            } else {
                (0..n).collect()
            };
            k.sort_unstable();
            k
        };
        // Draw pairs until one overlaps enough (or keep the best of `draws`): (overlap, sequence, the two
        // scans' points, their kept indices, the matches).
        type Draw = (f64, usize, [Vec<[f32; 4]>; 2], [Vec<usize>; 2], Vec<(u32, u32)>);
        let mut best: Option<Draw> = None;
        for _ in 0..cfg.draws.max(1) {
            let (s, ia, ib) = draw_pair(&lens, cfg.max_gap_scans, &mut rng);
            let (pa, pb) = ((src.read)(s, ia)?, (src.read)(s, ib)?);
            let (ka, kb) = (keep(pa.len(), &mut rng), keep(pb.len(), &mut rng));
            let wa: Vec<[f32; 3]> = ka.iter().map(|&i| to_frame(&src.poses[s][ia], pa[i])).collect();
            let wb: Vec<[f32; 3]> = kb.iter().map(|&i| to_frame(&src.poses[s][ib], pb[i])).collect();
            let matched: Vec<(u32, u32)> = match_points(&wa, &wb, cfg.match_radius_m)
                .into_iter()
                .enumerate()
                .filter_map(|(i, j)| j.map(|j| (i as u32, j)))
                .collect();
            let overlap = matched.len() as f64 / ka.len().max(1) as f64;
            if best.as_ref().is_none_or(|b| overlap > b.0) {
                best = Some((overlap, s, [pa, pb], [ka, kb], matched));
            }
            if overlap >= cfg.min_overlap {
                break;
            }
        }
        let (_, _, [pa, pb], [ka, kb], matched) = best.expect("at least one draw");
        let picked: Vec<(u32, u32)> = if matched.len() > cfg.pairs {
            let mut idx = sample(&mut rng, matched.len(), cfg.pairs).into_vec();
            idx.sort_unstable();
            idx.into_iter().map(|k| matched[k]).collect()
        } else {
            matched
        };
        let (ta, tb) = (Transform::draw(&cfg.augment, &mut rng), Transform::draw(&cfg.augment, &mut rng));
        let ca: Vec<[f32; 5]> = ka.iter().map(|&i| ta.apply(pa[i], 0.0)).collect();
        let cb: Vec<[f32; 5]> = kb.iter().map(|&i| tb.apply(pb[i], 0.0)).collect();
        let mut entry = StepLog { step, points: picked.len(), ..Default::default() };
        if !picked.is_empty() {
            let batch = train.net.batch(&[&ca, &cb], &dev)?;
            let out = model.forward(&batch, true)?;
            let n = picked.len();
            let ra = Tensor::from_vec(picked.iter().map(|p| p.0).collect::<Vec<u32>>(), n, &dev)?;
            let rb = Tensor::from_vec(picked.iter().map(|p| p.1 + ca.len() as u32).collect::<Vec<u32>>(), n, &dev)?;
            let loss = info_nce(
                &out.projection.index_select(&ra, 0)?,
                &out.projection.index_select(&rb, 0)?,
                cfg.temperature,
            )?;
            entry.loss = loss.to_scalar::<f32>()? as f64;
            if !entry.loss.is_finite() {
                return Err(TrainError::Invalid(format!("pre-training loss became {} at step {step}", entry.loss)));
            }
            opt.backward_step(&loss)?;
        }
        progress.set_message(format!("InfoNCE {:.3}, {} pairs", entry.loss, entry.points));
        progress.inc(1);
        log.push(entry);
        if (step + 1) % cfg.checkpoint_every.max(1) == 0 || step + 1 == steps {
            save_checkpoint(&params, &protos, &opt, step + 1, &log, dir)?;
        }
    }
    Ok(Pretrained { model, log })
}

/// The unit-length projection-head features of every point of one scan (`[n * dim]`, row-major), the
/// space the pre-training shaped.
pub fn features(
    model: &Segmenter<PolarNet>,
    net: &PolarNetConfig,
    points: &[[f32; 4]],
) -> Result<Vec<f32>, TrainError> {
    let p5: Vec<[f32; 5]> = points.iter().map(|p| [p[0], p[1], p[2], p[3], 0.0]).collect();
    let batch = net.batch(&[&p5], &Device::Cpu)?;
    let z = l2_normalize(&model.forward(&batch, false)?.projection)?;
    Ok(z.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
}

/// Rows per matmul block of [`dots`].
const DOT_BLOCK: usize = 8192;

/// Dot products of every row of `x` (`[n, d]`) with every centre (`[k, d]`), `[n, k]` row-major, by blocks
/// of [`DOT_BLOCK`] rows (candle's matmul).
fn dots(x: &[f32], d: usize, centres: &[f32]) -> candle_core::Result<Vec<f32>> {
    let (n, k) = (x.len() / d, centres.len() / d);
    let c = Tensor::from_slice(centres, (k, d), &Device::Cpu)?.t()?.contiguous()?;
    let mut out = Vec::with_capacity(n * k);
    for rows in x.chunks(DOT_BLOCK * d) {
        let xb = Tensor::from_slice(rows, (rows.len() / d, d), &Device::Cpu)?;
        out.extend(xb.matmul(&c)?.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(out)
}

fn dist2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// k-means (k-means++ seeding, then `iterations` Lloyd steps) of the rows of `x` (`[n, d]`); returns the
/// centres `[k, d]`. An empty cluster keeps its centre. Needs `1 <= k <= n`.
pub fn kmeans(x: &[f32], d: usize, k: usize, iterations: usize, seed: u64) -> candle_core::Result<Vec<f32>> {
    let n = x.len() / d;
    assert!(k >= 1 && k <= n, "k-means needs 1 <= k ({k}) <= n ({n})");
    let row = |i: usize| &x[i * d..(i + 1) * d];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut centres: Vec<f32> = row(rng.random_range(0..n)).to_vec();
    let mut near: Vec<f32> = (0..n).into_par_iter().map(|i| dist2(row(i), &centres[..d])).collect();
    while centres.len() < k * d {
        // Seeding by D^2 sampling; the cumulative sum is sequential so the draw is thread-count independent.
        let total: f64 = near.iter().map(|&v| v as f64).sum();
        let next = if total > 0.0 {
            let mut r = rng.random::<f64>() * total;
            let mut pick = n - 1;
            for (i, &v) in near.iter().enumerate() {
                r -= v as f64;
                if r < 0.0 {
                    pick = i;
                    break;
                }
            }
            pick
        } else {
            rng.random_range(0..n)
        };
        let c = row(next).to_vec();
        near.par_iter_mut().enumerate().for_each(|(i, v)| *v = v.min(dist2(row(i), &c)));
        centres.extend(c);
    }
    for _ in 0..iterations {
        let dp = dots(x, d, &centres)?;
        let norms: Vec<f32> = centres.chunks(d).map(|c| c.iter().map(|v| v * v).sum()).collect();
        // argmin_c |x - c|^2 = argmin_c (|c|^2 - 2 x.c); ties to the lower centre.
        let assign: Vec<usize> = (0..n)
            .into_par_iter()
            .map(|i| {
                let r = &dp[i * k..(i + 1) * k];
                (0..k)
                    .min_by(|&a, &b| (norms[a] - 2.0 * r[a]).total_cmp(&(norms[b] - 2.0 * r[b])).then(a.cmp(&b)))
                    .expect("k >= 1")
            })
            .collect();
        let mut sum = vec![0f64; k * d];
        let mut count = vec![0usize; k];
        for (i, &c) in assign.iter().enumerate() {
            count[c] += 1;
            for (s, v) in sum[c * d..(c + 1) * d].iter_mut().zip(row(i)) {
                *s += *v as f64;
            }
        }
        for c in 0..k {
            if count[c] > 0 {
                for j in 0..d {
                    centres[c * d + j] = (sum[c * d + j] / count[c] as f64) as f32;
                }
            }
        }
    }
    Ok(centres)
}

/// For every centre in order, the candidate row (of `x`, indices in `candidates`) nearest to it that no
/// earlier centre took: `min(k, candidates)` distinct rows. The rows of `x` are unit length, so the nearest
/// row is the one of largest dot product.
pub fn nearest_distinct(x: &[f32], d: usize, candidates: &[u32], centres: &[f32]) -> candle_core::Result<Vec<u32>> {
    const TOP: usize = 8;
    let k = centres.len() / d;
    let m = candidates.len();
    // Per centre, its TOP best candidates (descending dot, ties to the lower candidate), over blocks of
    // candidate rows whose dot products come from one matmul each. Centres are split into groups scanned in
    // parallel; each compares a row's values against its centres' current worst kept value, which rarely
    // changes. Rows come in candidate order, so every kept entry is from an earlier row and a value equal to
    // it loses the tie: the test is a plain `>` (dots of unit rows are finite), and a row none of whose values
    // passes is skipped after one branch-free sweep over the group.
    let better = |a: (f32, usize), b: (f32, usize)| a.0 > b.0 || (a.0 == b.0 && a.1 < b.1);
    const GROUP: usize = 32;
    let mut tops: Vec<Vec<(f32, usize)>> = vec![Vec::with_capacity(TOP + 1); k];
    for (b, rows) in candidates.chunks(DOT_BLOCK).enumerate() {
        let sub: Vec<f32> =
            rows.iter().flat_map(|&i| x[i as usize * d..(i as usize + 1) * d].iter().copied()).collect();
        let dp = dots(&sub, d, centres)?;
        tops.par_chunks_mut(GROUP).enumerate().for_each(|(g, group)| {
            let c0 = g * GROUP;
            let floor = |t: &Vec<(f32, usize)>| if t.len() < TOP { f32::NEG_INFINITY } else { t[TOP - 1].0 };
            let mut worst: Vec<f32> = group.iter().map(floor).collect();
            for r in 0..rows.len() {
                let vals = &dp[r * k + c0..r * k + c0 + group.len()];
                if !vals.iter().zip(&worst).fold(false, |hit, (v, w)| hit | (v > w)) {
                    continue;
                }
                for (j, &v) in vals.iter().enumerate() {
                    if v > worst[j] {
                        let v = (v, b * DOT_BLOCK + r);
                        let best = &mut group[j];
                        let at = best.iter().position(|&q| better(v, q)).unwrap_or(best.len());
                        best.insert(at, v);
                        best.truncate(TOP);
                        worst[j] = floor(best);
                    }
                }
            }
        });
    }
    let row_dot = |r: usize, c: usize| -> f32 {
        let i = candidates[r] as usize;
        x[i * d..(i + 1) * d].iter().zip(&centres[c * d..(c + 1) * d]).map(|(a, b)| a * b).sum()
    };
    let tops: Vec<Vec<usize>> = tops.into_iter().map(|t| t.into_iter().map(|q| q.1).collect()).collect();
    let mut taken = vec![false; m];
    let mut out = Vec::with_capacity(k.min(m));
    for c in 0..k {
        if out.len() == m {
            break;
        }
        let pick = tops[c].iter().copied().find(|&r| !taken[r]).unwrap_or_else(|| {
            // All of its best rows went to earlier centres (rare): the best free row, by a direct dot product.
            (0..m)
                .filter(|&r| !taken[r])
                .fold(None, |acc: Option<(f32, usize)>, r| {
                    let v = (row_dot(r, c), r);
                    match acc {
                        Some(a) if !better(v, a) => Some(a),
                        _ => Some(v),
                    }
                })
                .expect("a free row remains")
                .1
        });
        taken[pick] = true;
        out.push(candidates[pick]);
    }
    Ok(out)
}

/// The active selection of one sub-sequence: `budget` distinct points (all of them when fewer are eligible)
/// among the `eligible` rows of the features `x` (`[n, d]`, unit rows).
pub fn select(
    x: &[f32],
    d: usize,
    eligible: &[u32],
    budget: usize,
    cfg: &SelectionConfig,
    seed: u64,
) -> candle_core::Result<Vec<u32>> {
    let k = budget.min(eligible.len());
    if k == 0 {
        return Ok(Vec::new());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = eligible.len().min(cfg.sample_points.max(4 * k));
    let mut pool = sample(&mut rng, eligible.len(), s).into_vec();
    pool.sort_unstable();
    let sx: Vec<f32> = pool
        .iter()
        .flat_map(|&j| {
            let i = eligible[j] as usize;
            x[i * d..(i + 1) * d].iter().copied()
        })
        .collect();
    let centres = kmeans(&sx, d, k, cfg.iterations, rng.random())?;
    nearest_distinct(x, d, eligible, &centres)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_are_the_nearest_point_within_the_radius() {
        let a = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [5.0, 0.0, 0.0], [0.29, 0.0, 0.0]];
        let b = [[0.2, 0.0, 0.0], [0.1, 0.05, 0.0], [1.0, 1.0, 1.25], [5.5, 0.0, 0.0], [0.3, 0.31, 0.0]];
        let m = match_points(&a, &b, 0.3);
        assert_eq!(m, vec![Some(1), Some(2), None, Some(0)]);
        // Brute force agrees on a random cloud.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let pts = |rng: &mut ChaCha8Rng, n| -> Vec<[f32; 3]> {
            (0..n)
                .map(|_| [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-1.0..1.0)])
                .collect()
        };
        let (a, b) = (pts(&mut rng, 500), pts(&mut rng, 700));
        let m = match_points(&a, &b, 0.25);
        for (i, p) in a.iter().enumerate() {
            let best = (0..b.len())
                .map(|j| (dist2(p, &b[j]), j))
                .filter(|(d, _)| *d <= 0.0625)
                .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)))
                .map(|(_, j)| j as u32);
            assert_eq!(m[i], best, "point {i}");
        }
        assert!(m.iter().filter(|x| x.is_some()).count() > 100);
    }

    #[test]
    fn info_nce_matches_a_hand_computation() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Unit rows already: za = [(1,0), (0,1)], zb = [(1,0), (0.6,0.8)], T = 0.5.
        let za = Tensor::new(&[[2.0f64, 0.0], [0.0, 3.0]], &dev)?;
        let zb = Tensor::new(&[[1.0f64, 0.0], [0.6, 0.8]], &dev)?;
        let l = info_nce(&za, &zb, 0.5)?.to_scalar::<f64>()?;
        let row =
            |s: [f64; 2], i: usize| -> f64 { -(s[i] / 0.5 - (s.iter().map(|v| (v / 0.5).exp()).sum::<f64>()).ln()) };
        let want = (row([1.0, 0.6], 0) + row([0.0, 0.8], 1)) / 2.0;
        assert!((l - want).abs() < 1e-12, "{l} vs {want}");
        // Perfectly separated positives drive the loss towards 0.
        let e = Tensor::new(&[[1.0f64, 0.0], [0.0, 1.0]], &dev)?;
        assert!(info_nce(&e, &e, 0.01)?.to_scalar::<f64>()? < 1e-20);
        Ok(())
    }

    #[test]
    fn kmeans_finds_separated_clusters() -> candle_core::Result<()> {
        // Three tight blobs on the unit circle, 50 points each.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut x = Vec::new();
        for c in 0..3 {
            let a = c as f32 * 2.1;
            for _ in 0..50 {
                let t = a + rng.random_range(-0.05..0.05);
                x.extend([t.cos(), t.sin()]);
            }
        }
        let centres = kmeans(&x, 2, 3, 10, 9)?;
        let mut found: Vec<usize> = centres
            .chunks(2)
            .map(|c| {
                // The blob whose direction is closest (largest dot product).
                let dot = |k: usize| c[0] * (k as f32 * 2.1).cos() + c[1] * (k as f32 * 2.1).sin();
                (0..3).max_by(|&i, &j| dot(i).total_cmp(&dot(j))).unwrap()
            })
            .collect();
        found.sort();
        assert_eq!(found, vec![0, 1, 2], "{centres:?}");
        // The same seed gives the same centres.
        assert_eq!(kmeans(&x, 2, 3, 10, 9)?, centres);
        Ok(())
    }

    #[test]
    fn selection_spends_exactly_the_budget_on_distinct_eligible_points() -> candle_core::Result<()> {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (n, d) = (3000, 8);
        let mut x = Vec::with_capacity(n * d);
        for _ in 0..n {
            let v: Vec<f32> = (0..d).map(|_| rng.random_range(-1.0..1.0)).collect();
            let norm = v.iter().map(|a| a * a).sum::<f32>().sqrt();
            x.extend(v.iter().map(|a| a / norm));
        }
        let eligible: Vec<u32> = (0..n as u32).filter(|i| i % 3 != 0).collect();
        let cfg = SelectionConfig { sample_points: 500, iterations: 5 };
        for budget in [1, 37, 400] {
            let picked = select(&x, d, &eligible, budget, &cfg, 11)?;
            assert_eq!(picked.len(), budget);
            let mut u = picked.clone();
            u.sort();
            u.dedup();
            assert_eq!(u.len(), budget, "distinct points");
            assert!(picked.iter().all(|i| i % 3 != 0), "only eligible points");
            assert_eq!(select(&x, d, &eligible, budget, &cfg, 11)?, picked, "deterministic");
        }
        // More budget than eligible points: every eligible point once.
        let few: Vec<u32> = (0..20).collect();
        let picked = select(&x, d, &few, 50, &cfg, 1)?;
        let mut u = picked.clone();
        u.sort();
        assert_eq!(u, few);
        Ok(())
    }

    #[test]
    fn the_blocked_search_agrees_with_brute_force() -> candle_core::Result<()> {
        // More candidates than one block, so the top lists are carried across blocks.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (n, d, k) = (DOT_BLOCK * 2 + 500, 6, 40);
        let unit = |rng: &mut ChaCha8Rng| -> Vec<f32> {
            let v: Vec<f32> = (0..d).map(|_| rng.random_range(-1.0..1.0)).collect();
            let s = v.iter().map(|a| a * a).sum::<f32>().sqrt();
            v.iter().map(|a| a / s).collect()
        };
        let x: Vec<f32> = (0..n).flat_map(|_| unit(&mut rng)).collect();
        let centres: Vec<f32> = (0..k).flat_map(|_| unit(&mut rng)).collect();
        let candidates: Vec<u32> = (0..n as u32).filter(|i| i % 7 != 3).collect();
        let got = nearest_distinct(&x, d, &candidates, &centres)?;
        let mut taken = std::collections::HashSet::new();
        let want: Vec<u32> = (0..k)
            .map(|c| {
                let dot =
                    |i: u32| -> f64 { (0..d).map(|j| x[i as usize * d + j] as f64 * centres[c * d + j] as f64).sum() };
                let best = candidates
                    .iter()
                    .copied()
                    .filter(|i| !taken.contains(i))
                    .max_by(|a, b| dot(*a).total_cmp(&dot(*b)))
                    .unwrap();
                taken.insert(best);
                best
            })
            .collect();
        assert_eq!(got, want);
        Ok(())
    }

    #[test]
    fn equal_dots_go_to_the_lower_candidate() -> candle_core::Result<()> {
        // Every row three times, the copies a block apart, so each centre's best value is tied across blocks
        // and within its top list; the first copy in candidate order must win, then the next, as a brute
        // force that breaks ties by candidate position picks them.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (m, d, k) = (700, 5, 24);
        let unit = |rng: &mut ChaCha8Rng| -> Vec<f32> {
            let v: Vec<f32> = (0..d).map(|_| rng.random_range(-1.0..1.0)).collect();
            let s = v.iter().map(|a| a * a).sum::<f32>().sqrt();
            v.iter().map(|a| a / s).collect()
        };
        let base: Vec<Vec<f32>> = (0..m).map(|_| unit(&mut rng)).collect();
        let n = DOT_BLOCK * 2 + m;
        let mut x = vec![0f32; n * d];
        let slot = |copy: usize, i: usize| copy * DOT_BLOCK + i;
        for (i, row) in base.iter().enumerate() {
            for copy in 0..3 {
                x[slot(copy, i) * d..(slot(copy, i) + 1) * d].copy_from_slice(row);
            }
        }
        let candidates: Vec<u32> = (0..3).flat_map(|c| (0..m).map(move |i| slot(c, i) as u32)).collect();
        // A few centres on the same row, so they compete for its copies.
        let mut centres: Vec<f32> = (0..k - 3).flat_map(|_| unit(&mut rng)).collect();
        for _ in 0..3 {
            centres.extend_from_slice(&base[5]);
        }
        let got = nearest_distinct(&x, d, &candidates, &centres)?;
        let mut taken = vec![false; candidates.len()];
        let want: Vec<u32> = (0..k)
            .map(|c| {
                let dot = |r: usize| -> f64 {
                    let i = candidates[r] as usize;
                    (0..d).map(|j| x[i * d + j] as f64 * centres[c * d + j] as f64).sum()
                };
                let mut best: Option<(f64, usize)> = None;
                for r in (0..candidates.len()).filter(|&r| !taken[r]) {
                    if best.is_none_or(|(v, _)| dot(r) > v) {
                        best = Some((dot(r), r));
                    }
                }
                let r = best.unwrap().1;
                taken[r] = true;
                candidates[r]
            })
            .collect();
        assert_eq!(got, want);
        // The three centres on row 5 took its three copies, first copy first.
        assert_eq!(&got[k - 3..], &[slot(0, 5) as u32, slot(1, 5) as u32, slot(2, 5) as u32]);
        Ok(())
    }

    #[test]
    fn each_centre_gets_its_nearest_free_point() -> candle_core::Result<()> {
        // Points on the unit circle at 0, 10, 20 and 90 degrees; two centres near 0 deg take 0 and then 10.
        let deg = |a: f32| [a.to_radians().cos(), a.to_radians().sin()];
        let x: Vec<f32> = [0.0, 10.0, 20.0, 90.0].iter().flat_map(|&a| deg(a)).collect();
        let centres: Vec<f32> = [1.0, 2.0, 85.0].iter().flat_map(|&a| deg(a)).collect();
        assert_eq!(nearest_distinct(&x, 2, &[0, 1, 2, 3], &centres)?, vec![0, 1, 3]);
        Ok(())
    }
}

//! Annotation policies: which points a simulated annotator clicks, reading the ground truth as the paper's
//! experiments do (paper Sec. 3.4 and supplement S.1 for LESS; Sec. 4.3 / Table 6 for the baselines).
//!
//! * LESS ([`label_components`]): for each component of size s, `points_per_class` random points of every
//!   class with more than `class_share * s` points (0.05 on SemanticKITTI, 0.01 on nuScenes).
//! * Random points ([`random_points`]): a budget of clicks spread over the scans in proportion to their
//!   points, uniform within each scan.
//! * Random scans ([`random_scans`]): every point of scans drawn at random until the budget is spent.
//! * Uniform grid ([`grid_partition`]) and geometric partition (`geometric`): other component
//!   proposals, labeled with the LESS rule, their granularity chosen so that the clicks match a budget
//!   ([`matched_partition_clicks`]).
//!
//! Active labeling needs a trained network's features: it arrives with the learning stages, through
//! [`Clicks`] like every other policy.
//!
//! All policies are deterministic under their seed: each component, scan or draw uses its own ChaCha8 stream.

use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::presegment::IGNORED;

/// The clicked points of a fused cloud: indices into its per-point arrays and the class the annotator gave.
/// Sorted by point index, no point twice.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Clicks {
    pub point: Vec<u32>,
    pub class: Vec<u8>,
}

impl Clicks {
    pub fn len(&self) -> usize {
        self.point.len()
    }

    pub fn is_empty(&self) -> bool {
        self.point.is_empty()
    }

    /// Clicks from (point, class) pairs, sorted by point, one per point.
    pub fn sorted(mut pairs: Vec<(u32, u8)>) -> Clicks {
        pairs.sort_unstable();
        pairs.dedup_by_key(|p| p.0);
        Clicks { point: pairs.iter().map(|p| p.0).collect(), class: pairs.iter().map(|p| p.1).collect() }
    }
}

/// The LESS labeling rule (supplement S.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LessRule {
    /// A class is clicked in a component of size s when it has more than `class_share * s` points
    /// (SemanticKITTI 0.05, nuScenes 0.01).
    pub class_share: f64,
    /// Points clicked per such class (1; nuScenes 0.9% setting: 4).
    pub points_per_class: u32,
}

impl Default for LessRule {
    fn default() -> Self {
        LessRule { class_share: 0.05, points_per_class: 1 }
    }
}

impl crate::settings::Checked for LessRule {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        r.share("class_share", self.class_share, false, true, "a share of a component's points");
        r.int("points_per_class", self.points_per_class as usize, 1, 1_000_000, "clicks per class and component");
    }
}

impl LessRule {
    pub fn nuscenes() -> Self {
        LessRule { class_share: 0.01, points_per_class: 1 }
    }
}

fn stream(seed: u64, key: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(key);
    rng
}

/// Points of each component, grouped by a counting sort (component ids dense in `0..n`).
pub fn members(ids: &[u32], n: usize) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; n + 1];
    for &c in ids {
        if c != IGNORED {
            start[c as usize + 1] += 1;
        }
    }
    for k in 0..n {
        start[k + 1] += start[k];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; start[n] as usize];
    for (i, &c) in ids.iter().enumerate() {
        if c != IGNORED {
            order[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
    }
    (start, order)
}

/// Classes the LESS rule clicks in a component, from its class histogram (index = class, 0 = ignore).
pub fn clicked_classes<'a>(hist: &'a [u32], size: u32, rule: &LessRule) -> impl Iterator<Item = u8> + 'a {
    let min = rule.class_share * size as f64;
    hist.iter().enumerate().skip(1).filter(move |(_, &n)| n > 0 && n as f64 > min).map(|(k, _)| k as u8)
}

/// The LESS policy over components `ids` (dense `0..n`, or [`IGNORED`]) of a cloud with ground-truth classes
/// `labels` (0 = ignore, never clicked). Component c draws from its own stream, so the result does not depend
/// on the thread count.
pub fn label_components(
    labels: &[u8],
    ids: &[u32],
    n: usize,
    num_classes: usize,
    rule: &LessRule,
    seed: u64,
) -> Clicks {
    let (start, order) = members(ids, n);
    let pairs: Vec<(u32, u8)> = (0..n)
        .into_par_iter()
        .flat_map_iter(|c| {
            let pts = &order[start[c] as usize..start[c + 1] as usize];
            let mut hist = vec![0u32; num_classes + 1];
            for &p in pts {
                hist[labels[p as usize] as usize] += 1;
            }
            let mut rng = stream(seed, c as u64);
            let mut out = Vec::new();
            for k in clicked_classes(&hist, pts.len() as u32, rule) {
                let of_k: Vec<u32> = pts.iter().copied().filter(|&p| labels[p as usize] == k).collect();
                let m = (rule.points_per_class as usize).min(of_k.len());
                for j in sample(&mut rng, of_k.len(), m) {
                    out.push((of_k[j], k));
                }
            }
            out
        })
        .collect();
    Clicks::sorted(pairs)
}

/// `budget` clicks spread over scans (`offsets`: `scans + 1` boundaries into the point arrays) in proportion
/// to their points (largest remainder), each scan's share drawn uniformly among its labelled points.
pub fn random_points(labels: &[u8], offsets: &[usize], budget: usize, seed: u64) -> Clicks {
    let scans = offsets.len().saturating_sub(1);
    let eligible: Vec<Vec<u32>> = (0..scans)
        .into_par_iter()
        .map(|k| (offsets[k]..offsets[k + 1]).filter(|&i| labels[i] != 0).map(|i| i as u32).collect())
        .collect();
    let total: usize = eligible.iter().map(Vec::len).sum();
    let budget = budget.min(total);
    if budget == 0 {
        return Clicks::default();
    }
    // Largest-remainder apportionment of the budget over scans.
    let exact: Vec<f64> = eligible.iter().map(|e| budget as f64 * e.len() as f64 / total as f64).collect();
    let mut share: Vec<usize> = exact.iter().map(|x| x.floor() as usize).collect();
    let mut left = budget - share.iter().sum::<usize>();
    let mut by_rem: Vec<usize> = (0..scans).collect();
    by_rem.sort_by(|&a, &b| (exact[b] - exact[b].floor()).total_cmp(&(exact[a] - exact[a].floor())).then(a.cmp(&b)));
    for &k in &by_rem {
        if left == 0 {
            break;
        }
        if share[k] < eligible[k].len() {
            share[k] += 1;
            left -= 1;
        }
    }
    let pairs: Vec<(u32, u8)> = (0..scans)
        .into_par_iter()
        .flat_map_iter(|k| {
            let mut rng = stream(seed, k as u64);
            let e = &eligible[k];
            sample(&mut rng, e.len(), share[k]).into_iter().map(|j| (e[j], labels[e[j] as usize])).collect::<Vec<_>>()
        })
        .collect();
    Clicks::sorted(pairs)
}

/// Whole scans drawn at random (without replacement) from `scan_sizes` until `budget` labelled points are
/// spent. Returns the chosen scans in draw order and, for the last one, how many of its points fit the budget
/// (a random subset of that scan is labeled, so that budgets match exactly; every other scan is complete).
pub fn random_scans(scan_sizes: &[usize], budget: usize, seed: u64) -> Vec<(usize, usize)> {
    let mut rng = stream(seed, u64::MAX);
    let mut order: Vec<usize> = (0..scan_sizes.len()).collect();
    for i in (1..order.len()).rev() {
        let j = rng.random_range(0..=i);
        order.swap(i, j);
    }
    let mut out = Vec::new();
    let mut left = budget;
    for k in order {
        if left == 0 {
            break;
        }
        let take = scan_sizes[k].min(left);
        if take > 0 {
            out.push((k, take));
            left -= take;
        }
    }
    out
}

/// Clicks of one scan chosen by [`random_scans`]: all its labelled points, or `take` of them at random.
pub fn scan_clicks(labels: &[u8], range: std::ops::Range<usize>, take: usize, seed: u64, key: u64) -> Clicks {
    let eligible: Vec<u32> = range.filter(|&i| labels[i] != 0).map(|i| i as u32).collect();
    if take >= eligible.len() {
        return Clicks::sorted(eligible.iter().map(|&i| (i, labels[i as usize])).collect());
    }
    let mut rng = stream(seed, key);
    Clicks::sorted(
        sample(&mut rng, eligible.len(), take)
            .into_iter()
            .map(|j| (eligible[j], labels[eligible[j] as usize]))
            .collect(),
    )
}

/// Uniform grid partition of the fused cloud: square xy cells of side `cell_m` as components (every point,
/// ground or not). Returns dense ids (cells numbered by first point) and their count.
pub fn grid_partition(xyz: &[[f32; 3]], cell_m: f32) -> (Vec<u32>, usize) {
    let key = |p: &[f32; 3]| ((p[0] / cell_m).floor() as i64, (p[1] / cell_m).floor() as i64);
    let mut map = std::collections::HashMap::new();
    let mut ids = Vec::with_capacity(xyz.len());
    for p in xyz {
        if !(p[0].is_finite() && p[1].is_finite()) {
            ids.push(IGNORED);
            continue;
        }
        let next = map.len() as u32;
        ids.push(*map.entry(key(p)).or_insert(next));
    }
    let n = map.len();
    (ids, n)
}

/// Keep the clicks of whole components, taken in a seeded random order, while they fit in `budget`; the
/// first component that did not fit then gives a random subset of its clicks for what is left, so exactly
/// `min(budget, clicks)` remain. Dropping single clicks instead would leave components with some of their
/// classes clicked and others not, whose weak and propagated labels are then wrong for whole classes (a
/// superpoint of road and car that keeps only its road click propagates road onto the car); here at most
/// one component per call is clicked partly. Stream `key` of `seed`.
pub fn trim_components(clicks: Clicks, ids: &[u32], budget: usize, seed: u64, key: u64) -> Clicks {
    if clicks.len() <= budget {
        return clicks;
    }
    let mut groups: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
    for (j, &p) in clicks.point.iter().enumerate() {
        groups.entry(ids[p as usize]).or_default().push(j);
    }
    let mut order: Vec<Vec<usize>> = groups.into_values().collect();
    let mut rng = stream(seed, key);
    for i in (1..order.len()).rev() {
        let j = rng.random_range(0..=i);
        order.swap(i, j);
    }
    let mut keep = Vec::with_capacity(budget);
    let mut partial = None;
    for g in &order {
        if g.len() <= budget - keep.len() {
            keep.extend_from_slice(g);
        } else if partial.is_none() {
            partial = Some(g);
        }
    }
    if let Some(g) = partial {
        let left = budget - keep.len();
        keep.extend(sample(&mut rng, g.len(), left).into_iter().map(|j| g[j]));
    }
    keep.sort_unstable();
    Clicks {
        point: keep.iter().map(|&j| clicks.point[j]).collect(),
        class: keep.iter().map(|&j| clicks.class[j]).collect(),
    }
}

/// Components from a partition whose granularity is one parameter (the grid cell side, the geometric
/// partition's regularisation), chosen by bisection so that the LESS rule spends at least `budget` clicks
/// with the coarsest such partition; the overshoot is trimmed by whole components ([`trim_components`]), so
/// the clicks equal the budget.
/// `partition(x)` returns (ids, n) and must give more components for smaller x. When even `lo` gives fewer
/// clicks than the budget, those clicks are returned (the caller reports the shortfall).
#[allow(clippy::too_many_arguments)]
pub fn matched_partition_clicks(
    labels: &[u8],
    num_classes: usize,
    rule: &LessRule,
    budget: usize,
    (lo, hi): (f32, f32),
    steps: usize,
    seed: u64,
    partition: impl Fn(f32) -> (Vec<u32>, usize),
) -> (Clicks, f32, Vec<u32>, usize) {
    let run = |x: f32| {
        let (ids, n) = partition(x);
        let c = label_components(labels, &ids, n, num_classes, rule, seed);
        (c, ids, n)
    };
    let (mut a, mut b) = (lo, hi);
    let (mut best, mut best_ids, mut best_n) = run(lo);
    let mut best_x = lo;
    if best.len() < budget {
        return (best, best_x, best_ids, best_n);
    }
    for _ in 0..steps {
        let mid = 0.5 * (a + b);
        let (c, ids, n) = run(mid);
        if c.len() >= budget {
            (best, best_ids, best_n, best_x) = (c, ids, n, mid);
            a = mid;
        } else {
            b = mid;
        }
    }
    (trim_components(best, &best_ids, budget, seed, 1 << 40), best_x, best_ids, best_n)
}

/// Change `share` of the clicks (rounded to the nearest count) to a uniformly drawn other class in
/// `1..=num_classes`: the label noise of supplement S.6. Returns how many were flipped.
pub fn flip_noise(clicks: &mut Clicks, share: f64, num_classes: usize, seed: u64) -> usize {
    let n = ((share.clamp(0.0, 1.0) * clicks.len() as f64).round() as usize).min(clicks.len());
    if num_classes < 2 || n == 0 {
        return 0;
    }
    let mut rng = stream(seed, 1 << 41);
    for j in sample(&mut rng, clicks.len(), n) {
        let old = clicks.class[j];
        // Uniform over the other classes: draw among num_classes - 1 and skip the old one.
        let mut k = rng.random_range(1..num_classes as u8);
        if k >= old && old >= 1 {
            k += 1;
        }
        clicks.class[j] = k;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trimming_keeps_whole_components_but_one() {
        // Components 0..6 with 1, 2, 3, 1, 2, 3 clicks (12 in all), point p in component p / 10.
        let ids: Vec<u32> = (0..60).map(|p| p / 10).collect();
        let mut pairs = Vec::new();
        for (c, k) in [1usize, 2, 3, 1, 2, 3].iter().enumerate() {
            for j in 0..*k {
                pairs.push(((c * 10 + j) as u32, (j + 1) as u8));
            }
        }
        let clicks = Clicks::sorted(pairs);
        for budget in 0..=13 {
            let t = trim_components(clicks.clone(), &ids, budget, 3, 9);
            assert_eq!(t.len(), budget.min(12), "budget {budget}");
            let mut per = [0usize; 6];
            for &p in &t.point {
                per[ids[p as usize] as usize] += 1;
            }
            let full = [1, 2, 3, 1, 2, 3];
            let partial = (0..6).filter(|&c| per[c] != 0 && per[c] != full[c]).count();
            assert!(partial <= 1, "budget {budget}: {per:?}");
            // Kept clicks are clicks of the input (same point, same class).
            for (&p, &k) in t.point.iter().zip(&t.class) {
                let j = clicks.point.iter().position(|&q| q == p).unwrap();
                assert_eq!(clicks.class[j], k);
            }
        }
    }

    #[test]
    fn less_clicks_exactly_the_classes_above_the_share() {
        // One component of 100 points: class 1 x 90, class 2 x 6 (> 5), class 3 x 5 (= 5, not more), ignore x 0.
        let mut labels = vec![1u8; 89];
        labels.extend([2u8; 6]);
        labels.extend([3u8; 5]);
        let ids = vec![0u32; 100];
        let c = label_components(&labels, &ids, 1, 19, &LessRule::default(), 7);
        let mut classes = c.class.clone();
        classes.sort();
        assert_eq!(classes, vec![1, 2], "class 3 holds exactly 5% and is not clicked");
        for (&p, &k) in c.point.iter().zip(&c.class) {
            assert_eq!(labels[p as usize], k, "a click carries its point's true class");
        }
        // Four points per class where the rule asks for it, at most the class's points.
        let rule = LessRule { class_share: 0.05, points_per_class: 4 };
        let c4 = label_components(&labels, &ids, 1, 19, &rule, 7);
        assert_eq!(c4.len(), 8);
        // Ignored points and class 0 are never clicked.
        let mut l2 = labels.clone();
        l2[..89].fill(0);
        let ids2: Vec<u32> = (0..100).map(|i| if i < 50 { IGNORED } else { 0 }).collect();
        let c = label_components(&l2, &ids2, 1, 19, &LessRule::default(), 7);
        assert!(c.class.iter().all(|&k| k != 0));
        assert!(c.point.iter().all(|&p| p >= 50));
    }

    #[test]
    fn policies_are_deterministic_and_seed_dependent() {
        let labels: Vec<u8> = (0..5000).map(|i| (i % 7) as u8).collect();
        let ids: Vec<u32> = (0..5000).map(|i| (i / 100) as u32).collect();
        let a = label_components(&labels, &ids, 50, 19, &LessRule::default(), 1);
        let b = label_components(&labels, &ids, 50, 19, &LessRule::default(), 1);
        let c = label_components(&labels, &ids, 50, 19, &LessRule::default(), 2);
        assert_eq!(a, b);
        assert_ne!(a.point, c.point);
        let off = [0, 1000, 3000, 5000];
        assert_eq!(random_points(&labels, &off, 300, 3), random_points(&labels, &off, 300, 3));
    }

    #[test]
    fn random_points_spend_the_budget_in_proportion() {
        let labels = vec![1u8; 10_000];
        let off = [0, 1000, 4000, 10_000];
        let c = random_points(&labels, &off, 100, 9);
        assert_eq!(c.len(), 100);
        let per = |a: usize, b: usize| c.point.iter().filter(|&&p| (a..b).contains(&(p as usize))).count();
        assert_eq!((per(0, 1000), per(1000, 4000), per(4000, 10_000)), (10, 30, 60));
        // Unlabelled points are never drawn.
        let mut l = labels.clone();
        l[..5000].fill(0);
        let c = random_points(&l, &off, 100, 9);
        assert!(c.point.iter().all(|&p| p >= 5000) && c.len() == 100);
    }

    #[test]
    fn random_scans_spend_exactly_the_budget() {
        let sizes = [1000, 2000, 500, 3000];
        let picks = random_scans(&sizes, 2600, 4);
        assert_eq!(picks.iter().map(|p| p.1).sum::<usize>(), 2600);
        for &(k, take) in &picks[..picks.len() - 1] {
            assert_eq!(take, sizes[k], "every scan but the last is complete");
        }
        let all = random_scans(&sizes, 1_000_000, 4);
        assert_eq!(all.len(), 4);
    }

    #[test]
    fn matched_partition_equals_the_budget() {
        // Points on a line 0..100 m with classes changing every 3 m: finer grids click more.
        let xyz: Vec<[f32; 3]> = (0..20_000).map(|i| [i as f32 * 0.005, 0.0, 0.0]).collect();
        let labels: Vec<u8> = xyz.iter().map(|p| 1 + ((p[0] / 3.0) as u8 % 5)).collect();
        for budget in [40, 77, 130] {
            let (c, x, _, _) =
                matched_partition_clicks(&labels, 19, &LessRule::default(), budget, (0.5, 50.0), 12, 5, |cell| {
                    grid_partition(&xyz, cell)
                });
            assert_eq!(c.len(), budget, "grid side {x} m");
        }
    }

    #[test]
    fn noise_flips_the_asked_share_to_other_classes() {
        let labels: Vec<u8> = (0..1000).map(|i| 1 + (i % 19) as u8).collect();
        let ids = vec![0u32; 1000];
        let mut clicks = Clicks { point: (0..1000).collect(), class: labels.clone() };
        assert!(
            label_components(&labels, &ids, 1, 19, &LessRule { class_share: 0.0, points_per_class: 1 }, 0).len() == 19
        );
        let n = flip_noise(&mut clicks, 0.1, 19, 3);
        assert_eq!(n, 100);
        let changed = clicks.class.iter().zip(&labels).filter(|(a, b)| a != b).count();
        assert_eq!(changed, 100, "every flipped click lands on another class");
        assert!(clicks.class.iter().all(|&k| (1..=19).contains(&k)));
        let mut c2 = Clicks { point: (0..1000).collect(), class: labels.clone() };
        assert_eq!(flip_noise(&mut c2, 0.03, 19, 3), 30);
    }
}

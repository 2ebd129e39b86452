//! Model-in-the-loop labeling, the paper's stated future work (Sec. 5: "with the predictions of an existing
//! model, the proposed pipeline can be used for annotators to pick and label component proposals of
//! high-values, such as underrepresented classes ..."). LESS labels every component of the
//! pre-segmentation; here a model trained on an earlier round's labels decides which components are labeled
//! next, under a click budget.
//!
//! A component's worth is the mean over its points of `entropy · H(p)/ln C + rarity · r(ĉ)`: the entropy of
//! the predicted class posterior, normalised to [0, 1], and the rarity of the predicted class,
//! `r(c) = ln(1/f_c) / ln(1/f_min)` over the predicted class shares `f` of the whole pool (1 for the rarest
//! predicted class, near 0 for the commonest). Its cost is the clicks the LESS rule spends on it. Components
//! are taken greedily by worth per click while they fit in the budget; those labeled in earlier rounds are
//! kept and paid first. The same fill with seeded uniform worths is the control: LESS at a smaller budget
//! by random whole components, ranked by a random worth per click like the model's, so that cheap
//! (single-class) components come first for both and only the scoring differs. (It is not a uniform draw of
//! components: a component of k classes is taken as if its draw were divided by k.)

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::annotate::Clicks;
use crate::labels::{derive_scans, TrainingLabels};
use crate::presegment::IGNORED;

/// How a component's worth is scored from a model's predictions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoreConfig {
    /// Weight of the normalised predictive entropy (uncertainty).
    pub entropy: f64,
    /// Weight of the predicted class's rarity.
    pub rarity: f64,
}

impl crate::settings::Checked for ScoreConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        r.real("entropy", self.entropy, (0.0, false), (f64::INFINITY, true), "a weight");
        r.real("rarity", self.rarity, (0.0, false), (f64::INFINITY, true), "a weight");
        r.require(
            "entropy",
            self.entropy + self.rarity > 0.0,
            self.entropy,
            "entropy and rarity weights must not both be 0 (every component would be worth the same)",
        );
    }
}

impl Default for ScoreConfig {
    fn default() -> Self {
        ScoreConfig { entropy: 1.0, rarity: 1.0 }
    }
}

/// One pre-segmented, LESS-annotated sub-sequence of the training set, reduced to what selection and label
/// derivation need (no point positions).
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    /// Index of its sequence among the training sequences.
    pub sequence: usize,
    pub scan_ids: Vec<usize>,
    /// `scans + 1` offsets into the fused points (fused points are in scan order, then point order).
    pub scan_offsets: Vec<usize>,
    /// Component of every fused point, or [`IGNORED`].
    pub ids: Vec<u32>,
    pub components: usize,
    /// The LESS rule's clicks on every component.
    pub clicks: Clicks,
}

impl Part {
    /// The part of an annotated sub-sequence of training sequence `sequence`; `None` when the policy gave
    /// no components (random points, random scans).
    pub fn from_annotated(sequence: usize, a: &crate::campaign::Annotated) -> Option<Part> {
        let comp = a.components.as_ref()?;
        Some(Part {
            sequence,
            scan_ids: a.cloud.scan_ids.clone(),
            scan_offsets: a.cloud.scan_offsets.clone(),
            ids: comp.id.clone(),
            components: comp.len(),
            clicks: a.clicks.clone(),
        })
    }

    /// Clicks the LESS rule spends on each component.
    pub fn costs(&self) -> Vec<u32> {
        let mut c = vec![0u32; self.components];
        for &p in &self.clicks.point {
            let k = self.ids[p as usize];
            if k != IGNORED {
                c[k as usize] += 1;
            }
        }
        c
    }

    /// The clicks of the chosen components only.
    pub fn chosen_clicks(&self, chosen: &[bool]) -> Clicks {
        let keep: Vec<usize> = (0..self.clicks.len())
            .filter(|&j| {
                let k = self.ids[self.clicks.point[j] as usize];
                k != IGNORED && chosen[k as usize]
            })
            .collect();
        Clicks {
            point: keep.iter().map(|&j| self.clicks.point[j]).collect(),
            class: keep.iter().map(|&j| self.clicks.class[j]).collect(),
        }
    }

    /// Training labels of every scan of the part from the chosen components' clicks: sparse, weak and
    /// propagated labels exactly as LESS derives them, none on components not chosen.
    pub fn labels(&self, chosen: &[bool]) -> Vec<TrainingLabels> {
        derive_scans(
            &self.scan_ids,
            &self.scan_offsets,
            Some((&self.ids, self.components)),
            &self.chosen_clicks(chosen),
        )
    }
}

/// A model's view of the fused points of one part: normalised entropy in [0, 1] and predicted class (1-based).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Uncertainty {
    pub entropy: Vec<f32>,
    pub predicted: Vec<u8>,
}

impl Uncertainty {
    /// From `[n, C]` log-probabilities (row-major, column k - 1 = class k), appended to `self`.
    pub fn extend_from_log_probs(&mut self, log_probs: &[f32], classes: usize) {
        let norm = (classes as f32).ln().max(f32::MIN_POSITIVE);
        for row in log_probs.chunks_exact(classes) {
            let mut h = 0f32;
            let mut best = 0;
            for (k, &lp) in row.iter().enumerate() {
                let p = lp.exp();
                if p > 0.0 {
                    h -= p * lp;
                }
                if lp > row[best] {
                    best = k;
                }
            }
            self.entropy.push((h / norm).clamp(0.0, 1.0));
            self.predicted.push(best as u8 + 1);
        }
    }
}

/// Rarity of every class (index = class, 0 unused) from the predicted class counts of the pool:
/// `ln(1/f_c) / ln(1/f_min)` over the classes predicted at least once; classes never predicted get 1 (they
/// would be the rarest), and a pool with one predicted class gives 0 to it.
pub fn rarity(predicted_counts: &[u64]) -> Vec<f64> {
    let total: u64 = predicted_counts.iter().skip(1).sum();
    let mut r = vec![1.0; predicted_counts.len()];
    if total == 0 {
        return r;
    }
    let f_min = predicted_counts.iter().skip(1).filter(|&&n| n > 0).min().copied().unwrap_or(1) as f64 / total as f64;
    let denom = (1.0 / f_min).ln();
    for (c, &n) in predicted_counts.iter().enumerate().skip(1) {
        if n > 0 {
            let f = n as f64 / total as f64;
            r[c] = if denom > 0.0 { (1.0 / f).ln() / denom } else { 0.0 };
        }
    }
    r[0] = 0.0;
    r
}

/// Adds the predicted class counts of one part (index = class, `classes + 1` entries) over points that
/// belong to a component.
pub fn predicted_counts(part: &Part, u: &Uncertainty, into: &mut [u64]) {
    for (i, &k) in part.ids.iter().enumerate() {
        if k != IGNORED {
            into[u.predicted[i] as usize] += 1;
        }
    }
}

/// The worth of every component of `part` (mean over its points, see the module doc); 0 for empty ones.
pub fn worths(part: &Part, u: &Uncertainty, rarity: &[f64], cfg: &ScoreConfig) -> Vec<f64> {
    let mut sum = vec![0f64; part.components];
    let mut n = vec![0u32; part.components];
    for (i, &k) in part.ids.iter().enumerate() {
        if k != IGNORED {
            sum[k as usize] += cfg.entropy * u.entropy[i] as f64 + cfg.rarity * rarity[u.predicted[i] as usize];
            n[k as usize] += 1;
        }
    }
    sum.iter().zip(&n).map(|(&s, &m)| if m > 0 { s / m as f64 } else { 0.0 }).collect()
}

/// Uniform random worths for every component of every part, part `j` from stream `j` of `seed`: the random
/// control of the same greedy fill.
pub fn random_worths(parts: &[Part], seed: u64) -> Vec<Vec<f64>> {
    parts
        .iter()
        .enumerate()
        .map(|(j, p)| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(j as u64);
            (0..p.components).map(|_| rng.random::<f64>()).collect()
        })
        .collect()
}

/// What [`choose`] picked.
#[derive(Clone, Debug, PartialEq)]
pub struct Choice {
    /// Per part, per component: labeled.
    pub chosen: Vec<Vec<bool>>,
    /// Clicks of the chosen components (kept ones included).
    pub clicks: usize,
    /// Clicks of the kept components alone.
    pub kept_clicks: usize,
}

/// Choose components to label: the `kept` ones first (they were paid in an earlier round), then the others
/// by worth per click, highest first (ties by part, then component), each taken when its clicks still fit in
/// `budget`. Components the LESS rule would not click (cost 0) are never chosen: they would add no label.
/// When the kept components alone exceed the budget they are all kept and nothing is added.
pub fn choose(costs: &[Vec<u32>], worths: &[Vec<f64>], kept: Option<&[Vec<bool>]>, budget: usize) -> Choice {
    let mut chosen: Vec<Vec<bool>> = costs.iter().map(|c| vec![false; c.len()]).collect();
    let mut spent = 0usize;
    if let Some(kept) = kept {
        for (j, k) in kept.iter().enumerate() {
            for (c, &on) in k.iter().enumerate() {
                if on && costs[j][c] > 0 {
                    chosen[j][c] = true;
                    spent += costs[j][c] as usize;
                }
            }
        }
    }
    let kept_clicks = spent;
    let mut order: Vec<(u32, u32)> = Vec::new();
    for (j, c) in costs.iter().enumerate() {
        for (k, &cost) in c.iter().enumerate() {
            if cost > 0 && !chosen[j][k] {
                order.push((j as u32, k as u32));
            }
        }
    }
    let per_click = |&(j, k): &(u32, u32)| worths[j as usize][k as usize] / costs[j as usize][k as usize] as f64;
    order.sort_by(|a, b| per_click(b).total_cmp(&per_click(a)).then(a.cmp(b)));
    for (j, k) in order {
        if spent >= budget {
            break;
        }
        let cost = costs[j as usize][k as usize] as usize;
        if spent + cost <= budget {
            chosen[j as usize][k as usize] = true;
            spent += cost;
        }
    }
    Choice { chosen, clicks: spent, kept_clicks }
}

/// The chosen components as lists of ids per part (what a run folder records, `selection.json`).
pub fn to_lists(chosen: &[Vec<bool>]) -> Vec<Vec<u32>> {
    chosen.iter().map(|c| c.iter().enumerate().filter(|(_, &on)| on).map(|(k, _)| k as u32).collect()).collect()
}

/// Lists of component ids back to flags, checked against the parts' component counts (a selection recorded
/// on another pre-segmentation does not fit).
pub fn from_lists(lists: &[Vec<u32>], parts: &[Part]) -> Result<Vec<Vec<bool>>, String> {
    if lists.len() != parts.len() {
        return Err(format!("the selection has {} sub-sequences, this campaign {}", lists.len(), parts.len()));
    }
    lists
        .iter()
        .zip(parts)
        .enumerate()
        .map(|(j, (l, p))| {
            let mut f = vec![false; p.components];
            for &k in l {
                *f.get_mut(k as usize)
                    .ok_or_else(|| format!("sub-sequence {j}: component {k} of {}", p.components))? = true;
            }
            Ok(f)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two scans of 3 points each; components 0 = {0, 1}, 1 = {2, 3}, 2 = {4}, point 5 ignored.
    fn part() -> Part {
        Part {
            sequence: 0,
            scan_ids: vec![7, 8],
            scan_offsets: vec![0, 3, 6],
            ids: vec![0, 0, 1, 1, 2, IGNORED],
            components: 3,
            // Component 0 has two classes clicked, 1 one, 2 one.
            clicks: Clicks { point: vec![0, 1, 3, 4], class: vec![1, 2, 3, 1] },
        }
    }

    #[test]
    fn costs_and_labels_follow_the_chosen_components() {
        let p = part();
        assert_eq!(p.costs(), vec![2, 1, 1]);
        let l = p.labels(&[false, true, false]);
        assert_eq!(l.len(), 2);
        assert_eq!(l[0].scan, 7);
        assert_eq!(l[1].scan, 8);
        // Only component 1 (points 2, 3) is labeled: a sparse click on point 3, propagated class 3 on both.
        assert_eq!(l[0].sparse, vec![0, 0, 0]);
        assert_eq!(l[1].sparse, vec![3, 0, 0]);
        assert_eq!(l[0].propagated, vec![0, 0, 3]);
        assert_eq!(l[1].propagated, vec![3, 0, 0]);
        assert_eq!(l[0].weak, vec![0, 0, 1 << 3]);
        // Everything chosen gives LESS's own labels.
        let all = p.labels(&[true, true, true]);
        let less = derive_scans(&p.scan_ids, &p.scan_offsets, Some((&p.ids, 3)), &p.clicks);
        assert_eq!(all, less);
    }

    #[test]
    fn entropy_is_normalised_and_prediction_is_the_argmax() {
        let mut u = Uncertainty::default();
        let uniform = (1.0f32 / 4.0).ln();
        let sure = [0.0f32, -30.0, -30.0, -30.0];
        let half = [(0.5f32).ln(), -40.0, (0.5f32).ln() - 1e-6, -40.0];
        let mut lp = vec![uniform; 4];
        lp.extend_from_slice(&sure);
        lp.extend_from_slice(&half);
        u.extend_from_log_probs(&lp, 4);
        assert!((u.entropy[0] - 1.0).abs() < 1e-5, "{}", u.entropy[0]);
        assert!(u.entropy[1] < 1e-4);
        // Two classes at 1/2: ln 2 / ln 4 = 0.5.
        assert!((u.entropy[2] - 0.5).abs() < 1e-4, "{}", u.entropy[2]);
        assert_eq!(u.predicted[1], 1);
        assert_eq!(u.predicted[2], 1);
    }

    #[test]
    fn rarity_is_one_for_the_rarest_and_zero_for_a_sole_class() {
        // Class 1: 900 points, class 2: 99, class 3: 1, class 4: never predicted.
        let r = rarity(&[0, 900, 99, 1, 0]);
        assert!((r[3] - 1.0).abs() < 1e-12);
        assert_eq!(r[4], 1.0);
        let f1: f64 = 0.9;
        assert!((r[1] - (1.0 / f1).ln() / (1000f64).ln()).abs() < 1e-12);
        assert!(r[1] < r[2] && r[2] < r[3]);
        assert_eq!(rarity(&[0, 5, 0])[1], 0.0);
    }

    #[test]
    fn worths_average_entropy_and_rarity_over_component_points() {
        let p = part();
        let u = Uncertainty { entropy: vec![0.2, 0.4, 1.0, 0.0, 0.5, 0.9], predicted: vec![1, 1, 2, 2, 1, 2] };
        let r = vec![0.0, 0.1, 0.8];
        let w = worths(&p, &u, &r, &ScoreConfig::default());
        assert!((w[0] - (0.3 + 0.1)).abs() < 1e-6);
        assert!((w[1] - (0.5 + 0.8)).abs() < 1e-6);
        assert!((w[2] - (0.5 + 0.1)).abs() < 1e-6);
        let only_entropy = worths(&p, &u, &r, &ScoreConfig { entropy: 1.0, rarity: 0.0 });
        assert!((only_entropy[1] - 0.5).abs() < 1e-6);
        let mut counts = vec![0u64; 3];
        predicted_counts(&p, &u, &mut counts);
        // Point 5 is in no component.
        assert_eq!(counts, vec![0, 3, 2]);
    }

    #[test]
    fn choose_keeps_first_then_fills_by_worth_per_click_within_budget() {
        let costs = vec![vec![2, 1, 1, 0], vec![3, 1]];
        let worths = vec![vec![0.9, 0.3, 0.2, 5.0], vec![0.9, 0.25]];
        // Per click: (0,0) 0.45, (0,1) 0.3, (0,2) 0.2, (1,0) 0.3, (1,1) 0.25; (0,3) costs nothing: never.
        let c = choose(&costs, &worths, None, 4);
        // 0.45 (2) -> 2; then (0,1) 0.3 -> 3; then (1,0) 0.3 costs 3, does not fit; (1,1) -> 4.
        assert_eq!(c.chosen, vec![vec![true, true, false, false], vec![false, true]]);
        assert_eq!((c.clicks, c.kept_clicks), (4, 0));
        // Kept components are paid first, whatever their worth.
        let kept = vec![vec![false, false, true, false], vec![true, false]];
        let c = choose(&costs, &worths, Some(&kept), 6);
        assert_eq!(c.kept_clicks, 4);
        assert_eq!(c.chosen, vec![vec![true, false, true, false], vec![true, false]]);
        assert_eq!(c.clicks, 6);
        // A budget below the kept clicks keeps them and adds nothing.
        let c = choose(&costs, &worths, Some(&kept), 2);
        assert_eq!((c.clicks, c.chosen.clone()), (4, kept.clone()));
        // Enough budget takes every clickable component: LESS.
        let c = choose(&costs, &worths, None, 100);
        assert_eq!(c.clicks, 8);
        assert_eq!(c.chosen, vec![vec![true, true, true, false], vec![true, true]]);
    }

    #[test]
    fn random_worths_are_seeded_and_selections_round_trip() {
        let parts = vec![part(), part()];
        let a = random_worths(&parts, 3);
        assert_eq!(a, random_worths(&parts, 3));
        assert_ne!(a, random_worths(&parts, 4));
        assert_ne!(a[0], a[1]);
        let chosen = vec![vec![true, false, true], vec![false, false, false]];
        let lists = to_lists(&chosen);
        assert_eq!(lists, vec![vec![0, 2], vec![]]);
        assert_eq!(from_lists(&lists, &parts).unwrap(), chosen);
        assert!(from_lists(&[vec![3], vec![]], &parts).unwrap_err().contains("component 3 of 3"));
        assert!(from_lists(&lists[..1], &parts).unwrap_err().contains("1 sub-sequences"));
    }
}

//! The three label types LESS derives from the clicks (paper Sec. 3.4): sparse labels (the clicked points),
//! weak labels (per point, the set of classes clicked in its component, as a bitmask) and propagated labels
//! (components with a single clicked class spread that class over all their points). Computed on the fused
//! cloud and handed out per scan, because the network trains on single scans.

use serde::{Deserialize, Serialize};

use crate::annotate::Clicks;
use crate::fuse::FusedCloud;
use crate::presegment::IGNORED;

/// Labels of one scan for training. Per point of the scan: `sparse` (class, 0 = none), `weak` (bit k set when
/// class k was clicked in the point's component; 0 = none) and `propagated` (class, 0 = none).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrainingLabels {
    /// Sequence-level index of the scan.
    pub scan: usize,
    pub sparse: Vec<u8>,
    pub weak: Vec<u32>,
    pub propagated: Vec<u8>,
}

/// Per component: the bitmask of its clicked classes.
pub fn component_masks(clicks: &Clicks, ids: &[u32], n: usize) -> Vec<u32> {
    let mut mask = vec![0u32; n];
    for (&p, &k) in clicks.point.iter().zip(&clicks.class) {
        let c = ids[p as usize];
        if c != IGNORED {
            mask[c as usize] |= 1 << k;
        }
    }
    mask
}

/// Derive the three label types of every scan of `cloud`. `components` is `None` for policies without
/// components (random points, random scans): they give sparse labels only.
pub fn derive(cloud: &FusedCloud, components: Option<(&[u32], usize)>, clicks: &Clicks) -> Vec<TrainingLabels> {
    derive_scans(&cloud.scan_ids, &cloud.scan_offsets, components, clicks)
}

/// [`derive`] from a fused cloud's scan layout only (`scan_ids`, and `scan_offsets` into the fused points):
/// what a kept pre-segmentation needs without its points.
pub fn derive_scans(
    scan_ids: &[usize],
    scan_offsets: &[usize],
    components: Option<(&[u32], usize)>,
    clicks: &Clicks,
) -> Vec<TrainingLabels> {
    let n = scan_offsets.last().copied().unwrap_or(0);
    let mut sparse = vec![0u8; n];
    for (&p, &k) in clicks.point.iter().zip(&clicks.class) {
        sparse[p as usize] = k;
    }
    let (weak, propagated) = match components {
        Some((ids, nc)) => {
            let mask = component_masks(clicks, ids, nc);
            let weak: Vec<u32> = ids.iter().map(|&c| if c == IGNORED { 0 } else { mask[c as usize] }).collect();
            let propagated =
                weak.iter().map(|&m| if m.count_ones() == 1 { m.trailing_zeros() as u8 } else { 0 }).collect();
            (weak, propagated)
        }
        None => (vec![0u32; n], vec![0u8; n]),
    };
    (0..scan_ids.len())
        .map(|k| {
            let r = scan_offsets[k]..scan_offsets[k + 1];
            // Fused points of a scan are in the scan's point order; `index` maps them back when a reader
            // dropped nothing, which `fuse` guarantees (it keeps every point).
            TrainingLabels {
                scan: scan_ids[k],
                sparse: sparse[r.clone()].to_vec(),
                weak: weak[r.clone()].to_vec(),
                propagated: propagated[r].to_vec(),
            }
        })
        .collect()
}

/// How far a scan's training labels agree with its ground truth, over points of a known class (the
/// diagnostic beside Table 6: a policy's propagated labels are only as good as its components).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelQuality {
    pub sparse: u64,
    pub sparse_correct: u64,
    pub weak: u64,
    /// Weak labels whose allowed classes include the true one.
    pub weak_holding_truth: u64,
    /// Sum of allowed classes over weak labels.
    pub weak_classes: u64,
    pub propagated: u64,
    pub propagated_correct: u64,
}

impl LabelQuality {
    /// Count one scan's labels against its ground truth (same order, 0 = unknown, not counted).
    pub fn add(&mut self, l: &TrainingLabels, truth: &[u8]) {
        for (i, &t) in truth.iter().enumerate() {
            if t == 0 {
                continue;
            }
            if l.sparse[i] != 0 {
                self.sparse += 1;
                self.sparse_correct += (l.sparse[i] == t) as u64;
            }
            if l.weak[i] != 0 {
                self.weak += 1;
                self.weak_holding_truth += ((l.weak[i] >> t) & 1) as u64;
                self.weak_classes += l.weak[i].count_ones() as u64;
            }
            if l.propagated[i] != 0 {
                self.propagated += 1;
                self.propagated_correct += (l.propagated[i] == t) as u64;
            }
        }
    }

    /// Share of correct labels, `None` when there are none.
    pub fn share(correct: u64, of: u64) -> Option<f64> {
        (of > 0).then(|| correct as f64 / of as f64)
    }
}

/// Coverage and component statistics of one annotated cloud (Table 5, S2, S3), as counts so that they add up
/// over sub-sequences and sequences.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelCounts {
    pub points: u64,
    pub sparse: u64,
    pub weak: u64,
    pub propagated: u64,
    /// Propagated labels that equal the ground truth.
    pub propagated_correct: u64,
    /// Per class (index = class): ground-truth points, clicks, points covered by a propagated label.
    pub class_points: Vec<u64>,
    pub class_sparse: Vec<u64>,
    pub class_propagated: Vec<u64>,
    /// Components by number of clicked classes: index 0 = none, 1, 2, 3 = more than two.
    pub components_by_classes: [u64; 4],
    /// Sum of clicked classes over components with at least one click.
    pub clicked_classes_sum: u64,
}

impl LabelCounts {
    pub fn new(num_classes: usize) -> Self {
        LabelCounts {
            class_points: vec![0; num_classes + 1],
            class_sparse: vec![0; num_classes + 1],
            class_propagated: vec![0; num_classes + 1],
            ..Default::default()
        }
    }

    /// Count one cloud with its ground truth `truth` (0 = ignore), components and clicks.
    pub fn add(&mut self, truth: &[u8], components: Option<(&[u32], usize)>, clicks: &Clicks) {
        self.points += truth.len() as u64;
        self.sparse += clicks.len() as u64;
        for &t in truth {
            self.class_points[t as usize] += 1;
        }
        for &k in &clicks.class {
            self.class_sparse[k as usize] += 1;
        }
        let Some((ids, n)) = components else { return };
        let mask = component_masks(clicks, ids, n);
        for m in &mask {
            let k = m.count_ones() as usize;
            self.components_by_classes[k.min(3)] += 1;
            if k > 0 {
                self.clicked_classes_sum += k as u64;
            }
        }
        for (i, &c) in ids.iter().enumerate() {
            if c == IGNORED {
                continue;
            }
            let m = mask[c as usize];
            if m != 0 {
                self.weak += 1;
            }
            if m.count_ones() == 1 {
                self.propagated += 1;
                self.class_propagated[truth[i] as usize] += 1;
                if m.trailing_zeros() as u8 == truth[i] {
                    self.propagated_correct += 1;
                }
            }
        }
    }

    pub fn merge(&mut self, o: &LabelCounts) {
        self.points += o.points;
        self.sparse += o.sparse;
        self.weak += o.weak;
        self.propagated += o.propagated;
        self.propagated_correct += o.propagated_correct;
        for (a, b) in [
            (&mut self.class_points, &o.class_points),
            (&mut self.class_sparse, &o.class_sparse),
            (&mut self.class_propagated, &o.class_propagated),
        ] {
            if a.len() < b.len() {
                a.resize(b.len(), 0);
            }
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        for k in 0..4 {
            self.components_by_classes[k] += o.components_by_classes[k];
        }
        self.clicked_classes_sum += o.clicked_classes_sum;
    }

    /// Components with at least one click.
    pub fn labeled_components(&self) -> u64 {
        self.components_by_classes[1..].iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuse::FusedCloud;

    fn cloud(n: usize, scans: &[usize]) -> FusedCloud {
        let mut offsets = vec![0];
        for s in scans {
            offsets.push(offsets.last().unwrap() + s);
        }
        assert_eq!(*offsets.last().unwrap(), n);
        FusedCloud {
            xyz: vec![[0.0; 3]; n],
            scan: (0..scans.len()).flat_map(|k| std::iter::repeat_n(k as u32, scans[k])).collect(),
            index: scans.iter().flat_map(|&s| 0..s as u32).collect(),
            range: vec![1.0; n],
            labels: None,
            instances: None,
            scan_ids: (10..10 + scans.len()).collect(),
            scan_offsets: offsets,
            origin: [0.0; 3],
            origins: vec![[0.0; 3]; scans.len()],
        }
    }

    #[test]
    fn weak_and_propagated_follow_the_clicks_of_each_component() {
        // Components: 0 = points 0..4 (clicked: 1), 1 = points 4..8 (clicked: 2 and 5), points 8, 9 ignored.
        let ids = [0, 0, 0, 0, 1, 1, 1, 1, IGNORED, IGNORED];
        let clicks = Clicks { point: vec![1, 4, 6], class: vec![1, 2, 5] };
        let c = cloud(10, &[6, 4]);
        let l = derive(&c, Some((&ids, 2)), &clicks);
        assert_eq!(l.len(), 2);
        assert_eq!((l[0].scan, l[1].scan), (10, 11));
        assert_eq!(l[0].sparse, vec![0, 1, 0, 0, 2, 0]);
        assert_eq!(l[1].sparse, vec![5, 0, 0, 0]);
        let m = (1 << 2) | (1 << 5);
        assert_eq!(l[0].weak, vec![2, 2, 2, 2, m, m]);
        assert_eq!(l[1].weak, vec![m, m, 0, 0]);
        assert_eq!(l[0].propagated, vec![1, 1, 1, 1, 0, 0]);
        assert_eq!(l[1].propagated, vec![0, 0, 0, 0]);
        // Counts: 3 clicks, 8 weak, 4 propagated of which 3 correct.
        let truth = [1, 1, 1, 3, 2, 2, 5, 5, 4, 4];
        let mut counts = LabelCounts::new(19);
        counts.add(&truth, Some((&ids, 2)), &clicks);
        assert_eq!(
            (counts.points, counts.sparse, counts.weak, counts.propagated, counts.propagated_correct),
            (10, 3, 8, 4, 3)
        );
        // The same numbers from the per-scan training labels, plus the weak labels that hold the truth.
        let mut q = LabelQuality::default();
        for s in &l {
            q.add(s, &truth[c.scan_slice(s.scan - c.scan_ids[0])]);
        }
        assert_eq!((q.sparse, q.sparse_correct, q.weak, q.propagated, q.propagated_correct), (3, 3, 8, 4, 3));
        // Point 3 (truth 3) carries the weak label {1}: 7 of the 8 weak labels hold the truth.
        assert_eq!((q.weak_holding_truth, q.weak_classes), (7, 12));
        assert_eq!(counts.components_by_classes, [0, 1, 1, 0]);
        assert_eq!(counts.clicked_classes_sum, 3);
        assert_eq!(counts.class_propagated[1], 3);
        assert_eq!(counts.class_propagated[3], 1);
        // Without components only sparse labels exist.
        let l = derive(&c, None, &clicks);
        assert!(l.iter().all(|s| s.weak.iter().all(|&w| w == 0) && s.propagated.iter().all(|&p| p == 0)));
    }
}

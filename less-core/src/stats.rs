//! Class statistics of a dataset (the paper's Table 1 and the simulator's calibration): points per training
//! class, points per scan, and how the points of each class split over object instances.

use std::collections::HashMap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::classes::{instance, semantic, LabelSpace};
use crate::dataset::{Dataset, DatasetError};

/// Counts over the labelled scans of some sequences.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassStats {
    pub label_space: Option<LabelSpace>,
    pub scans: usize,
    pub points: u64,
    /// Points per training id (index 0 = ignore).
    pub per_class: Vec<u64>,
    /// Distinct instances per training id (things only; stuff has instance 0).
    pub instances: Vec<usize>,
    /// Points of the largest instance of each class.
    pub largest_instance: Vec<u64>,
    /// Points per training id on moving objects ([`LabelSpace::is_moving_raw`]); empty in counts made before
    /// they were kept.
    #[serde(default)]
    pub moving: Vec<u64>,
}

impl ClassStats {
    pub fn count(&self, space: LabelSpace, class: &str) -> Option<u64> {
        space.class_id(class).map(|id| self.per_class[id as usize])
    }

    /// What keeps these counts from measuring every class of `space`: each class with fewer than
    /// `min_points` points, each thing class with fewer than `min_instances` distinct instances, one line per
    /// shortfall (empty when every class is measurable).
    pub fn shortfalls(&self, space: LabelSpace, min_instances: usize, min_points: u64) -> Vec<String> {
        let mut out = Vec::new();
        for id in 1..=space.num_classes() as u8 {
            let name = space.class_name(id);
            let points = self.per_class.get(id as usize).copied().unwrap_or(0);
            if points < min_points {
                out.push(format!("{name}: {points} points, fewer than {min_points}"));
            }
            let instances = self.instances.get(id as usize).copied().unwrap_or(0);
            if space.is_thing(id) && instances < min_instances {
                out.push(format!("{name}: {instances} instances, fewer than {min_instances}"));
            }
        }
        out
    }
}

/// Per scan: points per class, points per (class, instance), points, moving points per class.
type ScanCounts = (Vec<u64>, HashMap<(u8, u16), u64>, usize, Vec<u64>);

/// From points per (class, sequence, instance) to instances per class and the points of each class's
/// largest instance, for `n` classes.
pub(crate) fn instance_summary(points: HashMap<(u8, usize, u16), u64>, n: usize) -> (Vec<usize>, Vec<u64>) {
    let mut instances = vec![0usize; n];
    let mut largest = vec![0u64; n];
    for ((c, _, _), p) in points {
        instances[c as usize] += 1;
        largest[c as usize] = largest[c as usize].max(p);
    }
    (instances, largest)
}

/// Count classes and instances over every scan of `sequences` (each must have labels), in parallel over scans.
pub fn class_stats(
    ds: &Dataset,
    sequences: &[String],
    progress: &indicatif::ProgressBar,
) -> Result<ClassStats, DatasetError> {
    let space = ds.info.label_space;
    let lut = space.lut();
    let n = space.num_classes() + 1;
    let mut per_class = vec![0u64; n];
    let mut moving = vec![0u64; n];
    let mut scans = 0;
    let mut points = 0u64;
    // (class, sequence, instance) -> points
    let mut inst_points: HashMap<(u8, usize, u16), u64> = HashMap::new();
    for (si, id) in sequences.iter().enumerate() {
        let seq = ds.sequence(id)?;
        // Skipping an unlabelled sequence would change every share without notice.
        seq.labels()?;
        progress.inc_length(seq.len() as u64);
        let parts: Vec<ScanCounts> = (0..seq.len())
            .into_par_iter()
            .map(|i| {
                let scan = seq.read_scan(i)?;
                let mut counts = vec![0u64; n];
                let mut moves = vec![0u64; n];
                let mut inst = HashMap::new();
                for &w in scan.labels.as_deref().unwrap_or(&[]) {
                    let c = lut[semantic(w) as usize];
                    counts[c as usize] += 1;
                    moves[c as usize] += space.is_moving_raw(semantic(w)) as u64;
                    if instance(w) != 0 && c != 0 {
                        *inst.entry((c, instance(w))).or_insert(0) += 1;
                    }
                }
                progress.inc(1);
                Ok((counts, inst, scan.len(), moves))
            })
            .collect::<Result<_, DatasetError>>()?;
        for (counts, inst, len, moves) in parts {
            scans += 1;
            points += len as u64;
            for (a, b) in per_class.iter_mut().zip(counts) {
                *a += b;
            }
            for (a, b) in moving.iter_mut().zip(moves) {
                *a += b;
            }
            for ((c, i), p) in inst {
                *inst_points.entry((c, si, i)).or_insert(0) += p;
            }
        }
    }
    let (instances, largest_instance) = instance_summary(inst_points, n);
    Ok(ClassStats { label_space: Some(space), scans, points, per_class, instances, largest_instance, moving })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shortfalls_name_each_class_short_of_points_or_instances() {
        let space = LabelSpace::SemanticKitti;
        let n = space.num_classes() + 1;
        let mut s = ClassStats {
            label_space: Some(space),
            per_class: vec![100; n],
            instances: vec![3; n],
            ..Default::default()
        };
        assert!(s.shortfalls(space, 3, 100).is_empty());
        // Stuff classes have no instances and need none.
        let road = space.class_id("road").unwrap() as usize;
        s.instances[road] = 0;
        assert!(s.shortfalls(space, 3, 100).is_empty());
        let bicycle = space.class_id("bicycle").unwrap() as usize;
        s.instances[bicycle] = 2;
        s.per_class[road] = 99;
        assert_eq!(
            s.shortfalls(space, 3, 100),
            vec!["bicycle: 2 instances, fewer than 3".to_string(), "road: 99 points, fewer than 100".to_string()]
        );
        // nuScenes counts barriers as objects.
        let nusc = LabelSpace::Nuscenes;
        assert!(nusc.is_thing(nusc.class_id("barrier").unwrap()) && !nusc.is_thing(nusc.class_id("manmade").unwrap()));
    }
}

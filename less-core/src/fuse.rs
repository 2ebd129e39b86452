//! Step (a) of the LESS pre-segmentation (paper Sec. 3.3 (a), "Fuse overlapping scans"): a sequence is split
//! into sub-sequences of `t` consecutive scans ([`subsequences`]) and the scans of each sub-sequence are
//! brought into one frame with the ego-poses ([`fuse`], [`fuse_sequence`]), so that one click can label the
//! same instance across overlapping scans. The paper fuses t = 5 scans for SemanticKITTI 0.1 %, 100 for 0.01 %
//! and 40 for nuScenes (supplement S.1, `tables.toml` `fused_scans`).
//!
//! Every fused point remembers its scan and its index within that scan (labels go back to single scans later)
//! and its range to *its own* scan's sensor origin: the adaptive connectivity threshold of step (c) is
//! `max(r_u, r_v) * d` with r measured from the sensor that saw the point.

use std::ops::Range;

use nalgebra::{Matrix4, Vector3, Vector4};
use rayon::prelude::*;

use crate::classes::{semantic, LabelSpace};
use crate::dataset::{DatasetError, Sequence};
use crate::scan::Scan;

/// Splits scans `0..n_scans` into consecutive sub-sequences of `t` scans; the last one may be shorter.
///
/// `t = 0` is a caller bug: it panics in debug builds and gives the whole sequence as one sub-sequence in
/// release builds. `n_scans = 0` gives no sub-sequence.
pub fn subsequences(n_scans: usize, t: usize) -> Vec<Range<usize>> {
    debug_assert!(t > 0, "subsequences: t = 0 scans per sub-sequence");
    if n_scans == 0 {
        return Vec::new();
    }
    let t = if t == 0 { n_scans } else { t };
    (0..n_scans).step_by(t).map(|s| s..(s + t).min(n_scans)).collect()
}

/// Points of several scans in one frame: the sequence frame shifted by [`FusedCloud::origin`].
///
/// Per-point arrays (`xyz`, `scan`, `index`, `range`, `labels`, `instances`) are ordered by fused scan, then by
/// point index within the scan.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FusedCloud {
    /// Position in the fused frame (sequence frame minus `origin`), metres.
    pub xyz: Vec<[f32; 3]>,
    /// Fused scan of each point: an index into `scan_ids`.
    pub scan: Vec<u32>,
    /// Index of each point within its own scan.
    pub index: Vec<u32>,
    /// Distance of each point to its own scan's sensor origin, metres.
    pub range: Vec<f32>,
    /// Training class of each point (0 = ignore), when every fused scan has labels.
    pub labels: Option<Vec<u8>>,
    /// The full raw label word of each point (semantic id in the low 16 bits, instance in the high 16), so
    /// that the same instance id under two semantic classes stays two instances. Present with `labels`.
    pub instances: Option<Vec<u32>>,
    /// Sequence-level scan index of each fused scan.
    pub scan_ids: Vec<usize>,
    /// `scans + 1` offsets: the points of fused scan k are `scan_offsets[k]..scan_offsets[k + 1]`.
    pub scan_offsets: Vec<usize>,
    /// The sequence-frame point subtracted from every position: the sensor origin of the first fused scan,
    /// so that f32 keeps millimetres kilometres away from the start of the sequence.
    pub origin: [f64; 3],
    /// Sensor origin of each fused scan in the fused frame.
    pub origins: Vec<[f32; 3]>,
}

impl FusedCloud {
    /// Number of fused points.
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    /// Number of fused scans.
    pub fn n_scans(&self) -> usize {
        self.scan_ids.len()
    }

    /// Range of the points of fused scan `k` in the per-point arrays.
    pub fn scan_slice(&self, k: usize) -> Range<usize> {
        self.scan_offsets[k]..self.scan_offsets[k + 1]
    }
}

fn translation(m: &Matrix4<f64>) -> Vector3<f64> {
    m.fixed_view::<3, 1>(0, 3).into_owned()
}

/// One scan's share of the output arrays, written by one rayon task.
struct ScanOut<'a> {
    xyz: &'a mut [[f32; 3]],
    scan: &'a mut [u32],
    index: &'a mut [u32],
    range: &'a mut [f32],
    labels: Option<&'a mut [u8]>,
    instances: Option<&'a mut [u32]>,
}

/// Splits `s` into consecutive pieces of the given lengths.
fn split_lengths<T>(mut s: &mut [T], lengths: impl Iterator<Item = usize>) -> Vec<&mut [T]> {
    let mut out = Vec::new();
    for n in lengths {
        let (head, tail) = std::mem::take(&mut s).split_at_mut(n);
        out.push(head);
        s = tail;
    }
    out
}

/// Fuses `scans` (each in its own sensor frame) with their LiDAR poses (`poses[k] * p` maps a point of scan k
/// into the sequence frame); `scan_ids` are the scans' sequence-level indices, kept in the output.
///
/// Transforms are done in f64 and the result is stored relative to the first scan's sensor origin. Labels
/// are kept only when every scan has them (a scan without labels makes `labels` and `instances` `None`).
/// Deterministic: the output is ordered by scan, then by point, whatever the thread count.
///
/// Panics when `scans`, `poses` and `scan_ids` differ in length or a scan's labels differ in length from
/// its points (caller bugs: [`Sequence::read_scan`] checks the latter).
pub fn fuse(scans: &[Scan], poses: &[Matrix4<f64>], scan_ids: &[usize], space: LabelSpace) -> FusedCloud {
    assert_eq!(scans.len(), poses.len(), "fuse: one pose per scan");
    assert_eq!(scans.len(), scan_ids.len(), "fuse: one scan id per scan");
    for (k, s) in scans.iter().enumerate() {
        if let Some(l) = &s.labels {
            assert_eq!(l.len(), s.points.len(), "fuse: scan {k} has {} labels for {} points", l.len(), s.len());
        }
    }
    let mut scan_offsets = Vec::with_capacity(scans.len() + 1);
    scan_offsets.push(0usize);
    for s in scans {
        scan_offsets.push(scan_offsets.last().unwrap() + s.len());
    }
    let n = *scan_offsets.last().unwrap();
    assert!(n <= u32::MAX as usize, "fuse: {n} points do not fit u32 indices");

    let origin = poses.first().map(translation).unwrap_or_else(Vector3::zeros);
    let origins = poses.iter().map(|p| (translation(p) - origin).map(|v| v as f32).into()).collect();
    let has_labels = !scans.is_empty() && scans.iter().all(|s| s.labels.is_some());
    let lut = if has_labels { space.lut() } else { Vec::new() };

    let mut xyz = vec![[0f32; 3]; n];
    let mut scan = vec![0u32; n];
    let mut index = vec![0u32; n];
    let mut range = vec![0f32; n];
    let mut labels = has_labels.then(|| vec![0u8; n]);
    let mut instances = has_labels.then(|| vec![0u32; n]);

    let lens = || scans.iter().map(Scan::len);
    let mut label_parts: Vec<Option<&mut [u8]>> = match labels.as_deref_mut() {
        Some(l) => split_lengths(l, lens()).into_iter().map(Some).collect(),
        None => (0..scans.len()).map(|_| None).collect(),
    };
    let mut instance_parts: Vec<Option<&mut [u32]>> = match instances.as_deref_mut() {
        Some(l) => split_lengths(l, lens()).into_iter().map(Some).collect(),
        None => (0..scans.len()).map(|_| None).collect(),
    };
    let outs: Vec<ScanOut> = split_lengths(&mut xyz, lens())
        .into_iter()
        .zip(split_lengths(&mut scan, lens()))
        .zip(split_lengths(&mut index, lens()))
        .zip(split_lengths(&mut range, lens()))
        .zip(label_parts.drain(..).zip(instance_parts.drain(..)))
        .map(|((((xyz, scan), index), range), (labels, instances))| ScanOut {
            xyz,
            scan,
            index,
            range,
            labels,
            instances,
        })
        .collect();

    outs.into_par_iter().zip(scans.par_iter().zip(poses.par_iter())).enumerate().for_each(|(k, (out, (s, pose)))| {
        // Rows of [R | t - origin]: each point is mapped in f64 before the f32 store.
        let mut m = *pose;
        m[(0, 3)] -= origin.x;
        m[(1, 3)] -= origin.y;
        m[(2, 3)] -= origin.z;
        for (i, p) in s.points.iter().enumerate() {
            let v = Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            let q = m * v;
            out.xyz[i] = [q.x as f32, q.y as f32, q.z as f32];
            out.range[i] = (v.x * v.x + v.y * v.y + v.z * v.z).sqrt() as f32;
            out.scan[i] = k as u32;
            out.index[i] = i as u32;
        }
        if let (Some(words), Some(l), Some(inst)) = (&s.labels, out.labels, out.instances) {
            for (i, &w) in words.iter().enumerate() {
                l[i] = lut[semantic(w) as usize];
                inst[i] = w;
            }
        }
    });

    FusedCloud {
        xyz,
        scan,
        index,
        range,
        labels,
        instances,
        scan_ids: scan_ids.to_vec(),
        scan_offsets,
        origin: [origin.x, origin.y, origin.z],
        origins,
    }
}

/// Reads scans `scans` of `seq` (in parallel) and fuses them with the sequence's poses.
pub fn fuse_sequence(seq: &Sequence, scans: Range<usize>, space: LabelSpace) -> Result<FusedCloud, DatasetError> {
    if scans.start > scans.end || scans.end > seq.len() || scans.end > seq.poses.len() {
        return Err(DatasetError::mismatch(
            &seq.dir,
            format!("scans {scans:?} out of range: the sequence has {} scans", seq.len()),
        ));
    }
    let read: Vec<Scan> = scans.clone().into_par_iter().map(|i| seq.read_scan(i)).collect::<Result<_, _>>()?;
    let ids: Vec<usize> = scans.clone().collect();
    Ok(fuse(&read, &seq.poses[scans], &ids, space))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::label_word;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

    fn pose(t: [f64; 3], roll: f64, pitch: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
    }

    #[test]
    fn subsequences_split_counts() {
        assert_eq!(subsequences(12, 5), vec![0..5, 5..10, 10..12]);
        assert_eq!(subsequences(10, 5), vec![0..5, 5..10]);
        assert_eq!(subsequences(3, 100), vec![0..3]);
        assert_eq!(subsequences(0, 5), Vec::<Range<usize>>::new());
        assert_eq!(subsequences(7, 1).len(), 7);
        let r = subsequences(4071, 40);
        assert_eq!(r.len(), 102);
        assert_eq!(r.iter().map(|r| r.len()).sum::<usize>(), 4071);
        assert!(r.windows(2).all(|w| w[0].end == w[1].start));
    }

    #[test]
    fn a_world_point_stays_fixed_after_fusing_two_scans_from_different_poses() {
        // Far from the sequence start, where f32 in the sequence frame would lose centimetres.
        let a = pose([3000.0, -2500.0, 40.0], 0.01, -0.02, 0.3);
        let b = pose([3007.5, -2498.0, 40.2], -0.015, 0.01, 0.9);
        let world = [Point3::new(3012.25, -2490.5, 41.0), Point3::new(2995.0, -2510.125, 38.5)];
        let scan_of = |p: &Isometry3<f64>, words: [u32; 2]| Scan {
            points: world
                .iter()
                .map(|w| {
                    let q = p.inverse_transform_point(w);
                    [q.x as f32, q.y as f32, q.z as f32, 0.5]
                })
                .collect(),
            labels: Some(words.to_vec()),
        };
        let scans =
            [scan_of(&a, [label_word(10, 3), label_word(40, 0)]), scan_of(&b, [label_word(10, 3), label_word(252, 3)])];
        let cloud = fuse(&scans, &[a.to_homogeneous(), b.to_homogeneous()], &[17, 18], LabelSpace::SemanticKitti);
        assert_eq!(cloud.len(), 4);
        assert_eq!(cloud.scan_offsets, vec![0, 2, 4]);
        assert_eq!(cloud.scan_ids, vec![17, 18]);
        assert_eq!(cloud.scan, vec![0, 0, 1, 1]);
        assert_eq!(cloud.index, vec![0, 1, 0, 1]);
        assert_eq!(cloud.scan_slice(1), 2..4);
        assert_eq!(cloud.origin, [3000.0, -2500.0, 40.0]);
        let ob = cloud.origins[1];
        assert!((ob[0] - 7.5).abs() < 1e-5 && (ob[1] - 2.0).abs() < 1e-5 && (ob[2] - 0.2).abs() < 1e-5);
        for k in 0..2 {
            for (j, w) in world.iter().enumerate() {
                let p = cloud.xyz[2 * k + j];
                let got = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) + Vector3::from(cloud.origin);
                // The scan stores f32 sensor-frame points (about 1e-6 m at 20 m): millimetre agreement.
                assert!((got - w.coords).norm() < 1e-3, "scan {k} point {j}: {got:?} vs {w:?}");
                let o = [a, b][k].translation.vector;
                let range = (w.coords - o).norm() as f32;
                assert!((cloud.range[2 * k + j] - range).abs() < 1e-3);
            }
        }
        // The same world point seen from both poses lands on the same fused position.
        let (p, q) = (cloud.xyz[0], cloud.xyz[2]);
        assert!((0..3).all(|i| (p[i] - q[i]).abs() < 1e-3), "{p:?} vs {q:?}");
        let s = LabelSpace::SemanticKitti;
        let car = s.class_id("car").unwrap();
        assert_eq!(cloud.labels.as_deref(), Some(&[car, s.class_id("road").unwrap(), car, car][..]));
        // Instance 3 of car (10) and of moving-car (252) stay distinct.
        let inst = cloud.instances.as_ref().unwrap();
        assert_eq!(inst[0], inst[2]);
        assert_ne!(inst[0], inst[3]);
    }

    #[test]
    fn fuse_sequence_reads_the_scans_and_poses_of_a_range() {
        use crate::dataset::{Calib, Dataset, SequenceWriter};
        let dir = tempfile::tempdir().unwrap();
        let calib = Calib { tr: Matrix4::identity(), projections: Vec::new() };
        let poses: Vec<Matrix4<f64>> =
            (0..4).map(|k| pose([2.0 * k as f64, 0.5, 0.0], 0.0, 0.0, 0.1 * k as f64).to_homogeneous()).collect();
        let scans: Vec<Scan> = (0..4)
            .map(|k| Scan {
                points: (0..3 + k).map(|i| [5.0 + i as f32, 1.0, -1.5, 0.1]).collect(),
                labels: Some((0..3 + k).map(|i| label_word(40 + (i % 2) as u16 * 10, k as u16)).collect()),
            })
            .collect();
        let mut w = SequenceWriter::create(dir.path(), "00", calib).unwrap();
        for (i, s) in scans.iter().enumerate() {
            w.write_scan(i, s).unwrap();
        }
        w.finish(&poses, &[0.0, 0.1, 0.2, 0.3]).unwrap();
        let seq = Dataset::open(dir.path()).unwrap().sequence("00").unwrap();
        let got = fuse_sequence(&seq, 1..3, LabelSpace::SemanticKitti).unwrap();
        let want = fuse(&scans[1..3], &seq.poses[1..3], &[1, 2], LabelSpace::SemanticKitti);
        assert_eq!(got, want);
        assert_eq!(got.len(), 4 + 5);
        assert_eq!(got.scan_ids, vec![1, 2]);
        assert!((got.origin[0] - 2.0).abs() < 1e-9);
        assert!(fuse_sequence(&seq, 3..5, LabelSpace::SemanticKitti).is_err());
    }

    #[test]
    fn labels_are_dropped_when_a_scan_has_none_and_empty_input_is_empty() {
        let s1 = Scan { points: vec![[1.0, 0.0, 0.0, 0.0]], labels: Some(vec![40]) };
        let s2 = Scan { points: vec![[2.0, 0.0, 0.0, 0.0]; 2], labels: None };
        let id = Matrix4::identity();
        let c = fuse(&[s1, s2], &[id, id], &[0, 1], LabelSpace::SemanticKitti);
        assert_eq!(c.len(), 3);
        assert!(c.labels.is_none() && c.instances.is_none());
        assert_eq!(c.range, vec![1.0, 2.0, 2.0]);
        let e = fuse(&[], &[], &[], LabelSpace::Nuscenes);
        assert!(e.is_empty());
        assert_eq!(e.scan_offsets, vec![0]);
    }
}

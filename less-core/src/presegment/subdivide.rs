//! Step (d) of the pre-segmentation (paper Sec. 3.3, supplement S.1): components wider than 2 m cut along a
//! 2 m grid, and components of too few points dropped.

use rayon::prelude::*;

use super::keys::*;
use super::*;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presegment::testing::{cloud_of, grid_box, n_labels};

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
}

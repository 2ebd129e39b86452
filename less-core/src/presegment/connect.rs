//! Step (c) of the pre-segmentation (paper Sec. 3.3): exact connected components of the graph whose edges join
//! the points closer than the adaptive distance `max(r_u, r_v) * d`, over a spatial hash of cells, joined by a
//! lock-free union-find in parallel.

use std::sync::atomic::{AtomicU32, Ordering::Relaxed};

use rayon::prelude::*;

use super::keys::*;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presegment::testing::{grid_box, n_labels, norm};
    use crate::presegment::IGNORED;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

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

    #[test]
    fn range_bands_double_from_one_metre() {
        assert_eq!(band_of(1.0), 0);
        assert_eq!(band_of(2.0), 1);
        assert_eq!(band_of(2.0f32.next_up()), 2);
        assert_eq!(band_of(0.3), 0);
    }
}

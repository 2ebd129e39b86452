//! Geometric partition: the "geometric partition (SPG / OneThingOneClick)" annotation baseline of the paper's
//! Table 6, superpoints from handcrafted local shape features in the spirit of Landrieu & Simonovsky (SPG,
//! CVPR 2018).
//!
//! * [`features`]: per point, PCA of the point and its `k_features` nearest neighbours (within `max_edge_m`;
//!   SPG takes 45, the default here 20). With the covariance eigenvalues l1 >= l2 >= l3 and s_i = sqrt(l_i)
//!   (Demantke et al. 2011 and SPG's code use the standard deviations), linearity (s1 - s2) / s1, planarity
//!   (s2 - s3) / s1, scattering s3 / s1, and SPG's verticality: u = l1 |e1| + l2 |e2| + l3 |e3|
//!   (component-wise absolute eigenvectors), verticality u_z / |u| (0 on a floor, about 0.7 on a wall, 1 on a
//!   pole). A degenerate neighbourhood (l1 = 0: one point, duplicates) gets all four features 0.
//! * [`graph`]: the symmetrised graph of the `k` nearest neighbours (SPG: 10), each edge weighted by the
//!   Euclidean distance between the 4-d feature vectors of its ends, plus `xyz_weight` times its length,
//!   sorted by weight once.
//! * [`GeometricGraph::partition`]: superpoints as the connected components of the edges lighter than
//!   `lambda` (Kruskal order, one union-find pass). SPG instead solves the l0 cut pursuit (a piecewise-constant
//!   approximation of the features with a penalty `lambda` on the boundary length). Thresholding is single
//!   linkage: one light edge joins two regions, and a slow feature gradient chains two shapes together,
//!   where cut pursuit weighs the whole boundary against the fit inside each part. What it keeps is the role
//!   the baseline needs: one granularity parameter, monotone (a smaller `lambda` never gives fewer
//!   components) and cheap enough for [`crate::annotate::matched_partition_clicks`] to bisect (over
//!   [`GeometricGraph::lambda_range`]).
//! * [`features_and_graph`]: both, sharing one neighbour search.
//!
//! With `voxel_m > 0` the cloud is first reduced to voxel centroids (as SPG prunes its clouds): features and
//! graph are computed over the voxels, every point takes its voxel's features and component.
//!
//! Neighbours are exact (ties broken by index) from a uniform grid hash of cell side `max_edge_m`, so every
//! output is a function of the cloud and the config only, whatever the thread count. Nothing is subdivided
//! or dropped here: the runner decides.

use std::borrow::Cow;

use nalgebra::{Matrix3, SymmetricEigen};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of the geometric partition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeometricConfig {
    /// Neighbours of each point (or voxel) in the graph.
    pub k: usize,
    /// Neighbours in the PCA (of the point and its `k_features` nearest). Larger than `k`, as in SPG (45 for
    /// features, 10 for the graph): small neighbourhoods on regular samplings (voxel centroids) are
    /// anisotropic, which makes the verticality of a wall swing between 0.5 and 0.9.
    pub k_features: usize,
    /// Neighbours further than this are ignored, metres: no edge is longer.
    pub max_edge_m: f32,
    /// Side of the voxels the cloud is reduced to before features and graph, metres (0 = off, every point a
    /// node).
    pub voxel_m: f32,
    /// Added to an edge's weight per metre of its length (0 = weights are feature distances only).
    pub xyz_weight: f32,
}

impl Default for GeometricConfig {
    fn default() -> Self {
        GeometricConfig { k: 10, k_features: 20, max_edge_m: 0.5, voxel_m: 0.1, xyz_weight: 0.0 }
    }
}

/// Local shape features of each point, each in `[0, 1]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Features {
    pub linearity: Vec<f32>,
    pub planarity: Vec<f32>,
    pub scattering: Vec<f32>,
    pub verticality: Vec<f32>,
}

impl Features {
    pub fn len(&self) -> usize {
        self.linearity.len()
    }

    pub fn is_empty(&self) -> bool {
        self.linearity.is_empty()
    }

    /// The 4-d feature vector of point `i` (linearity, planarity, scattering, verticality).
    pub fn get(&self, i: usize) -> [f32; 4] {
        [self.linearity[i], self.planarity[i], self.scattering[i], self.verticality[i]]
    }

    fn from_rows(rows: &[[f32; 4]], node_of: &[u32]) -> Features {
        let row = |i: usize| if node_of.is_empty() { rows[i] } else { rows[node_of[i] as usize] };
        let n = if node_of.is_empty() { rows.len() } else { node_of.len() };
        let col = |c: usize| (0..n).into_par_iter().map(|i| row(i)[c]).collect();
        Features { linearity: col(0), planarity: col(1), scattering: col(2), verticality: col(3) }
    }
}

/// The kNN graph of a cloud (over its voxels when `voxel_m > 0`), edges sorted by weight.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GeometricGraph {
    /// Points of the cloud.
    pub n_points: usize,
    /// Nodes of the graph: the points, or the voxels numbered by their smallest point index.
    pub n_nodes: usize,
    /// Node of each point; empty when the nodes are the points.
    pub node_of: Vec<u32>,
    /// Edges `[u, v]` between nodes, `u < v`, each once, in order of (weight, u, v).
    pub edges: Vec<[u32; 2]>,
    /// Weight of each edge: non-decreasing.
    pub weights: Vec<f32>,
}

impl GeometricGraph {
    pub fn n_edges(&self) -> usize {
        self.edges.len()
    }

    /// The interval of useful `lambda`s: at its low end (0) every node is alone, at its high end (just above
    /// the heaviest edge) every connected part of the graph is one component. (0, 1) without edges.
    pub fn lambda_range(&self) -> (f32, f32) {
        match self.weights.last() {
            // The next float up (weights are non-negative and finite, or f32::MAX).
            Some(&w) => (0.0, f32::from_bits(w.to_bits() + 1)),
            None => (0.0, 1.0),
        }
    }

    /// Superpoints: the connected components of the edges of weight `< lambda`, numbered densely by their
    /// smallest point index; returns each point's component and their count. A smaller `lambda` never gives
    /// fewer components (the edge sets are nested). O(E alpha) for the E edges below `lambda`.
    pub fn partition(&self, lambda: f32) -> (Vec<u32>, usize) {
        let cut = self.weights.partition_point(|&w| w < lambda);
        let mut parent: Vec<u32> = (0..self.n_nodes as u32).collect();
        for &[u, v] in &self.edges[..cut] {
            let (a, b) = (find(&mut parent, u), find(&mut parent, v));
            // Link the larger root under the smaller: roots are the smallest node of their set.
            if a < b {
                parent[b as usize] = a;
            } else if b < a {
                parent[a as usize] = b;
            }
        }
        // Roots are smallest members, so numbering roots in node order numbers components by smallest node,
        // and nodes are numbered by smallest point.
        let mut comp = vec![0u32; self.n_nodes];
        let mut n = 0u32;
        for u in 0..self.n_nodes {
            let r = find(&mut parent, u as u32) as usize;
            if r == u {
                comp[u] = n;
                n += 1;
            } else {
                comp[u] = comp[r];
            }
        }
        let ids =
            if self.node_of.is_empty() { comp } else { self.node_of.par_iter().map(|&v| comp[v as usize]).collect() };
        (ids, n as usize)
    }
}

#[inline]
fn find(parent: &mut [u32], mut x: u32) -> u32 {
    loop {
        let p = parent[x as usize];
        if p == x {
            return x;
        }
        let gp = parent[p as usize];
        parent[x as usize] = gp;
        x = gp;
    }
}

/// Per-point features (see the module doc).
pub fn features(xyz: &[[f32; 3]], cfg: &GeometricConfig) -> Features {
    let nodes = Nodes::new(xyz, cfg.voxel_m);
    let nbr = knn(&nodes.pos, cfg.k_features, cfg.max_edge_m);
    Features::from_rows(&node_features(&nodes.pos, &nbr, cfg.k_features, cfg.k_features), &nodes.node_of)
}

/// The weighted kNN graph of `xyz` with per-point features `feats` (from [`features`] with the same config;
/// with voxels, a voxel's feature vector is the mean over its points).
pub fn graph(xyz: &[[f32; 3]], feats: &Features, cfg: &GeometricConfig) -> GeometricGraph {
    let nodes = Nodes::new(xyz, cfg.voxel_m);
    let nbr = knn(&nodes.pos, cfg.k, cfg.max_edge_m);
    let rows: Vec<[f32; 4]> = if nodes.node_of.is_empty() {
        (0..xyz.len()).into_par_iter().map(|i| feats.get(i)).collect()
    } else {
        nodes.mean_rows(feats)
    };
    build_graph(xyz.len(), nodes, &nbr, cfg.k, cfg, &rows)
}

/// [`features`] and [`graph`] at once, sharing the voxels and the neighbour search (half the work).
pub fn features_and_graph(xyz: &[[f32; 3]], cfg: &GeometricConfig) -> (Features, GeometricGraph) {
    let nodes = Nodes::new(xyz, cfg.voxel_m);
    // Neighbour lists are nearest first: both sets are prefixes of one search.
    let stride = cfg.k.max(cfg.k_features);
    let nbr = knn(&nodes.pos, stride, cfg.max_edge_m);
    let rows = node_features(&nodes.pos, &nbr, stride, cfg.k_features);
    let feats = Features::from_rows(&rows, &nodes.node_of);
    (feats, build_graph(xyz.len(), nodes, &nbr, stride, cfg, &rows))
}

/// The graph of the first `cfg.k` neighbours in each of the `stride`-long lists of `nbr`.
fn build_graph(
    n_points: usize,
    nodes: Nodes,
    nbr: &[u32],
    stride: usize,
    cfg: &GeometricConfig,
    rows: &[[f32; 4]],
) -> GeometricGraph {
    let k = cfg.k.min(stride);
    let pos = &nodes.pos;
    let mut pairs: Vec<u64> = if k == 0 {
        Vec::new()
    } else {
        nbr.par_chunks(stride)
            .enumerate()
            .flat_map_iter(|(u, ns)| {
                let u = u as u32;
                ns[..k].iter().filter(|&&v| v != NONE).map(move |&v| {
                    let (a, b) = if u < v { (u, v) } else { (v, u) };
                    ((a as u64) << 32) | b as u64
                })
            })
            .collect()
    };
    pairs.par_sort_unstable();
    pairs.dedup();
    let xyz_w = if cfg.xyz_weight.is_finite() { cfg.xyz_weight } else { 0.0 };
    let mut keyed: Vec<(u32, u64)> = pairs
        .par_iter()
        .map(|&e| {
            let (u, v) = ((e >> 32) as usize, (e & 0xffff_ffff) as usize);
            let (fu, fv) = (rows[u], rows[v]);
            let df: f32 = (0..4).map(|c| (fu[c] - fv[c]) * (fu[c] - fv[c])).sum::<f32>().sqrt();
            let dx: f32 = (0..3).map(|c| (pos[u][c] - pos[v][c]) * (pos[u][c] - pos[v][c])).sum::<f32>().sqrt();
            let w = df + xyz_w * dx;
            // Non-negative floats order as their bits; anything odd goes last.
            let w = if w.is_finite() && w >= 0.0 { w } else { f32::MAX };
            (w.to_bits(), e)
        })
        .collect();
    drop(pairs);
    keyed.par_sort_unstable();
    let edges = keyed.par_iter().map(|&(_, e)| [(e >> 32) as u32, (e & 0xffff_ffff) as u32]).collect();
    let weights = keyed.par_iter().map(|&(w, _)| f32::from_bits(w)).collect();
    GeometricGraph { n_points, n_nodes: nodes.pos.len(), node_of: nodes.node_of, edges, weights }
}

// ---------------------------------------------------------------------------------------------------------
// Nodes: the points, or voxel centroids

struct Nodes<'a> {
    pos: Cow<'a, [[f32; 3]]>,
    /// Node of each point; empty when the nodes are the points.
    node_of: Vec<u32>,
}

/// Cell coordinates use 21 bits per axis (a key fits a u64); beyond, cells are clamped to the border ones,
/// which keeps the neighbour search exact (only slower).
const AXIS_BITS: u32 = 21;
const AXIS_MAX: i64 = (1 << AXIS_BITS) - 1;

/// Grid frame: the lower corner of the cloud and the cell side, in f64 so that cell indices are exact
/// functions of the f32 coordinates.
#[derive(Clone, Copy)]
struct Frame {
    min: [f64; 3],
    side: f64,
}

impl Frame {
    fn new(xyz: &[[f32; 3]], side: f64) -> Frame {
        let min = xyz
            .par_iter()
            .fold(|| [f32::INFINITY; 3], |m, p| [m[0].min(p[0]), m[1].min(p[1]), m[2].min(p[2])])
            .reduce(|| [f32::INFINITY; 3], |a, b| [a[0].min(b[0]), a[1].min(b[1]), a[2].min(b[2])]);
        let min = min.map(|m| if m.is_finite() { m as f64 } else { 0.0 });
        Frame { min, side }
    }

    /// Unclamped cell index along axis `a` (saturating, NaN = 0).
    #[inline]
    fn raw(&self, v: f32, a: usize) -> i64 {
        ((v as f64 - self.min[a]) / self.side).floor() as i64
    }

    #[inline]
    fn cell(&self, p: &[f32; 3]) -> [i64; 3] {
        [0, 1, 2].map(|a| self.raw(p[a], a).clamp(0, AXIS_MAX))
    }

    #[inline]
    fn key(c: [i64; 3]) -> u64 {
        ((c[0] as u64) << (2 * AXIS_BITS)) | ((c[1] as u64) << AXIS_BITS) | c[2] as u64
    }
}

impl<'a> Nodes<'a> {
    fn new(xyz: &'a [[f32; 3]], voxel_m: f32) -> Nodes<'a> {
        if !(voxel_m > 0.0 && voxel_m.is_finite()) || xyz.is_empty() {
            return Nodes { pos: Cow::Borrowed(xyz), node_of: Vec::new() };
        }
        let frame = Frame::new(xyz, voxel_m as f64);
        let mut keyed: Vec<(u64, u32)> =
            xyz.par_iter().enumerate().map(|(i, p)| (Frame::key(frame.cell(p)), i as u32)).collect();
        keyed.par_sort_unstable();
        // Voxels as runs of equal keys; within a run the first entry is the smallest point index.
        let mut runs: Vec<(u32, u32)> = Vec::new(); // (smallest point, start in keyed)
        for (j, &(key, i)) in keyed.iter().enumerate() {
            if j == 0 || keyed[j - 1].0 != key {
                runs.push((i, j as u32));
            }
        }
        let ends: Vec<u32> = runs.iter().skip(1).map(|r| r.1).chain(std::iter::once(keyed.len() as u32)).collect();
        let mut order: Vec<(u32, u32, u32)> = runs.iter().zip(&ends).map(|(&(first, s), &e)| (first, s, e)).collect();
        order.par_sort_unstable();
        let pos: Vec<[f32; 3]> = order
            .par_iter()
            .map(|&(_, s, e)| {
                let mut sum = [0f64; 3];
                for &(_, i) in &keyed[s as usize..e as usize] {
                    for a in 0..3 {
                        sum[a] += xyz[i as usize][a] as f64;
                    }
                }
                let m = (e - s) as f64;
                sum.map(|v| (v / m) as f32)
            })
            .collect();
        let mut node_of = vec![0u32; xyz.len()];
        for (id, &(_, s, e)) in order.iter().enumerate() {
            for &(_, i) in &keyed[s as usize..e as usize] {
                node_of[i as usize] = id as u32;
            }
        }
        Nodes { pos: Cow::Owned(pos), node_of }
    }

    /// Mean feature vector of each voxel's points.
    fn mean_rows(&self, feats: &Features) -> Vec<[f32; 4]> {
        let mut sum = vec![[0f64; 4]; self.pos.len()];
        let mut count = vec![0u32; self.pos.len()];
        for (i, &v) in self.node_of.iter().enumerate() {
            let f = feats.get(i);
            for c in 0..4 {
                sum[v as usize][c] += f[c] as f64;
            }
            count[v as usize] += 1;
        }
        sum.iter().zip(&count).map(|(s, &m)| s.map(|x| (x / m.max(1) as f64) as f32)).collect()
    }
}

// ---------------------------------------------------------------------------------------------------------
// Exact kNN within a radius, on a uniform grid hash

/// Padding of a neighbour list shorter than k.
const NONE: u32 = u32::MAX;

/// The `k` nearest other nodes of each node within `radius` (inclusive), nearest first, ties by index; flat
/// `n * k`, padded with [`NONE`].
fn knn(pos: &[[f32; 3]], k: usize, radius: f32) -> Vec<u32> {
    let n = pos.len();
    if k == 0 || n == 0 || !(radius > 0.0 && radius.is_finite()) {
        return vec![NONE; n * k];
    }
    let r2 = radius * radius;
    // A hair above the radius, so that f64 rounding cannot put two points within the radius two cells apart.
    let frame = Frame::new(pos, radius as f64 * (1.0 + 1e-9));
    let cells: Vec<[i64; 3]> = pos.par_iter().map(|p| frame.cell(p)).collect();
    // Pruning by distance to a cell's box needs the true boxes: off when any coordinate was clamped.
    let clamped = pos.par_iter().any(|p| (0..3).any(|a| frame.raw(p[a], a) > AXIS_MAX));
    let mut keyed: Vec<(u64, u32)> = cells.par_iter().enumerate().map(|(i, &c)| (Frame::key(c), i as u32)).collect();
    keyed.par_sort_unstable();
    let sorted_pos: Vec<[f32; 3]> = keyed.par_iter().map(|&(_, i)| pos[i as usize]).collect();
    let mut cell_keys = Vec::new();
    let mut cell_start = Vec::new();
    for (j, &(key, _)) in keyed.iter().enumerate() {
        if j == 0 || keyed[j - 1].0 != key {
            cell_keys.push(key);
            cell_start.push(j as u32);
        }
    }
    cell_start.push(n as u32);
    let ids: Vec<u32> = keyed.iter().map(|e| e.1).collect();
    drop(keyed);

    let mut out = vec![NONE; n * k];
    let mut chunks: Vec<&mut [u32]> = Vec::with_capacity(cell_keys.len());
    let mut rest = out.as_mut_slice();
    for c in 0..cell_keys.len() {
        let (a, b) = rest.split_at_mut((cell_start[c + 1] - cell_start[c]) as usize * k);
        chunks.push(a);
        rest = b;
    }
    let side = frame.side as f32;
    chunks.into_par_iter().enumerate().for_each_init(
        || Vec::with_capacity(k + 1),
        |best: &mut Vec<(f32, u32)>, (c, chunk)| {
            let (s, e) = (cell_start[c] as usize, cell_start[c + 1] as usize);
            let cc = cells[ids[s] as usize];
            // The 27 cells around: own first (it tightens the bound soonest), each as its point range and
            // its offset.
            let mut around: Vec<([i64; 3], usize, usize)> = Vec::with_capacity(27);
            for d in OFFSETS {
                let nc = [cc[0] + d[0], cc[1] + d[1], cc[2] + d[2]];
                if nc.iter().any(|&x| !(0..=AXIS_MAX).contains(&x)) {
                    continue;
                }
                let key = Frame::key(nc);
                if let Ok(t) = cell_keys.binary_search(&key) {
                    around.push((d, cell_start[t] as usize, cell_start[t + 1] as usize));
                }
            }
            for (j, out_j) in (s..e).zip(chunk.chunks_mut(k)) {
                let q = sorted_pos[j];
                let qid = ids[j];
                // Position of q inside its cell, for the distance to the neighbouring boxes.
                let frac: [f32; 3] =
                    [0, 1, 2].map(|a| ((q[a] as f64 - frame.min[a]) / frame.side - cc[a] as f64) as f32);
                best.clear();
                for &(d, lo, hi) in &around {
                    let bound = if best.len() == k { best[k - 1].0 } else { r2 };
                    if !clamped {
                        let mut gap2 = 0f32;
                        for a in 0..3 {
                            let g = match d[a] {
                                -1 => frac[a] * side,
                                1 => (1.0 - frac[a]) * side,
                                _ => 0.0,
                            }
                            .max(0.0);
                            gap2 += g * g;
                        }
                        if gap2 > bound {
                            continue;
                        }
                    }
                    for t in lo..hi {
                        let id = ids[t];
                        if id == qid {
                            continue;
                        }
                        let p = sorted_pos[t];
                        let d2 = (p[0] - q[0]) * (p[0] - q[0])
                            + (p[1] - q[1]) * (p[1] - q[1])
                            + (p[2] - q[2]) * (p[2] - q[2]);
                        if d2 > r2 {
                            continue;
                        }
                        if best.len() == k {
                            let w = best[k - 1];
                            if d2 > w.0 || (d2 == w.0 && id > w.1) {
                                continue;
                            }
                            best.pop();
                        }
                        let mut at = best.len();
                        while at > 0 && (best[at - 1].0 > d2 || (best[at - 1].0 == d2 && best[at - 1].1 > id)) {
                            at -= 1;
                        }
                        best.insert(at, (d2, id));
                    }
                }
                for (o, b) in out_j.iter_mut().zip(best.iter()) {
                    *o = b.1;
                }
            }
        },
    );
    // Back to node order.
    let mut nbr = vec![NONE; n * k];
    for (j, &i) in ids.iter().enumerate() {
        nbr[i as usize * k..(i as usize + 1) * k].copy_from_slice(&out[j * k..(j + 1) * k]);
    }
    nbr
}

/// The 27 cell offsets, the own cell first.
const OFFSETS: [[i64; 3]; 27] = {
    let mut o = [[0i64; 3]; 27];
    let mut t = 1;
    let mut x = -1;
    while x <= 1 {
        let mut y = -1;
        while y <= 1 {
            let mut z = -1;
            while z <= 1 {
                if !(x == 0 && y == 0 && z == 0) {
                    o[t] = [x, y, z];
                    t += 1;
                }
                z += 1;
            }
            y += 1;
        }
        x += 1;
    }
    o
};

// ---------------------------------------------------------------------------------------------------------
// Local PCA

/// Features of each node from the first `k` of its `stride`-long neighbour list.
fn node_features(pos: &[[f32; 3]], nbr: &[u32], stride: usize, k: usize) -> Vec<[f32; 4]> {
    let k = k.min(stride);
    (0..pos.len())
        .into_par_iter()
        .map(|u| {
            let ns: &[u32] = &nbr[u * stride..u * stride + k];
            shape_features(pos[u], ns.iter().filter(|&&v| v != NONE).map(|&v| pos[v as usize]))
        })
        .collect()
}

/// Linearity, planarity, scattering, verticality of the point `c` with its neighbours `ns`.
fn shape_features(c: [f32; 3], ns: impl Iterator<Item = [f32; 3]>) -> [f32; 4] {
    // Moments relative to c, in f64.
    let (mut m, mut s, mut ss) = (1f64, [0f64; 3], [[0f64; 3]; 3]);
    for p in ns {
        let d = [0, 1, 2].map(|a| (p[a] - c[a]) as f64);
        m += 1.0;
        for a in 0..3 {
            s[a] += d[a];
            for b in 0..3 {
                ss[a][b] += d[a] * d[b];
            }
        }
    }
    let cov = Matrix3::from_fn(|a, b| ss[a][b] / m - (s[a] / m) * (s[b] / m));
    if !cov.iter().all(|v| v.is_finite()) {
        return [0.0; 4];
    }
    let Some(eig) = SymmetricEigen::try_new(cov, f64::EPSILON, 200) else {
        return [0.0; 4];
    };
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let l = idx.map(|i| eig.eigenvalues[i].max(0.0));
    if !(l[0] > 0.0 && l[0].is_finite()) {
        return [0.0; 4];
    }
    let sd = l.map(f64::sqrt);
    let lin = (sd[0] - sd[1]) / sd[0];
    let pla = (sd[1] - sd[2]) / sd[0];
    let sca = sd[2] / sd[0];
    let mut u = [0f64; 3];
    for (r, &i) in idx.iter().enumerate() {
        for (a, ua) in u.iter_mut().enumerate() {
            *ua += l[r] * eig.eigenvectors[(a, i)].abs();
        }
    }
    let norm = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    let ver = if norm > 0.0 { u[2] / norm } else { 0.0 };
    [lin, pla, sca, ver].map(|v| if v.is_finite() { v.clamp(0.0, 1.0) as f32 } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cfg(k: usize) -> GeometricConfig {
        GeometricConfig { k, k_features: k, max_edge_m: 0.5, voxel_m: 0.0, xyz_weight: 0.0 }
    }

    /// A hexagonal lattice of spacing `h` over `[0, a] x [0, b]` in plane coordinates (s, t), with jitter.
    fn hex(a: f32, b: f32, h: f32, jitter: f32, rng: &mut ChaCha8Rng) -> Vec<[f32; 2]> {
        let mut out = Vec::new();
        let dy = h * 3f32.sqrt() / 2.0;
        let rows = (b / dy) as usize;
        for r in 0..=rows {
            let off = if r % 2 == 1 { h / 2.0 } else { 0.0 };
            let mut x = off;
            while x <= a {
                out.push([x + rng.random_range(-jitter..=jitter), r as f32 * dy + rng.random_range(-jitter..=jitter)]);
                x += h;
            }
        }
        out
    }

    fn mean(v: impl Iterator<Item = f32>) -> f32 {
        let (s, n) = v.fold((0f64, 0usize), |(s, n), x| (s + x as f64, n + 1));
        (s / n.max(1) as f64) as f32
    }

    /// A floor z = 0 over [0, 4] x [0, 4] and a wall x = 0 over y in [0, 4], z in (0, 3]: points and labels
    /// (0 floor, 1 wall).
    fn floor_and_wall(h: f32, seed: u64) -> (Vec<[f32; 3]>, Vec<u8>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut xyz = Vec::new();
        let mut lab = Vec::new();
        for [s, t] in hex(4.0, 4.0, h, 0.005, &mut rng) {
            xyz.push([s, t, rng.random_range(-0.002..0.002)]);
            lab.push(0);
        }
        for [s, t] in hex(4.0, 3.0, h, 0.005, &mut rng) {
            if t > h / 2.0 {
                xyz.push([rng.random_range(-0.002..0.002), s, t]);
                lab.push(1);
            }
        }
        (xyz, lab)
    }

    #[test]
    fn plane_is_planar() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // A tilted plane, so that no axis is special.
        let (e1, e2) = ([0.8f32, 0.0, 0.6], [0.0f32, 1.0, 0.0]);
        let pts: Vec<[f32; 3]> = hex(3.0, 3.0, 0.1, 0.005, &mut rng)
            .into_iter()
            .map(|[s, t]| [0, 1, 2].map(|a| 10.0 + s * e1[a] + t * e2[a]))
            .collect();
        let f = features(&pts, &cfg(12));
        let inner: Vec<usize> = (0..pts.len())
            .filter(|&i| {
                let s = (pts[i][0] - 10.0) / 0.8;
                let t = pts[i][1] - 10.0;
                s > 0.5 && s < 2.5 && t > 0.5 && t < 2.5
            })
            .collect();
        assert!(inner.len() > 300);
        let pla = mean(inner.iter().map(|&i| f.planarity[i]));
        let lin = mean(inner.iter().map(|&i| f.linearity[i]));
        let sca = mean(inner.iter().map(|&i| f.scattering[i]));
        assert!(pla > 0.9 && lin < 0.1 && sca < 0.05, "planarity {pla} linearity {lin} scattering {sca}");
        // Not only on average.
        assert!(inner.iter().all(|&i| f.planarity[i] > 0.7));
    }

    #[test]
    fn line_is_linear() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let d = [0.48f32, 0.6, 0.64];
        let pts: Vec<[f32; 3]> = (0..400)
            .map(|i| {
                let t = i as f32 * 0.03;
                [0, 1, 2].map(|a| t * d[a] + rng.random_range(-0.002..0.002))
            })
            .collect();
        let f = features(&pts, &cfg(10));
        let lin = mean(f.linearity.iter().copied());
        assert!(lin > 0.9, "linearity {lin}");
        assert!(f.linearity.iter().all(|&l| l > 0.8));
        assert!(mean(f.planarity.iter().copied()) < 0.1);
    }

    #[test]
    fn blob_is_scattered() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let pts: Vec<[f32; 3]> = (0..3000).map(|_| [0; 3].map(|_: i32| rng.random_range(0.0..1.0f32))).collect();
        let f = features(&pts, &cfg(20));
        let sca = mean(f.scattering.iter().copied());
        assert!(sca > 0.4, "scattering {sca}");
        // Against the plane's (< 0.05) and the line's.
        assert!(mean(f.linearity.iter().copied()) < 0.4);
    }

    #[test]
    fn verticality_separates_wall_from_floor() {
        let (xyz, lab) = floor_and_wall(0.1, 4);
        let f = features(&xyz, &cfg(12));
        // Away from the corner.
        let far = |i: usize| xyz[i][0] > 0.5 || xyz[i][2] > 0.5;
        let floor = mean((0..xyz.len()).filter(|&i| lab[i] == 0 && far(i)).map(|i| f.verticality[i]));
        let wall = mean((0..xyz.len()).filter(|&i| lab[i] == 1 && far(i)).map(|i| f.verticality[i]));
        assert!(floor < 0.05 && wall > 0.6, "floor {floor} wall {wall}");
        let wall_min = (0..xyz.len()).filter(|&i| lab[i] == 1 && far(i)).map(|i| f.verticality[i]).fold(1f32, f32::min);
        let floor_max =
            (0..xyz.len()).filter(|&i| lab[i] == 0 && far(i)).map(|i| f.verticality[i]).fold(0f32, f32::max);
        assert!(floor_max < wall_min, "floor max {floor_max} wall min {wall_min}");
    }

    /// Points of each of the components holding at least `min_share` of the cloud: (size, share of the
    /// majority label).
    fn big_components(ids: &[u32], n: usize, lab: &[u8], min_share: f64) -> Vec<(usize, u8, f64)> {
        let mut hist = vec![[0usize; 2]; n];
        for (&c, &l) in ids.iter().zip(lab) {
            hist[c as usize][l as usize] += 1;
        }
        hist.iter()
            .filter(|h| (h[0] + h[1]) as f64 >= min_share * ids.len() as f64)
            .map(|h| {
                let s = h[0] + h[1];
                let maj = if h[1] > h[0] { 1 } else { 0 };
                (s, maj, h[maj as usize] as f64 / s as f64)
            })
            .collect()
    }

    fn check_split(xyz: &[[f32; 3]], lab: &[u8], c: &GeometricConfig) {
        let (_, g) = features_and_graph(xyz, c);
        let (ids, n) = g.partition(0.15);
        let big = big_components(&ids, n, lab, 0.05);
        assert!(big.iter().all(|b| b.2 > 0.9), "{big:?}");
        assert!(big.iter().any(|b| b.1 == 0) && big.iter().any(|b| b.1 == 1), "{big:?}");
        // Most points in the big, pure components.
        let covered: usize = big.iter().map(|b| b.0).sum();
        assert!(covered as f64 > 0.8 * xyz.len() as f64, "{covered} of {} in {big:?}", xyz.len());
        let (ids, n) = g.partition(10.0);
        assert_eq!(n, 1);
        assert!(ids.iter().all(|&c| c == 0));
    }

    #[test]
    fn floor_and_wall_split() {
        let (xyz, lab) = floor_and_wall(0.1, 5);
        check_split(&xyz, &lab, &cfg(10));
    }

    #[test]
    fn floor_and_wall_split_voxelised() {
        // Denser points, reduced to 0.1 m voxels; every point takes its voxel's component.
        let (xyz, lab) = floor_and_wall(0.04, 6);
        let c = GeometricConfig { voxel_m: 0.1, k_features: 20, ..cfg(10) };
        check_split(&xyz, &lab, &c);
        let (_, g) = features_and_graph(&xyz, &c);
        assert!(g.n_nodes < xyz.len() / 4 && g.node_of.len() == xyz.len());
        let (ids, _) = g.partition(0.15);
        for (i, &v) in g.node_of.iter().enumerate() {
            assert_eq!(ids[i], ids[g.node_of.iter().position(|&w| w == v).unwrap()], "point {i}");
        }
    }

    #[test]
    fn partition_is_monotone_dense_and_ordered() {
        let (xyz, _) = floor_and_wall(0.1, 7);
        let c = GeometricConfig { xyz_weight: 0.1, ..cfg(10) };
        let (_, g) = features_and_graph(&xyz, &c);
        assert!(g.edges.iter().all(|e| e[0] < e[1]));
        assert!(g.weights.windows(2).all(|w| w[0] <= w[1]));
        let mut last = usize::MAX;
        let mut counts = Vec::new();
        for s in 0..40 {
            let lambda = 1e-4 * 1.3f32.powi(s);
            let (ids, n) = g.partition(lambda);
            assert!(n <= last, "lambda {lambda}: {n} after {last}");
            last = n;
            counts.push(n);
            // Dense, numbered by smallest point index: first occurrences are 0, 1, 2, ...
            let mut next = 0;
            for &c in &ids {
                assert!((c as usize) < n);
                if c == next {
                    next += 1;
                } else {
                    assert!(c < next);
                }
            }
            assert_eq!(next as usize, n);
        }
        assert_eq!(g.partition(0.0).1, xyz.len());
        assert_eq!(*counts.last().unwrap(), 1);
        // The sweep really moves.
        assert!(counts.windows(2).filter(|w| w[1] < w[0]).count() > 10, "{counts:?}");
    }

    #[test]
    fn same_with_one_and_two_threads() {
        let (mut xyz, _) = floor_and_wall(0.06, 8);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // Exact duplicates and distance ties.
        for i in 0..200 {
            xyz.push(xyz[i * 7]);
        }
        xyz.extend((0..500).map(|_| [0; 3].map(|_: i32| rng.random_range(1.0..2.0f32))));
        for vox in [0.0, 0.1] {
            let c = GeometricConfig { voxel_m: vox, k_features: 20, ..cfg(10) };
            let run = |t: usize| {
                rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap().install(|| {
                    let f = features(&xyz, &c);
                    let g = graph(&xyz, &f, &c);
                    let p = g.partition(0.1);
                    (f, g, p)
                })
            };
            let (a, b) = (run(1), run(2));
            assert!(a == b, "voxel_m {vox}");
            // features_and_graph is the same as the two steps.
            let (f, g) = features_and_graph(&xyz, &c);
            assert!(f == a.0 && g == a.1);
        }
    }

    #[test]
    fn knn_is_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let pts: Vec<[f32; 3]> = (0..800).map(|_| [0; 3].map(|_: i32| rng.random_range(0.0..2.0f32))).collect();
        let (k, r) = (7, 0.3f32);
        let nbr = knn(&pts, k, r);
        for (u, p) in pts.iter().enumerate() {
            let mut all: Vec<(f32, u32)> = pts
                .iter()
                .enumerate()
                .filter(|&(v, _)| v != u)
                .map(|(v, q)| ((0..3).map(|a| (p[a] - q[a]) * (p[a] - q[a])).sum::<f32>(), v as u32))
                .filter(|&(d2, _)| d2 <= r * r)
                .collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let want: Vec<u32> = all.iter().take(k).map(|x| x.1).chain(std::iter::repeat(NONE)).take(k).collect();
            assert_eq!(&nbr[u * k..(u + 1) * k], &want[..], "point {u}");
        }
    }

    #[test]
    fn degenerate_input_does_not_panic() {
        let c = cfg(10);
        // Empty, one point, duplicates, collinear, far apart, huge coordinates.
        let clouds: Vec<Vec<[f32; 3]>> = vec![
            vec![],
            vec![[1.0, 2.0, 3.0]],
            vec![[1.0, 1.0, 1.0]; 20],
            (0..20).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect(),
            vec![[0.0; 3], [100.0, 0.0, 0.0], [0.0, 1e6, 0.0], [3e38, -3e38, 0.0]],
        ];
        for xyz in &clouds {
            for vox in [0.0, 0.1] {
                let c = GeometricConfig { voxel_m: vox, ..c.clone() };
                let (f, g) = features_and_graph(xyz, &c);
                assert_eq!(f.len(), xyz.len());
                assert!((0..f.len()).all(|i| f.get(i).iter().all(|v| (0.0..=1.0).contains(v))));
                let (ids, n) = g.partition(0.5);
                assert_eq!(ids.len(), xyz.len());
                assert!(n <= xyz.len());
            }
        }
        // All duplicates: features 0, one component (zero-weight edges), none at lambda 0.
        let (f, g) = features_and_graph(&clouds[2], &c);
        assert!(f.get(5) == [0.0; 4]);
        assert_eq!(g.partition(1e-6).1, 1);
        assert_eq!(g.partition(0.0).1, 20);
        // Collinear: linearity 1.
        let f = features(&clouds[3], &c);
        assert!(f.linearity.iter().all(|&l| l > 0.99));
        // Off config: no neighbours, every point alone.
        for bad in
            [GeometricConfig { k: 0, k_features: 0, ..c.clone() }, GeometricConfig { max_edge_m: 0.0, ..c.clone() }]
        {
            let (f, g) = features_and_graph(&clouds[3], &bad);
            assert!(f.linearity.iter().all(|&l| l == 0.0));
            assert_eq!(g.partition(10.0).1, 20);
        }
    }

    /// Timing on ~600k synthetic points (not an assertion): `cargo test -p less-core --lib geometric -- --ignored
    /// --nocapture`.
    #[test]
    #[ignore]
    fn timing_600k() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut xyz: Vec<[f32; 3]> = Vec::with_capacity(600_000);
        // Ground 60 m x 60 m, a few facades, and scattered "vegetation" blobs.
        for _ in 0..420_000 {
            xyz.push([rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0), rng.random_range(-0.02..0.02)]);
        }
        for _ in 0..120_000 {
            let side = rng.random_range(0..4);
            let s = rng.random_range(-30.0..30.0f32);
            let z = rng.random_range(0.0..8.0f32);
            xyz.push(match side {
                0 => [-25.0, s, z],
                1 => [25.0, s, z],
                2 => [s, -25.0, z],
                _ => [s, 25.0, z],
            });
        }
        for b in 0..60 {
            let c = [(b % 10) as f32 * 4.0 - 18.0, (b / 10) as f32 * 6.0 - 15.0, 2.0];
            for _ in 0..1000 {
                xyz.push([0, 1, 2].map(|a| c[a] + rng.random_range(-1.0..1.0f32)));
            }
        }
        // The default twice: the first run also pays for the thread pool and the first page faults.
        let d = GeometricConfig::default();
        for c in [d.clone(), d.clone(), GeometricConfig { voxel_m: 0.0, ..d }] {
            let t = std::time::Instant::now();
            let (_, g) = features_and_graph(&xyz, &c);
            let t_build = t.elapsed();
            let t = std::time::Instant::now();
            let (_, n) = g.partition(0.1);
            let t_part = t.elapsed();
            let t = std::time::Instant::now();
            let f = features(&xyz, &c);
            let g2 = graph(&xyz, &f, &c);
            let t_sep = t.elapsed();
            println!(
                "{} points, voxel_m {}: {} nodes, {} edges; features_and_graph {:.3} s, partition(0.1) {:.3} s ({n} \
                 components); features + graph separately {:.3} s",
                xyz.len(),
                c.voxel_m,
                g.n_nodes,
                g.n_edges(),
                t_build.as_secs_f64(),
                t_part.as_secs_f64(),
                t_sep.as_secs_f64()
            );
            assert_eq!(g2.n_edges(), g.n_edges());
        }
    }
}

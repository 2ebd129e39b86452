//! Steps (b)-(d) of the LESS pre-segmentation (paper Sec. 3.3; hyper-parameters in supplement S.1): a fused
//! cloud ([`crate::fuse`], step (a)) is cut into component proposals that annotators label coarsely.
//!
//! * (b) [`detect_ground`]: the scene is cut into a 5 m x 5 m grid in xy and RANSAC fits a plane per cell
//!   (threshold 0.2 m); the ground points of one cell form one component.
//! * (c) [`connect`]: the remaining points are joined into connected components of the graph whose edges are
//!   the pairs with `|u - v| < max(r_u, r_v) * d`, r being each point's range to its own sensor (d = 0.01 for
//!   SemanticKITTI, 0.02 for nuScenes).
//! * (d) [`subdivide`] cuts components wider than 2 m (in x or y) along a 2 m grid, and [`drop_small`] ignores
//!   components with no more than 100 (nuScenes: 10) points.
//!
//! [`presegment`] runs the three steps and numbers the components: ground cells first, then objects, each
//! group by smallest point index, so the output depends only on the cloud and the config (not on the thread
//! count). Memory is linear in the points; points are grouped by u64 cell keys with counting or radix sorts.

mod connect;
mod ground;
mod keys;
mod subdivide;
#[cfg(test)]
mod testing;

pub use connect::connect;
pub use ground::{
    detect_ground, ground_classes, ground_counts, ground_quality, precision_recall, Ground, RANSAC_SCORE_POINTS,
};
pub use subdivide::{drop_small, subdivide};

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::classes::LabelSpace;
use crate::fuse::FusedCloud;

/// Component id of a point that belongs to no component (dropped as small, or not a finite point).
pub const IGNORED: u32 = u32::MAX;

/// Hyper-parameters of the pre-segmentation. Defaults are the paper's SemanticKITTI values (supplement S.1,
/// `tables.toml` `[hyperparameters]`); [`PresegConfig::nuscenes`] gives the nuScenes ones.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PresegConfig {
    /// Side of the square xy cells in which one ground plane is fitted, metres (paper: 5 m x 5 m).
    pub cell_m: f32,
    /// RANSAC inlier distance to the plane, metres (paper: 0.2 m).
    pub ransac_threshold_m: f32,
    /// Plane hypotheses tried per cell (each from 3 random points of the cell).
    pub ransac_iterations: u32,
    /// Hypotheses whose normal is further than this from vertical are rejected, degrees. Not in the paper,
    /// whose RANSAC is unconstrained, but plain RANSAC happily fits walls and facades in cells with little
    /// ground: on 5 fused 64-beam scans it found ground with precision 0.61 / recall 0.78, and with a 30
    /// degree limit 0.91 / 0.98 at no cost (measured on this project's 2-core machine). Roads do not slope by 30 deg.
    pub max_tilt_deg: f32,
    /// A cell with fewer points than this gets no ground plane, and a plane supported by fewer inliers is not
    /// accepted: three points always span a plane, so a handful of points in a cell (a pole top, a lone
    /// far-away return) would otherwise be called ground.
    pub min_ground_points: u32,
    /// Adaptive connectivity factor: u and v are connected when `|u - v| < max(r_u, r_v) * d`.
    pub d: f32,
    /// Non-ground components wider than this in x or y are cut into pieces of this size, metres.
    pub max_component_m: f32,
    /// Components with no more than this many points are ignored (ground cells included, see
    /// [`presegment`]).
    pub min_points: u32,
    /// Seed of the RANSAC hypotheses (each cell draws from its own stream, keyed by the cell).
    pub seed: u64,
    /// When set, a hypothesis with more than this share of the cell's points lying further than
    /// `ransac_threshold_m` *below* it is rejected: ground is the lowest surface of a cell. Not in the paper,
    /// and off by default (`None`, the paper's RANSAC). Without it, a cell where a dense vertical structure
    /// (a fence, a hedge, the foot of a facade) has more points in one 0.4 m horizontal band than the cell has
    /// ground points gets that band as its "ground": a near-horizontal plane through the structure wins on
    /// inliers. Sparse far ground then falls out of the ground and, its rings being further apart than the
    /// adaptive distance, forms one component per ring.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_below_share: Option<f32>,
}

impl crate::settings::Checked for PresegConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        use crate::settings::MAX_COUNT;
        r.positive("cell_m", self.cell_m as f64, "a cell side in metres");
        r.positive("ransac_threshold_m", self.ransac_threshold_m as f64, "a distance in metres");
        r.int("ransac_iterations", self.ransac_iterations as usize, 1, 1_000_000, "plane hypotheses per cell");
        r.real(
            "max_tilt_deg",
            self.max_tilt_deg as f64,
            (0.0, true),
            (90.0, false),
            "an angle from vertical in degrees",
        );
        // Three points always span a plane: fewer than three cannot support one.
        r.int("min_ground_points", self.min_ground_points as usize, 3, MAX_COUNT, "points");
        r.positive("d", self.d as f64, "the adaptive connectivity factor");
        r.positive("max_component_m", self.max_component_m as f64, "a size in metres");
        r.int("min_points", self.min_points as usize, 0, MAX_COUNT, "points");
        if let Some(b) = self.max_below_share {
            r.share("max_below_share", b as f64, false, true, "a share of a cell's points");
        }
    }
}

impl Default for PresegConfig {
    fn default() -> Self {
        PresegConfig {
            cell_m: 5.0,
            ransac_threshold_m: 0.2,
            ransac_iterations: 100,
            max_tilt_deg: 30.0,
            min_ground_points: 10,
            d: 0.01,
            max_component_m: 2.0,
            min_points: 100,
            seed: 0,
            max_below_share: None,
        }
    }
}

impl PresegConfig {
    /// The SemanticKITTI values (the default).
    pub fn semantic_kitti() -> Self {
        Self::default()
    }

    /// The nuScenes values: sparser 32-beam points, so d = 0.02 and components of more than 10 points kept.
    pub fn nuscenes() -> Self {
        PresegConfig { d: 0.02, min_points: 10, ..Self::default() }
    }

    /// The paper's values for a label space.
    pub fn for_space(space: LabelSpace) -> Self {
        match space {
            LabelSpace::SemanticKitti => Self::semantic_kitti(),
            LabelSpace::Nuscenes => Self::nuscenes(),
        }
    }
}

/// Wall-clock seconds of each stage of [`presegment`] (fusing is timed by its caller).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimings {
    pub ground_s: f64,
    pub connect_s: f64,
    /// Subdivision, the small-component filter and the final numbering.
    pub subdivide_s: f64,
    pub total_s: f64,
}

/// Component proposals of a fused cloud.
#[derive(Clone, Debug)]
pub struct Components {
    /// Component of each fused point, dense `0..len()`, or [`IGNORED`].
    pub id: Vec<u32>,
    /// Per component: whether it is a ground cell (those come first).
    pub is_ground_component: Vec<bool>,
    /// Points per component.
    pub sizes: Vec<u32>,
    pub timings: StageTimings,
}

impl Components {
    /// Number of components.
    pub fn len(&self) -> usize {
        self.sizes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sizes.is_empty()
    }

    /// Number of ground components (ids `0..n_ground()`).
    pub fn n_ground(&self) -> usize {
        self.is_ground_component.iter().take_while(|&&g| g).count()
    }

    /// Points that belong to some component.
    pub fn covered(&self) -> usize {
        self.sizes.iter().map(|&s| s as usize).sum()
    }
}

/// The whole pre-segmentation of a fused cloud: [`detect_ground`], [`connect`] on the other points,
/// [`subdivide`] of the object components, and [`drop_small`].
///
/// Ground cells are whole components (the paper's 2 m subdivision is stated for non-ground components) but
/// are subject to the `min_points` rule like every component: the paper ignores "small components with no
/// more than 100 points" without exception, and a ground cell that small is a sliver at the edge of the
/// fused cloud. Numbering: ground cells first, then object pieces, each group by smallest point index.
pub fn presegment(cloud: &FusedCloud, cfg: &PresegConfig) -> Components {
    let t0 = Instant::now();
    let ground = detect_ground(cloud, cfg);
    let t1 = Instant::now();
    let mask: Vec<bool> = ground.is_ground.par_iter().map(|&g| !g).collect();
    let objects = connect(&cloud.xyz, &cloud.range, &mask, cfg.d);
    let t2 = Instant::now();
    let ((ground_ids, ground_sizes), (object_ids, object_sizes)) = rayon::join(
        || drop_small(&ground.cell, cfg.min_points),
        || drop_small(&subdivide(&cloud.xyz, &objects, cfg.max_component_m), cfg.min_points),
    );
    let g = ground_sizes.len() as u32;
    let id = ground_ids
        .par_iter()
        .zip(&object_ids)
        .map(|(&a, &b)| {
            if a != IGNORED {
                a
            } else if b != IGNORED {
                g + b
            } else {
                IGNORED
            }
        })
        .collect();
    let mut is_ground_component = vec![true; ground_sizes.len()];
    is_ground_component.resize(ground_sizes.len() + object_sizes.len(), false);
    let mut sizes = ground_sizes;
    sizes.extend(object_sizes);
    let t3 = Instant::now();
    let secs = |a: Instant, b: Instant| (b - a).as_secs_f64();
    Components {
        id,
        is_ground_component,
        sizes,
        timings: StageTimings {
            ground_s: secs(t0, t1),
            connect_s: secs(t1, t2),
            subdivide_s: secs(t2, t3),
            total_s: secs(t0, t3),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{cloud_of, street_cloud};
    use super::*;

    #[test]
    fn presegment_is_deterministic_across_runs_and_thread_counts() {
        let cloud = street_cloud(2, 1024, 5);
        let cfg = PresegConfig::default();
        let a = presegment(&cloud, &cfg);
        let b = presegment(&cloud, &cfg);
        let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        let one = pool(1).install(|| presegment(&cloud, &cfg));
        let two = pool(2).install(|| presegment(&cloud, &cfg));
        for c in [&b, &one, &two] {
            assert_eq!(a.id, c.id);
            assert_eq!(a.sizes, c.sizes);
            assert_eq!(a.is_ground_component, c.is_ground_component);
        }
        assert!(a.n_ground() > 10 && a.len() > a.n_ground() + 10, "{} components, {} ground", a.len(), a.n_ground());
        // Dense ids, sizes that match, ground first.
        let mut counts = vec![0u32; a.len()];
        for &i in a.id.iter().filter(|&&i| i != IGNORED) {
            counts[i as usize] += 1;
        }
        assert_eq!(counts, a.sizes);
        assert!(a.sizes.iter().all(|&s| s > cfg.min_points));
        // Another seed changes the RANSAC draws but hardly the ground.
        let (g, h) = (detect_ground(&cloud, &cfg), detect_ground(&cloud, &PresegConfig { seed: 99, ..cfg.clone() }));
        assert_ne!(g, h);
        let same = g.is_ground.iter().zip(&h.is_ground).filter(|(x, y)| x == y).count() as f64 / cloud.len() as f64;
        // (Cells where a car roof or a canopy outnumbers the visible road can go either way.)
        assert!(same > 0.9, "{same}");
    }

    #[test]
    fn ground_quality_on_the_synthetic_street() {
        let cloud = street_cloud(1, 512, 1);
        let g = detect_ground(&cloud, &PresegConfig::default());
        let (p, r) = ground_quality(&cloud, &g, ground_classes(LabelSpace::SemanticKitti)).unwrap();
        // The lowest 20 cm of every wall, pole and trunk are RANSAC inliers: precision stays below 1.
        assert!(p > 0.9 && r > 0.97, "precision {p} recall {r}");
        assert!(ground_quality(&cloud_of(vec![[0.0; 3]]), &g, &[9]).is_none());
    }

    #[test]
    fn ground_classes_are_the_flat_classes() {
        let k = LabelSpace::SemanticKitti;
        let names: Vec<&str> = ground_classes(k).iter().map(|&c| k.class_name(c)).collect();
        assert_eq!(names, ["road", "parking", "sidewalk", "other-ground", "terrain"]);
        let s = LabelSpace::Nuscenes;
        let names: Vec<&str> = ground_classes(s).iter().map(|&c| s.class_name(c)).collect();
        assert_eq!(names, ["drivable-surface", "other-flat", "sidewalk", "terrain"]);
    }

    #[test]
    fn config_defaults_and_serde() {
        let c = PresegConfig::default();
        assert_eq!((c.cell_m, c.ransac_threshold_m, c.d, c.max_component_m, c.min_points), (5.0, 0.2, 0.01, 2.0, 100));
        let n = PresegConfig::nuscenes();
        assert_eq!((n.d, n.min_points), (0.02, 10));
        let parsed: PresegConfig = toml::from_str("d = 0.02\nmin_points = 10").unwrap();
        assert_eq!(parsed, n);
        assert!(toml::from_str::<PresegConfig>("dd = 1").is_err());
    }
}

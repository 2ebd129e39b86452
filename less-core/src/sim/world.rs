//! Procedural streets: a grid of streets (road, parking strips, curbs, raised sidewalks, medians) over gently
//! rolling terrain, blocks of several kinds (urban, residential, green, parking lot, plaza) with their
//! furniture, and moving agents keyed to the ego's drive. Every block draws from its own seeded RNG, so the
//! world is the same whichever part of it a sequence visits.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::objects::{self as ob, Part, Place, Surfaces};
use super::route::{self, Route};
use super::scene::{Prim, Sem, Shape};
use super::shapes;

type Thing = fn(&mut ChaCha8Rng, &mut Surfaces, Sem, u32) -> Vec<Part>;

/// The object models one edition builds its worlds from: the legacy boxes or the shaped models.
struct Models {
    car: Thing,
    truck: Thing,
    bus: Thing,
    van: Thing,
    trailer: Thing,
    construction_vehicle: Thing,
    person: Thing,
    bicycle: Thing,
    motorcycle: Thing,
    rider: fn(&mut ChaCha8Rng, &mut Surfaces, Sem, u32, bool) -> Vec<Part>,
    tree: fn(&mut ChaCha8Rng, &mut Surfaces, bool) -> Vec<Part>,
    bush: fn(&mut ChaCha8Rng, &mut Surfaces) -> Vec<Part>,
    lamp: fn(&mut ChaCha8Rng, &mut Surfaces) -> Vec<Part>,
    sign: fn(&mut ChaCha8Rng, &mut Surfaces) -> Vec<Part>,
    fence: fn(&mut ChaCha8Rng, &mut Surfaces, f32) -> Vec<Part>,
    hedge: fn(&mut ChaCha8Rng, &mut Surfaces, f32) -> Vec<Part>,
    building: fn(&mut ChaCha8Rng, &mut Surfaces, f32, f32, f32) -> Vec<Part>,
    clutter: fn(&mut ChaCha8Rng, &mut Surfaces) -> Vec<Part>,
    shelter: fn(&mut ChaCha8Rng, &mut Surfaces) -> Vec<Part>,
    barrier: fn(&mut ChaCha8Rng, &mut Surfaces, f32) -> Vec<Part>,
    cone: fn(&mut ChaCha8Rng, &mut Surfaces) -> Vec<Part>,
}

const LEGACY_MODELS: Models = Models {
    car: ob::car,
    truck: ob::truck,
    bus: ob::bus,
    van: ob::van,
    trailer: ob::trailer,
    construction_vehicle: ob::construction_vehicle,
    person: ob::person,
    bicycle: ob::bicycle,
    motorcycle: ob::motorcycle,
    rider: ob::rider,
    tree: ob::tree,
    bush: ob::bush,
    lamp: ob::lamp,
    sign: ob::sign,
    fence: ob::fence,
    hedge: ob::hedge,
    building: ob::building,
    clutter: ob::clutter,
    shelter: ob::shelter,
    barrier: ob::barrier,
    cone: ob::cone,
};

const SHAPED_MODELS: Models = Models {
    car: shapes::car,
    truck: shapes::truck,
    bus: shapes::bus,
    van: shapes::van,
    trailer: shapes::trailer,
    construction_vehicle: shapes::construction_vehicle,
    person: shapes::person,
    bicycle: shapes::bicycle,
    motorcycle: shapes::motorcycle,
    rider: shapes::rider,
    tree: shapes::tree,
    bush: shapes::bush,
    lamp: shapes::lamp,
    sign: shapes::sign,
    fence: shapes::fence,
    hedge: shapes::hedge,
    building: shapes::building,
    clutter: shapes::clutter,
    shelter: shapes::shelter,
    barrier: shapes::barrier,
    cone: shapes::cone,
};

/// What one drive asks of its world beyond the city style.
#[derive(Clone, Debug, PartialEq)]
pub struct Drive {
    /// Seconds the ego drives.
    pub duration_s: f64,
    /// Start on a street where every class occurs (see `SimConfig::showcase`).
    pub showcase: bool,
    /// The benchmark edition ([`super::EDITIONS`]): which object models and street details the world has.
    pub edition: u32,
    /// At least this many distinct objects of each of these classes along the drive.
    pub min_instances: Option<Floor>,
}

/// A validation floor: at least `n` distinct objects of each class in `sems` along the drive.
#[derive(Clone, Debug, PartialEq)]
pub struct Floor {
    pub n: u32,
    pub sems: Vec<Sem>,
}

/// How a city looks: the mix of blocks and how dense its objects and traffic are. Calibrated against what the
/// datasets are (Table 1's class shares, sensors-and-scenes.md), never against a method's results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Style {
    /// Relative weights of block kinds: urban, residential, green, parking lot, plaza.
    pub block_weights: [f64; 5],
    /// Share of streets with four lanes (and often a median).
    pub wide_street_share: f64,
    /// Share of streets with parking strips.
    pub parking_strip_share: f64,
    /// Share of parking spots taken.
    pub parked_occupancy: f64,
    /// Street trees along sidewalks: probability that a street has them.
    pub street_tree_share: f64,
    /// Distance between street trees (m, drawn uniformly from this range); absent: 10 to 20 m, as the legacy
    /// edition has it (not serialised then, so its configs keep their hashes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub street_tree_spacing_m: Option<[f64; 2]>,
    /// Things per 100 m of sidewalk (each side).
    pub parked_bicycles_per_100m: f64,
    pub parked_motorcycles_per_100m: f64,
    pub standing_people_per_100m: f64,
    pub clutter_per_100m: f64,
    /// Moving agents per 100 m of the ego's route.
    pub oncoming_vehicles_per_100m: f64,
    pub walkers_per_100m: f64,
    pub cyclists_per_100m: f64,
    pub motorcyclists_per_100m: f64,
    /// Of parked and moving vehicles: shares of trucks and of buses/vans (other-vehicle).
    pub truck_share: f64,
    pub other_vehicle_share: f64,
    /// Of moving vehicles only, the shares of trucks and buses, where they differ from the parked ones
    /// (absent: `truck_share` and `other_vehicle_share`, as editions before 6 have it; not serialised then,
    /// so their configs keep their hashes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub moving_truck_share: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub moving_other_vehicle_share: Option<f64>,
    /// Construction zones (barriers, cones, a construction vehicle, a trailer) per 100 m of route.
    pub construction_per_100m: f64,
    /// Distance between neighbouring parallel streets (m, drawn uniformly from this range); absent: 80 to
    /// 135 m, as editions before 6 have it (not serialised then, so their configs keep their hashes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub block_length_m: Option<[f64; 2]>,
    /// Distance between the signs along a street, beyond those at its crossings (m, drawn uniformly from this
    /// range); absent: 20 to 50 m, as editions before 6 have it (not serialised then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sign_spacing_m: Option<[f64; 2]>,
    /// Amplitude (m) of the rolling terrain.
    pub hill_amplitude_m: f64,
    /// Riders (bicyclist, motorcyclist) every drive meets at least, whatever the rates: SemanticKITTI has
    /// separate rider classes, so without this its rarest classes are missing from short sequences.
    pub min_riders_per_drive: usize,
}

impl Style {
    /// A German mid-size town as in KITTI: residential streets, much vegetation, fences, some city blocks.
    pub fn karlsruhe() -> Style {
        // Calibrated with `cargo xtask calibrate` against the official SemanticKITTI point shares
        // (semantickitti-facts.toml): vegetation 27%, road 20%, sidewalk 14%, building 13%, terrain 8%,
        // fence 7%, car 4%; bicycle 0.017%, person 0.034%, traffic-sign 0.06%.
        Style {
            block_weights: [0.15, 0.4, 0.37, 0.05, 0.03],
            wide_street_share: 0.15,
            parking_strip_share: 0.35,
            parked_occupancy: 0.45,
            street_tree_share: 0.7,
            street_tree_spacing_m: None,
            parked_bicycles_per_100m: 0.02,
            parked_motorcycles_per_100m: 0.08,
            standing_people_per_100m: 0.07,
            clutter_per_100m: 4.0,
            oncoming_vehicles_per_100m: 1.2,
            walkers_per_100m: 0.1,
            cyclists_per_100m: 0.04,
            motorcyclists_per_100m: 0.03,
            truck_share: 0.03,
            other_vehicle_share: 0.02,
            moving_truck_share: None,
            moving_other_vehicle_share: None,
            construction_per_100m: 0.0,
            block_length_m: None,
            sign_spacing_m: None,
            hill_amplitude_m: 3.0,
            min_riders_per_drive: 1,
        }
    }

    /// The German town of the current edition, whose shaped objects return other point counts than boxes do:
    /// recalibrated against the same real shares (`cargo xtask calibrate --worlds 40`: 640 scans of 40
    /// one-minute drives). Measured then, against the official shares: road 32.2% (real 19.9), sidewalk 18.9
    /// (14.4), vegetation 15.8 (26.7), building 8.2 (13.3), car 5.8 (4.3), bicycle 0.018 (0.017), motorcycle
    /// 0.028 (0.040), person 0.028 (0.034); the Table 1 ratios to bicycle all within a factor of 2 of the
    /// paper's. The streets are still more open than KITTI's (too much road, too little vegetation), and the
    /// rider floor makes bicyclists and motorcyclists several times their real share.
    pub fn karlsruhe_shaped() -> Style {
        Style {
            block_weights: [0.15, 0.33, 0.46, 0.04, 0.02],
            street_tree_share: 0.9,
            street_tree_spacing_m: Some([6.0, 12.0]),
            parked_bicycles_per_100m: 0.065,
            parked_motorcycles_per_100m: 0.11,
            cyclists_per_100m: 0.015,
            motorcyclists_per_100m: 0.006,
            ..Style::karlsruhe()
        }
    }

    /// The German town of edition 6: edition 5's models, with its traffic moved towards SemanticKITTI's share
    /// of each class's points on moving objects (`semantic-kitti.yaml`'s moving-* content over the class's,
    /// paper/semantickitti-facts.toml: car 4.2%, truck 4.7%, other-vehicle 8.7%, person 47.6%), and its streets
    /// towards the real point shares. Edition 5's training split had car 10.7%, truck 25.6%, other-vehicle
    /// 73.8% moving: too much oncoming traffic, and a bus was always a moving one. Moving vehicles now have
    /// their own class mix (few trucks and buses), parked vans are more common, blocks are longer (fewer
    /// crossings with long open views of asphalt), wide streets and parking strips rarer. Measured with
    /// `cargo xtask calibrate --worlds 100` (1,600 scans of 100 one-minute drives), against the real shares:
    /// moving car 2.8%, truck 4.7%, other-vehicle 14.8%, person 43.5%; road 30.2% (real 19.9), parking 2.3
    /// (1.5), sidewalk 20.8 (14.4), vegetation 17.6 (26.7), building 8.2 (13.3), car 3.3 (4.3), truck 0.19
    /// (0.22), other-vehicle 0.15 (0.18), bicycle 0.021 (0.017), person 0.039 (0.034), pole 0.76 (0.29),
    /// traffic-sign 0.015 (0.062). The streets are still more open than KITTI's: too much ground, too little
    /// vegetation and building (the building ratio to bicycle, 393 against the paper's 799, is just outside a
    /// factor of 2 in this mix).
    pub fn karlsruhe_moving() -> Style {
        Style {
            oncoming_vehicles_per_100m: 0.2,
            walkers_per_100m: 0.175,
            other_vehicle_share: 0.035,
            moving_truck_share: Some(0.039),
            moving_other_vehicle_share: Some(0.015),
            block_length_m: Some([120.0, 220.0]),
            // Longer blocks have fewer crossings, where most signs stand; traffic-sign was already 0.016% of
            // the points against SemanticKITTI's 0.062%.
            sign_spacing_m: Some([8.0, 20.0]),
            wide_street_share: 0.05,
            parking_strip_share: 0.2,
            ..Style::karlsruhe_shaped()
        }
    }

    /// The nuScenes city of the current edition (see [`Style::karlsruhe_shaped`]).
    pub fn boston_shaped() -> Style {
        Style { ..Style::boston() }
    }

    /// Boston / Singapore as in nuScenes: denser city, more buildings and people, construction zones.
    pub fn boston() -> Style {
        Style {
            block_weights: [0.45, 0.15, 0.22, 0.08, 0.1],
            wide_street_share: 0.4,
            parking_strip_share: 0.6,
            parked_occupancy: 0.7,
            street_tree_share: 0.6,
            street_tree_spacing_m: None,
            parked_bicycles_per_100m: 0.15,
            parked_motorcycles_per_100m: 0.5,
            standing_people_per_100m: 3.0,
            clutter_per_100m: 2.0,
            oncoming_vehicles_per_100m: 1.5,
            walkers_per_100m: 3.0,
            cyclists_per_100m: 0.1,
            motorcyclists_per_100m: 0.05,
            truck_share: 0.08,
            other_vehicle_share: 0.06,
            moving_truck_share: None,
            moving_other_vehicle_share: None,
            construction_per_100m: 0.15,
            block_length_m: None,
            sign_spacing_m: None,
            hill_amplitude_m: 2.0,
            // nuScenes counts riders with their bicycle or motorcycle: no separate class to keep alive.
            min_riders_per_drive: 0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlockKind {
    Urban,
    Residential,
    Green,
    ParkingLot,
    Plaza,
}

/// Cross-section of one street line (metres from its centre line).
#[derive(Clone, Copy, Debug)]
pub struct CrossSection {
    /// Half width of the carriageway.
    pub hw: f64,
    /// Half width of the central median (0 if none); its ground class.
    pub median: f64,
    pub median_sem: Sem,
    /// Width of the parking strip on each side (0 if none).
    pub park: f64,
    /// Distance from the centre line to the inner edge of the sidewalk (= block edge).
    pub edge: f64,
}

/// A moving agent: parts in its local frame, a straight path with constant speed, a ground offset.
pub struct Agent {
    pub parts: Vec<Part>,
    /// Position at time `t0`.
    pub p0: [f64; 2],
    pub t0: f64,
    /// Unit heading and speed (m/s).
    pub dir: [f64; 2],
    pub speed: f64,
    pub z_offset: f64,
}

/// The static world of one sequence plus its agents and the ego's route.
pub struct World {
    pub surfaces: Surfaces,
    pub statics: Vec<Prim>,
    pub agents: Vec<Agent>,
    pub route: Route,
    pub style: Style,
    /// The benchmark edition the world was built for.
    pub edition: u32,
    models: &'static Models,
    grid: StreetGrid,
    next_instance: u32,
}

/// Street lines x = xs[i] (running along y) and y = ys[j] (running along x), with their profiles.
pub struct StreetGrid {
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    pub px: Vec<CrossSection>,
    pub py: Vec<CrossSection>,
    pub curb: f64,
    pub seed: u64,
    /// Block kinds fixed by the showcase at the start of a drive.
    forced: std::collections::BTreeMap<(usize, usize), BlockKind>,
    hills: [(f64, f64, f64, f64); 3],
}

const GRID_LINES: usize = 61;

impl StreetGrid {
    fn new(seed: u64, style: &Style) -> StreetGrid {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0001);
        let [lo, hi] = style.block_length_m.unwrap_or([80.0, 135.0]);
        let lines = |rng: &mut ChaCha8Rng| {
            let mut v = vec![0.0f64; GRID_LINES];
            let mid = GRID_LINES / 2;
            for k in mid + 1..GRID_LINES {
                v[k] = v[k - 1] + rng.random_range(lo..hi);
            }
            for k in (0..mid).rev() {
                v[k] = v[k + 1] - rng.random_range(lo..hi);
            }
            v
        };
        let xs = lines(&mut rng);
        let ys = lines(&mut rng);
        let profile = |rng: &mut ChaCha8Rng| {
            let wide = rng.random_bool(style.wide_street_share);
            let hw = if wide { rng.random_range(6.5..7.5) } else { rng.random_range(2.8..3.5) };
            let median = if wide && rng.random_bool(0.6) { rng.random_range(0.6..1.5) } else { 0.0 };
            let median_sem = if rng.random_bool(0.3) { Sem::OtherGround } else { Sem::Terrain };
            let park = if rng.random_bool(style.parking_strip_share) { 2.2 } else { 0.0 };
            let sidewalk = rng.random_range(2.0..4.5);
            CrossSection { hw: hw + median, median, median_sem, park, edge: hw + median + park + sidewalk }
        };
        let px = (0..GRID_LINES).map(|_| profile(&mut rng)).collect();
        let py = (0..GRID_LINES).map(|_| profile(&mut rng)).collect();
        let a = style.hill_amplitude_m;
        let hills = [
            (
                a * rng.random_range(0.5..1.0),
                rng.random_range(90.0..200.0),
                rng.random_range(0.0..std::f64::consts::TAU),
                0.0,
            ),
            (
                a * rng.random_range(0.5..1.0),
                rng.random_range(90.0..200.0),
                rng.random_range(0.0..std::f64::consts::TAU),
                1.0,
            ),
            (
                a * rng.random_range(0.3..0.6),
                rng.random_range(150.0..300.0),
                rng.random_range(0.0..std::f64::consts::TAU),
                2.0,
            ),
        ];
        StreetGrid { xs, ys, px, py, curb: rng.random_range(0.1..0.18), seed, forced: Default::default(), hills }
    }

    /// Terrain height (m) without curbs: rolling, so a road climbs and falls but stays planar within 5 m.
    pub fn h0(&self, x: f64, y: f64) -> f64 {
        self.hills
            .iter()
            .map(|&(a, l, ph, axis)| {
                let u = match axis as i32 {
                    0 => x,
                    1 => y,
                    _ => (x + y) * std::f64::consts::FRAC_1_SQRT_2,
                };
                a * (u / l + ph).sin()
            })
            .sum()
    }

    fn block_kind(&self, ci: usize, cj: usize, style: &Style) -> BlockKind {
        if let Some(k) = self.forced.get(&(ci, cj)) {
            return *k;
        }
        let mut rng = self.cell_rng(ci, cj, 7);
        let w = &style.block_weights;
        let total: f64 = w.iter().sum();
        let mut u = rng.random_range(0.0..total);
        for (k, wk) in w.iter().enumerate() {
            if u < *wk {
                return [
                    BlockKind::Urban,
                    BlockKind::Residential,
                    BlockKind::Green,
                    BlockKind::ParkingLot,
                    BlockKind::Plaza,
                ][k];
            }
            u -= wk;
        }
        BlockKind::Green
    }

    fn cell_rng(&self, ci: usize, cj: usize, salt: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(
            self.seed ^ ((ci as u64) << 40) ^ ((cj as u64) << 20) ^ salt.wrapping_mul(0x9E37_79B9),
        )
    }

    /// Ground class and height offset above `h0` at a point inside world cell (ci, cj).
    fn ground_at(&self, ci: usize, cj: usize, kind: BlockKind, x: f64, y: f64) -> (Sem, f64) {
        let (dxl, dxr) = (x - self.xs[ci], self.xs[ci + 1] - x);
        let (dx, sx) = if dxl < dxr { (dxl, self.px[ci]) } else { (dxr, self.px[ci + 1]) };
        let (dyl, dyr) = (y - self.ys[cj], self.ys[cj + 1] - y);
        let (dy, sy) = if dyl < dyr { (dyl, self.py[cj]) } else { (dyr, self.py[cj + 1]) };
        let c = self.curb;
        if dx < sx.hw {
            if dx < sx.median && dy >= sy.edge {
                return (sx.median_sem, c);
            }
            return (Sem::Road, 0.0);
        }
        if dy < sy.hw {
            if dy < sy.median && dx >= sx.edge {
                return (sy.median_sem, c);
            }
            return (Sem::Road, 0.0);
        }
        if (dx < sx.hw + sx.park && dy >= sy.edge) || (dy < sy.hw + sy.park && dx >= sx.edge) {
            return (Sem::Parking, 0.0);
        }
        if dx < sx.edge || dy < sy.edge {
            return (Sem::Sidewalk, c);
        }
        let sem = match kind {
            BlockKind::Urban | BlockKind::Residential | BlockKind::Green => Sem::Terrain,
            BlockKind::ParkingLot => Sem::Parking,
            BlockKind::Plaza => Sem::OtherGround,
        };
        (sem, c)
    }

    /// The first street of a drive shows every class: a parking strip, an other-ground median, and urban and
    /// residential blocks around the start node, so even a few-scan sequence contains each class.
    fn showcase_start(&mut self, start: [i32; 2], dir0: usize) {
        let p = CrossSection { hw: 4.0, median: 0.8, median_sem: Sem::OtherGround, park: 2.2, edge: 9.2 };
        if dir0.is_multiple_of(2) {
            self.py[start[1] as usize] = p;
        } else {
            self.px[start[0] as usize] = p;
        }
        let (i, j) = (start[0] as usize, start[1] as usize);
        for (cell, kind) in [
            ((i - 1, j - 1), BlockKind::Urban),
            ((i, j), BlockKind::Urban),
            ((i - 1, j), BlockKind::Residential),
            ((i, j - 1), BlockKind::Residential),
        ] {
            self.forced.insert(cell, kind);
        }
    }

    /// Ground height (with curbs) at a point on the route's streets or sidewalks.
    fn cell_of(&self, x: f64, y: f64) -> (usize, usize) {
        let ci = self.xs.partition_point(|&v| v <= x).clamp(1, GRID_LINES - 1) - 1;
        let cj = self.ys.partition_point(|&v| v <= y).clamp(1, GRID_LINES - 1) - 1;
        (ci, cj)
    }
}

impl route::Grid for StreetGrid {
    fn node(&self, ij: [i32; 2]) -> [f64; 2] {
        [self.xs[ij[0] as usize], self.ys[ij[1] as usize]]
    }
    fn lane_offset(&self, ij: [i32; 2], dir: usize) -> f64 {
        // Driving along x uses street line y = ys[j] and vice versa.
        let p = if dir.is_multiple_of(2) { self.py[ij[1] as usize] } else { self.px[ij[0] as usize] };
        if p.hw > 5.0 {
            p.median + 1.8
        } else {
            p.hw / 2.0
        }
    }
    fn inside(&self, ij: [i32; 2]) -> bool {
        (3..GRID_LINES as i32 - 3).contains(&ij[0]) && (3..GRID_LINES as i32 - 3).contains(&ij[1])
    }
}

/// Which world cells lie within `reach` metres of the route.
fn cells_near_route(grid: &StreetGrid, route: &Route, reach: f64) -> Vec<(usize, usize)> {
    let mut cells = std::collections::BTreeSet::new();
    let step = (10.0 / 0.25) as usize;
    for p in route.xy.iter().step_by(step.max(1)) {
        for ci in 0..GRID_LINES - 1 {
            let dx = (grid.xs[ci] - p[0]).max(p[0] - grid.xs[ci + 1]).max(0.0);
            if dx > reach {
                continue;
            }
            for cj in 0..GRID_LINES - 1 {
                let dy = (grid.ys[cj] - p[1]).max(p[1] - grid.ys[cj + 1]).max(0.0);
                if dx * dx + dy * dy <= reach * reach {
                    cells.insert((ci, cj));
                }
            }
        }
    }
    cells.into_iter().collect()
}

/// One side of a block: its street, and a frame (origin on the street's centre line, `along` the street,
/// `inward` into the block) with the usable range of `along`.
struct Side {
    origin: [f64; 2],
    along: [f64; 2],
    inward: [f64; 2],
    a0: f64,
    a1: f64,
    p: CrossSection,
}

impl Side {
    fn at(&self, a: f64, d: f64) -> [f64; 2] {
        [
            self.origin[0] + self.along[0] * a + self.inward[0] * d,
            self.origin[1] + self.along[1] * a + self.inward[1] * d,
        ]
    }
    fn yaw(&self) -> f32 {
        self.along[1].atan2(self.along[0]) as f32
    }
    /// Heading whose local +y points into the block (local x runs against `along`): buildings and shelters
    /// are modelled with their street face at local y = 0 and their body towards +y.
    fn yaw_into_block(&self) -> f32 {
        self.yaw() + std::f32::consts::PI
    }
    /// Heading that faces the street (local +x towards the road).
    fn yaw_to_street(&self) -> f32 {
        (-self.inward[1]).atan2(-self.inward[0]) as f32
    }
}

impl World {
    /// Generate the world of one sequence: a drive of `duration_s` seconds starting from a random node.
    pub fn generate(seed: u64, style: &Style, drive: &Drive) -> World {
        let (duration_s, showcase) = (drive.duration_s, drive.showcase);
        let legacy = drive.edition == super::LEGACY_EDITION;
        let mut grid = StreetGrid::new(seed, style);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0e90_0002);
        let mid = (GRID_LINES / 2) as i32;
        let cruise = rng.random_range(7.0..11.0);
        let start = [mid + rng.random_range(-2..=2), mid + rng.random_range(-2..=2)];
        let dir0 = rng.random_range(0..4usize);
        if showcase {
            grid.showcase_start(start, dir0);
        }
        let nodes = route::random_walk(&mut rng, &grid, start, dir0, duration_s * cruise + 300.0);
        let route = route::build(&mut rng, &grid, nodes, cruise);
        let mut world = World {
            surfaces: Surfaces::default(),
            statics: Vec::new(),
            agents: Vec::new(),
            route,
            style: style.clone(),
            edition: drive.edition,
            models: if legacy { &LEGACY_MODELS } else { &SHAPED_MODELS },
            grid,
            next_instance: 1,
        };
        let cells = cells_near_route(&world.grid, &world.route, 140.0);
        for &(ci, cj) in &cells {
            world.build_cell(ci, cj);
        }
        world.spawn_traffic(&mut rng, duration_s);
        if showcase {
            world.showcase_things(&mut rng);
        }
        if let Some(floor) = &drive.min_instances {
            // Its own stream: the floor adds objects without moving anything the style placed.
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xf100_0003);
            world.floor_things(&mut rng, floor, duration_s);
        }
        world
    }

    pub fn grid(&self) -> &StreetGrid {
        &self.grid
    }

    fn instance(&mut self) -> u32 {
        self.next_instance += 1;
        self.next_instance - 1
    }

    fn place(&mut self, parts: &[Part], xy: [f64; 2], z_off: f64, yaw: f32) {
        let z = (self.grid.h0(xy[0], xy[1]) + z_off) as f32;
        Place { x: xy[0] as f32, y: xy[1] as f32, z, yaw }.apply(parts, &mut self.statics);
    }

    /// Ground, block objects and street furniture of world cell (ci, cj).
    fn build_cell(&mut self, ci: usize, cj: usize) {
        let style = self.style.clone();
        let kind = self.grid.block_kind(ci, cj, &style);
        self.build_ground(ci, cj, kind);
        let g = &self.grid;
        let (x0, x1, y0, y1) = (g.xs[ci], g.xs[ci + 1], g.ys[cj], g.ys[cj + 1]);
        let (pl, pr, pb, pt) = (g.px[ci], g.px[ci + 1], g.py[cj], g.py[cj + 1]);
        let sides = [
            Side {
                origin: [x0, y0],
                along: [0.0, 1.0],
                inward: [1.0, 0.0],
                a0: pb.edge,
                a1: (y1 - y0) - pt.edge,
                p: pl,
            },
            Side {
                origin: [x1, y1],
                along: [0.0, -1.0],
                inward: [-1.0, 0.0],
                a0: pt.edge,
                a1: (y1 - y0) - pb.edge,
                p: pr,
            },
            Side {
                origin: [x1, y0],
                along: [-1.0, 0.0],
                inward: [0.0, 1.0],
                a0: pr.edge,
                a1: (x1 - x0) - pl.edge,
                p: pb,
            },
            Side {
                origin: [x0, y1],
                along: [1.0, 0.0],
                inward: [0.0, -1.0],
                a0: pl.edge,
                a1: (x1 - x0) - pr.edge,
                p: pt,
            },
        ];
        for (k, side) in sides.iter().enumerate() {
            let mut rng = self.grid.cell_rng(ci, cj, 100 + k as u64);
            self.street_side(&mut rng, side);
            self.frontage(&mut rng, side, kind);
        }
    }

    /// Triangulated ground of a cell on a rectilinear grid whose lines include every class boundary, so each
    /// tile has one class; raised tiles get vertical faces (curbs) towards lower neighbours.
    fn build_ground(&mut self, ci: usize, cj: usize, kind: BlockKind) {
        let g = &self.grid;
        let breaks = |lo: f64, hi: f64, a: &CrossSection, b: &CrossSection| {
            let mut v = vec![lo, hi];
            for (base, sign, p) in [(lo, 1.0, a), (hi, -1.0, b)] {
                for d in [p.median, p.hw, p.hw + p.park, p.edge] {
                    if d > 0.0 {
                        v.push(base + sign * d);
                    }
                }
            }
            v.retain(|x| *x >= lo && *x <= hi);
            v.sort_by(|a, b| a.total_cmp(b));
            v.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
            // Street parts in tiles of <= 2.5 m, the block interior in tiles of <= 5 m.
            let mut out = vec![v[0]];
            for w in v.windows(2) {
                let len = w[1] - w[0];
                let max = if w[0] >= lo + a.edge - 1e-6 && w[1] <= hi - b.edge + 1e-6 { 5.0 } else { 2.5 };
                let n = (len / max).ceil().max(1.0) as usize;
                for k in 1..=n {
                    out.push(w[0] + len * k as f64 / n as f64);
                }
            }
            out
        };
        let xb = breaks(g.xs[ci], g.xs[ci + 1], &g.px[ci], &g.px[ci + 1]);
        let yb = breaks(g.ys[cj], g.ys[cj + 1], &g.py[cj], &g.py[cj + 1]);
        let mut surf_of = std::collections::BTreeMap::new();
        let mut rng = g.cell_rng(ci, cj, 3);
        let mut tris: Vec<Prim> = Vec::new();
        let (nx, ny) = (xb.len() - 1, yb.len() - 1);
        let mut cls = vec![(Sem::Road, 0.0); nx * ny];
        for iy in 0..ny {
            for ix in 0..nx {
                let (cx, cy) = ((xb[ix] + xb[ix + 1]) / 2.0, (yb[iy] + yb[iy + 1]) / 2.0);
                cls[iy * nx + ix] = g.ground_at(ci, cj, kind, cx, cy);
            }
        }
        // Terrain is bumpy: a continuous function of position, so neighbouring tiles still meet.
        let bump = |sem: Sem, x: f64, y: f64| -> f64 {
            if sem == Sem::Terrain {
                0.04 * ((x * 0.9).sin() * (y * 1.1).cos() + (x * 0.37 + y * 0.23).sin())
            } else {
                0.0
            }
        };
        for iy in 0..ny {
            for ix in 0..nx {
                let (sem, off) = cls[iy * nx + ix];
                let surf = *surf_of.entry(sem).or_insert_with(|| {
                    let refl = match sem {
                        Sem::Road | Sem::Parking => rng.random_range(0.1..0.22),
                        Sem::Sidewalk | Sem::OtherGround => rng.random_range(0.22..0.35),
                        _ => rng.random_range(0.3..0.45),
                    };
                    self.surfaces.add(sem, 0, refl, 0.0)
                });
                let v = |x: f64, y: f64| Vec3::new(x as f32, y as f32, (g.h0(x, y) + off + bump(sem, x, y)) as f32);
                let (a, b, c, d) =
                    (v(xb[ix], yb[iy]), v(xb[ix + 1], yb[iy]), v(xb[ix + 1], yb[iy + 1]), v(xb[ix], yb[iy + 1]));
                tris.push(Prim { shape: Shape::Tri { v0: a, e1: b - a, e2: c - a }, surf });
                tris.push(Prim { shape: Shape::Tri { v0: a, e1: c - a, e2: d - a }, surf });
                if off <= 0.0 {
                    continue;
                }
                // Vertical faces towards lower neighbours (inside the cell; the cell border meets road).
                let edges = [
                    (ix > 0, ix.wrapping_sub(1), iy, (xb[ix], yb[iy]), (xb[ix], yb[iy + 1])),
                    (ix + 1 < nx, ix + 1, iy, (xb[ix + 1], yb[iy]), (xb[ix + 1], yb[iy + 1])),
                    (iy > 0, ix, iy.wrapping_sub(1), (xb[ix], yb[iy]), (xb[ix + 1], yb[iy])),
                    (iy + 1 < ny, ix, iy + 1, (xb[ix], yb[iy + 1]), (xb[ix + 1], yb[iy + 1])),
                ];
                for (has, jx, jy, p, q) in edges {
                    let lower = if has { cls[jy * nx + jx].1 < off - 1e-6 } else { true };
                    if !lower {
                        continue;
                    }
                    let top =
                        |x: f64, y: f64| Vec3::new(x as f32, y as f32, (g.h0(x, y) + off + bump(sem, x, y)) as f32);
                    let bot = |x: f64, y: f64| Vec3::new(x as f32, y as f32, (g.h0(x, y) - 0.05) as f32);
                    let (p0, p1, q0, q1) = (bot(p.0, p.1), top(p.0, p.1), bot(q.0, q.1), top(q.0, q.1));
                    tris.push(Prim { shape: Shape::Tri { v0: p0, e1: q0 - p0, e2: q1 - p0 }, surf });
                    tris.push(Prim { shape: Shape::Tri { v0: p0, e1: q1 - p0, e2: p1 - p0 }, surf });
                }
            }
        }
        self.statics.extend(tris);
    }

    /// Lane markings, parked vehicles, and the sidewalk's furniture along one side of a cell, in that order
    /// (each draws from `rng` after the one before).
    fn street_side(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        if side.a1 - side.a0 < 10.0 {
            return;
        }
        self.centre_line(rng, side);
        self.parked_vehicles(rng, side);
        self.curb_furniture(rng, side);
        self.sidewalk_life(rng, side);
    }

    /// The dashed centre line of a side that owns it.
    fn centre_line(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let p = side.p;
        let (a0, a1) = (side.a0, side.a1);
        // Dashed centre line (3 m paint, 6 m gap), painted 1 cm above the asphalt.
        let paint = self.surfaces.add(Sem::LaneMarking, 0, rng.random_range(0.55..0.8), 0.0);
        let line_d = if p.median > 0.0 { p.median + 3.5 } else { 0.0 };
        let owns_line = line_d > 0.0 || side.inward[0] + side.inward[1] > 0.0;
        let mut a = a0 + 1.0;
        while owns_line && a + 3.0 < a1 {
            let (s, e) = (side.at(a, line_d + 0.07), side.at(a + 3.0, line_d - 0.07));
            let z = |q: [f64; 2]| (self.grid.h0(q[0], q[1]) + 0.01) as f32;
            let c0 = Vec3::new(s[0] as f32, s[1] as f32, z(s));
            let c2 = Vec3::new(e[0] as f32, e[1] as f32, z(e));
            let m = side.at(a + 3.0, line_d + 0.07);
            let c1 = Vec3::new(m[0] as f32, m[1] as f32, z(m));
            let n = side.at(a, line_d - 0.07);
            let c3 = Vec3::new(n[0] as f32, n[1] as f32, z(n));
            self.statics.push(Prim { shape: Shape::Tri { v0: c0, e1: c1 - c0, e2: c2 - c0 }, surf: paint });
            self.statics.push(Prim { shape: Shape::Tri { v0: c0, e1: c2 - c0, e2: c3 - c0 }, surf: paint });
            a += 9.0;
        }
    }

    /// Parked vehicles in the parking strip, sometimes a person beside them.
    fn parked_vehicles(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let p = side.p;
        let style = self.style.clone();
        let (a0, a1) = (side.a0, side.a1);
        // Parked vehicles in the strip, sometimes with a person beside them.
        if p.park > 0.0 {
            let mut a = a0 + 2.0;
            while a < a1 - 5.0 {
                let len = 6.0;
                if rng.random_bool(style.parked_occupancy) {
                    let xy = side.at(a + 2.5, p.hw + p.park / 2.0);
                    let u: f64 = rng.random();
                    let inst = self.instance();
                    let yaw = side.yaw() + if rng.random_bool(0.1) { std::f32::consts::PI } else { 0.0 };
                    let parts = if u < style.truck_share {
                        (self.models.truck)(rng, &mut self.surfaces, Sem::Truck, inst)
                    } else if u < style.truck_share + style.other_vehicle_share {
                        (self.models.van)(rng, &mut self.surfaces, Sem::OtherVehicle, inst)
                    } else {
                        (self.models.car)(rng, &mut self.surfaces, Sem::Car, inst)
                    };
                    let long = parts.iter().any(|q| q.shape.aabb().1.x > 3.5);
                    self.place(&parts, xy, 0.0, yaw);
                    if long {
                        a += 5.0;
                    }
                    if rng.random_bool((style.standing_people_per_100m / 100.0 * 6.0).min(0.5)) {
                        let inst = self.instance();
                        let parts = (self.models.person)(rng, &mut self.surfaces, Sem::Person, inst);
                        let xy = side.at(a + rng.random_range(1.0..4.0), p.hw + p.park + 0.45);
                        self.place(&parts, xy, self.grid.curb, rng.random_range(0.0..std::f32::consts::TAU));
                    }
                }
                a += len;
            }
        }
    }

    /// Lamps and signs along the curb (some holding a parked bicycle), and street trees in pits.
    fn curb_furniture(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let p = side.p;
        let style = self.style.clone();
        let (a0, a1) = (side.a0, side.a1);
        let curb_d = p.hw + p.park;
        let wide_walk = p.edge - curb_d >= 2.2;
        // Lamps along the curb; some hold a parked bicycle.
        let spacing = rng.random_range(50.0..80.0);
        let mut a = a0 + rng.random_range(2.0..spacing);
        while a < a1 - 2.0 {
            let parts = (self.models.lamp)(rng, &mut self.surfaces);
            self.place(&parts, side.at(a, curb_d + 0.4), self.grid.curb, side.yaw_to_street());
            if rng.random_bool(0.015) {
                self.parked_two_wheeler(rng, side, a + 0.5, curb_d + 0.75, false);
            }
            a += spacing;
        }
        // Signs near the crossings and now and then along the street.
        let mut sign_at = vec![a0 + rng.random_range(1.0..4.0), a1 - rng.random_range(1.0..4.0)];
        let mut a = a0 + rng.random_range(10.0..40.0);
        let [lo, hi] = style.sign_spacing_m.unwrap_or([20.0, 50.0]);
        while a < a1 - 10.0 {
            sign_at.push(a);
            a += rng.random_range(lo..hi);
        }
        for a in sign_at {
            if rng.random_bool(0.8) {
                let parts = (self.models.sign)(rng, &mut self.surfaces);
                self.place(&parts, side.at(a, curb_d + 0.3), self.grid.curb, side.yaw_to_street());
                if rng.random_bool(0.015) {
                    self.parked_two_wheeler(rng, side, a + 0.45, curb_d + 0.6, false);
                }
            }
        }
        // Street trees in pits.
        if wide_walk && rng.random_bool(style.street_tree_share) {
            let mut a = a0 + rng.random_range(3.0..10.0);
            while a < a1 - 3.0 {
                let parts = (self.models.tree)(rng, &mut self.surfaces, false);
                self.place(&parts, side.at(a, curb_d + 0.9), self.grid.curb, 0.0);
                let [lo, hi] = style.street_tree_spacing_m.unwrap_or([10.0, 20.0]);
                a += rng.random_range(lo..hi);
            }
        }
    }

    /// Parked two-wheelers, standing people, clutter and shelters on the sidewalk.
    fn sidewalk_life(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let p = side.p;
        let style = self.style.clone();
        let (a0, a1) = (side.a0, side.a1);
        let curb_d = p.hw + p.park;
        let wide_walk = p.edge - curb_d >= 2.2;
        // Parked two-wheelers, people, clutter and shelters on the sidewalk.
        let len = a1 - a0;
        for _ in 0..poisson(rng, style.parked_bicycles_per_100m * len / 100.0) {
            let a = rng.random_range(a0..a1);
            self.parked_two_wheeler(rng, side, a, p.edge - 0.45, false);
        }
        for _ in 0..poisson(rng, style.parked_motorcycles_per_100m * len / 100.0) {
            let a = rng.random_range(a0..a1);
            self.parked_two_wheeler(rng, side, a, curb_d + 1.0, true);
        }
        for _ in 0..poisson(rng, style.standing_people_per_100m * len / 100.0) {
            let inst = self.instance();
            let parts = (self.models.person)(rng, &mut self.surfaces, Sem::Person, inst);
            let xy = side.at(rng.random_range(a0..a1), rng.random_range(curb_d + 0.5..p.edge - 0.3));
            self.place(&parts, xy, self.grid.curb, rng.random_range(0.0..std::f32::consts::TAU));
        }
        for _ in 0..poisson(rng, style.clutter_per_100m * len / 100.0) {
            let parts = (self.models.clutter)(rng, &mut self.surfaces);
            let xy = side.at(rng.random_range(a0..a1), rng.random_range(curb_d + 0.4..p.edge - 0.3));
            self.place(&parts, xy, self.grid.curb, side.yaw());
        }
        if wide_walk && rng.random_bool(0.08) {
            let parts = (self.models.shelter)(rng, &mut self.surfaces);
            self.place(&parts, side.at(rng.random_range(a0..a1), curb_d + 1.2), self.grid.curb, side.yaw_into_block());
        }
    }

    /// A bicycle or motorcycle parked parallel to the street (leaning on whatever stands there).
    fn parked_two_wheeler(&mut self, rng: &mut ChaCha8Rng, side: &Side, a: f64, d: f64, motor: bool) {
        let inst = self.instance();
        let parts = if motor {
            (self.models.motorcycle)(rng, &mut self.surfaces, Sem::Motorcycle, inst)
        } else {
            (self.models.bicycle)(rng, &mut self.surfaces, Sem::Bicycle, inst)
        };
        self.place(&parts, side.at(a, d), self.grid.curb, side.yaw());
    }

    /// What stands behind the sidewalk, by block kind, within ~30 m of the street.
    fn frontage(&mut self, rng: &mut ChaCha8Rng, side: &Side, kind: BlockKind) {
        match kind {
            BlockKind::Urban => self.urban_frontage(rng, side),
            BlockKind::Residential => self.residential_frontage(rng, side),
            BlockKind::Green => self.green_frontage(rng, side),
            BlockKind::ParkingLot => self.parking_lot_frontage(rng, side),
            BlockKind::Plaza => self.plaza_frontage(rng, side),
        }
    }

    /// Urban: a row of buildings at the sidewalk, bushes and fenced gaps between them.
    fn urban_frontage(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let a0 = side.a0;
        let a1 = side.a1;
        let e = side.p.edge;
        let c = self.grid.curb;
        let fwd = side.yaw();
        let mut a = a0 + rng.random_range(0.0..2.0);
        while a < a1 - 6.0 {
            let w = rng.random_range(10.0..28.0f64).min(a1 - a);
            let d = rng.random_range(10.0..18.0);
            let h = rng.random_range(8.0..22.0);
            let setback = if rng.random_bool(0.7) { 0.2 } else { rng.random_range(0.5..3.0) };
            let parts = (self.models.building)(rng, &mut self.surfaces, w as f32, d, h);
            self.place(&parts, side.at(a + w / 2.0, e + setback), c, side.yaw_into_block());
            if rng.random_bool(0.2) {
                let parts = (self.models.bush)(rng, &mut self.surfaces);
                self.place(&parts, side.at(a + rng.random_range(1.0..w), e + setback - 0.3), c, fwd);
            }
            a += w;
            let gap = if rng.random_bool(0.5) { rng.random_range(2.0..6.0) } else { 0.0 };
            if gap > 0.0 {
                let parts = (self.models.fence)(rng, &mut self.surfaces, gap as f32);
                self.place(&parts, side.at(a + gap / 2.0, e + setback + 1.0), c, fwd);
            }
            a += gap;
        }
    }

    /// Residential: fenced or hedged lots, each a house set back behind its yard, driveway, bushes and trees.
    fn residential_frontage(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let a0 = side.a0;
        let a1 = side.a1;
        let e = side.p.edge;
        let c = self.grid.curb;
        let fwd = side.yaw();
        let fenced = rng.random_bool(0.85);
        let mut a = a0 + 0.5;
        while a < a1 - 8.0 {
            let lot = rng.random_range(12.0..22.0f64).min(a1 - a);
            let drive = 3.0;
            if fenced {
                let l = lot - drive;
                let parts = if rng.random_bool(0.45) {
                    (self.models.fence)(rng, &mut self.surfaces, l as f32)
                } else {
                    (self.models.hedge)(rng, &mut self.surfaces, l as f32)
                };
                self.place(&parts, side.at(a + l / 2.0, e + 0.3), c, fwd);
                // Vegetation against the fence, bicycles leaning on it.
                if rng.random_bool(0.8) {
                    let hl = (l * rng.random_range(0.3..0.9)) as f32;
                    let parts = (self.models.hedge)(rng, &mut self.surfaces, hl);
                    self.place(&parts, side.at(a + l / 2.0, e + 1.1), c, fwd);
                }
                if rng.random_bool(0.015) {
                    let at = a + rng.random_range(1.0..l);
                    self.parked_two_wheeler(rng, side, at, e - 0.3, false);
                }
            }
            let (w, d) = (rng.random_range(8.0..(lot - 3.0).max(8.5)), rng.random_range(8.0..12.0));
            let setback = rng.random_range(5.0..11.0);
            let h = rng.random_range(5.0..9.0);
            let parts = (self.models.building)(rng, &mut self.surfaces, w as f32, d, h);
            self.place(&parts, side.at(a + lot / 2.0, e + setback), c, side.yaw_into_block());
            if self.edition != super::LEGACY_EDITION {
                // A paved driveway (other-ground) from the sidewalk to the house, through the gap the
                // fence leaves: a 10 cm slab whose top lies 2 cm above the yard's mean level.
                let paving = self.surfaces.add(Sem::OtherGround, 0, rng.random_range(0.22..0.35), 0.0);
                let slab = [Part {
                    shape: ob::bx([0.0, 0.0, -0.03], [drive as f32 - 0.4, setback as f32, 0.1]),
                    surf: paving,
                }];
                self.place(&slab, side.at(a + lot - drive / 2.0, e + setback / 2.0), c, fwd);
            }
            // Bushes against the house, a tree in the yard, sometimes a car in the drive.
            for _ in 0..rng.random_range(2..8) {
                let parts = (self.models.bush)(rng, &mut self.surfaces);
                self.place(
                    &parts,
                    side.at(a + lot / 2.0 + rng.random_range(-w / 2.0..w / 2.0), e + setback - 0.5),
                    c,
                    fwd,
                );
            }
            // Front-yard trees stand between the fence and the house and hide much of it.
            for _ in 0..rng.random_range(2..6) {
                let big = rng.random_bool(0.6);
                let parts = (self.models.tree)(rng, &mut self.surfaces, big);
                self.place(&parts, side.at(a + rng.random_range(1.0..lot), e + rng.random_range(1.5..setback)), c, 0.0);
            }
            if rng.random_bool(0.15) {
                let inst = self.instance();
                let parts = (self.models.car)(rng, &mut self.surfaces, Sem::Car, inst);
                self.place(&parts, side.at(a + lot - drive / 2.0, e + 3.5), c, side.yaw_to_street());
            }
            a += lot;
        }
    }

    /// Green: a forest edge of shrubs (sometimes fenced), a tree line, then the wood.
    fn green_frontage(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let a0 = side.a0;
        let a1 = side.a1;
        let e = side.p.edge;
        let c = self.grid.curb;
        let fwd = side.yaw();
        // A forest edge: a continuous row of shrubs along the sidewalk, sometimes fenced.
        if rng.random_bool(0.9) {
            let l = a1 - a0;
            let parts = (self.models.hedge)(rng, &mut self.surfaces, l as f32);
            self.place(&parts, side.at(a0 + l / 2.0, e + 1.2), c, fwd);
        }
        if rng.random_bool(0.45) {
            let l = a1 - a0;
            let parts = (self.models.fence)(rng, &mut self.surfaces, l as f32);
            self.place(&parts, side.at(a0 + l / 2.0, e + 0.4), c, fwd);
        }
        // A tree line right behind the shrubs, then the wood.
        let mut a = a0 + rng.random_range(1.0..6.0);
        while a < a1 - 1.0 {
            let big = rng.random_bool(0.6);
            let parts = (self.models.tree)(rng, &mut self.surfaces, big);
            self.place(&parts, side.at(a, e + rng.random_range(2.5..5.0)), c, 0.0);
            a += rng.random_range(4.0..9.0);
        }
        let n = ((a1 - a0) * 30.0 / 40.0) as usize;
        for _ in 0..n {
            let (a, d) = (rng.random_range(a0..a1), e + rng.random_range(5.0..30.0));
            let parts = if rng.random_bool(0.5) {
                (self.models.tree)(rng, &mut self.surfaces, true)
            } else {
                (self.models.bush)(rng, &mut self.surfaces)
            };
            self.place(&parts, side.at(a, d), c, 0.0);
        }
    }

    /// A parking lot: a hedge, three rows of parked cars, lamps.
    fn parking_lot_frontage(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let a0 = side.a0;
        let a1 = side.a1;
        let e = side.p.edge;
        let c = self.grid.curb;
        let fwd = side.yaw();
        let l = a1 - a0;
        let parts = (self.models.hedge)(rng, &mut self.surfaces, (l * 0.4) as f32);
        self.place(&parts, side.at(a0 + l * 0.2, e + 0.6), c, fwd);
        let to_street = side.yaw_to_street();
        for row in 0..3 {
            let d = e + 4.0 + row as f64 * 7.5;
            let mut a = a0 + 3.0;
            while a < a1 - 3.0 {
                if rng.random_bool(0.7) {
                    let inst = self.instance();
                    let parts = (self.models.car)(rng, &mut self.surfaces, Sem::Car, inst);
                    let flip = if rng.random_bool(0.5) { std::f32::consts::PI } else { 0.0 };
                    self.place(&parts, side.at(a, d), c, to_street + flip);
                }
                a += 2.6;
            }
        }
        for k in 0..((l / 30.0) as usize) {
            let parts = (self.models.lamp)(rng, &mut self.surfaces);
            self.place(&parts, side.at(a0 + 15.0 + 30.0 * k as f64, e + 7.7), c, fwd);
        }
    }

    /// A plaza: trees, clutter, people, sometimes a bicycle rack and a shelter.
    fn plaza_frontage(&mut self, rng: &mut ChaCha8Rng, side: &Side) {
        let a0 = side.a0;
        let a1 = side.a1;
        let e = side.p.edge;
        let c = self.grid.curb;
        let fwd = side.yaw();
        let l = a1 - a0;
        for _ in 0..((l / 12.0) as usize) {
            let big = rng.random_bool(0.5);
            let parts = (self.models.tree)(rng, &mut self.surfaces, big);
            self.place(&parts, side.at(rng.random_range(a0..a1), e + rng.random_range(2.0..20.0)), c, 0.0);
        }
        for _ in 0..((l / 15.0) as usize) {
            let parts = (self.models.clutter)(rng, &mut self.surfaces);
            self.place(&parts, side.at(rng.random_range(a0..a1), e + rng.random_range(1.0..15.0)), c, fwd);
        }
        for _ in 0..poisson(rng, l / 25.0) {
            let inst = self.instance();
            let parts = (self.models.person)(rng, &mut self.surfaces, Sem::Person, inst);
            self.place(
                &parts,
                side.at(rng.random_range(a0..a1), e + rng.random_range(1.0..15.0)),
                c,
                rng.random_range(0.0..std::f32::consts::TAU),
            );
        }
        // A bicycle rack: a row of bicycles, each its own instance.
        if rng.random_bool(0.25) {
            let a = rng.random_range(a0..(a1 - 8.0).max(a0 + 0.1));
            for k in 0..rng.random_range(2..7) {
                let inst = self.instance();
                let parts = (self.models.bicycle)(rng, &mut self.surfaces, Sem::Bicycle, inst);
                self.place(&parts, side.at(a + k as f64 * 0.8, e + 1.5), c, side.yaw_to_street());
            }
        }
        if rng.random_bool(0.3) {
            let parts = (self.models.shelter)(rng, &mut self.surfaces);
            self.place(&parts, side.at(rng.random_range(a0..a1), e + 5.0), c, side.yaw_into_block());
        }
    }

    /// Moving agents keyed to the route: each meets the ego at a random point of the drive.
    fn spawn_traffic(&mut self, rng: &mut ChaCha8Rng, duration_s: f64) {
        let style = self.style.clone();
        let route_len = self.route.s.last().copied().unwrap_or(0.0);
        // The drive actually used by the sequence (plus a margin for agents met just after it).
        let s_end = self.route.s_at_time(duration_s + 5.0);
        let n = |rate: f64, rng: &mut ChaCha8Rng| poisson(rng, rate * (s_end + 40.0) / 100.0);
        // A floor on riders, so that the rarest classes occur in every sequence (and so in every validation
        // split) instead of only in long drives.
        let riders = style.min_riders_per_drive;
        let kinds = [
            (n(style.oncoming_vehicles_per_100m, rng), 0u8),
            (n(style.walkers_per_100m, rng), 1),
            (n(style.cyclists_per_100m, rng).max(riders), 2),
            (n(style.motorcyclists_per_100m, rng).max(riders), 3),
        ];
        for (count, kind) in kinds {
            for _ in 0..count {
                let s_meet = rng.random_range(0.0..s_end + 40.0).min(route_len - 1.0);
                self.spawn_agent(rng, kind, s_meet);
            }
        }
        // Construction zones: barriers and cones along the curb, a parked construction vehicle and trailer.
        for _ in 0..n(style.construction_per_100m, rng) {
            let s = rng.random_range(0.0..s_end + 40.0).min(route_len - 1.0);
            let (p, yaw, side_d) = self.route_frame(s);
            let (c, sn) = (yaw.cos(), yaw.sin());
            let right = [sn, -c];
            for k in 0..6 {
                let q = [p[0] + c * k as f64 * 2.2 + right[0] * side_d, p[1] + sn * k as f64 * 2.2 + right[1] * side_d];
                let parts = if k % 2 == 0 {
                    (self.models.barrier)(rng, &mut self.surfaces, 2.0)
                } else {
                    (self.models.cone)(rng, &mut self.surfaces)
                };
                self.object_instance(&parts);
                self.place(&parts, q, 0.0, yaw as f32);
            }
            let q = [p[0] + c * 18.0 + right[0] * (side_d + 1.5), p[1] + sn * 18.0 + right[1] * (side_d + 1.5)];
            let inst = self.instance();
            let parts = if rng.random_bool(0.5) {
                (self.models.construction_vehicle)(rng, &mut self.surfaces, Sem::ConstructionVehicle, inst)
            } else {
                (self.models.trailer)(rng, &mut self.surfaces, Sem::Trailer, inst)
            };
            self.place(&parts, q, 0.0, yaw as f32);
        }
    }

    /// At least `n` distinct objects of each class in `sems` along the drive, spread evenly over its length:
    /// two-wheelers parked on a sidewalk, people standing there or walking, riders and vehicles meeting the
    /// ego in traffic, trailers and construction vehicles at construction sites, rows of barriers and cones at
    /// the road edge, pairs of traffic signs.
    fn floor_things(&mut self, rng: &mut ChaCha8Rng, floor: &Floor, duration_s: f64) {
        let (n, sems) = (floor.n, &floor.sems);
        let route_len = self.route.s.last().copied().unwrap_or(0.0);
        let s_end = self.route.s_at_time(duration_s);
        // The crossings the drive reaches (or nearly: one just ahead is in sight at its end), where the editions
        // that park large vehicles off the route put them.
        let mut crossings: Vec<Crossing> = if self.edition >= OFF_ROUTE_FLOOR_EDITION {
            self.crossings().into_iter().filter(|x| x.s <= s_end + 20.0).collect()
        } else {
            Vec::new()
        };
        for (ci, &sem) in sems.iter().enumerate() {
            // Signs and cones, the smallest, get twice the slots: each returns a few dozen points per scan at
            // most, so `n` of them fall short of the points the other classes reach.
            // From edition 6 two-wheelers too: parked at the curb, the floor's vehicles hide the ones on the
            // sidewalk, and the nuScenes-like drive's motorcycles fell to 48,246 points, short of the bar.
            let small = matches!(sem, Sem::TrafficSign | Sem::TrafficCone)
                || (self.edition >= PARKED_FLOOR_EDITION && matches!(sem, Sem::Bicycle | Sem::Motorcycle));
            let slots = if small { 2 * n } else { n };
            for k in 0..slots {
                // Evenly spread, each class shifted so that classes do not stack at one spot.
                let u = (k as f64 + (ci as f64 + rng.random_range(0.0..1.0)) / sems.len() as f64) / slots as f64;
                let s = (u * s_end).min(route_len - 1.0);
                self.floor_thing(rng, sem, s, k, &mut crossings);
            }
        }
    }

    /// The grid nodes the route crosses, in the order it meets them, with the arms of each that the route
    /// never drives (a random walk on a grid comes back: an arm it leaves alone at one crossing it may take
    /// later, and a vehicle parked there would be passed at the curb after all).
    fn crossings(&self) -> Vec<Crossing> {
        let nodes = &self.route.nodes;
        // A street segment between neighbouring nodes, named by its lower node and its axis.
        let segment = |ij: [i32; 2], dir: usize| {
            let d = route::DIRS[dir];
            let other = [ij[0] + d[0] as i32, ij[1] + d[1] as i32];
            (ij.min(other), dir % 2)
        };
        let driven: std::collections::BTreeSet<([i32; 2], usize)> =
            nodes.iter().map(|&(ij, dir)| segment(ij, dir)).collect();
        let mut out = Vec::new();
        let mut from = 0usize;
        for &(ij, _) in nodes {
            let c = route::Grid::node(&self.grid, ij);
            // The route sample nearest the node, searched from the previous node's on (the route may pass a
            // node twice): its rounded turns pass within a lane or two of the centre.
            let d2 = |q: [f64; 2]| (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2);
            let Some(first) = (from..self.route.xy.len()).find(|&i| d2(self.route.xy[i]) < 12.0 * 12.0) else { break };
            let mut best = first;
            while best + 1 < self.route.xy.len() && d2(self.route.xy[best + 1]) <= d2(self.route.xy[best]) {
                best += 1;
            }
            from = best + 1;
            let arms: Vec<usize> = (0..4).filter(|&a| !driven.contains(&segment(ij, a))).collect();
            if !arms.is_empty() {
                out.push(Crossing { s: self.route.s[best], ij, arms, used: 0 });
            }
        }
        out
    }

    /// A large vehicle parked on a side street, a few tens of metres down an arm of the crossing nearest `s`
    /// that the route does not take: seen through the crossing for a few seconds and from a distance, as
    /// the real drives see most trucks and buses, rather than passed at the curb for a whole block.
    fn park_off_route(&mut self, rng: &mut ChaCha8Rng, sem: Sem, s: f64, crossings: &mut [Crossing]) -> bool {
        let Some(x) = crossings.iter_mut().min_by(|a, b| (a.s - s).abs().total_cmp(&(b.s - s).abs())) else {
            return false;
        };
        // Slots fill arm by arm, side by side, then further down: no two vehicles share one.
        let q = x.used as usize;
        x.used += 1;
        let arm = x.arms[q % x.arms.len()];
        let side = if (q / x.arms.len()).is_multiple_of(2) { 1.0 } else { -1.0 };
        let depth = (q / (2 * x.arms.len())) as f64;
        let (i, j) = (x.ij[0] as usize, x.ij[1] as usize);
        // The arm runs along x on street line y = ys[j] (cross-section py[j]), the street it leaves along y.
        let (arm_p, across) =
            if arm % 2 == 0 { (self.grid.py[j], self.grid.px[i]) } else { (self.grid.px[i], self.grid.py[j]) };
        let d = route::DIRS[arm];
        let right = [d[1], -d[0]];
        let centre = route::Grid::node(&self.grid, x.ij);
        // Beyond the crossing's edge (the street across ends at its block edge), then a vehicle length and a
        // gap further per slot.
        let along = across.edge + SIDE_STREET_M + 14.0 * depth + rng.random_range(0.0..6.0);
        let curb = self.grid.curb;
        let (lat, z) = if arm_p.park > 0.0 { (arm_p.hw + arm_p.park / 2.0, 0.0) } else { (arm_p.hw + 1.25, curb) };
        let xy = [centre[0] + d[0] * along + right[0] * side * lat, centre[1] + d[1] * along + right[1] * side * lat];
        let yaw = d[1].atan2(d[0]) + if side < 0.0 { std::f64::consts::PI } else { 0.0 };
        let inst = self.instance();
        let models = self.models;
        let model = match sem {
            Sem::Truck => models.truck,
            Sem::Bus => models.bus,
            _ => models.van,
        };
        let parts = model(rng, &mut self.surfaces, sem, inst);
        self.place(&parts, xy, z, yaw as f32);
        true
    }

    fn floor_thing(&mut self, rng: &mut ChaCha8Rng, sem: Sem, s: f64, k: u32, crossings: &mut [Crossing]) {
        if self.edition >= OFF_ROUTE_FLOOR_EDITION {
            // Every truck, bus and van parks: one that drives meets the ego in the next lane and returns
            // several times the points of one parked down a side street, so the few that edition 6 drives (at
            // SemanticKITTI's moving shares of points) held 43% of the other-vehicle points here, against
            // the real 8.7%. Moving ones come from the style's traffic, as in training. Trailers and
            // construction vehicles stay at their construction sites by the route: down a side street the
            // nuScenes-like key frames see them in a few hundred points each, short of the floor's points
            // (11,985 over 23 trailers with them 10 m round the corner).
            if matches!(sem, Sem::Truck | Sem::Bus | Sem::OtherVehicle) && self.park_off_route(rng, sem, s, crossings) {
                return;
            }
            // Without a crossing in sight, as edition 6 does, below.
        }
        let (p, yaw, profile, ego_right) = self.route_street(s);
        let (c, sn) = (yaw.cos(), yaw.sin());
        let right = [sn, -c];
        // A point `d` metres right of the street's centre line (negative: left), `ahead` metres along the route.
        let at = |ahead: f64, d: f64| {
            let lat = d - ego_right;
            [p[0] + c * ahead + right[0] * lat, p[1] + sn * ahead + right[1] * lat]
        };
        let walk = (profile.hw + profile.park + profile.edge) / 2.0;
        let curb = self.grid.curb;
        let models = self.models;
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let face = yaw as f32 + if side < 0.0 { std::f32::consts::PI } else { 0.0 };
        match sem {
            Sem::Bicycle | Sem::Motorcycle => {
                let inst = self.instance();
                let model = if sem == Sem::Bicycle { models.bicycle } else { models.motorcycle };
                let parts = model(rng, &mut self.surfaces, sem, inst);
                self.place(&parts, at(0.0, side * walk), curb, face);
            }
            Sem::Person if k.is_multiple_of(2) => {
                let inst = self.instance();
                let parts = (models.person)(rng, &mut self.surfaces, sem, inst);
                self.place(&parts, at(0.0, side * walk), curb, rng.random_range(0.0..std::f32::consts::TAU));
            }
            Sem::Person => self.spawn_agent(rng, 1, s),
            Sem::Bicyclist => self.spawn_agent(rng, 2, s),
            Sem::Motorcyclist => self.spawn_agent(rng, 3, s),
            Sem::Car | Sem::Truck | Sem::Bus | Sem::OtherVehicle
                if self.edition >= PARKED_FLOOR_EDITION && !rng.random_bool(moving_share(sem)) =>
            {
                // Parked at the curb: in the parking strip where the street has one, else up on the sidewalk
                // (as German residential streets allow), on either side.
                let inst = self.instance();
                let model = match sem {
                    Sem::Car => models.car,
                    Sem::Truck => models.truck,
                    Sem::Bus => models.bus,
                    _ => models.van,
                };
                let parts = model(rng, &mut self.surfaces, sem, inst);
                let (d, z) =
                    if profile.park > 0.0 { (profile.hw + profile.park / 2.0, 0.0) } else { (profile.hw + 1.25, curb) };
                self.place(&parts, at(0.0, side * d), z, face);
            }
            Sem::Truck => self.spawn_agent(rng, 4, s),
            Sem::Bus => self.spawn_agent(rng, 5, s),
            Sem::OtherVehicle => self.spawn_agent(rng, 6, s),
            Sem::Car => self.spawn_agent(rng, 7, s),
            Sem::Trailer | Sem::ConstructionVehicle => {
                // Parked at a construction site beyond the right road edge.
                let inst = self.instance();
                let model = if sem == Sem::Trailer { models.trailer } else { models.construction_vehicle };
                let parts = model(rng, &mut self.surfaces, sem, inst);
                self.place(&parts, at(0.0, profile.hw + 1.4), 0.0, yaw as f32);
            }
            Sem::Barrier | Sem::TrafficCone => {
                // A row closing the right road edge, as construction zones have them: each piece its own object.
                let (pieces, gap) = if sem == Sem::Barrier { (3, 2.1) } else { (8, 1.5) };
                for j in 0..pieces {
                    let parts = if sem == Sem::Barrier {
                        (models.barrier)(rng, &mut self.surfaces, 2.0)
                    } else {
                        (models.cone)(rng, &mut self.surfaces)
                    };
                    let inst = self.instance();
                    self.set_instance(&parts, inst);
                    self.place(&parts, at(j as f64 * gap, profile.hw - 0.4), 0.0, yaw as f32);
                }
            }
            Sem::TrafficSign => {
                // A pair, one on each side facing its traffic: a sign is above the beams once near and small
                // once far, so it takes many to reach a class's points.
                for (d, face) in [(1.0, yaw + std::f64::consts::PI), (-1.0, yaw)] {
                    let parts = (models.sign)(rng, &mut self.surfaces);
                    self.place(&parts, at(0.0, d * (profile.hw + profile.park + 0.3)), curb, face as f32);
                }
            }
            // Other stuff classes reach their points without a floor.
            _ => {}
        }
    }

    /// In the current edition, a barrier or cone is an object of its own (nuScenes annotates them as such);
    /// the legacy edition left them without instance ids.
    fn object_instance(&mut self, parts: &[Part]) {
        if self.edition != super::LEGACY_EDITION {
            let inst = self.instance();
            self.set_instance(parts, inst);
        }
    }

    /// Gives every surface of `parts` the instance id `inst` (models of classes that are stuff in one label
    /// space and objects in another create their surfaces without one).
    fn set_instance(&mut self, parts: &[Part], inst: u32) {
        for q in parts {
            self.surfaces.list[q.surf as usize].instance = inst;
        }
    }

    /// Route point at arc length `s`, its heading, the cross-section of the street the ego is on, and how far
    /// right of that street's centre line the ego drives.
    fn route_street(&self, s: f64) -> ([f64; 2], f64, CrossSection, f64) {
        let k = self.route.s.partition_point(|&v| v < s).min(self.route.xy.len() - 2);
        let (a, b) = (self.route.xy[k], self.route.xy[k + 1]);
        let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
        let (ci, cj) = self.grid.cell_of(a[0], a[1]);
        // The street the ego is on: driving along x uses a line y = const.
        let along_x = (b[0] - a[0]).abs() > (b[1] - a[1]).abs();
        let (line, p) = if along_x {
            let j = if (a[1] - self.grid.ys[cj]).abs() < (a[1] - self.grid.ys[cj + 1]).abs() { cj } else { cj + 1 };
            (self.grid.ys[j], self.grid.py[j])
        } else {
            let i = if (a[0] - self.grid.xs[ci]).abs() < (a[0] - self.grid.xs[ci + 1]).abs() { ci } else { ci + 1 };
            (self.grid.xs[i], self.grid.px[i])
        };
        let lateral = if along_x { a[1] - line } else { a[0] - line };
        let right_sign = if along_x { -(b[0] - a[0]).signum() } else { (b[1] - a[1]).signum() };
        (a, yaw, p, lateral * right_sign)
    }

    /// Route point at arc length `s`, its heading, and the distance from it to the right curb.
    fn route_frame(&self, s: f64) -> ([f64; 2], f64, f64) {
        let (a, yaw, p, ego_right) = self.route_street(s);
        // Distance from the ego lane to the right road edge.
        (a, yaw, (p.hw - ego_right).max(1.0))
    }

    /// Rare things met in the first seconds of every drive: a parked bicycle and motorcycle and a standing
    /// person on the right sidewalk, an oncoming cyclist, motorcyclist, truck and bus, and (where the style has
    /// them) a construction zone.
    fn showcase_things(&mut self, rng: &mut ChaCha8Rng) {
        let (p, yaw, to_curb) = self.route_frame(12.0);
        let (c, sn) = (yaw.cos(), yaw.sin());
        let right = [sn, -c];
        let walk = to_curb + 2.2 + 1.2;
        let at = |ahead: f64, lat: f64| [p[0] + c * ahead + right[0] * lat, p[1] + sn * ahead + right[1] * lat];
        let curb = self.grid.curb;
        let inst = self.instance();
        let parts = (self.models.bicycle)(rng, &mut self.surfaces, Sem::Bicycle, inst);
        self.place(&parts, at(0.0, walk), curb, yaw as f32);
        let parts = (self.models.sign)(rng, &mut self.surfaces);
        self.place(&parts, at(0.6, walk + 0.4), curb, (yaw + std::f64::consts::PI) as f32);
        let inst = self.instance();
        let parts = (self.models.motorcycle)(rng, &mut self.surfaces, Sem::Motorcycle, inst);
        self.place(&parts, at(6.0, walk), curb, yaw as f32);
        let inst = self.instance();
        let parts = (self.models.person)(rng, &mut self.surfaces, Sem::Person, inst);
        self.place(&parts, at(10.0, walk), curb, 0.0);
        let inst = self.instance();
        let parts = (self.models.van)(rng, &mut self.surfaces, Sem::OtherVehicle, inst);
        self.place(&parts, at(-14.0, to_curb + 1.1), 0.0, yaw as f32);
        for (kind, s) in [(2u8, 6.0), (3, 10.0), (4, 16.0), (5, 40.0)] {
            self.spawn_agent(rng, kind, s);
        }
        if self.style.construction_per_100m > 0.0 {
            let parts = (self.models.barrier)(rng, &mut self.surfaces, 2.0);
            self.object_instance(&parts);
            self.place(&parts, at(14.0, to_curb + 0.3), 0.0, yaw as f32);
            let parts = (self.models.cone)(rng, &mut self.surfaces);
            self.object_instance(&parts);
            self.place(&parts, at(17.0, to_curb + 0.3), 0.0, yaw as f32);
            let inst = self.instance();
            let parts = (self.models.construction_vehicle)(rng, &mut self.surfaces, Sem::ConstructionVehicle, inst);
            self.place(&parts, at(24.0, to_curb + 1.2), 0.0, yaw as f32);
            let inst = self.instance();
            let parts = (self.models.trailer)(rng, &mut self.surfaces, Sem::Trailer, inst);
            self.place(&parts, at(-8.0, to_curb + 1.2), 0.0, yaw as f32);
        }
    }

    fn spawn_agent(&mut self, rng: &mut ChaCha8Rng, kind: u8, s_meet: f64) {
        let (p, yaw, to_curb) = self.route_frame(s_meet);
        let t_meet = self.route.time_at_s(s_meet);
        let (c, sn) = (yaw.cos(), yaw.sin());
        let right = [sn, -c];
        let style = self.style.clone();
        let inst = self.instance();
        // (lateral offset to the right of the ego lane, heading sign, speed, parts, z offset)
        let (lat, sign, speed, parts, z_off) = match kind {
            0 => {
                // Oncoming traffic in the lane to the left.
                let u: f64 = rng.random();
                let trucks = style.moving_truck_share.unwrap_or(style.truck_share);
                let buses = style.moving_other_vehicle_share.unwrap_or(style.other_vehicle_share);
                let (parts, sem_speed) = if u < trucks {
                    ((self.models.truck)(rng, &mut self.surfaces, Sem::Truck, inst), 9.0)
                } else if u < trucks + buses {
                    ((self.models.bus)(rng, &mut self.surfaces, Sem::Bus, inst), 8.0)
                } else {
                    ((self.models.car)(rng, &mut self.surfaces, Sem::Car, inst), 11.0)
                };
                (-3.5, -1.0, sem_speed * rng.random_range(0.7..1.3), parts, 0.0)
            }
            1 => {
                let parts = (self.models.person)(rng, &mut self.surfaces, Sem::Person, inst);
                let walk_side = if rng.random_bool(0.5) { to_curb + 1.5 } else { -(to_curb + 7.5) };
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                (walk_side, sign, rng.random_range(1.0..1.6), parts, self.grid.curb)
            }
            2 => {
                let parts = (self.models.rider)(rng, &mut self.surfaces, Sem::Bicyclist, inst, false);
                let oncoming = rng.random_bool(0.5);
                let lat = if oncoming { -(to_curb + 3.0) } else { to_curb - 0.9 };
                (lat, if oncoming { -1.0 } else { 1.0 }, rng.random_range(3.5..6.5), parts, 0.0)
            }
            3 => {
                let parts = (self.models.rider)(rng, &mut self.surfaces, Sem::Motorcyclist, inst, true);
                (-3.5, -1.0, rng.random_range(8.0..14.0), parts, 0.0)
            }
            4 => (
                -3.5,
                -1.0,
                rng.random_range(6.0..10.0),
                (self.models.truck)(rng, &mut self.surfaces, Sem::Truck, inst),
                0.0,
            ),
            6 => (
                -3.5,
                -1.0,
                rng.random_range(7.0..12.0),
                (self.models.van)(rng, &mut self.surfaces, Sem::OtherVehicle, inst),
                0.0,
            ),
            7 => (
                -3.5,
                -1.0,
                rng.random_range(8.0..14.0),
                (self.models.car)(rng, &mut self.surfaces, Sem::Car, inst),
                0.0,
            ),
            _ => (
                -3.5,
                -1.0,
                rng.random_range(6.0..10.0),
                (self.models.bus)(rng, &mut self.surfaces, Sem::Bus, inst),
                0.0,
            ),
        };
        self.surfaces.set_moving(&parts);
        let p0 = [p[0] + right[0] * lat, p[1] + right[1] * lat];
        self.agents.push(Agent { parts, p0, t0: t_meet, dir: [c * sign, sn * sign], speed, z_offset: z_off });
    }

    /// Primitives of the moving agents at time `t`, skipping any within `clear_m` of the sensor.
    pub fn agents_at(&self, t: f64, sensor: [f64; 2], clear_m: f64) -> Vec<Prim> {
        let mut out = Vec::new();
        for a in &self.agents {
            let dt = t - a.t0;
            let x = a.p0[0] + a.dir[0] * a.speed * dt;
            let y = a.p0[1] + a.dir[1] * a.speed * dt;
            let (dx, dy) = (x - sensor[0], y - sensor[1]);
            let d2 = dx * dx + dy * dy;
            if d2 < clear_m * clear_m || d2 > 160.0 * 160.0 {
                continue;
            }
            let z = (self.grid.h0(x, y) + a.z_offset) as f32;
            let yaw = a.dir[1].atan2(a.dir[0]) as f32;
            Place { x: x as f32, y: y as f32, z, yaw }.apply(&a.parts, &mut out);
        }
        out
    }
}

/// The first edition whose validation floor parks most of its vehicles, as SemanticKITTI's are (earlier
/// editions drive every floor vehicle, so their validation drive is mostly moving trucks and buses).
const PARKED_FLOOR_EDITION: u32 = 6;

/// The first edition whose validation floor parks its trucks, buses and vans down side streets instead of
/// along the route (edition 6 parks them at the route's curb, where each
/// returns as many points as a vehicle the ego follows for a block: its 26 trucks and 54 other-vehicles were
/// 3.8% and 7.9% of the scored validation points, against SemanticKITTI's 0.22% and 0.18%).
pub const OFF_ROUTE_FLOOR_EDITION: u32 = 7;

/// How far beyond a crossing's edge (m) the validation floor parks its first large vehicle down a side street
/// (from edition 7). The ego sees down a side street from the crossing, where it brakes and at times stops,
/// so a truck parked just round the corner returns many points: 9 m on (and on arms the route drove later),
/// the SemanticKITTI-like drive's 26 trucks and 54 other-vehicles were 1.9% and 2.6% of its points; 30 m on,
/// and on arms it never drives, 0.17% and 0.70% (SemanticKITTI: 0.22% and 0.18%), each class still above the
/// floor's points.
const SIDE_STREET_M: f64 = 30.0;

/// A crossing of the route: where the ego meets it, the node, the arms it leaves alone, and how many floor
/// vehicles are parked down them so far.
struct Crossing {
    s: f64,
    ij: [i32; 2],
    arms: Vec<usize>,
    used: u32,
}

/// SemanticKITTI's share of a vehicle class's points on moving objects (`semantic-kitti.yaml`'s moving-car,
/// moving-truck and moving-other-vehicle content over the class's; paper/semantickitti-facts.toml): the
/// chance that a floor vehicle drives rather than parks. Buses are other-vehicle there.
fn moving_share(sem: Sem) -> f64 {
    match sem {
        Sem::Car => 0.042,
        Sem::Truck => 0.047,
        _ => 0.087,
    }
}

/// A Poisson count of objects with mean `lambda`.
fn poisson<R: Rng>(rng: &mut R, lambda: f64) -> usize {
    match rand_distr::Poisson::new(lambda) {
        Ok(d) => rng.sample(d) as usize,
        Err(_) => 0, // lambda <= 0: nothing here
    }
}

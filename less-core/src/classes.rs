//! Label spaces: the 19 SemanticKITTI training classes and the 16 nuScenes lidarseg classes, their palettes,
//! and the maps from the raw ids stored in `.label` files to training ids (0 = ignored).
//!
//! SemanticKITTI facts come from the official `semantic-kitti.yaml` (as transcribed in
//! `paper/semantickitti-facts.toml`); the nuScenes map is the official lidarseg 32 -> 16 class map.

use serde::{Deserialize, Serialize};

/// Which label vocabulary a dataset's `.label` files speak and which training classes they map to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabelSpace {
    /// Raw SemanticKITTI ids (10 car, 40 road, 252 moving-car, ...) mapped to 19 classes.
    SemanticKitti,
    /// Raw nuScenes lidarseg ids (17 vehicle.car, 24 flat.driveable_surface, ...) mapped to 16 classes.
    Nuscenes,
}

/// Training id 0 is "ignore" in both label spaces; real classes are 1..=num_classes.
pub const IGNORE: u8 = 0;

pub const KITTI_CLASSES: [&str; 19] = [
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

pub const NUSC_CLASSES: [&str; 16] = [
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction-vehicle",
    "motorcycle",
    "pedestrian",
    "traffic-cone",
    "trailer",
    "truck",
    "drivable-surface",
    "other-flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
];

// Official palette (semantic-kitti.yaml color_map, BGR converted to RGB), per training class.
const KITTI_RGB: [[u8; 3]; 19] = [
    [100, 150, 245],
    [100, 230, 245],
    [30, 60, 150],
    [80, 30, 180],
    [0, 0, 255],
    [255, 30, 30],
    [255, 40, 200],
    [150, 30, 90],
    [255, 0, 255],
    [255, 150, 255],
    [75, 0, 75],
    [175, 0, 75],
    [255, 200, 0],
    [255, 120, 50],
    [0, 175, 0],
    [135, 60, 0],
    [150, 240, 80],
    [255, 240, 150],
    [255, 0, 0],
];

// The nuScenes devkit's lidarseg colours for the 16 classes.
const NUSC_RGB: [[u8; 3]; 16] = [
    [112, 128, 144],
    [220, 20, 60],
    [255, 127, 80],
    [255, 158, 0],
    [233, 150, 70],
    [255, 61, 99],
    [0, 0, 230],
    [47, 79, 79],
    [255, 140, 0],
    [255, 99, 71],
    [0, 207, 191],
    [175, 0, 75],
    [75, 0, 75],
    [112, 180, 60],
    [222, 184, 135],
    [0, 175, 0],
];

/// SemanticKITTI learning_map: raw id -> training id; every id not listed maps to 0.
const KITTI_LEARNING_MAP: [(u16, u8); 34] = [
    (0, 0),
    (1, 0),
    (10, 1),
    (11, 2),
    (13, 5),
    (15, 3),
    (16, 5),
    (18, 4),
    (20, 5),
    (30, 6),
    (31, 7),
    (32, 8),
    (40, 9),
    (44, 10),
    (48, 11),
    (49, 12),
    (50, 13),
    (51, 14),
    (52, 0),
    (60, 9),
    (70, 15),
    (71, 16),
    (72, 17),
    (80, 18),
    (81, 19),
    (99, 0),
    (252, 1),
    (253, 7),
    (254, 6),
    (255, 8),
    (256, 5),
    (257, 5),
    (258, 4),
    (259, 5),
];

/// SemanticKITTI raw label names (the `labels` of the development kit's semantic-kitti.yaml), in the order of
/// [`KITTI_LEARNING_MAP`].
const KITTI_RAW_NAMES: [&str; 34] = [
    "unlabeled",
    "outlier",
    "car",
    "bicycle",
    "bus",
    "motorcycle",
    "on-rails",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "other-structure",
    "lane-marking",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
    "other-object",
    "moving-car",
    "moving-bicyclist",
    "moving-person",
    "moving-motorcyclist",
    "moving-on-rails",
    "moving-bus",
    "moving-truck",
    "moving-other-vehicle",
];

/// SemanticKITTI learning_map_inv: training id -> the raw id written in submissions.
const KITTI_LEARNING_MAP_INV: [u16; 20] =
    [0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81];

/// nuScenes lidarseg raw ids 0..=31 -> 16 training classes (0 = ignore).
const NUSC_LEARNING_MAP: [u8; 32] =
    [0, 0, 7, 7, 7, 0, 7, 0, 0, 1, 0, 0, 8, 0, 2, 3, 3, 4, 5, 0, 0, 6, 9, 10, 11, 12, 13, 14, 15, 0, 16, 0];

/// nuScenes-lidarseg fine category names in the order of their `index` in the lidarseg `category.json`: the
/// raw ids of [`LabelSpace::Nuscenes`]. The devkit's annotator instructions number the stuff classes
/// differently (sidewalk 25, ...); `category.json` is what the label files use, and a reader of real data maps
/// by name ([`LabelSpace::raw_id`]) so that a file with its own numbering still lands on these ids.
const NUSC_RAW_NAMES: [&str; 32] = [
    "noise",
    "animal",
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.construction_worker",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.stroller",
    "human.pedestrian.wheelchair",
    "movable_object.barrier",
    "movable_object.debris",
    "movable_object.pushable_pullable",
    "movable_object.trafficcone",
    "static_object.bicycle_rack",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.car",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.motorcycle",
    "vehicle.trailer",
    "vehicle.truck",
    "flat.driveable_surface",
    "flat.other",
    "flat.sidewalk",
    "flat.terrain",
    "static.manmade",
    "static.other",
    "static.vegetation",
    "vehicle.ego",
];

/// A representative raw id per nuScenes training class (for writing predictions).
const NUSC_LEARNING_MAP_INV: [u16; 17] = [0, 9, 14, 16, 17, 18, 21, 2, 12, 22, 23, 24, 25, 26, 27, 28, 30];

impl LabelSpace {
    /// Every label space, in declaration order.
    pub const ALL: [LabelSpace; 2] = [LabelSpace::SemanticKitti, LabelSpace::Nuscenes];

    /// The label space with `n` real classes: the two spaces differ in size (19 and 16), so a classifier's or a
    /// confusion matrix's width names its space.
    pub fn with_classes(n: usize) -> Option<LabelSpace> {
        LabelSpace::ALL.into_iter().find(|s| s.num_classes() == n)
    }

    /// Number of real classes (ignore excluded).
    pub fn num_classes(self) -> usize {
        self.class_names().len()
    }

    pub fn class_names(self) -> &'static [&'static str] {
        match self {
            LabelSpace::SemanticKitti => &KITTI_CLASSES,
            LabelSpace::Nuscenes => &NUSC_CLASSES,
        }
    }

    /// Whether training id `id` is a thing class, whose points the dataset groups into object instances
    /// (SemanticKITTI: car to motorcyclist; nuScenes: barrier to truck, its detection classes).
    pub fn is_thing(self, id: u8) -> bool {
        let things = match self {
            LabelSpace::SemanticKitti => 8,
            LabelSpace::Nuscenes => 10,
        };
        (1..=things).contains(&id)
    }

    /// The dataset's own name of raw label id `raw` (SemanticKITTI's `moving-car`, nuScenes' `vehicle.car`);
    /// `None` for ids outside the learning map.
    pub fn raw_name(self, raw: u16) -> Option<&'static str> {
        match self {
            LabelSpace::SemanticKitti => {
                KITTI_LEARNING_MAP.iter().position(|&(r, _)| r == raw).map(|i| KITTI_RAW_NAMES[i])
            }
            LabelSpace::Nuscenes => NUSC_RAW_NAMES.get(raw as usize).copied(),
        }
    }

    /// The raw id of the dataset's label named `name` (the inverse of [`LabelSpace::raw_name`]).
    pub fn raw_id(self, name: &str) -> Option<u16> {
        match self {
            LabelSpace::SemanticKitti => {
                KITTI_RAW_NAMES.iter().position(|&n| n == name).map(|i| KITTI_LEARNING_MAP[i].0)
            }
            LabelSpace::Nuscenes => NUSC_RAW_NAMES.iter().position(|&n| n == name).map(|i| i as u16),
        }
    }

    /// Whether raw id `raw` marks a moving object: SemanticKITTI's `moving-*` ids (252-259), which its
    /// learning map folds into the classes of the parked ones. nuScenes keeps motion in attributes, not in its
    /// raw ids: `false` for all.
    pub fn is_moving_raw(self, raw: u16) -> bool {
        match self {
            LabelSpace::SemanticKitti => (252..=259).contains(&raw),
            LabelSpace::Nuscenes => false,
        }
    }

    /// Name of training id `id` (1-based), "ignore" for 0.
    pub fn class_name(self, id: u8) -> &'static str {
        if id == IGNORE {
            "ignore"
        } else {
            self.class_names()[id as usize - 1]
        }
    }

    /// Training id of a class name, if the space has it.
    pub fn class_id(self, name: &str) -> Option<u8> {
        self.class_names().iter().position(|n| *n == name).map(|i| i as u8 + 1)
    }

    /// RGB colour of training id `id`; black for ignore.
    pub fn rgb(self, id: u8) -> [u8; 3] {
        if id == IGNORE {
            return [0, 0, 0];
        }
        match self {
            LabelSpace::SemanticKitti => KITTI_RGB[id as usize - 1],
            LabelSpace::Nuscenes => NUSC_RGB[id as usize - 1],
        }
    }

    /// Training id of a raw semantic id (the low 16 bits of a label word).
    pub fn learning_map(self, raw: u16) -> u8 {
        match self {
            LabelSpace::SemanticKitti => KITTI_LEARNING_MAP.iter().find(|(r, _)| *r == raw).map_or(IGNORE, |(_, t)| *t),
            LabelSpace::Nuscenes => NUSC_LEARNING_MAP.get(raw as usize).copied().unwrap_or(IGNORE),
        }
    }

    /// Whether a raw semantic id is listed in the learning map (those that map to ignore included: the
    /// documented unlabelled, outlier and "other" classes). An id outside it is not a label of this space.
    pub fn in_learning_map(self, raw: u16) -> bool {
        match self {
            LabelSpace::SemanticKitti => KITTI_LEARNING_MAP.iter().any(|(r, _)| *r == raw),
            LabelSpace::Nuscenes => (raw as usize) < NUSC_LEARNING_MAP.len(),
        }
    }

    /// Raw id to write for training id `id` (SemanticKITTI's learning_map_inv).
    pub fn learning_map_inv(self, id: u8) -> u16 {
        match self {
            LabelSpace::SemanticKitti => KITTI_LEARNING_MAP_INV[id as usize],
            LabelSpace::Nuscenes => NUSC_LEARNING_MAP_INV[id as usize],
        }
    }

    /// A 65,536-entry lookup table raw -> training id, for mapping whole scans quickly. Filled from the map's
    /// entries rather than by a search per id, since evaluation builds one per call.
    pub fn lut(self) -> Vec<u8> {
        let mut lut = vec![IGNORE; 1 << 16];
        match self {
            LabelSpace::SemanticKitti => KITTI_LEARNING_MAP.iter().for_each(|&(r, t)| lut[r as usize] = t),
            LabelSpace::Nuscenes => lut[..NUSC_LEARNING_MAP.len()].copy_from_slice(&NUSC_LEARNING_MAP),
        }
        lut
    }

    /// A 65,536-entry table: whether each raw id is in the learning map ([`LabelSpace::in_learning_map`]).
    pub fn known_raw_ids(self) -> Vec<bool> {
        let mut known = vec![false; 1 << 16];
        match self {
            LabelSpace::SemanticKitti => KITTI_LEARNING_MAP.iter().for_each(|&(r, _)| known[r as usize] = true),
            LabelSpace::Nuscenes => known[..NUSC_LEARNING_MAP.len()].iter_mut().for_each(|k| *k = true),
        }
        known
    }
}

/// Semantic (low 16 bits) of a SemanticKITTI label word.
#[inline]
pub fn semantic(word: u32) -> u16 {
    (word & 0xFFFF) as u16
}

/// Instance id (high 16 bits) of a SemanticKITTI label word.
#[inline]
pub fn instance(word: u32) -> u16 {
    (word >> 16) as u16
}

/// Pack a raw semantic id and an instance id into a label word.
#[inline]
pub fn label_word(raw: u16, instance: u16) -> u32 {
    (raw as u32) | ((instance as u32) << 16)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_map_matches_official_yaml() {
        let s = LabelSpace::SemanticKitti;
        assert_eq!(s.learning_map(10), s.class_id("car").unwrap());
        assert_eq!(s.learning_map(252), s.class_id("car").unwrap());
        assert_eq!(
            (s.raw_name(252), s.raw_name(10), s.raw_name(259), s.raw_name(60)),
            (Some("moving-car"), Some("car"), Some("moving-other-vehicle"), Some("lane-marking"))
        );
        assert_eq!(
            (s.raw_name(2), LabelSpace::Nuscenes.raw_name(17), LabelSpace::Nuscenes.raw_name(32)),
            (None, Some("vehicle.car"), None)
        );
        assert_eq!(
            (s.raw_id("moving-car"), s.raw_id("lane-marking"), s.raw_id("vehicle.car")),
            (Some(252), Some(60), None)
        );
        assert!(s.is_moving_raw(252) && s.is_moving_raw(259) && !s.is_moving_raw(10) && !s.is_moving_raw(260));
        assert!((0..32).all(|r| !LabelSpace::Nuscenes.is_moving_raw(r)));
        assert_eq!(s.learning_map(60), s.class_id("road").unwrap()); // lane-marking is road
        assert_eq!(s.learning_map(253), s.class_id("bicyclist").unwrap());
        assert_eq!(s.learning_map(52), IGNORE); // other-structure
        assert_eq!(s.learning_map(99), IGNORE); // other-object
        assert_eq!(s.learning_map(12345), IGNORE);
        // The inverse map goes back to a raw id that maps forward to the same class.
        for id in 1..=19u8 {
            assert_eq!(s.learning_map(s.learning_map_inv(id)), id);
        }
    }

    #[test]
    fn nuscenes_map_is_consistent() {
        let s = LabelSpace::Nuscenes;
        assert_eq!(s.num_classes(), 16);
        assert_eq!(s.learning_map(17), s.class_id("car").unwrap());
        assert_eq!(s.learning_map(2), s.class_id("pedestrian").unwrap());
        assert_eq!(s.learning_map(31), IGNORE); // ego vehicle
        for id in 1..=16u8 {
            assert_eq!(s.learning_map(s.learning_map_inv(id)), id);
        }
        // The devkit's LidarsegClassMapper, fine name -> coarse class (None: ignore), keyed by name as it is.
        let devkit: [(&str, Option<&str>); 32] = [
            ("noise", None),
            ("human.pedestrian.adult", Some("pedestrian")),
            ("human.pedestrian.child", Some("pedestrian")),
            ("human.pedestrian.wheelchair", None),
            ("human.pedestrian.stroller", None),
            ("human.pedestrian.personal_mobility", None),
            ("human.pedestrian.police_officer", Some("pedestrian")),
            ("human.pedestrian.construction_worker", Some("pedestrian")),
            ("animal", None),
            ("vehicle.car", Some("car")),
            ("vehicle.motorcycle", Some("motorcycle")),
            ("vehicle.bicycle", Some("bicycle")),
            ("vehicle.bus.bendy", Some("bus")),
            ("vehicle.bus.rigid", Some("bus")),
            ("vehicle.truck", Some("truck")),
            ("vehicle.construction", Some("construction-vehicle")),
            ("vehicle.emergency.ambulance", None),
            ("vehicle.emergency.police", None),
            ("vehicle.trailer", Some("trailer")),
            ("movable_object.barrier", Some("barrier")),
            ("movable_object.trafficcone", Some("traffic-cone")),
            ("movable_object.pushable_pullable", None),
            ("movable_object.debris", None),
            ("static_object.bicycle_rack", None),
            ("flat.driveable_surface", Some("drivable-surface")),
            ("flat.sidewalk", Some("sidewalk")),
            ("flat.terrain", Some("terrain")),
            ("flat.other", Some("other-flat")),
            ("static.manmade", Some("manmade")),
            ("static.vegetation", Some("vegetation")),
            ("static.other", None),
            ("vehicle.ego", None),
        ];
        for (fine, coarse) in devkit {
            let raw = s.raw_id(fine).unwrap_or_else(|| panic!("{fine} has no raw id"));
            assert_eq!(s.raw_name(raw), Some(fine));
            assert_eq!(s.learning_map(raw), coarse.map_or(IGNORE, |c| s.class_id(c).unwrap()), "{fine}");
        }
    }

    #[test]
    fn a_class_count_names_its_label_space() {
        assert_eq!(LabelSpace::with_classes(19), Some(LabelSpace::SemanticKitti));
        assert_eq!(LabelSpace::with_classes(16), Some(LabelSpace::Nuscenes));
        assert_eq!(LabelSpace::with_classes(20), None);
    }

    #[test]
    fn tables_agree_with_the_maps() {
        for space in LabelSpace::ALL {
            let (lut, known) = (space.lut(), space.known_raw_ids());
            for r in 0..=u16::MAX {
                assert_eq!(lut[r as usize], space.learning_map(r), "{space:?} {r}");
                assert_eq!(known[r as usize], space.in_learning_map(r), "{space:?} {r}");
            }
        }
        // The documented ignore classes are in the map (mapped to ignore); 2 and 300 are not ids at all.
        let k = LabelSpace::SemanticKitti;
        assert!([0, 1, 52, 99].iter().all(|&r| k.in_learning_map(r) && k.learning_map(r) == IGNORE));
        assert!(!k.in_learning_map(2) && !k.in_learning_map(300));
        assert!(LabelSpace::Nuscenes.in_learning_map(31) && !LabelSpace::Nuscenes.in_learning_map(32));
    }

    #[test]
    fn label_word_round_trip() {
        let w = label_word(252, 17);
        assert_eq!((semantic(w), instance(w)), (252, 17));
    }
}

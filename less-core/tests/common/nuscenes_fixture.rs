//! A small nuScenes-lidarseg root in the devkit layout, written from the devkit's schema
//! (`docs/schema_nuscenes.md`) with its own pose and class arithmetic, so that it tests the reader instead of
//! repeating it.
//!
//! Three scenes, `scene-0061` (in the official `mini_train`) and `scene-0103` and `scene-0916` (the whole of
//! `mini_val`, so the devkit can evaluate that set), each of
//! [`KEY_FRAMES`] key frames 0.5 s apart with [`SWEEPS_BETWEEN`] unlabelled sweeps between neighbours. The
//! world holds a road plane, a building wall, a parked car, a pedestrian, a tree and a traffic cone; each
//! frame sees them from the pose of a car driving along x, through a LIDAR_TOP mount rotated by about -90
//! degrees (nuScenes' own calibration), so a reader that gets the quaternion order or the pose composition
//! wrong puts points metres away. `category.json` numbers its categories in an order of its own, so a reader
//! that maps label bytes by the usual numbering instead of by name miscounts classes.

#![allow(dead_code)]

use std::fs;
use std::path::Path;

use serde_json::{json, Value};

pub const VERSION: &str = "v1.0-mini";
pub const SCENES: [&str; 3] = ["scene-0061", "scene-0103", "scene-0916"];
pub const KEY_FRAMES: usize = 4;
pub const SWEEPS_BETWEEN: usize = 9;

/// (category name, coarse class in less's spelling, or None for ignore), in the canonical index order.
pub const CATEGORIES: [(&str, Option<&str>); 32] = [
    ("noise", None),
    ("animal", None),
    ("human.pedestrian.adult", Some("pedestrian")),
    ("human.pedestrian.child", Some("pedestrian")),
    ("human.pedestrian.construction_worker", Some("pedestrian")),
    ("human.pedestrian.personal_mobility", None),
    ("human.pedestrian.police_officer", Some("pedestrian")),
    ("human.pedestrian.stroller", None),
    ("human.pedestrian.wheelchair", None),
    ("movable_object.barrier", Some("barrier")),
    ("movable_object.debris", None),
    ("movable_object.pushable_pullable", None),
    ("movable_object.trafficcone", Some("traffic-cone")),
    ("static_object.bicycle_rack", None),
    ("vehicle.bicycle", Some("bicycle")),
    ("vehicle.bus.bendy", Some("bus")),
    ("vehicle.bus.rigid", Some("bus")),
    ("vehicle.car", Some("car")),
    ("vehicle.construction", Some("construction-vehicle")),
    ("vehicle.emergency.ambulance", None),
    ("vehicle.emergency.police", None),
    ("vehicle.motorcycle", Some("motorcycle")),
    ("vehicle.trailer", Some("trailer")),
    ("vehicle.truck", Some("truck")),
    ("flat.driveable_surface", Some("drivable-surface")),
    ("flat.other", Some("other-flat")),
    ("flat.sidewalk", Some("sidewalk")),
    ("flat.terrain", Some("terrain")),
    ("static.manmade", Some("manmade")),
    ("static.other", None),
    ("static.vegetation", Some("vegetation")),
    ("vehicle.ego", None),
];

/// This fixture's `index` of canonical category `c`: a permutation of 0..32 (7 is prime to 32).
pub fn index_of(c: usize) -> u8 {
    ((c * 7 + 3) % 32) as u8
}

fn category(name: &str) -> usize {
    CATEGORIES.iter().position(|(n, _)| *n == name).unwrap()
}

/// A token: 32 hex digits, like the devkit's, from a kind, a scene and a number.
pub fn token(kind: u32, scene: usize, k: usize) -> String {
    format!("{:08x}{:08x}{:016x}", kind, scene, k)
}

pub const T_SCENE: u32 = 1;
pub const T_SAMPLE: u32 = 2;
pub const T_DATA: u32 = 3;
pub const T_EGO: u32 = 4;

/// w, x, y, z quaternion -> row-major 3x3 rotation (the textbook formula).
pub fn rotation(q: [f64; 4]) -> [[f64; 3]; 3] {
    let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt();
    let [w, x, y, z] = q.map(|v| v / n);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// A rigid transform as rotation and translation.
#[derive(Clone, Copy, Debug)]
pub struct Rigid {
    pub r: [[f64; 3]; 3],
    pub t: [f64; 3],
}

impl Rigid {
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.r;
        std::array::from_fn(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + self.t[i])
    }
    pub fn apply_inverse(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.t[0], p[1] - self.t[1], p[2] - self.t[2]];
        let r = &self.r;
        std::array::from_fn(|i| r[0][i] * d[0] + r[1][i] * d[1] + r[2][i] * d[2])
    }
    /// `self` after `inner`: p -> self(inner(p)).
    pub fn compose(&self, inner: &Rigid) -> Rigid {
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = (0..3).map(|k| self.r[i][k] * inner.r[k][j]).sum();
            }
        }
        Rigid { r, t: self.apply(inner.t) }
    }
}

/// nuScenes' LIDAR_TOP mount (scene-0061's calibrated_sensor, rounded): w, x, y, z and metres.
pub const LIDAR_ROTATION: [f64; 4] = [0.7077955, -0.0064922, 0.0106462, -0.7063073];
pub const LIDAR_TRANSLATION: [f64; 3] = [0.985793, 0.0, 1.84019];

/// Microseconds of frame `f` of a scene (frames: key frames and sweeps, 20 Hz).
pub fn frame_time(scene: usize, f: usize) -> i64 {
    1_532_402_927_000_000 + scene as i64 * 10_000_000_000 + f as i64 * 50_000
}

/// The ego pose at frame `f`: driving along x at 8 m/s, turning slowly, w, x, y, z.
pub fn ego_pose(scene: usize, f: usize) -> ([f64; 3], [f64; 4]) {
    let s = f as f64 * 0.05;
    let yaw = 0.02 * s + scene as f64 * 0.3;
    ([400.0 + 8.0 * s, 1100.0 + 0.5 * s, 0.0], [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()])
}

/// Sensor -> world at frame `f`.
pub fn sensor_to_world(scene: usize, f: usize) -> Rigid {
    let (t, q) = ego_pose(scene, f);
    let ego = Rigid { r: rotation(q), t };
    ego.compose(&Rigid { r: rotation(LIDAR_ROTATION), t: LIDAR_TRANSLATION })
}

/// Frame index (key frames and sweeps counted) of key frame `k`.
pub fn key_frame(k: usize) -> usize {
    k * (SWEEPS_BETWEEN + 1)
}

pub fn frames() -> usize {
    key_frame(KEY_FRAMES - 1) + 1
}

/// The world's points of scene `scene`, each with its canonical category: what every frame sees.
pub fn world(scene: usize) -> Vec<([f64; 3], usize)> {
    let o = [400.0 + scene as f64, 1100.0, 0.0];
    let mut pts = Vec::new();
    let at = |dx: f64, dy: f64, z: f64| [o[0] + dx, o[1] + dy, z];
    // Road: a 40 x 12 m grid at z = 0.
    for i in 0..80 {
        for j in 0..24 {
            pts.push((at(-10.0 + i as f64 * 0.5, -6.0 + j as f64 * 0.5, 0.0), category("flat.driveable_surface")));
        }
    }
    // Sidewalk beside it, 15 cm up.
    for i in 0..80 {
        for j in 0..6 {
            pts.push((at(-10.0 + i as f64 * 0.5, 6.5 + j as f64 * 0.5, 0.15), category("flat.sidewalk")));
        }
    }
    // A building wall at y = +10.
    for i in 0..60 {
        for h in 0..12 {
            pts.push((at(-10.0 + i as f64 * 0.5, 10.0, 0.3 + h as f64 * 0.5), category("static.manmade")));
        }
    }
    // A parked car, 4.5 x 1.8 x 1.5 m, a shell of points.
    for i in 0..18 {
        for h in 0..6 {
            for side in [-0.9, 0.9] {
                pts.push((at(14.0 + i as f64 * 0.25, 4.0 + side, 0.25 + h as f64 * 0.25), category("vehicle.car")));
            }
        }
    }
    // A pedestrian: a column of 0.4 m x 1.7 m.
    for h in 0..17 {
        for a in 0..4 {
            let ang = a as f64 * std::f64::consts::FRAC_PI_2;
            pts.push((
                at(18.0 + 0.2 * ang.cos(), -4.0 + 0.2 * ang.sin(), 0.05 + h as f64 * 0.1),
                category("human.pedestrian.adult"),
            ));
        }
    }
    // A tree crown and a traffic cone.
    for a in 0..40 {
        let ang = a as f64 * 0.157;
        pts.push((
            at(24.0 + 1.5 * ang.cos(), 8.0 + 1.5 * ang.sin(), 3.0 + 0.3 * (a % 5) as f64),
            category("static.vegetation"),
        ));
    }
    for h in 0..6 {
        pts.push((at(10.0, -3.0, 0.1 * h as f64), category("movable_object.trafficcone")));
    }
    // Dust in the air, labelled noise (ignored), and an "other" static object.
    pts.push((at(12.0, 0.0, 2.5), category("noise")));
    pts.push((at(20.0, -8.0, 0.5), category("static.other")));
    pts
}

/// A 1 x 1 grey PNG: the map mask the devkit's loader requires to exist (it opens it only when a map is
/// drawn).
const PNG_1X1: [u8; 67] = [
    0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52, 0x00, 0x00, 0x00,
    0x01, 0x00, 0x00, 0x00, 0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x3a, 0x7e, 0x9b, 0x55, 0x00, 0x00, 0x00, 0x0a, 0x49,
    0x44, 0x41, 0x54, 0x78, 0x9c, 0x63, 0x60, 0x00, 0x00, 0x00, 0x02, 0x00, 0x01, 0x48, 0xaf, 0xa4, 0x71, 0x00, 0x00,
    0x00, 0x00, 0x49, 0x45, 0x4e, 0x44, 0xae, 0x42, 0x60, 0x82,
];

/// What the fixture wrote, for the tests to compare with.
pub struct Written {
    /// Per scene: the sample_data tokens of its key frames, then of all its LiDAR frames, in time order.
    pub key_tokens: Vec<Vec<String>>,
    pub all_tokens: Vec<Vec<String>>,
    /// Points per key frame (every frame sees the whole world).
    pub points_per_frame: usize,
    /// Points of each coarse class (less's spelling; "ignore" for the rest) over a scene's key frames.
    pub class_points: std::collections::BTreeMap<&'static str, u64>,
}

fn write_json(dir: &Path, name: &str, v: Value) {
    fs::write(dir.join(format!("{name}.json")), serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

/// Writes the fixture under `root`.
pub fn write(root: &Path) -> Written {
    let tables = root.join(VERSION);
    let (samples_dir, sweeps_dir, labels_dir) =
        (root.join("samples/LIDAR_TOP"), root.join("sweeps/LIDAR_TOP"), root.join("lidarseg").join(VERSION));
    for d in [&tables, &samples_dir, &sweeps_dir, &labels_dir, &root.join("maps")] {
        fs::create_dir_all(d).unwrap();
    }
    let (mut scene, mut sample, mut sample_data, mut ego, mut lidarseg) = (vec![], vec![], vec![], vec![], vec![]);
    let (mut key_tokens, mut all_tokens) = (vec![], vec![]);
    let mut class_points = std::collections::BTreeMap::new();
    let mut points_per_frame = 0;
    let cs_token = token(9, 0, 0);
    let log_token = token(10, 0, 0);
    for (s, name) in SCENES.iter().enumerate() {
        let world = world(s);
        points_per_frame = world.len();
        let sample_tok = |k: usize| token(T_SAMPLE, s, k);
        scene.push(json!({
            "token": token(T_SCENE, s, 0), "log_token": log_token, "nbr_samples": KEY_FRAMES,
            "first_sample_token": sample_tok(0), "last_sample_token": sample_tok(KEY_FRAMES - 1),
            "name": name, "description": "fixture",
        }));
        for k in 0..KEY_FRAMES {
            sample.push(json!({
                "token": sample_tok(k), "timestamp": frame_time(s, key_frame(k)), "scene_token": token(T_SCENE, s, 0),
                "prev": if k == 0 { String::new() } else { sample_tok(k - 1) },
                "next": if k + 1 == KEY_FRAMES { String::new() } else { sample_tok(k + 1) },
            }));
        }
        let (mut keys, mut all) = (vec![], vec![]);
        for f in 0..frames() {
            let is_key = f % (SWEEPS_BETWEEN + 1) == 0;
            let k = f / (SWEEPS_BETWEEN + 1);
            let sd = token(T_DATA, s, f);
            let (t, q) = ego_pose(s, f);
            ego.push(
                json!({"token": token(T_EGO, s, f), "timestamp": frame_time(s, f), "rotation": q, "translation": t}),
            );
            let pose = sensor_to_world(s, f);
            let mut bytes = Vec::with_capacity(world.len() * 20);
            for (i, (p, _)) in world.iter().enumerate() {
                let local = pose.apply_inverse(*p);
                let intensity = (i % 256) as f32;
                for v in [local[0] as f32, local[1] as f32, local[2] as f32, intensity, (i % 32) as f32] {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
            }
            let stem = format!("n015-2018-07-24-11-22-45+0800__LIDAR_TOP__{}.pcd.bin", frame_time(s, f));
            let filename =
                if is_key { format!("samples/LIDAR_TOP/{stem}") } else { format!("sweeps/LIDAR_TOP/{stem}") };
            fs::write(root.join(&filename), bytes).unwrap();
            // A sweep belongs to the sample after it (the devkit's convention for the frames between two).
            let owner = if is_key { k } else { (k + 1).min(KEY_FRAMES - 1) };
            sample_data.push(json!({
                "token": sd, "sample_token": sample_tok(owner), "ego_pose_token": token(T_EGO, s, f),
                "calibrated_sensor_token": cs_token, "timestamp": frame_time(s, f), "fileformat": "pcd",
                "is_key_frame": is_key, "height": 0, "width": 0, "filename": filename,
                "prev": if f == 0 { String::new() } else { token(T_DATA, s, f - 1) },
                "next": if f + 1 == frames() { String::new() } else { token(T_DATA, s, f + 1) },
            }));
            if is_key {
                let labels: Vec<u8> = world.iter().map(|(_, c)| index_of(*c)).collect();
                let file = format!("lidarseg/{VERSION}/{sd}_lidarseg.bin");
                fs::write(root.join(&file), labels).unwrap();
                // A lidarseg record's token is its sample_data's (the devkit looks labels up by it).
                lidarseg.push(json!({"token": sd, "sample_data_token": sd, "filename": file}));
                if s == 0 {
                    for (_, c) in &world {
                        *class_points.entry(CATEGORIES[*c].1.unwrap_or("ignore")).or_insert(0u64) += 1;
                    }
                }
                keys.push(sd.clone());
            }
            all.push(sd);
        }
        key_tokens.push(keys);
        all_tokens.push(all);
    }
    // A camera, with one frame per key frame, which a LiDAR reader must pass over.
    let cam_cs = token(9, 0, 1);
    for s in 0..SCENES.len() {
        for k in 0..KEY_FRAMES {
            let f = key_frame(k);
            sample_data.push(json!({
                "token": token(11, s, k), "sample_token": token(T_SAMPLE, s, k), "ego_pose_token": token(T_EGO, s, f),
                "calibrated_sensor_token": cam_cs, "timestamp": frame_time(s, f) + 10, "fileformat": "jpg",
                "is_key_frame": true, "height": 900, "width": 1600, "filename": format!("samples/CAM_FRONT/{s}-{k}.jpg"),
                "prev": "", "next": "",
            }));
        }
    }
    let categories: Vec<Value> = (0..32)
        .map(|c| json!({"token": token(12, 0, c), "name": CATEGORIES[c].0, "description": "", "index": index_of(c)}))
        .collect();
    write_json(&tables, "category", Value::Array(categories));
    write_json(&tables, "scene", Value::Array(scene));
    write_json(&tables, "sample", Value::Array(sample));
    write_json(&tables, "sample_data", Value::Array(sample_data));
    write_json(&tables, "ego_pose", Value::Array(ego));
    write_json(&tables, "lidarseg", Value::Array(lidarseg));
    write_json(
        &tables,
        "sensor",
        json!([
            {"token": token(13, 0, 0), "channel": "LIDAR_TOP", "modality": "lidar"},
            {"token": token(13, 0, 1), "channel": "CAM_FRONT", "modality": "camera"},
        ]),
    );
    write_json(
        &tables,
        "calibrated_sensor",
        json!([
            {"token": cs_token, "sensor_token": token(13, 0, 0), "translation": LIDAR_TRANSLATION, "rotation": LIDAR_ROTATION, "camera_intrinsic": []},
            {"token": cam_cs, "sensor_token": token(13, 0, 1), "translation": [1.7, 0.0, 1.5], "rotation": [0.5, -0.5, 0.5, -0.5], "camera_intrinsic": [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]]},
        ]),
    );
    // The tables the devkit loads besides (empty where the fixture has nothing), and one map.
    for t in ["attribute", "visibility", "instance", "sample_annotation"] {
        write_json(&tables, t, json!([]));
    }
    write_json(
        &tables,
        "log",
        json!([{"token": log_token, "logfile": "fixture", "vehicle": "n015", "date_captured": "2018-07-24", "location": "singapore-onenorth"}]),
    );
    write_json(
        &tables,
        "map",
        json!([{"token": token(14, 0, 0), "log_tokens": [log_token], "category": "semantic_prior", "filename": "maps/fixture.png"}]),
    );
    fs::write(root.join("maps/fixture.png"), PNG_1X1).unwrap();
    Written { key_tokens, all_tokens, points_per_frame, class_points }
}

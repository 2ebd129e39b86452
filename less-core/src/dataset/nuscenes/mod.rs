//! Real nuScenes-lidarseg, read in the devkit's own layout (no conversion step).
//!
//! Layout (nuScenes devkit, `docs/schema_nuscenes.md`):
//! - `ROOT/v1.0-{trainval,mini,test}/*.json`: the tables; this reader uses `scene`, `sample`, `sample_data`,
//!   `ego_pose`, `calibrated_sensor`, `sensor`, `category` and, in labelled versions, `lidarseg`.
//! - `ROOT/samples/LIDAR_TOP/*.pcd.bin` (key frames) and `ROOT/sweeps/LIDAR_TOP/*.pcd.bin` (the unlabelled
//!   20 Hz sweeps between them): little-endian f32 x, y, z, intensity, ring index per point, sensor frame.
//! - `ROOT/lidarseg/<version>/<sample_data_token>_lidarseg.bin`: one u8 category index per point, in the
//!   order of the point file; only key frames have one, and `v1.0-test` has none.
//!
//! A scene becomes a sequence named after it (`scene-0061`): its scans are its LIDAR_TOP key frames in time
//! order, each posed in the sensor frame of the scene's first key frame. A scan goes to the world as the
//! devkit composes it, `ego * calibrated_sensor`, both rotations quaternions in w, x, y, z order.
//!
//! Label files hold `category.json`'s `index` field; they are mapped by category name to the raw ids of
//! [`LabelSpace::Nuscenes`], whose learning map is the devkit's 32 -> 16 class map, so a `category.json` that
//! numbers its categories differently still lands on the right classes. Intensity (0..255 in nuScenes) is
//! divided by [`INTENSITY_SCALE`] into SemanticKITTI's remission range 0..1, the range every network here is
//! fed.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Isometry3, Matrix4, Quaternion, Translation3, UnitQuaternion};
use serde::de::DeserializeOwned;
use serde::Deserialize;

use super::{kitti, DatasetError};
use crate::classes::LabelSpace;

mod write;
pub use write::{
    read_submission_scan, submission_scan_path, write_devkit, write_submission_meta, write_submission_scan,
    SubmissionMeta, Written, SUBMISSION_CLASSES, WRITTEN_VERSION,
};

type Result<T> = std::result::Result<T, DatasetError>;

/// The devkit's dataset versions this reader opens, in the order it looks for them.
pub const VERSIONS: [&str; 3] = ["v1.0-trainval", "v1.0-mini", "v1.0-test"];

/// The LiDAR channel (nuScenes has one LiDAR, on the roof).
pub const CHANNEL: &str = "LIDAR_TOP";

/// Bytes per point of a `.pcd.bin`: x, y, z, intensity, ring index as little-endian f32.
pub const PCD_POINT_BYTES: u64 = 20;

/// nuScenes intensity runs 0..255 (devkit `LidarPointCloud`); dividing by this gives SemanticKITTI's 0..1.
pub const INTENSITY_SCALE: f32 = 255.0;

/// Key frames per second (nuScenes samples are annotated at 2 Hz) and sweeps per second (20 Hz LiDAR).
pub const LABEL_HZ: f64 = 2.0;
pub const CAPTURE_HZ: f64 = 20.0;

/// Category index -> raw id of [`LabelSpace::Nuscenes`], from one version's `category.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct FineMap {
    /// `category.json` the map was read from (named in errors).
    pub path: PathBuf,
    raw: Box<[Option<u16>; 256]>,
}

impl FineMap {
    /// The raw id of category index `index`, if `category.json` lists it.
    pub fn raw(&self, index: u8) -> Option<u16> {
        self.raw[index as usize]
    }
}

/// One LIDAR_TOP sample_data record, resolved.
#[derive(Clone, Debug)]
struct Frame {
    token: String,
    file: PathBuf,
    label: Option<PathBuf>,
    /// Sensor -> world.
    pose: Matrix4<f64>,
    /// Microseconds.
    timestamp: i64,
}

#[derive(Clone, Debug)]
struct SceneFrames {
    /// Key frames, in time order.
    key: Vec<Frame>,
    /// Every LIDAR_TOP frame of the scene (key frames and sweeps), in time order.
    all: Vec<Frame>,
    fine: Arc<FineMap>,
}

/// The scenes of a devkit root: what `Dataset::open` reads once, and sequences are cut from.
#[derive(Clone, Debug)]
pub struct Index {
    /// Versions read (`v1.0-trainval` or `v1.0-mini`, then `v1.0-test` if present).
    pub versions: Vec<String>,
    /// Official split of the scenes present (scene names).
    pub train: Vec<String>,
    pub val: Vec<String>,
    scenes: BTreeMap<String, SceneFrames>,
}

/// The official scene lists ([`SPLITS_FILE`]).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Splits {
    train: Vec<String>,
    val: Vec<String>,
    test: Vec<String>,
    mini_train: Vec<String>,
    mini_val: Vec<String>,
}

/// The devkit's official scene split, transcribed (its source is named in the file).
pub const SPLITS_FILE: &str = include_str!("splits.toml");

fn splits() -> Splits {
    toml::from_str(SPLITS_FILE).expect("the embedded nuScenes split parses (checked by a test)")
}

#[derive(Deserialize)]
struct SceneRec {
    token: String,
    name: String,
    first_sample_token: String,
}

#[derive(Deserialize)]
struct SampleRec {
    token: String,
    scene_token: String,
    next: String,
}

#[derive(Deserialize)]
struct SampleDataRec {
    token: String,
    sample_token: String,
    ego_pose_token: String,
    calibrated_sensor_token: String,
    timestamp: i64,
    is_key_frame: bool,
    filename: String,
    prev: String,
    next: String,
}

#[derive(Deserialize)]
struct PoseRec {
    token: String,
    translation: [f64; 3],
    rotation: [f64; 4],
}

#[derive(Deserialize)]
struct CalibratedSensorRec {
    token: String,
    sensor_token: String,
    translation: [f64; 3],
    rotation: [f64; 4],
}

#[derive(Deserialize)]
struct SensorRec {
    token: String,
    channel: String,
}

#[derive(Deserialize)]
struct CategoryRec {
    token: String,
    name: String,
    index: Option<u64>,
}

#[derive(Deserialize)]
struct LidarsegRec {
    sample_data_token: String,
    filename: String,
}

/// Whether `root` is in the devkit layout: it holds one of the [`VERSIONS`] folders.
pub fn is_devkit_root(root: &Path) -> bool {
    VERSIONS.iter().any(|v| root.join(v).is_dir())
}

fn read_table<T: DeserializeOwned>(dir: &Path, name: &str) -> Result<Vec<T>> {
    let path = dir.join(format!("{name}.json"));
    let len = kitti::regular_file_len(&path)?;
    let bytes = kitti::read_len(&path, len)?;
    serde_json::from_slice(&bytes).map_err(|e| {
        // serde_json ends its message with the position, which the error already carries.
        let text = e.to_string();
        let message = text.rsplit_once(" at line ").map_or(text.as_str(), |(m, _)| m).to_string();
        DatasetError::parse(&path, e.line(), format!("column {}: {message}", e.column()))
    })
}

/// Records by token; a token held twice is an error (the devkit's `get` would silently take the last).
fn by_token<'a, T>(path: &Path, recs: &'a [T], token: impl Fn(&T) -> &str) -> Result<HashMap<&'a str, &'a T>> {
    let mut map = HashMap::with_capacity(recs.len());
    for r in recs {
        if map.insert(token(r), r).is_some() {
            return Err(DatasetError::mismatch(path, format!("token {} is held by two records", token(r))));
        }
    }
    Ok(map)
}

fn lookup<'a, T>(map: &HashMap<&str, &'a T>, path: &Path, token: &str, what: impl FnOnce() -> String) -> Result<&'a T> {
    map.get(token)
        .copied()
        .ok_or_else(|| DatasetError::mismatch(path, format!("no record has token {token:?} ({})", what())))
}

/// Sensor (or ego) -> world from a translation and a w, x, y, z quaternion.
fn rigid(path: &Path, token: &str, t: [f64; 3], q: [f64; 4]) -> Result<Matrix4<f64>> {
    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
    let norm = quat.norm();
    // nuScenes stores unit quaternions to about 1e-7; a norm far from 1 is a corrupt record, not a rotation.
    if !(t.iter().all(|v| v.is_finite()) && norm.is_finite() && (norm - 1.0).abs() < 1e-3) {
        return Err(DatasetError::mismatch(
            path,
            format!("record {token}: translation {t:?} / rotation {q:?} (w, x, y, z) is not a finite rigid transform with a unit quaternion"),
        ));
    }
    let r = UnitQuaternion::from_quaternion(quat);
    Ok(Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), r).to_homogeneous())
}

fn fine_map(dir: &Path, labelled: bool) -> Result<FineMap> {
    let path = dir.join("category.json");
    let cats: Vec<CategoryRec> = read_table(dir, "category")?;
    let mut raw = Box::new([None; 256]);
    for c in &cats {
        let Some(index) = c.index else {
            if labelled {
                return Err(DatasetError::mismatch(
                    &path,
                    format!("category {:?} (token {}) has no `index` field: use the category.json that comes with nuScenes-lidarseg", c.name, c.token),
                ));
            }
            continue;
        };
        let Some(id) = LabelSpace::Nuscenes.raw_id(&c.name) else {
            return Err(DatasetError::mismatch(
                &path,
                format!("category {:?} is not a nuScenes-lidarseg category this build knows", c.name),
            ));
        };
        let slot = raw.get_mut(index as usize).ok_or_else(|| {
            DatasetError::mismatch(
                &path,
                format!("category {:?} has index {index}, more than a u8 label holds", c.name),
            )
        })?;
        if slot.is_some() {
            return Err(DatasetError::mismatch(&path, format!("index {index} is given to two categories")));
        }
        *slot = Some(id);
    }
    Ok(FineMap { path, raw })
}

/// The scenes of one version folder.
fn read_version(root: &Path, version: &str) -> Result<(BTreeMap<String, SceneFrames>, bool)> {
    let dir = root.join(version);
    let lidarseg_path = dir.join("lidarseg.json");
    let labelled = fs::symlink_metadata(&lidarseg_path).is_ok();
    let fine = Arc::new(fine_map(&dir, labelled)?);
    let scenes: Vec<SceneRec> = read_table(&dir, "scene")?;
    let samples: Vec<SampleRec> = read_table(&dir, "sample")?;
    let data: Vec<SampleDataRec> = read_table(&dir, "sample_data")?;
    let poses: Vec<PoseRec> = read_table(&dir, "ego_pose")?;
    let calibs: Vec<CalibratedSensorRec> = read_table(&dir, "calibrated_sensor")?;
    let sensors: Vec<SensorRec> = read_table(&dir, "sensor")?;
    let labels: Vec<LidarsegRec> = if labelled { read_table(&dir, "lidarseg")? } else { Vec::new() };

    let p = |name: &str| dir.join(format!("{name}.json"));
    let (sample_p, data_p, pose_p, calib_p) = (p("sample"), p("sample_data"), p("ego_pose"), p("calibrated_sensor"));
    let sample_by = by_token(&sample_p, &samples, |r| &r.token)?;
    let pose_by = by_token(&pose_p, &poses, |r| &r.token)?;
    let calib_by = by_token(&calib_p, &calibs, |r| &r.token)?;
    let sensor_by = by_token(&p("sensor"), &sensors, |r| &r.token)?;
    let mut label_by: HashMap<&str, &LidarsegRec> = HashMap::with_capacity(labels.len());
    for l in &labels {
        if label_by.insert(&l.sample_data_token, l).is_some() {
            return Err(DatasetError::mismatch(
                &lidarseg_path,
                format!("sample_data {} has two lidarseg records", l.sample_data_token),
            ));
        }
    }
    // Only the LiDAR's records: sample_data also holds every camera and radar frame.
    let lidar_calib = |c: &CalibratedSensorRec| -> Result<bool> {
        let s = lookup(&sensor_by, &p("sensor"), &c.sensor_token, || {
            format!("the sensor of calibrated_sensor {}", c.token)
        })?;
        Ok(s.channel == CHANNEL)
    };
    let mut lidar: HashMap<&str, &SampleDataRec> = HashMap::new();
    let mut key_of_sample: HashMap<&str, &SampleDataRec> = HashMap::new();
    for d in &data {
        let c = lookup(&calib_by, &calib_p, &d.calibrated_sensor_token, || {
            format!("the calibrated_sensor of sample_data {}", d.token)
        })?;
        if !lidar_calib(c)? {
            continue;
        }
        if lidar.insert(&d.token, d).is_some() {
            return Err(DatasetError::mismatch(&data_p, format!("token {} is held by two records", d.token)));
        }
        if d.is_key_frame && key_of_sample.insert(&d.sample_token, d).is_some() {
            return Err(DatasetError::mismatch(
                &data_p,
                format!("sample {} has two {CHANNEL} key frames", d.sample_token),
            ));
        }
    }
    let frame = |d: &SampleDataRec, want_label: bool| -> Result<Frame> {
        let e = lookup(&pose_by, &pose_p, &d.ego_pose_token, || format!("the ego_pose of sample_data {}", d.token))?;
        let c = lookup(&calib_by, &calib_p, &d.calibrated_sensor_token, || {
            format!("the calibrated_sensor of sample_data {}", d.token)
        })?;
        let pose = rigid(&pose_p, &e.token, e.translation, e.rotation)?
            * rigid(&calib_p, &c.token, c.translation, c.rotation)?;
        let label = if want_label {
            let l = label_by.get(d.token.as_str()).ok_or_else(|| {
                DatasetError::mismatch(
                    &lidarseg_path,
                    format!("no lidarseg record for the {CHANNEL} key frame {} ({})", d.token, d.filename),
                )
            })?;
            Some(root.join(&l.filename))
        } else {
            None
        };
        Ok(Frame { token: d.token.clone(), file: root.join(&d.filename), label, pose, timestamp: d.timestamp })
    };

    let mut out = BTreeMap::new();
    let scene_p = p("scene");
    for s in &scenes {
        // Key frames: the sample chain from the scene's first sample.
        let mut key = Vec::new();
        let mut token = s.first_sample_token.as_str();
        while !token.is_empty() {
            let sample = lookup(&sample_by, &sample_p, token, || format!("a sample of scene {}", s.name))?;
            if sample.scene_token != s.token || key.len() > samples.len() {
                return Err(DatasetError::mismatch(
                    &sample_p,
                    format!("the sample chain of scene {} leaves the scene or loops at {token}", s.name),
                ));
            }
            let d = key_of_sample.get(token).ok_or_else(|| {
                DatasetError::mismatch(
                    &data_p,
                    format!("sample {token} of scene {} has no {CHANNEL} key frame", s.name),
                )
            })?;
            key.push(frame(d, labelled)?);
            token = &sample.next;
        }
        if key.is_empty() {
            return Err(DatasetError::mismatch(&scene_p, format!("scene {} has no samples", s.name)));
        }
        // Every frame: the LiDAR's prev/next chain through the first key frame, within the scene.
        let in_scene =
            |d: &SampleDataRec| sample_by.get(d.sample_token.as_str()).is_some_and(|x| x.scene_token == s.token);
        let first = key_of_sample[s.first_sample_token.as_str()];
        let mut before = Vec::new();
        let mut cur = first;
        while !cur.prev.is_empty() {
            let prev = lookup(&lidar, &data_p, &cur.prev, || {
                format!("the `prev` of {CHANNEL} sample_data {}: a missing sweep", cur.token)
            })?;
            if !in_scene(prev) || before.len() > lidar.len() {
                break;
            }
            before.push(prev);
            cur = prev;
        }
        let mut chain: Vec<&SampleDataRec> = before.into_iter().rev().collect();
        chain.push(first);
        let mut cur = first;
        while !cur.next.is_empty() {
            let next = lookup(&lidar, &data_p, &cur.next, || {
                format!("the `next` of {CHANNEL} sample_data {}: a missing sweep", cur.token)
            })?;
            if !in_scene(next) || chain.len() > lidar.len() {
                break;
            }
            chain.push(next);
            cur = next;
        }
        let all = chain.into_iter().map(|d| frame(d, false)).collect::<Result<Vec<_>>>()?;
        for w in key.windows(2).chain(all.windows(2)) {
            if w[1].timestamp <= w[0].timestamp {
                return Err(DatasetError::mismatch(
                    &data_p,
                    format!("scene {}: {CHANNEL} frame {} is not later than {}", s.name, w[1].token, w[0].token),
                ));
            }
        }
        if out.insert(s.name.clone(), SceneFrames { key, all, fine: fine.clone() }).is_some() {
            return Err(DatasetError::mismatch(&scene_p, format!("two scenes are named {}", s.name)));
        }
    }
    Ok((out, labelled))
}

impl Index {
    /// Reads the tables of `root`: `v1.0-trainval` (else `v1.0-mini`), plus `v1.0-test` when present. Scenes
    /// take their split from the devkit's official lists; a scene of a labelled version in neither its
    /// train nor its val list is an error, not a scene silently dropped.
    pub fn open(root: &Path) -> Result<Index> {
        let labelled_version = ["v1.0-trainval", "v1.0-mini"].into_iter().find(|v| root.join(v).is_dir());
        let test = root.join("v1.0-test").is_dir().then_some("v1.0-test");
        let versions: Vec<&str> = labelled_version.into_iter().chain(test).collect();
        if versions.is_empty() {
            return Err(DatasetError::mismatch(
                root,
                format!("holds none of the devkit's version folders ({})", VERSIONS.join(", ")),
            ));
        }
        let official = splits();
        let (mut train, mut val) = (Vec::new(), Vec::new());
        let mut scenes = BTreeMap::new();
        for v in &versions {
            let (found, labelled) = read_version(root, v)?;
            if *v == "v1.0-test" && labelled {
                // The devkit's test version ships no labels; a lidarseg.json there is not the test split.
                return Err(DatasetError::mismatch(
                    &root.join(v).join("lidarseg.json"),
                    "v1.0-test has labels: not the official test split",
                ));
            }
            let (tr, va): (&[String], &[String]) = match *v {
                "v1.0-trainval" => (&official.train, &official.val),
                "v1.0-mini" => (&official.mini_train, &official.mini_val),
                _ => (&[], &[]),
            };
            for name in found.keys() {
                if tr.contains(name) {
                    train.push(name.clone());
                } else if va.contains(name) {
                    val.push(name.clone());
                } else if *v != "v1.0-test" || !official.test.contains(name) {
                    let lists = if *v == "v1.0-test" { "test".to_string() } else { format!("the {v} train or val") };
                    return Err(DatasetError::mismatch(
                        &root.join(v).join("scene.json"),
                        format!("scene {name} is not in {lists} list of the official split (devkit splits.py)"),
                    ));
                }
            }
            for (name, s) in found {
                if scenes.insert(name.clone(), s).is_some() {
                    return Err(DatasetError::mismatch(
                        &root.join(v).join("scene.json"),
                        format!("scene {name} is also in another version"),
                    ));
                }
            }
        }
        Ok(Index { versions: versions.iter().map(|v| v.to_string()).collect(), train, val, scenes })
    }

    /// Scene names, sorted.
    pub fn scene_names(&self) -> Vec<String> {
        self.scenes.keys().cloned().collect()
    }

    /// Scene `name`'s key frames (`sweeps = false`) or all its LiDAR frames (`sweeps = true`, unlabelled):
    /// (files, label files, poses in the first key frame's sensor frame, seconds since it, tokens, map).
    pub(super) fn frames(&self, name: &str, sweeps: bool) -> Option<SceneCut> {
        let s = self.scenes.get(name)?;
        let origin = super::affine_inverse(&s.key[0].pose).expect("rigid poses invert");
        let t0 = s.key[0].timestamp;
        let frames = if sweeps { &s.all } else { &s.key };
        Some(SceneCut {
            files: frames.iter().map(|f| f.file.clone()).collect(),
            labels: if sweeps { None } else { frames.iter().map(|f| f.label.clone()).collect() },
            poses: frames.iter().map(|f| origin * f.pose).collect(),
            times: frames.iter().map(|f| (f.timestamp - t0) as f64 * 1e-6).collect(),
            tokens: frames.iter().map(|f| f.token.clone()).collect(),
            fine: s.fine.clone(),
        })
    }
}

impl Index {
    /// The devkit's name of the eval set that `scenes` make up (`train`, `val`, `test`, or `mini_train` and
    /// `mini_val` on v1.0-mini): the folder its submission goes to. Scenes of two sets are an error, since one
    /// submission folder holds one set.
    pub fn eval_set(&self, scenes: &[String]) -> Option<&'static str> {
        let mini = self.versions.first().is_some_and(|v| v == "v1.0-mini");
        let set_of = |s: &String| match (self.train.contains(s), self.val.contains(s), mini) {
            (true, _, false) => "train",
            (true, _, true) => "mini_train",
            (_, true, false) => "val",
            (_, true, true) => "mini_val",
            _ => "test",
        };
        let first = set_of(scenes.first()?);
        scenes.iter().all(|s| set_of(s) == first).then_some(first)
    }
}

/// What a sequence is cut from: one scene's frames.
pub(super) struct SceneCut {
    pub files: Vec<PathBuf>,
    pub labels: Option<Vec<PathBuf>>,
    pub poses: Vec<Matrix4<f64>>,
    pub times: Vec<f64>,
    pub tokens: Vec<String>,
    pub fine: Arc<FineMap>,
}

/// Points of a `.pcd.bin` of `bytes` bytes.
fn pcd_points(path: &Path, bytes: u64) -> Result<usize> {
    if !bytes.is_multiple_of(PCD_POINT_BYTES) {
        return Err(DatasetError::mismatch(
            path,
            format!("is {bytes} bytes, not a multiple of 20 (x, y, z, intensity, ring as f32)"),
        ));
    }
    let max = kitti::MAX_POINTS_PER_SCAN * PCD_POINT_BYTES;
    if bytes > max {
        return Err(DatasetError::TooLarge {
            path: path.to_path_buf(),
            bytes,
            max,
            why: "a scan holds at most 4 Mi points of 20 bytes",
        });
    }
    Ok((bytes / PCD_POINT_BYTES) as usize)
}

/// Points in a `.pcd.bin`, from its size alone.
pub fn read_pcd_len(path: &Path) -> Result<usize> {
    pcd_points(path, kitti::regular_file_len(path)?)
}

/// Reads a `.pcd.bin`: x, y, z and intensity / [`INTENSITY_SCALE`] per point (the ring index is dropped).
pub fn read_pcd(path: &Path) -> Result<Vec<[f32; 4]>> {
    let len = kitti::regular_file_len(path)?;
    pcd_points(path, len)?;
    let bytes = kitti::read_len(path, len)?;
    let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    let mut points = Vec::with_capacity(bytes.len() / PCD_POINT_BYTES as usize);
    for (i, c) in bytes.chunks_exact(PCD_POINT_BYTES as usize).enumerate() {
        let p = [f(&c[0..4]), f(&c[4..8]), f(&c[8..12]), f(&c[12..16]) / INTENSITY_SCALE];
        kitti::check_point(path, i, &p)?;
        points.push(p);
    }
    Ok(points)
}

/// Reads a `_lidarseg.bin` of a scan of `expected_points` points, as raw ids of [`LabelSpace::Nuscenes`].
pub fn read_lidarseg(path: &Path, expected_points: usize, fine: &FineMap) -> Result<Vec<u32>> {
    let len = kitti::regular_file_len(path)?;
    if len != expected_points as u64 {
        let labels = usize::try_from(len).unwrap_or(usize::MAX);
        return Err(DatasetError::LabelLength { path: path.to_path_buf(), labels, points: expected_points });
    }
    let bytes = kitti::read_len(path, len)?;
    bytes
        .iter()
        .enumerate()
        .map(|(i, &b)| {
            fine.raw(b).map(u32::from).ok_or_else(|| {
                DatasetError::mismatch(
                    path,
                    format!("point {i} has category index {b}, which {} does not list", fine.path.display()),
                )
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_official_split_parses_with_its_sizes() {
        let s = splits();
        assert_eq!(
            (s.train.len(), s.val.len(), s.test.len(), s.mini_train.len(), s.mini_val.len()),
            (700, 150, 150, 8, 2)
        );
        assert_eq!(s.mini_val, ["scene-0103", "scene-0916"]);
        // The lists are disjoint, and the mini scenes are trainval scenes.
        let mut all: Vec<&String> = s.train.iter().chain(&s.val).chain(&s.test).collect();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), 1000);
        assert!(s.mini_train.iter().chain(&s.mini_val).all(|m| s.train.contains(m) || s.val.contains(m)));
    }

    #[test]
    fn quaternions_are_w_x_y_z() {
        // A quarter turn about z: w = cos 45, z = sin 45.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let m = rigid(Path::new("x.json"), "t", [1.0, 2.0, 3.0], [h, 0.0, 0.0, h]).unwrap();
        let p = m.transform_point(&nalgebra::Point3::new(1.0, 0.0, 0.0));
        assert!((p - nalgebra::Point3::new(1.0, 3.0, 3.0)).norm() < 1e-12, "{p}");
        let e = rigid(Path::new("x.json"), "t", [0.0; 3], [0.5, 0.0, 0.0, 0.0]).unwrap_err();
        assert!(e.to_string().contains("x.json") && e.to_string().contains("unit quaternion"), "{e}");
    }
}

//! Writers of the devkit layout: a whole dataset ([`write_devkit`]) and a lidarseg submission.

use std::fs;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use serde::Deserialize;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use super::{splits, CHANNEL, INTENSITY_SCALE, PCD_POINT_BYTES};
use crate::classes::{semantic, LabelSpace};
use crate::dataset::{kitti, Dataset, DatasetError, Layout, INCOMPLETE_FILE};

type Result<T> = std::result::Result<T, DatasetError>;

/// Where the prediction of key frame `token` goes in a nuScenes-lidarseg submission under `out`:
/// `out/lidarseg/<eval_set>/<token>_lidarseg.bin` (devkit `eval/lidarseg/README.md`).
pub fn submission_scan_path(out: &Path, eval_set: &str, token: &str) -> PathBuf {
    out.join("lidarseg").join(eval_set).join(format!("{token}_lidarseg.bin"))
}

/// The 16 classes of the challenge; a submission holds 1..=16 only, 0 (ignore) being refused by the devkit.
pub const SUBMISSION_CLASSES: u8 = 16;

/// Writes one key frame's predicted classes (1..=16, one byte per point, the point file's order). A 0 or a
/// class above 16 is refused here, where the bug is, instead of failing the devkit's check later.
pub fn write_submission_scan(path: &Path, classes: &[u8]) -> Result<()> {
    if let Some(i) = classes.iter().position(|&c| c == 0 || c > SUBMISSION_CLASSES) {
        return Err(DatasetError::invalid(
            path,
            format!("point {i} has class {}: a submission holds 1..=16 only", classes[i]),
        ));
    }
    if let Some(dir) = path.parent() {
        fs::create_dir_all(dir).map_err(DatasetError::io(dir))?;
    }
    kitti::write_atomic(path, classes)
}

/// Reads one key frame's predicted classes, which must cover `expected_points` points with values 1..=16.
pub fn read_submission_scan(path: &Path, expected_points: usize) -> Result<Vec<u8>> {
    let len = kitti::regular_file_len(path)?;
    if len != expected_points as u64 {
        let labels = usize::try_from(len).unwrap_or(usize::MAX);
        return Err(DatasetError::LabelLength { path: path.to_path_buf(), labels, points: expected_points });
    }
    let bytes = kitti::read_len(path, len)?;
    if let Some(i) = bytes.iter().position(|&c| c == 0 || c > SUBMISSION_CLASSES) {
        let bad = bytes.iter().filter(|&&c| c == 0 || c > SUBMISSION_CLASSES).count();
        return Err(DatasetError::mismatch(
            path,
            format!("point {i} is predicted as {} ({bad} of {len} points outside 1..=16): the devkit refuses such a submission", bytes[i]),
        ));
    }
    Ok(bytes)
}

/// `submission.json`'s `meta` block: what the method used (devkit `validate_submission.py` checks these five
/// booleans and nothing else).
#[derive(Clone, Debug, PartialEq, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubmissionMeta {
    pub use_camera: bool,
    pub use_lidar: bool,
    pub use_radar: bool,
    pub use_map: bool,
    /// Whether the model saw data other than the dataset's own training split (here: trained elsewhere, such
    /// as on the synthetic benchmark).
    pub use_external: bool,
}

/// Writes `out/<eval_set>/submission.json` and returns its path.
pub fn write_submission_meta(out: &Path, eval_set: &str, meta: &SubmissionMeta) -> Result<PathBuf> {
    let dir = out.join(eval_set);
    fs::create_dir_all(&dir).map_err(DatasetError::io(&dir))?;
    let path = dir.join("submission.json");
    let text = serde_json::to_string_pretty(&serde_json::json!({ "meta": meta })).expect("plain booleans serialise");
    kitti::write_atomic(&path, text.as_bytes())?;
    Ok(path)
}

/// The version a written dataset declares: its scenes take the names of the official trainval split.
pub const WRITTEN_VERSION: &str = "v1.0-trainval";

/// First timestamp of a written dataset (microseconds; 2018-08-01, when nuScenes was recorded) and the gap
/// between two scenes.
const T0_US: i64 = 1_533_081_600_000_000;
const SCENE_GAP_US: i64 = 3_600_000_000;

/// A 1 x 1 grey PNG for the map record: the devkit's loader requires a map mask file to exist.
const PNG_1X1: [u8; 67] = [
    0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52, 0x00, 0x00, 0x00,
    0x01, 0x00, 0x00, 0x00, 0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x3a, 0x7e, 0x9b, 0x55, 0x00, 0x00, 0x00, 0x0a, 0x49,
    0x44, 0x41, 0x54, 0x78, 0x9c, 0x63, 0x60, 0x00, 0x00, 0x00, 0x02, 0x00, 0x01, 0x48, 0xaf, 0xa4, 0x71, 0x00, 0x00,
    0x00, 0x00, 0x49, 0x45, 0x4e, 0x44, 0xae, 0x42, 0x60, 0x82,
];

/// A devkit-like token (32 hex digits), a digest of what it names so that a rewrite gives the same tokens.
fn token(kind: &str, scene: &str, n: usize) -> String {
    let d = Sha256::digest(format!("less-devkit/{kind}/{scene}/{n}").as_bytes());
    d[..16].iter().map(|b| format!("{b:02x}")).collect()
}

/// What [`write_devkit`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Written {
    /// (source sequence id, scene name), training scenes first.
    pub scenes: Vec<(String, String)>,
    pub key_frames: usize,
    pub sweeps: usize,
}

/// Writes `src`, a dataset in the SemanticKITTI layout whose labels are nuScenes raw ids (the nuScenes-like
/// benchmark), to the folder `out` in the devkit layout as `v1.0-trainval`, so that a reader of real nuScenes
/// reads it: training sequences become the first scenes of the official train list, validation sequences
/// the first of its val list; each scan a LIDAR_TOP key frame with its lidarseg labels, each of `src`'s
/// sweeps (`Dataset::sweeps`) a sweep between them. The ego pose is the sensor's (the calibrated sensor is
/// the identity); remission 0..1 is written as intensity 0..255 and the ring index as 0 (the simulator keeps
/// no beam index). Until the last table is written `out` holds [`INCOMPLETE_FILE`], which
/// [`Dataset::open`] refuses.
pub fn write_devkit(src: &Dataset, out: &Path, progress: &indicatif::ProgressBar) -> Result<Written> {
    if src.info.label_space != LabelSpace::Nuscenes || !matches!(src.layout, Layout::Kitti) {
        return Err(DatasetError::invalid(
            out,
            format!("{} is not a nuScenes-labelled dataset in the SemanticKITTI layout", src.root.display()),
        ));
    }
    let official = splits();
    if src.info.train.len() > official.train.len() || src.info.val.len() > official.val.len() {
        return Err(DatasetError::invalid(out, "more sequences than the official split has scenes"));
    }
    let scenes: Vec<(String, String)> = src
        .info
        .train
        .iter()
        .cloned()
        .zip(official.train.iter().cloned())
        .chain(src.info.val.iter().cloned().zip(official.val.iter().cloned()))
        .collect();
    if let Some(taken) = [WRITTEN_VERSION, "samples", "sweeps", "lidarseg", "maps"]
        .iter()
        .find(|d| fs::symlink_metadata(out.join(d)).is_ok())
    {
        return Err(DatasetError::invalid(
            out,
            format!("already holds {taken}/; the devkit layout is written into a folder without it"),
        ));
    }
    let tables = out.join(WRITTEN_VERSION);
    for d in ["samples/LIDAR_TOP", "sweeps/LIDAR_TOP", &format!("lidarseg/{WRITTEN_VERSION}"), "maps", WRITTEN_VERSION]
    {
        let dir = out.join(d);
        fs::create_dir_all(&dir).map_err(DatasetError::io(&dir))?;
    }
    let marker = out.join(INCOMPLETE_FILE);
    kitti::write_atomic(&marker, b"")?;

    let (log, cs, sensor) = (token("log", "", 0), token("calibrated_sensor", "", 0), token("sensor", "", 0));
    let (mut scene_t, mut sample_t, mut data_t, mut ego_t, mut seg_t) = (vec![], vec![], vec![], vec![], vec![]);
    let mut written = Written { scenes: scenes.clone(), key_frames: 0, sweeps: 0 };
    for (s, (id, name)) in scenes.iter().enumerate() {
        let seq = src.sequence(id)?;
        seq.labels()?;
        let sweeps = src.sweeps(id)?;
        progress.inc_length(seq.len() as u64);
        // Every frame in time order: (key frame index, sweep index), one of them set.
        let frames: Vec<(Option<usize>, Option<usize>)> = match &sweeps {
            None => (0..seq.len()).map(|k| (Some(k), None)).collect(),
            Some(sw) => {
                let mut key = 0;
                let mut v = Vec::with_capacity(sw.len());
                for j in 0..sw.len() {
                    // A sweep at a key frame's time is that key frame (the simulator writes it so).
                    if key < seq.len() && (sw.times[j] - seq.times[key]).abs() < 1e-6 {
                        v.push((Some(key), None));
                        key += 1;
                    } else {
                        v.push((None, Some(j)));
                    }
                }
                if key != seq.len() {
                    return Err(DatasetError::mismatch(
                        &sw.dir,
                        format!("the sweeps of sequence {id} pass {key} of its {} scans' times", seq.len()),
                    ));
                }
                v
            }
        };
        let sample_tok = |k: usize| token("sample", name, k);
        let data_tok = |f: usize| token("sample_data", name, f);
        let base = T0_US + s as i64 * SCENE_GAP_US;
        let key_of_frame: Vec<Option<usize>> = frames.iter().map(|f| f.0).collect();
        // The sample a sweep belongs to: the next key frame's (the last one's after it).
        let mut owner = vec![seq.len() - 1; frames.len()];
        let mut next_key = seq.len() - 1;
        for f in (0..frames.len()).rev() {
            if let Some(k) = key_of_frame[f] {
                next_key = k;
            }
            owner[f] = next_key;
        }
        for (f, &(key, sweep)) in frames.iter().enumerate() {
            let (scan, pose, time) = match (key, sweep, &sweeps) {
                (Some(k), _, _) => (seq.read_scan(k)?, seq.poses[k], seq.times[k]),
                (None, Some(j), Some(sw)) => (sw.read_scan(j)?, sw.poses[j], sw.times[j]),
                _ => unreachable!("a frame is a key frame or a sweep"),
            };
            let stamp = base + (time * 1e6).round() as i64;
            let folder = if key.is_some() { "samples" } else { "sweeps" };
            let filename = format!("{folder}/{CHANNEL}/less__{CHANNEL}__{stamp}.pcd.bin");
            let mut bytes = Vec::with_capacity(scan.points.len() * PCD_POINT_BYTES as usize);
            for p in &scan.points {
                for v in [p[0], p[1], p[2], p[3] * INTENSITY_SCALE, 0.0] {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
            }
            kitti::write_atomic(&out.join(&filename), &bytes)?;
            let r: Matrix3<f64> = pose.fixed_view::<3, 3>(0, 0).into_owned();
            let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
            let t = pose.fixed_view::<3, 1>(0, 3);
            ego_t.push(json!({"token": token("ego_pose", name, f), "timestamp": stamp, "rotation": [q.w, q.i, q.j, q.k], "translation": [t[0], t[1], t[2]]}));
            data_t.push(json!({
                "token": data_tok(f), "sample_token": sample_tok(owner[f]), "ego_pose_token": token("ego_pose", name, f),
                "calibrated_sensor_token": cs, "timestamp": stamp, "fileformat": "pcd", "is_key_frame": key.is_some(),
                "height": 0, "width": 0, "filename": filename,
                "prev": if f == 0 { String::new() } else { data_tok(f - 1) },
                "next": if f + 1 == frames.len() { String::new() } else { data_tok(f + 1) },
            }));
            if let Some(k) = key {
                let labels = scan.labels.as_deref().unwrap_or(&[]);
                let label_path = format!("lidarseg/{WRITTEN_VERSION}/{}_lidarseg.bin", data_tok(f));
                let bytes: Vec<u8> = labels
                    .iter()
                    .map(|&w| {
                        u8::try_from(semantic(w)).ok().filter(|&r| LabelSpace::Nuscenes.in_learning_map(r as u16))
                    })
                    .collect::<Option<_>>()
                    .ok_or_else(|| {
                        DatasetError::mismatch(&seq.scan_files[k], "holds a label that is no nuScenes raw id (0..=31)")
                    })?;
                kitti::write_atomic(&out.join(&label_path), &bytes)?;
                seg_t.push(json!({"token": data_tok(f), "sample_data_token": data_tok(f), "filename": label_path}));
                sample_t.push(json!({
                    "token": sample_tok(k), "timestamp": stamp, "scene_token": token("scene", name, 0),
                    "prev": if k == 0 { String::new() } else { sample_tok(k - 1) },
                    "next": if k + 1 == seq.len() { String::new() } else { sample_tok(k + 1) },
                }));
                written.key_frames += 1;
                progress.inc(1);
            } else {
                written.sweeps += 1;
            }
        }
        scene_t.push(json!({
            "token": token("scene", name, 0), "log_token": log, "nbr_samples": seq.len(), "name": name,
            "first_sample_token": sample_tok(0), "last_sample_token": sample_tok(seq.len() - 1),
            "description": format!("less synthetic sequence {id} ({})", src.info.source),
        }));
    }
    let categories: Vec<Value> = (0..32u16)
        .map(|r| json!({"token": token("category", "", r as usize), "name": LabelSpace::Nuscenes.raw_name(r), "description": "", "index": r}))
        .collect();
    let table = |name: &str, v: Value| -> Result<()> {
        let path = tables.join(format!("{name}.json"));
        kitti::write_atomic(&path, &serde_json::to_vec(&v).expect("JSON values serialise"))
    };
    fs::write(out.join("maps/less.png"), PNG_1X1).map_err(DatasetError::io(&out.join("maps/less.png")))?;
    table("category", Value::Array(categories))?;
    table("sensor", json!([{"token": sensor, "channel": CHANNEL, "modality": "lidar"}]))?;
    table(
        "calibrated_sensor",
        json!([{"token": cs, "sensor_token": sensor, "translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0], "camera_intrinsic": []}]),
    )?;
    table(
        "log",
        json!([{"token": log, "logfile": "less", "vehicle": "less", "date_captured": "2018-08-01", "location": "synthetic"}]),
    )?;
    table(
        "map",
        json!([{"token": token("map", "", 0), "log_tokens": [log], "category": "semantic_prior", "filename": "maps/less.png"}]),
    )?;
    for t in ["attribute", "visibility", "instance", "sample_annotation"] {
        table(t, json!([]))?;
    }
    table("ego_pose", Value::Array(ego_t))?;
    table("sample_data", Value::Array(data_t))?;
    table("sample", Value::Array(sample_t))?;
    table("lidarseg", Value::Array(seg_t))?;
    table("scene", Value::Array(scene_t))?;
    fs::remove_file(&marker).map_err(DatasetError::io(&marker))?;
    Ok(written)
}

//! Datasets, synthetic or real, read through one code path: a [`Dataset`] of [`Sequence`]s of scans.
//!
//! Two layouts:
//! - SemanticKITTI: `ROOT/sequences/NN/{velodyne/*.bin, labels/*.label, poses.txt, calib.txt, times.txt}`, plus
//!   an optional `ROOT/less-dataset.toml` ([`DatasetInfo`]) that the simulator writes; a root without it is read
//!   as real SemanticKITTI (19-class label space, official train/val split).
//! - The nuScenes devkit's ([`nuscenes`]): `ROOT/v1.0-*/` tables, `samples/`, `sweeps/`, `lidarseg/`; each
//!   scene is a sequence of its LiDAR key frames.
//!
//! Stages see only [`Sequence`]: poses, times and scans, read by [`Sequence::read_scan`] whatever the layout.
//!
//! Pose convention (SemanticKITTI devkit): `poses.txt` holds camera-0 poses P_i; the LiDAR pose of scan i is
//! `inv(Tr) * P_i * Tr` with `Tr` (velodyne -> camera) from `calib.txt`. It maps points of scan i (its own sensor
//! frame) into the frame of scan 0's sensor; its translation is scan i's sensor origin.

pub mod clicks;
mod error;
pub mod kitti;
pub mod nuscenes;

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Vector3};
use serde::{Deserialize, Serialize};

use crate::classes::LabelSpace;
use crate::scan::Scan;

pub use error::DatasetError;

/// Name of the self-description file in a dataset root.
pub const INFO_FILE: &str = "less-dataset.toml";

/// Marker that a synthetic writer leaves in a dataset root from its first file until after its last
/// ([`INFO_FILE`]): a root holding it is half-written and refused by [`Dataset::open`], whereas a real
/// SemanticKITTI root has neither file and opens with the defaults.
pub const INCOMPLETE_FILE: &str = "less-dataset.incomplete";

/// What a dataset root says about itself (`less-dataset.toml`); defaults describe real SemanticKITTI.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetInfo {
    /// Label vocabulary of the `.label` files.
    pub label_space: LabelSpace,
    /// Sequences used for training, e.g. `["00", "01", ...]`.
    pub train: Vec<String>,
    /// Sequences used for validation (SemanticKITTI: `["08"]`).
    pub val: Vec<String>,
    /// Scans per second of the sensor (10 for KITTI, 20 for nuScenes).
    pub capture_hz: f64,
    /// Labelled scans per second (10 for KITTI, 2 for nuScenes: only every 10th captured scan has labels).
    pub label_hz: f64,
    /// Free text: where the data came from (simulator profile and config hash, or "SemanticKITTI").
    pub source: String,
}

impl Default for DatasetInfo {
    fn default() -> Self {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect();
        DatasetInfo {
            label_space: LabelSpace::SemanticKitti,
            train: s(&["00", "01", "02", "03", "04", "05", "06", "07", "09", "10"]),
            val: s(&["08"]),
            capture_hz: 10.0,
            label_hz: 10.0,
            source: "SemanticKITTI".into(),
        }
    }
}

/// Calibration of a sequence: `Tr` (velodyne -> camera-0) and the camera projections, if present.
#[derive(Clone, Debug, PartialEq)]
pub struct Calib {
    pub tr: Matrix4<f64>,
    /// P0..P3 as 3x4 row-major matrices, in file order (may be empty).
    pub projections: Vec<[f64; 12]>,
}

/// How a sequence's scan and label files are encoded.
#[derive(Clone, Debug, PartialEq)]
pub enum ScanFormat {
    /// `.bin` (f32 x, y, z, remission) and `.label` (u32 words: semantic id, instance id).
    Kitti,
    /// `.pcd.bin` (f32 x, y, z, intensity, ring) and `_lidarseg.bin` (u8 category index per point).
    Nuscenes(std::sync::Arc<nuscenes::FineMap>),
}

/// One sequence opened from disk: its metadata; scans are read on demand.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Two-digit id, e.g. "08", or a nuScenes scene name, e.g. "scene-0061".
    pub id: String,
    /// The sequence's folder (the devkit root for a nuScenes scene).
    pub dir: PathBuf,
    /// SemanticKITTI's calibration; the identity without projections for a nuScenes scene, whose poses are
    /// the sensor's already.
    pub calib: Calib,
    /// LiDAR-frame pose of each scan (scan i sensor frame -> scan 0 sensor frame).
    pub poses: Vec<Matrix4<f64>>,
    /// Timestamp of each scan in seconds.
    pub times: Vec<f64>,
    /// `velodyne/*.bin` files, sorted by name, or a scene's `.pcd.bin` files in time order; same length as
    /// `poses`.
    pub scan_files: Vec<PathBuf>,
    /// `labels/*.label` files (same stems as `scan_files`), if the sequence has a `labels/` folder; a
    /// nuScenes scene's `_lidarseg.bin` files, if its version is labelled.
    pub label_files: Option<Vec<PathBuf>>,
    pub format: ScanFormat,
    /// nuScenes: each scan's sample_data token (the name of its submission file); empty otherwise.
    pub tokens: Vec<String>,
}

impl Sequence {
    pub fn len(&self) -> usize {
        self.scan_files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scan_files.is_empty()
    }

    /// Sensor origin of scan `i` in the sequence frame (the translation of its LiDAR pose).
    pub fn origin(&self, i: usize) -> Vector3<f64> {
        self.poses[i].fixed_view::<3, 1>(0, 3).into_owned()
    }

    /// The label files, or an error naming the sequence when it has none (where ground truth is needed).
    pub fn labels(&self) -> Result<&[PathBuf], DatasetError> {
        self.label_files
            .as_deref()
            .ok_or_else(|| DatasetError::Unlabelled { path: self.dir.clone(), id: self.id.clone() })
    }
}

impl Sequence {
    /// Reads scan `i` (and its labels, if the sequence has them), checking labels against the point count.
    pub fn read_scan(&self, i: usize) -> Result<Scan, DatasetError> {
        let out_of_range =
            || DatasetError::mismatch(&self.dir, format!("scan index {i} out of range ({} scans)", self.len()));
        let bin = self.scan_files.get(i).ok_or_else(out_of_range)?;
        let points = match &self.format {
            ScanFormat::Kitti => kitti::read_bin(bin)?,
            ScanFormat::Nuscenes(_) => nuscenes::read_pcd(bin)?,
        };
        let labels = match &self.label_files {
            Some(files) => Some(self.read_labels_of(files.get(i).ok_or_else(out_of_range)?, points.len())?),
            None => None,
        };
        Ok(Scan { points, labels })
    }

    /// Reads a label file of this sequence's format that must cover `points` points, as raw label words.
    pub fn read_labels_of(&self, path: &Path, points: usize) -> Result<Vec<u32>, DatasetError> {
        match &self.format {
            ScanFormat::Kitti => kitti::read_labels(path, points),
            ScanFormat::Nuscenes(fine) => nuscenes::read_lidarseg(path, points, fine),
        }
    }

    /// Points of scan `i`, from its file's size (nothing is read).
    pub fn scan_len(&self, i: usize) -> Result<usize, DatasetError> {
        let bin = self.scan_files.get(i).ok_or_else(|| {
            DatasetError::mismatch(&self.dir, format!("scan index {i} out of range ({} scans)", self.len()))
        })?;
        match &self.format {
            ScanFormat::Kitti => kitti::read_bin_len(bin),
            ScanFormat::Nuscenes(_) => nuscenes::read_pcd_len(bin),
        }
    }

    /// Scan `i`'s name in the layout's output files: its `.bin` file's stem (`000123`), or its sample_data
    /// token for a nuScenes scan.
    pub fn scan_name(&self, i: usize) -> String {
        match self.tokens.get(i) {
            Some(t) => t.clone(),
            None => self.scan_files[i].file_stem().and_then(|s| s.to_str()).unwrap_or("scan").to_string(),
        }
    }
}

/// Which layout a dataset root is in.
#[derive(Clone, Debug)]
pub enum Layout {
    /// `ROOT/sequences/NN/...`.
    Kitti,
    /// The nuScenes devkit's, its tables read once.
    Nuscenes(std::sync::Arc<nuscenes::Index>),
}

/// A dataset root.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub info: DatasetInfo,
    pub layout: Layout,
}

impl Dataset {
    /// Opens `root`: the nuScenes devkit layout when it holds a `v1.0-*` folder and no `sequences/`, else the
    /// SemanticKITTI layout, taken to be real SemanticKITTI without a `less-dataset.toml`.
    pub fn open(root: impl AsRef<Path>) -> Result<Dataset, DatasetError> {
        let root = root.as_ref().to_path_buf();
        let seqs = root.join("sequences");
        if fs::symlink_metadata(root.join(INCOMPLETE_FILE)).is_ok() {
            return Err(DatasetError::Incomplete { root, marker: INCOMPLETE_FILE });
        }
        if !seqs.exists() && nuscenes::is_devkit_root(&root) {
            let index = nuscenes::Index::open(&root)?;
            let info = DatasetInfo {
                label_space: LabelSpace::Nuscenes,
                train: index.train.clone(),
                val: index.val.clone(),
                capture_hz: nuscenes::CAPTURE_HZ,
                label_hz: nuscenes::LABEL_HZ,
                source: format!("nuScenes ({}, devkit layout)", index.versions.join(" + ")),
            };
            return Ok(Dataset { root, info, layout: Layout::Nuscenes(std::sync::Arc::new(index)) });
        }
        let meta = fs::metadata(&seqs).map_err(DatasetError::io(&seqs))?;
        if !meta.is_dir() {
            return Err(DatasetError::mismatch(&seqs, "is not a folder (expected ROOT/sequences/NN/...)"));
        }
        let info_path = root.join(INFO_FILE);
        let info = match fs::read_to_string(&info_path) {
            Ok(text) => parse_info(&info_path, &text)?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => DatasetInfo::default(),
            Err(e) => return Err(DatasetError::Io { path: info_path, source: e }),
        };
        Ok(Dataset { root, info, layout: Layout::Kitti })
    }

    /// Folders under `sequences/`, sorted (hidden folders, a [`SequenceWriter`]'s unfinished output, are
    /// skipped), or the scenes of a nuScenes root.
    pub fn sequence_ids(&self) -> Vec<String> {
        if let Layout::Nuscenes(index) = &self.layout {
            return index.scene_names();
        }
        let Ok(entries) = fs::read_dir(self.root.join("sequences")) else { return Vec::new() };
        let mut ids: Vec<String> = entries
            .flatten()
            .filter(|e| e.path().is_dir())
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|name| !name.starts_with('.'))
            .collect();
        ids.sort();
        ids
    }

    /// Opens the sequences `ids` (a split: `info.train` or `info.val`); every one must be on disk, and the
    /// error names all that are not.
    pub fn split_sequences(&self, ids: &[String]) -> Result<Vec<Sequence>, DatasetError> {
        let available = self.sequence_ids();
        let missing: Vec<String> = ids.iter().filter(|id| !available.contains(id)).cloned().collect();
        if !missing.is_empty() {
            return Err(DatasetError::MissingSplitSequences { root: self.root.clone(), missing, available });
        }
        ids.iter().map(|id| self.sequence(id)).collect()
    }

    /// Like [`Dataset::split_sequences`], where every sequence must also have labels (statistics, training,
    /// evaluation).
    pub fn labelled_sequences(&self, ids: &[String]) -> Result<Vec<Sequence>, DatasetError> {
        let seqs = self.split_sequences(ids)?;
        for s in &seqs {
            s.labels()?;
        }
        Ok(seqs)
    }

    /// Opens sequence `id`: reads its calib, poses (converted to LiDAR poses) and times and lists its scans.
    pub fn sequence(&self, id: &str) -> Result<Sequence, DatasetError> {
        let available = self.sequence_ids();
        if !available.iter().any(|s| s == id) {
            return Err(DatasetError::MissingSequence { root: self.root.clone(), id: id.into(), available });
        }
        if let Layout::Nuscenes(index) = &self.layout {
            return self.scene(index, id, false);
        }
        let dir = self.root.join("sequences").join(id);
        let calib = kitti::read_calib(&dir.join("calib.txt"))?;
        let poses_path = dir.join("poses.txt");
        let camera_poses = kitti::read_poses(&poses_path)?;
        let times_path = dir.join("times.txt");
        let times = kitti::read_times(&times_path)?;
        let velodyne = dir.join("velodyne");
        let scan_files = list_bins(&velodyne)?;

        let labels_dir = dir.join("labels");
        let label_files = if has_labels(&labels_dir)? {
            let mut files = Vec::with_capacity(scan_files.len());
            for scan in &scan_files {
                let mut name: OsString = scan.file_stem().unwrap_or_default().to_owned();
                name.push(".label");
                let label = labels_dir.join(name);
                if fs::symlink_metadata(&label).is_err() {
                    return Err(DatasetError::mismatch(
                        &label,
                        format!("missing: labels/ exists but has no label file for {}", scan.display()),
                    ));
                }
                kitti::regular_file_len(&label)?;
                files.push(label);
            }
            Some(files)
        } else {
            None
        };

        let n = scan_files.len();
        if camera_poses.len() != n {
            return Err(DatasetError::mismatch(
                &poses_path,
                format!("has {} poses but {} has {n} scans", camera_poses.len(), velodyne.display()),
            ));
        }
        if times.len() != n {
            return Err(DatasetError::mismatch(
                &times_path,
                format!("has {} times but {} has {n} scans", times.len(), velodyne.display()),
            ));
        }
        let tr_inv = affine_inverse(&calib.tr)
            .ok_or_else(|| DatasetError::mismatch(&dir.join("calib.txt"), "Tr is not invertible"))?;
        let poses = camera_poses.iter().map(|p| tr_inv * p * calib.tr).collect();
        Ok(Sequence {
            id: id.into(),
            dir,
            calib,
            poses,
            times,
            scan_files,
            label_files,
            format: ScanFormat::Kitti,
            tokens: Vec::new(),
        })
    }

    /// Every LiDAR frame of sequence `id`, unlabelled, in the frame of its first labelled scan: the 20 Hz
    /// sweeps between nuScenes key frames (and the key frames), or a synthetic dataset's `sweeps/` sequence of
    /// the same id; `None` where the dataset has no sweeps.
    pub fn sweeps(&self, id: &str) -> Result<Option<Sequence>, DatasetError> {
        match &self.layout {
            Layout::Nuscenes(index) => self.scene(index, id, true).map(Some),
            Layout::Kitti => {
                let root = self.root.join("sweeps");
                if !root.join("sequences").is_dir() {
                    return Ok(None);
                }
                let mut seq = Dataset::open(&root)?.sequence(id)?;
                seq.label_files = None;
                Ok(Some(seq))
            }
        }
    }

    /// A nuScenes scene as a sequence; its files are checked to be there (each scan's and label's size).
    fn scene(&self, index: &nuscenes::Index, id: &str, sweeps: bool) -> Result<Sequence, DatasetError> {
        let cut = index.frames(id, sweeps).ok_or_else(|| DatasetError::MissingSequence {
            root: self.root.clone(),
            id: id.into(),
            available: index.scene_names(),
        })?;
        for f in cut.files.iter().chain(cut.labels.iter().flatten()) {
            kitti::regular_file_len(f)?;
        }
        Ok(Sequence {
            id: id.into(),
            dir: self.root.clone(),
            calib: Calib { tr: Matrix4::identity(), projections: Vec::new() },
            poses: cut.poses,
            times: cut.times,
            scan_files: cut.files,
            label_files: cut.labels,
            format: ScanFormat::Nuscenes(cut.fine),
            tokens: cut.tokens,
        })
    }

    /// Writes `ROOT/less-dataset.toml`.
    pub fn write_info(root: &Path, info: &DatasetInfo) -> Result<(), DatasetError> {
        let path = root.join(INFO_FILE);
        let text = toml::to_string(info).map_err(|e| DatasetError::invalid(&path, e.to_string()))?;
        kitti::write_atomic(&path, text.as_bytes())
    }
}

fn parse_info(path: &Path, text: &str) -> Result<DatasetInfo, DatasetError> {
    toml::from_str(text).map_err(|e| {
        let (line, message) = match e.span() {
            Some(span) => {
                let before = &text.as_bytes()[..span.start.min(text.len())];
                let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
                let column = before.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
                (line, format!("column {column}: {}", e.message().trim()))
            }
            None => (0, e.message().trim().to_string()),
        };
        let message = message.replace('\n', "; ");
        DatasetError::parse(path, line, message)
    })
}

/// Whether a sequence has labels: a `labels` folder. No `labels` at all means unlabelled (test sequences);
/// a `labels` that is a file or a link that cannot be followed is an error, not "unlabelled", since
/// dropping ground truth silently would change every statistic computed from it.
fn has_labels(labels_dir: &Path) -> Result<bool, DatasetError> {
    match fs::metadata(labels_dir) {
        Ok(m) if m.is_dir() => Ok(true),
        Ok(_) => Err(DatasetError::mismatch(
            labels_dir,
            "is not a folder: labels must be labels/NNNNNN.label files (remove it for an unlabelled sequence)",
        )),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound && fs::symlink_metadata(labels_dir).is_err() => Ok(false),
        Err(e) => Err(DatasetError::mismatch(labels_dir, format!("cannot be opened as the labels folder: {e}"))),
    }
}

/// `velodyne/*.bin`, sorted by file name (scan order). Each must be a regular file (after following links):
/// skipping a bad one would shift every later scan against its pose.
fn list_bins(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut files = Vec::new();
    for entry in fs::read_dir(dir).map_err(DatasetError::io(dir))? {
        let path = entry.map_err(DatasetError::io(dir))?.path();
        if path.extension().is_some_and(|e| e == "bin") {
            kitti::regular_file_len(&path)?;
            files.push(path);
        }
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    Ok(files)
}

/// Inverse of an affine 4x4 that keeps the bottom row exactly 0 0 0 1, so converted poses stay writable.
pub(crate) fn affine_inverse(m: &Matrix4<f64>) -> Option<Matrix4<f64>> {
    let linear: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let inv = linear.try_inverse()?;
    let t = -(inv * m.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&inv);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Writes one sequence scan by scan, as a simulator produces them.
///
/// Output goes to the hidden folder `sequences/.ID.partial` and is renamed to `sequences/ID` by
/// [`SequenceWriter::finish`], so a killed run never leaves a sequence that opens but is incomplete; the next
/// `create` for the same id discards the leftover.
#[derive(Debug)]
pub struct SequenceWriter {
    final_dir: PathBuf,
    staging: PathBuf,
    calib: Calib,
    tr_inv: Matrix4<f64>,
    /// Scan index -> whether it has labels.
    written: BTreeMap<usize, bool>,
}

impl SequenceWriter {
    /// Largest index whose `{index:06}` name still sorts in scan order.
    pub const MAX_INDEX: usize = 999_999;

    /// Starts sequence `id` under `root`; refuses to overwrite an existing sequence.
    pub fn create(root: &Path, id: &str, calib: Calib) -> Result<SequenceWriter, DatasetError> {
        let seqs = root.join("sequences");
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return Err(DatasetError::invalid(&seqs, format!("sequence id {id:?} is not a plain folder name")));
        }
        let final_dir = seqs.join(id);
        if final_dir.exists() {
            return Err(DatasetError::mismatch(&final_dir, "already exists; remove it to write the sequence again"));
        }
        let staging = seqs.join(format!(".{id}.partial"));
        if staging.exists() {
            fs::remove_dir_all(&staging).map_err(DatasetError::io(&staging))?;
        }
        let velodyne = staging.join("velodyne");
        fs::create_dir_all(&velodyne).map_err(DatasetError::io(&velodyne))?;
        // Written now so that a bad Tr fails before any scan is simulated.
        if let Err(e) = kitti::write_calib(&staging.join("calib.txt"), &calib) {
            let _ = fs::remove_dir_all(&staging);
            return Err(e);
        }
        let tr_inv = affine_inverse(&calib.tr)
            .ok_or_else(|| DatasetError::invalid(&staging.join("calib.txt"), "Tr is not invertible"))?;
        Ok(SequenceWriter { final_dir, staging, calib, tr_inv, written: BTreeMap::new() })
    }

    /// Writes `velodyne/{index:06}.bin` and, if the scan has labels, `labels/{index:06}.label`.
    pub fn write_scan(&mut self, index: usize, scan: &Scan) -> Result<(), DatasetError> {
        let bin = self.staging.join("velodyne").join(format!("{index:06}.bin"));
        if index > Self::MAX_INDEX {
            return Err(DatasetError::invalid(&bin, format!("index {index} > {}", Self::MAX_INDEX)));
        }
        if self.written.contains_key(&index) {
            return Err(DatasetError::invalid(&bin, format!("scan {index} written twice")));
        }
        if let Some(labels) = &scan.labels {
            let path = self.staging.join("labels").join(format!("{index:06}.label"));
            if labels.len() != scan.points.len() {
                return Err(DatasetError::LabelLength { path, labels: labels.len(), points: scan.points.len() });
            }
            kitti::write_labels(&path, labels)?;
        }
        kitti::write_bin(&bin, &scan.points)?;
        self.written.insert(index, scan.labels.is_some());
        Ok(())
    }

    /// Writes `times.txt` and `poses.txt` (LiDAR poses `L` stored as camera poses `Tr * L * inv(Tr)`, the
    /// devkit convention) and moves the sequence to its final name.
    pub fn finish(self, lidar_poses: &[Matrix4<f64>], times: &[f64]) -> Result<(), DatasetError> {
        let n = self.written.len();
        let velodyne = self.staging.join("velodyne");
        if let Some(missing) = (0..n).find(|i| !self.written.contains_key(i)) {
            return Err(DatasetError::mismatch(&velodyne, format!("{n} scans written but scan {missing} is missing")));
        }
        let poses_path = self.staging.join("poses.txt");
        if lidar_poses.len() != n {
            return Err(DatasetError::mismatch(
                &poses_path,
                format!("{} poses given for {n} scans", lidar_poses.len()),
            ));
        }
        let times_path = self.staging.join("times.txt");
        if times.len() != n {
            return Err(DatasetError::mismatch(&times_path, format!("{} times given for {n} scans", times.len())));
        }
        let labelled = self.written.values().filter(|&&l| l).count();
        if labelled != 0 && labelled != n {
            let unlabelled = self.written.iter().find(|(_, &l)| !l).map_or(0, |(&i, _)| i);
            return Err(DatasetError::mismatch(
                &self.staging.join("labels"),
                format!("{labelled} of {n} scans have labels (scan {unlabelled} has none): all or none must"),
            ));
        }
        let camera: Vec<Matrix4<f64>> = lidar_poses.iter().map(|l| self.calib.tr * l * self.tr_inv).collect();
        kitti::write_times(&times_path, times)?;
        kitti::write_poses(&poses_path, &camera)?;
        if self.final_dir.exists() {
            return Err(DatasetError::mismatch(&self.final_dir, "appeared while writing; not overwritten"));
        }
        fs::rename(&self.staging, &self.final_dir).map_err(DatasetError::io(&self.final_dir))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

    /// `Tr` of SemanticKITTI sequence 00.
    #[rustfmt::skip]
    fn kitti_tr() -> Matrix4<f64> {
        Matrix4::new(
            4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
            -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
            9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01,
            0.0, 0.0, 0.0, 1.0,
        )
    }

    fn calib() -> Calib {
        let p0 = [718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0];
        Calib { tr: kitti_tr(), projections: vec![p0] }
    }

    fn pose(t: [f64; 3], roll: f64, pitch: f64, yaw: f64) -> Matrix4<f64> {
        Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
            .to_homogeneous()
    }

    fn poses() -> Vec<Matrix4<f64>> {
        vec![pose([0.0, 0.0, 0.0], 0.0, 0.0, 0.0), pose([5.3, -1.2, 0.15], 0.01, -0.02, 0.7)]
    }

    fn scans() -> Vec<Scan> {
        vec![
            Scan {
                points: vec![[1.0, 2.0, -0.5, 0.25], [-30.125, 1e-7, 3.0, 1.0]],
                labels: Some(vec![40, 10 | (7 << 16)]),
            },
            Scan { points: vec![[0.1, 0.2, 0.3, 0.0]; 3], labels: Some(vec![72, 50, 0]) },
        ]
    }

    fn write_sequence(root: &Path) {
        let mut w = SequenceWriter::create(root, "00", calib()).unwrap();
        for (i, s) in scans().iter().enumerate() {
            w.write_scan(i, s).unwrap();
        }
        w.finish(&poses(), &[0.0, 0.1]).unwrap();
    }

    fn name_in(e: &DatasetError, name: &str) {
        let msg = e.to_string();
        assert!(msg.contains(name), "message {msg:?} lacks {name:?}");
    }

    #[test]
    fn sequence_round_trip() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        let info = DatasetInfo { label_space: LabelSpace::Nuscenes, source: "test".into(), ..Default::default() };
        Dataset::write_info(d.path(), &info).unwrap();

        let ds = Dataset::open(d.path()).unwrap();
        assert_eq!(ds.info, info);
        assert_eq!(ds.sequence_ids(), vec!["00"]);
        let seq = ds.sequence("00").unwrap();
        assert_eq!(seq.len(), 2);
        assert_eq!(seq.calib, calib());
        assert_eq!(seq.times, vec![0.0, 0.1]);
        for (a, b) in seq.poses.iter().zip(poses()) {
            assert!((a - b).abs().max() < 1e-9, "{a} vs {b}");
        }
        for (i, want) in scans().iter().enumerate() {
            let got = seq.read_scan(i).unwrap();
            let bits = |s: &Scan| s.points.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(want));
            assert_eq!(got.labels, want.labels);
        }
        assert!(matches!(seq.read_scan(2), Err(DatasetError::Mismatch { .. })));
    }

    #[test]
    fn pose_convention_maps_scans_to_world() {
        let d = tempfile::tempdir().unwrap();
        let world = Point3::new(12.5, -3.25, 1.75);
        let lidar = vec![pose([2.0, 1.0, 0.3], 0.02, 0.01, 0.4), pose([7.5, -2.0, 0.5], -0.03, 0.02, -1.1)];
        let mut w = SequenceWriter::create(d.path(), "03", calib()).unwrap();
        for (i, l) in lidar.iter().enumerate() {
            let p = l.try_inverse().unwrap().transform_point(&world);
            w.write_scan(i, &Scan { points: vec![[p.x as f32, p.y as f32, p.z as f32, 0.5]], labels: None }).unwrap();
        }
        w.finish(&lidar, &[0.0, 0.1]).unwrap();
        // The file must hold camera poses, not the LiDAR ones.
        let raw = kitti::read_poses(&d.path().join("sequences/03/poses.txt")).unwrap();
        assert!((raw[0] - lidar[0]).abs().max() > 1e-3);

        let seq = Dataset::open(d.path()).unwrap().sequence("03").unwrap();
        assert!(seq.label_files.is_none());
        for i in 0..2 {
            let [x, y, z, _] = seq.read_scan(i).unwrap().points[0];
            let back = seq.poses[i].transform_point(&Point3::new(x as f64, y as f64, z as f64));
            assert!((back - world).norm() < 1e-5, "scan {i}: {back} vs {world}");
        }
        assert!((seq.origin(1) - Vector3::new(7.5, -2.0, 0.5)).norm() < 1e-9);
    }

    #[test]
    fn missing_sequence_lists_available() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        fs::create_dir_all(d.path().join("sequences/05")).unwrap();
        let e = Dataset::open(d.path()).unwrap().sequence("08").unwrap_err();
        assert!(matches!(&e, DatasetError::MissingSequence { available, .. } if available == &["00", "05"]), "{e:?}");
        name_in(&e, "00, 05");
        name_in(&e, "\"08\"");
        name_in(&e, &d.path().display().to_string());
    }

    #[test]
    fn poses_count_differs_from_scans() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        let path = d.path().join("sequences/00/poses.txt");
        kitti::write_poses(&path, &[Matrix4::identity()]).unwrap();
        let e = Dataset::open(d.path()).unwrap().sequence("00").unwrap_err();
        assert!(matches!(e, DatasetError::Mismatch { .. }), "{e:?}");
        name_in(&e, "poses.txt");
        name_in(&e, "1 poses");
    }

    #[test]
    fn labels_folder_missing_one_file() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        fs::remove_file(d.path().join("sequences/00/labels/000001.label")).unwrap();
        let e = Dataset::open(d.path()).unwrap().sequence("00").unwrap_err();
        assert!(matches!(e, DatasetError::Mismatch { .. }), "{e:?}");
        name_in(&e, "000001.label");
    }

    #[test]
    fn a_labels_file_is_an_error_not_an_unlabelled_sequence() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        let labels = d.path().join("sequences/00/labels");
        fs::remove_dir_all(&labels).unwrap();
        fs::write(&labels, "not a folder").unwrap();
        let e = Dataset::open(d.path()).unwrap().sequence("00").unwrap_err();
        assert!(matches!(e, DatasetError::Mismatch { .. }), "{e:?}");
        name_in(&e, "labels");
        name_in(&e, "not a folder");
        // Without labels at all the sequence opens, unlabelled, and says so where labels are needed.
        fs::remove_file(&labels).unwrap();
        let ds = Dataset::open(d.path()).unwrap();
        let seq = ds.sequence("00").unwrap();
        assert!(seq.label_files.is_none());
        let e = seq.labels().unwrap_err();
        assert!(matches!(&e, DatasetError::Unlabelled { id, .. } if id == "00"), "{e:?}");
        name_in(&e, "sequence 00");
        let e = ds.labelled_sequences(&["00".to_string()]).unwrap_err();
        assert!(matches!(e, DatasetError::Unlabelled { .. }), "{e:?}");
        assert_eq!(ds.split_sequences(&["00".to_string()]).unwrap().len(), 1);
    }

    #[test]
    fn a_bad_scan_entry_is_named_not_counted_against_the_poses() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        let extra = d.path().join("sequences/00/velodyne/000002.bin");
        fs::create_dir(&extra).unwrap();
        let ds = Dataset::open(d.path()).unwrap();
        let e = ds.sequence("00").unwrap_err();
        assert!(matches!(e, DatasetError::NotAFile { kind: "a folder", .. }), "{e:?}");
        name_in(&e, "000002.bin");
        fs::remove_dir(&extra).unwrap();
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&extra, &extra).unwrap();
            let e = ds.sequence("00").unwrap_err();
            name_in(&e, "000002.bin");
            name_in(&e, "symbolic link");
            fs::remove_file(&extra).unwrap();
            std::os::unix::fs::symlink("/dev/zero", &extra).unwrap();
            let e = ds.sequence("00").unwrap_err();
            assert!(matches!(e, DatasetError::NotAFile { kind: "a character device", .. }), "{e:?}");
            fs::remove_file(&extra).unwrap();
            // A label file that is a folder is named too.
            let label = d.path().join("sequences/00/labels/000001.label");
            fs::remove_file(&label).unwrap();
            fs::create_dir(&label).unwrap();
            let e = ds.sequence("00").unwrap_err();
            assert!(matches!(e, DatasetError::NotAFile { .. }), "{e:?}");
            name_in(&e, "000001.label");
        }
    }

    #[test]
    fn a_missing_split_sequence_is_an_error_naming_every_missing_id() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        let ds = Dataset::open(d.path()).unwrap();
        let ids: Vec<String> = ["00", "01", "08"].iter().map(|s| s.to_string()).collect();
        let e = ds.split_sequences(&ids).unwrap_err();
        assert!(matches!(&e, DatasetError::MissingSplitSequences { missing, .. } if missing == &["01", "08"]), "{e:?}");
        name_in(&e, "01, 08");
        name_in(&e, &d.path().display().to_string());
        name_in(&e, "available: 00");
        assert!(matches!(ds.labelled_sequences(&ids), Err(DatasetError::MissingSplitSequences { .. })));
        assert_eq!(ds.labelled_sequences(&ids[..1]).unwrap()[0].id, "00");
    }

    #[test]
    fn a_root_with_the_incomplete_marker_is_refused() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        fs::write(d.path().join(INCOMPLETE_FILE), "").unwrap();
        let e = Dataset::open(d.path()).unwrap_err();
        assert!(matches!(e, DatasetError::Incomplete { .. }), "{e:?}");
        name_in(&e, "incomplete synthetic dataset");
        name_in(&e, "delete it and simulate again");
        fs::remove_file(d.path().join(INCOMPLETE_FILE)).unwrap();
        assert_eq!(Dataset::open(d.path()).unwrap().info, DatasetInfo::default());
    }

    #[test]
    fn info_with_unknown_field_reports_line() {
        let d = tempfile::tempdir().unwrap();
        write_sequence(d.path());
        Dataset::write_info(d.path(), &DatasetInfo::default()).unwrap();
        let path = d.path().join(INFO_FILE);
        let mut text = fs::read_to_string(&path).unwrap();
        let line = text.lines().count() + 1;
        text.push_str("colour = \"red\"\n");
        fs::write(&path, text).unwrap();
        let e = Dataset::open(d.path()).unwrap_err();
        assert!(matches!(&e, DatasetError::Parse { line: l, .. } if *l == line), "{e:?}");
        name_in(&e, INFO_FILE);
        name_in(&e, &format!("line {line}"));
        name_in(&e, "colour");
    }

    #[test]
    fn open_defaults_to_semantickitti_and_needs_sequences() {
        let d = tempfile::tempdir().unwrap();
        let e = Dataset::open(d.path()).unwrap_err();
        assert!(matches!(e, DatasetError::Io { .. }), "{e:?}");
        name_in(&e, "sequences");
        write_sequence(d.path());
        assert_eq!(Dataset::open(d.path()).unwrap().info, DatasetInfo::default());
    }

    #[test]
    fn writer_refuses_incomplete_or_existing_sequences() {
        let d = tempfile::tempdir().unwrap();
        let s = scans();
        // A gap in the indices.
        let mut w = SequenceWriter::create(d.path(), "01", calib()).unwrap();
        w.write_scan(0, &s[0]).unwrap();
        w.write_scan(2, &s[1]).unwrap();
        assert!(matches!(w.finish(&poses(), &[0.0, 0.1]), Err(DatasetError::Mismatch { .. })));
        // Labels on some scans only; the leftover of the failed attempt is discarded.
        let mut w = SequenceWriter::create(d.path(), "01", calib()).unwrap();
        w.write_scan(0, &s[0]).unwrap();
        w.write_scan(1, &Scan { labels: None, ..s[1].clone() }).unwrap();
        assert!(matches!(w.finish(&poses(), &[0.0, 0.1]), Err(DatasetError::Mismatch { .. })));
        // Labels that do not match the points.
        let mut w = SequenceWriter::create(d.path(), "01", calib()).unwrap();
        let bad = Scan { labels: Some(vec![1]), ..s[1].clone() };
        assert!(matches!(w.write_scan(0, &bad), Err(DatasetError::LabelLength { labels: 1, points: 3, .. })));
        // Nothing unfinished is visible as a sequence.
        write_sequence(d.path());
        assert_eq!(Dataset::open(d.path()).unwrap().sequence_ids(), vec!["00"]);
        assert!(matches!(SequenceWriter::create(d.path(), "00", calib()), Err(DatasetError::Mismatch { .. })));
        let singular = Calib { tr: Matrix4::zeros(), projections: vec![] };
        assert!(SequenceWriter::create(d.path(), "02", singular).is_err());
    }
}

//! The nuScenes devkit-layout reader against a fixture written independently of it.

#[path = "common/nuscenes_fixture.rs"]
mod fixture;

use std::fs;
use std::path::Path;

use less_core::classes::{semantic, LabelSpace};
use less_core::dataset::{Dataset, DatasetError};
use nalgebra::Point3;
use serde_json::Value;

fn fixture() -> (tempfile::TempDir, fixture::Written) {
    let d = tempfile::tempdir().unwrap();
    let w = fixture::write(d.path());
    (d, w)
}

fn contains(e: &DatasetError, what: &str) {
    let m = e.to_string();
    assert!(m.contains(what), "{m:?} lacks {what:?}");
}

/// Rewrites one table of the fixture through `edit`.
fn edit_table(root: &Path, table: &str, edit: impl FnOnce(&mut Vec<Value>)) {
    let path = root.join(fixture::VERSION).join(format!("{table}.json"));
    let mut v: Vec<Value> = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
    edit(&mut v);
    fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
}

#[test]
fn scenes_open_as_sequences_of_key_frames_with_the_official_split() {
    let (d, w) = fixture();
    let ds = Dataset::open(d.path()).unwrap();
    assert_eq!(ds.info.label_space, LabelSpace::Nuscenes);
    assert_eq!(ds.sequence_ids(), fixture::SCENES);
    assert_eq!(ds.info.train, ["scene-0061"]);
    assert_eq!(ds.info.val, ["scene-0103", "scene-0916"]);
    assert_eq!((ds.info.capture_hz, ds.info.label_hz), (20.0, 2.0));
    for (s, name) in fixture::SCENES.iter().enumerate() {
        let seq = ds.sequence(name).unwrap();
        assert_eq!(seq.len(), fixture::KEY_FRAMES);
        assert_eq!(seq.tokens, w.key_tokens[s]);
        assert_eq!((0..seq.len()).map(|i| seq.scan_name(i)).collect::<Vec<_>>(), w.key_tokens[s]);
        let want: Vec<f64> = (0..fixture::KEY_FRAMES).map(|k| k as f64 * 0.5).collect();
        assert!(seq.times.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-9), "{:?}", seq.times);
        assert_eq!(seq.scan_len(1).unwrap(), w.points_per_frame);
    }
}

#[test]
fn poses_put_every_frame_in_the_first_key_frames_sensor_frame() {
    let (d, _) = fixture();
    let ds = Dataset::open(d.path()).unwrap();
    for (s, name) in fixture::SCENES.iter().enumerate() {
        let world = fixture::world(s);
        let first = fixture::sensor_to_world(s, 0);
        let seq = ds.sequence(name).unwrap();
        let sweeps = ds.sweeps(name).unwrap().unwrap();
        for (seq, frame_of) in [(&seq, fixture::key_frame as fn(usize) -> usize), (&sweeps, |f| f)] {
            for i in [0, seq.len() / 2, seq.len() - 1] {
                let scan = seq.read_scan(i).unwrap();
                for j in [0, 500, world.len() - 1] {
                    let [x, y, z, _] = scan.points[j];
                    let got = seq.poses[i].transform_point(&Point3::new(x as f64, y as f64, z as f64));
                    let want = first.apply_inverse(world[j].0);
                    let err = (got - Point3::from(want)).norm();
                    // f32 storage of points some 20 m away: about 1e-5 m.
                    assert!(err < 1e-4, "{name} frame {} point {j}: {got} vs {want:?}", frame_of(i));
                }
            }
        }
    }
}

#[test]
fn labels_map_by_category_name_not_by_the_usual_numbering() {
    let (d, w) = fixture();
    let ds = Dataset::open(d.path()).unwrap();
    let space = ds.info.label_space;
    let lut = space.lut();
    let seq = ds.sequence("scene-0061").unwrap();
    let mut counts = std::collections::BTreeMap::new();
    for i in 0..seq.len() {
        let scan = seq.read_scan(i).unwrap();
        let labels = scan.labels.unwrap();
        assert_eq!(labels.len(), w.points_per_frame);
        for l in labels {
            let c = lut[semantic(l) as usize];
            *counts.entry(if c == 0 { "ignore" } else { space.class_name(c) }).or_insert(0u64) += 1;
        }
        // Intensity 0..255 arrives as remission 0..1.
        assert!(scan.points.iter().all(|p| (0.0..=1.0).contains(&p[3])));
        assert_eq!(scan.points[255][3], 1.0);
    }
    assert_eq!(counts, w.class_points);
}

#[test]
fn sweeps_hold_every_lidar_frame_unlabelled_in_time_order() {
    let (d, w) = fixture();
    let ds = Dataset::open(d.path()).unwrap();
    let sw = ds.sweeps("scene-0103").unwrap().unwrap();
    assert_eq!(sw.len(), fixture::frames());
    assert_eq!(sw.tokens, w.all_tokens[1]);
    assert!(sw.label_files.is_none() && sw.read_scan(3).unwrap().labels.is_none());
    assert!(sw.times.windows(2).all(|t| (t[1] - t[0] - 0.05).abs() < 1e-9), "{:?}", sw.times);
    // The camera frames of the same samples are not LiDAR frames.
    assert!(sw.scan_files.iter().all(|f| f.to_string_lossy().contains("LIDAR_TOP")));
}

#[test]
fn a_label_file_of_the_wrong_length_is_named() {
    let (d, w) = fixture();
    let file = d.path().join(format!("lidarseg/{}/{}_lidarseg.bin", fixture::VERSION, w.key_tokens[0][2]));
    let mut bytes = fs::read(&file).unwrap();
    bytes.pop();
    fs::write(&file, bytes).unwrap();
    let seq = Dataset::open(d.path()).unwrap().sequence("scene-0061").unwrap();
    let e = seq.read_scan(2).unwrap_err();
    assert!(matches!(e, DatasetError::LabelLength { labels, points, .. } if labels + 1 == points), "{e:?}");
    contains(&e, &file.display().to_string());
}

#[test]
fn a_token_no_table_holds_is_named_with_its_table() {
    let (d, _) = fixture();
    let ghost = "ffffffffffffffffffffffffffffffff";
    edit_table(d.path(), "sample_data", |v| v[5]["ego_pose_token"] = ghost.into());
    let e = Dataset::open(d.path()).unwrap_err();
    contains(&e, "ego_pose.json");
    contains(&e, ghost);
}

#[test]
fn a_missing_sweep_is_named() {
    let (d, w) = fixture();
    // Its file gone: the key frames still open, the sweeps name the file.
    let ds = Dataset::open(d.path()).unwrap();
    let sweeps = ds.sweeps("scene-0061").unwrap().unwrap();
    let file = sweeps.scan_files[3].clone();
    fs::remove_file(&file).unwrap();
    assert_eq!(ds.sequence("scene-0061").unwrap().len(), fixture::KEY_FRAMES);
    let e = ds.sweeps("scene-0061").unwrap_err();
    contains(&e, &file.display().to_string());
    // Its record gone: the chain of frames breaks there, and the table is named.
    let gone = w.all_tokens[0][3].clone();
    edit_table(d.path(), "sample_data", |v| v.retain(|r| r["token"] != gone.as_str()));
    let e = Dataset::open(d.path()).unwrap_err();
    contains(&e, "sample_data.json");
    contains(&e, &gone);
    contains(&e, "missing sweep");
}

#[test]
fn a_category_without_index_is_refused() {
    let (d, _) = fixture();
    edit_table(d.path(), "category", |v| {
        v[17].as_object_mut().unwrap().remove("index");
    });
    let e = Dataset::open(d.path()).unwrap_err();
    contains(&e, "category.json");
    contains(&e, "vehicle.car");
    contains(&e, "no `index`");
}

#[test]
fn a_label_byte_category_json_does_not_list_is_refused() {
    let (d, w) = fixture();
    // Drop the category whose index the road's points carry.
    let road = fixture::index_of(fixture::CATEGORIES.iter().position(|c| c.0 == "flat.driveable_surface").unwrap());
    edit_table(d.path(), "category", |v| v.retain(|c| c["index"] != road as u64));
    let seq = Dataset::open(d.path()).unwrap().sequence("scene-0061").unwrap();
    let e = seq.read_scan(0).unwrap_err();
    contains(&e, &format!("{}_lidarseg.bin", w.key_tokens[0][0]));
    contains(&e, &format!("category index {road}"));
}

#[test]
fn a_scene_outside_the_official_split_is_refused() {
    let (d, _) = fixture();
    edit_table(d.path(), "scene", |v| v[1]["name"] = "scene-0001".into());
    let e = Dataset::open(d.path()).unwrap_err();
    contains(&e, "scene.json");
    contains(&e, "scene-0001");
}

#[test]
fn a_root_in_neither_layout_says_what_it_looked_for() {
    let d = tempfile::tempdir().unwrap();
    let e = Dataset::open(d.path()).unwrap_err();
    contains(&e, "sequences");
}

/// `v1.0-test` beside a labelled version: its scenes open unlabelled, in neither split, as the test eval set.
#[test]
fn a_test_version_beside_opens_unlabelled_as_the_test_set() {
    let (d, w) = fixture();
    let (mini, test) = (d.path().join(fixture::VERSION), d.path().join("v1.0-test"));
    fs::create_dir_all(&test).unwrap();
    for e in fs::read_dir(&mini).unwrap() {
        let p = e.unwrap().path();
        if p.file_name().unwrap() != "lidarseg.json" {
            fs::copy(&p, test.join(p.file_name().unwrap())).unwrap();
        }
    }
    // The test version holds one scene, renamed to the first of the official test list.
    let path = test.join("scene.json");
    let mut scenes: Vec<Value> = serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
    scenes.truncate(1);
    scenes[0]["name"] = "scene-0077".into();
    fs::write(&path, serde_json::to_vec(&scenes).unwrap()).unwrap();
    let ds = Dataset::open(d.path()).unwrap();
    assert_eq!(ds.sequence_ids(), ["scene-0061", "scene-0077", "scene-0103", "scene-0916"]);
    assert_eq!((ds.info.train.len(), ds.info.val.len()), (1, 2));
    let seq = ds.sequence("scene-0077").unwrap();
    assert!(seq.label_files.is_none());
    assert_eq!(seq.tokens, w.key_tokens[0]);
    let less_core::dataset::Layout::Nuscenes(index) = &ds.layout else { panic!("a devkit root") };
    assert_eq!(index.versions, ["v1.0-mini", "v1.0-test"]);
    assert_eq!(index.eval_set(&["scene-0077".into()]), Some("test"));
    assert_eq!(index.eval_set(&["scene-0103".into(), "scene-0916".into()]), Some("mini_val"));
    assert_eq!(index.eval_set(&["scene-0061".into(), "scene-0103".into()]), None, "two eval sets");
    // A test version with labels is not the official test split.
    fs::copy(mini.join("lidarseg.json"), test.join("lidarseg.json")).unwrap();
    contains(&Dataset::open(d.path()).unwrap_err(), "v1.0-test has labels");
}

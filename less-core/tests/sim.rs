//! Whole-pipeline checks of the synthetic benchmark on tiny configurations.

use std::path::Path;

use indicatif::ProgressBar;
use less_core::dataset::Dataset;
use less_core::sim::{self, Flavour, RunProfile, SequenceSpec, SimConfig};
use less_core::stats::class_stats;

mod common;

fn tiny(flavour: Flavour) -> SimConfig {
    tiny_edition(flavour, sim::SIM_VERSION)
}

fn tiny_edition(flavour: Flavour, edition: u32) -> SimConfig {
    let mut cfg = SimConfig::preset_edition(flavour, RunProfile::Quick, edition).unwrap();
    cfg.train = vec![SequenceSpec::new("00", 3)];
    cfg.val = vec![SequenceSpec::new("08", 2)];
    cfg
}

fn files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_config_and_seed_give_the_same_bytes() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = tiny(Flavour::Kitti);
    sim::simulate(&cfg, a.path(), &ProgressBar::hidden()).unwrap();
    sim::simulate(&cfg, b.path(), &ProgressBar::hidden()).unwrap();
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(fa.len(), 5 * 2 + 2 * 3 + 2, "5 scans x (bin + label), 3 text files per sequence, 2 root files");
    for ((na, ba), (nb, bb)) in fa.iter().zip(&fb) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between two runs");
    }
    // A different seed gives a different world.
    let c = tempfile::tempdir().unwrap();
    let mut other = cfg.clone();
    other.seed += 1;
    sim::simulate(&other, c.path(), &ProgressBar::hidden()).unwrap();
    let fc = files(c.path());
    let bin =
        |f: &[(String, Vec<u8>)]| f.iter().find(|(n, _)| n.ends_with("00/velodyne/000000.bin")).unwrap().1.clone();
    assert_ne!(bin(&fa), bin(&fc));
}

#[test]
fn written_data_reads_back_through_the_dataset_reader() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny(Flavour::Nuscenes);
    sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.info.label_space, less_core::LabelSpace::Nuscenes);
    assert_eq!(ds.info.val, vec!["08".to_string()]);
    assert_eq!(ds.info.label_hz, 2.0);
    let seq = ds.sequence("00").unwrap();
    assert_eq!(seq.len(), 3);
    // Key frames at 2 Hz: half a second apart, and the ego moved between them.
    assert!((seq.times[1] - seq.times[0] - 0.5).abs() < 1e-9);
    assert!((seq.origin(2) - seq.origin(0)).norm() > 1.0);
    // nuScenes-like scans hold about 26k to 34k points (HDL-32E).
    let scan = seq.read_scan(0).unwrap();
    assert!((15_000..40_000).contains(&scan.len()), "{} points", scan.len());
}

#[test]
fn a_kitti64_scan_has_about_120k_points_in_the_sensor_frame() {
    let cfg = SimConfig::preset(Flavour::Kitti, RunProfile::Default);
    let sensor = cfg.sensor.sensor();
    let drive = sim::Drive { duration_s: 2.0, showcase: true, edition: cfg.edition, min_instances: None };
    let mut world = sim::World::generate(3, &cfg.style, &drive);
    let statics = sim::scene::Scene::new(std::mem::take(&mut world.statics));
    let pose = sim::sensor_pose(&world, &sensor, 0.0);
    let scan = sim::cast_scan(&world, &statics, &sensor, cfg.flavour, &pose, 0.0, 1);
    assert!((60_000..135_000).contains(&scan.len()), "{} points", scan.len());
    // Points are in the sensor frame: the ground lies about 1.73 m below it, ranges within the sensor's.
    let mut below: Vec<f32> = scan.points.iter().filter(|p| p[0].hypot(p[1]) < 8.0).map(|p| p[2]).collect();
    below.sort_by(|a, b| a.total_cmp(b));
    let median = below[below.len() / 2];
    assert!((-1.9..-1.4).contains(&median), "median height near the car {median}");
    assert!(scan.points.iter().all(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() <= 121.0));
    assert!(scan.points.iter().all(|p| (0.0..=1.0).contains(&p[3])));
}

#[test]
fn every_class_occurs_in_the_quick_profile() {
    let cache = tempfile::tempdir().unwrap();
    for flavour in [Flavour::Kitti, Flavour::Nuscenes] {
        let cfg = SimConfig::preset(flavour, RunProfile::Quick);
        let root = sim::ensure_dataset(&cfg, cache.path(), &ProgressBar::hidden()).unwrap();
        // A second call finds the finished dataset instead of generating it again.
        assert_eq!(sim::ensure_dataset(&cfg, cache.path(), &ProgressBar::hidden()).unwrap(), root);
        let ds = Dataset::open(&root).unwrap();
        let seqs: Vec<String> = ds.info.train.iter().chain(&ds.info.val).cloned().collect();
        let stats = class_stats(&ds, &seqs, &ProgressBar::hidden()).unwrap();
        let space = ds.info.label_space;
        for id in 1..=space.num_classes() as u8 {
            assert!(stats.per_class[id as usize] > 0, "{flavour:?}: no {} points", space.class_name(id));
        }
        // Moving objects are counted within their class (SemanticKITTI's moving-* ids; nuScenes has none).
        let car = space.class_id("car").unwrap() as usize;
        let road =
            space.class_id(if flavour == Flavour::Kitti { "road" } else { "drivable-surface" }).unwrap() as usize;
        assert_eq!(stats.moving[road], 0);
        match flavour {
            Flavour::Kitti => {
                // The showcase's truck drives and the floor's park; riders always ride.
                let truck = space.class_id("truck").unwrap() as usize;
                assert!(stats.moving[truck] > 0 && stats.moving[truck] < stats.per_class[truck], "{:?}", stats.moving);
                let rider = space.class_id("bicyclist").unwrap() as usize;
                assert_eq!(stats.moving[rider], stats.per_class[rider]);
                assert!(stats.moving[car] < stats.per_class[car]);
            }
            Flavour::Nuscenes => assert!(stats.moving.iter().all(|&m| m == 0)),
        }
        // Ground dominates and bicycles are rare, as in Table 1.
        let road = stats.count(space, if flavour == Flavour::Kitti { "road" } else { "drivable-surface" }).unwrap();
        assert!(road > 20 * stats.count(space, "bicycle").unwrap());
    }
}

/// Fusing scans with the ego poses keeps static things in place and smears moving ones. Two scans two seconds
/// apart, in the world frame: most points of a parked vehicle seen in both lie within 0.5 m of a point of the
/// same vehicle in the other scan (its surface stayed where it was); almost none of a moving vehicle's do (it
/// drove 7 m or more).
#[test]
fn fusion_blurs_movers_and_keeps_statics_fixed() {
    use less_core::classes::{instance, semantic};
    use std::collections::BTreeMap;
    let (_dir, ds) = common::quick_kitti(&[("00", 21)], &[]);
    let seq = ds.sequence("00").unwrap();
    // (raw id, instance) -> world points in scan 0 and in scan 20
    let mut pts: BTreeMap<(u16, u16), [Vec<[f64; 3]>; 2]> = BTreeMap::new();
    for (slot, i) in [0usize, 20].into_iter().enumerate() {
        let scan = seq.read_scan(i).unwrap();
        for (p, &w) in scan.points.iter().zip(scan.labels.as_ref().unwrap()) {
            if instance(w) == 0 {
                continue;
            }
            let q = seq.poses[i] * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            pts.entry((semantic(w), instance(w))).or_default()[slot].push([q[0], q[1], q[2]]);
        }
    }
    let matched = |a: &[[f64; 3]], b: &[[f64; 3]]| {
        let near = |p: &[f64; 3]| b.iter().any(|q| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>() < 0.25);
        a.iter().filter(|p| near(p)).count() as f64 / a.len() as f64
    };
    let (mut statics, mut movers) = (0, 0);
    for ((raw, inst), [a, b]) in &pts {
        if a.len() < 20 || b.len() < 20 {
            continue; // not seen well in both scans
        }
        let m = matched(a, b).max(matched(b, a));
        match raw {
            10 | 18 | 20 => {
                statics += 1;
                assert!(m > 0.5, "parked vehicle {raw}/{inst}: only {:.0}% of its points stay put", 100.0 * m);
            }
            252 | 253 | 255 | 257 | 258 | 259 => {
                movers += 1;
                assert!(m < 0.1, "moving agent {raw}/{inst}: {:.0}% of its points stay put", 100.0 * m);
            }
            _ => {}
        }
    }
    assert!(statics >= 1 && movers >= 1, "the showcase street has parked and moving vehicles ({statics}, {movers})");
}

/// nuScenes-like sweeps: 20 Hz captures, every tenth one the labelled key frame, written as an unlabelled
/// SemanticKITTI-layout dataset under `sweeps/` whose poses share the key frames' frame.
#[test]
fn sweeps_are_written_between_key_frames() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(Flavour::Nuscenes);
    cfg.sweeps = true;
    cfg.val = vec![];
    sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).unwrap();
    let keys = Dataset::open(dir.path()).unwrap().sequence("00").unwrap();
    let sweeps_ds = Dataset::open(dir.path().join("sweeps")).unwrap();
    let sweeps = sweeps_ds.sequence("00").unwrap();
    assert_eq!(keys.len(), 3);
    assert_eq!(sweeps.len(), 30, "ten 20 Hz sweeps per 2 Hz key frame");
    assert!(sweeps.label_files.is_none());
    for k in 0..3 {
        let (a, b) = (keys.read_scan(k).unwrap(), sweeps.read_scan(10 * k).unwrap());
        assert_eq!(a.points, b.points, "sweep {} is key frame {k}", 10 * k);
        assert!((keys.times[k] - sweeps.times[10 * k]).abs() < 1e-9);
        assert!((keys.poses[k] - sweeps.poses[10 * k]).abs().max() < 1e-6);
    }
    assert!((sweeps.times[1] - 0.05).abs() < 1e-9);
    // Between key frames the ego moves on: sweep 5 lies between key frames 0 and 1.
    let x = |s: &less_core::dataset::Sequence, i: usize| s.origin(i).x;
    assert!(x(&sweeps, 5) != x(&keys, 0) && x(&sweeps, 5) != x(&keys, 1));
}

/// A simulation that stops after its first sequence leaves a root that does not open as real SemanticKITTI
/// (it holds no `less-dataset.toml`, which would otherwise mean exactly that).
#[test]
fn a_simulation_stopped_half_way_does_not_open() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(Flavour::Kitti);
    // An id the writer refuses: the run fails after sequence 00 is complete, as a killed one would stop.
    cfg.val = vec![SequenceSpec::new("not a folder name", 1)];
    assert!(sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).is_err());
    assert!(dir.path().join("sequences/00/velodyne/000002.bin").is_file());
    assert!(!dir.path().join(less_core::dataset::INFO_FILE).exists());
    let e = Dataset::open(dir.path()).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("incomplete synthetic dataset") && msg.contains("delete it and simulate again"), "{msg}");
    assert!(msg.contains(&dir.path().display().to_string()), "{msg}");
    // A finished run opens, with its own label space and split, and leaves no marker.
    let done = tempfile::tempdir().unwrap();
    sim::simulate(&tiny(Flavour::Kitti), done.path(), &ProgressBar::hidden()).unwrap();
    assert!(!done.path().join(less_core::dataset::INCOMPLETE_FILE).exists());
    assert_eq!(Dataset::open(done.path()).unwrap().info.val, vec!["08"]);
}

/// SHA-256 over every file (path and bytes, in path order) of a generated dataset.
fn digest(root: &Path) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for (name, bytes) in files(root) {
        h.update(name.as_bytes());
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// A frozen edition writes the bytes it always wrote and keeps its presets' cache keys: `digests` per flavour
/// of a tiny config (its validation drive floored at `floor` objects per class where given), `keys` the first
/// 16 hex digits of each preset's hash.
fn assert_frozen(
    edition: u32,
    floor: Option<u32>,
    digests: [(Flavour, &str); 2],
    keys: [(Flavour, RunProfile, &str); 4],
) {
    for (flavour, want) in digests {
        let mut cfg = tiny_edition(flavour, edition);
        cfg.val[0].min_instances = floor;
        let dir = tempfile::tempdir().unwrap();
        sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).unwrap();
        assert_eq!(digest(dir.path()), want, "edition {edition}, {flavour:?}");
    }
    for (flavour, profile, key) in keys {
        let cfg = SimConfig::preset_edition(flavour, profile, edition).unwrap();
        assert_eq!(&cfg.hash()[..16], key, "edition {edition}, {flavour:?} {profile:?}");
    }
}

/// The legacy edition is frozen: the committed training runs were made on it and name its datasets by config
/// hash, so its generator must keep writing the same bytes. The digests were taken from the generator before
/// the current edition was added.
#[test]
fn the_legacy_edition_writes_the_bytes_it_always_wrote() {
    assert_frozen(
        sim::LEGACY_EDITION,
        None,
        [
            (Flavour::Kitti, "be5e4cc139a5d95c6c3c7dfed5207b0d1c6c181c8810a6c6154d1e083bb721c8"),
            (Flavour::Nuscenes, "fcb729696b405b0ea5aa965cec5aef696bb9c75da3f772a2bd65bdfa5934aa94"),
        ],
        [
            (Flavour::Kitti, RunProfile::Quick, "ef1fa608f45d251b"),
            (Flavour::Kitti, RunProfile::Default, "f8d5804461300251"),
            (Flavour::Nuscenes, RunProfile::Quick, "ab7c9b7e74f723f4"),
            (Flavour::Nuscenes, RunProfile::Default, "f303104775b767c8"),
        ],
    );
    // An edition this build does not know is refused, not generated as another.
    let mut cfg = tiny(Flavour::Kitti);
    cfg.edition = 99;
    let dir = tempfile::tempdir().unwrap();
    let err = sim::simulate(&cfg, dir.path(), &ProgressBar::hidden()).unwrap_err();
    assert!(err.to_string().contains("edition 99"), "{err}");
}

/// Edition 5 is frozen too: the learning curves and the teacher study were made on it and name it in their
/// experiment files. The digests (of a tiny config whose validation drive has a floor, so the floor's code
/// path is pinned as well) were taken from the generator before edition 6 was added.
#[test]
fn the_shaped_edition_writes_the_bytes_it_always_wrote() {
    assert_frozen(
        sim::SHAPED_EDITION,
        Some(2),
        [
            (Flavour::Kitti, "d2c4d959ae4629467af395e2dbdb6150a6f2a5b4801a7fe7be4c791b89250032"),
            (Flavour::Nuscenes, "f4ce1d5157353ddc1bc83c1d05a1fe7340b0021233f59523c6be314b1bdeba22"),
        ],
        [
            (Flavour::Kitti, RunProfile::Quick, "ae881bf7dc89f43b"),
            (Flavour::Kitti, RunProfile::Default, "860265e99a7a0990"),
            (Flavour::Nuscenes, RunProfile::Quick, "c4aeb3ae926b6f03"),
            (Flavour::Nuscenes, RunProfile::Default, "4310249a4e25dc41"),
        ],
    );
}

/// Edition 6 is frozen too: Table 2 and the studies of its time were first made on it. The digests were
/// taken from this generator after its edition-6 quick presets (both flavours) were checked to write, byte
/// for byte, what the generator before edition 7 wrote.
#[test]
fn the_moving_edition_writes_the_bytes_it_always_wrote() {
    assert_frozen(
        sim::MOVING_EDITION,
        Some(2),
        [
            (Flavour::Kitti, "47e2de96566cbb3a19fa3bfef972bdf0e9bac2c944616679f75539e1626231fb"),
            (Flavour::Nuscenes, "bbed03a0fc00e348a8a726500c7267072fb0692f59a17e1da5a1bef625ec71f6"),
        ],
        [
            (Flavour::Kitti, RunProfile::Quick, "acd56172fd1a94a6"),
            (Flavour::Kitti, RunProfile::Default, "cae91ad221757f63"),
            (Flavour::Nuscenes, RunProfile::Quick, "1625232d3218bfc3"),
            (Flavour::Nuscenes, RunProfile::Default, "9e66bd11d4d7004b"),
        ],
    );
}

/// Edition 7 moves only the validation floor's large vehicles: its training drives are edition 6's byte for
/// byte (what lets a row on edition 7 score the weights trained on edition 6), its validation drive is not,
/// and a config whose training drives have a floor of their own names no edition of the same training.
#[test]
fn edition_7_keeps_edition_6s_training_drives_and_changes_only_validation() {
    for flavour in [Flavour::Kitti, Flavour::Nuscenes] {
        let now = SimConfig::preset(flavour, RunProfile::Quick);
        let earlier = now.same_training().expect("edition 7 trains on edition 6's drives");
        assert_eq!(earlier, SimConfig::preset_edition(flavour, RunProfile::Quick, sim::MOVING_EDITION).unwrap());
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        sim::simulate(&now, a.path(), &ProgressBar::hidden()).unwrap();
        sim::simulate(&earlier, b.path(), &ProgressBar::hidden()).unwrap();
        let seq = |root: &Path, id: &str| digest(&root.join("sequences").join(id));
        assert_eq!(seq(a.path(), "00"), seq(b.path(), "00"), "{flavour:?}: training drive");
        assert_ne!(seq(a.path(), "08"), seq(b.path(), "08"), "{flavour:?}: validation drive");
        let mut floored = now.clone();
        floored.train[0].min_instances = Some(2);
        assert!(floored.same_training().is_none());
        assert!(earlier.same_training().is_none(), "edition 6 is its own training");
    }
}

/// Edition 6 parks most of the validation floor's vehicles, as SemanticKITTI's are (4.7% of its truck points
/// and 8.7% of its other-vehicle points are on moving ones); edition 5 drove every floor vehicle, so most of
/// its validation trucks and buses moved. Measured on the quick profile's validation drive (3 floor objects
/// of each class, besides what the street holds).
#[test]
fn the_validation_floor_parks_most_vehicles_from_edition_6() {
    let cache = tempfile::tempdir().unwrap();
    let moving_share = |edition: u32| {
        let cfg = SimConfig::preset_edition(Flavour::Kitti, RunProfile::Quick, edition).unwrap();
        let root = sim::ensure_dataset(&cfg, cache.path(), &ProgressBar::hidden()).unwrap();
        let ds = Dataset::open(&root).unwrap();
        let stats = class_stats(&ds, &ds.info.val, &ProgressBar::hidden()).unwrap();
        let space = ds.info.label_space;
        let ids: Vec<usize> = ["truck", "other-vehicle"].iter().map(|n| space.class_id(n).unwrap() as usize).collect();
        let moving: u64 = ids.iter().map(|&c| stats.moving[c]).sum();
        let all: u64 = ids.iter().map(|&c| stats.per_class[c]).sum();
        assert!(all > 0, "edition {edition}: no truck or other-vehicle points");
        moving as f64 / all as f64
    };
    let (before, now) = (moving_share(sim::SHAPED_EDITION), moving_share(sim::MOVING_EDITION));
    eprintln!("moving share of truck and other-vehicle points: edition 5 {before:.3}, edition 6 {now:.3}");
    assert!(before > 0.5, "{before}");
    assert!(now < 0.5, "{now}");
}

/// The validation drive measures every class: the quick profile's drive floors 3 objects of every thing class
/// (the default one 25; `cargo xtask reproduce table1` prints its counts), so its counts must show every class
/// of the label space with points, and every thing class with at least that many distinct instances.
#[test]
fn the_quick_validation_drive_measures_every_class() {
    let cache = tempfile::tempdir().unwrap();
    for flavour in [Flavour::Kitti, Flavour::Nuscenes] {
        let cfg = SimConfig::preset(flavour, RunProfile::Quick);
        let floor = cfg.val[0].min_instances.expect("the validation drive has a floor") as usize;
        assert!(floor >= 2);
        let root = sim::ensure_dataset(&cfg, cache.path(), &ProgressBar::hidden()).unwrap();
        let ds = Dataset::open(&root).unwrap();
        let stats = class_stats(&ds, &ds.info.val, &ProgressBar::hidden()).unwrap();
        let space = ds.info.label_space;
        eprintln!("{flavour:?} validation: {} scans, {} points", stats.scans, stats.points);
        for id in 1..=space.num_classes() as u8 {
            eprintln!(
                "  {:<22} {:>9} points {:>4} instances",
                space.class_name(id),
                stats.per_class[id as usize],
                stats.instances[id as usize]
            );
        }
        let short = stats.shortfalls(space, floor, sim::QUICK_VAL_MIN_POINTS);
        assert!(short.is_empty(), "{flavour:?}: {short:?}");
    }
}

//! Property tests of every reader: truncated, bit-flipped, random and oversized inputs of `.bin`, `.label`,
//! `poses.txt`, `calib.txt`, `times.txt`, prediction `.label` files and experiment TOML never panic, and the
//! readers allocate no more than the input's size justifies.
//!
//! Allocation is measured, not assumed: this test binary's global allocator records the largest single
//! request made on the current thread while a reader runs, and each property bounds it by a multiple of the
//! input's length that the format explains (16 bytes per parsed point for 16 bytes of `.bin`, 128 bytes per
//! pose for a line of at least 24 bytes, ...), plus a small constant for error messages and paths.
//!
//! `cargo test` runs 10,000 cases per reader; `cargo test -- --ignored` runs the same properties with
//! 200,000 cases each.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use less_core::classes::{semantic, LabelSpace};
use less_core::dataset::{kitti, Calib, Dataset, DatasetError, SequenceWriter};
use less_core::eval::{evaluate_predictions, EvalError};
use less_core::experiment::Experiment;
use less_core::scan::Scan;
use nalgebra::Matrix4;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};

// ---------------------------------------------------------------------------------------------------------
// Allocation measurement.

struct Tracking;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    // `try_with`: the allocator also runs while thread-locals are being torn down.
    let _ = ARMED.try_with(|armed| {
        if armed.get() {
            let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
        }
    });
}

// SAFETY: every call is forwarded unchanged to the system allocator; only sizes are recorded.
unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Tracking = Tracking;

/// `f`'s result and the largest single allocation it made on this thread.
fn largest_allocation<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let out = f();
    ARMED.with(|a| a.set(false));
    (out, LARGEST.with(|l| l.get()))
}

/// Room for an error message and a path, whatever the input.
const SLACK: usize = 4096;

fn bounded(what: &str, largest: usize, limit: usize) -> Result<(), TestCaseError> {
    prop_assert!(largest <= limit, "{what}: largest allocation {largest} bytes > bound {limit}");
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------
// Inputs: valid files, then truncated, bit-flipped, spliced or replaced by noise.

fn mutated(seed: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let n = seed.len();
    let (s1, s2, s3) = (seed.clone(), seed.clone(), seed.clone());
    prop_oneof![
        2 => (0..=n).prop_map(move |k| s1[..k].to_vec()),
        3 => proptest::collection::vec(0..n * 8, 1..6).prop_map(move |bits| {
            let mut v = s2.clone();
            for b in bits {
                v[b / 8] ^= 1 << (b % 8);
            }
            v
        }),
        2 => (0..=n, proptest::collection::vec(any::<u8>(), 0..24)).prop_map(move |(at, extra)| {
            let mut v = s3[..at].to_vec();
            v.extend(extra);
            v.extend_from_slice(&s3[at..]);
            v
        }),
        1 => proptest::collection::vec(any::<u8>(), 0..160),
        1 => Just(seed),
    ]
}

/// Text of the numbers and separators the KITTI text files are made of, in random order.
fn token_soup() -> impl Strategy<Value = Vec<u8>> {
    let tokens = prop::sample::select(vec![
        "0",
        "1",
        "-2.5",
        "1e-3",
        "6.02e23",
        "1e308",
        "1e999",
        "nan",
        "inf",
        "-0",
        " ",
        " ",
        "\t",
        "\n",
        "\n",
        "\r\n",
        ":",
        "P0",
        "P1",
        "P2",
        "P3",
        "Tr",
        "Tr_velo_to_cam",
        "R0_rect",
        "abc",
        "\u{feff}",
        "é",
        "0x1",
        "+",
    ]);
    proptest::collection::vec(tokens, 0..64).prop_map(|t| t.concat().into_bytes())
}

/// Many short lines of a few tokens: files that are long for their content, where a reader that sizes its
/// output from the line count before parsing would reserve far more than the file holds.
fn short_lines() -> impl Strategy<Value = Vec<u8>> {
    let word = prop::sample::select(vec!["0", "1.5", "-3", "nan", "x", "Tr:", "P0:"]);
    let line = proptest::collection::vec(word, 1..4).prop_map(|w| w.join(" "));
    proptest::collection::vec(line, 0..400).prop_map(|l| l.join("\n").into_bytes())
}

fn text_input(seed: String) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![3 => mutated(seed.into_bytes()), 1 => token_soup(), 1 => short_lines()]
}

fn bin_seed() -> Vec<u8> {
    let pts = [[1.0f32, 2.0, -0.5, 0.25], [-30.0, 1e-7, 3.0, 1.0], [0.1, 0.2, 0.3, 0.0]];
    pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

fn poses_seed() -> String {
    "1 0 0 0 0 1 0 0 0 0 1 0\n9.99e-1 1e-2 0 5.3 -1e-2 9.99e-1 0 -1.2 0 0 1 1.5e-1\n1 0 0 2 0 1 0 3 0 0 1 4\n\n".into()
}

fn calib_seed() -> String {
    let p = "7.18856e2 0 6.071928e2 0 0 7.18856e2 1.852157e2 0 0 0 1 0";
    let tr =
        "4.276e-4 -9.9996e-1 -8.08e-3 -1.19e-2 -7.21e-3 8.08e-3 -9.9994e-1 -5.4e-2 9.9997e-1 4.86e-4 -7.2e-3 -2.92e-1";
    format!("P0: {p}\nP1: {p}\nP2: {p}\nP3: {p}\nTr: {tr}\n")
}

fn times_seed() -> String {
    "0.000000e+00\n1.036640e-01\n2.073302e-01\n3.109979e-01\n".into()
}

// ---------------------------------------------------------------------------------------------------------
// Properties.

fn bin_property(bytes: Vec<u8>) -> Result<(), TestCaseError> {
    let path = Path::new("000000.bin");
    let (result, largest) = largest_allocation(|| kitti::parse_bin(path, &bytes));
    match result {
        Ok(points) => {
            prop_assert_eq!(points.len() * 16, bytes.len());
            prop_assert!(points.iter().flatten().all(|v| v.is_finite()));
        }
        Err(DatasetError::BinSize { bytes: b, .. }) => {
            prop_assert!(b as usize == bytes.len() && !bytes.len().is_multiple_of(16))
        }
        Err(DatasetError::NonFinite { point, .. }) => prop_assert!(point < bytes.len() / 16),
        Err(e) => return Err(TestCaseError::fail(format!("unexpected error {e:?}"))),
    }
    bounded("parse_bin", largest, bytes.len() + SLACK)
}

fn labels_property((bytes, expected): (Vec<u8>, usize)) -> Result<(), TestCaseError> {
    let path = Path::new("000000.label");
    let (result, largest) = largest_allocation(|| kitti::parse_labels(path, &bytes, expected));
    match result {
        Ok(words) => prop_assert!(words.len() == expected && 4 * expected == bytes.len()),
        Err(DatasetError::LabelSize { .. }) => prop_assert!(bytes.len() % 4 != 0),
        Err(DatasetError::LabelLength { labels, points, .. }) => {
            prop_assert!(labels == bytes.len() / 4 && points == expected && labels != expected)
        }
        Err(e) => return Err(TestCaseError::fail(format!("unexpected error {e:?}"))),
    }
    bounded("parse_labels", largest, bytes.len() + SLACK)
}

fn text_error(e: &DatasetError, name: &str) -> Result<(), TestCaseError> {
    prop_assert!(e.to_string().contains(name), "message {e} lacks {name}");
    // Messages quote at most a short piece of the input, so a corrupt file cannot blow them up.
    prop_assert!(e.to_string().len() < 1200, "message of {} bytes", e.to_string().len());
    Ok(())
}

fn poses_property(bytes: Vec<u8>) -> Result<(), TestCaseError> {
    let path = Path::new("poses.txt");
    let (result, largest) = largest_allocation(|| kitti::parse_poses(path, &bytes));
    match &result {
        // 12 numbers and 11 separators make a line of at least 24 bytes with its newline.
        Ok(poses) => prop_assert!(poses.len() * 23 <= bytes.len()),
        Err(e) => text_error(e, "poses.txt")?,
    }
    // One Matrix4<f64> (128 bytes) per line of at least 24 bytes.
    bounded("parse_poses", largest, 6 * bytes.len() + SLACK)
}

fn times_property(bytes: Vec<u8>) -> Result<(), TestCaseError> {
    let path = Path::new("times.txt");
    let (result, largest) = largest_allocation(|| kitti::parse_times(path, &bytes));
    match &result {
        Ok(times) => prop_assert!(times.len() * 2 <= bytes.len() + 1 && times.iter().all(|t| t.is_finite())),
        Err(e) => text_error(e, "times.txt")?,
    }
    // One f64 per line of at least 2 bytes ("0\n").
    bounded("parse_times", largest, 4 * bytes.len() + SLACK)
}

fn calib_property(bytes: Vec<u8>) -> Result<(), TestCaseError> {
    let path = Path::new("calib.txt");
    let (result, largest) = largest_allocation(|| kitti::parse_calib(path, &bytes));
    match &result {
        Ok(calib) => {
            prop_assert!(calib.projections.len() <= 4);
            prop_assert!(calib.tr.iter().chain(calib.projections.iter().flatten()).all(|v| v.is_finite()));
        }
        Err(e) => text_error(e, "calib.txt")?,
    }
    // At most four projections: a constant, whatever the file's length.
    bounded("parse_calib", largest, SLACK)
}

/// Files of random sizes (sparse, up to a terabyte) on disk: the size checks come from metadata, before any
/// byte is read, so the readers allocate nothing near the claimed size.
fn sizes_property((len, points): (u64, usize), dir: &Path) -> Result<(), TestCaseError> {
    let bin = dir.join("000000.bin");
    let label = dir.join("000000.label");
    std::fs::File::create(&bin).unwrap().set_len(len).unwrap();
    std::fs::File::create(&label).unwrap().set_len(len).unwrap();
    let (scan, largest_bin) = largest_allocation(|| kitti::read_bin(&bin));
    let max = kitti::MAX_POINTS_PER_SCAN * kitti::BIN_POINT_BYTES;
    match scan {
        Ok(p) => prop_assert!(p.len() as u64 * 16 == len && len <= max),
        Err(DatasetError::TooLarge { .. }) => prop_assert!(len > max && len % 16 == 0),
        Err(DatasetError::BinSize { .. }) => prop_assert!(len % 16 != 0),
        Err(e) => return Err(TestCaseError::fail(format!("unexpected error {e:?}"))),
    }
    bounded("read_bin", largest_bin, len.min(max) as usize + SLACK)?;
    let (labels, largest_label) = largest_allocation(|| kitti::read_labels(&label, points));
    let claimed = (points as u64).checked_mul(4);
    match labels {
        Ok(w) => prop_assert!(w.len() == points && claimed == Some(len)),
        Err(DatasetError::LabelLength { .. }) => prop_assert!(claimed != Some(len) && len % 4 == 0),
        Err(DatasetError::LabelSize { .. }) => prop_assert!(len % 4 != 0),
        Err(e) => return Err(TestCaseError::fail(format!("unexpected error {e:?}"))),
    }
    bounded("read_labels", largest_label, len.min(claimed.unwrap_or(u64::MAX)) as usize + SLACK)
}

/// A one-scan validation sequence whose ground truth holds a car, two road points and an unlabelled point,
/// and an empty submission folder for it.
struct EvalFixture {
    _data: tempfile::TempDir,
    ds: Dataset,
    preds: tempfile::TempDir,
}

fn eval_fixture() -> EvalFixture {
    let data = tempfile::tempdir().unwrap();
    let calib = Calib { tr: Matrix4::identity(), projections: vec![] };
    let mut w = SequenceWriter::create(data.path(), "08", calib).unwrap();
    let scan = Scan { points: vec![[1.0, 2.0, 0.0, 0.5]; 4], labels: Some(vec![10, 40, 40 | (3 << 16), 0]) };
    w.write_scan(0, &scan).unwrap();
    w.finish(&[Matrix4::identity()], &[0.0]).unwrap();
    let ds = Dataset::open(data.path()).unwrap();
    let preds = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(preds.path().join("sequences/08/predictions")).unwrap();
    EvalFixture { _data: data, ds, preds }
}

fn prediction_property(bytes: Vec<u8>, fx: &EvalFixture) -> Result<(), TestCaseError> {
    let (ds, preds) = (&fx.ds, fx.preds.path());
    let file = preds.join("sequences/08/predictions/000000.label");
    std::fs::write(&file, &bytes).unwrap();
    let space = LabelSpace::SemanticKitti;
    let (result, largest) = largest_allocation(|| evaluate_predictions(ds, preds, &["08".to_string()]));
    let well_formed = bytes.len() == 16
        && bytes.chunks_exact(4).all(|c| space.in_learning_map(semantic(u32::from_le_bytes([c[0], c[1], c[2], c[3]]))));
    match result {
        Ok(conf) => {
            prop_assert!(well_formed);
            // Three labelled points; the unlabelled one is dropped.
            prop_assert_eq!(conf.scores().support.iter().sum::<u64>(), 3);
        }
        Err(e @ EvalError::Dataset(DatasetError::LabelLength { .. } | DatasetError::LabelSize { .. })) => {
            prop_assert!(bytes.len() != 16);
            prop_assert!(e.to_string().contains("000000.label"));
        }
        Err(e @ EvalError::Predictions { .. }) => {
            prop_assert!(!well_formed && bytes.len() == 16);
            prop_assert!(e.to_string().contains("000000.label") && e.to_string().contains("raw id"));
        }
        Err(e) => return Err(TestCaseError::fail(format!("unexpected error {e:?}"))),
    }
    // Two 64 Ki-entry lookup tables and the dataset's small files; nothing grows with a claimed size.
    bounded("evaluate_predictions", largest, (1 << 16) + bytes.len() + SLACK)
}

fn experiment_property(bytes: Vec<u8>, dir: &Path) -> Result<(), TestCaseError> {
    let path = dir.join("experiment.toml");
    std::fs::write(&path, &bytes).unwrap();
    match Experiment::load(&path) {
        Ok(_) => {}
        Err(e) => prop_assert!(e.to_string().contains("experiment.toml"), "message {e} does not name the file"),
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------
// Drivers: each property at 10,000 cases in `cargo test`, 200,000 in the ignored variants.

const CASES: u32 = 10_000;
const MANY_CASES: u32 = 200_000;

fn run<S: Strategy>(cases: u32, strategy: S, property: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S::Value: std::fmt::Debug,
{
    let config = Config { cases, failure_persistence: None, ..Config::default() };
    let mut runner = TestRunner::new(config);
    if let Err(e) = runner.run(&strategy, property) {
        panic!("{e}");
    }
}

fn label_input() -> impl Strategy<Value = (Vec<u8>, usize)> {
    let words: Vec<u8> = [10u32, 40, 40 | (3 << 16), 0].iter().flat_map(|w| w.to_le_bytes()).collect();
    (mutated(words), prop_oneof![4 => 0usize..8, 1 => any::<usize>()])
}

fn size_input() -> impl Strategy<Value = (u64, usize)> {
    let max = kitti::MAX_POINTS_PER_SCAN * kitti::BIN_POINT_BYTES;
    let len = prop_oneof![2 => 0u64..2048, 1 => max - 64..max + 64, 3 => max + 1..1u64 << 40];
    let points = prop_oneof![2 => 0usize..512, 1 => any::<usize>(), 1 => (1usize << 20)..(1usize << 38)];
    // A large scan of allowed size would be read whole (zeros); one byte more keeps every case quick.
    (len, points)
        .prop_map(move |(len, p)| if len > 2048 && len <= max && len % 16 == 0 { (len + 1, p) } else { (len, p) })
}

fn prediction_seed() -> Vec<u8> {
    [10u32, 40, 40, 0].iter().flat_map(|w| w.to_le_bytes()).collect()
}

fn experiment_seed() -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/fig2.toml")).unwrap()
}

/// A folder for mutated experiment files with the shipped base files they name beside them, so the mutations
/// reach the parser instead of stopping at a missing base.
fn experiment_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("_base_")).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/_base_");
    for e in std::fs::read_dir(&shipped).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.path().join("_base_").join(e.file_name())).unwrap();
    }
    dir
}

/// A named property run at a given number of cases.
type Check = (&'static str, Box<dyn FnOnce()>);

fn all_readers(cases: u32) -> Vec<Check> {
    vec![
        ("bin", Box::new(move || run(cases, mutated(bin_seed()), bin_property))),
        ("labels", Box::new(move || run(cases, label_input(), labels_property))),
        ("poses", Box::new(move || run(cases, text_input(poses_seed()), poses_property))),
        ("calib", Box::new(move || run(cases, text_input(calib_seed()), calib_property))),
        ("times", Box::new(move || run(cases, text_input(times_seed()), times_property))),
    ]
}

#[test]
fn bin_readers_never_panic_and_stay_bounded() {
    run(CASES, mutated(bin_seed()), bin_property);
}

#[test]
fn label_readers_never_panic_and_stay_bounded() {
    run(CASES, label_input(), labels_property);
}

#[test]
fn poses_readers_never_panic_and_stay_bounded() {
    run(CASES, text_input(poses_seed()), poses_property);
}

#[test]
fn calib_readers_never_panic_and_stay_bounded() {
    run(CASES, text_input(calib_seed()), calib_property);
}

#[test]
fn times_readers_never_panic_and_stay_bounded() {
    run(CASES, text_input(times_seed()), times_property);
}

#[test]
fn file_sizes_are_checked_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    run(CASES, size_input(), |v| sizes_property(v, dir.path()));
}

#[test]
fn prediction_files_never_panic_and_are_checked() {
    let fx = eval_fixture();
    run(CASES, mutated(prediction_seed()), |b| prediction_property(b, &fx));
}

#[test]
fn experiment_files_never_panic() {
    let dir = experiment_dir();
    run(CASES, mutated(experiment_seed()), |b| experiment_property(b, dir.path()));
}

#[test]
#[ignore = "200,000 cases per reader: minutes; run with --ignored"]
fn every_reader_with_many_cases() {
    for (_, check) in all_readers(MANY_CASES) {
        check();
    }
    let dir = tempfile::tempdir().unwrap();
    run(MANY_CASES, size_input(), |v| sizes_property(v, dir.path()));
    let fx = eval_fixture();
    run(MANY_CASES, mutated(prediction_seed()), |b| prediction_property(b, &fx));
    let dir = experiment_dir();
    run(MANY_CASES, mutated(experiment_seed()), |b| experiment_property(b, dir.path()));
}

/// The seeds themselves are valid, so the mutations start from files the readers accept.
#[test]
fn the_seed_files_parse() {
    assert_eq!(kitti::parse_bin(Path::new("a.bin"), &bin_seed()).unwrap().len(), 3);
    assert_eq!(kitti::parse_poses(Path::new("poses.txt"), poses_seed().as_bytes()).unwrap().len(), 3);
    assert_eq!(kitti::parse_calib(Path::new("calib.txt"), calib_seed().as_bytes()).unwrap().projections.len(), 4);
    assert_eq!(kitti::parse_times(Path::new("times.txt"), times_seed().as_bytes()).unwrap().len(), 4);
    let fx = eval_fixture();
    prediction_property(prediction_seed(), &fx).unwrap();
    let dir = experiment_dir();
    let path = dir.path().join("experiment.toml");
    std::fs::write(&path, experiment_seed()).unwrap();
    if let Err(e) = Experiment::load(&path) {
        panic!("{e}");
    }
}

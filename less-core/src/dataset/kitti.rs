//! The SemanticKITTI file formats, one reader and one writer per file kind.
//!
//! Readers reject anything that would silently corrupt training later (odd sizes, non-finite numbers, short
//! lines); writers refuse values that would not read back, and write a temporary file then rename it, so a killed
//! process never leaves a truncated file under the final name.

use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use nalgebra::Matrix4;

use super::{Calib, DatasetError};

type Result<T> = std::result::Result<T, DatasetError>;

const COMPONENTS: [&str; 4] = ["x", "y", "z", "remission"];

/// Most points one `.bin` scan may hold: 4 Mi points, 64 MiB. A 64-beam spinning LiDAR gives about 130 k
/// points per turn and the densest public datasets stay below 1 M, so a larger file is corrupt (or sparse);
/// refusing it from its size bounds what reading one scan allocates.
pub const MAX_POINTS_PER_SCAN: u64 = 4 * 1024 * 1024;

/// Bytes per point in a `.bin` scan: x, y, z, remission as little-endian f32.
pub const BIN_POINT_BYTES: u64 = 16;

/// Largest `poses.txt`, `calib.txt` or `times.txt` read: 512 MiB. A pose line is at most about 300 bytes in
/// `{:e}` notation, and a sequence holds at most a million scans (six-digit file names), so a real file stays
/// below this; the cap keeps a link to a device or a runaway file from being read into memory.
pub const MAX_TEXT_BYTES: u64 = 512 * 1024 * 1024;

/// Size in bytes of `path`, which must be a regular file once links are followed. A folder, a device, a FIFO
/// or a link that cannot be followed is named as such here, instead of surfacing later as a wrong count.
pub fn regular_file_len(path: &Path) -> Result<u64> {
    match fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(m.len()),
        Ok(m) => Err(DatasetError::NotAFile { path: path.to_path_buf(), kind: file_kind(&m.file_type()) }),
        Err(e) => {
            // A dangling link or a link loop: metadata fails although the name exists.
            if fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) {
                Err(DatasetError::mismatch(
                    path,
                    format!("is a symbolic link that cannot be followed (a loop or a missing target): {e}"),
                ))
            } else {
                Err(DatasetError::Io { path: path.to_path_buf(), source: e })
            }
        }
    }
}

fn file_kind(t: &fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a folder"
    } else {
        "not a regular file"
    }
}

/// Reads exactly `len` bytes of `path` (its size checked just before), so that what is allocated is what the
/// size check allowed even if the file grows meanwhile.
pub(crate) fn read_len(path: &Path, len: u64) -> Result<Vec<u8>> {
    use std::io::Read as _;
    let file = fs::File::open(path).map_err(DatasetError::io(path))?;
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(len).read_to_end(&mut bytes).map_err(DatasetError::io(path))?;
    if bytes.len() as u64 != len {
        return Err(DatasetError::mismatch(
            path,
            format!("shrank while being read: {len} bytes, then {}", bytes.len()),
        ));
    }
    Ok(bytes)
}

/// Points of a `.bin` scan of `bytes` bytes: a multiple of 16 and at most [`MAX_POINTS_PER_SCAN`].
fn bin_points(path: &Path, bytes: u64) -> Result<usize> {
    if !bytes.is_multiple_of(BIN_POINT_BYTES) {
        return Err(DatasetError::BinSize { path: path.to_path_buf(), bytes });
    }
    let max = MAX_POINTS_PER_SCAN * BIN_POINT_BYTES;
    if bytes > max {
        return Err(DatasetError::TooLarge {
            path: path.to_path_buf(),
            bytes,
            max,
            why: "a scan holds at most 4 Mi points of 16 bytes",
        });
    }
    Ok((bytes / BIN_POINT_BYTES) as usize)
}

/// Reads a `.bin` scan: little-endian f32 (x, y, z, remission) per point. Its size is checked before reading.
pub fn read_bin(path: &Path) -> Result<Vec<[f32; 4]>> {
    let len = regular_file_len(path)?;
    bin_points(path, len)?;
    parse_bin(path, &read_len(path, len)?)
}

/// The points of `.bin` content `bytes`; `path` only names the file in errors.
pub fn parse_bin(path: &Path, bytes: &[u8]) -> Result<Vec<[f32; 4]>> {
    let n = bin_points(path, bytes.len() as u64)?;
    let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    let mut points = Vec::with_capacity(n);
    for (i, c) in bytes.chunks_exact(16).enumerate() {
        let p = [f(&c[0..4]), f(&c[4..8]), f(&c[8..12]), f(&c[12..16])];
        check_point(path, i, &p)?;
        points.push(p);
    }
    Ok(points)
}

/// Points in a `.bin` scan, from its size alone (for checking a label file's length without reading points).
pub fn read_bin_len(path: &Path) -> Result<usize> {
    bin_points(path, regular_file_len(path)?)
}

/// Writes a `.bin` scan; non-finite values are refused because [`read_bin`] would reject the file.
pub fn write_bin(path: &Path, points: &[[f32; 4]]) -> Result<()> {
    let mut bytes = Vec::with_capacity(points.len() * 16);
    for (i, p) in points.iter().enumerate() {
        check_point(path, i, p)?;
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_atomic(path, &bytes)
}

pub(crate) fn check_point(path: &Path, point: usize, p: &[f32; 4]) -> Result<()> {
    match p.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => {
            Err(DatasetError::NonFinite { path: path.to_path_buf(), point, component: COMPONENTS[k], value: p[k] })
        }
    }
}

/// Labels in a `.label` file of `bytes` bytes that must cover `expected_points` points.
fn label_count(path: &Path, bytes: u64, expected_points: usize) -> Result<usize> {
    if !bytes.is_multiple_of(4) {
        return Err(DatasetError::LabelSize { path: path.to_path_buf(), bytes });
    }
    let labels = bytes / 4;
    if labels != expected_points as u64 {
        let labels = usize::try_from(labels).unwrap_or(usize::MAX);
        return Err(DatasetError::LabelLength { path: path.to_path_buf(), labels, points: expected_points });
    }
    Ok(expected_points)
}

/// Reads a `.label` file (little-endian u32 per point) and checks it covers exactly `expected_points` points;
/// the length is checked from the file's size, before anything is read.
pub fn read_labels(path: &Path, expected_points: usize) -> Result<Vec<u32>> {
    let len = regular_file_len(path)?;
    label_count(path, len, expected_points)?;
    parse_labels(path, &read_len(path, len)?, expected_points)
}

/// The label words of `.label` content `bytes`, which must cover `expected_points` points.
pub fn parse_labels(path: &Path, bytes: &[u8], expected_points: usize) -> Result<Vec<u32>> {
    label_count(path, bytes.len() as u64, expected_points)?;
    Ok(bytes.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
}

pub fn write_labels(path: &Path, labels: &[u32]) -> Result<()> {
    let mut bytes = Vec::with_capacity(labels.len() * 4);
    for l in labels {
        bytes.extend_from_slice(&l.to_le_bytes());
    }
    write_atomic(path, &bytes)
}

/// Reads `poses.txt`: one row-major 3x4 matrix (12 numbers) per line, the bottom row 0 0 0 1 implied.
pub fn read_poses(path: &Path) -> Result<Vec<Matrix4<f64>>> {
    parse_poses(path, &read_text(path)?)
}

/// The poses of `poses.txt` content `bytes`; `path` only names the file in errors.
pub fn parse_poses(path: &Path, bytes: &[u8]) -> Result<Vec<Matrix4<f64>>> {
    let text = utf8(path, bytes)?;
    let (count, lines) = indexed_lines(path, text)?;
    // A pose line holds at least 23 bytes ("0 0 0 0 0 0 0 0 0 0 0 0"), so a file of short lines reserves no
    // more than its length supports before its first line fails.
    let mut poses = Vec::with_capacity(count.min(bytes.len().div_ceil(24)));
    for (line, s) in lines {
        poses.push(from_3x4(&parse_fixed::<12>(path, line, s)?));
    }
    Ok(poses)
}

/// Writes `poses.txt` in `{:e}` notation: Rust prints the shortest string that parses back to the same f64,
/// so a round trip is exact.
pub fn write_poses(path: &Path, poses: &[Matrix4<f64>]) -> Result<()> {
    let mut text = String::with_capacity(poses.len() * 12 * 24);
    for (i, m) in poses.iter().enumerate() {
        let row = to_3x4(m).map_err(|e| DatasetError::invalid(path, format!("pose {i}: {e}")))?;
        push_numbers(&mut text, &row);
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())
}

/// Reads `calib.txt`: lines `KEY: 12 numbers`. `P0`..`P3` are kept in file order, `Tr` (or `Tr_velo_to_cam`)
/// is the velodyne -> camera-0 transform; other 12-number keys are ignored, since KITTI variants add some.
pub fn read_calib(path: &Path) -> Result<Calib> {
    parse_calib(path, &read_text(path)?)
}

/// The calibration of `calib.txt` content `bytes`; `path` only names the file in errors.
pub fn parse_calib(path: &Path, bytes: &[u8]) -> Result<Calib> {
    let text = utf8(path, bytes)?;
    let mut tr = None;
    let mut projections = Vec::new();
    let mut seen: Vec<&str> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let Some((key, rest)) = raw.split_once(':') else {
            return Err(DatasetError::parse(
                path,
                line,
                format!("expected \"KEY: 12 numbers\", found {}", short(raw.trim())),
            ));
        };
        let key = key.trim();
        let values = parse_fixed::<12>(path, line, rest).map_err(|e| match e {
            DatasetError::Parse { path, line, message } => {
                DatasetError::Parse { path, line, message: format!("{}: {message}", short(key)) }
            }
            other => other,
        })?;
        match key {
            "P0" | "P1" | "P2" | "P3" => {
                // Kept in file order and written back as P0, P1, ...: a repeated key would be renamed.
                if seen.contains(&key) {
                    return Err(DatasetError::parse(path, line, format!("a second {key}")));
                }
                seen.push(key);
                projections.push(values);
            }
            "Tr" | "Tr_velo_to_cam" => {
                if tr.is_some() {
                    return Err(DatasetError::parse(path, line, "a second Tr (Tr / Tr_velo_to_cam given twice)"));
                }
                let m = from_3x4(&values);
                if super::affine_inverse(&m).is_none() {
                    return Err(DatasetError::parse(path, line, "Tr is not invertible"));
                }
                tr = Some(m);
            }
            _ => {}
        }
    }
    let tr =
        tr.ok_or_else(|| DatasetError::mismatch(path, "no Tr (velodyne -> camera) line; poses cannot be converted"))?;
    Ok(Calib { tr, projections })
}

pub fn write_calib(path: &Path, calib: &Calib) -> Result<()> {
    if calib.projections.len() > 4 {
        return Err(DatasetError::invalid(path, format!("{} projections, only P0..P3 exist", calib.projections.len())));
    }
    let tr = to_3x4(&calib.tr).map_err(|e| DatasetError::invalid(path, format!("Tr: {e}")))?;
    if super::affine_inverse(&calib.tr).is_none() {
        return Err(DatasetError::invalid(path, "Tr is not invertible"));
    }
    let mut text = String::new();
    for (i, p) in calib.projections.iter().enumerate() {
        if p.iter().any(|v| !v.is_finite()) {
            return Err(DatasetError::invalid(path, format!("P{i} has a non-finite entry")));
        }
        text.push_str(&format!("P{i}: "));
        push_numbers(&mut text, p);
        text.push('\n');
    }
    text.push_str("Tr: ");
    push_numbers(&mut text, &tr);
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Reads `times.txt`: one timestamp in seconds per line.
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    parse_times(path, &read_text(path)?)
}

/// The timestamps of `times.txt` content `bytes`; `path` only names the file in errors.
pub fn parse_times(path: &Path, bytes: &[u8]) -> Result<Vec<f64>> {
    let text = utf8(path, bytes)?;
    let (count, lines) = indexed_lines(path, text)?;
    let mut times = Vec::with_capacity(count);
    for (line, s) in lines {
        let [t] = parse_fixed::<1>(path, line, s)?;
        times.push(t);
    }
    Ok(times)
}

pub fn write_times(path: &Path, times: &[f64]) -> Result<()> {
    let mut text = String::with_capacity(times.len() * 24);
    for (i, t) in times.iter().enumerate() {
        if !t.is_finite() {
            return Err(DatasetError::invalid(path, format!("time {i} is {t}")));
        }
        let _ = writeln!(text, "{t:e}");
    }
    write_atomic(path, text.as_bytes())
}

/// Writes `bytes` to a temporary name unique to the process ([`crate::runs::temp_path`]), then renames it to
/// `path` (creating parent folders).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(DatasetError::io(parent))?;
    }
    let tmp = crate::runs::temp_path(path);
    let result = fs::write(&tmp, bytes)
        .map_err(DatasetError::io(&tmp))
        .and_then(|()| fs::rename(&tmp, path).map_err(DatasetError::io(path)));
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// The bytes of a text file, refused from its size when larger than [`MAX_TEXT_BYTES`].
fn read_text(path: &Path) -> Result<Vec<u8>> {
    let len = regular_file_len(path)?;
    if len > MAX_TEXT_BYTES {
        return Err(DatasetError::TooLarge {
            path: path.to_path_buf(),
            bytes: len,
            max: MAX_TEXT_BYTES,
            why: "a sequence text file of a million scans stays below 512 MiB",
        });
    }
    read_len(path, len)
}

/// `bytes` as UTF-8, or a parse error at the line of the first invalid byte.
fn utf8<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a str> {
    std::str::from_utf8(bytes).map_err(|e| {
        let at = e.valid_up_to();
        let line = bytes[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        DatasetError::parse(path, line, format!("not UTF-8 text (invalid byte at offset {at})"))
    })
}

/// The number of entry lines and the lines with their 1-based numbers. Trailing blank lines are dropped
/// (editors and numpy leave them); a blank line inside is an error, because it would shift the index of every
/// later scan. Nothing is collected, so the caller can size its output exactly from the count.
fn indexed_lines<'a>(path: &Path, text: &'a str) -> Result<(usize, impl Iterator<Item = (usize, &'a str)>)> {
    let blank = |s: &str| s.trim().is_empty();
    let count = text.lines().enumerate().filter(|(_, s)| !blank(s)).last().map_or(0, |(i, _)| i + 1);
    if let Some((i, _)) = text.lines().take(count).enumerate().find(|(_, s)| blank(s)) {
        return Err(DatasetError::parse(path, i + 1, "blank line before the last entry"));
    }
    Ok((count, text.lines().take(count).enumerate().map(|(i, s)| (i + 1, s))))
}

/// At most the first 40 characters of `s`, for messages: a corrupt file can hold one line of megabytes.
fn short(s: &str) -> String {
    match s.char_indices().nth(40) {
        Some((at, _)) => format!("{:?}...", &s[..at]),
        None => format!("{s:?}"),
    }
}

fn parse_fixed<const N: usize>(path: &Path, line: usize, s: &str) -> Result<[f64; N]> {
    let mut out = [0.0; N];
    let mut count = 0;
    for word in s.split_whitespace() {
        let v: f64 =
            word.parse().map_err(|_| DatasetError::parse(path, line, format!("not a number: {}", short(word))))?;
        if !v.is_finite() {
            return Err(DatasetError::parse(path, line, format!("non-finite number {}", short(word))));
        }
        if count < N {
            out[count] = v;
        }
        count += 1;
    }
    if count != N {
        return Err(DatasetError::parse(path, line, format!("expected {N} numbers, found {count}")));
    }
    Ok(out)
}

fn from_3x4(v: &[f64; 12]) -> Matrix4<f64> {
    #[rustfmt::skip]
    let m = Matrix4::new(
        v[0], v[1], v[2], v[3],
        v[4], v[5], v[6], v[7],
        v[8], v[9], v[10], v[11],
        0.0, 0.0, 0.0, 1.0,
    );
    m
}

/// The top three rows, row-major; refuses matrices whose bottom row is not 0 0 0 1 (the file cannot hold it).
fn to_3x4(m: &Matrix4<f64>) -> std::result::Result<[f64; 12], String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("non-finite entry".into());
    }
    let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    let want = [0.0, 0.0, 0.0, 1.0];
    if bottom.iter().zip(want).any(|(a, b)| (a - b).abs() > 1e-9) {
        return Err(format!("bottom row {bottom:?} is not 0 0 0 1"));
    }
    let mut out = [0.0; 12];
    for r in 0..3 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    Ok(out)
}

fn push_numbers(text: &mut String, values: &[f64]) {
    for (i, v) in values.iter().enumerate() {
        if i > 0 {
            text.push(' ');
        }
        let _ = write!(text, "{v:e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp() -> tempfile::TempDir {
        tempfile::tempdir().expect("tempdir")
    }

    fn name_in(e: &DatasetError, name: &str) {
        let msg = e.to_string();
        assert!(msg.contains(name), "message {msg:?} lacks {name:?}");
    }

    #[test]
    fn bin_round_trip_is_bit_exact() {
        let d = tmp();
        let p = d.path().join("a/b/000000.bin");
        let pts = vec![[1.5, -2.25, 1e-30, 0.0], [f32::MAX, f32::MIN_POSITIVE, -0.0, 1.0]];
        write_bin(&p, &pts).unwrap();
        let back = read_bin(&p).unwrap();
        assert_eq!(pts.len(), back.len());
        for (a, b) in pts.iter().zip(&back) {
            for k in 0..4 {
                assert_eq!(a[k].to_bits(), b[k].to_bits());
            }
        }
        let left: Vec<_> = std::fs::read_dir(d.path().join("a/b")).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("000000.bin")], "no temporary file is left");
        name_in(&read_bin(&d.path().join("none.bin")).unwrap_err(), "none.bin");
    }

    #[test]
    fn bin_of_17_bytes_is_rejected() {
        let d = tmp();
        let p = d.path().join("odd.bin");
        fs::write(&p, [0u8; 17]).unwrap();
        let e = read_bin(&p).unwrap_err();
        assert!(matches!(e, DatasetError::BinSize { bytes: 17, .. }), "{e:?}");
        name_in(&e, "odd.bin");
    }

    #[test]
    fn bin_with_nan_is_rejected() {
        let d = tmp();
        let p = d.path().join("nan.bin");
        let mut bytes = Vec::new();
        for v in [0.0f32, 1.0, 2.0, 0.5, 3.0, f32::NAN, 4.0, 0.5] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        fs::write(&p, bytes).unwrap();
        let e = read_bin(&p).unwrap_err();
        assert!(matches!(e, DatasetError::NonFinite { point: 1, component: "y", .. }), "{e:?}");
        name_in(&e, "nan.bin");
        let e = write_bin(&p, &[[f32::INFINITY, 0.0, 0.0, 0.0]]).unwrap_err();
        assert!(matches!(e, DatasetError::NonFinite { point: 0, .. }), "{e:?}");
    }

    #[test]
    fn a_sparse_huge_bin_is_refused_from_its_size() {
        let d = tmp();
        let p = d.path().join("huge.bin");
        // 1 GiB without data blocks: reading it would allocate the whole size.
        fs::File::create(&p).unwrap().set_len(1 << 30).unwrap();
        let e = read_bin(&p).unwrap_err();
        assert!(matches!(e, DatasetError::TooLarge { bytes, .. } if bytes == 1 << 30), "{e:?}");
        name_in(&e, "huge.bin");
        assert!(matches!(read_bin_len(&p), Err(DatasetError::TooLarge { .. })));
        // The largest allowed size passes the size check.
        let q = d.path().join("max.bin");
        fs::File::create(&q).unwrap().set_len(MAX_POINTS_PER_SCAN * BIN_POINT_BYTES).unwrap();
        assert_eq!(read_bin_len(&q).unwrap() as u64, MAX_POINTS_PER_SCAN);
    }

    #[test]
    fn a_huge_label_file_is_refused_before_it_is_read() {
        let d = tmp();
        let p = d.path().join("huge.label");
        fs::File::create(&p).unwrap().set_len(2 << 30).unwrap();
        let start = std::time::Instant::now();
        let e = read_labels(&p, 100).unwrap_err();
        assert!(matches!(e, DatasetError::LabelLength { labels, points: 100, .. } if labels == 1 << 29), "{e:?}");
        // Reading 2 GiB would take seconds; the size check takes microseconds.
        assert!(start.elapsed() < std::time::Duration::from_millis(500), "{:?}", start.elapsed());
        name_in(&e, "huge.label");
    }

    #[test]
    fn scan_files_must_be_regular_files() {
        let d = tmp();
        let dir = d.path().join("dir.bin");
        fs::create_dir(&dir).unwrap();
        let e = read_bin(&dir).unwrap_err();
        assert!(matches!(e, DatasetError::NotAFile { kind: "a folder", .. }), "{e:?}");
        name_in(&e, "dir.bin");
        #[cfg(unix)]
        {
            let zero = d.path().join("zero.bin");
            std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
            let e = read_bin(&zero).unwrap_err();
            assert!(matches!(e, DatasetError::NotAFile { kind: "a character device", .. }), "{e:?}");
            name_in(&e, "zero.bin");
            let poses = d.path().join("poses.txt");
            std::os::unix::fs::symlink("/dev/zero", &poses).unwrap();
            assert!(matches!(read_poses(&poses), Err(DatasetError::NotAFile { .. })));
            let a = d.path().join("a.bin");
            let b = d.path().join("b.bin");
            std::os::unix::fs::symlink(&b, &a).unwrap();
            std::os::unix::fs::symlink(&a, &b).unwrap();
            let e = read_bin(&a).unwrap_err();
            assert!(matches!(e, DatasetError::Mismatch { .. }), "{e:?}");
            name_in(&e, "a.bin");
            name_in(&e, "symbolic link");
            let e = read_labels(&a, 0).unwrap_err();
            name_in(&e, "a loop");
        }
    }

    #[test]
    fn text_that_is_not_utf8_names_its_line() {
        let e = parse_times(Path::new("times.txt"), b"0.0\n0.1\n\xff\n").unwrap_err();
        assert!(matches!(e, DatasetError::Parse { line: 3, .. }), "{e:?}");
        name_in(&e, "times.txt");
    }

    #[test]
    fn labels_one_too_few_is_rejected() {
        let d = tmp();
        let p = d.path().join("short.label");
        write_labels(&p, &[10, 40 | (3 << 16)]).unwrap();
        assert_eq!(read_labels(&p, 2).unwrap(), vec![10, 40 | (3 << 16)]);
        let e = read_labels(&p, 3).unwrap_err();
        assert!(matches!(e, DatasetError::LabelLength { labels: 2, points: 3, .. }), "{e:?}");
        name_in(&e, "short.label");
    }

    #[test]
    fn label_file_of_5_bytes_is_rejected() {
        let d = tmp();
        let p = d.path().join("five.label");
        fs::write(&p, [0u8; 5]).unwrap();
        let e = read_labels(&p, 1).unwrap_err();
        assert!(matches!(e, DatasetError::LabelSize { bytes: 5, .. }), "{e:?}");
        name_in(&e, "five.label");
    }

    #[test]
    fn poses_round_trip_is_exact_and_allows_trailing_blank_lines() {
        let d = tmp();
        let p = d.path().join("poses.txt");
        let m = Matrix4::new(
            0.1,
            0.2,
            1.0 / 3.0,
            123.456789012345,
            -0.5,
            1e-17,
            0.7,
            -9.87654321e5,
            0.3,
            0.4,
            0.5,
            6.0,
            0.0,
            0.0,
            0.0,
            1.0,
        );
        write_poses(&p, &[Matrix4::identity(), m]).unwrap();
        let mut text = fs::read_to_string(&p).unwrap();
        text.push_str("\n  \n");
        fs::write(&p, text).unwrap();
        let back = read_poses(&p).unwrap();
        assert_eq!(back, vec![Matrix4::identity(), m]);
    }

    #[test]
    fn poses_line_with_11_numbers_is_rejected() {
        let d = tmp();
        let p = d.path().join("poses.txt");
        fs::write(&p, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n").unwrap();
        let e = read_poses(&p).unwrap_err();
        assert!(matches!(e, DatasetError::Parse { line: 2, .. }), "{e:?}");
        name_in(&e, "poses.txt");
        name_in(&e, "found 11");
    }

    #[test]
    fn poses_line_with_text_is_rejected() {
        let d = tmp();
        let p = d.path().join("poses.txt");
        fs::write(&p, "1 0 0 0 0 1 0 abc 0 0 1 0\n").unwrap();
        let e = read_poses(&p).unwrap_err();
        assert!(matches!(e, DatasetError::Parse { line: 1, .. }), "{e:?}");
        name_in(&e, "poses.txt");
        name_in(&e, "abc");
        fs::write(&p, "1 0 0 0 0 1 0 nan 0 0 1 0\n").unwrap();
        assert!(matches!(read_poses(&p).unwrap_err(), DatasetError::Parse { line: 1, .. }));
        fs::write(&p, "1 0 0 0 0 1 0 0 0 0 1 0\n\n1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
        assert!(matches!(read_poses(&p).unwrap_err(), DatasetError::Parse { line: 2, .. }));
    }

    #[test]
    fn calib_round_trip_and_variants() {
        let d = tmp();
        let p = d.path().join("calib.txt");
        let proj = [7.0, 0.0, 6.0, 0.0, 0.0, 7.0, 1.8, 0.0, 0.0, 0.0, 1.0, 0.0];
        let tr = from_3x4(&[0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, -0.08, 1.0, 0.0, 0.0, -0.27]);
        let calib = Calib { tr, projections: vec![proj, proj] };
        write_calib(&p, &calib).unwrap();
        assert_eq!(read_calib(&p).unwrap(), calib);
        let line = |k: &str| format!("{k}: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n");
        fs::write(&p, format!("{}R0_rect: 1 0 0 0 1 0 0 0 1 0 0 0\n\n{}", line("P0"), line("Tr_velo_to_cam"))).unwrap();
        let back = read_calib(&p).unwrap();
        assert_eq!(back.tr, tr);
        assert_eq!(back.projections.len(), 1);
        fs::write(&p, format!("{}{}", line("Tr"), line("Tr"))).unwrap();
        assert!(matches!(read_calib(&p).unwrap_err(), DatasetError::Parse { line: 2, .. }));
        // A repeated projection would be written back under the next name.
        fs::write(&p, format!("{}{}{}", line("P0"), line("P0"), line("Tr"))).unwrap();
        let e = read_calib(&p).unwrap_err();
        assert!(matches!(e, DatasetError::Parse { line: 2, .. }), "{e:?}");
        name_in(&e, "a second P0");
    }

    #[test]
    fn calib_without_tr_is_rejected() {
        let d = tmp();
        let p = d.path().join("calib.txt");
        fs::write(&p, "P0: 7 0 6 0 0 7 1.8 0 0 0 1 0\n").unwrap();
        let e = read_calib(&p).unwrap_err();
        assert!(matches!(e, DatasetError::Mismatch { .. }), "{e:?}");
        name_in(&e, "calib.txt");
    }

    #[test]
    fn calib_line_without_colon_is_rejected() {
        let d = tmp();
        let p = d.path().join("calib.txt");
        fs::write(&p, "P0: 7 0 6 0 0 7 1.8 0 0 0 1 0\nTr 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n").unwrap();
        let e = read_calib(&p).unwrap_err();
        assert!(matches!(e, DatasetError::Parse { line: 2, .. }), "{e:?}");
        name_in(&e, "calib.txt");
        fs::write(&p, "Tr: 0 -1 0 0 0 0 -1 -0.08 1 0 0\n").unwrap();
        assert!(matches!(read_calib(&p).unwrap_err(), DatasetError::Parse { line: 1, .. }));
    }

    #[test]
    fn times_round_trip() {
        let d = tmp();
        let p = d.path().join("times.txt");
        let t = vec![0.0, 0.1, 0.2000000001, 1234.5678901234];
        write_times(&p, &t).unwrap();
        assert_eq!(read_times(&p).unwrap(), t);
        fs::write(&p, "0.0\n0.1 0.2\n").unwrap();
        let e = read_times(&p).unwrap_err();
        assert!(matches!(e, DatasetError::Parse { line: 2, .. }), "{e:?}");
        name_in(&e, "times.txt");
        assert!(matches!(write_times(&p, &[f64::NAN]).unwrap_err(), DatasetError::Invalid { .. }));
    }
}

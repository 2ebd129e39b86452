//! The unit of LiDAR data: one scan (one sensor turn) in its own sensor frame, with its raw label words.

/// One LiDAR scan in the sensor frame of its own capture.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// x, y, z in metres (sensor frame, x forward, y left, z up) and remission in [0, 1], as in a `.bin` file.
    pub points: Vec<[f32; 4]>,
    /// Raw label words (semantic id in the low 16 bits, instance id in the high 16), one per point,
    /// when the sequence has labels.
    pub labels: Option<Vec<u32>>,
}

impl Scan {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

//! Rotating multi-beam LiDAR models (public figures in paper/sensors-and-scenes.md).

use serde::{Deserialize, Serialize};

/// A named sensor model. Beam layouts follow the public HDL-64E / HDL-32E figures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SensorModel {
    /// Velodyne HDL-64E as in KITTI: 64 beams, +2.0 to -24.9 deg, ~2083 columns per turn, 10 Hz.
    Kitti64,
    /// Velodyne HDL-32E as in nuScenes: 32 beams, +10.67 to -30.67 deg, ~1090 columns per turn, 20 Hz.
    Nusc32,
    /// Every other KITTI beam and about half the columns: ~32k rays, so CPU training stays affordable.
    Lite32,
}

/// Everything the ray caster needs to know about a sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensor {
    /// Elevation of each beam, radians, top beam first.
    pub elevations: Vec<f32>,
    /// Columns (azimuth steps) per turn.
    pub columns: usize,
    /// Turns per second.
    pub rate_hz: f64,
    /// Mounting height of the optical centre above the road, metres.
    pub height_m: f32,
    /// Farthest return, metres.
    pub max_range_m: f32,
    /// Nearest return, metres (closer echoes are lost in the ego car's own body).
    pub min_range_m: f32,
    /// Standard deviation of the range noise, metres (datasheets: about 2 cm).
    pub range_sigma_m: f32,
    /// Share of returns lost at random whatever the target (electronics, multipath).
    pub dropout: f32,
}

impl SensorModel {
    pub fn sensor(self) -> Sensor {
        match self {
            SensorModel::Kitti64 => Sensor {
                elevations: hdl64_elevations(),
                columns: 2083, // 0.1728 deg: ~2000 returns per beam and turn at 10 Hz
                rate_hz: 10.0,
                height_m: 1.73,
                max_range_m: 120.0,
                min_range_m: 2.5,
                range_sigma_m: 0.02,
                dropout: 0.02,
            },
            SensorModel::Nusc32 => Sensor {
                elevations: (0..32).map(|i| (10.67 - i as f32 * (41.34 / 31.0)).to_radians()).collect(),
                columns: 1090, // 0.33 deg
                rate_hz: 20.0,
                height_m: 1.84,
                max_range_m: 100.0,
                min_range_m: 1.5,
                range_sigma_m: 0.02,
                dropout: 0.02,
            },
            SensorModel::Lite32 => Sensor {
                elevations: hdl64_elevations().into_iter().step_by(2).collect(),
                columns: 1024,
                rate_hz: 10.0,
                height_m: 1.73,
                max_range_m: 120.0,
                min_range_m: 2.5,
                range_sigma_m: 0.02,
                dropout: 0.02,
            },
        }
    }
}

/// HDL-64E: an upper block of 32 lasers from +2.0 to -8.33 deg and a lower block of 32 from -8.83 to -24.9 deg.
fn hdl64_elevations() -> Vec<f32> {
    let upper = (0..32).map(|i| 2.0 - i as f32 * (10.33 / 31.0));
    let lower = (0..32).map(|i| -8.83 - i as f32 * (16.07 / 31.0));
    upper.chain(lower).map(f32::to_radians).collect()
}

impl Sensor {
    pub fn rays_per_turn(&self) -> usize {
        self.elevations.len() * self.columns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beam_layouts_match_datasheets() {
        let k = SensorModel::Kitti64.sensor();
        assert_eq!(k.elevations.len(), 64);
        assert!((k.elevations[0].to_degrees() - 2.0).abs() < 1e-4);
        assert!((k.elevations[63].to_degrees() + 24.9).abs() < 1e-3);
        assert!(k.rays_per_turn() > 130_000);
        let n = SensorModel::Nusc32.sensor();
        assert_eq!(n.elevations.len(), 32);
        assert!((n.elevations[31].to_degrees() + 30.67).abs() < 1e-3);
        assert_eq!(SensorModel::Lite32.sensor().elevations.len(), 32);
    }
}

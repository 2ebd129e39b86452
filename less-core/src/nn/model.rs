//! The segmentation network (paper Sec. 3.5: LESS is "applicable to nearly any backbone"; the paper uses
//! Cylinder3D). [`Backbone`] is the interface: points in, per-point embeddings f(x) out. The default,
//! [`PolarNet`], follows Cylinder3D's idea on a 2D polar grid: a per-point MLP, features mean-pooled into
//! polar (range, azimuth) cells, a convolutional encoder-decoder over the cells, cell features brought back
//! to the points and fused with their own. [`Segmenter`] adds the classifier and the projection head h whose
//! normalised output feeds the prototype loss.
//!
//! Input features per point: x, y, z, remission, range in the xy plane, and a time channel (0 for a single
//! scan; the scan's time offset for a fused multi-scan cloud, paper Sec. 3.6).
//!
//! The grid is a [`Grid`]: the polar bird's-eye view (PolarNet, the default), or the sensor's spherical range
//! image (RangeNet++, SalsaNext, CENet), whose rows are elevation bins and whose columns are azimuth bins. A
//! range image is dense where a scan has returns and gives a pedestrian its own pixels instead of sharing a
//! bird's-eye cell with the sidewalk under it; the point MLP, pooling, encoder-decoder and gather back to the
//! points are the same for both.

use candle_core::{DType, Device, Result, Tensor, D};
use serde::{Deserialize, Serialize};

use super::conv::{avg_pool2, upsample2, Conv};
pub use super::norm::RowNorm;
use super::Params;

/// Input feature channels per point.
pub const POINT_FEATURES: usize = 6;

/// A batch of point clouds (scans or fused clouds), concatenated.
#[derive(Clone, Debug)]
pub struct Batch {
    /// `[N, POINT_FEATURES]`.
    pub features: Tensor,
    /// `[N]` u32: the polar cell of each point, offset by `sample * cells` so samples never share a cell.
    pub cell: Tensor,
    /// Points per cell over the batch, `[B * cells, 1]` (at least 1, so empty cells divide by 1).
    pub cell_count: Tensor,
    pub samples: usize,
}

/// The 2D grid points are pooled into: its rows are `range_bins`, its columns `azimuth_bins`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum Grid {
    /// Bird's-eye polar cells: rows are range bins over [0, max_range_m) in the xy plane.
    #[default]
    Polar,
    /// A spherical range image: row 0 looks up at `fov_up_deg`, the last row down at `fov_down_deg`
    /// (elevation above the sensor's horizontal plane, degrees), in equal steps; a point outside the vertical
    /// field of view goes to the nearest row (RangeNet++'s projection clips the same way). The HDL-64E
    /// spans about +2.0 to -24.9 deg, the HDL-32E about +10.7 to -30.7 (sensors-and-scenes.md).
    Range { fov_up_deg: f32, fov_down_deg: f32 },
}

impl Grid {
    fn is_polar(&self) -> bool {
        *self == Grid::Polar
    }
}

/// Grid and network widths.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolarNetConfig {
    /// Which grid (absent: polar; not serialised then, so polar configs keep their run keys).
    #[serde(skip_serializing_if = "Grid::is_polar")]
    pub grid: Grid,
    /// Rows: range bins over [0, max_range_m) of the polar grid (Cylinder3D: 480), or elevation bins of the
    /// range image (64 for a 64-beam sensor). Columns: azimuth bins over 360 deg (Cylinder3D: 360; range-view
    /// networks 512 to 2048).
    pub range_bins: usize,
    pub azimuth_bins: usize,
    pub max_range_m: f32,
    /// Width of the point MLP and of the first grid stage; the grid doubles it at each of `depth` stages.
    pub width: usize,
    pub depth: usize,
    /// Embedding f(x) and projection head output sizes.
    pub embedding: usize,
    pub projection: usize,
    /// How the 3x3 convolutions run: im2col + matmul (default), or candle's own conv2d (the comparison
    /// `bench train` makes; same weights, same numbers).
    pub conv: ConvImpl,
    /// Pad the azimuth axis circularly (it is a circle: 359 deg neighbours 0 deg), as Cylinder3D does.
    pub circular_azimuth: bool,
}

/// The convolution implementation of the grid stages.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConvImpl {
    #[default]
    Im2col,
    CandleConv2d,
}

impl Default for PolarNetConfig {
    /// Sized to train in minutes on 2 CPU cores.
    fn default() -> Self {
        PolarNetConfig {
            grid: Grid::Polar,
            range_bins: 64,
            azimuth_bins: 256,
            max_range_m: 60.0,
            width: 16,
            depth: 3,
            embedding: 32,
            projection: 32,
            conv: ConvImpl::Im2col,
            circular_azimuth: true,
        }
    }
}

impl PolarNetConfig {
    /// A net small enough for tests to train end to end in seconds: a 32 x 64 grid over 40 m, width 8, two
    /// stages.
    pub fn tiny() -> Self {
        PolarNetConfig {
            range_bins: 32,
            azimuth_bins: 64,
            max_range_m: 40.0,
            width: 8,
            depth: 2,
            embedding: 16,
            projection: 8,
            ..Default::default()
        }
    }
}

impl crate::settings::Checked for PolarNetConfig {
    fn check_ranges(&self, r: &mut crate::settings::Ranges) {
        r.int("depth", self.depth, 1, 8, "grid stages");
        let div = self.pooling_divisor();
        for (key, v) in [("range_bins", self.range_bins), ("azimuth_bins", self.azimuth_bins)] {
            r.int(key, v, 1, 8192, "polar grid bins");
            r.require(key, v % div == 0, v, &format!("must be a multiple of 2^(depth - 1) = {div}: the grid is pooled by 2 at each of depth {} stages but the first", self.depth));
        }
        r.positive("max_range_m", self.max_range_m as f64, "the grid's range in metres");
        if let Grid::Range { fov_up_deg, fov_down_deg } = self.grid {
            r.within("grid", |r| {
                r.real("fov_up_deg", fov_up_deg as f64, (-90.0, false), (90.0, false), "degrees of elevation");
                r.real("fov_down_deg", fov_down_deg as f64, (-90.0, false), (90.0, false), "degrees of elevation");
                r.require(
                    "fov_down_deg",
                    fov_down_deg < fov_up_deg,
                    fov_down_deg,
                    &format!("must lie below fov_up_deg = {fov_up_deg}"),
                );
            });
        }
        r.int("width", self.width, 1, 1024, "channels");
        r.int("embedding", self.embedding, 1, 4096, "channels");
        r.int("projection", self.projection, 1, 4096, "channels");
    }
}

impl PolarNetConfig {
    /// The grid pools by 2 at each of `depth - 1` stages and upsamples back to concatenate with the skips, so
    /// both grid sides must divide by 2^(depth - 1).
    fn pooling_divisor(&self) -> usize {
        1usize << self.depth.saturating_sub(1).min(16)
    }

    /// Closer to the paper's Cylinder3D scale (for a GPU).
    pub fn full() -> Self {
        PolarNetConfig {
            grid: Grid::Polar,
            range_bins: 480,
            azimuth_bins: 360,
            max_range_m: 50.0,
            width: 32,
            depth: 4,
            embedding: 64,
            projection: 64,
            conv: ConvImpl::Im2col,
            circular_azimuth: true,
        }
    }

    pub fn cells(&self) -> usize {
        self.range_bins * self.azimuth_bins
    }

    /// Grid cell of a point (sensor frame). Polar: beyond `max_range_m` goes to the last range bin. Range
    /// image: above or below the field of view goes to the first or last row.
    pub fn cell_of(&self, x: f32, y: f32, z: f32) -> u32 {
        let r = (x * x + y * y).sqrt();
        let ri = match self.grid {
            Grid::Polar => ((r / self.max_range_m * self.range_bins as f32) as usize).min(self.range_bins - 1),
            Grid::Range { fov_up_deg, fov_down_deg } => {
                let elevation = z.atan2(r).to_degrees();
                let v = (fov_up_deg - elevation) / (fov_up_deg - fov_down_deg) * self.range_bins as f32;
                // `as usize` saturates: negative (above the field of view) gives row 0.
                (v.max(0.0) as usize).min(self.range_bins - 1)
            }
        };
        let a = (y.atan2(x) + std::f32::consts::PI) / std::f32::consts::TAU;
        let ai = ((a * self.azimuth_bins as f32) as usize).min(self.azimuth_bins - 1);
        (ri * self.azimuth_bins + ai) as u32
    }

    /// Build a batch from clouds of (x, y, z, remission, time) points.
    pub fn batch(&self, clouds: &[&[[f32; 5]]], device: &Device) -> Result<Batch> {
        let cells = self.cells();
        let n: usize = clouds.iter().map(|c| c.len()).sum();
        let mut feats = Vec::with_capacity(n * POINT_FEATURES);
        let mut cell = Vec::with_capacity(n);
        let mut count = vec![0f32; clouds.len() * cells];
        for (s, c) in clouds.iter().enumerate() {
            for p in c.iter() {
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
                // Coordinates scaled to about unit range for the first layer.
                feats.extend_from_slice(&[p[0] / 20.0, p[1] / 20.0, p[2] / 2.0, p[3], r / 20.0, p[4]]);
                let k = s * cells + self.cell_of(p[0], p[1], p[2]) as usize;
                cell.push(k as u32);
                count[k] += 1.0;
            }
        }
        for c in count.iter_mut() {
            *c = c.max(1.0);
        }
        Ok(Batch {
            features: Tensor::from_vec(feats, (n, POINT_FEATURES), device)?,
            cell: Tensor::from_vec(cell, n, device)?,
            cell_count: Tensor::from_vec(count, (clouds.len() * cells, 1), device)?,
            samples: clouds.len(),
        })
    }
}

/// Points in, per-point embeddings out.
pub trait Backbone {
    /// `[N, embedding]` for the batch; `train` switches normalisation statistics.
    fn forward(&self, batch: &Batch, train: bool) -> Result<Tensor>;
    fn embedding_dim(&self) -> usize;
}

/// y = x W + b over rows.
#[derive(Clone, Debug)]
pub struct Linear {
    pub w: Tensor,
    pub b: Tensor,
}

impl Linear {
    pub fn new(p: &mut Params, name: &str, i: usize, o: usize) -> Result<Linear> {
        let bound = (6.0 / i as f64).sqrt();
        Ok(Linear {
            w: p.uniform(&format!("{name}.weight"), (i, o), bound)?,
            b: p.constant(&format!("{name}.bias"), o, 0.0)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.w)?.broadcast_add(&self.b)
    }
}

/// conv - norm - ReLU on `[B, H, W, C]`.
#[derive(Debug)]
struct ConvBlock {
    conv: Conv,
    norm: RowNorm,
    imp: ConvImpl,
}

impl ConvBlock {
    fn new(p: &mut Params, name: &str, i: usize, o: usize, cfg: &PolarNetConfig) -> Result<ConvBlock> {
        let imp = cfg.conv;
        Ok(ConvBlock {
            conv: Conv::new(p, &format!("{name}.conv"), i, o, 3, 1, false, cfg.circular_azimuth)?,
            norm: RowNorm::new(p, &format!("{name}.norm"), o)?,
            imp,
        })
    }

    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (y, (b, h, w)) = match self.imp {
            ConvImpl::Im2col => self.conv.forward_flat(x)?,
            ConvImpl::CandleConv2d => {
                let y = self.conv.forward_candle(x)?;
                let (b, h, w, o) = y.dims4()?;
                (y.reshape((b * h * w, o))?, (b, h, w))
            }
        };
        let c = y.dim(1)?;
        self.norm.forward(&y, train)?.relu()?.reshape((b, h, w, c))
    }
}

/// The default backbone (see the module doc).
#[derive(Debug)]
pub struct PolarNet {
    pub cfg: PolarNetConfig,
    point_in: Linear,
    point_norm: RowNorm,
    point_out: Linear,
    down: Vec<(ConvBlock, ConvBlock)>,
    up: Vec<(ConvBlock, ConvBlock)>,
    fuse: Linear,
    fuse_norm: RowNorm,
}

impl PolarNet {
    pub fn new(p: &mut Params, cfg: PolarNetConfig) -> Result<PolarNet> {
        let w = cfg.width;
        let point_in = Linear::new(p, "point.0", POINT_FEATURES, w)?;
        let point_norm = RowNorm::new(p, "point.norm", w)?;
        let point_out = Linear::new(p, "point.1", w, w)?;
        let mut down = Vec::new();
        let mut c = w;
        for d in 0..cfg.depth {
            let o = w << d;
            down.push((
                ConvBlock::new(p, &format!("down{d}.a"), c, o, &cfg)?,
                ConvBlock::new(p, &format!("down{d}.b"), o, o, &cfg)?,
            ));
            c = o;
        }
        let mut up = Vec::new();
        for d in (0..cfg.depth - 1).rev() {
            let o = w << d;
            // Input: the upsampled deeper stage concatenated with the skip of this stage.
            up.push((
                ConvBlock::new(p, &format!("up{d}.a"), c + o, o, &cfg)?,
                ConvBlock::new(p, &format!("up{d}.b"), o, o, &cfg)?,
            ));
            c = o;
        }
        let fuse = Linear::new(p, "fuse", w + c, cfg.embedding)?;
        let fuse_norm = RowNorm::new(p, "fuse.norm", cfg.embedding)?;
        Ok(PolarNet { cfg, point_in, point_norm, point_out, down, up, fuse, fuse_norm })
    }
}

impl Backbone for PolarNet {
    fn forward(&self, batch: &Batch, train: bool) -> Result<Tensor> {
        let cfg = &self.cfg;
        let h = self.point_norm.forward(&self.point_in.forward(&batch.features)?, train)?.relu()?;
        let pf = self.point_out.forward(&h)?.relu()?;
        // Mean-pool point features into cells: index_add (its gradient is checked) and a division by counts.
        let w = cfg.width;
        let zeros = Tensor::zeros((batch.samples * cfg.cells(), w), pf.dtype(), pf.device())?;
        let grid = zeros.index_add(&batch.cell, &pf, 0)?.broadcast_div(&batch.cell_count.to_dtype(pf.dtype())?)?;
        let mut x = grid.reshape((batch.samples, cfg.range_bins, cfg.azimuth_bins, w))?;
        let mut skips = Vec::new();
        for (d, (a, b)) in self.down.iter().enumerate() {
            if d > 0 {
                x = avg_pool2(&x)?;
            }
            x = b.forward(&a.forward(&x, train)?, train)?;
            skips.push(x.clone());
        }
        skips.pop();
        for (a, b) in &self.up {
            let skip = skips.pop().expect("one skip per up stage");
            x = Tensor::cat(&[upsample2(&x)?, skip], 3)?;
            x = b.forward(&a.forward(&x, train)?, train)?;
        }
        let c = x.dim(3)?;
        let cells = x.reshape((batch.samples * cfg.cells(), c))?;
        let back = cells.index_select(&batch.cell, 0)?;
        let fused = Tensor::cat(&[pf, back], 1)?;
        self.fuse_norm.forward(&self.fuse.forward(&fused)?, train)?.relu()
    }

    fn embedding_dim(&self) -> usize {
        self.cfg.embedding
    }
}

/// A backbone with its classifier and projection head.
pub struct Segmenter<B: Backbone> {
    pub backbone: B,
    pub classifier: Linear,
    pub head: (Linear, Linear),
}

/// What the segmenter gives for a batch.
pub struct Output {
    /// `[N, C]` log-probabilities over the training classes (column k - 1 = class k).
    pub log_probs: Tensor,
    /// `[N, projection]` the projection head's output (normalised by the prototype loss).
    pub projection: Tensor,
}

impl<B: Backbone> Segmenter<B> {
    pub fn new(p: &mut Params, backbone: B, num_classes: usize, projection: usize) -> Result<Self> {
        let e = backbone.embedding_dim();
        Ok(Segmenter {
            classifier: Linear::new(p, "classifier", e, num_classes)?,
            head: (Linear::new(p, "head.0", e, e)?, Linear::new(p, "head.1", e, projection)?),
            backbone,
        })
    }

    pub fn forward(&self, batch: &Batch, train: bool) -> Result<Output> {
        let f = self.backbone.forward(batch, train)?;
        let log_probs = candle_nn::ops::log_softmax(&self.classifier.forward(&f)?, D::Minus1)?;
        let projection = self.head.1.forward(&self.head.0.forward(&f)?.relu()?)?;
        Ok(Output { log_probs, projection })
    }

    /// Predicted training class (1-based) per point.
    pub fn predict(&self, batch: &Batch) -> Result<Vec<u8>> {
        let lp = self.forward(batch, false)?.log_probs;
        Ok(lp.argmax(D::Minus1)?.to_dtype(DType::U32)?.to_vec1::<u32>()?.into_iter().map(|k| k as u8 + 1).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::loss::weighted_ce;
    use candle_nn::Optimizer;

    /// A toy scan: ground points (class 1) on a ring and a pole-like column (class 2) and a box (class 3).
    fn toy_scan() -> (Vec<[f32; 5]>, Vec<u32>) {
        let mut pts = Vec::new();
        let mut y = Vec::new();
        for i in 0..600 {
            let a = i as f32 * 0.0105;
            let r = 4.0 + (i % 30) as f32 * 0.5;
            pts.push([r * a.cos(), r * a.sin(), -1.7, 0.2, 0.0]);
            y.push(0);
        }
        for i in 0..120 {
            pts.push([6.0, 2.0, -1.7 + i as f32 * 0.03, 0.4, 0.0]);
            y.push(1);
        }
        for i in 0..180 {
            let (u, v) = ((i % 12) as f32 * 0.15, (i / 12) as f32 * 0.1);
            pts.push([-5.0 + u, 3.0, -1.5 + v, 0.7, 0.0]);
            y.push(2);
        }
        (pts, y)
    }

    /// Trains a tiny model of `cfg` on the toy scan for 60 Adam steps: (first loss, last loss, training
    /// accuracy).
    fn overfit_toy_scan(cfg: PolarNetConfig) -> Result<(f32, f32, f64)> {
        let dev = Device::Cpu;
        let mut p = Params::new(7, dev.clone(), DType::F32);
        let backbone = PolarNet::new(&mut p, cfg.clone())?;
        let net = Segmenter::new(&mut p, backbone, 3, 8)?;
        let (pts, y) = toy_scan();
        let batch = cfg.batch(&[&pts], &dev)?;
        let idx = Tensor::arange(0u32, pts.len() as u32, &dev)?;
        let yt = Tensor::new(y.as_slice(), &dev)?;
        let w = Tensor::new(&[1f32, 1.0, 1.0], &dev)?;
        let mut opt = candle_nn::AdamW::new(
            p.trainable(),
            candle_nn::ParamsAdamW { lr: 1e-2, weight_decay: 0.0, ..Default::default() },
        )?;
        let mut first = None;
        let mut last = 0.0;
        for _ in 0..60 {
            let out = net.forward(&batch, true)?;
            let loss = weighted_ce(&out.log_probs, &idx, &yt, &w)?;
            last = loss.to_scalar::<f32>()?;
            first.get_or_insert(last);
            opt.backward_step(&loss)?;
        }
        let pred = net.predict(&batch)?;
        let acc = pred.iter().zip(&y).filter(|(p, t)| **p as u32 == **t + 1).count() as f64 / y.len() as f64;
        Ok((first.unwrap(), last, acc))
    }

    #[test]
    fn a_tiny_model_overfits_a_tiny_scan() -> Result<()> {
        let cfg = PolarNetConfig {
            range_bins: 16,
            azimuth_bins: 32,
            max_range_m: 20.0,
            width: 8,
            depth: 2,
            embedding: 16,
            projection: 8,
            ..Default::default()
        };
        let (first, last, acc) = overfit_toy_scan(cfg)?;
        assert!(last < 0.2 * first, "loss fell only from {first} to {last}");
        assert!(acc > 0.95, "training accuracy {acc}");
        Ok(())
    }

    #[test]
    fn cells_cover_the_polar_grid() {
        let cfg = PolarNetConfig::default();
        assert_eq!(cfg.cell_of(0.1, 0.0, 0.0) as usize / cfg.azimuth_bins, 0);
        assert_eq!(cfg.cell_of(1000.0, 0.0, 0.0) as usize / cfg.azimuth_bins, cfg.range_bins - 1);
        let a = cfg.cell_of(10.0, 0.001, 0.0) as usize % cfg.azimuth_bins;
        let b = cfg.cell_of(10.0, -0.001, 0.0) as usize % cfg.azimuth_bins;
        assert!(a.abs_diff(b) <= 1, "the azimuth bins are contiguous across 0 deg");
        assert!((cfg.cell_of(-10.0, 0.001, 0.0) as usize) < cfg.cells());
        // The polar grid ignores height.
        assert_eq!(cfg.cell_of(10.0, 3.0, -1.7), cfg.cell_of(10.0, 3.0, 2.0));
    }

    /// A 64 x 512 range image over +2 to -24.9 deg: 0.42 deg per row, 0.70 deg per column.
    fn range_cfg() -> PolarNetConfig {
        PolarNetConfig {
            grid: Grid::Range { fov_up_deg: 2.0, fov_down_deg: -24.9 },
            range_bins: 64,
            azimuth_bins: 512,
            ..Default::default()
        }
    }

    /// The point at `range` metres (xy plane), `az` and `el` degrees.
    fn at(range: f32, az: f32, el: f32) -> [f32; 3] {
        let (az, el) = (az.to_radians(), el.to_radians());
        [range * az.cos(), range * az.sin(), range * el.tan()]
    }

    #[test]
    fn range_image_pixels_are_elevation_rows_and_azimuth_columns() {
        let cfg = range_cfg();
        let step = 26.9 / 64.0;
        let pixel = |p: [f32; 3]| {
            let k = cfg.cell_of(p[0], p[1], p[2]) as usize;
            (k / cfg.azimuth_bins, k % cfg.azimuth_bins)
        };
        // Row k spans elevations (2 - (k + 1) step, 2 - k step]; a point in the middle of a row lands in it.
        for k in [0usize, 1, 31, 62, 63] {
            let el = 2.0 - (k as f32 + 0.5) * step;
            assert_eq!(pixel(at(12.0, 30.0, el)).0, k, "elevation {el}");
        }
        // The same row at any range: a range image bins directions, not distances.
        assert_eq!(pixel(at(3.0, 30.0, -10.0)), pixel(at(60.0, 30.0, -10.0)));
        // Outside the field of view: clipped to the first and last rows.
        assert_eq!(pixel(at(10.0, 30.0, 15.0)).0, 0);
        assert_eq!(pixel(at(10.0, 30.0, -60.0)).0, 63);
        // Columns: azimuth -180 deg is column 0, straight ahead (0 deg) the middle, 0.70 deg each.
        assert_eq!(pixel(at(10.0, 0.1, -5.0)).1, 256);
        assert_eq!(pixel(at(10.0, -0.1, -5.0)).1, 255);
        assert_eq!(pixel(at(10.0, 90.0 + 0.35, -5.0)).1, 384);
        assert_eq!(pixel(at(10.0, 179.9, -5.0)).1, 511);
    }

    #[test]
    fn a_range_image_batch_counts_collisions_and_gathers_back() -> Result<()> {
        let cfg = range_cfg();
        let p = |q: [f32; 3]| [q[0], q[1], q[2], 0.5, 0.0];
        // Two returns in one pixel (a pole in front of a wall), one alone, one above the field of view.
        let cloud =
            [p(at(5.0, 10.0, -3.0)), p(at(20.0, 10.05, -3.02)), p(at(8.0, -45.0, -12.0)), p(at(8.0, -45.0, 40.0))];
        let b = cfg.batch(&[&cloud, &cloud[..1]], &Device::Cpu)?;
        let cell = b.cell.to_vec1::<u32>()?;
        assert_eq!(cell[0], cell[1], "the two returns share a pixel");
        assert_ne!(cell[0], cell[2]);
        assert_eq!(cell[3] as usize / cfg.azimuth_bins, 0, "clipped to row 0");
        assert_eq!(
            cell[4] as usize,
            cfg.cells() + cell[0] as usize,
            "the second sample's pixels come after the first's"
        );
        let count = b.cell_count.flatten_all()?.to_vec1::<f32>()?;
        assert_eq!(count[cell[0] as usize], 2.0);
        assert_eq!(count[cell[2] as usize], 1.0);
        // Empty pixels divide by 1; every pixel's count sums to the points, plus one per empty pixel.
        let empty = count.iter().filter(|&&c| c == 1.0).count();
        assert_eq!(count.iter().sum::<f32>() as usize, 5 + empty - 3);
        Ok(())
    }

    #[test]
    fn a_tiny_range_view_model_overfits_a_tiny_scan() -> Result<()> {
        let cfg = PolarNetConfig {
            grid: Grid::Range { fov_up_deg: 30.0, fov_down_deg: -30.0 },
            range_bins: 16,
            azimuth_bins: 64,
            width: 8,
            depth: 2,
            embedding: 16,
            projection: 8,
            ..Default::default()
        };
        let (_, _, acc) = overfit_toy_scan(cfg)?;
        assert!(acc > 0.95, "training accuracy {acc}");
        Ok(())
    }

    #[test]
    fn grids_serialise_so_that_polar_configs_keep_their_keys() {
        let polar = serde_json::to_string(&PolarNetConfig::default()).unwrap();
        assert!(!polar.contains("grid"), "{polar}");
        let range: PolarNetConfig =
            toml::from_str("grid = { kind = \"range\", fov_up_deg = 2.0, fov_down_deg = -24.9 }\nrange_bins = 64")
                .unwrap();
        assert_eq!(range.grid, Grid::Range { fov_up_deg: 2.0, fov_down_deg: -24.9 });
        let back: PolarNetConfig = serde_json::from_str(&serde_json::to_string(&range).unwrap()).unwrap();
        assert_eq!(back, range);
        use crate::settings::Checked;
        let bad = PolarNetConfig { grid: Grid::Range { fov_up_deg: -25.0, fov_down_deg: 2.0 }, ..Default::default() };
        let v = bad.violations();
        assert_eq!(v.len(), 1, "{v:?}");
        assert!(format!("{}", v[0]).contains("grid.fov_down_deg"), "{}", v[0]);
    }
}

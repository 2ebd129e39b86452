//! Fast 2D convolution for channels-last (`[B, H, W, C]`) tensors on the CPU: im2col as a candle custom op
//! whose backward is col2im, then one large matmul that candle runs through its gemm.
//!
//! Why not `candle_nn::Conv2d`: measured on this project's 2-core machine, candle 0.11.1's CPU conv2d ran at about a
//! tenth of its own matmul speed (and its input-gradient as a direct conv_transpose loop at 7.7 GFLOP/s);
//! routing the same FLOPs through matmul is what makes CPU training affordable. Both custom ops are exact
//! (gathers and sums, no approximation) and parallel over output rows with rayon.
//!
//! The width axis can wrap around (`wrap_w`): a polar grid's azimuth is a circle, so the cells at 359 deg
//! neighbour those at 0 deg; zero padding there would cut every object that straddles the seam.

use super::Params;
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, Layout, Module, Result, Shape, Storage, Tensor, WithDType};
use rayon::prelude::*;

/// Geometry of one convolution: `k x k` kernel, stride, zero padding, over an `h x w` input of `c` channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geometry {
    pub b: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    /// Circular padding along W (zero padding along H either way).
    pub wrap_w: bool,
}

impl Geometry {
    pub fn out_hw(&self) -> (usize, usize) {
        ((self.h + 2 * self.pad - self.k) / self.stride + 1, (self.w + 2 * self.pad - self.k) / self.stride + 1)
    }
}

fn contiguous<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [T]> {
    let x = s.as_slice::<T>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&x[a..b]),
        None => bail!("im2col/col2im need a contiguous input"),
    }
}

/// `[B, H, W, C]` → `[B * Ho * Wo, k * k * C]`; column `(dy * k + dx) * C + c` of row `(b, oy, ox)` holds
/// `x[b, oy * s + dy - pad, ox * s + dx - pad, c]`, or 0 outside the image.
fn im2col<T: WithDType>(x: &[T], g: Geometry) -> Vec<T> {
    let (ho, wo) = g.out_hw();
    let row = g.k * g.k * g.c;
    let mut out = vec![T::zero(); g.b * ho * wo * row];
    out.par_chunks_mut(wo * row).enumerate().for_each(|(by, dst)| {
        let (b, oy) = (by / ho, by % ho);
        for ox in 0..wo {
            for dy in 0..g.k {
                let y = (oy * g.stride + dy) as isize - g.pad as isize;
                if y < 0 || y >= g.h as isize {
                    continue;
                }
                for dx in 0..g.k {
                    let mut xx = (ox * g.stride + dx) as isize - g.pad as isize;
                    if xx < 0 || xx >= g.w as isize {
                        if !g.wrap_w {
                            continue;
                        }
                        xx = xx.rem_euclid(g.w as isize);
                    }
                    let src = ((b * g.h + y as usize) * g.w + xx as usize) * g.c;
                    let d = ox * row + (dy * g.k + dx) * g.c;
                    dst[d..d + g.c].copy_from_slice(&x[src..src + g.c]);
                }
            }
        }
    });
    out
}

/// The adjoint of [`im2col`]: every input pixel gathers the column entries that copied it (race-free, so
/// parallel over input rows).
fn col2im<T: WithDType>(cols: &[T], g: Geometry) -> Vec<T> {
    let (ho, wo) = g.out_hw();
    let row = g.k * g.k * g.c;
    let mut out = vec![T::zero(); g.b * g.h * g.w * g.c];
    out.par_chunks_mut(g.w * g.c).enumerate().for_each(|(by, dst)| {
        let (b, y) = (by / g.h, by % g.h);
        for dy in 0..g.k {
            // Output rows oy with oy * s + dy - pad == y.
            let t = y as isize + g.pad as isize - dy as isize;
            if t < 0 || t % g.stride as isize != 0 {
                continue;
            }
            let oy = (t / g.stride as isize) as usize;
            if oy >= ho {
                continue;
            }
            // With wrapping, x also feeds the taps that read it as x - w or x + w (pad < w).
            let wraps: &[isize] = if g.wrap_w { &[-1, 0, 1] } else { &[0] };
            for x in 0..g.w {
                for dx in 0..g.k {
                    for &m in wraps {
                        let u = x as isize + m * g.w as isize + g.pad as isize - dx as isize;
                        if u < 0 || u % g.stride as isize != 0 {
                            continue;
                        }
                        let ox = (u / g.stride as isize) as usize;
                        if ox >= wo {
                            continue;
                        }
                        let src = ((b * ho + oy) * wo + ox) * row + (dy * g.k + dx) * g.c;
                        let d = x * g.c;
                        for c in 0..g.c {
                            dst[d + c] += cols[src + c];
                        }
                    }
                }
            }
        }
    });
    out
}

/// im2col as a differentiable candle op (backward: [`Col2Im`]).
#[derive(Clone, Copy, Debug)]
pub struct Im2Col {
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    /// Circular padding along W.
    pub wrap_w: bool,
}

impl Im2Col {
    fn geometry(&self, dims: &[usize]) -> Result<Geometry> {
        let &[b, h, w, c] = dims else { bail!("im2col expects [B, H, W, C], got {dims:?}") };
        if h + 2 * self.pad < self.k || w + 2 * self.pad < self.k || self.stride == 0 || (self.wrap_w && self.pad >= w)
        {
            bail!("im2col: kernel {} stride {} pad {} does not fit {h} x {w}", self.k, self.stride, self.pad);
        }
        Ok(Geometry { b, h, w, c, k: self.k, stride: self.stride, pad: self.pad, wrap_w: self.wrap_w })
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.geometry(l.dims())?;
        let (ho, wo) = g.out_hw();
        let shape = Shape::from((g.b * ho * wo, g.k * g.k * g.c));
        let out = match s {
            CpuStorage::F32(_) => CpuStorage::F32(im2col(contiguous::<f32>(s, l)?, g)),
            CpuStorage::F64(_) => CpuStorage::F64(im2col(contiguous::<f64>(s, l)?, g)),
            _ => bail!("im2col supports f32 and f64, got {:?}", s.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let g = self.geometry(arg.dims())?;
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&Col2Im { g })?))
    }
}

/// col2im as a candle op (the gradient of [`Im2Col`]; not itself differentiated).
#[derive(Clone, Copy, Debug)]
pub struct Col2Im {
    pub g: Geometry,
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im-nhwc"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.g;
        let (ho, wo) = g.out_hw();
        if l.dims() != [g.b * ho * wo, g.k * g.k * g.c] {
            bail!("col2im: got {:?} for geometry {g:?}", l.dims());
        }
        let shape = Shape::from((g.b, g.h, g.w, g.c));
        let out = match s {
            CpuStorage::F32(_) => CpuStorage::F32(col2im(contiguous::<f32>(s, l)?, g)),
            CpuStorage::F64(_) => CpuStorage::F64(col2im(contiguous::<f64>(s, l)?, g)),
            _ => bail!("col2im supports f32 and f64, got {:?}", s.dtype()),
        };
        Ok((out, shape))
    }
}

/// `cols [K, A] x w [A, B]` whose weight gradient `cols^T dy` is computed in row blocks in parallel.
///
/// candle's matmul backward forms `cols^T dy` as one gemm with a long inner dimension (K = B * H * W, often
/// 10^4 to 10^5) and a tiny output (A x B), which its gemm parallelises poorly (11 GFLOP/s measured, against
/// 90 for square products). The forward product is computed by candle beforehand and handed to this op, which
/// only attaches the backward.
struct MatMulBlocks {
    y: Tensor,
}

/// Rows per block of the weight-gradient product.
const GRAD_BLOCK_ROWS: usize = 4096;

impl CustomOp2 for MatMulBlocks {
    fn name(&self) -> &'static str {
        "matmul-row-blocks"
    }

    fn cpu_fwd(&self, _: &CpuStorage, _: &Layout, _: &CpuStorage, _: &Layout) -> Result<(CpuStorage, Shape)> {
        let y = self.y.contiguous()?;
        let (storage, layout) = y.storage_and_layout();
        let Storage::Cpu(cs) = &*storage else { bail!("matmul-row-blocks runs on the CPU") };
        let (a, b) = layout.contiguous_offsets().expect("contiguous");
        let out = match cs {
            CpuStorage::F32(v) => CpuStorage::F32(v[a..b].to_vec()),
            CpuStorage::F64(v) => CpuStorage::F64(v[a..b].to_vec()),
            _ => bail!("matmul-row-blocks supports f32 and f64"),
        };
        Ok((out, y.shape().clone()))
    }

    fn bwd(&self, cols: &Tensor, w: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dcols = grad.matmul(&w.t()?)?;
        let k = cols.dim(0)?;
        let blocks: Vec<(usize, usize)> =
            (0..k).step_by(GRAD_BLOCK_ROWS).map(|s| (s, GRAD_BLOCK_ROWS.min(k - s))).collect();
        let parts: Vec<Tensor> = blocks
            .into_par_iter()
            .map(|(s, n)| cols.narrow(0, s, n)?.t()?.matmul(&grad.narrow(0, s, n)?))
            .collect::<Result<_>>()?;
        let dw = Tensor::stack(&parts, 0)?.sum(0)?;
        Ok((Some(dcols), Some(dw)))
    }
}

/// `cols x w` with the blocked weight gradient of [`MatMulBlocks`] (plain candle matmul off the CPU).
pub fn matmul_blocks(cols: &Tensor, w: &Tensor) -> Result<Tensor> {
    if !cols.device().is_cpu() {
        return cols.matmul(w);
    }
    let y = cols.detach().matmul(&w.detach())?;
    cols.apply_op2(w, MatMulBlocks { y })
}

/// A `k x k` convolution over `[B, H, W, Cin]` giving `[B, Ho, Wo, Cout]`, as im2col + matmul. The weight is
/// `[k * k * Cin, Cout]` (rows ordered as the im2col columns), the bias `[Cout]`.
#[derive(Clone, Debug)]
pub struct Conv {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub op: Im2Col,
}

impl Conv {
    /// He-uniform initialised weights named `NAME.weight` (and `NAME.bias`); `wrap_w` pads W circularly.
    pub fn new(
        p: &mut Params,
        name: &str,
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        bias: bool,
        wrap_w: bool,
    ) -> Result<Conv> {
        let bound = (6.0 / (k * k * cin) as f64).sqrt();
        let weight = p.uniform(&format!("{name}.weight"), (k * k * cin, cout), bound)?;
        let bias = if bias { Some(p.constant(&format!("{name}.bias"), cout, 0.0)?) } else { None };
        Ok(Conv { weight, bias, op: Im2Col { k, stride, pad: k / 2, wrap_w } })
    }

    /// The convolution as a matrix product, returning `[B * Ho * Wo, Cout]` (for a norm over the rows) and
    /// the output spatial size.
    pub fn forward_flat(&self, x: &Tensor) -> Result<(Tensor, (usize, usize, usize))> {
        let g = self.op.geometry(x.dims())?;
        let cols = x.contiguous()?.apply_op1(self.op)?;
        let mut y = matmul_blocks(&cols, &self.weight)?;
        if let Some(bias) = &self.bias {
            y = y.broadcast_add(bias)?;
        }
        let (ho, wo) = g.out_hw();
        Ok((y, (g.b, ho, wo)))
    }
}

impl Conv {
    /// The same convolution through candle's own `conv2d` (NCHW, weight viewed as `[O, C, kh, kw]`), circular
    /// padding along W done by concatenation: the reference the fast path is tested and benchmarked against.
    pub fn forward_candle(&self, x: &Tensor) -> Result<Tensor> {
        let (b, _, w, c) = x.dims4()?;
        let Im2Col { k, stride, pad, wrap_w } = self.op;
        let o = self.weight.dim(1)?;
        let wc = self.weight.reshape((k, k, c, o))?.permute((3, 2, 0, 1))?.contiguous()?;
        let y = if wrap_w && pad > 0 {
            let xw = Tensor::cat(&[x.narrow(2, w - pad, pad)?, x.clone(), x.narrow(2, 0, pad)?], 2)?;
            let zeros = Tensor::zeros((b, pad, w + 2 * pad, c), x.dtype(), x.device())?;
            let xp = Tensor::cat(&[zeros.clone(), xw, zeros], 1)?;
            xp.permute((0, 3, 1, 2))?.contiguous()?.conv2d(&wc, 0, stride, 1, 1)?
        } else {
            x.permute((0, 3, 1, 2))?.contiguous()?.conv2d(&wc, pad, stride, 1, 1)?
        };
        let y = y.permute((0, 2, 3, 1))?.contiguous()?;
        match &self.bias {
            Some(bias) => y.broadcast_add(bias),
            None => Ok(y),
        }
    }
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (y, (b, ho, wo)) = self.forward_flat(x)?;
        let cout = y.dim(1)?;
        y.reshape((b, ho, wo, cout))
    }
}

/// 2 x 2 average pooling of `[B, H, W, C]` (H and W even) from reshapes and sums, whose gradients candle
/// computes correctly (unlike its `max_pool2d`: see the notes).
pub fn avg_pool2(x: &Tensor) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    if h % 2 != 0 || w % 2 != 0 {
        bail!("avg_pool2 needs even sizes, got {h} x {w}");
    }
    (x.reshape((b, h / 2, 2, w / 2, 2, c))?.sum(4)?.sum(2)? * 0.25)?.contiguous()
}

/// Nearest 2x upsampling of `[B, H, W, C]` (its gradient is the 2 x 2 sum).
pub fn upsample2(x: &Tensor) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    x.reshape((b, h, 1, w, 1, c))?.broadcast_as((b, h, 2, w, 2, c))?.contiguous()?.reshape((b, 2 * h, 2 * w, c))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, IndexOp, Var};

    fn rand(shape: &[usize], seed: u64) -> Vec<f64> {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..shape.iter().product::<usize>()).map(|_| r.random_range(-1.0..1.0)).collect()
    }

    #[test]
    fn matches_candle_conv2d() -> Result<()> {
        let dev = Device::Cpu;
        for (k, stride, wrap_w) in
            [(3, 1, false), (3, 2, false), (1, 1, false), (5, 1, false), (3, 1, true), (5, 2, true)]
        {
            let (b, h, w, c, o) = (2, 7, 6, 3, 4);
            let x = Tensor::from_vec(rand(&[b, h, w, c], 1), (b, h, w, c), &dev)?;
            let wt = Tensor::from_vec(rand(&[k * k * c, o], 2), (k * k * c, o), &dev)?;
            let conv = Conv { weight: wt.clone(), bias: None, op: Im2Col { k, stride, pad: k / 2, wrap_w } };
            let ours = conv.forward(&x)?;
            let theirs = conv.forward_candle(&x)?;
            assert_eq!(ours.dims(), theirs.dims(), "k {k} stride {stride} wrap {wrap_w}");
            let diff = (ours - theirs)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f64>()?;
            assert!(diff < 1e-10, "k {k} stride {stride} wrap {wrap_w}: max difference {diff}");
        }
        Ok(())
    }

    #[test]
    fn gradients_match_finite_differences() -> Result<()> {
        let dev = Device::Cpu;
        for (k, stride, wrap_w) in [(3, 1, false), (3, 2, false), (3, 1, true), (3, 2, true)] {
            let (b, h, w, c, o) = (1, 5, 4, 2, 3);
            let x = Var::from_tensor(&Tensor::from_vec(rand(&[b, h, w, c], 3), (b, h, w, c), &dev)?)?;
            let wt = Var::from_tensor(&Tensor::from_vec(rand(&[k * k * c, o], 4), (k * k * c, o), &dev)?)?;
            let conv = |x: &Tensor, wt: &Tensor| -> Result<Tensor> {
                let c = Conv { weight: wt.clone(), bias: None, op: Im2Col { k, stride, pad: 1, wrap_w } };
                // A loss that weighs every output differently, so every gradient entry is tested.
                let y = c.forward(x)?;
                let m = Tensor::from_vec(rand(y.dims(), 5), y.shape(), &dev)?;
                (y * m)?.sum_all()
            };
            let loss = conv(x.as_tensor(), wt.as_tensor())?;
            let grads = loss.backward()?;
            for (var, other, is_x) in [(&x, &wt, true), (&wt, &x, false)] {
                let g = grads.get(var.as_tensor()).expect("gradient").flatten_all()?.to_vec1::<f64>()?;
                let base = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
                let eps = 1e-6;
                for i in 0..base.len() {
                    let mut p = base.clone();
                    p[i] += eps;
                    let tp = Tensor::from_vec(p.clone(), var.shape(), &dev)?;
                    p[i] -= 2.0 * eps;
                    let tm = Tensor::from_vec(p, var.shape(), &dev)?;
                    let (lp, lm) = if is_x {
                        (conv(&tp, other.as_tensor())?, conv(&tm, other.as_tensor())?)
                    } else {
                        (conv(other.as_tensor(), &tp)?, conv(other.as_tensor(), &tm)?)
                    };
                    let num = (lp.to_scalar::<f64>()? - lm.to_scalar::<f64>()?) / (2.0 * eps);
                    assert!(
                        (num - g[i]).abs() < 1e-6,
                        "k {k} s {stride} {} [{i}]: {num} vs {}",
                        if is_x { "x" } else { "w" },
                        g[i]
                    );
                }
            }
        }
        Ok(())
    }

    #[test]
    fn pooling_and_upsampling_shapes_and_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::from_vec(rand(&[1, 4, 4, 2], 7), (1, 4, 4, 2), &dev)?)?;
        let p = avg_pool2(x.as_tensor())?;
        assert_eq!(p.dims(), &[1, 2, 2, 2]);
        let u = upsample2(&p)?;
        assert_eq!(u.dims(), &[1, 4, 4, 2]);
        // Pool then upsample then sum: each input contributes 4 * 1/4 = 1.
        let g = u.sum_all()?.backward()?;
        let gx = g.get(x.as_tensor()).unwrap().flatten_all()?.to_vec1::<f64>()?;
        assert!(gx.iter().all(|v| (v - 1.0).abs() < 1e-12), "{gx:?}");
        // The pooled value is the mean of its 2 x 2 block.
        let v = x.as_tensor().i((0, 0..2, 0..2, 0))?.sum_all()?.to_scalar::<f64>()? / 4.0;
        let pv = p.i((0, 0, 0, 0))?.to_scalar::<f64>()?;
        assert!((v - pv).abs() < 1e-12);
        Ok(())
    }
}

//! Batch normalisation over the rows of `[N, C]` as one fused candle op (forward and backward written out),
//! with running statistics for evaluation.
//!
//! Why fused: candle's fused norms have no gradient (see the notes), and the same norm composed of candle ops
//! costs about ten tensor passes forward and twenty backward, each a fresh allocation and several a strided
//! reduction over rows; `bench train` spent more time there than in the convolutions. Sums run in f64 over
//! fixed row blocks combined in order, so results do not depend on the thread count.

use candle_core::{bail, CpuStorage, CustomOp3, Layout, Result, Shape, Storage, Tensor, WithDType};
use rayon::prelude::*;

use super::Params;

/// Rows per partial sum (fixed, so the summation order is the same for any thread count).
const BLOCK_ROWS: usize = 2048;
const EPS: f64 = 1e-5;

/// Per-channel sums of `f(row, channel)` over the rows of a `[n, c]` slice, in f64, block by block.
fn column_sums<T: WithDType>(x: &[T], c: usize, f: impl Fn(usize, usize, f64) -> f64 + Sync) -> Vec<f64> {
    let parts: Vec<Vec<f64>> = x
        .par_chunks(BLOCK_ROWS * c)
        .enumerate()
        .map(|(b, chunk)| {
            let mut s = vec![0f64; c];
            for (r, row) in chunk.chunks_exact(c).enumerate() {
                let i = b * BLOCK_ROWS + r;
                for (j, v) in row.iter().enumerate() {
                    s[j] += f(i, j, v.to_f64());
                }
            }
            s
        })
        .collect();
    let mut total = vec![0f64; c];
    for p in parts {
        for (t, v) in total.iter_mut().zip(p) {
            *t += v;
        }
    }
    total
}

fn slice<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s.as_slice::<T>()?[a..b]),
        None => bail!("row norm needs contiguous inputs"),
    }
}

/// Mean and (biased) variance per channel of a `[N, C]` tensor.
pub fn batch_stats(x: &Tensor) -> Result<(Vec<f64>, Vec<f64>)> {
    let x = x.contiguous()?;
    let (n, c) = x.dims2()?;
    let (storage, layout) = x.storage_and_layout();
    let Storage::Cpu(cs) = &*storage else { bail!("row norm runs on the CPU") };
    fn stats<T: WithDType>(v: &[T], n: usize, c: usize) -> (Vec<f64>, Vec<f64>) {
        let mean: Vec<f64> = column_sums(v, c, |_, _, x| x).into_iter().map(|s| s / n.max(1) as f64).collect();
        let var = column_sums(v, c, |_, j, x| (x - mean[j]) * (x - mean[j]))
            .into_iter()
            .map(|s| s / n.max(1) as f64)
            .collect();
        (mean, var)
    }
    Ok(match cs {
        CpuStorage::F32(_) => stats(slice::<f32>(cs, layout)?, n, c),
        CpuStorage::F64(_) => stats(slice::<f64>(cs, layout)?, n, c),
        _ => bail!("row norm supports f32 and f64"),
    })
}

/// y = (x - mean) * inv_std * gamma + beta with the batch's own statistics; differentiable in x (through the
/// statistics too), gamma and beta.
struct BatchNormOp {
    mean: Vec<f64>,
    inv_std: Vec<f64>,
}

impl BatchNormOp {
    fn forward<T: WithDType>(&self, x: &[T], gamma: &[T], beta: &[T]) -> Vec<T> {
        let c = self.mean.len();
        let mut out = vec![T::zero(); x.len()];
        out.par_chunks_mut(BLOCK_ROWS * c).zip(x.par_chunks(BLOCK_ROWS * c)).for_each(|(o, xi)| {
            for (orow, xrow) in o.chunks_exact_mut(c).zip(xi.chunks_exact(c)) {
                for j in 0..c {
                    let xh = (xrow[j].to_f64() - self.mean[j]) * self.inv_std[j];
                    orow[j] = T::from_f64(xh * gamma[j].to_f64() + beta[j].to_f64());
                }
            }
        });
        out
    }

    /// (dx, dgamma, dbeta) for the upstream gradient `dy`.
    fn backward<T: WithDType>(&self, x: &[T], gamma: &[T], dy: &[T]) -> (Vec<T>, Vec<T>, Vec<T>) {
        let c = self.mean.len();
        let n = (x.len() / c.max(1)).max(1) as f64;
        let xhat = |i: usize, j: usize| (x[i * c + j].to_f64() - self.mean[j]) * self.inv_std[j];
        let sdy = column_sums(dy, c, |_, _, g| g);
        let sdyx = column_sums(dy, c, |i, j, g| g * xhat(i, j));
        let mut dx = vec![T::zero(); x.len()];
        dx.par_chunks_mut(BLOCK_ROWS * c).enumerate().for_each(|(b, o)| {
            for (r, orow) in o.chunks_exact_mut(c).enumerate() {
                let i = b * BLOCK_ROWS + r;
                for j in 0..c {
                    let k = gamma[j].to_f64() * self.inv_std[j] / n;
                    orow[j] = T::from_f64(k * (n * dy[i * c + j].to_f64() - sdy[j] - xhat(i, j) * sdyx[j]));
                }
            }
        });
        (dx, sdyx.into_iter().map(T::from_f64).collect(), sdy.into_iter().map(T::from_f64).collect())
    }
}

impl CustomOp3 for BatchNormOp {
    fn name(&self) -> &'static str {
        "row-batch-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let c = self.mean.len();
        if l1.dims().len() != 2 || l1.dims()[1] != c || l2.dims() != [c] || l3.dims() != [c] {
            bail!("row norm: x {:?}, gamma {:?}, beta {:?} for {c} channels", l1.dims(), l2.dims(), l3.dims());
        }
        let out = match s1 {
            CpuStorage::F32(_) => CpuStorage::F32(self.forward(slice::<f32>(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?)),
            CpuStorage::F64(_) => CpuStorage::F64(self.forward(slice::<f64>(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?)),
            _ => bail!("row norm supports f32 and f64"),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        _res: &Tensor,
        dy: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dg, db) = match x.dtype() {
            candle_core::DType::F32 => self.grads::<f32>(x, gamma, dy)?,
            candle_core::DType::F64 => self.grads::<f64>(x, gamma, dy)?,
            d => bail!("row norm supports f32 and f64, got {d:?}"),
        };
        Ok((Some(dx), Some(dg), Some(db)))
    }
}

impl BatchNormOp {
    fn grads<T: WithDType>(&self, x: &Tensor, gamma: &Tensor, dy: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let (x, gamma, dy) = (x.contiguous()?, gamma.contiguous()?, dy.contiguous()?);
        let ((sx, lx), (sg, lg), (sd, ld)) =
            (x.storage_and_layout(), gamma.storage_and_layout(), dy.storage_and_layout());
        let (Storage::Cpu(cx), Storage::Cpu(cg), Storage::Cpu(cd)) = (&*sx, &*sg, &*sd) else {
            bail!("row norm runs on the CPU")
        };
        let (dx, dg, db) = self.backward(slice::<T>(cx, lx)?, slice::<T>(cg, lg)?, slice::<T>(cd, ld)?);
        let (dev, c) = (x.device(), self.mean.len());
        Ok((Tensor::from_vec(dx, x.shape(), dev)?, Tensor::from_vec(dg, c, dev)?, Tensor::from_vec(db, c, dev)?))
    }
}

/// Batch normalisation over the rows of `[N, C]` (see the module doc), with running statistics.
#[derive(Debug)]
pub struct RowNorm {
    pub gamma: Tensor,
    pub beta: Tensor,
    /// Running mean and variance (checkpointed state, not trained).
    running: (candle_core::Var, candle_core::Var),
}

impl RowNorm {
    const MOMENTUM: f64 = 0.1;

    pub fn new(p: &mut Params, name: &str, c: usize) -> Result<RowNorm> {
        Ok(RowNorm {
            gamma: p.constant(&format!("{name}.gamma"), c, 1.0)?,
            beta: p.constant(&format!("{name}.beta"), c, 0.0)?,
            running: (
                p.state(&format!("{name}.running_mean"), c, 0.0)?,
                p.state(&format!("{name}.running_var"), c, 1.0)?,
            ),
        })
    }

    /// Training mode normalises with the batch's statistics and updates the running ones; evaluation uses
    /// the running ones.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let x = x.contiguous()?;
        let (rm, rv) = &self.running;
        if train {
            let (mean, var) = batch_stats(&x)?;
            let m = Self::MOMENTUM;
            let dev = x.device();
            let blend = |run: &candle_core::Var, new: &[f64]| -> Result<()> {
                let new = Tensor::new(new, dev)?.to_dtype(run.dtype())?;
                run.set(&((run.as_tensor().detach() * (1.0 - m))? + (new * m)?)?)
            };
            blend(rm, &mean)?;
            blend(rv, &var)?;
            let inv_std = var.iter().map(|v| 1.0 / (v + EPS).sqrt()).collect();
            x.apply_op3(&self.gamma, &self.beta, BatchNormOp { mean, inv_std })
        } else {
            let inv = (rv.as_tensor().detach() + EPS)?.sqrt()?.recip()?;
            x.broadcast_sub(&rm.as_tensor().detach())?
                .broadcast_mul(&inv)?
                .broadcast_mul(&self.gamma)?
                .broadcast_add(&self.beta)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    fn rand(n: usize, seed: u64) -> Vec<f64> {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| r.random_range(-2.0..3.0)).collect()
    }

    /// The same norm from plain candle ops (autograd for free), as the reference.
    fn composed(x: &Tensor, g: &Tensor, b: &Tensor) -> Result<Tensor> {
        let mean = x.mean(0)?;
        let c = x.broadcast_sub(&mean)?;
        let var = c.sqr()?.mean(0)?;
        c.broadcast_mul(&(var + EPS)?.sqrt()?.recip()?)?.broadcast_mul(g)?.broadcast_add(b)
    }

    #[test]
    fn matches_the_composed_norm_forward_and_backward() -> Result<()> {
        let dev = Device::Cpu;
        // More rows than a block, so the blocked sums are exercised.
        let (n, c) = (BLOCK_ROWS * 2 + 37, 3);
        let x = Var::from_tensor(&Tensor::from_vec(rand(n * c, 1), (n, c), &dev)?)?;
        let mut p = Params::new(0, dev.clone(), DType::F64);
        let norm = RowNorm::new(&mut p, "n", c)?;
        let g = Var::from_tensor(&Tensor::new(&[0.5f64, -1.5, 2.0], &dev)?)?;
        let b = Var::from_tensor(&Tensor::new(&[0.1f64, 0.0, -0.3], &dev)?)?;
        let norm = RowNorm { gamma: g.as_tensor().clone(), beta: b.as_tensor().clone(), running: norm.running };
        let w = Tensor::from_vec(rand(n * c, 2), (n, c), &dev)?;
        let ours = norm.forward(x.as_tensor(), true)?;
        let theirs = composed(x.as_tensor(), g.as_tensor(), b.as_tensor())?;
        let diff = (&ours - &theirs)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f64>()?;
        assert!(diff < 1e-12, "forward differs by {diff}");
        // A loss weighing every output differently.
        let go = (ours * &w)?.sum_all()?.backward()?;
        let gt = (theirs * &w)?.sum_all()?.backward()?;
        for (name, v) in [("x", &x), ("gamma", &g), ("beta", &b)] {
            let a = go.get(v.as_tensor()).expect("gradient");
            let e = gt.get(v.as_tensor()).expect("gradient");
            let d = (a - e)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f64>()?;
            assert!(d < 1e-9, "{name}: gradients differ by {d}");
        }
        Ok(())
    }

    #[test]
    fn gradient_matches_finite_differences() -> Result<()> {
        let dev = Device::Cpu;
        let (n, c) = (6, 2);
        let base = rand(n * c, 3);
        let w = Tensor::from_vec(rand(n * c, 4), (n, c), &dev)?;
        let mut p = Params::new(0, dev.clone(), DType::F64);
        let norm = RowNorm::new(&mut p, "n", c)?;
        let loss = |v: &[f64]| -> Result<f64> {
            let x = Tensor::from_vec(v.to_vec(), (n, c), &dev)?;
            (norm.forward(&x, true)? * &w)?.sum_all()?.to_scalar::<f64>()
        };
        let x = Var::from_tensor(&Tensor::from_vec(base.clone(), (n, c), &dev)?)?;
        let g = (norm.forward(x.as_tensor(), true)? * &w)?.sum_all()?.backward()?;
        let gx = g.get(x.as_tensor()).expect("gradient").flatten_all()?.to_vec1::<f64>()?;
        for i in 0..base.len() {
            let (mut a, mut b) = (base.clone(), base.clone());
            a[i] += 1e-6;
            b[i] -= 1e-6;
            let num = (loss(&a)? - loss(&b)?) / 2e-6;
            assert!((num - gx[i]).abs() < 1e-6, "[{i}] {num} vs {}", gx[i]);
        }
        Ok(())
    }

    #[test]
    fn running_statistics_follow_the_momentum_and_serve_evaluation() -> Result<()> {
        let dev = Device::Cpu;
        let mut p = Params::new(0, dev.clone(), DType::F64);
        let norm = RowNorm::new(&mut p, "n", 1)?;
        let x = Tensor::new(&[[1.0f64], [3.0]], &dev)?; // mean 2, variance 1
        norm.forward(&x, true)?;
        let rm = norm.running.0.as_tensor().to_vec1::<f64>()?[0];
        let rv = norm.running.1.as_tensor().to_vec1::<f64>()?[0];
        assert!((rm - 0.2).abs() < 1e-12 && (rv - 1.0).abs() < 1e-12, "{rm} {rv}");
        // Evaluation: (x - 0.2) / sqrt(1 + eps).
        let y = norm.forward(&Tensor::new(&[[1.2f64]], &dev)?, false)?.flatten_all()?.to_vec1::<f64>()?[0];
        assert!((y - 1.0 / (1.0 + EPS).sqrt()).abs() < 1e-12, "{y}");
        Ok(())
    }
}

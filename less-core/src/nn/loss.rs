//! The LESS training objective (paper Sec. 3.5, supplement S.1): L = L_sparse + L_propagated + L_weak +
//! L_proto, equal weights, each term switchable.
//!
//! Shapes: the network gives `log_probs` `[N, C]` (log-softmax over the C training classes, class id k stored
//! at column k - 1; the ignore class has no column). A label set is a list of point indices `idx` `[M]` (u32)
//! with targets `y` `[M]` (u32 columns, i.e. training id - 1).
//!
//! * [`weighted_ce`]: L_sparse and L_propagated, cross-entropy weighted by the inverse square root of each
//!   class's label frequency ([`class_weights`]), normalised by the summed weights (PyTorch's weighted mean).
//! * [`weak_loss`]: L_weak = -(1/n) sum_i log(1 - sum_{j not in W_i} p_ij), computed as the log of the
//!   probability mass on the allowed classes (a masked log-sum-exp of the log-probabilities), which is the same
//!   number without cancellation.
//! * [`lovasz_softmax`]: the Lovász-softmax loss (Berman et al., CVPR 2018), the convex surrogate of the
//!   per-class Jaccard loss that Cylinder3D trains with beside its weighted cross-entropy; beyond the paper's
//!   objective, an option of the training recipe.
//! * [`Prototypes`]: L_proto, a weighted softmax cross-entropy over cosine similarities (temperature 0.1)
//!   between projected embeddings and momentum prototypes P_c <- m P_c + (1 - m) mean(stopgrad(h(f(x)))).

use candle_core::{DType, Device, Result, Tensor, D};
use serde::{Deserialize, Serialize};

/// Which terms are on (experiment files switch them; Table 4's rows).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossTerms {
    pub sparse: bool,
    pub propagated: bool,
    pub weak: bool,
    pub proto: bool,
    /// The Lovász-softmax loss over the sparse labels, added to L_sparse (Cylinder3D's objective; not part
    /// of LESS's). Not serialised when off, so configs without it keep their run keys.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub lovasz: bool,
}

impl Default for LossTerms {
    fn default() -> Self {
        LossTerms { sparse: true, propagated: true, weak: true, proto: true, lovasz: false }
    }
}

/// Inverse-square-root class weights from label counts per class column: w_c = 1 / sqrt(n_c), rescaled so
/// the weights of classes with labels average 1; classes without labels get 0 (they never appear as targets).
pub fn class_weights(counts: &[u64]) -> Vec<f32> {
    let raw: Vec<f64> = counts.iter().map(|&n| if n > 0 { 1.0 / (n as f64).sqrt() } else { 0.0 }).collect();
    let present = raw.iter().filter(|w| **w > 0.0).count().max(1);
    let mean = raw.iter().sum::<f64>() / present as f64;
    raw.iter().map(|w| if mean > 0.0 { (w / mean) as f32 } else { 0.0 }).collect()
}

/// Weighted cross-entropy: sum_i w[y_i] * (-log p[idx_i, y_i]) / sum_i w[y_i]. Zero (with a gradient of zero)
/// when `idx` is empty.
pub fn weighted_ce(log_probs: &Tensor, idx: &Tensor, y: &Tensor, weights: &Tensor) -> Result<Tensor> {
    if idx.dim(0)? == 0 {
        return log_probs.sum_all()?.affine(0.0, 0.0);
    }
    let lp = log_probs.index_select(idx, 0)?;
    let picked = lp.gather(&y.unsqueeze(1)?, 1)?.squeeze(1)?;
    let w = weights.index_select(y, 0)?.to_dtype(lp.dtype())?;
    let num = (picked * &w)?.sum_all()?.neg()?;
    num.broadcast_div(&w.sum_all()?)
}

/// L_weak over the points `idx` whose allowed-class masks are `allowed` `[M, C]` (1 = clicked in the point's
/// component): -(1/M) sum_i log(sum_{j in W_i} p_ij). Zero when all probability sits on allowed classes.
pub fn weak_loss(log_probs: &Tensor, idx: &Tensor, allowed: &Tensor) -> Result<Tensor> {
    let m = idx.dim(0)?;
    if m == 0 {
        return log_probs.sum_all()?.affine(0.0, 0.0);
    }
    let lp = log_probs.index_select(idx, 0)?;
    let allowed = allowed.to_dtype(lp.dtype())?;
    // Disallowed classes are pushed to a log-probability of about -1e4 (exp underflows to exactly 0), so
    // the log-sum-exp is the log of the allowed mass; the offset is a constant and carries no gradient.
    let masked = (lp + ((allowed - 1.0)? * 1e4)?)?;
    let log_mass = masked.log_sum_exp(D::Minus1)?;
    (log_mass.sum_all()?.neg()? / m as f64)?.contiguous()
}

/// Lovász-softmax over the points `idx` with targets `y` (columns): the mean over the classes present in `y`
/// of the Lovász extension of the Jaccard loss, evaluated at the errors e_i = |[y_i = c] - p_ic|. Sorting the
/// errors is piecewise constant, so the loss is the dot product of the errors with a constant weight per
/// point and class (the Jaccard increments along the sorted order): the gradient of that product is the
/// reference implementation's gradient through its sort. Zero (with a zero gradient) when `idx` is empty.
pub fn lovasz_softmax(log_probs: &Tensor, idx: &Tensor, y: &Tensor) -> Result<Tensor> {
    use rayon::prelude::*;
    let m = idx.dim(0)?;
    if m == 0 {
        return log_probs.sum_all()?.affine(0.0, 0.0);
    }
    let c = log_probs.dim(1)?;
    let p = log_probs.index_select(idx, 0)?.exp()?;
    let ys = y.to_vec1::<u32>()?;
    let mut onehot = vec![0f32; m * c];
    for (i, &k) in ys.iter().enumerate() {
        onehot[i * c + k as usize] = 1.0;
    }
    let fg = Tensor::from_vec(onehot, (m, c), p.device())?.to_dtype(p.dtype())?;
    let err = (fg - &p)?.abs()?;
    let e = err.detach().to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    let mut present = vec![false; c];
    for &k in &ys {
        present[k as usize] = true;
    }
    let present: Vec<usize> = (0..c).filter(|&k| present[k]).collect();
    // One column of weights per present class: the Jaccard increments along the errors sorted descending.
    let columns: Vec<(usize, Vec<(u32, f64)>)> = present
        .par_iter()
        .map(|&k| {
            let order = descending((0..m).map(|i| e[i * c + k]));
            let gts = ys.iter().filter(|&&v| v as usize == k).count() as f64;
            let (mut cum_fg, mut cum_bg, mut prev) = (0.0f64, 0.0f64, 0.0f64);
            let w = order
                .iter()
                .map(|&(_, i)| {
                    let f = (ys[i as usize] as usize == k) as u8 as f64;
                    cum_fg += f;
                    cum_bg += 1.0 - f;
                    let jaccard = 1.0 - (gts - cum_fg) / (gts + cum_bg);
                    let g = jaccard - prev;
                    prev = jaccard;
                    (i, g)
                })
                .collect();
            (k, w)
        })
        .collect();
    let mut weights = vec![0f64; m * c];
    let share = 1.0 / present.len() as f64;
    for (k, col) in columns {
        for (i, g) in col {
            weights[i as usize * c + k] = g * share;
        }
    }
    let w = Tensor::from_vec(weights, (m, c), p.device())?.to_dtype(p.dtype())?;
    (err * w)?.sum_all()
}

/// The (error, point) pairs of non-negative `errors`, sorted by error descending, ties by ascending point
/// index, so the order, the Lovász weights and every run are deterministic. Non-negative floats order as
/// their bit patterns do, so the complemented bits sort them descending; the radix sort is stable, so equal
/// errors keep the ascending index order they start in. It is several times faster than a comparison sort
/// on a batch's tens of thousands of points per class.
fn descending(errors: impl Iterator<Item = f32>) -> Vec<(f32, u32)> {
    let mut order: Vec<(f32, u32)> = errors.enumerate().map(|(i, e)| (e, i as u32)).collect();
    radsort::sort_by_key(&mut order, |&(e, _)| !e.to_bits());
    order
}

/// Momentum prototypes for L_proto.
#[derive(Clone, Debug)]
pub struct Prototypes {
    /// `[C, D]`, one row per class column; not trained by gradients.
    pub p: Tensor,
    pub momentum: f64,
    pub temperature: f64,
}

pub(crate) fn l2_normalize(x: &Tensor) -> Result<Tensor> {
    let n = x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.clamp(1e-12, f64::INFINITY)?;
    x.broadcast_div(&n)
}

impl Prototypes {
    /// Randomly initialised prototypes (the paper's), momentum 0.99 and temperature 0.1 by default.
    pub fn new(init: Tensor, momentum: f64, temperature: f64) -> Prototypes {
        Prototypes { p: init, momentum, temperature }
    }

    /// Weighted cross-entropy of softmax(cos(z_i, P_c) / T) against y, over the points `idx` of the embedding
    /// `z` `[N, D]` (the projection head's output; normalised here).
    pub fn loss(&self, z: &Tensor, idx: &Tensor, y: &Tensor, weights: &Tensor) -> Result<Tensor> {
        if idx.dim(0)? == 0 {
            return z.sum_all()?.affine(0.0, 0.0);
        }
        let zs = l2_normalize(&z.index_select(idx, 0)?)?;
        let p = l2_normalize(&self.p.to_dtype(zs.dtype())?)?;
        let logits = (zs.matmul(&p.t()?)? / self.temperature)?;
        let lp = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
        let all = Tensor::arange(0u32, idx.dim(0)? as u32, z.device())?;
        weighted_ce(&lp, &all, y, weights)
    }

    /// P_c <- m P_c + (1 - m) mean_{i: y_i = c} stopgrad(z_i) for every class c present in `y` (the
    /// embeddings as they come from the head, before normalisation, as in the paper's formula).
    pub fn update(&mut self, z: &Tensor, idx: &Tensor, y: &Tensor) -> Result<()> {
        if idx.dim(0)? == 0 {
            return Ok(());
        }
        let zs = z.detach().index_select(idx, 0)?.to_dtype(DType::F64)?.to_vec2::<f64>()?;
        let ys = y.to_vec1::<u32>()?;
        let (c, d) = self.p.dims2()?;
        let mut sum = vec![0.0f64; c * d];
        let mut count = vec![0usize; c];
        for (row, &k) in zs.iter().zip(&ys) {
            let k = k as usize;
            count[k] += 1;
            for (s, v) in sum[k * d..(k + 1) * d].iter_mut().zip(row) {
                *s += v;
            }
        }
        let mut p = self.p.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
        for k in 0..c {
            if count[k] == 0 {
                continue;
            }
            for j in 0..d {
                let mean = sum[k * d + j] / count[k] as f64;
                p[k * d + j] = self.momentum * p[k * d + j] + (1.0 - self.momentum) * mean;
            }
        }
        self.p = Tensor::from_vec(p, (c, d), &Device::Cpu)?.to_device(self.p.device())?.to_dtype(self.p.dtype())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn t2(v: &[&[f64]]) -> Tensor {
        let (r, c) = (v.len(), v[0].len());
        Tensor::from_vec(v.iter().flat_map(|x| x.iter().copied()).collect::<Vec<_>>(), (r, c), &Device::Cpu).unwrap()
    }

    fn u32s(v: &[u32]) -> Tensor {
        Tensor::new(v, &Device::Cpu).unwrap()
    }

    #[test]
    fn class_weights_are_inverse_square_roots_averaging_one() {
        let w = class_weights(&[100, 25, 0, 4]);
        // raw 0.1, 0.2, 0, 0.5: mean 0.8 / 3.
        let mean = 0.8 / 3.0;
        assert!((w[0] as f64 - 0.1 / mean).abs() < 1e-6);
        assert!((w[1] as f64 - 0.2 / mean).abs() < 1e-6);
        assert_eq!(w[2], 0.0);
        assert!((w[3] as f64 - 0.5 / mean).abs() < 1e-6);
    }

    #[test]
    fn weighted_ce_matches_a_hand_computation() -> Result<()> {
        // Two classes; point 0 -> class 0 with p = 0.8, point 2 -> class 1 with p = 0.4; point 1 unlabelled.
        let lp = t2(&[&[0.8f64.ln(), 0.2f64.ln()], &[0.5f64.ln(), 0.5f64.ln()], &[0.6f64.ln(), 0.4f64.ln()]]);
        let w = Tensor::new(&[1.0f64, 3.0], &Device::Cpu)?;
        let l = weighted_ce(&lp, &u32s(&[0, 2]), &u32s(&[0, 1]), &w)?.to_scalar::<f64>()?;
        let expected = (1.0 * -(0.8f64.ln()) + 3.0 * -(0.4f64.ln())) / 4.0;
        assert!((l - expected).abs() < 1e-12, "{l} vs {expected}");
        Ok(())
    }

    #[test]
    fn weak_loss_matches_a_hand_computation_and_vanishes_on_allowed_mass() -> Result<()> {
        let probs = [[0.5, 0.3, 0.2], [0.1, 0.1, 0.8]];
        let lp = t2(&[&probs[0].map(f64::ln), &probs[1].map(f64::ln)]);
        // Point 0 may be class 0 or 2; point 1 only class 1.
        let allowed = t2(&[&[1.0, 0.0, 1.0], &[0.0, 1.0, 0.0]]);
        let l = weak_loss(&lp, &u32s(&[0, 1]), &allowed)?.to_scalar::<f64>()?;
        let expected = -((1.0f64 - 0.3).ln() + (1.0f64 - 0.9).ln()) / 2.0;
        assert!((l - expected).abs() < 1e-9, "{l} vs {expected}");
        // All mass on allowed classes: zero.
        let lp = t2(&[&[0.0, f64::NEG_INFINITY.max(-1e30), -1e30]]);
        let l = weak_loss(&lp, &u32s(&[0]), &t2(&[&[1.0, 0.0, 0.0]]))?.to_scalar::<f64>()?;
        assert!(l.abs() < 1e-12, "{l}");
        Ok(())
    }

    #[test]
    fn gradients_flow_through_every_loss() -> Result<()> {
        let dev = Device::Cpu;
        let logits = Var::from_tensor(&t2(&[&[0.3, -0.2, 0.5], &[1.0, 0.0, -1.0], &[0.2, 0.2, 0.1]]))?;
        let lp = candle_nn::ops::log_softmax(logits.as_tensor(), D::Minus1)?;
        let w = Tensor::new(&[1.0f64, 2.0, 0.5], &dev)?;
        let z = Var::from_tensor(&t2(&[&[1.0, 0.0], &[0.0, 1.0], &[0.5, 0.5]]))?;
        let protos = Prototypes::new(t2(&[&[1.0, 0.1], &[0.1, 1.0], &[-1.0, 0.0]]), 0.99, 0.1);
        let terms = [
            weighted_ce(&lp, &u32s(&[0, 1]), &u32s(&[2, 0]), &w)?,
            weak_loss(&lp, &u32s(&[1, 2]), &t2(&[&[0.0, 1.0, 1.0], &[1.0, 0.0, 0.0]]))?,
            protos.loss(z.as_tensor(), &u32s(&[0, 2]), &u32s(&[1, 0]), &w)?,
        ];
        for (k, t) in terms.iter().enumerate() {
            let g = t.backward()?;
            let var = if k == 2 { &z } else { &logits };
            let gv = g.get(var.as_tensor()).expect("a gradient").abs()?.sum_all()?.to_scalar::<f64>()?;
            assert!(gv > 1e-6, "term {k}: no gradient");
        }
        // The cross-entropy and weak gradients against finite differences on the logits.
        let lossfn = |k: usize, lg: &Tensor| -> f64 {
            let lp = candle_nn::ops::log_softmax(lg, D::Minus1).unwrap();
            let t = if k == 0 {
                weighted_ce(&lp, &u32s(&[0, 1]), &u32s(&[2, 0]), &w)
            } else {
                weak_loss(&lp, &u32s(&[1, 2]), &t2(&[&[0.0, 1.0, 1.0], &[1.0, 0.0, 0.0]]))
            };
            t.unwrap().to_scalar::<f64>().unwrap()
        };
        let base = logits.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        for (k, term) in terms.iter().enumerate().take(2) {
            let g = term.backward()?.get(logits.as_tensor()).unwrap().flatten_all()?.to_vec1::<f64>()?;
            for i in 0..base.len() {
                let mut a = base.clone();
                a[i] += 1e-6;
                let mut b = base.clone();
                b[i] -= 1e-6;
                let num = (lossfn(k, &Tensor::from_vec(a, (3, 3), &dev)?)
                    - lossfn(k, &Tensor::from_vec(b, (3, 3), &dev)?))
                    / 2e-6;
                assert!((num - g[i]).abs() < 1e-5, "term {k} logit[{i}]: {num} vs {}", g[i]);
            }
        }
        // Check the prototype loss gradient against finite differences on z.
        let f = |zv: &Tensor| protos.loss(zv, &u32s(&[0, 2]), &u32s(&[1, 0]), &w).unwrap().to_scalar::<f64>().unwrap();
        let g = terms[2].backward()?.get(z.as_tensor()).unwrap().flatten_all()?.to_vec1::<f64>()?;
        let base = z.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        for i in 0..base.len() {
            let mut a = base.clone();
            a[i] += 1e-6;
            let mut b = base.clone();
            b[i] -= 1e-6;
            let num = (f(&Tensor::from_vec(a, (3, 2), &dev)?) - f(&Tensor::from_vec(b, (3, 2), &dev)?)) / 2e-6;
            assert!((num - g[i]).abs() < 1e-5, "z[{i}]: {num} vs {}", g[i]);
        }
        Ok(())
    }

    /// The Jaccard loss of class `k` when the points of `wrong` are mispredicted (Berman et al.'s set
    /// function): |wrong| / |foreground ∪ wrong|.
    fn jaccard_of_set(y: &[u32], k: u32, wrong: &[usize]) -> f64 {
        let union = (0..y.len()).filter(|i| y[*i] == k || wrong.contains(i)).count();
        if union == 0 {
            0.0
        } else {
            wrong.len() as f64 / union as f64
        }
    }

    #[test]
    fn lovasz_softmax_equals_the_lovasz_extension_from_its_definition() -> Result<()> {
        // Five points, three classes (class 2 absent, so it is not averaged over).
        let lp = candle_nn::ops::log_softmax(
            &t2(&[&[2.0, 0.1, -1.0], &[0.5, 0.4, 0.0], &[-0.3, 1.2, 0.2], &[0.0, 0.0, 0.0], &[1.5, -0.5, 0.3]]),
            D::Minus1,
        )?;
        let y = [0u32, 1, 1, 0, 1];
        let got = lovasz_softmax(&lp, &u32s(&[0, 1, 2, 3, 4]), &u32s(&y))?.to_scalar::<f64>()?;
        // The Lovász extension of a set function F at errors e: sum_i e_(i) (F({1..i}) - F({1..i-1})) over
        // the errors sorted descending; written here from the definition, independently of the weights.
        let p = lp.exp()?.to_vec2::<f64>()?;
        let mut want = 0.0;
        for k in [0u32, 1] {
            let e: Vec<f64> = (0..5).map(|i| ((y[i] == k) as u8 as f64 - p[i][k as usize]).abs()).collect();
            let mut order: Vec<usize> = (0..5).collect();
            order.sort_by(|&a, &b| e[b].total_cmp(&e[a]));
            let mut ext = 0.0;
            for i in 0..5 {
                ext += e[order[i]] * (jaccard_of_set(&y, k, &order[..=i]) - jaccard_of_set(&y, k, &order[..i]));
            }
            want += ext / 2.0;
        }
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        // On hard 0/1 errors the extension is the Jaccard loss itself: every point right but one of class 1.
        let hard =
            t2(&[&[0.0, -1e3, -1e3], &[-1e3, 0.0, -1e3], &[0.0, -1e3, -1e3], &[0.0, -1e3, -1e3], &[-1e3, 0.0, -1e3]]);
        let l = lovasz_softmax(&hard, &u32s(&[0, 1, 2, 3, 4]), &u32s(&y))?.to_scalar::<f64>()?;
        // Class 0: {0, 3} plus the wrong point 2 -> 1/3; class 1: {1, 2, 4} with 2 missed -> 1/3.
        assert!((l - 1.0 / 3.0).abs() < 1e-9, "{l}");
        assert_eq!(lovasz_softmax(&lp, &u32s(&[]), &u32s(&[]))?.to_scalar::<f64>()?, 0.0);
        Ok(())
    }

    #[test]
    fn lovasz_errors_sort_descending_with_ties_by_index() {
        // Ties, zeros, a subnormal, 1.0 and values a bit apart: the order of the comparison it replaces.
        let mut errors = vec![0.5f32, 0.0, 1.0, 0.5, f32::from_bits(1), 0.25, 0.0, 1.0, 0.5000001, 0.25];
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
        errors.extend((0..5000).map(|_| (rand::Rng::random_range(&mut rng, 0..64) as f32) / 64.0));
        let got = descending(errors.iter().copied());
        let mut want: Vec<(f32, u32)> = errors.iter().enumerate().map(|(i, &e)| (e, i as u32)).collect();
        want.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        assert_eq!(got, want);
        assert_eq!(&got[..2], &[(1.0, 2), (1.0, 7)]);
        assert_eq!(got.last(), Some(&(0.0, want.iter().filter(|p| p.0 == 0.0).map(|p| p.1).max().unwrap())));
    }

    #[test]
    fn lovasz_softmax_gradient_matches_finite_differences() -> Result<()> {
        let dev = Device::Cpu;
        let rows: &[&[f64]] = &[&[0.3, -0.2, 0.5], &[1.0, 0.0, -1.0], &[0.2, 0.25, 0.1], &[-0.4, 0.9, 0.3]];
        let logits = Var::from_tensor(&t2(rows))?;
        let (idx, y) = (u32s(&[0, 1, 2, 3]), u32s(&[2, 0, 1, 1]));
        let f = |lg: &Tensor| {
            lovasz_softmax(&candle_nn::ops::log_softmax(lg, D::Minus1).unwrap(), &idx, &y)
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        };
        let g = f(logits.as_tensor());
        assert!(g > 0.0);
        let loss = lovasz_softmax(&candle_nn::ops::log_softmax(logits.as_tensor(), D::Minus1)?, &idx, &y)?;
        let grad = loss.backward()?.get(logits.as_tensor()).unwrap().flatten_all()?.to_vec1::<f64>()?;
        let base = logits.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        for i in 0..base.len() {
            let (mut a, mut b) = (base.clone(), base.clone());
            a[i] += 1e-6;
            b[i] -= 1e-6;
            let num = (f(&Tensor::from_vec(a, (4, 3), &dev)?) - f(&Tensor::from_vec(b, (4, 3), &dev)?)) / 2e-6;
            assert!((num - grad[i]).abs() < 1e-6, "logit[{i}]: {num} vs {}", grad[i]);
        }
        Ok(())
    }

    #[test]
    fn prototypes_follow_the_momentum_rule() -> Result<()> {
        let mut p = Prototypes::new(t2(&[&[1.0, 0.0], &[0.0, 1.0]]), 0.9, 0.1);
        let z = t2(&[&[2.0, 2.0], &[4.0, 0.0], &[9.0, 9.0]]);
        // Points 0 and 1 are class 1 (mean (3, 1)); point 2 is not in the label set; class 0 is absent.
        p.update(&z, &u32s(&[0, 1]), &u32s(&[1, 1]))?;
        let v = p.p.to_vec2::<f64>()?;
        assert_eq!(v[0], vec![1.0, 0.0]);
        assert!((v[1][0] - (0.9 * 0.0 + 0.1 * 3.0)).abs() < 1e-12);
        assert!((v[1][1] - (0.9 * 1.0 + 0.1 * 1.0)).abs() < 1e-12);
        Ok(())
    }
}

//! Adam with decoupled weight decay (Loshchilov & Hutter), the update of `candle_nn::AdamW` op for op, with
//! its state open: candle keeps the moment estimates and the step count private, so a checkpoint could not
//! hold them and a resumed run restarted Adam from zero moments. Here [`Adam::state`] and
//! [`Adam::load_state`] carry them, so a run resumed from a checkpoint takes exactly the steps an
//! uninterrupted run takes.

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
pub use candle_nn::ParamsAdamW;

/// One variable and its first and second moment estimates.
struct Slot {
    var: Var,
    m: Var,
    v: Var,
}

pub struct Adam {
    slots: Vec<Slot>,
    /// Updates taken so far (the bias corrections' exponent).
    step_t: usize,
    params: ParamsAdamW,
}

impl Adam {
    /// An optimiser over `vars` (their order names the moments in a checkpoint: keep it fixed).
    pub fn new(vars: Vec<Var>, params: ParamsAdamW) -> Result<Adam> {
        let slots = vars
            .into_iter()
            .filter(|var| var.dtype().is_float())
            .map(|var| {
                let m = Var::zeros(var.shape(), var.dtype(), var.device())?;
                let v = Var::zeros(var.shape(), var.dtype(), var.device())?;
                Ok(Slot { var, m, v })
            })
            .collect::<Result<_>>()?;
        Ok(Adam { slots, step_t: 0, params })
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    pub fn steps_taken(&self) -> usize {
        self.step_t
    }

    /// Back-propagate `loss` and take one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }

    /// One update; variables without a gradient keep their value and moments.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_t += 1;
        let ParamsAdamW { lr, beta1, beta2, eps, weight_decay } = self.params;
        let scale_m = 1f64 / (1f64 - beta1.powi(self.step_t as i32));
        let scale_v = 1f64 / (1f64 - beta2.powi(self.step_t as i32));
        for s in &self.slots {
            let Some(g) = grads.get(&s.var) else { continue };
            let next_m = ((s.m.as_tensor() * beta1)? + (g * (1.0 - beta1))?)?;
            let next_v = ((s.v.as_tensor() * beta2)? + (g.sqr()? * (1.0 - beta2))?)?;
            let m_hat = (&next_m * scale_m)?;
            let v_hat = (&next_v * scale_v)?;
            let decayed = (s.var.as_tensor() * (1f64 - lr * weight_decay))?;
            let adjusted = (m_hat / (v_hat.sqrt()? + eps)?)?;
            let next = (decayed - (adjusted * lr)?)?;
            s.m.set(&next_m)?;
            s.v.set(&next_v)?;
            s.var.set(&next)?;
        }
        Ok(())
    }

    /// The moments as named tensors (`adam.m.K`, `adam.v.K` for the K-th variable) and the step count.
    pub fn state(&self) -> (HashMap<String, Tensor>, usize) {
        let mut t = HashMap::new();
        for (k, s) in self.slots.iter().enumerate() {
            t.insert(format!("adam.m.{k}"), s.m.as_tensor().clone());
            t.insert(format!("adam.v.{k}"), s.v.as_tensor().clone());
        }
        (t, self.step_t)
    }

    /// Restore [`Adam::state`]: every moment must be there with its variable's shape.
    pub fn load_state(
        &mut self,
        get: impl Fn(&str) -> Option<Tensor>,
        step_t: usize,
    ) -> std::result::Result<(), String> {
        for (k, s) in self.slots.iter().enumerate() {
            for (name, var) in [(format!("adam.m.{k}"), &s.m), (format!("adam.v.{k}"), &s.v)] {
                let t = get(&name).ok_or_else(|| format!("no optimiser tensor `{name}`"))?;
                if t.shape() != var.shape() {
                    return Err(format!(
                        "optimiser tensor `{name}` has shape {:?}, the network's {:?}",
                        t.shape(),
                        var.shape()
                    ));
                }
                var.set(&t).map_err(|e| format!("optimiser tensor `{name}`: {e}"))?;
            }
        }
        self.step_t = step_t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::Optimizer;

    fn problem() -> Result<(Var, Tensor)> {
        let dev = Device::Cpu;
        let w = Var::from_tensor(&Tensor::new(&[[0.3f32, -1.2, 0.7], [2.0, 0.1, -0.4]], &dev)?)?;
        let x = Tensor::new(&[[1.0f32, 2.0], [-0.5, 0.25], [3.0, -1.0], [0.1, 0.9]], &dev)?;
        Ok((w, x))
    }

    fn loss(w: &Var, x: &Tensor) -> Result<Tensor> {
        x.matmul(w.as_tensor())?.tanh()?.sqr()?.sum_all()
    }

    /// Bit for bit candle's AdamW on the same problem, weight decay and rate changes included.
    #[test]
    fn takes_candle_adamws_steps_exactly() -> Result<()> {
        let params = ParamsAdamW { lr: 0.05, weight_decay: 0.01, ..Default::default() };
        let (wa, x) = problem()?;
        let (wb, _) = problem()?;
        let mut ours = Adam::new(vec![wa.clone()], params.clone())?;
        let mut theirs = candle_nn::AdamW::new(vec![wb.clone()], params)?;
        for step in 0..12 {
            let lr = if step < 6 { 0.05 } else { 0.005 };
            ours.set_learning_rate(lr);
            theirs.set_learning_rate(lr);
            ours.backward_step(&loss(&wa, &x)?)?;
            theirs.backward_step(&loss(&wb, &x)?)?;
            assert_eq!(wa.as_tensor().to_vec2::<f32>()?, wb.as_tensor().to_vec2::<f32>()?, "step {step}");
        }
        Ok(())
    }

    /// Stopped after 5 steps and restored into a fresh optimiser, it continues exactly as one that never
    /// stopped; restoring checks names and shapes.
    #[test]
    fn its_state_restores_exactly() -> Result<()> {
        let params = ParamsAdamW { lr: 0.05, weight_decay: 0.0, ..Default::default() };
        let (wa, x) = problem()?;
        let mut a = Adam::new(vec![wa.clone()], params.clone())?;
        for _ in 0..10 {
            a.backward_step(&loss(&wa, &x)?)?;
        }
        let (wb, _) = problem()?;
        let mut b = Adam::new(vec![wb.clone()], params.clone())?;
        for _ in 0..5 {
            b.backward_step(&loss(&wb, &x)?)?;
        }
        let (state, t) = b.state();
        let saved = wb.as_tensor().copy()?;
        let wc = Var::from_tensor(&saved)?;
        let mut c = Adam::new(vec![wc.clone()], params.clone())?;
        c.load_state(|n| state.get(n).cloned(), t).unwrap();
        for _ in 0..5 {
            c.backward_step(&loss(&wc, &x)?)?;
        }
        assert_eq!(c.steps_taken(), 10);
        assert_eq!(wa.as_tensor().to_vec2::<f32>()?, wc.as_tensor().to_vec2::<f32>()?);
        // Without the moments, the continuation differs: the state is what makes the resume exact.
        let wd = Var::from_tensor(&saved)?;
        let mut d = Adam::new(vec![wd.clone()], params.clone())?;
        for _ in 0..5 {
            d.backward_step(&loss(&wd, &x)?)?;
        }
        assert_ne!(wa.as_tensor().to_vec2::<f32>()?, wd.as_tensor().to_vec2::<f32>()?);
        let mut e = Adam::new(vec![Var::zeros((3, 3), DType::F32, &Device::Cpu)?], params)?;
        let err = e.load_state(|n| state.get(n).cloned(), t).unwrap_err();
        assert!(err.contains("adam.m.0") && err.contains("shape"), "{err}");
        Ok(())
    }
}

//! Neural-network building blocks on candle (paper Sec. 3.5 trains a segmentation backbone; supplement S.1
//! its settings). Only ops whose gradients were checked against finite differences are used.

pub mod adam;
pub mod conv;
pub mod loss;
pub mod model;
pub mod norm;

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::VarMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};

/// Trainable parameters, initialised from a seeded RNG (candle's CPU RNG cannot be seeded, so its
/// `VarBuilder` initialisers would make runs irreproducible) and kept in a `VarMap` for the optimiser and
/// for safetensors checkpoints (`varmap.save` / `varmap.load`).
pub struct Params {
    pub varmap: VarMap,
    pub device: Device,
    pub dtype: DType,
    rng: ChaCha8Rng,
    /// Names of non-trained state kept in the checkpoint (normalisation running statistics).
    state: std::collections::BTreeSet<String>,
}

impl Params {
    pub fn new(seed: u64, device: Device, dtype: DType) -> Params {
        Params { varmap: VarMap::new(), device, dtype, rng: ChaCha8Rng::seed_from_u64(seed), state: Default::default() }
    }

    fn insert_var(&mut self, name: &str, t: Tensor) -> Result<Var> {
        let var = Var::from_tensor(&t.to_dtype(self.dtype)?)?;
        let mut data = self.varmap.data().lock().expect("var map lock");
        if data.contains_key(name) {
            candle_core::bail!("parameter `{name}` registered twice");
        }
        data.insert(name.to_string(), var.clone());
        Ok(var)
    }

    fn insert(&mut self, name: &str, t: Tensor) -> Result<Tensor> {
        Ok(self.insert_var(name, t)?.as_tensor().clone())
    }

    /// Non-trained state saved with the checkpoint (updated with `Var::set`), filled with `value`.
    pub fn state(&mut self, name: &str, shape: impl Into<Shape>, value: f64) -> Result<Var> {
        let t = Tensor::full(value, shape, &self.device)?;
        self.state.insert(name.to_string());
        self.insert_var(name, t)
    }

    /// The variables the optimiser trains (everything but [`Params::state`]).
    pub fn trainable(&self) -> Vec<Var> {
        let data = self.varmap.data().lock().expect("var map lock");
        let mut named: Vec<(&String, &Var)> = data.iter().filter(|(n, _)| !self.state.contains(*n)).collect();
        // A fixed order, so that the optimiser's bookkeeping does not depend on hash order.
        named.sort_by(|a, b| a.0.cmp(b.0));
        named.into_iter().map(|(_, v)| v.clone()).collect()
    }

    /// Uniform in [-bound, bound].
    pub fn uniform(&mut self, name: &str, shape: impl Into<Shape>, bound: f64) -> Result<Tensor> {
        let shape = shape.into();
        let d = Uniform::new_inclusive(-bound, bound).expect("finite bound");
        let v: Vec<f64> = (0..shape.elem_count()).map(|_| d.sample(&mut self.rng)).collect();
        let t = Tensor::from_vec(v, shape, &self.device)?;
        self.insert(name, t)
    }

    pub fn constant(&mut self, name: &str, shape: impl Into<Shape>, value: f64) -> Result<Tensor> {
        let t = Tensor::full(value, shape, &self.device)?;
        self.insert(name, t)
    }

    /// Standard normal values (not registered: prototypes and other state that is not trained by gradients).
    pub fn normal_state(&mut self, shape: impl Into<Shape>) -> Result<Tensor> {
        let shape = shape.into();
        let d = rand_distr::StandardNormal;
        let v: Vec<f64> = (0..shape.elem_count()).map(|_| d.sample(&mut self.rng)).collect();
        Tensor::from_vec(v, shape, &self.device)?.to_dtype(self.dtype)
    }
}

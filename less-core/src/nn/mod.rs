//! Neural-network building blocks on candle (paper Sec. 3.5 trains a segmentation backbone; supplement S.1
//! its settings). Only ops whose gradients were checked against finite differences are used.

pub mod conv;
pub mod loss;
pub mod model;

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
}

impl Params {
    pub fn new(seed: u64, device: Device, dtype: DType) -> Params {
        Params { varmap: VarMap::new(), device, dtype, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    fn insert(&mut self, name: &str, t: Tensor) -> Result<Tensor> {
        let var = Var::from_tensor(&t.to_dtype(self.dtype)?)?;
        let mut data = self.varmap.data().lock().expect("var map lock");
        if data.contains_key(name) {
            candle_core::bail!("parameter `{name}` registered twice");
        }
        let out = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(out)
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

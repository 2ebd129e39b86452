//! Checkpoints of a run folder (supplement S.1 trains for hours; a run killed half-way resumes exactly):
//! one safetensors file holding the weights, the prototypes, Adam's moments and the training state, written
//! under a temporary name and renamed into place. Supervised training ([`crate::train`]) and contrastive
//! pre-training ([`crate::active`]) both checkpoint through it.

use std::path::Path;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::nn::adam::Adam;
use crate::nn::loss::Prototypes;
use crate::nn::Params;
use crate::train::{io, StepLog, TrainError};

/// What a checkpoint holds beside the tensors: the steps done, Adam's update count and the training log.
/// (Batches, subsamples and augmentations are drawn from RNG streams keyed by (seed, step), so the step is
/// their whole position.)
#[derive(Serialize, Deserialize)]
pub(crate) struct CheckpointState {
    pub(crate) step: usize,
    #[serde(default)]
    pub(crate) adam_steps: usize,
    pub(crate) log: Vec<StepLog>,
}

/// The checkpoint's file in a run folder: weights and normalisation statistics under their own names (what
/// [`crate::train::load_run`] reads), and under `less.*`/`adam.*` the prototypes, Adam's moments and the state, so that one
/// rename replaces all of it at once.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
const STATE_TENSOR: &str = "less.state";
const PROTOTYPES_TENSOR: &str = "less.prototypes";

/// Everything a step depends on that changes as training goes: the weights and normalisation statistics,
/// the prototypes, and (when resuming rather than starting from another run's weights) Adam's state.
pub(crate) struct Resumable<'a> {
    pub(crate) params: &'a Params,
    pub(crate) protos: &'a mut Prototypes,
    pub(crate) opt: Option<&'a mut Adam>,
}

/// Restore a checkpoint of `dir` into `r`; `None` when the folder has none. With an optimiser to restore, the
/// checkpoint must hold its state (one written before optimiser state was saved cannot resume exactly, and
/// is refused with the way out).
pub(crate) fn load_checkpoint(r: Resumable<'_>, dir: &Path) -> Result<Option<CheckpointState>, TrainError> {
    let ckpt = dir.join(CHECKPOINT_FILE);
    if !ckpt.is_file() {
        return Ok(None);
    }
    let bad = |m: String| TrainError::Invalid(format!("{}: {m}", ckpt.display()));
    let tensors = candle_core::safetensors::load(&ckpt, &Device::Cpu).map_err(|e| bad(e.to_string()))?;
    for (name, var) in r.params.varmap.data().lock().expect("var map lock").iter() {
        let t = tensors
            .get(name)
            .ok_or_else(|| bad(format!("no tensor `{name}`; is this a checkpoint of this network?")))?;
        if t.shape() != var.shape() {
            return Err(bad(format!(
                "tensor `{name}` has shape {:?}, the network's {:?}; was it trained with other settings?",
                t.shape(),
                var.shape()
            )));
        }
        var.set(t)?;
    }
    let (state, prototypes) = match (tensors.get(STATE_TENSOR), tensors.get(PROTOTYPES_TENSOR)) {
        (Some(s), Some(p)) => (decode_state(s).map_err(bad)?, p.clone()),
        _ => {
            // Checkpoints written before the optimiser state was kept: the state and prototypes sit in
            // checkpoint.json beside the weights. They can start another run, not resume their own.
            let state_path = dir.join("checkpoint.json");
            if r.opt.is_some() {
                return Err(bad("an unfinished run from before checkpoints kept Adam's state; it cannot resume exactly: delete its folder to train it again".into()));
            }
            #[derive(Deserialize)]
            struct Legacy {
                step: usize,
                prototypes: Vec<f32>,
                log: Vec<StepLog>,
            }
            let text = std::fs::read_to_string(&state_path).map_err(io(&state_path))?;
            let l: Legacy = serde_json::from_str(&text)
                .map_err(|e| TrainError::Invalid(format!("{}: {e}", state_path.display())))?;
            let n = l.prototypes.len();
            (
                CheckpointState { step: l.step, adam_steps: 0, log: l.log },
                Tensor::from_vec(l.prototypes, n, &Device::Cpu)?,
            )
        }
    };
    if prototypes.elem_count() != r.protos.p.elem_count() {
        return Err(bad(format!(
            "{} prototype values for a network with {}",
            prototypes.elem_count(),
            r.protos.p.elem_count()
        )));
    }
    r.protos.p = prototypes.reshape(r.protos.p.shape())?;
    if let Some(opt) = r.opt {
        opt.load_state(|n| tensors.get(n).cloned(), state.adam_steps).map_err(bad)?;
    }
    Ok(Some(state))
}

/// The steps done and the training log of the checkpoint in `dir`, without building the network (for
/// progress reports and tests); `None` when there is none.
pub fn checkpoint_log(dir: &Path) -> Result<Option<(usize, Vec<StepLog>)>, TrainError> {
    let ckpt = dir.join(CHECKPOINT_FILE);
    if !ckpt.is_file() {
        return Ok(None);
    }
    let bad = |m: String| TrainError::Invalid(format!("{}: {m}", ckpt.display()));
    let tensors = candle_core::safetensors::load(&ckpt, &Device::Cpu).map_err(|e| bad(e.to_string()))?;
    let state = tensors.get(STATE_TENSOR).ok_or_else(|| bad("no training state".into()))?;
    let s = decode_state(state).map_err(bad)?;
    Ok(Some((s.step, s.log)))
}

/// The training state a checkpoint keeps as JSON bytes in [`STATE_TENSOR`]; the error says what is wrong.
fn decode_state(t: &Tensor) -> Result<CheckpointState, String> {
    let bytes = t.to_vec1::<u8>().map_err(|e| format!("state: {e}"))?;
    serde_json::from_slice(&bytes).map_err(|e| format!("state: {e}"))
}

/// Write the checkpoint of `r` after `step` steps into `dir` as one file, renamed into place when complete.
pub(crate) fn save_checkpoint(
    params: &Params,
    protos: &Prototypes,
    opt: &Adam,
    step: usize,
    log: &[StepLog],
    dir: &Path,
) -> Result<(), TrainError> {
    let ckpt = dir.join(CHECKPOINT_FILE);
    let mut tensors: std::collections::HashMap<String, Tensor> = params
        .varmap
        .data()
        .lock()
        .expect("var map lock")
        .iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect();
    let (moments, adam_steps) = opt.state();
    tensors.extend(moments);
    let state = serde_json::to_vec(&CheckpointState { step, adam_steps, log: log.to_vec() }).expect("state serialises");
    let n = state.len();
    tensors.insert(STATE_TENSOR.into(), Tensor::from_vec(state, n, &Device::Cpu)?);
    tensors.insert(PROTOTYPES_TENSOR.into(), protos.p.flatten_all()?);
    let tmp = crate::runs::temp_path(&ckpt);
    candle_core::safetensors::save(&tensors, &tmp)
        .map_err(|e| TrainError::Invalid(format!("{}: {e}", tmp.display())))?;
    std::fs::rename(&tmp, &ckpt).map_err(io(&ckpt))?;
    // The run store counts a killed segment until its last checkpoint.
    crate::runs::heartbeat(dir).map_err(|e| TrainError::Invalid(e.to_string()))
}

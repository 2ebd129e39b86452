//! Run keys: a row's identity in the run store is everything its numbers depend on, serialised and hashed
//! ([`crate::runs::run_key`]). The field order and names are the key: a change here re-keys every committed
//! run, so fields are only ever added, as options left out when absent.

use serde::{Deserialize, Serialize};

use crate::active::{ContrastiveConfig, SelectionConfig};
use crate::campaign::CampaignConfig;
use crate::distill::TeacherConfig;
use crate::experiment::LabelSource;
use crate::inloop::ScoreConfig;
use crate::learning::LabelBudget;
use crate::train::TrainConfig;

/// A row's identity in the run store: everything its numbers depend on. (Fields that are absent for
/// single-scan rows are left out of the key, so adding them did not change the keys of earlier runs.)
#[derive(Serialize)]
pub struct RowKey<'a> {
    pub dataset: &'a str,
    pub identity: &'a str,
    pub labels: LabelSource,
    pub budget: LabelBudget,
    pub campaign: &'a CampaignConfig,
    pub train: &'a TrainConfig,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub teacher: Option<&'a TeacherConfig>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distill: Option<DistillKey>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub active: Option<ActiveKey<'a>>,
    /// How the partition policies trim an overshoot of the budget: by whole components (runs that trimmed
    /// single clicks were made before this field and are not reused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub partition_trim: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inloop: Option<InLoopKey<'a>>,
    /// Every k-th validation scan scored (absent: all).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_every: Option<std::num::NonZeroUsize>,
}

/// A model-in-the-loop row's inputs beyond a plain row: the run of the model that chose its components.
#[derive(Serialize)]
pub struct InLoopKey<'a> {
    pub model: String,
    pub keep: bool,
    pub score: &'a ScoreConfig,
}

/// An active-labeling row's inputs beyond a plain row: its pre-training run and how it selects.
#[derive(Serialize)]
pub struct ActiveKey<'a> {
    pub pretrain: String,
    pub selection: &'a SelectionConfig,
    pub fine_tune: bool,
}

/// The run-store identity of a contrastive pre-training: the network (from `train`, whose `steps` are the
/// pre-training's) and the pre-training settings.
#[derive(Serialize)]
pub(super) struct PretrainKey<'a> {
    pub(super) dataset: &'a str,
    pub(super) identity: &'a str,
    pub(super) classes: usize,
    pub(super) train: &'a TrainConfig,
    pub(super) contrastive: &'a ContrastiveConfig,
}

/// What a pre-training measured.
#[derive(Serialize, Deserialize)]
pub(super) struct PretrainMetrics {
    pub(super) steps: usize,
    /// Mean InfoNCE of the first and the last 20 steps.
    pub(super) first_loss: f64,
    pub(super) final_loss: f64,
    pub(super) mean_pairs: f64,
}

/// The run store's target name for contrastive pre-trainings.
pub const PRETRAIN_TARGET: &str = "pretrain";

/// A distillation row's inputs: the run keys of its student and teacher.
#[derive(Serialize)]
pub struct DistillKey {
    pub student: String,
    pub teacher: String,
    pub temperature: f64,
}

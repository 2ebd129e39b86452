//! The `[learning]` schema of an experiment file (paper Sec. 4.1, supplement S.1): what a training row
//! trains on (the label budget), for how long on each dataset profile, with which settings, and what it is
//! (a multi-scan teacher, an active-labeling row, a learning curve). Plain data with range checks; the
//! training itself is [`crate::train`], the active policy [`crate::active`].

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::settings::{Checked, Ranges, MAX_COUNT};
use crate::train::TrainConfig;

impl Checked for ProfileSteps {
    fn check_ranges(&self, r: &mut Ranges) {
        for (k, v) in [("quick", self.quick), ("default", self.default), ("full", self.full)] {
            r.int(k, v, 1, MAX_COUNT, "steps");
        }
    }
}

impl Checked for LabelBudget {
    fn check_ranges(&self, r: &mut Ranges) {
        match *self {
            // A share of 0 labels nothing and one above 1 would label every point: neither is a budget.
            LabelBudget::Share(f) => r.share("share", f, true, false, "a share of the training points"),
            LabelBudget::LessShare(f) => r.positive("less-share", f, "a share of LESS's clicks"),
            LabelBudget::LessClicks => {}
        }
    }
}

impl Checked for Learning {
    fn check_ranges(&self, r: &mut Ranges) {
        r.within("budget", |r| self.budget.check_ranges(r));
        r.within("steps", |r| self.steps.check_ranges(r));
        r.within("train", |r| self.train.check_ranges(r));
        if let Some(t) = &self.teacher {
            r.within("teacher", |r| t.check_ranges(r));
        }
        if let Some(a) = &self.active {
            r.within("active", |r| a.check_ranges(r));
        }
        if let Some(at) = &self.eval_at {
            for (k, &f) in at.iter().enumerate() {
                r.share(&format!("eval_at[{k}]"), f, true, false, "a share of the steps");
            }
            let ascending = at.windows(2).all(|w| w[0] < w[1]);
            r.require(
                "eval_at",
                !at.is_empty() && ascending,
                format!("{at:?}"),
                "must be a non-empty list of shares in ascending order",
            );
        }
    }
}

impl Learning {
    /// The steps after which a run of `steps` steps is evaluated: each `eval_at` share of them (rounded, at
    /// least 1, repeats dropped) and always the last.
    pub fn eval_steps(&self, steps: usize) -> Vec<usize> {
        let mut out: Vec<usize> =
            self.eval_at.iter().flatten().map(|f| ((f * steps as f64).round() as usize).clamp(1, steps)).collect();
        out.push(steps);
        out.dedup();
        out
    }
}

/// Training steps per dataset profile (the same experiment trains for seconds in CI and for hours at
/// paper scale).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSteps {
    pub quick: usize,
    pub default: usize,
    pub full: usize,
}

/// How many clicks the budgeted label sources (random points, random scans) may spend.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum LabelBudget {
    /// A share of the training points (0.001 = the paper's 0.1%), per sub-sequence for random points and
    /// over the training set for random scans.
    Share(f64),
    /// Exactly the clicks LESS spends on each sub-sequence (Table 4 and 6: the same budget for every row).
    LessClicks,
    /// A share of the clicks LESS spends on each sub-sequence (the clicks curve). LESS rows then label
    /// random whole components (by a random worth per click), and model-in-the-loop rows the components their model picks, under
    /// the share of LESS's total; `less-share = 1` is `less-clicks`.
    LessShare(f64),
}

impl LabelBudget {
    /// The budget with `less-share = 1` written as `less-clicks` (the same labels, so the same runs).
    pub fn normalized(self) -> LabelBudget {
        match self {
            LabelBudget::LessShare(1.0) => LabelBudget::LessClicks,
            b => b,
        }
    }
}

/// The learning part of an experiment file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Learning {
    /// The budget of the random-points and random-scans labels (LESS's own rule sets its clicks).
    pub budget: LabelBudget,
    pub steps: ProfileSteps,
    #[serde(default)]
    pub train: TrainConfig,
    /// Train on multi-scan clouds (the teacher of Sec. 3.6) assembled this way instead of single scans.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<crate::distill::TeacherConfig>,
    /// Pre-training and selection of the active-labeling policy (rows with labels = "active" only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub active: Option<crate::active::ActiveConfig>,
    /// Score every this many-th validation scan of each sequence (0, k, 2k, ...; see
    /// [`crate::eval::evaluate_split`]); absent: every scan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_every: Option<std::num::NonZeroUsize>,
    /// A learning curve: the run is also evaluated after these shares of its steps (ascending, each in
    /// (0, 1]; the last evaluation is always at the end), from its checkpoints as it trains.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_at: Option<Vec<f64>>,
    /// Settings that differ by dataset profile (`[learning.profile.full]`, dotted keys of `train` as in a
    /// row's `set`, and `eval_every`): laid over the section on that profile before each row's own `set`, so a
    /// row's choice still wins. The short-run recipe serves `quick` and `default`; `full` keeps the paper's settings.
    /// Resolved rows ([`crate::experiment::Experiment::row_learning`]) carry none.
    #[serde(default, skip_serializing_if = "ProfileSets::is_empty")]
    pub profile: ProfileSets,
}

/// Dotted `train.*` (and `eval_every`) overrides per dataset profile.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSets {
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub quick: BTreeMap<String, toml::Value>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub default: BTreeMap<String, toml::Value>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub full: BTreeMap<String, toml::Value>,
}

impl ProfileSets {
    pub fn is_empty(&self) -> bool {
        self.quick.is_empty() && self.default.is_empty() && self.full.is_empty()
    }

    /// The overrides of one profile.
    pub fn get(&self, profile: crate::sim::RunProfile) -> &BTreeMap<String, toml::Value> {
        match profile {
            crate::sim::RunProfile::Quick => &self.quick,
            crate::sim::RunProfile::Default => &self.default,
            crate::sim::RunProfile::Full => &self.full,
        }
    }
}

impl ProfileSteps {
    /// The steps of a dataset profile.
    pub fn get(&self, profile: crate::sim::RunProfile) -> usize {
        match profile {
            crate::sim::RunProfile::Quick => self.quick,
            crate::sim::RunProfile::Default => self.default,
            crate::sim::RunProfile::Full => self.full,
        }
    }
}

impl Learning {
    /// Training steps for a dataset profile.
    pub fn steps_for(&self, profile: crate::sim::RunProfile) -> usize {
        self.steps.get(profile)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn learning(eval_at: Option<Vec<f64>>) -> Learning {
        let mut l: Learning =
            toml::from_str("budget = { share = 1.0 }\nsteps = { quick = 2, default = 600, full = 60000 }").unwrap();
        l.eval_at = eval_at;
        l
    }

    #[test]
    fn a_curve_is_evaluated_at_its_shares_of_the_steps_and_at_the_end() {
        assert_eq!(learning(None).eval_steps(600), vec![600]);
        assert_eq!(learning(Some(vec![0.125, 0.25, 0.5])).eval_steps(600), vec![75, 150, 300, 600]);
        assert_eq!(learning(Some(vec![0.5, 1.0])).eval_steps(600), vec![300, 600], "the end once");
        // Few steps: shares that round to the same step (or to 0) are evaluated once, never before step 1.
        assert_eq!(learning(Some(vec![0.125, 0.25, 0.5])).eval_steps(2), vec![1, 2]);
    }

    #[test]
    fn curve_shares_must_be_ascending_shares() {
        for (bad, key) in [
            (vec![0.5, 0.25], "eval_at"),
            (vec![0.0, 0.5], "eval_at[0]"),
            (vec![0.5, 1.5], "eval_at[1]"),
            (vec![], "eval_at"),
        ] {
            let v = learning(Some(bad.clone())).violations();
            assert!(v.iter().any(|o| o.key == key), "{bad:?}: {v:?}");
        }
        assert!(learning(Some(vec![0.25, 1.0])).violations().is_empty());
    }
}

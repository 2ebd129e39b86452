//! Verdicts over seeds: whether a claim of the paper holds on our rows, decided from the 95% Student-t
//! interval of a mean over training seeds, never from one run.
//!
//! A claim compares trained rows (an experiment file's `[[claims]]`, [`RowCheck`]). Each comparison is a
//! statistic per seed, paired by seed where two rows meet (the difference of their mIoU on the same seed,
//! which moves the training seed and the campaign's clicks together), against the paper's own threshold:
//! **held** when the interval of the statistic's mean lies on the paper's side of the threshold, **did not
//! hold** when it lies wholly on the other side, **no clear effect** otherwise, and always with fewer than
//! [`MIN_SEEDS`] seeds. A claim of several comparisons (a row beating two others, rows rising in order) holds
//! when every one holds and fails when any fails.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Fewest seeds a comparison is decided on: with two, the interval rests on one degree of freedom and a
/// single deviant run decides it.
pub const MIN_SEEDS: usize = 3;

/// The 0.975 quantile of Student's t with `df` degrees of freedom (the half-width factor of a two-sided 95%
/// interval); `None` for `df` that is not positive.
pub fn t975(df: f64) -> Option<f64> {
    StudentsT::new(0.0, 1.0, df).ok().map(|t| t.inverse_cdf(0.975))
}

/// The mean of per-seed values with its sample standard deviation and two-sided 95% Student-t interval
/// (both `None` for a single value).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanInterval {
    pub n: usize,
    pub mean: f64,
    pub sd: Option<f64>,
    /// `[mean - h, mean + h]` with `h = t(0.975, n - 1) * sd / sqrt(n)`.
    pub interval: Option<[f64; 2]>,
}

impl MeanInterval {
    /// `None` for no values.
    pub fn of(values: &[f64]) -> Option<MeanInterval> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Some(MeanInterval { n, mean, sd: None, interval: None });
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let sd = var.sqrt();
        let h = t975((n - 1) as f64).map(|t| t * sd / (n as f64).sqrt());
        Some(MeanInterval { n, mean, sd: Some(sd), interval: h.map(|h| [mean - h, mean + h]) })
    }
}

/// A claim's outcome on our rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    Held,
    DidNotHold,
    NoClearEffect,
}

impl Verdict {
    /// As a report's claim holds it: held, did not hold, or neither (`None`).
    pub fn held(self) -> Option<bool> {
        match self {
            Verdict::Held => Some(true),
            Verdict::DidNotHold => Some(false),
            Verdict::NoClearEffect => None,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Verdict::Held => "held",
            Verdict::DidNotHold => "did not hold",
            Verdict::NoClearEffect => "no clear effect",
        }
    }

    /// Every part must hold for the whole to hold; one part that fails makes the whole fail.
    pub fn all(parts: impl IntoIterator<Item = Verdict>) -> Verdict {
        let mut out = Verdict::Held;
        for v in parts {
            match v {
                Verdict::DidNotHold => return Verdict::DidNotHold,
                Verdict::NoClearEffect => out = Verdict::NoClearEffect,
                Verdict::Held => {}
            }
        }
        out
    }
}

/// The verdict on "the statistic lies above `threshold`" from its per-seed values.
pub fn above(stat: &MeanInterval, threshold: f64) -> Verdict {
    match stat.interval {
        Some([lo, hi]) if stat.n >= MIN_SEEDS => {
            if lo > threshold {
                Verdict::Held
            } else if hi < threshold {
                Verdict::DidNotHold
            } else {
                Verdict::NoClearEffect
            }
        }
        _ => Verdict::NoClearEffect,
    }
}

/// What a comparison reads off each row and seed.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Metric {
    /// The benchmark mIoU (all classes; a class absent from validation counts 0), in points.
    #[default]
    Miou,
    /// One class's IoU, in points.
    Class(String),
    /// The mean IoU of the named classes (the paper's rare or common classes), in points.
    Classes(Vec<String>),
}

impl Metric {
    pub fn label(&self) -> String {
        match self {
            Metric::Miou => "mIoU".into(),
            Metric::Class(c) => format!("{c} IoU"),
            Metric::Classes(c) => format!("mean IoU of {}", c.join(", ")),
        }
    }

    /// The class names the metric reads (none for mIoU).
    pub fn classes(&self) -> Vec<&str> {
        match self {
            Metric::Miou => Vec::new(),
            Metric::Class(c) => vec![c.as_str()],
            Metric::Classes(c) => c.iter().map(String::as_str).collect(),
        }
    }
}

/// One row name or several (`better = "a"` or `better = ["a", "b"]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Names {
    One(String),
    Many(Vec<String>),
}

impl Names {
    pub fn list(&self) -> Vec<&str> {
        match self {
            Names::One(n) => vec![n.as_str()],
            Names::Many(v) => v.iter().map(String::as_str).collect(),
        }
    }
}

/// A claim about trained rows, declared in an experiment file, with its threshold from the paper's text.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RowCheck {
    /// Every row of `better` scores above every row of `worse`: per pair, the paired difference
    /// better - worse has its interval above `by` (0 unless given; a negative `by` bounds a loss, e.g. "noise
    /// costs at most the paper's 2.1 points" is `better = "noisy", worse = ["clean"], by = -2.1`).
    Beats {
        better: Names,
        worse: Vec<String>,
        #[serde(default)]
        metric: Metric,
        #[serde(default)]
        by: f64,
    },
    /// Each row of `better` scores above the row of `worse` at the same position (the same budget, say):
    /// one paired difference per position, each with its interval above 0.
    BeatsEach {
        better: Vec<String>,
        worse: Vec<String>,
        #[serde(default)]
        metric: Metric,
    },
    /// Going from row `from` to row `to` gains more on `metric` than on `than`: the paired difference of the
    /// two gains, (to - from on metric) - (to - from on than), has its interval above 0 (the paper's "the
    /// gain is largest on rare classes", "rare classes fall far behind").
    GainsMore {
        from: String,
        to: String,
        metric: Metric,
        #[serde(default)]
        than: Metric,
    },
    /// `num` keeps at least `min` of `den`'s score: the per-seed ratio num / den has its interval above `min`.
    RatioAtLeast {
        num: String,
        den: String,
        min: f64,
        #[serde(default)]
        metric: Metric,
    },
    /// Each row scores above the one before it (a chain of paired differences above 0).
    Rises {
        rows: Vec<String>,
        #[serde(default)]
        metric: Metric,
    },
}

impl RowCheck {
    /// Every row name the check reads, in the order written.
    pub fn rows(&self) -> Vec<&str> {
        match self {
            RowCheck::Beats { better, worse, .. } => {
                better.list().into_iter().chain(worse.iter().map(String::as_str)).collect()
            }
            RowCheck::GainsMore { from, to, .. } => vec![from.as_str(), to.as_str()],
            RowCheck::BeatsEach { better, worse, .. } => better.iter().chain(worse).map(String::as_str).collect(),
            RowCheck::RatioAtLeast { num, den, .. } => vec![num.as_str(), den.as_str()],
            RowCheck::Rises { rows, .. } => rows.iter().map(String::as_str).collect(),
        }
    }

    /// Every metric the check reads.
    pub fn metrics(&self) -> Vec<&Metric> {
        match self {
            RowCheck::Beats { metric, .. }
            | RowCheck::BeatsEach { metric, .. }
            | RowCheck::RatioAtLeast { metric, .. }
            | RowCheck::Rises { metric, .. } => {
                vec![metric]
            }
            RowCheck::GainsMore { metric, than, .. } => vec![metric, than],
        }
    }

    /// The unit of the check's statistic in a report: points for differences, none for a ratio.
    pub fn unit(&self) -> &'static str {
        match self {
            RowCheck::RatioAtLeast { .. } => "",
            _ => " points",
        }
    }

    /// What is wrong with the check itself (a comparison that needs two rows and names one, a row compared
    /// with itself, a ratio bound that is no share); `None` when it is well formed.
    pub fn malformed(&self) -> Option<String> {
        match self {
            RowCheck::Beats { better, worse, .. } => {
                if worse.is_empty() || better.list().is_empty() {
                    Some("`beats` needs at least one row in `better` and in `worse`".into())
                } else {
                    better
                        .list()
                        .into_iter()
                        .find(|b| worse.iter().any(|w| w == b))
                        .map(|b| format!("`beats`: row `{b}` is compared with itself"))
                }
            }
            RowCheck::BeatsEach { better, worse, .. } => {
                if better.is_empty() || better.len() != worse.len() {
                    Some(format!(
                        "`beats-each` pairs rows by position: `better` has {} and `worse` {}",
                        better.len(),
                        worse.len()
                    ))
                } else {
                    better
                        .iter()
                        .zip(worse)
                        .find(|(b, w)| b == w)
                        .map(|(b, _)| format!("`beats-each`: row `{b}` is compared with itself"))
                }
            }
            RowCheck::GainsMore { from, to, metric, than } => {
                if from == to {
                    Some(format!("`gains-more`: row `{from}` is compared with itself"))
                } else if metric == than {
                    Some("`gains-more`: `metric` and `than` are the same".into())
                } else {
                    None
                }
            }
            RowCheck::RatioAtLeast { num, den, min, .. } => {
                if num == den {
                    Some(format!("`ratio-at-least`: row `{num}` is compared with itself"))
                } else if !(min.is_finite() && *min > 0.0) {
                    Some(format!("`ratio-at-least`: min = {min} must be a positive share"))
                } else {
                    None
                }
            }
            RowCheck::Rises { rows, .. } => {
                if rows.len() < 2 {
                    Some("`rises` needs at least two rows".into())
                } else if rows.windows(2).any(|w| w[0] == w[1]) {
                    Some("`rises`: a row follows itself".into())
                } else {
                    None
                }
            }
        }
    }
}

/// One comparison of a check: what it measures, its statistic over the paired seeds, and its verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// E.g. "+ weak - pre-seg, sparse only" or "LESS 0.1% / 100%".
    pub what: String,
    /// A ratio of two rows (printed as a share), not a difference (printed in points, signed).
    #[serde(default)]
    pub ratio: bool,
    pub threshold: f64,
    /// `None` when the two rows share no seed.
    pub stat: Option<MeanInterval>,
    pub verdict: Verdict,
}

/// A check's outcome: its comparisons and their combined verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    pub verdict: Verdict,
    pub comparisons: Vec<Comparison>,
}

impl Outcome {
    /// Fewest paired seeds any comparison rests on.
    pub fn seeds(&self) -> usize {
        self.comparisons.iter().map(|c| c.stat.map_or(0, |s| s.n)).min().unwrap_or(0)
    }

    /// The evidence a report prints: each comparison's mean and interval, and the seeds it rests on.
    pub fn evidence(&self, unit: &str) -> String {
        let parts: Vec<String> = self
            .comparisons
            .iter()
            .map(|c| match c.stat {
                None => format!("{}: no seed in common", c.what),
                Some(s) => {
                    let v = |x: f64| if c.ratio { format!("{x:.3}") } else { format!("{x:+.2}") };
                    let iv = match s.interval {
                        Some([lo, hi]) => format!(", 95% interval {} to {}", v(lo), v(hi)),
                        None => String::new(),
                    };
                    let vs = if c.threshold == 0.0 && !c.ratio {
                        String::new()
                    } else {
                        format!(" against {}", c.threshold)
                    };
                    let unit = if c.ratio { "" } else { unit };
                    format!("{}: {}{unit}{iv}{vs}, n = {}", c.what, v(s.mean), s.n)
                }
            })
            .collect();
        parts.join("; ")
    }
}

/// Per-seed values of one row: seed offset -> value.
pub type SeedValues = BTreeMap<u64, f64>;

/// The paired statistic `f(a, b)` over the seeds both rows have.
fn paired(a: &SeedValues, b: &SeedValues, f: impl Fn(f64, f64) -> f64) -> Option<MeanInterval> {
    let v: Vec<f64> = a.iter().filter_map(|(s, x)| b.get(s).map(|y| f(*x, *y))).collect();
    MeanInterval::of(&v)
}

/// Decides `check` from each row's per-seed values of a metric (`values(row, metric)`; a row without values
/// has no seeds, and its comparisons are no clear effect).
pub fn evaluate(check: &RowCheck, values: &dyn Fn(&str, &Metric) -> SeedValues) -> Outcome {
    let decide = |what: String, threshold: f64, stat: Option<MeanInterval>| Comparison {
        ratio: matches!(check, RowCheck::RatioAtLeast { .. }),
        what,
        threshold,
        stat,
        verdict: stat.map_or(Verdict::NoClearEffect, |s| above(&s, threshold)),
    };
    let diff = |better: &str, worse: &str, m: &Metric, by: f64| {
        decide(format!("{better} - {worse}"), by, paired(&values(better, m), &values(worse, m), |x, y| x - y))
    };
    let comparisons: Vec<Comparison> = match check {
        RowCheck::Beats { better, worse, metric, by } => better
            .list()
            .into_iter()
            .flat_map(|b| worse.iter().map(move |w| (b, w.as_str())))
            .map(|(b, w)| diff(b, w, metric, *by))
            .collect(),
        RowCheck::Rises { rows, metric } => rows.windows(2).map(|w| diff(&w[1], &w[0], metric, 0.0)).collect(),
        RowCheck::BeatsEach { better, worse, metric } => {
            better.iter().zip(worse).map(|(b, w)| diff(b, w, metric, 0.0)).collect()
        }
        RowCheck::RatioAtLeast { num, den, min, metric } => {
            vec![decide(
                format!("{num} / {den}"),
                *min,
                paired(&values(num, metric), &values(den, metric), |x, y| x / y),
            )]
        }
        RowCheck::GainsMore { from, to, metric, than } => {
            let gain = |m: &Metric| -> SeedValues {
                let (a, b) = (values(to, m), values(from, m));
                a.iter().filter_map(|(s, x)| b.get(s).map(|y| (*s, x - y))).collect()
            };
            let what = format!("({to} - {from}) on {} minus on {}", metric.label(), than.label());
            vec![decide(what, 0.0, paired(&gain(metric), &gain(than), |x, y| x - y))]
        }
    };
    Outcome { verdict: Verdict::all(comparisons.iter().map(|c| c.verdict)), comparisons }
}

/// A goal of a study beyond the paper (the learning curves': how far the fully supervised model gets per
/// CPU-minute), declared in its experiment file as `[goal]` before the runs that decide it, and decided over
/// seeds like a claim ([`reaches`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    /// The goal in words, as the report states it.
    pub text: String,
    /// The benchmark mIoU (%) some row must reach.
    pub miou: f64,
    /// Within this many training minutes of a row.
    pub within_minutes: f64,
    /// And, at that point, no class at 0 IoU in any seed.
    #[serde(default)]
    pub every_class: bool,
}

/// One evaluated point of a learning curve over its seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct GoalPoint {
    pub row: String,
    /// Training minutes to this point (mean over seeds).
    pub minutes: f64,
    /// mIoU (%) per seed.
    pub miou: Vec<f64>,
    /// The most classes at 0 IoU in any one seed.
    pub zero_classes: usize,
}

/// Whether some row reaches `goal`: **held** when a point within the minutes has its 95% interval over seeds
/// above the goal's mIoU (and, with `every_class`, no class at 0 IoU in any seed); **did not hold** when every
/// point within the minutes has its interval below it or a class at 0; **no clear effect** otherwise (fewer
/// than three seeds, an interval across the goal, no point within the minutes). Also returns the point with
/// the best mean mIoU within the minutes, for the evidence.
pub fn reaches<'a>(goal: &Goal, points: &'a [GoalPoint]) -> (Verdict, Option<&'a GoalPoint>) {
    let within: Vec<&GoalPoint> =
        points.iter().filter(|p| p.minutes <= goal.within_minutes && !p.miou.is_empty()).collect();
    let judge = |p: &GoalPoint| {
        let stat = MeanInterval::of(&p.miou).expect("a point within the minutes has values");
        match above(&stat, goal.miou) {
            _ if goal.every_class && p.zero_classes > 0 => Verdict::DidNotHold,
            v => v,
        }
    };
    let verdicts: Vec<Verdict> = within.iter().map(|p| judge(p)).collect();
    let verdict = if verdicts.contains(&Verdict::Held) {
        Verdict::Held
    } else if !verdicts.is_empty()
        && verdicts.iter().all(|v| *v == Verdict::DidNotHold)
        && within.iter().all(|p| p.miou.len() >= MIN_SEEDS)
    {
        Verdict::DidNotHold
    } else {
        Verdict::NoClearEffect
    };
    let mean = |p: &GoalPoint| p.miou.iter().sum::<f64>() / p.miou.len() as f64;
    let best = within.into_iter().fold(None::<&GoalPoint>, |b, p| match b {
        Some(b) if mean(b) >= mean(p) => Some(b),
        _ => Some(p),
    });
    (verdict, best)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seeds(v: &[f64]) -> SeedValues {
        v.iter().enumerate().map(|(k, x)| (k as u64, *x)).collect()
    }

    #[test]
    fn a_goal_is_reached_missed_or_unclear_over_seeds() {
        let goal = Goal { text: "60 in 5 min".into(), miou: 60.0, within_minutes: 5.0, every_class: true };
        let p = |row: &str, minutes: f64, miou: &[f64], zero_classes: usize| GoalPoint {
            row: row.into(),
            minutes,
            miou: miou.to_vec(),
            zero_classes,
        };
        // 61, 62, 63: mean 62, interval 62 -/+ 4.303 * 1 / sqrt(3) = [59.5, 64.5], across 60; 64, 65, 66 is
        // [62.5, 67.5], above it.
        let unclear = [p("a", 4.0, &[61.0, 62.0, 63.0], 0)];
        assert_eq!(reaches(&goal, &unclear).0, Verdict::NoClearEffect);
        let held = [
            p("a", 4.0, &[61.0, 62.0, 63.0], 0),
            p("b", 4.5, &[64.0, 65.0, 66.0], 0),
            p("b", 9.0, &[70.0, 71.0, 72.0], 0),
        ];
        let (v, best) = reaches(&goal, &held);
        assert_eq!((v, best.map(|b| b.row.as_str())), (Verdict::Held, Some("b")));
        assert_eq!(best.unwrap().minutes, 4.5, "a point beyond the minutes is not the best within them");
        // The same numbers with a class at 0 in a seed: the point fails, and so does the goal.
        let zeros = [p("b", 4.5, &[64.0, 65.0, 66.0], 1)];
        assert_eq!(reaches(&goal, &zeros).0, Verdict::DidNotHold);
        assert_eq!(reaches(&Goal { every_class: false, ..goal.clone() }, &zeros).0, Verdict::Held);
        // Far below on every point: did not hold, but only over three seeds.
        let low = [p("a", 2.0, &[30.0, 31.0, 32.0], 0), p("a", 4.6, &[33.0, 34.0, 35.0], 0)];
        assert_eq!(reaches(&goal, &low).0, Verdict::DidNotHold);
        assert_eq!(reaches(&goal, &[p("a", 4.6, &[33.0, 34.0], 0)]).0, Verdict::NoClearEffect);
        // Only points beyond the minutes, even high ones: nothing to decide on.
        let late = [p("a", 6.0, &[80.0, 81.0, 82.0], 0)];
        let (v, best) = reaches(&goal, &late);
        assert_eq!((v, best), (Verdict::NoClearEffect, None));
    }

    #[test]
    fn t_quantiles_match_the_tables() {
        // Student's t table, two-sided 95%: df 1 12.706, 2 4.303, 4 2.776, 9 2.262, 30 2.042; 1.960 in the limit.
        for (df, want) in [(1.0, 12.706), (2.0, 4.303), (4.0, 2.776), (9.0, 2.262), (30.0, 2.042), (1e6, 1.960)] {
            assert!((t975(df).unwrap() - want).abs() < 1e-3, "df {df}");
        }
        assert_eq!(t975(0.0), None);
    }

    #[test]
    fn the_interval_is_a_hand_computed_one() {
        // 1, 2, 6: mean 3, sd sqrt(((-2)^2 + (-1)^2 + 3^2) / 2) = sqrt(7), h = 4.303 * sqrt(7) / sqrt(3).
        let m = MeanInterval::of(&[1.0, 2.0, 6.0]).unwrap();
        assert_eq!(m.n, 3);
        assert!((m.mean - 3.0).abs() < 1e-12);
        assert!((m.sd.unwrap() - 7f64.sqrt()).abs() < 1e-12);
        let h = 4.302_652_7 * 7f64.sqrt() / 3f64.sqrt();
        let [lo, hi] = m.interval.unwrap();
        assert!((lo - (3.0 - h)).abs() < 1e-6 && (hi - (3.0 + h)).abs() < 1e-6, "{lo} {hi}");
        let one = MeanInterval::of(&[4.0]).unwrap();
        assert_eq!((one.sd, one.interval), (None, None));
        assert_eq!(MeanInterval::of(&[]), None);
    }

    #[test]
    fn a_paired_difference_decides_beats_three_ways() {
        let check =
            RowCheck::Beats { better: Names::One("b".into()), worse: vec!["a".into()], metric: Metric::Miou, by: 0.0 };
        let rows = |a: &[f64], b: &[f64]| {
            let (a, b) = (seeds(a), seeds(b));
            move |name: &str, _: &Metric| if name == "a" { a.clone() } else { b.clone() }
        };
        // The seeds move both rows together; their difference is steady: +1.0, +1.2, +0.8.
        let held = evaluate(&check, &rows(&[30.0, 35.0, 40.0], &[31.0, 36.2, 40.8]));
        assert_eq!(held.verdict, Verdict::Held);
        let s = held.comparisons[0].stat.unwrap();
        assert!((s.mean - 1.0).abs() < 1e-9);
        // Unpaired, the same numbers would straddle 0: pairing is what decides it.
        let unpaired = MeanInterval::of(&[31.0 - 35.0, 36.2 - 40.0, 40.8 - 30.0]).unwrap();
        assert!(unpaired.interval.unwrap()[0] < 0.0);
        let failed = evaluate(&check, &rows(&[31.0, 36.2, 40.8], &[30.0, 35.0, 40.0]));
        assert_eq!(failed.verdict, Verdict::DidNotHold);
        let unclear = evaluate(&check, &rows(&[30.0, 35.0, 40.0], &[31.0, 34.0, 40.5]));
        assert_eq!(unclear.verdict, Verdict::NoClearEffect);
        assert_eq!(unclear.seeds(), 3);
    }

    #[test]
    fn fewer_than_three_seeds_never_decide() {
        let check =
            RowCheck::Beats { better: Names::One("b".into()), worse: vec!["a".into()], metric: Metric::Miou, by: 0.0 };
        for n in 1..MIN_SEEDS {
            let a = seeds(&vec![10.0; n]);
            let b = seeds(&(0..n).map(|k| 30.0 + k as f64).collect::<Vec<_>>());
            let out = evaluate(&check, &|r: &str, _: &Metric| if r == "a" { a.clone() } else { b.clone() });
            assert_eq!(out.verdict, Verdict::NoClearEffect, "n = {n}");
            assert!(out.evidence(" points").contains(&format!("n = {n}")), "{}", out.evidence(""));
        }
        // Only the seeds both rows have are paired: rows on seeds {0, 1, 2} and {1, 2, 3} share two.
        let a: SeedValues = [(0, 1.0), (1, 1.0), (2, 1.0)].into();
        let b: SeedValues = [(1, 5.0), (2, 5.0), (3, 5.0)].into();
        let out = evaluate(&check, &|r: &str, _: &Metric| if r == "a" { a.clone() } else { b.clone() });
        assert_eq!((out.seeds(), out.verdict), (2, Verdict::NoClearEffect));
    }

    #[test]
    fn a_claim_of_several_comparisons_needs_each() {
        let vals: BTreeMap<&str, SeedValues> = [
            ("low", seeds(&[10.0, 11.0, 12.0])),
            ("mid", seeds(&[20.0, 21.0, 22.5])),
            ("high", seeds(&[25.0, 26.5, 27.0])),
            ("tie", seeds(&[20.0, 22.0, 21.5])),
        ]
        .into();
        let get = |r: &str, _: &Metric| vals[r].clone();
        let rises = |rows: &[&str]| RowCheck::Rises {
            rows: rows.iter().map(|s| s.to_string()).collect(),
            metric: Metric::Miou,
        };
        assert_eq!(evaluate(&rises(&["low", "mid", "high"]), &get).verdict, Verdict::Held);
        assert_eq!(evaluate(&rises(&["low", "high", "mid"]), &get).verdict, Verdict::DidNotHold);
        // mid against tie is unclear, so "beats both" is unclear although it beats low.
        let beats = RowCheck::Beats {
            better: Names::One("mid".into()),
            worse: vec!["low".into(), "tie".into()],
            metric: Metric::Miou,
            by: 0.0,
        };
        let out = evaluate(&beats, &get);
        assert_eq!(
            out.comparisons.iter().map(|c| c.verdict).collect::<Vec<_>>(),
            vec![Verdict::Held, Verdict::NoClearEffect]
        );
        assert_eq!(out.verdict, Verdict::NoClearEffect);
    }

    #[test]
    fn a_ratio_is_decided_against_the_papers_share() {
        let full = seeds(&[40.0, 42.0, 44.0]);
        let few = seeds(&[37.0, 38.9, 40.6]);
        let get = |r: &str, _: &Metric| if r == "full" { full.clone() } else { few.clone() };
        let check =
            |min: f64| RowCheck::RatioAtLeast { num: "few".into(), den: "full".into(), min, metric: Metric::Miou };
        // Ratios 0.925, 0.926, 0.923: above 0.9, below 0.95, and not clearly either side of 0.925.
        assert_eq!(evaluate(&check(0.90), &get).verdict, Verdict::Held);
        assert_eq!(evaluate(&check(0.95), &get).verdict, Verdict::DidNotHold);
        assert_eq!(evaluate(&check(0.925), &get).verdict, Verdict::NoClearEffect);
        let ev = evaluate(&check(0.90), &get).evidence("");
        assert!(ev.starts_with("few / full: 0.925, 95% interval 0.920 to 0.929 against 0.9, n = 3"), "{ev}");
    }

    #[test]
    fn several_better_rows_are_paired_with_every_worse_row() {
        let vals: BTreeMap<&str, SeedValues> = [
            ("a", seeds(&[30.0, 31.0, 32.0])),
            ("b", seeds(&[29.0, 30.2, 31.0])),
            ("last", seeds(&[20.0, 20.5, 22.0])),
        ]
        .into();
        let get = |r: &str, _: &Metric| vals[r].clone();
        let check = RowCheck::Beats {
            better: Names::Many(vec!["a".into(), "b".into()]),
            worse: vec!["last".into()],
            metric: Metric::Miou,
            by: 0.0,
        };
        let out = evaluate(&check, &get);
        assert_eq!(out.comparisons.iter().map(|c| c.what.as_str()).collect::<Vec<_>>(), vec!["a - last", "b - last"]);
        assert_eq!(out.verdict, Verdict::Held);
    }

    #[test]
    fn rows_paired_by_position_are_compared_one_to_one() {
        let vals: BTreeMap<&str, SeedValues> = [
            ("less 1/4", seeds(&[30.0, 31.0, 32.0])),
            ("less 1/2", seeds(&[35.0, 36.0, 36.5])),
            ("points 1/4", seeds(&[25.0, 26.0, 26.5])),
            ("points 1/2", seeds(&[33.0, 34.5, 35.0])),
        ]
        .into();
        let get = |r: &str, _: &Metric| vals[r].clone();
        let each = |b: &[&str], w: &[&str]| RowCheck::BeatsEach {
            better: b.iter().map(|s| s.to_string()).collect(),
            worse: w.iter().map(|s| s.to_string()).collect(),
            metric: Metric::Miou,
        };
        let out = evaluate(&each(&["less 1/4", "less 1/2"], &["points 1/4", "points 1/2"]), &get);
        assert_eq!(
            out.comparisons.iter().map(|c| c.what.as_str()).collect::<Vec<_>>(),
            vec!["less 1/4 - points 1/4", "less 1/2 - points 1/2"]
        );
        assert_eq!(out.verdict, Verdict::Held);
        assert!(each(&["less 1/4"], &["points 1/4", "points 1/2"]).malformed().unwrap().contains("by position"));
    }

    #[test]
    fn a_loss_is_bounded_by_a_negative_margin() {
        // Noise costs 1.5, 2.0, 1.0 points: within the paper's 2.1, and not within 0.5.
        let (clean, noisy) = (seeds(&[40.0, 42.0, 41.0]), seeds(&[38.5, 40.0, 40.0]));
        let get = |r: &str, _: &Metric| if r == "clean" { clean.clone() } else { noisy.clone() };
        let costs_at_most = |by: f64| RowCheck::Beats {
            better: Names::One("noisy".into()),
            worse: vec!["clean".into()],
            metric: Metric::Miou,
            by,
        };
        let out = evaluate(&costs_at_most(-2.1), &get);
        // Mean -1.5, sd 0.5, half-width 4.303 * 0.5 / sqrt(3) = 1.24: from -2.74 to -0.26, not above -2.1.
        assert_eq!(out.verdict, Verdict::NoClearEffect);
        assert!(out.evidence(" points").contains("against -2.1"), "{}", out.evidence(""));
        assert_eq!(evaluate(&costs_at_most(-3.0), &get).verdict, Verdict::Held);
        assert_eq!(evaluate(&costs_at_most(0.0), &get).verdict, Verdict::DidNotHold);
    }

    #[test]
    fn a_larger_gain_on_some_classes_is_a_difference_of_paired_gains() {
        let rare = Metric::Classes(vec!["bicycle".into(), "person".into()]);
        // Per seed: before and after, on the rare classes and on mIoU. The rare classes gain 4.0, 5.0, 4.5;
        // mIoU gains 1.0, 1.5, 0.5: a difference of 3.0, 3.5, 4.0.
        let table: BTreeMap<(&str, bool), SeedValues> = [
            (("before", true), seeds(&[10.0, 12.0, 11.0])),
            (("after", true), seeds(&[14.0, 17.0, 15.5])),
            (("before", false), seeds(&[40.0, 41.0, 42.0])),
            (("after", false), seeds(&[41.0, 42.5, 42.5])),
        ]
        .into();
        let get = |r: &str, m: &Metric| table[&(r, *m != Metric::Miou)].clone();
        let check =
            RowCheck::GainsMore { from: "before".into(), to: "after".into(), metric: rare.clone(), than: Metric::Miou };
        let out = evaluate(&check, &get);
        let s = out.comparisons[0].stat.unwrap();
        assert!((s.mean - 3.5).abs() < 1e-9, "{s:?}");
        assert_eq!(out.verdict, Verdict::Held);
        // The other way round the same numbers fail.
        let reversed =
            RowCheck::GainsMore { from: "before".into(), to: "after".into(), metric: Metric::Miou, than: rare.clone() };
        assert_eq!(evaluate(&reversed, &get).verdict, Verdict::DidNotHold);
        let same = RowCheck::GainsMore { from: "before".into(), to: "after".into(), metric: rare.clone(), than: rare };
        assert!(same.malformed().unwrap().contains("same"));
    }

    #[test]
    fn malformed_checks_are_named() {
        let b = |better: &str, worse: &[&str]| RowCheck::Beats {
            better: Names::One(better.into()),
            worse: worse.iter().map(|s| s.to_string()).collect(),
            metric: Metric::Miou,
            by: 0.0,
        };
        assert!(b("a", &[]).malformed().unwrap().contains("worse"));
        assert!(b("a", &["a"]).malformed().unwrap().contains("itself"));
        assert_eq!(b("a", &["b"]).malformed(), None);
        let r = RowCheck::RatioAtLeast { num: "a".into(), den: "b".into(), min: 0.0, metric: Metric::Miou };
        assert!(r.malformed().unwrap().contains("positive"));
        let rises = RowCheck::Rises { rows: vec!["a".into()], metric: Metric::Miou };
        assert!(rises.malformed().unwrap().contains("two rows"));
    }
}

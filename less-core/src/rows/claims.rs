//! The claims an experiment file declares about its trained rows (`[[claims]]` with `compare`), decided over
//! seeds by [`crate::verdict`]: each row's metric per seed offset, paired by seed.

use super::RowMetrics;
use crate::experiment::{ClaimSpec, Experiment};
use crate::verdict::{evaluate, MeanInterval, Metric, Outcome, RowCheck, SeedValues};
use crate::LabelSpace;

/// Row `name`'s `metric` in percent on every seed of `per_seed` (per seed offset, every row's metrics in
/// file order), keyed by the offset; a seed whose row lacks the metric (a class the label space does not
/// have, a row not stored) is left out. Empty for a row the file does not declare.
pub fn seed_values(
    exp: &Experiment,
    per_seed: &[Vec<RowMetrics>],
    space: LabelSpace,
    name: &str,
    metric: &Metric,
) -> SeedValues {
    let Some(k) = exp.rows.iter().position(|r| r.name == name) else { return SeedValues::new() };
    per_seed
        .iter()
        .enumerate()
        .filter_map(|(s, rows)| {
            let m = rows.get(k)?;
            let iou = |class: &str| -> Option<f64> { m.scores.iou.get(space.class_id(class)? as usize).copied() };
            let v = match metric {
                Metric::Miou => m.scores.miou,
                Metric::Class(class) => iou(class)?,
                Metric::Classes(classes) => {
                    let v: Vec<f64> = classes.iter().map(|c| iou(c)).collect::<Option<_>>()?;
                    v.iter().sum::<f64>() / v.len().max(1) as f64
                }
            };
            Some((s as u64, 100.0 * v))
        })
        .collect()
}

/// Every claim of `exp` with a `compare`, in file order, with its check and its outcome over the seeds of
/// `per_seed`; claims with a `check` (data and label statistics) are not about trained rows and are skipped.
pub fn decide<'a>(
    exp: &'a Experiment,
    per_seed: &[Vec<RowMetrics>],
    space: LabelSpace,
) -> Vec<(&'a ClaimSpec, &'a RowCheck, Outcome)> {
    exp.claims
        .iter()
        .filter_map(|c| c.compare.as_ref().map(|check| (c, check)))
        .map(|(c, check)| {
            (c, check, evaluate(check, &|name: &str, metric: &Metric| seed_values(exp, per_seed, space, name, metric)))
        })
        .collect()
}

/// Row `k`'s statistic `f` over the seeds of `per_seed` (mean, sd and 95% interval); non-finite values and
/// seeds without the row are left out.
pub fn over_seeds(per_seed: &[Vec<RowMetrics>], k: usize, f: impl Fn(&RowMetrics) -> f64) -> Option<MeanInterval> {
    let v: Vec<f64> = per_seed.iter().filter_map(|rows| rows.get(k)).map(f).filter(|v| v.is_finite()).collect();
    MeanInterval::of(&v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Scores;
    use crate::verdict::Verdict;

    /// The two rows of the experiment tests' file, with two claims about them and one about the data.
    fn file() -> String {
        format!(
            "{}{}",
            crate::experiment::tests::ROWS,
            r#"
[[claims]]
text = "weak labels add"
compare = { kind = "beats", better = "+ weak", worse = ["sparse only"] }
[[claims]]
text = "weak labels add on the rare classes"
compare = { kind = "beats", better = "+ weak", worse = ["sparse only"], metric = { classes = ["bicycle", "person"] } }
[[claims]]
text = "a data claim"
check = { kind = "ratio-range", numerator = "road", denominator = "bicycle", min = 100.0, max = 5000.0 }
"#
        )
    }

    /// A row's metrics with mIoU `miou` and IoU `bicycle`, `person` for those classes (shares).
    fn row(miou: f64, bicycle: f64, person: f64) -> RowMetrics {
        let space = LabelSpace::SemanticKitti;
        let mut iou = vec![0.5; space.num_classes() + 1];
        iou[0] = f64::NAN;
        iou[space.class_id("bicycle").unwrap() as usize] = bicycle;
        iou[space.class_id("person").unwrap() as usize] = person;
        let scores = Scores { iou, miou, miou_present: miou, accuracy: 0.9, support: vec![] };
        RowMetrics {
            scores,
            sparse_points: 0,
            propagated_points: 0,
            weak_points: 0,
            training_points: 0,
            final_loss: 0.0,
            steps: 10,
            sparse_per_class: vec![],
            propagated_per_class: vec![],
            quality: None,
            intervals: None,
            curve: None,
            run: String::new(),
        }
    }

    #[test]
    fn claims_are_decided_on_the_rows_paired_by_seed() {
        let p = std::path::Path::new("ablations/t.toml");
        let exp = Experiment::parse(p, &file()).unwrap();
        // Seeds 0, 1, 2: "+ weak" ahead by 2, 3, 4 mIoU points; on the rare classes by 0, +5, -5 points (bicycle by 0, +10, -10).
        let per_seed = vec![
            vec![row(0.40, 0.10, 0.20), row(0.42, 0.10, 0.20)],
            vec![row(0.41, 0.10, 0.20), row(0.44, 0.20, 0.20)],
            vec![row(0.39, 0.20, 0.20), row(0.43, 0.10, 0.20)],
        ];
        let space = LabelSpace::SemanticKitti;
        let v =
            seed_values(&exp, &per_seed, space, "+ weak", &Metric::Classes(vec!["bicycle".into(), "person".into()]));
        let want: SeedValues = [(0, 15.0), (1, 20.0), (2, 15.0)].into_iter().collect();
        assert_eq!(v.len(), 3);
        for (s, x) in &want {
            assert!((v[s] - x).abs() < 1e-9, "seed {s}: {} against {x}", v[s]);
        }
        assert!(seed_values(&exp, &per_seed, space, "no such row", &Metric::Miou).is_empty());
        let out = decide(&exp, &per_seed, space);
        assert_eq!(out.len(), 2, "the data claim is not about trained rows");
        let (claim, _, miou) = &out[0];
        assert_eq!(claim.text, "weak labels add");
        // Differences 2, 3, 4: mean 3, sd 1, half-width t(0.975, 2) / sqrt(3) = 4.3027 / 1.7321 = 2.4841.
        let s = miou.comparisons[0].stat.unwrap();
        assert_eq!(s.n, 3);
        assert!((s.mean - 3.0).abs() < 1e-9);
        let [lo, hi] = s.interval.unwrap();
        assert!((lo - 0.5159).abs() < 1e-3 && (hi - 5.4841).abs() < 1e-3, "{lo} {hi}");
        assert_eq!(miou.verdict, Verdict::Held);
        // The rare classes: differences 0, +5, -5 points (the mean of two classes); no clear effect.
        assert_eq!(out[1].2.verdict, Verdict::NoClearEffect);
        assert!((out[1].2.comparisons[0].stat.unwrap().mean - 0.0).abs() < 1e-9);
        // Two seeds are never enough, whatever the gap.
        assert_eq!(decide(&exp, &per_seed[..2], space)[0].2.verdict, Verdict::NoClearEffect);
        // A row's statistic over the seeds.
        let m = over_seeds(&per_seed, 0, |r| 100.0 * r.scores.miou).unwrap();
        assert_eq!(m.n, 3);
        assert!((m.mean - 40.0).abs() < 1e-9);
    }
}

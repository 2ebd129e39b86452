//! Whole labeling campaigns on a tiny synthetic dataset: every policy spends the clicks LESS spends, LESS
//! labels look like the paper's (tiny sparse share, weak labels nearly everywhere), and a seed fixes it all.

use indicatif::ProgressBar;
use less_core::annotate::Clicks;
use less_core::campaign::{less_budgets, random_scan_plan, run_policy, Budget, CampaignConfig, Policy};
use less_core::dataset::Sequence;
use less_core::labels::LabelCounts;

mod common;

fn dataset() -> (tempfile::TempDir, Vec<Sequence>) {
    let (dir, ds) = common::quick_kitti(&[("00", 10), ("01", 7)], &[]);
    let seqs = ["00", "01"].iter().map(|id| ds.sequence(id).unwrap()).collect();
    (dir, seqs)
}

fn run(seqs: &[Sequence], cfg: &CampaignConfig, policy: &Policy) -> (Vec<Clicks>, LabelCounts) {
    let space = less_core::LabelSpace::SemanticKitti;
    let budgets: Vec<Vec<usize>> = seqs.iter().map(|s| less_budgets(s, space, cfg).unwrap()).collect();
    let total: usize = budgets.iter().flatten().sum();
    let plan = random_scan_plan(seqs, total, cfg.seed).unwrap();
    let mut clicks = Vec::new();
    let mut counts = LabelCounts::new(19);
    for (s, b) in seqs.iter().zip(&budgets) {
        let budget = Budget { per_subsequence: b, scan_plan: &plan };
        run_policy::<less_core::dataset::DatasetError>(s, space, cfg, policy, budget, &ProgressBar::hidden(), |a| {
            let truth = a.cloud.labels.as_deref().unwrap();
            counts.add(truth, a.components.as_ref().map(|c| (c.id.as_slice(), c.len())), &a.clicks);
            clicks.push(a.clicks);
            Ok(())
        })
        .unwrap();
    }
    (clicks, counts)
}

#[test]
fn every_policy_spends_the_less_budget_and_less_looks_like_the_paper() {
    let (_dir, seqs) = dataset();
    let cfg = CampaignConfig::default();
    let (less, counts) = run(&seqs, &cfg, &Policy::Less);
    let budget: usize = less.iter().map(Clicks::len).sum();
    // 17 scans in sub-sequences of 5: 00 gives 2, 01 gives 2 (5 + 2).
    assert_eq!(less.len(), 4);
    assert!(budget > 50, "LESS clicked only {budget} points");
    let sparse = counts.sparse as f64 / counts.points as f64;
    let weak = counts.weak as f64 / counts.points as f64;
    assert!(sparse < 0.01, "sparse labels cover {:.3}% of the points", 100.0 * sparse);
    assert!(weak > 0.8, "weak labels cover only {:.1}% of the points", 100.0 * weak);
    assert!(counts.propagated > 0 && counts.propagated < counts.weak);
    for policy in [
        Policy::RandomPoints,
        Policy::RandomScans,
        Policy::UniformGrid { min_cell_m: 0.25, max_cell_m: 30.0 },
        Policy::Geometric { config: Default::default() },
    ] {
        let (c, counts) = run(&seqs, &cfg, &policy);
        let spent: usize = c.iter().map(Clicks::len).sum();
        assert_eq!(spent, budget, "{} spent {spent} clicks, LESS {budget}", policy.name());
        // Where the policy has sub-sequence budgets they match sub-sequence by sub-sequence.
        if policy != Policy::RandomScans {
            let per: Vec<usize> = c.iter().map(Clicks::len).collect();
            assert_eq!(per, less.iter().map(Clicks::len).collect::<Vec<_>>(), "{}", policy.name());
        }
        // Random policies have sparse labels only.
        if matches!(policy, Policy::RandomPoints | Policy::RandomScans) {
            assert_eq!((counts.weak, counts.propagated), (0, 0));
        }
    }
}

#[test]
fn a_seed_fixes_the_clicks_and_noise_flips_the_asked_share() {
    let (_dir, seqs) = dataset();
    let cfg = CampaignConfig::default();
    let (a, _) = run(&seqs, &cfg, &Policy::Less);
    let (b, _) = run(&seqs, &cfg, &Policy::Less);
    assert_eq!(a, b);
    let (c, _) = run(&seqs, &CampaignConfig { seed: 1, ..cfg.clone() }, &Policy::Less);
    assert_ne!(a, c);
    let (n, _) = run(&seqs, &CampaignConfig { noise: 0.1, ..cfg.clone() }, &Policy::Less);
    let total: usize = a.iter().map(Clicks::len).sum();
    let flipped: usize = a
        .iter()
        .zip(&n)
        .map(|(x, y)| {
            assert_eq!(x.point, y.point, "noise changes classes, not points");
            x.class.iter().zip(&y.class).filter(|(p, q)| p != q).count()
        })
        .sum();
    let expected: usize = a.iter().map(|x| (0.1 * x.len() as f64).round() as usize).sum();
    assert_eq!(flipped, expected, "of {total} clicks");
}

/// The model-in-the-loop machinery on a real campaign: whole components within the budget, LESS's own
/// labels on them, and all of LESS when the budget is LESS's.
#[test]
fn chosen_components_keep_less_labels_within_the_budget() {
    use less_core::inloop::{choose, random_worths, Part};
    let (_dir, seqs) = dataset();
    let cfg = CampaignConfig::default();
    let space = less_core::LabelSpace::SemanticKitti;
    let mut parts = Vec::new();
    let mut less = Vec::new();
    for (si, s) in seqs.iter().enumerate() {
        less_core::campaign::run_less::<less_core::dataset::DatasetError>(
            s,
            space,
            &cfg,
            &ProgressBar::hidden(),
            |a| {
                let comp = a.components.as_ref().unwrap();
                less.push(less_core::labels::derive(&a.cloud, Some((&comp.id, comp.len())), &a.clicks));
                parts.push(Part::from_annotated(si, &a).unwrap());
                Ok(())
            },
        )
        .unwrap();
    }
    let costs: Vec<Vec<u32>> = parts.iter().map(Part::costs).collect();
    let total: usize = parts.iter().map(|p| p.clicks.len()).sum();
    assert_eq!(costs.iter().flatten().map(|&c| c as usize).sum::<usize>(), total);
    let worths = random_worths(&parts, 7);
    // Everything: LESS's labels exactly.
    let all = choose(&costs, &worths, None, total);
    assert_eq!(all.clicks, total);
    for (j, p) in parts.iter().enumerate() {
        assert_eq!(p.labels(&all.chosen[j]), less[j]);
    }
    // A third: within the budget, every chosen component with all its clicks, and each label LESS's or none.
    let third = choose(&costs, &worths, None, total / 3);
    assert!(third.clicks <= total / 3 && third.clicks + 3 > total / 3, "{} of {}", third.clicks, total / 3);
    let mut sparse = 0;
    for (j, p) in parts.iter().enumerate() {
        let chosen = p.chosen_clicks(&third.chosen[j]);
        let per: usize = third.chosen[j].iter().zip(&costs[j]).filter(|(on, _)| **on).map(|(_, &c)| c as usize).sum();
        assert_eq!(chosen.len(), per);
        for (l, full) in p.labels(&third.chosen[j]).iter().zip(&less[j]) {
            sparse += l.sparse.iter().filter(|&&k| k > 0).count();
            for i in 0..l.sparse.len() {
                assert!(l.sparse[i] == 0 || l.sparse[i] == full.sparse[i]);
                assert!(l.weak[i] == 0 || l.weak[i] == full.weak[i]);
                assert!(l.propagated[i] == 0 || l.propagated[i] == full.propagated[i]);
            }
        }
    }
    assert_eq!(sparse, third.clicks);
    // Another seed, another choice.
    let other = choose(&costs, &random_worths(&parts, 8), None, total / 3);
    assert_ne!(other.chosen, third.chosen);
}

/// A person's clicks, logged as the annotation tool writes them, give the labels the simulated annotator's
/// clicks give: the log records the simulated campaign's choices (with a mistaken click taken back and one
/// corrected), and the campaign read from it yields the same clicks and derived labels sub-sequence by
/// sub-sequence.
#[test]
fn a_click_log_of_the_simulated_choices_gives_the_simulated_labels() {
    use less_core::campaign::{run_human, run_less};
    use less_core::dataset::clicks::{ClickLog, ClickRecord};
    use less_core::labels::derive;
    let (_d, seqs) = dataset();
    let space = less_core::LabelSpace::SemanticKitti;
    let cfg = CampaignConfig::default();
    let labels_dir = tempfile::tempdir().unwrap();
    let mut log = ClickLog::open(labels_dir.path()).unwrap().log;
    let mut simulated = Vec::new();
    let mut t = 0;
    for seq in &seqs {
        let mut j = 0;
        run_less::<less_core::dataset::DatasetError>(seq, space, &cfg, &ProgressBar::hidden(), |a| {
            let comp = a.components.as_ref().unwrap();
            for (k, (&p, &class)) in a.clicks.point.iter().zip(&a.clicks.class).enumerate() {
                let p = p as usize;
                let scan = a.cloud.scan_ids[a.cloud.scan[p] as usize];
                let point = a.cloud.index[p];
                let mut rec = ClickRecord {
                    sequence: seq.id.clone(),
                    subsequence: j,
                    scan,
                    point,
                    class,
                    time_ms: t,
                    component: Some(comp.id[p]),
                    undo: false,
                };
                t += 1700;
                if k == 0 {
                    // A wrong class first, taken back, then the right one.
                    log.append(&ClickRecord { class: class % 19 + 1, ..rec.clone() }).unwrap();
                    log.append(&ClickRecord { class: class % 19 + 1, undo: true, ..rec.clone() }).unwrap();
                } else if k == 1 {
                    // A wrong class corrected by clicking the point again.
                    log.append(&ClickRecord { class: class % 19 + 1, ..rec.clone() }).unwrap();
                }
                rec.time_ms = t;
                log.append(&rec).unwrap();
            }
            simulated.push((
                seq.id.clone(),
                j,
                a.clicks.clone(),
                derive(&a.cloud, Some((&comp.id, comp.len())), &a.clicks),
            ));
            j += 1;
            Ok(())
        })
        .unwrap();
    }
    let opened = ClickLog::open(labels_dir.path()).unwrap();
    assert!(opened.warning.is_none());
    let mut human = Vec::new();
    for seq in &seqs {
        let mut j = 0;
        run_human::<less_core::dataset::DatasetError>(
            seq,
            space,
            &cfg,
            &opened.records,
            opened.log.path(),
            &ProgressBar::hidden(),
            |a| {
                let comp = a.components.as_ref().unwrap();
                human.push((
                    seq.id.clone(),
                    j,
                    a.clicks.clone(),
                    derive(&a.cloud, Some((&comp.id, comp.len())), &a.clicks),
                ));
                j += 1;
                Ok(())
            },
        )
        .unwrap();
    }
    assert!(
        simulated.len() >= 2 && simulated.iter().all(|s| s.2.len() >= 2),
        "every sub-sequence has clicks to replay"
    );
    assert_eq!(human, simulated);
}

//! `reproduce` takes a user's own experiment file: the target it declares runs from that file (not from the
//! shipped one), into the folder the user names.

use std::process::Command;

use less_report::{Report, Values};

fn xtask() -> Command {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
}

/// The shipped shared settings (`experiments/_base_/`) copied into `to`, as experiment files copied beside
/// it name them.
fn copy_bases(to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/_base_")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// `text` with its `[learning]` section training `quick` steps on the quick profile.
fn quick_steps(text: &str, quick: usize) -> String {
    assert!(text.contains("\n[learning]\n") && !text.contains("\nsteps = "), "steps come from the recipe");
    text.replacen(
        "\n[learning]\n",
        &format!("\n[learning]\nsteps = {{ quick = {quick}, default = 600, full = 60000 }}\n"),
        1,
    )
}

#[test]
fn reproduce_runs_a_users_experiment_file() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/table1.toml")).unwrap();
    let mine = shipped.replace("title = \"Table 1:", "title = \"My own Table 1:");
    assert_ne!(mine, shipped);
    let file = dir.path().join("mine.toml");
    std::fs::write(&file, &mine).unwrap();
    let out = dir.path().join("out");
    let o = xtask()
        .args(["reproduce", file.to_str().unwrap(), "--profile", "quick", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    assert!(md.contains("My own Table 1"), "the report comes from the user's file: {md}");

    // Without --out it would overwrite the paper targets' reports: refused.
    let o = xtask().args(["reproduce", file.to_str().unwrap(), "--profile", "quick"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("give --out"), "{}", String::from_utf8_lossy(&o.stderr));
    // A file that declares no reproduce target names it and the targets.
    std::fs::write(&file, mine.replace("target = \"table1\"", "target = \"table9\"")).unwrap();
    let o = xtask().args(["reproduce", file.to_str().unwrap(), "--out", out.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("table9") && err.contains("table4") && err.contains("mine.toml"),
        "{err}"
    );
    // And a broken file fails with its name before anything runs.
    std::fs::write(&file, mine.replace("paper_ref", "paper_rfe")).unwrap();
    let o = xtask().args(["reproduce", file.to_str().unwrap(), "--out", out.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("mine.toml") && err.contains("paper_rfe"), "{err}");
}

#[test]
fn stored_runs_are_reported_without_their_data() {
    // A first reproduction generates the quick datasets into one cache; a second one, every run stored, is
    // pointed at an empty cache and must write the same reports without generating anything there (an
    // annotation target and a training target: the two ways runs read data).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // Fig. 2's file with one step per arm: what is tested is which data is read, not the training.
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/fig2.toml")).unwrap();
    let short = quick_steps(&shipped, 1);
    let fig2 = dir.path().join("fig2.toml");
    std::fs::write(&fig2, short).unwrap();
    // The shared settings it names, beside it as in experiments/.
    copy_bases(&dir.path().join("_base_"));
    let run = |cache: &std::path::Path| {
        let args = [
            "reproduce",
            "table5",
            fig2.to_str().unwrap(),
            "--profile",
            "quick",
            "--no-pdf",
            "--out",
            out.to_str().unwrap(),
        ];
        let o = xtask().args(args).arg("--cache").arg(cache).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        ["table5.md", "fig2.md"].map(|f| std::fs::read_to_string(out.join(f)).unwrap())
    };
    let (first, second) = (dir.path().join("cache-1"), dir.path().join("cache-2"));
    let before = run(&first);
    assert!(std::fs::read_dir(&first).unwrap().count() >= 2, "the first run generated both flavours");
    let after = run(&second);
    let generated: Vec<_> =
        std::fs::read_dir(&second).map(|d| d.flatten().map(|e| e.file_name()).collect()).unwrap_or_default();
    assert!(generated.is_empty(), "nothing is generated when every run is stored: {generated:?}");
    assert_eq!(before, after);
}

#[test]
fn stored_renders_the_finished_runs_of_a_curve_and_names_the_rest() {
    // Two recipe rows over two seeds, one step each on the quick data; then one run is removed and
    // `--stored` must render the other three without training or generating anything, naming the missing one.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("recipe.toml");
    std::fs::write(
        &file,
        r#"
target = "recipe"
title = "two recipes"
paper_ref = "test"
seeds = 2
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti", edition = 5 }
[learning]
budget = { share = 1.0 }
steps = { quick = 2, default = 2, full = 2 }
eval_every = 50
eval_at = [0.5]
train = { batch = 1, max_points = 2000, terms = { sparse = true, propagated = false, weak = false, proto = false } }
[[rows]]
name = "slow"
labels = "dense"
[[rows]]
name = "fast"
labels = "dense"
set = { "train.lr" = 3e-3, "train.schedule" = { kind = "cosine", warmup = 0.5 }, "train.terms.lovasz" = true }
"#,
    )
    .unwrap();
    let out = dir.path().join("out");
    let args = |extra: &[&str]| {
        let mut a =
            vec!["reproduce", file.to_str().unwrap(), "--profile", "quick", "--no-pdf", "--out", out.to_str().unwrap()];
        a.extend_from_slice(extra);
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let cache = dir.path().join("cache");
    let o = xtask().args(args(&[])).arg("--cache").arg(&cache).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("recipe.json")).unwrap()).unwrap();
    let runs = report["meta"]
        .as_object()
        .unwrap()
        .iter()
        .find(|(k, _)| k.contains("runs: fast"))
        .map(|(_, v)| v.as_str().unwrap().to_string())
        .unwrap();
    let keys: Vec<&str> = runs.split(' ').collect();
    assert_eq!(keys.len(), 2, "one run per seed: {runs}");
    std::fs::remove_dir_all(out.join("runs").join(keys[1])).unwrap();

    let empty = dir.path().join("empty-cache");
    let o = xtask().args(args(&["--stored"])).arg("--cache").arg(&empty).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.join("runs").join(keys[1]).exists(), "--stored trained the missing run");
    assert!(!empty.exists() || std::fs::read_dir(&empty).unwrap().next().is_none(), "--stored generated data");
    let md = std::fs::read_to_string(out.join("recipe.md")).unwrap();
    assert!(md.contains("not stored yet, so not shown: fast, seed 1"), "{md}");
    // The row with one seed left says so in the seeds column; the other keeps both.
    let fast: Vec<&str> = md.lines().filter(|l| l.starts_with("| fast |")).collect();
    let slow: Vec<&str> = md.lines().filter(|l| l.starts_with("| slow |")).collect();
    assert!(!fast.is_empty() && fast.iter().all(|l| l.split('|').nth(4).unwrap().trim() == "1"), "{fast:?}");
    assert!(!slow.is_empty() && slow.iter().all(|l| l.split('|').nth(4).unwrap().trim() == "2"), "{slow:?}");

    // A target that trains nothing reads the data, which --stored never does: refused, naming it.
    let o = xtask().args(["reproduce", "table1", "--stored", "--out", out.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--stored") && err.contains("table1") && err.contains("trains nothing"),
        "{err}"
    );
}

#[test]
fn a_teacher_and_its_distillation_train_on_dense_labels_too() {
    // Table 7's rows on every point's ground truth instead of LESS's labels: the teacher fuses the densely
    // labelled scans with their neighbours, the student is fine-tuned against it on the same scans.
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/table7.toml")).unwrap();
    let dense = quick_steps(&shipped, 2)
        .replace("labels = \"less\"", "labels = \"dense\"")
        .replace("\"steps.quick\" = 5", "\"steps.quick\" = 1");
    assert_eq!(dense.matches("labels = \"dense\"").count(), 3);
    let file = dir.path().join("table7.toml");
    std::fs::write(&file, dense).unwrap();
    copy_bases(&dir.path().join("_base_"));
    let out = dir.path().join("out");
    let o = xtask()
        .args(["reproduce", file.to_str().unwrap(), "--profile", "quick", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::read_to_string(out.join("table7.md")).unwrap().contains("multi-scan teacher"));
    // Three runs: the student and its fine-tune on the single scans, the teacher on the fused clouds.
    let mut points: Vec<u64> = std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| {
            let m: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(e.unwrap().path().join("metrics.json")).unwrap())
                    .unwrap();
            m["training_points"].as_u64().unwrap()
        })
        .collect();
    points.sort();
    assert_eq!(points.len(), 3, "{points:?}");
    assert_eq!(points[0], points[1], "student and fine-tune train on the same scans: {points:?}");
    assert!(points[2] > points[0], "the teacher's clouds hold the other scans' points too: {points:?}");
}

#[test]
fn table4_over_two_seeds_shows_their_mean_decides_nothing_and_keeps_seed_0s_runs() {
    // Table 4's file with one step per row on the quick data, beside the shared settings it names.
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../ablations/table4.toml")).unwrap();
    let short = quick_steps(&shipped, 1).replace("\"steps.quick\" = 5", "\"steps.quick\" = 1");
    assert_ne!(short, shipped);
    std::fs::create_dir_all(dir.path().join("ablations")).unwrap();
    copy_bases(&dir.path().join("experiments/_base_"));
    let file = dir.path().join("ablations/table4.toml");
    std::fs::write(&file, short).unwrap();
    let (out, cache) = (dir.path().join("out"), dir.path().join("cache"));
    let run = |seeds: &str| {
        let args = [
            "reproduce",
            file.to_str().unwrap(),
            "--profile",
            "quick",
            "--seeds",
            seeds,
            "--out",
            out.to_str().unwrap(),
            "--cache",
            cache.to_str().unwrap(),
        ];
        let o = xtask().args(args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (Report::read_json(&out.join("table4.json")).unwrap(), String::from_utf8_lossy(&o.stderr).to_string())
    };
    let (two, _) = run("2");
    let table = &two.tables[0];
    let col = |name: &str| match &table
        .columns
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no column {name}"))
        .values
    {
        Values::F64(v) => v.clone(),
        Values::Str(_) => panic!("{name} is text"),
    };
    assert!(col("seeds").iter().all(|v| *v == Some(2.0)), "every row over two seeds");
    assert!(col("± 95% over seeds").iter().all(|v| v.is_some_and(|h| h >= 0.0)));
    // The claims come from the file, each decided over the two seeds: too few to call any held.
    let declared = shipped.matches("[[claims]]").count();
    assert_eq!(two.claims.len(), declared);
    for c in &two.claims {
        assert_eq!((c.held, c.seeds, c.verdict()), (None, Some(2), "no clear effect"), "{c:?}");
        assert!(c.evidence.contains("n = 2") && c.evidence.contains("paper:"), "{}", c.evidence);
    }
    // Each seed trained its own runs; one seed again reuses seed 0's and trains nothing.
    let runs = |r: &Report| {
        r.meta
            .iter()
            .filter(|(k, _)| k.starts_with("runs: "))
            .map(|(_, v)| v.split(' ').map(String::from).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    };
    let per_row = runs(&two);
    assert!(!per_row.is_empty() && per_row.iter().all(|v| v.len() == 2 && v[0] != v[1]), "{per_row:?}");
    let (one, err) = run("1");
    assert!(
        !err.contains("training `") && err.matches("reusing run").count() == per_row.len(),
        "seed 0's runs are reused: {err}"
    );
    assert_eq!(
        runs(&one).iter().map(|v| v[0].clone()).collect::<Vec<_>>(),
        per_row.iter().map(|v| v[0].clone()).collect::<Vec<_>>()
    );
    assert!(one.claims.iter().all(|c| c.seeds == Some(1) && c.verdict() == "no clear effect"));

    // --stored over three seeds, one run gone (seed 1's first row, which no other row starts from): seed 1
    // lacks a row, so it is left out whole and named;
    // seed 2 was never trained. The report rests on seed 0 alone and trains nothing.
    let random = two.meta["runs: random points"].split(' ').nth(1).unwrap().to_string();
    std::fs::remove_dir_all(out.join("runs").join(&random)).unwrap();
    let stored = |out: &std::path::Path| {
        let args = [
            "reproduce",
            file.to_str().unwrap(),
            "--profile",
            "quick",
            "--seeds",
            "3",
            "--stored",
            "--out",
            out.to_str().unwrap(),
            "--cache",
            "/nonexistent/less-cache",
        ];
        let o = xtask().args(args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(!String::from_utf8_lossy(&o.stderr).contains("training `"), "--stored trains nothing");
        Report::read_json(&out.join("table4.json")).unwrap()
    };
    let partial = stored(&out);
    let seeds = &partial.meta["seeds"];
    let rows = per_row.len();
    assert!(
        seeds.starts_with("1 of 3;")
            && seeds.contains(&format!("seed +1 ({} of {rows} runs stored)", rows - 1))
            && seeds.contains("seed +2 (0 of"),
        "{seeds}"
    );
    assert!(partial.claims.iter().all(|c| c.seeds == Some(1) && c.verdict() == "no clear effect"));
    assert!(!out.join("runs").join(&random).exists(), "the missing run was not trained");

    // A folder with no stored run: the report says what a reproduction would train, every claim not checked,
    // and it replaces the report that was there, figures included.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(empty.join("figures")).unwrap();
    for f in ["table4.json", "figures/table4.png", "figures/table4.svg", "table4-per-class.csv"] {
        std::fs::copy(out.join(f), empty.join(f)).unwrap();
    }
    let pending = stored(&empty);
    assert_eq!(pending.claims.len(), declared);
    for c in &pending.claims {
        assert_eq!(c.verdict(), "not checked", "{c:?}");
        assert!(
            c.evidence.contains(&format!("0 of {} runs stored", 3 * rows)) && c.evidence.contains("paper:"),
            "{}",
            c.evidence
        );
    }
    assert_eq!(pending.tables.len(), 1);
    assert_eq!(pending.tables[0].columns.len(), 4, "a row column and one per seed");
    assert!(pending.meta["seeds"].starts_with("0 of 3"));
    for f in ["figures/table4.png", "figures/table4.svg", "table4-per-class.csv"] {
        assert!(!empty.join(f).exists(), "{f} of the earlier report is removed");
    }
}

#[test]
fn a_new_validation_split_scores_the_stored_weights_of_the_same_training_as_training_would() {
    // Table 7's three rows on dense labels, one or two steps each. Edition 7 changed only the validation
    // drive: its rows score the weights stored on edition 6 instead of training, and must give what training
    // them on edition 7 gives. The edition-6 distillation run is removed first, so that row trains on
    // edition 7 from the student and teacher whose weights were copied.
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/table7.toml")).unwrap();
    let dense = quick_steps(&shipped, 2)
        .replace("labels = \"less\"", "labels = \"dense\"")
        .replace("\"steps.quick\" = 5", "\"steps.quick\" = 1");
    let file = dir.path().join("table7.toml");
    std::fs::write(&file, dense).unwrap();
    copy_bases(&dir.path().join("_base_"));
    let base = dir.path().join("_base_/semantickitti.toml");
    let shipped_base = std::fs::read_to_string(&base).unwrap();
    let on_edition = |edition: u32| {
        let text = shipped_base.replacen(
            &format!("edition = {}", less_core::sim::SIM_VERSION),
            &format!("edition = {edition}"),
            1,
        );
        assert!(text.contains(&format!("edition = {edition}")), "the base names the current edition");
        std::fs::write(&base, text).unwrap();
    };
    let cache = dir.path().join("cache");
    let run = |out: &std::path::Path| -> (Vec<String>, String) {
        let args = [
            "reproduce",
            file.to_str().unwrap(),
            "--profile",
            "quick",
            "--no-pdf",
            "--out",
            out.to_str().unwrap(),
            "--cache",
            cache.to_str().unwrap(),
        ];
        let o = xtask().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "{err}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("table7.json")).unwrap()).unwrap();
        let meta = report["meta"].as_object().unwrap();
        let mut keys: Vec<String> = Vec::new();
        for (k, v) in meta {
            if k.starts_with("runs: ") {
                keys.extend(v.as_str().unwrap().split(' ').map(String::from));
            }
        }
        assert_eq!(keys.len(), 3, "{meta:?}");
        (keys, err)
    };
    let (reused, fresh) = (dir.path().join("reused"), dir.path().join("fresh"));
    on_edition(less_core::sim::MOVING_EDITION);
    let (old, _) = run(&reused);
    // The distillation run: the one whose config names a student.
    let config = |runs: &std::path::Path, k: &str| std::fs::read_to_string(runs.join(k).join("config.json")).unwrap();
    let distill = old.iter().find(|k| config(&reused.join("runs"), k).contains("\"student\"")).unwrap().clone();
    std::fs::remove_dir_all(reused.join("runs").join(&distill)).unwrap();

    on_edition(less_core::sim::SIM_VERSION);
    let (new, err) = run(&reused);
    assert!(new.iter().all(|k| !old.contains(k)), "the runs on edition 7 have keys of their own");
    assert_eq!(
        err.matches("scored the weights of run").count(),
        2,
        "student and teacher scored, distillation trained: {err}"
    );
    let runs = reused.join("runs");
    let from: Vec<String> = new
        .iter()
        .filter_map(|k| std::fs::read_to_string(runs.join(k).join("weights.json")).ok())
        .map(|t| serde_json::from_str::<serde_json::Value>(&t).unwrap()["run"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(from.len(), 2);
    assert!(from.iter().all(|k| old.contains(k) && *k != distill), "{from:?}");

    // Trained on edition 7 from scratch, into an empty store: the same numbers, bit for bit.
    let (again, _) = run(&fresh);
    assert_eq!(again, new);
    for k in &new {
        for f in ["metrics.json", "confusion.json"] {
            let a = std::fs::read_to_string(runs.join(k).join(f)).unwrap();
            let b = std::fs::read_to_string(fresh.join("runs").join(k).join(f)).unwrap();
            assert_eq!(a, b, "{k}/{f}");
        }
    }
    // And the validation split did change what was measured.
    let student = &from[0];
    let twin = new
        .iter()
        .find(|k| {
            std::fs::read_to_string(runs.join(k).join("weights.json")).is_ok_and(|t| t.contains(student.as_str()))
        })
        .unwrap();
    let conf = |p: std::path::PathBuf| std::fs::read_to_string(p).unwrap();
    assert_ne!(conf(runs.join(student).join("confusion.json")), conf(runs.join(twin).join("confusion.json")));
}

/// An experiment file of one active-labeling row named `name` on the quick data of benchmark `edition` (the
/// current one if `None`), two steps of pre-training and training; `fine_tune = false` trains from scratch
/// on the selected clicks.
fn active_experiment(edition: Option<u32>, name: &str, fine_tune: bool) -> String {
    let edition = edition.map_or(String::new(), |e| format!(", edition = {e}"));
    format!(
        r#"base = ["_base_/recipe.toml"]
target = "active-test"
title = "t"
paper_ref = "none"
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = {{ source = "synthetic", flavour = "kitti"{edition} }}
[learning]
budget = "less-clicks"
steps = {{ quick = 2, default = 2, full = 2 }}
train = {{ terms = {{ sparse = true, propagated = false, weak = false, proto = false }} }}
[[rows]]
name = "{name}"
labels = "active"
set = {{ active = {{ steps = {{ quick = 2, default = 2, full = 2 }}, fine_tune = {fine_tune} }} }}
"#
    )
}

#[test]
fn an_active_row_on_a_new_validation_split_takes_the_stored_pre_training_and_weights() {
    // Table 6's active-labeling row on the quick data, swept once on edition 6 and then on edition 7 into the
    // same folder: the contrastive pre-training (training scans only) and the row's weights are taken from
    // edition 6's runs, nothing trains, and the row scores what training it from scratch on edition 7 gives.
    let dir = tempfile::tempdir().unwrap();
    copy_bases(&dir.path().join("_base_"));
    let file = dir.path().join("active.toml");
    let write =
        |edition: u32| std::fs::write(&file, active_experiment(Some(edition), "active labeling", true)).unwrap();
    let cache = dir.path().join("cache");
    let sweep = |out: &std::path::Path| -> String {
        let args = [
            "sweep",
            file.to_str().unwrap(),
            "--profile",
            "quick",
            "--out",
            out.to_str().unwrap(),
            "--cache",
            cache.to_str().unwrap(),
        ];
        let o = xtask().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "{err}");
        err
    };
    // Each run folder's name and metrics, by the run store's target.
    let runs = |out: &std::path::Path| -> Vec<(String, String, String)> {
        let mut v: Vec<_> = std::fs::read_dir(out.join("runs"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.join("metrics.json").is_file())
            .map(|p| {
                let config: serde_json::Value =
                    serde_json::from_str(&std::fs::read_to_string(p.join("config.json")).unwrap()).unwrap();
                let name = p.file_name().unwrap().to_string_lossy().into_owned();
                (
                    config["target"].as_str().unwrap().to_string(),
                    name,
                    std::fs::read_to_string(p.join("metrics.json")).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    let (reused, fresh) = (dir.path().join("reused"), dir.path().join("fresh"));
    write(less_core::sim::MOVING_EDITION);
    sweep(&reused);
    let old = runs(&reused);
    assert_eq!(old.iter().map(|r| r.0.as_str()).collect::<Vec<_>>(), ["pretrain", "train"], "{old:?}");

    write(less_core::sim::SIM_VERSION);
    let err = sweep(&reused);
    assert!(err.contains("pre-training: took the weights of run"), "{err}");
    assert!(err.contains("scored the weights of run"), "{err}");
    assert!(!err.contains("contrastive pre-training:") && !err.contains("training `"), "nothing trains: {err}");
    let new: Vec<_> = runs(&reused).into_iter().filter(|r| !old.contains(r)).collect();
    assert_eq!(new.len(), 2, "{new:?}");
    for (target, key, metrics) in &new {
        let from: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(reused.join("runs").join(key).join("weights.json")).unwrap())
                .unwrap();
        let earlier = old.iter().find(|r| r.1 == from["run"].as_str().unwrap()).unwrap();
        assert_eq!(&earlier.0, target);
        if target == "pretrain" {
            assert_eq!(&earlier.2, metrics, "a pre-training's metrics are all on training data");
        }
    }

    // From scratch on edition 7 into an empty folder: the same runs and metrics, bit for bit.
    sweep(&fresh);
    assert_eq!(runs(&fresh), new);
}

/// The active selection is kept on disk per sequence: the from-scratch row in a second process takes the
/// first process's selection instead of selecting again, and trains exactly as it does on a selection made
/// in its own process; a selection file that does not fit its sequence is an error naming the file.
#[test]
fn an_active_selection_is_kept_on_disk_and_taken_by_another_process() {
    let dir = tempfile::tempdir().unwrap();
    copy_bases(&dir.path().join("_base_"));
    let row = |name: &str, fine_tune: bool| -> std::path::PathBuf {
        let file = dir.path().join(format!("{}.toml", name.replace([' ', ','], "-")));
        std::fs::write(&file, active_experiment(None, name, fine_tune)).unwrap();
        file
    };
    let (active, scratch) = (row("active labeling", true), row("active labeling, from scratch", false));
    let cache = dir.path().join("cache");
    let sweep = |file: &std::path::Path, out: &std::path::Path| {
        let args = ["sweep", file.to_str().unwrap(), "--profile", "quick", "--out", out.to_str().unwrap()];
        xtask().args(args).args(["--cache", cache.to_str().unwrap()]).output().unwrap()
    };
    // The selection folder: the run folder holding selection files, and its files with their contents.
    let selection = |out: &std::path::Path| -> (std::path::PathBuf, Vec<(String, Vec<u8>)>) {
        let dirs: Vec<std::path::PathBuf> = std::fs::read_dir(out.join("runs"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                std::fs::read_dir(p)
                    .unwrap()
                    .any(|f| f.unwrap().file_name().to_string_lossy().starts_with("selection-"))
            })
            .collect();
        assert_eq!(dirs.len(), 1, "{dirs:?}");
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dirs[0])
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("selection-"))
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
            .collect();
        files.sort();
        (dirs[0].clone(), files)
    };
    let scratch_metrics = |out: &std::path::Path| -> String {
        let d = std::fs::read_dir(out.join("runs"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| std::fs::read_to_string(p.join("config.json")).is_ok_and(|c| c.contains("\"fine_tune\": false")))
            .unwrap();
        std::fs::read_to_string(d.join("metrics.json")).unwrap()
    };
    let ok = |o: std::process::Output| assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (shared, alone) = (dir.path().join("shared"), dir.path().join("alone"));
    ok(sweep(&active, &shared));
    let (sel_dir, made) = selection(&shared);
    assert!(!made.is_empty());
    let stamps: Vec<_> =
        made.iter().map(|(f, _)| std::fs::metadata(sel_dir.join(f)).unwrap().modified().unwrap()).collect();
    ok(sweep(&scratch, &shared));
    // The second process read the files and wrote none.
    let again: Vec<_> =
        made.iter().map(|(f, _)| std::fs::metadata(sel_dir.join(f)).unwrap().modified().unwrap()).collect();
    assert_eq!(stamps, again);
    // Alone, the from-scratch row selects for itself: the same selection, the same numbers.
    ok(sweep(&scratch, &alone));
    let (alone_dir, alone_made) = selection(&alone);
    assert_eq!(alone_made, made);
    assert_eq!(scratch_metrics(&alone), scratch_metrics(&shared));
    // A selection file of another length is refused, by name.
    let (name, _) = &made[0];
    std::fs::write(alone_dir.join(name), "[]").unwrap();
    for e in std::fs::read_dir(alone.join("runs")).unwrap() {
        let p = e.unwrap().path();
        if p != alone_dir {
            std::fs::remove_dir_all(p).unwrap();
        }
    }
    std::fs::remove_dir_all(alone.join("tasks")).unwrap();
    let o = sweep(&scratch, &alone);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains(name.as_str()) && err.contains("sub-sequences selected"), "{err}");
}

/// Rows trained from a person's click log (`labels = { clicks = "FOLDER" }`) go through the simulated
/// campaign's path: with a log that records the simulated annotator's choices, every LESS row of Table 4
/// (teacher and distillation included) scores exactly as the row trained on the simulated clicks, under its
/// own run key.
#[test]
fn rows_on_a_click_log_of_the_simulated_choices_score_as_the_simulated_rows() {
    use indicatif::ProgressBar;
    use less_core::campaign::run_less;
    use less_core::dataset::clicks::{ClickLog, ClickRecord};
    use less_core::dataset::{Dataset, DatasetError};
    use less_core::experiment::{Experiment, LabelSource};
    use less_core::sim::{self, Flavour, RunProfile, SimConfig};
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../ablations/table4.toml")).unwrap();
    let short = quick_steps(&shipped, 1).replace("\"steps.quick\" = 5", "\"steps.quick\" = 1");
    std::fs::create_dir_all(dir.path().join("ablations")).unwrap();
    copy_bases(&dir.path().join("experiments/_base_"));
    let simulated = dir.path().join("ablations/table4.toml");
    std::fs::write(&simulated, &short).unwrap();
    let human = dir.path().join("ablations/table4-human.toml");
    let by_hand = short.replace("labels = \"less\"", "labels = { clicks = \"annotator\" }");
    assert_eq!(by_hand.matches("clicks = \"annotator\"").count(), 7, "every LESS row reads the log");
    std::fs::write(&human, by_hand).unwrap();

    // The log: the simulated annotator's clicks on the quick training data under the LESS rows' campaign.
    let cache = dir.path().join("cache");
    let root =
        sim::ensure_dataset(&SimConfig::preset(Flavour::Kitti, RunProfile::Quick), &cache, &ProgressBar::hidden())
            .unwrap();
    let ds = Dataset::open(&root).unwrap();
    let exp = Experiment::load(&simulated).unwrap();
    let base = exp.datasets[0].campaign.clone().unwrap();
    let campaigns: Vec<_> = exp
        .rows
        .iter()
        .filter(|r| r.labels == LabelSource::Less)
        .map(|r| exp.row_campaign(&simulated, r, &base).unwrap())
        .collect();
    assert!(campaigns.windows(2).all(|w| w[0] == w[1]), "one campaign for every LESS row");
    let mut log = ClickLog::open(&dir.path().join("ablations/annotator")).unwrap().log;
    for id in &ds.info.train {
        let seq = ds.sequence(id).unwrap();
        let mut j = 0;
        run_less::<DatasetError>(&seq, ds.info.label_space, &campaigns[0], &ProgressBar::hidden(), |a| {
            for (&p, &class) in a.clicks.point.iter().zip(&a.clicks.class) {
                let p = p as usize;
                let (scan, point) = (a.cloud.scan_ids[a.cloud.scan[p] as usize], a.cloud.index[p]);
                log.append(&ClickRecord {
                    sequence: id.clone(),
                    subsequence: j,
                    scan,
                    point,
                    class,
                    time_ms: 0,
                    component: None,
                    undo: false,
                })
                .unwrap();
            }
            j += 1;
            Ok(())
        })
        .unwrap();
    }

    let run = |file: &std::path::Path, out: &str| {
        let out = dir.path().join(out);
        let args = [
            "reproduce",
            file.to_str().unwrap(),
            "--profile",
            "quick",
            "--no-pdf",
            "--out",
            out.to_str().unwrap(),
            "--cache",
            cache.to_str().unwrap(),
        ];
        let o = xtask().args(args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (Report::read_json(&out.join("table4.json")).unwrap(), out, String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let ((a, out_a, _), (b, out_b, err)) = (run(&simulated, "simulated"), run(&human, "human"));
    assert!(err.contains("labelling (a person's clicks)"), "the LESS rows read the log: {err}");
    let scores = |out: &std::path::Path, key: &str| -> serde_json::Value {
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("runs").join(key).join("metrics.json")).unwrap()).unwrap();
        m["scores"].clone()
    };
    let mut compared = 0;
    for row in exp.rows.iter().filter(|r| r.labels == LabelSource::Less) {
        let (ka, kb) = (&a.meta[&format!("runs: {}", row.name)], &b.meta[&format!("runs: {}", row.name)]);
        assert_ne!(ka, kb, "row `{}`: the log's digest keys its runs", row.name);
        assert_eq!(scores(&out_a, ka), scores(&out_b, kb), "row `{}`", row.name);
        compared += 1;
    }
    assert_eq!(compared, 7);
}

/// `reproduce clicks --clicks-log`: a person's log trained by annotation time. With a log of the simulated
/// annotator's clicks, two seconds apart, the row on the whole log's time scores exactly as the full LESS row
/// (same clicks, same components), the shorter rows train on fewer clicks, and the report plots mIoU against
/// annotator minutes and says what the log cost.
#[test]
fn the_clicks_curve_trains_a_persons_log_by_annotation_time() {
    use indicatif::ProgressBar;
    use less_core::campaign::run_less;
    use less_core::dataset::clicks::{write_campaign, ClickLog, ClickRecord};
    use less_core::dataset::{Dataset, DatasetError};
    use less_core::experiment::{Experiment, LabelSource};
    use less_core::sim::{self, Flavour, RunProfile, SimConfig};
    let dir = tempfile::tempdir().unwrap();
    copy_bases(&dir.path().join("_base_"));
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/clicks.toml")).unwrap();
    // The shipped file's settings with its full LESS row and its full random-points row, no claims.
    let head = &shipped[..shipped.find("[[rows]]").unwrap()];
    let rows = r#"[[rows]]
name = "LESS, all its clicks"
labels = "less"
set = { "train.terms.weak" = true, "train.terms.propagated" = true, "train.terms.proto" = true }

[[rows]]
name = "random points, all"
labels = "random-points"
"#;
    let file = dir.path().join("clicks.toml");
    std::fs::write(&file, quick_steps(&format!("{head}{rows}"), 1)).unwrap();

    let cache = dir.path().join("cache");
    let root =
        sim::ensure_dataset(&SimConfig::preset(Flavour::Kitti, RunProfile::Quick), &cache, &ProgressBar::hidden())
            .unwrap();
    let ds = Dataset::open(&root).unwrap();
    let exp = Experiment::load(&file).unwrap();
    let less = exp.rows.iter().find(|r| r.labels == LabelSource::Less).unwrap();
    let campaign = exp.row_campaign(&file, less, exp.datasets[0].campaign.as_ref().unwrap()).unwrap();
    let labels = dir.path().join("annotator");
    write_campaign(&labels, &campaign).unwrap();
    let mut log = ClickLog::open(&labels).unwrap().log;
    let mut n = 0u64;
    for id in &ds.info.train {
        let seq = ds.sequence(id).unwrap();
        let mut j = 0;
        run_less::<DatasetError>(&seq, ds.info.label_space, &campaign, &ProgressBar::hidden(), |a| {
            let comps = a.components.as_ref().unwrap();
            for (&p, &class) in a.clicks.point.iter().zip(&a.clicks.class) {
                let p = p as usize;
                let (scan, point) = (a.cloud.scan_ids[a.cloud.scan[p] as usize], a.cloud.index[p]);
                n += 1;
                let component = Some(comps.id[p]).filter(|&c| c != less_core::presegment::IGNORED);
                log.append(&ClickRecord {
                    sequence: id.clone(),
                    subsequence: j,
                    scan,
                    point,
                    class,
                    time_ms: 2000 * n,
                    component,
                    undo: false,
                })
                .unwrap();
            }
            j += 1;
            Ok(())
        })
        .unwrap();
    }
    assert!(n >= 8, "enough clicks to cut in quarters: {n}");

    // `reproduce` of the file on the quick profile into `out`, with `log` as the person's labels.
    let reproduce = |out: &std::path::Path, log: &std::path::Path| {
        let (file, out, cache, log) =
            (file.to_str().unwrap(), out.to_str().unwrap(), cache.to_str().unwrap(), log.to_str().unwrap());
        xtask()
            .args([
                "reproduce",
                file,
                "--profile",
                "quick",
                "--no-pdf",
                "--out",
                out,
                "--cache",
                cache,
                "--clicks-log",
                log,
            ])
            .output()
            .unwrap()
    };
    let out = dir.path().join("out");
    let o = reproduce(&out, &labels);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = Report::read_json(&out.join("clicks.json")).unwrap();
    let table = &report.tables[0];
    let col = |name: &str| match &table
        .columns
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no column {name}"))
        .values
    {
        Values::F64(v) => v.clone(),
        Values::Str(_) => panic!("{name} is text"),
    };
    let names = match &table.columns[0].values {
        Values::Str(v) => v.clone(),
        Values::F64(_) => panic!("the row names are text"),
    };
    assert_eq!(names.len(), 6, "{names:?}");
    let (minutes, clicks, miou) = (col("annotator minutes"), col("clicks"), col("mIoU %"));
    let total = (2 * n) as f64 / 60.0;
    assert_eq!(&minutes[..2], &[None, None]);
    let cut: Vec<f64> = minutes[2..].iter().map(|m| m.unwrap()).collect();
    assert!(cut.windows(2).all(|w| w[0] < w[1]) && (cut[3] - total).abs() < 1.0 / 60.0, "{cut:?} of {total}");
    let person: Vec<f64> = clicks[2..].iter().map(|c| c.unwrap()).collect();
    assert!(person.windows(2).all(|w| w[0] <= w[1]) && person[0] < person[3], "fewer clicks in less time: {person:?}");
    assert_eq!(clicks[5], clicks[0], "the whole log is LESS's clicks");
    assert_eq!(miou[5], miou[0], "and trains as the full LESS row");
    assert!(out.join("figures/clicks-minutes.png").is_file());
    let notes = report.notes.join("\n");
    assert!(
        notes.contains(&format!("{n} records ({n} clicks standing")) && notes.contains("a median 2.0 s per click"),
        "{notes}"
    );

    // The same log said to be made on other components (another fused-scan count): refused, naming the file.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::copy(labels.join("clicks.jsonl"), other.join("clicks.jsonl")).unwrap();
    let moved = less_core::campaign::CampaignConfig { fused_scans: campaign.fused_scans + 1, ..campaign.clone() };
    write_campaign(&other, &moved).unwrap();
    let o = reproduce(&dir.path().join("out2"), &other);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("campaign.json") && err.contains("other components"), "{err}");
}

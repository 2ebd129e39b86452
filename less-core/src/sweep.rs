//! Sweeps over an experiment file (the harness side of the paper's ablations): a grid of overrides of the
//! file's `[learning]` (`--set key=a,b,c`, one axis per key, their cartesian product), each point repeated
//! over seeds. The unit of work is a task, one (point, seed) with every row of the file, because rows depend
//! on rows above them (a distillation row on its student and teacher). Tasks are numbered in a fixed order
//! (points in grid order, first axis slowest, then seeds), so a shard `i/N` is the same set of tasks on
//! every machine, and shards `1/N..N/N` cover the grid exactly once.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

/// One axis of the grid: a dotted key of `[learning]` and its values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    pub key: String,
    pub values: Vec<toml::Value>,
}

/// `key=a,b,c`: the values are TOML (`1e-3`, `true`, `"text"`; a bare word is taken as a string).
pub fn parse_axis(arg: &str) -> Result<Axis, String> {
    let (key, values) = arg.split_once('=').ok_or_else(|| format!("`{arg}`: expected key=value[,value...]"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|p| p.is_empty()) {
        return Err(format!("`{arg}`: `{key}` is not a dotted key"));
    }
    let values = values
        .split(',')
        .map(|v| {
            let v = v.trim();
            if v.is_empty() {
                return Err(format!("`{arg}`: an empty value"));
            }
            // Parse as the right-hand side of a TOML assignment; fall back to a plain string.
            Ok(toml::from_str::<toml::Table>(&format!("v = {v}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(v.to_string())))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Axis { key: key.to_string(), values })
}

/// The points of the grid, first axis slowest: each a list of (key, value) overrides. No axes: one point
/// with no overrides (a sweep over seeds only).
pub fn points(axes: &[Axis]) -> Vec<Vec<(String, toml::Value)>> {
    let mut out: Vec<Vec<(String, toml::Value)>> = vec![Vec::new()];
    for axis in axes {
        out = out
            .into_iter()
            .flat_map(|p| {
                axis.values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push((axis.key.clone(), v.clone()));
                    q
                })
            })
            .collect();
    }
    out
}

/// One unit of work: a grid point (index into [`points`]) and a seed offset (0..seeds).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Task {
    pub point: usize,
    pub seed: u64,
}

/// Every task of a grid of `n_points` points and `seeds` seeds, in task order.
pub fn tasks(n_points: usize, seeds: u64) -> Vec<Task> {
    (0..n_points).flat_map(|point| (0..seeds).map(move |seed| Task { point, seed })).collect()
}

/// Shard `index` of `count` (1-based, as Slurm's array ids): the tasks whose number is `index - 1` modulo
/// `count`, so shard sizes differ by at most one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    pub fn parse(s: &str) -> Result<Shard, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("shard `{s}`: expected i/N, e.g. 2/8"))?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| format!("shard `{s}`: `{i}` is not a number"))?,
            n.trim().parse().map_err(|_| format!("shard `{s}`: `{n}` is not a number"))?,
        );
        if count == 0 || index == 0 || index > count {
            return Err(format!("shard `{s}`: needs 1 <= i <= N"));
        }
        Ok(Shard { index, count })
    }

    pub fn select(&self, tasks: &[Task]) -> Vec<Task> {
        tasks.iter().enumerate().filter(|(k, _)| k % self.count == self.index - 1).map(|(_, t)| *t).collect()
    }

    /// The sub-shard `job` of `jobs` of this shard (parallel jobs on one machine split a shard further).
    pub fn split(&self, job: usize, jobs: usize) -> Shard {
        Shard { index: self.index + (job - 1) * self.count, count: self.count * jobs }
    }
}

/// Single-quote a word for bash.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// A Slurm job-array script whose task `i` (of `tasks`) runs `command` (the sweep command, quoted words)
/// with `--shard i/tasks` from `workdir`. Each task's output goes to `log_dir/JOB_TASK.out`; a relative
/// `log_dir` (like the command's relative paths) is taken from `workdir`.
pub fn slurm_script(command: &[String], workdir: &str, tasks: usize, log_dir: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "#!/usr/bin/env bash");
    let _ = writeln!(s, "# A Slurm job array over the shards of a less sweep; submit with `sbatch sweep.slurm.sh`.");
    let _ = writeln!(
        s,
        "# Every task runs one shard; finished runs are never recomputed, so a failed task can simply be resubmitted,"
    );
    let _ = writeln!(s, "# and the sweep folder merges whatever shards have finished.");
    let _ = writeln!(s, "#SBATCH --job-name=less-sweep");
    let _ = writeln!(s, "#SBATCH --array=1-{tasks}");
    // Slurm opens the output file before the script runs, relative to the job's working directory, which
    // is otherwise wherever sbatch was called: without --chdir a relative log folder is missing there and
    // the task fails before it starts. sbatch reads these values with shell quoting; `%` is its pattern
    // character, `%%` a literal one.
    let _ = writeln!(s, "#SBATCH --chdir={}", shell_quote(workdir));
    let _ = writeln!(s, "#SBATCH --output={}", shell_quote(&format!("{}/%A_%a.out", log_dir.replace('%', "%%"))));
    let _ = writeln!(s, "set -euo pipefail");
    // Also when the script is run by plain bash, outside Slurm.
    let _ = writeln!(s, "cd {}", shell_quote(workdir));
    let _ = writeln!(s, "mkdir -p {}", shell_quote(log_dir));
    let words: Vec<String> = command.iter().map(|w| shell_quote(w)).collect();
    let _ = writeln!(s, "{} --shard \"${{SLURM_ARRAY_TASK_ID}}/{tasks}\"", words.join(" "));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_parse_toml_values() {
        let a = parse_axis("train.lr=1e-3, 1e-4").unwrap();
        assert_eq!(a.key, "train.lr");
        assert_eq!(a.values, vec![toml::Value::Float(1e-3), toml::Value::Float(1e-4)]);
        let b = parse_axis("train.terms.proto=true,false").unwrap();
        assert_eq!(b.values, vec![toml::Value::Boolean(true), toml::Value::Boolean(false)]);
        let c = parse_axis("steps.default=100,200").unwrap();
        assert_eq!(c.values, vec![toml::Value::Integer(100), toml::Value::Integer(200)]);
        assert_eq!(parse_axis("budget=less-clicks").unwrap().values, vec![toml::Value::String("less-clicks".into())]);
        assert!(parse_axis("train.lr").unwrap_err().contains("key=value"));
        assert!(parse_axis("train..lr=1").unwrap_err().contains("dotted"));
        assert!(parse_axis("train.lr=1,").unwrap_err().contains("empty"));
    }

    #[test]
    fn the_grid_is_the_cartesian_product_first_axis_slowest() {
        let axes = vec![parse_axis("a=1,2").unwrap(), parse_axis("b=x,y,z").unwrap()];
        let p = points(&axes);
        assert_eq!(p.len(), 6);
        let flat: Vec<String> =
            p.iter().map(|q| q.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(" ")).collect();
        assert_eq!(flat[0], "a=1 b=\"x\"");
        assert_eq!(flat[2], "a=1 b=\"z\"");
        assert_eq!(flat[3], "a=2 b=\"x\"");
        assert_eq!(points(&[]), vec![Vec::<(String, toml::Value)>::new()]);
    }

    #[test]
    fn shards_cover_the_grid_exactly_once() {
        let all = tasks(7, 3);
        assert_eq!(all.len(), 21);
        for n in [1, 2, 3, 5, 21, 30] {
            let mut seen: Vec<Task> = Vec::new();
            for i in 1..=n {
                let s = Shard::parse(&format!("{i}/{n}")).unwrap().select(&all);
                assert!(s.len() <= all.len().div_ceil(n) && s.len() >= all.len() / n, "balanced");
                seen.extend(s);
            }
            seen.sort();
            let mut want = all.clone();
            want.sort();
            assert_eq!(seen, want, "{n} shards");
        }
        // Sub-shards of a shard (parallel jobs) cover that shard exactly once.
        let shard = Shard::parse("2/3").unwrap();
        let mut seen: Vec<Task> = (1..=4).flat_map(|j| shard.split(j, 4).select(&all)).collect();
        seen.sort();
        let mut want = shard.select(&all);
        want.sort();
        assert_eq!(seen, want);
        for bad in ["0/3", "4/3", "1/0", "a/3", "3"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_slurm_script_is_valid_bash_and_runs_the_shards() {
        let cmd: Vec<String> =
            ["cargo", "xtask", "sweep", "ablations/table4.toml", "--set", "train.lr=1e-3,1e-4", "--out", "my sweeps/x"]
                .iter()
                .map(|s| s.to_string())
                .collect();
        let s = slurm_script(&cmd, "/work/less", 6, "my sweeps/x/logs");
        assert!(s.contains("#SBATCH --array=1-6"));
        assert!(s.contains("#SBATCH --chdir=/work/less\n"), "{s}");
        assert!(s.contains("#SBATCH --output='my sweeps/x/logs/%A_%a.out'\n"), "{s}");
        assert!(slurm_script(&cmd, "/w", 2, "/a/50%/logs").contains("#SBATCH --output=/a/50%%/logs/%A_%a.out\n"));
        assert!(s.contains("cargo xtask sweep ablations/table4.toml --set train.lr=1e-3,1e-4 --out 'my sweeps/x' --shard \"${SLURM_ARRAY_TASK_ID}/6\""), "{s}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sweep.slurm.sh");
        std::fs::write(&path, &s).unwrap();
        let out = std::process::Command::new("bash").arg("-n").arg(&path).output().unwrap();
        assert!(out.status.success(), "bash -n: {}", String::from_utf8_lossy(&out.stderr));
        // Run with a stub `cargo` on the PATH: the task's shard reaches the command.
        let bin = dir.path().join("bin");
        std::fs::create_dir(&bin).unwrap();
        std::fs::write(bin.join("cargo"), "#!/usr/bin/env bash\necho \"$@\" > \"$RECORD\"\n").unwrap();
        std::process::Command::new("chmod").arg("+x").arg(bin.join("cargo")).status().unwrap();
        let script = slurm_script(&cmd, dir.path().to_str().unwrap(), 6, dir.path().join("logs").to_str().unwrap());
        std::fs::write(&path, &script).unwrap();
        let record = dir.path().join("record");
        let st = std::process::Command::new("bash")
            .arg(&path)
            .env("PATH", format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default()))
            .env("SLURM_ARRAY_TASK_ID", "4")
            .env("RECORD", &record)
            .status()
            .unwrap();
        assert!(st.success());
        let got = std::fs::read_to_string(&record).unwrap();
        assert_eq!(
            got.trim(),
            "xtask sweep ablations/table4.toml --set train.lr=1e-3,1e-4 --out my sweeps/x --shard 4/6"
        );
    }
}

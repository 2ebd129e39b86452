//! A sweep run for real by Slurm: a single-node cluster (munged, slurmctld, slurmd, all state in a
//! temporary folder; `tests/slurm/cluster.sh`) runs the job array that `cargo xtask sweep --emit slurm`
//! writes, every task of the grid is recorded by one of the array's shards, and `--aggregate` merges them.
//! Ignored by default: it needs root and Debian's Slurm (`bash .ci/slurm-setup.sh`); run it with
//! `cargo test -p xtask --test slurm -- --ignored --nocapture`.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Two rows of Fig. 2's pilot study with its `[learning]`, cut to a few small steps: the test is about the
/// job array reaching every task, not about the numbers.
const EXPERIMENT: &str = r#"
target = "slurm-test"
title = "t"
paper_ref = "none"
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti" }
[learning]
budget = { share = 0.001 }
steps = { quick = 4, default = 4, full = 4 }
train = { batch = 1, lr = 1e-3, lr_final = 1e-4, decay_at = 0.7, max_points = 8000, seed = 0, checkpoint_every = 100 }
[[rows]]
name = "100% labels"
labels = "dense"
[[rows]]
name = "0.1% random points"
labels = "random-points"
"#;

const TOOLS: [&str; 8] = ["munged", "slurmctld", "slurmd", "sbatch", "squeue", "scontrol", "sinfo", "scancel"];

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// `name` on the PATH or in the sbin folders (where Debian puts the daemons, often off a user's PATH).
fn find_tool(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/sbin", "/usr/local/sbin"].map(PathBuf::from))
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// The running daemons of the cluster under `dir`; dropping it stops them, on success and on a failed assert.
struct Cluster {
    dir: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        std::fs::create_dir_all(dir).unwrap();
        let cluster = Cluster { dir: dir.to_path_buf() };
        let (ctld, slurmd) = free_ports();
        let o = cluster.script("start", &[&ctld.to_string(), &slurmd.to_string()]);
        assert!(
            o.status.success(),
            "starting the cluster failed:\n{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        cluster
    }

    fn script(&self, what: &str, extra: &[&str]) -> Output {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/slurm/cluster.sh");
        Command::new("bash").arg(script).arg(what).arg(&self.dir).args(extra).output().unwrap()
    }

    fn conf(&self) -> PathBuf {
        self.dir.join("slurm.conf")
    }

    /// A Slurm client command on this cluster.
    fn client(&self, tool: &str) -> Command {
        let mut c = Command::new(find_tool(tool).unwrap());
        c.env("SLURM_CONF", self.conf());
        c
    }

    /// The last lines of every daemon log, for a failure message.
    fn logs(&self) -> String {
        tails(&self.dir.join("log"))
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let o = self.script("stop", &[]);
        if !o.status.success() {
            eprintln!("stopping the cluster failed: {}", String::from_utf8_lossy(&o.stderr));
        }
    }
}

/// Two ports free right now, for slurmctld and slurmd, so a Slurm already on the machine is not in the way.
fn free_ports() -> (u16, u16) {
    let a = TcpListener::bind("127.0.0.1:0").unwrap();
    let b = TcpListener::bind("127.0.0.1:0").unwrap();
    (a.local_addr().unwrap().port(), b.local_addr().unwrap().port())
}

/// The last 40 lines of every file in `dir`.
fn tails(dir: &Path) -> String {
    let mut s = String::new();
    let Ok(rd) = std::fs::read_dir(dir) else { return format!("({} is missing)\n", dir.display()) };
    let mut files: Vec<PathBuf> = rd.map(|e| e.unwrap().path()).collect();
    files.sort();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        s += &format!("==> {} <==\n{}\n", f.display(), lines[lines.len().saturating_sub(40)..].join("\n"));
    }
    s
}

/// `(array task id, state, exit code)` of every task of array job `job` that slurmctld lists, or None while
/// the array is still one pending record (`ArrayTaskId=1-2`).
fn array_states(cluster: &Cluster, job: &str) -> Option<Vec<(String, String, String)>> {
    let o = cluster.client("scontrol").args(["-o", "show", "job", job]).output().unwrap();
    assert!(o.status.success(), "scontrol show job {job}: {}", String::from_utf8_lossy(&o.stderr));
    let mut tasks = Vec::new();
    for line in String::from_utf8_lossy(&o.stdout).lines() {
        let field = |k: &str| line.split_whitespace().find_map(|w| w.strip_prefix(k)).unwrap_or("").to_string();
        let id = field("ArrayTaskId=");
        if !id.chars().all(|c| c.is_ascii_digit()) {
            return None;
        }
        tasks.push((id, field("JobState="), field("ExitCode=")));
    }
    Some(tasks)
}

/// Strip what cargo sets for a test's process from `c`'s environment. A build script reads one of these
/// (ring, `CARGO_MANIFEST_DIR`), so a cargo started with them sees changed inputs and rebuilds half the
/// dependency tree, and the next plain `cargo` rebuilds it back: the build here and the jobs' `cargo xtask`
/// must see the environment a shell has.
fn plain_env(c: &mut Command) -> &mut Command {
    const SET: [&str; 7] = [
        "CARGO_MANIFEST_DIR",
        "CARGO_MANIFEST_PATH",
        "CARGO_CRATE_NAME",
        "CARGO_BIN_NAME",
        "CARGO_PRIMARY_PACKAGE",
        "CARGO_TARGET_TMPDIR",
        "OUT_DIR",
    ];
    for (k, _) in std::env::vars_os() {
        let k = k.to_string_lossy().into_owned();
        if SET.contains(&k.as_str()) || k.starts_with("CARGO_PKG_") || k.starts_with("CARGO_BIN_EXE_") {
            c.env_remove(k);
        }
    }
    c
}

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask")).args(args).output().unwrap()
}

#[test]
#[ignore = "needs root and Slurm: bash .ci/slurm-setup.sh"]
fn a_slurm_job_array_runs_every_task_of_a_sweep() {
    let missing: Vec<&str> = TOOLS.into_iter().filter(|t| find_tool(t).is_none()).collect();
    assert!(missing.is_empty(), "{} not installed: run `bash .ci/slurm-setup.sh` (as root) first", missing.join(", "));
    let start = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("exp.toml");
    std::fs::write(&file, EXPERIMENT).unwrap();
    let out = tmp.path().join("sweep");
    let (file_s, out_s) = (file.to_str().unwrap(), out.to_str().unwrap());
    let sweep = ["sweep", file_s, "--set", "train.lr=1e-3,3e-4", "--seeds", "2", "--profile", "quick", "--out", out_s];

    // Each array task runs `cargo xtask`, which builds the runner first: build it once here, with the same
    // cargo the jobs find on the PATH, so the tasks start at once instead of queueing on cargo's build lock.
    let st = plain_env(&mut Command::new("cargo"))
        .args(["build", "--quiet", "-p", "xtask"])
        .current_dir(workspace())
        .status()
        .unwrap();
    assert!(st.success(), "cargo build -p xtask failed");

    let o = xtask(&[&sweep[..], &["--emit", "slurm", "--array", "2"]].concat());
    assert!(o.status.success(), "--emit slurm: {}", String::from_utf8_lossy(&o.stderr));
    let script = out.join("sweep.slurm.sh");
    assert!(std::fs::read_to_string(&script).unwrap().contains("#SBATCH --array=1-2"));

    let cluster = Cluster::start(&tmp.path().join("cluster"));
    eprintln!("slurm: cluster up after {:.1} s", start.elapsed().as_secs_f64());
    // Submitted from a folder that is neither the workspace nor the sweep's: the script must not depend on
    // where sbatch runs.
    // sbatch hands its environment to the jobs.
    let o = plain_env(&mut cluster.client("sbatch"))
        .arg("--parsable")
        .arg(&script)
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "sbatch: {}\n{}", String::from_utf8_lossy(&o.stderr), cluster.logs());
    let job = String::from_utf8_lossy(&o.stdout).trim().split(';').next().unwrap().to_string();

    // Without accounting, slurmctld's own job table says how each array task ended (it keeps finished jobs
    // for MinJobAge, 300 s by default, far longer than this poll takes to notice).
    let done = [
        "COMPLETED",
        "FAILED",
        "CANCELLED",
        "TIMEOUT",
        "NODE_FAIL",
        "OUT_OF_MEMORY",
        "BOOT_FAIL",
        "DEADLINE",
        "PREEMPTED",
    ];
    let deadline = Instant::now() + Duration::from_secs(1200);
    let tasks = loop {
        if let Some(t) = array_states(&cluster, &job) {
            if t.len() == 2 && t.iter().all(|(_, s, _)| done.contains(&s.as_str())) {
                break t;
            }
        }
        assert!(
            Instant::now() < deadline,
            "job {job} not done after 20 min\n{}{}",
            tails(&out.join("logs")),
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    eprintln!("slurm: job array finished after {:.1} s: {tasks:?}", start.elapsed().as_secs_f64());
    assert!(
        tasks.iter().all(|(_, s, e)| s == "COMPLETED" && e == "0:0"),
        "array tasks {tasks:?}\n{}{}",
        tails(&out.join("logs")),
        cluster.logs()
    );
    // One log per array task, where the script says.
    let logs: Vec<_> = std::fs::read_dir(out.join("logs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "out"))
        .collect();
    assert_eq!(logs.len(), 2, "{logs:?}");

    // 2 points x 2 seeds, each recorded once by one of the two shards.
    let records: Vec<_> = std::fs::read_dir(out.join("tasks"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    assert_eq!(records.len(), 4, "{records:?}\n{}", tails(&out.join("logs")));
    let o = xtask(&[&sweep[..], &["--aggregate"]].concat());
    assert!(o.status.success(), "--aggregate: {}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("sweep.md")).unwrap();
    assert!(
        md.contains("4 of 4 tasks finished") && md.contains("train.lr=0.001") && md.contains("train.lr=0.0003"),
        "{md}"
    );
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    assert!(csv.contains("0.1% random points"), "{csv}");
    drop(cluster);
    eprintln!("slurm: done after {:.1} s", start.elapsed().as_secs_f64());
}

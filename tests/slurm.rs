//! `srsv sweep slurm` on a real Slurm (scripts/slurm-test.sh starts a single-node one and runs
//! these with SRSV_SLURM_TEST set): a sweep submitted as a job array runs, records its points in
//! the index and writes its report from the dependent job; a task stopped with SIGTERM mid-run
//! ends interrupted and a resubmission sends only the points that are not done, and finishes
//! it to the numbers of an uninterrupted run; a sweep folder with a hostile path runs as
//! written; a dry run writes the scripts only.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{metrics_without_time, scratch, srsv, stderr, stdout};

const BASE: &str = "[env]\nname = \"dubins\"\nagents = 2\n[train]\nepochs = 2\nenvs = 2\nsteps = 16\neval_every = 1\n[eval]\nepisodes = 2\n";

fn need_slurm() {
    assert!(std::env::var_os("SRSV_SLURM_TEST").is_some(), "run through scripts/slurm-test.sh (needs a Slurm)");
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn sweep(d: &Path, epochs: usize) -> PathBuf {
    write(d, "base.toml", BASE);
    write(
        d,
        "grid.toml",
        &format!(
            "[sweep]\nconfig = \"base.toml\"\n[set]\n\"train.epochs\" = {epochs}\n[[points]]\nlabel = \"srsv\"\n[[points]]\nlabel = \"mat\"\n\"model.value\" = \"mat\"\n[axes]\n\"train.seed\" = [1, 2]\n[eval]\nepisodes = 2\n"
        ),
    )
}

fn index(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("index.json")).unwrap()).unwrap()
}

/// The job ids in `sweep slurm`'s output line.
fn jobs_of(out: &str) -> (String, String) {
    let words: Vec<&str> = out.split_whitespace().collect();
    let after = |a: &str, b: &str| {
        let i =
            words.windows(2).position(|w| w[0] == a && w[1] == b).unwrap_or_else(|| panic!("no `{a} {b}` in {out}"));
        words[i + 2].trim_matches(',').to_string()
    };
    (after("job", "array"), after("report", "job"))
}

fn squeue_has(job: &str) -> bool {
    let o = Command::new("squeue").args(["-h", "-r", "-o", "%i"]).output().unwrap();
    String::from_utf8_lossy(&o.stdout).lines().any(|l| l.trim() == job || l.trim().starts_with(&format!("{job}_")))
}

fn wait_gone(job: &str, secs: u64) {
    let t0 = Instant::now();
    while squeue_has(job) {
        assert!(t0.elapsed() < Duration::from_secs(secs), "job {job} still queued after {secs} s");
        std::thread::sleep(Duration::from_millis(300));
    }
}

fn states(dir: &Path) -> Vec<String> {
    index(dir)["points"].as_array().unwrap().iter().map(|p| p["state"].as_str().unwrap().to_string()).collect()
}

#[test]
#[ignore = "needs a Slurm: scripts/slurm-test.sh"]
fn a_sweep_runs_as_a_job_array_and_reports() {
    need_slurm();
    let d = scratch("slurm_grid");
    let file = sweep(&d, 2);
    let out = d.join("out");
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--array-limit", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (array, report) = jobs_of(&stdout(&o));
    let ids: Vec<String> = index(&out)["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["slurm_job"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(ids, (0..4).map(|t| format!("{array}_{t}")).collect::<Vec<_>>());
    let script = std::fs::read_to_string(out.join("slurm/array-1.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-3%2") && script.contains("#SBATCH --signal=B:TERM@120"), "{script}");
    wait_gone(&array, 300);
    wait_gone(&report, 120);
    assert_eq!(states(&out), ["done"; 4]);
    for t in 0..4 {
        assert!(out.join(format!("slurm/logs/1_{array}_{t}.out")).is_file(), "task {t}'s log");
    }
    let md = std::fs::read_to_string(out.join("report.md")).expect("the report job wrote report.md");
    assert!(md.contains("| agents | srsv | mat |"), "{md}");
    assert!(std::fs::read_to_string(out.join("status.txt")).unwrap().contains("done"));
    // Nothing left to submit.
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(stdout(&o).contains("nothing to submit"), "{}", stdout(&o));
}

#[test]
#[ignore = "needs a Slurm: scripts/slurm-test.sh"]
fn a_sigterm_task_is_finished_by_the_resubmission() {
    need_slurm();
    let d = scratch("slurm_term");
    let file = sweep(&d, 60);
    let out = d.join("out");
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--array-limit", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (array, _) = jobs_of(&stdout(&o));
    // Task 0 (srsv_seed-1) has checkpoints and is still training: stop it like a pre-emption.
    let run = out.join("runs/srsv_seed-1");
    let t0 = Instant::now();
    while !run.join("checkpoints/latest/state.json").is_file() {
        assert!(t0.elapsed() < Duration::from_secs(120), "task 0 never checkpointed");
        std::thread::sleep(Duration::from_millis(100));
    }
    let task = format!("{array}_0");
    // `--batch`: a batch job has no steps, and plain `--signal` signals steps only. (Slurm
    // 22.05's scancel can exit 1 here although the signal is delivered: the effect is checked.)
    let o = Command::new("scancel").args(["--signal=TERM", "--batch", &task]).output().unwrap();
    eprintln!("scancel exit {:?} {}", o.status.code(), String::from_utf8_lossy(&o.stderr));
    wait_gone(&array, 600);
    let st = states(&out);
    assert_eq!(st[0], "interrupted", "{st:?}");
    assert_eq!(&st[1..], ["done"; 3], "{st:?}");
    let log = std::fs::read_to_string(out.join(format!("slurm/logs/1_{task}.out"))).unwrap();
    assert!(log.contains("interrupted"), "{log}");
    // Resubmitting sends only the interrupted point; it resumes and finishes.
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("submitted 1 point(s)"), "{}", stdout(&o));
    let (array2, report2) = jobs_of(&stdout(&o));
    wait_gone(&array2, 600);
    wait_gone(&report2, 120);
    assert_eq!(states(&out), ["done"; 4]);
    // The same numbers as an uninterrupted training of the point's config.
    let direct = d.join("direct");
    let cfg = out.join("configs/srsv_seed-1.toml");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--out", direct.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(metrics_without_time(&direct), metrics_without_time(&run));
}

/// A sweep folder whose path holds a space, `#`, `%`, quotes and `$(...)`: sbatch reads the
/// quoted `#SBATCH --output=` path as written, the task's log lands in that folder, and nothing
/// embedded in the path runs.
#[test]
#[ignore = "needs a Slurm: scripts/slurm-test.sh"]
fn a_sweep_folder_with_a_hostile_path_runs_as_written() {
    need_slurm();
    let d = scratch("slurm_hostile");
    write(&d, "base.toml", BASE);
    let file = write(
        &d,
        "one.toml",
        "[sweep]\nconfig = \"base.toml\"\n[[points]]\nlabel = \"a\"\n[axes]\n\"train.seed\" = [1]\n[eval]\nepisodes = 1\n",
    );
    let out = d.join("s p#1 %x \"q\" $(touch pwned)");
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (array, report) = jobs_of(&stdout(&o));
    wait_gone(&array, 300);
    wait_gone(&report, 120);
    assert_eq!(states(&out), ["done"]);
    assert!(out.join(format!("slurm/logs/1_{array}_0.out")).is_file(), "the task's log is not where the path says");
    assert!(out.join("report.md").is_file());
    assert!(!Path::new("pwned").exists() && !d.join("pwned").exists(), "a command in the path ran");
}

#[test]
#[ignore = "needs a Slurm: scripts/slurm-test.sh"]
fn a_dry_run_writes_the_scripts_only() {
    need_slurm();
    let d = scratch("slurm_dry");
    let file = sweep(&d, 2);
    let out = d.join("out");
    let o = srsv(&[
        "sweep",
        "slurm",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--dry-run",
        "--partition",
        "debug",
        "--time",
        "0:10:00",
        "--cpus-per-task",
        "2",
        "--mem",
        "1G",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("dry run"), "{}", stdout(&o));
    let script = std::fs::read_to_string(out.join("slurm/array-1.sbatch")).unwrap();
    for line in ["--partition=debug", "--time=0:10:00", "--mem=1G", "--cpus-per-task=2", "--threads 2"] {
        assert!(script.contains(line), "{line} not in {script}");
    }
    assert!(out.join("slurm/report-1.sbatch").is_file());
    assert!(index(&out)["points"].as_array().unwrap().iter().all(|p| p["slurm_job"].is_null()));
    assert_eq!(states(&out), ["pending"; 4]);
}

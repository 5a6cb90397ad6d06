//! Runs a sweep's points on this machine, K at a time, each as a child `srsv train` (new or
//! `--resume`) followed by a child `srsv eval` of its `best` checkpoint.
//!
//! Children run in their own process groups with `train.threads` = cores / K, their output in
//! the point's log. Their exit codes set the point's state: 0 then done; 130/143 (SIGINT,
//! SIGTERM) or a kill interrupted; 3 diverged (left alone by a rerun unless it retries
//! diverged points); anything else failed, with the error line of the log. On a signal the runner sends SIGTERM to every child (each checkpoints its epoch
//! boundary and exits), waits for them, writes the index and returns the signal. Running the
//! same sweep again skips done points and resumes the others from their `latest` checkpoints.
//! A runner killed outright takes its children with it ([`stop_with_the_runner`]).

use std::collections::VecDeque;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

use indicatif::ProgressBar;

use crate::sweep::{FINAL_EVAL_FILE, Index, PointState, Sweep, SweepDir, run_progress};
use srsv_train::error::{Error, Result};
use srsv_train::run_dir::{CONFIG_FILE, create_exclusive, write_atomic};

/// Set in the environment of the runner's children.
pub const CHILD_ENV: &str = "SRSV_SWEEP_CHILD";

/// In a child of a sweep runner: asks the kernel for a SIGTERM when the runner dies, so that a
/// runner killed with SIGKILL (or a lost terminal) does not leave runs training on their own:
/// they checkpoint and exit 143 as on any SIGTERM, and the next `sweep run` resumes them.
/// Call it once the SIGTERM handler is installed.
pub fn stop_with_the_runner() {
    if std::env::var_os(CHILD_ENV).is_some() {
        let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM);
        // The runner may have died before the request: then nobody would send it.
        if nix::unistd::getppid() == nix::unistd::Pid::from_raw(1) {
            let _ = nix::sys::signal::raise(nix::sys::signal::Signal::SIGTERM);
        }
    }
}

/// What `srsv sweep run` needs.
pub struct RunOptions<'a> {
    /// The sweep folder.
    pub dir: &'a SweepDir,
    /// The resolved sweep file.
    pub sweep: &'a Sweep,
    /// Runs at a time.
    pub jobs: usize,
    /// Accept an edited sweep file that only adds points.
    pub extend: bool,
    /// Train diverged points again (from their last checkpoint).
    pub retry_diverged: bool,
    /// The `srsv` binary the children run.
    pub exe: PathBuf,
    /// Set to the number of a signal the runner received (0: none).
    pub stop: &'a AtomicI32,
    /// Progress over the whole sweep (env steps).
    pub progress: ProgressBar,
}

/// How a sweep run ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Outcome {
    /// Points done.
    pub done: usize,
    /// Points failed.
    pub failed: usize,
    /// Points interrupted.
    pub interrupted: usize,
    /// Points diverged.
    pub diverged: usize,
    /// Points not started.
    pub pending: usize,
    /// The signal that stopped the runner.
    pub signal: Option<i32>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Train,
    Eval,
}

struct Job {
    point: usize,
    phase: Phase,
    child: Child,
    /// Length of the point's log when this process started (its error line comes after).
    log_from: u64,
}

/// The error line a child wrote to the log after byte `from` (the binary's `error: ...`).
fn error_line(log: &Path, from: u64) -> Option<String> {
    let bytes = std::fs::read(log).ok()?;
    let tail = String::from_utf8_lossy(&bytes[(from as usize).min(bytes.len())..]).into_owned();
    tail.lines().rev().find(|l| l.starts_with("error: ")).map(|l| l.trim_start_matches("error: ").to_string())
}

/// A child's exit as (code, state, reason).
fn classify(status: ExitStatus, log: &Path, from: u64) -> (i32, PointState, Option<String>) {
    if let Some(sig) = status.signal() {
        return (128 + sig, PointState::Interrupted, Some(format!("killed by signal {sig}")));
    }
    let code = status.code().unwrap_or(1);
    match code {
        0 => (0, PointState::Done, None),
        130 | 143 => (code, PointState::Interrupted, Some(if code == 130 { "SIGINT" } else { "SIGTERM" }.into())),
        3 => (code, PointState::Diverged, Some(error_line(log, from).unwrap_or_else(|| "diverged".into()))),
        _ => (code, PointState::Failed, Some(error_line(log, from).unwrap_or_else(|| format!("exit code {code}")))),
    }
}

struct Runner<'a> {
    dir: &'a SweepDir,
    exe: &'a Path,
    progress: ProgressBar,
    index: Index,
    threads: usize,
}

impl Runner<'_> {
    fn name(&self, i: usize) -> &str {
        &self.index.points[i].point.name
    }

    fn say(&self, msg: String) {
        // Never panics on a closed stderr: the runner must outlive its terminal to stop its
        // children and write the index.
        self.progress.suspend(|| {
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "{msg}");
        });
    }

    fn spawn(&self, i: usize, phase: Phase) -> Result<Job> {
        let dir = self.dir;
        let name = self.name(i).to_string();
        let run = dir.run(&name);
        let mut cmd = Command::new(self.exe);
        let threads = format!("train.threads={}", self.threads);
        let log_path = dir.log(&name);
        let mut log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| Error::io(&log_path, e))?;
        let log_from = log.metadata().map(|m| m.len()).unwrap_or(0);
        let stdout = match phase {
            Phase::Train => {
                if run.join(CONFIG_FILE).is_file() {
                    // A run with its config resumes: from its latest checkpoint, or from epoch
                    // 0 when it was killed before its first one.
                    cmd.arg("train").arg("--resume").arg(&run).args(["--set", &threads]);
                } else {
                    if std::fs::symlink_metadata(&run).is_ok() {
                        // Killed before it wrote its config: nothing trained. Removed only when
                        // it holds nothing but what that training created.
                        srsv_train::run_dir::unstarted(&run).map_err(|why| {
                            Error::input(format!(
                                "{}: not removed, {why}; move it away to run the point",
                                run.display()
                            ))
                        })?;
                        std::fs::remove_dir_all(&run).map_err(|e| Error::io(&run, e))?;
                    }
                    cmd.arg("train").arg("--config").arg(dir.config(&name)).arg("--out").arg(&run);
                    cmd.args(["--set", &threads]);
                }
                Stdio::from(log.try_clone().map_err(|e| Error::io(&log_path, e))?)
            }
            Phase::Eval => {
                let e = &self.index.eval;
                cmd.arg("eval").arg("--checkpoint").arg(&run);
                cmd.args(["--episodes", &e.episodes.to_string(), "--seeds", &e.seeds.to_string()]);
                cmd.args(["--seed", &e.seed.to_string(), "--json"]);
                if !e.agents.is_empty() {
                    let list: Vec<String> = e.agents.iter().map(|n| n.to_string()).collect();
                    cmd.args(["--agents", &list.join(",")]);
                }
                cmd.env("RAYON_NUM_THREADS", self.threads.to_string());
                let tmp = run.join(format!("{FINAL_EVAL_FILE}.tmp"));
                Stdio::from(create_exclusive(&tmp).map_err(|e| Error::io(&tmp, e))?)
            }
        };
        {
            use std::io::Write;
            let args: Vec<String> = cmd.get_args().map(|a| a.to_string_lossy().into_owned()).collect();
            let _ = writeln!(log, "== srsv {} ==", args.join(" "));
        }
        cmd.stdin(Stdio::null()).stdout(stdout).stderr(Stdio::from(log)).env(CHILD_ENV, "1");
        // Its own process group: a terminal's Ctrl-C reaches the runner, which stops the
        // children with one SIGTERM each.
        cmd.process_group(0);
        let child = cmd.spawn().map_err(|e| Error::io(self.exe, e))?;
        Ok(Job { point: i, phase, child, log_from })
    }

    /// Records point i's new state in the index on disk (under its lock: Slurm tasks of the
    /// same sweep write it too) and keeps the copy here in step.
    fn set(&mut self, i: usize, state: PointState, code: Option<i32>, error: Option<String>) -> Result<()> {
        let started = state == PointState::Running;
        let name = self.name(i).to_string();
        self.index = self.dir.update_point(&name, |p| {
            p.state = state;
            if code.is_some() {
                p.exit_code = code;
            }
            p.error = error;
            if started {
                p.attempts += 1;
            }
        })?;
        Ok(())
    }

    /// Starts point i's training or evaluation. A point whose folder or stored config is not
    /// what the sweep made of it fails alone (bad input: its message says what to do); the
    /// other points go on.
    fn start(&mut self, i: usize, phase: Phase) -> Result<Option<Job>> {
        if phase == Phase::Train {
            let point = self.index.points[i].point.clone();
            if let Err(e) = self.dir.check_stored_config(&point) {
                return self.refuse(i, e);
            }
        }
        match self.spawn(i, phase) {
            Ok(job) => {
                self.set(i, PointState::Running, None, None)?;
                Ok(Some(job))
            }
            Err(e @ Error::Config(_)) => self.refuse(i, e),
            Err(e) => Err(e),
        }
    }

    fn refuse(&mut self, i: usize, e: Error) -> Result<Option<Job>> {
        let name = self.name(i).to_string();
        self.say(format!("failed {name}: {e}"));
        self.set(i, PointState::Failed, Some(2), Some(e.to_string()))?;
        Ok(None)
    }

    /// Moves the evaluation's output into place (atomically, after checking it is JSON).
    fn keep_final_eval(&self, i: usize) -> Result<()> {
        let run = self.dir.run(self.name(i));
        let tmp = run.join(format!("{FINAL_EVAL_FILE}.tmp"));
        let bytes = std::fs::read(&tmp).map_err(|e| Error::io(&tmp, e))?;
        serde_json::from_slice::<serde_json::Value>(&bytes)
            .map_err(|e| Error::Internal(format!("{}: the evaluation printed no JSON: {e}", tmp.display())))?;
        write_atomic(&run.join(FINAL_EVAL_FILE), &bytes)?;
        std::fs::remove_file(&tmp).map_err(|e| Error::io(&tmp, e))
    }

    /// Handles a finished child; returns the job that continues the point (its evaluation).
    fn finished(&mut self, job: Job, status: ExitStatus, stopping: bool) -> Result<Option<Job>> {
        let i = job.point;
        let name = self.name(i).to_string();
        let (code, state, why) = classify(status, &self.dir.log(&name), job.log_from);
        match (job.phase, state) {
            (Phase::Train, PointState::Done) if stopping => {
                self.set(i, PointState::Interrupted, Some(code), Some("stopped before its final evaluation".into()))?;
            }
            (Phase::Train, PointState::Done) => return self.start(i, Phase::Eval),
            (Phase::Eval, PointState::Done) => match self.keep_final_eval(i) {
                Ok(()) => {
                    self.set(i, PointState::Done, Some(0), None)?;
                    self.say(format!("done {name}"));
                }
                Err(e) => {
                    self.set(i, PointState::Failed, Some(0), Some(e.to_string()))?;
                    self.say(format!("failed {name}: {e}"));
                }
            },
            (phase, state) => {
                if phase == Phase::Eval {
                    let _ = std::fs::remove_file(self.dir.run(&name).join(format!("{FINAL_EVAL_FILE}.tmp")));
                }
                let what = if phase == Phase::Train { "training" } else { "evaluation" };
                let why = why.unwrap_or_default();
                self.say(format!("{} {name} ({what}, exit {code}): {why}", state.name()));
                self.set(i, state, Some(code), Some(why))?;
            }
        }
        Ok(None)
    }

    fn show_progress(&self, running: &[Job]) {
        let mut steps = 0u64;
        let mut done = 0;
        for p in &self.index.points {
            if p.state == PointState::Done {
                steps += p.env_steps;
                done += 1;
            } else {
                steps += run_progress(&self.dir.run(&p.point.name)).env_steps.min(p.env_steps);
            }
        }
        self.progress.set_position(steps);
        let names: Vec<&str> = running.iter().map(|j| self.name(j.point)).collect();
        self.progress.set_message(format!(
            "{done}/{} runs done | running {}",
            self.index.points.len(),
            if names.is_empty() { "-".to_string() } else { names.join(", ") }
        ));
    }

    /// Runs the points of `queue`, `jobs` at a time, until they end or `stop` is set.
    fn drive(&mut self, mut queue: VecDeque<usize>, jobs: usize, stop: &AtomicI32) -> Result<Outcome> {
        let total: u64 = self.index.points.iter().map(|p| p.env_steps).sum();
        self.progress.set_length(total);
        let mut running: Vec<Job> = Vec::new();
        let mut stopping = false;
        let mut shown = Instant::now() - Duration::from_secs(10);
        loop {
            if !stopping && stop.load(Ordering::SeqCst) != 0 {
                stopping = true;
                self.say(format!("stopping: SIGTERM to {} run(s), waiting for their checkpoints", running.len()));
                for j in &running {
                    let pid = nix::unistd::Pid::from_raw(j.child.id() as i32);
                    let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
                }
            }
            while !stopping && running.len() < jobs {
                let Some(i) = queue.pop_front() else { break };
                self.say(format!("start {}", self.name(i)));
                running.extend(self.start(i, Phase::Train)?);
            }
            let mut k = 0;
            while k < running.len() {
                match running[k].child.try_wait().map_err(|e| Error::Internal(format!("waiting for a run: {e}")))? {
                    Some(status) => {
                        let job = running.swap_remove(k);
                        if let Some(next) = self.finished(job, status, stopping)? {
                            running.push(next);
                        }
                    }
                    None => k += 1,
                }
            }
            if shown.elapsed() > Duration::from_secs(2) {
                self.show_progress(&running);
                shown = Instant::now();
            }
            if running.is_empty() && (stopping || queue.is_empty()) {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        self.show_progress(&running);
        let count = |s: PointState| self.index.points.iter().filter(|p| p.state == s).count();
        let sig = stop.load(Ordering::SeqCst);
        Ok(Outcome {
            done: count(PointState::Done),
            failed: count(PointState::Failed),
            interrupted: count(PointState::Interrupted),
            diverged: count(PointState::Diverged),
            pending: count(PointState::Pending),
            signal: (sig != 0).then_some(sig),
        })
    }
}

/// Runs every point that is not done; see the module doc.
pub fn run(o: &RunOptions<'_>) -> Result<Outcome> {
    if o.jobs == 0 {
        return Err(Error::input("--jobs must be at least 1"));
    }
    let _lock = o.dir.lock()?;
    let index = o.dir.prepare(o.sweep, o.extend)?;
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let threads = (cores / o.jobs).max(1);
    let mut r = Runner { dir: o.dir, exe: &o.exe, progress: o.progress.clone(), index, threads };
    // Points that a Slurm task of this sweep still runs are left to it.
    let live = crate::squeue::live_jobs();
    let queue = (0..r.index.points.len())
        .filter(|&i| r.index.points[i].state != PointState::Done)
        .filter(|&i| {
            let diverged = r.index.points[i].state == PointState::Diverged;
            if diverged && !o.retry_diverged {
                r.say(format!("skip {}: it diverged (--retry-diverged trains it again)", r.name(i)));
            }
            !diverged || o.retry_diverged
        })
        .filter(|&i| {
            let queued = r.index.points[i].slurm_job.as_ref().is_some_and(|j| live.contains(j));
            if queued {
                r.say(format!(
                    "skip {}: Slurm job {} runs it",
                    r.name(i),
                    r.index.points[i].slurm_job.as_deref().unwrap_or("")
                ));
            }
            !queued
        })
        .collect();
    r.drive(queue, o.jobs, o.stop)
}

/// Runs one point of a prepared sweep folder, as a Slurm array task does (`srsv sweep task`):
/// training then the final evaluation, with `threads` threads; a done point is left as it is.
pub fn run_task(dir: &SweepDir, point: &str, threads: usize, exe: &Path, stop: &AtomicI32) -> Result<Outcome> {
    // The index is input: read_index checks its names and hashes; the sweep file's copy must be
    // the one it comes from, and the point's stored config is checked before it trains.
    let index = dir.read_index()?;
    dir.check_sweep_copy(&index)?;
    let Some(i) = index.points.iter().position(|p| p.point.name == point) else {
        return Err(Error::input(format!("{}: the sweep has no point {point:?}", dir.path().display())));
    };
    if index.points[i].state == PointState::Running && dir.is_locked() {
        return Err(Error::input(format!(
            "{}: point {point} is running under the `srsv sweep run` that holds this folder",
            dir.path().display()
        )));
    }
    let queue = if index.points[i].state == PointState::Done { VecDeque::new() } else { VecDeque::from([i]) };
    let mut r = Runner { dir, exe, progress: ProgressBar::hidden(), index, threads: threads.max(1) };
    r.drive(queue, 1, stop)
}

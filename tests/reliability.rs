//! Fault injection through the binary: runs killed with SIGKILL at seeded random moments and
//! aborted at every write step of a checkpoint resume to the same numbers and weights as an
//! uninterrupted run; SIGINT/SIGTERM checkpoint and exit 130/143; a diverged run exits 3 with its
//! checkpoints untouched; a second trainer on the same run folder is refused.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{metrics_without_time, scratch, srsv, stderr};

const RUN: &str = r#"
[env]
name = "dubins"
agents = 3
max_steps = 12

[model]
n_embd = 16

[ppo]
epochs = 2
minibatches = 2
lr_decay = true

[train]
epochs = 60
envs = 2
steps = 8
eval_every = 3
checkpoint_every = 0

[eval]
episodes = 2
"#;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_srsv"))
}

fn config(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("run.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// The run folder under `runs`, if one exists.
fn run_in(runs: &Path) -> Option<PathBuf> {
    std::fs::read_dir(runs).ok()?.next().map(|e| e.unwrap().path())
}

fn start(cfg: &Path, runs: &Path, run: Option<&Path>, abort_at: Option<usize>) -> Child {
    let mut c = bin();
    match run {
        Some(r) => c.args(["train", "--resume", r.to_str().unwrap()]),
        None => c.args(["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]),
    };
    if let Some(k) = abort_at {
        c.env("SRSV_FAULT_ABORT_AT", k.to_string());
    }
    c.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap()
}

/// A run folder whose process died before its first checkpoint cannot be resumed: start over.
fn resumable(runs: &Path) -> Option<PathBuf> {
    let r = run_in(runs)?;
    if r.join("checkpoints/latest/state.json").is_file() || r.join("checkpoints/.latest.prev/state.json").is_file() {
        Some(r)
    } else {
        std::fs::remove_dir_all(&r).unwrap();
        None
    }
}

/// `srsv train --config CFG --runs RUNS --set ...` (a new run).
fn train_new(cfg: &Path, runs: &Path, sets: &[&str]) -> std::process::Output {
    let mut args = vec!["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()];
    for s in sets {
        args.extend(["--set", s]);
    }
    srsv(&args)
}

fn reference(d: &Path, cfg: &Path) -> PathBuf {
    let runs = d.join("ref");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    run_in(&runs).unwrap()
}

/// `best` is the last evaluation with the highest selection metric (DubinsCar: success ratio,
/// SMAC: win rate): a tie goes to the later checkpoint, trained longer for the same score.
fn assert_best_is_the_best_evaluation(run: &Path) {
    let evals: Vec<(u64, f64)> = std::fs::read_to_string(run.join("eval.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let m = &v["metrics"];
            let sel = if m["success_ratio"].is_null() { &m["win_rate"] } else { &m["success_ratio"] };
            (v["epoch"].as_u64().unwrap(), sel["mean"].as_f64().unwrap())
        })
        .collect();
    let top = evals.iter().map(|e| e.1).fold(f64::NEG_INFINITY, f64::max);
    let last = evals.iter().rev().find(|e| e.1 == top).unwrap().0;
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("checkpoints/best/state.json")).unwrap()).unwrap();
    assert_eq!(state["epoch"].as_u64(), Some(last), "best checkpoint vs {evals:?}");
}

fn assert_same_run(a: &Path, b: &Path) {
    assert_best_is_the_best_evaluation(a);
    assert_best_is_the_best_evaluation(b);
    let (ma, mb) = (metrics_without_time(a), metrics_without_time(b));
    assert_eq!(ma.len(), mb.len(), "rows");
    for (k, (x, y)) in ma.iter().zip(&mb).enumerate() {
        assert_eq!(x, y, "metrics.csv row {} differs", k + 1);
    }
    let read = |r: &Path, f: &str| std::fs::read(r.join(f)).unwrap();
    assert_eq!(read(a, "eval.jsonl"), read(b, "eval.jsonl"), "eval.jsonl");
    for ck in ["checkpoints/latest", "checkpoints/best"] {
        let w = |r: &Path| srsv_model::checkpoint::load_weights(&r.join(ck)).unwrap();
        let (wa, wb) = (w(a), w(b));
        assert!(!wa.is_empty());
        assert!(wa.iter().zip(&wb).all(|(x, y)| x.to_bits() == y.to_bits()) && wa.len() == wb.len(), "{ck} weights");
    }
}

/// A small deterministic generator for the kill schedule.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self, lo: u64, hi: u64) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (self.0 >> 33) % (hi - lo)
    }
}

#[test]
fn kill_9_at_random_moments_loses_nothing() {
    let d = scratch("rel_kill9");
    // Long enough that 24 kills land before it ends, however fast the machine.
    let cfg = config(&d, &RUN.replace("epochs = 60", "epochs = 300"));
    let a = reference(&d, &cfg);
    let runs = d.join("killed");
    let mut rng = Lcg(20261215);
    let (mut kills, mut resumes) = (0, 0);
    loop {
        let run = resumable(&runs);
        resumes += usize::from(run.is_some());
        let mut child = start(&cfg, &runs, run.as_deref(), None);
        if kills < 24 {
            std::thread::sleep(Duration::from_millis(rng.next(15, 150)));
            if child.try_wait().unwrap().is_none() {
                child.kill().unwrap();
                kills += 1;
            }
        }
        let out = child.wait_with_output().unwrap();
        if out.status.success() {
            break;
        }
        assert!(out.status.code().is_none(), "a resume failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    assert!(kills >= 20, "only {kills} kills landed");
    eprintln!("{kills} kills (SIGKILL), {resumes} resumes, every row and weight identical");
    assert!(resumes >= kills - 2, "{resumes} resumes for {kills} kills");
    assert_same_run(&a, &run_in(&runs).unwrap());
}

#[test]
fn an_abort_at_every_write_step_loses_nothing() {
    let d = scratch("rel_abort");
    let cfg = config(&d, RUN);
    let a = reference(&d, &cfg);
    let runs = d.join("aborted");
    // Each process aborts at its k-th write step: config, metrics and eval files, then each
    // file and rename of the checkpoints that follow, through an evaluation epoch's writes.
    let mut aborted = 0;
    for k in 1..=16 {
        let run = resumable(&runs);
        let out = start(&cfg, &runs, run.as_deref(), Some(k)).wait_with_output().unwrap();
        assert!(!out.status.success(), "k = {k}: the process should have aborted");
        assert!(String::from_utf8_lossy(&out.stderr).contains("aborting at write step"), "k = {k}");
        aborted += 1;
    }
    let run = resumable(&runs);
    let out = start(&cfg, &runs, run.as_deref(), None).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(aborted, 16);
    assert_same_run(&a, &run_in(&runs).unwrap());
}

/// Every architecture ablation, on a continuous-action (DubinsCar) and a discrete-action (SMAC
/// 3m) env: aborts at the first write steps and a SIGKILL mid-run resume to the uninterrupted
/// run's numbers and weights.
#[test]
fn every_architecture_resumes_to_the_same_numbers_after_aborts_and_kills() {
    let smac = RUN.replace("name = \"dubins\"\nagents = 3\nmax_steps = 12", "name = \"smac\"\nmap = \"3m\"");
    for (env, base) in [("dubins", RUN.to_string()), ("smac", smac)] {
        for (arch, value) in [("enc", "mat"), ("dec", "srsv"), ("mlp", "srsv"), ("gnn", "srsv-prefix")] {
            let text = base
                .replace("[model]\n", &format!("[model]\narch = \"{arch}\"\nvalue = \"{value}\"\n"))
                .replace("epochs = 60", "epochs = 9");
            resumes_to_the_same_run(&format!("rel_arch_{env}_{arch}"), &text);
        }
    }
}

#[test]
fn mappo_rmappo_and_a2po_resume_to_the_same_numbers_after_aborts_and_kills() {
    let smac = RUN.replace("name = \"dubins\"\nagents = 3\nmax_steps = 12", "name = \"smac\"\nmap = \"3m\"");
    for (env, base) in [("dubins", RUN.to_string()), ("smac", smac)] {
        // rMAPPO and recurrent A2PO: chunks of 4 steps of the 8-step rollout, so that hidden
        // states stored mid-rollout and episode starts inside chunks are both exercised. A2PO's
        // random order draws from the run's stream: restored exactly or the rows differ.
        for (tag, algo, extra) in [
            ("mappo", "mappo", ""),
            ("rmappo", "rmappo", "chunk_len = 4\n"),
            ("a2po", "a2po", "order = \"random\"\n"),
            ("a2po_separate", "a2po", "shared_policy = false\n"),
            ("a2po_gru", "a2po", "recurrent = true\nchunk_len = 4\ntrace_lambda = \"double\"\n"),
        ] {
            let text = base
                .replace("[model]\nn_embd = 16\n", &format!("[algo]\nname = \"{algo}\"\nhidden = 16\n{extra}"))
                .replace("epochs = 60", "epochs = 9");
            resumes_to_the_same_run(&format!("rel_algo_{env}_{tag}"), &text);
        }
    }
}

/// Aborts at three write steps and a SIGKILL mid-run, each followed by a resume, end in the
/// same run as an uninterrupted one.
fn resumes_to_the_same_run(tag: &str, text: &str) {
    let d = scratch(tag);
    let cfg = config(&d, text);
    let a = reference(&d, &cfg);
    let runs = d.join("interrupted");
    for k in [1usize, 4, 9] {
        let run = resumable(&runs);
        let out = start(&cfg, &runs, run.as_deref(), Some(k)).wait_with_output().unwrap();
        assert!(!out.status.success(), "{tag} k = {k}: the process should have aborted");
    }
    // A SIGKILL once the run has a few epochs, then the rest.
    let run = resumable(&runs);
    let mut child = start(&cfg, &runs, run.as_deref(), None);
    let t0 = Instant::now();
    while metrics_rows(&runs) < 5 && t0.elapsed() < Duration::from_secs(60) && child.try_wait().unwrap().is_none() {
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    let run = resumable(&runs);
    let out = start(&cfg, &runs, run.as_deref(), None).wait_with_output().unwrap();
    assert!(out.status.success(), "{tag}: {}", String::from_utf8_lossy(&out.stderr));
    assert_same_run(&a, &run_in(&runs).unwrap());
}

/// Data rows of the run's `metrics.csv` under `runs` (0 before it exists).
fn metrics_rows(runs: &Path) -> usize {
    run_in(runs)
        .and_then(|r| std::fs::read_to_string(r.join("metrics.csv")).ok())
        .map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// Sends `sig` to the trainer once it has written `after` checkpoints' worth of metrics rows.
fn signal_during_training(sig: &str, code: i32) {
    let d = scratch(&format!("rel_signal_{sig}"));
    let cfg = config(&d, &RUN.replace("epochs = 60", "epochs = 400"));
    let runs = d.join("runs");
    let mut child = start(&cfg, &runs, None, None);
    let t0 = Instant::now();
    loop {
        let rows =
            run_in(&runs).map(|r| std::fs::read_to_string(r.join("metrics.csv")).unwrap_or_default().lines().count());
        if rows.unwrap_or(0) > 4 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    let sent = Instant::now();
    assert!(Command::new("kill").args([&format!("-{sig}"), &child.id().to_string()]).status().unwrap().success());
    let status = child.wait().unwrap();
    assert!(sent.elapsed() < Duration::from_secs(2), "took {:?}", sent.elapsed());
    assert_eq!(status.code(), Some(code), "{sig}");
    let run = run_in(&runs).unwrap();
    let rows = metrics_without_time(&run).len();
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("checkpoints/latest/state.json")).unwrap()).unwrap();
    let epoch = state["epoch"].as_u64().unwrap() as usize;
    assert!(epoch >= rows.saturating_sub(1) && epoch <= rows, "checkpoint epoch {epoch}, {rows} rows logged");
    // And the run resumes from there.
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", &format!("train.epochs={}", epoch + 2)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let _ = child.kill();
}

#[test]
fn sigint_and_sigterm_keep_the_last_epoch_and_exit_130_and_143() {
    signal_during_training("INT", 130);
    signal_during_training("TERM", 143);
}

#[test]
fn a_diverged_run_exits_3_and_keeps_its_checkpoints() {
    let d = scratch("rel_nan");
    let cfg = config(&d, &RUN.replace("lr_decay = true", "lr_decay = false\nlr = 1e30\nmax_grad_norm = 1e30"));
    let runs = d.join("runs");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(3), "{err}");
    let line: Vec<&str> = err.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(line.len(), 1, "{err}");
    assert!(line[0].contains("training diverged"), "{err}");
    // A run that diverges after 4 good epochs (its lr raised in the run's config before the
    // resume): exit 3, and `latest` and `best` are byte for byte what the good epochs left.
    let good = config(&d, &RUN.replace("epochs = 60", "epochs = 4"));
    let runs = d.join("later");
    let o = srsv(&["train", "--config", good.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let run = run_in(&runs).unwrap();
    let files = |run: &Path| -> Vec<(String, Vec<u8>)> {
        let mut v = Vec::new();
        for ck in ["latest", "best"] {
            let dir = run.join("checkpoints").join(ck);
            let mut names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
            names.sort();
            v.extend(names.into_iter().map(|p| (p.display().to_string(), std::fs::read(&p).unwrap())));
        }
        v
    };
    let before = files(&run);
    assert!(before.iter().any(|(p, _)| p.contains("best")), "the good epochs selected a best");
    let cfg_path = run.join("config.toml");
    let text = std::fs::read_to_string(&cfg_path).unwrap();
    let text = text.replace("lr = 0.0005", "lr = 1e30").replace("max_grad_norm = 10.0", "max_grad_norm = 1e30");
    std::fs::write(&cfg_path, text).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=8"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("training diverged"), "{}", stderr(&o));
    assert_eq!(files(&run), before, "latest and best are untouched");
    assert_eq!(metrics_without_time(&run).len(), 4, "no row of the diverged epoch");
}

#[test]
fn a_second_trainer_on_the_same_run_is_refused() {
    let d = scratch("rel_lock");
    let cfg = config(&d, &RUN.replace("epochs = 60", "epochs = 400"));
    let runs = d.join("runs");
    let mut child = start(&cfg, &runs, None, None);
    let t0 = Instant::now();
    let run = loop {
        if let Some(r) = resumable_quiet(&runs) {
            break r;
        }
        assert!(t0.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(20));
    };
    let o = srsv(&["train", "--resume", run.to_str().unwrap()]);
    child.kill().unwrap();
    let _ = child.wait();
    common::assert_one_error_line(&o, &["another srsv process"]);
}

fn resumable_quiet(runs: &Path) -> Option<PathBuf> {
    let r = run_in(runs)?;
    r.join("checkpoints/latest/state.json").is_file().then_some(r)
}

fn short_run(d: &Path, epochs: usize) -> PathBuf {
    let cfg = config(d, &RUN.replace("epochs = 60", &format!("epochs = {epochs}")));
    let runs = d.join("runs");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    run_in(&runs).unwrap()
}

#[test]
fn a_damaged_latest_falls_back_and_a_bad_resume_writes_nothing() {
    let d = scratch("rel_damage");
    let run = short_run(&d, 4);
    // A truncated model file: the previous checkpoint (epoch 3) takes over, with a warning.
    let weights = run.join("checkpoints/latest/model.bpk");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=5"]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("damaged checkpoint") && err.contains("model.bpk"), "{err}");
    assert_eq!(metrics_without_time(&run).len(), 5);
    let reference = short_run(&scratch("rel_damage_ref"), 4);
    let o = srsv(&["train", "--resume", reference.to_str().unwrap(), "--set", "train.epochs=5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(metrics_without_time(&run), metrics_without_time(&reference), "same numbers after the fallback");
    // Both copies damaged: a one-line error, and neither the config nor the log is touched.
    for ck in ["latest", ".latest.prev"] {
        std::fs::write(run.join("checkpoints").join(ck).join("state.json"), "{").unwrap();
    }
    let before: Vec<Vec<u8>> = ["config.toml", "train.log", "metrics.csv", "eval.jsonl"]
        .iter()
        .map(|f| std::fs::read(run.join(f)).unwrap())
        .collect();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=6"]);
    common::assert_one_error_line(&o, &["no usable checkpoint", "state.json"]);
    let after: Vec<Vec<u8>> = ["config.toml", "train.log", "metrics.csv", "eval.jsonl"]
        .iter()
        .map(|f| std::fs::read(run.join(f)).unwrap())
        .collect();
    assert!(before == after, "a refused resume wrote to the run folder");
}

#[test]
fn a_gpu_run_on_a_cpu_build_leaves_no_run_folder() {
    let d = scratch("rel_gpu");
    let cfg = config(&d, RUN);
    let runs = d.join("runs");
    let o = train_new(&cfg, &runs, &["train.device=\"gpu\""]);
    if o.status.success() {
        return; // built with a GPU backend
    }
    common::assert_one_error_line(&o, &["train.device"]);
    assert!(run_in(&runs).is_none(), "a run folder was left behind");
}

#[test]
fn a_damaged_eval_line_is_reported_and_the_good_ones_kept() {
    let d = scratch("rel_evalfile");
    let run = short_run(&d, 6); // evaluations at epochs 3 and 6
    let path = run.join("eval.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 2);
    std::fs::write(&path, format!("{}\n{}\n", &lines[0][..10], lines[1])).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=7"]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("eval.jsonl") && err.contains("damaged line"), "{err}");
    let epochs: Vec<u64> = std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["epoch"].as_u64().unwrap())
        .collect();
    assert_eq!(epochs, vec![6, 7], "the line after the damaged one is kept");
}

#[test]
fn extending_a_decaying_run_continues_at_its_final_lr() {
    let d = scratch("rel_lr");
    let run = short_run(&d, 4);
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=6"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let col = lines.next().unwrap().split(',').position(|h| h == "lr").unwrap();
    let lr: Vec<f64> = lines.map(|l| l.split(',').nth(col).unwrap().parse().unwrap()).collect();
    // lr = 5e-4 * (1 - (epoch - 1) / 4), then held at the 4th epoch's value.
    let want = [1.0, 0.75, 0.5, 0.25, 0.25, 0.25].map(|f| 5e-4 * f);
    for (k, (a, b)) in lr.iter().zip(want).enumerate() {
        assert!((a - b).abs() < 1e-12, "epoch {}: lr {a}, want {b}", k + 1);
    }
}

#[test]
fn a_second_signal_exits_at_once_and_the_run_still_resumes() {
    let d = scratch("rel_double_signal");
    let cfg = config(&d, &RUN.replace("epochs = 60", "epochs = 400"));
    let runs = d.join("runs");
    let mut child = start(&cfg, &runs, None, None);
    let t0 = Instant::now();
    while resumable_quiet(&runs).is_none() {
        assert!(t0.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = child.id().to_string();
    for _ in 0..2 {
        assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    }
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let run = run_in(&runs).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=3"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn sizes_that_cannot_fit_in_memory_are_refused_up_front() {
    let d = scratch("rel_memory");
    let cfg = config(&d, RUN);
    let runs = d.join("runs");
    let o = train_new(&cfg, &runs, &["train.envs=60000", "env.agents=1000"]);
    common::assert_one_error_line(&o, &["train.envs = 60000", "GiB", "available"]);
    assert!(run_in(&runs).is_none(), "a run folder was left behind");
}

/// One estimate (weights and their copies, buffer, update, decode, envs) is checked before a run
/// or an evaluation allocates: below `--max-memory` or the memory available, or refused in one
/// line naming the sizes, nothing written. 2^20 agents is an allowed population whose encoder
/// attention alone would need terabytes (it aborted on the allocation before).
#[test]
fn a_memory_estimate_refuses_training_and_evaluation_that_cannot_fit() {
    let d = scratch("rel_max_memory");
    let cfg = config(&d, RUN);
    let runs = d.join("runs");
    let (c, r) = (cfg.to_str().unwrap(), runs.to_str().unwrap());
    let o = srsv(&["train", "--config", c, "--runs", r, "--max-memory", "4M"]);
    common::assert_one_error_line(&o, &["train.envs = 2", "needs about", "--max-memory is 4 MiB"]);
    assert!(run_in(&runs).is_none(), "a run folder was left behind");
    let o = srsv(&["train", "--config", c, "--runs", r, "--max-memory", "8X"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = srsv(&["train", "--config", c, "--runs", r, "--max-memory", "1G", "--set", "train.epochs=2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let run = run_in(&runs).unwrap();
    let o = srsv(&["eval", "--checkpoint", run.to_str().unwrap(), "--agents", "8,1048576", "--episodes", "1"]);
    common::assert_one_error_line(&o, &["--agents 1048576", "the rollout decode", "GiB"]);
    let o = srsv(&["eval", "--env", "dubins", "--policy", "nominal", "--agents", "64", "--max-memory", "1M"]);
    common::assert_one_error_line(&o, &["--agents 64, --episodes 10", "--max-memory is 1 MiB"]);
}

#[test]
fn an_interrupted_recording_leaves_no_temporary_file() {
    let d = scratch("rel_record");
    let rec = d.join("ep.jsonl");
    // One long episode (no car ever freezes, 200,000 steps), interrupted while it is recorded.
    let mut child = bin()
        .args(["eval", "--env", "dubins", "--policy", "random", "--agents", "256", "--episodes", "1"])
        .args(["--set", "env.max_steps=200000", "--set", "env.freeze_radius=0", "--record", rec.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let tmp = d.join("ep.jsonl.tmp");
    let t0 = Instant::now();
    while !tmp.is_file() {
        assert!(t0.elapsed() < Duration::from_secs(30), "no recording started");
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    assert!(!tmp.exists() && !rec.exists(), "a half-written recording was left behind");
}

/// Found by the sweep tests: a DubinsCar car frozen at its goal by the last step of an epoch had
/// its speed zeroed after its observation was sensed, and a resume re-sensed it with speed 0, so
/// the run drifted from the next epoch on (episode return 6.641416 vs 6.641414 here). The
/// snapshot now keeps the sensed speeds.
#[test]
fn resuming_at_epoch_3_is_bit_exact() {
    let d = scratch("rel_epoch3");
    let cfg = config(
        &d,
        "[env]\nname = \"dubins\"\nagents = 2\n[train]\nepochs = 6\nenvs = 2\nsteps = 16\nseed = 2\neval_every = 1\nthreads = 1\n[eval]\nepisodes = 2\n",
    );
    let whole = d.join("whole");
    let o =
        bin().args(["train", "--config", cfg.to_str().unwrap(), "--out", whole.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success());
    let part = d.join("part");
    let o = bin()
        .args(["train", "--config", cfg.to_str().unwrap(), "--out", part.to_str().unwrap(), "--set", "train.epochs=3"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let o = bin().args(["train", "--resume", part.to_str().unwrap(), "--set", "train.epochs=6"]).output().unwrap();
    assert!(o.status.success());
    assert_eq!(metrics_without_time(&whole), metrics_without_time(&part));
}

/// Every file of a folder, recursively (for copies of run folders).
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), &dst).unwrap();
        }
    }
}

fn weights(ck: &Path) -> Vec<u32> {
    srsv_model::checkpoint::load_weights(ck).unwrap().iter().map(|w| w.to_bits()).collect()
}

/// After a resume fell back to `.latest.prev` (a damaged `latest`), the first saves must not
/// take the only good checkpoint away: an abort at every write step of that resume leaves a
/// run that the next resume finishes to the numbers and weights of an undamaged one.
#[test]
fn an_abort_at_every_write_step_after_a_fallback_loses_nothing() {
    let d = scratch("rel_fallback_abort");
    let damaged = short_run(&d, 4);
    let weights_file = damaged.join("checkpoints/latest/model.bpk");
    let bytes = std::fs::read(&weights_file).unwrap();
    std::fs::write(&weights_file, &bytes[..bytes.len() / 2]).unwrap();
    let reference = short_run(&scratch("rel_fallback_abort_ref"), 4);
    let o = srsv(&["train", "--resume", reference.to_str().unwrap(), "--set", "train.epochs=6"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut aborted = 0;
    for k in 1..=20 {
        let run = d.join(format!("k{k}"));
        copy_dir(&damaged, &run);
        let mut c = bin();
        c.args(["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=6"])
            .env("SRSV_FAULT_ABORT_AT", k.to_string());
        let o = c.output().unwrap();
        if !o.status.success() {
            assert!(stderr(&o).contains("aborting at write step"), "k = {k}: {}", stderr(&o));
            aborted += 1;
        }
        let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=6"]);
        assert!(o.status.success(), "k = {k}: the run was left without a usable checkpoint: {}", stderr(&o));
        assert_eq!(metrics_without_time(&run), metrics_without_time(&reference), "k = {k}");
        assert_eq!(weights(&run.join("checkpoints/latest")), weights(&reference.join("checkpoints/latest")), "k = {k}");
        std::fs::remove_dir_all(&run).unwrap();
    }
    assert!(aborted >= 16, "only {aborted} of the 20 resumes reached their abort");
}

/// A kill while a numbered copy (`epoch-NNNN`) is written does not lose it: the resume writes
/// it again, and every copy holds the weights of the uninterrupted run's.
#[test]
fn numbered_copies_survive_an_abort_at_every_write_step() {
    let d = scratch("rel_numbered");
    let cfg =
        config(&d, &RUN.replace("checkpoint_every = 0", "checkpoint_every = 1").replace("epochs = 60", "epochs = 40"));
    let a = reference(&d, &cfg);
    let runs = d.join("aborted");
    for k in 1..=24 {
        let run = resumable(&runs);
        let out = start(&cfg, &runs, run.as_deref(), Some(k)).wait_with_output().unwrap();
        assert!(!out.status.success(), "k = {k}: the process should have aborted");
    }
    let run = resumable(&runs);
    let out = start(&cfg, &runs, run.as_deref(), None).wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let b = run_in(&runs).unwrap();
    assert_same_run(&a, &b);
    for epoch in 1..=40 {
        let ck = format!("checkpoints/epoch-{epoch:04}");
        assert!(b.join(&ck).join("state.json").is_file(), "{ck} was lost");
        assert_eq!(weights(&a.join(&ck)), weights(&b.join(&ck)), "{ck}");
    }
}

/// A leftover or planted temporary file is removed, never written through: a symbolic link at
/// `.metrics.csv.tmp` or at a recording's `.tmp` leaves its target as it was.
#[test]
fn a_planted_temporary_link_is_removed_not_followed() {
    let d = scratch("rel_symlink");
    let run = short_run(&d, 3);
    let victim = d.join("victim.txt");
    std::fs::write(&victim, "precious").unwrap();
    std::os::unix::fs::symlink(&victim, run.join(".metrics.csv.tmp")).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    assert_eq!(metrics_without_time(&run).len(), 4);
    let rec = d.join("ep.jsonl");
    std::os::unix::fs::symlink(&victim, d.join("ep.jsonl.tmp")).unwrap();
    let o = srsv(&[
        "eval",
        "--env",
        "dubins",
        "--policy",
        "random",
        "--agents",
        "2",
        "--episodes",
        "1",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    assert!(std::fs::symlink_metadata(&rec).unwrap().is_file());
}

/// `srsv train --resume` on a run killed before its first checkpoint trains it from epoch 0
/// with its stored config: the numbers of an uninterrupted run.
#[test]
fn a_run_killed_before_its_first_checkpoint_resumes_from_epoch_0() {
    let d = scratch("rel_no_checkpoint");
    let cfg = config(&d, &RUN.replace("epochs = 60", "epochs = 3"));
    let whole = d.join("whole");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--out", whole.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let part = d.join("part");
    // Write steps 1-3 are the config, metrics and evaluation files; 4 is the first checkpoint's.
    let o = bin()
        .args(["train", "--config", cfg.to_str().unwrap(), "--out", part.to_str().unwrap()])
        .env("SRSV_FAULT_ABORT_AT", "4")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(part.join("config.toml").is_file() && !part.join("checkpoints/latest").exists());
    let o = srsv(&["train", "--resume", part.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(metrics_without_time(&whole), metrics_without_time(&part));
}

/// A resume that would cut a run short or lose its rows is refused before it writes anything.
#[test]
fn a_resume_that_would_cut_the_run_or_lose_its_rows_is_refused() {
    let d = scratch("rel_resume_guard");
    let run = short_run(&d, 3);
    let config = std::fs::read(run.join("config.toml")).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=1"]);
    common::assert_one_error_line(&o, &["train.epochs = 1", "trained 3 epochs"]);
    assert_eq!(std::fs::read(run.join("config.toml")).unwrap(), config, "config.toml rewritten");
    std::fs::remove_file(run.join("metrics.csv")).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=4"]);
    common::assert_one_error_line(&o, &["metrics.csv", "missing"]);
    assert_eq!(std::fs::read(run.join("config.toml")).unwrap(), config, "config.toml rewritten");
}

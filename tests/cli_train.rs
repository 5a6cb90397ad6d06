//! End-to-end tests of `srsv train`, `eval --checkpoint`, `plot` and `config show` with tiny
//! budgets: the run folder, checkpoints, resume, determinism and the errors a user meets.

mod common;

use common::{metrics_without_time, scratch, srsv, stderr, stdout};
use std::path::{Path, PathBuf};
use std::process::Output;

const TINY: &str = r#"
[env]
name = "dubins"
agents = 3
max_steps = 12

[model]
n_embd = 16

[ppo]
epochs = 2
minibatches = 2

[train]
epochs = 4
envs = 2
steps = 8
eval_every = 2
checkpoint_every = 1

[eval]
episodes = 2
"#;

fn write_config(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The single run folder under `runs`.
fn only_run(runs: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

fn train(cfg: &Path, runs: &Path, extra: &[&str]) -> PathBuf {
    let mut args = vec!["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = srsv(&args);
    assert!(o.status.success(), "train failed: {}", stderr(&o));
    only_run(runs)
}

/// Exit code 2 and exactly one `error:` line (log lines of a resumed run may precede it) that
/// contains every needle.
fn assert_bad_input(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(lines.len(), 1, "one error line, got: {err}");
    assert!(err.trim_end().ends_with(lines[0]), "the error comes last: {err}");
    for n in needles {
        assert!(lines[0].contains(n), "`{n}` not in: {err}");
    }
}

#[test]
fn train_writes_a_run_folder_then_eval_and_plot_read_it() {
    let d = scratch("train_eval");
    let cfg = write_config(&d, "tiny.toml", TINY);
    let runs = d.join("runs");
    let run = train(&cfg, &runs, &["--name", "tiny"]);
    assert!(run.file_name().unwrap().to_string_lossy().starts_with("tiny-"));
    for f in [
        "config.toml",
        "metrics.csv",
        "eval.jsonl",
        "train.log",
        "checkpoints/latest/model.bpk",
        "checkpoints/latest/optim.bpk",
        "checkpoints/latest/state.json",
        "checkpoints/best/model.json",
    ] {
        assert!(run.join(f).is_file(), "missing {f}");
    }
    let rows = metrics_without_time(&run);
    assert_eq!(rows.len(), 4, "one row per epoch");
    assert_eq!(rows[3][1], "64", "env steps = 4 epochs x 2 envs x 8 steps");
    let evals = std::fs::read_to_string(run.join("eval.jsonl")).unwrap();
    assert_eq!(evals.lines().count(), 2, "evaluations at epochs 2 and 4");
    let log = std::fs::read_to_string(run.join("train.log")).unwrap();
    assert!(log.contains("epoch"));
    // Epoch lines show DubinsCar's selection metric, not the reach ratio.
    assert!(log.lines().any(|l| l.contains("selection=\"success_ratio ")), "{log}");

    // Zero-shot evaluation at other populations from the checkpoint.
    let o = srsv(&["eval", "--checkpoint", run.to_str().unwrap(), "--agents", "3,12", "--episodes", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["populations"].as_array().unwrap().len(), 2);
    assert_eq!(v["populations"][1]["agents"], 12);
    let o = srsv(&[
        "eval",
        "--checkpoint",
        run.join("checkpoints/latest").to_str().unwrap(),
        "--episodes",
        "1",
        "--sample",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("epoch 4 (sampled)"), "{}", stdout(&o));

    // Curves.
    let png = d.join("curves.png");
    let o = srsv(&["plot", run.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    let svg = d.join("curves.svg");
    let o = srsv(&[
        "plot",
        run.to_str().unwrap(),
        "--source",
        "eval",
        "--metric",
        "success_ratio",
        "-o",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// A run shorter than one episode has no training curve: `plot` draws its evaluations, and says
/// so (README's first `srsv plot` works on a short quickstart run).
#[test]
fn plot_falls_back_to_the_evaluations_of_a_short_run() {
    let d = scratch("plot_short");
    let run = d.join("run");
    let o = srsv(&[
        "train",
        "--config",
        "configs/quickstart.toml",
        "--out",
        run.to_str().unwrap(),
        "--set",
        "train.epochs=1",
        "--set",
        "train.envs=2",
        "--set",
        "train.steps=16",
        "--set",
        "ppo.minibatches=1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let png = d.join("short.png");
    let o = srsv(&["plot", run.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("drawing the periodic evaluations"), "{}", stderr(&o));
    assert!(png.is_file());
    // Asked for explicitly, the training curve is still refused with its reason.
    let o = srsv(&["plot", run.to_str().unwrap(), "--source", "train", "-o", png.to_str().unwrap()]);
    common::assert_one_error_line(&o, &["no values of `reach_ratio` yet"]);
}

/// Each architecture ablation trains on DubinsCar with 3 cars and its checkpoint runs zero-shot
/// at 8 to 1024 cars; on SMAC 3m (discrete actions) it trains too.
#[test]
fn every_architecture_trains_and_evaluates_at_8_to_1024_agents() {
    let d = scratch("arch_pops");
    for (arch, value) in [("enc", "mat"), ("dec", "srsv"), ("mlp", "srsv"), ("gnn", "srsv")] {
        let text = TINY.replace("[model]\n", &format!("[model]\narch = \"{arch}\"\nvalue = \"{value}\"\n"));
        let cfg = write_config(&d, &format!("{arch}.toml"), &text);
        let run = train(&cfg, &d.join(format!("runs_{arch}")), &[]);
        let model: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("checkpoints/best/model.json")).unwrap()).unwrap();
        assert_eq!(model["arch"], arch);
        let o = srsv(&[
            "eval",
            "--checkpoint",
            run.to_str().unwrap(),
            "--agents",
            "8,64,256,512,1024",
            "--episodes",
            "1",
            "--set",
            "env.max_steps=4",
            "--json",
        ]);
        assert!(o.status.success(), "{arch}: {}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
        assert_eq!(v["populations"][4]["agents"], 1024, "{arch}");
        let smac = TINY
            .replace("name = \"dubins\"\nagents = 3\nmax_steps = 12", "name = \"smac\"\nmap = \"3m\"")
            .replace("[model]\n", &format!("[model]\narch = \"{arch}\"\nvalue = \"{value}\"\n"));
        let cfg = write_config(&d, &format!("{arch}_smac.toml"), &smac);
        train(&cfg, &d.join(format!("runs_smac_{arch}")), &[]);
    }
}

#[test]
fn same_seed_gives_identical_metrics_apart_from_time() {
    let d = scratch("determinism");
    let cfg = write_config(&d, "tiny.toml", TINY);
    let a = train(&cfg, &d.join("a"), &["--seed", "7"]);
    let b = train(&cfg, &d.join("b"), &["--seed", "7"]);
    assert_eq!(metrics_without_time(&a), metrics_without_time(&b));
    assert_eq!(
        std::fs::read_to_string(a.join("eval.jsonl")).unwrap(),
        std::fs::read_to_string(b.join("eval.jsonl")).unwrap()
    );
    // The thread count changes nothing but speed (enough rows for several learner chunks).
    let big = ["--set", "train.envs=6", "--set", "train.steps=24", "--set", "train.epochs=2"];
    let with = |name: &str, threads: &str| {
        let mut args = big.to_vec();
        args.extend(["--set", threads]);
        train(&cfg, &d.join(name), &args)
    };
    let one = with("one", "train.threads=1");
    let two = with("two", "train.threads=2");
    let three = with("three", "train.threads=3");
    assert_eq!(metrics_without_time(&one), metrics_without_time(&two));
    assert_eq!(metrics_without_time(&one), metrics_without_time(&three));
    let c = train(&cfg, &d.join("c"), &["--seed", "8"]);
    assert_ne!(metrics_without_time(&a), metrics_without_time(&c));
}

#[test]
fn resume_continues_the_same_curve() {
    let d = scratch("resume");
    let cfg = write_config(&d, "tiny.toml", TINY);
    let full = train(&cfg, &d.join("full"), &[]);
    // Stop after 2 epochs, then resume to 4.
    let part = train(&cfg, &d.join("part"), &["--set", "train.epochs=2"]);
    assert_eq!(metrics_without_time(&part).len(), 2);
    // Run folders written before `model.arch` existed hold no such key: they resume as the
    // transformer.
    let stored = std::fs::read_to_string(part.join("config.toml")).unwrap();
    assert!(stored.contains("arch = \"transformer\""), "{stored}");
    std::fs::write(part.join("config.toml"), stored.replace("arch = \"transformer\"\n", "")).unwrap();
    let o = srsv(&["train", "--resume", part.to_str().unwrap(), "--set", "train.epochs=4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(metrics_without_time(&part), metrics_without_time(&full));
    // Resuming a finished run does nothing new; changing anything but the schedule is refused.
    let o = srsv(&["train", "--resume", part.to_str().unwrap(), "--set", "ppo.lr=1e-3"]);
    assert_bad_input(&o, &["ppo.lr", "resuming"]);
}

#[test]
fn bad_training_input_gets_one_line_and_writes_nothing() {
    let d = scratch("bad_input");
    let runs = d.join("runs");
    let r = runs.to_str().unwrap();
    let missing = d.join("nope.toml");
    assert_bad_input(&srsv(&["train", "--config", missing.to_str().unwrap(), "--runs", r]), &["nope.toml"]);
    let syntax = write_config(&d, "syntax.toml", "[ppo]\nlr = = 3\n");
    assert_bad_input(&srsv(&["train", "--config", syntax.to_str().unwrap(), "--runs", r]), &["syntax.toml:2:"]);
    let unknown = write_config(&d, "unknown.toml", "[ppo]\nlearning_rate = 3\n");
    assert_bad_input(
        &srsv(&["train", "--config", unknown.to_str().unwrap(), "--runs", r]),
        &["unknown.toml:2:", "learning_rate"],
    );
    let typed = write_config(&d, "typed.toml", "[train]\nepochs = \"many\"\n");
    assert_bad_input(&srsv(&["train", "--config", typed.to_str().unwrap(), "--runs", r]), &["typed.toml:2:", "many"]);
    let range = write_config(&d, "range.toml", "[ppo]\nclip = 2.0\n");
    assert_bad_input(&srsv(&["train", "--config", range.to_str().unwrap(), "--runs", r]), &["ppo.clip", "2"]);
    let ok = write_config(&d, "tiny.toml", TINY);
    assert_bad_input(
        &srsv(&["train", "--config", ok.to_str().unwrap(), "--runs", r, "--set", "ppo.lr.fast=1"]),
        &["ppo.lr.fast"],
    );
    assert_bad_input(
        &srsv(&["train", "--config", ok.to_str().unwrap(), "--runs", r, "--set", "model.valu=\"mat\""]),
        &["valu"],
    );
    // An architecture without a decoder has no appended-token value.
    assert_bad_input(
        &srsv(&["train", "--config", ok.to_str().unwrap(), "--runs", r, "--set", "model.arch=\"enc\""]),
        &["model.arch", "enc", "model.value = \"mat\""],
    );
    assert_bad_input(
        &srsv(&["train", "--config", ok.to_str().unwrap(), "--runs", r, "--set", "model.arch=\"cnn\""]),
        &["cnn"],
    );
    assert_bad_input(&srsv(&["train", "--resume", d.to_str().unwrap()]), &["not a run folder"]);
    assert!(!runs.exists(), "no run folder was created");
    assert_bad_input(&srsv(&["config", "show", "--config", range.to_str().unwrap()]), &["ppo.clip"]);
}

#[test]
fn a_checkpoint_refuses_an_env_of_another_shape() {
    let d = scratch("mismatch");
    let cfg = write_config(&d, "tiny.toml", &TINY.replace("epochs = 4", "epochs = 1"));
    let run = train(&cfg, &d.join("runs"), &[]);
    let o = srsv(&["eval", "--checkpoint", run.to_str().unwrap(), "--set", "env.neighbours=4", "--episodes", "1"]);
    assert_bad_input(&o, &["observations of width 82", "gives width 62"]);
    assert_bad_input(&srsv(&["eval", "--checkpoint", run.to_str().unwrap(), "--agents", "8,0"]), &["--agents"]);
    // A run whose config was edited to another observation width cannot resume.
    let text = std::fs::read_to_string(run.join("config.toml")).unwrap().replace("neighbours = 8", "neighbours = 4");
    std::fs::write(run.join("config.toml"), text).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=2"]);
    assert_bad_input(&o, &["obs_dim"]);
}

#[test]
fn config_show_prints_the_resolved_config() {
    let o = srsv(&[
        "config",
        "show",
        "--config",
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quickstart.toml"),
        "--set",
        "ppo.lr=3e-4",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("lr = 0.0003") && out.contains("[env]") && out.contains("huber_delta"), "{out}");
}

/// MAPPO and rMAPPO train, resume and evaluate from 8 to 1024 cars (the shared actor reads
/// only each car's observation); their config keeps no `[model]` section.
#[test]
fn mappo_rmappo_and_a2po_train_with_8_cars_and_act_with_1024() {
    for algo in ["mappo", "rmappo", "a2po"] {
        let d = scratch(&format!("cli_{algo}_1024"));
        let run = d.join("run");
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
            .args(["train", "--config", "configs/dubins8.toml", "--out", run.to_str().unwrap()])
            .args(["--set", &format!("algo.name=\"{algo}\""), "--set", "algo.chunk_len=8"])
            .args(if algo == "a2po" { &["--set", "algo.recurrent=true"][..] } else { &[] })
            .args(["--set", "train.epochs=2", "--set", "train.envs=2", "--set", "train.steps=16"])
            .args(["--set", "eval.episodes=1", "--set", "train.threads=1"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        if algo == "mappo" {
            // chunk_len is rMAPPO's: refused for MAPPO, nothing written.
            assert_eq!(out.status.code(), Some(2), "{stderr}");
            assert!(stderr.contains("`algo.chunk_len`") && stderr.contains("\"mappo\""), "{stderr}");
            assert!(!run.exists());
            let out = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
                .args(["train", "--config", "configs/dubins8.toml", "--out", run.to_str().unwrap()])
                .args(["--set", "algo.name=\"mappo\"", "--set", "train.epochs=2", "--set", "train.envs=2"])
                .args(["--set", "train.steps=16", "--set", "eval.episodes=1", "--set", "train.threads=1"])
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        } else {
            assert!(out.status.success(), "{stderr}");
        }
        let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(config.contains(&format!("name = \"{algo}\"")) && !config.contains("[model]"), "{config}");
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
            .args(["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=3"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
            .args(["eval", "--checkpoint", run.to_str().unwrap(), "--agents", "8,1024", "--episodes", "1", "--json"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let agents: Vec<u64> =
            v["populations"].as_array().unwrap().iter().map(|r| r["agents"].as_u64().unwrap()).collect();
        assert_eq!(agents, [8, 1024], "{v}");
    }
}

/// A2PO with one policy per agent trains, resumes and evaluates with its 8 cars, and refuses
/// another population with one line, exit 2.
#[test]
fn a2po_separate_policies_act_only_with_their_population() {
    let d = scratch("cli_a2po_separate");
    let run = d.join("run");
    // An option A2PO does not have here (GRU chunks without a GRU): one line, exit 2, nothing written.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
        .args(["train", "--config", "configs/dubins8.toml", "--out", run.to_str().unwrap()])
        .args(["--set", "algo.name=\"a2po\"", "--set", "algo.chunk_len=4"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("`algo.chunk_len`") && stderr.contains("recurrent"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(!run.exists());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
        .args(["train", "--config", "configs/dubins8.toml", "--out", run.to_str().unwrap()])
        .args(["--set", "algo.name=\"a2po\"", "--set", "algo.shared_policy=false"])
        .args(["--set", "train.epochs=2", "--set", "train.envs=2", "--set", "train.steps=16"])
        .args(["--set", "eval.episodes=1", "--set", "train.threads=1"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let model = std::fs::read_to_string(run.join("checkpoints/latest/model.json")).unwrap();
    assert!(model.contains("\"agents\": 8"), "{model}");
    assert!(run.join("checkpoints/latest/critic_optim_agent7.bpk").is_file());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
        .args(["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=3"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let eval = |agents: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
            .args(["eval", "--checkpoint", run.to_str().unwrap(), "--agents", agents, "--episodes", "1", "--json"])
            .output()
            .unwrap()
    };
    let out = eval("8");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = eval("8,64");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("one policy per agent") && stderr.contains("not 64"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
}

/// `--set algo.name=...` works from any config: keys of the file that only another algorithm
/// reads are set aside with one warning line naming them.
#[test]
fn switching_the_algorithm_works_from_any_config() {
    for name in ["mat", "mappo", "a2po"] {
        let set = format!("algo.name=\"{name}\"");
        let o = srsv(&["config", "show", "--config", "configs/quickstart.toml", "--set", &set]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let warn: Vec<String> = stderr(&o).lines().filter(|l| l.contains("set aside")).map(String::from).collect();
        assert_eq!(warn.len(), 1, "{name}: {}", stderr(&o));
        assert!(warn[0].contains("model.value = \"srsv-prefix\""), "{}", warn[0]);
        assert!(stdout(&o).contains(&format!("name = \"{name}\"")), "{}", stdout(&o));
    }
}

/// `--unset KEY` removes a key of the file (it takes its default; with the algorithm switched
/// no warning is left), a whole section too; a key the file does not set is one line and exit 2,
/// and resuming cannot unset anything.
#[test]
fn unset_removes_a_key_of_the_file() {
    let show = |extra: &[&str]| srsv(&[&["config", "show", "--config", "configs/quickstart.toml"], extra].concat());
    let o = show(&["--unset", "model.value", "--set", "algo.name=\"mat\""]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("set aside"), "{}", stderr(&o));
    assert!(stdout(&o).contains("name = \"mat\""), "{}", stdout(&o));
    let ppo = |o: &Output| {
        let text = stdout(o);
        let start = text.find("[ppo]").unwrap();
        let len = text[start + 1..].find("\n[").unwrap();
        text[start..start + 1 + len].to_string()
    };
    assert!(ppo(&show(&[])).contains("epochs = 5  # the config file"));
    let o = show(&["--unset", "ppo"]);
    assert!(!ppo(&o).contains("the config file"), "{}", ppo(&o));
    assert_bad_input(&show(&["--unset", "model.valu"]), &["--unset model.valu", "does not set it"]);
    let d = scratch("unset_resume");
    let o = srsv(&["train", "--resume", d.to_str().unwrap(), "--unset", "model.value"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

/// The records of a TFRecord file (TensorBoard's event-file framing: u64 length, u32 masked
/// CRC of it, the data, u32 masked CRC of the data).
fn tfrecords(path: &Path) -> Vec<Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
        out.push(bytes[at + 12..at + 12 + len].to_vec());
        at += 12 + len + 4;
    }
    assert_eq!(at, bytes.len(), "{}: a truncated record", path.display());
    out
}

/// The scalars a run's event file must hold: each non-empty cell of `metrics.csv` but the
/// step and epoch, and each evaluation metric's mean and spread.
fn expected_scalars(run: &Path) -> usize {
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = metrics.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let cells: usize = lines
        .map(|l| {
            l.split(',').zip(&header).filter(|(v, c)| !v.is_empty() && **c != "epoch" && **c != "env_steps").count()
        })
        .sum();
    let evals: usize = std::fs::read_to_string(run.join("eval.jsonl"))
        .unwrap()
        .lines()
        .map(|l| 2 * serde_json::from_str::<serde_json::Value>(l).unwrap()["metrics"].as_object().unwrap().len())
        .sum();
    cells + evals
}

/// Trains the tiny config 2 epochs, plants a symlink where the event file is rebuilt, resumes
/// to 4 epochs: the run's folder.
fn tensorboard_run(d: &Path) -> PathBuf {
    let cfg = write_config(d, "tiny.toml", TINY);
    let run = train(&cfg, &d.join("runs"), &["--set", "train.epochs=2"]);
    let victim = d.join("victim.txt");
    std::fs::write(&victim, "keep").unwrap();
    std::os::unix::fs::symlink(&victim, run.join("tensorboard/.events.tmp")).unwrap();
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep", "the planted link was followed");
    run
}

/// Every run writes a TensorBoard event file holding each scalar of `metrics.csv` and
/// `eval.jsonl` once, also after a resume (the file is rebuilt from them, not appended to
/// twice); `train.tensorboard = false` writes none, and only that setting enters the stored
/// config (the configs and hashes of runs made before the key existed stay the same).
#[test]
fn tensorboard_events_hold_every_scalar_once_after_a_resume() {
    let d = scratch("tensorboard");
    let run = tensorboard_run(&d);
    let dir = run.join("tensorboard");
    let names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names, ["events.out.tfevents.srsv"], "{names:?}");
    let records = tfrecords(&dir.join("events.out.tfevents.srsv"));
    assert!(String::from_utf8_lossy(&records[0]).contains("brain.Event:2"), "the file version record first");
    assert_eq!(records.len(), 1 + expected_scalars(&run));
    assert!(!std::fs::read_to_string(run.join("config.toml")).unwrap().contains("tensorboard"));

    let cfg = write_config(&d, "tiny.toml", TINY);
    let off = train(&cfg, &d.join("off"), &["--set", "train.tensorboard=false", "--set", "train.epochs=1"]);
    assert!(!off.join("tensorboard").exists());
    assert!(std::fs::read_to_string(off.join("config.toml")).unwrap().contains("tensorboard = false"));
}

/// TensorBoard's own reader (`EventAccumulator`) reads a resumed run's event file back equal to
/// its `metrics.csv` and `eval.jsonl`. Needs a Python with TensorBoard in `SRSV_TB_PYTHON`:
/// `scripts/tensorboard-test.sh` installs one and runs this.
#[test]
#[ignore]
fn tensorboard_reads_the_run_back() {
    let python = std::env::var("SRSV_TB_PYTHON").expect("SRSV_TB_PYTHON: a python with tensorboard");
    let d = scratch("tensorboard_reader");
    let run = tensorboard_run(&d);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/tensorboard_check.py");
    let o = std::process::Command::new(&python).arg(&script).arg(&run).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success() && text.contains("tensorboard check passed"), "{text}");
}

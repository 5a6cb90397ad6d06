//! End-to-end tests of the SMAC-like env through the binary: `env info`, reference policies,
//! recording and rendering, benchmarks, and bad map input.

mod common;

use common::{assert_one_error_line, scratch, srsv, stderr, stdout};

#[test]
fn env_info_lists_smac_sizes_with_and_without_agent_id() {
    let o = srsv(&["env", "info", "--env", "smac", "--map", "3s5z,MMM2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows[0]["n_agents"], 8);
    assert_eq!(rows[0]["n_actions"], 14);
    assert_eq!(rows[0]["obs_smac"], 128);
    assert_eq!(rows[0]["obs_with_agent_id"], 136);
    assert_eq!(rows[0]["state"], 216);
    assert_eq!(rows[1]["obs_smac"], 176);
    assert_eq!(rows[1]["max_reward"], 1205.0);
}

#[test]
fn heuristic_beats_random_and_a_battle_renders() {
    let d = scratch("smac_eval");
    let rec = d.join("battle.jsonl");
    let eval = |policy: &str, record: bool| {
        let mut args = vec!["eval", "--env", "smac", "--map", "3m", "--policy", policy, "--episodes", "20", "--json"];
        if record {
            args.extend(["--record", rec.to_str().unwrap()]);
        }
        let o = srsv(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
        v["populations"][0]["metrics"].clone()
    };
    let heuristic = eval("heuristic", true);
    let random = eval("random", false);
    assert!(heuristic["win_rate"]["mean"].as_f64().unwrap() > random["win_rate"]["mean"].as_f64().unwrap());
    assert!(heuristic["return"]["mean"].as_f64().unwrap() <= 20.0 + 1e-3);
    let png = d.join("battle.png");
    let o = srsv(&["render", rec.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    let gif = d.join("battle.gif");
    let o = srsv(&["render", rec.to_str().unwrap(), "-o", gif.to_str().unwrap(), "--stride", "10", "--width", "300"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (w, h, frames) = common::gif_frames(&gif);
    assert_eq!((w, h), (300, 200));
    assert!(frames > 12, "{frames} frames");
}

#[test]
fn bad_smac_input_gets_one_line_and_exit_code_2() {
    let d = scratch("smac_bad");
    assert_one_error_line(&srsv(&["eval", "--env", "smac", "--map", "4m"]), &["4m", "unknown map"]);
    assert_one_error_line(&srsv(&["env", "info", "--env", "smac", "--set", "env.map=\"MMM3\""]), &["MMM3"]);
    let map = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/crates/srsv-envs/maps/3m.toml")).unwrap();
    let missing = d.join("missing.toml");
    std::fs::write(&missing, map.replace("limit = 60\n", "")).unwrap();
    let set = format!("env.map_file=\"{}\"", missing.display());
    assert_one_error_line(&srsv(&["env", "info", "--env", "smac", "--set", &set]), &["missing.toml", "limit"]);
    let outside = d.join("outside.toml");
    std::fs::write(&outside, map.replace("enemy_spawn = [23.0, 16.0]", "enemy_spawn = [31.9, 16.0]")).unwrap();
    let set = format!("env.map_file=\"{}\"", outside.display());
    assert_one_error_line(&srsv(&["env", "info", "--env", "smac", "--set", &set]), &["outside the walkable area"]);
    let unit = d.join("unit.toml");
    std::fs::write(&unit, map.replace("type = \"marine\"", "type = \"ultralisk\"")).unwrap();
    let set = format!("env.map_file=\"{}\"", unit.display());
    assert_one_error_line(&srsv(&["env", "info", "--env", "smac", "--set", &set]), &["ultralisk"]);
    assert_one_error_line(&srsv(&["eval", "--env", "smac", "--agents", "5"]), &["3m has 3 agents"]);
}

#[test]
fn bench_env_runs_smac_maps() {
    let o = srsv(&[
        "bench",
        "env",
        "--env",
        "smac",
        "--map",
        "3m,2s3z",
        "--min-seconds",
        "0.01",
        "--threads",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[2]["env"], "smac/2s3z");
    assert!(rows.iter().all(|r| r["env_steps_per_s"].as_f64().unwrap() > 0.0));
}

#[test]
fn a_tiny_smac_run_trains_and_evaluates() {
    let d = scratch("smac_train");
    let cfg = d.join("smac.toml");
    std::fs::write(
        &cfg,
        "[env]\nname = \"smac\"\nmap = \"3m\"\n[model]\nn_embd = 16\n[ppo]\nepochs = 2\n[train]\nepochs = 2\nenvs = 2\nsteps = 10\neval_every = 2\n[eval]\nepisodes = 2\n",
    )
    .unwrap();
    let runs = d.join("runs");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let run = std::fs::read_dir(&runs).unwrap().next().unwrap().unwrap().path();
    let header = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert!(header.lines().next().unwrap().contains("win_rate,dead_ratio"), "{header}");
    let o = srsv(&["eval", "--checkpoint", run.to_str().unwrap(), "--episodes", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // New runs store SMAC's clock; evaluating on the other clock must be asked for.
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("timing = \"smac\""), "{config}");
    let ck = run.to_str().unwrap();
    let other = ["eval", "--checkpoint", ck, "--episodes", "2", "--json", "--set", "env.timing=\"smaclite\""];
    assert_one_error_line(&srsv(&other), &["env.timing", "\"smac\"", "--cross-timing"]);
    let o = srsv(&[&other[..], &["--cross-timing"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    // A run's config edited to the other clock does not resume: the checkpoint's env identity
    // holds its timing. Nothing is written.
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    std::fs::write(run.join("config.toml"), config.replace("timing = \"smac\"", "timing = \"smaclite\"")).unwrap();
    let metrics = std::fs::read(run.join("metrics.csv")).unwrap();
    let o = srsv(&["train", "--resume", ck, "--set", "train.epochs=3"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_one_error_line(&o, &["smaclite"]);
    assert_eq!(std::fs::read(run.join("metrics.csv")).unwrap(), metrics);
}

#[test]
fn a_run_stored_before_timing_existed_keeps_smaclites_clock() {
    let d = scratch("smac_old_run");
    let cfg = d.join("smac.toml");
    std::fs::write(
        &cfg,
        "[env]\nname = \"smac\"\nmap = \"3m\"\n[model]\nn_embd = 16\n[ppo]\nepochs = 1\n[train]\nepochs = 1\nenvs = 2\nsteps = 10\neval_every = 1\n[eval]\nepisodes = 1\n",
    )
    .unwrap();
    let runs = d.join("runs");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let run = std::fs::read_dir(&runs).unwrap().next().unwrap().unwrap().path();
    // Make it look like a run of the previous release: no `timing` in config or checkpoints.
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    std::fs::write(run.join("config.toml"), config.replace("timing = \"smac\"\n", "")).unwrap();
    for ck in std::fs::read_dir(run.join("checkpoints")).unwrap() {
        let state = ck.unwrap().path().join("state.json");
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
        v["env"].as_object_mut().unwrap().remove("timing");
        std::fs::write(&state, v.to_string()).unwrap();
    }
    let o = srsv(&["train", "--resume", run.to_str().unwrap(), "--set", "train.epochs=2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("timing = \"smaclite\""), "resuming keeps the old clock: {config}");
    let ck = run.to_str().unwrap();
    let o = srsv(&["eval", "--checkpoint", ck, "--episodes", "1", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let smac = ["eval", "--checkpoint", ck, "--episodes", "1", "--set", "env.timing=\"smac\""];
    assert_one_error_line(&srsv(&smac), &["trained with timing \"smaclite\""]);
}

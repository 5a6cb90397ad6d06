//! End-to-end tests of the `srsv` binary: env evaluation, recording, rendering, benchmarks and
//! the errors a user meets on bad input.

mod common;

use common::{assert_one_error_line, scratch, srsv, stderr, stdout};

#[test]
fn nominal_eval_reports_the_three_ratios_as_json() {
    let o = srsv(&["eval", "--env", "dubins", "--agents", "8,64", "--episodes", "3", "--seeds", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).expect("one JSON object");
    assert_eq!(v["seeds"], serde_json::json!([0, 1]));
    let pops = v["populations"].as_array().unwrap();
    assert_eq!(pops.len(), 2);
    for (p, n) in pops.iter().zip([8, 64]) {
        assert_eq!(p["agents"], n);
        assert_eq!(p["episodes"], 6);
        for m in ["reach_ratio", "safe_ratio", "success_ratio"] {
            let mean = p["metrics"][m]["mean"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&mean), "{m} = {mean}");
        }
        let reach = p["metrics"]["reach_ratio"]["mean"].as_f64().unwrap();
        let success = p["metrics"]["success_ratio"]["mean"].as_f64().unwrap();
        assert!(success <= reach + 1e-12);
    }
    // Same seed, same numbers.
    let again = srsv(&["eval", "--env", "dubins", "--agents", "8,64", "--episodes", "3", "--seeds", "2", "--json"]);
    let w: serde_json::Value = serde_json::from_str(stdout(&again).trim()).unwrap();
    assert_eq!(v["populations"][1]["metrics"], w["populations"][1]["metrics"]);
}

#[test]
fn table_output_has_one_row_per_population() {
    let o = srsv(&["eval", "--agents", "8,16", "--episodes", "2", "--policy", "random"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let rows: Vec<&str> = out.lines().filter(|l| l.starts_with("8 ") || l.starts_with("16 ")).collect();
    assert_eq!(rows.len(), 2, "{out}");
    assert!(out.contains("reach_ratio") && out.contains(" ± "), "{out}");
}

#[test]
fn record_then_render_svg_and_png() {
    let d = scratch("record_render");
    let rec = d.join("ep.jsonl");
    let o = srsv(&["eval", "--agents", "8", "--episodes", "1", "--record", rec.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&rec).unwrap();
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines[0]["type"], "header");
    assert_eq!(lines[0]["goals"].as_array().unwrap().len(), 8);
    assert_eq!(lines[1]["x"].as_array().unwrap().len(), 8);
    assert_eq!(lines.last().unwrap()["type"], "end");
    for ext in ["svg", "png"] {
        let img = d.join(format!("ep.{ext}"));
        let o = srsv(&["render", rec.to_str().unwrap(), "-o", img.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(std::fs::metadata(&img).unwrap().len() > 1000);
    }
    // Animated: a frame every 5 steps, the last step, and a second (4 frames at 4 fps) on it.
    let steps = lines.iter().filter(|l| l["type"] == "step").count();
    let gif = d.join("ep.gif");
    let args = ["render", rec.to_str().unwrap(), "-o", gif.to_str().unwrap(), "--stride", "5", "--fps", "4"];
    let o = srsv(&[&args[..], &["--width", "200", "--trail", "10"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let shown = steps.div_ceil(5) + usize::from((steps - 1) % 5 != 0);
    assert_eq!(common::gif_frames(&gif), (200, 240, shown + 4));
    let o = srsv(&[&args[..], &["--width", "20"]].concat());
    assert_one_error_line(&o, &["--width 20"]);
}

#[test]
fn malformed_recording_is_refused_without_output() {
    let d = scratch("bad_recording");
    let rec = d.join("bad.jsonl");
    std::fs::write(&rec, "{\"type\":\"step\"}\n").unwrap();
    let img = d.join("bad.svg");
    let o = srsv(&["render", rec.to_str().unwrap(), "-o", img.to_str().unwrap()]);
    assert_one_error_line(&o, &["bad.jsonl:1", "header"]);
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1, "only the input is left");
}

#[test]
fn bad_env_input_gets_one_line_and_exit_code_2() {
    assert_one_error_line(&srsv(&["eval", "--env", "nope"]), &["nope", "dubins"]);
    assert_one_error_line(&srsv(&["eval", "--agents", "8,0"]), &["--agents"]);
    assert_one_error_line(&srsv(&["eval", "--agents", "eight"]), &["eight"]);
    assert_one_error_line(&srsv(&["eval", "--set", "env.area=-3"]), &["env.area", "-3"]);
    assert_one_error_line(&srsv(&["eval", "--set", "env.obstacle_size=[0.5, 0.1]"]), &["obstacle_size"]);
    assert_one_error_line(&srsv(&["eval", "--set", "env.wheels=4"]), &["wheels"]);
    assert_one_error_line(&srsv(&["eval", "--policy", "clever"]), &["clever"]);
    let o = srsv(&["eval", "--set", "env.area=0.3", "--set", "env.placement_restarts=1"]);
    assert_one_error_line(&o, &["area 0.3", "too small"]);
}

#[test]
fn a_failed_eval_leaves_no_recording() {
    let d = scratch("failed_record");
    let rec = d.join("ep.jsonl");
    let o = srsv(&[
        "eval",
        "--set",
        "env.area=0.3",
        "--set",
        "env.placement_restarts=1",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 0);
}

#[test]
fn bench_env_prints_json_rows_for_both_thread_counts() {
    let o = srsv(&["bench", "env", "--agents", "8,32", "--min-seconds", "0.01", "--threads", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 4);
    assert!(rows.iter().all(|r| r["agent_steps_per_s"].as_f64().unwrap() > 0.0));
    assert_eq!(rows[0]["threads"], 1);
    assert_eq!(rows[1]["threads"], 2);
}

/// `srsv bench init` times the orthogonal init against the loop it replaced and finds the same
/// bits; a bad shape is one line and exit 2.
#[test]
fn bench_init_checks_the_bits_against_the_textbook_loop() {
    let o = srsv(&[
        "bench",
        "init",
        "--shapes",
        "40x33,33x70",
        "--networks",
        "32x1",
        "--reps",
        "1",
        "--threads",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 3, "{}", stdout(&o));
    for r in &rows[..2] {
        assert_eq!(r["identical"], true, "{r}");
        assert!(r["reference_s"].as_f64().unwrap() > 0.0 && r["speedup"].as_f64().unwrap() > 0.0, "{r}");
    }
    assert_eq!(rows[2]["what"], "network");
    let bad = srsv(&["bench", "init", "--shapes", "40x"]);
    assert_eq!(bad.status.code(), Some(2));
    assert_eq!(stderr(&bad).trim().lines().count(), 1, "{}", stderr(&bad));
    assert!(stderr(&bad).contains("--shapes"), "{}", stderr(&bad));
}

/// Every subcommand's help shows an example, `srsv --help` lists the exit codes, `train` shows
/// `--config` / `--resume` as the required choice and enum-like options list their values.
#[test]
fn every_subcommand_helps_with_an_example() {
    let top = srsv(&["--help"]);
    assert!(stdout(&top).contains("Exit codes:") && stdout(&top).contains("2    bad input"), "{}", stdout(&top));
    for sub in [
        &["train"][..],
        &["sweep"],
        &["paper"],
        &["bench"],
        &["env"],
        &["config"],
        &["eval"],
        &["render"],
        &["plot"],
        &["report"],
        &["sweep", "run"],
        &["sweep", "slurm"],
        &["sweep", "task"],
        &["sweep", "status"],
        &["sweep", "archive"],
        &["paper", "run"],
        &["paper", "report"],
        &["paper", "list"],
        &["paper", "summary"],
        &["bench", "env"],
        &["bench", "decode"],
        &["bench", "train-step"],
        &["bench", "train"],
        &["bench", "init"],
        &["env", "info"],
        &["env", "maps"],
        &["config", "show"],
    ] {
        let mut args = sub.to_vec();
        args.push("--help");
        let o = srsv(&args);
        assert!(o.status.success(), "{sub:?}: {}", stderr(&o));
        assert!(stdout(&o).contains("Example"), "{sub:?} has no example:\n{}", stdout(&o));
    }
    // The examples of the commands that only read run as written (one told `--set agents=1024`
    // where `env.agents` is the key).
    for sub in [&["env", "info"][..], &["env", "maps"], &["config", "show"], &["paper", "list"]] {
        let mut args = sub.to_vec();
        args.push("--help");
        let help = stdout(&srsv(&args));
        let examples: Vec<&str> = help.lines().filter_map(|l| l.trim().strip_prefix("srsv ")).collect();
        assert!(!examples.is_empty(), "{sub:?}: {help}");
        for ex in examples {
            assert!(!ex.contains(['\'', '"']), "{sub:?}: split on spaces: {ex}");
            let o = srsv(&ex.split_whitespace().collect::<Vec<_>>());
            assert!(o.status.success(), "`srsv {ex}`: {}", stderr(&o));
        }
    }
    let train = stdout(&srsv(&["train", "--help"]));
    assert!(train.contains("<--config <FILE>|--resume <RUN_DIR>>"), "{train}");
    let report = stdout(&srsv(&["report", "--help"]));
    assert!(report.contains("[possible values: md, latex, csv]"), "{report}");
}

/// `srsv env maps` lists every built-in SMAC map with its sides and size.
#[test]
fn env_maps_lists_the_smac_maps_with_their_sizes() {
    let o = srsv(&["env", "maps"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for m in ["smac/3m ", "smac/3s5z ", "smac/MMM2 ", "smac/8m_vs_9m ", "smac/27m_vs_30m "] {
        assert!(text.contains(m), "{m} missing:\n{text}");
    }
    assert!(text.contains("3 stalker + 5 zealot") && text.contains("32 x 32"), "{text}");
    let json = stdout(&srsv(&["env", "maps", "--json"]));
    assert_eq!(json.lines().count(), 11, "{json}");
}

/// `srsv bench train` runs outside the repository (its default config is built in).
#[test]
fn bench_train_runs_outside_the_repository() {
    let d = scratch("bench_outside");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_srsv"))
        .args(["bench", "train", "--epochs", "1", "--algos", "mappo", "--json"])
        .args(["--set", "train.envs=2", "--set", "train.steps=8", "--set", "ppo.minibatches=1"])
        .current_dir(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("\"mappo\""), "{}", stdout(&o));
}

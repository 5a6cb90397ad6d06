//! Sweeps, indexes, run folders and Slurm scripts that cannot be turned against their own
//! folders: hostile labels, edited index files and configs, foreign files in a run folder and
//! hostile Slurm values are refused in one line (exit 2), and nothing outside what a command
//! created is removed or run.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{assert_one_error_line, scratch, srsv, stderr, stdout};

const BASE: &str = "[env]\nname = \"dubins\"\nagents = 2\n[train]\nepochs = 1\nenvs = 2\nsteps = 8\neval_every = 1\n[eval]\nepisodes = 1\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A one-point sweep file (`[[points]]` label `a`, seed 1) beside its base config.
fn one_point(d: &Path) -> PathBuf {
    write(d, "base.toml", BASE);
    write(
        d,
        "s.toml",
        "[sweep]\nname = \"s\"\nconfig = \"base.toml\"\n[[points]]\nlabel = \"a\"\n[axes]\n\"train.seed\" = [1]\n[eval]\nepisodes = 1\n",
    )
}

/// Prepares the sweep folder `out` without training anything (a Slurm dry run writes the index,
/// the stored configs and the scripts).
fn prepare(file: &Path, out: &Path) {
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

fn edit_index(out: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = out.join("index.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

fn listing(d: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    v.sort();
    v
}

#[test]
fn dot_labels_are_refused_and_nothing_is_removed() {
    for (k, label) in ["..", ".", ".hidden"].iter().enumerate() {
        let d = scratch(&format!("ps_label_{k}"));
        write(&d, "base.toml", BASE);
        write(&d, "keep.txt", "a file the sweep does not own");
        let file = write(
            &d,
            "s.toml",
            &format!(
                "[sweep]\nconfig=\"base.toml\"\n[[points]]\nlabel=\"a\"\n[[points]]\nlabel=\"{label}\"\n[eval]\nepisodes=1\n"
            ),
        );
        let before = listing(&d);
        // The reproduction: the sweep folder is the folder holding other files.
        let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", d.to_str().unwrap()]);
        assert_one_error_line(&o, &["s.toml", "label", "'.'"]);
        assert_eq!(listing(&d), before, "label {label:?}: the folder changed");
    }
}

#[test]
fn labels_that_are_not_one_plain_name_are_refused_not_rewritten() {
    // Each used to become a point by rewriting its characters to `-` (`a/b` trained as `a-b`,
    // `-h` made the Slurm task print its help and end "done").
    for (k, label) in ["a/b", "/tmp/x", "a b", "-h", "$(touch pwned)"].iter().enumerate() {
        let d = scratch(&format!("ps_badlabel_{k}"));
        write(&d, "base.toml", BASE);
        let file = write(
            &d,
            "s.toml",
            &format!("[sweep]\nconfig=\"base.toml\"\n[[points]]\nlabel={label:?}\n[eval]\nepisodes=1\n"),
        );
        let (f, out) = (file.to_str().unwrap(), d.join("out"));
        let o_ = out.to_str().unwrap();
        for args in [vec!["sweep", "run", f, "--out", o_], vec!["sweep", "slurm", f, "--out", o_, "--dry-run"]] {
            let o = srsv(&args);
            assert_one_error_line(&o, &["s.toml", "points[0].label"]);
            assert!(!out.exists(), "label {label:?}: {args:?} created the sweep folder");
        }
        assert!(!d.join("pwned").exists());
    }
}

#[test]
fn a_sweep_does_not_move_into_a_foreign_folder_and_its_array_task_runs() {
    let d = scratch("ps_foreign_out");
    let file = one_point(&d);
    let foreign = d.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    write(&foreign, "keep.txt", "someone else's");
    for cmd in ["run", "slurm"] {
        let mut args = vec!["sweep", cmd, file.to_str().unwrap(), "--out", foreign.to_str().unwrap()];
        if cmd == "slurm" {
            args.push("--dry-run");
        }
        let o = srsv(&args);
        assert_one_error_line(&o, &["foreign", "not a sweep folder", "keep.txt"]);
        assert_eq!(listing(&foreign), ["keep.txt"], "sweep {cmd} wrote into the foreign folder");
    }
    // The temporary files a kill during the first `prepare` leaves are the sweep's own.
    let killed = d.join("killed");
    std::fs::create_dir_all(&killed).unwrap();
    write(&killed, ".index.json.tmp", "{");
    write(&killed, ".sweep.toml.tmp", "[sw");
    prepare(&file, &killed);
    // A fresh folder works, and the array script's task (what Slurm runs) trains the point:
    // the point name comes after `--`, so no name can be read as an option.
    let out = d.join("out");
    prepare(&file, &out);
    let script = out.join("slurm/array-1.sbatch");
    let text = std::fs::read_to_string(&script).unwrap();
    assert!(text.contains("sweep task --threads 1 -- '"), "{text}");
    let task = Command::new("bash").arg(&script).env("SLURM_ARRAY_TASK_ID", "0").output().unwrap();
    assert!(task.status.success(), "{}", String::from_utf8_lossy(&task.stderr));
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("index.json")).unwrap()).unwrap();
    assert_eq!(index["points"][0]["state"], "done", "{index}");
    // A second run over the sweep's own folder is a resume, not a foreign folder.
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn counts_and_lists_a_probe_found_accepted_are_refused_in_one_line() {
    for (args, needle) in [
        (&["bench", "env", "--agents", "8", "--target-agents", "8", "--min-seconds", "inf"][..], "--min-seconds inf"),
        (&["bench", "env", "--agents", "8", "--target-agents", "8", "--min-seconds", "nan"][..], "--min-seconds NaN"),
        (&["bench", "env", "--agents", "8", "--target-agents", "0"][..], "--target-agents 0"),
        (&["bench", "decode", "--agents", "8", "--reps", "0"][..], "--reps 0"),
        (&["bench", "init", "--shapes", "8x8", "--networks", "", "--reps", "0"][..], "--reps 0"),
        (&["bench", "train-step", "--shapes", "8x2", "--reps", "0"][..], "--reps 0"),
        (&["bench", "train-step", "--shapes", "8x2", "--modes", "zzz"][..], "`zzz`"),
        (&["bench", "train", "--epochs", "0"][..], "--epochs 0"),
        (&["env", "info", "--env", "smac", "--map", ","][..], "an empty map name"),
        (&["env", "info", "--env", "smac", "--map", "3m,,8m"][..], "an empty map name"),
        // clap's own errors, one line with clap's tip.
        (&["train", "--bogus"][..], "'--bogus'"),
        (&["eval", "--seed", "-1"][..], "'-1'"),
        // What is missing or allowed stays in the line.
        (&["train"][..], "<--config <FILE>|--resume <RUN_DIR>>"),
        (&["report", "x", "--format", "xlsx"][..], "[possible values: md, latex, csv]"),
    ] {
        let o = srsv(args);
        assert_one_error_line(&o, &[needle]);
    }
    // Help and version still print in full, on stdout, with exit 0.
    let o = srsv(&["train", "--help"]);
    assert!(o.status.success() && stdout(&o).contains("Usage:"), "{}", stderr(&o));
}

#[test]
fn a_refused_report_eval_or_plot_leaves_every_file_as_it_was() {
    let d = scratch("ps_outputs_kept");
    let file = one_point(&d);
    let out = d.join("out");
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let run = out.join("runs/a_seed-1");
    // A curve metric no run has: refused before the report, the tidy CSVs or a curve is written
    // (they used to be written first, and the old ones lost).
    let (rep, tidy) = (write(&d, "rep.md", "old report"), d.join("tidy"));
    std::fs::create_dir_all(&tidy).unwrap();
    write(&tidy, "cells.csv", "old cells");
    let o = srsv(&[
        "report",
        out.to_str().unwrap(),
        "-o",
        rep.to_str().unwrap(),
        "--tidy",
        tidy.to_str().unwrap(),
        "--curves",
        d.join("cv").to_str().unwrap(),
        "--curve-metrics",
        "nosuch",
    ]);
    assert_one_error_line(&o, &["--curve-metrics", "no evaluation of `nosuch`"]);
    assert_eq!(std::fs::read_to_string(&rep).unwrap(), "old report");
    assert_eq!(std::fs::read_to_string(tidy.join("cells.csv")).unwrap(), "old cells");
    assert!(!d.join("cv").exists() && !stdout(&o).contains("wrote"));
    // A recording never lands in the run it evaluates.
    let config = std::fs::read(run.join("config.toml")).unwrap();
    let best = run.join("checkpoints/best");
    for (ckpt, target) in
        [(&run, "config.toml"), (&run, "metrics.csv"), (&best, "checkpoints/ep.jsonl"), (&best, "x.jsonl")]
    {
        let t = run.join(target);
        let o =
            srsv(&["eval", "--checkpoint", ckpt.to_str().unwrap(), "--episodes", "1", "--record", t.to_str().unwrap()]);
        assert_one_error_line(&o, &["--record", "inside the run it evaluates"]);
    }
    // Beside the run is fine.
    let beside = d.join("ep.jsonl");
    let o = srsv(&[
        "eval",
        "--checkpoint",
        best.to_str().unwrap(),
        "--episodes",
        "1",
        "--record",
        beside.to_str().unwrap(),
    ]);
    assert!(o.status.success() && beside.is_file(), "{}", stderr(&o));
    assert_eq!(std::fs::read(run.join("config.toml")).unwrap(), config);
    assert!(!run.join("checkpoints/ep.jsonl").exists());
    // A missing run folder among others is named as missing.
    let gone = d.join("nonexist");
    let o = srsv(&["plot", run.to_str().unwrap(), gone.to_str().unwrap(), "-o", d.join("c.png").to_str().unwrap()]);
    assert_one_error_line(&o, &["nonexist", "no such run folder"]);
    // A done point whose run folder is gone is not left out of a report silently.
    std::fs::rename(&run, d.join("moved")).unwrap();
    assert_one_error_line(&srsv(&["report", out.to_str().unwrap()]), &["a_seed-1", "its run folder is gone"]);
}

#[test]
fn huge_grids_are_refused_before_any_point_is_resolved() {
    let d = scratch("ps_huge");
    write(&d, "base.toml", BASE);
    // 2^64 points overflow a usize: refused in checked arithmetic, not a panic.
    let axes: String = (0..64).map(|i| format!("\"k{i}\" = [0, 1]\n")).collect();
    let file = write(&d, "wide.toml", &format!("[sweep]\nconfig = \"base.toml\"\n[axes]\n{axes}"));
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", d.join("o").to_str().unwrap()]);
    assert_one_error_line(&o, &["wide.toml", "more than 100000 points"]);
    // 100,001 points: refused by their count (the keys are not even valid config keys).
    let seeds: Vec<String> = (0..100_001).map(|s| s.to_string()).collect();
    let file = write(
        &d,
        "long.toml",
        &format!("[sweep]\nconfig = \"base.toml\"\n[axes]\n\"no.such_key\" = [{}]\n", seeds.join(",")),
    );
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", d.join("o").to_str().unwrap()]);
    assert_one_error_line(&o, &["long.toml", "100001", "more than 100000 points"]);
    assert!(!d.join("o").exists());
}

#[test]
fn an_edited_index_is_checked_before_it_is_acted_on() {
    let d = scratch("ps_index");
    let file = one_point(&d);
    let out = d.join("out");
    prepare(&file, &out);
    // A point renamed to a path outside the sweep: refused, the victim untouched, no log.
    let victim = d.join("victim");
    std::fs::create_dir_all(&victim).unwrap();
    write(&victim, "data.txt", "precious");
    let pristine = std::fs::read(out.join("index.json")).unwrap();
    edit_index(&out, |v| v["points"][0]["name"] = "../../victim".into());
    let o = srsv(&["sweep", "task", out.to_str().unwrap(), "../../victim", "--threads", "1"]);
    assert_one_error_line(&o, &["index.json", "points[0].name", "'.'"]);
    assert_eq!(listing(&victim), ["data.txt"]);
    assert!(!d.join("victim.log").exists() && !d.join("logs").exists());
    for args in [
        vec!["sweep", "status", out.to_str().unwrap()],
        vec!["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()],
    ] {
        assert_one_error_line(&srsv(&args), &["index.json", "points[0].name"]);
    }
    // A hash that is not a hash: one line, exit 2 (it panicked `sweep status` and `sweep run`).
    std::fs::write(out.join("index.json"), &pristine).unwrap();
    edit_index(&out, |v| v["file_sha256"] = "x".into());
    assert_one_error_line(&srsv(&["sweep", "status", out.to_str().unwrap()]), &["file_sha256", "not a SHA-256"]);
    assert_one_error_line(
        &srsv(&["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]),
        &["file_sha256", "not a SHA-256"],
    );
    // A job name that would end the #SBATCH line.
    std::fs::write(out.join("index.json"), &pristine).unwrap();
    edit_index(&out, |v| v["name"] = "s\ntouch pwned".into());
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run"]);
    assert_one_error_line(&o, &["index.json", "`name`"]);
    // `sweep task` checks the sweep file's copy against the index.
    std::fs::write(out.join("index.json"), &pristine).unwrap();
    std::fs::write(out.join("sweep.toml"), "[sweep]\n# edited\n").unwrap();
    let o = srsv(&["sweep", "task", out.to_str().unwrap(), "a_seed-1", "--threads", "1"]);
    assert_one_error_line(&o, &["sweep.toml", "the sweep folder was edited"]);
}

#[test]
fn an_edited_point_config_is_refused_and_foreign_files_are_left_alone() {
    let d = scratch("ps_config");
    let file = one_point(&d);
    let out = d.join("out");
    prepare(&file, &out);
    let cfg = out.join("configs/a_seed-1.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replace("epochs = 1\n", "epochs = 2\n")).unwrap();
    let run = || srsv(&["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let o = run();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let st: serde_json::Value =
        serde_json::from_str(&stdout(&srsv(&["sweep", "status", out.to_str().unwrap(), "--json"]))).unwrap();
    assert_eq!(st["points"][0]["state"], "failed");
    assert!(st["points"][0]["error"].as_str().unwrap().contains("was edited"), "{st}");
    assert!(!out.join("runs/a_seed-1").exists(), "an edited config was trained");
    // Restored, but the run folder holds a file nobody's training wrote: it is not removed.
    std::fs::write(&cfg, &text).unwrap();
    let run_dir = out.join("runs/a_seed-1");
    std::fs::create_dir_all(run_dir.join("checkpoints")).unwrap();
    write(&run_dir, "notes.txt", "mine");
    let o = run();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("not removed") && stderr(&o).contains("notes.txt"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(run_dir.join("notes.txt")).unwrap(), "mine");
    // A folder a killed training left before its config (empty checkpoints/, run.lock): it
    // trained nothing, so it is replaced and the point trains.
    std::fs::remove_file(run_dir.join("notes.txt")).unwrap();
    write(&run_dir, "run.lock", "");
    let o = run();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(run_dir.join("final_eval.json").is_file());
}

#[test]
fn hostile_slurm_values_are_refused_and_paths_are_quoted() {
    let d = scratch("ps_slurm");
    let file = one_point(&d);
    let out = d.join("out");
    for (flag, value) in [
        ("--partition", "gpu\ntouch pwned"),
        ("--partition", "gpu;touch pwned"),
        ("--time", "1:00:00 && touch pwned"),
        ("--time", "1:00:00\ntouch pwned"),
        ("--mem", "8G\ntouch pwned"),
        ("--mem", "$(touch pwned)"),
        // Slurm's --signal takes 0-65535 seconds: sbatch would refuse the script.
        ("--signal-lead", "99999999"),
    ] {
        let o =
            srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run", flag, value]);
        assert_one_error_line(&o, &[flag]);
        assert!(!out.join("slurm").exists(), "{flag} {value:?}: a script was written");
    }
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", d.join("a\nb").to_str().unwrap(), "--dry-run"]);
    assert_one_error_line(&o, &["--out", "control character"]);
    // A sweep folder whose path has a space, quotes, `#`, `%`, `$(...)` and a backtick: the
    // scripts are valid bash, the #SBATCH lines quote it for sbatch's parser, and running the
    // report script (what Slurm would run) executes nothing but srsv, in that folder.
    let hostile = d.join("we ird#1 %j \"q\" 'x' $(touch pwned) `touch pwned2`");
    let o = srsv(&[
        "sweep",
        "slurm",
        file.to_str().unwrap(),
        "--out",
        hostile.to_str().unwrap(),
        "--dry-run",
        "--mem",
        "1G",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for script in ["array-1.sbatch", "report-1.sbatch"] {
        let path = hostile.join("slurm").join(script);
        let text = std::fs::read_to_string(&path).unwrap();
        let out_line = text.lines().find(|l| l.starts_with("#SBATCH --output=")).unwrap();
        assert!(out_line.starts_with("#SBATCH --output=\"/") && out_line.ends_with(".out\""), "{out_line}");
        assert!(out_line.contains("#1 %%j \\\"q\\\""), "{out_line}");
        let syntax = Command::new("bash").arg("-n").arg(&path).output().unwrap();
        assert!(syntax.status.success(), "{script}: {}", String::from_utf8_lossy(&syntax.stderr));
    }
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", hostile.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = Command::new("bash").arg(hostile.join("slurm/report-1.sbatch")).current_dir(&d).output().unwrap();
    assert!(report.status.success(), "{}", String::from_utf8_lossy(&report.stderr));
    assert!(hostile.join("status.txt").is_file() && hostile.join("report.md").is_file());
    assert!(!d.join("pwned").exists() && !d.join("pwned2").exists(), "the report script ran an embedded command");
}

#[test]
fn output_paths_and_resources_fail_in_one_line_naming_them() {
    let d = scratch("ps_paths");
    let missing = d.join("missing-dir");
    let cfg = write(&d, "run.toml", BASE);
    let run = d.join("run");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = run.to_str().unwrap();
    let png = missing.join("x.png");
    assert_one_error_line(&srsv(&["plot", r, "-o", png.to_str().unwrap()]), &["missing-dir/x.png", "does not exist"]);
    let md = missing.join("r.md");
    assert_one_error_line(&srsv(&["report", r, "-o", md.to_str().unwrap()]), &["missing-dir/r.md", "does not exist"]);
    let rec = missing.join("sub/ep.jsonl");
    let o = srsv(&["eval", "--checkpoint", r, "--episodes", "1", "--record", rec.to_str().unwrap()]);
    assert_one_error_line(&o, &["missing-dir/sub/ep.jsonl", "does not exist"]);
    // A model.json with absurd sizes is refused before anything is allocated (it aborted on a
    // 512 TB allocation).
    let model = run.join("checkpoints/best/model.json");
    let text = std::fs::read_to_string(&model).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["obs_dim"] = serde_json::json!(1_000_000_000_000u64);
    std::fs::write(&model, v.to_string()).unwrap();
    let o = srsv(&["eval", "--checkpoint", r, "--episodes", "1"]);
    assert_one_error_line(&o, &["model.json", "`obs_dim` = 1000000000000"]);
    v["obs_dim"] = serde_json::json!(1 << 20);
    v["n_embd"] = serde_json::json!(4096);
    std::fs::write(&model, v.to_string()).unwrap();
    assert_one_error_line(&srsv(&["eval", "--checkpoint", r, "--episodes", "1"]), &["model.json", "weights: at most"]);
    std::fs::write(&model, &text).unwrap();
    // A missing config: its OS error once.
    let nope = d.join("nope.toml");
    let o = srsv(&["train", "--config", nope.to_str().unwrap()]);
    assert_one_error_line(&o, &["nope.toml"]);
    assert_eq!(stderr(&o).matches("No such file").count(), 1, "{}", stderr(&o));
    // An endless input file is refused after the size limit, not read forever.
    assert_one_error_line(&srsv(&["train", "--config", "/dev/zero"]), &["/dev/zero", "MiB"]);
    // An array where a section is expected.
    for set in ["train=[]", "ppo=[0.7]"] {
        let o = srsv(&["config", "show", "--config", cfg.to_str().unwrap(), "--set", set]);
        assert_one_error_line(&o, &[set, "is a section"]);
    }
    // Folders where files belong and files where folders belong: exit 2, one line.
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", cfg.to_str().unwrap()]);
    assert_one_error_line(&o, &["--runs", "not a folder"]);
    std::fs::remove_file(run.join("run.lock")).unwrap();
    std::fs::create_dir(run.join("run.lock")).unwrap();
    let o = srsv(&["train", "--resume", r, "--set", "train.epochs=2"]);
    assert_one_error_line(&o, &["run.lock", "not a file"]);
    std::fs::remove_dir(run.join("run.lock")).unwrap();
    // Seeds that would wrap, and a long value quoted at most in part.
    let o = srsv(&[
        "eval",
        "--env",
        "dubins",
        "--agents",
        "2",
        "--episodes",
        "1",
        "--seed",
        "18446744073709551615",
        "--seeds",
        "2",
    ]);
    assert_one_error_line(&o, &["--seed 18446744073709551615", "overflows"]);
    let long = format!("train.device=\"{}\"", "x".repeat(5000));
    let o = srsv(&["config", "show", "--config", cfg.to_str().unwrap(), "--set", &long]);
    assert_one_error_line(&o, &["train.device", "(5000 bytes)"]);
    assert!(stderr(&o).len() < 400, "the whole value was echoed: {} bytes", stderr(&o).len());
    // A final-evaluation population the env refuses is refused before any point trains.
    let sweep =
        write(&d, "agents.toml", "[sweep]\nconfig = \"run.toml\"\n[eval]\nagents = [2, 100000000]\nepisodes = 1\n");
    let o = srsv(&["sweep", "run", sweep.to_str().unwrap(), "--out", d.join("agents").to_str().unwrap()]);
    assert_one_error_line(&o, &["agents.toml", "`eval.agents` = 100000000"]);
    assert!(!d.join("agents").exists());
    // A run that fails before it writes anything leaves no folder, so the same --out works.
    let bad = d.join("bad");
    let infeasible = ["--set", "env.agents=64", "--set", "env.area=0.3"];
    for _ in 0..2 {
        let mut args = vec!["train", "--config", cfg.to_str().unwrap(), "--out", bad.to_str().unwrap()];
        args.extend(infeasible);
        assert_one_error_line(&srsv(&args), &["cannot place 64 cars", "area"]);
        assert!(!bad.exists(), "a failed start left its folder");
    }
}

/// Numbers that would make a drawing spin forever are refused in one line: a recording with a
/// radius of 1e30 or a map of size 0, a curve with values near ±1e308.
#[test]
fn absurd_numbers_are_refused_before_drawing() {
    let d = scratch("ps_draw");
    let bad = d.join("bad.jsonl");
    let png = d.join("ep.png");
    // One recorded episode of `env_args`, its header edited by `edit`, written to `bad`.
    let recorded_with = |env_args: &[&str], edit: &dyn Fn(&mut serde_json::Value)| {
        let rec = d.join("ep.jsonl");
        let mut args = vec!["eval", "--episodes", "1", "--record", rec.to_str().unwrap()];
        args.extend(env_args);
        let o = srsv(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&rec).unwrap();
        let (head, rest) = text.split_once('\n').unwrap();
        let mut h: serde_json::Value = serde_json::from_str(head).unwrap();
        edit(&mut h);
        std::fs::write(&bad, format!("{h}\n{rest}")).unwrap();
        srsv(&["render", bad.to_str().unwrap(), "-o", png.to_str().unwrap()])
    };
    let o = recorded_with(&["--env", "dubins", "--policy", "nominal", "--agents", "2"], &|h| {
        h["car_radius"] = serde_json::json!(1e30)
    });
    assert_one_error_line(&o, &["bad.jsonl:1", "car_radius"]);
    let o = recorded_with(&["--env", "smac", "--map", "3m", "--policy", "heuristic"], &|h| {
        h["size"] = serde_json::json!([0.0, 0.0])
    });
    assert_one_error_line(&o, &["bad.jsonl:1", "`size` = 0"]);
    assert!(!png.exists());
    // A curve near the largest f64.
    let cfg = write(&d, "run.toml", BASE);
    let run = d.join("run");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let evals = std::fs::read_to_string(run.join("eval.jsonl")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(evals.lines().next().unwrap()).unwrap();
    v["metrics"]["success_ratio"]["mean"] = serde_json::json!(1e308);
    std::fs::write(run.join("eval.jsonl"), format!("{v}\n")).unwrap();
    let o = srsv(&[
        "plot",
        run.to_str().unwrap(),
        "--source",
        "eval",
        "--metric",
        "success_ratio",
        "-o",
        png.to_str().unwrap(),
    ]);
    assert_one_error_line(&o, &["success_ratio", "too large to draw"]);
}

/// Every path of every subcommand that takes one (issue 35, item 9): a missing input, a folder
/// where a file is expected, a file where a folder is expected, a missing output folder and an
/// output folder nobody may write in (`/proc`, refused even to root) each give one line naming
/// the user's path, exit 2, before any work, and nothing is written anywhere.
#[test]
fn every_subcommand_names_a_bad_path_in_one_line_and_writes_nothing() {
    let d = scratch("ps_walk");
    let cfg = write(&d, "base.toml", BASE);
    let run = d.join("run");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rec = d.join("ep.jsonl");
    let o =
        srsv(&["eval", "--checkpoint", run.to_str().unwrap(), "--episodes", "1", "--record", rec.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let sweep = one_point(&d);
    let file = write(&d, "a-file", "x");
    let before = tree(&d);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (cfg, run, rec, sweep, file) = (s(&cfg), s(&run), s(&rec), s(&sweep), s(&file));
    let missing = s(&d.join("missing"));
    let in_missing = s(&d.join("missing/x.out"));
    let in_file = s(&d.join("a-file/x.out"));
    let dir = s(&d);
    let png = s(&d.join("x.png"));
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["train", "--config", &missing], &missing),
        (vec!["train", "--config", &dir], &dir),
        (vec!["train", "--resume", &missing], &missing),
        (vec!["train", "--config", &cfg, "--runs", &file], &file),
        (vec!["train", "--config", &cfg, "--runs", "/proc/srsv-runs"], "/proc/srsv-runs"),
        (vec!["train", "--config", &cfg, "--out", "/proc/srsv-run"], "/proc/srsv-run"),
        (vec!["train", "--config", &cfg, "--out", &in_file], "a-file"),
        (vec!["train", "--config", &cfg, "--runs", &in_missing, "--set", "train.threads=4096"], "train.threads = 4096"),
        (vec!["config", "show", "--config", &missing], &missing),
        (vec!["eval", "--checkpoint", &missing], &missing),
        (vec!["eval", "--checkpoint", &run, "--record", &in_missing], &in_missing),
        (vec!["eval", "--checkpoint", &run, "--record", "/proc/ep.jsonl"], "/proc/ep.jsonl"),
        (vec!["eval", "--checkpoint", &run, "--record", &dir], &dir),
        (vec!["plot", &missing, "-o", &png], &missing),
        (vec!["plot", &run, "-o", &in_missing], &in_missing),
        (vec!["plot", &run, "-o", "/proc/curves.png"], "/proc/curves.png"),
        (vec!["plot", &run, "-o", &dir], &dir),
        (vec!["render", &missing, "-o", "x.png"], &missing),
        (vec!["render", &rec, "-o", "/proc/ep.png"], "/proc/ep.png"),
        (vec!["render", &rec, "-o", &in_file], &in_file),
        (vec!["report", &missing], &missing),
        (vec!["report", &run, "-o", "/proc/r.md"], "/proc/r.md"),
        (vec!["report", &run, "-o", &in_missing], &in_missing),
        (vec!["report", &run, "--marl-eval", "/proc/m.json"], "/proc/m.json"),
        (vec!["report", &run, "--tidy", "/proc/tidy"], "/proc/tidy"),
        (vec!["report", &run, "--tidy", &in_file], &in_file),
        (vec!["report", &run, "--curves", "/proc/curves"], "/proc/curves"),
        (vec!["sweep", "run", &missing], &missing),
        (vec!["sweep", "run", &sweep, "--out", "/proc/sweep"], "/proc/sweep"),
        (vec!["sweep", "run", &sweep, "--out", &file], &file),
        (vec!["sweep", "status", &missing], &missing),
        (vec!["sweep", "slurm", &missing, "--dry-run"], &missing),
        (vec!["sweep", "slurm", &sweep, "--dry-run", "--out", "/proc/sweep"], "/proc/sweep"),
        (vec!["sweep", "task", &missing, "a_seed-1"], &missing),
    ];
    for (args, needle) in &cases {
        let o = srsv(args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{args:?}: one line, got {err}");
        assert!(lines[0].starts_with("error: ") && lines[0].contains(needle), "{args:?}: `{needle}` not in {err}");
        assert_eq!(tree(&d), before, "{args:?} wrote into the scratch folder");
    }
}

/// Every path under `d`, sorted.
fn tree(d: &Path) -> Vec<PathBuf> {
    fn walk(p: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(p).unwrap() {
            let e = e.unwrap().path();
            out.push(e.clone());
            if e.is_dir() && !e.is_symlink() {
                walk(&e, out);
            }
        }
    }
    let mut v = Vec::new();
    walk(d, &mut v);
    v.sort();
    v
}

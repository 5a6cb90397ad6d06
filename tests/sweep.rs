//! `srsv sweep run/status` and `srsv report` through the binary: a grid runs into fixed run
//! folders, a re-run skips done points, a signal stops every child and the next run resumes
//! them to the numbers of an uninterrupted sweep, failures keep their error line, edited sweep
//! files are refused, and the report's tables, curves and marl-eval export come out.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{assert_one_error_line, metrics_without_time, scratch, srsv, stderr, stdout};

const BASE: &str = "[env]\nname = \"dubins\"\nagents = 2\n[train]\nepochs = 3\nenvs = 2\nsteps = 16\neval_every = 1\n[eval]\nepisodes = 2\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn sweep_file(d: &Path, epochs: usize, extra: &str) -> PathBuf {
    write(d, "base.toml", BASE);
    write(
        d,
        "grid.toml",
        &format!(
            "[sweep]\nconfig = \"base.toml\"\n[set]\n\"train.epochs\" = {epochs}\n[[points]]\nlabel = \"srsv\"\n[[points]]\nlabel = \"mat\"\n\"model.value\" = \"mat\"\n{extra}[axes]\n\"train.seed\" = [1, 2]\n[eval]\nagents = [2, 4]\nepisodes = 2\n"
        ),
    )
}

fn status(dir: &Path) -> serde_json::Value {
    let o = srsv(&["sweep", "status", dir.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_str(&stdout(&o)).unwrap()
}

fn states(dir: &Path) -> Vec<String> {
    status(dir)["points"].as_array().unwrap().iter().map(|p| p["state"].as_str().unwrap().to_string()).collect()
}

const POINTS: [&str; 4] = ["srsv_seed-1", "srsv_seed-2", "mat_seed-1", "mat_seed-2"];

#[test]
fn a_sweep_runs_every_point_once_and_reports_it() {
    let d = scratch("sweep_grid");
    let file = sweep_file(&d, 3, "");
    let out = d.join("out");
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--jobs", "2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("4 done, 0 failed, 0 interrupted, 0 diverged, 0 pending"), "{}", stdout(&o));
    assert_eq!(states(&out), ["done"; 4]);
    for p in POINTS {
        let run = out.join("runs").join(p);
        let fe: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("final_eval.json")).unwrap()).unwrap();
        let pops: Vec<u64> =
            fe["populations"].as_array().unwrap().iter().map(|p| p["agents"].as_u64().unwrap()).collect();
        assert_eq!(pops, [2, 4], "{p}");
        assert_eq!(fe["seeds"], serde_json::json!([5000]), "the final evaluation's seed, not the selection one");
    }
    // The point is the experiment it names: same rows as training its config directly.
    let direct = d.join("direct");
    let cfg = out.join("configs").join("mat_seed-2.toml");
    let o = srsv(&["train", "--config", cfg.to_str().unwrap(), "--out", direct.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(metrics_without_time(&direct), metrics_without_time(&out.join("runs/mat_seed-2")));
    let run: Vec<String> =
        std::fs::read_to_string(out.join("runs/mat_seed-2/config.toml")).unwrap().lines().map(String::from).collect();
    assert!(run.iter().any(|l| l == "value = \"mat\""), "the mat point trains MAT");

    // Running it again starts nothing.
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("start "), "{}", stderr(&o));

    // The report: both tables in every format, curves, the marl-eval export.
    let dir = out.to_str().unwrap();
    let o = srsv(&["report", dir, "--metric", "reach_ratio"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = stdout(&o);
    assert!(md.contains("| agents | srsv | mat |") && md.contains("\n| 2 | ") && md.contains("\n| 4 | "), "{md}");
    assert!(md.contains("| group | reach_ratio >= 0.25 |") && md.contains("2/2"), "{md}");
    // By default the metric that picks `best` (DubinsCar's success ratio, not the reach ratio
    // every policy saturates); groups can be labelled.
    let o = srsv(&["report", dir, "--table", "population", "--label", "srsv=SrSv (K=1)"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("success_ratio by evaluation population"), "{}", stdout(&o));
    assert!(stdout(&o).contains("| agents | SrSv (K=1) | mat |"), "{}", stdout(&o));
    assert_one_error_line(&srsv(&["report", dir, "--label", "nope=x"]), &["--label nope=x", "groups: srsv, mat"]);
    // The seed-level statistics as tidy CSV: every seed's value and each cell over seeds.
    let tidy = d.join("tidy");
    let o = srsv(&["report", dir, "--table", "population", "--tidy", tidy.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let seeds = std::fs::read_to_string(tidy.join("seeds.csv")).unwrap();
    assert_eq!(seeds.lines().count(), 1 + 2 * 2 * 2, "2 groups x 2 populations x 2 seeds: {seeds}");
    let cells = std::fs::read_to_string(tidy.join("cells.csv")).unwrap();
    assert_eq!(cells.lines().next(), Some("table,group,column,mean,ci_low,ci_high,n,std,iqm"));
    for row in cells.lines().skip(1) {
        let f: Vec<&str> = row.split(',').collect();
        assert_eq!(f.len(), 9, "{row}");
        assert!(f[3..].iter().all(|x| x.parse::<f64>().is_ok()) && f[6] == "2", "{row}");
    }
    let status = srsv(&["sweep", "status", dir]);
    assert!(stdout(&status).contains("best success_ratio (epoch)"), "{}", stdout(&status));
    let o = srsv(&["report", dir, "--format", "latex", "--table", "population"]);
    assert!(o.status.success() && stdout(&o).contains("\\toprule"), "{}", stderr(&o));
    let o = srsv(&["report", dir, "--format", "csv", "--table", "srt"]);
    assert!(o.status.success() && stdout(&o).starts_with("group,"), "{}", stdout(&o));
    let curves = d.join("curves");
    let export = d.join("marl_eval.json");
    let o = srsv(&[
        "report",
        dir,
        "--curves",
        curves.to_str().unwrap(),
        "--band",
        "ci95",
        "--marl-eval",
        export.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(curves.join("success_ratio.png").is_file());
    let o = srsv(&[
        "report",
        dir,
        "--curves",
        curves.to_str().unwrap(),
        "--curve-format",
        "svg",
        "--curve-metrics",
        "reach_ratio",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read_to_string(curves.join("reach_ratio.svg")).unwrap().contains("<svg"));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&export).unwrap()).unwrap();
    let task = &v["dubins"]["2_cars"];
    assert_eq!(task["srsv"].as_object().unwrap().len(), 2, "two seeds per algorithm");
    assert_eq!(task["mat"]["seed_2"]["step_2"]["step_count"], 96);
    assert!(task["mat"]["seed_2"]["absolute_metrics"]["reach_ratio"].is_array());
    // Bad report input: one line, exit 2.
    assert_one_error_line(&srsv(&["report", dir, "--metric", "nope"]), &["--metric nope"]);
    assert_one_error_line(&srsv(&["report", d.to_str().unwrap()]), &["neither a sweep folder"]);
    // Runs of two envs: refused, not a table that silently drops one of them.
    let smac = d.join("smac");
    let o = srsv(&[
        "train",
        "--config",
        "configs/smac_3m.toml",
        "--out",
        smac.to_str().unwrap(),
        "--set",
        "train.epochs=1",
        "--set",
        "train.envs=1",
        "--set",
        "train.steps=16",
        "--set",
        "eval.episodes=1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_one_error_line(&srsv(&["report", dir, smac.to_str().unwrap()]), &["2 envs", "dubins", "smac"]);
}

fn run_sweep_in_background(file: &Path, out: &Path) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_srsv"))
        .args(["sweep", "run", file.to_str().unwrap(), "--jobs", "2", "--out", out.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn a_signal_stops_every_run_and_the_next_run_resumes_them_to_the_same_numbers() {
    let d = scratch("sweep_signal");
    let file = sweep_file(&d, 40, "");
    // The uninterrupted sweep, one run at a time (all cores each).
    let reference = d.join("reference");
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--jobs", "1", "--out", reference.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let interrupted = d.join("interrupted");
    let mut signals = 0;
    for sig in ["TERM", "INT", "KILL"] {
        let mut child = run_sweep_in_background(&file, &interrupted);
        // Wait until two points are training and have checkpoints.
        let t0 = Instant::now();
        loop {
            std::thread::sleep(Duration::from_millis(50));
            if let Some(s) = child.try_wait().unwrap() {
                panic!("the sweep ended before the signal: {s}");
            }
            let st = std::fs::read_to_string(interrupted.join("index.json")).ok();
            let running = st.as_deref().map_or(0, |s| s.matches("\"state\": \"running\"").count());
            // A point in the middle of its training (checkpointed, epochs left): not between
            // its last epoch and its final evaluation, where a SIGTERM stops no training.
            let progressed = POINTS.iter().any(|p| {
                let run = interrupted.join("runs").join(p);
                let epochs =
                    std::fs::read_to_string(run.join("metrics.csv")).map_or(0, |m| m.lines().count().max(1) - 1);
                run.join("checkpoints/latest/state.json").is_file()
                    && !run.join("final_eval.json").is_file()
                    && epochs < 30
            });
            if running == 2 && progressed {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "no point started");
        }
        let sigterms = || -> usize {
            POINTS
                .iter()
                .filter_map(|p| std::fs::read_to_string(interrupted.join("logs").join(format!("{p}.log"))).ok())
                .map(|l| l.matches("interrupted by SIGTERM").count())
                .sum()
        };
        let before = sigterms();
        assert!(Command::new("kill").args([&format!("-{sig}"), &child.id().to_string()]).status().unwrap().success());
        let status = child.wait().unwrap();
        match sig {
            "TERM" => assert_eq!(status.code(), Some(143)),
            "INT" => assert_eq!(status.code(), Some(130)),
            _ => assert_eq!(std::os::unix::process::ExitStatusExt::signal(&status), Some(9)),
        }
        signals += 1;
        // `status` reads a killed runner's running points as interrupted.
        let st = states(&interrupted);
        assert!(!st.iter().any(|s| s == "running"), "{st:?}");
        assert!(st.iter().any(|s| s == "interrupted"), "{st:?}");
        // Every child exits (a killed runner's children get SIGTERM from the kernel): their
        // run locks come free.
        let t0 = Instant::now();
        for p in POINTS {
            let run = interrupted.join("runs").join(p);
            if run.exists() {
                let f = std::fs::OpenOptions::new().write(true).open(run.join("run.lock")).unwrap();
                while f.try_lock().is_err() {
                    assert!(t0.elapsed() < Duration::from_secs(20), "{p} is still being trained after SIG{sig}");
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
        if sig != "INT" {
            assert!(sigterms() > before, "SIG{sig}: no run was stopped by a SIGTERM");
        }
    }
    assert_eq!(signals, 3);
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--jobs", "2", "--out", interrupted.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(states(&interrupted), ["done"; 4]);
    for p in POINTS {
        let a = metrics_without_time(&reference.join("runs").join(p));
        let b = metrics_without_time(&interrupted.join("runs").join(p));
        assert_eq!(a.len(), 40, "{p}: 40 epochs");
        assert_eq!(a, b, "{p}: the resumed point differs from the uninterrupted one");
        let fe = |r: &Path| std::fs::read_to_string(r.join("runs").join(p).join("final_eval.json")).unwrap();
        let strip = |s: String| {
            let mut v: serde_json::Value = serde_json::from_str(&s).unwrap();
            for pop in v["populations"].as_array_mut().unwrap() {
                pop["wall_s"] = serde_json::Value::Null;
            }
            v["policy"] = serde_json::Value::Null;
            v
        };
        assert_eq!(strip(fe(&reference)), strip(fe(&interrupted)), "{p}: final evaluation");
    }
}

#[test]
fn failed_points_keep_their_error_and_an_edited_sweep_is_refused() {
    let d = scratch("sweep_fail");
    // The gpu point fails at start on a CPU build (exit 2); the cpu one trains.
    write(&d, "base.toml", BASE);
    let grid = |seeds: &str| {
        format!(
            "[sweep]\nconfig = \"base.toml\"\n[[points]]\nlabel = \"cpu\"\n[[points]]\nlabel = \"gpu\"\n\"train.device\" = \"gpu\"\n[axes]\n\"train.seed\" = [{seeds}]\n[eval]\nepisodes = 2\n"
        )
    };
    let file = write(&d, "grid.toml", &grid("1"));
    let out = d.join("out");
    let run = || srsv(&["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    if cfg!(any(feature = "wgpu", feature = "cuda")) {
        return;
    }
    let o = run();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("1 of 2 points did not finish"), "{}", stderr(&o));
    let st = status(&out);
    let pts = st["points"].as_array().unwrap();
    assert_eq!(pts[0]["name"], "cpu_seed-1");
    assert_eq!(pts[0]["state"], "done");
    assert_eq!(pts[1]["state"], "failed");
    assert!(pts[1]["error"].as_str().unwrap().contains("built without a GPU backend"), "{}", pts[1]);
    let table = stdout(&srsv(&["sweep", "status", out.to_str().unwrap()]));
    assert!(
        table.contains("gpu_seed-1") && table.contains("failed") && table.contains("built without a GPU"),
        "{table}"
    );

    // A sweep file with new points: refused (exit 2), nothing changes; --extend runs only them.
    let before = std::fs::read_to_string(out.join("index.json")).unwrap();
    write(&d, "grid.toml", &grid("1, 2"));
    assert_one_error_line(&run(), &["edited", "new points: cpu_seed-2, gpu_seed-2", "--extend"]);
    assert_eq!(std::fs::read_to_string(out.join("index.json")).unwrap(), before);
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--extend"]);
    assert!(stderr(&o).contains("2 of 4 points did not finish"), "{}", stderr(&o));
    assert_eq!(states(&out), ["done", "done", "failed", "failed"]);
    // The same sweep moved (its base config's relative path rewritten) and commented: no
    // point changes, so the folder resumes and records the file it now comes from.
    std::fs::create_dir_all(d.join("moved")).unwrap();
    let text = format!("# moved\n{}", grid("1, 2").replace("\"base.toml\"", "\"../base.toml\""));
    let moved = write(&d.join("moved"), "grid.toml", &text);
    let o = srsv(&["sweep", "run", moved.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(stderr(&o).contains("2 of 4 points did not finish") && !stderr(&o).contains("edited"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(out.join("sweep.toml")).unwrap(), text);
    assert_eq!(states(&out), ["done", "done", "failed", "failed"]);
    // A bad sweep file: one line naming the file and the key.
    write(&d, "bad.toml", "[sweep]\nconfig = \"base.toml\"\n[axes]\n\"ppo.clip\" = [0.1, 2.0]\n");
    let o = srsv(&["sweep", "run", d.join("bad.toml").to_str().unwrap(), "--out", d.join("bad").to_str().unwrap()]);
    assert_one_error_line(&o, &["bad.toml", "point clip-2.0", "`ppo.clip` = 2"]);
    assert!(!d.join("bad").exists(), "a bad sweep file writes nothing");
}

/// A point whose training diverges (exit 3) is `diverged`, not `interrupted`: a rerun leaves it
/// alone (the same seed diverges the same way) unless `--retry-diverged`, and its error says
/// that no checkpoint exists instead of naming a last good epoch.
#[test]
fn a_diverged_point_is_diverged_and_a_rerun_leaves_it_alone() {
    let d = scratch("sweep_diverged");
    write(&d, "base.toml", &format!("{BASE}[ppo]\nlr = 1e30\nmax_grad_norm = 1e30\n"));
    let file =
        write(&d, "s.toml", "[sweep]\nconfig = \"base.toml\"\n[axes]\n\"train.seed\" = [1]\n[eval]\nepisodes = 1\n");
    let out = d.join("out");
    let run = |extra: &[&str]| {
        let mut args = vec!["sweep", "run", file.to_str().unwrap(), "--out", out.to_str().unwrap()];
        args.extend(extra);
        srsv(&args)
    };
    let o = run(&[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stdout(&o).contains("0 done, 0 failed, 0 interrupted, 1 diverged"), "{}", stdout(&o));
    let point = |out: &Path| status(out)["points"][0].clone();
    assert_eq!(point(&out)["state"], "diverged");
    let why = point(&out)["error"].as_str().unwrap().to_string();
    assert!(why.contains("first epoch, before any checkpoint") && !why.contains("hold epoch 0"), "{why}");
    let attempts = || -> u64 {
        let index: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("index.json")).unwrap()).unwrap();
        index["points"][0]["attempts"].as_u64().unwrap()
    };
    assert_eq!(attempts(), 1);
    let o = run(&[]);
    assert!(stderr(&o).contains("skip seed-1: it diverged"), "{}", stderr(&o));
    assert_eq!(attempts(), 1, "a rerun retried the diverged point");
    let o = run(&["--retry-diverged"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(attempts(), 2);
    assert_eq!(point(&out)["state"], "diverged");
}

/// marl-eval's own data check and aggregation accept the export (scripts/marl-eval-test.sh
/// installs marl-eval and runs this with SRSV_MARL_EVAL_PYTHON set).
#[test]
#[ignore = "needs marl-eval: scripts/marl-eval-test.sh"]
fn marl_eval_accepts_the_export() {
    let python = std::env::var("SRSV_MARL_EVAL_PYTHON").expect("SRSV_MARL_EVAL_PYTHON: a python with marl-eval");
    let d = scratch("sweep_marl_eval");
    let file = sweep_file(&d, 3, "");
    let out = d.join("out");
    let o = srsv(&["sweep", "run", file.to_str().unwrap(), "--jobs", "2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let export = d.join("export.json");
    assert!(srsv(&["report", out.to_str().unwrap(), "--marl-eval", export.to_str().unwrap()]).status.success());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/marl_eval.py");
    let run = |extra: &[&str]| {
        let o = Command::new(&python).arg(&script).arg(&export).args(extra).output().unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        assert!(o.status.success(), "{text}");
        text
    };
    assert!(run(&["--check"]).contains("data check passed"));
    let figs = d.join("figs");
    let text = run(&["--out", figs.to_str().unwrap()]);
    assert!(text.contains("IQM"), "{text}");
    assert!(
        figs.join("dubins_reach_ratio_aggregate.png").is_file() && figs.join("dubins_reach_ratio_curves.png").is_file()
    );
}

/// Every sweep file (configs/sweeps: the claim files' of both budgets and the others) resolves
/// — each point checked like a config file — and its Slurm array script is written: a typo in
/// the paper budget fails here, not hours into a cluster allocation.
#[test]
fn the_paper_sweep_files_resolve_and_write_their_slurm_scripts() {
    let d = scratch("paper_sweep_files");
    let files = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/sweeps");
    let mut checked = 0;
    for entry in std::fs::read_dir(&files).unwrap() {
        let file = entry.unwrap().path();
        if file.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let out = d.join(file.file_stem().unwrap());
        let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run"]);
        assert!(o.status.success(), "{}: {}", file.display(), stderr(&o));
        assert!(out.join("slurm/array-1.sbatch").is_file(), "{}", file.display());
        checked += 1;
    }
    // The claim files' sweep files: Table 1 (laptop 2, paper 1), Table 2 (1 per budget), Table 3
    // and w/o pi (laptop 2 on 3m, paper 3), the architectures (laptop 1, paper 1), SMAC 3s5z
    // (laptop 2), MMM2 (laptop 1, paper 2), 8m_vs_9m (paper 2), HalfCheetah (4 per budget), the
    // cross-check against the original MAT and rMAPPO (laptop 2 on 3m, 1 on 3s5z), SMAC's
    // difficulty (laptop 2: 3s5z against StarCraft II's enemy, the other maps against both); and
    // the seven others (HalfCheetah's MAPPO recipe among them).
    assert_eq!(checked, 3 + 2 + 5 + 2 + 2 + 3 + 2 + 8 + 3 + 2 + 7);
}

/// `srsv paper run|report` on a claim file over a tiny sweep: the sweep trains into
/// `--sweeps/<sweep file stem>`, the report folder holds the verdicts, every measure over
/// seeds, tidy CSVs whose cells are recomputable from their per-seed rows, the curves and the
/// archived sweep; a report before the runs, a typo and an unknown group are one line, exit 2.
#[test]
fn a_claim_file_trains_its_sweeps_and_its_report_decides_every_claim() {
    let d = scratch("paper_claims");
    let grid = sweep_file(&d, 2, "");
    // Three seeds per group.
    let text = std::fs::read_to_string(&grid).unwrap().replace("[1, 2]", "[1, 2, 3]");
    std::fs::write(&grid, text).unwrap();
    let claims = write(
        &d,
        "toy.toml",
        r#"title = "Toy claims"
[budgets.laptop]
sweeps = ["grid.toml"]
summary = "2 epochs"
[budgets.later]
sweeps = ["grid.toml"]
summary = "the same, evaluated at epoch 7 (never run here)"
[budgets.later.evaluate]
checkpoint = "epoch-7"
agents = [3]
[measures]
metric = "reach_ratio"
thresholds = [0.0, 2.0]
[evaluate]
checkpoint = "latest"
agents = [2, 3]
episodes = 2
seed = 7
[[claims]]
id = "latest"
paper = "the last epoch's policy scales"
measure = "checkpoint"
checkpoint = "latest"
agents = 3
compare = ["srsv >= mat"]
[[claims]]
id = "at-least"
paper = "SrSv is at least as good"
measure = "final"
agents = 4
compare = ["srsv >= mat"]
[[claims]]
id = "srt"
paper = "SrSv is first"
measure = "srt"
threshold = 2.0
compare = ["srsv > mat"]
[[claims]]
id = "safer"
paper = "SrSv is safer"
measure = "window"
metric = "safe_ratio"
compare = ["srsv >= mat"]
[[claims]]
id = "grows"
paper = "the gap grows"
measure = "final"
gap_grows = { a = "srsv", b = "mat", from = 2, to = 4 }
[[claims]]
id = "later"
paper = "a checkpoint this budget does not evaluate"
measure = "checkpoint"
checkpoint = "epoch-7"
agents = 3
compare = ["srsv >= mat"]
"#,
    );
    let (sweeps, results) = (d.join("sweeps"), d.join("results"));
    let (c, s, r) = (claims.to_str().unwrap(), sweeps.to_str().unwrap(), results.to_str().unwrap());
    assert_one_error_line(
        &srsv(&["paper", "report", c, "--sweeps", s, "--results", r]),
        &["no sweep folder yet", "srsv paper run"],
    );
    let o = srsv(&["paper", "run", c, "--sweeps", s, "--jobs", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(states(&sweeps.join("grid")), ["done"; 6]);
    assert!(stdout(&o).contains("6 evaluated, 0 cached (RUN/evals/latest.json)"), "{}", stdout(&o));
    let o = srsv(&["paper", "run", c, "--sweeps", s]);
    assert!(o.status.success() && !stderr(&o).contains("start "), "a rerun starts nothing: {}", stderr(&o));
    assert!(stdout(&o).contains("0 evaluated, 6 cached"), "a rerun evaluates nothing: {}", stdout(&o));

    // Two commits in one --trained-at: the recorded command quotes it.
    let o = srsv(&["paper", "report", c, "--sweeps", s, "--results", r, "--trained-at", "abc123 (a), def456 (b)"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for id in ["latest", "at-least", "srt", "safer", "grows"] {
        let line = out.lines().find(|l| l.starts_with(&format!("{id}: "))).unwrap_or_else(|| panic!("{id}: {out}"));
        assert!(["holds", "does not hold", "undecided"].iter().any(|v| line.ends_with(v)), "{line}");
    }
    let readme = std::fs::read_to_string(results.join("README.md")).unwrap();
    for needle in [
        "# Toy claims (laptop budget)",
        "## Verdicts",
        "| `at-least` | \"SrSv is at least as good\" |",
        "runs trained with `abc123 (a), def456 (b)`",
        "--trained-at 'abc123 (a), def456 (b)'`",
        "n=3",
        "reach_ratio >= 2",
        "(3 at the budget)",
        "![reach_ratio](curves/reach_ratio.png)",
        "of each run's checkpoint latest (cached evaluation: 2 episodes x 1 seed(s) from seed 7, greedy)",
    ] {
        assert!(readme.contains(needle), "`{needle}` not in:\n{readme}");
    }
    // The SRT to an unreachable 2.0: every seed censored at the budget (2 epochs x 2 envs x 16
    // steps), the same for both groups, so undecided.
    assert!(out.contains("srt: undecided"), "{out}");
    assert!(out.contains("later: not measured"), "a claim on an unevaluated checkpoint: {out}");
    // The cells recomputed from the per-seed rows.
    let mut seeds: std::collections::BTreeMap<(String, String, String), Vec<f64>> = Default::default();
    let mut rdr = csv::Reader::from_path(results.join("seeds.csv")).unwrap();
    for rec in rdr.records() {
        let rec = rec.unwrap();
        let v: f64 = rec[4].parse().unwrap();
        seeds.entry((rec[0].into(), rec[1].into(), rec[2].into())).or_default().push(v);
    }
    let mut rdr = csv::Reader::from_path(results.join("cells.csv")).unwrap();
    let mut cells = 0;
    for rec in rdr.records() {
        let rec = rec.unwrap();
        let v = &seeds[&(rec[0].to_string(), rec[1].to_string(), rec[2].to_string())];
        let mean: f64 = rec[3].parse().unwrap();
        assert!((mean - v.iter().sum::<f64>() / v.len() as f64).abs() < 1e-12, "{rec:?}");
        assert_eq!(rec[6].parse::<usize>().unwrap(), v.len());
        for k in [4, 5, 7] {
            assert!(rec[k].parse::<f64>().is_ok(), "{rec:?}");
        }
        cells += 1;
    }
    // 2 groups x (2 SRT thresholds + window + 2 final populations + 2 of latest + instability
    // + the safe_ratio claim's own metric).
    assert_eq!(cells, 2 * 9);
    assert!(std::fs::read_to_string(results.join("cells.csv")).unwrap().contains(",srsv,safe_ratio:window@0.2,"));
    assert!(
        readme.contains(
            "safe_ratio, mean of the evaluations in the last 20% of training (higher is better; claim `safer`)"
        ),
        "{readme}"
    );
    let verdicts = std::fs::read_to_string(results.join("verdicts.csv")).unwrap();
    assert_eq!(verdicts.lines().count(), 1 + 5, "{verdicts}");
    assert!(verdicts.starts_with("claim,comparison,diff,ci_low,ci_high,t_low,t_high,bound,"), "{verdicts}");
    // Re-decided from its own archive: the same verdicts, every archived file kept whole, and
    // the command says where the sweeps were.
    let archived = results.join("sweeps");
    let eval_before = std::fs::read(results.join("sweeps/grid/runs/mat_seed-3/eval.jsonl")).unwrap();
    let o = srsv(&["paper", "report", c, "--sweeps", archived.to_str().unwrap(), "--results", r]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(results.join("verdicts.csv")).unwrap(), verdicts);
    assert_eq!(std::fs::read(results.join("sweeps/grid/runs/mat_seed-3/eval.jsonl")).unwrap(), eval_before);
    assert!(!eval_before.is_empty());
    let readme2 = std::fs::read_to_string(results.join("README.md")).unwrap();
    assert!(readme2.contains(&format!("--sweeps {}", archived.display())), "{readme2}");
    assert!(results.join("sweeps/grid/runs/mat_seed-3/evals/latest.json").is_file());
    // Outputs never land over someone else's files or the sweep's own.
    let foreign = d.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("README.md"), "someone else's").unwrap();
    let f = foreign.to_str().unwrap();
    assert_one_error_line(&srsv(&["paper", "report", c, "--sweeps", s, "--results", f]), &[f, "not a report folder"]);
    assert_eq!(std::fs::read_to_string(foreign.join("README.md")).unwrap(), "someone else's");
    assert_eq!(std::fs::read_dir(&foreign).unwrap().count(), 1);
    let grid = sweeps.join("grid");
    let inside = grid.join("runs");
    assert_one_error_line(
        &srsv(&["sweep", "archive", grid.to_str().unwrap(), inside.to_str().unwrap()]),
        &["inside the sweep folder"],
    );
    assert!(!inside.join("index.json").exists());
    let index_before = std::fs::read(grid.join("index.json")).unwrap();
    let idx = grid.join("index.json");
    assert_one_error_line(
        &srsv(&["report", grid.to_str().unwrap(), "-o", idx.to_str().unwrap()]),
        &["index.json", "the report reads"],
    );
    assert_eq!(std::fs::read(&idx).unwrap(), index_before);
    // Other [evaluate] settings than the caches': refused until `paper run` evaluates again.
    let other = write(&d, "other.toml", &std::fs::read_to_string(&claims).unwrap().replace("seed = 7", "seed = 8"));
    let (o2, r2) = (other.to_str().unwrap(), d.join("results2"));
    assert_one_error_line(
        &srsv(&["paper", "report", o2, "--sweeps", s, "--results", r2.to_str().unwrap()]),
        &["other settings than [evaluate]", "srsv paper run"],
    );
    let o = srsv(&["paper", "run", o2, "--sweeps", s]);
    assert!(stdout(&o).contains("6 evaluated, 0 cached"), "{}", stdout(&o));
    assert!(srsv(&["paper", "report", o2, "--sweeps", s, "--results", r2.to_str().unwrap()]).status.success());
    assert!(results.join("sweeps/grid/runs/mat_seed-3/eval.jsonl").is_file());
    let export: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(results.join("marl_eval.json")).unwrap()).unwrap();
    assert!(export.is_object(), "marl-eval's layout");
    assert!(!results.join("sweeps/grid/runs/mat_seed-3/checkpoints").exists());
    let png = std::fs::read(results.join("curves/reach_ratio.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    // The verdict table over report folders: one row per claim, linked to its report.
    let o = srsv(&["paper", "summary", "--results", d.to_str().unwrap(), "--link-base", d.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    let rows: Vec<&str> = table.lines().filter(|l| l.starts_with("| `")).collect();
    assert_eq!(rows.len(), 2 * 6, "two report folders: {table}");
    assert!(
        rows[0].contains("([results](results/README.md))") && rows[0].contains("\"the last epoch's policy scales\""),
        "{}",
        rows[0]
    );

    // Bad claim files: one line, exit 2, naming the file and the key.
    let typo = write(&d, "typo.toml", &std::fs::read_to_string(&claims).unwrap().replace("\"srt\"", "\"str\""));
    assert_one_error_line(&srsv(&["paper", "report", typo.to_str().unwrap()]), &["typo.toml", "`measure` = \"str\""]);
    let unknown = write(
        &d,
        "unknown.toml",
        &std::fs::read_to_string(&claims).unwrap().replace("\"srsv > mat\"", "\"srsv > mapo\""),
    );
    assert_one_error_line(
        &srsv(&["paper", "run", unknown.to_str().unwrap(), "--sweeps", s]),
        &["unknown.toml", "group mapo", "groups: srsv, mat"],
    );
    assert_one_error_line(
        &srsv(&["paper", "run", c, "--budget", "paper"]),
        &["no budget \"paper\" (budgets: laptop, later)"],
    );
}

/// A claim file's `external` group (runs made outside srsv, e.g. the original MAT by
/// scripts/xcheck/run_original.py --out): its run folders are read from their config.toml and
/// eval.jsonl, decided beside the sweep's groups with `~`, named in the report, left out of the
/// figures of metrics they lack and of the marl-eval export; a missing folder is one line, exit 2.
#[test]
fn external_runs_are_a_claim_files_group() {
    let d = scratch("paper_external");
    sweep_file(&d, 2, "");
    let s = d.join("sweeps");
    let claims = write(
        &d,
        "x.toml",
        r#"title = "External"
[budgets.laptop]
sweeps = ["grid.toml"]
summary = "2 epochs"
external = { "mat-original" = "ext" }
[measures]
metric = "reach_ratio"
thresholds = [0.5]
[[claims]]
id = "alike"
paper = "our MAT learns like the original"
measure = "window"
window = 1.0
compare = ["mat ~ mat-original"]
"#,
    );
    let c = claims.to_str().unwrap();
    let o = srsv(&["paper", "run", c, "--sweeps", s.to_str().unwrap(), "--jobs", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = d.join("report");
    // No external folder yet: one line naming it.
    assert_one_error_line(
        &srsv(&["paper", "report", c, "--sweeps", s.to_str().unwrap(), "--results", r.to_str().unwrap()]),
        &["external group mat-original", "ext"],
    );
    // Two "original" runs: the sweep's MAT runs' config and evaluations, one curve shifted by 0.5.
    for seed in [1, 2] {
        let src = s.join("grid/runs").join(format!("mat_seed-{seed}"));
        let dst = d.join("ext").join(format!("seed-{seed}"));
        std::fs::create_dir_all(&dst).unwrap();
        std::fs::copy(src.join("config.toml"), dst.join("config.toml")).unwrap();
        let evals = std::fs::read_to_string(src.join("eval.jsonl")).unwrap();
        let shifted: Vec<String> = evals
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                let m = v["metrics"]["reach_ratio"]["mean"].as_f64().unwrap();
                v["metrics"] = serde_json::json!({ "reach_ratio": { "mean": m + if seed == 2 { 0.5 } else { 0.0 } } });
                v.to_string()
            })
            .collect();
        std::fs::write(dst.join("eval.jsonl"), shifted.join("\n") + "\n").unwrap();
    }
    let o = srsv(&["paper", "report", c, "--sweeps", s.to_str().unwrap(), "--results", r.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let readme = std::fs::read_to_string(r.join("README.md")).unwrap();
    for needle in
        ["runs made outside srsv: `mat-original`, 2 from", "mat ~ mat-original:", "(bound ±0.100", "| mat-original |"]
    {
        assert!(readme.contains(needle), "`{needle}` not in:\n{readme}");
    }
    assert!(readme.contains("`A ~ B` (the two alike)"), "the relation is explained where it is used");
    let export = std::fs::read_to_string(r.join("marl_eval.json")).unwrap();
    assert!(!export.contains("mat-original"), "external runs have no final evaluation to export");
}

/// Every claim file of configs/paper loads, names only groups of its sweeps, and each budget's
/// sweeps write their Slurm scripts (`srsv paper run --slurm --dry-run`).
#[test]
fn every_claim_file_loads_and_its_budgets_resolve() {
    let d = scratch("paper_claim_files");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(env!("CARGO_BIN_EXE_srsv")).args(["paper", "list"]).current_dir(root).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let mut checked = 0;
    for entry in std::fs::read_dir(root.join("configs/paper")).unwrap() {
        let file = entry.unwrap().path();
        let text = std::fs::read_to_string(&file).unwrap();
        let budgets: toml::Table = toml::from_str::<toml::Table>(&text).unwrap()["budgets"].as_table().unwrap().clone();
        for b in budgets.keys() {
            let out = d.join(format!("{}-{b}", file.file_stem().unwrap().to_string_lossy()));
            let o = srsv(&[
                "paper",
                "run",
                file.to_str().unwrap(),
                "--budget",
                b,
                "--sweeps",
                out.to_str().unwrap(),
                "--slurm",
                "--dry-run",
            ]);
            assert!(o.status.success(), "{} {b}: {}", file.display(), stderr(&o));
            checked += 1;
        }
    }
    assert!(checked >= 2, "{checked}");
}

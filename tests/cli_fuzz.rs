//! Bad input through the binary: 300 seeded mutations of the committed configs given to
//! `srsv config show` (exit 0 with the config, or exit 2 with one error line, never a panic),
//! and every refused one given to `srsv train` (exit 2, no run folder written); mutated sweep
//! files and sweep indexes through `sweep slurm --dry-run` and `sweep status`.

mod common;

use common::{scratch, srsv, stderr, stdout};

const VALUES: &[&str] = &["nan", "inf", "-inf", "-1", "0", "1e30", "4611686018427387904", "\"x\"", "true", "0.5"];

fn leaves(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            toml::Value::Table(sub) => leaves(sub, &path, out),
            _ if path == "env.name" => {}
            _ => out.push(path),
        }
    }
}

#[test]
fn three_hundred_mutated_configs_through_the_binary() {
    let d = scratch("cli_fuzz");
    let mut seed: u64 = 0x5eed;
    let mut next = |n: usize| {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 33) as usize % n
    };
    let (mut accepted, mut refused) = (0, 0);
    for case in 0..300 {
        let base = ["configs/quickstart.toml", "configs/smac_3m.toml"][case % 2];
        let shown = srsv(&["config", "show", "--config", base]);
        assert!(shown.status.success(), "{}", stderr(&shown));
        let mut table: toml::Table = toml::from_str(&stdout(&shown)).unwrap();
        let mut keys = Vec::new();
        leaves(&table, "", &mut keys);
        let path = keys[next(keys.len())].clone();
        let value = VALUES[next(VALUES.len())];
        let parts: Vec<&str> = path.split('.').collect();
        let section = table.get_mut(parts[0]).and_then(|v| v.as_table_mut()).unwrap();
        let mut text_value = toml::from_str::<toml::Table>(&format!("v = {value}")).unwrap()["v"].clone();
        if next(8) == 0 {
            // A misspelled key instead of a changed value.
            let v = section.remove(parts[1]).unwrap_or(text_value.clone());
            text_value = v;
            section.insert(format!("{}_typo", parts[1]), text_value);
        } else {
            section.insert(parts[1].to_string(), text_value);
        }
        let cfg = d.join(format!("case{case}.toml"));
        std::fs::write(&cfg, toml::to_string(&table).unwrap()).unwrap();
        let o = srsv(&["config", "show", "--config", cfg.to_str().unwrap()]);
        match o.status.code() {
            Some(0) => {
                accepted += 1;
                let again: toml::Table = toml::from_str(&stdout(&o)).unwrap();
                let o2 = srsv(&["config", "show", "--config", cfg.to_str().unwrap()]);
                assert_eq!(stdout(&o2), stdout(&o), "case {case}: shown twice the same");
                assert!(!again.is_empty());
            }
            Some(2) => {
                refused += 1;
                common::assert_one_error_line(&o, &[]);
                let runs = d.join(format!("runs{case}"));
                let t = srsv(&["train", "--config", cfg.to_str().unwrap(), "--runs", runs.to_str().unwrap()]);
                assert_eq!(t.status.code(), Some(2), "case {case} ({path} = {value}): {}", stderr(&t));
                let left = std::fs::read_dir(&runs).map(|r| r.count()).unwrap_or(0);
                assert_eq!(left, 0, "case {case}: a refused config left a run folder");
            }
            other => panic!("case {case} ({path} = {value}): exit {other:?}: {}", stderr(&o)),
        }
    }
    eprintln!("{accepted} accepted, {refused} refused");
    assert!(accepted > 0 && refused > 100, "{accepted} accepted, {refused} refused");
}

/// The next value of a small deterministic generator, in `0..n`.
fn pick(seed: &mut u64, n: usize) -> usize {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (*seed >> 33) as usize % n
}

const HOSTILE: &[&str] = &[
    "..",
    ".",
    "",
    "../../victim",
    "a/b",
    "x\ntouch pwned",
    "é",
    "x",
    "0",
    "-1",
    "1e30",
    "18446744073709551616",
    "[]",
    "{}",
];

/// Every leaf of a JSON value, as a path of keys and indices.
fn json_leaves(v: &serde_json::Value, path: Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        serde_json::Value::Object(m) => {
            m.iter().for_each(|(k, x)| json_leaves(x, [path.clone(), vec![k.clone()]].concat(), out))
        }
        serde_json::Value::Array(a) => {
            a.iter().enumerate().for_each(|(i, x)| json_leaves(x, [path.clone(), vec![i.to_string()]].concat(), out))
        }
        _ => out.push(path),
    }
}

/// 150 mutated sweep files and 150 mutated index files through `sweep slurm --dry-run` and
/// `sweep status`: exit 0, or exit 2 with one error line; never a panic, and nothing written
/// outside the sweep folder.
#[test]
fn mutated_sweep_files_and_indexes_through_the_binary() {
    let d = scratch("cli_fuzz_sweep");
    std::fs::write(d.join("base.toml"), "[env]\nname = \"dubins\"\nagents = 2\n[train]\nepochs = 1\n").unwrap();
    let mut seed: u64 = 0x5ee9;
    let outside = |d: &std::path::Path| {
        let mut v: Vec<String> =
            std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        v.retain(|n| !n.starts_with("out") && !n.ends_with(".toml"));
        v
    };
    let ok_or_refused = |o: &std::process::Output, what: &str| match o.status.code() {
        Some(0) => true,
        Some(2) => {
            common::assert_one_error_line(o, &[]);
            false
        }
        other => panic!("{what}: exit {other:?}: {}", stderr(o)),
    };
    let (mut accepted, mut refused) = (0, 0);
    for case in 0..150 {
        let label = HOSTILE[pick(&mut seed, HOSTILE.len())];
        let n = [0, 1, 2, 64][pick(&mut seed, 4)];
        // Real keys for small grids (they resolve); 64 axes overflow the point count.
        let axes: String = match n {
            0 => String::new(),
            1 => "\"train.seed\" = [1, 2]\n".into(),
            2 => "\"train.seed\" = [1, 2]\n\"ppo.clip\" = [0.1, 0.2]\n".into(),
            _ => (0..n).map(|i| format!("\"a{i}.b\" = [0, 1]\n")).collect(),
        };
        let key = ["label", "\"train.seed\"", "\"sweep.name\"", "name"][pick(&mut seed, 4)];
        let text = format!(
            "[sweep]\nconfig = \"base.toml\"\n[[points]]\n{key} = {label:?}\n[[points]]\nlabel = \"b\"\n{}\n[axes]\n{axes}",
            if pick(&mut seed, 2) == 0 { "\"train.seed\" = 3" } else { "" }
        );
        let file = d.join(format!("s{case}.toml"));
        std::fs::write(&file, &text).unwrap();
        let out = d.join(format!("out{case}"));
        let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run"]);
        if ok_or_refused(&o, &format!("sweep file {case}:\n{text}")) {
            accepted += 1;
        } else {
            refused += 1;
        }
    }
    assert!(accepted > 10 && refused > 10, "sweep files: {accepted} accepted, {refused} refused");
    // Index files: one valid folder, then one mutated leaf (or a removed key) per case.
    let file = d.join("grid.toml");
    std::fs::write(
        &file,
        "[sweep]\nconfig = \"base.toml\"\n[[points]]\nlabel = \"a\"\n[axes]\n\"train.seed\" = [1, 2]\n",
    )
    .unwrap();
    let out = d.join("out-index");
    let o = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let pristine: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("index.json")).unwrap()).unwrap();
    let mut paths = Vec::new();
    json_leaves(&pristine, vec![], &mut paths);
    let (mut accepted, mut refused) = (0, 0);
    for case in 0..150 {
        let mut v = pristine.clone();
        let path = &paths[pick(&mut seed, paths.len())];
        let (last, parent) = path.split_last().unwrap();
        let mut cur = &mut v;
        for k in parent {
            cur = if let Ok(i) = k.parse::<usize>() { &mut cur[i] } else { &mut cur[k.as_str()] };
        }
        let raw = HOSTILE[pick(&mut seed, HOSTILE.len())];
        let new: serde_json::Value = serde_json::from_str(raw).unwrap_or(serde_json::Value::String(raw.into()));
        match (cur, pick(&mut seed, 6)) {
            (serde_json::Value::Object(m), 0) => {
                m.remove(last);
            }
            (serde_json::Value::Object(m), _) => {
                m.insert(last.clone(), new);
            }
            (serde_json::Value::Array(a), _) => a[last.parse::<usize>().unwrap()] = new,
            _ => unreachable!("a leaf has a parent"),
        }
        std::fs::write(out.join("index.json"), serde_json::to_vec(&v).unwrap()).unwrap();
        let what = format!("index case {case} ({path:?} = {raw:?})");
        let status = srsv(&["sweep", "status", out.to_str().unwrap()]);
        let slurm = srsv(&["sweep", "slurm", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--dry-run"]);
        if ok_or_refused(&status, &what) & ok_or_refused(&slurm, &what) {
            accepted += 1;
        } else {
            refused += 1;
        }
    }
    assert!(accepted > 0 && refused > 50, "indexes: {accepted} accepted, {refused} refused");
    assert!(outside(&d).is_empty(), "written outside the sweep folders: {:?}", outside(&d));
}

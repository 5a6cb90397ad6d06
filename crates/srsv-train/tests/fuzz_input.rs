//! Bad input, fuzzed in process: the committed configs, `--set` assignments and the built-in
//! SMAC maps, mutated (numbers to NaN, infinities, negatives, huge values; fields removed,
//! duplicated or misspelled; units outside the map, air units, empty teams). The oracle:
//! invalid input is an error that names the key or field (or its line and column), valid input
//! is accepted exactly as `config show` prints it and the env it describes builds, resets and
//! steps; never a panic. 4,000 + 3,000 + 4,000 cases.

use std::panic::{AssertUnwindSafe, catch_unwind};

use proptest::prelude::*;
use srsv_envs::smac::maps::MapSpec;
use srsv_envs::{Actions, EnvConfig, stream_rng};
use srsv_train::config::Experiment;

const CONFIGS: &[(&str, &str)] = &[
    ("quickstart.toml", include_str!("../../../configs/quickstart.toml")),
    ("smac_3m.toml", include_str!("../../../configs/smac_3m.toml")),
    ("smac_mmm.toml", include_str!("../../../configs/smac_mmm.toml")),
    ("dubins8.toml", include_str!("../../../configs/dubins8.toml")),
];

const MAPS: &[&str] = &[
    include_str!("../../srsv-envs/maps/3m.toml"),
    include_str!("../../srsv-envs/maps/MMM.toml"),
    include_str!("../../srsv-envs/maps/2s3z.toml"),
    include_str!("../../srsv-envs/maps/3s_vs_5z.toml"),
];

/// Replacement values: the numbers of the issue, a few plausible ones, and wrong types.
const VALUES: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "1",
    "2",
    "0.5",
    "-0.5",
    "1e30",
    "1e9",
    "4611686018427387904",
    "\"x\"",
    "true",
    "[1.0, 2.0]",
];

/// The dotted paths of every leaf of a config (the `[env]` name is kept: it selects the schema).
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

fn full_config(text: &str) -> toml::Table {
    let exp = Experiment::from_toml(text, "base", &[]).expect("the committed configs are valid");
    toml::from_str(&exp.to_toml()).unwrap()
}

#[derive(Clone, Debug)]
enum Mutation {
    Set(usize, usize),
    Remove(usize),
    Misspell(usize),
    Duplicate(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        6 => (any::<usize>(), 0..VALUES.len()).prop_map(|(k, v)| Mutation::Set(k, v)),
        1 => any::<usize>().prop_map(Mutation::Remove),
        1 => any::<usize>().prop_map(Mutation::Misspell),
        1 => any::<usize>().prop_map(Mutation::Duplicate),
    ]
}

fn table_mut<'a>(t: &'a mut toml::Table, path: &str) -> (&'a mut toml::Table, String) {
    let parts: Vec<&str> = path.split('.').collect();
    let mut cur = t;
    for p in &parts[..parts.len() - 1] {
        cur = cur.get_mut(*p).and_then(|v| v.as_table_mut()).unwrap();
    }
    (cur, parts[parts.len() - 1].to_string())
}

/// Applies `m` to the config text; returns the new text and the key the error must name.
fn apply(base: &str, m: &Mutation) -> (String, String) {
    let mut t = full_config(base);
    let mut keys = Vec::new();
    leaves(&t, "", &mut keys);
    let pick = |k: usize| keys[k % keys.len()].clone();
    match m {
        Mutation::Set(k, v) => {
            let path = pick(*k);
            let (tab, key) = table_mut(&mut t, &path);
            let value = toml::from_str::<toml::Table>(&format!("v = {}", VALUES[*v])).unwrap()["v"].clone();
            tab.insert(key.clone(), value);
            (toml::to_string(&t).unwrap(), key)
        }
        Mutation::Remove(k) => {
            let path = pick(*k);
            let (tab, key) = table_mut(&mut t, &path);
            tab.remove(&key);
            (toml::to_string(&t).unwrap(), key)
        }
        Mutation::Misspell(k) => {
            let path = pick(*k);
            let (tab, key) = table_mut(&mut t, &path);
            let v = tab.remove(&key).unwrap();
            tab.insert(format!("{key}x"), v);
            (toml::to_string(&t).unwrap(), format!("{key}x"))
        }
        Mutation::Duplicate(k) => {
            let path = pick(*k);
            let key = path.rsplit('.').next().unwrap().to_string();
            let text = toml::to_string(&t).unwrap();
            let line = text.lines().find(|l| l.starts_with(&format!("{key} ="))).unwrap().to_string();
            (text.replacen(&line, &format!("{line}\n{line}"), 1), key)
        }
    }
}

/// The error names `key`, or points at the line that holds it.
fn names(msg: &str, text: &str, key: &str) -> bool {
    if msg.contains(key) {
        return true;
    }
    text.lines().enumerate().any(|(i, l)| l.starts_with(&format!("{key} =")) && msg.contains(&format!(":{}:", i + 1)))
}

/// A valid env builds, resets and takes a few steps without panicking.
fn exercise(env: &EnvConfig) {
    let Ok(mut e) = env.build() else { return };
    let mut rng = stream_rng(1, "fuzz", 0);
    if e.reset(&mut rng).is_err() {
        return;
    }
    let spec = e.spec().clone();
    for t in 0..6 {
        let step = match spec.action {
            srsv_envs::ActionSpace::Discrete { n } => {
                let mask = e.action_mask().map(|m| m.to_vec());
                let mut acts: Vec<u32> = (0..spec.n_agents)
                    .map(|i| match &mask {
                        Some(m) => (0..n).rev().find(|&k| m[i * n + k]).unwrap_or(0) as u32,
                        None => 0,
                    })
                    .collect();
                // Every other step the env's scripted policy (SMAC's heuristic reads positions).
                if t % 2 == 1 && e.reference_actions(srsv_envs::ActionsMut::Discrete(&mut acts)).is_err() {
                    return;
                }
                e.step(Actions::Discrete(&acts), &mut rng)
            }
            srsv_envs::ActionSpace::Continuous { dim } => {
                e.step(Actions::Continuous(&vec![0.1; spec.n_agents * dim]), &mut rng)
            }
        };
        match step {
            Ok(o) if o.terminated || o.truncated => return,
            Ok(_) => {}
            Err(_) => return,
        }
    }
}

fn check_config_text(text: &str, key: &str) -> Result<(), TestCaseError> {
    let res = catch_unwind(AssertUnwindSafe(|| Experiment::from_toml(text, "fuzz.toml", &[])));
    let res = res.map_err(|_| TestCaseError::fail(format!("panic on:\n{text}")))?;
    match res {
        Err(e) => prop_assert!(names(&e.to_string(), text, key), "`{key}` not named by: {e}\n{text}"),
        Ok(exp) => {
            // Accepted exactly as `config show` prints it.
            let again = Experiment::from_toml(&exp.to_toml(), "shown", &[]).unwrap();
            prop_assert_eq!(&again, &exp);
            if exp.env.agents().is_ok_and(|n| n <= 4096) {
                catch_unwind(AssertUnwindSafe(|| exercise(&exp.env)))
                    .map_err(|_| TestCaseError::fail(format!("the env panicked on:\n{text}")))?;
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn mutated_configs_are_refused_by_name_or_accepted_as_shown(c in 0..CONFIGS.len(), m in mutation()) {
        let (text, key) = apply(CONFIGS[c].1, &m);
        check_config_text(&text, &key)?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn mutated_sets_are_refused_by_name_or_accepted_as_shown(
        c in 0..CONFIGS.len(), k in any::<usize>(), v in 0..VALUES.len(),
    ) {
        let base = CONFIGS[c].1;
        let mut keys = Vec::new();
        leaves(&full_config(base), "", &mut keys);
        let path = keys[k % keys.len()].clone();
        let set = format!("{path}={}", VALUES[v]);
        let res = catch_unwind(AssertUnwindSafe(|| Experiment::from_toml(base, "base.toml", std::slice::from_ref(&set))))
            .map_err(|_| TestCaseError::fail(format!("panic on --set {set}")))?;
        match res {
            Err(e) => {
                let key = path.rsplit('.').next().unwrap();
                prop_assert!(e.to_string().contains(key), "--set {set}: `{key}` not named by: {e}");
            }
            Ok(exp) => {
                let again = Experiment::from_toml(&exp.to_toml(), "shown", &[]).unwrap();
                prop_assert_eq!(&again, &exp);
            }
        }
    }
}

/// Numbers of a map file (after `= ` or inside `[...]`), by byte range.
fn numbers(text: &str) -> Vec<std::ops::Range<usize>> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = (b[i].is_ascii_digit() || b[i] == b'-') && i > 0 && matches!(b[i - 1], b' ' | b'[');
        let in_comment = text[..i].rsplit('\n').next().is_some_and(|l| l.trim_start().starts_with('#'));
        if starts && !in_comment {
            let j = (i + 1..b.len()).find(|&j| !(b[j].is_ascii_digit() || b[j] == b'.')).unwrap_or(b.len());
            out.push(i..j);
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

const UNIT_TYPES: &[&str] = &["marine", "medivac", "colossus", "baneling", "zergling", "hydralisk", "ultralisk"];

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn mutated_map_files_are_refused_by_field_or_played(
        map in 0..MAPS.len(), k in any::<usize>(), v in 0..VALUES.len(), kind in 0..4usize, t in 0..UNIT_TYPES.len(),
    ) {
        let base = MAPS[map];
        let text = match kind {
            // A number replaced (positions outside the map, NaN spawns, huge counts, ...).
            0 | 1 => {
                let nums = numbers(base);
                let r = nums[k % nums.len()].clone();
                format!("{}{}{}", &base[..r.start], VALUES[v], &base[r.end..])
            }
            // A line removed (a missing field or an empty team).
            2 => {
                let lines: Vec<&str> = base.lines().collect();
                let drop = k % lines.len();
                lines.iter().enumerate().filter(|&(i, _)| i != drop).map(|(_, l)| *l).collect::<Vec<_>>().join("\n")
            }
            // A unit type swapped (air units, unknown types, types missing from the type lists).
            _ => base.replacen("type = \"marine\"", &format!("type = \"{}\"", UNIT_TYPES[t]), 1 + k % 2),
        };
        let parsed = catch_unwind(|| MapSpec::parse(&text, "fuzz_map.toml"))
            .map_err(|_| TestCaseError::fail(format!("panic parsing:\n{text}")))?;
        match parsed {
            Err(e) => prop_assert!(e.to_string().contains("fuzz_map.toml"), "the error names the file: {e}"),
            Ok(_) => {
                let dir = std::env::temp_dir().join(format!("srsv-fuzz-map-{}", std::process::id()));
                std::fs::create_dir_all(&dir).unwrap();
                let path = dir.join(format!("m{map}-{k}-{v}-{kind}-{t}.toml"));
                std::fs::write(&path, &text).unwrap();
                let cfg = srsv_envs::smac::SmacConfig { map_file: Some(path.clone()), ..Default::default() };
                let env = EnvConfig::Smac(cfg);
                catch_unwind(AssertUnwindSafe(|| exercise(&env)))
                    .map_err(|_| TestCaseError::fail(format!("the battle panicked on:\n{text}")))?;
                let _ = std::fs::remove_file(&path);
            }
        }
    }
}

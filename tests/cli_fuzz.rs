//! Bad input through the binary: 300 seeded mutations of the committed configs given to
//! `srsv config show` (exit 0 with the config, or exit 2 with one error line, never a panic),
//! and every refused one given to `srsv train` (exit 2, no run folder written).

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

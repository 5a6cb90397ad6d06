//! One memory estimate for a training run and for an evaluation, checked before anything large
//! is allocated or written.
//!
//! Each algorithm declares what it holds ([`crate::algo::Kind::memory`]): its weights with their
//! copies (gradients, Adam's two moments, the fused engine's flat copy, the rollout copy), what
//! the rollout buffer stores per agent step, and the activations of a minibatch and of a decode
//! chunk. The estimate adds the env copies and the process's own base. It aims to be within a
//! factor of 2 of the measured peak (docs/reliability.md lists the three configs it was checked
//! on); it exists to refuse what cannot fit, in one line naming what to lower, instead of
//! aborting on an allocation or thrashing for an hour.

use crate::error::{Error, Result};

/// Bytes of a process that has loaded srsv and started its threads, before any run.
pub const BASE_BYTES: f64 = 16.0 * (1 << 20) as f64;

/// Bytes of env state per agent of one copy (positions, sensing, observation rows, the
/// per-agent bookkeeping of episodes), measured on DubinsCar at 8 to 4096 agents.
pub const ENV_BYTES_PER_AGENT: f64 = 1024.0;

/// Bytes of `copies` env copies of `spec`: per agent, the measured base and the observation
/// rows the copies and the rollout hold (four of each). Per-agent critic states (MAPPO's) are
/// the algorithm's part.
pub fn env_bytes(spec: &srsv_envs::EnvSpec, copies: usize) -> f64 {
    let per_agent = ENV_BYTES_PER_AGENT + 16.0 * spec.obs_dim as f64;
    copies as f64 * spec.n_agents as f64 * per_agent
}

/// A memory estimate: named parts, in bytes.
#[derive(Clone, Debug, Default)]
pub struct Estimate {
    parts: Vec<(&'static str, f64)>,
}

impl Estimate {
    /// An estimate of the process's base alone.
    pub fn new() -> Self {
        Estimate { parts: vec![("the process", BASE_BYTES)] }
    }

    /// Adds a part.
    pub fn add(&mut self, what: &'static str, bytes: f64) -> &mut Self {
        self.parts.push((what, bytes));
        self
    }

    /// The parts.
    pub fn parts(&self) -> &[(&'static str, f64)] {
        &self.parts
    }

    /// Bytes in all.
    pub fn total(&self) -> f64 {
        self.parts.iter().map(|p| p.1).sum()
    }

    /// Every part with its size, largest first.
    pub fn describe(&self) -> String {
        let mut p = self.parts.clone();
        p.sort_by(|a, b| b.1.total_cmp(&a.1));
        p.iter().map(|(w, b)| format!("{w} {}", gib(*b))).collect::<Vec<_>>().join(", ")
    }

    /// The largest part's name.
    fn largest(&self) -> &'static str {
        self.parts.iter().max_by(|a, b| a.1.total_cmp(&b.1)).map_or("the process", |p| p.0)
    }

    /// Refuses an estimate above `limit` bytes (the memory available, or `--max-memory`):
    /// `what` names the sizes the user chose (e.g. `train.envs = 16, 1024 agents`).
    pub fn check(&self, what: &str, limit: Limit) -> Result<()> {
        let total = self.total();
        tracing::debug!(bytes = total, "memory estimate for {what}: {} ({})", gib(total), self.describe());
        let Some((bytes, source)) = limit.bytes() else { return Ok(()) };
        if total <= bytes as f64 {
            return Ok(());
        }
        Err(Error::input(format!(
            "{what}: needs about {} (largest part: {} {}), {source} is {}",
            gib(total),
            self.largest(),
            gib(self.parts.iter().find(|p| p.0 == self.largest()).map_or(0.0, |p| p.1)),
            gib(bytes as f64)
        )))
    }
}

/// The memory a command may use.
#[derive(Clone, Copy, Debug, Default)]
pub struct Limit {
    /// `--max-memory`, bytes.
    pub max: Option<u64>,
}

impl Limit {
    /// The smaller of `--max-memory` and the memory available, with which one it is.
    fn bytes(&self) -> Option<(u64, &'static str)> {
        match (self.max, available_memory()) {
            (Some(m), Some(a)) if a < m => Some((a, "the memory available")),
            (Some(m), _) => Some((m, "--max-memory")),
            (None, Some(a)) => Some((a, "the memory available")),
            (None, None) => None,
        }
    }
}

/// Bytes of memory available to this process (Linux `MemAvailable`), if known.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// `bytes` in GiB, one decimal (MiB below 1 GiB).
pub fn gib(bytes: f64) -> String {
    if bytes < (1u64 << 30) as f64 {
        format!("{:.0} MiB", bytes / (1u64 << 20) as f64)
    } else {
        format!("{:.1} GiB", bytes / (1u64 << 30) as f64)
    }
}

/// Parses a `--max-memory` value: bytes with an optional `K`, `M`, `G` or `T` suffix (powers
/// of 1024; `B` and `iB` accepted), e.g. `8G`, `512MiB`, `1073741824`.
pub fn parse_size(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    let t = t.strip_suffix("iB").or_else(|| t.strip_suffix('B')).unwrap_or(t);
    let (num, shift) = match t.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => {
            let shift = match c.to_ascii_uppercase() {
                'K' => 10,
                'M' => 20,
                'G' => 30,
                'T' => 40,
                _ => return Err(format!("{s:?}: the unit must be K, M, G or T")),
            };
            (&t[..i], shift)
        }
        _ => (t, 0),
    };
    let v: f64 = num.trim().parse().map_err(|_| format!("{s:?} is not a size (e.g. 8G, 512M)"))?;
    let bytes = v * (1u64 << shift) as f64;
    if !(bytes.is_finite() && bytes >= 1.0 && bytes < 2f64.powi(63)) {
        return Err(format!("{s:?}: must be at least 1 byte and below 8 EiB"));
    }
    Ok(bytes as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_units() {
        assert_eq!(parse_size("8G"), Ok(8 << 30));
        assert_eq!(parse_size("512MiB"), Ok(512 << 20));
        assert_eq!(parse_size("1.5k"), Ok(1536));
        assert_eq!(parse_size("4096"), Ok(4096));
        assert_eq!(parse_size("2TB"), Ok(2 << 40));
        for bad in ["", "G", "8X", "-1G", "0", "1e30T", "nan"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn an_estimate_above_the_limit_is_refused_naming_its_largest_part() {
        let mut e = Estimate::new();
        e.add("the env copies", 3.0 * (1u64 << 30) as f64).add("the weights", 1e6);
        let limit = Limit { max: Some(1 << 30) };
        let msg = e.check("train.envs = 64", limit).unwrap_err().to_string();
        assert!(msg.contains("train.envs = 64") && msg.contains("the env copies 3.0 GiB"), "{msg}");
        let mut small = Estimate::new();
        small.add("the weights", 1e6);
        assert!(small.check("x", Limit { max: Some(1 << 40) }).is_ok());
    }
}

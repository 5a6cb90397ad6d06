//! What Slurm's queue says of a sweep's array tasks (`squeue`). It knows nothing of sweeps, so
//! the sweep folder, the runner and the submission all ask it without importing each other.

use std::collections::{HashMap, HashSet};
use std::process::Command;

/// Job ids (`JOBID_TASK`, one line per array task) that `squeue` lists as pending or running;
/// empty when there is no `squeue` here.
pub fn live_jobs() -> HashSet<String> {
    let Ok(out) = Command::new("squeue").args(["-h", "-r", "-o", "%i"]).output() else { return HashSet::new() };
    if !out.status.success() {
        return HashSet::new();
    }
    String::from_utf8_lossy(&out.stdout).lines().map(|l| l.trim().to_string()).filter(|l| !l.is_empty()).collect()
}

/// `squeue`'s state of each live job (`JOBID_TASK` -> `RUNNING`, `PENDING`, ...).
pub fn job_states() -> HashMap<String, String> {
    let Ok(out) = Command::new("squeue").args(["-h", "-r", "-o", "%i %T"]).output() else { return Default::default() };
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_once(' ').map(|(a, b)| (a.trim().to_string(), b.trim().to_string())))
        .collect()
}

//! Fault injection for the reliability tests: with `SRSV_FAULT_ABORT_AT=k` in the environment,
//! the process aborts (as abruptly as `kill -9`: no destructor, no flush) at the k-th write step
//! of a run's durable files — each file of a checkpoint, each rename of a commit, each atomic
//! file replacement — so that tests hit every window of a checkpoint write for sure. Unset (the
//! normal case) it costs one relaxed load.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Environment variable that arms the fault.
pub const ABORT_AT_ENV: &str = "SRSV_FAULT_ABORT_AT";

static STEPS: AtomicUsize = AtomicUsize::new(0);

fn target() -> Option<usize> {
    static TARGET: OnceLock<Option<usize>> = OnceLock::new();
    *TARGET.get_or_init(|| std::env::var(ABORT_AT_ENV).ok().and_then(|v| v.trim().parse().ok()))
}

/// One write step; aborts the process if it is the armed one.
pub fn point() {
    if let Some(k) = target()
        && STEPS.fetch_add(1, Ordering::Relaxed) + 1 == k
    {
        eprintln!("{ABORT_AT_ENV}={k}: aborting at write step {k}");
        std::process::abort();
    }
}

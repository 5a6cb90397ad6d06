//! srsv's experiment layer: sweep files and folders, the sweep runner, Slurm, reports, plots
//! and renders. It drives the learner (`srsv-train`) through run folders and the `srsv`
//! binary; the learner never imports it.
#![warn(missing_docs)]

pub mod claims;
pub mod eval_cache;
pub mod paper;
pub mod plot;
pub mod render;
pub mod report;
pub mod seed_stats;
pub mod slurm;
pub mod squeue;
pub mod sweep;
pub mod sweep_runner;
pub mod verdicts;

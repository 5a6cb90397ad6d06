//! `srsv sweep slurm`: a sweep's points that are not done, as one Slurm job array (one task
//! per point, each `srsv sweep task DIR POINT`), and the report as a job that depends on it
//! with `afterany` (a failed task does not block it).
//!
//! The sweep folder's index stays the single truth: tasks record their point's state in it
//! under the index lock, as the local runner does; each submission records the array task
//! (`JOBID_TASK`) of its points, and `squeue` tells which of them still run. Slurm sends SIGTERM
//! `signal_lead_s` before a task's time limit (`--signal=B:TERM@S`): the task stops its
//! training at the epoch boundary and ends interrupted; submitting again sends only the points
//! that are neither done nor queued.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::squeue::live_jobs;
use crate::sweep::{PointState, Sweep, SweepDir};
use srsv_train::error::{Error, Result};
use srsv_train::run_dir::write_atomic;

/// What a submission needs.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (Slurm's format, e.g. `4:00:00`).
    pub time: Option<String>,
    /// `--cpus-per-task`, also each task's `train.threads`.
    pub cpus_per_task: usize,
    /// `--mem` (e.g. `8G`).
    pub mem: Option<String>,
    /// At most this many tasks at once (`--array=...%K`).
    pub array_limit: Option<usize>,
    /// Seconds before the time limit at which Slurm sends SIGTERM.
    pub signal_lead_s: u32,
    /// Write the scripts only.
    pub dry_run: bool,
    /// Submit diverged points again.
    pub retry_diverged: bool,
    /// The `srsv` binary the tasks run (on a cluster: on the shared file system).
    pub exe: PathBuf,
}

/// What a submission did.
#[derive(Clone, Debug, Default)]
pub struct Submission {
    /// The array script.
    pub script: Option<PathBuf>,
    /// The report script.
    pub report_script: Option<PathBuf>,
    /// Points in the array, in task order.
    pub points: Vec<String>,
    /// The array's job id (not on a dry run).
    pub array_job: Option<String>,
    /// The report job's id.
    pub report_job: Option<String>,
}

/// `s` as one bash word (single quotes).
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// A path as the value of an `#SBATCH` line: sbatch reads these lines itself (quotes group,
/// a backslash escapes, an unquoted `#` starts a comment) and expands `%` patterns in file
/// names, so the path is double-quoted with `\` and `"` escaped and `%` doubled.
fn sbatch_path(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '\\' | '"' => {
                out.push('\\');
                out.push(c);
            }
            '%' => out.push_str("%%"),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// `#SBATCH --output=` of file `pattern` (with Slurm's `%` patterns) in folder `logs`.
fn sbatch_output(logs: &Path, pattern: &str) -> String {
    let quoted = sbatch_path(&logs.display().to_string());
    format!("{}/{pattern}\"", &quoted[..quoted.len() - 1])
}

/// Refuses a value with a newline or another control character (it could end a script line).
fn no_control(what: &str, v: &str) -> Result<()> {
    if v.chars().any(char::is_control) {
        return Err(Error::input(format!("{what} {:?}: a control character (newline, tab, ...) is not allowed", v)));
    }
    Ok(())
}

/// Checks the values that go into `#SBATCH` lines against Slurm's own syntax.
fn check_options(o: &SlurmOptions) -> Result<()> {
    let digits = |s: &str| !s.is_empty() && s.len() <= 12 && s.bytes().all(|b| b.is_ascii_digit());
    if let Some(p) = &o.partition {
        no_control("--partition", p)?;
        let ok = p.split(',').all(|n| {
            !n.is_empty()
                && n.len() <= 64
                && n.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        });
        if !ok {
            return Err(Error::input(format!(
                "--partition {p:?}: a partition name (letters, digits, '_', '-', '.'), or several separated by commas"
            )));
        }
    }
    if let Some(t) = &o.time {
        no_control("--time", t)?;
        // minutes, minutes:seconds, hours:minutes:seconds, days-hours, days-hours:minutes,
        // days-hours:minutes:seconds, or no limit.
        let (days, clock) = match t.split_once('-') {
            Some((d, rest)) => (Some(d), rest),
            None => (None, t.as_str()),
        };
        let parts: Vec<&str> = clock.split(':').collect();
        let ok = ["UNLIMITED", "INFINITE"].contains(&t.to_ascii_uppercase().as_str())
            || (days.is_none_or(digits) && parts.len() <= 3 && parts.iter().all(|p| digits(p)));
        if !ok {
            return Err(Error::input(format!(
                "--time {t:?}: Slurm's format: MINUTES, MM:SS, HH:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS"
            )));
        }
    }
    if let Some(m) = &o.mem {
        no_control("--mem", m)?;
        let num = m.strip_suffix(['K', 'M', 'G', 'T', 'k', 'm', 'g', 't']).unwrap_or(m);
        if !digits(num) {
            return Err(Error::input(format!("--mem {m:?}: a size in Slurm's format, e.g. 8G, 512M or 4096")));
        }
    }
    // Slurm's `--signal=B:SIG@TIME` takes 0-65535 seconds.
    if o.signal_lead_s > 65_535 {
        return Err(Error::input(format!("--signal-lead {}: Slurm allows 0-65535 seconds", o.signal_lead_s)));
    }
    no_control("the srsv binary's path", &o.exe.display().to_string())
}

fn sbatch(args: &[&str], script: &Path) -> Result<String> {
    let out = Command::new("sbatch").arg("--parsable").args(args).arg(script).output().map_err(|e| {
        Error::input(format!("sbatch: {e} (is Slurm installed here? --dry-run writes the scripts only)"))
    })?;
    if !out.status.success() {
        let why = String::from_utf8_lossy(&out.stderr).trim().replace('\n', " ");
        return Err(Error::input(format!("sbatch {}: {why}", script.display())));
    }
    // `--parsable` prints `JOBID` or `JOBID;CLUSTER`.
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or_default().to_string();
    if id.is_empty() {
        return Err(Error::Internal(format!("sbatch {} printed no job id", script.display())));
    }
    Ok(id)
}

/// The `#SBATCH` lines every job of the sweep shares.
fn common_lines(o: &SlurmOptions) -> String {
    let mut s = String::new();
    for (flag, v) in [("partition", &o.partition), ("time", &o.time), ("mem", &o.mem)] {
        if let Some(v) = v {
            s.push_str(&format!("#SBATCH --{flag}={v}\n"));
        }
    }
    s
}

/// Submits the points of `sweep` (prepared in `dir`) that are neither done nor queued.
pub fn submit(dir: &SweepDir, sweep: &Sweep, extend: bool, o: &SlurmOptions) -> Result<Submission> {
    if o.cpus_per_task == 0 {
        return Err(Error::input("--cpus-per-task must be at least 1"));
    }
    if o.array_limit == Some(0) {
        return Err(Error::input("--array-limit must be at least 1"));
    }
    check_options(o)?;
    no_control("--out", &dir.path().display().to_string())?;
    // Not while a local runner works in the folder.
    let lock = dir.lock()?;
    let index = dir.prepare(sweep, extend)?;
    let live = live_jobs();
    let points: Vec<String> = index
        .points
        .iter()
        .filter(|p| p.state != PointState::Done && (p.state != PointState::Diverged || o.retry_diverged))
        .filter(|p| !p.slurm_job.as_ref().is_some_and(|j| live.contains(j)))
        .map(|p| p.point.name.clone())
        .collect();
    drop(lock);
    if points.is_empty() {
        return Ok(Submission::default());
    }
    let root = std::fs::canonicalize(dir.path()).map_err(|e| Error::io(dir.path(), e))?;
    no_control("the sweep folder", &root.display().to_string())?;
    let slurm = root.join("slurm");
    let logs = slurm.join("logs");
    std::fs::create_dir_all(&logs).map_err(|e| Error::io(&logs, e))?;
    let k = (1..).find(|k| !slurm.join(format!("array-{k}.sbatch")).exists()).expect("a free name");
    let exe = o.exe.display().to_string();
    let name = &index.name;
    let limit = o.array_limit.map_or(String::new(), |l| format!("%{l}"));
    let list: Vec<String> = points.iter().map(|p| quote(p)).collect();
    let script = slurm.join(format!("array-{k}.sbatch"));
    let text = format!(
        "#!/bin/bash\n\
         # srsv sweep slurm, submission {k}: one array task per point that was neither done nor queued.\n\
         #SBATCH --job-name=srsv-{name}\n\
         #SBATCH --array=0-{last}{limit}\n\
         #SBATCH --cpus-per-task={cpus}\n\
         #SBATCH --output={output}\n\
         # SIGTERM to the task {lead} s before its time limit: it checkpoints and ends interrupted.\n\
         #SBATCH --signal=B:TERM@{lead}\n\
         {common}\
         set -euo pipefail\n\
         POINTS=({list})\n\
         exec {exe} sweep task --threads {cpus} -- {dir} \"${{POINTS[$SLURM_ARRAY_TASK_ID]}}\"\n",
        last = points.len() - 1,
        cpus = o.cpus_per_task,
        output = sbatch_output(&logs, &format!("{k}_%A_%a.out")),
        lead = o.signal_lead_s,
        common = common_lines(o),
        list = list.join(" "),
        exe = quote(&exe),
        dir = quote(&root.display().to_string()),
    );
    write_atomic(&script, text.as_bytes())?;
    let report_script = slurm.join(format!("report-{k}.sbatch"));
    let dir_q = quote(&root.display().to_string());
    let report = format!(
        "#!/bin/bash\n\
         # srsv sweep slurm, submission {k}: the sweep's state and report once the array has ended (afterany).\n\
         #SBATCH --job-name=srsv-{name}-report\n\
         #SBATCH --cpus-per-task=1\n\
         #SBATCH --output={output}\n\
         {common}\
         {exe} sweep status {dir_q} > {status}\n\
         {exe} report {dir_q} -o {report_md}\n",
        output = sbatch_output(&logs, &format!("{k}_report_%j.out")),
        common = common_lines(o),
        exe = quote(&exe),
        status = quote(&root.join("status.txt").display().to_string()),
        report_md = quote(&root.join("report.md").display().to_string()),
    );
    write_atomic(&report_script, report.as_bytes())?;
    let mut sub = Submission {
        script: Some(script.clone()),
        report_script: Some(report_script.clone()),
        points: points.clone(),
        ..Default::default()
    };
    if o.dry_run {
        return Ok(sub);
    }
    let job = sbatch(&[], &script)?;
    for (t, p) in points.iter().enumerate() {
        let id = format!("{job}_{t}");
        dir.update_point(p, |e| e.slurm_job = Some(id))?;
    }
    sub.report_job = Some(sbatch(&[&format!("--dependency=afterany:{job}")], &report_script)?);
    sub.array_job = Some(job);
    Ok(sub)
}

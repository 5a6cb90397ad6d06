//! SIGINT (Ctrl-C) and SIGTERM (what Slurm and `kill` send before SIGKILL).
//!
//! Training writes its `latest` checkpoint after every epoch, so on the first signal there is
//! nothing left to save: the handler waits until no checkpoint or evaluation line is being
//! written (`srsv_train::run_dir::WRITE_LOCK`), removes the temporary files registered with
//! [`remove_on_signal`] (a recording in progress), and exits with 128 + the signal number
//! (130 for SIGINT, 143 for SIGTERM). A second signal exits at once: every durable file is
//! replaced by renames, so that corrupts nothing either. `srsv sweep run` defers the first
//! signal to itself ([`defer_to_caller`]): it stops its child runs and then exits the same way.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

static TMP_FILES: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());
static DEFERRED: AtomicBool = AtomicBool::new(false);
/// The first signal received in deferred mode (0: none).
pub static RECEIVED: AtomicI32 = AtomicI32::new(0);
static RESUME_HINT: Mutex<Option<PathBuf>> = Mutex::new(None);

/// Installs the handler (once, at start-up).
pub fn install() -> std::io::Result<()> {
    let mut signals = Signals::new([SIGINT, SIGTERM])?;
    std::thread::spawn(move || {
        let mut seen = false;
        for sig in signals.forever() {
            let code = 128 + sig;
            if seen {
                std::process::exit(code);
            }
            seen = true;
            if DEFERRED.load(Ordering::SeqCst) {
                RECEIVED.store(sig, Ordering::SeqCst);
                continue;
            }
            std::thread::spawn(move || {
                let name = if sig == SIGINT { "SIGINT" } else { "SIGTERM" };
                let _guard = srsv_train::run_dir::WRITE_LOCK.lock().unwrap_or_else(|p| p.into_inner());
                for p in TMP_FILES.lock().unwrap_or_else(|p| p.into_inner()).iter() {
                    let _ = std::fs::remove_file(p);
                }
                match RESUME_HINT.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
                    Some(run) => eprintln!(
                        "interrupted by {name}: the latest checkpoint holds the last completed epoch; continue with: srsv train --resume {}",
                        run.display()
                    ),
                    None => eprintln!("interrupted by {name}"),
                }
                std::process::exit(code);
            });
        }
    });
    srsv_lab::sweep_runner::stop_with_the_runner();
    Ok(())
}

/// Removes `path` if a signal ends the process.
pub fn remove_on_signal(path: PathBuf) {
    TMP_FILES.lock().unwrap_or_else(|p| p.into_inner()).push(path);
}

/// The run folder a signal's message tells the user to resume.
pub fn set_resume_hint(run: PathBuf) {
    *RESUME_HINT.lock().unwrap_or_else(|p| p.into_inner()) = Some(run);
}

/// From now on the first signal only sets [`RECEIVED`]: the caller stops its children and
/// exits itself (`srsv sweep run`). A second signal still exits at once.
pub fn defer_to_caller() -> &'static AtomicI32 {
    DEFERRED.store(true, Ordering::SeqCst);
    &RECEIVED
}

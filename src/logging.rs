//! Logs: stderr (no colour when it is not a terminal, printed above the progress bar) and, once
//! a run folder exists, its `train.log`.

use std::fs::File;
use std::io::{IsTerminal, Write};
use std::path::Path;
use std::sync::{Mutex, OnceLock};

use indicatif::MultiProgress;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Progress bars of this process; log lines are printed above them.
pub fn bars() -> &'static MultiProgress {
    static BARS: OnceLock<MultiProgress> = OnceLock::new();
    BARS.get_or_init(MultiProgress::new)
}

fn log_file() -> &'static Mutex<Option<File>> {
    static FILE: OnceLock<Mutex<Option<File>>> = OnceLock::new();
    FILE.get_or_init(|| Mutex::new(None))
}

/// From now on, also append every log line to `path`.
pub fn log_to_file(path: &Path) -> std::io::Result<()> {
    let f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
    *log_file().lock().expect("log file lock") = Some(f);
    Ok(())
}

/// Writes one formatted event to stderr, suspending the progress bars around it.
struct Stderr(Vec<u8>);

impl Write for Stderr {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for Stderr {
    fn drop(&mut self) {
        let bytes = std::mem::take(&mut self.0);
        bars().suspend(|| {
            let _ = std::io::stderr().write_all(&bytes);
        });
    }
}

/// Writes one formatted event to the run's log file, if there is one.
struct FileSink;

impl Write for FileSink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Some(f) = log_file().lock().expect("log file lock").as_mut() {
            f.write_all(buf)?;
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if let Some(f) = log_file().lock().expect("log file lock").as_mut() {
            f.flush()?;
        }
        Ok(())
    }
}

struct MakeStderr;
impl<'a> MakeWriter<'a> for MakeStderr {
    type Writer = Stderr;
    fn make_writer(&'a self) -> Stderr {
        Stderr(Vec::new())
    }
}

struct MakeFile;
impl<'a> MakeWriter<'a> for MakeFile {
    type Writer = FileSink;
    fn make_writer(&'a self) -> FileSink {
        FileSink
    }
}

/// Installs the global subscriber.
pub fn init(verbose: u8) {
    let default = match verbose {
        // cubecl_common: the GPU backend's device thread reports a missing adapter as a warning
        // before srsv's own one-line error says the same (exit 2).
        0 => "warn,srsv=info,srsv_train=info,cubecl_common=error",
        1 => "info",
        _ => "debug",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(MakeStderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false);
    let file = tracing_subscriber::fmt::layer().with_writer(MakeFile).with_ansi(false).with_target(false);
    let _ = tracing_subscriber::registry().with(filter).with(stderr).with(file).try_init();
}

//! `srsv`: train, evaluate, render and benchmark SrSv multi-agent policies.
//!
//! This binary only parses arguments, calls the library crates and prints; no math lives here.

mod cli;
mod logging;

use std::process::ExitCode;

use clap::Parser;
use mimalloc::MiMalloc;

// Burn's CPU backend allocates many short-lived buffers: mimalloc is 1.1-1.7x faster here.
#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

/// A command-line error as one line (clap's own is several: the message, what is missing or
/// allowed, a tip, the usage): every line before the usage, joined, and where the usage is.
/// Help and version print as clap prints them.
fn one_line_usage_error(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let mut msg = text
        .lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ");
    if msg.is_empty() {
        msg = "error: bad arguments".into();
    }
    msg.push_str(" (see --help)");
    msg
}

fn main() -> ExitCode {
    let args = match cli::Cli::try_parse() {
        Ok(args) => args,
        // Help, version, and the help shown for a missing subcommand.
        Err(e) if !e.use_stderr() || e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            e.exit()
        }
        Err(e) => {
            eprintln!("{}", one_line_usage_error(&e));
            return ExitCode::from(2);
        }
    };
    logging::init(args.verbose);
    if let Err(e) = cli::signals::install() {
        eprintln!("error: cannot install the signal handler: {e}");
        return ExitCode::from(1);
    }
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line on stderr: the message and those of its causes it does not already say.
            let mut msg = e.to_string();
            for cause in e.chain().skip(1) {
                let c = cause.to_string();
                if !msg.contains(&c) {
                    msg.push_str(": ");
                    msg.push_str(&c);
                }
            }
            let msg = msg.replace('\n', " ");
            eprintln!("error: {msg}");
            ExitCode::from(cli::exit_code(&e))
        }
    }
}

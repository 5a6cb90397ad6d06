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

fn main() -> ExitCode {
    let args = cli::Cli::parse();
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

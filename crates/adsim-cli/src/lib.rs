//! # adsim-cli
//!
//! The `adsim` command line as a library: clap definitions ([`cli`]) and one module per
//! subcommand ([`cmd`]). It wraps `adsim-core` and `adsim-io` and holds no algorithm of its own.
//!
//! Errors are `anyhow` errors with context naming the file or port, reported once, in [`main`].
//! Exit codes: 0 success, 1 runtime failure, 2 usage error (clap's). Results go to stdout,
//! progress and diagnostics to stderr.
#![deny(missing_docs)]

pub mod cli;
pub mod cmd;
pub mod live;
pub mod output;
pub mod runargs;

use std::process::ExitCode;

use clap::Parser;

/// Parses the command line, runs the subcommand, reports any error once.
pub fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    match cmd::run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            if is_broken_pipe(&err) {
                return ExitCode::SUCCESS;
            }
            eprintln!("adsim: error: {err:#}");
            ExitCode::from(1)
        }
    }
}

/// `adsim ... | head` closes stdout early: that is not a failure.
fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

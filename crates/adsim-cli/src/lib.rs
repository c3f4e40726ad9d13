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
pub mod progress;
pub mod runargs;

use std::process::ExitCode;

use clap::Parser;

/// Parses the command line, runs the subcommand, reports any error once.
pub fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    let _progress = progress::install(cli.quiet);
    match cmd::run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            if is_broken_pipe(&err) {
                return ExitCode::SUCCESS;
            }
            eprintln!("adsim: error: {}", error_chain(&err));
            ExitCode::from(1)
        }
    }
}

/// The error and its causes, each said once: `context: cause`. Library errors often show their
/// source in their own message as well as returning it from `source()`, so anyhow's `{:#}`
/// repeats it (`x.mcap: No such file: x.mcap: No such file: No such file`). A cause whose text
/// is already said is left out, and a leading `subject: ` of a cause (a path, a section) that
/// the text so far already names is not repeated.
pub fn error_chain(err: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        let mut rest = text.as_str();
        while let Some((head, tail)) = rest.split_once(": ") {
            if head.len() >= 3 && out.contains(head) {
                rest = tail;
            } else {
                break;
            }
        }
        if rest.is_empty() || out.contains(rest) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(rest);
    }
    out
}

/// `adsim ... | head` closes stdout early: that is not a failure.
fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::error_chain;
    use anyhow::Context;

    #[derive(Debug)]
    struct Shows(std::io::Error, &'static str);

    impl std::fmt::Display for Shows {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "{}: {}", self.1, self.0)
        }
    }

    impl std::error::Error for Shows {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    fn not_found() -> std::io::Error {
        std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory")
    }

    #[test]
    fn a_cause_shown_by_its_wrapper_is_said_once() {
        let r: Result<(), Shows> = Err(Shows(not_found(), "/nowhere/x.mcap"));
        let err = r.context("simulating into /nowhere/x.mcap").unwrap_err();
        assert_eq!(
            error_chain(&err),
            "simulating into /nowhere/x.mcap: No such file or directory"
        );
    }

    #[test]
    fn distinct_causes_are_all_kept_in_order() {
        let r: Result<(), std::io::Error> = Err(not_found());
        let err = r
            .context("reading cal.json")
            .context("attitude of run.mcap")
            .unwrap_err();
        assert_eq!(
            error_chain(&err),
            "attitude of run.mcap: reading cal.json: No such file or directory"
        );
    }
}

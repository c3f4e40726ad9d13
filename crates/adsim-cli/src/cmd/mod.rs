//! One module per subcommand: its `Args` and `run(args) -> anyhow::Result<()>`.

use crate::cli::Command;

pub mod calibrate;
pub mod version;

/// Dispatches a parsed command.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Calibrate(args) => calibrate::run(*args),
        Command::Version(args) => version::run(args),
    }
}

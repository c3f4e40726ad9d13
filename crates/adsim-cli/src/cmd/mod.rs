//! One module per subcommand: its `Args` and `run(args) -> anyhow::Result<()>`.

use crate::cli::Command;

pub mod export;
pub mod info;
pub mod version;

/// Dispatches a parsed command.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Version(args) => version::run(args),
        Command::Info(args) => info::run(args),
        Command::Export(args) => export::run(args),
    }
}

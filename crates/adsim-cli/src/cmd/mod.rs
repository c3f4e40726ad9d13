//! One module per subcommand: its `Args` and `run(args) -> anyhow::Result<()>`.

use crate::cli::Command;

pub mod decode;
pub mod version;

/// Dispatches a parsed command.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Decode(args) => decode::run(args),
        Command::Version(args) => version::run(args),
    }
}

//! One module per subcommand: its `Args` and `run(args) -> anyhow::Result<()>`.

use crate::cli::Command;

pub mod calibrate;
pub mod decode;
pub mod field;
pub mod gravity;
// The Ashtech Z-12 path of `adsim decode` (rows and summary), called by `decode`.
pub mod decode_z12;

/// Dispatches a parsed command.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Field(args) => field::run(args),
        Command::Gravity(args) => gravity::run(args),
        Command::Decode(args) => decode::run(args),
        Command::Calibrate(args) => calibrate::run(*args),
    }
}

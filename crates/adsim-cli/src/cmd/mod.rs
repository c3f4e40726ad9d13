//! One module per subcommand: its `Args` and `run(args) -> anyhow::Result<()>`.

use crate::cli::Command;

pub mod emulate;
pub mod live;
pub mod replay;

pub mod attitude;
pub mod calibrate;
pub mod calibrate_run;
pub mod decode;
pub mod demo;
pub mod export;
pub mod field;
pub mod gravity;
pub mod import;
pub mod info;
pub mod simulate;
// `adsim report`: the run as one HTML page with the paper's figures.
pub mod report;
// `adsim recover`: a truncated run file made whole again.
pub mod recover;
// `adsim foxglove`: a recorded run served over the Foxglove WebSocket protocol.
pub mod foxglove;
// The Ashtech Z-12 path of `adsim decode` (rows and summary), called by `decode`.
pub mod decode_z12;

/// Dispatches a parsed command.
pub fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Live(args) => live::run(args),
        Command::Emulate(args) => emulate::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Simulate(args) => simulate::run(args),
        Command::Attitude(args) => attitude::run(args),
        Command::Import(args) => import::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Info(args) => info::run(args),
        Command::Export(args) => export::run(args),
        Command::Field(args) => field::run(args),
        Command::Gravity(args) => gravity::run(args),
        Command::Decode(args) => decode::run(args),
        Command::Calibrate(args) => calibrate::run(*args),
        Command::Report(args) => report::run(args),
        Command::Recover(args) => recover::run(args),
        Command::Foxglove(args) => foxglove::run(args),
    }
}

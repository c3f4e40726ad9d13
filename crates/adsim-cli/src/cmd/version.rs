//! `adsim version`: the version and the build's features.

/// Arguments of `adsim version`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Prints the version.
pub fn run(_args: Args) -> anyhow::Result<()> {
    println!("adsim {}", env!("CARGO_PKG_VERSION"));
    Ok(())
}

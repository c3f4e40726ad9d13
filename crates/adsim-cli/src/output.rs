//! Shared output helpers: the `--format` choice (results go to stdout only). Progress on stderr
//! is [`crate::progress`].

/// How a command prints its result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Format {
    /// Aligned `name  value  unit` lines, for people.
    #[default]
    Text,
    /// One JSON object on one line, for programs.
    Json,
}

/// Prints a JSON value as one line on stdout.
pub fn print_json(value: &serde_json::Value) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, value)?;
    writeln!(out)?;
    Ok(())
}

//! The `adsim` binary: everything lives in `adsim-cli`.
fn main() -> std::process::ExitCode {
    adsim_cli::main()
}

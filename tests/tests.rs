//! End-to-end tests of the `adsim` binary. One test binary; one module per topic.

// Shared harness: a fresh directory and a command runner that prints full context on failure.
mod util;

// The command line itself: usage errors, version.
mod cli;

// `adsim info` / `adsim export` on run files.
mod run_info;

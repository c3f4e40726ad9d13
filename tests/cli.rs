//! The command line itself.

use crate::util::Adsim;

#[test]
fn unknown_subcommand_is_a_usage_error() {
    let err = Adsim::new(["no-such-command"]).fails(2);
    assert!(err.contains("no-such-command"), "{err}");
}

#[test]
fn version_prints_the_crate_version() {
    let out = Adsim::new(["--version"]).ok();
    assert!(out.contains(env!("CARGO_PKG_VERSION")), "{out}");
}

//! Ctrl-C, SIGTERM and SIGHUP set a flag; the loops poll it and end the run file cleanly.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Sets `flag` on SIGINT, SIGTERM or SIGHUP (the `ctrlc` crate's `termination` feature). A
/// second signal while the first is being handled exits at once.
pub fn install(flag: Arc<AtomicBool>) -> Result<(), ctrlc::Error> {
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    })
}

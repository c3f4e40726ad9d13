//! The run file's writer against the `mcap` crate's on arbitrary sequences of calls: the same
//! results and bytes, every message read back (`adsim_io::fuzzing::mcap_writer`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = adsim_io::fuzzing::mcap_writer(data);
});

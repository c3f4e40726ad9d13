//! HMR2300 decoder: the first byte picks the chunk size, the rest is the stream. No input may
//! panic, every byte must be accounted for, and known frames after the input must decode.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Err(violation) = adsim_io::testing::check_hmr2300_stream(data) {
        panic!("{violation}");
    }
});

//! The MEKF and the RTS smoother on arbitrary rows (finite and non-finite inputs, any time
//! steps, with and without a reference field): no panic; every estimate of an initialised
//! filter is a finite unit quaternion with a finite bias and covariance.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = adsim_io::fuzzing::filter(data);
});

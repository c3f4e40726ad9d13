//! The gyro-aided horizontal accelerometer bias on arbitrary samples and options
//! (`adsim_io::fuzzing::gyro_accel`): no panic, a finite result with a valid covariance.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = adsim_io::fuzzing::gyro_accel(data);
});

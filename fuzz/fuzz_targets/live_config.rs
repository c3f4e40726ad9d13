//! The `adsim live --config` TOML: parsing and the checks of arbitrary text.
#![no_main]

use adsim_io::engine::session_config::LiveConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(c) = toml::from_str::<LiveConfig>(text)
        && c.check().is_ok()
    {
        let _ = c.mag_config();
        let _ = c.imu_config();
        let _ = c.site();
    }
});

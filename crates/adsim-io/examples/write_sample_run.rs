//! Writes a small run with every channel of the run file, for format checks (the Python
//! `mcap` test, Foxglove): `cargo run --example write_sample_run -p adsim-io -- out.mcap`.
//!
//! The payloads are synthetic (a slow yaw on a level table at the paper's site); the raw
//! channels hold every byte value, so a lossless reader must give them back unchanged.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use adsim_io::run::{
    AttitudeFlags, AttitudeKind, AttitudeMessage, Device, GpsFix, ImuMessage, LogLevel, MagMessage,
    RunError, RunWriter,
};

/// 2025-12-12T14:15:00Z.
const T0_NS: i64 = 1_765_548_900_000_000_000;
const MAG_PERIOD_NS: i64 = 20_000_000;
const DURATION_NS: i64 = 5_000_000_000;

fn main() -> ExitCode {
    let Some(path) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: write_sample_run OUT.mcap");
        return ExitCode::from(2);
    };
    match write(&path) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("write_sample_run: {e}");
            ExitCode::FAILURE
        }
    }
}

fn write(path: &std::path::Path) -> Result<(), RunError> {
    let mut w = RunWriter::create(path)?;
    let mut meta = BTreeMap::new();
    meta.insert("port".into(), "/dev/ttyUSB0".into());
    meta.insert("baud".into(), "19200".into());
    meta.insert("rate_hz".into(), "50".into());
    w.put_metadata("device.mag", &meta)?;
    w.attach_json(
        "config.json",
        T0_NS,
        &serde_json::json!({"mag": {"baud": 19200, "rate_hz": 50}}),
    )?;
    w.write_tx(Device::Mag, T0_NS, b"*99WE\r*99C\r")?;
    let mut i = 0i64;
    let mut t = T0_NS;
    while t < T0_NS + DURATION_NS {
        let heading = 0.2 * (t - T0_NS) as f64 * 1e-9;
        let (s, c) = heading.sin_cos();
        let bytes: Vec<u8> = (0..28).map(|k| ((i * 28 + k) % 256) as u8).collect();
        w.write_raw(Device::Mag, t, &bytes)?;
        let field = [22_000.0 * c, -22_000.0 * s, -12_000.0];
        w.write_mag(
            t,
            &MagMessage {
                field_nt: field,
                counts: field.map(|f| (f * 0.15) as i16),
                saturated: false,
            },
        )?;
        if i % 5 == 0 {
            w.write_raw(Device::Imu, t, &bytes[..18])?;
            w.write_imu(
                t,
                &ImuMessage {
                    rate_rps: [0.0, 0.0, 0.2],
                    specific_force_mps2: [0.0, 0.0, -9.786],
                    temperature_c: 25.0,
                    counter: (i / 5) as u16,
                },
            )?;
            let half = heading / 2.0;
            w.write_attitude(
                AttitudeKind::Calibrated,
                t,
                &attitude([half.cos(), 0.0, 0.0, half.sin()], heading),
            )?;
            w.write_attitude(
                AttitudeKind::Uncalibrated,
                t,
                &attitude([half.cos(), 0.0, 0.0, half.sin()], heading),
            )?;
            w.write_truth_json(
                "attitude",
                t,
                &serde_json::json!({"quaternion_wxyz": [half.cos(), 0.0, 0.0, half.sin()]}),
            )?;
        }
        if i % 50 == 0 {
            w.write_raw(
                Device::Gps,
                t,
                b"$GPGGA,141500.00,2312.5070,S,04551.6829,W,1,07,1.4,613.9,M,-5.6,M,,*4F\r\n",
            )?;
            let fix = GpsFix {
                pdop: Some(2.4),
                hdop: Some(1.4),
                vdop: Some(1.9),
                satellites: Some(7),
                velocity_ned_mps: Some([0.0, 0.0, 0.0]),
                usable: true,
                ..GpsFix::at(-23.20844975, -45.86138141, 609.222, Some(t))
            };
            w.write_fix(t, t, &fix)?;
        }
        if i == 100 {
            w.write_log(
                t,
                LogLevel::Warning,
                "decode/mag",
                "checksum: sample warning",
            )?;
        }
        i += 1;
        t += MAG_PERIOD_NS;
    }
    w.finish()
}

fn attitude(q: [f64; 4], heading_rad: f64) -> AttitudeMessage {
    AttitudeMessage {
        quaternion_wxyz: q,
        roll_deg: 0.0,
        pitch_deg: 0.0,
        heading_deg: heading_rad.to_degrees().rem_euclid(360.0),
        roll_std_deg: 0.2,
        pitch_std_deg: 0.2,
        heading_std_deg: 0.9,
        covariance_rad2: [1.2e-5, 0.0, 0.0, 0.0, 1.2e-5, 0.0, 0.0, 0.0, 2.5e-4],
        loss: 2e-5,
        flags: AttitudeFlags::default(),
    }
}

//! Latency of the attitude pipeline per epoch, as `adsim live` runs it: one IMU sample opens an
//! epoch, the next magnetometer sample closes it (interpolation, references), then QUEST
//! uncalibrated and calibrated with the full covariance (calibration covariance propagated by
//! central differences).
//!
//! `cargo bench --bench pipeline -- --warm-up-time 1 --measurement-time 3`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use adsim_io::calfile::CalFile;
use adsim_io::pipeline::{Pipeline, PipelineConfig};
use adsim_io::z12::GpsFix;
use criterion::{Criterion, criterion_group, criterion_main};
use serde_json::json;
use std::hint::black_box;

fn sensor(unit: &str, bias: [f64; 3], bias_std: f64) -> serde_json::Value {
    let mut cov = vec![vec![0.0; 9]; 9];
    for (i, row) in cov.iter_mut().enumerate() {
        row[i] = if i < 3 { bias_std * bias_std } else { 4e-4 };
    }
    let res = json!({"mean": 0.0, "std": 1.0, "max_abs": 3.0, "samples": 1000});
    let three = |v: f64| vec![v; 3];
    let flags = |v: bool| vec![v; 3];
    json!({
        "model": "bias", "unit": unit, "bias": bias, "bias_std": three(bias_std),
        "scale": [1.0, 1.0, 1.0], "scale_std": three(0.02), "misalignment_rad": three(0.0),
        "misalignment_std_rad": three(0.02),
        "estimated": {"bias": flags(true), "scale": flags(false), "misalignment": flags(false)},
        "covariance": cov, "residual_before": res, "residual_after": res,
        "reference": {"magnitude": 23000.0, "source": "igrf", "sigma": 150.0, "sigma_kind": "absolute"},
        "samples": 1000, "outliers": 0, "variance_factor": 1.0, "held_because": "not-supported",
        "unobservable": []
    })
}

fn bench(c: &mut Criterion) {
    let cal = json!({"version": 1,
        "magnetometer": sensor("nT", [-2593.1, 261.7, -3346.2], 270.0),
        "accelerometer": sensor("m/s2", [0.35, -0.196, -0.032], 0.05)});
    let cal = CalFile::from_json(&cal.to_string(), Path::new("bench.json")).unwrap();
    let mut p = Pipeline::new(PipelineConfig {
        calibration: Some(cal),
        ..PipelineConfig::default()
    })
    .unwrap();
    let t0: i64 = 1_317_219_255_000_000_000;
    let mut fix = GpsFix::at(-23.208_449_75, -45.861_381_41, 609.222, Some(t0));
    fix.pdop = Some(2.0);
    p.push_fix(t0, &fix);
    p.push_mag(t0, [-2300.0, -7500.0, -16_900.0]);
    let mut t = t0;
    c.bench_function(
        "pipeline epoch (align + QUEST uncal + cal, full covariance)",
        |b| {
            b.iter(|| {
                t += 50_000_000;
                assert!(
                    p.push_imu(t, black_box([0.35, -0.2, -9.82]), [0.0; 3])
                        .is_none()
                );
                black_box(
                    p.push_mag(t + 10_000_000, black_box([-2300.0, -7500.0, -16_900.0]))
                        .unwrap(),
                )
            })
        },
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! The MEKF with its default configuration (the accelerometer low-passed in the inertial frame)
//! at different sample rates, under linear acceleration, and `Mekf::advance` against
//! `Mekf::step`.
//!
//! The truth is integrated here in fine steps with nalgebra's `from_scaled_axis`; the sensors
//! are the truth plus Gaussian noise: the gyro with the IMU400's datasheet angle random walk
//! and a constant bias, the accelerometer with a linear acceleration of bounded velocity.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::attitude::attitude_error_rad;
use adsim_core::filter::{FilterConfig, IMU400_ANGLE_RANDOM_WALK_RAD_PER_SQRT_S, Mekf};
use adsim_core::math::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

const G: f64 = 9.80665;
/// The horizontal magnitude and dip of the paper's site, towards magnetic north (the filter runs
/// without a reference field: its heading is magnetic).
const FIELD_NED: [f64; 3] = [18_404.0, 0.0, -13_869.0];

fn normal3(rng: &mut StdRng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

/// A slow tumble (up to about 25 °/s).
fn rate(t: f64) -> Vector3<f64> {
    Vector3::new(
        0.3 * (t / 5.0).sin(),
        0.2 * (t / 7.0 + 1.0).sin(),
        0.4 * (t / 3.0).cos(),
    )
}

/// Linear acceleration in NED (m/s²): a shove back and forth at 1 Hz of 3 m/s² amplitude
/// (velocity amplitude 0.48 m/s) plus a slower sway at 0.2 Hz of 1 m/s².
fn linear_accel(t: f64) -> Vector3<f64> {
    let w1 = 2.0 * core::f64::consts::PI;
    let w2 = 0.4 * core::f64::consts::PI;
    Vector3::new(
        3.0 * (w1 * t).sin(),
        (w2 * t).cos(),
        0.5 * (w1 * t + 0.3).sin(),
    )
}

struct Run {
    /// After the first `settle_s`: rms of the tilt error and of the total error (deg).
    tilt_rms_deg: f64,
    rms_deg: f64,
    /// The rms tilt error of the raw accelerometer direction (deg).
    raw_tilt_rms_deg: f64,
}

fn tilt_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let da = a.inverse() * Vector3::z();
    let db = b.inverse() * Vector3::z();
    da.angle(&db).to_degrees()
}

/// Simulates `duration_s` with the IMU at `imu_hz` and the magnetometer at 50 Hz (offset by
/// 3 ms), feeding the filter through `Mekf::step` rows; `accelerate` adds `linear_accel`.
fn simulate(imu_hz: f64, accelerate: bool, duration_s: f64, seed: u64) -> Run {
    let mut rng = StdRng::seed_from_u64(seed);
    let arw = IMU400_ANGLE_RANDOM_WALK_RAD_PER_SQRT_S;
    let bias = Vector3::new(0.004, -0.003, 0.002);
    let mut f = Mekf::new(FilterConfig::default(), None).unwrap();
    let mut truth = UnitQuaternion::from_euler_angles(0.1, -0.05, 0.7);
    let mut t: f64 = 0.0;
    let fine: f64 = 1e-3;
    let mut next_imu: f64 = 0.0;
    let mut next_mag = 0.003;
    let mut angle = Vector3::zeros();
    let mut last_imu = 0.0;
    let settle_s = 30.0;
    let (mut tilt2, mut raw2, mut sum2, mut n) = (0.0f64, 0.0f64, 0.0, 0usize);
    while t < duration_s {
        let tn = next_imu.min(next_mag);
        while t < tn - 1e-12 {
            let h = fine.min(tn - t);
            let w = rate(t + 0.5 * h);
            truth *= UnitQuaternion::from_scaled_axis(w * h);
            angle += w * h;
            t += h;
        }
        let a_ned = if accelerate {
            linear_accel(t)
        } else {
            Vector3::zeros()
        };
        if next_mag <= next_imu {
            let m = truth.inverse() * Vector3::from(FIELD_NED) + normal3(&mut rng) * 200.0;
            f.step(t, None, None, Some(m)).unwrap();
            next_mag += 1.0 / 50.0;
            continue;
        }
        let dt = (t - last_imu).max(1.0 / imu_hz);
        let gyro = angle / dt + bias + normal3(&mut rng) * (arw / dt.sqrt());
        angle = Vector3::zeros();
        let specific = truth.inverse() * (a_ned + Vector3::new(0.0, 0.0, -G));
        let accel = specific + normal3(&mut rng) * 0.02;
        f.step(t, Some(gyro), Some(accel), None).unwrap();
        if t > settle_s
            && let Some(s) = f.state()
        {
            tilt2 += tilt_deg(&s.ned_from_body, &truth).powi(2);
            let e = attitude_error_rad(&truth, &s.ned_from_body);
            sum2 += e.norm_squared();
            n += 1;
            let down_meas = -accel.normalize();
            let down_true = truth.inverse() * Vector3::z();
            raw2 += down_meas.angle(&down_true).to_degrees().powi(2);
        }
        last_imu = t;
        next_imu += 1.0 / imu_hz;
    }
    // the low-passed accelerometer is down-weighted, never rejected, and never re-initialises
    assert_eq!(f.counts().accel_rejected, 0, "{:?}", f.counts());
    assert_eq!(f.counts().initialisations, 1, "{:?}", f.counts());
    let n = n as f64;
    Run {
        tilt_rms_deg: (tilt2 / n).sqrt(),
        rms_deg: (sum2 / n).sqrt().to_degrees(),
        raw_tilt_rms_deg: (raw2 / n).sqrt(),
    }
}

#[test]
fn linear_acceleration_is_averaged_out_in_the_inertial_frame() {
    // the raw specific force is up to 19° (rms 13°) off the vertical; low-passed in the
    // inertial frame the 1 Hz shove is gone (|H| = 0.6 %) and the 0.2 Hz sway is attenuated
    // about 7 times (0.56° rms left); what remains beyond that is the low-pass's lag against
    // the strapdown frame's drift while the gyro bias is being learnt. Measured: tilt rms
    // 1.4° at 20 Hz, 1.8° at 286 Hz, against 12.8° raw. Required: 5 times better than raw, at
    // the IMU400's 20 Hz as at BROAD's 286 Hz, and the two rates within a factor 2.
    let runs: Vec<(f64, Run)> = [20.0, 285.714]
        .into_iter()
        .map(|hz| (hz, simulate(hz, true, 120.0, 1)))
        .collect();
    for (hz, r) in &runs {
        eprintln!(
            "{hz} Hz, accelerating: tilt rms {:.3}°, total rms {:.3}°, raw accelerometer {:.2}°",
            r.tilt_rms_deg, r.rms_deg, r.raw_tilt_rms_deg
        );
        assert!(r.raw_tilt_rms_deg > 8.0, "{}", r.raw_tilt_rms_deg);
        assert!(
            r.tilt_rms_deg < r.raw_tilt_rms_deg / 5.0,
            "{hz} Hz: {}",
            r.tilt_rms_deg
        );
    }
    let (slow, fast) = (runs[0].1.tilt_rms_deg, runs[1].1.tilt_rms_deg);
    assert!(slow < 2.0 * fast && fast < 2.0 * slow, "{slow} vs {fast}");
}

#[test]
fn accuracy_does_not_depend_on_the_sample_rate() {
    // the same motion at 20, 100 and 286 Hz, three noise draws each: every variance is scaled
    // by the actual intervals, so the error stays about the same
    let rms = |hz: f64| {
        let m: f64 = (0..3)
            .map(|seed| simulate(hz, false, 90.0, seed).rms_deg.powi(2))
            .sum();
        (m / 3.0).sqrt()
    };
    let base = rms(20.0);
    eprintln!("20 Hz, still air: rms {base:.3}°");
    assert!(base < 0.5, "{base}");
    for hz in [100.0, 285.714] {
        let r = rms(hz);
        eprintln!("{hz} Hz, still air: rms {r:.3}°");
        assert!(
            r < 2.0 * base && r > base / 3.0,
            "{hz} Hz: {r} against {base} at 20 Hz"
        );
    }
}

#[test]
fn advance_gives_the_estimates_of_step() {
    let mut rng = StdRng::seed_from_u64(4);
    let mut a = Mekf::new(FilterConfig::default(), None).unwrap();
    let mut b = Mekf::new(FilterConfig::default(), None).unwrap();
    let mut truth = UnitQuaternion::identity();
    let dt = 1.0 / 100.0;
    for k in 0..6000 {
        let t = k as f64 * dt + if k >= 3000 { 2.0 } else { 0.0 }; // a 2 s gap at 30 s
        let w = rate(t);
        truth *= UnitQuaternion::from_scaled_axis(w * dt);
        let mut gyro = Some(w + normal3(&mut rng) * 0.01);
        let accel = Some(truth.inverse() * Vector3::new(0.0, 0.0, -G) + normal3(&mut rng) * 0.05);
        let mut mag = (k % 2 == 0).then(|| truth.inverse() * Vector3::from(FIELD_NED));
        if k % 997 == 0 {
            gyro = Some(Vector3::new(f64::NAN, 0.0, 0.0));
            mag = Some(Vector3::new(0.0, f64::INFINITY, 0.0));
        }
        let r = a.step(t, gyro, accel, mag).unwrap();
        let flags = b.advance(t, gyro, accel, mag).unwrap();
        assert_eq!(r.rejected_accel, flags.rejected_accel, "row {k}");
        assert_eq!(r.rejected_mag, flags.rejected_mag, "row {k}");
        match (a.state(), b.state()) {
            (Some(x), Some(y)) => {
                assert_eq!(x.ned_from_body, y.ned_from_body, "row {k}");
                assert_eq!(x.covariance, y.covariance, "row {k}");
                assert_eq!(x.gyro_bias_rps, y.gyro_bias_rps, "row {k}");
            }
            (None, None) => {}
            other => panic!("row {k}: {other:?}"),
        }
    }
    assert_eq!(a.counts(), b.counts());
    assert_eq!(a.counts().reinit_gap, 1);
}

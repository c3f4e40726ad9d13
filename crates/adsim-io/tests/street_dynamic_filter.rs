//! The gyro-aided filter against snapshot QUEST on the street-dynamic trajectory (a car braking
//! and cornering at up to 0.3 g), with the trajectory's truth: the IMU400 at 20 Hz (datasheet
//! angle random walk, a turn-on bias), the magnetometer at 50 Hz, a constant reference field.
//! A 10 s magnet near the sensor on the second lap is gated out without tilting the filter.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::attitude::{Observation, attitude_error_rad, quest};
use adsim_core::filter::{FilterConfig, IMU400_ANGLE_RANDOM_WALK_RAD_PER_SQRT_S, Mekf};
use adsim_core::math::{UnitQuaternion, Vector3};
use adsim_io::sim::trajectory::Trajectory;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The paper's site field (nT, NED).
const FIELD_NED: [f64; 3] = [17_294.0, -6_295.0, -13_869.0];

fn normal3(rng: &mut StdRng) -> Vector3<f64> {
    let mut n = || {
        let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    Vector3::new(n(), n(), n())
}

fn tilt_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    (a.inverse() * Vector3::z())
        .angle(&(b.inverse() * Vector3::z()))
        .to_degrees()
}

struct Errors {
    filter_tilt_rms: f64,
    filter_rms: f64,
    quest_tilt_rms: f64,
    magnet_tilt_worst: f64,
    mag_rejected: u64,
}

fn run(magnet: bool) -> Errors {
    let tr = Trajectory::street_dynamic(3);
    let mut rng = StdRng::seed_from_u64(8);
    let reference = Vector3::from(FIELD_NED);
    let mut f = Mekf::new(FilterConfig::default(), Some(reference)).unwrap();
    let arw = IMU400_ANGLE_RANDOM_WALK_RAD_PER_SQRT_S;
    let bias = Vector3::new(0.003, -0.002, 0.004);
    let (imu_dt, mag_dt) = (1.0 / 20.0, 1.0 / 50.0);
    let duration = tr.natural_duration_s();
    let magnet_from = 150.0;
    let magnet_field = Vector3::new(25_000.0, -15_000.0, 10_000.0);
    let (mut next_imu, mut next_mag) = (0.0f64, 0.003f64);
    let (mut ft2, mut f2, mut qt2, mut n) = (0.0, 0.0, 0.0, 0.0);
    let mut worst = 0.0f64;
    let mut last_accel = None;
    while next_imu < duration {
        if next_mag < next_imu {
            let s = tr.state(next_mag);
            let mut m = s.ned_from_body.inverse() * reference + normal3(&mut rng) * 150.0;
            if magnet && (magnet_from..magnet_from + 10.0).contains(&next_mag) {
                m += magnet_field;
            }
            f.update_mag(next_mag, m).unwrap();
            next_mag += mag_dt;
            continue;
        }
        let t = next_imu;
        // the gyro's mean rate over its interval, from the truth in fine steps
        let mut angle = Vector3::zeros();
        let steps = 10;
        for k in 0..steps {
            let tk = t - imu_dt + (k as f64 + 0.5) * imu_dt / steps as f64;
            angle += tr.state(tk.max(0.0)).rate_in_body_rps * (imu_dt / steps as f64);
        }
        let s = tr.state(t);
        let gyro = angle / imu_dt + bias + normal3(&mut rng) * (arw / imu_dt.sqrt());
        let accel = s.specific_force_in_body_mps2 + normal3(&mut rng) * 0.02;
        f.propagate(t, gyro).unwrap();
        f.update_accel(t, accel).unwrap();
        last_accel = Some(accel);
        if t > 30.0
            && let Some(est) = f.state()
        {
            let m = s.ned_from_body.inverse() * reference;
            let q = quest(&[
                Observation::optimal(accel.normalize(), Vector3::new(0.0, 0.0, -1.0), 0.005),
                Observation::optimal(m.normalize(), reference.normalize(), 0.01),
            ])
            .unwrap()
            .ned_from_body;
            let ft = tilt_deg(&est.ned_from_body, &s.ned_from_body);
            ft2 += ft * ft;
            f2 += attitude_error_rad(&s.ned_from_body, &est.ned_from_body)
                .norm_squared()
                .to_degrees()
                .to_degrees();
            qt2 += tilt_deg(&q, &s.ned_from_body).powi(2);
            n += 1.0;
            if (magnet_from..magnet_from + 12.0).contains(&t) {
                worst = worst.max(ft);
            }
        }
        next_imu += imu_dt;
    }
    assert!(last_accel.is_some());
    Errors {
        filter_tilt_rms: (ft2 / n).sqrt(),
        filter_rms: (f2 / n).sqrt(),
        quest_tilt_rms: (qt2 / n).sqrt(),
        magnet_tilt_worst: worst,
        mag_rejected: f.counts().mag_rejected,
    }
}

#[test]
fn braking_and_cornering_the_filter_beats_snapshot_attitude_and_gates_a_magnet() {
    let clean = run(false);
    let magnet = run(true);
    eprintln!(
        "street-dynamic: filter tilt rms {:.3}°, total rms {:.3}°; QUEST tilt rms {:.2}°; \
         worst tilt around the magnet {:.3}° (the same window without it {:.3}°), {} \
         magnetometer samples rejected",
        clean.filter_tilt_rms,
        clean.filter_rms,
        clean.quest_tilt_rms,
        magnet.magnet_tilt_worst,
        clean.magnet_tilt_worst,
        magnet.mag_rejected - clean.mag_rejected
    );
    // The accelerometer's 0.3 g of braking and cornering tilt QUEST by 8° rms. The filter's
    // low-pass in the inertial frame assumes a bounded velocity; a car changes its speed by
    // 7–12 m/s within seconds, so what the low-pass lets through, (v − H(v))/τ, is up to
    // 2 m/s² while it lasts: measured 2.0° rms, four times better than QUEST, not more (the
    // cure is the GPS velocity, not used here).
    assert!(clean.quest_tilt_rms > 5.0, "{}", clean.quest_tilt_rms);
    assert!(
        clean.filter_tilt_rms < clean.quest_tilt_rms / 3.0,
        "{} vs {}",
        clean.filter_tilt_rms,
        clean.quest_tilt_rms
    );
    assert!(clean.filter_rms < 3.0, "{}", clean.filter_rms);
    // the magnet (10 s at 50 Hz) is rejected and does not tilt the filter
    assert!(magnet.mag_rejected - clean.mag_rejected >= 450);
    assert!(
        magnet.magnet_tilt_worst < 1.1 * clean.magnet_tilt_worst + 0.05,
        "{} against {}",
        magnet.magnet_tilt_worst,
        clean.magnet_tilt_worst
    );
}

//! The MEKF and its smoother on simulated data: consistency (NEES), bias convergence, gating,
//! large rotations, asynchronous rates, gaps and non-finite input.
//!
//! The truth is integrated here with nalgebra's `from_scaled_axis`, independently of the
//! filter's propagation; the sensors are the truth plus Gaussian noise of known σ.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::attitude::{attitude_error_rad, skew};
use adsim_core::filter::{
    ConstantErrors, FilterConfig, FilterError, Matrix12, Mekf, Outcome, Reinit, Row, StepRecord,
    estimate_mag_delay, second_pass, smooth,
};
use adsim_core::math::{Matrix3, SMatrix, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

const G: f64 = 9.80665;
/// The field of the paper's site (nT, NED), dip about −39°.
const FIELD_NED: [f64; 3] = [17_294.0, -6_295.0, -13_869.0];
const IMU_HZ: f64 = 20.0;
const MAG_HZ: f64 = 50.0;
/// Simulated noise: direction σ of each vector sample (rad), gyro ARW (rad/√s) and bias walk.
const ACCEL_SIGMA_RAD: f64 = 0.005;
const MAG_SIGMA_RAD: f64 = 0.01;
const ARW: f64 = 0.001;
const BIAS_WALK_RPS_PER_SQRT_S: f64 = 1e-5;
/// Monte Carlo: runs and the χ² 99 % band of the mean NEES over them (3 d.o.f. each):
/// χ²₃ₘ(0.005)/M and χ²₃ₘ(0.995)/M for M = 40 (χ²₁₂₀: 86.9 and 158.9).
const RUNS: usize = 40;
const NEES_BAND: (f64, f64) = (86.92 / 40.0, 158.95 / 40.0);

fn normal3(rng: &mut StdRng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

/// A unit vector perturbed by an angular σ (per perpendicular axis), scaled to `norm`.
fn noisy(v: Vector3<f64>, sigma_rad: f64, rng: &mut StdRng) -> Vector3<f64> {
    let u = v.normalize();
    let e = normal3(rng) * sigma_rad;
    let e = e - u * u.dot(&e);
    (u + e).normalize() * v.norm()
}

fn matched_config() -> FilterConfig {
    FilterConfig {
        angle_random_walk_rad_per_sqrt_s: ARW,
        bias_instability_rps: BIAS_WALK_RPS_PER_SQRT_S * 10.0,
        bias_correlation_time_s: 100.0,
        initial_bias_sigma_rps: 0.01,
        accel_sigma_rad: ACCEL_SIGMA_RAD,
        mag_sigma_rad: MAG_SIGMA_RAD,
        accel_correlation_time_s: 0.0,
        mag_correlation_time_s: 0.0,
        mag_orientation_sigma_rad: 0.0,
        accel_lowpass_time_constant_s: 0.0,
        lever_arm_m: 0.0,
        rest_rate_rps: 0.0,
        ..FilterConfig::default()
    }
}

type RateFn = fn(f64) -> Vector3<f64>;

/// One simulated run: the truth at each filter output time, and the filter's estimates.
#[derive(Clone)]
struct Sim {
    truth: UnitQuaternion<f64>,
    bias: Vector3<f64>,
    rng: StdRng,
    t: f64,
    rate: RateFn,
    /// ∫ω dt since the last gyro sample (the gyro reports the mean rate of its interval).
    angle_since_gyro: Vector3<f64>,
    /// Constant errors of the accelerometer's and the magnetometer's unit vectors (body):
    /// what a calibration leaves, the same in every sample.
    accel_offset: Vector3<f64>,
    mag_offset: Vector3<f64>,
    /// Constant errors proportional to the vector (scale and non-orthogonality): `u + G u`.
    accel_gain: Matrix3<f64>,
    mag_gain: Matrix3<f64>,
}

impl Sim {
    fn new(seed: u64, start: UnitQuaternion<f64>, rate: RateFn) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let bias = normal3(&mut rng) * 0.005;
        Self {
            truth: start,
            bias,
            rng,
            t: 0.0,
            rate,
            angle_since_gyro: Vector3::zeros(),
            accel_offset: Vector3::zeros(),
            mag_offset: Vector3::zeros(),
            accel_gain: Matrix3::zeros(),
            mag_gain: Matrix3::zeros(),
        }
    }

    /// Advances the truth to `t` in fine steps; returns the mean true rate of the interval.
    fn advance(&mut self, t: f64) -> Vector3<f64> {
        let fine: f64 = 0.001;
        let mut sum = Vector3::zeros();
        let t0 = self.t;
        while self.t < t - 1e-12 {
            let h = fine.min(t - self.t);
            let w = (self.rate)(self.t + 0.5 * h);
            self.truth *= UnitQuaternion::from_scaled_axis(w * h);
            sum += w * h;
            self.angle_since_gyro += w * h;
            self.t += h;
        }
        if t > t0 {
            sum / (t - t0)
        } else {
            Vector3::zeros()
        }
    }

    fn gyro(&mut self, _rate_since_last_advance: Vector3<f64>, dt: f64) -> Vector3<f64> {
        let mean_rate = self.angle_since_gyro / dt;
        self.angle_since_gyro = Vector3::zeros();
        self.bias += normal3(&mut self.rng) * (BIAS_WALK_RPS_PER_SQRT_S * dt.sqrt());
        mean_rate + self.bias + normal3(&mut self.rng) * (ARW / dt.sqrt())
    }

    fn accel(&mut self) -> Vector3<f64> {
        let f = self.truth.inverse() * Vector3::new(0.0, 0.0, -G);
        let u = f.normalize();
        let f = (u + self.accel_gain * u + self.accel_offset).normalize() * G;
        noisy(f, ACCEL_SIGMA_RAD, &mut self.rng)
    }

    fn mag(&mut self) -> Vector3<f64> {
        let m = self.truth.inverse() * Vector3::from(FIELD_NED);
        let u = m.normalize();
        let m = (u + self.mag_gain * u + self.mag_offset).normalize() * m.norm();
        noisy(m, MAG_SIGMA_RAD, &mut self.rng)
    }
}

fn tumble(t: f64) -> Vector3<f64> {
    Vector3::new(
        0.3 * (t / 5.0).sin(),
        0.2 * (t / 7.0 + 1.0).sin(),
        0.4 * (t / 3.0).cos(),
    )
}

/// Runs a 20 Hz IMU and a 50 Hz magnetometer, asynchronous (the magnetometer offset by 3 ms),
/// for `duration_s`, calling `check` after every IMU epoch.
fn run(
    mekf: &mut Mekf,
    sim: &mut Sim,
    duration_s: f64,
    mut mag_hook: impl FnMut(f64, Vector3<f64>) -> Vector3<f64>,
    mut check: impl FnMut(&Mekf, &Sim),
) {
    let mut next_imu = 0.0;
    let mut next_mag = 0.003;
    let mut last_imu = 0.0;
    while next_imu <= duration_s {
        if next_mag < next_imu {
            sim.advance(next_mag);
            let m = sim.mag();
            let m = mag_hook(next_mag, m);
            mekf.update_mag(next_mag, m).unwrap();
            next_mag += 1.0 / MAG_HZ;
            continue;
        }
        let dt = next_imu - last_imu;
        let w = sim.advance(next_imu);
        let g = sim.gyro(w, dt.max(1.0 / IMU_HZ));
        mekf.propagate(next_imu, g).unwrap();
        let f = sim.accel();
        mekf.update_accel(next_imu, f).unwrap();
        check(mekf, sim);
        last_imu = next_imu;
        next_imu += 1.0 / IMU_HZ;
    }
}

fn nees(mekf: &Mekf, sim: &Sim) -> (f64, f64) {
    let s = mekf.state().unwrap();
    let e = attitude_error_rad(&sim.truth, &s.ned_from_body);
    let p = s.attitude_covariance_rad2();
    let att = e.dot(&(p.try_inverse().unwrap() * e));
    let eb = sim.bias - s.gyro_bias_rps;
    let pb = s.covariance.fixed_view::<3, 3>(3, 3).into_owned();
    let bias = eb.dot(&(pb.try_inverse().unwrap() * eb));
    (att, bias)
}

#[test]
fn mean_nees_is_inside_the_99_percent_band_and_the_bias_converges() {
    let reference = Vector3::from(FIELD_NED);
    let samples_from_s = 20.0;
    let mut sum_att = 0.0;
    let mut sum_bias = 0.0;
    let mut count = 0usize;
    let mut bias_within_3_sigma = 0usize;
    for seed in 0..RUNS as u64 {
        let mut mekf = Mekf::new(matched_config(), Some(reference)).unwrap();
        let start = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0 + seed as f64);
        let mut sim = Sim::new(seed, start, tumble);
        let (mut a, mut b, mut n) = (0.0, 0.0, 0usize);
        run(
            &mut mekf,
            &mut sim,
            120.0,
            |_, m| m,
            |f, s| {
                if s.t >= samples_from_s && f.is_initialised() {
                    let (x, y) = nees(f, s);
                    a += x;
                    b += y;
                    n += 1;
                }
            },
        );
        sum_att += a / n as f64;
        sum_bias += b / n as f64;
        count += 1;
        let st = mekf.state().unwrap();
        let err = sim.bias - st.gyro_bias_rps;
        let ok = (0..3).all(|i| err[i].abs() < 3.0 * st.covariance[(3 + i, 3 + i)].sqrt());
        bias_within_3_sigma += usize::from(ok);
        // converged: well below the initial 0.01 rad/s σ
        assert!(err.norm() < 1e-3, "seed {seed}: bias error {err:?}");
    }
    let mean_att = sum_att / count as f64;
    let mean_bias = sum_bias / count as f64;
    eprintln!("mean NEES attitude {mean_att:.3}, bias {mean_bias:.3} (band {NEES_BAND:?})");
    assert!(
        mean_att > NEES_BAND.0 && mean_att < NEES_BAND.1,
        "attitude NEES {mean_att}"
    );
    assert!(
        mean_bias > NEES_BAND.0 && mean_bias < NEES_BAND.1,
        "bias NEES {mean_bias}"
    );
    assert!(
        bias_within_3_sigma >= RUNS - 2,
        "{bias_within_3_sigma}/{RUNS}"
    );
}

/// A draw of `N(0, diag(σ²))` in a frame rotated by `frame` (an anisotropic covariance).
fn draw(rng: &mut StdRng, sigma: [f64; 3], frame: &UnitQuaternion<f64>) -> Vector3<f64> {
    let n = normal3(rng);
    frame * Vector3::new(n.x * sigma[0], n.y * sigma[1], n.z * sigma[2])
}

fn covariance(sigma: [f64; 3], frame: &UnitQuaternion<f64>) -> Matrix3<f64> {
    let r = frame.to_rotation_matrix().into_inner();
    let d = Matrix3::from_diagonal(&Vector3::new(
        sigma[0] * sigma[0],
        sigma[1] * sigma[1],
        sigma[2] * sigma[2],
    ));
    r * d * r.transpose()
}

/// A sensor's `ψ` covariance: the offset's and i.i.d. entries of `G` with σ `gain_sigma`.
fn psi_covariance(offset: Matrix3<f64>, gain_sigma: f64) -> Matrix12 {
    let mut p = Matrix12::zeros();
    p.fixed_view_mut::<3, 3>(0, 0).copy_from(&offset);
    for i in 3..12 {
        p[(i, i)] = gain_sigma * gain_sigma;
    }
    p
}

fn draw_gain(rng: &mut StdRng, sigma: f64) -> Matrix3<f64> {
    Matrix3::from_fn(|_, _| {
        let x: f64 = StandardNormal.sample(rng);
        x * sigma
    })
}

/// Constant errors of the vectors (a calibration's offsets and gains, a reference field's
/// direction), each drawn once per run from its covariance and several times the white
/// noise's σ: the filter carries them as consider states, so its σ covers the error however
/// long it averages. Both update kinds of the magnetometer (vector; heading-only without a
/// reference), on the tumbling body.
#[test]
fn constant_vector_errors_are_covered_by_the_sigma() {
    let accel_sigma = [0.004, 0.008, 0.002];
    let mag_sigma = [0.012, 0.006, 0.009];
    let ref_sigma = [0.005, 0.005, 0.002];
    let (accel_gain_sigma, mag_gain_sigma) = (0.003, 0.006);
    let frame_a = UnitQuaternion::from_euler_angles(0.3, -0.5, 1.0);
    let frame_m = UnitQuaternion::from_euler_angles(-0.7, 0.2, 0.4);
    let constant = ConstantErrors {
        accel: psi_covariance(covariance(accel_sigma, &frame_a), accel_gain_sigma),
        mag: psi_covariance(covariance(mag_sigma, &frame_m), mag_gain_sigma),
        mag_reference: covariance(ref_sigma, &UnitQuaternion::identity()),
        mag_accel: Matrix12::zeros(),
    };
    for with_reference in [true, false] {
        let (mut sum, mut untreated, mut count) = (0.0, 0.0, 0usize);
        for seed in 0..RUNS as u64 {
            let start = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0 + seed as f64);
            let mut sim = Sim::new(100 + seed, start, tumble);
            sim.accel_offset = draw(&mut sim.rng, accel_sigma, &frame_a);
            sim.mag_offset = draw(&mut sim.rng, mag_sigma, &frame_m);
            sim.accel_gain = draw_gain(&mut sim.rng, accel_gain_sigma);
            sim.mag_gain = draw_gain(&mut sim.rng, mag_gain_sigma);
            let ref_offset = draw(&mut sim.rng, ref_sigma, &UnitQuaternion::identity());
            let truth_ref = Vector3::from(FIELD_NED);
            let used_ref = (truth_ref.normalize() - ref_offset).normalize() * truth_ref.norm();
            let reference = with_reference.then_some(used_ref);
            // without a reference the heading is magnetic north of the true field
            let declination = truth_ref.y.atan2(truth_ref.x);
            let magnetic_from_true = UnitQuaternion::from_euler_angles(0.0, 0.0, -declination);
            for (carried, total) in [(true, &mut sum), (false, &mut untreated)] {
                let mut s = sim.clone();
                let mut mekf = Mekf::new(matched_config(), reference).unwrap();
                if carried {
                    mekf = mekf.with_constant_errors(constant).unwrap();
                }
                let (mut a, mut n) = (0.0, 0usize);
                run(
                    &mut mekf,
                    &mut s,
                    120.0,
                    |_, m| m,
                    |f, s| {
                        if s.t >= 20.0 && f.is_initialised() {
                            let st = f.state().unwrap();
                            let truth = if with_reference {
                                s.truth
                            } else {
                                magnetic_from_true * s.truth
                            };
                            let e = attitude_error_rad(&truth, &st.ned_from_body);
                            let p = st.attitude_covariance_rad2();
                            a += e.dot(&(p.try_inverse().unwrap() * e));
                            n += 1;
                        }
                    },
                );
                *total += a / n as f64;
            }
            count += 1;
        }
        let mean = sum / count as f64;
        let mean_untreated = untreated / count as f64;
        eprintln!(
            "reference {with_reference}: mean NEES {mean:.3} with the consider states, \
             {mean_untreated:.3} without (band {NEES_BAND:?})"
        );
        assert!(
            mean > NEES_BAND.0 && mean < NEES_BAND.1,
            "reference {with_reference}: NEES {mean}"
        );
        // the test can fail: without the consider states the same errors are not covered
        assert!(mean_untreated > NEES_BAND.1, "{mean_untreated}");
    }
}

/// A magnetometer whose samples are older than the gyro's rate by a delay the filter does not
/// know (a serial frame's duration: an HMR2300 line is 14.6 ms at 19 200 baud) turns the field
/// by `δ·(ω × m̂)` while the body turns: an error that repeats over a turn and reverses with it,
/// neither white nor constant. With the delay carried as a consider state of its σ
/// (`FilterConfig::mag_delay_sigma_s`) the σ covers it (the delay drawn from that σ per run);
/// without it the same runs' NEES is beyond the band and more field updates are gated out.
#[test]
fn a_magnetometer_delay_is_covered_by_the_sigma() {
    const DELAY_SIGMA_S: f64 = 0.015;
    let reference = Vector3::from(FIELD_NED);
    let (mut sum, mut untreated, mut count) = (0.0, 0.0, 0usize);
    let (mut sq, mut sq_untreated, mut samples) = (0.0, 0.0, 0usize);
    let mut rejected = [0u64; 2];
    for seed in 0..RUNS as u64 {
        let start = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0 + seed as f64);
        let mut sim = Sim::new(300 + seed, start, tumble);
        let z: f64 = StandardNormal.sample(&mut sim.rng);
        let delay_s = DELAY_SIGMA_S * z;
        for (carried, total) in [(true, &mut sum), (false, &mut untreated)] {
            let mut s = sim.clone();
            let config = FilterConfig {
                mag_delay_sigma_s: if carried { DELAY_SIGMA_S } else { 0.0 },
                ..matched_config()
            };
            let mut mekf = Mekf::new(config, Some(reference)).unwrap();
            let (mut a, mut n, mut e2) = (0.0, 0usize, 0.0);
            run(
                &mut mekf,
                &mut s,
                120.0,
                // the sample at t is the field of t − δ: the body turned by ω δ since
                |t, m| UnitQuaternion::from_scaled_axis(tumble(t) * delay_s) * m,
                |f, s| {
                    if s.t >= 20.0 && f.is_initialised() {
                        let st = f.state().unwrap();
                        let e = attitude_error_rad(&s.truth, &st.ned_from_body);
                        let p = st.attitude_covariance_rad2();
                        a += e.dot(&(p.try_inverse().unwrap() * e));
                        e2 += e.norm_squared();
                        n += 1;
                    }
                },
            );
            *total += a / n as f64;
            if carried {
                sq += e2;
                samples += n;
            } else {
                sq_untreated += e2;
            }
            rejected[usize::from(!carried)] += mekf.counts().mag_rejected;
        }
        count += 1;
    }
    let mean = sum / count as f64;
    let mean_untreated = untreated / count as f64;
    let rms = (sq / samples as f64).sqrt().to_degrees();
    let rms_untreated = (sq_untreated / samples as f64).sqrt().to_degrees();
    eprintln!(
        "mean NEES {mean:.3} with the delay carried, {mean_untreated:.3} without (band \
         {NEES_BAND:?}); error rms {rms:.4}° / {rms_untreated:.4}°; magnetometer updates \
         rejected {} / {}",
        rejected[0], rejected[1]
    );
    assert!(mean > NEES_BAND.0 && mean < NEES_BAND.1, "NEES {mean}");
    // the test can fail: without the delay's σ the same runs are not covered
    assert!(mean_untreated > NEES_BAND.1, "{mean_untreated}");
    // and carrying it costs no accuracy: the delayed field is trusted less during turns
    assert!(rms <= rms_untreated * 1.05, "{rms} vs {rms_untreated}");
}

#[test]
fn smoother_is_consistent_and_better_than_the_filter() {
    let reference = Vector3::from(FIELD_NED);
    let mut mekf = Mekf::new(matched_config(), Some(reference)).unwrap();
    let mut sim = Sim::new(7, UnitQuaternion::identity(), tumble);
    let mut records = Vec::new();
    let mut truths = Vec::new();
    let mut next_mag = 0.003;
    for k in 0..(60.0 * IMU_HZ) as usize {
        let t = k as f64 / IMU_HZ;
        let w = sim.advance(t);
        let g = sim.gyro(w, 1.0 / IMU_HZ);
        let f = sim.accel();
        // magnetometer samples that fall in this epoch are taken at the epoch (rate mismatch)
        let mut m = None;
        while next_mag <= t {
            m = Some(sim.mag());
            next_mag += 1.0 / MAG_HZ;
        }
        records.push(mekf.step(t, Some(g), Some(f), m).unwrap());
        truths.push(sim.truth);
    }
    let filtered: Vec<_> = records.clone();
    smooth(&mut records);
    let err = |r: &adsim_core::filter::StepRecord, q: &UnitQuaternion<f64>| {
        let e = attitude_error_rad(q, &r.ned_from_body);
        let p = r.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        (e.norm_squared(), e.dot(&(p.try_inverse().unwrap() * e)))
    };
    let from = (10.0 * IMU_HZ) as usize;
    let (mut fe, mut se, mut sn) = (0.0, 0.0, 0.0);
    for k in from..records.len() {
        fe += err(&filtered[k], &truths[k]).0;
        let (e2, n) = err(&records[k], &truths[k]);
        se += e2;
        sn += n;
    }
    let m = (records.len() - from) as f64;
    let (f_rms, s_rms, s_nees) = ((fe / m).sqrt(), (se / m).sqrt(), sn / m);
    eprintln!(
        "filter rms {:.4}°, smoother rms {:.4}°, smoother NEES {s_nees:.2}",
        f_rms.to_degrees(),
        s_rms.to_degrees()
    );
    assert!(s_rms < 0.9 * f_rms);
    // one run, correlated in time: a wide band around 3
    assert!(s_nees > 1.0 && s_nees < 9.0);
}

#[test]
fn a_step_without_the_smoothers_record_gives_the_same_estimates() {
    let reference = Vector3::from(FIELD_NED);
    let mut recorded = Mekf::new(matched_config(), Some(reference)).unwrap();
    let mut unrecorded = recorded.clone();
    let mut sim = Sim::new(11, UnitQuaternion::identity(), tumble);
    let mut records = Vec::new();
    let mut next_mag = 0.003;
    for k in 0..(40.0 * IMU_HZ) as usize {
        // a 3 s gap in the IMU (a re-initialisation) and a non-finite gyro sample
        let t = k as f64 / IMU_HZ + if k >= 400 { 3.0 } else { 0.0 };
        let w = sim.advance(t);
        let g = if k == 200 {
            Vector3::new(f64::NAN, 0.0, 0.0)
        } else {
            sim.gyro(w, 1.0 / IMU_HZ)
        };
        let f = sim.accel();
        let mut m = None;
        while next_mag <= t {
            m = Some(sim.mag());
            next_mag += 1.0 / MAG_HZ;
        }
        let a = recorded.step(t, Some(g), Some(f), m).unwrap();
        // the filter alone, except for a stretch of recorded steps in between
        let b = if (300..320).contains(&k) {
            unrecorded.step(t, Some(g), Some(f), m).unwrap()
        } else {
            unrecorded.step_unrecorded(t, Some(g), Some(f), m).unwrap()
        };
        assert_eq!(
            (
                a.t_s,
                a.initialised,
                a.ned_from_body,
                a.gyro_bias_rps,
                a.covariance
            ),
            (
                b.t_s,
                b.initialised,
                b.ned_from_body,
                b.gyro_bias_rps,
                b.covariance
            ),
            "step {k}"
        );
        assert_eq!(
            (a.rejected_accel, a.rejected_mag),
            (b.rejected_accel, b.rejected_mag)
        );
        if !(300..320).contains(&k) {
            assert!(!b.linked);
            assert_eq!(b.transition, SMatrix::<f64, 6, 6>::identity());
            assert_eq!(
                (
                    b.prior_ned_from_body,
                    b.prior_gyro_bias_rps,
                    b.prior_covariance
                ),
                (b.ned_from_body, b.gyro_bias_rps, b.covariance)
            );
            records.push(b);
        }
    }
    assert_eq!(recorded.counts(), unrecorded.counts());
    assert!(recorded.counts().reinit_gap >= 1 && recorded.counts().skipped >= 1);
    assert_eq!(recorded.state(), unrecorded.state());
    // the smoother leaves such records as they are
    let before = records.clone();
    smooth(&mut records);
    assert_eq!(records, before);
    // a propagation step with the errors of `step`
    assert!(matches!(
        unrecorded.step_unrecorded(f64::NAN, None, None, None),
        Err(FilterError::NonFiniteInput { .. })
    ));
    assert!(matches!(
        unrecorded.step_unrecorded(0.0, Some(Vector3::zeros()), None, None),
        Err(FilterError::TimeNotIncreasing { .. })
    ));
}

/// A 100 Hz IMU and magnetometer whose field is `delay_steps` samples old, over a fast tumble
/// (up to ~2 rad/s, where 20 ms turn the field by 2°); the first pass smoothed, the rows and the
/// truth.
fn delayed_mag_run(
    delay_steps: usize,
    seed: u64,
) -> (Vec<StepRecord>, Vec<Row>, Vec<UnitQuaternion<f64>>) {
    fn fast(t: f64) -> Vector3<f64> {
        Vector3::new(
            1.2 * (t * 1.3).sin(),
            0.8 * (t * 0.9 + 1.0).sin(),
            1.5 * (t * 1.7).cos(),
        )
    }
    let hz = 100.0;
    let mut mekf = Mekf::new(matched_config(), Some(Vector3::from(FIELD_NED))).unwrap();
    let mut sim = Sim::new(seed, UnitQuaternion::identity(), fast);
    let (mut records, mut rows, mut truths) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..(60.0 * hz) as usize {
        let t = k as f64 / hz;
        let w = sim.advance(t);
        let g = sim.gyro(w, 1.0 / hz);
        let f = sim.accel();
        truths.push(sim.truth);
        let old = truths[k.saturating_sub(delay_steps)];
        let m = old.inverse() * Vector3::from(FIELD_NED);
        let m = noisy(m, MAG_SIGMA_RAD, &mut sim.rng);
        let row = Row {
            t_s: t,
            gyro_rps: Some(g),
            specific_force_mps2: Some(f),
            mag: Some(m),
            accel_reference_sigma_mps2: 0.0,
        };
        records.push(
            mekf.step(t, row.gyro_rps, row.specific_force_mps2, row.mag)
                .unwrap(),
        );
        rows.push(row);
    }
    smooth(&mut records);
    (records, rows, truths)
}

fn rms_deg(records: &[StepRecord], truths: &[UnitQuaternion<f64>], from: usize) -> f64 {
    let mut sum = 0.0;
    for (r, q) in records.iter().zip(truths).skip(from) {
        sum += attitude_error_rad(q, &r.ned_from_body).norm_squared();
    }
    (sum / (records.len() - from) as f64).sqrt().to_degrees()
}

#[test]
fn the_second_pass_finds_and_removes_a_magnetometer_delay() {
    let from = 1000;
    for (delay_steps, seed) in [(2, 11), (0, 12)] {
        let delay_s = delay_steps as f64 * 0.01;
        let (mut records, rows, truths) = delayed_mag_run(delay_steps, seed);
        let d = estimate_mag_delay(&records, |i| rows[i].gyro_rps, |i| rows[i].mag).unwrap();
        // the first pass has partly followed the delayed field (this magnetometer is trusted
        // tightly, 0.6°), so the estimate is short of the delay by that share
        assert!(
            d.delay_s > 0.6 * delay_s - 0.002 && d.delay_s < 1.1 * delay_s + 0.002,
            "{delay_s} s: {d:?}"
        );
        let first = rms_deg(&records, &truths, from);
        let mut gravity = vec![None; records.len()];
        let pass = second_pass(
            matched_config(),
            Some(Vector3::from(FIELD_NED)),
            ConstantErrors::default(),
            |i| rows[i],
            &mut records,
            &mut gravity,
        )
        .unwrap();
        let second = rms_deg(&records, &truths, from);
        eprintln!("delay {delay_s} s: estimated {d:?}; rms {first:.3}° → {second:.3}°");
        // a delay is removed only when it is significant: a zero delay is not
        if delay_steps > 0 {
            assert_eq!(pass.mag_delay, Some(d));
        } else {
            assert!(d.delay_s.abs() < 3.0 * d.sigma_s, "{d:?}");
            assert_eq!(pass.mag_delay, None);
        }
        // this configuration takes the raw specific force (no low-pass): nothing to filter
        assert_eq!(matched_config().accel_lowpass_time_constant_s, 0.0);
        assert_eq!(pass.gravity_rows, 0);
        if delay_steps > 0 {
            // the delay is the largest error of this run: removing it must show
            assert!(second < 0.7 * first, "{first} → {second}");
        } else {
            assert!(second < 1.1 * first, "{first} → {second}");
        }
    }
    // a scratch buffer of the wrong length is an error, and nothing is changed
    let (mut records, rows, _) = delayed_mag_run(0, 13);
    let before = records.clone();
    let mut short = vec![None; 3];
    let r = second_pass(
        matched_config(),
        Some(Vector3::from(FIELD_NED)),
        ConstantErrors::default(),
        |i| rows[i],
        &mut records,
        &mut short,
    );
    assert!(matches!(r, Err(FilterError::InvalidConfig { .. })));
    assert_eq!(records, before);
}

#[test]
fn zero_phase_gravity_is_the_specific_force_low_passed_both_ways() {
    // a 0.5 Hz linear acceleration of 1 m/s² along north (a bounded velocity) while tumbling:
    // the zero-phase low-pass (τ = 3 s) in the strapdown frame removes it; gravity survives
    let (mut records, rows, truths) = delayed_mag_run(0, 14);
    let mut rows = rows;
    for (r, q) in rows.iter_mut().zip(&truths) {
        let a = Vector3::new((std::f64::consts::PI * r.t_s).sin(), 0.0, -G);
        r.specific_force_mps2 = Some(q.inverse() * a);
    }
    let mut out = vec![None; records.len()];
    let n = adsim_core::filter::zero_phase_gravity(
        &records,
        |i| rows[i].gyro_rps,
        |i| rows[i].specific_force_mps2,
        3.0,
        &mut out,
    );
    assert_eq!(n, records.len());
    let mut worst: f64 = 0.0;
    for k in 1500..records.len() - 1500 {
        let g = out[k].unwrap();
        let truth = truths[k].inverse() * Vector3::new(0.0, 0.0, -G);
        worst = worst.max(g.angle(&truth).to_degrees());
    }
    // 1 m/s² at 0.5 Hz (5.8° of the raw direction) through the Butterworth twice leaves
    // 1/(1 + (f/fc)⁴) ≈ 0.0005 of it; what remains is the strapdown frame's random walk over
    // the filter's window (ARW·√τ ≈ 0.1°)
    eprintln!("worst gravity direction error {worst:.3}°");
    assert!(worst < 0.3, "{worst}");
    // a wrong-length buffer or a time constant of 0: nothing written
    let mut short = vec![None; 2];
    assert_eq!(
        adsim_core::filter::zero_phase_gravity(&records, |_| None, |_| None, 3.0, &mut short),
        0
    );
    assert_eq!(
        adsim_core::filter::zero_phase_gravity(&records, |_| None, |_| None, 0.0, &mut out),
        0
    );
    records.clear();
}

#[test]
fn heading_through_180_and_pitch_through_90_degrees() {
    fn spin(t: f64) -> Vector3<f64> {
        // yaw at 30 °/s (through ±180° several times), then a pitch-up to 90° and over
        if t < 30.0 {
            Vector3::new(0.0, 0.0, 30f64.to_radians())
        } else {
            Vector3::new(0.0, 20f64.to_radians(), 0.0)
        }
    }
    let mut mekf = Mekf::new(matched_config(), Some(Vector3::from(FIELD_NED))).unwrap();
    let mut sim = Sim::new(3, UnitQuaternion::identity(), spin);
    let mut worst: f64 = 0.0;
    run(
        &mut mekf,
        &mut sim,
        45.0,
        |_, m| m,
        |f, s| {
            if s.t > 5.0 {
                let e = attitude_error_rad(&s.truth, &f.state().unwrap().ned_from_body);
                worst = worst.max(e.norm());
            }
        },
    );
    assert!(
        worst.to_degrees() < 2.0,
        "worst error {}°",
        worst.to_degrees()
    );
}

fn tilt_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let down = Vector3::z();
    let da = a.inverse() * down;
    let db = b.inverse() * down;
    da.angle(&db).to_degrees()
}

#[test]
fn a_magnet_for_10_s_is_rejected_counted_and_does_not_tilt() {
    for reference in [Some(Vector3::from(FIELD_NED)), None] {
        let tilt_errors = |disturb: bool| {
            let mut f = Mekf::new(matched_config(), reference).unwrap();
            let mut sim = Sim::new(11, UnitQuaternion::identity(), tumble);
            let magnet = Vector3::new(30_000.0, -20_000.0, 15_000.0);
            let mut worst: f64 = 0.0;
            run(
                &mut f,
                &mut sim,
                60.0,
                |t, m| {
                    if disturb && (30.0..40.0).contains(&t) {
                        m + magnet
                    } else {
                        m
                    }
                },
                |f, s| {
                    if (30.0..41.0).contains(&s.t) {
                        let q = f.state().unwrap().ned_from_body;
                        worst = worst.max(tilt_deg(&q, &s.truth));
                    }
                },
            );
            (f.counts(), worst)
        };
        let (clean, clean_worst) = tilt_errors(false);
        let (dist, dist_worst) = tilt_errors(true);
        let rejected = dist.mag_rejected - clean.mag_rejected;
        assert!(
            rejected as f64 >= 0.95 * 10.0 * MAG_HZ,
            "{rejected} rejected"
        );
        // roll/pitch keep the accuracy of the undisturbed run
        assert!(
            dist_worst < 1.2 * clean_worst + 0.02,
            "tilt error {dist_worst}° against {clean_worst}° undisturbed"
        );
    }
}

#[test]
fn magnetometer_spikes_and_accelerometer_bumps_are_gated() {
    let mut mekf = Mekf::new(matched_config(), Some(Vector3::from(FIELD_NED))).unwrap();
    let mut sim = Sim::new(5, UnitQuaternion::identity(), tumble);
    let mut spikes = 0;
    let down_in_body = std::cell::Cell::new(Vector3::z());
    run(
        &mut mekf,
        &mut sim,
        40.0,
        |t, m| {
            // a spike every 2 s: the field turned by 20° about the vertical (a heading error),
            // the magnitude and the dip kept
            if t > 10.0 && (t % 2.0) < 0.02 {
                spikes += 1;
                UnitQuaternion::from_scaled_axis(down_in_body.get() * 0.35) * m
            } else {
                m
            }
        },
        |f, s| {
            let _ = f;
            down_in_body.set(s.truth.inverse() * Vector3::z());
        },
    );
    assert!(spikes > 10);
    assert!(
        mekf.counts().mag_rejected as i32 >= spikes - 1,
        "{:?}",
        mekf.counts()
    );
    // accelerometer bumps, one sample each: a 10° turn of the specific force at |f| = g is
    // gated out; a 3 m/s² shove (|f| ≠ g) is down-weighted. The tilt holds either way.
    let mut t = (sim.t * IMU_HZ).ceil() / IMU_HZ;
    for (turn, shove) in [(0.17, 0.0), (0.0, 3.0)] {
        t += 1.0 / IMU_HZ;
        let w = sim.advance(t);
        mekf.propagate(t, sim.gyro(w, 1.0 / IMU_HZ)).unwrap();
        let before = mekf.state().unwrap();
        let f = UnitQuaternion::from_scaled_axis(Vector3::new(turn, 0.0, 0.0)) * sim.accel()
            + sim.truth.inverse() * Vector3::new(shove, 0.0, 0.0);
        let rejected_before = mekf.counts().accel_rejected;
        let o = mekf.update_accel(t, f).unwrap();
        if turn > 0.0 {
            assert!(matches!(o, Outcome::Rejected { .. }), "{o:?}");
            assert_eq!(mekf.counts().accel_rejected, rejected_before + 1);
        }
        let after = mekf.state().unwrap();
        assert!(tilt_deg(&before.ned_from_body, &after.ned_from_body) < 0.05);
    }
}

#[test]
fn a_5_s_imu_gap_reinitialises_and_nan_input_is_an_error_not_a_panic() {
    let mut mekf = Mekf::new(matched_config(), Some(Vector3::from(FIELD_NED))).unwrap();
    let mut sim = Sim::new(9, UnitQuaternion::identity(), tumble);
    run(&mut mekf, &mut sim, 20.0, |_, m| m, |_, _| {});
    assert!(mekf.is_initialised());
    // NaN and infinite samples: errors, the state unchanged
    let s0 = mekf.state().unwrap();
    let t = sim.t;
    for bad in [f64::NAN, f64::INFINITY] {
        let v = Vector3::new(bad, 0.0, 1.0);
        assert!(matches!(
            mekf.propagate(t + 0.01, v),
            Err(FilterError::NonFiniteInput { .. })
        ));
        assert!(mekf.update_accel(t, v).is_err());
        assert!(mekf.update_mag(t, v).is_err());
        assert!(mekf.propagate(bad, Vector3::zeros()).is_err());
    }
    assert_eq!(mekf.state().unwrap(), s0);
    // step() skips non-finite rows instead
    let r = mekf
        .step(t, Some(Vector3::new(f64::NAN, 0.0, 0.0)), None, None)
        .unwrap();
    assert!(r.initialised);
    // 5 s without the IMU (the magnetometer goes on, it is skipped without propagation)
    let mut tm = t + 0.02;
    while tm < t + 5.0 {
        sim.advance(tm);
        let m = sim.mag();
        let o = mekf.update_mag(tm, m).unwrap();
        assert_eq!(o, Outcome::Deferred);
        tm += 1.0 / MAG_HZ;
    }
    let accepted_before_gap_end = mekf.counts().mag_accepted;
    let t1 = t + 5.0;
    let w = sim.advance(t1);
    mekf.propagate(t1, sim.gyro(w, 1.0 / IMU_HZ)).unwrap();
    assert!(!mekf.is_initialised());
    assert_eq!(mekf.counts().mag_accepted, accepted_before_gap_end);
    assert!(mekf.counts().skipped >= 240, "{:?}", mekf.counts());
    assert!(matches!(mekf.last_reinit(), Some((_, Reinit::Gap { gap_s })) if gap_s > 4.9));
    assert_eq!(mekf.counts().reinit_gap, 1);
    // the next accelerometer and magnetometer samples re-initialise from QUEST
    let f = sim.accel();
    mekf.update_accel(t1, f).unwrap();
    let m = sim.mag();
    assert_eq!(
        mekf.update_mag(t1 + 0.003, m).unwrap(),
        Outcome::Initialised
    );
    let e = attitude_error_rad(&sim.truth, &mekf.state().unwrap().ned_from_body);
    assert!(e.norm().to_degrees() < 3.0);
    // a time going backwards is an error
    assert!(matches!(
        mekf.propagate(t1 - 10.0, Vector3::zeros()),
        Err(FilterError::TimeNotIncreasing { .. })
    ));
}

#[test]
fn rest_detector_learns_the_bias() {
    fn still(_: f64) -> Vector3<f64> {
        Vector3::zeros()
    }
    let config = FilterConfig {
        rest_rate_rps: 0.05,
        ..matched_config()
    };
    let mut mekf = Mekf::new(config, Some(Vector3::from(FIELD_NED))).unwrap();
    let mut sim = Sim::new(13, UnitQuaternion::identity(), still);
    run(&mut mekf, &mut sim, 30.0, |_, m| m, |_, _| {});
    assert!(mekf.is_at_rest());
    assert!(mekf.counts().rest_updates > 100);
    let st = mekf.state().unwrap();
    assert!((sim.bias - st.gyro_bias_rps).norm() < 5e-4);
}

#[test]
fn config_is_validated() {
    let bad = FilterConfig {
        accel_sigma_rad: f64::NAN,
        ..FilterConfig::default()
    };
    assert!(matches!(
        Mekf::new(bad, None),
        Err(FilterError::InvalidConfig {
            field: "accel_sigma_rad"
        })
    ));
    assert!(matches!(
        Mekf::new(FilterConfig::default(), Some(Vector3::zeros())),
        Err(FilterError::InvalidReference)
    ));
}

/// A magnetometer error that is constant in the body frame (a calibration residual; here the
/// field turned by 1° about the body's z axis) is one error while the body holds still, not a
/// new one per sample: with the orientation-dependent σ the heading σ after a minute at rest
/// still covers it; without it the filter averages it away as if it were white.
#[test]
fn a_rest_does_not_average_away_the_orientation_dependent_mag_error() {
    let rest: RateFn = |_| Vector3::zeros();
    let turn = UnitQuaternion::from_scaled_axis(Vector3::z() * 1f64.to_radians());
    let heading_error_in_sigmas = |orientation_sigma_rad: f64| {
        let config = FilterConfig {
            mag_orientation_sigma_rad: orientation_sigma_rad,
            ..matched_config()
        };
        let mut f = Mekf::new(config, Some(Vector3::from(FIELD_NED))).unwrap();
        let mut sim = Sim::new(3, UnitQuaternion::identity(), rest);
        let mut last = None;
        run(
            &mut f,
            &mut sim,
            60.0,
            |_, m| turn * m,
            |f, s| {
                if let Some(st) = f.state() {
                    let e = attitude_error_rad(&s.truth, &st.ned_from_body);
                    let u = st.ned_from_body.inverse() * Vector3::z();
                    let var = u.dot(&(st.attitude_covariance_rad2() * u));
                    last = Some((e.dot(&u), var.sqrt()));
                }
            },
        );
        let (e, sigma) = last.unwrap();
        assert!(
            e.abs().to_degrees() > 0.5,
            "heading error {}°",
            e.to_degrees()
        );
        (e / sigma).abs()
    };
    let with = heading_error_in_sigmas(0.02);
    let without = heading_error_in_sigmas(0.0);
    assert!(with < 3.0, "{with} σ with the orientation-dependent part");
    assert!(without > 10.0, "{without} σ without it");
}

/// Two sensors' constant errors that are one error (calibrations that share a measurement):
/// both vectors turned by the same small rotation `δθ`, drawn once per run (`G = [δθ×]` for
/// both). No update can see a common rotation, so the σ must carry all of it: with the
/// cross-covariance (`ConstantErrors::mag_accel`) the filter's σ covers the error; the same
/// errors taken as independent are averaged between the two sensors, and the σ is smaller.
#[test]
fn correlated_constant_errors_of_the_two_sensors_are_covered_by_the_sigma() {
    let sigma = [0.006, 0.008, 0.005];
    let frame = UnitQuaternion::from_euler_angles(0.4, -0.3, 0.8);
    let rotation = covariance(sigma, &frame);
    // ψ = (d, G row by row) = S δθ for G = [δθ×]
    let mut s_map = SMatrix::<f64, 12, 3>::zeros();
    for k in 0..3 {
        let mut e = Vector3::zeros();
        e[k] = 1.0;
        let g = skew(&e);
        for r in 0..3 {
            for c in 0..3 {
                s_map[(3 + 3 * r + c, k)] = g[(r, c)];
            }
        }
    }
    let psi = s_map * rotation * s_map.transpose();
    let small = Matrix12::identity() * 1e-8;
    let mut constant = ConstantErrors {
        accel: psi + small,
        mag: psi + small,
        mag_reference: Matrix3::zeros(),
        mag_accel: Matrix12::zeros(),
    };
    let independent = constant;
    constant.mag_accel = psi;
    let reference = Vector3::from(FIELD_NED);
    let (mut sum, mut apart) = (0.0, 0.0);
    for seed in 0..RUNS as u64 {
        let start = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0 + seed as f64);
        let mut sim = Sim::new(300 + seed, start, tumble);
        let g = skew(&draw(&mut sim.rng, sigma, &frame));
        sim.accel_gain = g;
        sim.mag_gain = g;
        for (c, total) in [(constant, &mut sum), (independent, &mut apart)] {
            let mut s = sim.clone();
            let mut mekf = Mekf::new(matched_config(), Some(reference))
                .unwrap()
                .with_constant_errors(c)
                .unwrap();
            let (mut a, mut n) = (0.0, 0usize);
            run(
                &mut mekf,
                &mut s,
                120.0,
                |_, m| m,
                |f, s| {
                    if s.t >= 20.0 && f.is_initialised() {
                        let st = f.state().unwrap();
                        let e = attitude_error_rad(&s.truth, &st.ned_from_body);
                        let p = st.attitude_covariance_rad2();
                        a += e.dot(&(p.try_inverse().unwrap() * e));
                        n += 1;
                    }
                },
            );
            *total += a / n as f64;
        }
    }
    let (mean, mean_apart) = (sum / RUNS as f64, apart / RUNS as f64);
    eprintln!(
        "mean NEES {mean:.3} with the cross-covariance, {mean_apart:.3} taken as independent (band {NEES_BAND:?})"
    );
    assert!(
        mean > NEES_BAND.0 && mean < NEES_BAND.1,
        "with the cross-covariance: NEES {mean}"
    );
    // the same draws: taken as independent, the common rotation is averaged between the
    // two sensors and the σ is smaller (the cross block is what adds it back)
    assert!(
        mean_apart > 1.1 * mean,
        "taken as independent: NEES {mean_apart}, with the cross-covariance {mean}"
    );
}

/// What is left of a vehicle's acceleration after the caller removed its estimate (from GPS
/// velocity, held between 1 Hz fixes): a horizontal error in NED that changes every second,
/// σ 0.3 m/s² per axis (1.8° of tilt). Given its σ (`Mekf::set_accel_reference_sigma`) the
/// filter's σ covers the tilt it causes through the low-pass; without it the filter is sure of
/// a tilt that is wrong.
#[test]
fn a_residual_vehicle_acceleration_is_covered_when_its_sigma_is_given() {
    const RESIDUAL: f64 = 0.3;
    let mean_nees = |with_sigma: bool| {
        let mut sum = 0.0;
        let mut n = 0usize;
        for seed in 0..20u64 {
            let mut mekf =
                Mekf::new(FilterConfig::default(), Some(Vector3::from(FIELD_NED))).unwrap();
            if with_sigma {
                mekf.set_accel_reference_sigma(RESIDUAL);
            }
            let mut sim = Sim::new(
                500 + seed,
                UnitQuaternion::from_euler_angles(0.1, -0.05, 1.0),
                |_| Vector3::zeros(),
            );
            let mut residual = Vector3::zeros();
            let mut second = -1i64;
            let steps = (40.0 * IMU_HZ) as usize;
            for k in 0..=steps {
                let t = k as f64 / IMU_HZ;
                if t.floor() as i64 != second {
                    second = t.floor() as i64;
                    residual = Vector3::new(normal3(&mut sim.rng).x, normal3(&mut sim.rng).y, 0.0)
                        * RESIDUAL;
                }
                let w = sim.advance(t);
                let g = sim.gyro(w, 1.0 / IMU_HZ);
                let f = sim.accel() + sim.truth.inverse() * residual;
                let m = sim.mag();
                mekf.step(t, Some(g), Some(f), Some(m)).unwrap();
                if t > 10.0 && k % 20 == 0 {
                    sum += nees(&mekf, &sim).0;
                    n += 1;
                }
            }
        }
        sum / n as f64
    };
    let with = mean_nees(true);
    let without = mean_nees(false);
    eprintln!(
        "tilt from a residual acceleration: mean NEES {with:.2} with its sigma, {without:.2} without"
    );
    assert!(with < 4.88, "with the sigma: mean NEES {with}");
    assert!(
        without > 3.0 * 4.88,
        "without the sigma: mean NEES {without}"
    );
}

/// A car's yaw: level, straight for 8 s, then a right turn of 90° at 45°/s, over and over.
fn block_drive(t: f64) -> Vector3<f64> {
    let phase = t % 10.0;
    let turn = 0.5 * core::f64::consts::PI / 2.0;
    if (8.0..10.0).contains(&phase) {
        Vector3::new(0.0, 0.0, turn)
    } else {
        Vector3::zeros()
    }
}

/// A level body that only yaws, in 90° turns (a car round a block), with a large horizontal
/// offset of the accelerometer (a bias held at its prior, 0.07 rad of tilt per axis: the
/// IMU400's 0.05 g prior is 0.05) carried as consider states, and the specific force
/// low-passed in the almost-inertial frame as by default (τ = 3 s). The offset is constant in
/// the body, so through a turn the low-pass hands back less of it, turned; the update's
/// sensitivity to it must be the low-passed one, or the σ is too small (mean NEES 4.2 with
/// the sample's own sensitivity, 3.3 with the low-passed one, seeds 700–739).
#[test]
fn a_held_accelerometer_bias_is_covered_through_the_low_pass_on_a_body_turning_in_yaw() {
    let accel_sigma = [0.07, 0.07, 0.001];
    let constant = ConstantErrors {
        accel: psi_covariance(covariance(accel_sigma, &UnitQuaternion::identity()), 1e-6),
        ..ConstantErrors::default()
    };
    let config = FilterConfig {
        accel_lowpass_time_constant_s: 3.0,
        ..matched_config()
    };
    let mut sum = 0.0;
    for seed in 0..RUNS as u64 {
        let start = UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0 + seed as f64);
        let mut sim = Sim::new(700 + seed, start, block_drive);
        sim.accel_offset = draw(&mut sim.rng, accel_sigma, &UnitQuaternion::identity());
        let mut mekf = Mekf::new(config, Some(Vector3::from(FIELD_NED)))
            .unwrap()
            .with_constant_errors(constant)
            .unwrap();
        let (mut a, mut n) = (0.0, 0usize);
        run(
            &mut mekf,
            &mut sim,
            200.0,
            |_, m| m,
            |f, s| {
                if s.t >= 20.0 && f.is_initialised() {
                    a += nees(f, s).0;
                    n += 1;
                }
            },
        );
        sum += a / n as f64;
    }
    let mean = sum / RUNS as f64;
    eprintln!("mean NEES {mean:.3} (band {NEES_BAND:?})");
    assert!(
        mean > NEES_BAND.0 && mean < NEES_BAND.1,
        "mean NEES {mean} outside {NEES_BAND:?}"
    );
}

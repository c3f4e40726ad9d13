//! adsim's QUEST (and, for the magnetometer, its ellipsoid calibration) against real IMU data with
//! optical ground truth that nobody here recorded: three undisturbed trials of the BROAD benchmark
//! (Laidig, Caruso, Cereatti, Seel, Data 6(7):72, 2021, doi:10.3390/data6070072; CC BY 4.0), in
//! the decimated subset of `tests/data/broad/` (its README documents the reduction and the
//! numbers measured here).
//!
//! # Frames
//!
//! BROAD gives `opt_quat`, the orientation of the IMU w.r.t. an ENU frame of the optical system:
//! `v_enu = R(q_opt) v_imu`. At rest the myon IMU's accelerometer reads `+9.8 m/s²` on the axis
//! that points up: it reports specific force `f = a − g⃗`, the same physical quantity and sign as
//! adsim's (`f_ned = (0, 0, −g)` at rest: up), so no `accel_sign` flip is needed — only frames.
//! With `q_opt = 1` the IMU axes are x = east, y = north, z = up. The one matrix
//!
//! ```text
//!     C = [0 1 0; 1 0 0; 0 0 −1]      (det +1: 180° about (x + y)/√2; C = Cᵀ = C⁻¹)
//! ```
//!
//! maps ENU to NED (north = ENU y, east = ENU x, down = −ENU up) and, used as the
//! body alignment, the IMU axes to an FRD body (forward = IMU y, right = IMU x, down = −IMU z).
//! Then `v_ned = C R(q_opt) Cᵀ v_body`, i.e. `q_ned_from_body = q_C ⊗ q_opt ⊗ q_C⁻¹` with
//! `q_C = (0, √½, √½, 0)`, and body vectors are `C · (IMU vector)`. BROAD's earth-frame error
//! quaternion `q_est ⊗ q_true⁻¹` transforms by the same conjugation, which keeps `w` and flips the
//! sign of `z` (up → down), so its total/heading/inclination errors computed in NED are the same
//! numbers as in ENU (checked below).
//!
//! # Reference vectors
//!
//! Gravity: `(0, 0, −g)`, `g` WGS-84 normal gravity at Berlin. The magnetic reference direction in
//! the optical frame is unknown (the optical frame's "north" is wherever its calibration square
//! pointed, and the lab's field is not IGRF's): it is estimated, as any comparison with BROAD
//! must align frames, from the static samples (`movement == false`) as the mean of
//! `R(q_true) m_body`. That fixes two numbers (dip and the azimuth of magnetic north in the
//! optical frame, which with IGRF's declination is the constant heading offset of the optical
//! frame from true north); the errors are then taken over the disjoint `movement` samples only.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write;
use std::sync::OnceLock;

use adsim_core::attitude::{Observation, attitude_error_rad, quest};
use adsim_core::calib::{
    self, Calibration, CalibrationParams, Input, Magnitudes, Model, ModelChoice, Options, Sigmas,
    calibrate,
};
use adsim_core::geomag::{Geodetic, igrf, normal_gravity_mps2};
use adsim_core::math::{Matrix3, Quaternion, UnitQuaternion, Vector3, quat_from_wxyz};

const DATA_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/broad");
const SLOW_ROTATION: &str = "02_undisturbed_slow_rotation_B";
const FAST_ROTATION: &str = "07_undisturbed_fast_rotation_B";
const FAST_TRANSLATION: &str = "15_undisturbed_fast_translation_A";
const TRIALS: [&str; 3] = [SLOW_ROTATION, FAST_ROTATION, FAST_TRANSLATION];

/// TU Berlin (Control Systems Group, where BROAD was recorded); only the site's gravity and the
/// IGRF sanity checks use it.
const BERLIN: Geodetic = Geodetic {
    lat_deg: 52.512,
    lon_deg: 13.327,
    height_m: 80.0,
};
/// BROAD was recorded before its 2021 publication; the exact date is not in the files. The
/// secular variation at Berlin is ~0.02°/yr in dip and ~0.15°/yr in declination, far inside the
/// tolerances below.
const RECORDING_DECIMAL_YEAR: f64 = 2020.0;

/// The paper's QUEST weights (DESIGN.md: 0.625 magnetometer / 0.375 accelerometer), taken as
/// they are: not tuned on BROAD.
const WEIGHT_MAG: f64 = 0.625;
const WEIGHT_ACC: f64 = 0.375;

/// Contiguous static runs shorter than this (rows, 28.6 Hz) are not used for noise estimates.
const MIN_STATIC_RUN: usize = 100;

/// The optical frame's vertical vs the mean measured specific force at rest. The optical system
/// levels its frame with a calibration square on the floor; a degree would be a badly set-up
/// system (measured: 0.20°, 0.23°, 0.34°). A sign or axis error in the conversion gives 90°/180°.
const OPTICAL_TILT_MAX_DEG: f64 = 1.0;
/// |f| at rest vs WGS-84 normal gravity: a consumer MEMS accelerometer's scale error is ~1 %.
const GRAVITY_MAGNITUDE_REL_TOL: f64 = 0.01;
/// Dip of the lab's raw field vs IGRF-14. Indoors (the measured |B| is 42–44 µT against IGRF's
/// 49.8 µT) building steel bends the field: ~3°, the 12 % magnitude deficit as an angle; and the
/// raw magnetometer's hard-iron bias, ~1–2 µT before calibration, tilts a single pose's field by
/// up to ~2.5° more. (Measured: 1.1°, 0.9°, 3.9°; the translation trial rests 0.39 m away from
/// the rotation trials' common resting place, by `opt_pos`, in a different part of the room's field.)
const DIP_VS_IGRF_MAX_DEG: f64 = 5.5;

/// One sample: body (FRD) vectors and the optical truth in NED.
#[derive(Clone, Copy, Debug)]
struct Sample {
    acc_body_mps2: Vector3<f64>,
    /// The magnetometer in its own (IMU) frame, where a calibration applies.
    mag_imu_nt: [f64; 3],

    mag_body_nt: Vector3<f64>,
    /// |ω| (rad/s).
    rate_rps: f64,
    /// `opt_quat` as given (IMU w.r.t. ENU), `None` where the optical system lost the body.
    opt_enu_from_imu: Option<UnitQuaternion<f64>>,
    /// Ground truth `ned_from_body`.
    truth: Option<UnitQuaternion<f64>>,
    movement: bool,
}

struct Trial {
    name: &'static str,
    samples: Vec<Sample>,
}

/// `C` of the module doc: ENU → NED, and the IMU axes → FRD.
fn c_matrix() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

/// `q_C = (0, √½, √½, 0)`: the rotation whose matrix is `C`.
fn q_c() -> UnitQuaternion<f64> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, h, h, 0.0))
}

fn ned_from_body(opt_enu_from_imu: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    q_c() * opt_enu_from_imu * q_c().inverse()
}

fn load(name: &'static str) -> Trial {
    let path = format!("{DATA_DIR}/{name}.f64");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    assert_eq!(&bytes[..8], b"BROADF64", "{path}: magic");
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
    assert_eq!(u32_at(8), 1, "{path}: format version");
    let columns = u32_at(12) as usize;
    assert_eq!(columns, 15, "{path}: columns");
    let rows = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
    assert_eq!(bytes.len(), 40 + rows * columns * 8, "{path}: length");
    let values: Vec<f64> = bytes[40..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let c = c_matrix();
    let samples = values
        .chunks_exact(columns)
        .map(|r| {
            let acc_imu = Vector3::new(r[1], r[2], r[3]);
            let mag_imu = Vector3::new(r[4], r[5], r[6]);
            let opt = if r[10].is_nan() {
                None
            } else {
                quat_from_wxyz([r[10], r[11], r[12], r[13]])
            };
            Sample {
                acc_body_mps2: c * acc_imu,
                mag_imu_nt: [r[4], r[5], r[6]],
                mag_body_nt: c * mag_imu,
                rate_rps: Vector3::new(r[7], r[8], r[9]).norm(),
                opt_enu_from_imu: opt,
                truth: opt.as_ref().map(ned_from_body),
                movement: r[14] > 0.5,
            }
        })
        .collect();
    Trial { name, samples }
}

fn trials() -> &'static [Trial] {
    static TRIALS_DATA: OnceLock<Vec<Trial>> = OnceLock::new();
    TRIALS_DATA.get_or_init(|| TRIALS.iter().map(|n| load(n)).collect())
}

fn trial(name: &str) -> &'static Trial {
    trials().iter().find(|t| t.name == name).unwrap()
}

/// Straight to the test log (bypasses the harness's capture of `print!`), so CI shows it.
fn log(line: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

fn gravity_mps2() -> f64 {
    normal_gravity_mps2(BERLIN.lat_deg, BERLIN.height_m).unwrap()
}

/// BROAD's metrics (`broad_utils.py`) of one sample: error quaternion in the earth frame
/// `e = q_est ⊗ q_true⁻¹`; total `2 acos|w|`, heading `2 atan|z/w|`, inclination
/// `2 acos √(w² + z²)`; rad.
fn broad_errors(q_est: &UnitQuaternion<f64>, q_true: &UnitQuaternion<f64>) -> [f64; 3] {
    let e = (q_est * q_true.inverse()).into_inner();
    let w = e.w.abs();
    let z = e.k.abs();
    [
        2.0 * w.min(1.0).acos(),
        2.0 * (z / w).atan(),
        2.0 * (w * w + z * z).sqrt().min(1.0).acos(),
    ]
}

#[derive(Clone, Copy, Debug, Default)]
struct Rmse {
    total_deg: f64,
    heading_deg: f64,
    inclination_deg: f64,
    samples: usize,
}

impl Rmse {
    fn from_sums(sq: [f64; 3], n: usize) -> Self {
        let r = |s: f64| (s / n as f64).sqrt().to_degrees();
        Rmse {
            total_deg: r(sq[0]),
            heading_deg: r(sq[1]),
            inclination_deg: r(sq[2]),
            samples: n,
        }
    }
}

impl std::fmt::Display for Rmse {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:6.2} / {:6.2} / {:6.2} deg ({} samples)",
            self.total_deg, self.heading_deg, self.inclination_deg, self.samples
        )
    }
}

/// Contiguous runs of static rows with truth, at least [`MIN_STATIC_RUN`] long.
fn static_runs(samples: &[Sample]) -> Vec<std::ops::Range<usize>> {
    let mut runs = Vec::new();
    let mut start = None;
    for (k, s) in samples
        .iter()
        .enumerate()
        .chain(std::iter::once((samples.len(), &samples[0])))
    {
        let is_static = k < samples.len() && !s.movement;
        match (start, is_static) {
            (None, true) => start = Some(k),
            (Some(a), false) => {
                if k - a >= MIN_STATIC_RUN {
                    runs.push(a..k);
                }
                start = None;
            }
            _ => {}
        }
    }
    runs
}

/// Angular σ per perpendicular axis (rad) of a direction that is constant in truth over each run:
/// the scatter of the unit vectors about each run's mean direction, `√(Σθ²/2n)`.
fn direction_sigma_rad(runs: &[std::ops::Range<usize>], v: impl Fn(usize) -> Vector3<f64>) -> f64 {
    let mut sum_sq = 0.0;
    let mut n = 0usize;
    for run in runs {
        let mean = run
            .clone()
            .map(|k| v(k).normalize())
            .sum::<Vector3<f64>>()
            .normalize();
        for k in run.clone() {
            let theta = v(k).normalize().cross(&mean).norm().asin();
            sum_sq += theta * theta;
            n += 1;
        }
    }
    (sum_sq / (2 * n) as f64).sqrt()
}

/// What the static samples give: the references in the optical NED frame and the sensor noise.
#[derive(Clone, Copy, Debug)]
struct StaticFit {
    /// Mean magnetic field of the static samples rotated into NED by the truth (nT).
    mag_ref_ned_nt: Vector3<f64>,
    /// Mean specific force at rest in NED (m/s²): gravity's direction in the optical frame.
    f_rest_ned_mps2: Vector3<f64>,
    sigma_acc_rad: f64,
    sigma_mag_rad: f64,
}

impl StaticFit {
    fn dip_deg(&self) -> f64 {
        let m = self.mag_ref_ned_nt;
        m.z.atan2(m.x.hypot(m.y)).to_degrees()
    }
    /// Azimuth of magnetic north in the optical NED frame (deg, clockwise from optical north).
    fn magnetic_azimuth_deg(&self) -> f64 {
        self.mag_ref_ned_nt
            .y
            .atan2(self.mag_ref_ned_nt.x)
            .to_degrees()
    }
    fn optical_tilt_deg(&self) -> f64 {
        let f = self.f_rest_ned_mps2;
        (f.x.hypot(f.y)).atan2(-f.z).to_degrees()
    }
}

fn static_fit(
    samples: &[Sample],
    mag: &[Vector3<f64>],
    runs: &[std::ops::Range<usize>],
) -> StaticFit {
    let mut m_sum = Vector3::zeros();
    let mut f_sum = Vector3::zeros();
    let mut n = 0usize;
    for k in runs.iter().flat_map(|r| r.clone()) {
        if let Some(q) = samples[k].truth {
            m_sum += q * mag[k];
            f_sum += q * samples[k].acc_body_mps2;
            n += 1;
        }
    }
    StaticFit {
        mag_ref_ned_nt: m_sum / n as f64,
        f_rest_ned_mps2: f_sum / n as f64,
        sigma_acc_rad: direction_sigma_rad(runs, |k| samples[k].acc_body_mps2),
        sigma_mag_rad: direction_sigma_rad(runs, |k| mag[k]),
    }
}

fn observations(
    acc: &Vector3<f64>,
    mag: &Vector3<f64>,
    fit: &StaticFit,
    sigma_acc_rad: f64,
    sigma_mag_rad: f64,
) -> [Observation; 2] {
    [
        Observation::new(
            *acc,
            Vector3::new(0.0, 0.0, -gravity_mps2()),
            WEIGHT_ACC,
            sigma_acc_rad,
        ),
        Observation::new(*mag, fit.mag_ref_ned_nt, WEIGHT_MAG, sigma_mag_rad),
    ]
}

/// QUEST per movement sample with truth; BROAD's RMSEs.
fn quest_rmse(trial: &Trial, mag: &[Vector3<f64>], fit: &StaticFit) -> Rmse {
    let mut sq = [0.0; 3];
    let mut n = 0;
    for (k, s) in trial.samples.iter().enumerate() {
        let (true, Some(q_true)) = (s.movement, s.truth) else {
            continue;
        };
        let obs = observations(
            &s.acc_body_mps2,
            &mag[k],
            fit,
            fit.sigma_acc_rad,
            fit.sigma_mag_rad,
        );
        let sol = quest(&obs).unwrap_or_else(|e| panic!("{} row {k}: {e}", trial.name));
        for (acc, e) in sq.iter_mut().zip(broad_errors(&sol.ned_from_body, &q_true)) {
            *acc += e * e;
        }
        n += 1;
    }
    Rmse::from_sums(sq, n)
}

/// The inclination error of trusting the accelerometer alone: the angle between the measured
/// specific force, rotated into NED by the truth, and up (RMS over movement samples, deg). Any
/// estimate that aligns its vertical with the accelerometer has exactly this inclination error.
fn acc_only_inclination_rmse_deg(trial: &Trial) -> f64 {
    let mut sq = 0.0;
    let mut n = 0;
    for s in &trial.samples {
        let (true, Some(q)) = (s.movement, s.truth) else {
            continue;
        };
        let f = q * s.acc_body_mps2;
        let tilt = f.x.hypot(f.y).atan2(-f.z);
        sq += tilt * tilt;
        n += 1;
    }
    (sq / n as f64).sqrt().to_degrees()
}

fn raw_mag(trial: &Trial) -> Vec<Vector3<f64>> {
    trial.samples.iter().map(|s| s.mag_body_nt).collect()
}

#[test]
fn frame_conversion_is_the_conjugation_by_c() {
    // q_C's matrix is C, and the quaternion conjugation is the matrix similarity C R Cᵀ.
    let c = c_matrix();
    assert!((q_c().to_rotation_matrix().into_inner() - c).norm() < 1e-15);
    assert!((c.determinant() - 1.0).abs() < 1e-15);
    for s in trial(SLOW_ROTATION).samples.iter().step_by(97) {
        let (Some(opt), Some(t)) = (s.opt_enu_from_imu, s.truth) else {
            continue;
        };
        let expected = c * opt.to_rotation_matrix().into_inner() * c.transpose();
        assert!((t.to_rotation_matrix().into_inner() - expected).norm() < 1e-12);
    }
}

#[test]
fn broad_metrics_in_ned_equal_those_in_enu() {
    // BROAD computes its metrics in ENU; ours are in NED. Take a QUEST estimate, express it in
    // ENU (q_C⁻¹ ⊗ q ⊗ q_C) and compare with BROAD's formulas on the raw opt_quat.
    let t = trial(FAST_ROTATION);
    let mag = raw_mag(t);
    let fit = static_fit(&t.samples, &mag, &static_runs(&t.samples));
    let mut checked = 0;
    for (k, s) in t.samples.iter().enumerate().step_by(13) {
        let (Some(opt), Some(truth)) = (s.opt_enu_from_imu, s.truth) else {
            continue;
        };
        let obs = observations(
            &s.acc_body_mps2,
            &mag[k],
            &fit,
            fit.sigma_acc_rad,
            fit.sigma_mag_rad,
        );
        let est_ned = quest(&obs).unwrap().ned_from_body;
        let est_enu = q_c().inverse() * est_ned * q_c();
        let ned = broad_errors(&est_ned, &truth);
        let enu = broad_errors(&est_enu, &opt);
        for (a, b) in ned.iter().zip(enu) {
            assert!((a - b).abs() < 1e-9, "row {k}: {ned:?} vs {enu:?}");
        }
        checked += 1;
    }
    assert!(checked > 300);
}

#[test]
fn static_samples_confirm_frames_gravity_and_field() {
    let g = gravity_mps2();
    let field = igrf(&BERLIN, RECORDING_DECIMAL_YEAR).unwrap();
    let igrf_dip_deg = field.inclination_rad.to_degrees();
    let igrf_declination_deg = field.declination_rad.to_degrees();
    log(&format!(
        "BROAD site (IGRF-14 {RECORDING_DECIMAL_YEAR}): |B| {:.0} nT, dip {igrf_dip_deg:.2} deg, \
         declination {igrf_declination_deg:.2} deg; WGS-84 g {g:.4} m/s^2",
        field.total_nt
    ));
    for t in trials() {
        let mag = raw_mag(t);
        let fit = static_fit(&t.samples, &mag, &static_runs(&t.samples));
        let f = fit.f_rest_ned_mps2;
        log(&format!(
            "{}: at rest f_ned = ({:.3}, {:.3}, {:.3}) m/s^2 (optical tilt {:.2} deg); field in \
             optical NED |B| {:.0} nT, dip {:.2} deg, magnetic north at {:.2} deg from optical \
             north, so optical north is {:.2} deg east of true north; static noise per axis: acc \
             {:.3} deg, mag {:.3} deg",
            t.name,
            f.x,
            f.y,
            f.z,
            fit.optical_tilt_deg(),
            fit.mag_ref_ned_nt.norm(),
            fit.dip_deg(),
            fit.magnetic_azimuth_deg(),
            igrf_declination_deg - fit.magnetic_azimuth_deg(),
            fit.sigma_acc_rad.to_degrees(),
            fit.sigma_mag_rad.to_degrees(),
        ));
        assert!(
            fit.optical_tilt_deg() < OPTICAL_TILT_MAX_DEG,
            "{}: tilt",
            t.name
        );
        assert!(
            f.z < 0.0,
            "{}: specific force at rest must point up (−z in NED)",
            t.name
        );
        assert!(
            ((f.norm() - g) / g).abs() < GRAVITY_MAGNITUDE_REL_TOL,
            "{}: |f| {}",
            t.name,
            f.norm()
        );
        assert!(
            (fit.dip_deg() - igrf_dip_deg).abs() < DIP_VS_IGRF_MAX_DEG,
            "{}: dip",
            t.name
        );
    }
}

/// Slow rotation, acc + mag QUEST inclination RMSE: "a few degrees". Without a gyro, QUEST's
/// vertical can be no better than the two sensors' directions during motion; hand-held slow
/// rotation still has ~0.5 m/s² of linear/centripetal acceleration (the accelerometer's own
/// direction error vs truth is printed: 3.9°). 5° is that plus margin, not a fit to QUEST's result.
const SLOW_INCLINATION_MAX_DEG: f64 = 5.0;
/// Slow rotation heading RMSE. Heading is the rotation about the vertical, which is nearly
/// parallel to the field (dip 69°): the static magnetometer noise alone gives σ_mag / cos(dip) =
/// 1.0° / 0.36 ≈ 2.9° per sample, and a tilt error about north moves the field's horizontal
/// projection by tan(dip) ≈ 2.6× the tilt (3–4° tilt → 6–9°). Together 7–10°; 12° allows that.
const SLOW_HEADING_MAX_DEG: f64 = 12.0;
/// The translation trial's linear accelerations reach 5 g (|f| up to 51.7 m/s² against 9.8 at
/// rest): the accelerometer-only inclination error must be several times the slow trial's.
/// 3× is conservative next to the ratio of the RMS of `|f| − g` in the two trials (printed).
const TRANSLATION_DEGRADATION_MIN_RATIO: f64 = 3.0;
/// Loose NEES band for the de-meaned static errors (expected 3): σ comes from the *other* static
/// run and the sensor noise need not be Gaussian; a factor 2 either way in NEES (√2 in σ) is
/// what we would call an inconsistent covariance.
const NEES_MIN: f64 = 1.5;
const NEES_MAX: f64 = 6.0;
/// "Near-static" inside the motion, for the log: slower than this and within this of g.
const NEAR_STATIC_RATE_RPS: f64 = 0.2;
const NEAR_STATIC_F_MPS2: f64 = 0.2;

/// BROAD's reference numbers (total / heading / inclination RMSE, deg; TAGP parameters, gyro
/// aided) from its `example_code/out/*.json`, for the log.
const BROAD_REFERENCE: [(&str, [f64; 3], [f64; 3]); 3] = [
    (SLOW_ROTATION, [1.50, 1.26, 0.80], [2.97, 2.89, 0.66]),
    (FAST_ROTATION, [5.00, 4.33, 2.50], [5.23, 4.90, 1.84]),
    (FAST_TRANSLATION, [12.30, 11.41, 4.62], [9.20, 6.95, 6.04]),
];

fn mag_direction_rmse_deg(trial: &Trial, mag: &[Vector3<f64>], fit: &StaticFit) -> f64 {
    let r = fit.mag_ref_ned_nt.normalize();
    let mut sq = 0.0;
    let mut n = 0;
    for (k, s) in trial.samples.iter().enumerate() {
        let (true, Some(q)) = (s.movement, s.truth) else {
            continue;
        };
        let a = (q * mag[k]).normalize().cross(&r).norm().asin();
        sq += a * a;
        n += 1;
    }
    (sq / n as f64).sqrt().to_degrees()
}

/// RMS of `|f| − g` over the movement samples (m/s²): how much non-gravitational acceleration
/// there is, independent of any frame.
fn specific_force_excess_rms_mps2(trial: &Trial) -> f64 {
    let g = gravity_mps2();
    let (sq, n) = trial
        .samples
        .iter()
        .filter(|s| s.movement)
        .fold((0.0, 0usize), |(sq, n), s| {
            (sq + (s.acc_body_mps2.norm() - g).powi(2), n + 1)
        });
    (sq / n as f64).sqrt()
}

struct TrialResult {
    raw: Rmse,
    acc_only_inclination_deg: f64,
    mag_direction_deg: f64,
    f_excess_rms_mps2: f64,
}

fn raw_results() -> &'static [TrialResult] {
    static RESULTS: OnceLock<Vec<TrialResult>> = OnceLock::new();
    RESULTS.get_or_init(|| {
        let out: Vec<TrialResult> = trials()
            .iter()
            .map(|t| {
                let mag = raw_mag(t);
                let fit = static_fit(&t.samples, &mag, &static_runs(&t.samples));
                TrialResult {
                    raw: quest_rmse(t, &mag, &fit),
                    acc_only_inclination_deg: acc_only_inclination_rmse_deg(t),
                    mag_direction_deg: mag_direction_rmse_deg(t, &mag, &fit),
                    f_excess_rms_mps2: specific_force_excess_rms_mps2(t),
                }
            })
            .collect();
        log("BROAD RMSE over movement samples, total / heading / inclination:");
        for ((t, r), (_, madgwick, mahony)) in trials().iter().zip(&out).zip(BROAD_REFERENCE) {
            log(&format!(
                "  {:<34} QUEST acc+mag raw mag {}; acc-only inclination {:.2} deg; mag direction \
                 error {:.2} deg; RMS(|f|-g) {:.2} m/s^2; BROAD Madgwick {:?}, Mahony {:?} (gyro-aided)",
                t.name, r.raw, r.acc_only_inclination_deg, r.mag_direction_deg, r.f_excess_rms_mps2, madgwick, mahony
            ));
        }
        out
    })
}

fn result(name: &str) -> &'static TrialResult {
    let i = TRIALS.iter().position(|n| *n == name).unwrap();
    &raw_results()[i]
}

#[test]
fn slow_rotation_quest_within_a_few_degrees() {
    let r = result(SLOW_ROTATION);
    assert!(
        r.raw.inclination_deg < SLOW_INCLINATION_MAX_DEG,
        "inclination {}",
        r.raw
    );
    assert!(
        r.raw.heading_deg < SLOW_HEADING_MAX_DEG,
        "heading {}",
        r.raw
    );
}

#[test]
fn magnetometer_improves_on_the_accelerometer_vertical() {
    // On these undisturbed trials the field direction is better known during motion than the
    // specific force's (both printed), so QUEST's vertical must beat the accelerometer's own.
    for (t, r) in trials().iter().zip(raw_results()) {
        assert!(
            r.mag_direction_deg < r.acc_only_inclination_deg,
            "{}: premise",
            t.name
        );
        assert!(
            r.raw.inclination_deg < r.acc_only_inclination_deg,
            "{}: {}",
            t.name,
            r.raw
        );
    }
}

#[test]
fn fast_translation_degrades_the_accelerometer_vertical() {
    let slow = result(SLOW_ROTATION);
    let fast = result(FAST_TRANSLATION);
    let premise = fast.f_excess_rms_mps2 / slow.f_excess_rms_mps2;
    assert!(
        premise > TRANSLATION_DEGRADATION_MIN_RATIO,
        "RMS(|f|-g) ratio {premise}"
    );
    assert!(
        fast.acc_only_inclination_deg
            > TRANSLATION_DEGRADATION_MIN_RATIO * slow.acc_only_inclination_deg,
        "acc-only inclination {} vs {}",
        fast.acc_only_inclination_deg,
        slow.acc_only_inclination_deg
    );
    assert!(
        fast.raw.inclination_deg > TRANSLATION_DEGRADATION_MIN_RATIO * slow.raw.inclination_deg,
        "QUEST inclination {} vs {}",
        fast.raw,
        slow.raw
    );
}

#[test]
fn quest_covariance_is_consistent_with_static_noise() {
    // σ of each sensor from the first static run (before the motion); QUEST on the second run
    // (after it). The error's mean over the run is the systematic part (reference direction
    // drift, hard iron, optical alignment: printed); the fluctuation about it is the noise the
    // covariance describes, so its NEES should be ≈ 3 (n − 1)/n.
    for t in trials() {
        let mag = raw_mag(t);
        let runs = static_runs(&t.samples);
        assert_eq!(runs.len(), 2, "{}: static runs {:?}", t.name, runs);
        let fit = static_fit(&t.samples, &mag, &runs);
        let sigma_acc = direction_sigma_rad(&runs[..1], |k| t.samples[k].acc_body_mps2);
        let sigma_mag = direction_sigma_rad(&runs[..1], |k| mag[k]);
        let mut errors = Vec::new();
        for k in runs[1].clone() {
            let Some(q_true) = t.samples[k].truth else {
                continue;
            };
            let obs = observations(
                &t.samples[k].acc_body_mps2,
                &mag[k],
                &fit,
                sigma_acc,
                sigma_mag,
            );
            let sol = quest(&obs).unwrap();
            errors.push((
                attitude_error_rad(&q_true, &sol.ned_from_body),
                sol.covariance_rad2,
            ));
        }
        let n = errors.len() as f64;
        let mean = errors.iter().map(|(e, _)| *e).sum::<Vector3<f64>>() / n;
        let nees = errors
            .iter()
            .map(|(e, p)| {
                let d = e - mean;
                (d.transpose() * p.try_inverse().unwrap() * d)[(0, 0)]
            })
            .sum::<f64>()
            / n;
        let expected = 3.0 * (n - 1.0) / n;
        let mean_p = errors.iter().map(|(_, p)| *p).sum::<Matrix3<f64>>() / n;
        log(&format!(
            "{}: static NEES {nees:.2} (expected {expected:.2}, {} samples); σ from run 1: acc \
             {:.3} deg, mag {:.3} deg; QUEST σ (body x, y, z) = ({:.2}, {:.2}, {:.2}) deg; \
             systematic mean error ({:.2}, {:.2}, {:.2}) deg",
            t.name,
            errors.len(),
            sigma_acc.to_degrees(),
            sigma_mag.to_degrees(),
            mean_p[(0, 0)].sqrt().to_degrees(),
            mean_p[(1, 1)].sqrt().to_degrees(),
            mean_p[(2, 2)].sqrt().to_degrees(),
            mean.x.to_degrees(),
            mean.y.to_degrees(),
            mean.z.to_degrees(),
        ));
        assert!(
            nees > NEES_MIN * expected / 3.0 && nees < NEES_MAX * expected / 3.0,
            "{}: NEES {nees}",
            t.name
        );
        // For the log: near-static moments inside the motion (|ω| and |f| − g small), where the
        // errors are not de-meaned: the systematic errors of moving through the room's field
        // are then part of the error, and the noise-only σ understates them.
        let g = gravity_mps2();
        let (mut sum, mut count) = (0.0, 0usize);
        for (k, s) in t.samples.iter().enumerate() {
            let (true, Some(q_true)) = (s.movement, s.truth) else {
                continue;
            };
            if s.rate_rps > NEAR_STATIC_RATE_RPS
                || (s.acc_body_mps2.norm() - g).abs() > NEAR_STATIC_F_MPS2
            {
                continue;
            }
            let obs = observations(&s.acc_body_mps2, &mag[k], &fit, sigma_acc, sigma_mag);
            let sol = quest(&obs).unwrap();
            let e = attitude_error_rad(&q_true, &sol.ned_from_body);
            sum += (e.transpose() * sol.covariance_rad2.try_inverse().unwrap() * e)[(0, 0)];
            count += 1;
        }
        log(&format!(
            "{}: near-static movement samples (|w| < {NEAR_STATIC_RATE_RPS} rad/s, ||f| - g| < \
             {NEAR_STATIC_F_MPS2} m/s^2): {count}, NEES {:.1} (noise-only σ; 3 if that were all)",
            t.name,
            sum / count as f64
        ));
    }
}

/// The calibrated field, in the body frame: the calibration applies in the sensor frame, then `C`.
fn calibrated_mag(trial: &Trial, params: &CalibrationParams) -> Vec<Vector3<f64>> {
    let c = c_matrix();
    trial
        .samples
        .iter()
        .map(|s| c * params.correct(&Vector3::from(s.mag_imu_nt)))
        .collect()
}

/// Full 9-parameter ellipsoid calibration of a trial's magnetometer (all its samples) against
/// a constant reference magnitude: the data's mean |m| (only directions reach QUEST, so the
/// absolute scale is immaterial; IGRF's 49.8 µT would only rescale the result by 1.14).
/// (The error is boxed: `CalibError` carries an observability report.)
fn calibrate_trial(
    trial: &Trial,
    model: ModelChoice,
) -> Result<Calibration, Box<calib::CalibError>> {
    let samples: Vec<[f64; 3]> = trial.samples.iter().map(|s| s.mag_imu_nt).collect();
    let mean_nt = samples
        .iter()
        .map(|m| Vector3::from(*m).norm())
        .sum::<f64>()
        / samples.len() as f64;
    let input = Input {
        samples: &samples,
        reference: Magnitudes::Constant(mean_nt),
        sigma: Sigmas::Unknown,
    };
    let options = Options {
        model,
        ..Options::default()
    };
    let mut scratch = vec![0.0; calib::scratch_len(samples.len())];
    calibrate(&input, &options, &mut scratch).map_err(Box::new)
}

fn log_calibration(label: &str, cal: &Calibration) {
    let p = &cal.params;
    log(&format!(
        "{label}: model {:?}, bias ({:.0}, {:.0}, {:.0}) ± ({:.0}, {:.0}, {:.0}) nT, scale ({:.4}, \
         {:.4}, {:.4}), misalignment ({:.2}, {:.2}, {:.2}) deg, observability rank {} condition \
         {:.1e}, radial residual std {:.0} -> {:.0} nT, outliers {}/{}",
        cal.model,
        p.bias.x,
        p.bias.y,
        p.bias.z,
        cal.std[0],
        cal.std[1],
        cal.std[2],
        p.scale.x,
        p.scale.y,
        p.scale.z,
        p.misalignment_rad.x.to_degrees(),
        p.misalignment_rad.y.to_degrees(),
        p.misalignment_rad.z.to_degrees(),
        cal.observability.rank,
        cal.observability.condition,
        cal.residual_before.std,
        cal.residual_after.std,
        cal.outliers,
        cal.samples,
    ));
}

#[test]
fn calibrated_magnetometer_beats_raw() {
    // The slow rotation trial covers the sphere of orientations: all nine parameters must be
    // observable, and the solver's own model choice must be the full model.
    let slow = trial(SLOW_ROTATION);
    let cal = calibrate_trial(slow, ModelChoice::Fixed(Model::Full)).unwrap();
    log_calibration("magnetometer calibration on the slow rotation trial", &cal);
    let auto = calibrate_trial(slow, ModelChoice::Auto).unwrap();
    assert_eq!(
        auto.model,
        Model::Full,
        "auto model on the slow rotation trial"
    );
    assert_eq!(cal.observability.rank, 9);
    assert!(cal.residual_after.std < cal.residual_before.std);
    // Self-calibrations, for the log: the fast rotation trial also observes all nine; the
    // translation trial (no rotation) must be refused or reduced.
    for t in &trials()[1..] {
        match calibrate_trial(t, ModelChoice::Auto) {
            Ok(c) => {
                log_calibration(&format!("  self-calibration of {} (auto)", t.name), &c);
                let mag = calibrated_mag(t, &c.params);
                let fit = static_fit(&t.samples, &mag, &static_runs(&t.samples));
                log(&format!(
                    "    its field direction error vs truth: {:.2} deg; QUEST {}",
                    mag_direction_rmse_deg(t, &mag, &fit),
                    quest_rmse(t, &mag, &fit)
                ));
            }
            Err(e) => log(&format!("  self-calibration of {}: {e}", t.name)),
        }
    }
    assert!(
        !matches!(calibrate_trial(trial(FAST_TRANSLATION), ModelChoice::Auto), Ok(c) if c.model == Model::Full),
        "the translation trial hardly rotates: a full calibration must not be claimed"
    );
    // The slow trial's calibration, applied to all three (same IMU): the field direction vs the
    // truth (a quantity the calibration never saw) must improve everywhere, and on the slow
    // trial QUEST's three RMSEs must not get worse. (On the other two QUEST's errors are the
    // accelerometer's, tens of degrees, and the magnetometer's gain is lost in them.)
    // The gains are small in RMS but consistent: the squared direction error drops by 0.5–0.7 deg²
    // in each trial (2.35 → 2.23°, 6.30 → 6.26°, 3.89 → 3.80°), i.e. the same ≈ 0.7° RMS
    // systematic is removed from all three, on top of ~0.8–1° of per-sample noise it cannot touch.
    for t in trials() {
        let raw = raw_mag(t);
        let raw_fit = static_fit(&t.samples, &raw, &static_runs(&t.samples));
        let mag = calibrated_mag(t, &cal.params);
        let fit = static_fit(&t.samples, &mag, &static_runs(&t.samples));
        let r = quest_rmse(t, &mag, &fit);
        let raw_rmse = result(t.name).raw;
        let dir_raw = mag_direction_rmse_deg(t, &raw, &raw_fit);
        let dir_cal = mag_direction_rmse_deg(t, &mag, &fit);
        log(&format!(
            "  {:<34} QUEST acc+mag calibrated {r} (raw {raw_rmse}); mag direction error {dir_cal:.2} \
             deg (raw {dir_raw:.2}); dip {:.2} deg",
            t.name,
            fit.dip_deg(),
        ));
        assert!(
            dir_cal < dir_raw,
            "{}: field direction error {dir_cal} vs raw {dir_raw}",
            t.name
        );
        if t.name == SLOW_ROTATION {
            assert!(r.total_deg <= raw_rmse.total_deg, "{r} vs {raw_rmse}");
            assert!(r.heading_deg <= raw_rmse.heading_deg, "{r} vs {raw_rmse}");
            assert!(
                r.inclination_deg <= raw_rmse.inclination_deg,
                "{r} vs {raw_rmse}"
            );
            assert!(
                r.inclination_deg < SLOW_INCLINATION_MAX_DEG
                    && r.heading_deg < SLOW_HEADING_MAX_DEG
            );
        }
    }
}

//! Epochs → attitude: QUEST per aligned epoch, uncalibrated and calibrated, with honest σ.
//!
//! [`Pipeline`] is the one library entry point that `adsim attitude`, `adsim live` and the
//! Python bindings call: push samples in arrival order, get an [`AttitudeOutput`] each time an
//! epoch closes.
//!
//! **Design decision:** the QUEST weights are the user's choice (0.625 magnetometer / 0.375
//! accelerometer by default, as in the experiment) and need not be optimal, so the covariance is
//! the general first-order one, `P = F⁻¹ (Σ aᵢ² [bᵢ×] Cᵢ [bᵢ×]ᵀ) F⁻¹`, `F = Σ aᵢ (I − bᵢbᵢᵀ)`,
//! with each observation's *full* 3×3 direction covariance `Cᵢ`: the sensor noise, the
//! calibration's 9×9 parameter covariance propagated to the corrected vector (an unknown
//! magnetometer z bias tilts the field direction up or down but hardly turns it; an isotropic σ
//! would wrongly smear that into heading), and the reference uncertainty. With `Cᵢ = σᵢ²(I − bᵢbᵢᵀ)`
//! it reduces to QUEST's own covariance (tested).

use std::collections::VecDeque;
use std::fmt;

use adsim_core::attitude::{
    AttitudeError, Euler, FullObservation, euler_covariance_at, euler_from_quaternion,
    full_cross_covariance, quest_full,
};
use adsim_core::calib::CalibrationParams;
use adsim_core::calib::propagate::{CovariancePropagation, correct_with_covariance};
use adsim_core::math::{Matrix3, SMatrix, UnitQuaternion, Vector3, quat_to_wxyz};

use crate::engine::align::{AlignConfig, Aligner, Epoch, EpochFlags};
use crate::engine::calfile::{CalFile, SensorCalibration};
use crate::protocol::z12::GpsFix;

/// QUEST weights of the two observations (only their ratio matters).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct AttitudeWeights {
    /// Magnetometer weight (default 0.625: 5 mG in 300 mG, as in the experiment).
    pub mag: f64,
    /// Accelerometer weight (default 0.375: 0.01 g in 1 g).
    pub accel: f64,
}

/// Default QUEST weight of the magnetometer (see [`AttitudeWeights::mag`]).
pub const DEFAULT_MAG_WEIGHT: f64 = 0.625;
/// Default QUEST weight of the accelerometer (see [`AttitudeWeights::accel`]).
pub const DEFAULT_ACCEL_WEIGHT: f64 = 0.375;

impl Default for AttitudeWeights {
    fn default() -> Self {
        AttitudeWeights {
            mag: DEFAULT_MAG_WEIGHT,
            accel: DEFAULT_ACCEL_WEIGHT,
        }
    }
}

/// Per-axis white noise of the sensors, and the allowance for what a moving vehicle adds.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct SensorNoise {
    /// Magnetometer noise per axis (nT). Default 7: the HMR2300's < 70 µG resolution.
    pub mag_nt: f64,
    /// Accelerometer noise per axis (m/s²). Default 0.0098 (1 mg, IMU400 class).
    pub accel_mps2: f64,
    /// Non-gravitational acceleration and vibration per axis (m/s²), added to the accelerometer's
    /// σ because the reference assumes rest. Default 0.05 (a slowly towed trailer).
    pub accel_dynamic_mps2: f64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        SensorNoise {
            mag_nt: 7.0,
            accel_mps2: 0.0098,
            accel_dynamic_mps2: 0.05,
        }
    }
}

/// Uncertainty of the reference vectors.
///
/// The reference field's error is one shared error of the IGRF vector at the site (crustal
/// field, buildings), not per-sample noise. It is carried as a covariance in NED: diagonal with
/// the per-axis σ [`ReferenceSigma::mag_ned_nt`] (by default Beggan et al.'s 68 % half-widths,
/// 87 / 73 / 114 nT N/E/D, [`adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT`]), or isotropic
/// [`ReferenceSigma::mag_nt`] when no per-axis σ is given (`--reference-sigma-nt X`). Per axis
/// matters because each angle sees the error's projection on its own direction: heading mostly
/// the east component (73 nT), the field's tilt the down one (114 nT); one isotropic 92.9 nT
/// made the street's heading σ pessimistic (heading z² 0.56 over 12 seeds).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ReferenceSigma {
    /// Local field minus IGRF, the same σ on every axis (nT): used when
    /// [`ReferenceSigma::mag_ned_nt`] is `None`. Default
    /// [`adsim_core::geomag::IGRF_LOCAL_SIGMA_NT`] (92.9 nT, the rms over N, E, D of the
    /// per-axis σ; also what a magnitude's σ is where the field's direction is not known).
    /// Raise it next to buildings or steel.
    pub mag_nt: f64,
    /// Local field minus IGRF per NED axis (north, east, down; nT), the diagonal of the
    /// reference's covariance. Default `Some(IGRF_GROUND_RESIDUAL_68_NT)` (87, 73, 114 nT);
    /// `None`: isotropic [`ReferenceSigma::mag_nt`].
    pub mag_ned_nt: Option<[f64; 3]>,
    /// Direction of the vertical (rad): deflection of the vertical. Default 5e-5 (10″).
    pub gravity_rad: f64,
}

impl Default for ReferenceSigma {
    fn default() -> Self {
        ReferenceSigma {
            mag_nt: adsim_core::geomag::IGRF_LOCAL_SIGMA_NT,
            mag_ned_nt: Some(adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT),
            gravity_rad: 5e-5,
        }
    }
}

impl ReferenceSigma {
    /// The default with an isotropic field σ of `mag_nt` (what `--reference-sigma-nt` means).
    pub fn isotropic(mag_nt: f64) -> Self {
        ReferenceSigma {
            mag_nt,
            mag_ned_nt: None,
            ..ReferenceSigma::default()
        }
    }

    /// The default with the per-axis field σ `mag_ned_nt` (N, E, D; nT).
    pub fn per_axis(mag_ned_nt: [f64; 3]) -> Self {
        ReferenceSigma {
            mag_ned_nt: Some(mag_ned_nt),
            ..ReferenceSigma::default()
        }
    }

    /// The field's σ per NED axis (nT): the per-axis one, or the isotropic one on each axis.
    pub fn mag_sigma_ned_nt(&self) -> [f64; 3] {
        self.mag_ned_nt.unwrap_or([self.mag_nt; 3])
    }

    /// The reference field's error covariance in NED (nT²), diagonal.
    pub fn mag_covariance_ned(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::from(self.mag_sigma_ned_nt().map(|s| s * s)))
    }

    /// The σ (nT) of the reference field's *magnitude* for a field `field_ned` (NED, nT): the
    /// error's projection on the field's direction, `√(b̂ᵀ Σ b̂)`. Without a usable direction
    /// (`None`, zero or not finite) the mean over directions, `√(tr Σ / 3)` (92.9 nT by default).
    pub fn magnitude_sigma_nt(&self, field_ned: Option<[f64; 3]>) -> f64 {
        let c = self.mag_covariance_ned();
        match field_ned
            .map(Vector3::from)
            .filter(|b| b.norm() > 0.0 && b.norm().is_finite())
        {
            Some(b) => {
                let u = b / b.norm();
                u.dot(&(c * u)).max(0.0).sqrt()
            }
            None => (c.trace() / 3.0).max(0.0).sqrt(),
        }
    }

    /// The σ (rad) of the reference field's *inclination* (dip) for a field `field_ned`: the
    /// error's projection on the direction perpendicular to the field in its vertical plane,
    /// `√(êᵀ Σ ê)/|B|` with `ê = (−sin I cos D, −sin I sin D, cos I)` (the dip's gradient
    /// `(H δZ − Z δH)/|B|²`). A field with no horizontal part (at a magnetic pole) has no
    /// meridian: the mean over the perpendicular plane. `None` without a usable field.
    pub fn dip_sigma_rad(&self, field_ned: [f64; 3]) -> Option<f64> {
        let b = Vector3::from(field_ned);
        let n = b.norm();
        if !(n > 0.0 && n.is_finite()) {
            return None;
        }
        let c = self.mag_covariance_ned();
        let h = b.x.hypot(b.y);
        let var = if h > 1e-9 * n {
            // ê: the unit vector in the field's vertical plane perpendicular to it, with the
            // horizontal part against the field's when the field points down
            let e = Vector3::new(-b.z * b.x / h, -b.z * b.y / h, h) / n;
            e.dot(&(c * e))
        } else {
            (c[(0, 0)] + c[(1, 1)]) / 2.0
        };
        Some(var.max(0.0).sqrt() / n)
    }

    /// Each σ finite and ≥ 0, else the error naming it.
    fn validate(&self) -> Result<(), PipelineError> {
        let mut checks = vec![
            ("reference field σ", self.mag_nt),
            ("vertical deflection σ", self.gravity_rad),
        ];
        if let Some(ned) = self.mag_ned_nt {
            checks.extend(
                [
                    "reference field σ north",
                    "reference field σ east",
                    "reference field σ down",
                ]
                .into_iter()
                .zip(ned),
            );
        }
        for (name, value) in checks {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PipelineError::InvalidSigma { name, value });
            }
        }
        Ok(())
    }
}

/// Configuration of a [`Pipeline`].
#[derive(Clone, Debug, Default)]
pub struct PipelineConfig {
    /// The aligner's configuration (PDOP limit, site, gaps).
    pub align: AlignConfig,
    /// QUEST weights.
    pub weights: AttitudeWeights,
    /// Sensor noise.
    pub noise: SensorNoise,
    /// Reference uncertainty.
    pub reference_sigma: ReferenceSigma,
    /// The calibration; without one only the uncalibrated attitude is computed.
    pub calibration: Option<CalFile>,
    /// Sensor-to-body alignment of the magnetometer (default identity).
    pub mag_body_from_sensor: UnitQuaternion<f64>,
    /// Sensor-to-body alignment of the accelerometer (default identity).
    pub accel_body_from_sensor: UnitQuaternion<f64>,
}

/// Why a pipeline could not be set up.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum PipelineError {
    /// A weight is not finite and > 0.
    InvalidWeight {
        /// Which sensor.
        sensor: &'static str,
        /// The value.
        value: f64,
    },
    /// A noise or reference σ is not finite and ≥ 0.
    InvalidSigma {
        /// Which σ.
        name: &'static str,
        /// The value.
        value: f64,
    },
    /// The calibration file's entry for a sensor is unusable.
    Calibration {
        /// Which sensor.
        sensor: &'static str,
        /// What is wrong.
        reason: String,
    },
}

impl fmt::Display for PipelineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidWeight { sensor, value } => {
                write!(
                    f,
                    "{sensor} weight must be a finite number > 0, got {value}"
                )
            }
            Self::InvalidSigma { name, value } => {
                write!(f, "{name} must be a finite number ≥ 0, got {value}")
            }
            Self::Calibration { sensor, reason } => write!(f, "{sensor} calibration: {reason}"),
        }
    }
}

impl std::error::Error for PipelineError {}

/// One attitude solution with its uncertainty.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct AttitudeEstimate {
    /// Attitude, `ned_from_body`, `w ≥ 0`.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Roll, pitch, heading.
    pub euler: Euler,
    /// σ of roll, pitch, heading (rad).
    pub euler_std_rad: [f64; 3],
    /// Covariance of the body-frame attitude error δθ (rad²), full model.
    pub covariance_rad2: Matrix3<f64>,
    /// Wahba's loss at the solution (weights as configured).
    pub loss: f64,
}

/// What one closed epoch gives: the epoch and the two attitude solutions.
#[derive(Clone, Debug, PartialEq)]
pub struct AttitudeOutput {
    /// The aligned inputs.
    pub epoch: Epoch,
    /// QUEST on the raw sensor vectors.
    pub uncalibrated: Result<AttitudeEstimate, AttitudeError>,
    /// QUEST on the calibrated vectors (`None` without a calibration).
    pub calibrated: Option<Result<AttitudeEstimate, AttitudeError>>,
}

/// A sensor calibration ready to apply: parameters in nT or m/s² and their 9×9 covariance
/// (order bias xyz, scale xyz, misalignment ρ φ λ).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct PreparedCalibration {
    /// Parameters in the pipeline's units.
    pub params: CalibrationParams,
    /// Parameter covariance (bias in nT² or (m/s²)², angles in rad²).
    pub covariance: SMatrix<f64, 9, 9>,
}

impl PreparedCalibration {
    /// From a cal.json entry (converted to nT or m/s²).
    pub fn from_sensor(sensor: &'static str, s: &SensorCalibration) -> Result<Self, PipelineError> {
        let params = s.params_nt_or_mps2();
        if s.covariance.len() != 9 || s.covariance.iter().any(|r| r.len() != 9) {
            return Err(PipelineError::Calibration {
                sensor,
                reason: "covariance is not 9×9".into(),
            });
        }
        let rows = s.covariance_nt_or_mps2();
        let covariance = SMatrix::<f64, 9, 9>::from_fn(|i, j| rows[i][j]);
        let ok = params.to_array().iter().all(|v| v.is_finite())
            && covariance.iter().all(|v| v.is_finite());
        if !ok {
            return Err(PipelineError::Calibration {
                sensor,
                reason: "non-finite parameter or covariance".into(),
            });
        }
        Ok(PreparedCalibration { params, covariance })
    }

    /// The corrected vector and its covariance from the parameter covariance (first order)
    /// plus the measurement noise `noise_sigma` per axis (mapped through the inverse of the
    /// calibration's linear part): [`adsim_core::calib::propagate::correct_with_covariance`].
    pub fn correct_with_covariance(
        &self,
        measured: &Vector3<f64>,
        noise_sigma: f64,
    ) -> (Vector3<f64>, Matrix3<f64>) {
        correct_with_covariance(&self.params, &self.covariance, measured, noise_sigma)
    }

    /// The same correction prepared for a stream of measurements (the same numbers, to the
    /// bit; see [`CovariancePropagation`]).
    pub fn propagation(&self) -> CovariancePropagation {
        CovariancePropagation::new(&self.params, &self.covariance)
    }
}

/// QUEST on two observations and the full-model covariance ([`quest_full`]), plus what the
/// correlation `cross_body` of the two measured vectors' errors adds
/// ([`full_cross_covariance`]).
fn solve(
    obs: &[FullObservation; 2],
    cross_body: Option<&Matrix3<f64>>,
) -> Result<AttitudeEstimate, AttitudeError> {
    let sol = quest_full(obs)?;
    let mut p = sol.covariance_rad2;
    if let Some(c) = cross_body {
        p += full_cross_covariance(obs, c).ok_or(AttitudeError::ParallelObservations)?;
    }
    let euler = euler_from_quaternion(&sol.ned_from_body);
    let e_cov = euler_covariance_at(&euler, &p);
    Ok(AttitudeEstimate {
        ned_from_body: sol.ned_from_body,
        euler,
        euler_std_rad: [0, 1, 2].map(|i| e_cov[(i, i)].max(0.0).sqrt()),
        covariance_rad2: p,
        loss: sol.loss,
    })
}

/// The Jacobians `∂h/∂p` of the magnetometer's and the accelerometer's corrections (3×9 each).
type CorrectionJacobians = (SMatrix<f64, 3, 9>, SMatrix<f64, 3, 9>);

/// Everything needed to turn one epoch into attitude (the pipeline without the aligner).
#[derive(Clone, Debug)]
pub struct EpochSolver {
    weights: AttitudeWeights,
    noise: SensorNoise,
    reference_sigma: ReferenceSigma,
    /// [`ReferenceSigma::mag_covariance_ned`], made once.
    mag_reference_cov: Matrix3<f64>,
    mag_cal: Option<PreparedCalibration>,
    accel_cal: Option<PreparedCalibration>,
    /// The same calibrations prepared for every epoch's correction.
    mag_prop: Option<CovariancePropagation>,
    accel_prop: Option<CovariancePropagation>,
    /// The two calibrations' cross-covariance (magnetometer rows × accelerometer columns, nT ×
    /// m/s² for the biases), when cal.json carries one.
    cross: Option<SMatrix<f64, 9, 9>>,
    has_calibration: bool,
    mag_body_from_sensor: UnitQuaternion<f64>,
    accel_body_from_sensor: UnitQuaternion<f64>,
}

impl EpochSolver {
    /// A solver from the pipeline configuration (the aligner part is ignored).
    pub fn new(config: &PipelineConfig) -> Result<Self, PipelineError> {
        let w = config.weights;
        for (sensor, value) in [("magnetometer", w.mag), ("accelerometer", w.accel)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(PipelineError::InvalidWeight { sensor, value });
            }
        }
        let n = config.noise;
        let r = config.reference_sigma;
        for (name, value) in [
            ("magnetometer noise σ", n.mag_nt),
            ("accelerometer noise σ", n.accel_mps2),
            ("accelerometer dynamic σ", n.accel_dynamic_mps2),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PipelineError::InvalidSigma { name, value });
            }
        }
        r.validate()?;
        let cal = config.calibration.as_ref();
        let mag_cal = cal
            .and_then(|c| c.magnetometer.as_ref())
            .map(|s| PreparedCalibration::from_sensor("magnetometer", s))
            .transpose()?;
        let accel_cal = cal
            .and_then(|c| c.accelerometer.as_ref())
            .map(|s| PreparedCalibration::from_sensor("accelerometer", s))
            .transpose()?;
        let cross = match (cal, &mag_cal, &accel_cal) {
            (Some(c), Some(_), Some(_)) if c.magnetometer_accelerometer_covariance.is_some() => {
                let rows = c.cross_covariance_nt_mps2();
                let x = SMatrix::<f64, 9, 9>::from_fn(|i, j| rows[i][j]);
                if !x.iter().all(|v| v.is_finite()) {
                    return Err(PipelineError::Calibration {
                        sensor: "magnetometer_accelerometer_covariance",
                        reason: "non-finite cross-covariance".into(),
                    });
                }
                Some(x)
            }
            _ => None,
        };
        Ok(EpochSolver {
            weights: w,
            noise: n,
            reference_sigma: r,
            mag_reference_cov: r.mag_covariance_ned(),
            mag_prop: mag_cal.as_ref().map(PreparedCalibration::propagation),
            accel_prop: accel_cal.as_ref().map(PreparedCalibration::propagation),
            mag_cal,
            accel_cal,
            cross,
            has_calibration: cal.is_some(),
            mag_body_from_sensor: config.mag_body_from_sensor,
            accel_body_from_sensor: config.accel_body_from_sensor,
        })
    }

    /// The sensor noise model.
    pub fn noise(&self) -> SensorNoise {
        self.noise
    }

    /// The reference uncertainty.
    pub fn reference_sigma(&self) -> ReferenceSigma {
        self.reference_sigma
    }

    /// The magnetometer calibration in use, if any.
    pub fn mag_calibration(&self) -> Option<&PreparedCalibration> {
        self.mag_cal.as_ref()
    }

    /// The accelerometer calibration in use, if any.
    pub fn accel_calibration(&self) -> Option<&PreparedCalibration> {
        self.accel_cal.as_ref()
    }

    /// The two calibrations' cross-covariance (magnetometer's nine parameters × the
    /// accelerometer's, pipeline units), if the calibration carries one.
    pub fn cross_covariance(&self) -> Option<&SMatrix<f64, 9, 9>> {
        self.cross.as_ref()
    }

    /// True when a calibration is configured (so calibrated solutions are computed).
    pub fn has_calibration(&self) -> bool {
        self.has_calibration
    }

    /// Both solutions for one epoch.
    pub fn solve(&self, epoch: &Epoch) -> AttitudeOutput {
        self.solve_observed(epoch).0
    }

    /// [`EpochSolver::solve`], and the observations of [`EpochSolver::observations`] (those of
    /// the calibrated solution when a calibration is configured), made once for both: what
    /// the gyro-aided filter takes
    /// ([`FilteredAttitude::push_observed`](crate::engine::filtered::FilteredAttitude::push_observed)).
    pub fn solve_observed(&self, epoch: &Epoch) -> (AttitudeOutput, [FullObservation; 2]) {
        let (uncalibrated, raw) = self.solve_with(epoch, None, None);
        let (calibrated, observations) = if self.has_calibration {
            let (c, obs) = self.solve_with(epoch, self.mag_prop.as_ref(), self.accel_prop.as_ref());
            (Some(c), obs)
        } else {
            (None, raw)
        };
        let output = AttitudeOutput {
            epoch: *epoch,
            uncalibrated,
            calibrated,
        };
        (output, observations)
    }

    #[inline]
    fn solve_with(
        &self,
        epoch: &Epoch,
        mag_cal: Option<&CovariancePropagation>,
        accel_cal: Option<&CovariancePropagation>,
    ) -> (
        Result<AttitudeEstimate, AttitudeError>,
        [FullObservation; 2],
    ) {
        let want_jacobians = mag_cal.is_some() && accel_cal.is_some() && self.cross.is_some();
        let (obs, jacobians) =
            self.observations_and_jacobians(epoch, mag_cal, accel_cal, want_jacobians);
        let cross = match (jacobians, &self.cross) {
            (Some((jm, ja)), Some(x)) => Some(self.body_cross_covariance(&jm, &ja, x)),
            _ => None,
        };
        (solve(&obs, cross.as_ref()), obs)
    }

    /// `E[δm δfᵀ]` (body frame, nT × m/s²) of the epoch's calibrated field and specific force
    /// from the calibrations' cross-covariance `x`: `J_m X J_fᵀ` through each correction's
    /// Jacobian (`jm`, `ja`: the ones the observations' covariances were carried through),
    /// rotated by each sensor's alignment. The sensors' white noises are independent.
    fn body_cross_covariance(
        &self,
        jm: &SMatrix<f64, 3, 9>,
        ja: &SMatrix<f64, 3, 9>,
        x: &SMatrix<f64, 9, 9>,
    ) -> Matrix3<f64> {
        let rm = self.mag_body_from_sensor.to_rotation_matrix().into_inner();
        let ra = self
            .accel_body_from_sensor
            .to_rotation_matrix()
            .into_inner();
        rm * (jm * x * ja.transpose()) * ra.transpose()
    }

    /// The epoch's two observations (magnetometer, accelerometer), body frame, with their full
    /// covariances: the calibrated vectors when a calibration is configured (the parameter
    /// covariance carried into them), the raw ones otherwise. The QUEST solutions and the
    /// gyro-aided filter (`engine::filtered`) take their vectors and σ from here.
    pub fn observations(&self, epoch: &Epoch) -> [FullObservation; 2] {
        let (mag_cal, accel_cal) = if self.has_calibration {
            (self.mag_prop.as_ref(), self.accel_prop.as_ref())
        } else {
            (None, None)
        };
        self.observations_and_jacobians(epoch, mag_cal, accel_cal, false)
            .0
    }

    /// The observations, and with `jacobians` (and both calibrations) the two corrections'
    /// Jacobians `∂h/∂p` their covariances were carried through (each correction made once).
    #[inline]
    fn observations_and_jacobians(
        &self,
        epoch: &Epoch,
        mag_cal: Option<&CovariancePropagation>,
        accel_cal: Option<&CovariancePropagation>,
        jacobians: bool,
    ) -> ([FullObservation; 2], Option<CorrectionJacobians>) {
        let m = Vector3::from(epoch.mag_nt);
        let f = Vector3::from(epoch.accel_mps2);
        let n = self.noise;
        let (m_s, m_cov, jm) = match mag_cal {
            Some(c) => {
                let (v, cov, j) = c.correct_with_covariance_and_jacobian(&m, n.mag_nt);
                (v, cov, Some(j))
            }
            None => (m, Matrix3::identity() * n.mag_nt.powi(2), None),
        };
        let accel_sigma = n.accel_mps2.hypot(n.accel_dynamic_mps2);
        let (f_s, f_cov, ja) = match accel_cal {
            Some(c) => {
                let (v, cov, j) = c.correct_with_covariance_and_jacobian(&f, n.accel_mps2);
                (
                    v,
                    cov + Matrix3::identity() * n.accel_dynamic_mps2.powi(2),
                    Some(j),
                )
            }
            None => (f, Matrix3::identity() * accel_sigma.powi(2), None),
        };
        let rm = self.mag_body_from_sensor.to_rotation_matrix().into_inner();
        let ra = self
            .accel_body_from_sensor
            .to_rotation_matrix()
            .into_inner();
        let r = &epoch.reference;
        let g = r.gravity_mps2;
        // the accelerometer's reference: the specific force `a_n − g_n` with the vehicle's
        // acceleration from the GPS velocity and its variance (zero without one: at rest)
        let a_var = Matrix3::from_diagonal(&Vector3::from(r.vehicle_accel_var_mps2));
        let obs = [
            FullObservation {
                body: rm * m_s,
                body_cov: rm * m_cov * rm.transpose(),
                reference: Vector3::from(r.mag_in_ned_nt),
                // The reference's shared error as its NED covariance (diagonal, per axis):
                // `quest_full` brings it into the body frame and takes each angle's
                // projection of it.
                reference_cov: self.mag_reference_cov,
                weight: self.weights.mag,
            },
            FullObservation {
                body: ra * f_s,
                body_cov: ra * f_cov * ra.transpose(),
                reference: Vector3::from(r.specific_force_in_ned_mps2()),
                reference_cov: Matrix3::identity() * (self.reference_sigma.gravity_rad * g).powi(2)
                    + a_var,
                weight: self.weights.accel,
            },
        ];
        (obs, jm.zip(ja).filter(|_| jacobians))
    }

    /// Statements about what limits the calibrated attitude, from the calibration's estimated
    /// flags (e.g. accelerometer biases a flat-road run cannot observe). Empty when nothing
    /// was held.
    pub fn limitations(&self, calibration: Option<&CalFile>) -> Vec<String> {
        let mut out = Vec::new();
        let Some(cal) = calibration else { return out };
        match &cal.accelerometer {
            None => out.push(
                "no accelerometer calibration: roll and pitch are as uncalibrated (accelerometer bias enters them directly)".into(),
            ),
            Some(a) => {
                let held: Vec<&str> = ["x", "y"]
                    .iter()
                    .zip(a.estimated.bias.iter())
                    .filter(|(_, e)| !**e)
                    .map(|(n, _)| *n)
                    .collect();
                if !held.is_empty() {
                    let std: Vec<String> = held
                        .iter()
                        .map(|n| {
                            let i = if *n == "x" { 0 } else { 1 };
                            format!("{n} ±{:.4} g", a.bias_std[i] * a.unit().map_or(1.0, crate::engine::calfile::Unit::to_base) / adsim_core::geomag::STANDARD_GRAVITY_MPS2)
                        })
                        .collect();
                    out.push(format!(
                        "roll/pitch limited by the accelerometer: bias {} not observable from this run (gravity stayed near body z: a flat-road run observes only the z combination); held at its prior ({}), carried into the σ",
                        held.join(" and "),
                        std.join(", ")
                    ));
                } else {
                    let held_shape = a.estimated.scale.iter().chain(&a.estimated.misalignment).filter(|e| !**e).count();
                    if held_shape > 0 {
                        let which = if held_shape == 6 {
                            "its scale factors and non-orthogonality angles are".to_string()
                        } else {
                            format!("{held_shape} of its 6 scale factors and non-orthogonality angles are")
                        };
                        out.push(format!(
                            "roll/pitch limited by the accelerometer: {which} not determined by this run's static poses (a flat road gives one pose; a ±30° table cannot turn the sensor over) and are held at their prior, carried into the σ"
                        ));
                    }
                }
            }
        }
        if let Some(m) = &cal.magnetometer {
            let held = m
                .estimated
                .bias
                .iter()
                .chain(&m.estimated.scale)
                .chain(&m.estimated.misalignment)
                .filter(|e| !**e)
                .count();
            if held > 0 {
                out.push(format!(
                    "magnetometer: {held} of 9 parameters held at their prior (not observable from the calibration run), carried into the σ"
                ));
            }
        }
        out
    }
}

/// The live/offline attitude pipeline: the aligner plus the epoch solver.
///
/// ```ignore
/// let mut p = Pipeline::new(PipelineConfig { calibration: Some(cal), ..Default::default() })?;
/// p.push_fix(t_fix, &fix);
/// p.push_imu(t_imu, accel, rate);
/// if let Some(out) = p.push_mag(t_mag, field) { /* out.uncalibrated, out.calibrated */ }
/// while let Some(out) = p.pop_output() { /* rare: several epochs closed at once */ }
/// ```
#[derive(Clone, Debug)]
pub struct Pipeline {
    aligner: Aligner,
    solver: EpochSolver,
    calibration: Option<CalFile>,
    ready: VecDeque<AttitudeOutput>,
}

impl Pipeline {
    /// A pipeline; checks the weights, σ and calibration.
    pub fn new(config: PipelineConfig) -> Result<Self, PipelineError> {
        let solver = EpochSolver::new(&config)?;
        Ok(Pipeline {
            aligner: Aligner::new(config.align),
            solver,
            calibration: config.calibration,
            ready: VecDeque::new(),
        })
    }

    /// A magnetometer sample (receive time ns, nT, sensor frame). Returns the attitude of the
    /// oldest epoch it closed; any others come from [`Pipeline::pop_output`].
    pub fn push_mag(&mut self, t_ns: i64, field_nt: [f64; 3]) -> Option<AttitudeOutput> {
        if let Some(e) = self.aligner.push_mag(t_ns, field_nt) {
            self.ready.push_back(self.solver.solve(&e));
        }
        self.drain_aligner();
        self.ready.pop_front()
    }

    /// An IMU sample (receive time ns, specific force m/s², rate rad/s, sensor frame). Returns
    /// an attitude only when the sample arrived after the magnetometer sample that closes it.
    pub fn push_imu(
        &mut self,
        t_ns: i64,
        specific_force_mps2: [f64; 3],
        rate_rps: [f64; 3],
    ) -> Option<AttitudeOutput> {
        self.aligner.push_imu(t_ns, specific_force_mps2, rate_rps);
        self.drain_aligner();
        self.ready.pop_front()
    }

    /// A GPS fix (receive time ns).
    pub fn push_fix(&mut self, t_ns: i64, fix: &GpsFix) {
        self.aligner.push_fix(t_ns, fix);
    }

    /// The next output already computed, if any.
    pub fn pop_output(&mut self) -> Option<AttitudeOutput> {
        self.ready.pop_front()
    }

    /// The aligner (statistics, last reference error).
    pub fn aligner(&self) -> &Aligner {
        &self.aligner
    }

    /// The epoch solver (to solve epochs aligned elsewhere).
    pub fn solver(&self) -> &EpochSolver {
        &self.solver
    }

    /// What limits the calibrated attitude (see [`EpochSolver::limitations`]).
    pub fn limitations(&self) -> Vec<String> {
        self.solver.limitations(self.calibration.as_ref())
    }

    fn drain_aligner(&mut self) {
        while let Some(e) = self.aligner.pop_epoch() {
            self.ready.push_back(self.solver.solve(&e));
        }
    }
}

/// The contract's one-shot form: both solutions for one epoch. Prepares the calibration each
/// call; a [`Pipeline`] or [`EpochSolver`] prepares it once.
pub fn attitude_for_epoch(
    epoch: &Epoch,
    cal: Option<&CalFile>,
    weights: &AttitudeWeights,
) -> Result<AttitudeOutput, PipelineError> {
    let config = PipelineConfig {
        weights: *weights,
        calibration: cal.cloned(),
        ..PipelineConfig::default()
    };
    Ok(EpochSolver::new(&config)?.solve(epoch))
}

impl AttitudeEstimate {
    /// Roll, pitch, heading in degrees (heading in [0, 360)).
    pub fn euler_deg(&self) -> [f64; 3] {
        [
            self.euler.roll_rad.to_degrees(),
            self.euler.pitch_rad.to_degrees(),
            self.euler.heading_rad.to_degrees(),
        ]
    }

    /// Quaternion `[w, x, y, z]`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        quat_to_wxyz(&self.ned_from_body)
    }

    /// The run file's message for this estimate.
    #[cfg(feature = "mcap")]
    pub fn to_message(&self, flags: &EpochFlags) -> crate::run::AttitudeMessage {
        let d = self.euler_deg();
        let s = self.euler_std_rad.map(f64::to_degrees);
        let p = &self.covariance_rad2;
        crate::run::AttitudeMessage {
            quaternion_wxyz: self.quaternion_wxyz(),
            roll_deg: d[0],
            pitch_deg: d[1],
            heading_deg: d[2],
            roll_std_deg: s[0],
            pitch_std_deg: s[1],
            heading_std_deg: s[2],
            covariance_rad2: [
                p[(0, 0)],
                p[(0, 1)],
                p[(0, 2)],
                p[(1, 0)],
                p[(1, 1)],
                p[(1, 2)],
                p[(2, 0)],
                p[(2, 1)],
                p[(2, 2)],
            ],
            loss: self.loss,
            flags: crate::run::AttitudeFlags {
                no_fix: flags.no_usable_fix,
                stale_fix: flags.stale_fix,
                reconstructed_time: flags.reconstructed_time,
                ..Default::default()
            },
        }
    }

    /// Normalised estimation error squared of this estimate against a true attitude:
    /// `δθᵀ P⁻¹ δθ` (χ² with 3 degrees of freedom when σ is honest). `None` if P is singular.
    pub fn nees(&self, q_true: &UnitQuaternion<f64>) -> Option<f64> {
        let d = adsim_core::attitude::attitude_error_rad(q_true, &self.ned_from_body);
        self.covariance_rad2
            .try_inverse()
            .map(|pi| (d.transpose() * pi * d)[(0, 0)])
    }
}

/// The quality flags of an epoch as a short list of names (for CSV and logs).
pub fn flag_names(flags: &EpochFlags) -> Vec<&'static str> {
    let mut v = Vec::new();
    if flags.no_usable_fix {
        v.push("no_usable_fix");
    }
    if flags.site_reference {
        v.push("site_reference");
    }
    if flags.stale_fix {
        v.push("stale_fix");
    }
    if flags.reconstructed_time {
        v.push("reconstructed_time");
    }
    v
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::engine::align::ReferenceVectors;
    use adsim_core::attitude::{Observation, quest};
    use adsim_core::geomag::Geodetic;
    use rand::{Rng, SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, StandardNormal};

    /// INPE, 2011 (IGRF, NED, nT): the field points up and north-west.
    const B_NED: [f64; 3] = [17_180.0, -6_740.0, -13_500.0];
    const G: f64 = 9.787;

    fn q_true() -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(0.05, -0.03, 2.3)
    }

    fn gaussian(rng: &mut StdRng, cov: &Matrix3<f64>) -> Vector3<f64> {
        let l = cov.cholesky().unwrap().l();
        let z = Vector3::from_fn(|_, _| StandardNormal.sample(rng));
        l * z
    }

    fn obs(
        q: &UnitQuaternion<f64>,
        bm: Matrix3<f64>,
        ba: Matrix3<f64>,
        rm: Matrix3<f64>,
        rng: Option<&mut StdRng>,
    ) -> [FullObservation; 2] {
        let b = Vector3::from(B_NED);
        let f = Vector3::new(0.0, 0.0, -G);
        let (mut dm, mut da, mut dr) = (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        if let Some(rng) = rng {
            dm = gaussian(rng, &bm);
            da = gaussian(rng, &ba);
            dr = gaussian(rng, &rm);
        }
        [
            FullObservation {
                body: q.inverse() * b + dm,
                body_cov: bm,
                reference: b + dr,
                reference_cov: rm,
                weight: 0.625,
            },
            FullObservation {
                body: q.inverse() * f + da,
                body_cov: ba,
                reference: f,
                reference_cov: Matrix3::zeros(),
                weight: 0.375,
            },
        ]
    }

    #[test]
    fn full_covariance_reduces_to_quests_for_isotropic_errors() {
        let q = q_true();
        let (sm, sa) = (50.0, 0.02);
        let o = obs(
            &q,
            Matrix3::identity() * sm * sm,
            Matrix3::identity() * sa * sa,
            Matrix3::zeros(),
            None,
        );
        let ours = solve(&o, None).unwrap();
        let b = Vector3::from(B_NED);
        let qo = [
            Observation::new(o[0].body, o[0].reference, 0.625, sm / b.norm()),
            Observation::new(o[1].body, o[1].reference, 0.375, sa / G),
        ];
        let theirs = quest(&qo).unwrap();
        let rel =
            (ours.covariance_rad2 - theirs.covariance_rad2).norm() / theirs.covariance_rad2.norm();
        // The isotropic case is the same formula: equal to rounding.
        assert!(rel < 1e-9, "{rel}");
        assert!(ours.ned_from_body.angle_to(&q) < 1e-9);
    }

    #[test]
    fn nees_is_three_for_anisotropic_errors_monte_carlo() {
        // An uncertain magnetometer z bias (500 nT, as a held parameter gives), small x/y noise,
        // reference field error 150 nT per axis, accelerometer noise + dynamics.
        let q = q_true();
        let bm = Matrix3::from_diagonal(&Vector3::new(
            20.0_f64.powi(2),
            20.0_f64.powi(2),
            500.0_f64.powi(2),
        ));
        let ba = Matrix3::identity() * 0.05_f64.powi(2);
        let rm = Matrix3::identity() * 150.0_f64.powi(2);
        let mut rng = StdRng::seed_from_u64(42);
        const TRIALS: usize = 4000;
        let mut sum = 0.0;
        for _ in 0..TRIALS {
            let o = obs(&q, bm, ba, rm, Some(&mut rng));
            let est = solve(&o, None).unwrap();
            sum += est.nees(&q).unwrap();
        }
        let mean = sum / TRIALS as f64;
        // Mean of χ²₃ over 4000 trials: 3 ± 3·√(2/3/4000) ≈ ±0.04 (1σ); first-order model: ±5 %.
        assert!((mean - 3.0).abs() < 0.2, "mean NEES {mean}");
    }

    #[test]
    fn calibration_covariance_propagates_to_the_corrected_vector() {
        let params = CalibrationParams {
            bias: Vector3::new(-2593.0, 261.7, -3346.2),
            scale: Vector3::new(1.0005, 0.9993, 1.0),
            misalignment_rad: Vector3::new(0.002, -0.003, 0.001),
        };
        let mut cov = SMatrix::<f64, 9, 9>::zeros();
        for (i, s) in [3.0, 4.0, 400.0, 1e-4, 1e-4, 1e-3, 1e-4, 2e-4, 2e-4]
            .iter()
            .enumerate()
        {
            cov[(i, i)] = s * s;
        }
        let prep = PreparedCalibration {
            params,
            covariance: cov,
        };
        let m = params.distort(&(q_true().inverse() * Vector3::from(B_NED)));
        let (h, c) = prep.correct_with_covariance(&m, 0.0);
        let mut rng = StdRng::seed_from_u64(1);
        let l = cov.cholesky().unwrap().l();
        const N: usize = 20_000;
        let mut s = Matrix3::zeros();
        for _ in 0..N {
            let z = SMatrix::<f64, 9, 1>::from_fn(|_, _| StandardNormal.sample(&mut rng));
            let p = CalibrationParams::from_array(
                (SMatrix::<f64, 9, 1>::from_row_slice(&params.to_array()) + l * z)
                    .as_slice()
                    .try_into()
                    .unwrap(),
            );
            let d = p.correct(&m) - h;
            s += d * d.transpose() / N as f64;
        }
        // Each diagonal within 5 % (sampling error of a variance from 20 000 draws: ~1 %).
        for i in 0..3 {
            assert!(
                (s[(i, i)] / c[(i, i)] - 1.0).abs() < 0.05,
                "{i}: {} vs {}",
                s[(i, i)],
                c[(i, i)]
            );
        }
        let _ = rng.random::<u8>();
    }

    fn epoch_for(
        q: &UnitQuaternion<f64>,
        mag_cal: &CalibrationParams,
        accel_cal: &CalibrationParams,
    ) -> Epoch {
        let b = Vector3::from(B_NED);
        let f = Vector3::new(0.0, 0.0, -G);
        let m = mag_cal.distort(&(q.inverse() * b));
        let a = accel_cal.distort(&(q.inverse() * f));
        Epoch {
            t_ns: 0,
            mag_nt: m.into(),
            closed_by_mag_ns: 0,
            accel_mps2: a.into(),
            rate_rps: [0.0; 3],
            reference: ReferenceVectors {
                mag_in_ned_nt: B_NED,
                gravity_mps2: G,
                position: Geodetic {
                    lat_deg: -23.2,
                    lon_deg: -45.86,
                    height_m: 609.0,
                },
                from_fix: true,
                vehicle_accel_ned_mps2: [0.0; 3],
                vehicle_accel_var_mps2: [0.0; 3],
            },
            flags: EpochFlags::default(),
        }
    }

    #[test]
    fn the_vehicle_acceleration_in_the_reference_removes_its_tilt_and_adds_its_sigma() {
        // a car braking at 3 m/s² (0.3 g): at rest the reference tilts QUEST by ~17° × its
        // weight share; with the acceleration in the reference the attitude is exact
        let q = q_true();
        let a_ned = Vector3::new(-2.0, 2.2, 0.0);
        let mut epoch = epoch_for(
            &q,
            &CalibrationParams::IDENTITY,
            &CalibrationParams::IDENTITY,
        );
        let f = q.inverse() * (a_ned - Vector3::new(0.0, 0.0, G));
        epoch.accel_mps2 = f.into();
        let solver = EpochSolver::new(&PipelineConfig::default()).unwrap();
        let at_rest = solver.solve(&epoch).uncalibrated.unwrap();
        let error = |e: &AttitudeEstimate| e.ned_from_body.angle_to(&q).to_degrees();
        assert!(error(&at_rest) > 3.0, "{}", error(&at_rest));
        epoch.reference.vehicle_accel_ned_mps2 = a_ned.into();
        let var = 0.3 * 0.3;
        epoch.reference.vehicle_accel_var_mps2 = [var, var, 0.0];
        let moving = solver.solve(&epoch).uncalibrated.unwrap();
        assert!(error(&moving) < 1e-6, "{}", error(&moving));
        // the reference's σ (0.3 m/s² of 9.79, 1.8° of tilt) is in the roll and pitch σ
        let tilt_sigma = |e: &AttitudeEstimate| e.euler_std_rad[0].hypot(e.euler_std_rad[1]);
        assert!(
            tilt_sigma(&moving) > 2.0 * tilt_sigma(&at_rest),
            "{} vs {}",
            tilt_sigma(&moving),
            tilt_sigma(&at_rest)
        );
    }

    /// Two calibrations whose errors are tied: bias errors that turn both corrected vectors by
    /// the same small rotation about the body's y axis (what a level road's m·f leaves between
    /// the magnetometer's z-axis tilt and the accelerometer's horizontal bias), drawn jointly.
    /// A common rotation is an attitude error the weights do not average: the calibrated
    /// attitude's NEES is 3 with the cross-covariance carried, and not without it.
    #[test]
    fn a_cross_covariance_between_the_calibrations_is_carried_into_the_sigma() {
        let q = q_true();
        let mag = CalibrationParams {
            bias: Vector3::new(-2593.0, 261.7, -3346.2),
            scale: Vector3::new(1.0005, 0.9993, 1.0),
            misalignment_rad: Vector3::new(0.002, -0.003, 0.001),
        };
        let acc = CalibrationParams {
            bias: Vector3::new(0.35, -0.2, -0.03),
            ..CalibrationParams::IDENTITY
        };
        // δo = −δθ (e_y × v) turns the corrected vector v by δθ about y (h = m − o, to first
        // order through the near-identity scale)
        let tilt_sd = 0.01;
        let hm = q.inverse() * Vector3::from(B_NED);
        let hf = q.inverse() * Vector3::new(0.0, 0.0, -G);
        let (wm, wf) = (-Vector3::y().cross(&hm), -Vector3::y().cross(&hf));
        let mut w = SMatrix::<f64, 18, 1>::zeros();
        for i in 0..3 {
            w[i] = wm[i];
            w[9 + i] = wf[i];
        }
        let mut joint = w * w.transpose() * (tilt_sd * tilt_sd);
        // small independent parts of every parameter
        let sd = [
            5.0, 5.0, 5.0, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5, 1e-5, //
            0.002, 0.002, 0.002, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6,
        ];
        for (i, s) in sd.iter().enumerate() {
            joint[(i, i)] += s * s;
        }
        let cm = joint.fixed_view::<9, 9>(0, 0).into_owned();
        let ca = joint.fixed_view::<9, 9>(9, 9).into_owned();
        let x = joint.fixed_view::<9, 9>(0, 9).into_owned();
        let quiet = PipelineConfig {
            noise: SensorNoise {
                mag_nt: 1e-3,
                accel_mps2: 1e-7,
                accel_dynamic_mps2: 0.0,
            },
            reference_sigma: ReferenceSigma {
                mag_nt: 0.0,
                mag_ned_nt: None,
                gravity_rad: 0.0,
            },
            ..PipelineConfig::default()
        };
        let l = joint.cholesky().unwrap().l();
        let mut rng = StdRng::seed_from_u64(10);
        let e = epoch_for(&q, &mag, &acc);
        const N: usize = 2000;
        let (mut with, mut without) = (0.0, 0.0);
        let (mut spread, mut p_with, mut p_without) =
            (Matrix3::zeros(), Matrix3::zeros(), Matrix3::zeros());
        for _ in 0..N {
            let z = SMatrix::<f64, 18, 1>::from_fn(|_, _| StandardNormal.sample(&mut rng));
            let d = l * z;
            let shift = |p: &CalibrationParams, k: usize| {
                let mut a = p.to_array();
                for (i, v) in a.iter_mut().enumerate() {
                    *v += d[k + i];
                }
                CalibrationParams::from_array(a)
            };
            let (pm, pa) = (shift(&mag, 0), shift(&acc, 9));
            let mut solver = EpochSolver::new(&quiet).unwrap();
            let mp = PreparedCalibration {
                params: pm,
                covariance: cm,
            }
            .propagation();
            let ap = PreparedCalibration {
                params: pa,
                covariance: ca,
            }
            .propagation();
            let independent = solver.solve_with(&e, Some(&mp), Some(&ap)).0.unwrap();
            without += independent.nees(&q).unwrap();
            p_without += independent.covariance_rad2 / N as f64;
            solver.cross = Some(x);
            let tied = solver.solve_with(&e, Some(&mp), Some(&ap)).0.unwrap();
            with += tied.nees(&q).unwrap();
            p_with += tied.covariance_rad2 / N as f64;
            let err = adsim_core::attitude::attitude_error_rad(&q, &tied.ned_from_body);
            spread += err * err.transpose() / N as f64;
        }
        let (with, without) = (with / N as f64, without / N as f64);
        // χ²₃'s mean over 2000 draws: 3 ± 0.06 (1σ); first order: a few %.
        assert!(
            (with - 3.0).abs() < 0.25,
            "with the cross-covariance: NEES {with} ({without} without)"
        );
        // each axis's variance as the cross-covariance says (sampling error of a variance
        // from 2000 draws: 3 %), and without it one axis is off by far more
        let mut off: f64 = 0.0;
        for i in 0..3 {
            let r = spread[(i, i)] / p_with[(i, i)];
            assert!((r - 1.0).abs() < 0.12, "axis {i}: spread/σ² {r}");
            off = off.max((spread[(i, i)] / p_without[(i, i)] - 1.0).abs());
        }
        assert!(
            off > 0.5,
            "without the cross-covariance the variances are off by {off} only"
        );
    }

    #[test]
    fn calibrated_solution_removes_the_papers_biases() {
        let q = q_true();
        let mag = CalibrationParams {
            bias: Vector3::new(-2593.094, 261.724, -3346.204),
            scale: Vector3::new(1.00047, 0.99929, 1.0),
            misalignment_rad: Vector3::zeros(),
        };
        let acc = CalibrationParams {
            bias: Vector3::new(0.03572, -0.02001, -0.00328) * 9.80665,
            scale: Vector3::new(1.0, 1.0, 1.0),
            misalignment_rad: Vector3::zeros(),
        };
        let solver = EpochSolver::new(&PipelineConfig::default()).unwrap();
        let e = epoch_for(&q, &mag, &acc);
        let prep = |p: CalibrationParams| PreparedCalibration {
            params: p,
            covariance: SMatrix::zeros(),
        };
        let unc = solver.solve_with(&e, None, None).0.unwrap();
        let cal = solver
            .solve_with(
                &e,
                Some(&prep(mag).propagation()),
                Some(&prep(acc).propagation()),
            )
            .0
            .unwrap();
        assert!(
            unc.ned_from_body.angle_to(&q).to_degrees() > 2.0,
            "the paper's biases cost degrees"
        );
        assert!(cal.ned_from_body.angle_to(&q).to_degrees() < 1e-6);
    }

    /// A level body, both sensors noise-free, the reference field off by a draw of the
    /// per-axis σ: the heading's σ is the azimuth error of the field's horizontal part,
    /// `√(B_N² σ_E² + B_E² σ_N²)/H²` (the rotation about gravity is the field's turn about it,
    /// whatever the weights), and a Monte Carlo of the errors gives z² ≈ 1 on every angle. The
    /// isotropic 92.9 nT gives 92.9/H instead: at INPE 1.24× the per-axis σ (z² 0.65).
    #[test]
    fn a_per_axis_reference_sigma_gives_each_angle_its_projection() {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 2.3);
        let sigma = adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT;
        let quiet = SensorNoise {
            mag_nt: 1e-6,
            accel_mps2: 1e-9,
            accel_dynamic_mps2: 0.0,
        };
        let config = |r: ReferenceSigma| PipelineConfig {
            noise: quiet,
            reference_sigma: ReferenceSigma {
                gravity_rad: 0.0,
                ..r
            },
            ..PipelineConfig::default()
        };
        let per_axis = EpochSolver::new(&config(ReferenceSigma::default())).unwrap();
        let iso = EpochSolver::new(&config(ReferenceSigma::isotropic(92.9))).unwrap();
        let id = CalibrationParams::IDENTITY;
        let e = epoch_for(&q, &id, &id);
        let heading_sigma = |s: &EpochSolver| s.solve(&e).uncalibrated.unwrap().euler_std_rad[2];
        let [n, east, _] = B_NED;
        let h2 = n * n + east * east;
        let want = (n * n * sigma[1].powi(2) + east * east * sigma[0].powi(2)).sqrt() / h2;
        let got = heading_sigma(&per_axis);
        assert!((got / want - 1.0).abs() < 1e-6, "{got} {want}");
        let got_iso = heading_sigma(&iso);
        assert!((got_iso * h2.sqrt() / 92.9 - 1.0).abs() < 1e-6, "{got_iso}");
        assert!(got_iso / got > 1.2, "{got_iso} {got}");
        // The Monte Carlo: the world's field is IGRF plus the per-axis draw.
        let mut rng = StdRng::seed_from_u64(7);
        const N: usize = 4000;
        let mut z2 = [0.0; 3];
        let mut z2_iso = [0.0; 3];
        let truth = euler_from_quaternion(&q);
        for _ in 0..N {
            let d = Vector3::from_fn(|i, _| {
                sigma[i] * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng)
            });
            let world = Vector3::from(B_NED) + d;
            let mut e = epoch_for(&q, &id, &id);
            e.mag_nt = (q.inverse() * world).into();
            for (solver, z2) in [(&per_axis, &mut z2), (&iso, &mut z2_iso)] {
                let est = solver.solve(&e).uncalibrated.unwrap();
                let err = [
                    est.euler.roll_rad - truth.roll_rad,
                    est.euler.pitch_rad - truth.pitch_rad,
                    est.euler.heading_rad - truth.heading_rad,
                ];
                for k in 0..3 {
                    z2[k] += (err[k] / est.euler_std_rad[k]).powi(2) / N as f64;
                }
            }
        }
        // χ²₁'s mean over 4000 draws: 1 ± 0.022 (1σ).
        for k in 0..3 {
            assert!((z2[k] - 1.0).abs() < 0.1, "per axis {z2:?}");
        }
        assert!(z2_iso[2] < 0.8, "isotropic heading z² {z2_iso:?}");
    }

    /// A magnitude's σ is the error's projection on the field, an inclination's the one
    /// perpendicular to it in the field's vertical plane: against a Monte Carlo of the field
    /// drawn with the per-axis σ, and the isotropic σ on both.
    #[test]
    fn the_magnitude_and_dip_sigma_are_the_projections_of_the_per_axis_sigma() {
        let r = ReferenceSigma::default();
        let sigma = adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT;
        let b = Vector3::from(B_NED);
        let dip = |v: &Vector3<f64>| v.z.atan2(v.x.hypot(v.y));
        let mut rng = StdRng::seed_from_u64(3);
        const N: usize = 20_000;
        let (mut mag2, mut dip2) = (0.0, 0.0);
        for _ in 0..N {
            let d = Vector3::from_fn(|i, _| {
                sigma[i] * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng)
            });
            mag2 += ((b + d).norm() - b.norm()).powi(2) / N as f64;
            dip2 += (dip(&(b + d)) - dip(&b)).powi(2) / N as f64;
        }
        let m = r.magnitude_sigma_nt(Some(B_NED));
        let i = r.dip_sigma_rad(B_NED).unwrap();
        // 20 000 draws: the variances to ±1 % (1σ); first order to 0.1 %.
        assert!((mag2.sqrt() / m - 1.0).abs() < 0.03, "{} {m}", mag2.sqrt());
        assert!((dip2.sqrt() / i - 1.0).abs() < 0.03, "{} {i}", dip2.sqrt());
        // At INPE (the field 36° up) the dip sees more of the down axis's 114 nT.
        assert!(
            (m - 96.2).abs() < 0.5 && (i * b.norm() - 104.8).abs() < 0.5,
            "{m} {i}"
        );
        let iso = ReferenceSigma::isotropic(92.9);
        assert!((iso.magnitude_sigma_nt(Some(B_NED)) - 92.9).abs() < 1e-9);
        assert!((iso.dip_sigma_rad(B_NED).unwrap() * b.norm() - 92.9).abs() < 1e-9);
        // Without a direction: the mean over directions, the rms of the three σ.
        assert!((r.magnitude_sigma_nt(None) - 92.9).abs() < 0.05);
        assert!(r.dip_sigma_rad([0.0; 3]).is_none());
        assert!(r.dip_sigma_rad([0.0, 0.0, 40_000.0]).unwrap() > 0.0);
    }

    #[test]
    fn bad_weights_and_sigmas_are_typed_errors() {
        let bad = PipelineConfig {
            weights: AttitudeWeights {
                mag: 0.0,
                accel: 1.0,
            },
            ..PipelineConfig::default()
        };
        assert!(matches!(
            EpochSolver::new(&bad),
            Err(PipelineError::InvalidWeight { .. })
        ));
        let bad = PipelineConfig {
            noise: SensorNoise {
                mag_nt: f64::NAN,
                ..SensorNoise::default()
            },
            ..PipelineConfig::default()
        };
        assert!(matches!(
            EpochSolver::new(&bad),
            Err(PipelineError::InvalidSigma { .. })
        ));
        for ned in [[87.0, f64::NAN, 114.0], [87.0, 73.0, -1.0]] {
            let bad = PipelineConfig {
                reference_sigma: ReferenceSigma::per_axis(ned),
                ..PipelineConfig::default()
            };
            assert!(matches!(
                EpochSolver::new(&bad),
                Err(PipelineError::InvalidSigma { name, .. }) if name.starts_with("reference field σ ")
            ));
        }
    }
}

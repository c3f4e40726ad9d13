//! The calibration file `cal.json` (DESIGN.md "The calibration file"): read, write, convert.
//!
//! ```json
//! {"version": 1,
//!  "magnetometer": {"model": "full", "unit": "nT",
//!    "bias": [x, y, z], "bias_std": [..], "scale": [a, b, c], "scale_std": [..],
//!    "misalignment_rad": [ρ, φ, λ], "misalignment_std_rad": [..],
//!    "estimated": {"bias": [true, true, true], "scale": [..], "misalignment": [..]},
//!    "covariance": [[9 × 9]],
//!    "residual_before": {"mean": .., "std": .., "max_abs": .., "samples": n},
//!    "residual_after": {..},
//!    "reference": {"magnitude": H, "source": "constant", "sigma": 0.0, "sigma_kind": "none"},
//!    "samples": n, "outliers": n, "variance_factor": s², "held_because": "none",
//!    "unobservable": ["bias z ↔ scale z", ..]},
//!  "accelerometer": {..},
//!  "self_check": {..},
//!  "magnetometer_accelerometer_covariance": [[9 × 9]]}
//! ```
//!
//! Values are in the file's `unit` (`nT`, `uT`, `mG`, `G` for a magnetometer; `m/s2`, `g` for
//! an accelerometer); the covariance is in the order bias xyz, scale xyz, misalignment ρφλ, in
//! that unit (bias) and rad (angles); `magnetometer_accelerometer_covariance` (optional) has the
//! magnetometer's nine parameters as rows and the accelerometer's as columns. A calibration
//! applies in the sensor frame, before the sensor-to-body alignment: `h = T⁻¹S⁻¹(m − o)`. Either sensor may be absent. Numbers are
//! written in the shortest form that reads back to the same `f64`, so a load/save round trip
//! is exact.

use std::fmt;
use std::path::{Path, PathBuf};

use adsim_core::calib::{Calibration, CalibrationParams, HeldReason, Model, ResidualStats};
use adsim_core::math::Vector3;
use serde::{Deserialize, Serialize};

/// The file format version this code reads and writes.
pub const VERSION: u32 = 1;

/// The whole file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalFile {
    /// Format version ([`VERSION`]).
    pub version: u32,
    /// The magnetometer's calibration, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub magnetometer: Option<SensorCalibration>,
    /// The accelerometer's calibration, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accelerometer: Option<SensorCalibration>,
    /// The calibration checked against the run's own data (run calibrations; absent in files
    /// from CSV data or older versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub self_check: Option<SelfCheckRecord>,
    /// The covariance between the magnetometer's nine parameters (rows) and the
    /// accelerometer's (columns), each in its sensor's order (bias xyz, scale xyz, ρφλ) and
    /// file unit (bias) and rad (angles): where one measurement determined both (on a level
    /// road the dot product m·f ties the accelerometer's horizontal bias to the
    /// magnetometer's z-axis tilt). Absent: the two calibrations are independent. The
    /// attitude pipeline and the filter carry it into the attitude σ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub magnetometer_accelerometer_covariance: Option<Vec<Vec<f64>>>,
}

/// `self_check`: the run calibration's check without truth (`adsim_io::runcal::SelfCheck`).
/// Residuals are rms of `‖h‖ − H` (nT, m/s²); the dip is the magnetometer–gravity angle's
/// standard deviation over quasi-static epochs (deg); `block_disagreement_sigmas` the largest
/// disagreement of a time block's estimate (magnetometer, accelerometer).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SelfCheckRecord {
    /// True when every check improved.
    pub passed: bool,
    /// Magnetometer ‖h‖ residual rms raw, nT.
    pub mag_residual_rms_before: Option<f64>,
    /// Calibrated.
    pub mag_residual_rms_after: Option<f64>,
    /// Accelerometer ‖f‖ residual rms raw on static samples, m/s².
    pub accel_residual_rms_before: Option<f64>,
    /// Calibrated.
    pub accel_residual_rms_after: Option<f64>,
    /// Dip-angle standard deviation raw, deg.
    pub dip_std_deg_before: Option<f64>,
    /// Calibrated.
    pub dip_std_deg_after: Option<f64>,
    /// Quasi-static epochs of the dip check.
    pub dip_epochs: usize,
    /// Mean dip raw, calibrated, and the reference field's (90° + IGRF inclination), deg.
    #[serde(default)]
    pub dip_mean_deg: Option<[f64; 3]>,
    /// The calibration's own σ of the calibrated mean dip, deg (only where the mean moved more
    /// than 3° from the reference's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dip_mean_sigma_deg: Option<f64>,
    /// Largest block disagreement in σ: magnetometer, accelerometer.
    pub block_disagreement_sigmas: [Option<f64>; 2],
    /// What did not improve.
    pub problems: Vec<String>,
}

impl From<&crate::engine::runcal::SelfCheck> for SelfCheckRecord {
    fn from(c: &crate::engine::runcal::SelfCheck) -> Self {
        SelfCheckRecord {
            passed: c.passed(),
            mag_residual_rms_before: c.mag_residual_rms_before,
            mag_residual_rms_after: c.mag_residual_rms_after,
            accel_residual_rms_before: c.accel_residual_rms_before,
            accel_residual_rms_after: c.accel_residual_rms_after,
            dip_std_deg_before: c.dip_std_deg_before,
            dip_std_deg_after: c.dip_std_deg_after,
            dip_epochs: c.dip_epochs,
            dip_mean_deg: c.dip_mean_deg,
            dip_mean_sigma_deg: c.dip_mean_sigma_deg,
            block_disagreement_sigmas: c.block_disagreement_sigmas,
            problems: c.problems.clone(),
        }
    }
}

/// Which parameters were estimated (the others were held at nominal values).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Estimated {
    /// Bias x, y, z.
    pub bias: [bool; 3],
    /// Scale factors x, y, z.
    pub scale: [bool; 3],
    /// ρ, φ, λ.
    pub misalignment: [bool; 3],
}

/// Residual statistics `‖h_k‖ − H_k`, in the file's unit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Residuals {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// Largest absolute value.
    pub max_abs: f64,
    /// Samples counted.
    pub samples: usize,
}

/// The reference magnitude the calibration was made against.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Mean magnitude `√(mean H_k²)`, in the file's unit.
    pub magnitude: f64,
    /// Where it came from: `constant`, `per-sample`, `igrf`, `gravity`.
    pub source: String,
    /// The shared uncertainty of the reference (see `sigma_kind`).
    pub sigma: f64,
    /// `none`, `relative` (fraction of H) or `absolute` (file unit).
    pub sigma_kind: String,
    /// Inclination used for the planar model / mirror choice, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inclination_deg: Option<f64>,
}

/// One sensor's calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorCalibration {
    /// `full`, `scale`, `bias` or `planar`.
    pub model: String,
    /// Unit of bias, residuals and reference: `nT`, `uT`, `mG`, `G`, `m/s2`, `g`.
    pub unit: String,
    /// Bias `o`.
    pub bias: [f64; 3],
    /// Its σ.
    pub bias_std: [f64; 3],
    /// Scale factors `(a, b, c)`.
    pub scale: [f64; 3],
    /// Their σ.
    pub scale_std: [f64; 3],
    /// Non-orthogonality angles `(ρ, φ, λ)`, rad.
    pub misalignment_rad: [f64; 3],
    /// Their σ, rad.
    pub misalignment_std_rad: [f64; 3],
    /// What was estimated.
    pub estimated: Estimated,
    /// 9×9 covariance (bias xyz, scale xyz, ρφλ), rows.
    pub covariance: Vec<Vec<f64>>,
    /// Residual of the raw data.
    pub residual_before: Residuals,
    /// Residual after calibration.
    pub residual_after: Residuals,
    /// The reference used.
    pub reference: Reference,
    /// Samples used.
    pub samples: usize,
    /// Samples flagged as outliers (beyond 3 robust σ).
    #[serde(default)]
    pub outliers: usize,
    /// Variance factor applied to the covariance.
    #[serde(default = "one")]
    pub variance_factor: f64,
    /// Why parameters were held: `none`, `not-in-model`, `not-supported`.
    #[serde(default = "held_none")]
    pub held_because: String,
    /// Parameter combinations the data could not determine.
    #[serde(default)]
    pub unobservable: Vec<String>,
}

fn one() -> f64 {
    1.0
}
fn held_none() -> String {
    "none".to_string()
}

/// The units a calibration file may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unit {
    /// nanotesla.
    NanoTesla,
    /// microtesla.
    MicroTesla,
    /// milligauss (100 nT).
    MilliGauss,
    /// gauss (10⁵ nT).
    Gauss,
    /// m/s².
    MetrePerSecond2,
    /// standard gravity g₀ = 9.80665 m/s².
    StandardGravity,
}

impl Unit {
    /// Parses `nT`, `uT` (or `µT`), `mG`, `G`, `m/s2` (or `m/s^2`, `mps2`), `g`.
    pub fn from_name(name: &str) -> Option<Unit> {
        Some(match name {
            "nT" => Unit::NanoTesla,
            "uT" | "µT" => Unit::MicroTesla,
            "mG" => Unit::MilliGauss,
            "G" => Unit::Gauss,
            "m/s2" | "m/s^2" | "mps2" => Unit::MetrePerSecond2,
            "g" => Unit::StandardGravity,
            _ => return None,
        })
    }

    /// The name written to files.
    pub const fn name(self) -> &'static str {
        match self {
            Unit::NanoTesla => "nT",
            Unit::MicroTesla => "uT",
            Unit::MilliGauss => "mG",
            Unit::Gauss => "G",
            Unit::MetrePerSecond2 => "m/s2",
            Unit::StandardGravity => "g",
        }
    }

    /// One of this unit in nT (magnetic) or m/s² (acceleration).
    pub const fn to_base(self) -> f64 {
        match self {
            Unit::NanoTesla => 1.0,
            Unit::MicroTesla => 1e3,
            Unit::MilliGauss => 100.0,
            Unit::Gauss => 1e5,
            Unit::MetrePerSecond2 => 1.0,
            Unit::StandardGravity => adsim_core::geomag::STANDARD_GRAVITY_MPS2,
        }
    }

    /// True for nT, uT, mG, G.
    pub const fn is_magnetic(self) -> bool {
        matches!(
            self,
            Unit::NanoTesla | Unit::MicroTesla | Unit::MilliGauss | Unit::Gauss
        )
    }
}

impl fmt::Display for Unit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What went wrong with a calibration file.
#[derive(Debug)]
#[non_exhaustive]
pub enum CalFileError {
    /// Reading or writing failed.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not valid JSON or a field has the wrong type or is missing (serde's message names it).
    Parse {
        /// The file.
        path: PathBuf,
        /// The cause (with line and column).
        source: serde_json::Error,
    },
    /// A version this code does not read.
    Version {
        /// The file.
        path: PathBuf,
        /// The version found.
        found: u32,
    },
    /// A field has an invalid value.
    Invalid {
        /// The file (empty when validating in memory).
        path: PathBuf,
        /// The field, e.g. `magnetometer.covariance`.
        field: String,
        /// Why.
        reason: String,
    },
}

impl fmt::Display for CalFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalFileError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            CalFileError::Parse { path, source } => write!(
                f,
                "{}: not a valid calibration file: {source}",
                path.display()
            ),
            CalFileError::Version { path, found } => {
                write!(
                    f,
                    "{}: calibration file version {found} is not supported (this adsim reads version {VERSION})",
                    path.display()
                )
            }
            CalFileError::Invalid {
                path,
                field,
                reason,
            } => write!(f, "{}: field `{field}`: {reason}", path.display()),
        }
    }
}

impl std::error::Error for CalFileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            CalFileError::Io { source, .. } => Some(source),
            CalFileError::Parse { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl CalFile {
    /// An empty version-1 file.
    pub fn new() -> CalFile {
        CalFile {
            version: VERSION,
            magnetometer: None,
            accelerometer: None,
            self_check: None,
            magnetometer_accelerometer_covariance: None,
        }
    }

    /// [`CalFile::magnetometer_accelerometer_covariance`] with bias rows in nT and bias columns
    /// in m/s² (zero when absent or when a sensor is missing).
    pub fn cross_covariance_nt_mps2(&self) -> [[f64; 9]; 9] {
        let mut c = [[0.0; 9]; 9];
        let (Some(rows), Some(m), Some(a)) = (
            &self.magnetometer_accelerometer_covariance,
            &self.magnetometer,
            &self.accelerometer,
        ) else {
            return c;
        };
        let fm = m.unit().map_or(1.0, Unit::to_base);
        let fa = a.unit().map_or(1.0, Unit::to_base);
        for (i, row) in rows.iter().take(9).enumerate() {
            for (j, v) in row.iter().take(9).enumerate() {
                let k = if i < 3 { fm } else { 1.0 } * if j < 3 { fa } else { 1.0 };
                c[i][j] = v * k;
            }
        }
        c
    }

    /// Reads and validates `path`.
    pub fn load(path: &Path) -> Result<CalFile, CalFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        CalFile::from_json(&text, path)
    }

    /// Parses and validates JSON text; `path` is only used in error messages.
    pub fn from_json(text: &str, path: &Path) -> Result<CalFile, CalFileError> {
        #[derive(Deserialize)]
        struct VersionOnly {
            version: u32,
        }
        let v: VersionOnly = serde_json::from_str(text).map_err(|source| CalFileError::Parse {
            path: path.to_path_buf(),
            source,
        })?;
        if v.version != VERSION {
            return Err(CalFileError::Version {
                path: path.to_path_buf(),
                found: v.version,
            });
        }
        let file: CalFile = serde_json::from_str(text).map_err(|source| CalFileError::Parse {
            path: path.to_path_buf(),
            source,
        })?;
        file.validate_at(path)?;
        Ok(file)
    }

    /// [`CalFile::validate`], its errors naming `path`.
    fn validate_at(&self, path: &Path) -> Result<(), CalFileError> {
        self.validate().map_err(|e| match e {
            CalFileError::Invalid { field, reason, .. } => CalFileError::Invalid {
                path: path.to_path_buf(),
                field,
                reason,
            },
            other => other,
        })
    }

    /// Writes `path` (pretty JSON, trailing newline).
    pub fn save(&self, path: &Path) -> Result<(), CalFileError> {
        self.validate_at(path)?;
        let text = self.to_json();
        std::fs::write(path, text).map_err(|source| CalFileError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Pretty JSON with a trailing newline.
    pub fn to_json(&self) -> String {
        // Serialising plain data with string keys cannot fail.
        let mut s = serde_json::to_string_pretty(self).unwrap_or_default();
        s.push('\n');
        s
    }

    /// Checks every field's value (not only its type).
    pub fn validate(&self) -> Result<(), CalFileError> {
        if self.version != VERSION {
            return Err(CalFileError::Version {
                path: PathBuf::new(),
                found: self.version,
            });
        }
        for (name, sensor, magnetic) in [
            ("magnetometer", &self.magnetometer, true),
            ("accelerometer", &self.accelerometer, false),
        ] {
            if let Some(s) = sensor {
                s.validate(name, magnetic)?;
            }
        }
        if let Some(c) = &self.magnetometer_accelerometer_covariance {
            let field = "magnetometer_accelerometer_covariance".to_string();
            if c.len() != 9 || c.iter().any(|r| r.len() != 9) {
                return Err(invalid(field, "must be a 9×9 array of rows"));
            }
            if c.iter().flatten().any(|x| !x.is_finite()) {
                return Err(invalid(field, "has a non-finite entry"));
            }
            if self.magnetometer.is_none() || self.accelerometer.is_none() {
                return Err(invalid(
                    field,
                    "needs both the magnetometer and the accelerometer calibration",
                ));
            }
        }
        Ok(())
    }
}

impl Default for CalFile {
    fn default() -> Self {
        CalFile::new()
    }
}

fn invalid(field: String, reason: impl Into<String>) -> CalFileError {
    CalFileError::Invalid {
        path: PathBuf::new(),
        field,
        reason: reason.into(),
    }
}

impl SensorCalibration {
    fn validate(&self, sensor: &str, magnetic: bool) -> Result<(), CalFileError> {
        let f = |name: &str| format!("{sensor}.{name}");
        if Model::from_name(&self.model).is_none() {
            return Err(invalid(
                f("model"),
                format!("`{}` is not one of full, scale, bias, planar", self.model),
            ));
        }
        let unit = Unit::from_name(&self.unit)
            .ok_or_else(|| invalid(f("unit"), format!("unknown unit `{}`", self.unit)))?;
        if unit.is_magnetic() != magnetic {
            return Err(invalid(
                f("unit"),
                format!("`{}` is not a unit of the {sensor}", self.unit),
            ));
        }
        for (name, v) in [
            ("bias", &self.bias),
            ("bias_std", &self.bias_std),
            ("scale", &self.scale),
            ("scale_std", &self.scale_std),
            ("misalignment_rad", &self.misalignment_rad),
            ("misalignment_std_rad", &self.misalignment_std_rad),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(invalid(
                    format!("{sensor}.{name}[{i}]"),
                    "not a finite number",
                ));
            }
        }
        if let Some(i) = self.scale.iter().position(|s| *s <= 0.0) {
            return Err(invalid(
                format!("{sensor}.scale[{i}]"),
                "scale factors must be positive",
            ));
        }
        if let Some(i) = self
            .misalignment_rad
            .iter()
            .position(|a| a.abs() >= std::f64::consts::FRAC_PI_2)
        {
            return Err(invalid(
                format!("{sensor}.misalignment_rad[{i}]"),
                "angles must be within ±π/2",
            ));
        }
        if self.covariance.len() != 9 || self.covariance.iter().any(|r| r.len() != 9) {
            return Err(invalid(f("covariance"), "must be a 9×9 array of rows"));
        }
        if self.covariance.iter().flatten().any(|x| !x.is_finite()) {
            return Err(invalid(f("covariance"), "has a non-finite entry"));
        }
        Ok(())
    }

    /// The model.
    pub fn model(&self) -> Option<Model> {
        Model::from_name(&self.model)
    }

    /// The unit.
    pub fn unit(&self) -> Option<Unit> {
        Unit::from_name(&self.unit)
    }

    /// The parameters in the file's own unit.
    pub fn params(&self) -> CalibrationParams {
        CalibrationParams {
            bias: Vector3::from(self.bias),
            scale: Vector3::from(self.scale),
            misalignment_rad: Vector3::from(self.misalignment_rad),
        }
    }

    /// The parameters with the bias converted to nT (magnetometer) or m/s² (accelerometer),
    /// the units of adsim's data streams. An unknown unit is taken as nT/m/s² (validated files
    /// cannot have one).
    pub fn params_nt_or_mps2(&self) -> CalibrationParams {
        let k = self.unit().map_or(1.0, Unit::to_base);
        let mut p = self.params();
        p.bias *= k;
        p
    }

    /// The 9×9 covariance in the file's unit.
    pub fn covariance_matrix(&self) -> [[f64; 9]; 9] {
        let mut out = [[0.0; 9]; 9];
        for (i, row) in self.covariance.iter().take(9).enumerate() {
            for (j, v) in row.iter().take(9).enumerate() {
                out[i][j] = *v;
            }
        }
        out
    }

    /// The covariance with bias rows and columns in nT or m/s².
    pub fn covariance_nt_or_mps2(&self) -> [[f64; 9]; 9] {
        let k = self.unit().map_or(1.0, Unit::to_base);
        let mut c = self.covariance_matrix();
        for (i, row) in c.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v *= if i < 3 { k } else { 1.0 } * if j < 3 { k } else { 1.0 };
            }
        }
        c
    }

    /// From a solver result whose data were in `unit`, against `reference`.
    pub fn from_calibration(
        cal: &Calibration,
        unit: Unit,
        reference: Reference,
    ) -> SensorCalibration {
        let p = cal.params.to_array();
        let e = cal.estimated;
        let three = |a: &[f64], o: usize| [a[o], a[o + 1], a[o + 2]];
        let res = |r: &ResidualStats| Residuals {
            mean: r.mean,
            std: r.std,
            max_abs: r.max_abs,
            samples: r.samples,
        };
        SensorCalibration {
            model: cal.model.name().to_string(),
            unit: unit.name().to_string(),
            bias: three(&p, 0),
            bias_std: three(&cal.std, 0),
            scale: three(&p, 3),
            scale_std: three(&cal.std, 3),
            misalignment_rad: three(&p, 6),
            misalignment_std_rad: three(&cal.std, 6),
            estimated: Estimated {
                bias: [e[0], e[1], e[2]],
                scale: [e[3], e[4], e[5]],
                misalignment: [e[6], e[7], e[8]],
            },
            covariance: cal.covariance_rows().iter().map(|r| r.to_vec()).collect(),
            residual_before: res(&cal.residual_before),
            residual_after: res(&cal.residual_after),
            reference,
            samples: cal.samples,
            outliers: cal.outliers,
            variance_factor: cal.variance_factor,
            held_because: match cal.held_because {
                HeldReason::None => "none",
                HeldReason::NotInModel => "not-in-model",
                HeldReason::NotSupported => "not-supported",
            }
            .to_string(),
            unobservable: cal
                .observability
                .unobservable()
                .map(|c| c.to_string())
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn sample() -> SensorCalibration {
        let mut cov = vec![vec![0.0; 9]; 9];
        for (i, row) in cov.iter_mut().enumerate() {
            row[i] = 1e-3 / (i + 1) as f64;
        }
        cov[0][3] = 1.234_567_890_123_456_7e-7;
        cov[3][0] = cov[0][3];
        SensorCalibration {
            model: "scale".into(),
            unit: "mG".into(),
            bias: [-25.93094, 2.61724, -33.46204],
            bias_std: [0.00041, 0.00059, 0.00044],
            scale: [1.00047, 0.99929, 1.0],
            scale_std: [1e-5, 1e-5, 1e-5],
            misalignment_rad: [0.0, 0.0, 0.0],
            misalignment_std_rad: [0.02, 0.02, 0.02],
            estimated: Estimated {
                bias: [true; 3],
                scale: [true; 3],
                misalignment: [false; 3],
            },
            covariance: cov,
            residual_before: Residuals {
                mean: 1.0 / 3.0,
                std: 2.5,
                max_abs: 9.75,
                samples: 1000,
            },
            residual_after: Residuals {
                mean: 1e-17,
                std: 0.1,
                max_abs: 0.5,
                samples: 1000,
            },
            reference: Reference {
                magnitude: 230.4,
                source: "constant".into(),
                sigma: 0.01,
                sigma_kind: "relative".into(),
                inclination_deg: Some(-35.0),
            },
            samples: 1000,
            outliers: 3,
            variance_factor: 1.0,
            held_because: "not-supported".into(),
            unobservable: vec!["bias x ↔ λ".into()],
        }
    }

    #[test]
    fn save_and_load_round_trip_exactly() {
        let dir = std::env::temp_dir().join(format!("adsim-calfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cal.json");
        let file = CalFile {
            version: 1,
            magnetometer: Some(sample()),
            accelerometer: None,
            self_check: None,
            magnetometer_accelerometer_covariance: None,
        };
        file.save(&path).unwrap();
        let back = CalFile::load(&path).unwrap();
        assert_eq!(back, file);
        assert_eq!(back.to_json(), file.to_json());
        let p = back.magnetometer.unwrap().params_nt_or_mps2();
        assert_eq!(p.bias.x, -25.93094 * 100.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The cross-covariance is written, read back exactly, converted with each sensor's unit,
    /// and refused when malformed or without both sensors.
    #[test]
    fn the_cross_covariance_round_trips_and_is_validated() {
        let mut accel = sample();
        accel.unit = "m/s2".into();
        let mut rows = vec![vec![0.0; 9]; 9];
        rows[7][0] = 0.125;
        rows[0][1] = 2.5;
        let file = CalFile {
            version: 1,
            magnetometer: Some(sample()),
            accelerometer: Some(accel),
            self_check: None,
            magnetometer_accelerometer_covariance: Some(rows.clone()),
        };
        let back = CalFile::from_json(&file.to_json(), Path::new("c.json")).unwrap();
        assert_eq!(back, file);
        let c = back.cross_covariance_nt_mps2();
        assert_eq!(c[7][0], 0.125);
        // sample() is in mG: bias rows ×100 to nT.
        assert_eq!(c[0][1], 250.0);
        let mut bad = file.clone();
        bad.magnetometer_accelerometer_covariance.as_mut().unwrap()[3].pop();
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("magnetometer_accelerometer_covariance"), "{e}");
        let mut lone = file.clone();
        lone.accelerometer = None;
        assert!(lone.validate().is_err());
        let mut nan = file;
        nan.magnetometer_accelerometer_covariance.as_mut().unwrap()[0][0] = f64::NAN;
        assert!(nan.validate().is_err());
    }

    #[test]
    fn errors_name_the_file_and_the_field() {
        let path = Path::new("some/cal.json");
        let file = CalFile {
            version: 1,
            magnetometer: Some(sample()),
            accelerometer: None,
            self_check: None,
            magnetometer_accelerometer_covariance: None,
        };
        let json = file.to_json();
        let v2 = json.replacen("\"version\": 1", "\"version\": 2", 1);
        let e = CalFile::from_json(&v2, path).unwrap_err().to_string();
        assert!(
            e.contains("some/cal.json") && e.contains("version 2"),
            "{e}"
        );
        let missing = json.replacen("\"bias_std\"", "\"bias_sd\"", 1);
        let e = CalFile::from_json(&missing, path).unwrap_err().to_string();
        assert!(e.contains("some/cal.json") && e.contains("bias_std"), "{e}");
        let mut bad = file.clone();
        bad.magnetometer.as_mut().unwrap().covariance.pop();
        let e = CalFile::from_json(&bad.to_json(), path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("magnetometer.covariance"), "{e}");
        let mut bad = file.clone();
        bad.magnetometer.as_mut().unwrap().unit = "m/s2".into();
        let e = CalFile::from_json(&bad.to_json(), path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("magnetometer.unit"), "{e}");
        let mut bad = file;
        bad.magnetometer.as_mut().unwrap().scale[1] = -1.0;
        let e = CalFile::from_json(&bad.to_json(), path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("magnetometer.scale[1]"), "{e}");
        assert!(
            CalFile::from_json("{", path)
                .unwrap_err()
                .to_string()
                .contains("some/cal.json")
        );
    }

    #[test]
    fn units_convert() {
        assert_eq!(Unit::from_name("mG").unwrap().to_base(), 100.0);
        assert_eq!(Unit::from_name("G").unwrap().to_base(), 1e5);
        assert_eq!(Unit::from_name("uT").unwrap().to_base(), 1e3);
        assert_eq!(Unit::from_name("g").unwrap().to_base(), 9.80665);
        assert!(Unit::from_name("gauss").is_none());
    }
}

//! Constant errors of the vector observations, carried as Schmidt "consider" states.
//!
//! A calibration leaves an error in its parameters that is the same in every sample: the
//! corrected vector is `h + G h + d` to first order (`G` from the scale and non-orthogonality
//! errors, `d` from the bias's), so its unit vector `u` is off by `(I − uuᵀ)(G u + d/|h|)`.
//! That does not average out over updates; a filter that takes each update's σ as white
//! noise shrinks its covariance far below it. The filter neither estimates these errors
//! (they are not observable from the vectors themselves) nor ignores them: it carries their
//! covariance `P_cc` (constant) and their cross-covariance with its state `P_xc`, and every
//! update's innovation covariance and gain take them in (Schmidt–Kalman; Markley & Crassidis
//! §6.4, "consider" parameters; Bierman 1977). The reference field's direction error (the
//! field model's at the site) is a constant in NED, carried the same way.
//!
//! Per sensor the consider vector is `ψ = (d/|h|, G₁₁, G₁₂, …, G₃₃)` (12 values, body frame,
//! `G` row by row); the innovation's sensitivity to it for a measured unit vector `u` along the
//! direction `e` is `eᵀ ∂u/∂ψ = (e, e₁u, e₂u, e₃u)`.

use super::FilterError;
use crate::math::{Matrix3, SMatrix, Vector3};

/// 12×12 covariance of one sensor's constant error `ψ` (see the module documentation).
pub type Matrix12 = SMatrix<f64, 12, 12>;
/// One sensor's consider vector, or a sensitivity to it.
pub(super) type Vector12 = SMatrix<f64, 12, 1>;

/// The constant errors a filter carries (all zero: none, and no cost).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstantErrors {
    /// Covariance of the accelerometer's `ψ` (body frame; rad² for `d/|h|`, the `G` entries
    /// dimensionless).
    pub accel: Matrix12,
    /// Covariance of the magnetometer's `ψ`.
    pub mag: Matrix12,
    /// Covariance (rad², NED) of the reference field's unit-vector error. Used only with a
    /// reference field.
    pub mag_reference: Matrix3<f64>,
    /// Cross-covariance of the magnetometer's `ψ` (rows) with the accelerometer's (columns):
    /// two calibrations that share a measurement (a level road's dot product m·f ties the
    /// magnetometer's z-axis tilt to the accelerometer's horizontal bias). Zero: independent.
    pub mag_accel: Matrix12,
}

impl Default for ConstantErrors {
    fn default() -> Self {
        Self {
            accel: Matrix12::zeros(),
            mag: Matrix12::zeros(),
            mag_reference: Matrix3::zeros(),
            mag_accel: Matrix12::zeros(),
        }
    }
}

impl ConstantErrors {
    /// Whether every covariance is zero.
    pub fn is_zero(&self) -> bool {
        self.accel.iter().all(|&x| x == 0.0)
            && self.mag.iter().all(|&x| x == 0.0)
            && self.mag_reference.iter().all(|&x| x == 0.0)
            && self.mag_accel.iter().all(|&x| x == 0.0)
    }

    /// Finite, symmetric and positive semi-definite (to rounding), each of them.
    pub fn validate(&self) -> Result<(), FilterError> {
        let ok12 = |m: &Matrix12| {
            let v: SMatrix<f64, 12, 12> = *m;
            is_covariance(&v)
        };
        if !ok12(&self.accel) {
            return Err(FilterError::InvalidConfig {
                field: "constant_errors.accel",
            });
        }
        if !ok12(&self.mag) {
            return Err(FilterError::InvalidConfig {
                field: "constant_errors.mag",
            });
        }
        if !is_covariance(&self.mag_reference) {
            return Err(FilterError::InvalidConfig {
                field: "constant_errors.mag_reference",
            });
        }
        if self.mag_accel.iter().any(|&x| x != 0.0) {
            // the two sensors' joint covariance must be one
            let mut joint = SMatrix::<f64, 24, 24>::zeros();
            joint.fixed_view_mut::<12, 12>(0, 0).copy_from(&self.accel);
            joint.fixed_view_mut::<12, 12>(12, 12).copy_from(&self.mag);
            joint
                .fixed_view_mut::<12, 12>(12, 0)
                .copy_from(&self.mag_accel);
            joint
                .fixed_view_mut::<12, 12>(0, 12)
                .copy_from(&self.mag_accel.transpose());
            if !is_covariance(&joint) {
                return Err(FilterError::InvalidConfig {
                    field: "constant_errors.mag_accel",
                });
            }
        }
        Ok(())
    }

    /// The covariance (rad², body) of the error of the unit vector `u` that a sensor's `ψ`
    /// with covariance `p` makes: `A P Aᵀ` with `A = ∂u/∂ψ` before the projection.
    pub fn unit_vector_covariance(p: &Matrix12, u: &Vector3<f64>) -> Matrix3<f64> {
        let mut a = SMatrix::<f64, 3, 12>::zeros();
        for r in 0..3 {
            a[(r, r)] = 1.0;
            for k in 0..3 {
                a[(r, 3 + 3 * r + k)] = u[k];
            }
        }
        a * p * a.transpose()
    }
}

/// The sensitivity `(e, e₁u, e₂u, e₃u)` of `eᵀ δu` to `ψ`.
pub(super) fn sensitivity(e: &Vector3<f64>, u: &Vector3<f64>) -> Vector12 {
    let mut s = Vector12::zeros();
    for r in 0..3 {
        s[r] = e[r];
        for k in 0..3 {
            s[3 + 3 * r + k] = e[r] * u[k];
        }
    }
    s
}

/// Finite, symmetric to rounding, and positive semi-definite (a Cholesky factor of the
/// symmetric part plus a rounding-size ridge exists).
fn is_covariance<const N: usize>(m: &SMatrix<f64, N, N>) -> bool {
    if !m.iter().all(|x| x.is_finite()) {
        return false;
    }
    let scale = m.iter().fold(0.0_f64, |a, &x| a.max(x.abs()));
    if scale == 0.0 {
        return true;
    }
    if (m - m.transpose()).abs().max() > 1e-9 * scale {
        return false;
    }
    let mut s = (m + m.transpose()) * 0.5;
    for i in 0..N {
        s[(i, i)] += 1e-12 * scale;
    }
    s.cholesky().is_some()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn validation_refuses_what_is_not_a_covariance() {
        assert!(ConstantErrors::default().validate().is_ok());
        let mut c = ConstantErrors::default();
        c.mag[(0, 0)] = -1e-6;
        assert!(c.validate().is_err());
        let mut c = ConstantErrors::default();
        c.accel[(0, 1)] = 1e-6;
        assert!(c.validate().is_err(), "asymmetric");
        let mut c = ConstantErrors::default();
        c.mag_reference[(2, 2)] = f64::NAN;
        assert!(c.validate().is_err());
        let c = ConstantErrors {
            mag_reference: Matrix3::identity() * 1e-4,
            mag: Matrix12::identity() * 1e-6,
            ..ConstantErrors::default()
        };
        assert!(c.validate().is_ok());
        // a cross-covariance must leave the joint covariance one: |ρ| ≤ 1
        let mut c = ConstantErrors {
            accel: Matrix12::identity() * 1e-6,
            mag: Matrix12::identity() * 1e-6,
            ..ConstantErrors::default()
        };
        c.mag_accel[(0, 0)] = 0.9e-6;
        assert!(c.validate().is_ok());
        c.mag_accel[(0, 0)] = 1.1e-6;
        assert!(c.validate().is_err());
        c.mag_accel[(0, 0)] = f64::NAN;
        assert!(c.validate().is_err());
    }

    #[test]
    fn the_sensitivity_is_the_derivative_of_the_unit_vector_error() {
        let u = Vector3::new(0.3, -0.4, 0.5).normalize();
        let e = Vector3::new(0.6, 0.8, 0.0);
        let mut psi = Vector12::zeros();
        for (i, x) in psi.iter_mut().enumerate() {
            *x = 1e-3 * (i as f64 - 5.5);
        }
        let d = Vector3::new(psi[0], psi[1], psi[2]);
        let g = Matrix3::from_row_slice(&psi.as_slice()[3..12]);
        let du = g * u + d;
        assert!((sensitivity(&e, &u).dot(&psi) - e.dot(&du)).abs() < 1e-15);
    }
}

//! The closed-form step (docs/calibration.md §1.4): from the quadric to the nine physical
//! parameters, through `P = L·Lᵀ = (k/H²)·M⁻¹` and the lower Cholesky factor `L = S·T`.

use nalgebra::{Cholesky, Matrix3, Vector3};

use super::CalibError;
use super::ellipsoid::Quadric;
use super::model::CalibrationParams;
use crate::float;

/// Extracts bias, scale factors and angles from a fitted quadric, for reference magnitude
/// `reference` (data unit, > 0). Errors if the quadric is not an ellipsoid.
pub fn extract(quadric: &Quadric, reference: f64) -> Result<CalibrationParams, CalibError> {
    let [a, b, c, d, e, f, g, h, i, j] = quadric.coefficients;
    #[rustfmt::skip]
    let mut m = Matrix3::new(
        a, d / 2.0, e / 2.0,
        d / 2.0, b, f / 2.0,
        e / 2.0, f / 2.0, c,
    );
    let mut lin = Vector3::new(g, h, i);
    let mut jj = j;
    if m.iter().chain(lin.iter()).any(|v| !v.is_finite()) || !jj.is_finite() {
        return Err(CalibError::NotAnEllipsoid);
    }
    // A negative-definite M is the same surface with all signs flipped.
    if m.determinant() < 0.0 && m.trace() < 0.0 {
        m = -m;
        lin = -lin;
        jj = -jj;
    }
    let m_chol = Cholesky::new(m).ok_or(CalibError::NotAnEllipsoid)?;
    let centre = m_chol.solve(&(-0.5 * lin));
    let k = (centre.transpose() * m * centre)[(0, 0)] - jj;
    if !(k > 0.0) || !k.is_finite() {
        return Err(CalibError::NotAnEllipsoid);
    }
    // In y = (m − centre)/r: y − o_y = L·h/r with |h| = H, so L·Lᵀ = r²·(k/H²)·M⁻¹.
    let r = quadric.radius;
    if !(reference > 0.0) || !reference.is_finite() {
        return Err(CalibError::InvalidReference { index: 0 });
    }
    let p = m_chol.inverse() * (k / (reference * reference));
    let p = 0.5 * (p + p.transpose());
    let l = Cholesky::new(p).ok_or(CalibError::NotAnEllipsoid)?.l() * r;
    let bias = Vector3::new(
        quadric.centre[0] + r * centre.x,
        quadric.centre[1] + r * centre.y,
        quadric.centre[2] + r * centre.z,
    );
    Ok(params_from_forward_matrix(&l, bias))
}

/// The parameters of a lower-triangular forward matrix `L = S·T` with positive diagonal.
pub fn params_from_forward_matrix(l: &Matrix3<f64>, bias: Vector3<f64>) -> CalibrationParams {
    let sa = l[(0, 0)];
    let sb = float::hypot(l[(1, 0)], l[(1, 1)]);
    let sc = float::sqrt(l[(2, 0)] * l[(2, 0)] + l[(2, 1)] * l[(2, 1)] + l[(2, 2)] * l[(2, 2)]);
    let rho = float::atan2(l[(1, 0)], l[(1, 1)]);
    let lambda = float::asin((l[(2, 0)] / sc).clamp(-1.0, 1.0));
    let phi = float::atan2(l[(2, 1)], l[(2, 2)]);
    CalibrationParams {
        bias,
        scale: Vector3::new(sa, sb, sc),
        misalignment_rad: Vector3::new(rho, phi, lambda),
    }
}

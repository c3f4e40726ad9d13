//! A calibrated vector's covariance: the calibration's 9×9 parameter covariance and the
//! sensor's noise carried through the correction `h = T⁻¹S⁻¹(m − o)` to first order.

use nalgebra::{Matrix3, SMatrix, Vector3};

use super::CalibrationParams;

/// The corrected vector `h` of a measurement `m` and its covariance: the parameter covariance
/// `cov` (order bias xyz, scale xyz, ρ φ λ; in the units of `params`) through the Jacobian
/// `∂h/∂p` (central differences of [`CalibrationParams::correct`]), plus white noise
/// `noise_sigma` per axis of `m` through `∂h/∂m = −∂h/∂o` (the inverse of the linear part).
pub fn correct_with_covariance(
    params: &CalibrationParams,
    cov: &SMatrix<f64, 9, 9>,
    measured: &Vector3<f64>,
    noise_sigma: f64,
) -> (Vector3<f64>, Matrix3<f64>) {
    let h = params.correct(measured);
    let p0 = params.to_array();
    let magnitude = measured.norm().max(1.0);
    let mut jac = SMatrix::<f64, 3, 9>::zeros();
    for j in 0..9 {
        let step = if j < 3 {
            1e-6 * magnitude
        } else {
            1e-7 * p0[j].abs().max(1.0)
        };
        let mut plus = p0;
        let mut minus = p0;
        plus[j] += step;
        minus[j] -= step;
        let d = (CalibrationParams::from_array(plus).correct(measured)
            - CalibrationParams::from_array(minus).correct(measured))
            / (2.0 * step);
        jac.set_column(j, &d);
    }
    // ∂h/∂m = −∂h/∂bias (h depends on m − o only).
    let dh_dm = -jac.fixed_view::<3, 3>(0, 0).into_owned();
    let c = jac * cov * jac.transpose() + dh_dm * dh_dm.transpose() * (noise_sigma * noise_sigma);
    (h, (c + c.transpose()) * 0.5)
}

//! A calibrated vector's covariance: the calibration's 9×9 parameter covariance and the
//! sensor's noise carried through the correction `h = T⁻¹S⁻¹(m − o)` to first order.

use nalgebra::{Matrix3, SMatrix, Vector3};

use super::CalibrationParams;
use super::model::Shape;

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

/// [`correct_with_covariance`] prepared for one calibration, for a stream of measurements:
/// the same numbers, bit for bit, at a fraction of the cost.
///
/// The central differences perturb one parameter at a time. A bias step leaves the shape
/// (`L = S·T` and its trigonometry) as it is, and the scale and angle steps do not depend on
/// the measurement, so the shapes of all eighteen perturbed parameter sets are made once here
/// instead of for every measurement (each needs three `sin_cos`: they were most of the cost).
/// Every measurement then takes the same operations on the same values as
/// [`correct_with_covariance`] does, in the same order, so the results are identical.
#[derive(Clone, Copy, Debug)]
pub struct CovariancePropagation {
    params: CalibrationParams,
    cov: SMatrix<f64, 9, 9>,
    shape: Shape,
    /// For the scale factors and angles (parameters 3..9): the step, and the shapes at the
    /// parameters plus and minus it.
    shifted: [(f64, Shape, Shape); 6],
}

impl CovariancePropagation {
    /// Prepares `params` with their 9×9 covariance `cov` (order and units as
    /// [`correct_with_covariance`]).
    pub fn new(params: &CalibrationParams, cov: &SMatrix<f64, 9, 9>) -> Self {
        let p0 = params.to_array();
        let shifted = core::array::from_fn(|k| {
            let j = k + 3;
            let step = 1e-7 * p0[j].abs().max(1.0);
            let mut plus = p0;
            let mut minus = p0;
            plus[j] += step;
            minus[j] -= step;
            (
                step,
                Shape::new(&CalibrationParams::from_array(plus)),
                Shape::new(&CalibrationParams::from_array(minus)),
            )
        });
        CovariancePropagation {
            params: *params,
            cov: *cov,
            shape: Shape::new(params),
            shifted,
        }
    }

    /// The calibration it was prepared with.
    pub fn params(&self) -> &CalibrationParams {
        &self.params
    }

    /// The corrected vector and its covariance: [`correct_with_covariance`] with this
    /// calibration.
    pub fn correct(
        &self,
        measured: &Vector3<f64>,
        noise_sigma: f64,
    ) -> (Vector3<f64>, Matrix3<f64>) {
        let (h, c, _) = self.correct_with_covariance_and_jacobian(measured, noise_sigma);
        (h, c)
    }

    /// [`CovariancePropagation::correct`] that also hands back the Jacobian `∂h/∂p` it carried
    /// the covariance through (what [`CovariancePropagation::correct_with_jacobian`] gives),
    /// for a caller that needs both (a covariance shared with another sensor's calibration):
    /// the correction's eighteen solves are made once.
    #[inline]
    pub fn correct_with_covariance_and_jacobian(
        &self,
        measured: &Vector3<f64>,
        noise_sigma: f64,
    ) -> (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 3, 9>) {
        let (h, jac) = self.correct_with_jacobian(measured);
        let dh_dm = -jac.fixed_view::<3, 3>(0, 0).into_owned();
        let c = jac * self.cov * jac.transpose()
            + dh_dm * dh_dm.transpose() * (noise_sigma * noise_sigma);
        (h, (c + c.transpose()) * 0.5, jac)
    }

    /// The corrected vector and its Jacobian `∂h/∂p` (3×9, the parameters' order of
    /// [`correct_with_covariance`]): what [`CovariancePropagation::correct`] carries the
    /// covariance through, for a covariance shared with another sensor's calibration.
    pub fn correct_with_jacobian(
        &self,
        measured: &Vector3<f64>,
    ) -> (Vector3<f64>, SMatrix<f64, 3, 9>) {
        let solve = |shape: &Shape, bias: &Vector3<f64>| {
            let d = measured - bias;
            let h = shape.solve_lower([d.x, d.y, d.z]);
            Vector3::new(h[0], h[1], h[2])
        };
        let bias = self.params.bias;
        let h = solve(&self.shape, &bias);
        let magnitude = measured.norm().max(1.0);
        let mut jac = SMatrix::<f64, 3, 9>::zeros();
        for j in 0..3 {
            let step = 1e-6 * magnitude;
            let mut plus = bias;
            let mut minus = bias;
            plus[j] += step;
            minus[j] -= step;
            let d = (solve(&self.shape, &plus) - solve(&self.shape, &minus)) / (2.0 * step);
            jac.set_column(j, &d);
        }
        for (k, (step, plus, minus)) in self.shifted.iter().enumerate() {
            let d = (solve(plus, &bias) - solve(minus, &bias)) / (2.0 * step);
            jac.set_column(k + 3, &d);
        }
        (h, jac)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn bits(h: &Vector3<f64>, c: &Matrix3<f64>) -> [u64; 12] {
        let mut out = [0u64; 12];
        for (o, v) in out.iter_mut().zip(h.iter().chain(c.iter())) {
            *o = v.to_bits();
        }
        out
    }

    /// The prepared form gives the one-shot function's numbers to the bit, for calibrations
    /// of both sensors' sizes (nT and m/s²), angles from none to large, zero and huge
    /// measurements, and any noise σ.
    #[test]
    fn the_prepared_propagation_is_the_one_shot_function_bit_for_bit() {
        let mut rng = StdRng::seed_from_u64(14);
        for case in 0..400 {
            let unit = if case % 2 == 0 { 5e4 } else { 9.8 };
            let angle = [0.0, 1e-3, 0.05, 1.2][case % 4];
            let params = CalibrationParams {
                bias: Vector3::from_fn(|_, _| rng.random_range(-0.2..0.2) * unit),
                scale: Vector3::from_fn(|_, _| rng.random_range(0.9..1.1)),
                misalignment_rad: Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0) * angle),
            };
            let a = SMatrix::<f64, 9, 9>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let cov = a * a.transpose() * 1e-4;
            let prepared = CovariancePropagation::new(&params, &cov);
            assert_eq!(prepared.params(), &params);
            for k in 0..20 {
                let m = match k {
                    0 => Vector3::zeros(),
                    1 => Vector3::new(1e12, -3e11, 7.0),
                    _ => Vector3::from_fn(|_, _| rng.random_range(-1.5..1.5) * unit),
                };
                let noise = [0.0, 0.01, 30.0][k % 3];
                let (h0, c0) = correct_with_covariance(&params, &cov, &m, noise);
                let (h1, c1) = prepared.correct(&m, noise);
                assert_eq!(
                    bits(&h0, &c0),
                    bits(&h1, &c1),
                    "case {case}, measurement {k}"
                );
                // The covariance's Jacobian is the one `correct_with_jacobian` gives.
                let (h2, c2, j2) = prepared.correct_with_covariance_and_jacobian(&m, noise);
                let (h3, j3) = prepared.correct_with_jacobian(&m);
                assert_eq!(bits(&h0, &c0), bits(&h2, &c2), "case {case}, {k}");
                assert_eq!(h2.map(f64::to_bits), h3.map(f64::to_bits));
                assert_eq!(
                    j2.map(f64::to_bits),
                    j3.map(f64::to_bits),
                    "case {case}, {k}"
                );
            }
        }
    }
}

//! The rotation between the calibrated magnetometer and accelerometer frames, from multi-pose
//! static data: at one site `f·h` is the same in every pose (the dot-product invariant), so
//! `f_i · R m_i = d` determines the rotation `R = accel_from_mag` (3 small angles) and `d`.
//! Magnitudes cannot see this rotation, yet it biases QUEST directly (docs/calibration.md §1.1).

use nalgebra::{Cholesky, Matrix3, Matrix4, Rotation3, Vector3, Vector4};

use super::CalibError;
use crate::float;

/// The estimated alignment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    /// `R` with `v_accel_frame = R · v_mag_frame`.
    pub accel_from_mag: Matrix3<f64>,
    /// Its rotation vector, rad.
    pub rotation_vector_rad: Vector3<f64>,
    /// Covariance of the rotation error (small angles in the accelerometer frame), rad².
    pub covariance_rad2: Matrix3<f64>,
    /// The invariant `d = f·h` (unit of mag × unit of accel).
    pub dot: f64,
    /// Its σ.
    pub dot_std: f64,
    /// RMS of the residuals `f_i·R m_i − d`.
    pub residual_rms: f64,
    /// Poses used.
    pub poses: usize,
}

/// Estimates `accel_from_mag` from calibrated pose averages `mag[i]`, `accel[i]` (at least 5
/// poses in varied orientations). `sigma_dot`: σ of each `f_i·m_i` if known (otherwise the
/// residual scatter is used).
pub fn mag_to_accel_alignment(
    mag: &[[f64; 3]],
    accel: &[[f64; 3]],
    sigma_dot: Option<f64>,
) -> Result<Alignment, CalibError> {
    let n = mag.len();
    if accel.len() != n {
        return Err(CalibError::LengthMismatch {
            what: "accelerometer poses",
            got: accel.len(),
            expected: n,
        });
    }
    if n < 5 {
        return Err(CalibError::TooFewSamples { got: n, need: 5 });
    }
    for (i, (m, f)) in mag.iter().zip(accel).enumerate() {
        if !m.iter().chain(f.iter()).all(|v| v.is_finite()) {
            return Err(CalibError::NonFinite { index: i });
        }
    }
    if let Some(s) = sigma_dot
        && (!(s > 0.0) || !s.is_finite())
    {
        return Err(CalibError::InvalidOption {
            what: "sigma_dot must be finite and positive",
        });
    }
    let mut r = Rotation3::identity();
    let mut d = mag.iter().zip(accel).map(|(m, f)| dot(m, f)).sum::<f64>() / n as f64;
    let mut normal = Matrix4::zeros();
    let mut ss = 0.0;
    for _ in 0..10 {
        normal = Matrix4::zeros();
        let mut rhs = Vector4::zeros();
        ss = 0.0;
        for (m, f) in mag.iter().zip(accel) {
            let rm = r * Vector3::new(m[0], m[1], m[2]);
            let fv = Vector3::new(f[0], f[1], f[2]);
            let e = fv.dot(&rm) - d;
            let c = rm.cross(&fv);
            let j = Vector4::new(c.x, c.y, c.z, -1.0);
            normal += j * j.transpose();
            rhs -= j * e;
            ss += e * e;
        }
        let dscale = Vector4::new(
            1.0 / float::sqrt(normal[(0, 0)].max(f64::MIN_POSITIVE)),
            1.0 / float::sqrt(normal[(1, 1)].max(f64::MIN_POSITIVE)),
            1.0 / float::sqrt(normal[(2, 2)].max(f64::MIN_POSITIVE)),
            1.0 / float::sqrt(normal[(3, 3)]),
        );
        let eq = Matrix4::from_fn(|i, j| normal[(i, j)] * dscale[i] * dscale[j]);
        let chol = Cholesky::new(eq).ok_or(CalibError::Degenerate {
            what: "alignment: poses too similar (the cross products m×f do not span 3-D)",
        })?;
        let l = chol.l_dirty();
        if (0..4).any(|i| l[(i, i)] * l[(i, i)] < 1e-10) {
            return Err(CalibError::Degenerate {
                what: "alignment: poses too similar (the cross products m×f do not span 3-D)",
            });
        }
        let step = chol
            .solve(&rhs.component_mul(&dscale))
            .component_mul(&dscale);
        let delta = Vector3::new(step[0], step[1], step[2]);
        r = Rotation3::from_scaled_axis(delta) * r;
        d += step[3];
        if delta.norm() < 1e-12 && step[3].abs() <= 1e-12 * d.abs().max(1.0) {
            break;
        }
    }
    let dof = (n - 4) as f64;
    let s2 = match sigma_dot {
        Some(s) => s * s,
        None => ss / dof,
    };
    let inv = normal.try_inverse().ok_or(CalibError::Degenerate {
        what: "alignment: singular normal matrix",
    })? * s2;
    let cov = inv.fixed_view::<3, 3>(0, 0).into_owned();
    Ok(Alignment {
        accel_from_mag: *r.matrix(),
        rotation_vector_rad: r.scaled_axis(),
        covariance_rad2: cov,
        dot: d,
        dot_std: float::sqrt(inv[(3, 3)]),
        residual_rms: float::sqrt(ss / n as f64),
        poses: n,
    })
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

//! Davenport's q-method: the attitude quaternion is the eigenvector of the largest eigenvalue of
//! the 4×4 symmetric Davenport matrix `K`. Slower than QUEST and robust in principle (Markley &
//! Mortari 2000); the tests use it as QUEST's reference.

use super::covariance;
use super::wahba;
use super::{AttitudeError, AttitudeSolution, Observation, canonical, hamilton_from_shuster};
use crate::math::{Matrix4, Vector4};
use nalgebra::SymmetricEigen;

/// Jacobi/QR sweeps allowed to the symmetric eigen-solver (it needs a handful for 4×4).
const MAX_EIGEN_ITERATIONS: usize = 200;

/// Eigenvalue gap (relative to `λ₀`) below which the largest eigenvalue counts as repeated.
const DEGENERATE_GAP: f64 = 64.0 * f64::EPSILON;

/// The q-method solution, with the same outputs as [`quest`](super::quest) (`iterations` is 0).
pub fn q_method(observations: &[Observation]) -> Result<AttitudeSolution, AttitudeError> {
    let p = wahba::profile(observations)?;
    let k = wahba::davenport_matrix(&p.b);
    let eig = SymmetricEigen::try_new(k, f64::EPSILON, MAX_EIGEN_ITERATIONS)
        .ok_or(AttitudeError::NoConvergence)?;
    let mut best = 0;
    for i in 1..4 {
        if eig.eigenvalues[i] > eig.eigenvalues[best] {
            best = i;
        }
    }
    let second = (0..4)
        .filter(|&i| i != best)
        .map(|i| eig.eigenvalues[i])
        .fold(f64::NEG_INFINITY, f64::max);
    let gap = eig.eigenvalues[best] - second;
    if gap.is_nan() || gap <= DEGENERATE_GAP * p.lambda0 {
        return Err(AttitudeError::IndeterminateAttitude);
    }
    let mut v: Vector4<f64> = eig.eigenvectors.column(best).into_owned();
    // The eigen-solver stops when off-diagonals reach about ε‖K‖, which leaves the eigenvector
    // ε‖K‖/gap off. One step of Rayleigh-quotient (inverse) iteration brings it to rounding:
    // the shifted matrix is singular to working precision, and its solution is the eigenvector.
    let shift = v.dot(&(k * v));
    let shifted = k - Matrix4::identity() * shift;
    if let Some(x) = shifted.lu().solve(&v) {
        let n = x.norm();
        if n.is_finite() && n > 0.0 {
            v = x / n;
        }
    }
    let lambda = v.dot(&(k * v));
    let q = hamilton_from_shuster([v[0], v[1], v[2], v[3]]).ok_or(AttitudeError::NoConvergence)?;
    Ok(AttitudeSolution {
        ned_from_body: canonical(q),
        lambda_max: lambda * p.weight_scale,
        loss: (p.lambda0 - lambda).max(0.0) * p.weight_scale,
        covariance_rad2: covariance::from_profile(&p)?,
        iterations: 0,
    })
}

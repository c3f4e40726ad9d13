//! The one error type of the attitude solvers.

use core::fmt;

/// Why an attitude could not be determined from a set of observations.
///
/// `index` fields are positions in the caller's observation slice.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum AttitudeError {
    /// Fewer observations than the solver needs (two, for a three-axis attitude).
    TooFewObservations {
        /// Observations given.
        got: usize,
        /// Observations needed.
        need: usize,
    },
    /// The body-frame vector of an observation is zero or has a non-finite component.
    InvalidVector {
        /// Which observation.
        index: usize,
    },
    /// The reference-frame vector of an observation is zero or has a non-finite component.
    InvalidReference {
        /// Which observation.
        index: usize,
    },
    /// All body vectors, or all reference vectors, are parallel or anti-parallel (within
    /// [`PARALLEL_SIN_MIN`](crate::attitude::PARALLEL_SIN_MIN)): the rotation about their
    /// common direction is not observable.
    ParallelObservations,
    /// A weight is not a finite number greater than zero.
    InvalidWeight {
        /// Which observation.
        index: usize,
    },
    /// A measurement σ is not a finite number greater than zero.
    InvalidSigma {
        /// Which observation.
        index: usize,
    },
    /// The Newton–Raphson iteration for λ_max did not converge within its iteration bound, or
    /// the eigen-decomposition of the q-method did not converge.
    NoConvergence,
    /// The largest eigenvalue of the Davenport matrix is (numerically) repeated: the
    /// observations are consistent with more than one attitude (grossly inconsistent data,
    /// such as body vectors that are a reflection of the reference vectors).
    IndeterminateAttitude,
}

impl fmt::Display for AttitudeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::TooFewObservations { got, need } => {
                write!(f, "too few observations: got {got}, need at least {need}")
            }
            Self::InvalidVector { index } => {
                write!(f, "observation {index}: body vector is zero or not finite")
            }
            Self::InvalidReference { index } => {
                write!(
                    f,
                    "observation {index}: reference vector is zero or not finite"
                )
            }
            Self::ParallelObservations => f.write_str(
                "observation vectors are all parallel or anti-parallel: attitude not observable",
            ),
            Self::InvalidWeight { index } => {
                write!(f, "observation {index}: weight must be finite and > 0")
            }
            Self::InvalidSigma { index } => {
                write!(f, "observation {index}: sigma must be finite and > 0")
            }
            Self::NoConvergence => f.write_str("attitude solver did not converge"),
            Self::IndeterminateAttitude => f.write_str(
                "largest eigenvalue of the Davenport matrix is repeated: attitude is not unique",
            ),
        }
    }
}

impl core::error::Error for AttitudeError {}

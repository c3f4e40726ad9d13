//! Robust reweighting of the radial residuals: Huber or Tukey (biweight) M-estimation with a
//! MAD scale, so a few percent of gross outliers (a passing truck, a motor switching on) do not
//! bias the calibration.

/// The loss applied to standardised residuals `z = r/(σ·s)`, `s` the MAD scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RobustLoss {
    /// Plain least squares.
    None,
    /// Huber: quadratic within `c`, linear beyond (`c = 1.345`: 95 % efficiency at the normal).
    Huber {
        /// Threshold in units of the scale.
        c: f64,
    },
    /// Tukey's biweight: residuals beyond `c` get weight 0 (`c = 4.685`: 95 % efficiency).
    /// Run after a Huber round, since it needs a good start.
    Tukey {
        /// Rejection threshold in units of the scale.
        c: f64,
    },
}

impl RobustLoss {
    /// Huber with the usual `c = 1.345`.
    pub const HUBER: RobustLoss = RobustLoss::Huber { c: 1.345 };
    /// Tukey with the usual `c = 4.685`.
    pub const TUKEY: RobustLoss = RobustLoss::Tukey { c: 4.685 };

    /// IRLS weight `ψ(z)/z`.
    #[inline]
    pub fn weight(self, z: f64) -> f64 {
        match self {
            RobustLoss::None => 1.0,
            RobustLoss::Huber { c } => {
                let a = z.abs();
                if a <= c { 1.0 } else { c / a }
            }
            RobustLoss::Tukey { c } => {
                let t = z / c;
                if t.abs() < 1.0 {
                    let u = 1.0 - t * t;
                    u * u
                } else {
                    0.0
                }
            }
        }
    }

    /// The influence `ψ(z) = ρ'(z) = z·w(z)`, without the division of `w` (Huber's is a clamp):
    /// the gradient of the cost is `Σ ψ(z)·∂z/∂p`.
    #[inline]
    pub fn psi(self, z: f64) -> f64 {
        match self {
            RobustLoss::None => z,
            // Not `clamp`, which panics on a negative or NaN `c`.
            RobustLoss::Huber { c } => z.max(-c).min(c),
            RobustLoss::Tukey { c } => {
                let t = z / c;
                if t.abs() < 1.0 {
                    let u = 1.0 - t * t;
                    z * u * u
                } else {
                    0.0
                }
            }
        }
    }

    /// The curvature used in the Gauss–Newton matrix: `ρ''(z)` for Huber (1 inside, 0 beyond:
    /// Newton's step, quadratic convergence, where the IRLS weight `c/|z|` converges only
    /// linearly), the IRLS weight otherwise (Tukey's `ρ''` can be negative).
    #[inline]
    pub fn curvature(self, z: f64) -> f64 {
        match self {
            RobustLoss::Huber { c } => {
                if z.abs() <= c {
                    1.0
                } else {
                    0.0
                }
            }
            _ => self.weight(z),
        }
    }

    /// The loss `ρ(z)` (`z²/2` for least squares).
    #[inline]
    pub fn rho(self, z: f64) -> f64 {
        match self {
            RobustLoss::None => 0.5 * z * z,
            RobustLoss::Huber { c } => {
                let a = z.abs();
                if a <= c {
                    0.5 * z * z
                } else {
                    c * a - 0.5 * c * c
                }
            }
            RobustLoss::Tukey { c } => {
                let t = z / c;
                if t.abs() < 1.0 {
                    let u = 1.0 - t * t;
                    c * c / 6.0 * (1.0 - u * u * u)
                } else {
                    c * c / 6.0
                }
            }
        }
    }

    /// True unless [`RobustLoss::None`].
    pub fn is_robust(self) -> bool {
        !matches!(self, RobustLoss::None)
    }
}

/// The consistency factor making the MAD an estimate of σ for normal data.
pub const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Median of `values` (reordered in place). `None` if empty or any value is NaN.
pub fn median(values: &mut [f64]) -> Option<f64> {
    let n = values.len();
    if n == 0 || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mid = n / 2;
    let (lower, upper, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    let hi = *upper;
    if n % 2 == 1 {
        return Some(hi);
    }
    let lo = lower.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(0.5 * (lo + hi))
}

/// `1.4826 · median |v − median v|` (reorders `values` in place). `None` if empty or NaN.
pub fn mad_sigma(values: &mut [f64]) -> Option<f64> {
    let med = median(values)?;
    for v in values.iter_mut() {
        *v = (*v - med).abs();
    }
    median(values).map(|m| MAD_TO_SIGMA * m)
}

//! Schmidt semi-normalised associated Legendre functions P_n^m(cos θ) and their θ-derivatives,
//! up to the IGRF degree, by the recursions of docs/geomag.md §1.2.
//!
//! `P_n^m(x) = sqrt((2 − δ_m0) (n − m)! / (n + m)!) · P_{n,m}(x)`, **without** the
//! Condon–Shortley phase `(−1)^m` (which general-purpose routines such as scipy's `lpmv`
//! include). No factorials and no division by sin θ: stable at the poles and for degree 13 in
//! f64. The constant factors are computed by `build.rs`.

use super::coeffs::{MAX_DEGREE, SLOTS, slot};

include!(concat!(env!("OUT_DIR"), "/schmidt_factors.rs"));

/// P_n^m(cos θ) and dP_n^m/dθ for 0 ≤ m ≤ n ≤ 13, indexed by slot `n (n + 1) / 2 + m`.
#[derive(Debug, Clone, PartialEq)]
pub struct SchmidtLegendre {
    /// P_n^m(cos θ) by slot.
    pub p: [f64; SLOTS],
    /// dP_n^m(cos θ)/dθ by slot (derivative with respect to the colatitude θ).
    pub dp: [f64; SLOTS],
}

impl SchmidtLegendre {
    /// Evaluates every P_n^m and dP_n^m/dθ at colatitude θ given by `cos θ` and `sin θ`
    /// (`sin θ ≥ 0`; the pair need not be re-normalised by the caller but should satisfy
    /// cos² + sin² = 1).
    // The recursion reads slots of other (n, m) than the loop's own: indices, not iterators.
    #[allow(clippy::needless_range_loop)]
    pub fn new(cos_theta: f64, sin_theta: f64) -> SchmidtLegendre {
        let (c, s) = (cos_theta, sin_theta);
        let mut p = [0.0; SLOTS];
        let mut dp = [0.0; SLOTS];
        p[0] = 1.0;
        // Degree by degree (n-major, as the IAGA Fortran): the orders of one degree depend only
        // on the two previous degrees, so they are independent of each other and pipeline well
        // (order by order, every step would wait for the previous one).
        for n in 1..=MAX_DEGREE {
            let (row, row1) = (slot(n, 0), slot(n - 1, 0));
            // m ≤ n − 2: three-term recursion along n.
            if n >= 2 {
                let row2 = slot(n - 2, 0);
                for m in 0..=(n - 2) {
                    let (k, k1, k2) = (row + m, row1 + m, row2 + m);
                    let (a, b) = (ALONG_N_A[k], ALONG_N_B[k]);
                    p[k] = a * c * p[k1] - b * p[k2];
                    dp[k] = a * (c * dp[k1] - s * p[k1]) - b * dp[k2];
                }
            }
            // m = n − 1: P_{n−2}^{n−1} ≡ 0.
            let (k, k1) = (row + n - 1, row1 + n - 1);
            let a = ALONG_N_A[k];
            p[k] = a * c * p[k1];
            dp[k] = a * (c * dp[k1] - s * p[k1]);
            // m = n: sectoral, from the previous diagonal.
            let (k, k1) = (row + n, row1 + n - 1);
            let f = SECTORAL[n];
            p[k] = f * s * p[k1];
            dp[k] = f * (s * dp[k1] + c * p[k1]);
        }
        SchmidtLegendre { p, dp }
    }

    /// P_n^m, or `None` if (n, m) is outside 0 ≤ m ≤ n ≤ 13.
    pub fn value(&self, n: usize, m: usize) -> Option<f64> {
        (m <= n && n <= MAX_DEGREE).then(|| self.p[slot(n, m)])
    }

    /// dP_n^m/dθ, or `None` if (n, m) is outside 0 ≤ m ≤ n ≤ 13.
    pub fn derivative(&self, n: usize, m: usize) -> Option<f64> {
        (m <= n && n <= MAX_DEGREE).then(|| self.dp[slot(n, m)])
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    /// Closed forms in f64 agree to a few ulps of values of order 1.
    const TOL: f64 = 1e-14;

    #[test]
    fn low_degrees_match_closed_forms() {
        for theta_deg in [0.0_f64, 1.0, 23.0, 45.0, 90.0, 123.4, 179.0, 180.0] {
            let th = theta_deg.to_radians();
            let (s, c) = (th.sin(), th.cos());
            let l = SchmidtLegendre::new(c, s);
            let r3 = 3.0_f64.sqrt();
            let cases = [
                ((0, 0), 1.0, 0.0),
                ((1, 0), c, -s),
                ((1, 1), s, c),
                ((2, 0), (3.0 * c * c - 1.0) / 2.0, -3.0 * c * s),
                ((2, 1), r3 * c * s, r3 * (c * c - s * s)),
                ((2, 2), r3 / 2.0 * s * s, r3 * s * c),
            ];
            for ((n, m), want, dwant) in cases {
                let got = l.value(n, m).unwrap();
                let dgot = l.derivative(n, m).unwrap();
                assert!(
                    (got - want).abs() < TOL,
                    "P_{n}^{m}({theta_deg}°) = {got}, want {want}"
                );
                assert!(
                    (dgot - dwant).abs() < TOL,
                    "dP_{n}^{m}({theta_deg}°) = {dgot}, want {dwant}"
                );
            }
        }
    }

    #[test]
    fn derivative_matches_finite_difference() {
        // Central difference with step 1e-6 rad: truncation ~1e-12, rounding ~1e-10 for n = 13.
        const FD_TOL: f64 = 1e-7;
        let h = 1e-6;
        for theta_deg in [5.0_f64, 33.0, 89.0, 150.0] {
            let th = theta_deg.to_radians();
            let l = SchmidtLegendre::new(th.cos(), th.sin());
            let lp = SchmidtLegendre::new((th + h).cos(), (th + h).sin());
            let lm = SchmidtLegendre::new((th - h).cos(), (th - h).sin());
            for k in 0..SLOTS {
                let fd = (lp.p[k] - lm.p[k]) / (2.0 * h);
                assert!(
                    (fd - l.dp[k]).abs() < FD_TOL,
                    "slot {k} at {theta_deg}°: {fd} vs {}",
                    l.dp[k]
                );
            }
        }
    }

    #[test]
    fn out_of_range_degree_is_none() {
        let l = SchmidtLegendre::new(1.0, 0.0);
        assert_eq!(l.value(14, 0), None);
        assert_eq!(l.value(3, 4), None);
        assert_eq!(l.derivative(14, 14), None);
    }

    #[test]
    fn schmidt_addition_theorem() {
        // Σ_m (P_n^m)² = 1 for Schmidt semi-normalised functions, at every θ: pins the
        // normalisation (no √2 on m = 0, no Condon–Shortley phase can hide in squares, but the
        // normalisation would be off otherwise).
        for theta_deg in [0.0_f64, 10.0, 67.0, 90.0, 171.0] {
            let th = theta_deg.to_radians();
            let l = SchmidtLegendre::new(th.cos(), th.sin());
            for n in 0..=MAX_DEGREE {
                let sum: f64 = (0..=n).map(|m| l.value(n, m).unwrap().powi(2)).sum();
                assert!(
                    (sum - 1.0).abs() < 1e-13,
                    "n = {n}, θ = {theta_deg}°: Σ P² = {sum}"
                );
            }
        }
    }
}

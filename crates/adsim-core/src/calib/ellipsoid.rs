//! The weighted linear least-squares step on the quadric (docs/calibration.md §1.3), in constant
//! memory: the 10×10 scatter `Σ w φ̄ φ̄ᵀ` of `φ̄ = [x², y², z², xy, xz, yz, x, y, z, 1]` is
//! accumulated sample by sample, on data centred at a provisional centre and divided by a
//! provisional radius (raw counts would make the columns span ~10⁰…10⁶), then solved with the
//! x² coefficient normalised to 1 (`A = 1`: for any ellipsoid `A = M₁₁ > 0`, so this never
//! divides by ~0, unlike the `J = −1` normalisation that fails when the origin lies near the
//! surface).
//!
//! Every entry of the scatter is a weighted moment `Σ w xⁱ yʲ zᵏ` with `i + j + k ≤ 4`, and
//! there are only 35 of those against the scatter's 55 entries: the samples feed the moments
//! (34 products and 35 sums per sample, against 55 of each for the rank-one update), and the
//! scatter is read off them.

use nalgebra::{Cholesky, SMatrix, SVector};

use super::CalibError;

/// Moments `Σ w xⁱ yʲ zᵏ` of degree ≤ 4: 1 + 3 + 6 + 10 + 15.
const MOMENTS: usize = 35;

/// The exponents `(i, j, k)` of `φ̄`'s entries.
const PHI_EXPONENTS: [[usize; 3]; 10] = [
    [2, 0, 0],
    [0, 2, 0],
    [0, 0, 2],
    [1, 1, 0],
    [1, 0, 1],
    [0, 1, 1],
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 0, 0],
];

/// Where the moment of exponents `e` is stored: by degree, then `i` descending, then `j`
/// descending.
const fn moment_index(e: [usize; 3]) -> usize {
    let d = e[0] + e[1] + e[2];
    let offset = [0, 1, 4, 10, 20][d];
    // Entries of degree d with a larger x exponent come first: d − i' + 1 of them for each.
    let mut before = 0;
    let mut i = e[0] + 1;
    while i <= d {
        before += d - i + 1;
        i += 1;
    }
    offset + before + (d - e[0] - e[1])
}

/// The moment behind scatter entry `(a, b)` of `φ̄ φ̄ᵀ`.
const SCATTER_MOMENT: [[usize; 10]; 10] = {
    let mut t = [[0; 10]; 10];
    let mut a = 0;
    while a < 10 {
        let mut b = 0;
        while b < 10 {
            let (ea, eb) = (PHI_EXPONENTS[a], PHI_EXPONENTS[b]);
            t[a][b] = moment_index([ea[0] + eb[0], ea[1] + eb[1], ea[2] + eb[2]]);
            b += 1;
        }
        a += 1;
    }
    t
};

/// The streaming accumulator of the linear step.
#[derive(Clone, Copy, Debug)]
pub struct QuadricScatter {
    centre: [f64; 3],
    inv_radius: f64,
    /// `Σ w xⁱ yʲ zᵏ`, at [`moment_index`], as two partial sums ([`Self::accumulate_all`]
    /// adds samples side by side).
    moments: [[f64; 2]; MOMENTS],
    weight_sum: f64,
    count: usize,
}

/// The fitted quadric `A x² + B y² + C z² + D xy + E xz + F yz + G x + H y + I z + J = 0` in the
/// normalised coordinates `y = (m − centre)/radius`, with `A = 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quadric {
    /// `(A, B, C, D, E, F, G, H, I, J)` with `A = 1` (cross terms not doubled).
    pub coefficients: [f64; 10],
    /// The provisional centre subtracted before the fit (data unit).
    pub centre: [f64; 3],
    /// The provisional radius the data were divided by (data unit).
    pub radius: f64,
}

impl QuadricScatter {
    /// An empty scatter for data to be centred at `centre` and divided by `radius` (> 0; the
    /// sample mean and RMS distance from it are good choices).
    pub fn new(centre: [f64; 3], radius: f64) -> Self {
        QuadricScatter {
            centre,
            inv_radius: if radius > 0.0 && radius.is_finite() {
                1.0 / radius
            } else {
                1.0
            },
            moments: [[0.0; 2]; MOMENTS],
            weight_sum: 0.0,
            count: 0,
        }
    }

    /// Adds one sample with weight `weight` (≥ 0; non-finite samples or weights are skipped).
    #[inline]
    pub fn accumulate(&mut self, sample: &[f64; 3], weight: f64) {
        let x = (sample[0] - self.centre[0]) * self.inv_radius;
        let y = (sample[1] - self.centre[1]) * self.inv_radius;
        let z = (sample[2] - self.centre[2]) * self.inv_radius;
        if !(x.is_finite() && y.is_finite() && z.is_finite() && weight.is_finite()) || weight < 0.0
        {
            return;
        }
        add_moments(&mut self.moments, [weight], [x], [y], [z]);
        self.weight_sum += weight;
        self.count += 1;
    }

    /// [`Self::accumulate`] of every sample, `samples[k]` with weight `weight(k)`: four
    /// samples side by side (lanes the compiler pairs into SIMD), into two partial sums.
    pub fn accumulate_all(&mut self, samples: &[[f64; 3]], weight: impl Fn(usize) -> f64) {
        let mut quads = samples.chunks_exact(4);
        let mut k = 0;
        for quad in &mut quads {
            let w: [f64; 4] = core::array::from_fn(|l| weight(k + l));
            let c = |i: usize| -> [f64; 4] {
                core::array::from_fn(|l| (quad[l][i] - self.centre[i]) * self.inv_radius)
            };
            let (x, y, z) = (c(0), c(1), c(2));
            let ok = (0..4).all(|l| {
                x[l].is_finite()
                    && y[l].is_finite()
                    && z[l].is_finite()
                    && w[l].is_finite()
                    && w[l] >= 0.0
            });
            if ok {
                add_moments(&mut self.moments, w, x, y, z);
                for wl in w {
                    self.weight_sum += wl;
                }
                self.count += 4;
            } else {
                for (l, s) in quad.iter().enumerate() {
                    self.accumulate(s, w[l]);
                }
            }
            k += 4;
        }
        for s in quads.remainder() {
            self.accumulate(s, weight(k));
            k += 1;
        }
    }

    /// The number of samples accumulated.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Solves the normalised (`A = 1`) weighted least squares: regress `−x²` on the other nine
    /// columns. Errors if the 9×9 normal matrix is singular (too few or coplanar samples).
    pub fn fit(&self) -> Result<Quadric, CalibError> {
        if self.count < 9 || self.weight_sum <= 0.0 {
            return Err(CalibError::TooFewSamples {
                got: self.count,
                need: 9,
            });
        }
        let mut normal = SMatrix::<f64, 9, 9>::zeros();
        let mut rhs = SVector::<f64, 9>::zeros();
        let sum = |a: usize, b: usize| {
            let m = self.moments[SCATTER_MOMENT[a][b]];
            m[0] + m[1]
        };
        for i in 0..9 {
            for j in 0..9 {
                let (a, b) = if i <= j {
                    (i + 1, j + 1)
                } else {
                    (j + 1, i + 1)
                };
                normal[(i, j)] = sum(a, b) / self.weight_sum;
            }
            rhs[i] = -sum(0, i + 1) / self.weight_sum;
        }
        // Equilibrate so the pivot test below is scale free.
        let mut d = [0.0; 9];
        for (i, di) in d.iter_mut().enumerate() {
            let v = normal[(i, i)];
            if !(v > 0.0) || !v.is_finite() {
                return Err(CalibError::Degenerate {
                    what: "linear ellipsoid fit: a quadric column is identically zero",
                });
            }
            *di = 1.0 / crate::float::sqrt(v);
        }
        for i in 0..9 {
            rhs[i] *= d[i];
            for j in 0..9 {
                normal[(i, j)] *= d[i] * d[j];
            }
        }
        let chol = Cholesky::new(normal).ok_or(CalibError::Degenerate {
            what: "linear ellipsoid fit: normal matrix not positive definite (samples coplanar or too few directions)",
        })?;
        // Reject near-singular systems: the smallest pivot of the equilibrated matrix.
        let l = chol.l_dirty();
        let mut min_pivot = f64::INFINITY;
        for i in 0..9 {
            min_pivot = min_pivot.min(l[(i, i)] * l[(i, i)]);
        }
        if min_pivot < MIN_EQUILIBRATED_PIVOT {
            return Err(CalibError::Degenerate {
                what: "linear ellipsoid fit: nearly singular (samples close to a plane or a cone)",
            });
        }
        let theta = chol.solve(&rhs);
        let mut coefficients = [0.0; 10];
        coefficients[0] = 1.0;
        for i in 0..9 {
            coefficients[i + 1] = theta[i] * d[i];
        }
        Ok(Quadric {
            coefficients,
            centre: self.centre,
            radius: 1.0 / self.inv_radius,
        })
    }
}

/// Adds `w xⁱ yʲ zᵏ` of degree ≤ 4 to the moments at [`moment_index`], lane `l` to partial
/// sum `l % 2`. Each product is added as soon as it is formed (depth first: `wx`, `wx²`,
/// `wx³`, `wx⁴`, …), so that only a few stay live at a time.
#[inline(always)]
fn add_moments<const L: usize>(
    m: &mut [[f64; 2]; MOMENTS],
    w: [f64; L],
    x: [f64; L],
    y: [f64; L],
    z: [f64; L],
) {
    let mul = |a: [f64; L], b: [f64; L]| -> [f64; L] { core::array::from_fn(|l| a[l] * b[l]) };
    let mut put = |i: usize, v: [f64; L]| {
        for l in 0..L {
            m[i][l % 2] += v[l];
        }
    };
    put(0, w);
    let wx = mul(w, x);
    put(1, wx);
    let wxx = mul(wx, x);
    put(4, wxx);
    let wxxx = mul(wxx, x);
    put(10, wxxx);
    put(20, mul(wxxx, x));
    put(21, mul(wxxx, y));
    put(22, mul(wxxx, z));
    let wxxy = mul(wxx, y);
    put(11, wxxy);
    put(23, mul(wxxy, y));
    put(24, mul(wxxy, z));
    let wxxz = mul(wxx, z);
    put(12, wxxz);
    put(25, mul(wxxz, z));
    let wxy = mul(wx, y);
    put(5, wxy);
    let wxyy = mul(wxy, y);
    put(13, wxyy);
    put(26, mul(wxyy, y));
    put(27, mul(wxyy, z));
    let wxyz = mul(wxy, z);
    put(14, wxyz);
    put(28, mul(wxyz, z));
    let wxz = mul(wx, z);
    put(6, wxz);
    let wxzz = mul(wxz, z);
    put(15, wxzz);
    put(29, mul(wxzz, z));
    let wy = mul(w, y);
    put(2, wy);
    let wyy = mul(wy, y);
    put(7, wyy);
    let wyyy = mul(wyy, y);
    put(16, wyyy);
    put(30, mul(wyyy, y));
    put(31, mul(wyyy, z));
    let wyyz = mul(wyy, z);
    put(17, wyyz);
    put(32, mul(wyyz, z));
    let wyz = mul(wy, z);
    put(8, wyz);
    let wyzz = mul(wyz, z);
    put(18, wyzz);
    put(33, mul(wyzz, z));
    let wz = mul(w, z);
    put(3, wz);
    let wzz = mul(wz, z);
    put(9, wzz);
    let wzzz = mul(wzz, z);
    put(19, wzzz);
    put(34, mul(wzzz, z));
}

/// Pivot below which the equilibrated 9×9 normal matrix of the linear step counts as singular:
/// ≈ (1e-6)², i.e. a direction in coefficient space determined a million times worse than a
/// typical one. Flat-road data (±2° tilt) fall below it; ±15° tilt stays well above.
const MIN_EQUILIBRATED_PIVOT: f64 = 1e-12;

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::super::kernel::SymSum10;
    use super::*;
    use std::vec::Vec;

    /// Every moment of degree ≤ 4 has its own slot, and the slots are `0..MOMENTS`.
    #[test]
    fn every_moment_has_its_own_slot() {
        let mut seen = [false; MOMENTS];
        for i in 0..=4 {
            for j in 0..=4 - i {
                for k in 0..=4 - i - j {
                    let m = moment_index([i, j, k]);
                    assert!(m < MOMENTS && !seen[m], "({i}, {j}, {k}) at {m}");
                    seen[m] = true;
                }
            }
        }
        assert!(seen.iter().all(|s| *s));
    }

    /// The scatter read off the moments is the rank-one updates' `Σ w φ̄ φ̄ᵀ` (to rounding:
    /// the products are formed in another order).
    #[test]
    fn the_moments_give_the_rank_one_scatter() {
        let (centre, radius) = ([0.3, -0.2, 0.1], 1.7);
        let mut q = QuadricScatter::new(centre, radius);
        let mut s = SymSum10::new();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let (mut all, mut weights) = (Vec::new(), Vec::new());
        for k in 0..501 {
            let m = [2.0 * next(), 2.0 * next() + 0.5, 2.0 * next() - 0.3];
            let w = 1.0 + next();
            // A skipped sample, in a pair of `accumulate_all` (the odd count leaves a tail).
            let m = if k == 100 { [f64::NAN, 0.0, 0.0] } else { m };
            all.push(m);
            weights.push(w);
            q.accumulate(&m, w);
            if k == 100 {
                continue;
            }
            let [x, y, z] = core::array::from_fn(|i| (m[i] - centre[i]) / radius);
            s.add(w, &[x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, 1.0]);
        }
        let mut q2 = QuadricScatter::new(centre, radius);
        q2.accumulate_all(&all, |k| weights[k]);
        assert_eq!((q.count(), q2.count()), (500, 500));
        for q in [q, q2] {
            for a in 0..10 {
                for b in 0..10 {
                    let m = q.moments[SCATTER_MOMENT[a][b]];
                    let got = m[0] + m[1];
                    let want = s.get(a, b);
                    let scale = (s.get(a, a) * s.get(b, b)).sqrt();
                    assert!(
                        (got - want).abs() <= 1e-12 * scale,
                        "({a}, {b}): {got} vs {want}"
                    );
                }
            }
        }
    }
}

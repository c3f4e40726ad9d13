//! The one inner loop every per-sample pass shares: the weighted rank-one update
//! `S += w·v vᵀ` of a symmetric 10×10 sum (the quadric scatter, the Gauss–Newton normal
//! matrix).
//!
//! The upper triangle is stored as 30 pairs of adjacent columns: row `i` holds the columns
//! `i & !1 ..= 9`, so every update is a whole number of two-wide multiply-adds the compiler maps
//! onto SIMD pairs (the 5 entries just below the diagonal of odd rows come along for free and
//! are never read). Each entry still receives exactly `(w·vᵢ)·v_c`, as in the scalar triangle,
//! so the sums are the same to the bit.

/// Offset of row `i`'s first pair.
const ROW_START: [usize; 10] = [0, 5, 10, 14, 18, 21, 24, 26, 28, 29];

/// `Σ w v vᵀ` (10×10, symmetric) in paired-column storage.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SymSum10 {
    pairs: [[f64; 2]; 30],
}

impl SymSum10 {
    pub(crate) const fn new() -> Self {
        SymSum10 {
            pairs: [[0.0; 2]; 30],
        }
    }

    /// `S += w·v vᵀ`. Not inlined on purpose: inlined into a pass, the 30 pairs are promoted
    /// to registers, which they outnumber, and the spills cost more than the update (measured);
    /// out of line they stay in memory, one load, multiply, add and store per pair.
    #[inline(never)]
    pub(crate) fn add(&mut self, w: f64, v: &[f64; 10]) {
        for i in 0..10 {
            let wi = w * v[i];
            let c0 = i & !1;
            for (k, pair) in self.pairs[ROW_START[i]..ROW_START[i] + (10 - c0) / 2]
                .iter_mut()
                .enumerate()
            {
                let c = c0 + 2 * k;
                pair[0] += wi * v[c];
                pair[1] += wi * v[c + 1];
            }
        }
    }

    /// Entry `(i, j)` (either order).
    #[inline]
    pub(crate) fn get(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        let c0 = i & !1;
        self.pairs[ROW_START[i] + (j - c0) / 2][(j - c0) % 2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_scalar_triangle_bit_for_bit() {
        let vs = [
            [1.5, -2.0, 0.25, 3.0, -0.5, 7.0, 1e-3, -1e3, 2.5, -1.0],
            [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
        ];
        let ws = [0.7, 1.3];
        let mut s = SymSum10::new();
        let mut reference = [[0.0f64; 10]; 10];
        for (v, w) in vs.iter().zip(ws) {
            s.add(w, v);
            for i in 0..10 {
                let wi = w * v[i];
                for j in i..10 {
                    reference[i][j] += wi * v[j];
                }
            }
        }
        for i in 0..10 {
            for j in i..10 {
                assert_eq!(
                    s.get(i, j).to_bits(),
                    reference[i][j].to_bits(),
                    "({i},{j})"
                );
                assert_eq!(
                    s.get(j, i).to_bits(),
                    reference[i][j].to_bits(),
                    "({j},{i})"
                );
            }
        }
    }
}

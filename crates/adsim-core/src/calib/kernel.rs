//! The one inner loop the Gauss–Newton passes share: the weighted rank-one update
//! `S += w·v vᵀ` of a symmetric 10×10 sum (the normal matrix and the noise information; the
//! quadric scatter of the linear step is accumulated as its moments instead, see
//! `ellipsoid.rs`).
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

    /// `S += Σₛ wₛ·vₛvₛᵀ` over `K` vectors in one sweep: each entry still receives
    /// `(wₛ·vₛᵢ)·vₛ_c` for `s = 0, 1, …` in that order, so the sums are those of `K` calls of
    /// [`Self::add`] to the bit, with one load and store per pair instead of `K`.
    #[inline(never)]
    pub(crate) fn add_k<const K: usize>(&mut self, w: &[f64; K], v: &[[f64; 10]; K]) {
        // Row by row with the row a constant, so that every index is known at compile time:
        // no bounds checks, and each row's pairs unrolled.
        macro_rules! row {
            ($i:literal) => {{
                let i: usize = $i;
                let wi: [f64; K] = core::array::from_fn(|s| w[s] * v[s][i]);
                let c0 = i & !1;
                for k in 0..(10 - c0) / 2 {
                    let c = c0 + 2 * k;
                    let pair = &mut self.pairs[ROW_START[i] + k];
                    let (mut p0, mut p1) = (pair[0], pair[1]);
                    for s in 0..K {
                        p0 += wi[s] * v[s][c];
                        p1 += wi[s] * v[s][c + 1];
                    }
                    pair[0] = p0;
                    pair[1] = p1;
                }
            }};
        }
        row!(0);
        row!(1);
        row!(2);
        row!(3);
        row!(4);
        row!(5);
        row!(6);
        row!(7);
        row!(8);
        row!(9);
    }

    /// Entry `(i, j)` (either order).
    #[inline]
    pub(crate) fn get(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        let c0 = i & !1;
        self.pairs[ROW_START[i] + (j - c0) / 2][(j - c0) % 2]
    }
}

/// Samples buffered per sweep of [`Buffered`]: four rank-one updates per load and store of
/// each pair (the pairs' loads and stores were 2 of the 5 instructions per pair and sample).
pub(crate) const BUFFER: usize = 4;

/// A [`SymSum10`] fed `B` updates at a time through [`SymSum10::add_k`]: the same sums
/// to the bit as one [`SymSum10::add`] per sample (each entry receives the same products in
/// the same order), in fewer instructions. `B` = [`BUFFER`] for one vector per sample; the
/// noise information (three vectors per sample) takes 12, four samples per sweep.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Buffered<const B: usize = BUFFER> {
    sum: SymSum10,
    w: [f64; B],
    v: [[f64; 10]; B],
    len: usize,
}

impl<const B: usize> Buffered<B> {
    pub(crate) const fn new() -> Self {
        Buffered {
            sum: SymSum10::new(),
            w: [0.0; B],
            v: [[0.0; 10]; B],
            len: 0,
        }
    }

    /// `S += w·v vᵀ` (applied when the buffer fills or at [`Self::sum`]).
    #[inline(always)]
    pub(crate) fn add(&mut self, w: f64, v: &[f64; 10]) {
        self.w[self.len] = w;
        self.v[self.len] = *v;
        self.len += 1;
        if self.len == B {
            self.sum.add_k(&self.w, &self.v);
            self.len = 0;
        }
    }

    /// `S += w·Σₛ vₛvₛᵀ` for the `K` vectors `v(0), v(1), …` with one weight, in order, each
    /// made straight into its buffer slot (with `B` a multiple of `K` the buffer fills exactly;
    /// otherwise what is buffered is applied first, in order).
    #[inline(always)]
    pub(crate) fn add_same<const K: usize>(&mut self, w: f64, v: impl Fn(usize) -> [f64; 10]) {
        if self.len + K > B {
            for k in 0..self.len {
                self.sum.add(self.w[k], &self.v[k]);
            }
            self.len = 0;
        }
        for s in 0..K.min(B) {
            self.w[self.len] = w;
            self.v[self.len] = v(s);
            self.len += 1;
        }
        if self.len >= B {
            self.sum.add_k(&self.w, &self.v);
            self.len = 0;
        }
    }

    /// The sum of every update so far.
    pub(crate) fn sum(&self) -> SymSum10 {
        let mut s = self.sum;
        for k in 0..self.len {
            s.add(self.w[k], &self.v[k]);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_updates_in_one_sweep_are_k_updates_to_the_bit() {
        let v = [
            [1.5, -2.0, 0.25, 3.0, -0.5, 7.0, 1e-3, -1e3, 2.5, -1.0],
            [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
            [3.3, -1e-7, 2e5, 0.4, -0.5, 0.6, 1.7, 0.8, -9.9, 1.0],
            [0.7, 0.1, -0.3, 1e9, 0.5, -2.6, 0.7, 0.8, 0.9, 1.0],
        ];
        let w = [0.7, 1.3, 1e-3, 2.0];
        let mut one = SymSum10::new();
        let mut k3 = SymSum10::new();
        let mut k4 = SymSum10::new();
        for _ in 0..3 {
            for (w, v) in w.iter().zip(&v) {
                one.add(*w, v);
            }
            k4.add_k(&w, &v);
            k3.add_k(&[w[0], w[1], w[2]], &[v[0], v[1], v[2]]);
            k3.add(w[3], &v[3]);
        }
        let mut buffered: Buffered = Buffered::new();
        for _ in 0..3 {
            for (w, v) in w.iter().zip(&v).take(3) {
                buffered.add(*w, v);
            }
            buffered.add(w[3], &v[3]);
        }
        let mut ten = SymSum10::new();
        let mut ten_buffered: Buffered = Buffered::new();
        for (w, v) in w.iter().zip(&v).cycle().take(10) {
            ten.add(*w, v);
            ten_buffered.add(*w, v);
        }
        // Three vectors with one weight per call, twelve per sweep, as the noise information.
        let mut threes = SymSum10::new();
        let mut threes_buffered: Buffered<12> = Buffered::new();
        for (t, w) in [0.7, 1.3, 1e-3, 2.0, 0.2, 5.0, 1.1].iter().enumerate() {
            let three = [v[t % 4], v[(t + 1) % 4], v[(t + 2) % 4]];
            threes.add_k(&[*w; 3], &three);
            threes_buffered.add_same::<3>(*w, |s| three[s]);
        }
        let tb3 = threes_buffered.sum();
        let (b, tb) = (buffered.sum(), ten_buffered.sum());
        for i in 0..10 {
            for j in 0..10 {
                assert_eq!(one.get(i, j).to_bits(), b.get(i, j).to_bits(), "({i},{j})");
                assert_eq!(ten.get(i, j).to_bits(), tb.get(i, j).to_bits(), "({i},{j})");
                assert_eq!(one.get(i, j).to_bits(), k4.get(i, j).to_bits(), "({i},{j})");
                assert_eq!(one.get(i, j).to_bits(), k3.get(i, j).to_bits(), "({i},{j})");
                assert_eq!(
                    threes.get(i, j).to_bits(),
                    tb3.get(i, j).to_bits(),
                    "({i},{j})"
                );
            }
        }
    }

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

//! Fixed-precision decimal text of `f64`, byte for byte what `format!("{:.N}", x)` prints, for
//! the writers of large CSV files (`adsim attitude -o run.csv`).
//!
//! std's `{:.N}` is exact (the binary value rounded to N decimals, ties to even, the sign kept
//! on a value that rounds to zero: `-0.00000`), and it is general: it finds the digits of any
//! `f64` with Grisu and falls back to Dragon, several hundred instructions per value. A CSV of
//! attitude prints about 40 values per epoch, so that was a fifth of `adsim attitude`.
//!
//! Here: `x = m · 2^e` exactly (`m` < 2^53), so `x · 10^N = m · 10^N · 2^e` is an integer
//! (`m · 10^N` < 2^83 for N ≤ 9) shifted right by `−e`, and the shifted-out bits say whether
//! the rest is below, at or above one half; that is the correctly rounded `round(x · 10^N)`
//! with ties to even, the same number std prints. Values whose rounded text would not fit a
//! `u64` of digits (|x| ≥ 1.8·10^10 at 9 decimals), NaN and the infinities go to std's
//! formatting. `tests::fixed_text_is_what_std_prints` compares the two over random values of
//! every magnitude, the exact ties (odd multiples of 2^−k) and the edge cases.

use std::io::Write as _;

/// Powers of ten up to 10^9.
const POW10: [u64; 10] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
];

/// The most decimals [`push_fixed`] handles itself (more go to std's formatting).
pub const MAX_DECIMALS: usize = 9;

/// Appends `x` with `decimals` digits after the point, exactly as `{:.decimals$}` prints it.
pub fn push_fixed(out: &mut Vec<u8>, x: f64, decimals: usize) {
    // The CSV's two precisions get the divisions by constants (multiplications).
    match decimals {
        5 => push_fixed_const::<5>(out, x),
        9 => push_fixed_const::<9>(out, x),
        _ => push_fixed_any(out, x, decimals),
    }
}

fn push_fixed_const<const D: usize>(out: &mut Vec<u8>, x: f64) {
    let Some((negative, q)) = rounded_scaled(x, D) else {
        return std_fixed(out, x, D);
    };
    // Sign, up to 20 integer digits, the point and D ≤ 9 decimals, written from the right,
    // two digits at a time (a division by 100 and a table look-up per pair).
    let mut buf = [0u8; 32];
    let mut i = buf.len();
    let scale = POW10[D];
    let (int, mut frac) = (q / scale, q % scale);
    for _ in 0..D / 2 {
        i -= 2;
        put_pair(&mut buf, i, frac % 100);
        frac /= 100;
    }
    if D % 2 == 1 {
        i -= 1;
        buf[i] = b'0' + frac as u8;
    }
    if D > 0 {
        i -= 1;
        buf[i] = b'.';
    }
    i = put_int(&mut buf, i, int);
    if negative {
        i -= 1;
        buf[i] = b'-';
    }
    out.extend_from_slice(&buf[i..]);
}

/// "00" to "99".
const PAIRS: [[u8; 2]; 100] = {
    let mut t = [[0u8; 2]; 100];
    let mut n = 0;
    while n < 100 {
        t[n] = [b'0' + (n / 10) as u8, b'0' + (n % 10) as u8];
        n += 1;
    }
    t
};

/// Writes the two digits of `pair` (< 100) at `buf[at..at + 2]`.
#[inline]
fn put_pair(buf: &mut [u8; 32], at: usize, pair: u64) {
    let [a, b] = PAIRS[(pair % 100) as usize];
    buf[at] = a;
    buf[at + 1] = b;
}

/// Writes the decimal digits of `n` (at least one) right-aligned before `buf[end]`, as `{}`
/// prints them; returns where they start. `end` ≥ 20 (a `u64` has at most 20 digits).
#[inline]
fn put_int(buf: &mut [u8; 32], end: usize, mut n: u64) -> usize {
    let mut i = end;
    while n >= 100 {
        i -= 2;
        put_pair(buf, i, n % 100);
        n /= 100;
    }
    if n >= 10 {
        i -= 2;
        put_pair(buf, i, n);
    } else {
        i -= 1;
        buf[i] = b'0' + n as u8;
    }
    i
}

fn push_fixed_any(out: &mut Vec<u8>, x: f64, decimals: usize) {
    match rounded_scaled(x, decimals) {
        Some((negative, q)) => {
            if negative {
                out.push(b'-');
            }
            // `decimals` ≤ 9 here, so the index is in range.
            let scale = POW10[decimals];
            push_u64(out, q / scale);
            if decimals > 0 {
                out.push(b'.');
                push_padded(out, q % scale, decimals);
            }
        }
        None => std_fixed(out, x, decimals),
    }
}

/// std's own text (not finite, too large, or more than 9 decimals).
fn std_fixed(out: &mut Vec<u8>, x: f64, decimals: usize) {
    // Writing into a Vec cannot fail.
    let _ = write!(out, "{x:.decimals$}");
}

/// `(sign, round(|x| · 10^decimals))`, ties to even, or `None` when std must print it (not
/// finite, too many decimals, or too large for a `u64`).
#[inline]
fn rounded_scaled(x: f64, decimals: usize) -> Option<(bool, u64)> {
    if !x.is_finite() || decimals > MAX_DECIMALS {
        return None;
    }
    let bits = x.to_bits();
    let negative = bits >> 63 == 1;
    let biased = ((bits >> 52) & 0x7ff) as i32;
    let fraction = bits & ((1u64 << 52) - 1);
    // x = m · 2^e exactly.
    let (m, e) = if biased == 0 {
        (fraction, -1074)
    } else {
        (fraction | (1u64 << 52), biased - 1075)
    };
    if e > 0 {
        // |x| ≥ 2^53: std prints it (rare in a CSV of angles and rates).
        return None;
    }
    let v = u128::from(m) * u128::from(POW10[decimals]);
    let shift = e.unsigned_abs();
    let q = if shift == 0 {
        v
    } else if shift >= 128 {
        // v < 2^83, so v / 2^shift < 1/2: rounds to zero.
        0
    } else {
        let q = v >> shift;
        let rest = v - (q << shift);
        let half = 1u128 << (shift - 1);
        if rest > half || (rest == half && q & 1 == 1) {
            q + 1
        } else {
            q
        }
    };
    u64::try_from(q).ok().map(|q| (negative, q))
}

/// Appends the decimal digits of `n`.
fn push_u64(out: &mut Vec<u8>, n: u64) {
    let mut buf = [0u8; 32];
    let i = put_int(&mut buf, 32, n);
    out.extend_from_slice(&buf[i..]);
}

/// Appends the `width` (≤ 9) low decimal digits of `n`, zero-padded.
fn push_padded(out: &mut Vec<u8>, mut n: u64, width: usize) {
    let mut buf = [b'0'; MAX_DECIMALS];
    for slot in buf[..width].iter_mut().rev() {
        *slot = b'0' + (n % 10) as u8;
        n /= 10;
    }
    out.extend_from_slice(&buf[..width]);
}

/// Appends an integer as `{}` prints it.
pub fn push_i64(out: &mut Vec<u8>, n: i64) {
    if n < 0 {
        out.push(b'-');
    }
    push_u64(out, n.unsigned_abs());
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn ours(x: f64, d: usize) -> String {
        let mut v = Vec::new();
        push_fixed(&mut v, x, d);
        String::from_utf8(v).unwrap()
    }

    fn check(x: f64) {
        for d in 0..=11 {
            assert_eq!(
                ours(x, d),
                format!("{x:.d$}"),
                "x = {x:e} ({:#x}), {d} decimals",
                x.to_bits()
            );
        }
    }

    #[test]
    fn fixed_text_is_what_std_prints() {
        let edge = [
            0.0,
            -0.0,
            1e-300,
            -1e-300,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            4.9e-324,
            -4.9e-324,
            0.5,
            1.5,
            2.5,
            -2.5,
            0.000005,
            -0.000005,
            0.0000049999999999,
            0.000000000499999999,
            0.0000000005,
            -0.0000000015,
            359.999995,
            359.99999999,
            -179.999995,
            9_007_199_254_740_991.0,
            9_007_199_254_740_992.0,
            18_446_744_073.709_55,
            18_446_744_073.709_553,
            1.844_674_407_370_955e14,
            1.844_674_407_370_956e14,
            1e20,
            -1e20,
            f64::MAX,
            f64::MIN,
            f64::NAN,
            -f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for x in edge {
            check(x);
        }
        // Exact ties: odd multiples of 2^-k are halfway between two printed values at some
        // precision (1/64 at 5 decimals, 1/1024 at 9).
        for k in 0..=40 {
            for j in (1..200u32).step_by(2) {
                let x = f64::from(j) / 2f64.powi(k);
                check(x);
                check(-x);
            }
        }
        let mut rng = StdRng::seed_from_u64(20261220);
        for _ in 0..25_000 {
            // Every magnitude, and the magnitudes of a CSV of attitude (angles, σ, rates).
            let wide = f64::from_bits(rng.random::<u64>());
            check(wide);
            let angle: f64 = rng.random_range(-400.0..400.0);
            check(angle);
            let small = rng.random_range(-1.0..1.0) * 10f64.powi(rng.random_range(-12..12));
            check(small);
            // Just beside a rounding point of 5 and 9 decimals.
            let p = f64::from(rng.random_range(-36_000_000i32..36_000_000)) * 1e-5 + 5e-6;
            check(p);
            check(f64::from_bits(p.to_bits() + 1));
            check(f64::from_bits(p.to_bits() - 1));
        }
    }

    #[test]
    fn integers_are_what_std_prints() {
        for n in [
            0,
            1,
            -1,
            9,
            10,
            -10,
            i64::MAX,
            i64::MIN,
            1_766_000_000_000_000_000,
        ] {
            let mut v = Vec::new();
            push_i64(&mut v, n);
            assert_eq!(String::from_utf8(v).unwrap(), n.to_string());
        }
        // Every digit count (the pairs and the odd digit), and random values.
        let mut rng = StdRng::seed_from_u64(8);
        let mut values: Vec<i64> = (0..19)
            .flat_map(|k| {
                let p = 10i64.pow(k);
                [p - 1, p, p + 1, -p, (p / 10).max(1).saturating_mul(99)]
            })
            .collect();
        values.extend((0..10_000).map(|_| rng.random::<i64>() >> rng.random_range(0..63)));
        for n in values {
            let mut v = Vec::new();
            push_i64(&mut v, n);
            assert_eq!(String::from_utf8(v).unwrap(), n.to_string());
        }
    }
}

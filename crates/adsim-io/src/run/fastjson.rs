//! A fast path for the JSON of the sensor channels (`/mag`, `/imu`) and the quaternion of
//! `/truth/attitude`: what the run writer produces (compact JSON, plain keys, numbers as
//! serde_json prints them, `null` for a NaN) read by a cursor instead of serde's machinery.
//!
//! Contract: a function here returns `Some` only for an input on which serde_json (with
//! `float_roundtrip`, as adsim-io builds it) gives `Ok` with the same value, bit for bit; on
//! anything it does not handle (whitespace, escapes, nested values, a duplicate key, a number
//! out of range, `-0` where an integer is wanted, …) it returns `None` and the caller takes
//! serde_json, which reads what it reads today and says what is wrong. So every file reads as
//! before; only the common case is faster.
//!
//! Numbers: the JSON grammar is checked here, then the value is the correctly rounded binary
//! value of the decimal text, as serde_json's `float_roundtrip` parser gives it: exactly by
//! Clinger's fast path (a significand below 2⁵³ times or over an exact power of ten ≤ 10²²:
//! one correctly rounded operation), otherwise by std's `f64::from_str` (also correctly
//! rounded). serde_json turns integers into `f64` with `as`, which rounds to nearest as well.

use crate::run::schema::{ImuMessage, MagMessage};

/// The exact powers of ten of an `f64` (10²² is the largest: 5²² < 2⁵³).
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// A cursor over one JSON object with plain keys and flat values.
struct Fields<'a> {
    b: &'a [u8],
    i: usize,
    first: bool,
}

impl<'a> Fields<'a> {
    fn new(b: &'a [u8]) -> Option<Fields<'a>> {
        (b.first() == Some(&b'{')).then_some(Fields {
            b,
            i: 1,
            first: true,
        })
    }

    fn peek(&self) -> Option<u8> {
        self.b.get(self.i).copied()
    }

    fn eat(&mut self, c: u8) -> Option<()> {
        (self.peek()? == c).then(|| self.i += 1)
    }

    fn lit(&mut self, s: &[u8]) -> Option<()> {
        let end = self.i.checked_add(s.len())?;
        (self.b.get(self.i..end)? == s).then(|| self.i = end)
    }

    /// The next key (the cursor then stands on its value), or `None` inside `Some` at the
    /// object's end, which must be the input's end.
    /// `hint` is the key the writer puts here: compared at once, before reading a key
    /// character by character.
    fn next_key(&mut self, hint: &'static [u8]) -> Option<Option<&'a [u8]>> {
        if self.peek()? == b'}' {
            self.i += 1;
            return (self.i == self.b.len()).then_some(None);
        }
        if !self.first {
            self.eat(b',')?;
        }
        self.first = false;
        let at = self.i + 1;
        let end = at + hint.len();
        if self.peek() == Some(b'"')
            && self.b.get(at..end) == Some(hint)
            && self.b.get(end..end + 2) == Some(b"\":")
        {
            self.i = end + 2;
            return Some(Some(hint));
        }
        let key = self.plain_string()?;
        self.eat(b':')?;
        Some(Some(key))
    }

    /// A string of printable ASCII without escapes (what serde reads as the same bytes).
    fn plain_string(&mut self) -> Option<&'a [u8]> {
        self.eat(b'"')?;
        let start = self.i;
        loop {
            match self.peek()? {
                b'"' => break,
                b'\\' => return None,
                0x20..=0x7e => self.i += 1,
                _ => return None,
            }
        }
        let s = &self.b[start..self.i];
        self.i += 1;
        Some(s)
    }

    /// A JSON number as `f64`, or `null` as NaN where `null_is_nan` (adsim's `de_f64`).
    fn f64(&mut self, null_is_nan: bool) -> Option<f64> {
        if self.peek()? == b'n' {
            if !null_is_nan {
                return None;
            }
            self.lit(b"null")?;
            return Some(f64::NAN);
        }
        let start = self.i;
        let n = self.number()?;
        // The mantissa is exact when its significant digits are at most 19: leading zeros
        // (`0.00123…`, the rates' usual shape) add nothing to it.
        let exact = n.digits <= 19 || n.digits - leading_zeros(&self.b[start..self.i]) <= 19;
        let x = match exact.then(|| decimal_to_f64(n.mantissa, n.exponent)) {
            Some(Some(x)) => {
                if n.negative {
                    -x
                } else {
                    x
                }
            }
            _ => std::str::from_utf8(&self.b[start..self.i])
                .ok()?
                .parse::<f64>()
                .ok()?,
        };
        // serde_json refuses a number too large for an f64; leave that to it.
        x.is_finite().then_some(x)
    }

    /// The text of a JSON number `-?(0|[1-9][0-9]*)(\.[0-9]+)?([eE][+-]?[0-9]+)?` at the
    /// cursor, taken apart; the mantissa is exact when `digits ≤ 19`.
    fn number(&mut self) -> Option<Number> {
        let b = self.b;
        let mut i = self.i;
        let negative = b.get(i) == Some(&b'-');
        if negative {
            i += 1;
        }
        let mut mantissa: u64 = 0;
        let int_start = i;
        match b.get(i)? {
            b'0' => i += 1,
            b'1'..=b'9' => i = digits(b, i, &mut mantissa),
            _ => return None,
        }
        let mut count = i - int_start;
        let mut exponent: i64 = 0;
        if b.get(i) == Some(&b'.') {
            let fraction = i + 1;
            i = digits(b, fraction, &mut mantissa);
            if i == fraction {
                return None;
            }
            count += i - fraction;
            exponent = -((i - fraction) as i64);
        }
        if let Some(b'e' | b'E') = b.get(i) {
            i += 1;
            let minus = match b.get(i)? {
                b'-' => {
                    i += 1;
                    true
                }
                b'+' => {
                    i += 1;
                    false
                }
                _ => false,
            };
            let first = i;
            let mut e: i64 = 0;
            while let Some(&c) = b.get(i) {
                let d = c.wrapping_sub(b'0');
                if d > 9 {
                    break;
                }
                e = e.saturating_mul(10).saturating_add(i64::from(d));
                i += 1;
            }
            if i == first {
                return None;
            }
            exponent = exponent.saturating_add(if minus { -e } else { e });
        }
        self.i = i;
        Some(Number {
            negative,
            mantissa,
            digits: count,
            exponent,
        })
    }

    /// `[x, y, …]` of exactly `N` numbers (`null` as NaN where `null_is_nan`).
    fn f64s<const N: usize>(&mut self, null_is_nan: bool) -> Option<[f64; N]> {
        self.eat(b'[')?;
        let mut out = [0.0; N];
        for (k, o) in out.iter_mut().enumerate() {
            if k > 0 {
                self.eat(b',')?;
            }
            *o = self.f64(null_is_nan)?;
        }
        self.eat(b']')?;
        Some(out)
    }

    /// A JSON integer `-?(0|[1-9][0-9]*)` of at most 18 digits; `-0` is left to serde (it
    /// reads it as a float, which an integer field refuses).
    fn int(&mut self) -> Option<i64> {
        let negative = self.eat(b'-').is_some();
        let start = self.i;
        let mut v: i64 = 0;
        match self.peek()? {
            b'0' => self.i += 1,
            b'1'..=b'9' => {
                while let Some(c @ b'0'..=b'9') = self.peek() {
                    self.i += 1;
                    if self.i - start > 18 {
                        return None;
                    }
                    v = v * 10 + i64::from(c - b'0');
                }
            }
            _ => return None,
        }
        if matches!(self.peek(), Some(b'.' | b'e' | b'E')) || (negative && v == 0) {
            return None;
        }
        Some(if negative { -v } else { v })
    }

    fn bool(&mut self) -> Option<bool> {
        match self.peek()? {
            b't' => self.lit(b"true").map(|()| true),
            b'f' => self.lit(b"false").map(|()| false),
            _ => None,
        }
    }

    /// Skips a scalar (number, `null`, `true`, `false`, a plain string) or a flat array of
    /// scalars; anything else (an object, a nested array) is left to serde.
    fn skip(&mut self) -> Option<()> {
        if self.eat(b'[').is_some() {
            if self.eat(b']').is_some() {
                return Some(());
            }
            loop {
                self.scalar()?;
                if self.eat(b']').is_some() {
                    return Some(());
                }
                self.eat(b',')?;
            }
        }
        self.scalar()
    }

    fn scalar(&mut self) -> Option<()> {
        match self.peek()? {
            b'"' => self.plain_string().map(drop),
            b't' | b'f' => self.bool().map(drop),
            b'n' => self.lit(b"null"),
            _ => self.number().map(drop),
        }
    }
}

/// A number's text taken apart: `±mantissa · 10^exponent` (the mantissa wraps beyond 19
/// digits; `digits` counts every digit, leading zeros included).
struct Number {
    negative: bool,
    mantissa: u64,
    digits: usize,
    exponent: i64,
}

/// The leading zeros of a number's digits (`-0.000123` has four), which its mantissa does not
/// hold: the digits before the first nonzero one, the decimal point skipped.
fn leading_zeros(text: &[u8]) -> usize {
    let mut zeros = 0;
    for &c in text {
        match c {
            b'0' => zeros += 1,
            b'-' | b'.' => {}
            _ => break,
        }
    }
    zeros
}

/// Reads decimal digits from `i` into `mantissa` (wrapping: exact up to 19 digits); returns
/// the index after them.
fn digits(b: &[u8], mut i: usize, mantissa: &mut u64) -> usize {
    // Eight at a time where eight digits follow (fast_float's SWAR), then one at a time.
    while let Some(eight) = b.get(i..i + 8) {
        let mut v = u64::from_le_bytes([
            eight[0], eight[1], eight[2], eight[3], eight[4], eight[5], eight[6], eight[7],
        ]);
        let all_digits = (v & 0xF0F0_F0F0_F0F0_F0F0) == 0x3030_3030_3030_3030
            && (v.wrapping_add(0x0606_0606_0606_0606) & 0xF0F0_F0F0_F0F0_F0F0)
                == 0x3030_3030_3030_3030;
        if !all_digits {
            break;
        }
        v -= 0x3030_3030_3030_3030;
        v = v.wrapping_mul(10).wrapping_add(v >> 8);
        v = ((v & 0x0000_00FF_0000_00FF)
            .wrapping_mul(100 + (1_000_000 << 32))
            .wrapping_add(((v >> 16) & 0x0000_00FF_0000_00FF).wrapping_mul(1 + (10_000 << 32))))
            >> 32;
        *mantissa = mantissa.wrapping_mul(100_000_000).wrapping_add(v);
        i += 8;
    }
    while let Some(&c) = b.get(i) {
        let d = c.wrapping_sub(b'0');
        if d > 9 {
            break;
        }
        *mantissa = mantissa.wrapping_mul(10).wrapping_add(u64::from(d));
        i += 1;
    }
    i
}

/// `m · 10^e` correctly rounded (to nearest, ties to even), or `None` where this does not
/// handle it (std's parser then does). Three exact ways: Clinger's (`m < 2⁵³`, `|e| ≤ 22`: both
/// operands exact, one rounding); `e ≥ 0` up to 19, where `m · 10^e` is an exact `u128`
/// rounded here; `e` down to −21, where `m·2^s / 10^−e` is an exact `u128` division whose
/// quotient has at least 57 bits and whose remainder decides the ties.
fn decimal_to_f64(m: u64, e: i64) -> Option<f64> {
    if m == 0 {
        return Some(0.0);
    }
    if m < (1 << 53) && (-22..=22).contains(&e) {
        let x = m as f64;
        let p = POW10[e.unsigned_abs() as usize];
        return Some(if e < 0 { x / p } else { x * p });
    }
    if (0..=19).contains(&e) {
        return round_u128(u128::from(m) * 10u128.pow(e as u32), false, 0);
    }
    if (-21..0).contains(&e) {
        let d = 10u128.pow(e.unsigned_abs() as u32);
        let s = u128::from(m).leading_zeros();
        let n = u128::from(m) << s;
        // One division: the remainder's test by a multiplication.
        let q = n / d;
        return round_u128(q, q * d != n, -(s as i32));
    }
    None
}

/// `q · 2^p2` rounded to 53 bits, `sticky` when the exact value is a little above `q · 2^p2`
/// (a remainder below one unit of `q`); `None` unless `q` has at least 54 bits and the result
/// is a normal number.
fn round_u128(q: u128, sticky: bool, p2: i32) -> Option<f64> {
    let bits = 128 - q.leading_zeros();
    if bits < 54 {
        return None;
    }
    let mut drop = bits - 53;
    let mut mant = (q >> drop) as u64;
    let rest = q & ((1u128 << drop) - 1);
    let half = 1u128 << (drop - 1);
    if rest > half || (rest == half && (sticky || mant & 1 == 1)) {
        mant += 1;
        if mant == 1 << 53 {
            mant >>= 1;
            drop += 1;
        }
    }
    let p = p2 + drop as i32;
    // mant in [2^52, 2^53): the result's binary exponent is p + 52.
    if !(-1022..=1023).contains(&(p + 52)) || !(-1022..=1023).contains(&p) {
        return None;
    }
    let scale = f64::from_bits(((p + 1023) as u64) << 52);
    Some(mant as f64 * scale)
}

/// Sets a field once; a second value (a duplicate key, which serde refuses) gives `None`.
fn once<T>(slot: &mut Option<T>, v: T) -> Option<()> {
    slot.is_none().then(|| *slot = Some(v))
}

fn i16s(f: &mut Fields<'_>) -> Option<[i16; 3]> {
    f.eat(b'[')?;
    let mut out = [0i16; 3];
    for (k, o) in out.iter_mut().enumerate() {
        if k > 0 {
            f.eat(b',')?;
        }
        *o = i16::try_from(f.int()?).ok()?;
    }
    f.eat(b']')?;
    Some(out)
}

/// A `/mag` message (`adsim.MagneticField`), or `None`: take serde_json.
pub(crate) fn mag(b: &[u8]) -> Option<MagMessage> {
    let mut f = Fields::new(b)?;
    let (mut field, mut counts, mut saturated) = (None, None, None);
    const ORDER: [&[u8]; 3] = [b"field_nt", b"counts", b"saturated"];
    let mut k = 0;
    while let Some(key) = f.next_key(ORDER[k.min(2)])? {
        k += 1;
        match key {
            b"field_nt" => once(&mut field, f.f64s::<3>(true)?)?,
            b"counts" => once(&mut counts, i16s(&mut f)?)?,
            b"saturated" => once(&mut saturated, f.bool()?)?,
            _ => f.skip()?,
        }
    }
    Some(MagMessage {
        field_nt: field?,
        counts: counts?,
        saturated: saturated?,
    })
}

/// An `/imu` message (`adsim.Imu`), or `None`: take serde_json.
pub(crate) fn imu(b: &[u8]) -> Option<ImuMessage> {
    let mut f = Fields::new(b)?;
    let (mut rate, mut force, mut temperature, mut counter) = (None, None, None, None);
    const ORDER: [&[u8]; 4] = [
        b"rate_rps",
        b"specific_force_mps2",
        b"temperature_c",
        b"counter",
    ];
    let mut k = 0;
    while let Some(key) = f.next_key(ORDER[k.min(3)])? {
        k += 1;
        match key {
            b"rate_rps" => once(&mut rate, f.f64s::<3>(true)?)?,
            b"specific_force_mps2" => once(&mut force, f.f64s::<3>(true)?)?,
            b"temperature_c" => once(&mut temperature, f.f64(true)?)?,
            b"counter" => once(&mut counter, u16::try_from(f.int()?).ok()?)?,
            _ => f.skip()?,
        }
    }
    Some(ImuMessage {
        rate_rps: rate?,
        specific_force_mps2: force?,
        temperature_c: temperature?,
        counter: counter?,
    })
}

/// The `quaternion_wxyz` of a `/truth/attitude` message (four numbers; a missing or `null`
/// quaternion, or `null` in it, gives `None`: take serde_json).
pub(crate) fn truth_quaternion(b: &[u8]) -> Option<[f64; 4]> {
    let mut f = Fields::new(b)?;
    let mut q = None;
    const ORDER: [&[u8]; 7] = [
        b"heading_deg",
        b"pitch_deg",
        b"quaternion_wxyz",
        b"rate_rps",
        b"roll_deg",
        b"sample_time_ns",
        b"specific_force_mps2",
    ];
    let mut k = 0;
    while let Some(key) = f.next_key(ORDER[k.min(6)])? {
        k += 1;
        match key {
            b"quaternion_wxyz" => once(&mut q, f.f64s::<4>(false)?)?,
            _ => f.skip()?,
        }
    }
    q
}

/// The base64 text of an `adsim.RawBytes` message (`/…/raw`, `/…/tx`) in the writer's shape,
/// `{"data":"…"}` with nothing but the base64 alphabet (`A–Z a–z 0–9 + / =`) inside the
/// string: there serde_json's borrowed `data` is exactly these bytes (no escapes, no control
/// characters, ASCII). Anything else gives `None`: take serde_json.
pub(crate) fn raw_base64(b: &[u8]) -> Option<&[u8]> {
    let text = b.strip_prefix(br#"{"data":""#)?.strip_suffix(br#""}"#)?;
    text.iter()
        .all(|&c| c.is_ascii_alphanumeric() || c == b'+' || c == b'/' || c == b'=')
        .then_some(text)
}

/// True when `b` is one JSON value in the writer's compact form — no whitespace, strings of
/// printable ASCII without escapes, numbers of the JSON grammar, objects and arrays nested at
/// most [`PLAIN_DEPTH`] deep — so that serde_json reads it as JSON (`IgnoredAny`: serde_json
/// only checks a number's grammar when it ignores it) and it is ASCII, hence UTF-8. `false`
/// is no answer (whitespace, an escape, a byte beyond ASCII, bad JSON, …): take serde_json.
pub(crate) fn plain_json(b: &[u8]) -> bool {
    let mut v = Plain { b, i: 0, depth: 0 };
    v.value() && v.i == b.len()
}

/// The deepest nesting [`plain_json`] answers for (serde_json's limit is 128).
pub(crate) const PLAIN_DEPTH: u32 = 64;

/// The cursor of [`plain_json`].
struct Plain<'a> {
    b: &'a [u8],
    i: usize,
    depth: u32,
}

impl Plain<'_> {
    fn peek(&self) -> Option<u8> {
        self.b.get(self.i).copied()
    }

    fn eat(&mut self, c: u8) -> bool {
        let hit = self.peek() == Some(c);
        self.i += usize::from(hit);
        hit
    }

    fn value(&mut self) -> bool {
        match self.peek() {
            Some(b'{') => self.nested(b'}', true),
            Some(b'[') => self.nested(b']', false),
            Some(b'"') => self.string(),
            Some(b't') => self.lit(b"true"),
            Some(b'f') => self.lit(b"false"),
            Some(b'n') => self.lit(b"null"),
            Some(b'-' | b'0'..=b'9') => self.number(),
            _ => false,
        }
    }

    /// An object (`keyed`) or an array, at its opening bracket.
    fn nested(&mut self, close: u8, keyed: bool) -> bool {
        if self.depth >= PLAIN_DEPTH {
            return false;
        }
        self.depth += 1;
        self.i += 1;
        if !self.eat(close) {
            loop {
                let member = if keyed {
                    self.peek() == Some(b'"') && self.string() && self.eat(b':') && self.value()
                } else {
                    self.value()
                };
                if !member {
                    return false;
                }
                if self.eat(close) {
                    break;
                }
                if !self.eat(b',') {
                    return false;
                }
            }
        }
        self.depth -= 1;
        true
    }

    /// A string at its opening quote: printable ASCII, no escapes.
    fn string(&mut self) -> bool {
        self.i += 1;
        while let Some(c) = self.peek() {
            self.i += 1;
            match c {
                b'"' => return true,
                b'\\' => return false,
                0x20..=0x7e => {}
                _ => return false,
            }
        }
        false
    }

    fn lit(&mut self, word: &[u8]) -> bool {
        let hit = self.b.get(self.i..self.i + word.len()) == Some(word);
        if hit {
            self.i += word.len();
        }
        hit
    }

    /// `-? (0 | [1-9][0-9]*) (. [0-9]+)? ([eE] [+-]? [0-9]+)?`
    fn number(&mut self) -> bool {
        self.eat(b'-');
        match self.peek() {
            Some(b'0') => self.i += 1,
            Some(b'1'..=b'9') => self.digits(),
            _ => return false,
        }
        if self.eat(b'.') {
            if !self.peek().is_some_and(|c| c.is_ascii_digit()) {
                return false;
            }
            self.digits();
        }
        if self.eat(b'e') || self.eat(b'E') {
            if !self.eat(b'+') {
                self.eat(b'-');
            }
            if !self.peek().is_some_and(|c| c.is_ascii_digit()) {
                return false;
            }
            self.digits();
        }
        true
    }

    fn digits(&mut self) {
        while self.peek().is_some_and(|c| c.is_ascii_digit()) {
            self.i += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use proptest::prelude::*;

    #[derive(serde::Deserialize)]
    struct TruthAttitude {
        quaternion_wxyz: Option<[f64; 4]>,
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    fn mag_agrees(b: &[u8]) -> Result<bool, TestCaseError> {
        let fast = mag(b);
        let serde = serde_json::from_slice::<MagMessage>(b).ok();
        if let Some(m) = fast {
            let s = serde.ok_or_else(|| {
                TestCaseError::fail(format!("fast path read what serde refuses: {b:?}"))
            })?;
            prop_assert!(
                same_bits(&m.field_nt, &s.field_nt),
                "{:?}",
                String::from_utf8_lossy(b)
            );
            prop_assert_eq!(m.counts, s.counts);
            prop_assert_eq!(m.saturated, s.saturated);
        }
        Ok(fast.is_some())
    }

    fn imu_agrees(b: &[u8]) -> Result<bool, TestCaseError> {
        let fast = imu(b);
        let serde = serde_json::from_slice::<ImuMessage>(b).ok();
        if let Some(m) = fast {
            let s = serde.ok_or_else(|| {
                TestCaseError::fail(format!("fast path read what serde refuses: {b:?}"))
            })?;
            prop_assert!(same_bits(&m.rate_rps, &s.rate_rps));
            prop_assert!(same_bits(&m.specific_force_mps2, &s.specific_force_mps2));
            prop_assert!(same_bits(&[m.temperature_c], &[s.temperature_c]));
            prop_assert_eq!(m.counter, s.counter);
        }
        Ok(fast.is_some())
    }

    fn truth_agrees(b: &[u8]) -> Result<bool, TestCaseError> {
        let fast = truth_quaternion(b);
        let serde = serde_json::from_slice::<TruthAttitude>(b).ok();
        if let Some(q) = fast {
            let s = serde
                .and_then(|t| t.quaternion_wxyz)
                .ok_or_else(|| TestCaseError::fail("fast path read what serde refuses"))?;
            prop_assert!(same_bits(&q, &s));
        }
        Ok(fast.is_some())
    }

    /// Any f64 bit pattern (NaN and the infinities are written as `null` by serde_json).
    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            any::<u64>().prop_map(f64::from_bits),
            -1e5f64..1e5,
            (-1e3f64..1e3).prop_map(|x| (x * 1e4).round() / 1e4),
            Just(0.0),
            Just(-0.0),
            Just(f64::MIN_POSITIVE),
            Just(5e-324),
            Just(f64::MAX),
        ]
    }

    #[derive(serde::Deserialize)]
    struct RawBytes<'a> {
        #[serde(borrow)]
        data: std::borrow::Cow<'a, str>,
    }

    /// `plain_json` says yes only where serde_json reads JSON and the text is UTF-8.
    #[test]
    fn plain_json_answers_only_for_serdes_json() {
        let deep_ok = format!("{}1{}", "[".repeat(64), "]".repeat(64));
        let too_deep = format!("{}1{}", "[".repeat(65), "]".repeat(65));
        let yes = [
            &br#"{"a":1,"b":[1.5,-2e-3,3E+4,0,-0.0],"c":{"d":null,"e":true,"f":false},"g":"x y"}"#
                [..],
            br#"[]"#,
            br#"{}"#,
            br#""s""#,
            br#"-0"#,
            br#"1e999"#,
            br#"{"a":1,"a":2}"#,
            br#"{"sample_time_ns":1317219253000000000,"quaternion_wxyz":[0.9,0.1,-0.2,0.3]}"#,
            deep_ok.as_bytes(),
        ];
        for c in yes {
            assert!(plain_json(c), "{}", String::from_utf8_lossy(c));
        }
        let no = [
            &br#"{"a": 1}"#[..],
            br#" 1"#,
            br#"1 "#,
            br#"{"a":1,}"#,
            br#"[1,]"#,
            br#"[01]"#,
            br#"[1.]"#,
            br#"[.5]"#,
            br#"[1e]"#,
            br#"[+1]"#,
            br#"[-]"#,
            br#"["a"b"]"#,
            br#"["a
b"]"#,
            b"[\"a\tb\"]",
            b"[\"\xc3\xa9\"]",
            b"[\"\xff\"]",
            br#"{1:2}"#,
            br#"{"a"}"#,
            br#"[nul]"#,
            br#"[truex]"#,
            br#"NaN"#,
            br#""#,
            br#"[1][2]"#,
            too_deep.as_bytes(),
        ];
        for c in no {
            assert!(!plain_json(c), "{}", String::from_utf8_lossy(c));
        }
        // Wherever it says yes, serde_json reads JSON and the text is UTF-8.
        for c in yes.iter().chain(no.iter()) {
            if plain_json(c) {
                assert!(serde_json::from_slice::<serde::de::IgnoredAny>(c).is_ok());
                assert!(std::str::from_utf8(c).is_ok());
            }
        }
    }

    /// The raw channels' fast path gives serde's string where it answers, and answers on the
    /// writer's own messages.
    #[test]
    fn raw_base64_is_serdes_string_or_none() {
        use base64::Engine as _;
        let mut rng_bytes: Vec<u8> = Vec::new();
        for n in 0..300u32 {
            rng_bytes.push((n.wrapping_mul(2_654_435_761) >> 13) as u8);
            let b64 = base64::engine::general_purpose::STANDARD.encode(&rng_bytes);
            let msg = serde_json::to_vec(&crate::run::schema::RawBytesJson { data: b64.clone() })
                .unwrap();
            assert_eq!(raw_base64(&msg), Some(b64.as_bytes()), "the writer's shape");
        }
        let cases = [
            &br#"{"data":""}"#[..],
            br#"{"data":"QUJD"}"#,
            br#"{"data":"QU\/D"}"#,
            br#"{"data":"QUB"}"#,
            br#"{"data":"Q"U"}"#,
            br#"{ "data":"QUJD"}"#,
            br#"{"data":"QUJD"} "#,
            br#"{"data":"QUJD","data":"QUJD"}"#,
            br#"{"data":"QUJD","x":1}"#,
            br#"{"data":"QU JD"}"#,
            b"{\"data\":\"QU\tJD\"}",
            b"{\"data\":\"QU\xc3\xa9\"}",
            b"{\"data\":\"QU\xff\"}",
            br#"{"data":"QUJD"#,
            br#"{"data":null}"#,
            br#"{"data":"====="}"#,
            br#"{"dat":"QUJD"}"#,
        ];
        for c in cases {
            if let Some(fast) = raw_base64(c) {
                let serde: RawBytes<'_> = serde_json::from_slice(c).unwrap();
                assert_eq!(
                    fast,
                    serde.data.as_bytes(),
                    "{:?}",
                    String::from_utf8_lossy(c)
                );
            }
        }
        assert!(raw_base64(br#"{"data":"QU\/D"}"#).is_none());
        assert!(raw_base64(br#"{"data":"QUJD","x":1}"#).is_none());
    }

    #[test]
    fn hand_made_inputs_take_the_fast_path_or_serde() {
        let ok = [
            &br#"{"field_nt":[1.0,-2.5e-7,3],"counts":[1,-2,3],"saturated":false}"#[..],
            br#"{"field_nt":[null,0,-0],"counts":[0,0,0],"saturated":true}"#,
            br#"{"saturated":true,"counts":[0,32767,-32768],"extra":[1,"a",null,true],"field_nt":[1E5,1e+5,0.1]}"#,
            br#"{"field_nt":[12345678901234567890123,0.000000000000000000000000001,1.7976931348623157e308],"counts":[0,0,0],"saturated":false}"#,
        ];
        for b in ok {
            assert!(mag_agrees(b).unwrap(), "{}", String::from_utf8_lossy(b));
        }
        let refused = [
            &br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3],"saturated":false} "#[..],
            br#"{ "field_nt":[1.0,2.0,3.0],"counts":[1,2,3],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0],"counts":[1,2,3],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3.0,4.0],"counts":[1,2,3],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,32768],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,-0],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3.0],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3],"saturated":false,"saturated":true}"#,
            br#"{"field_nt":[1.0,2.0,1e309],"counts":[1,2,3],"saturated":false}"#,
            br#"{"field_nt":[01,2.0,3.0],"counts":[1,2,3],"saturated":false}"#,
            br#"{"field_nt":[1.,2.0,3.0],"counts":[1,2,3],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3e],"counts":[1,2,3],"saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3],"saturated":false,"x":{"a":1}}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3],"saturated":false,"x\u0041":1}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3]}"#,
            // A key's opening quote damaged: the expected key must not be matched past it.
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3],0saturated":false}"#,
            br#"{"field_nt":[1.0,2.0,3.0],"counts":[1,2,3],"saturated":false"#,
            b"",
            b"{",
        ];
        for b in refused {
            assert!(!mag_agrees(b).unwrap(), "{}", String::from_utf8_lossy(b));
        }
        assert!(imu_agrees(
            br#"{"rate_rps":[0.1,0.2,0.3],"specific_force_mps2":[0,0,-9.8],"temperature_c":null,"counter":65535}"#
        )
        .unwrap());
        assert!(!imu_agrees(
            br#"{"rate_rps":[0.1,0.2,0.3],"specific_force_mps2":[0,0,-9.8],"temperature_c":null,"counter":65536}"#
        )
        .unwrap());
        assert!(truth_agrees(br#"{"heading_deg":79.261923,"pitch_deg":-0.0,"quaternion_wxyz":[0.7701686779,0.0,0.0,0.6378402681],"rate_rps":[0.0,0.0,0.0],"roll_deg":0.0,"sample_time_ns":1317219255012940212,"specific_force_mps2":[0.0,0.0,-9.786469]}"#).unwrap());
        assert!(!truth_agrees(br#"{"quaternion_wxyz":[null,0.0,0.0,1.0]}"#).unwrap());
        assert!(!truth_agrees(br#"{"quaternion_wxyz":null}"#).unwrap());
        assert!(!truth_agrees(br#"{"roll_deg":0.0}"#).unwrap());
    }

    /// The number parser gives `str::parse::<f64>`'s bits on every text of a valid JSON
    /// number: the writer's shortest texts of any bit pattern, the magnetometer's 17-digit
    /// values, fixed-point texts with up to 30 decimals (leading zeros, more than 19
    /// significant digits), exponents, subnormals and halfway cases.
    #[test]
    fn numbers_read_as_std_parses_them() {
        fn check(text: &str) {
            let want = text.parse::<f64>().unwrap();
            // At the input's end and followed by more (digits are read eight at a time only
            // where eight bytes follow).
            for b in [text.to_owned(), format!("{text},0,0,0,0,0]")] {
                let mut f = Fields {
                    b: b.as_bytes(),
                    i: 0,
                    first: true,
                };
                let got = f.f64(false);
                if want.is_finite() {
                    assert_eq!(got.map(f64::to_bits), Some(want.to_bits()), "{text}");
                    assert_eq!(f.i, text.len(), "{text}");
                } else {
                    assert_eq!(got, None, "{text}");
                }
            }
        }
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..20_000 {
            let bits = next();
            let x = f64::from_bits(bits);
            if x.is_finite() {
                check(&serde_json::to_string(&x).unwrap());
                check(&format!("{x:e}"));
            }
            // Magnitudes of the sensors' values (nT, m/s², rad/s) and far below.
            let scale = 10f64.powi((bits >> 56) as i32 % 40 - 30);
            let y = (bits as f64 / u64::MAX as f64 - 0.5) * scale;
            check(&serde_json::to_string(&y).unwrap());
            let decimals = (bits >> 8) as usize % 31;
            check(&format!("{y:.decimals$}"));
            check(&format!("{y:.decimals$e}"));
            // The magnetometer's counts times its scale: 17-digit texts.
            let counts = (bits % 65_536) as f64 - 32_768.0;
            check(&serde_json::to_string(&(counts * 20.0 / 3.0)).unwrap());
            check(&serde_json::to_string(&(counts * 6.667)).unwrap());
            // 19 digits over a large power of ten: a quotient of few bits beyond the 53 kept,
            // where the remainder decides the ties.
            let m = 1_000_000_000_000_000_000 + bits % 9_000_000_000_000_000_000;
            check(&format!("{m}e-{}", 15 + bits % 7));
            check(&format!("0.00{m}"));
        }
        for text in [
            "0",
            "-0",
            "0.0",
            "-0.0",
            "1",
            "-1",
            "5e-324",
            "4.9406564584124654e-324",
            "2.4703282292062327e-324",
            "2.4703282292062328e-324",
            "1e-310",
            "2.2250738585072011e-308",
            "2.2250738585072014e-308",
            "1.7976931348623157e308",
            "1.7976931348623159e308",
            "1e309",
            "9007199254740992",
            "9007199254740993",
            "9007199254740993.0",
            "9007199254740994",
            "9007199254740995",
            "18446744073709551615",
            "18446744073709551616",
            "0.000000000000000000001",
            "0.00000000000000000000123456789",
            "1.00000000000000011102230246251565404236316680908203125",
            "1.00000000000000011102230246251565404236316680908203124",
            "0.0033556853808906144",
            "-0.0001597945419471721",
            "-21613.333333333336",
            "29.923222656249997",
            "-10.448315627002776",
            "1E22",
            "1e23",
            "1e-22",
            "1e-23",
            "123456789012345678901234567890",
            "0.1e1",
            "10e-1",
            "1e+0",
            "0E-5",
        ] {
            check(text);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        /// What the writer produces always takes the fast path and reads the same numbers.
        #[test]
        fn the_writers_messages_read_as_serde_reads_them(
            f in proptest::array::uniform3(any_f64()),
            w in proptest::array::uniform3(any_f64()),
            t in any_f64(),
            counts in proptest::array::uniform3(any::<i16>()),
            counter in any::<u16>(),
            saturated in any::<bool>(),
            q in proptest::array::uniform4(-1.0f64..1.0),
        ) {
            let m = MagMessage { field_nt: f, counts, saturated };
            prop_assert!(mag_agrees(&serde_json::to_vec(&m).unwrap())?);
            let i = ImuMessage { rate_rps: w, specific_force_mps2: f, temperature_c: t, counter };
            prop_assert!(imu_agrees(&serde_json::to_vec(&i).unwrap())?);
            let truth = serde_json::json!({
                "heading_deg": t, "pitch_deg": -0.0, "quaternion_wxyz": q, "rate_rps": w,
                "roll_deg": 0.0, "sample_time_ns": 1_317_219_255_012_940_212_i64,
                "specific_force_mps2": [0.0, 0.0, -9.786469],
            });
            prop_assert!(truth_agrees(&serde_json::to_vec(&truth).unwrap())?);
        }

        /// A damaged message never reads differently from serde: the fast path either agrees
        /// or leaves it to serde.
        #[test]
        fn damaged_messages_never_read_differently(
            f in proptest::array::uniform3(any_f64()),
            counts in proptest::array::uniform3(any::<i16>()),
            edits in proptest::collection::vec((any::<proptest::sample::Index>(), prop_oneof![
                Just(b'0'), Just(b'9'), Just(b'-'), Just(b'+'), Just(b'.'), Just(b'e'),
                Just(b','), Just(b'['), Just(b']'), Just(b'"'), Just(b' '), Just(b'n'),
                any::<u8>(),
            ], 0..3u8), 1..4),
        ) {
            let m = MagMessage { field_nt: f, counts, saturated: false };
            let mut b = serde_json::to_vec(&m).unwrap();
            for (at, byte, op) in edits {
                let k = at.index(b.len() + 1);
                match op {
                    0 if k < b.len() => b[k] = byte,
                    1 => b.insert(k, byte),
                    _ if k < b.len() => { b.remove(k); }
                    _ => {}
                }
            }
            mag_agrees(&b)?;
            imu_agrees(&b)?;
            truth_agrees(&b)?;
        }

        /// Number texts of every shape (long significands, exponents at the fast path's
        /// edges, leading zeros in the fraction) parse to serde's value.
        #[test]
        fn numbers_parse_to_serdes_value(
            int in "-?(0|[1-9][0-9]{0,24})",
            frac in proptest::option::of("[0-9]{1,25}"),
            exp in proptest::option::of((prop_oneof![Just("e"), Just("E")], prop_oneof![Just(""), Just("+"), Just("-")], 0u32..400)),
        ) {
            let mut text = int.clone();
            if let Some(fr) = frac { text.push('.'); text.push_str(&fr); }
            if let Some((e, s, v)) = exp { text.push_str(e); text.push_str(s); text.push_str(&v.to_string()); }
            let b = format!(r#"{{"field_nt":[{text},{text},1],"counts":[0,0,0],"saturated":false}}"#);
            mag_agrees(b.as_bytes())?;
        }
    }
}

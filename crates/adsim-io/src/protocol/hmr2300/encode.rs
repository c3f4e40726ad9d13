//! Sample → bytes, exactly as the unit sends them (for the emulator, tests and fuzz seeds).

use super::MagSample;
use super::decode::{ASCII_FRAME_LEN, BINARY_FRAME_LEN};

/// One 28-byte ASCII line: for each axis a sign (`-` or space), five digits with leading zeros
/// sent as spaces and a comma after the thousands (`- 4,030`), two spaces; then CR.
///
/// How the unit prints values below 1000 is unconfirmed (protocols.md §1.4); this encoder keeps
/// the comma and blanks every leading zero (`   ,500` for 500, `   ,  0` for 0). The decoder
/// accepts that, `  0,500` and `00,500`.
pub fn encode_ascii(sample: &MagSample) -> [u8; ASCII_FRAME_LEN] {
    let mut out = [b' '; ASCII_FRAME_LEN];
    for (axis, &value) in sample.counts.iter().enumerate() {
        let field = &mut out[axis * 9..axis * 9 + 7];
        field[0] = if value < 0 { b'-' } else { b' ' };
        let magnitude = u32::from(value.unsigned_abs());
        let digits = [
            magnitude / 10_000 % 10,
            magnitude / 1_000 % 10,
            magnitude / 100 % 10,
            magnitude / 10 % 10,
            magnitude % 10,
        ];
        let slots = [1usize, 2, 4, 5, 6];
        let mut leading = true;
        for (i, (&d, &slot)) in digits.iter().zip(slots.iter()).enumerate() {
            if d != 0 || i == digits.len() - 1 {
                leading = false;
            }
            // d < 10, so the cast cannot truncate.
            field[slot] = if leading { b' ' } else { b'0' + d as u8 };
        }
        field[3] = b',';
    }
    out[ASCII_FRAME_LEN - 1] = b'\r';
    out
}

/// One 7-byte binary frame: X, Y, Z as big-endian two's complement int16, then CR.
pub fn encode_binary(sample: &MagSample) -> [u8; BINARY_FRAME_LEN] {
    let [x, y, z] = sample.counts.map(i16::to_be_bytes);
    [x[0], x[1], y[0], y[1], z[0], z[1], b'\r']
}

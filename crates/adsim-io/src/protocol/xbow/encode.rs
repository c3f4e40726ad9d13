//! Packets and replies → bytes, exactly as the unit sends them.

use super::{HEADER, ImuPacket, PACKET_LEN, XbowError, checksum};

/// The 18 bytes of a packet: 0xFF, eight big-endian words, checksum.
pub fn encode_packet(p: &ImuPacket) -> [u8; PACKET_LEN] {
    let mut out = [0u8; PACKET_LEN];
    out[0] = HEADER;
    let words = [
        p.rate_raw[0] as u16,
        p.rate_raw[1] as u16,
        p.rate_raw[2] as u16,
        p.accel_raw[0] as u16,
        p.accel_raw[1] as u16,
        p.accel_raw[2] as u16,
        p.temp_raw,
        p.counter,
    ];
    for (i, w) in words.iter().enumerate() {
        out[1 + 2 * i..3 + 2 * i].copy_from_slice(&w.to_be_bytes());
    }
    out[PACKET_LEN - 1] = checksum(&out[1..PACKET_LEN - 1]);
    out
}

/// The 6-byte reply to `S`: 0xFF, the 32-bit serial number MSB first, checksum.
pub fn encode_serial_number(serial: u32) -> [u8; 6] {
    let b = serial.to_be_bytes();
    [HEADER, b[0], b[1], b[2], b[3], checksum(&b)]
}

/// The reply to `v`: 0xFF, the version text, checksum. Returns the bytes written.
pub fn encode_version(text: &[u8], out: &mut [u8]) -> Result<usize, XbowError> {
    let needed = text.len() + 2;
    let slot = out
        .get_mut(..needed)
        .ok_or(XbowError::BufferTooSmall { needed })?;
    slot[0] = HEADER;
    slot[1..needed - 1].copy_from_slice(text);
    slot[needed - 1] = checksum(text);
    Ok(needed)
}

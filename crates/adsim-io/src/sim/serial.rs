//! What a host's serial reads make of a device's output: bytes paced at the baud rate, read in
//! chunks of whatever has arrived when the read returns.

use rand::{Rng, rngs::StdRng};

/// One frame as the device sends it.
#[derive(Clone, Debug)]
pub struct Frame<T> {
    /// When the device starts sending it (ns since the Unix epoch).
    pub t_start_ns: i64,
    /// The bytes.
    pub bytes: Vec<u8>,
    /// What to emit once the frame has been read completely (truth).
    pub payload: Option<T>,
}

/// One read: the bytes it returned, its time, and the payloads of the frames it completed.
#[derive(Clone, Debug)]
pub struct Chunk<T> {
    /// Host receive time (ns).
    pub t_ns: i64,
    /// Bytes read.
    pub bytes: Vec<u8>,
    /// Payloads of frames whose last byte is in this chunk.
    pub completed: Vec<T>,
}

/// Time of one byte on the wire: 10 bits (8N1).
pub fn byte_ns(baud: u32) -> i64 {
    (10.0e9 / f64::from(baud.max(1))).round() as i64
}

/// Read latency after the first byte arrives: a USB serial adapter delivers what it has when its
/// latency timer (up to 16 ms) expires or its packet fills, then the scheduler adds a little;
/// now and then a long stall makes a chunk span several frames.
fn read_latency_ns(rng: &mut StdRng) -> i64 {
    let ms = if rng.random_bool(0.02) {
        rng.random_range(20.0..60.0)
    } else {
        rng.random_range(1.0..16.0)
    };
    (ms * 1e6) as i64
}

/// Chunks the frames of one device as a host read loop would. Frames that would overlap on the
/// wire are delayed to follow the previous one.
pub fn chunk_frames<T>(frames: Vec<Frame<T>>, baud: u32, rng: &mut StdRng) -> Vec<Chunk<T>> {
    let per_byte = byte_ns(baud);
    // Arrival time of each byte, and which frame it ends (if it is a frame's last byte).
    let mut arrivals: Vec<(i64, u8, Option<usize>)> = Vec::new();
    let mut payloads: Vec<Option<T>> = Vec::with_capacity(frames.len());
    let mut line_free_ns = i64::MIN;
    for (k, f) in frames.into_iter().enumerate() {
        let start = f.t_start_ns.max(line_free_ns);
        let n = f.bytes.len();
        for (i, b) in f.bytes.into_iter().enumerate() {
            let t = start + (i as i64 + 1) * per_byte;
            arrivals.push((t, b, (i + 1 == n).then_some(k)));
        }
        line_free_ns = start + n as i64 * per_byte;
        payloads.push(f.payload);
    }
    let mut chunks = Vec::new();
    let mut i = 0;
    while let Some(&(t_first, _, _)) = arrivals.get(i) {
        let t_read = t_first + read_latency_ns(rng);
        let mut bytes = Vec::new();
        let mut completed = Vec::new();
        while let Some(&(t, b, end)) = arrivals.get(i) {
            if t > t_read {
                break;
            }
            bytes.push(b);
            if let Some(k) = end
                && let Some(p) = payloads.get_mut(k).and_then(Option::take)
            {
                completed.push(p);
            }
            i += 1;
        }
        chunks.push(Chunk {
            t_ns: t_read,
            bytes,
            completed,
        });
    }
    chunks
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn chunks_keep_every_byte_in_order_and_complete_each_frame_once() {
        let mut rng = StdRng::seed_from_u64(7);
        let frames: Vec<Frame<usize>> = (0..500)
            .map(|k| Frame {
                t_start_ns: k * 20_000_000,
                bytes: vec![(k % 251) as u8; 28],
                payload: Some(k as usize),
            })
            .collect();
        let chunks = chunk_frames(frames, 19_200, &mut rng);
        let all: Vec<u8> = chunks
            .iter()
            .flat_map(|c| c.bytes.iter().copied())
            .collect();
        assert_eq!(all.len(), 500 * 28);
        assert!(
            all.chunks(28)
                .enumerate()
                .all(|(k, f)| f.iter().all(|&b| b == (k % 251) as u8))
        );
        let done: Vec<usize> = chunks
            .iter()
            .flat_map(|c| c.completed.iter().copied())
            .collect();
        assert_eq!(done, (0..500).collect::<Vec<_>>());
        // Times increase, and a frame is complete no earlier than its last byte could arrive.
        assert!(chunks.windows(2).all(|w| w[0].t_ns < w[1].t_ns));
        // Serial reads split frames: some chunks are partial frames.
        assert!(chunks.iter().any(|c| c.bytes.len() < 28));
        assert!(
            chunks.iter().any(|c| c.bytes.len() > 28),
            "a stall gives a chunk of several frames"
        );
    }
}

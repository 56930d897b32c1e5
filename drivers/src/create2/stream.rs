//! The sensor stream (Open Interface spec, Stream and sensor packets): frames `[19][N][id][data…]…[checksum]` every 15 ms,
//! parsed from whatever pieces the serial port delivers. Header 19 also occurs inside data, so
//! the parser checks N against the requested packets, the ids and sizes in order and the checksum,
//! and on any mismatch drops one byte and looks for the next header (as libcreate does).

/// Stream frame header.
pub const HEADER: u8 = 19;

/// Size in bytes and signedness of single packet `id` (7–58), `None` for unknown ids.
pub fn packet_size(id: u8) -> Option<(usize, bool)> {
    Some(match id {
        7..=18 | 21 | 34..=38 | 45 | 52 | 53 | 58 => (1, false),
        24 => (1, true),
        19 | 20 | 23 | 39..=44 | 54..=57 => (2, true),
        22 | 25..=31 | 46..=51 => (2, false),
        32 => (1, false),
        33 => (2, false),
        _ => return None,
    })
}

/// The single packets a packet id stands for: itself, or a group's members (spec p.23).
pub fn members(id: u8) -> Option<std::ops::RangeInclusive<u8>> {
    Some(match id {
        0 => 7..=26,
        1 => 7..=16,
        2 => 17..=20,
        3 => 21..=26,
        4 => 27..=34,
        5 => 35..=42,
        6 => 7..=42,
        100 => 7..=58,
        101 => 43..=58,
        106 => 46..=51,
        107 => 54..=58,
        7..=58 => id..=id,
        _ => return None,
    })
}

/// Data bytes of packet `id` (a group: all its members).
pub fn data_size(id: u8) -> Option<usize> {
    members(id)?.map(|m| packet_size(m).map(|(n, _)| n)).sum()
}

/// One decoded frame: the value of every single packet it carried (groups expanded).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SensorFrame {
    values: Vec<(u8, i32)>,
}

impl SensorFrame {
    /// Value of single packet `id`, when the frame carried it (signed packets sign-extended).
    pub fn get(&self, id: u8) -> Option<i32> {
        self.values.iter().find(|(i, _)| *i == id).map(|(_, v)| *v)
    }
}

/// What the parser has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Frames decoded.
    pub frames: u64,
    /// Frames whose checksum did not add up.
    pub bad_checksum: u64,
    /// Candidate frames with the wrong N or ids (a 19 inside data, a changed request).
    pub bad_layout: u64,
    /// Bytes dropped while looking for a header.
    pub skipped_bytes: u64,
}

/// Parses the stream of the packets it was built for (`Default`: of no packets, a placeholder).
#[derive(Debug, Clone, Default)]
pub struct StreamParser {
    ids: Vec<u8>,
    n_bytes: usize,
    buf: Vec<u8>,
    frame: SensorFrame,
    stats: StreamStats,
}

/// A stream request the parser cannot follow.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum StreamError {
    /// Not a packet or group id of the OI.
    #[error("packet id {0} is not an OI sensor packet")]
    UnknownPacket(u8),
    /// N-bytes must fit one byte.
    #[error("the requested packets need {0} bytes per frame; a frame holds at most 255")]
    TooLong(usize),
}

impl StreamParser {
    /// A parser for the stream of `ids` (single packets or groups, in request order).
    pub fn new(ids: &[u8]) -> Result<Self, StreamError> {
        let mut n = 0;
        for &id in ids {
            n += 1 + data_size(id).ok_or(StreamError::UnknownPacket(id))?;
        }
        if n > 255 {
            return Err(StreamError::TooLong(n));
        }
        Ok(Self {
            ids: ids.to_vec(),
            n_bytes: n,
            buf: Vec::with_capacity(4 * (n + 3)),
            frame: SensorFrame { values: Vec::with_capacity(64) },
            stats: StreamStats::default(),
        })
    }

    /// Forgets a partial frame (after a reconnect); the counters stay.
    pub fn reset(&mut self) {
        self.buf.clear();
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    /// Bytes of one whole frame.
    pub fn frame_len(&self) -> usize {
        self.n_bytes + 3
    }

    /// Feeds bytes as they came off the port; `on_frame` gets every complete, valid frame.
    pub fn push(&mut self, bytes: &[u8], mut on_frame: impl FnMut(&SensorFrame)) {
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        loop {
            let rest = &self.buf[start..];
            let Some(h) = rest.iter().position(|&b| b == HEADER) else {
                self.stats.skipped_bytes += rest.len() as u64;
                start = self.buf.len();
                break;
            };
            self.stats.skipped_bytes += h as u64;
            start += h;
            let rest = &self.buf[start..];
            if rest.len() < 2 {
                break;
            }
            if usize::from(rest[1]) != self.n_bytes {
                self.stats.bad_layout += 1;
                start += 1;
                continue;
            }
            let len = self.n_bytes + 3;
            if rest.len() < len {
                break;
            }
            let frame = &rest[..len];
            if frame.iter().fold(0u8, |a, &b| a.wrapping_add(b)) != 0 {
                self.stats.bad_checksum += 1;
                start += 1;
                continue;
            }
            // The frame's values go into a buffer kept across frames: no allocation per frame.
            if decode(&self.ids, &frame[2..len - 1], &mut self.frame.values) {
                self.stats.frames += 1;
                on_frame(&self.frame);
                start += len;
            } else {
                self.stats.bad_layout += 1;
                start += 1;
            }
        }
        self.buf.drain(..start);
    }
}

/// The id/data pairs of a frame body into `values`, checked against the request `ids`.
fn decode(ids: &[u8], body: &[u8], values: &mut Vec<(u8, i32)>) -> bool {
    values.clear();
    let mut at = 0;
    for &id in ids {
        if body.get(at) != Some(&id) {
            return false;
        }
        at += 1;
        let Some(range) = members(id) else { return false };
        for m in range {
            let Some((size, signed)) = packet_size(m) else { return false };
            let Some(raw) = body.get(at..at + size) else { return false };
            let v = match (size, signed) {
                (1, false) => i32::from(raw[0]),
                (1, true) => i32::from(raw[0] as i8),
                (_, false) => i32::from(u16::from_be_bytes([raw[0], raw[1]])),
                (_, true) => i32::from(i16::from_be_bytes([raw[0], raw[1]])),
            };
            values.push((m, v));
            at += size;
        }
    }
    at == body.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The spec's stream: 7, 43, 44, 35 with bumps = left, left enc 1000, right enc −2, mode Safe.
    const VECTOR: [u8; 13] = [19, 10, 7, 2, 43, 3, 232, 44, 255, 254, 35, 2, 118];

    fn frames(p: &mut StreamParser, bytes: &[u8]) -> Vec<SensorFrame> {
        let mut got = vec![];
        p.push(bytes, |f| got.push(f.clone()));
        got
    }

    #[test]
    fn the_reference_vectors_decode() {
        let mut p = StreamParser::new(&[7, 43, 44, 35]).unwrap();
        let f = frames(&mut p, &VECTOR);
        assert_eq!(f.len(), 1);
        assert_eq!(
            (f[0].get(7), f[0].get(43), f[0].get(44), f[0].get(35)),
            (Some(2), Some(1000), Some(-2), Some(2))
        );
        // The spec's own example: [148][2][29][13] → 19 5 29 2 25 13 0 163 (decimal bytes, the
        // sum is 256). Packet 29 is 2·256 + 25 = 537; a reading of "0x0225 = 549" takes the 25
        // as hex, which the checksum rules out.
        let mut p = StreamParser::new(&[29, 13]).unwrap();
        let f = frames(&mut p, &[19, 5, 29, 2, 25, 13, 0, 163]);
        assert_eq!((f[0].get(29), f[0].get(13)), (Some(537), Some(0)));
        assert_eq!(p.stats().frames, 1);
    }

    #[test]
    fn split_reads_garbage_and_corruption_resynchronise() {
        let mut p = StreamParser::new(&[7, 43, 44, 35]).unwrap();
        // Byte by byte.
        let mut n = 0;
        for b in VECTOR {
            n += frames(&mut p, &[b]).len();
        }
        assert_eq!(n, 1);
        // Garbage (with stray headers) before and between frames.
        let mut bytes = vec![0, 19, 19, 7, 255];
        bytes.extend_from_slice(&VECTOR);
        bytes.extend_from_slice(&[19, 3, 1]);
        bytes.extend_from_slice(&VECTOR);
        assert_eq!(frames(&mut p, &bytes).len(), 2);
        // A corrupted byte costs that frame only.
        let mut bad = VECTOR;
        bad[5] ^= 0x10;
        let mut bytes = bad.to_vec();
        bytes.extend_from_slice(&VECTOR);
        let before = p.stats();
        let f = frames(&mut p, &bytes);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].get(43), Some(1000));
        assert_eq!(p.stats().bad_checksum, before.bad_checksum + 1);
        assert!(p.stats().skipped_bytes > 0 && p.stats().bad_layout > 0);
    }

    #[test]
    fn groups_expand_and_unknown_ids_are_refused() {
        assert_eq!(data_size(100), Some(80));
        assert_eq!(data_size(6), Some(52));
        assert_eq!(data_size(0), Some(26));
        assert_eq!(data_size(101), Some(28));
        assert_eq!(StreamParser::new(&[7, 99]).unwrap_err(), StreamError::UnknownPacket(99));
        // Group 2 (17–20): IR, buttons, distance −5 mm, angle 3°.
        let mut p = StreamParser::new(&[2]).unwrap();
        let mut frame = vec![19, 7, 2, 0, 0, 0xff, 0xfb, 0, 3];
        let sum = frame.iter().fold(0u8, |a, &b| a.wrapping_add(b));
        frame.push(0u8.wrapping_sub(sum));
        let f = frames(&mut p, &frame);
        assert_eq!((f[0].get(19), f[0].get(20)), (Some(-5), Some(3)));
    }

    mod properties {
        use super::*;
        use proptest::collection::vec;
        use proptest::prelude::*;

        /// A request with one- and two-byte, signed and unsigned packets and a group.
        const STREAM_IDS: [u8; 9] = [7, 2, 21, 22, 23, 35, 43, 44, 58];

        /// A frame of `ids` whose packet bytes come from `data` (cycled), and the values it holds.
        fn encode(ids: &[u8], data: &[u8]) -> (Vec<u8>, Vec<(u8, i32)>) {
            let mut bytes = data.iter().copied().cycle();
            let (mut body, mut values) = (vec![], vec![]);
            for &id in ids {
                body.push(id);
                for m in members(id).unwrap() {
                    let (size, signed) = packet_size(m).unwrap();
                    let raw: Vec<u8> = (0..size).map(|_| bytes.next().unwrap_or(0)).collect();
                    body.extend_from_slice(&raw);
                    values.push((
                        m,
                        match (size, signed) {
                            (1, false) => i32::from(raw[0]),
                            (1, true) => i32::from(raw[0] as i8),
                            (_, false) => i32::from(u16::from_be_bytes([raw[0], raw[1]])),
                            (_, true) => i32::from(i16::from_be_bytes([raw[0], raw[1]])),
                        },
                    ));
                }
            }
            let mut frame = vec![HEADER, body.len() as u8];
            frame.extend_from_slice(&body);
            let sum = frame.iter().fold(0u8, |a, &b| a.wrapping_add(b));
            frame.push(0u8.wrapping_sub(sum));
            (frame, values)
        }

        fn push_in_chunks(p: &mut StreamParser, bytes: &[u8], chunk: usize) -> Vec<Vec<(u8, i32)>> {
            let mut got = vec![];
            for part in bytes.chunks(chunk.max(1)) {
                p.push(part, |f| got.push(f.values.clone()));
            }
            got
        }

        proptest! {
            /// Whatever the port delivers, in whatever reads: no panic, no frame out of thin air
            /// (each decoded frame used a whole frame's bytes), and the buffer stays bounded.
            #[test]
            fn any_bytes_in_any_reads_never_panic(
                bytes in vec(any::<u8>(), 0..4096),
                chunk in 1usize..300,
            ) {
                let mut p = StreamParser::new(&STREAM_IDS).unwrap();
                let frames = push_in_chunks(&mut p, &bytes, chunk).len();
                prop_assert!(frames * p.frame_len() <= bytes.len());
                prop_assert!(p.buf.len() < p.frame_len());
            }

            /// Frames between runs of garbage that hold no header byte, split at any read
            /// boundary, all come back, in order, with their values.
            #[test]
            fn frames_between_garbage_all_come_back(
                data in vec(vec(any::<u8>(), 80), 1..6),
                garbage in vec(vec(any::<u8>().prop_map(|b| if b == HEADER { 0 } else { b }), 0..50), 7),
                chunk in 1usize..200,
            ) {
                let mut p = StreamParser::new(&STREAM_IDS).unwrap();
                let (mut bytes, mut want) = (vec![], vec![]);
                for (k, d) in data.iter().enumerate() {
                    bytes.extend_from_slice(&garbage[k]);
                    let (frame, values) = encode(&STREAM_IDS, d);
                    bytes.extend_from_slice(&frame);
                    want.push(values);
                }
                bytes.extend_from_slice(&garbage[data.len()]);
                prop_assert_eq!(push_in_chunks(&mut p, &bytes, chunk), want);
            }

            /// A flipped byte costs at most its own frame: the three intact copies after it are
            /// decoded, and the damaged one never is.
            #[test]
            fn a_flipped_byte_loses_at_most_its_frame(
                data in vec(any::<u8>(), 80),
                at in 0usize..400,
                flip in 1u8..=255,
            ) {
                let (frame, values) = encode(&STREAM_IDS, &data);
                let mut bytes: Vec<u8> = frame.iter().copied().cycle().take(4 * frame.len()).collect();
                let at = at % frame.len();
                bytes[at] ^= flip;
                let mut p = StreamParser::new(&STREAM_IDS).unwrap();
                let got = push_in_chunks(&mut p, &bytes, 64);
                prop_assert!(got.len() >= 3, "{} of the 3 intact frames decoded", got.len());
                prop_assert!(got.iter().all(|v| *v == values));
            }
        }
    }
}

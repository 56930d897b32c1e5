//! `foxglove.RawImage` on the wire, written into a reused buffer and read back borrowing the pixels,
//! so neither the recorder nor the dataset reader allocates per image. The layout (field numbers and
//! wire types) is the one of the Foxglove schema; the tests check it against the SDK's own codec.

/// A decoded `foxglove.RawImage` whose pixels borrow the message bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawImageRef<'a> {
    /// Capture time (ns since the epoch); on the wire a `Timestamp` of seconds and nanoseconds.
    pub stamp_ns: u64,
    /// Coordinate frame of the camera.
    pub frame_id: &'a str,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Pixel encoding: `rgb8` for the camera, `16UC1` (millimetres) for depth.
    pub encoding: &'a str,
    /// Bytes per row.
    pub step: u32,
    /// The pixels, row-major; at least `step × height` bytes.
    pub data: &'a [u8],
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn tag(out: &mut Vec<u8>, field: u32, wire: u8) {
    varint(out, ((field as u64) << 3) | wire as u64);
}

fn fixed32(out: &mut Vec<u8>, field: u32, v: u32) {
    tag(out, field, 5);
    out.extend_from_slice(&v.to_le_bytes());
}

fn bytes(out: &mut Vec<u8>, field: u32, b: &[u8]) {
    tag(out, field, 2);
    varint(out, b.len() as u64);
    out.extend_from_slice(b);
}

fn varint_len(mut v: u64) -> usize {
    let mut n = 1;
    while v >= 0x80 {
        v >>= 7;
        n += 1;
    }
    n
}

/// Appends the encoded image to `out` (cleared first).
pub fn encode_raw_image(out: &mut Vec<u8>, image: &RawImageRef<'_>) {
    out.clear();
    let (sec, nsec) =
        ((image.stamp_ns / 1_000_000_000) as u32, (image.stamp_ns % 1_000_000_000) as u32);
    // Timestamp {1: uint32 sec, 2: uint32 nsec} as a nested message; proto3 omits zero values.
    let ts_len = if sec > 0 { 1 + varint_len(sec as u64) } else { 0 }
        + if nsec > 0 { 1 + varint_len(nsec as u64) } else { 0 };
    tag(out, 1, 2);
    varint(out, ts_len as u64);
    if sec > 0 {
        tag(out, 1, 0);
        varint(out, sec as u64);
    }
    if nsec > 0 {
        tag(out, 2, 0);
        varint(out, nsec as u64);
    }
    fixed32(out, 2, image.width);
    fixed32(out, 3, image.height);
    bytes(out, 4, image.encoding.as_bytes());
    fixed32(out, 5, image.step);
    bytes(out, 6, image.data);
    bytes(out, 7, image.frame_id.as_bytes());
}

/// A message that is not a well-formed `foxglove.RawImage`; the string says what is wrong.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("foxglove.RawImage: {0}")]
pub struct DecodeError(pub String);

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn varint(&mut self) -> Result<u64, DecodeError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.buf.get(self.at).ok_or_else(|| err("truncated varint"))?;
            self.at += 1;
            v |= ((b & 0x7f) as u64) << shift;
            if b < 0x80 {
                return Ok(v);
            }
        }
        Err(err("varint too long"))
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.buf.len());
        let end =
            end.ok_or_else(|| err(&format!("field of {n} bytes at byte {} overruns", self.at)))?;
        let s = &self.buf[self.at..end];
        self.at = end;
        Ok(s)
    }
}

fn err(what: &str) -> DecodeError {
    DecodeError(what.to_string())
}

fn text(b: &[u8]) -> Result<&str, DecodeError> {
    std::str::from_utf8(b).map_err(|_| err("string is not UTF-8"))
}

/// Decodes one message, borrowing strings and pixels from `buf`; unknown fields are skipped, and
/// data shorter than `step × height` is an error.
pub fn decode_raw_image(buf: &[u8]) -> Result<RawImageRef<'_>, DecodeError> {
    let mut r = Reader { buf, at: 0 };
    let mut image = RawImageRef {
        stamp_ns: 0,
        frame_id: "",
        width: 0,
        height: 0,
        encoding: "",
        step: 0,
        data: &[],
    };
    while r.at < buf.len() {
        let key = r.varint()?;
        let (field, wire) = (key >> 3, (key & 7) as u8);
        match (field, wire) {
            (1, 2) => {
                let len = r.varint()? as usize;
                let mut ts = Reader { buf: r.take(len)?, at: 0 };
                let (mut sec, mut nsec) = (0u64, 0u64);
                while ts.at < ts.buf.len() {
                    match ts.varint()? {
                        0x08 => sec = ts.varint()?,
                        0x10 => nsec = ts.varint()?,
                        k => return Err(err(&format!("unexpected timestamp key {k}"))),
                    }
                }
                image.stamp_ns = sec
                    .checked_mul(1_000_000_000)
                    .and_then(|ns| ns.checked_add(nsec))
                    .ok_or_else(|| err("timestamp out of range"))?;
            }
            (2 | 3 | 5, 5) => {
                let b = r.take(4)?;
                let v = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                match field {
                    2 => image.width = v,
                    3 => image.height = v,
                    _ => image.step = v,
                }
            }
            (4 | 6 | 7, 2) => {
                let len = r.varint()? as usize;
                let b = r.take(len)?;
                match field {
                    4 => image.encoding = text(b)?,
                    6 => image.data = b,
                    _ => image.frame_id = text(b)?,
                }
            }
            // Unknown fields are skipped, as protobuf readers must.
            (_, 0) => {
                r.varint()?;
            }
            (_, 1) => {
                r.take(8)?;
            }
            (_, 2) => {
                let len = r.varint()? as usize;
                r.take(len)?;
            }
            (_, 5) => {
                r.take(4)?;
            }
            _ => return Err(err(&format!("unsupported wire type {wire} of field {field}"))),
        }
    }
    let need = image.step as usize * image.height as usize;
    if image.data.len() < need {
        return Err(err(&format!(
            "{}×{} step {} needs {need} bytes, data has {}",
            image.width,
            image.height,
            image.step,
            image.data.len()
        )));
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::schemas::{RawImage, Timestamp};
    use foxglove::{Decode, Encode};

    fn sample(data: &[u8]) -> RawImageRef<'_> {
        RawImageRef {
            stamp_ns: 12_345_678_901,
            frame_id: "camera_left",
            width: 4,
            height: 2,
            encoding: "rgb8",
            step: 12,
            data,
        }
    }

    #[test]
    fn our_encoding_is_what_the_foxglove_sdk_decodes() {
        let data: Vec<u8> = (0..24).collect();
        let mut buf = Vec::new();
        encode_raw_image(&mut buf, &sample(&data));
        let theirs = RawImage::decode(buf.as_slice()).unwrap();
        assert_eq!((theirs.width, theirs.height, theirs.step), (4, 2, 12));
        assert_eq!(theirs.encoding, "rgb8");
        assert_eq!(theirs.frame_id, "camera_left");
        assert_eq!(theirs.data.as_ref(), data.as_slice());
        assert_eq!(theirs.timestamp.unwrap().total_nanos(), 12_345_678_901);
    }

    #[test]
    fn we_decode_what_the_foxglove_sdk_encodes() {
        let data: Vec<u8> = (0..24).rev().collect();
        let msg = RawImage {
            timestamp: Some(Timestamp::new(3, 0)),
            frame_id: "x".into(),
            width: 4,
            height: 2,
            encoding: "rgb8".into(),
            step: 12,
            data: data.clone().into(),
        };
        let mut buf = Vec::new();
        msg.encode(&mut buf).unwrap();
        let ours = decode_raw_image(&buf).unwrap();
        assert_eq!(ours.data, data.as_slice());
        assert_eq!((ours.width, ours.height, ours.stamp_ns), (4, 2, 3_000_000_000));
        assert_eq!(ours.frame_id, "x");
    }

    #[test]
    fn truncated_and_short_messages_are_errors() {
        let data = [7u8; 24];
        let mut buf = Vec::new();
        encode_raw_image(&mut buf, &sample(&data));
        let e = decode_raw_image(&buf[..buf.len() - 20]).unwrap_err();
        assert!(e.0.contains("overruns"), "{e}");
        let short = RawImageRef { height: 3, ..sample(&data) };
        encode_raw_image(&mut buf, &short);
        assert!(decode_raw_image(&buf).unwrap_err().0.contains("needs 36 bytes"));
    }
}

//! CDR as ROS 2 puts it on the wire and in rosbag2: a 4-byte encapsulation header (`00 01 00 00`,
//! little-endian plain CDR), then the fields with CDR alignment counted from after the header.

use byteorder::LittleEndian;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A message that could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// The serializer refused it.
    #[error("CDR: {0}")]
    Codec(String),
    /// Not little- or big-endian plain CDR.
    #[error("CDR: encapsulation {0:02x?} is not plain CDR")]
    Encapsulation([u8; 2]),
    /// Fewer than 4 bytes.
    #[error("CDR: {0} bytes, shorter than the encapsulation header")]
    Short(usize),
}

/// `message` as the bytes of one rosbag2 record or DDS payload.
pub fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = CDR_LE.to_vec();
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut out, message)
        .map_err(|e| CdrError::Codec(e.to_string()))?;
    Ok(out)
}

/// The message in `bytes` (header included; little- or big-endian).
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::Short(bytes.len()));
    }
    let body = &bytes[4..];
    let value = match [bytes[0], bytes[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        other => return Err(CdrError::Encapsulation(other)),
    };
    value.map(|(v, _)| v).map_err(|e| CdrError::Codec(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::*;

    #[test]
    fn a_range_encodes_as_rclpy_writes_it() {
        // What rclpy serialises for sensor_msgs/Range(header.stamp=(1, 2), frame_id="s",
        // radiation_type=0, field_of_view=0.5, min 0.05, max 4, range 1, variance 0):
        // stamp, frame_id (length 2 with its NUL, "s\0"), the u8, one pad byte, five f32.
        let r = Range {
            header: Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "s".into() },
            radiation_type: 0,
            field_of_view: 0.5,
            min_range: 0.05,
            max_range: 4.0,
            range: 1.0,
            variance: 0.0,
        };
        let b = encode(&r).unwrap();
        let mut want = CDR_LE.to_vec();
        want.extend(1i32.to_le_bytes());
        want.extend(2u32.to_le_bytes());
        want.extend(2u32.to_le_bytes());
        want.extend(b"s\0"); // offset 14
        want.push(0); // radiation_type at 14
        want.push(0); // pad to 16 for the f32s (offsets counted after the header)
        for f in [0.5f32, 0.05, 4.0, 1.0, 0.0] {
            want.extend(f.to_le_bytes());
        }
        assert_eq!(b, want);
        assert_eq!(decode::<Range>(&b).unwrap(), r);
    }

    #[test]
    fn images_and_fixed_arrays_round_trip() {
        let img = Image {
            header: Header { stamp: Time { sec: 3, nanosec: 4 }, frame_id: "cam".into() },
            height: 2,
            width: 3,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 9,
            data: (0..18).collect(),
        };
        assert_eq!(decode::<Image>(&encode(&img).unwrap()).unwrap(), img);
        let mut info = CameraInfo { width: 3, height: 2, ..Default::default() };
        info.k.0[0] = 350.0;
        info.p.0[11] = -1.0;
        let b = encode(&info).unwrap();
        assert_eq!(decode::<CameraInfo>(&b).unwrap(), info);
    }

    #[test]
    fn bad_bytes_are_refused_with_what_is_wrong() {
        assert!(matches!(decode::<Twist>(&[0, 1]), Err(CdrError::Short(2))));
        assert!(matches!(decode::<Twist>(&[0, 9, 0, 0]), Err(CdrError::Encapsulation(_))));
        assert!(matches!(decode::<Twist>(&[0, 1, 0, 0, 1, 2]), Err(CdrError::Codec(_))));
    }
}

//! ms3l samples as ROS 2 messages. Every stamp goes through one [`TimeRule`]; every message names
//! its frame from [`crate::frames`].

use ms3l_schemas::limits::{sonar, zed};
use ms3l_schemas::{BaseCmd, BaseState, ImageEncoding, ImageHeader, RangeStatus, UltrasonicRanges};

use crate::frames;
use crate::msg::*;
use crate::time::TimeRule;

/// An image that cannot be converted.
#[derive(Debug, thiserror::Error)]
#[error("image: {0}")]
pub struct ImageError(pub String);

/// The ROS encoding name of an ms3l pixel encoding.
pub fn encoding_name(e: ImageEncoding) -> &'static str {
    match e {
        ImageEncoding::Rgb8 => "rgb8",
        ImageEncoding::Bgr8 => "bgr8",
        ImageEncoding::Mono8 => "mono8",
        ImageEncoding::Depth32F => "32FC1",
    }
}

/// `sensor_msgs/Image` of an ms3l image, every `scale`-th pixel of every `scale`-th row (1 = full
/// size; nearest, so depth keeps measured values and NaN stays NaN), rows packed.
pub fn image(
    rule: &TimeRule,
    header: &ImageHeader,
    payload: &[u8],
    scale: u32,
) -> Result<Image, ImageError> {
    let encoding = header.validate(payload.len()).map_err(|e| ImageError(e.to_string()))?;
    let scale = scale.max(1) as usize;
    let bpp = encoding.bytes_per_pixel() as usize;
    let (w, h) = (header.width as usize, header.height as usize);
    let (ow, oh) = (w.div_ceil(scale), h.div_ceil(scale));
    let stride = header.stride_bytes as usize;
    let mut data = Vec::with_capacity(ow * oh * bpp);
    for r in (0..h).step_by(scale) {
        let row = &payload[r * stride..r * stride + w * bpp];
        if scale == 1 {
            data.extend_from_slice(row);
        } else {
            for px in row.chunks_exact(bpp).step_by(scale) {
                data.extend_from_slice(px);
            }
        }
    }
    Ok(Image {
        header: Header {
            stamp: rule.stamp(&header.header),
            frame_id: frames::CAMERA_OPTICAL.into(),
        },
        height: oh as u32,
        width: ow as u32,
        encoding: encoding_name(encoding).into(),
        is_bigendian: 0,
        step: (ow * bpp) as u32,
        data,
    })
}

/// `sensor_msgs/CameraInfo` of a `width`×`height` image of the left eye: the rectified pinhole
/// ms3l's images are (the ZED's focal length scaled with the width, square pixels, the principal
/// point at the centre, no distortion), in the image's stamp and frame.
pub fn camera_info(image: &Image) -> CameraInfo {
    let (w, h) = (image.width, image.height);
    let f = zed::fx_for_width(w) as f64;
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    CameraInfo {
        header: image.header.clone(),
        height: h,
        width: w,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: Fixed([f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]),
        r: Fixed([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        p: Fixed([f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

/// The two `sensor_msgs/Range` of a sonar reading (left, right): the sensors' 15° cone and
/// 0.05–4 m limits; no echo is +∞ and a fault NaN (REP 117).
pub fn ranges(rule: &TimeRule, header: &ms3l_schemas::Header, r: &UltrasonicRanges) -> [Range; 2] {
    let stamp = rule.stamp(header);
    let one = |m: f32, status: u8, frame: &str| Range {
        header: Header { stamp, frame_id: frame.into() },
        radiation_type: Range::ULTRASOUND,
        field_of_view: sonar::CONE_RAD,
        min_range: sonar::MIN_RANGE_M,
        max_range: sonar::MAX_RANGE_M,
        range: match RangeStatus::from_raw(status, "status") {
            Ok(RangeStatus::Ok) => m,
            Ok(RangeStatus::NoEcho) => f32::INFINITY,
            _ => f32::NAN,
        },
        variance: 0.0,
    };
    [
        one(r.left_m, r.left_status, frames::SONAR_LEFT),
        one(r.right_m, r.right_status, frames::SONAR_RIGHT),
    ]
}

/// `nav_msgs/Odometry` (pose in `odom`, velocity in `base_link`) of a base state. The Create 2's
/// wheel odometry has no covariance of its own: the diagonal states a plain guess (1 cm², 0.01
/// rad² of heading; unused axes 1e6, as REP 105 consumers expect for a planar base).
pub fn odometry(rule: &TimeRule, header: &ms3l_schemas::Header, s: &BaseState) -> Odometry {
    let mut pose_cov = Fixed([0.0; 36]);
    let mut twist_cov = Fixed([0.0; 36]);
    for (i, (p, t)) in
        [(1e-4, 1e-4), (1e-4, 1e-6), (1e6, 1e6), (1e6, 1e6), (1e6, 1e6), (1e-2, 1e-3)]
            .into_iter()
            .enumerate()
    {
        pose_cov.0[i * 7] = p;
        twist_cov.0[i * 7] = t;
    }
    Odometry {
        header: Header { stamp: rule.stamp(header), frame_id: frames::ODOM.into() },
        child_frame_id: frames::BASE_LINK.into(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: Point { x: s.x_m, y: s.y_m, z: 0.0 },
                orientation: Quaternion::yaw(s.theta_rad),
            },
            covariance: pose_cov,
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: Vector3 { x: s.v_mps as f64, y: 0.0, z: 0.0 },
                angular: Vector3 { x: 0.0, y: 0.0, z: s.omega_radps as f64 },
            },
            covariance: twist_cov,
        },
    }
}

/// The command the base was told to execute, as a `geometry_msgs/Twist` (m/s, rad/s).
pub fn executed(cmd: &BaseCmd) -> Twist {
    Twist {
        linear: Vector3 { x: cmd.linear_mps as f64, y: 0.0, z: 0.0 },
        angular: Vector3 { x: 0.0, y: 0.0, z: cmd.angular_radps as f64 },
    }
}

/// `/clock` at a simulated time (ns).
pub fn clock(sim_time_ns: u64) -> Clock {
    Clock { clock: Time::from_ns(sim_time_ns as i128) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_schemas::Header as MsHeader;

    const RULE: TimeRule = TimeRule::Wall { offset_ns: 1_000_000_000 };

    #[test]
    fn an_image_keeps_its_pixels_and_a_scaled_one_every_other() {
        let (w, h) = (4u32, 3u32);
        // Stride with 2 bytes of padding per row, which the message must not carry.
        let stride = w * 3 + 2;
        let mut px = vec![0u8; (stride * h) as usize];
        for r in 0..h {
            for c in 0..w {
                let o = (r * stride + c * 3) as usize;
                px[o..o + 3].copy_from_slice(&[r as u8, c as u8, 7]);
            }
        }
        let hdr = ImageHeader {
            header: MsHeader { stamp_ns: 5, ..Default::default() },
            width: w,
            height: h,
            stride_bytes: stride,
            encoding: ImageEncoding::Rgb8.raw(),
        };
        let full = image(&RULE, &hdr, &px, 1).unwrap();
        assert_eq!((full.width, full.height, full.step), (4, 3, 12));
        assert_eq!(full.encoding, "rgb8");
        assert_eq!(&full.data[12..15], &[1, 0, 7]);
        assert_eq!(full.header.stamp.ns(), 1_000_000_005);
        assert_eq!(full.header.frame_id, frames::CAMERA_OPTICAL);
        let half = image(&RULE, &hdr, &px, 2).unwrap();
        assert_eq!((half.width, half.height, half.step), (2, 2, 6));
        assert_eq!(&half.data[..], &[0, 0, 7, 0, 2, 7, 2, 0, 7, 2, 2, 7]);
        let info = camera_info(&half);
        assert_eq!((info.k.0[2], info.k.0[5]), (1.0, 1.0));
        assert!(image(&RULE, &hdr, &px[..10], 1).is_err(), "a short payload is refused");
    }

    #[test]
    fn depth_is_32fc1_with_nan_kept() {
        let vals = [1.5f32, f32::NAN, 3.0, 4.0];
        let px: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let hdr = ImageHeader::packed(MsHeader::default(), 2, 2, ImageEncoding::Depth32F);
        let img = image(&RULE, &hdr, &px, 1).unwrap();
        assert_eq!((img.encoding.as_str(), img.step), ("32FC1", 8));
        let back: Vec<f32> =
            img.data.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
        assert_eq!(back[0], 1.5);
        assert!(back[1].is_nan());
    }

    #[test]
    fn sonar_states_follow_rep_117() {
        let r = UltrasonicRanges {
            left_m: 1.25,
            right_m: f32::NAN,
            left_status: RangeStatus::Ok.raw(),
            right_status: RangeStatus::NoEcho.raw(),
            _pad: [0; 6],
        };
        let [l, rr] = ranges(&RULE, &MsHeader::default(), &r);
        assert_eq!(l.range, 1.25);
        assert_eq!(rr.range, f32::INFINITY);
        assert_eq!((l.min_range, l.max_range), (0.05, 4.0));
        assert!((l.field_of_view - 15f32.to_radians()).abs() < 1e-6);
        let fault = UltrasonicRanges { left_status: RangeStatus::Fault.raw(), ..r };
        assert!(ranges(&RULE, &MsHeader::default(), &fault)[0].range.is_nan());
    }

    #[test]
    fn odometry_carries_pose_and_body_velocity() {
        let s = BaseState {
            x_m: 2.0,
            y_m: 1.0,
            theta_rad: 0.5,
            v_mps: 0.3,
            omega_radps: -0.2,
            ..Default::default()
        };
        let o = odometry(&RULE, &MsHeader::default(), &s);
        assert_eq!((o.header.frame_id.as_str(), o.child_frame_id.as_str()), ("odom", "base_link"));
        assert_eq!(o.pose.pose.position.x, 2.0);
        assert!((o.pose.pose.orientation.z - 0.25f64.sin()).abs() < 1e-12);
        assert!((o.twist.twist.linear.x - 0.3).abs() < 1e-6);
        assert!((o.twist.twist.angular.z + 0.2).abs() < 1e-6);
        assert_eq!(o.pose.covariance.0[35], 1e-2);
    }
}

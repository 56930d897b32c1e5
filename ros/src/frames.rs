//! The robot's frames (REP 105 and REP 103: x forward, y left, z up; optical frames z forward, x
//! right, y down) and where the sensors sit on the Create 2. The defaults are the mounts the
//! simulator renders: the ZED's left eye 0.10 m ahead of the base's centre, 0.06 m to the left
//! (half the 0.12 m baseline), 0.35 m above the floor, level; the sonars 0.15 m ahead, ±0.08 m to
//! the side, 0.15 m up, turned 20° outwards. A robot built otherwise gives its own numbers.
//!
//! `odom → base_link` comes from the base's odometry (`/tf`); everything below `base_link` is fixed
//! (`/tf_static`). `base_link` is on the floor under the wheels' axle centre.

use ms3l_schemas::BaseState;

use crate::msg::{Header, Quaternion, TFMessage, Time, Transform, TransformStamped, Vector3};

/// The odometry frame: where the base started.
pub const ODOM: &str = "odom";
/// The robot's body frame.
pub const BASE_LINK: &str = "base_link";
/// The left eye of the stereo camera (x forward).
pub const CAMERA_LINK: &str = "camera_link";
/// The left eye's optical frame (z forward, x right, y down): the images' and depth's frame.
pub const CAMERA_OPTICAL: &str = "camera_optical_frame";
/// The front-left sonar (x along its beam).
pub const SONAR_LEFT: &str = "sonar_left";
/// The front-right sonar.
pub const SONAR_RIGHT: &str = "sonar_right";

/// Where the sensors are on the base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mounts {
    /// The left eye in `base_link` (m).
    pub camera_xyz: [f64; 3],
    /// Downward tilt of the camera (rad).
    pub camera_tilt_rad: f64,
    /// The left sonar in `base_link` (m); the right one mirrors it in y.
    pub sonar_xyz: [f64; 3],
    /// The left sonar's yaw outwards (rad); the right one's is its negative.
    pub sonar_yaw_rad: f64,
}

impl Default for Mounts {
    fn default() -> Self {
        Self {
            camera_xyz: [0.10, 0.06, 0.35],
            camera_tilt_rad: 0.0,
            sonar_xyz: [0.15, 0.08, 0.15],
            sonar_yaw_rad: 20f64.to_radians(),
        }
    }
}

/// `parent → child` at `stamp`.
fn transform(
    stamp: Time,
    parent: &str,
    child: &str,
    xyz: [f64; 3],
    rotation: Quaternion,
) -> TransformStamped {
    TransformStamped {
        header: Header { stamp, frame_id: parent.into() },
        child_frame_id: child.into(),
        transform: Transform { translation: Vector3 { x: xyz[0], y: xyz[1], z: xyz[2] }, rotation },
    }
}

impl Mounts {
    /// The fixed frames for `/tf_static` (published once, latched).
    pub fn statics(&self, stamp: Time) -> TFMessage {
        let [x, y, z] = self.sonar_xyz;
        TFMessage {
            transforms: vec![
                transform(
                    stamp,
                    BASE_LINK,
                    CAMERA_LINK,
                    self.camera_xyz,
                    Quaternion::rpy(0.0, self.camera_tilt_rad, 0.0),
                ),
                // x right, y down, z forward: roll −90°, then yaw −90°.
                transform(
                    stamp,
                    CAMERA_LINK,
                    CAMERA_OPTICAL,
                    [0.0; 3],
                    Quaternion::rpy(
                        -std::f64::consts::FRAC_PI_2,
                        0.0,
                        -std::f64::consts::FRAC_PI_2,
                    ),
                ),
                transform(
                    stamp,
                    BASE_LINK,
                    SONAR_LEFT,
                    [x, y, z],
                    Quaternion::yaw(self.sonar_yaw_rad),
                ),
                transform(
                    stamp,
                    BASE_LINK,
                    SONAR_RIGHT,
                    [x, -y, z],
                    Quaternion::yaw(-self.sonar_yaw_rad),
                ),
            ],
        }
    }
}

/// `odom → base_link` from the base's odometry.
pub fn odom_to_base(stamp: Time, state: &BaseState) -> TransformStamped {
    transform(stamp, ODOM, BASE_LINK, [state.x_m, state.y_m, 0.0], Quaternion::yaw(state.theta_rad))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `q` applied to `v`.
    fn rotate(q: Quaternion, v: [f64; 3]) -> [f64; 3] {
        let (w, x, y, z) = (q.w, q.x, q.y, q.z);
        let m = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ];
        [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
    }

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-9)
    }

    #[test]
    fn the_optical_frame_looks_forward_with_x_right_and_y_down() {
        let tf = Mounts::default().statics(Time::default());
        let optical = &tf.transforms[1];
        assert_eq!(optical.child_frame_id, CAMERA_OPTICAL);
        let q = optical.transform.rotation;
        assert!(close(rotate(q, [0.0, 0.0, 1.0]), [1.0, 0.0, 0.0]), "z → forward");
        assert!(close(rotate(q, [1.0, 0.0, 0.0]), [0.0, -1.0, 0.0]), "x → right");
        assert!(close(rotate(q, [0.0, 1.0, 0.0]), [0.0, 0.0, -1.0]), "y → down");
    }

    #[test]
    fn the_sonars_mirror_each_other_and_point_outwards() {
        let tf = Mounts::default().statics(Time::default());
        let (l, r) = (&tf.transforms[2], &tf.transforms[3]);
        assert_eq!(
            (l.child_frame_id.as_str(), r.child_frame_id.as_str()),
            (SONAR_LEFT, SONAR_RIGHT)
        );
        assert_eq!(l.transform.translation.y, -r.transform.translation.y);
        let beam_l = rotate(l.transform.rotation, [1.0, 0.0, 0.0]);
        let beam_r = rotate(r.transform.rotation, [1.0, 0.0, 0.0]);
        assert!(beam_l[1] > 0.3 && beam_r[1] < -0.3, "{beam_l:?} {beam_r:?}");
    }

    #[test]
    fn odometry_heading_becomes_a_yaw_about_z() {
        let s = BaseState {
            x_m: 1.0,
            y_m: -2.0,
            theta_rad: std::f64::consts::FRAC_PI_2,
            ..Default::default()
        };
        let t = odom_to_base(Time::default(), &s);
        assert_eq!((t.header.frame_id.as_str(), t.child_frame_id.as_str()), (ODOM, BASE_LINK));
        assert!(close(rotate(t.transform.rotation, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        assert_eq!((t.transform.translation.x, t.transform.translation.y), (1.0, -2.0));
    }
}

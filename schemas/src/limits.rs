//! Physical limits of the hardware, in SI units. Sources: iRobot's Create 2 Open Interface
//! specification, the sonar modules' data sheets and the ZED's (docs/robot.md lists the parts).

/// iRobot Create 2 base.
pub mod create2 {
    /// Per-wheel speed limit (m/s). The OI clamps each wheel to ±500 mm/s independently.
    pub const MAX_WHEEL_SPEED_MPS: f32 = 0.5;
    /// Distance between the two drive wheels (m).
    pub const WHEEL_BASE_M: f32 = 0.235;
    /// Drive wheel diameter (m).
    pub const WHEEL_DIAMETER_M: f32 = 0.072;
    /// Encoder counts per wheel revolution (packets 43/44).
    pub const ENCODER_COUNTS_PER_REV: f32 = 508.8;
    /// Metres travelled per encoder count: π·d / counts.
    pub const METRES_PER_COUNT: f32 =
        core::f32::consts::PI * WHEEL_DIAMETER_M / ENCODER_COUNTS_PER_REV;
    /// Spin-in-place limit (rad/s): both wheels at ±0.5 m/s, 2·0.5/0.235 ≈ 4.255.
    pub const MAX_ANGULAR_SPEED_RADPS: f32 = 4.25;
    /// Largest forward speed (m/s).
    pub const MAX_LINEAR_SPEED_MPS: f32 = MAX_WHEEL_SPEED_MPS;
    /// Radius of the round footprint (m), used by the simulator and the safety checks.
    pub const FOOTPRINT_RADIUS_M: f32 = 0.17;
    /// The robot refreshes its sensors every 15 ms; polling faster returns stale data.
    pub const SENSOR_PERIOD_NS: u64 = 15_000_000;
    /// Default serial speed (baud).
    pub const DEFAULT_BAUD: u32 = 115_200;
    /// The base driver stops the robot when no command arrives for this long (DESIGN §6).
    pub const COMMAND_TIMEOUT_NS: u64 = 250_000_000;
}

/// The pair of ultrasonic range finders.
pub mod sonar {
    /// Closest range the sensors report (m).
    pub const MIN_RANGE_M: f32 = 0.05;
    /// Farthest range the sensors report (m); beyond it the reading is "no echo".
    pub const MAX_RANGE_M: f32 = 4.0;
    /// Full opening angle of the beam (rad), 15°.
    pub const CONE_RAD: f32 = 15.0 * core::f32::consts::PI / 180.0;
    /// Echoes off surfaces hit steeper than this incidence angle (rad), ~22.5°, are lost.
    pub const MAX_INCIDENCE_RAD: f32 = 22.5 * core::f32::consts::PI / 180.0;
    /// Update rate (Hz).
    pub const RATE_HZ: f32 = 20.0;
}

/// ZED stereo camera used as a UVC webcam.
pub mod zed {
    /// Distance between the two optical centres (m).
    pub const BASELINE_M: f32 = 0.12;
    /// Nearest depth the ZED measures (m).
    pub const MIN_DEPTH_M: f32 = 0.5;
    /// Farthest depth the ZED measures (m).
    pub const MAX_DEPTH_M: f32 = 20.0;
    /// Focal length in pixels at VGA (672 px wide); scales linearly with the width.
    pub const FX_VGA_PX: f32 = 350.0;

    /// Per-eye resolution modes of the UVC stream.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum Mode {
        /// 672×376, up to 100 fps.
        Vga,
        /// 1280×720, up to 60 fps.
        Hd720,
        /// 1920×1080, up to 30 fps.
        Hd1080,
        /// 2208×1242, 15 fps.
        Hd2k,
    }

    impl Mode {
        /// Every mode, smallest first.
        pub const ALL: [Mode; 4] = [Mode::Vga, Mode::Hd720, Mode::Hd1080, Mode::Hd2k];

        /// The mode's name on command lines and in files: `vga`, `hd720`, `hd1080`, `hd2k`.
        pub const fn name(self) -> &'static str {
            match self {
                Mode::Vga => "vga",
                Mode::Hd720 => "hd720",
                Mode::Hd1080 => "hd1080",
                Mode::Hd2k => "hd2k",
            }
        }

        /// Width and height of one eye (px).
        pub const fn size(self) -> (u32, u32) {
            match self {
                Mode::Vga => (672, 376),
                Mode::Hd720 => (1280, 720),
                Mode::Hd1080 => (1920, 1080),
                Mode::Hd2k => (2208, 1242),
            }
        }

        /// Frame rates the camera offers in this mode.
        pub const fn rates_hz(self) -> &'static [u32] {
            match self {
                Mode::Vga => &[15, 30, 60, 100],
                Mode::Hd720 => &[15, 30, 60],
                Mode::Hd1080 => &[15, 30],
                Mode::Hd2k => &[15],
            }
        }

        /// Nominal focal length (px) for this mode: ≈350 at VGA, ≈700 at HD720, ≈1400 at HD1080/2K
        /// (HD1080 is a crop of 2K, so it keeps the 2K focal length).
        pub const fn fx_px(self) -> f32 {
            match self {
                Mode::Vga => FX_VGA_PX,
                Mode::Hd720 => 700.0,
                Mode::Hd1080 | Mode::Hd2k => 1400.0,
            }
        }
    }

    impl std::fmt::Display for Mode {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.name())
        }
    }

    impl std::str::FromStr for Mode {
        type Err = String;
        fn from_str(s: &str) -> Result<Self, String> {
            Mode::ALL
                .into_iter()
                .find(|m| m.name() == s)
                .ok_or_else(|| format!("unknown camera mode {s:?} (vga, hd720, hd1080, hd2k)"))
        }
    }

    /// Focal length (px) of a pinhole camera with the ZED's field of view at `width` px.
    pub fn fx_for_width(width: u32) -> f32 {
        FX_VGA_PX * width as f32 / 672.0
    }

    /// The stereo matcher's matching block (px, odd) at every size.
    pub const SGBM_BLOCK_SIZE: u32 = 5;

    /// The stereo matcher's disparity range for a pair `width` px wide: 96 at VGA (0.44 m
    /// nearest), scaled with the width, rounded up to a multiple of 16, at least 16.
    pub fn sgbm_num_disparities(width: u32) -> u32 {
        ((96.0 * width as f32 / 672.0 / 16.0).ceil() as u32 * 16).max(16)
    }

    /// Where a semi-global matcher (OpenCV's StereoSGBM, minimum disparity 0) can find a match
    /// at all in a `width`×`height` left image: columns `x0..x1`, rows `y0..y1` (OpenCV's
    /// valid disparity ROI). The left `num_disparities − 1` columns have no partner in the right
    /// image, and half a block at every edge has no full window; the ZED's own depth has no
    /// such band, so a rule that counts it as missing depth sees the left side as emptier than
    /// it is. Empty (`x0 == x1`) when the image is narrower than the band.
    pub fn sgbm_valid_region(
        width: u32,
        height: u32,
        num_disparities: u32,
        block_size: u32,
    ) -> ValidRegion {
        let half = block_size / 2;
        let x1 = width.saturating_sub(half);
        let y1 = height.saturating_sub(half);
        let x0 = (num_disparities.saturating_sub(1) + half).min(x1);
        let y0 = half.min(y1);
        ValidRegion { x0: x0 as usize, x1: x1 as usize, y0: y0 as usize, y1: y1 as usize }
    }

    /// A rectangle of a depth map: columns `x0..x1`, rows `y0..y1`.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct ValidRegion {
        /// First column inside.
        pub x0: usize,
        /// One past the last column inside.
        pub x1: usize,
        /// First row inside.
        pub y0: usize,
        /// One past the last row inside.
        pub y1: usize,
    }

    impl ValidRegion {
        /// The whole of a `width`×`height` map.
        pub const fn whole(width: usize, height: usize) -> Self {
            Self { x0: 0, x1: width, y0: 0, y1: height }
        }

        /// Pixels inside.
        pub const fn area(&self) -> usize {
            (self.x1 - self.x0) * (self.y1 - self.y0)
        }
    }
}

/// Normalised command range used by every policy: v ∈ [-1, 1] maps to ±0.5 m/s, ω to ±4.25 rad/s.
pub mod normalised {
    use super::create2;

    /// Metres per second per normalised unit of linear velocity.
    pub const V_SCALE_MPS: f32 = create2::MAX_LINEAR_SPEED_MPS;
    /// Radians per second per normalised unit of angular velocity.
    pub const OMEGA_SCALE_RADPS: f32 = create2::MAX_ANGULAR_SPEED_RADPS;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spin_limit_matches_wheel_limit_and_base() {
        let spin = 2.0 * create2::MAX_WHEEL_SPEED_MPS / create2::WHEEL_BASE_M;
        assert!((spin - create2::MAX_ANGULAR_SPEED_RADPS).abs() < 0.01, "{spin}");
    }

    #[test]
    fn camera_modes_parse_from_their_names() {
        for m in zed::Mode::ALL {
            assert_eq!(m.name().parse::<zed::Mode>(), Ok(m));
            assert_eq!(m.to_string(), m.name());
        }
        assert!("hd4k".parse::<zed::Mode>().unwrap_err().contains("hd4k"));
    }

    #[test]
    fn encoder_resolution_matches_spec() {
        // Spec: 0.44456 mm per count.
        assert!((create2::METRES_PER_COUNT * 1000.0 - 0.44456).abs() < 1e-4);
    }

    #[test]
    fn focal_length_scales_with_width() {
        assert_eq!(zed::fx_for_width(672), 350.0);
        // VGA is a binned crop of HD720, so scaling VGA's fx by width lands within 5 % of HD720's.
        let hd = zed::fx_for_width(1280);
        assert!((hd - zed::Mode::Hd720.fx_px()).abs() / zed::Mode::Hd720.fx_px() < 0.05, "{hd}");
        assert!((zed::fx_for_width(128) - 66.67).abs() < 0.01);
        // The matcher's band: 96 disparities at VGA, 48 at 336 px, never under 16.
        assert_eq!(zed::sgbm_num_disparities(672), 96);
        assert_eq!(zed::sgbm_num_disparities(336), 48);
        assert_eq!(zed::sgbm_num_disparities(64), 16);
        let r = zed::sgbm_valid_region(336, 188, 48, 5);
        assert_eq!((r.x0, r.x1, r.y0, r.y1), (49, 334, 2, 186));
        assert_eq!(r.area(), 285 * 184);
        let none = zed::sgbm_valid_region(20, 10, 48, 5);
        assert_eq!((none.x0, none.x1, none.area()), (18, 18, 0));
    }
}

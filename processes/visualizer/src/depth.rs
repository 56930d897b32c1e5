//! Depth maps (f32 metres, NaN = invalid) to RGB8 with the turbo colour map: near is red, far is
//! blue, invalid is black. Foxglove's Image panel can colour `32FC1` itself, but only over a range
//! the viewer sets by hand; a fixed map over the camera's working range reads the same on every
//! screen and costs a third of the bandwidth of f32.

use crate::VisError;

/// Turbo (Google, 2019) by its published polynomial fit: `x` in [0, 1], dark blue → dark red.
pub fn turbo(x: f32) -> [u8; 3] {
    let x = x.clamp(0.0, 1.0) as f64;
    let poly = |c: [f64; 6]| c[0] + x * (c[1] + x * (c[2] + x * (c[3] + x * (c[4] + x * c[5]))));
    let r = poly([
        0.135_721_38,
        4.615_392_6,
        -42.660_322_58,
        132.131_082_34,
        -152.942_393_96,
        59.286_379_43,
    ]);
    let g = poly([
        0.091_402_61,
        2.194_188_39,
        4.842_966_58,
        -14.185_033_33,
        4.277_298_57,
        2.829_566_04,
    ]);
    let b = poly([
        0.106_673_3,
        12.641_946_08,
        -60.582_048_36,
        110.362_767_71,
        -89.903_109_12,
        27.348_249_73,
    ]);
    let byte = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [byte(r), byte(g), byte(b)]
}

/// A depth → colour map over `[near_m, far_m]`, as a 256-entry table (one lookup per pixel).
#[derive(Debug, Clone)]
pub struct DepthColourMap {
    near_m: f32,
    far_m: f32,
    /// Table slots per metre.
    scale: f32,
    /// Slot 0 is `near_m`, slot 255 is `far_m`.
    lut: [[u8; 3]; 256],
}

impl DepthColourMap {
    /// The ZED's nearest depth (`limits::zed::MIN_DEPTH_M`).
    pub const DEFAULT_NEAR_M: f32 = ms3l_schemas::limits::zed::MIN_DEPTH_M;
    /// Far enough for a hallway; beyond it everything is the same blue.
    pub const DEFAULT_FAR_M: f32 = 6.0;
    /// What invalid pixels (NaN, ±∞, ≤ 0) become.
    pub const INVALID: [u8; 3] = [0, 0, 0];

    /// A map from `near_m` (red) to `far_m` (blue). Depths outside are clamped to the ends.
    pub fn new(near_m: f32, far_m: f32) -> Result<Self, VisError> {
        if !(near_m.is_finite() && far_m.is_finite() && near_m >= 0.0 && far_m > near_m) {
            return Err(VisError::BadOption(format!(
                "depth colour range {near_m}..{far_m} m: need 0 ≤ near < far"
            )));
        }
        Ok(Self::build(near_m, far_m))
    }

    /// The table for a range already checked.
    fn build(near_m: f32, far_m: f32) -> Self {
        // Turbo's darkest blue (x < 0.1) is hard to tell from the black of invalid pixels, so the
        // far end stops at x = 0.1.
        let lut = std::array::from_fn(|i| turbo(1.0 - 0.9 * i as f32 / 255.0));
        Self { near_m, far_m, scale: 255.0 / (far_m - near_m), lut }
    }

    /// The range this map spans (m).
    pub fn range_m(&self) -> (f32, f32) {
        (self.near_m, self.far_m)
    }

    /// The colour of one depth value.
    #[inline]
    pub fn colour(&self, depth_m: f32) -> [u8; 3] {
        // NaN fails `is_finite` too.
        if !depth_m.is_finite() || depth_m <= 0.0 {
            return Self::INVALID;
        }
        let slot = ((depth_m - self.near_m) * self.scale + 0.5).clamp(0.0, 255.0) as usize;
        self.lut[slot]
    }

    /// Appends the RGB8 image of a depth map of `width`×`height` whose rows start every
    /// `stride` values to `out` (tightly packed, `3·width` bytes per row).
    pub fn colourise(
        &self,
        depth: &[f32],
        width: usize,
        height: usize,
        stride: usize,
        out: &mut Vec<u8>,
    ) -> Result<(), VisError> {
        let bad =
            |why: String| VisError::BadImage { width: width as u32, height: height as u32, why };
        if stride < width {
            return Err(bad(format!("stride {stride} values is shorter than a row")));
        }
        // The last row needs only `width` values, not a whole stride.
        let needed = if height == 0 { 0 } else { (height - 1) * stride + width };
        if depth.len() < needed {
            return Err(bad(format!("{} depth values, need {needed}", depth.len())));
        }
        out.reserve(width * height * 3);
        for row in 0..height {
            let start = row * stride;
            for &d in &depth[start..start + width] {
                out.extend_from_slice(&self.colour(d));
            }
        }
        Ok(())
    }
}

impl Default for DepthColourMap {
    fn default() -> Self {
        Self::build(Self::DEFAULT_NEAR_M, Self::DEFAULT_FAR_M)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_runs_blue_to_red() {
        let [r0, _, b0] = turbo(0.1);
        assert!(b0 > 200 && r0 < 100, "{:?}", turbo(0.1));
        let [r1, g1, b1] = turbo(0.95);
        assert!(r1 > 150 && g1 < 80 && b1 < 30, "{:?}", turbo(0.95));
        assert_eq!(turbo(-3.0), turbo(0.0));
        assert_eq!(turbo(7.0), turbo(1.0));
    }

    #[test]
    fn near_is_red_far_is_blue_invalid_is_black() {
        let map = DepthColourMap::default();
        let near = map.colour(0.5);
        let far = map.colour(6.0);
        assert!(near[0] > 100 && near[2] < 50, "{near:?}");
        assert!(far[2] > 200 && far[0] < 100, "{far:?}");
        // Outside the range: clamped to the ends.
        assert_eq!(map.colour(0.1), near);
        assert_eq!(map.colour(19.0), far);
        for invalid in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -1.0] {
            assert_eq!(map.colour(invalid), DepthColourMap::INVALID, "{invalid}");
        }
        // Monotone in hue: going away moves from red towards blue.
        let reds: Vec<u8> = (0..12).map(|i| map.colour(0.5 + 0.5 * i as f32)[0]).collect();
        assert!(reds[0] > reds[11]);
    }

    #[test]
    fn default_equals_new_with_defaults() {
        let a = DepthColourMap::default();
        let b = DepthColourMap::new(0.5, 6.0).unwrap();
        assert_eq!(a.lut, b.lut);
        assert_eq!(a.range_m(), b.range_m());
    }

    #[test]
    fn bad_ranges_are_refused() {
        for (n, f) in [(2.0, 1.0), (1.0, 1.0), (-1.0, 3.0), (0.5, f32::NAN)] {
            assert!(DepthColourMap::new(n, f).is_err(), "{n}..{f}");
        }
    }

    #[test]
    fn colourise_follows_the_stride_and_checks_sizes() {
        let map = DepthColourMap::default();
        // 2×2 image with one padding value per row.
        let depth = [0.5, f32::NAN, 99.0, 6.0, 0.5];
        let mut out = Vec::new();
        map.colourise(&depth, 2, 2, 3, &mut out).unwrap();
        assert_eq!(out.len(), 12);
        assert_eq!(&out[0..3], &map.colour(0.5));
        assert_eq!(&out[3..6], &[0, 0, 0]);
        assert_eq!(&out[6..9], &map.colour(6.0));
        assert_eq!(&out[9..12], &map.colour(0.5));
        assert!(map.colourise(&depth[..4], 2, 2, 3, &mut out).is_err());
        assert!(map.colourise(&depth, 3, 1, 2, &mut out).is_err());
    }
}

//! Depth as the ZED would report it, from the renderer's true depth.
//!
//! - `model`: true depth with noise growing with z² (σ_z = z²·σ_d/(fx·B)), blob-shaped holes on
//!   surfaces stereo cannot match (plain paint, glass), a few speckle outliers, and NaN under
//!   0.5 m and beyond 20 m. Cheap enough for every frame.
//! - `sgbm`: OpenCV StereoSGBM on the rendered pair, the camera driver's own code.

use ms3l_drivers::stereo::{SgbmParams, StereoMatcher, rgb_to_grey};
use ms3l_schemas::limits::zed;

use crate::render::{CameraModel, SURFACE_NONE, hash3};
use crate::scene::Material;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthMode {
    Model,
    Sgbm,
}

impl std::str::FromStr for DepthMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "model" => Ok(DepthMode::Model),
            "sgbm" => Ok(DepthMode::Sgbm),
            other => Err(format!("unknown depth mode {other:?} (model | sgbm)")),
        }
    }
}

/// Sub-pixel matching error of the model (px).
pub const SIGMA_DISPARITY_PX: f32 = 0.25;
/// Fraction of valid pixels replaced by a random depth (exercises the sensor policy's 2σ test).
pub const OUTLIER_FRACTION: f32 = 0.002;
/// Holes come in blobs of this many pixels square, like SGBM's.
const HOLE_BLOCK_PX: u32 = 8;

/// Applies the `model` depth mode to the true depth in place.
pub fn apply_model(
    camera: &CameraModel,
    materials: &[u8],
    depth: &mut [f32],
    frame: u64,
    seed: u64,
) {
    let k = SIGMA_DISPARITY_PX / (camera.fx * camera.baseline_m);
    let salt = (seed as u32) ^ ((frame as u32).wrapping_mul(0x27d4_eb2d));
    let slow = (seed as u32) ^ ((frame / 8) as u32).wrapping_mul(0x1656_67b1);
    let width = camera.width;
    for (i, (d, &m)) in depth.iter_mut().zip(materials).enumerate() {
        let z = *d;
        if m == SURFACE_NONE || !(zed::MIN_DEPTH_M..=zed::MAX_DEPTH_M).contains(&z) {
            *d = f32::NAN;
            continue;
        }
        let (u, v) = (i as u32 % width, i as u32 / width);
        let holes = Material::from_index(m).map(Material::depth_hole_fraction).unwrap_or(0.0);
        let blob = hash3(u / HOLE_BLOCK_PX, v / HOLE_BLOCK_PX, slow ^ m as u32);
        if ((blob & 0xffff) as f32 / 65535.0) < holes {
            *d = f32::NAN;
            continue;
        }
        let h = hash3(u, v, salt);
        if ((h >> 16) as f32 / 65535.0) < OUTLIER_FRACTION {
            *d = zed::MIN_DEPTH_M + (h & 0xff) as f32 / 255.0 * 10.0;
            continue;
        }
        // Irwin–Hall: the sum of four uniforms, centred and scaled, is close to N(0, 1).
        let g =
            ((h & 0xff) + ((h >> 8) & 0xff) + ((h >> 16) & 0xff) + (h >> 24)) as f32 / 255.0 - 2.0;
        *d = z + z * z * k * g * 1.732;
    }
}

/// The `sgbm` depth mode: StereoSGBM on the rendered pair.
pub struct SgbmDepth {
    matcher: StereoMatcher,
    grey_left: Vec<u8>,
    grey_right: Vec<u8>,
}

impl SgbmDepth {
    pub fn new(camera: &CameraModel) -> Result<Self, ms3l_drivers::DriverError> {
        let n = camera.pixels();
        Ok(Self {
            matcher: StereoMatcher::new(
                SgbmParams::for_width(camera.width),
                camera.fx,
                camera.baseline_m,
            )?,
            grey_left: vec![0; n],
            grey_right: vec![0; n],
        })
    }

    pub fn params(&self) -> &SgbmParams {
        self.matcher.params()
    }

    pub fn compute(
        &mut self,
        camera: &CameraModel,
        left: &[u8],
        right: &[u8],
        depth: &mut [f32],
    ) -> Result<(), ms3l_drivers::DriverError> {
        rgb_to_grey(left, &mut self.grey_left);
        rgb_to_grey(right, &mut self.grey_right);
        self.matcher.compute_depth(
            &self.grey_left,
            &self.grey_right,
            camera.width,
            camera.height,
            depth,
        )
    }
}

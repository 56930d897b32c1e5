//! Depth as the ZED would report it, from the renderer's true depth.
//!
//! - `model`: true depth with noise growing with z² (σ_z = z²·σ_d/(fx·B)), blob-shaped holes on
//!   surfaces stereo cannot match (glass; plain paint the more the closer it is, as SGBM), a few
//!   speckle outliers, and NaN under 0.5 m and beyond 20 m. Cheap enough for every frame.
//! - `sgbm`: OpenCV StereoSGBM on the rendered pair, the camera driver's own code.

use ms3l_drivers::stereo::{SgbmParams, StereoMatcher, rgb_to_grey};
use ms3l_schemas::limits::zed;

use crate::render::{CameraModel, SURFACE_NONE, hash3};

const TABLE_LEN: usize = 1 << 14;

/// Per-pixel randomness by table lookup (a hash per pixel doubles the cost of the model): low
/// byte → a standard normal, next 16 bits → the outlier draw, top byte → the outlier's depth.
static RANDOM: std::sync::LazyLock<Vec<u32>> =
    std::sync::LazyLock::new(|| (0..TABLE_LEN as u32).map(|i| hash3(i, 0x6c8e_9cf5, 17)).collect());

/// 256 quantiles of N(0, 1).
static NORMAL: std::sync::LazyLock<[f32; 256]> = std::sync::LazyLock::new(|| {
    let mut q = [0f32; 256];
    for (i, v) in q.iter_mut().enumerate() {
        // Inverse of the logistic approximation of the normal CDF (good to ~1 %).
        let p = (i as f32 + 0.5) / 256.0;
        *v = (p / (1.0 - p)).ln() / 1.702;
    }
    q
});
use crate::scene::Material;

/// How the simulator turns a rendered frame into the depth map the robot sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthMode {
    /// True depth with the ZED's noise, holes and outliers applied by a model (fast).
    Model,
    /// StereoSGBM on the rendered left/right pair, as the camera driver does it (slow, real).
    Sgbm,
    /// The renderer's own depth within the ZED's range, without noise, holes or wrong matches:
    /// no sensor gives it, so it measures what a rule on depth could do at best.
    Exact,
}

impl std::str::FromStr for DepthMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "model" => Ok(DepthMode::Model),
            "sgbm" => Ok(DepthMode::Sgbm),
            "exact" => Ok(DepthMode::Exact),
            other => Err(format!("unknown depth mode {other:?} (model | sgbm | exact)")),
        }
    }
}

/// Sub-pixel matching error of the model (px).
pub const SIGMA_DISPARITY_PX: f32 = 0.25;
/// Fraction of valid pixels replaced by a random depth (exercises the sensor policy's 2σ test).
pub const OUTLIER_FRACTION: f32 = 0.002;
/// Holes come in blobs of this many pixels square, like SGBM's.
const HOLE_BLOCK_PX: u32 = 8;

/// Applies the `exact` depth mode to the true depth in place: what the ZED cannot range (nothing
/// there, nearer than it sees, farther than it reaches) is invalid, the rest is left exact.
pub fn apply_exact(materials: &[u8], depth: &mut [f32]) {
    for (d, &m) in depth.iter_mut().zip(materials) {
        if m == SURFACE_NONE || !(zed::MIN_DEPTH_M..=zed::MAX_DEPTH_M).contains(d) {
            *d = f32::NAN;
        }
    }
}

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
    let (mut last_key, mut last_blob) = ((u32::MAX, u32::MAX, 0u8), 0.0f32);
    for (i, (d, &m)) in depth.iter_mut().zip(materials).enumerate() {
        let z = *d;
        if m == SURFACE_NONE || !(zed::MIN_DEPTH_M..=zed::MAX_DEPTH_M).contains(&z) {
            *d = f32::NAN;
            continue;
        }
        let (u, v) = (i as u32 % width, i as u32 / width);
        let material = Material::from_index(m);
        // Holes are decided per 8 × 8 block: hash once per block and material along a row.
        let key = (u / HOLE_BLOCK_PX, v / HOLE_BLOCK_PX, m);
        if key != last_key {
            last_key = key;
            last_blob = (hash3(key.0, key.1, slow ^ m as u32) & 0xffff) as f32 / 65535.0;
        }
        let holes = material.map_or(0.0, |mat| mat.depth_hole_probability(z / camera.fx));
        if last_blob < holes {
            *d = f32::NAN;
            continue;
        }
        let r = RANDOM[(i + salt as usize) & (TABLE_LEN - 1)];
        if (((r >> 8) & 0xffff) as f32 / 65535.0) < OUTLIER_FRACTION {
            *d = zed::MIN_DEPTH_M + (r >> 24) as f32 / 255.0 * 10.0;
            continue;
        }
        let g = NORMAL[(r & 0xff) as usize];
        *d = z + z * z * k * g;
    }
}

/// The `sgbm` depth mode: StereoSGBM on the rendered pair.
pub struct SgbmDepth {
    matcher: StereoMatcher,
    grey_left: Vec<u8>,
    grey_right: Vec<u8>,
}

impl SgbmDepth {
    /// A matcher sized for `camera`, with the driver's parameters for its width.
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

    /// The matcher's parameters.
    pub fn params(&self) -> &SgbmParams {
        self.matcher.params()
    }

    /// Depth (m, NaN = invalid) of the left RGB8 image into `depth`, from the RGB8 pair.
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

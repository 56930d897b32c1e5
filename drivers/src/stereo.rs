//! Stereo depth with OpenCV StereoSGBM (3-way mode), the way the ZED driver computes it: rectified
//! grey pair in, metric depth out (f32 metres, NaN where matching failed or out of the ZED's range).

use opencv::calib3d::{StereoSGBM, StereoSGBM_MODE_SGBM_3WAY};
use opencv::core::{Mat, Ptr};
use opencv::prelude::*;

use ms3l_schemas::limits::zed;

use crate::DriverError;

fn cv(context: &'static str) -> impl FnOnce(opencv::Error) -> DriverError {
    move |source| DriverError::OpenCv { context, source }
}

/// StereoSGBM parameters (the defaults are values commonly used with the ZED at these sizes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SgbmParams {
    /// Multiple of 16; sets the nearest measurable depth (fx·B / num_disparities).
    pub num_disparities: i32,
    /// Odd matching block size.
    pub block_size: i32,
    /// Uniqueness margin in percent: how much better the best match must be than the second.
    pub uniqueness_ratio: i32,
    /// Largest area (px) of a smooth-disparity blob still treated as speckle noise and invalidated.
    pub speckle_window: i32,
    /// Largest disparity variation (px) within one speckle blob (OpenCV scales it by 16).
    pub speckle_range: i32,
    /// Largest left-right consistency difference (px) before a match is rejected.
    pub disp12_max_diff: i32,
    /// Clip of the prefiltered image derivatives (OpenCV's `preFilterCap`).
    pub prefilter_cap: i32,
}

impl SgbmParams {
    /// Defaults for a pair `width` pixels wide: 96 disparities at VGA (0.44 m nearest), scaled down
    /// with the width and rounded to a multiple of 16.
    pub fn for_width(width: u32) -> Self {
        Self {
            num_disparities: zed::sgbm_num_disparities(width) as i32,
            block_size: zed::SGBM_BLOCK_SIZE as i32,
            uniqueness_ratio: 10,
            speckle_window: 100,
            speckle_range: 2,
            disp12_max_diff: 1,
            prefilter_cap: 63,
        }
    }
}

/// A reusable matcher: buffers are allocated once for a given size.
pub struct StereoMatcher {
    sgbm: Ptr<StereoSGBM>,
    params: SgbmParams,
    fx_px: f32,
    baseline_m: f32,
    disparity: Mat,
}

impl StereoMatcher {
    /// A matcher with `params` for a pair of focal length `fx_px` (px) and baseline `baseline_m`
    /// (m), which turn disparities into metres.
    pub fn new(params: SgbmParams, fx_px: f32, baseline_m: f32) -> Result<Self, DriverError> {
        let channels = 1;
        let p1 = 8 * channels * params.block_size * params.block_size;
        let sgbm = StereoSGBM::create(
            0,
            params.num_disparities,
            params.block_size,
            p1,
            4 * p1,
            params.disp12_max_diff,
            params.prefilter_cap,
            params.uniqueness_ratio,
            params.speckle_window,
            params.speckle_range,
            StereoSGBM_MODE_SGBM_3WAY,
        )
        .map_err(cv("StereoSGBM::create"))?;
        Ok(Self { sgbm, params, fx_px, baseline_m, disparity: Mat::default() })
    }

    /// The parameters it was created with.
    pub fn params(&self) -> &SgbmParams {
        &self.params
    }

    /// Depth of the left image from a rectified grey pair (`width`×`height`, row-major, no padding)
    /// into `depth` (metres; NaN = invalid or outside 0.5–20 m).
    pub fn compute_depth(
        &mut self,
        left_grey: &[u8],
        right_grey: &[u8],
        width: u32,
        height: u32,
        depth: &mut [f32],
    ) -> Result<(), DriverError> {
        let n = width as usize * height as usize;
        if left_grey.len() != n || right_grey.len() != n || depth.len() != n {
            return Err(DriverError::Input(format!(
                "stereo: {width}×{height} needs {n} px, got left {} right {} depth {}",
                left_grey.len(),
                right_grey.len(),
                depth.len()
            )));
        }
        let left = Mat::new_rows_cols_with_data(height as i32, width as i32, left_grey)
            .map_err(cv("wrap left image"))?;
        let right = Mat::new_rows_cols_with_data(height as i32, width as i32, right_grey)
            .map_err(cv("wrap right image"))?;
        self.sgbm.compute(&left, &right, &mut self.disparity).map_err(cv("StereoSGBM::compute"))?;
        let disparity = self.disparity.data_typed::<i16>().map_err(cv("read disparity"))?;
        let fb = self.fx_px * self.baseline_m * 16.0; // disparities are fixed point, 4 fraction bits
        for (d, &raw) in depth.iter_mut().zip(disparity) {
            *d = if raw > 0 {
                let z = fb / raw as f32;
                if (zed::MIN_DEPTH_M..=zed::MAX_DEPTH_M).contains(&z) { z } else { f32::NAN }
            } else {
                f32::NAN
            };
        }
        Ok(())
    }
}

/// Limits OpenCV's worker threads (benchmarks measure one core).
pub fn set_threads(n: i32) -> Result<(), DriverError> {
    opencv::core::set_num_threads(n).map_err(cv("set_num_threads"))
}

/// ITU-R BT.601 luma of packed RGB8, in integer arithmetic.
pub fn rgb_to_grey(rgb: &[u8], grey: &mut [u8]) {
    for (g, px) in grey.iter_mut().zip(rgb.chunks_exact(3)) {
        *g = ((77 * px[0] as u32 + 150 * px[1] as u32 + 29 * px[2] as u32) >> 8) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hash(x: u32) -> u32 {
        let mut h = x.wrapping_mul(0x9e37_79b9);
        h ^= h >> 15;
        h = h.wrapping_mul(0x85eb_ca6b);
        h ^ (h >> 13)
    }

    #[test]
    fn recovers_a_known_disparity_on_texture() {
        let (w, h) = (320u32, 120u32);
        let shift = 20usize;
        // Blocky random texture; the right image sees it shifted left by `shift` pixels.
        let tex = |x: usize, y: usize| {
            (hash((x / 3) as u32 * 7919 + (y / 3) as u32 * 104_729) & 0xff) as u8
        };
        let mut left = vec![0u8; (w * h) as usize];
        let mut right = vec![0u8; (w * h) as usize];
        for y in 0..h as usize {
            for x in 0..w as usize {
                left[y * w as usize + x] = tex(x + 1000, y);
                right[y * w as usize + x] = tex(x + 1000 + shift, y);
            }
        }
        let params = SgbmParams::for_width(w);
        let mut m = StereoMatcher::new(params, 200.0, 0.12).unwrap();
        let mut depth = vec![0f32; (w * h) as usize];
        m.compute_depth(&left, &right, w, h, &mut depth).unwrap();
        let expected = 200.0 * 0.12 / shift as f32;
        let valid: Vec<f32> = depth.iter().copied().filter(|d| d.is_finite()).collect();
        assert!(valid.len() > depth.len() / 2, "{} valid", valid.len());
        let good = valid.iter().filter(|d| (**d - expected).abs() < 0.05 * expected).count();
        assert!(good as f32 > 0.95 * valid.len() as f32, "{good}/{}", valid.len());
    }

    #[test]
    fn wrong_sizes_are_refused() {
        let mut m = StereoMatcher::new(SgbmParams::for_width(64), 100.0, 0.12).unwrap();
        let err = m.compute_depth(&[0; 10], &[0; 10], 64, 64, &mut [0.0; 10]).unwrap_err();
        assert!(err.to_string().contains("64×64"));
    }

    #[test]
    fn grey_conversion() {
        let mut g = [0u8; 3];
        rgb_to_grey(&[255, 255, 255, 0, 0, 0, 255, 0, 0], &mut g);
        assert_eq!(g, [255, 0, 76]);
    }
}

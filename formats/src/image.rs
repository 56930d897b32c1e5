//! Bringing a camera frame to the network's input: an area-averaging (box filter) resize of RGB8,
//! the same thing OpenCV's `INTER_AREA` does when shrinking, so fine texture is averaged rather than
//! aliased. The weight tables and the scratch row are kept, so a frame costs no allocation.

/// A buffer that does not hold the image its size says.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// The source is shorter than its rows need, or a row is shorter than its pixels.
    #[error(
        "source {width}×{height} with a stride of {stride} bytes needs {need} bytes, got {got}"
    )]
    Source {
        /// Width (px).
        width: usize,
        /// Height (px).
        height: usize,
        /// Bytes per row.
        stride: usize,
        /// Bytes the image needs.
        need: usize,
        /// Bytes given.
        got: usize,
    },
    /// The destination is not exactly width × height (× channels) elements.
    #[error("destination {width}×{height} needs {need} elements, got {got}")]
    Destination {
        /// Width (px).
        width: usize,
        /// Height (px).
        height: usize,
        /// Elements it needs.
        need: usize,
        /// Elements given.
        got: usize,
    },
}

/// Per destination index: the source indices and weights that make it (weights sum to 1).
#[derive(Debug, Clone, Default)]
struct Taps {
    start: Vec<u32>,
    weights: Vec<Vec<f32>>,
}

impl Taps {
    fn new(src: usize, dst: usize) -> Self {
        let scale = src as f64 / dst as f64;
        let mut taps = Taps::default();
        for d in 0..dst {
            let (lo, hi) = (d as f64 * scale, (d + 1) as f64 * scale);
            let first = lo.floor() as usize;
            let last = (hi.ceil() as usize).min(src).max(first + 1);
            let w: Vec<f32> = (first..last)
                .map(|s| {
                    let overlap = (hi.min(s as f64 + 1.0) - lo.max(s as f64)).max(0.0);
                    (overlap / scale) as f32
                })
                .collect();
            taps.start.push(first as u32);
            taps.weights.push(w);
        }
        taps
    }
}

/// Resizes RGB8 images of one source size to one destination size.
#[derive(Debug, Clone)]
pub struct Resizer {
    src: (usize, usize),
    dst: (usize, usize),
    columns: Taps,
    rows: Taps,
    /// One horizontally resized source row at a time: dst width × 3.
    scratch: Vec<f32>,
    /// The vertical accumulator: dst width × 3.
    acc: Vec<f32>,
}

impl Resizer {
    /// Tables for `src` → `dst` (width, height in px).
    pub fn new((src_w, src_h): (usize, usize), (dst_w, dst_h): (usize, usize)) -> Self {
        Self {
            src: (src_w, src_h),
            dst: (dst_w, dst_h),
            columns: Taps::new(src_w, dst_w),
            rows: Taps::new(src_h, dst_h),
            scratch: vec![0.0; dst_w * 3],
            acc: vec![0.0; dst_w * 3],
        }
    }

    /// The source size (width, height).
    pub fn source(&self) -> (usize, usize) {
        self.src
    }

    /// The destination size (width, height).
    pub fn destination(&self) -> (usize, usize) {
        self.dst
    }

    /// `src`: rows of `stride` bytes, RGB8; `dst`: packed dst width × height × 3. Buffers that do
    /// not match the sizes are an error (they may come from another process's image header).
    pub fn resize(&mut self, src: &[u8], stride: usize, dst: &mut [u8]) -> Result<(), ImageError> {
        let (sw, sh) = self.src;
        let (dw, dh) = self.dst;
        let need = stride * sh.saturating_sub(1) + sw * 3;
        if sw == 0 || sh == 0 || stride < sw * 3 || src.len() < need {
            let got = src.len();
            return Err(ImageError::Source { width: sw, height: sh, stride, need, got });
        }
        if dst.len() != dw * dh * 3 {
            let (need, got) = (dw * dh * 3, dst.len());
            return Err(ImageError::Destination { width: dw, height: dh, need, got });
        }
        for (dy, (&y0, wy)) in self.rows.start.iter().zip(&self.rows.weights).enumerate() {
            self.acc.fill(0.0);
            for (k, &wr) in wy.iter().enumerate() {
                let row = &src[(y0 as usize + k) * stride..][..sw * 3];
                for (dx, (&x0, wx)) in
                    self.columns.start.iter().zip(&self.columns.weights).enumerate()
                {
                    let mut px = [0f32; 3];
                    for (j, &wc) in wx.iter().enumerate() {
                        let s = &row[(x0 as usize + j) * 3..][..3];
                        px[0] += wc * s[0] as f32;
                        px[1] += wc * s[1] as f32;
                        px[2] += wc * s[2] as f32;
                    }
                    self.scratch[dx * 3..dx * 3 + 3].copy_from_slice(&px);
                }
                for (a, s) in self.acc.iter_mut().zip(&self.scratch) {
                    *a += wr * s;
                }
            }
            let out = &mut dst[dy * dw * 3..(dy + 1) * dw * 3];
            for (o, a) in out.iter_mut().zip(&self.acc) {
                *o = (a + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
        Ok(())
    }
}

/// Nearest-neighbour shrink of a depth map (averaging would invent depths across edges and NaNs).
pub fn resize_depth_nearest(
    src: &[f32],
    (sw, sh): (usize, usize),
    dst: &mut [f32],
    (dw, dh): (usize, usize),
) -> Result<(), ImageError> {
    if src.len() != sw * sh || (src.is_empty() && dw * dh > 0) {
        let (need, got) = (sw * sh * 4, src.len() * 4);
        return Err(ImageError::Source { width: sw, height: sh, stride: sw * 4, need, got });
    }
    if dst.len() != dw * dh {
        return Err(ImageError::Destination {
            width: dw,
            height: dh,
            need: dw * dh,
            got: dst.len(),
        });
    }
    for y in 0..dh {
        let sy = ((y as f64 + 0.5) * sh as f64 / dh as f64) as usize;
        for x in 0..dw {
            let sx = ((x as f64 + 0.5) * sw as f64 / dw as f64) as usize;
            dst[y * dw + x] = src[sy.min(sh - 1) * sw + sx.min(sw - 1)];
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_and_uniform_images_survive() {
        let src: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let mut out = vec![0u8; src.len()];
        Resizer::new((4, 3), (4, 3)).resize(&src, 12, &mut out).unwrap();
        assert_eq!(out, src);
        let grey = vec![90u8; 672 * 376 * 3];
        let mut small = vec![0u8; 128 * 128 * 3];
        Resizer::new((672, 376), (128, 128)).resize(&grey, 672 * 3, &mut small).unwrap();
        assert!(small.iter().all(|&v| v == 90));
    }

    #[test]
    fn shrinking_averages_blocks() {
        // 4×2 → 2×1: each output pixel is the mean of a 2×2 block.
        let mut src = vec![0u8; 4 * 2 * 3];
        for (i, v) in [0u8, 100, 200, 40].iter().enumerate() {
            for y in 0..2 {
                src[y * 12 + i * 3..y * 12 + i * 3 + 3].fill(*v);
            }
        }
        let mut out = vec![0u8; 2 * 3];
        Resizer::new((4, 2), (2, 1)).resize(&src, 12, &mut out).unwrap();
        assert_eq!(out, vec![50, 50, 50, 120, 120, 120]);
        // Non-integer ratio: 3 → 2 weights the middle pixel half to each side.
        let src = [0u8, 0, 0, 90, 90, 90, 180, 180, 180];
        let mut out = vec![0u8; 6];
        Resizer::new((3, 1), (2, 1)).resize(&src, 9, &mut out).unwrap();
        assert_eq!(out, vec![30, 30, 30, 150, 150, 150]);
    }

    #[test]
    fn depth_keeps_invalid_pixels_as_they_are() {
        let src = [1.0, f32::NAN, 3.0, 4.0];
        let mut dst = [0f32; 1];
        resize_depth_nearest(&src, (2, 2), &mut dst, (1, 1)).unwrap();
        assert_eq!(dst[0], 4.0);
        let mut same = [0f32; 4];
        resize_depth_nearest(&src, (2, 2), &mut same, (2, 2)).unwrap();
        assert!(same[1].is_nan() && same[3] == 4.0);
    }

    #[test]
    fn buffers_that_do_not_match_their_sizes_are_errors() {
        let mut out = vec![0u8; 6];
        let e = Resizer::new((4, 2), (2, 1)).resize(&[0; 20], 12, &mut out).unwrap_err();
        assert_eq!(e, ImageError::Source { width: 4, height: 2, stride: 12, need: 24, got: 20 });
        let e = Resizer::new((4, 2), (2, 1)).resize(&[0; 24], 12, &mut out[..5]).unwrap_err();
        assert!(matches!(e, ImageError::Destination { need: 6, got: 5, .. }), "{e}");
        assert!(Resizer::new((0, 0), (2, 1)).resize(&[], 0, &mut out).is_err());
        let mut dst = [0f32; 1];
        assert!(resize_depth_nearest(&[1.0; 3], (2, 2), &mut dst, (1, 1)).is_err());
        assert!(resize_depth_nearest(&[], (0, 0), &mut dst, (1, 1)).is_err());
        assert!(resize_depth_nearest(&[1.0; 4], (2, 2), &mut [0f32; 2], (1, 1)).is_err());
    }
}

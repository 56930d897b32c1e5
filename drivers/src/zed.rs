//! The ZED stereo camera as a UVC webcam: the factory calibration file
//! (`SN<serial>.conf`), rectification maps from it, and the side-by-side frame split. The raw UVC
//! frames are not rectified; depth needs rectified pairs.

use std::path::Path;

use opencv::core::{CV_32FC1, CV_64F, Mat, Rect, Scalar, Size};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};

use ms3l_schemas::limits::zed::Mode;

use crate::DriverError;

fn cv(context: &'static str) -> impl FnOnce(opencv::Error) -> DriverError {
    move |source| DriverError::OpenCv { context, source }
}

/// The calibration file's section suffix for a mode.
pub fn section_suffix(mode: Mode) -> &'static str {
    match mode {
        Mode::Vga => "VGA",
        Mode::Hd720 => "HD",
        Mode::Hd1080 => "FHD",
        Mode::Hd2k => "2K",
    }
}

/// The mode whose per-eye size is `width`×`height`.
pub fn mode_for_eye(width: u32, height: u32) -> Option<Mode> {
    Mode::ALL.into_iter().find(|m| m.size() == (width, height))
}

/// One eye's pinhole model and distortion (OpenCV's k1, k2, p1, p2, k3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal lengths (px).
    pub fx: f64,
    /// Focal lengths (px).
    pub fy: f64,
    /// Principal point (px).
    pub cx: f64,
    /// Principal point (px).
    pub cy: f64,
    /// Distortion k1, k2, p1, p2, k3.
    pub dist: [f64; 5],
}

/// Both eyes and their relative pose for one mode.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoCalibration {
    /// The mode the values are for.
    pub mode: Mode,
    /// Left eye.
    pub left: Intrinsics,
    /// Right eye.
    pub right: Intrinsics,
    /// Baseline (mm).
    pub baseline_mm: f64,
    /// Right eye offset y, z (mm).
    pub ty_tz_mm: (f64, f64),
    /// Rotation of the right eye as a Rodrigues vector (RX, CV, RZ), rad.
    pub rodrigues: [f64; 3],
}

/// A calibration file that cannot be used; the message names the file, line and key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {message}")]
pub struct CalibrationError {
    /// The file (or source name).
    pub file: String,
    /// What is wrong, with the section, key and line.
    pub message: String,
}

impl StereoCalibration {
    /// Reads `path` for `mode`.
    pub fn load(path: &Path, mode: Mode) -> Result<Self, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|e| CalibrationError {
            file: path.display().to_string(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, &path.display().to_string(), mode)
    }

    /// Parses the INI text of a `SN<serial>.conf`; `file` names it in errors.
    pub fn parse(text: &str, file: &str, mode: Mode) -> Result<Self, CalibrationError> {
        let err = |message: String| CalibrationError { file: file.to_owned(), message };
        // (section, key) → (value, line)
        let mut values: Vec<(String, String, f64, usize)> = vec![];
        let mut section = String::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split(['#', ';']).next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            if let Some(name) = line.strip_prefix('[') {
                let name = name
                    .strip_suffix(']')
                    .ok_or_else(|| err(format!("line {}: `{line}`: a section needs a ]", i + 1)))?;
                section = name.trim().to_owned();
                continue;
            }
            let (key, value) = line
                .split_once('=')
                .ok_or_else(|| err(format!("line {}: `{line}`: expected key = value", i + 1)))?;
            let (key, value) = (key.trim(), value.trim());
            let v: f64 = value.parse().map_err(|_| {
                err(format!("line {}: [{section}] {key} = `{value}`: not a number", i + 1))
            })?;
            if !v.is_finite() {
                return Err(err(format!(
                    "line {}: [{section}] {key} = {value}: not finite",
                    i + 1
                )));
            }
            values.push((section.clone(), key.to_owned(), v, i + 1));
        }
        let find = |sec: &str, key: &str| {
            values.iter().find(|(s, k, _, _)| s == sec && k.eq_ignore_ascii_case(key)).map(|v| v.2)
        };
        let need = |sec: &str, key: &str| {
            find(sec, key).ok_or_else(|| err(format!("[{sec}] {key}: missing")))
        };
        let suffix = section_suffix(mode);
        let eye = |side: &str| -> Result<Intrinsics, CalibrationError> {
            let sec = format!("{side}_CAM_{suffix}");
            let fx = need(&sec, "fx")?;
            let fy = need(&sec, "fy")?;
            for (k, v) in [("fx", fx), ("fy", fy)] {
                if v <= 0.0 {
                    return Err(err(format!("[{sec}] {k} = {v}: must be positive")));
                }
            }
            let opt = |k: &str| find(&sec, k).unwrap_or(0.0);
            Ok(Intrinsics {
                fx,
                fy,
                cx: need(&sec, "cx")?,
                cy: need(&sec, "cy")?,
                dist: [need(&sec, "k1")?, need(&sec, "k2")?, opt("p1"), opt("p2"), opt("k3")],
            })
        };
        let (left, right) = (eye("LEFT")?, eye("RIGHT")?);
        let baseline_mm = need("STEREO", "Baseline")?;
        if baseline_mm <= 0.0 {
            return Err(err(format!("[STEREO] Baseline = {baseline_mm}: must be positive (mm)")));
        }
        let per_mode = |key: &str| {
            find("STEREO", &format!("{key}_{suffix}"))
                .or_else(|| find("STEREO", key))
                .unwrap_or(0.0)
        };
        let (w, _) = mode.size();
        // A VGA fx near the HD value is the early-production error tobybreckon's script corrects.
        if mode == Mode::Vga && left.fx > 0.8 * f64::from(w) {
            return Err(err(format!(
                "[LEFT_CAM_VGA] fx = {}: a VGA focal length is ≈ 350 px; this looks like the HD value",
                left.fx
            )));
        }
        Ok(Self {
            mode,
            left,
            right,
            baseline_mm,
            ty_tz_mm: (per_mode("TY"), per_mode("TZ")),
            rodrigues: [per_mode("RX"), per_mode("CV"), per_mode("RZ")],
        })
    }

    /// An ideal, already rectified pair (no distortion, no rotation, ZED baseline): for sources
    /// without a calibration file, such as synthetic or pre-rectified recordings.
    pub fn ideal(mode: Mode) -> Self {
        let (w, h) = mode.size();
        let eye = Intrinsics {
            fx: f64::from(mode.fx_px()),
            fy: f64::from(mode.fx_px()),
            cx: f64::from(w) / 2.0,
            cy: f64::from(h) / 2.0,
            dist: [0.0; 5],
        };
        Self {
            mode,
            left: eye,
            right: eye,
            baseline_mm: f64::from(ms3l_schemas::limits::zed::BASELINE_M) * 1000.0,
            ty_tz_mm: (0.0, 0.0),
            rodrigues: [0.0; 3],
        }
    }
}

fn camera_matrix(i: &Intrinsics) -> Result<Mat, DriverError> {
    Mat::from_slice_2d(&[[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]])
        .map_err(cv("camera matrix"))
}

/// Rectification maps for both eyes, built once; `remap` per frame.
pub struct Rectifier {
    maps: [(Mat, Mat); 2],
    size: Size,
    fx_px: f32,
    baseline_m: f32,
    scratch: Mat,
}

impl Rectifier {
    /// Maps for `calib` (zed-open-capture's `initCalibration` recipe: `stereoRectify` with
    /// `CALIB_ZERO_DISPARITY`, α = 0, then `initUndistortRectifyMap` per eye).
    pub fn new(calib: &StereoCalibration) -> Result<Self, DriverError> {
        let (w, h) = calib.mode.size();
        let size = Size::new(w as i32, h as i32);
        let (k1, k2) = (camera_matrix(&calib.left)?, camera_matrix(&calib.right)?);
        let d1 = Mat::from_slice(&calib.left.dist)
            .map_err(cv("left distortion"))?
            .try_clone()
            .map_err(cv("left distortion"))?;
        let d2 = Mat::from_slice(&calib.right.dist)
            .map_err(cv("right distortion"))?
            .try_clone()
            .map_err(cv("right distortion"))?;
        let rvec = Mat::from_slice(&calib.rodrigues)
            .map_err(cv("rotation"))?
            .try_clone()
            .map_err(cv("rotation"))?;
        let mut r = Mat::default();
        calib3d::rodrigues_def(&rvec, &mut r).map_err(cv("Rodrigues"))?;
        // The right eye sits `Baseline` to the right: x of the left origin in the right frame.
        let t = Mat::from_slice_2d(&[[-calib.baseline_mm], [calib.ty_tz_mm.0], [calib.ty_tz_mm.1]])
            .map_err(cv("translation"))?;
        let (mut r1, mut r2, mut p1, mut p2, mut q) =
            (Mat::default(), Mat::default(), Mat::default(), Mat::default(), Mat::default());
        calib3d::stereo_rectify(
            &k1,
            &d1,
            &k2,
            &d2,
            size,
            &r,
            &t,
            &mut r1,
            &mut r2,
            &mut p1,
            &mut p2,
            &mut q,
            calib3d::CALIB_ZERO_DISPARITY,
            0.0,
            size,
            None,
            None,
        )
        .map_err(cv("stereoRectify"))?;
        let mut maps = [(Mat::default(), Mat::default()), (Mat::default(), Mat::default())];
        for (i, (k, d, rr, p)) in
            [(&k1, &d1, &r1, &p1), (&k2, &d2, &r2, &p2)].into_iter().enumerate()
        {
            let (mx, my) = &mut maps[i];
            calib3d::init_undistort_rectify_map(k, d, rr, p, size, CV_32FC1, mx, my)
                .map_err(cv("initUndistortRectifyMap"))?;
        }
        let at = |m: &Mat, r: i32, c: i32| -> Result<f64, DriverError> {
            if m.typ() != CV_64F {
                return Err(DriverError::Input("stereoRectify: projection is not CV_64F".into()));
            }
            m.at_2d::<f64>(r, c).copied().map_err(cv("read projection"))
        };
        let fx = at(&p1, 0, 0)?;
        let baseline_m = (-at(&p2, 0, 3)? / at(&p2, 0, 0)? / 1000.0) as f32;
        Ok(Self { maps, size, fx_px: fx as f32, baseline_m, scratch: Mat::default() })
    }

    /// Focal length of the rectified pair (px), at the calibration's size.
    pub fn fx_px(&self) -> f32 {
        self.fx_px
    }

    /// Baseline of the rectified pair (m).
    pub fn baseline_m(&self) -> f32 {
        self.baseline_m
    }

    /// Rectifies one eye's image (`right` false: the left eye) in place (any channel count).
    pub fn rectify(&mut self, image: &mut Mat, right: bool) -> Result<(), DriverError> {
        if image.size().map_err(cv("size"))? != self.size {
            return Err(DriverError::Input(format!(
                "rectify: image {:?} but the calibration is for {:?}",
                image.size().ok(),
                self.size
            )));
        }
        let (mx, my) = &self.maps[usize::from(right)];
        imgproc::remap(
            image,
            &mut self.scratch,
            mx,
            my,
            imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::default(),
        )
        .map_err(cv("remap"))?;
        std::mem::swap(image, &mut self.scratch);
        Ok(())
    }
}

/// How a side-by-side frame is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameFormat {
    /// Raw UVC YUYV (`CV_8UC2`, `CAP_PROP_CONVERT_RGB` = 0).
    Yuyv,
    /// BGR (`CV_8UC3`), as OpenCV decodes videos and images.
    Bgr,
}

/// A side-by-side frame split into the left eye in RGB and both eyes in grey (one conversion
/// each: the ZED gives YUYV or OpenCV BGR, the pipeline wants RGB).
pub fn split_side_by_side(
    frame: &Mat,
    format: FrameFormat,
    left_rgb: &mut Mat,
    left_grey: &mut Mat,
    right_grey: &mut Mat,
) -> Result<(), DriverError> {
    let (w2, h) = (frame.cols(), frame.rows());
    // The split column W is even, so no YUYV macropixel straddles it.
    if w2 % 4 != 0 || h == 0 {
        return Err(DriverError::Input(format!(
            "side-by-side frame {w2}×{h}: the width must be two equal eyes of even width"
        )));
    }
    let w = w2 / 2;
    let left = Mat::roi(frame, Rect::new(0, 0, w, h)).map_err(cv("left ROI"))?;
    let right = Mat::roi(frame, Rect::new(w, 0, w, h)).map_err(cv("right ROI"))?;
    let (rgb, grey) = match format {
        FrameFormat::Yuyv => (imgproc::COLOR_YUV2RGB_YUYV, imgproc::COLOR_YUV2GRAY_YUYV),
        FrameFormat::Bgr => (imgproc::COLOR_BGR2RGB, imgproc::COLOR_BGR2GRAY),
    };
    imgproc::cvt_color(&left, left_rgb, rgb, 0).map_err(cv("left to RGB"))?;
    imgproc::cvt_color(&left, left_grey, grey, 0).map_err(cv("left to grey"))?;
    imgproc::cvt_color(&right, right_grey, grey, 0).map_err(cv("right to grey"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "[LEFT_CAM_VGA]\nfx = 350.4\nfy = 350.4\ncx = 331.0\ncy = 189.7\nk1 = -0.17\nk2 = 0.027\np1 = 0\np2 = 0\n\n[RIGHT_CAM_VGA]\nfx=349.6\nfy=349.6\ncx=335.3\ncy=189.5\nk1=-0.175\nk2=0.0269\n\n[LEFT_CAM_HD]\nfx=700.8\nfy=700.8\ncx=640\ncy=360\nk1=0\nk2=0\n[RIGHT_CAM_HD]\nfx=698.8\nfy=698.8\ncx=640\ncy=360\nk1=0\nk2=0\n\n[STEREO]\nBaseline = 119.997\nTY = 0.1\nCV_VGA = 0.0032\nRX_VGA = -0.0023\nRZ_VGA = -0.0006\nCV_HD = 0.001\n";

    #[test]
    fn a_factory_file_parses_per_mode() {
        let c = StereoCalibration::parse(FILE, "SN1010.conf", Mode::Vga).unwrap();
        assert_eq!(c.left.fx, 350.4);
        assert_eq!(c.right.dist, [-0.175, 0.0269, 0.0, 0.0, 0.0]);
        assert_eq!(c.rodrigues, [-0.0023, 0.0032, -0.0006]);
        assert_eq!((c.baseline_mm, c.ty_tz_mm), (119.997, (0.1, 0.0)));
        let hd = StereoCalibration::parse(FILE, "SN1010.conf", Mode::Hd720).unwrap();
        assert_eq!((hd.left.fx, hd.rodrigues), (700.8, [0.0, 0.001, 0.0]));
    }

    #[test]
    fn errors_name_the_file_the_key_and_the_line() {
        let e = |text: &str| {
            StereoCalibration::parse(text, "SN1.conf", Mode::Vga).unwrap_err().to_string()
        };
        assert_eq!(e(&FILE.replace("fx=349.6\n", "")), "SN1.conf: [RIGHT_CAM_VGA] fx: missing");
        assert_eq!(
            e(&FILE.replace("cy = 189.7", "cy = abc")),
            "SN1.conf: line 5: [LEFT_CAM_VGA] cy = `abc`: not a number"
        );
        assert!(
            e(&FILE.replace("Baseline = 119.997", "Baseline = -1"))
                .contains("[STEREO] Baseline = -1")
        );
        assert!(e(&FILE.replace("fx = 350.4", "fx = 700.8")).contains("looks like the HD value"));
        assert!(e("[LEFT_CAM_VGA\n").contains("line 1"));
        let missing =
            StereoCalibration::load(Path::new("/nonexistent/SN9.conf"), Mode::Vga).unwrap_err();
        assert!(missing.to_string().starts_with("/nonexistent/SN9.conf: cannot read"), "{missing}");
    }

    #[test]
    fn rectification_of_an_ideal_pair_is_the_identity_and_keeps_fx_and_baseline() {
        let mut r = Rectifier::new(&StereoCalibration::ideal(Mode::Vga)).unwrap();
        assert!((r.fx_px() - 350.0).abs() < 1e-3, "{}", r.fx_px());
        assert!((r.baseline_m() - 0.12).abs() < 1e-6, "{}", r.baseline_m());
        let data: Vec<u8> = (0..672 * 376).map(|i| ((i * 7919) % 251) as u8).collect();
        let mut img = Mat::new_rows_cols_with_data(376, 672, &data).unwrap().try_clone().unwrap();
        r.rectify(&mut img, true).unwrap();
        let out = img.data_bytes().unwrap();
        let same = out.iter().zip(&data).filter(|(a, b)| a == b).count();
        assert!(same as f64 > 0.99 * data.len() as f64, "{same} of {}", data.len());
        // A real file: the maps move pixels (distortion), fx and baseline stay near the file's.
        let c = StereoCalibration::parse(FILE, "SN1010.conf", Mode::Vga).unwrap();
        let r = Rectifier::new(&c).unwrap();
        assert!((r.fx_px() - 350.0).abs() < 30.0, "{}", r.fx_px());
        assert!((r.baseline_m() - 0.12).abs() < 0.001, "{}", r.baseline_m());
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        /// `text` with the byte at `at` replaced, `cut` bytes cut off its end and `tail` added.
        fn damage(text: &str, at: usize, byte: u8, cut: usize, tail: &str) -> String {
            let mut bytes = text.as_bytes().to_vec();
            let at = at % bytes.len();
            bytes[at] = byte;
            bytes.truncate(bytes.len() - cut % bytes.len());
            let mut text = String::from_utf8_lossy(&bytes).into_owned();
            text.push_str(tail);
            text
        }

        proptest! {
            /// A calibration file with a byte changed, cut short or grown is read (then every
            /// value is finite and the focal lengths and baseline positive) or refused naming
            /// the file: never a panic.
            #[test]
            fn a_damaged_calibration_is_read_whole_or_refused_naming_the_file(
                at in 0usize..2000,
                byte in any::<u8>(),
                cut in 0usize..2000,
                tail in ".{0,40}",
            ) {
                let text = damage(FILE, at, byte, cut, &tail);
                for mode in [Mode::Vga, Mode::Hd720] {
                    match StereoCalibration::parse(&text, "bad.conf", mode) {
                        Ok(c) => {
                            for eye in [&c.left, &c.right] {
                                prop_assert!(eye.fx > 0.0 && eye.fy > 0.0);
                                prop_assert!([eye.cx, eye.cy].iter().chain(&eye.dist).all(|v| v.is_finite()));
                            }
                            prop_assert!(c.baseline_mm > 0.0 && c.baseline_mm.is_finite());
                        }
                        Err(e) => prop_assert_eq!(e.file.as_str(), "bad.conf"),
                    }
                }
            }
        }
    }
}

//! `ms3l-camera --source DIR` on a synthetic side-by-side sequence with a known disparity, into
//! real shared memory: the left eye arrives as RGB (converted once from OpenCV's BGR), depth on
//! the same grid matches fx·B/d within 5 % in the textured region, and a calibration error names
//! its key.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{Ipc, IpcConfig};

const EYE: (usize, usize) = (672, 376);
/// Disparity at full VGA (px): Z = 350 · 0.12 / 24 = 1.75 m.
const DISPARITY: usize = 24;

/// A side-by-side BGR frame: a blocky random texture with R = t, G = 0, B = 255 − t in BGR
/// order, the right eye shifted left by `DISPARITY`.
fn write_frame(path: &Path, seed: u64) {
    let (w, h) = EYE;
    let tex = |x: usize, y: usize| -> u8 {
        let (bx, by) = (x / 2, y / 2);
        let mut v = (bx as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (by as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ seed;
        v ^= v >> 29;
        v = v.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        (v >> 56) as u8
    };
    let mut rgb = vec![0u8; 2 * w * h * 3];
    for y in 0..h {
        for x in 0..2 * w {
            let t = if x < w { tex(x, y) } else { tex(x - w + DISPARITY, y) };
            let i = (y * 2 * w + x) * 3;
            // PNG stores RGB; OpenCV reads it as BGR and the driver converts back.
            rgb[i..i + 3].copy_from_slice(&[t, 0, 255 - t]);
        }
    }
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), (2 * w) as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&rgb).unwrap();
}

const IDEAL: &str = "[LEFT_CAM_VGA]\nfx=350\nfy=350\ncx=336\ncy=188\nk1=0\nk2=0\n[RIGHT_CAM_VGA]\nfx=350\nfy=350\ncx=336\ncy=188\nk1=0\nk2=0\n[STEREO]\nBaseline=120\n";

#[test]
fn a_side_by_side_sequence_gives_rgb_left_frames_and_depth_within_5_percent() {
    let dir = std::env::temp_dir().join(format!("ms3l-camera-{}", std::process::id()));
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for i in 0..4 {
        write_frame(&frames.join(format!("{i:04}.png")), i);
    }
    let calib = dir.join("SN1.conf");
    std::fs::write(&calib, IDEAL).unwrap();
    let domain = IpcConfig::unique("t_camera").unwrap();
    let ipc = Ipc::with_config("test-inference", domain.clone()).unwrap();
    let left = ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::Buffered(4)).unwrap();
    let depth = ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4)).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_ms3l-camera"))
        .arg("--source")
        .arg(&frames)
        .arg("--calibration")
        .arg(&calib)
        .args(["--width", "336", "--frames", "4", "--fps", "10"])
        .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut seqs = vec![];
    let mut checked_depth = 0;
    while seqs.len() < 4 || checked_depth == 0 {
        if let Some(f) = left.wait(Duration::from_millis(100)).unwrap() {
            let h = *f.header();
            assert_eq!((h.width, h.height), (336, 188));
            let px = f.pixels();
            // R + B = 255 and G = 0 everywhere away from the border: RGB order, no BGR left.
            let (mut g, mut rb) = (0u64, 0i64);
            for p in px.chunks(3).skip(336 * 10).take(336 * 160) {
                g += u64::from(p[1]);
                rb += (i64::from(p[0]) + i64::from(p[2]) - 255).abs();
            }
            assert!(g < 336 * 160 && rb < 2 * 336 * 160, "G sum {g}, |R+B−255| sum {rb}");
            seqs.push(h.header.seq);
        }
        while let Some(d) = depth.receive().unwrap() {
            let values = d.depth().expect("Depth32F");
            assert_eq!(values.len(), 336 * 188);
            let src = d.header().header.source_frame().expect("depth names its frame");
            assert!(seqs.contains(&src.0) || src.0 <= 4, "{src:?}");
            // Textured region: right of the matcher's disparity band, inside the border.
            let mut zs: Vec<f32> = (20..168)
                .flat_map(|y| (60..320).map(move |x| (y, x)))
                .map(|(y, x)| values[y * 336 + x])
                .collect();
            let valid = zs.iter().filter(|z| z.is_finite()).count();
            assert!(valid as f64 > 0.8 * zs.len() as f64, "{valid} of {} valid", zs.len());
            zs.retain(|z| z.is_finite());
            zs.sort_by(f32::total_cmp);
            let median = zs[zs.len() / 2];
            let want = 350.0 * 0.12 / DISPARITY as f32;
            assert!((median - want).abs() < 0.05 * want, "median depth {median} m, want {want}");
            let within = zs.iter().filter(|z| (**z - want).abs() < 0.05 * want).count();
            assert!(within as f64 > 0.9 * zs.len() as f64, "{within} of {} within 5 %", zs.len());
            checked_depth += 1;
        }
    }
    assert_eq!(seqs, [0, 1, 2, 3]);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let report: serde_json::Value =
        serde_json::from_str(String::from_utf8(out.stdout).unwrap().lines().last().unwrap())
            .unwrap();
    assert_eq!(report["frames"], 4);
    assert!(report["depth_frames"].as_u64().unwrap() >= 2, "{report}");

    // A broken calibration file stops the driver with the key named.
    std::fs::write(&calib, IDEAL.replace("Baseline=120\n", "Baseline=twelve\n")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_ms3l-camera"))
        .arg("--source")
        .arg(&frames)
        .arg("--calibration")
        .arg(&calib)
        .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
        .env("RUST_LOG", "error")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("SN1.conf: line 16: [STEREO] Baseline = `twelve`: not a number"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

//! `ms3l-camera --device /dev/videoN|INDEX` (or `--source FILE|DIR`): the ZED over UVC. Captures
//! side-by-side frames (raw YUYV from V4L2, or BGR from a video file or an image folder),
//! splits the eyes, converts the left eye to RGB once, rectifies both with the factory
//! calibration (`--calibration SN<serial>.conf`), scales to the output grid and publishes
//! `camera/left` (RGB8) for every frame, stamped at capture. A worker thread computes StereoSGBM
//! depth on the same grid (`ms3l_drivers::stereo`, the matcher the simulator's `sgbm` mode
//! uses) and `camera/depth` follows whenever it is free: every frame if two cores allow, else
//! every other one. Depth outside 0.5–20 m is NaN, never clamped. Rates go to stdout at exit.

use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use ms3l_drivers::source_faults::{self, SourceFault};
use ms3l_drivers::stereo::{SgbmParams, StereoMatcher};
use ms3l_drivers::zed::{
    FrameFormat, Rectifier, StereoCalibration, mode_for_eye, split_side_by_side,
};
use ms3l_ipc::topics;
use ms3l_ipc::{ImageLimits, ImagePublisher, Ipc, monotonic_ns, shutdown};
use ms3l_schemas::limits::zed::Mode;
use ms3l_schemas::{Header, ImageEncoding};
use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};

#[derive(Parser)]
#[command(name = "ms3l-camera", version, about = "The ZED stereo camera over UVC, with SGBM depth")]
struct Args {
    /// V4L2 device: /dev/videoN or its index N.
    #[arg(long, conflicts_with = "source", required_unless_present = "source")]
    device: Option<String>,
    /// Play a side-by-side video file or a folder of side-by-side images (sorted by name)
    /// instead of a camera.
    #[arg(long)]
    source: Option<PathBuf>,
    /// Camera mode: vga (672×376 per eye) or hd720 (1280×720).
    #[arg(long, default_value = "vga")]
    mode: String,
    /// Frames per second (the camera's rate, or the playback rate of --source).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// The ZED factory calibration (SN<serial>.conf). Without it the pair is taken as rectified
    /// with the ZED's nominal focal length and baseline.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Output width (default: the eye's width); the height keeps the aspect ratio unless given.
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// StereoSGBM disparities (multiple of 16; default scales 96 at 672 px with the width).
    #[arg(long)]
    num_disparities: Option<i32>,
    /// StereoSGBM block size (odd).
    #[arg(long)]
    block_size: Option<i32>,
    #[arg(long)]
    uniqueness_ratio: Option<i32>,
    #[arg(long)]
    speckle_window: Option<i32>,
    #[arg(long)]
    speckle_range: Option<i32>,
    /// Stop after this many frames (0: run until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    frames: u64,
    /// With --source: start again at the end.
    #[arg(long = "loop")]
    repeat: bool,
    /// With --source: act out a camera fault (repeatable): `stall:N:S` delivers nothing for S
    /// seconds after frame N (the capture blocks, as when a USB stream stops), `rate:N:F` plays
    /// at F times --fps from frame N on (`rate:300:0.5`: half rate).
    #[arg(long = "fault", requires = "source", value_name = "FAULT")]
    faults: Vec<SourceFault>,
}

/// Where frames come from.
enum Input {
    Camera(videoio::VideoCapture),
    Video(videoio::VideoCapture),
    Images(Vec<PathBuf>, usize),
}

impl Input {
    /// The next frame and its capture stamp; `None` at the end of a source.
    fn next(&mut self, frame: &mut Mat, repeat: bool) -> Result<Option<u64>> {
        match self {
            Input::Camera(cap) => {
                // grab() returns when the driver hands over a buffer: that is the capture moment.
                if !cap.grab()? {
                    bail!("camera: grab failed (disconnected?)");
                }
                let stamp = monotonic_ns();
                cap.retrieve(frame, 0)?;
                Ok(Some(stamp))
            }
            Input::Video(cap) => {
                if !cap.read(frame)? || frame.empty() {
                    if !repeat {
                        return Ok(None);
                    }
                    cap.set(videoio::CAP_PROP_POS_FRAMES, 0.0)?;
                    if !cap.read(frame)? {
                        return Ok(None);
                    }
                }
                Ok(Some(monotonic_ns()))
            }
            Input::Images(paths, at) => {
                if *at >= paths.len() {
                    if !repeat || paths.is_empty() {
                        return Ok(None);
                    }
                    *at = 0;
                }
                let path = &paths[*at];
                *at += 1;
                *frame = imgcodecs::imread(path, imgcodecs::IMREAD_COLOR)?;
                if frame.empty() {
                    bail!("{}: not an image OpenCV can read", path.display());
                }
                Ok(Some(monotonic_ns()))
            }
        }
    }

    fn format(&self) -> FrameFormat {
        match self {
            Input::Camera(_) => FrameFormat::Yuyv,
            _ => FrameFormat::Bgr,
        }
    }
}

fn open_input(args: &Args, mode: Mode) -> Result<Input> {
    if let Some(src) = &args.source {
        if !src.exists() {
            bail!("--source {}: no such file or folder", src.display());
        }
        if src.is_dir() {
            let mut paths: Vec<PathBuf> = std::fs::read_dir(src)
                .with_context(|| format!("read {}", src.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        ["png", "jpg", "jpeg", "bmp", "ppm", "pgm"]
                            .contains(&e.to_lowercase().as_str())
                    })
                })
                .collect();
            paths.sort();
            if paths.is_empty() {
                bail!("{}: no images (png, jpg, bmp, ppm) in the folder", src.display());
            }
            return Ok(Input::Images(paths, 0));
        }
        let cap = videoio::VideoCapture::from_file(src, videoio::CAP_ANY)?;
        if !cap.is_opened()? {
            bail!("{}: OpenCV cannot open it as a video", src.display());
        }
        return Ok(Input::Video(cap));
    }
    let device = args.device.as_deref().unwrap_or("0");
    let mut cap = match device.parse::<i32>() {
        Ok(index) => videoio::VideoCapture::new(index, videoio::CAP_V4L2)?,
        Err(_) => videoio::VideoCapture::from_file(device, videoio::CAP_V4L2)?,
    };
    if !cap.is_opened()? {
        bail!(
            "{device}: cannot open the camera (is it plugged in, and is the user in group video?)"
        );
    }
    let (w, h) = mode.size();
    // The UVC frame holds both eyes side by side; raw YUYV, converted once here.
    let fourcc = videoio::VideoWriter::fourcc('Y', 'U', 'Y', 'V')?;
    cap.set(videoio::CAP_PROP_FOURCC, f64::from(fourcc))?;
    cap.set(videoio::CAP_PROP_FRAME_WIDTH, f64::from(2 * w))?;
    cap.set(videoio::CAP_PROP_FRAME_HEIGHT, f64::from(h))?;
    cap.set(videoio::CAP_PROP_FPS, args.fps)?;
    cap.set(videoio::CAP_PROP_CONVERT_RGB, 0.0)?;
    let got = (cap.get(videoio::CAP_PROP_FRAME_WIDTH)?, cap.get(videoio::CAP_PROP_FRAME_HEIGHT)?);
    if got != (f64::from(2 * w), f64::from(h)) {
        bail!(
            "{device}: asked for {}×{h} ({}), the camera gives {}×{}",
            2 * w,
            mode.name(),
            got.0,
            got.1
        );
    }
    tracing::info!(
        device,
        mode = mode.name(),
        fps = cap.get(videoio::CAP_PROP_FPS)?,
        "camera open"
    );
    Ok(Input::Camera(cap))
}

/// A depth job: the frame it belongs to and the rectified grey pair at the output size.
struct Job {
    frame: Header,
    left: Vec<u8>,
    right: Vec<u8>,
}

/// A finished job: the depth, and the grey buffers back for reuse.
struct Done {
    job: Job,
    depth: Vec<f32>,
    compute_s: f64,
}

fn depth_worker(
    params: SgbmParams,
    fx: f32,
    baseline: f32,
    (w, h): (u32, u32),
    jobs: Receiver<(Job, Vec<f32>)>,
    done: SyncSender<Done>,
) -> Result<()> {
    let mut matcher = StereoMatcher::new(params, fx, baseline)?;
    for (job, mut depth) in jobs {
        let t = Instant::now();
        depth.resize(w as usize * h as usize, f32::NAN);
        matcher.compute_depth(&job.left, &job.right, w, h, &mut depth)?;
        if done.send(Done { job, depth, compute_s: t.elapsed().as_secs_f64() }).is_err() {
            break;
        }
    }
    Ok(())
}

/// `camera/depth` for a finished job, derived from (and naming) its camera frame.
fn publish_depth(publisher: &ImagePublisher, done: &Done, (w, h): (u32, u32)) -> Result<()> {
    let mut header = Header { stamp_ns: monotonic_ns(), ..Header::default() };
    header.derive_from_frame(&done.job.frame);
    let mut loan = publisher.loan(header, w, h, ImageEncoding::Depth32F)?;
    loan.depth_mut().copy_from_slice(&done.depth);
    loan.send()?;
    Ok(())
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let mode = Mode::ALL
        .into_iter()
        .find(|m| m.name().eq_ignore_ascii_case(&args.mode))
        .with_context(|| format!("--mode {}: one of vga, hd720, hd1080, hd2k", args.mode))?;
    let mut input = open_input(&args, mode)?;
    let format = input.format();
    // The first frame fixes the eye size (a source's mode is what its frames are).
    let mut frame = Mat::default();
    let Some(mut stamp) = input.next(&mut frame, args.repeat)? else {
        bail!("the source has no frames");
    };
    let (eye_w, eye_h) = (frame.cols() as u32 / 2, frame.rows() as u32);
    let mode = mode_for_eye(eye_w, eye_h).with_context(|| {
        format!(
            "frames are {}×{}: not a ZED side-by-side mode (eye {eye_w}×{eye_h})",
            2 * eye_w,
            eye_h
        )
    })?;
    let calib = match &args.calibration {
        Some(path) => StereoCalibration::load(path, mode)?,
        None => {
            tracing::warn!(
                "no --calibration: the pair is taken as rectified (nominal fx, 120 mm baseline)"
            );
            StereoCalibration::ideal(mode)
        }
    };
    let mut rectifier = Rectifier::new(&calib)?;
    let out_w = args.width.unwrap_or(eye_w);
    let out_h =
        args.height.unwrap_or(((eye_h as f64 * out_w as f64 / eye_w as f64).round()) as u32);
    let scale = out_w as f32 / eye_w as f32;
    let defaults = SgbmParams::for_width(out_w);
    let params = SgbmParams {
        num_disparities: args.num_disparities.unwrap_or(defaults.num_disparities),
        block_size: args.block_size.unwrap_or(defaults.block_size),
        uniqueness_ratio: args.uniqueness_ratio.unwrap_or(defaults.uniqueness_ratio),
        speckle_window: args.speckle_window.unwrap_or(defaults.speckle_window),
        speckle_range: args.speckle_range.unwrap_or(defaults.speckle_range),
        ..defaults
    };
    if params.num_disparities % 16 != 0 || params.block_size % 2 == 0 {
        bail!("StereoSGBM: --num-disparities must be a multiple of 16 and --block-size odd");
    }
    let (fx, baseline) = (rectifier.fx_px() * scale, rectifier.baseline_m());
    let ipc = Ipc::new("camera").context("join the iceoryx2 domain")?;
    // Beats once a frame: a device that stops delivering stops the beat, and the launcher
    // restarts the driver (which reopens the camera).
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    let limits = ImageLimits { width: out_w, height: out_h };
    let left_pub =
        ipc.image_publisher(topics::CAMERA_LEFT, limits.max_payload_bytes(&topics::CAMERA_LEFT))?;
    let depth_pub =
        ipc.image_publisher(topics::CAMERA_DEPTH, limits.max_payload_bytes(&topics::CAMERA_DEPTH))?;
    let (job_tx, job_rx) = sync_channel::<(Job, Vec<f32>)>(1);
    let (done_tx, done_rx) = sync_channel::<Done>(2);
    let worker = std::thread::Builder::new()
        .name("sgbm".into())
        .spawn(move || depth_worker(params, fx, baseline, (out_w, out_h), job_rx, done_tx))?;
    tracing::info!(
        eye = %format!("{eye_w}×{eye_h}"),
        out = %format!("{out_w}×{out_h}"),
        fx, baseline, ?params, prefix = ipc.config().prefix(), "camera driver up"
    );

    // Only the capture thread (the worker above started at normal priority and stays there).
    ms3l_runtime::priority::apply_requested_realtime(
        ms3l_runtime::priority::DRIVER_FIFO_PRIORITY,
        "capture thread",
    );
    let (mut rgb, mut grey_l, mut grey_r) = (Mat::default(), Mat::default(), Mat::default());
    let (mut small, mut small_l, mut small_r) = (Mat::default(), Mat::default(), Mat::default());
    let mut spare: Option<(Job, Vec<f32>)> = None;
    let mut busy = false;
    let (mut frames, mut depth_frames, mut depth_s, mut convert_s) = (0u64, 0u64, 0.0, 0.0);
    let period = Duration::from_secs_f64(1.0 / args.fps.max(0.1));
    let started = Instant::now();
    let mut next = Instant::now();
    loop {
        pulse.beat()?;
        let t = Instant::now();
        split_side_by_side(&frame, format, &mut rgb, &mut grey_l, &mut grey_r)?;
        rectifier.rectify(&mut rgb, false)?;
        rectifier.rectify(&mut grey_l, false)?;
        rectifier.rectify(&mut grey_r, true)?;
        let size = Size::new(out_w as i32, out_h as i32);
        let out = |src: &Mat, dst: &mut Mat| -> Result<()> {
            if (src.cols() as u32, src.rows() as u32) == (out_w, out_h) {
                src.copy_to(dst)?;
            } else {
                imgproc::resize(src, dst, size, 0.0, 0.0, imgproc::INTER_AREA)?;
            }
            Ok(())
        };
        out(&rgb, &mut small)?;
        out(&grey_l, &mut small_l)?;
        out(&grey_r, &mut small_r)?;
        convert_s += t.elapsed().as_secs_f64();
        let born = Header { stamp_ns: stamp, ..Header::default() };
        let mut loan = left_pub.loan(born, out_w, out_h, ImageEncoding::Rgb8)?;
        loan.pixels_mut().copy_from_slice(small.data_bytes()?);
        let sent = loan.send()?.header;
        frames += 1;
        // A result that came in late (after the last frame's wait) goes out first.
        while let Ok(done) = done_rx.try_recv() {
            busy = false;
            publish_depth(&depth_pub, &done, (out_w, out_h))?;
            (depth_frames, depth_s) = (depth_frames + 1, depth_s + done.compute_s);
            spare = Some((done.job, done.depth));
        }
        // Depth for this frame if the matcher is free; otherwise this frame has none.
        if !busy {
            let (mut job, depth) = spare
                .take()
                .unwrap_or_else(|| (Job { frame: sent, left: vec![], right: vec![] }, vec![]));
            job.frame = sent;
            job.left.clear();
            job.left.extend_from_slice(small_l.data_bytes()?);
            job.right.clear();
            job.right.extend_from_slice(small_r.data_bytes()?);
            match job_tx.try_send((job, depth)) {
                Ok(()) => busy = true,
                Err(TrySendError::Full(back)) => spare = Some(back),
                Err(TrySendError::Disconnected(_)) => break,
            }
        }
        // Wait for this frame's depth until shortly before the next frame is due: depth then
        // follows its frame within one matcher run; a slower matcher skips frames instead.
        let due = stamp + period.as_nanos() as u64;
        let wait = due.saturating_sub(monotonic_ns() + 3_000_000);
        if busy {
            match done_rx.recv_timeout(Duration::from_nanos(wait)) {
                Ok(done) => {
                    busy = false;
                    publish_depth(&depth_pub, &done, (out_w, out_h))?;
                    (depth_frames, depth_s) = (depth_frames + 1, depth_s + done.compute_s);
                    spare = Some((done.job, done.depth));
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        if shutdown::requested() || (args.frames > 0 && frames >= args.frames) {
            break;
        }
        if !matches!(input, Input::Camera(_)) {
            // Files play at --fps (or as a --fault paces them); the camera paces itself.
            let pace = source_faults::pace(&args.faults, frames, period);
            next += pace.period;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
            if !pace.stall.is_zero() {
                tracing::warn!(
                    frames,
                    seconds = pace.stall.as_secs_f64(),
                    "--fault: the source stalls"
                );
                std::thread::sleep(pace.stall);
                next = Instant::now();
            }
        }
        match input.next(&mut frame, args.repeat)? {
            Some(s) => stamp = s,
            None => break,
        }
    }
    // The last depth job, so a short run publishes depth for its last frame too.
    if busy && let Ok(done) = done_rx.recv_timeout(Duration::from_secs(2)) {
        publish_depth(&depth_pub, &done, (out_w, out_h))?;
        (depth_frames, depth_s) = (depth_frames + 1, depth_s + done.compute_s);
    }
    drop(job_tx);
    if let Ok(Err(e)) = worker.join() {
        return Err(e).context("depth worker");
    }
    let secs = started.elapsed().as_secs_f64();
    let report = serde_json::json!({
        "frames": frames,
        "depth_frames": depth_frames,
        "seconds": secs,
        "left_fps": frames as f64 / secs,
        "depth_fps": depth_frames as f64 / secs,
        "convert_ms_mean": 1e3 * convert_s / frames.max(1) as f64,
        "sgbm_ms_mean": 1e3 * depth_s / depth_frames.max(1) as f64,
        "size": [out_w, out_h],
    });
    tracing::info!(%report, "camera driver done");
    println!("{report}");
    Ok(())
}

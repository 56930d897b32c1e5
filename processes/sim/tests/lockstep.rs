//! `ms3l-sim --lockstep` driven across processes by this test acting as the inference process.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};
use std::time::Duration;

use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{Ipc, IpcConfig};
use ms3l_schemas::*;

const WAIT: Duration = Duration::from_secs(20);

struct Run {
    frame_hashes: Vec<u64>,
    depth_hashes: Vec<u64>,
    truth: Vec<SimTruth>,
    sonar_readings: usize,
    metrics: serde_json::Value,
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Runs the simulator for `frames` frames, commanding a fixed curve, and records what it published.
fn run(seed: u64, frames: u64) -> Run {
    let domain = IpcConfig::unique("t_lockstep").unwrap();
    let ipc = Ipc::with_config("test-inference", domain.clone()).unwrap();
    let left = ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::Buffered(4)).unwrap();
    let depth = ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4)).unwrap();
    let truth = ipc.subscriber::<SimTruth>(Delivery::Buffered(16)).unwrap();
    let ranges = ipc.subscriber::<UltrasonicRanges>(Delivery::Buffered(4)).unwrap();
    let cmd = ipc.publisher::<BaseCmd>().unwrap();
    let mut child = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_ms3l-sim"))
            .args(["--lockstep", "--scene", "hallway", "--width", "128", "--height", "96"])
            .args(["--seed", &seed.to_string(), "--frames", &frames.to_string()])
            .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut out = Run {
        frame_hashes: vec![],
        depth_hashes: vec![],
        truth: vec![],
        sonar_readings: 0,
        metrics: serde_json::Value::Null,
    };
    for n in 0..frames {
        let frame = left.wait(WAIT).unwrap().unwrap_or_else(|| panic!("frame {n} never came"));
        let h = *frame.header();
        assert_eq!(h.header.seq, n, "frames arrive in order, none skipped");
        assert_eq!((h.width, h.height), (128, 96));
        assert_eq!(h.header.sim_time_ns(), Some(n * ms3l_sim::world::FRAME_NS));
        out.frame_hashes.push(fnv(frame.pixels()));
        drop(frame);
        let d = depth.wait(WAIT).unwrap().expect("depth for the frame");
        assert_eq!(d.header().header.source_frame().map(|(s, _)| s), Some(n));
        let values = d.depth().expect("Depth32F");
        assert_eq!(values.len(), 128 * 96);
        out.depth_hashes.push(fnv(bytemuck::cast_slice(values)));
        drop(d);
        let (th, t) = truth.wait(WAIT).unwrap().expect("truth for the frame");
        assert_eq!(th.source_frame().map(|(s, _)| s), Some(n));
        // Render time is wall-clock, the rest of the truth is deterministic.
        out.truth.push(SimTruth { render_us: 0, ..t });
        while ranges.receive().unwrap().is_some() {
            out.sonar_readings += 1;
        }
        // Decide on this frame: a gentle S-curve.
        let mut header = Header { stamp_ns: ms3l_ipc::monotonic_ns(), ..Header::default() };
        header.derive_from_frame(&h.header);
        let omega = 0.6 * (n as f32 / 10.0).sin();
        cmd.publish(header, &BaseCmd::new(0.3, omega, CommandSource::Nav)).unwrap();
    }
    let output = child.0.wait_with_output_timeout();
    out.metrics = serde_json::from_slice(&output).expect("metrics JSON on stdout");
    let _ = domain.remove_leftover_files();
    out
}

/// A failed assertion must not leave the simulator running.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

trait WaitOutput {
    fn wait_with_output_timeout(&mut self) -> Vec<u8>;
}

impl WaitOutput for std::process::Child {
    fn wait_with_output_timeout(&mut self) -> Vec<u8> {
        use std::io::Read;
        let status = self.wait().unwrap();
        assert!(status.success(), "ms3l-sim exited with {status}");
        let mut buf = Vec::new();
        self.stdout.take().unwrap().read_to_end(&mut buf).unwrap();
        buf
    }
}

#[test]
fn lockstep_across_processes_is_deterministic() {
    let a = run(7, 45);
    let b = run(7, 45);
    assert_eq!(a.frame_hashes, b.frame_hashes, "same seed and commands give bit-identical frames");
    assert_eq!(a.depth_hashes, b.depth_hashes);
    assert_eq!(a.truth, b.truth, "and the same trajectory");
    // The robot moved along the commanded curve, and the sonars reported at 20 Hz.
    let (first, last) = (a.truth[0], a.truth[a.truth.len() - 1]);
    let moved = ((last.x_m - first.x_m).powi(2) + (last.y_m - first.y_m).powi(2)).sqrt();
    assert!(moved > 0.3, "moved {moved} m");
    assert!((25..=35).contains(&a.sonar_readings), "{} sonar readings in 1.5 s", a.sonar_readings);
    assert!(a.metrics["travelled_m"].as_f64().unwrap() > 0.3, "{}", a.metrics);
    // A different seed gives a different world (sensor noise, people).
    let c = run(8, 5);
    assert_ne!(a.frame_hashes[..5], c.frame_hashes[..]);
}

#[test]
fn realtime_paces_frames_and_stops_without_commands() {
    let domain = IpcConfig::unique("t_realtime").unwrap();
    let ipc = Ipc::with_config("test-watch", domain.clone()).unwrap();
    let left = ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::Buffered(4)).unwrap();
    let truth = ipc.subscriber::<SimTruth>(Delivery::Buffered(16)).unwrap();
    let started = std::time::Instant::now();
    let mut child = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_ms3l-sim"))
            .args([
                "--realtime",
                "--scene",
                "hallway",
                "--width",
                "64",
                "--height",
                "48",
                "--frames",
                "20",
            ])
            .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut seqs = Vec::new();
    let mut last_truth = None;
    while seqs.len() < 20 {
        let frame = left.wait(WAIT).unwrap().expect("frames keep coming");
        seqs.push(frame.header().header.seq);
        while let Some((_, t)) = truth.receive().unwrap() {
            last_truth = Some(t);
        }
    }
    let _ = child.0.wait_with_output_timeout();
    assert_eq!(seqs, (0..20).collect::<Vec<u64>>());
    // Paced by the wall clock: 20 frames at 30 fps cannot arrive in much less than 19/30 s.
    assert!(started.elapsed() >= Duration::from_millis(600), "{:?}", started.elapsed());
    // Nobody sent base/cmd: the dead-man keeps the robot where it started.
    let t = last_truth.expect("truth published");
    assert!(t.v_mps.abs() < 1e-6 && t.travelled_m < 1e-3, "{t:?}");
    let _ = domain.remove_leftover_files();
}

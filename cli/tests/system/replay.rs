//! `ms3l replay` against real processes: a full log synthesised the way `ms3l-sim` publishes (and
//! written with the recorder's `FullLogWriter`), replayed in lockstep against `ms3l-inference`
//! twice with the same decision on every frame, and replayed at the recorded pace with its gaps
//! and frame links intact.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ms3l_formats::full::{FullLogOptions, FullLogWriter};
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{Ipc, ScopedDomain};
use ms3l_schemas::*;

const FRAME_NS: u64 = 33_333_333;
const W: u32 = 96;
const H: u32 = 72;

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ms3l-replay-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A child process, stopped (SIGTERM, then SIGKILL) and reaped when dropped.
struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = kill(Pid::from_raw(self.0.id() as i32), Signal::SIGTERM);
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Writes `frames` frames as `ms3l-sim`'s `Topics::publish` makes them: the left image; its depth
/// map, base state and truth derived from it; the operator's tele-op (dead-man held) and, every
/// other frame, the sonar, born with it. Camera seqs start at `first_seq` (a recording rarely
/// starts at the camera's first frame). Depth and sonar change from frame to frame, so the
/// sensor policy goes through several states.
fn write_log(dir: &Path, frames: u64, first_seq: u64) {
    let mut w = FullLogWriter::create(dir, FullLogOptions::default()).unwrap();
    let t0 = 7_000_000_000u64;
    for i in 0..frames {
        let seq = first_seq + i;
        let born = Header {
            stamp_ns: t0 + i * FRAME_NS,
            seq,
            sim_time_ns: i * FRAME_NS,
            flags: Header::SIMULATED,
            ..Default::default()
        };
        let rgb: Vec<u8> = (0..W * H * 3)
            .map(|p| ((p / 3 % W) as u64 * 2 + i * 9 + (p % 3) as u64 * 50) as u8)
            .collect();
        w.image(
            topics::CAMERA_LEFT.name,
            &ImageHeader::packed(born, W, H, ImageEncoding::Rgb8),
            &rgb,
        )
        .unwrap();
        let mut derived = born;
        derived.derive_from_frame(&born);
        let third = W / 3;
        let depth: Vec<f32> = (0..W * H)
            .map(|p| {
                let (x, y) = (p % W, p / W);
                match i % 5 {
                    1 if x < third => 1.0,
                    2 if x >= 2 * third => 0.9,
                    3 if (third..2 * third).contains(&x) => 0.6,
                    // Mostly invalid: the policy distrusts the camera and uses the sonars.
                    4 if (x + y) % 3 != 0 => f32::NAN,
                    _ => 3.0 + (x as f32) * 0.01,
                }
            })
            .collect();
        w.image(
            topics::CAMERA_DEPTH.name,
            &ImageHeader::packed(derived, W, H, ImageEncoding::Depth32F),
            bytemuck::cast_slice(&depth),
        )
        .unwrap();
        let state = BaseState {
            x_m: i as f64 * 0.01,
            v_mps: 0.3,
            oi_mode: OiMode::Safe.raw(),
            ..Default::default()
        };
        w.message(&derived, &state).unwrap();
        let truth =
            SimTruth { x_m: i as f64 * 0.01, travelled_m: i as f64 * 0.01, ..Default::default() };
        w.message(&derived, &truth).unwrap();
        let teleop = TeleopCmd {
            linear: 0.4,
            angular: ((i % 7) as f32 - 3.0) * 0.1,
            deadman: 1,
            ..Default::default()
        };
        w.message(&born, &teleop).unwrap();
        if i % 2 == 0 {
            let near = if i % 3 == 0 { 0.2 } else { 2.0 };
            let sonar = UltrasonicRanges {
                left_m: near,
                right_m: 2.5,
                left_status: RangeStatus::Ok.raw(),
                right_status: RangeStatus::Ok.raw(),
                ..Default::default()
            };
            w.message(&born, &sonar).unwrap();
        }
    }
    w.finish().unwrap();
}

fn bin(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_ms3l")).parent().unwrap().join(name);
    assert!(path.is_file(), "{} missing: build the workspace's binaries first", path.display());
    path
}

/// A command as a user's shell would run it, in the domain `prefix`, its output into `out`.
fn command(program: &Path, prefix: &str, out: &Path, tag: &str) -> Command {
    let mut cmd = Command::new(program);
    cmd.env_clear()
        .env("PATH", "/usr/bin:/bin")
        .env("MS3L_IPC_PREFIX", prefix)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(out.join(format!("{tag}.out"))).unwrap())
        .stderr(std::fs::File::create(out.join(format!("{tag}.err"))).unwrap());
    cmd
}

fn text(out: &Path, name: &str) -> String {
    std::fs::read_to_string(out.join(name)).unwrap_or_default()
}

/// The fields of a decision that must replay exactly (timings excluded).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Decided {
    sensor: [u32; 2],
    sensor_state: u8,
    sensor_reason: u8,
    executed: [u32; 2],
    executed_source: u8,
    human: [u32; 2],
    flags: u8,
}

impl From<&PolicyDecision> for Decided {
    fn from(d: &PolicyDecision) -> Self {
        Self {
            sensor: [d.sensor_v.to_bits(), d.sensor_omega.to_bits()],
            sensor_state: d.sensor_state,
            sensor_reason: d.sensor_reason,
            executed: [d.executed_v.to_bits(), d.executed_omega.to_bits()],
            executed_source: d.executed_source,
            human: [d.human_v.to_bits(), d.human_omega.to_bits()],
            flags: d.flags,
        }
    }
}

/// Starts inference in a fresh domain, replays `log` in lockstep against it and returns the
/// decisions by replayed frame seq, with the replay's summary.
fn lockstep_run(log: &Path, run: u32) -> (BTreeMap<u64, Decided>, serde_json::Value) {
    let out = scratch(&format!("run{run}"));
    let domain = ScopedDomain::new(&format!("t_replay{run}")).unwrap();
    let prefix = domain.config().prefix().to_string();
    let inference = Kill(
        command(&bin("ms3l-inference"), &prefix, &out, "inference")
            .args(["--preset", "quick", "--mode", "sensor"])
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    while !text(&out, "inference.err").contains("inference up") {
        assert!(Instant::now() < deadline, "inference not up:\n{}", text(&out, "inference.err"));
        std::thread::sleep(Duration::from_millis(50));
    }
    let ipc = Ipc::with_config("replay-test", domain.config().clone()).unwrap();
    let decisions = ipc.subscriber::<PolicyDecision>(Delivery::Buffered(16)).unwrap();
    let mut replay = Kill(
        command(Path::new(env!("CARGO_BIN_EXE_ms3l")), &prefix, &out, "replay")
            .arg("replay")
            .arg(log)
            .args(["--pace", "lockstep"])
            .spawn()
            .unwrap(),
    );
    let mut got = BTreeMap::new();
    fn take(got: &mut BTreeMap<u64, Decided>, (h, d): (Header, PolicyDecision)) {
        let (seq, _) = h.source_frame().expect("a decision names its frame");
        assert!(got.insert(seq, Decided::from(&d)).is_none(), "two decisions on frame {seq}");
    }
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(sample) = decisions.wait(Duration::from_millis(20)).unwrap() {
            take(&mut got, sample);
        }
        if let Some(status) = replay.0.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "replay did not end:\n{}", text(&out, "replay.err"));
    };
    while let Some(sample) = decisions.receive().unwrap() {
        take(&mut got, sample);
    }
    assert!(
        status.success(),
        "replay failed: {status}\n{}\ninference:\n{}",
        text(&out, "replay.err"),
        text(&out, "inference.err")
    );
    assert_eq!(decisions.dropped(), 0, "the test lost decisions");
    let stdout = text(&out, "replay.out");
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("{e}: {stdout}"));
    drop((decisions, ipc));
    drop(replay);
    drop(inference);
    drop(domain);
    std::fs::remove_dir_all(&out).unwrap();
    (got, summary)
}

#[test]
fn lockstep_replay_gives_inference_the_same_inputs_twice() {
    const FRAMES: u64 = 30;
    let dir = scratch("lockstep-log");
    write_log(&dir, FRAMES, 500);
    let (first, summary) = lockstep_run(&dir, 1);
    assert_eq!(summary["pace"], "lockstep", "{summary}");
    assert_eq!(summary["frames"], FRAMES, "{summary}");
    assert_eq!(summary["decided"], FRAMES, "{summary}");
    assert_eq!(summary["samples"]["camera/depth"], FRAMES, "{summary}");
    assert_eq!(summary["samples"]["ultrasonic/ranges"], FRAMES / 2, "{summary}");
    assert_eq!(summary["samples"]["sim/truth"], FRAMES, "{summary}");
    assert_eq!(summary["unlinked"], 0, "{summary}");
    // Every frame got its decision, on the seq the replay gave it.
    assert_eq!(first.keys().copied().collect::<Vec<_>>(), (0..FRAMES).collect::<Vec<_>>());
    // The log drives the sensor policy through several states, with the human's sticks seen.
    let states: std::collections::BTreeSet<u8> = first.values().map(|d| d.sensor_state).collect();
    assert!(states.len() >= 3, "sensor states {states:?}");
    assert!(first.values().all(|d| d.flags & PolicyDecision::HAS_HUMAN != 0), "{first:?}");
    let (second, _) = lockstep_run(&dir, 2);
    for (seq, d) in &first {
        assert_eq!(Some(d), second.get(seq), "frame {seq} decided differently");
    }
    assert_eq!(first.len(), second.len());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn recorded_pace_keeps_the_gaps_and_links_every_sample_to_its_new_frame() {
    const FRAMES: u64 = 12;
    let dir = scratch("recorded-log");
    write_log(&dir, FRAMES, 1000);
    let out = scratch("recorded-run");
    let domain = ScopedDomain::new("t_replay_rec").unwrap();
    let ipc = Ipc::with_config("replay-test", domain.config().clone()).unwrap();
    let left = ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::Buffered(4)).unwrap();
    let depth = ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4)).unwrap();
    let state = ipc.subscriber::<BaseState>(Delivery::Buffered(4)).unwrap();
    let mut replay = Kill(
        command(Path::new(env!("CARGO_BIN_EXE_ms3l")), domain.config().prefix(), &out, "replay")
            .arg("replay")
            .arg(dir.join("full-000000.mcap"))
            .args(["--topics", "camera/left,camera/depth,base/state"])
            .spawn()
            .unwrap(),
    );
    // (seq, stamp, sim time, first pixel, arrival) per frame; (frame seq, frame stamp) per depth.
    let (mut frames, mut depths, mut states) = (Vec::new(), Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(f) = left.wait(Duration::from_millis(5)).unwrap() {
            let h = f.header().header;
            frames.push((h.seq, h.stamp_ns, h.sim_time_ns, f.pixels()[1], Instant::now()));
        }
        while let Some(d) = depth.receive().unwrap() {
            let h = d.header().header;
            depths.push((h.source_frame(), h.stamp_ns, d.depth().unwrap()[0]));
        }
        while let Some((h, s)) = state.receive().unwrap() {
            states.push((h.source_frame(), s.x_m));
        }
        if let Some(status) = replay.0.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "replay did not end:\n{}", text(&out, "replay.err"));
    };
    assert!(status.success(), "{status}\n{}", text(&out, "replay.err"));
    while let Some(d) = depth.receive().unwrap() {
        let h = d.header().header;
        depths.push((h.source_frame(), h.stamp_ns, d.depth().unwrap()[0]));
    }
    while let Some((h, s)) = state.receive().unwrap() {
        states.push((h.source_frame(), s.x_m));
    }
    let summary: serde_json::Value =
        serde_json::from_str(text(&out, "replay.out").lines().last().unwrap_or("")).unwrap();
    assert_eq!(summary["pace"], "recorded", "{summary}");
    assert_eq!(summary["skipped"]["teleop/cmd"], FRAMES, "{summary}");
    assert_eq!(frames.len() as u64, FRAMES, "{summary}");
    // New seqs from 0; stamps at the recorded spacing; simulated time as recorded; pixels as
    // logged (the first pixel's green byte changes by 9 per frame).
    let offset = summary["offset_ns"].as_i64().unwrap();
    for (i, (seq, stamp, sim, g, _)) in frames.iter().enumerate() {
        let i = i as u64;
        assert_eq!(*seq, i);
        assert_eq!(*stamp as i64 - offset, (7_000_000_000 + i * FRAME_NS) as i64);
        assert_eq!(*sim, i * FRAME_NS);
        assert_eq!(*g, (i * 9 + 50) as u8);
    }
    // Depth maps and base states point at the replayed frames (not at the recorded 1000…).
    assert_eq!(depths.len() as u64, FRAMES);
    for (i, (frame, stamp, _)) in depths.iter().enumerate() {
        assert_eq!(*frame, Some((i as u64, frames[i].1)), "depth {i}");
        assert_eq!(*stamp, frames[i].1);
    }
    assert_eq!(states.len() as u64, FRAMES);
    assert!(states.iter().enumerate().all(|(i, (f, _))| f.map(|f| f.0) == Some(i as u64)));
    // On the wall clock: the 11 gaps of 33 ms, give or take the scheduler.
    let span = frames.last().unwrap().4 - frames[0].4;
    let recorded = Duration::from_nanos((FRAMES - 1) * FRAME_NS);
    assert!(span > recorded * 8 / 10 && span < recorded * 3, "{span:?} for {recorded:?}");
    drop((left, depth, state, ipc));
    drop(replay);
    drop(domain);
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_log_of_another_format_is_refused_naming_the_file() {
    // A dataset episode is MCAP too, but not a full log.
    let dir = scratch("bad-log");
    let mut dataset = ms3l_formats::dataset::DatasetWriter::open(&dir).unwrap();
    let episode = dataset.begin(Default::default()).unwrap();
    let path = episode.path().to_path_buf();
    dataset.finish(episode).unwrap();
    let domain = ScopedDomain::new("t_replay_bad").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_ms3l"))
        .env("MS3L_IPC_PREFIX", domain.config().prefix())
        .arg("replay")
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("episode-0000.mcap") && err.contains("not an ms3l full log"), "{err}");
    // Refused before joining the domain: nothing of it was created.
    assert_eq!(domain.config().remove_leftover_files().unwrap(), 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_looped_replay_keeps_every_clock_increasing_and_stops_on_sigint() {
    const FRAMES: u64 = 4;
    let dir = scratch("loop-log");
    write_log(&dir, FRAMES, 0);
    let out = scratch("loop-run");
    let domain = ScopedDomain::new("t_replay_loop").unwrap();
    let ipc = Ipc::with_config("replay-test", domain.config().clone()).unwrap();
    let left = ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::Buffered(4)).unwrap();
    let mut replay = Kill(
        command(Path::new(env!("CARGO_BIN_EXE_ms3l")), domain.config().prefix(), &out, "replay")
            .arg("replay")
            .arg(&dir)
            .args(["--loop", "--topics", "camera/left"])
            .spawn()
            .unwrap(),
    );
    let mut frames = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while frames.len() < 3 * FRAMES as usize {
        assert!(
            Instant::now() < deadline,
            "{} frames:\n{}",
            frames.len(),
            text(&out, "replay.err")
        );
        if let Some(f) = left.wait(Duration::from_millis(50)).unwrap() {
            let h = f.header().header;
            frames.push((h.seq, h.stamp_ns, h.sim_time_ns));
        }
    }
    let _ = kill(Pid::from_raw(replay.0.id() as i32), Signal::SIGINT);
    let status = replay.0.wait().unwrap();
    assert!(status.success(), "{status}\n{}", text(&out, "replay.err"));
    let summary: serde_json::Value =
        serde_json::from_str(text(&out, "replay.out").lines().last().unwrap_or("")).unwrap();
    assert_eq!(summary["interrupted"], true, "{summary}");
    assert!(summary["passes"].as_u64().unwrap() >= 2, "{summary}");
    for (i, pair) in frames.windows(2).enumerate() {
        let ((s0, t0, sim0), (s1, t1, sim1)) = (pair[0], pair[1]);
        assert_eq!(s1, s0 + 1, "seq at {i}");
        assert!(t1 > t0 && sim1 > sim0, "clock went back at {i}: {frames:?}");
    }
    drop((left, ipc));
    drop(replay);
    drop(domain);
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

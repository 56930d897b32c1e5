//! The robot's process set with emulated devices: `ms3l-camera` playing a side-by-side image
//! folder, `ms3l-ultrasonic` on the sonar emulator, `ms3l-base` on the Create 2 emulator (both
//! behind real pseudo-terminals), and the unchanged `ms3l-inference` and `ms3l-recorder`, all
//! through the launcher. The test is the gamepad: it holds the dead-man and pushes the stick, and
//! the emulated robot must drive, report it on `base/state`, stop when the stick is released and
//! be put back to Off when the launch ends.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::Delivery;
use ms3l_schemas::*;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::common::Set;

pub struct Emulator {
    child: Child,
    pub stdin: ChildStdin,
    /// Its stdout lines, each with when it arrived (the emulator flushes every millisecond).
    pub lines: Receiver<(Instant, String)>,
}

impl Emulator {
    pub fn start(program: &str, link: &Path, extra: &[&str]) -> Self {
        let bin = Path::new(env!("CARGO_BIN_EXE_ms3l")).parent().unwrap().join(program);
        let mut child = Command::new(bin)
            .arg("--link")
            .arg(link)
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let (stdin, stdout) = (child.stdin.take().unwrap(), child.stdout.take().unwrap());
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send((Instant::now(), line)).is_err() {
                    break;
                }
            }
        });
        let e = Self { child, stdin, lines };
        e.until(|l| l.contains("ready"));
        e
    }

    fn until(&self, pick: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let (_, line) = self.lines.recv_timeout(left).expect("emulator line in time");
            if pick(&line) {
                return line;
            }
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A side-by-side VGA frame: random texture, the right eye 24 px shifted.
fn write_frame(path: &Path, seed: u32) {
    let (w, h, d) = (672usize, 376usize, 24usize);
    let tex = |x: usize, y: usize| -> u8 {
        let v = ((x / 3) as u32).wrapping_mul(2_654_435_761)
            ^ ((y / 3) as u32).wrapping_mul(40_503)
            ^ seed;
        (v.wrapping_mul(2_246_822_519) >> 24) as u8
    };
    let mut rgb = Vec::with_capacity(2 * w * h * 3);
    for y in 0..h {
        for x in 0..2 * w {
            let t = if x < w { tex(x, y) } else { tex(x - w + d, y) };
            rgb.extend_from_slice(&[t, t, t]);
        }
    }
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), (2 * w) as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.write_header().unwrap().write_image_data(&rgb).unwrap();
}

/// The frame folder and the two emulators' links of a robot test in `dir`.
pub fn devices(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for i in 0..3 {
        write_frame(&frames.join(format!("{i}.png")), i);
    }
    (frames, dir.join("create2"), dir.join("sonar"))
}

/// The driver processes as launch/robot.toml starts them, with the emulators' ports and the
/// image folder in place of the devices; `base_extra` adds lines to the base's entry.
fn robot_set(frames: &Path, sonar: &Path, create2: &Path, base_extra: &str) -> String {
    format!(
        r#"[[process]]
name = "camera"
command = "ms3l-camera"
args = ["--source", "{frames}", "--loop", "--fps", "30", "--width", "336", "--height", "188"]
ready = {{ topic = "camera/left" }}

[[process]]
name = "ultrasonic"
command = "ms3l-ultrasonic"
args = ["--port", "{sonar}"]
ready = {{ topic = "ultrasonic/ranges" }}

[[process]]
name = "base"
command = "ms3l-base"
args = ["--port", "{create2}"]
ready = {{ topic = "base/state" }}
{base_extra}

[[process]]
name = "inference"
command = "ms3l-inference"
args = ["--preset", "quick", "--mode", "teleop"]
after = ["camera", "ultrasonic", "base"]
ready = {{ topic = "policy/decision" }}

[[process]]
name = "recorder"
command = "ms3l-recorder"
args = ["--preset", "quick", "--dataset", "datasets/teleop"]
after = ["inference"]
ready = {{ topic = "recorder/status" }}
"#,
        frames = frames.display(),
        sonar = sonar.display(),
        create2 = create2.display(),
    )
}

#[test]
fn the_robot_set_drives_the_emulated_create2_from_the_gamepad() {
    let dir = crate::common::scratch("robot", "emulated");
    let (frames, create2, sonar) = devices(&dir);
    let mut robot = Emulator::start("ms3l-create2-emu", &create2, &[]);
    let _sonar = Emulator::start("ms3l-ultrasonic-emu", &sonar, &[]);
    let processes = robot_set(&frames, &sonar, &create2, "");
    let mut set = Set::launch("robot", &processes);
    let ipc = set.ipc("test-gamepad");
    set.wait_for::<RecorderStatus>(&ipc);
    let state = ipc.subscriber::<BaseState>(Delivery::LatestWins).unwrap();
    let cmd_seen = ipc.subscriber::<BaseCmd>(Delivery::LatestWins).unwrap();
    let pad = ipc.publisher::<TeleopCmd>().unwrap();
    let (_, before) = state.wait(Duration::from_secs(10)).unwrap().expect("base/state");
    assert_eq!(before.oi_mode().unwrap(), OiMode::Safe);
    assert_eq!(before.x_m, 0.0, "the robot moved before anyone drove it");

    // Two seconds with the dead-man held and the left stick half forward (0.25 m/s).
    let stick = TeleopCmd { linear: 0.5, deadman: 1, ..TeleopCmd::default() };
    let t = Instant::now();
    let mut human = 0;
    while t.elapsed() < Duration::from_secs(2) {
        pad.publish_now(&stick).unwrap();
        if let Some((_, c)) = cmd_seen.receive().unwrap()
            && c.source().unwrap() == CommandSource::Human
        {
            assert!((c.linear_mps - 0.25).abs() < 1e-6, "{c:?}");
            human += 1;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(human > 10, "{human} human commands reached base/cmd:\n{}", set.log());
    let (_, moving) = state.receive().unwrap().expect("base/state while driving");
    assert!(moving.x_m > 0.25 && moving.x_m < 0.55, "x {} after 2 s at 0.25 m/s", moving.x_m);
    assert!((moving.v_mps - 0.25).abs() < 0.05, "v {}", moving.v_mps);
    assert_eq!(moving.requested_left_mmps, 250);

    // Released: the robot stops (inference sends zero; else the base's watchdog would).
    let released = TeleopCmd::default();
    for _ in 0..25 {
        pad.publish_now(&released).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    let (_, stopped) = state.receive().unwrap().expect("base/state");
    assert_eq!((stopped.requested_left_mmps, stopped.requested_right_mmps), (0, 0));
    assert!(stopped.v_mps.abs() < 1e-3, "{stopped:?}");

    // The end of the launch stops the wheels and leaves the OI in Off.
    assert!(set.stop().success(), "{}", set.log());
    writeln!(robot.stdin, "state").unwrap();
    let line = robot.until(|l| l.contains("\"event\":\"state\""));
    assert!(line.contains("\"mode\":\"off\""), "{line}");
}

/// A Drive Direct the emulated Create 2 executed, as its stdout reports it: when the line arrived
/// and the wheel speeds after it (right, left; mm/s).
pub fn drive_direct(line: &str) -> Option<(i16, i16)> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    (v["event"] == "command" && v["bytes"][0] == 145).then(|| {
        let mmps = |k: &str| v[k].as_i64().unwrap_or(i64::MAX) as i16;
        (mmps("right_mmps"), mmps("left_mmps"))
    })
}

/// The base driver hung (SIGSTOP) and then killed (SIGKILL) while the gamepad drives: the Create 2
/// has no watchdog of its own and keeps its last Drive Direct, so the wheels stop only when a new
/// driver says zero. The launcher finds the hung driver by its silent heartbeat, kills it and
/// restarts it; the new driver's first bytes stop the wheels, and then the set drives again.
#[test]
fn a_hung_or_killed_base_driver_is_replaced_and_the_wheels_stop_within_a_second() {
    let dir = crate::common::scratch("robot", "base-faults");
    let (frames, create2, sonar) = devices(&dir);
    let robot = Emulator::start("ms3l-create2-emu", &create2, &[]);
    let _sonar = Emulator::start("ms3l-ultrasonic-emu", &sonar, &[]);
    // As launch/robot.toml, restarted at once, but without `heartbeat_ms`, as a user may write
    // it: the base driver is watched with its kind's 300 ms heartbeat all the same.
    let base = "restart = \"on-failure\"\nbackoff_ms = 50";
    let mut set = Set::launch("base-faults", &robot_set(&frames, &sonar, &create2, base));
    let ipc = set.ipc("test-gamepad");
    set.wait_for::<RecorderStatus>(&ipc);
    let pad = ipc.publisher::<TeleopCmd>().unwrap();
    let stick = TeleopCmd { linear: 0.5, deadman: 1, ..TeleopCmd::default() };
    // Holds the stick (as an operator would through the whole fault) until the emulator reports
    // a Drive Direct that `want` accepts; when it arrived.
    let drive_until = |want: &dyn Fn((i16, i16)) -> bool, what: &str| -> Instant {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            pad.publish_now(&stick).unwrap();
            while let Ok((at, line)) = robot.lines.recv_timeout(Duration::from_millis(20)) {
                if drive_direct(&line).is_some_and(want) {
                    return at;
                }
            }
            assert!(Instant::now() < deadline, "no Drive Direct {what}:\n{}", set.log());
        }
    };
    let moving = |w: (i16, i16)| w == (250, 250);
    let stopped = |w: (i16, i16)| w == (0, 0);
    drive_until(&moving, "at 250 mm/s before the faults");

    let mut measured = Vec::new();
    for (fault, signal) in [("hung", Signal::SIGSTOP), ("killed", Signal::SIGKILL)] {
        let pids = set.pids("base");
        let pid = *pids.last().unwrap();
        // Whatever the emulator reported before the fault is not the answer.
        while robot.lines.try_recv().is_ok() {}
        let at = Instant::now();
        kill(Pid::from_raw(pid), signal).unwrap();
        let zero = drive_until(&stopped, &format!("at zero after the base driver {fault}"));
        let latency = zero.duration_since(at);
        drive_until(&moving, &format!("at 250 mm/s again after the base driver {fault}"));
        let restarted = set.pids("base");
        assert_eq!(restarted.len(), pids.len() + 1, "one restart per fault:\n{}", set.log());
        assert!(!crate::common::alive(pid), "the {fault} driver {pid} is still there");
        if signal == Signal::SIGSTOP {
            // The replacement is watched again: its first beat reaches the launcher (before the
            // next fault, which may come before the launcher's next look at the beats).
            let deadline = Instant::now() + Duration::from_secs(5);
            while !set.log().contains("beating again") {
                assert!(Instant::now() < deadline, "the new driver never beat:\n{}", set.log());
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        measured.push((fault, latency));
    }
    let log = set.log();
    assert!(log.contains("(timeout 300 ms): hung; SIGKILL"), "{log}");
    for (fault, latency) in &measured {
        println!("base driver {fault} → wheels at zero on the Create 2: {latency:?}");
        // The promise: the wheels at zero within a second of the fault.
        assert!(*latency < Duration::from_secs(1), "{fault}: {latency:?}\n{log}");
    }
    assert!(set.stop().success(), "{}", set.log());
}

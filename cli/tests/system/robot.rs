//! The robot's process set with emulated devices: `ms3l-camera` playing a side-by-side image
//! folder, `ms3l-ultrasonic` on the sonar emulator, `ms3l-base` on the Create 2 emulator (both
//! behind real pseudo-terminals), and the unchanged `ms3l-inference` and `ms3l-recorder`, all
//! through the launcher. The test is the gamepad: it holds the dead-man and pushes the stick, and
//! the emulated robot must drive, report it on `base/state`, stop when the stick is released and
//! be put back to Off when the launch ends.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::Delivery;
use ms3l_schemas::*;

use crate::common::Set;

struct Emulator {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<String>,
}

impl Emulator {
    fn start(program: &str, link: &Path, extra: &[&str]) -> Self {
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
                if tx.send(line).is_err() {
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
            let line = self.lines.recv_timeout(left).expect("emulator line in time");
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

#[test]
fn the_robot_set_drives_the_emulated_create2_from_the_gamepad() {
    let dir = crate::common::scratch("robot", "emulated");
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for i in 0..3 {
        write_frame(&frames.join(format!("{i}.png")), i);
    }
    let (create2, sonar) = (dir.join("create2"), dir.join("sonar"));
    let mut robot = Emulator::start("ms3l-create2-emu", &create2, &[]);
    let _sonar = Emulator::start("ms3l-ultrasonic-emu", &sonar, &[]);
    // The driver processes as launch/robot.toml starts them, with the emulators' ports and the
    // image folder in place of the devices.
    let processes = format!(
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
    );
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

//! `ms3l-base` against `ms3l-create2-emu` over a real pseudo-terminal pair, with real shared
//! memory: no hardware, no mock of the port. The test plays inference (base/cmd) and the gamepad
//! (teleop/cmd) and reads what the emulated robot executed from the emulator's JSON log.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig};
use ms3l_schemas::*;

#[path = "drivers/common.rs"]
mod common;
use common::Kill;

/// The emulator's log lines as they arrive, with the test's arrival time.
struct Emu {
    _child: Kill,
    stdin: ChildStdin,
    lines: Receiver<(Instant, serde_json::Value)>,
}

impl Emu {
    fn start(link: &std::path::Path) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ms3l-create2-emu"))
            .arg("--link")
            .arg(link)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                let v: serde_json::Value = serde_json::from_str(&line).unwrap();
                if tx.send((Instant::now(), v)).is_err() {
                    break;
                }
            }
        });
        Self { _child: Kill(child), stdin, lines }
    }

    fn send(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
    }

    /// The next event for which `pick` holds, within `within`; other events are passed over.
    fn until(
        &self,
        within: Duration,
        mut pick: impl FnMut(&serde_json::Value) -> bool,
    ) -> (Instant, serde_json::Value) {
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let (at, v) = self.lines.recv_timeout(left).expect("emulator event in time");
            if pick(&v) {
                return (at, v);
            }
        }
    }
}

fn is_drive(v: &serde_json::Value, right: i64, left: i64) -> bool {
    v["event"] == "command"
        && v["bytes"][0] == 145
        && v["right_mmps"] == right
        && v["left_mmps"] == left
}

fn opcode(v: &serde_json::Value) -> Option<u64> {
    (v["event"] == "command").then(|| v["bytes"][0].as_u64()).flatten()
}

#[test]
fn the_base_driver_drives_the_emulated_robot_safely_and_survives_a_disconnect() {
    let dir = std::env::temp_dir().join(format!("ms3l-base-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("create2");
    let mut emu = Emu::start(&link);
    emu.until(Duration::from_secs(10), |v| v["event"] == "ready");

    let domain = IpcConfig::unique("t_base").unwrap();
    let ipc = Ipc::with_config("test-inference", domain.clone()).unwrap();
    let cmd = ipc.publisher::<BaseCmd>().unwrap();
    let teleop = ipc.publisher::<TeleopCmd>().unwrap();
    let state = ipc.subscriber::<BaseState>(Delivery::LatestWins).unwrap();
    let base = Command::new(env!("CARGO_BIN_EXE_ms3l-base"))
        .arg("--port")
        .arg(&link)
        .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = base.id() as i32;
    let mut base = Kill(base);

    // Start-up: Start, Safe, zero wheels, then the stream request.
    let mut ops = vec![];
    emu.until(Duration::from_secs(10), |v| {
        ops.extend(opcode(v));
        opcode(v) == Some(148)
    });
    assert_eq!(ops, [128, 131, 145, 148]);
    let s = state.wait(Duration::from_secs(5)).unwrap().expect("base/state streams").1;
    assert_eq!(s.oi_mode().unwrap(), OiMode::Safe);
    assert_eq!(s.battery_mv, 15_000);

    // It never drives on its own: half a second with no command, only zero wheel commands.
    let quiet_until = Instant::now() + Duration::from_millis(500);
    while let Ok((at, v)) = emu.lines.recv_timeout(Duration::from_millis(20)) {
        assert!(opcode(&v) != Some(145) || is_drive(&v, 0, 0), "drove on its own: {v}");
        if at > quiet_until {
            break;
        }
    }

    // Driving: 0.2 m/s straight for a second, commands every 50 ms (as inference sends them).
    let send = |v: f32| cmd.publish_now(&BaseCmd::new(v, 0.0, CommandSource::Nav)).unwrap();
    send(0.2);
    emu.until(Duration::from_secs(2), |v| is_drive(v, 200, 200));
    let (started, mut last) = (Instant::now(), Instant::now());
    while started.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(50));
        send(0.2);
        last = Instant::now();
    }
    // The watchdog: no command for 250 ms stops the wheels, within 400 ms.
    let (stopped_at, _) = emu.until(Duration::from_secs(2), |v| is_drive(v, 0, 0));
    let after = stopped_at.duration_since(last);
    assert!(
        after >= Duration::from_millis(250) && after <= Duration::from_millis(400),
        "stopped {} ms after the last command",
        after.as_millis()
    );
    std::thread::sleep(Duration::from_millis(100));
    let s = state.receive().unwrap().expect("base/state").1;
    emu.send("state");
    let (_, st) = emu.until(Duration::from_secs(2), |v| v["event"] == "state");
    let x = st["pose"][0].as_f64().unwrap();
    assert!(x > 0.2, "1.25 s at 0.2 m/s went {x} m");
    assert!((s.x_m - x).abs() < 0.01, "odometry {} vs the emulated body {x}", s.x_m);

    // The e-stop wins over base/cmd.
    send(0.3);
    emu.until(Duration::from_secs(2), |v| is_drive(v, 300, 300));
    let mut estop = TeleopCmd { buttons: TeleopCmd::BUTTON_ESTOP, ..TeleopCmd::default() };
    teleop.publish_now(&estop).unwrap();
    send(0.3);
    emu.until(Duration::from_millis(300), |v| is_drive(v, 0, 0));
    for _ in 0..4 {
        std::thread::sleep(Duration::from_millis(30));
        send(0.3);
    }
    estop.buttons = 0;
    teleop.publish_now(&estop).unwrap();
    send(0.3);
    emu.until(Duration::from_millis(300), |v| is_drive(v, 300, 300));
    send(0.0);
    // Stopped before the cable goes: the Create 2 keeps executing its last Drive while
    // disconnected, and that motion never reaches the driver's odometry (on a loaded machine
    // the stop arrived after the disconnect once: 0.15 m driven unseen).
    emu.until(Duration::from_secs(2), |v| is_drive(v, 0, 0));

    // The port disappears for half a second and comes back under the same path.
    emu.send("disconnect 500");
    emu.until(Duration::from_secs(2), |v| v["event"] == "disconnected");
    emu.until(Duration::from_secs(3), |v| v["event"] == "ready");
    let mut ops = vec![];
    emu.until(Duration::from_secs(5), |v| {
        ops.extend(opcode(v));
        opcode(v) == Some(148)
    });
    assert_eq!(ops, [128, 131, 145, 148], "the session restarts on the new port");
    while state.receive().unwrap().is_some() {}
    let s = state.wait(Duration::from_secs(3)).unwrap().expect("base/state again").1;
    assert_eq!(s.oi_mode().unwrap(), OiMode::Safe);

    // SIGTERM: wheels stopped, Passive, Stop, in that order, and the metrics on stdout.
    send(0.2);
    emu.until(Duration::from_secs(2), |v| is_drive(v, 200, 200));
    assert_eq!(kill(Pid::from_raw(pid), Signal::SIGTERM), Ok(()));
    let mut tail = vec![];
    emu.until(Duration::from_secs(5), |v| {
        if let Some(op) = opcode(v) {
            tail.push((op, v["mode"].as_str().unwrap().to_owned(), v["right_mmps"].clone()));
        }
        opcode(v) == Some(173)
    });
    let n = tail.len();
    assert!(n >= 3, "{tail:?}");
    assert_eq!(
        tail[n - 3..].iter().map(|t| (t.0, t.1.as_str())).collect::<Vec<_>>(),
        [(145, "safe"), (128, "passive"), (173, "off")]
    );
    assert_eq!(tail[n - 3].2, 0);
    let output = base.0.wait_with_output_timeout();
    let last_line = String::from_utf8(output).unwrap();
    let metrics: serde_json::Value =
        serde_json::from_str(last_line.lines().last().expect("metrics line")).unwrap();
    // Straight driving only: the path length is the emulated body's x, to the last frame.
    let travelled = metrics["metrics"]["travelled_m"].as_f64().unwrap();
    emu.send("state");
    let (_, st) = emu.until(Duration::from_secs(2), |v| v["event"] == "state");
    let x_end = st["pose"][0].as_f64().unwrap();
    assert!(x_end > x && (travelled - x_end).abs() < 0.01, "metrics {metrics} vs x {x_end}");
    assert_eq!(metrics["metrics"]["collisions"], 0);
    let _ = std::fs::remove_dir_all(&dir);
}

trait WaitWithOutput {
    fn wait_with_output_timeout(&mut self) -> Vec<u8>;
}

impl WaitWithOutput for Child {
    /// Waits (≤ 10 s) for the child to exit successfully and returns its stdout.
    fn wait_with_output_timeout(&mut self) -> Vec<u8> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = self.try_wait().unwrap() {
                assert!(status.success(), "exit status {status}");
                let mut out = vec![];
                std::io::Read::read_to_end(self.stdout.as_mut().unwrap(), &mut out).unwrap();
                return out;
            }
            assert!(Instant::now() < deadline, "no exit within 10 s");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

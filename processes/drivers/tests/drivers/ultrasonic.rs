//! `ms3l-ultrasonic` against `ms3l-ultrasonic-emu` over real pseudo-terminal pairs, publishing
//! into real shared memory: good, partial, garbage and badly checksummed lines, no echo, a silent
//! device, a disconnect, and MaxBotix sensors.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig, Subscriber};
use ms3l_schemas::*;

use crate::common;
use common::Kill;

struct Emu {
    _child: Kill,
    stdin: ChildStdin,
    lines: Receiver<String>,
}

impl Emu {
    fn start(link: &Path, device: &str) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ms3l-ultrasonic-emu"))
            .arg("--link")
            .arg(link)
            .args(["--device", device, "--period-ms", "20"])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let emu = Self { _child: Kill(child), stdin, lines };
        emu.expect("ready");
        emu
    }

    fn expect(&self, prefix: &str) {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = self.lines.recv_timeout(left).expect("emulator line in time");
            if line.starts_with(prefix) {
                return;
            }
        }
    }

    fn send(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
    }
}

fn driver(domain: &IpcConfig, args: &[&str]) -> Kill {
    Kill(
        Command::new(env!("CARGO_BIN_EXE_ms3l-ultrasonic"))
            .args(args)
            .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
            .env("RUST_LOG", std::env::var("SONAR_LOG").unwrap_or("error".into()))
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

/// Waits for a reading for which `pick` holds.
fn reading(
    sub: &Subscriber<UltrasonicRanges>,
    within: Duration,
    pick: impl Fn(&UltrasonicRanges) -> bool,
) -> UltrasonicRanges {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        if let Some((_, r)) = sub.wait(Duration::from_millis(50)).unwrap()
            && pick(&r)
        {
            return r;
        }
    }
    panic!("no such reading within {within:?}");
}

fn status(raw: u8) -> RangeStatus {
    RangeStatus::from_raw(raw, "test").unwrap()
}

fn stop(mut d: Kill) -> serde_json::Value {
    assert_eq!(kill(Pid::from_raw(d.0.id() as i32), Signal::SIGTERM), Ok(()));
    let deadline = Instant::now() + Duration::from_secs(10);
    while d.0.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "no exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut out = String::new();
    std::io::Read::read_to_string(d.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    serde_json::from_str(out.lines().last().expect("stats line")).unwrap()
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ms3l-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const SOON: Duration = Duration::from_secs(5);

#[test]
fn the_pair_protocol_survives_bad_lines_silence_and_a_disconnect() {
    let dir = temp_dir("sonar");
    let link = dir.join("sonar");
    let mut emu = Emu::start(&link, "pair");
    let domain = IpcConfig::unique("t_sonar").unwrap();
    let ipc = Ipc::with_config("test-pi-s", domain.clone()).unwrap();
    let sub = ipc.subscriber::<UltrasonicRanges>(Delivery::LatestWins).unwrap();
    let d = driver(&domain, &["--port", link.to_str().unwrap()]);

    emu.send("range 800 2500");
    let r = reading(&sub, SOON, |r| r.left_m == 0.8);
    assert_eq!((r.left().unwrap(), r.right().unwrap()), (Some(0.8), Some(2.5)));
    emu.send("noecho right");
    let r = reading(&sub, SOON, |r| r.right_status == RangeStatus::NoEcho.raw());
    assert!(r.right_m.is_nan() && r.left_m == 0.8, "{r:?}");
    // Bad lines are refused and counted; good ones keep coming.
    for bad in ["garbage", "badsum", "partial"] {
        emu.send(bad);
    }
    emu.send("range 600 4500");
    let r = reading(&sub, SOON, |r| r.left_m == 0.6);
    assert_eq!(status(r.right_status), RangeStatus::NoEcho, "4.5 m is beyond the sensors' 4 m");
    // A silent device: a fault is published after the 250 ms timeout, not the old range.
    emu.send("silence 700");
    let t = Instant::now();
    reading(&sub, SOON, |r| status(r.left_status) == RangeStatus::Fault);
    assert!(t.elapsed() >= Duration::from_millis(200), "{:?}", t.elapsed());
    reading(&sub, SOON, |r| r.left_m == 0.6);
    // The port disappears and comes back: readings resume without a restart.
    emu.send("disconnect 400");
    emu.expect("disconnected");
    emu.expect("ready");
    emu.send("range 1000 1100");
    let r = reading(&sub, SOON, |r| r.left_m == 1.0);
    assert_eq!(r.right().unwrap(), Some(1.1));

    let stats = stop(d);
    let n = |k: &str| stats[k].as_u64().unwrap();
    assert!(n("readings") >= 5, "{stats}");
    assert!(n("garbage") >= 2 && n("bad_checksum") >= 1, "{stats}");
    assert!(n("timeouts") >= 1 && n("no_echo") >= 1, "{stats}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_maxbotix_sensors_make_one_reading() {
    let dir = temp_dir("maxbotix");
    let (left_link, right_link) = (dir.join("left"), dir.join("right"));
    let mut left = Emu::start(&left_link, "maxbotix");
    let mut right = Emu::start(&right_link, "maxbotix");
    let domain = IpcConfig::unique("t_maxbotix").unwrap();
    let ipc = Ipc::with_config("test-pi-s", domain.clone()).unwrap();
    let sub = ipc.subscriber::<UltrasonicRanges>(Delivery::LatestWins).unwrap();
    let d = driver(
        &domain,
        &[
            "--protocol",
            "maxbotix",
            "--port",
            left_link.to_str().unwrap(),
            "--right-port",
            right_link.to_str().unwrap(),
        ],
    );
    left.send("range 700 0");
    right.send("range 1200 0");
    let r = reading(&sub, SOON, |r| r.left_m == 0.7 && r.right_m == 1.2);
    assert_eq!(status(r.left_status), RangeStatus::Ok);
    // R5000: nothing in range.
    left.send("noecho left");
    reading(&sub, SOON, |r| status(r.left_status) == RangeStatus::NoEcho && r.right_m == 1.2);
    // The right sensor falls silent: its side becomes a fault, the left one still reports.
    right.send("silence 1000");
    reading(&sub, SOON, |r| {
        status(r.right_status) == RangeStatus::Fault && status(r.left_status) == RangeStatus::NoEcho
    });
    let stats = stop(d);
    assert!(stats["readings"].as_u64().unwrap() >= 3, "{stats}");
    let _ = std::fs::remove_dir_all(&dir);
}

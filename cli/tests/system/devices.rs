//! Device faults on the running robot set (`launch/robot.toml` on the device emulators, π_s
//! driving), with the fault suite's watch (`faults.rs`): a camera that stalls or slows down
//! (`ms3l-camera --source … --fault`), and through the emulators' own fault commands the
//! Create 2's cable pulled, a Safe-mode trip, a garbled and a stalled sensor stream, a silent and
//! an unplugged sonar. All run in `make faults`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ms3l_ipc::Ipc;
use ms3l_ipc::topics::{CAMERA_LEFT, Delivery};
use ms3l_schemas::*;

use crate::common::Set;
use crate::faults::{Product, Role, Watch, add_args, recover, report, shipped_set};

/// The robot set of `launch/robot.toml` on the device emulators with π_s driving (as in the robot
/// suite), `camera_extra` added to the camera's arguments; the set, its emulators and a watch on
/// the emulated Create 2.
pub fn robot_set_on_emulators(
    tag: &str,
    camera_extra: &[&str],
) -> (Set, crate::robot::Emulator, crate::robot::Emulator, Ipc) {
    let dir = crate::common::scratch("faults", tag);
    let (frames, create2, sonar) = crate::robot::devices(&dir);
    let robot = crate::robot::Emulator::start("ms3l-create2-emu", &create2, &[]);
    let sonar_emu = crate::robot::Emulator::start("ms3l-ultrasonic-emu", &sonar, &[]);
    let path = |p: &Path| p.display().to_string();
    let (frames, create2, sonar) = (path(&frames), path(&create2), path(&sonar));
    let adapt = |name: &str, p: &mut toml::Table| {
        let mut args: Vec<&str> = match name {
            "camera" => {
                vec![
                    "--source", &frames, "--loop", "--fps", "30", "--width", "336", "--height",
                    "188",
                ]
            }
            "ultrasonic" => vec!["--port", &sonar],
            "base" => vec!["--port", &create2],
            "inference" => vec!["--preset", "quick", "--mode", "sensor"],
            _ => {
                if name == "visualizer" {
                    add_args(p, &["--port", "0"]);
                }
                return;
            }
        };
        if name == "camera" {
            args.extend_from_slice(camera_extra);
        }
        p.insert("args".into(), args.into());
    };
    let set = Set::launch(tag, &shipped_set("launch/robot.toml", 100, adapt, ""));
    let ipc = set.ipc("test-faults");
    set.wait_for::<RecorderStatus>(&ipc);
    (set, robot, sonar_emu, ipc)
}

pub const ROBOT_NAMES: [&str; 8] =
    ["camera", "ultrasonic", "base", "teleop", "inference", "recorder", "trainer", "visualizer"];

/// A camera whose stream stops for 5 s (`--fault stall:300:5`: the capture blocks, as when its
/// USB stream stops): the control loop has no frames, so no commands; the driver's watchdog stops
/// the Create 2; the launcher finds the camera silent after its 1 s heartbeat and restarts it;
/// the robot drives again.
#[test]
#[ignore = "part of `make faults`"]
fn faults_a_camera_that_stalls_is_restarted_and_the_create2_stops_meanwhile() {
    let (mut set, mut robot, _sonar, ipc) =
        robot_set_on_emulators("camera-stall", &["--fault", "stall:300:5"]);
    let mut watch = Watch::new(&ipc).with_robot(&mut robot);
    let products = [Product::Frames, Product::State, Product::Command, Product::Decision];
    watch.healthy(&set, &ROBOT_NAMES, &products);
    // The stall: the last frame before 300 ms without one.
    let deadline = Instant::now() + Duration::from_secs(30);
    let last_frame = loop {
        assert!(Instant::now() < deadline, "the camera never stalled:\n{}", set.log());
        watch.follow(Duration::from_millis(5));
        let last = watch.seen[&Product::Frames];
        if last.elapsed() > Duration::from_millis(300) {
            break last;
        }
    };
    let o = recover(
        &set,
        &mut watch,
        "camera",
        1,
        last_frame,
        &products,
        Role::Other,
        "stalls (no frame for 5 s, the capture blocked)",
    );
    println!("{}", o.row());
    let stop = o.stop.expect("commands stopped with the frames");
    assert!(stop <= Duration::from_millis(300), "{o:?}\n{}", set.log());
    assert_eq!(o.stayed_still, Some(true), "{o:?}");
    // Found silent after its 1 s heartbeat (counted from its last beat, a frame before).
    assert!(o.restarted < Duration::from_millis(2500), "{o:?}\n{}", set.log());
    assert!(set.log().contains("no heartbeat for"), "{}", set.log());
    drop(watch);
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
    report("camera-stall", "A camera that stalls (robot set, device emulators)", &[o]);
}

/// A camera that drops to half its rate 20 s in (`--fault rate:600:0.5`): the loop decides at the
/// rate frames come (15 Hz), commands stay well inside the driver's 250 ms watchdog, the Create 2
/// drives on without a stop, and nothing is restarted.
#[test]
#[ignore = "part of `make faults`"]
fn faults_a_camera_at_half_rate_slows_the_loop_and_the_create2_drives_on() {
    let launched = Instant::now();
    let (mut set, mut robot, _sonar, ipc) =
        robot_set_on_emulators("camera-half", &["--fault", "rate:600:0.5"]);
    let mut watch = Watch::new(&ipc).with_robot(&mut robot);
    let products = [Product::Frames, Product::State, Product::Command, Product::Decision];
    watch.healthy(&set, &ROBOT_NAMES, &products);
    let frames = ipc.image_subscriber(CAMERA_LEFT, Delivery::Buffered(4)).unwrap();
    let count = |watch: &mut Watch, d: Duration| -> (usize, usize, usize) {
        let (c0, w0) = (watch.commands.len(), watch.wheels.len());
        let mut n = 0;
        let end = Instant::now() + d;
        while Instant::now() < end {
            while frames.receive().unwrap().is_some() {
                n += 1;
            }
            watch.follow(Duration::from_millis(5));
        }
        let zeros = watch.wheels[w0..].iter().filter(|(_, w)| *w == (0, 0)).count();
        (n, watch.commands.len() - c0, zeros)
    };
    let (full_frames, full_cmds, _) = count(&mut watch, Duration::from_secs(3));
    // Frame 600 is 20 s after the camera's start (which came after `launched`); measure past it.
    while launched.elapsed() < Duration::from_secs(23) {
        watch.follow(Duration::from_millis(50));
        watch.commands.clear();
        watch.wheels.clear();
    }
    let (half_frames, half_cmds, zeros) = count(&mut watch, Duration::from_secs(3));
    let hz = |n: usize| n as f64 / 3.0;
    println!(
        "camera at half rate: frames {:.1} → {:.1} Hz, commands {:.1} → {:.1} Hz, {zeros} zero \
         Drive Directs",
        hz(full_frames),
        hz(half_frames),
        hz(full_cmds),
        hz(half_cmds)
    );
    assert!((25.0..=33.0).contains(&hz(full_frames)), "{full_frames} frames in 3 s");
    assert!((12.0..=17.0).contains(&hz(half_frames)), "{half_frames} frames in 3 s");
    assert!((12.0..=17.0).contains(&hz(half_cmds)), "{half_cmds} commands in 3 s");
    assert_eq!(zeros, 0, "the Create 2 was stopped at half rate");
    for name in ROBOT_NAMES {
        assert_eq!(set.pids(name).len(), 1, "{name} was restarted:\n{}", set.log());
    }
    drop(frames);
    drop(watch);
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
    if let Some(dir) = std::env::var_os("MS3L_FAULTS_OUT") {
        let text = format!(
            "### A camera at half rate (robot set, device emulators)\n\n\
             `--fault rate:600:0.5`: frames {:.1} → {:.1} Hz, `base/cmd` {:.1} → {:.1} Hz, \
             {zeros} zero Drive Directs while at half rate, nothing restarted.\n",
            hz(full_frames),
            hz(half_frames),
            hz(full_cmds),
            hz(half_cmds)
        );
        std::fs::write(PathBuf::from(dir).join("camera-half.md"), text).unwrap();
    }
}

/// What one device fault did, over the window after it.
struct DeviceOutcome {
    fault: &'static str,
    /// The longest gap between two `base/state` samples.
    state_gap: Duration,
    /// The longest gap between two `ultrasonic/ranges` samples.
    ranges_gap: Duration,
    /// Open Interface modes `base/state` reported.
    modes: Vec<OiMode>,
    /// First zero Drive Direct the Create 2 executed after the fault, if any.
    zero: Option<Duration>,
    /// First moving Drive Direct after that zero.
    moving_again: Option<Duration>,
    /// Drive Directs executed in the window, and how many asked for motion.
    drives: (usize, usize),
    /// Processes started again.
    restarts: usize,
}

impl DeviceOutcome {
    fn row(&self) -> String {
        let ms = |d: Duration| format!("{:.0} ms", d.as_secs_f64() * 1e3);
        let opt = |d: Option<Duration>| d.map_or("—".to_string(), ms);
        format!(
            "| {} | longest gap {}; modes {:?} | longest gap {} | zero after {}, moving again after {}; {} Drive Directs ({} moving) | {} |",
            self.fault,
            ms(self.state_gap),
            self.modes,
            ms(self.ranges_gap),
            opt(self.zero),
            opt(self.moving_again),
            self.drives.0,
            self.drives.1,
            self.restarts
        )
    }
}

/// Device faults through the emulators on the running robot set, π_s driving, one after the
/// other: the Create 2's cable pulled for 2 s, a Safe-mode trip (then cleared and re-armed with
/// the e-stop), a garbled and then a stalled sensor stream, the sonar silent and then unplugged.
/// For each: what `base/state` and `ultrasonic/ranges` said and what the Create 2 executed.
#[test]
#[ignore = "part of `make faults`"]
fn faults_device_faults_through_the_emulators_on_the_robot_set() {
    use std::io::Write as _;
    let (mut set, mut robot, mut sonar, ipc) = robot_set_on_emulators("devices", &[]);
    let state = ipc.subscriber::<BaseState>(Delivery::Buffered(4)).unwrap();
    let ranges = ipc.subscriber::<UltrasonicRanges>(Delivery::Buffered(4)).unwrap();
    let pad = ipc.publisher::<TeleopCmd>().unwrap();
    let starts = |set: &Set| ROBOT_NAMES.iter().map(|n| set.pids(n).len()).sum::<usize>();
    // Drains for `d`: (state arrivals with modes, range arrivals, Drive Directs).
    let follow = |d: Duration| {
        let (mut states, mut sonar_at, mut drives) = (Vec::new(), Vec::new(), Vec::new());
        let end = Instant::now() + d;
        while Instant::now() < end {
            while let Some((_, s)) = state.receive().unwrap() {
                states.push((Instant::now(), s.oi_mode().unwrap_or(OiMode::Off)));
            }
            while ranges.receive().unwrap().is_some() {
                sonar_at.push(Instant::now());
            }
            while let Ok((at, line)) = robot.lines.try_recv() {
                if let Some((r, l)) = crate::robot::drive_direct(&line) {
                    drives.push((at, (l, r)));
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        (states, sonar_at, drives)
    };
    let gap = |times: &[Instant], from: Instant, to: Instant| -> Duration {
        let mut t: Vec<Instant> = vec![from];
        t.extend(times.iter().copied());
        t.push(to);
        t.windows(2).map(|w| w[1].saturating_duration_since(w[0])).max().unwrap_or_default()
    };
    // Driving before anything happens.
    let (_, _, drives) = follow(Duration::from_secs(3));
    assert!(drives.iter().filter(|(_, w)| *w != (0, 0)).count() > 10, "π_s does not drive");
    type Step<'a> = (&'static str, Vec<(&'a str, &'a str, u64)>, u64);
    // (what, [(device, command, wait ms after it)], window ms)
    let steps: Vec<Step> = vec![
        ("Create 2 cable pulled for 2 s", vec![("robot", "disconnect 2000", 0)], 5000),
        (
            "Safe-mode trip (a wheel drop), then cleared and re-armed with the e-stop",
            vec![("robot", "trip", 2000), ("robot", "clear", 300), ("estop", "", 0)],
            5000,
        ),
        (
            "Create 2 stream garbled (every 20th byte flipped) for 2 s",
            vec![("robot", "corrupt 20", 2000), ("robot", "corrupt 0", 0)],
            4000,
        ),
        (
            "Create 2 stream stalled (every byte dropped) for 1 s",
            vec![("robot", "drop 1", 1000), ("robot", "drop 0", 0)],
            4000,
        ),
        ("sonar silent for 2 s", vec![("sonar", "silence 2000", 0)], 4000),
        ("sonar cable pulled for 2 s", vec![("sonar", "disconnect 2000", 0)], 5000),
    ];
    let mut outcomes = Vec::new();
    for (what, commands, window) in steps {
        let before = starts(&set);
        let at = Instant::now();
        let (mut states, mut sonar_at, mut drives) = (Vec::new(), Vec::new(), Vec::new());
        let mut take = |(s, r, d): (Vec<_>, Vec<_>, Vec<_>)| {
            states.extend(s);
            sonar_at.extend(r);
            drives.extend(d);
        };
        for (device, command, wait) in commands {
            match device {
                "robot" => writeln!(robot.stdin, "{command}").unwrap(),
                "sonar" => writeln!(sonar.stdin, "{command}").unwrap(),
                _ => {
                    // Press and release the e-stop (the gamepad's ○) to re-arm.
                    for buttons in [TeleopCmd::BUTTON_ESTOP, 0] {
                        for _ in 0..5 {
                            pad.publish_now(&TeleopCmd { buttons, ..TeleopCmd::default() })
                                .unwrap();
                            take(follow(Duration::from_millis(20)));
                        }
                    }
                }
            }
            take(follow(Duration::from_millis(wait)));
        }
        let end = at + Duration::from_millis(window);
        take(follow(end.saturating_duration_since(Instant::now())));
        let state_times: Vec<Instant> = states.iter().map(|(t, _)| *t).collect();
        let mut modes: Vec<OiMode> = Vec::new();
        for (_, m) in &states {
            if modes.last() != Some(m) {
                modes.push(*m);
            }
        }
        let zero_at = drives.iter().find(|(_, w)| *w == (0, 0)).map(|(t, _)| *t);
        let moving_again = zero_at.and_then(|z| {
            drives.iter().find(|(t, w)| *t > z && *w != (0, 0)).map(|(t, _)| *t - at)
        });
        let o = DeviceOutcome {
            fault: what,
            state_gap: gap(&state_times, at, end),
            ranges_gap: gap(&sonar_at, at, end),
            modes,
            zero: zero_at.map(|z| z - at),
            moving_again,
            drives: (drives.len(), drives.iter().filter(|(_, w)| *w != (0, 0)).count()),
            restarts: starts(&set) - before,
        };
        println!("{}", o.row());
        outcomes.push(o);
    }
    let log = set.log();
    drop((state, ranges, pad));
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
    // What each must show: the cable pull is seen and healed by the driver (the new connection's
    // start sequence is a zero Drive Direct, then it drives again); the trip stops the robot, the
    // driver does not fight it, the e-stop re-arms it; garbage and a stall in the stream and a
    // silent sonar are ridden out with nothing restarted.
    let pulled = &outcomes[0];
    assert!(pulled.state_gap >= Duration::from_millis(1500), "{}", pulled.row());
    assert!(pulled.zero.is_some() && pulled.moving_again.is_some(), "{}", pulled.row());
    assert!(log.contains("robot link lost") && log.contains("robot connected"), "{log}");
    let trip = &outcomes[1];
    assert!(trip.modes.contains(&OiMode::Passive), "{}", trip.row());
    assert!(trip.moving_again.is_some(), "not re-armed: {}", trip.row());
    assert!(log.contains("Safe mode tripped"), "{log}");
    for o in &outcomes {
        assert_eq!(o.restarts, 0, "{}", o.row());
    }
    let mut text = String::from(
        "### Device faults (robot set, device emulators, π_s driving)\n\n\
         | fault | `base/state` | `ultrasonic/ranges` | the Create 2 executed | restarts |\n\
         |---|---|---|---|---|\n",
    );
    for o in &outcomes {
        let _ = writeln!(text, "{}", o.row());
    }
    println!("{text}");
    if let Some(dir) = std::env::var_os("MS3L_FAULTS_OUT") {
        std::fs::write(PathBuf::from(dir).join("devices.md"), text).unwrap();
    }
}

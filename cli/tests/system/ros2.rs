//! The ROS 2 bridge (`ms3l-ros2`) against real ROS 2: an rclpy node (Fast DDS, from the ROS 2
//! Kilted wheels in `.venv-ros2`) and Eclipse Cyclone DDS subscribe to the bridged topics of a
//! running set and are checked against what ms3l itself published at the same stamps; an rclpy
//! `/cmd_vel` drives the emulated Create 2 and the ROS 2 e-stop stops it; an exported rosbag2
//! reads with rosbags. Every test has a DDS domain of its own, so they run in parallel; discovery
//! is on 127.0.0.1 without multicast.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::{CAMERA_LEFT, Delivery};
use ms3l_ipc::{Ipc, IpcConfig};
use ms3l_schemas::*;
use serde_json::Value;

use crate::common::Set;
use crate::faults::{add_args, shipped_set};

fn python() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-ros2/bin/python")
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/ros2").join(name)
}

/// A DDS domain no other test of this run uses (`offset` tells the tests of one run apart).
fn domain(offset: u16) -> u16 {
    20 + (std::process::id() % 60) as u16 * 3 + offset
}

/// Starts a ROS 2 client script on `domain`; its JSON comes back from [`finish`].
fn client(name: &str, domain: u16, args: &[&str]) -> std::process::Child {
    Command::new(python())
        .arg(script(name))
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e} (make test builds .venv-ros2)", python().display()))
}

/// Whether `node` still runs; panics once `limit` has passed since `started`.
fn running(node: &mut std::process::Child, started: Instant, limit: Duration) -> bool {
    assert!(started.elapsed() < limit, "the ROS 2 node still runs after {limit:?}");
    node.try_wait().unwrap().is_none()
}

fn finish(child: std::process::Child, what: &str) -> Value {
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{what}: {:?}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.lines().last().unwrap_or("")).unwrap_or_else(|e| {
        panic!("{what}: {e}\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr))
    })
}

/// The simulator in real time at 160×90 with the operator driving through inference.
const SIM_SET: &str = r#"[[process]]
name = "sim"
command = "ms3l-sim"
args = ["--realtime", "--scene", "hallway", "--width", "160", "--height", "90", "--mode", "teleop"]
ready = { topic = "camera/left" }

[[process]]
name = "inference"
command = "ms3l-inference"
args = ["--preset", "quick", "--mode", "teleop"]
after = ["sim"]
ready = { topic = "policy/decision" }
"#;

fn bridge(domain: u16, extra: &str) -> String {
    format!(
        r#"[[process]]
name = "ros2"
command = "ms3l-ros2"
args = ["--domain", "{domain}", "--localhost-only"{extra}]
after = ["inference"]
heartbeat_ms = 3000
"#
    )
}

/// What ms3l published, by stamp: base states and the SHA-256 of each left image.
#[derive(Default)]
struct Truth {
    states: HashMap<u64, BaseState>,
    images: HashMap<u64, String>,
}

/// Collects [`Truth`] keyed by simulated time until dropped.
struct Collector {
    truth: Arc<Mutex<Truth>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Collector {
    fn start(prefix: &str) -> Self {
        let truth = Arc::new(Mutex::new(Truth::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (t, s, prefix) = (truth.clone(), stop.clone(), prefix.to_string());
        let thread = std::thread::spawn(move || {
            let ipc =
                Ipc::with_config("test-truth", IpcConfig::with_prefix(&prefix).unwrap()).unwrap();
            let state = ipc.subscriber::<BaseState>(Delivery::Buffered(4)).unwrap();
            let left = ipc.image_subscriber(CAMERA_LEFT, Delivery::Buffered(4)).unwrap();
            while !s.load(Ordering::Relaxed) {
                while let Some((h, b)) = state.receive().unwrap() {
                    t.lock().unwrap().states.insert(h.sim_time_ns, b);
                }
                while let Some(f) = left.receive().unwrap() {
                    let h = f.header();
                    let w = h.width as usize * 3;
                    let mut px = Vec::with_capacity(w * h.height as usize);
                    for r in 0..h.height as usize {
                        let o = r * h.stride_bytes as usize;
                        px.extend_from_slice(&f.pixels()[o..o + w]);
                    }
                    let sha = ms3l_formats::digest::sha256_hex(&px);
                    t.lock().unwrap().images.insert(h.header.sim_time_ns, sha);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        Self { truth, stop, thread: Some(thread) }
    }

    fn finish(mut self) -> Truth {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap();
        std::mem::take(&mut *self.truth.lock().unwrap())
    }
}

fn topic<'a>(seen: &'a Value, name: &str) -> &'a Value {
    let t = &seen["topics"][name];
    assert!(t["count"].as_u64().unwrap_or(0) > 0, "nothing on {name}: {seen:#}");
    t
}

#[test]
fn a_real_ros2_node_and_cyclone_dds_see_the_simulator_sets_topics_with_ms3ls_values() {
    let d = domain(0);
    let processes =
        format!("{SIM_SET}\n{}", bridge(d, r#", "--use-sim-time", "--image-hz", "10""#));
    let mut set = Set::launch("ros2-sim", &processes);
    let ipc = set.ipc("test-ros2");
    set.wait_for::<PolicyDecision>(&ipc);
    let collector = Collector::start(&set.prefix);
    let seconds = "8";
    let rclpy = client("listen.py", d, &["--seconds", seconds]);
    let cyclone = client("cyclone.py", d, &["--seconds", seconds]);
    let seen = finish(rclpy, "rclpy node");
    let cdds = finish(cyclone, "cyclone");
    let truth = collector.finish();
    let log = set.log();

    // The node and its topics in the ROS 2 graph, with their types.
    let graph = &seen["graph"];
    assert!(graph["nodes"].as_array().unwrap().iter().any(|n| n == "/ms3l"), "{graph:#}\n{log}");
    for (name, ty) in [
        ("/camera/image_raw", "sensor_msgs/msg/Image"),
        ("/camera/camera_info", "sensor_msgs/msg/CameraInfo"),
        ("/camera/depth/image_raw", "sensor_msgs/msg/Image"),
        ("/sonar/left", "sensor_msgs/msg/Range"),
        ("/odom", "nav_msgs/msg/Odometry"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ("/cmd_vel_executed", "geometry_msgs/msg/Twist"),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
        ("/clock", "rosgraph_msgs/msg/Clock"),
    ] {
        assert_eq!(graph["topics"][name][0], ty, "{name}: {graph:#}");
    }

    // The left image: rate-limited to 10 Hz, the simulator's pixels at that simulated stamp.
    let image = topic(&seen, "/camera/image_raw");
    let hz = image["hz"].as_f64().unwrap();
    assert!((7.0..=11.0).contains(&hz), "image rate {hz} Hz: {image:#}");
    let last = &image["last"];
    assert_eq!((last["width"].as_u64(), last["height"].as_u64()), (Some(160), Some(90)));
    assert_eq!((last["encoding"].as_str(), last["step"].as_u64()), (Some("rgb8"), Some(480)));
    assert_eq!(last["frame_id"], "camera_optical_frame");
    let stamp = last["stamp_ns"].as_u64().unwrap();
    assert_eq!(
        truth.images.get(&stamp).map(String::as_str),
        last["sha256"].as_str(),
        "the image at sim time {stamp} is not the simulator's ({} frames seen)",
        truth.images.len()
    );
    let info = &topic(&seen, "/camera/camera_info")["last"];
    let fx = ms3l_schemas::limits::zed::fx_for_width(160) as f64;
    assert!((info["k"][0].as_f64().unwrap() - fx).abs() < 1e-3, "{info:#}");
    assert_eq!((info["k"][2].as_f64(), info["k"][5].as_f64()), (Some(80.0), Some(45.0)));
    let depth = &topic(&seen, "/camera/depth/image_raw")["last"];
    assert_eq!((depth["encoding"].as_str(), depth["step"].as_u64()), (Some("32FC1"), Some(640)));

    // Sonars: the sensors' cone and limits, in their frames.
    for (name, frame) in [("/sonar/left", "sonar_left"), ("/sonar/right", "sonar_right")] {
        let r = &topic(&seen, name)["last"];
        assert_eq!(r["frame_id"], frame);
        assert!((r["fov"].as_f64().unwrap() - 15f64.to_radians()).abs() < 1e-6, "{r:#}");
        assert_eq!((r["min"].as_f64(), r["max"].as_f64()), (Some(0.05000000074505806), Some(4.0)));
    }

    // Odometry: ms3l's base state at the same simulated stamp, to the bit.
    let odom = topic(&seen, "/odom");
    let o = &odom["last"];
    assert_eq!(
        (o["frame_id"].as_str(), o["child_frame_id"].as_str()),
        (Some("odom"), Some("base_link"))
    );
    let s = truth.states.get(&o["stamp_ns"].as_u64().unwrap()).unwrap_or_else(|| {
        panic!("no base state at the odometry's stamp {o:#} ({} states)", truth.states.len())
    });
    assert!((o["x"].as_f64().unwrap() - s.x_m).abs() < 1e-9, "{o:#} vs {s:?}");
    assert!((o["y"].as_f64().unwrap() - s.y_m).abs() < 1e-9, "{o:#} vs {s:?}");
    let dyaw = (o["yaw"].as_f64().unwrap() - s.theta_rad).rem_euclid(std::f64::consts::TAU);
    assert!(dyaw.min(std::f64::consts::TAU - dyaw) < 1e-9, "{o:#} vs {s:?}");
    assert!((o["v"].as_f64().unwrap() - s.v_mps as f64).abs() < 1e-6, "{o:#} vs {s:?}");
    // The operator drives down the corridor: the robot moved.
    assert!(o["x"].as_f64().unwrap().hypot(o["y"].as_f64().unwrap()) > 0.3, "{o:#}");

    let exec = &topic(&seen, "/cmd_vel_executed")["last"];
    assert!(exec["v"].as_f64().unwrap().abs() <= 0.5, "{exec:#}");
    let diag = &topic(&seen, "/diagnostics")["last"];
    assert_eq!(diag["values"]["mode"], "teleop", "{diag:#}");
    assert_eq!(diag["name"], "ms3l");
    // /clock: simulated time at the frame rate, going forward.
    let clock = topic(&seen, "/clock");
    assert!(clock["hz"].as_f64().unwrap() > 20.0, "{clock:#}");
    assert!(clock["last"]["ns"].as_u64() > clock["first"]["ns"].as_u64(), "{clock:#}");

    // Cyclone DDS: /tf (odom → base_link), the latched /tf_static, a sonar.
    let tf = &cdds["topics"]["/tf"];
    assert!(tf["count"].as_u64().unwrap() > 10, "{cdds:#}\n{log}");
    assert_eq!(
        (tf["last"][0]["parent"].as_str(), tf["last"][0]["child"].as_str()),
        (Some("odom"), Some("base_link"))
    );
    let statics = &cdds["topics"]["/tf_static"]["last"];
    let children: Vec<&str> =
        statics.as_array().unwrap().iter().map(|t| t["child"].as_str().unwrap()).collect();
    assert_eq!(children, ["camera_link", "camera_optical_frame", "sonar_left", "sonar_right"]);
    assert!(cdds["topics"]["/sonar/left"]["count"].as_u64().unwrap() > 10, "{cdds:#}");
    println!(
        "ros2 bridge on the simulator set: image {hz:.1} Hz, odom {:.1} Hz, clock {:.1} Hz; \
         cyclone /tf {} messages",
        odom["hz"].as_f64().unwrap(),
        clock["hz"].as_f64().unwrap(),
        tf["count"]
    );
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
}

/// The robot set of `launch/robot.toml` on the device emulators, in tele-operation with nobody on
/// the gamepad, the bridge taking `/cmd_vel`: an rclpy node's commands drive the emulated Create 2
/// at the commanded wheel speeds; when it stops sending, the wheels stop; the ROS 2 e-stop stops
/// them while commands still come.
#[test]
fn ros2_cmd_vel_drives_the_emulated_create2_and_stops_when_it_goes_stale_or_the_estop_is_set() {
    let d = domain(1);
    let dir = crate::common::scratch("ros2", "cmd-vel");
    let (frames, create2, sonar) = crate::robot::devices(&dir);
    let robot = crate::robot::Emulator::start("ms3l-create2-emu", &create2, &[]);
    let _sonar = crate::robot::Emulator::start("ms3l-ultrasonic-emu", &sonar, &[]);
    let path = |p: &Path| p.display().to_string();
    let (frames, create2, sonar) = (path(&frames), path(&create2), path(&sonar));
    let domain_arg = d.to_string();
    let adapt = |name: &str, p: &mut toml::Table| {
        let args: Vec<&str> = match name {
            "camera" => vec![
                "--source", &frames, "--loop", "--fps", "30", "--width", "336", "--height", "188",
            ],
            "ultrasonic" => vec!["--port", &sonar],
            "base" => vec!["--port", &create2],
            "inference" => vec!["--preset", "quick", "--mode", "teleop"],
            "ros2" => {
                p.insert("optional".into(), false.into());
                add_args(p, &["--domain", &domain_arg, "--localhost-only", "--cmd-vel"]);
                return;
            }
            _ => {
                if name == "visualizer" {
                    add_args(p, &["--port", "0"]);
                }
                return;
            }
        };
        p.insert("args".into(), args.into());
    };
    let mut set = Set::launch("ros2-cmd-vel", &shipped_set("launch/robot.toml", 100, adapt, ""));
    let ipc = set.ipc("test-ros2");
    set.wait_for::<RecorderStatus>(&ipc);
    let decisions = ipc.subscriber::<PolicyDecision>(Delivery::Buffered(16)).unwrap();
    // 0.2 m/s and 0.5 rad/s for 5 s (discovery takes about a second), then nothing for 2 s.
    // Times are CLOCK_MONOTONIC, the clock the node reports its own sends on.
    let started = Instant::now();
    let base_ns = ms3l_ipc::monotonic_ns();
    let ns = |at: Instant| base_ns + at.duration_since(started).as_nanos() as u64;
    let mut node =
        client("listen.py", d, &["--seconds", "7", "--cmd-vel", "0.2", "0.5", "--cmd-vel-s", "5"]);
    let mut driven = Vec::new();
    let mut external = 0;
    // Until the node is done: its 7 s count from its own start, after Python has loaded rclpy
    // (seconds on a loaded machine), not from ours.
    while running(&mut node, started, Duration::from_secs(60)) {
        while let Ok((at, line)) = robot.lines.try_recv() {
            if let Some(w) = crate::robot::drive_direct(&line) {
                driven.push((ns(at), w));
            }
        }
        while let Some((_, dcs)) = decisions.receive().unwrap() {
            if dcs.flags & PolicyDecision::HUMAN_EXTERNAL != 0 {
                external += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let seen = finish(node, "rclpy node");
    // v = 0.2 m/s, ω = 0.5 rad/s on a 0.235 m axle: right 259 mm/s, left 141 mm/s.
    let moving: Vec<_> = driven.iter().filter(|(_, w)| *w == (259, 141)).collect();
    assert!(!moving.is_empty(), "never driven at (259, 141): {driven:?}\n{}", set.log());
    let (first, last) = (moving[0].0, moving.last().unwrap().0);
    assert!(last - first > 2_000_000_000, "driven {first}..{last} ns only");
    // After the node's last command the wheels went to zero within the 250 ms staleness (plus a
    // frame and the driver's wake-up) and stayed there.
    let last_cmd = seen["last_cmd_ns"].as_u64().expect("the node sent commands");
    let after: Vec<_> = driven.iter().filter(|(t, _)| *t > last_cmd + 400_000_000).collect();
    assert!(!after.is_empty() && after.iter().all(|(_, w)| *w == (0, 0)), "{after:?}");
    let stop =
        driven.iter().find(|(t, w)| *t > last_cmd && *w == (0, 0)).map(|(t, _)| t - last_cmd);
    let stop = stop.expect("a zero after the last command");
    assert!(stop < 400_000_000, "zero {stop} ns after the last command");
    assert!(external > 30, "{external} decisions on the external command");
    assert!(seen["cmd_vel_sent"].as_u64().unwrap() > 50, "{seen:#}");
    println!(
        "ros2 /cmd_vel: Create 2 at (259, 141) mm/s for {:.2} s, zero {:.0} ms after the node's last \
         command; {external} decisions marked external",
        (last - first) as f64 / 1e9,
        stop as f64 / 1e6
    );

    // The e-stop from ROS 2 wins over commands that keep coming; the mode switch from ROS 2
    // reaches inference (and the e-stop, held, keeps the robot still in the new mode too).
    let started = Instant::now();
    let args = ["--seconds", "6", "--cmd-vel", "0.2", "0.5", "--estop-at", "3"];
    let mut node =
        client("listen.py", d, &[&args[..], &["--mode", "sensor", "--mode-at", "4"]].concat());
    let mut driven = Vec::new();
    let mut modes = Vec::new();
    while running(&mut node, started, Duration::from_secs(60)) {
        while let Ok((at, line)) = robot.lines.try_recv() {
            if let Some(w) = crate::robot::drive_direct(&line) {
                driven.push((ns(at), w));
            }
        }
        while let Some((_, dcs)) = decisions.receive().unwrap() {
            if modes.last() != Some(&dcs.mode) {
                modes.push(dcs.mode);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(modes.last(), Some(&ControlMode::Sensor.raw()), "modes seen: {modes:?}");
    let seen = finish(node, "rclpy node (e-stop)");
    let estop = seen["estop_ns"].as_u64().expect("the node sent the e-stop");
    let last_moving = driven.iter().rev().find(|(_, w)| *w != (0, 0)).map(|(t, _)| *t);
    let last_moving = last_moving.expect("driven before the e-stop");
    // Commands kept coming until the end; the robot stopped within the e-stop's way through DDS,
    // the bridge and inference (a frame or two).
    assert!(
        last_moving < estop + 300_000_000,
        "driven {} ms after the e-stop",
        (last_moving - estop) / 1_000_000
    );
    assert!(driven.last().is_some_and(|(_, w)| *w == (0, 0)), "{driven:?}");
    drop(decisions);
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
}

/// A dataset recorded by the simulator, exported with `ms3l export rosbag2`, read back by rosbags:
/// every frame's image, depth, label, sonars and record, the image bytes and labels those of the
/// dataset.
#[test]
fn an_exported_rosbag2_reads_with_rosbags_with_images_and_labels_intact() {
    let dir = crate::common::scratch("ros2", "bag");
    let dataset = dir.join("demo");
    let ms3l = env!("CARGO_BIN_EXE_ms3l");
    let out = Command::new(ms3l)
        .args(["sim", "episode", "--mode", "teleop", "--scene", "hallway", "--seconds", "3"])
        .args(["--width", "160", "--height", "90", "--depth-mode", "model"])
        .arg("--record")
        .arg(&dataset)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bag = dir.join("bag");
    let out = Command::new(ms3l)
        .args(["export", "rosbag2"])
        .arg(&dataset)
        .arg(&bag)
        .arg("--json")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    // What the dataset holds, read by ms3l's own reader.
    let files = ms3l_formats::dataset::episode_files(&dataset).unwrap();
    let bytes = std::fs::read(dataset.join(&files[0])).unwrap();
    let (mut first_image, mut first_label, mut frames) = (None, None, 0u64);
    for m in ms3l_formats::dataset::EpisodeMessages::new(&bytes) {
        let m = m.unwrap();
        match &*m.topic {
            ms3l_formats::dataset::IMAGE_TOPIC => {
                frames += 1;
                if first_image.is_none() {
                    let raw = ms3l_formats::protobuf::decode_raw_image(&m.data).unwrap();
                    first_image =
                        Some((raw.width, raw.height, ms3l_formats::digest::sha256_hex(raw.data)));
                }
            }
            ms3l_formats::dataset::SAMPLE_TOPIC if first_label.is_none() => {
                let r: ms3l_formats::sample::SampleRecord =
                    serde_json::from_slice(&m.data).unwrap();
                first_label = Some(r.label);
            }
            _ => {}
        }
    }
    assert!(frames > 60, "{frames} frames recorded");
    assert_eq!(summary["topics"]["/camera/image_raw"], frames, "{summary:#}");
    let read = Command::new(python()).arg(script("read_bag.py")).arg(&bag).output().unwrap();
    assert!(read.status.success(), "{}", String::from_utf8_lossy(&read.stderr));
    let r: Value = serde_json::from_slice(&read.stdout).unwrap();
    for (topic, ty) in [
        ("/camera/image_raw", "sensor_msgs/msg/Image"),
        ("/camera/depth", "sensor_msgs/msg/Image"),
        ("/ms3l/label", "geometry_msgs/msg/TwistStamped"),
        ("/cmd_vel_executed", "geometry_msgs/msg/TwistStamped"),
        ("/sonar/left", "sensor_msgs/msg/Range"),
        ("/ms3l/sample", "std_msgs/msg/String"),
    ] {
        assert_eq!(r["topics"][topic]["type"], ty, "{r:#}");
        assert_eq!(r["topics"][topic]["count"], frames, "{topic}: {r:#}");
    }
    assert_eq!(r["topics"]["/tf_static"]["count"], 1);
    let (w, h, sha) = first_image.unwrap();
    let img = &r["first"]["/camera/image_raw"];
    assert_eq!((img["width"].as_u64(), img["height"].as_u64()), (Some(w as u64), Some(h as u64)));
    assert_eq!(
        (img["encoding"].as_str(), img["sha256"].as_str()),
        (Some("rgb8"), Some(sha.as_str()))
    );
    assert_eq!(r["first"]["/camera/depth"]["encoding"], "16UC1");
    let label = first_label.unwrap();
    let v = r["first"]["/ms3l/label"]["v"].as_f64().unwrap();
    let w = r["first"]["/ms3l/label"]["w"].as_f64().unwrap();
    assert!(
        (v - label[0] as f64 * 0.5).abs() < 1e-6 && (w - label[1] as f64 * 4.25).abs() < 1e-5,
        "{r:#} vs {label:?}"
    );
    assert_eq!(r["first"]["/ms3l/sample"]["data"]["label_source"], "human");
    let _ = std::fs::remove_dir_all(dir);
}

/// A full log (`ms3l-recorder --full`) of the simulator set, exported with `ms3l export rosbag2
/// --sim-time`, read back by rosbags: the bridge's topics with their types, the images at the
/// simulator's size, odometry paired with `/tf`, `/clock` from the frames' simulated time.
#[test]
fn an_exported_full_log_reads_with_rosbags_as_the_bridges_topics() {
    let processes = format!(
        r#"{SIM_SET}
[[process]]
name = "recorder"
command = "ms3l-recorder"
args = ["--preset", "quick", "--full", "full"]
after = ["inference"]
ready = {{ topic = "recorder/status" }}
"#
    );
    let mut set = Set::launch("ros2-full", &processes);
    let ipc = set.ipc("test-ros2");
    set.wait_for::<RecorderStatus>(&ipc);
    std::thread::sleep(Duration::from_secs(3));
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
    let bag = set.dir.join("bag");
    let out = Command::new(env!("CARGO_BIN_EXE_ms3l"))
        .args(["export", "rosbag2"])
        .arg(set.run_dir().join("full"))
        .arg(&bag)
        .args(["--sim-time", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let read = Command::new(python()).arg(script("read_bag.py")).arg(&bag).output().unwrap();
    assert!(read.status.success(), "{}", String::from_utf8_lossy(&read.stderr));
    let r: Value = serde_json::from_slice(&read.stdout).unwrap();
    for (topic, ty) in [
        ("/camera/image_raw", "sensor_msgs/msg/Image"),
        ("/camera/camera_info", "sensor_msgs/msg/CameraInfo"),
        ("/camera/depth/image_raw", "sensor_msgs/msg/Image"),
        ("/sonar/left", "sensor_msgs/msg/Range"),
        ("/odom", "nav_msgs/msg/Odometry"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ("/cmd_vel_executed", "geometry_msgs/msg/Twist"),
        ("/clock", "rosgraph_msgs/msg/Clock"),
    ] {
        assert_eq!(r["topics"][topic]["type"], ty, "{topic}: {r:#}");
        assert_eq!(r["topics"][topic]["count"], summary["topics"][topic], "{topic}: {r:#}");
    }
    let images = summary["topics"]["/camera/image_raw"].as_u64().unwrap();
    assert!(images > 60, "{images} images in 3 s and more at 30 fps: {summary:#}");
    assert_eq!(summary["topics"]["/odom"], summary["topics"]["/tf"]);
    assert_eq!(summary["topics"]["/clock"], images, "a /clock per simulated frame");
    let img = &r["first"]["/camera/image_raw"];
    assert_eq!((img["width"].as_u64(), img["height"].as_u64()), (Some(160), Some(90)));
    // Stamps in simulated time: the log time is the message's own stamp.
    assert_eq!(img["stamp_ns"], img["log_time_ns"], "{img:#}");
    assert_eq!(r["first"]["/camera/depth/image_raw"]["encoding"], "32FC1");
    let children = &r["first"]["/tf_static"]["children"];
    assert_eq!(children.as_array().map(Vec::len), Some(4), "{r:#}");
}

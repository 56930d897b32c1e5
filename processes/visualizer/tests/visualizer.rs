//! The real `ms3l-visualizer` binary between real iceoryx2 publishers (this test) and a real
//! WebSocket client speaking the Foxglove protocol (this test again).

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use foxglove::Decode;
use foxglove::schemas::{FrameTransform, RawImage, SceneUpdate};
use ms3l_ipc::topics;
use ms3l_ipc::{Ipc, ScopedDomain};
use ms3l_schemas::*;
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;

const WAIT: Duration = Duration::from_secs(30);
const WIDTH: u32 = 64;
const HEIGHT: u32 = 48;

/// The visualizer process: killed on drop, so a failed assertion leaves nothing running.
struct Visualizer {
    child: Child,
    port: u16,
}

impl Visualizer {
    /// Starts the binary and waits for its `listening on` line.
    fn start(domain: &ScopedDomain, port: u16, args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ms3l-visualizer"))
            .args(["--port", &port.to_string()])
            .args(args)
            .env(ms3l_ipc::config::PREFIX_ENV, domain.config().prefix())
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let mut vis = Self { child, port: 0 };
        let line = rx.recv_timeout(WAIT).expect("a `listening on` line on stdout");
        let port = line
            .strip_prefix("listening on 127.0.0.1:")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"));
        vis.port = port.parse().unwrap();
        assert_ne!(vis.port, 0);
        vis
    }

    /// Waits for the process to exit (polling: a test, not the process under test).
    fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(start.elapsed() < limit, "visualizer still running after {limit:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Visualizer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A Foxglove WebSocket client on `port` (subprotocol `foxglove.sdk.v1`, the one the SDK's server
/// speaks; the old `foxglove.websocket.v1` is refused).
fn connect(port: u16) -> tungstenite::WebSocket<TcpStream> {
    let mut request = format!("ws://127.0.0.1:{port}").into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    let (ws, response) = tungstenite::client(request, stream).unwrap();
    assert_eq!(response.headers()["sec-websocket-protocol"], "foxglove.sdk.v1");
    // Short reads: the test publishes between them.
    ws.get_ref().set_read_timeout(Some(Duration::from_millis(20))).unwrap();
    ws
}

fn read(ws: &mut tungstenite::WebSocket<TcpStream>) -> Option<Message> {
    match ws.read() {
        Ok(m) => Some(m),
        Err(tungstenite::Error::Io(e))
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ) =>
        {
            None
        }
        Err(e) => panic!("websocket: {e}"),
    }
}

/// A recognisable frame: pixel (x, y) is (x, y, seq).
fn publish_frame(left: &ms3l_ipc::ImagePublisher, seq: u8) {
    let header = Header { stamp_ns: ms3l_ipc::monotonic_ns(), ..Header::default() };
    let mut loan = left.loan(header, WIDTH, HEIGHT, ImageEncoding::Rgb8).unwrap();
    for (i, px) in loan.pixels_mut().chunks_exact_mut(3).enumerate() {
        px.copy_from_slice(&[(i as u32 % WIDTH) as u8, (i as u32 / WIDTH) as u8, seq]);
    }
    loan.send().unwrap();
}

fn decision() -> PolicyDecision {
    PolicyDecision {
        nav_v: 0.5,
        nav_omega: 0.2,
        sensor_omega: -0.4,
        executed_v: 0.5,
        executed_omega: 0.2,
        p_record: 0.25,
        mode: ControlMode::Autonomous.raw(),
        executed_source: CommandSource::Nav.raw(),
        flags: PolicyDecision::HAS_NAV,
        ..PolicyDecision::default()
    }
}

/// The Foxglove topics the end-to-end test subscribes to; subscription id = index + 1.
const WATCHED: [&str; 5] = ["/camera/left", "/policy/decision", "/camera/depth", "/scene", "/tf"];

/// A depth map: column x is 0.5 + 0.1·x m, the first row is invalid.
fn publish_depth(depth: &ms3l_ipc::ImagePublisher) {
    let header = Header { stamp_ns: ms3l_ipc::monotonic_ns(), ..Header::default() };
    let mut loan = depth.loan(header, WIDTH, HEIGHT, ImageEncoding::Depth32F).unwrap();
    for (i, d) in loan.depth_mut().iter_mut().enumerate() {
        let (x, y) = (i as u32 % WIDTH, i as u32 / WIDTH);
        *d = if y == 0 { f32::NAN } else { 0.5 + 0.1 * x as f32 };
    }
    loan.send().unwrap();
}

#[test]
fn topics_reach_a_foxglove_client() {
    let domain = ScopedDomain::new("ms3l_test_vis_e2e").unwrap();
    let mut vis = Visualizer::start(&domain, 0, &["--scene", "hallway"]);
    let ipc = Ipc::with_config("test-producer", domain.config().clone()).unwrap();
    let left = ipc.image_publisher(topics::CAMERA_LEFT, (WIDTH * HEIGHT * 3) as usize).unwrap();
    let depth = ipc.image_publisher(topics::CAMERA_DEPTH, (WIDTH * HEIGHT * 4) as usize).unwrap();
    let decisions = ipc.publisher::<PolicyDecision>().unwrap();
    let truth = ipc.publisher::<SimTruth>().unwrap();
    let mut ws = connect(vis.port);

    let deadline = Instant::now() + WAIT;
    let mut subscribed = [false; WATCHED.len()];
    let mut first: [Option<Vec<u8>>; WATCHED.len()] = Default::default();
    let mut seq = 0u8;
    while first.iter().any(Option::is_none) {
        assert!(
            Instant::now() < deadline,
            "within {WAIT:?}: subscribed {subscribed:?}, received {:?}",
            first.iter().map(Option::is_some).collect::<Vec<_>>()
        );
        // Late subscribers (the visualizer's, then the client's) only see what comes after them,
        // so keep producing.
        seq = seq.wrapping_add(1);
        publish_frame(&left, seq);
        publish_depth(&depth);
        let mut h = Header { stamp_ns: ms3l_ipc::monotonic_ns(), ..Header::default() };
        h.derive_from_frame(&Header { stamp_ns: h.stamp_ns - 2_000_000, seq: 1, ..h });
        decisions.publish(h, &decision()).unwrap();
        let pose = SimTruth { x_m: 3.0, y_m: 1.0, theta_rad: 0.5, ..SimTruth::default() };
        truth.publish_now(&pose).unwrap();
        while let Some(msg) = read(&mut ws) {
            match msg {
                Message::Text(text) => {
                    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                    if v["op"] != "advertise" {
                        continue;
                    }
                    for c in v["channels"].as_array().unwrap() {
                        let Some(i) = WATCHED.iter().position(|t| c["topic"] == *t) else {
                            continue;
                        };
                        let subscribe = serde_json::json!({
                            "op": "subscribe",
                            "subscriptions": [{"id": i + 1, "channelId": c["id"]}],
                        });
                        ws.send(Message::text(subscribe.to_string())).unwrap();
                        subscribed[i] = true;
                    }
                }
                Message::Binary(data) => {
                    // Server binary opcode 0x01: message data (u32 subscription, u64 log time).
                    if data.first() != Some(&0x01) {
                        continue;
                    }
                    let subscription = u32::from_le_bytes(data[1..5].try_into().unwrap());
                    let slot = &mut first[subscription as usize - 1];
                    if slot.is_none() {
                        *slot = Some(data[13..].to_vec());
                    }
                }
                _ => {}
            }
        }
    }
    let [image, decision, depth_image, scene, tf] = first.map(Option::unwrap);

    let image = RawImage::decode(&image[..]).unwrap();
    assert_eq!((image.width, image.height), (WIDTH, HEIGHT));
    assert_eq!((image.encoding.as_str(), image.step), ("rgb8", WIDTH * 3));
    assert_eq!(image.data.len(), (WIDTH * HEIGHT * 3) as usize);
    // Pixel (5, 7) of whichever frame it was.
    let at = ((7 * WIDTH + 5) * 3) as usize;
    assert_eq!(&image.data[at..at + 2], &[5, 7]);

    let d: serde_json::Value = serde_json::from_slice(&decision).unwrap();
    assert_eq!(d["mode"], "autonomous");
    assert_eq!(d["executed_source"], "Nav");
    assert!((d["executed"]["omega_radps"].as_f64().unwrap() - 0.85).abs() < 1e-5, "{d}");
    assert!((d["nav"]["v_mps"].as_f64().unwrap() - 0.25).abs() < 1e-6, "{d}");
    assert!(d["human"].is_null());
    assert!((d["frame_to_decision_ms"].as_f64().unwrap() - 2.0).abs() < 1e-9, "{d}");

    let depth_image = RawImage::decode(&depth_image[..]).unwrap();
    assert_eq!((depth_image.width, depth_image.height), (WIDTH, HEIGHT));
    assert_eq!(depth_image.encoding, "rgb8");
    let colours = ms3l_visualizer::DepthColourMap::default();
    let px = |x: u32, y: u32| {
        let at = ((y * WIDTH + x) * 3) as usize;
        [depth_image.data[at], depth_image.data[at + 1], depth_image.data[at + 2]]
    };
    assert_eq!(px(3, 0), [0, 0, 0], "invalid is black");
    assert_eq!(px(3, 5), colours.colour(0.8));

    // The map was published before this client existed: it came latched, on subscribing.
    let scene = SceneUpdate::decode(&scene[..]).unwrap();
    let walls = scene.entities.iter().find(|e| e.id == "walls").expect("walls");
    assert!(walls.cubes.len() > 4, "{}", walls.cubes.len());
    assert!(scene.entities.iter().any(|e| e.id == "robot"));

    let tf = FrameTransform::decode(&tf[..]).unwrap();
    assert_eq!((tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()), ("world", "base_link"));
    assert_eq!(tf.translation.unwrap().x, 3.0);

    // The client leaves (a proper close handshake); the visualizer carries on and stops cleanly
    // on SIGTERM.
    ws.close(None).unwrap();
    let closing = Instant::now();
    while closing.elapsed() < WAIT {
        match ws.read() {
            Ok(_) => {}
            Err(tungstenite::Error::Io(e)) if e.kind() != std::io::ErrorKind::UnexpectedEof => {}
            Err(_) => break,
        }
    }
    publish_frame(&left, 0);
    assert_eq!(kill(Pid::from_raw(vis.child.id() as i32), Signal::SIGTERM), Ok(()));
    let status = vis.wait(Duration::from_secs(10));
    assert!(status.success(), "exit after SIGTERM: {status}");
}

#[test]
fn a_busy_port_is_one_clear_error() {
    let domain = ScopedDomain::new("ms3l_test_vis_busy").unwrap();
    let first = Visualizer::start(&domain, 0, &[]);
    let second = Command::new(env!("CARGO_BIN_EXE_ms3l-visualizer"))
        .args(["--port", &first.port.to_string()])
        .env(ms3l_ipc::config::PREFIX_ENV, domain.config().prefix())
        .env("RUST_LOG", "warn")
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    assert!(!second.status.success());
    let stderr = String::from_utf8_lossy(&second.stderr);
    let address = format!("127.0.0.1:{}", first.port);
    assert!(stderr.contains(&address), "names the address: {stderr}");
    assert!(stderr.contains("Address already in use"), "says why: {stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
    assert!(second.stdout.is_empty(), "no `listening on` line");
}

/// The shipped layout only names topics the visualizer publishes and fields its messages have.
#[test]
fn the_layout_matches_what_is_published() {
    use ms3l_visualizer::json::{DecisionJson, schema_of};
    use ms3l_visualizer::outputs::topic;

    let text = include_str!("../../../launch/foxglove-layout.json");
    let layout: serde_json::Value = serde_json::from_str(text).unwrap();
    let config = layout["configById"].as_object().unwrap();
    fn leaves(node: &serde_json::Value, out: &mut Vec<String>) {
        match node {
            serde_json::Value::String(id) => out.push(id.clone()),
            _ => {
                leaves(&node["first"], out);
                leaves(&node["second"], out);
            }
        }
    }
    let mut panels = Vec::new();
    leaves(&layout["layout"], &mut panels);
    panels.sort();
    let mut configured: Vec<String> = config.keys().cloned().collect();
    configured.sort();
    assert_eq!(panels, configured, "every panel placed and configured");

    let published = [
        topic::CAMERA_LEFT,
        topic::CAMERA_DEPTH,
        topic::SCENE,
        topic::DECISION,
        topic::TF,
        topic::SIM_TRUTH,
    ];
    assert_eq!(config["Image!left"]["imageMode"]["imageTopic"], topic::CAMERA_LEFT);
    assert_eq!(config["Image!depth"]["imageMode"]["imageTopic"], topic::CAMERA_DEPTH);
    assert_eq!(config["RawMessages!decision"]["topicPath"], topic::DECISION);
    assert_eq!(config["3D!world"]["followTf"], "base_link");
    for t in config["3D!world"]["topics"].as_object().unwrap().keys() {
        assert!(published.contains(&t.as_str()), "3D topic {t}");
    }
    let schema = schema_of::<DecisionJson>().unwrap();
    let paths = config["Plot!omega"]["paths"].as_array().unwrap();
    for field in ["executed", "nav", "sensor"] {
        let want = format!("{}.{field}.omega_radps", topic::DECISION);
        assert!(paths.iter().any(|p| p["value"] == want.as_str()), "plots {want}");
    }
    for p in paths {
        let value = p["value"].as_str().unwrap();
        let fields = value.strip_prefix(&format!("{}.", topic::DECISION)).unwrap();
        let mut node = &schema;
        for f in fields.split('.') {
            node = &node["properties"][f];
            assert!(node.is_object(), "{value}: no field {f}");
        }
        assert_eq!(node["type"], "number", "{value}");
    }
}

//! The load beside the measured chain in the `trainer`, `visualizer` and `ros2` variants: a
//! driver that keeps the trainer training, a Foxglove client that reads everything the visualizer
//! sends, and a real rclpy node subscribed to every topic the ROS 2 bridge publishes.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig};

/// Keeps the trainer busy: asks for iteration 0's training at once and again whenever it has
/// announced (or failed) a model, until `stop`.
pub(super) fn keep_training(
    prefix: String,
    run_dir: PathBuf,
    stop: Arc<AtomicBool>,
) -> Result<u32> {
    use ms3l_schemas::{FixedPath, ModelAnnounce, RunCommand, RunControl, TrainerStatus};
    let ipc = Ipc::with_config("bench-latency-trainer", IpcConfig::with_prefix(&prefix)?)?;
    let control = ipc.publisher::<RunControl>()?;
    let models = ipc.subscriber::<ModelAnnounce>(Delivery::Buffered(4))?;
    let status = ipc.subscriber::<TrainerStatus>(Delivery::LatestWins)?;
    let root = run_dir.to_str().context("run folder is not UTF-8")?;
    let closed = RunControl {
        command: RunCommand::DatasetClosed.raw(),
        dataset: FixedPath::new(root)?,
        ..Default::default()
    };
    // Asked once the trainer is up (its first status), so the request is not published to no one.
    while status.wait(Duration::from_millis(100))?.is_none() {
        if stop.load(Ordering::Relaxed) {
            return Ok(0);
        }
    }
    control.publish_now(&closed)?;
    let mut requests = 1;
    while !stop.load(Ordering::Relaxed) {
        if models.wait(Duration::from_millis(100))?.is_some()
            || status
                .receive()?
                .is_some_and(|(_, s)| s.phase == ms3l_schemas::TrainerPhase::Failed.raw())
        {
            control.publish_now(&closed)?;
            requests += 1;
        }
    }
    Ok(requests)
}

/// A free TCP port on the loopback (the OS picks it; it is released for the visualizer to take).
pub(super) fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("find a free port")?;
    Ok(l.local_addr()?.port())
}

/// The Foxglove client of the visualizer variant: connects (retrying while the visualizer
/// starts), subscribes to every advertised channel and reads everything until `stop`. Returns the
/// messages and bytes received.
pub(super) fn watch_visualizer(port: u16, stop: Arc<AtomicBool>) -> Result<(u64, u64)> {
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;
    let deadline = Instant::now() + Duration::from_secs(30);
    let stream = loop {
        match std::net::TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline && !stop.load(Ordering::Relaxed) => {
                std::thread::sleep(Duration::from_millis(100))
            }
            Err(e) => return Err(e).context("connect to the visualizer"),
        }
    };
    let mut request = format!("ws://127.0.0.1:{port}").into_client_request()?;
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let (mut ws, _) = tungstenite::client(request, stream)
        .map_err(|e| anyhow::anyhow!("WebSocket handshake with the visualizer: {e}"))?;
    ws.get_ref().set_read_timeout(Some(Duration::from_millis(50)))?;
    let (mut messages, mut bytes, mut next_id) = (0u64, 0u64, 1u64);
    while !stop.load(Ordering::Relaxed) {
        match ws.read() {
            Ok(Message::Text(text)) => {
                let v: serde_json::Value = serde_json::from_str(&text)?;
                if v["op"] == "advertise" {
                    let subs: Vec<_> = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|c| {
                            next_id += 1;
                            serde_json::json!({"id": next_id, "channelId": c["id"]})
                        })
                        .collect();
                    let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    ws.send(Message::text(sub.to_string()))?;
                }
            }
            Ok(Message::Binary(data)) => {
                messages += 1;
                bytes += data.len() as u64;
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e).context("read from the visualizer"),
        }
    }
    // A proper close, so the server does not log a reset.
    let _ = ws.close(None);
    let _ = ws.flush();
    Ok((messages, bytes))
}

/// The DDS domain of the `ros2` variant: one of this run's own, so a ROS 2 system on the machine
/// neither sees nor disturbs it.
pub(super) fn ros2_domain() -> u16 {
    200 + (std::process::id() % 30) as u16
}

/// The rclpy node of the `ros2` variant (`tests/ros2/listen.py` in `.venv-ros2`, from
/// `make ros2-venv`), subscribed to every bridged topic until stopped.
pub(super) struct Ros2Client {
    child: std::process::Child,
    started: Instant,
}

impl Ros2Client {
    /// Starts it; `ms3l` is the `ms3l` executable in `target/release` of the checkout.
    pub(super) fn start(ms3l: &std::path::Path) -> Result<Self> {
        let root = checkout(ms3l);
        let python = root.join(".venv-ros2/bin/python");
        let script = root.join("tests/ros2/listen.py");
        anyhow::ensure!(
            python.is_file() && script.is_file(),
            "the ros2 variant needs {} and {} (`make ros2-venv` in the checkout)",
            python.display(),
            script.display()
        );
        let child = std::process::Command::new(python)
            .arg(script)
            .args(["--seconds", "3600"])
            .env("ROS_DOMAIN_ID", ros2_domain().to_string())
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .context("start the rclpy node")?;
        Ok(Self { child, started: Instant::now() })
    }

    /// Stops the node (SIGINT: it prints what it received) and measures the bridge's CPU from
    /// `/proc` (its pid from the launch log): one line for the report.
    pub(super) fn finish(self, launch_log: &std::path::Path) -> Result<String> {
        let cpu = process_cpu(launch_log, "ros2");
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.child.id() as i32),
            nix::sys::signal::Signal::SIGINT,
        );
        let out = self.child.wait_with_output().context("wait for the rclpy node")?;
        let text = String::from_utf8_lossy(&out.stdout);
        let seen: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or(""))
            .with_context(|| format!("the rclpy node printed no report: {text}"))?;
        let rate = |t: &str| seen["topics"][t]["hz"].as_f64().unwrap_or(0.0);
        let count = |t: &str| seen["topics"][t]["count"].as_u64().unwrap_or(0);
        anyhow::ensure!(count("/odom") > 0, "the rclpy node received no odometry: {seen}");
        Ok(format!(
            "the bridge used {} over its {:.0} s; the rclpy node received images at {:.1} Hz \
             ({} in all), depth at {:.1} Hz, odometry at {:.1} Hz, sonar at {:.1} Hz, diagnostics \
             at {:.1} Hz",
            cpu.map_or("an unknown share of a core".into(), |c| format!(
                "{:.1} % of one core",
                c * 100.0
            )),
            self.started.elapsed().as_secs_f64(),
            rate("/camera/image_raw"),
            count("/camera/image_raw"),
            rate("/camera/depth/image_raw"),
            rate("/odom"),
            rate("/sonar/left"),
            rate("/diagnostics"),
        ))
    }
}

/// A process of the set's CPU time over its lifetime, as a share of one core (`/proc/PID/stat`;
/// its pid from the launch log).
fn process_cpu(launch_log: &std::path::Path, name: &str) -> Option<f64> {
    let log = std::fs::read_to_string(launch_log).ok()?;
    let started = format!("process={name} ");
    let pid: u32 = log
        .lines()
        .filter(|l| l.contains("started") && l.contains(&started))
        .filter_map(|l| l.split(" pid=").nth(1)?.split_whitespace().next()?.parse().ok())
        .next_back()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command's closing parenthesis: utime 14, stime 15, starttime 22 (1-based).
    let rest: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = |i: usize| rest.get(i - 3)?.parse::<f64>().ok();
    let (utime, stime, start) = (ticks(14)?, ticks(15)?, ticks(22)?);
    // Linux reports these in USER_HZ, 100 a second on every architecture.
    let hz = 100.0;
    let uptime: f64 =
        std::fs::read_to_string("/proc/uptime").ok()?.split_whitespace().next()?.parse().ok()?;
    let alive = uptime - start / hz;
    (alive > 0.0).then(|| (utime + stime) / hz / alive)
}

/// The checkout `ms3l` (its `target/release/ms3l`) was built in: where the tests' venvs and
/// scripts are.
fn checkout(ms3l: &std::path::Path) -> PathBuf {
    ms3l.ancestors().nth(3).map(PathBuf::from).unwrap_or_default()
}

/// The S3 server of the `uplink` variant: `moto` in server mode from `.venv-fleet` (`make
/// fleet-venv`), set up by `tests/fleet/moto_setup.py` with a robot `bench` whose credentials go
/// into `<dir>/store.toml`. It runs on the same machine, so its CPU is part of the load (on a robot
/// the store is elsewhere: this is the harsher case).
pub(super) struct S3Server {
    child: std::process::Child,
    started: Instant,
}

impl S3Server {
    /// Starts it and writes `<dir>/store.toml`.
    pub(super) fn start(ms3l: &std::path::Path, dir: &std::path::Path) -> Result<Self> {
        let root = checkout(ms3l);
        let python = root.join(".venv-fleet/bin/python");
        let setup = root.join("tests/fleet/moto_setup.py");
        anyhow::ensure!(
            python.is_file() && setup.is_file(),
            "the uplink variant needs {} and {} (`make fleet-venv` in the checkout)",
            python.display(),
            setup.display()
        );
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        // The set-up's calls (bucket; user, policy, key for the robot and for the trainer) go
        // unauthenticated, every later one is checked.
        let child = std::process::Command::new(&python)
            .args(["-m", "moto.server", "-H", "127.0.0.1", "-p", &port.to_string()])
            .env("INITIAL_NO_AUTH_ACTION_COUNT", "7")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .context("start moto")?;
        let server = Self { child, started: Instant::now() };
        let deadline = Instant::now() + Duration::from_secs(30);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            anyhow::ensure!(Instant::now() < deadline, "moto did not listen on {port}");
            std::thread::sleep(Duration::from_millis(100));
        }
        let endpoint = format!("http://127.0.0.1:{port}");
        let out = std::process::Command::new(&python)
            .arg(&setup)
            .args([endpoint.as_str(), "fleet", "bench"])
            .output()
            .context("set moto up")?;
        anyhow::ensure!(
            out.status.success(),
            "moto_setup.py: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let keys: serde_json::Value = serde_json::from_slice(&out.stdout)?;
        let key = |f: &str| keys["bench"][f].as_str().unwrap_or_default().to_string();
        std::fs::write(
            dir.join("store.toml"),
            format!(
                "[store]\nendpoint = \"{endpoint}\"\nbucket = \"fleet\"\naccess_key = \"{}\"\nsecret_key = \"{}\"\n",
                key("access_key"),
                key("secret_key")
            ),
        )?;
        Ok(server)
    }

    /// Stops the server; one line for the report: the uplink's CPU and what it put up.
    pub(super) fn finish(
        mut self,
        launch_log: &std::path::Path,
        run_dir: &std::path::Path,
    ) -> Result<String> {
        let cpu = process_cpu(launch_log, "uplink");
        let journal =
            std::fs::read_to_string(run_dir.join("uplink/uplink.jsonl")).unwrap_or_default();
        let bytes: u64 = journal
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["bytes"].as_u64())
            .sum();
        let _ = self.child.kill();
        let _ = self.child.wait();
        let seconds = self.started.elapsed().as_secs_f64();
        anyhow::ensure!(bytes > 0, "the uplink put nothing up; see {}", launch_log.display());
        Ok(format!(
            "the uplink used {} and put {} episodes, {:.1} MB, up over {seconds:.0} s ({:.1} MB/s; the S3 server on this machine)",
            cpu.map_or("an unknown share of a core".into(), |c| format!(
                "{:.1} % of one core",
                c * 100.0
            )),
            journal.lines().count(),
            bytes as f64 / 1e6,
            bytes as f64 / 1e6 / seconds,
        ))
    }
}

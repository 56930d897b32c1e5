//! `ms3l-ros2`: the robot on ROS 2, over DDS in pure Rust (no ROS install to build or run it).
//!
//! Out (under `--namespace`): `camera/image_raw` and `camera/camera_info` (the left image, rate
//! limited and optionally scaled), `camera/depth/image_raw` (`32FC1`, metres) and its
//! `camera_info`, `sonar/left` and `sonar/right` (`sensor_msgs/Range`), `odom`
//! (`nav_msgs/Odometry`), `/tf` (`odom → base_link`) and `/tf_static` (camera and sonars),
//! `cmd_vel_executed` (`geometry_msgs/Twist`, what the base was told), `/diagnostics` (mode,
//! model version, drops), and `/clock` with `--use-sim-time`. Sensor topics are best-effort
//! (keep last 5), the rest reliable; `/tf_static` is transient-local.
//!
//! In, only with `--cmd-vel`: `cmd_vel` (`geometry_msgs/Twist`, subscribed best-effort so
//! either kind of publisher connects) through the gamepad's safety (`ms3l_ros::gate`) onto
//! `teleop/external`, which inference drives by when the gamepad's dead-man is not held;
//! `ms3l/estop` (`std_msgs/Bool`) stops the robot while true; `ms3l/mode` (`std_msgs/String`,
//! `teleop`, `self_supervised`, …) switches the control mode on `run/control`.
//!
//! A plain iceoryx2 subscriber at normal priority: it takes the newest sample of each topic,
//! converts it (one copy) and lets it go before publishing; nothing on the control path waits
//! for it. Images are converted at the rate limit only; DDS sends nothing on a topic no reader
//! has matched.

use std::net::{IpAddr, Ipv4Addr};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow};
use clap::Parser;
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{ImageSubscriber, Ipc, Publisher as IpcPublisher, Subscriber, shutdown};
use ms3l_ros::gate::CmdVelGate;
use ms3l_ros::msg::{self as ros, RosMessage};
use ms3l_ros::time::TimeRule;
use ms3l_ros::{convert, frames};
use ms3l_runtime::rate::RateLimiter;
use ms3l_schemas::*;
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::dds::{Context, Node, Publisher, Subscription};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, QosProfile};
use serde::Serialize;
use serde::de::DeserializeOwned;

#[derive(Parser)]
#[command(name = "ms3l-ros2", version, about = "ms3l's topics on ROS 2 (DDS), and /cmd_vel in")]
struct Args {
    /// DDS domain (default: ROS_DOMAIN_ID, else 0).
    #[arg(long)]
    domain: Option<u16>,
    /// Namespace of the node and its topics (`/` or `/robot1`); `/tf`, `/tf_static`,
    /// `/diagnostics` and `/clock` stay global, as ROS tools expect.
    #[arg(long, default_value = "/")]
    namespace: String,
    /// Node name in the ROS 2 graph.
    #[arg(long, default_value = "ms3l")]
    node: String,
    /// Discovery and data on 127.0.0.1 only (no multicast needed): ROS 2 nodes on this machine.
    #[arg(long)]
    localhost_only: bool,
    /// Most images per second on each image topic (0 = every frame).
    #[arg(long, default_value_t = 10.0)]
    image_hz: f64,
    /// Publish every N-th pixel of every N-th row (1 = full size).
    #[arg(long, default_value_t = 1)]
    image_scale: u32,
    /// Take `cmd_vel`, `ms3l/estop` and `ms3l/mode` from ROS 2 (off: the bridge only listens to ms3l).
    #[arg(long)]
    cmd_vel: bool,
    /// Stamps in simulated time and `/clock` published (for nodes with `use_sim_time`).
    #[arg(long)]
    use_sim_time: bool,
}

fn main() -> ExitCode {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    match bridge(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Sensor data: best-effort, keep last 5, volatile (rclpy's `qos_profile_sensor_data`).
const SENSOR: QosProfile =
    QosProfile::subscription_default().history(History::KeepLast { depth: 5 });
/// State and status: reliable, keep last 10 (KeepLast never blocks the writer).
const RELIABLE: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::Fail)
    .history(History::KeepLast { depth: 10 });
/// `/tf_static`: reliable, transient-local, keep last 1 (tf2's static broadcaster).
const LATCHED: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::Fail)
    .durability(Durability::TransientLocal)
    .history(History::KeepLast { depth: 1 });
/// Inputs: best-effort readers match best-effort and reliable writers alike.
const INPUT: QosProfile =
    QosProfile::subscription_default().history(History::KeepLast { depth: 10 });

/// A ROS 2 publisher with the count of what it sent.
struct Out<M: Serialize> {
    publisher: Publisher<M>,
    sent: u64,
    failed: u64,
}

impl<M: Serialize> Out<M> {
    fn publish(&mut self, m: M) {
        match self.publisher.publish(m) {
            Ok(()) => self.sent += 1,
            Err(e) => {
                self.failed += 1;
                if self.failed.is_power_of_two() {
                    tracing::warn!(
                        failed = self.failed,
                        ty = std::any::type_name::<M>(),
                        "not published: {e}"
                    );
                }
            }
        }
    }
}

/// A full topic name under the namespace (or global with a leading `/`).
fn name(ns: &str, topic: &str) -> Result<Name> {
    let full = if topic.starts_with('/') {
        topic.to_string()
    } else if ns == "/" {
        format!("/{topic}")
    } else {
        format!("{ns}/{topic}")
    };
    Name::parse(&full).map_err(|e| anyhow!("topic name {full}: {e:?}"))
}

fn publisher<M: RosMessage>(
    node: &mut Node,
    ns: &str,
    topic: &str,
    qos: QosProfile,
) -> Result<Out<M>> {
    let t = node
        .create_topic(&name(ns, topic)?, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
        .map_err(|e| anyhow!("topic {topic}: {e:?}"))?;
    let publisher =
        node.create_publisher::<M>(&t, None).map_err(|e| anyhow!("publisher {topic}: {e:?}"))?;
    Ok(Out { publisher, sent: 0, failed: 0 })
}

fn subscription<M: RosMessage + DeserializeOwned + 'static>(
    node: &mut Node,
    ns: &str,
    topic: &str,
    qos: QosProfile,
) -> Result<Subscription<M>> {
    let t = node
        .create_topic(&name(ns, topic)?, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
        .map_err(|e| anyhow!("topic {topic}: {e:?}"))?;
    node.create_subscription::<M>(&t, None).map_err(|e| anyhow!("subscription {topic}: {e:?}"))
}

/// The ROS 2 side.
struct Ros {
    image: Out<ros::Image>,
    image_info: Out<ros::CameraInfo>,
    depth: Out<ros::Image>,
    depth_info: Out<ros::CameraInfo>,
    sonar: [Out<ros::Range>; 2],
    odom: Out<ros::Odometry>,
    tf: Out<ros::TFMessage>,
    tf_static: Out<ros::TFMessage>,
    executed: Out<ros::Twist>,
    diagnostics: Out<ros::DiagnosticArray>,
    clock: Out<ros::Clock>,
    cmd_vel: Option<Subscription<ros::Twist>>,
    estop: Option<Subscription<ros::Bool>>,
    mode: Option<Subscription<ros::RosString>>,
}

/// The ms3l side.
struct Ms3l {
    left: ImageSubscriber,
    depth: ImageSubscriber,
    sonar: Subscriber<UltrasonicRanges>,
    state: Subscriber<BaseState>,
    cmd: Subscriber<BaseCmd>,
    decision: Subscriber<PolicyDecision>,
    external: Option<IpcPublisher<TeleopCmd>>,
    control: Option<IpcPublisher<RunControl>>,
}

fn bridge(args: &Args) -> Result<()> {
    let domain = match args.domain {
        Some(d) => d,
        None => match std::env::var("ROS_DOMAIN_ID") {
            Ok(v) if !v.is_empty() => v.parse().with_context(|| format!("ROS_DOMAIN_ID={v:?}"))?,
            _ => 0,
        },
    };
    let rule = if args.use_sim_time { TimeRule::sim() } else { TimeRule::wall() };
    let mut participant = DomainParticipantBuilder::new(domain);
    if args.localhost_only {
        participant = participant.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
    }
    let participant =
        participant.build().map_err(|e| anyhow!("DDS participant on domain {domain}: {e:?}"))?;
    let context = Context::from_domain_participant(participant)
        .map_err(|e| anyhow!("ROS 2 context: {e:?}"))?;
    let mut node = context
        .new_node(
            NodeName::new(&args.namespace, &args.node)
                .map_err(|e| anyhow!("node name {}/{}: {e:?}", args.namespace, args.node))?,
            NodeOptions::new().enable_rosout(false).start_parameter_services(false),
        )
        .map_err(|e| anyhow!("ROS 2 node: {e:?}"))?;
    let ns = args.namespace.as_str();
    let mut out = Ros {
        image: publisher(&mut node, ns, "camera/image_raw", SENSOR)?,
        image_info: publisher(&mut node, ns, "camera/camera_info", SENSOR)?,
        depth: publisher(&mut node, ns, "camera/depth/image_raw", SENSOR)?,
        depth_info: publisher(&mut node, ns, "camera/depth/camera_info", SENSOR)?,
        sonar: [
            publisher(&mut node, ns, "sonar/left", SENSOR)?,
            publisher(&mut node, ns, "sonar/right", SENSOR)?,
        ],
        odom: publisher(&mut node, ns, "odom", RELIABLE)?,
        tf: publisher(&mut node, ns, "/tf", RELIABLE.history(History::KeepLast { depth: 100 }))?,
        tf_static: publisher(&mut node, ns, "/tf_static", LATCHED)?,
        executed: publisher(&mut node, ns, "cmd_vel_executed", RELIABLE)?,
        diagnostics: publisher(&mut node, ns, "/diagnostics", RELIABLE)?,
        clock: publisher(
            &mut node,
            ns,
            "/clock",
            RELIABLE.history(History::KeepLast { depth: 1 }),
        )?,
        cmd_vel: None,
        estop: None,
        mode: None,
    };
    if args.cmd_vel {
        out.cmd_vel = Some(subscription(&mut node, ns, "cmd_vel", INPUT)?);
        // Reliable: a lost `true` must not be the e-stop that never came.
        out.estop = Some(subscription(&mut node, ns, "ms3l/estop", RELIABLE)?);
        out.mode = Some(subscription(&mut node, ns, "ms3l/mode", RELIABLE)?);
    }
    // No ros2-client `Spinner`: the node is in the graph without one (its discovery info is
    // published as entities are made), and the spinner would add a `/clock` reader of the wrong
    // type (`builtin_interfaces/Time`) to the graph.
    let ipc = Ipc::new("ros2").context("join the iceoryx2 domain")?;
    let ms = Ms3l {
        left: ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::LatestWins)?,
        depth: ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::LatestWins)?,
        sonar: ipc.subscriber(Delivery::LatestWins)?,
        state: ipc.subscriber(Delivery::LatestWins)?,
        cmd: ipc.subscriber(Delivery::LatestWins)?,
        decision: ipc.subscriber(Delivery::LatestWins)?,
        external: if args.cmd_vel {
            Some(ipc.publisher_on::<TeleopCmd>(topics::TELEOP_EXTERNAL)?)
        } else {
            None
        },
        control: if args.cmd_vel { Some(ipc.publisher::<RunControl>()?) } else { None },
    };
    let statics = frames::Mounts::default().statics(rule.at_monotonic(ms3l_ipc::monotonic_ns()));
    out.tf_static.publish(statics);
    tracing::info!(
        domain,
        namespace = ns,
        node = args.node,
        localhost_only = args.localhost_only,
        cmd_vel = args.cmd_vel,
        use_sim_time = args.use_sim_time,
        image_hz = args.image_hz,
        image_scale = args.image_scale,
        prefix = ipc.config().prefix(),
        "ROS 2 bridge up"
    );
    let result = run(args, &rule, &ipc, &ms, &mut out);
    drop(node);
    tracing::info!(
        images = out.image.sent,
        depth = out.depth.sent,
        odom = out.odom.sent,
        failed = out.image.failed + out.depth.failed + out.odom.failed + out.tf.failed,
        "ROS 2 bridge done"
    );
    result
}

/// What the bridge has seen, for `/diagnostics`.
#[derive(Default)]
struct Seen {
    decision: Option<PolicyDecision>,
    state: Option<BaseState>,
    frames: u64,
    published_images: u64,
}

fn run(args: &Args, rule: &TimeRule, ipc: &Ipc, ms: &Ms3l, out: &mut Ros) -> Result<()> {
    let waitset = ipc.waitset()?;
    let attach = |e| ms3l_ipc::IpcError::waitset("attach", e);
    let left_l = waitset.attach_notification(ms.left.listener()).map_err(attach)?;
    let depth_l = waitset.attach_notification(ms.depth.listener()).map_err(attach)?;
    let sonar_l = waitset.attach_notification(ms.sonar.listener()).map_err(attach)?;
    let state_l = waitset.attach_notification(ms.state.listener()).map_err(attach)?;
    let cmd_l = waitset.attach_notification(ms.cmd.listener()).map_err(attach)?;
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(ipc)?;
    let mut image_rate = RateLimiter::new(args.image_hz);
    let mut depth_rate = RateLimiter::new(args.image_hz);
    let mut gate = CmdVelGate::default();
    let mut seen = Seen::default();
    let mut last_diag = Instant::now();
    let mut last_external = Instant::now() - Duration::from_secs(1);
    let scale = args.image_scale.max(1);
    while !shutdown::requested() {
        pulse.beat()?;
        // 20 ms: the external command is republished at 50 Hz and ROS 2 inputs are polled at
        // that rate; samples wake the WaitSet sooner.
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    let now = Instant::now();
                    if id.has_event_from(&left_l) {
                        let _ = ms.left.drain_events();
                        if let Ok(Some(frame)) = ms.left.receive() {
                            seen.frames += 1;
                            let h = frame.header();
                            if let Some(sim) = h.header.sim_time_ns()
                                && args.use_sim_time
                            {
                                out.clock.publish(convert::clock(sim));
                            }
                            if image_rate.admit(now) {
                                // The sample goes back to the publisher when `frame` drops, after the copy.
                                let image = convert::image(rule, h, frame.pixels(), scale);
                                drop(frame);
                                if let Ok(image) = image {
                                    out.image_info.publish(convert::camera_info(&image));
                                    out.image.publish(image);
                                    seen.published_images += 1;
                                }
                            }
                        }
                    }
                    if id.has_event_from(&depth_l) {
                        let _ = ms.depth.drain_events();
                        if let Ok(Some(frame)) = ms.depth.receive()
                            && depth_rate.admit(now)
                        {
                            let image = convert::image(rule, frame.header(), frame.pixels(), scale);
                            drop(frame);
                            if let Ok(image) = image {
                                out.depth_info.publish(convert::camera_info(&image));
                                out.depth.publish(image);
                            }
                        }
                    }
                    if id.has_event_from(&sonar_l) {
                        let _ = ms.sonar.drain_events();
                        if let Ok(Some((h, r))) = ms.sonar.receive() {
                            let [l, r] = convert::ranges(rule, &h, &r);
                            out.sonar[0].publish(l);
                            out.sonar[1].publish(r);
                        }
                    }
                    if id.has_event_from(&state_l) {
                        let _ = ms.state.drain_events();
                        if let Ok(Some((h, s))) = ms.state.receive() {
                            out.odom.publish(convert::odometry(rule, &h, &s));
                            let tf = ros::TFMessage {
                                transforms: vec![frames::odom_to_base(rule.stamp(&h), &s)],
                            };
                            out.tf.publish(tf);
                            seen.state = Some(s);
                        }
                    }
                    if id.has_event_from(&cmd_l) {
                        let _ = ms.cmd.drain_events();
                        if let Ok(Some((_, c))) = ms.cmd.receive() {
                            out.executed.publish(convert::executed(&c));
                        }
                    }
                    ms3l_ipc::CallbackProgression::Continue
                },
                Duration::from_millis(20),
            )
            .map_err(|e| ms3l_ipc::IpcError::waitset("wait", e))?;
        if let Ok(Some((_, d))) = ms.decision.receive() {
            seen.decision = Some(d);
        }
        inputs(out, ms, &mut gate)?;
        if let Some(p) = &ms.external
            && last_external.elapsed() >= Duration::from_millis(20)
        {
            // Stamped when the ROS 2 command arrived, so inference ages the command itself, not
            // its last republication (a stalled bridge cannot stretch the 250 ms).
            let now = ms3l_ipc::monotonic_ns();
            let cmd = gate.command(now);
            let stamp = if cmd.deadman != 0 { gate.last_at().unwrap_or(now) } else { now };
            p.publish(Header { stamp_ns: stamp, ..Default::default() }, &cmd)?;
            last_external = Instant::now();
        }
        if last_diag.elapsed() >= Duration::from_secs(1) {
            last_diag = Instant::now();
            let stamp = rule.at_monotonic(ms3l_ipc::monotonic_ns());
            out.diagnostics.publish(diagnostics(stamp, &seen, ms, out, &gate));
        }
    }
    Ok(())
}

/// Drains the ROS 2 inputs into the gate and `run/control`.
fn inputs(out: &mut Ros, ms: &Ms3l, gate: &mut CmdVelGate) -> Result<()> {
    let now = ms3l_ipc::monotonic_ns();
    if let Some(sub) = &out.estop {
        while let Ok(Some((b, _))) = sub.take() {
            if b.data != gate.estopped() {
                tracing::warn!(estop = b.data, "e-stop from ROS 2");
            }
            gate.estop(b.data);
        }
    }
    if let Some(sub) = &out.cmd_vel {
        while let Ok(Some((t, _))) = sub.take() {
            gate.twist(t, now);
        }
    }
    if let (Some(sub), Some(control)) = (&out.mode, &ms.control) {
        while let Ok(Some((m, _))) = sub.take() {
            match m.data.parse::<ControlMode>() {
                Ok(mode) => {
                    tracing::info!(%mode, "mode from ROS 2");
                    let c = RunControl {
                        command: RunCommand::SetMode.raw(),
                        mode: mode.raw(),
                        ..Default::default()
                    };
                    control.publish_now(&c)?;
                }
                Err(e) => tracing::warn!("ms3l/mode: {e}"),
            }
        }
    }
    Ok(())
}

fn kv(key: &str, value: impl ToString) -> ros::KeyValue {
    ros::KeyValue { key: key.into(), value: value.to_string() }
}

fn diagnostics(
    stamp: ros::Time,
    seen: &Seen,
    ms: &Ms3l,
    out: &Ros,
    gate: &CmdVelGate,
) -> ros::DiagnosticArray {
    let d = seen.decision;
    let mode = d.and_then(|d| d.mode().ok()).map_or("-".to_string(), |m| m.to_string());
    let version = d.map_or(0, |d| d.model_version);
    let dropped = ms.left.dropped() + ms.depth.dropped();
    let oi = seen.state.and_then(|s| s.oi_mode().ok()).map_or("-", |m| m.name());
    let (level, message) = if d.is_none() {
        (ros::DiagnosticStatus::STALE, "no decision from inference".to_string())
    } else if gate.estopped() {
        (ros::DiagnosticStatus::WARN, "e-stop from ROS 2".to_string())
    } else if version == 0 {
        (ros::DiagnosticStatus::WARN, format!("{mode}, no trained model"))
    } else {
        (ros::DiagnosticStatus::OK, format!("{mode}, model {version}"))
    };
    let status = ros::DiagnosticStatus {
        level,
        name: "ms3l".into(),
        message,
        hardware_id: "create2".into(),
        values: vec![
            kv("mode", &mode),
            kv("model_version", version),
            kv(
                "executed_source",
                d.and_then(|d| d.executed_source().ok()).map_or("-", |s| s.name()),
            ),
            kv("oi_mode", oi),
            kv("battery_mv", seen.state.map_or(0, |s| s.battery_mv)),
            kv("frames_seen", seen.frames),
            kv("images_published", seen.published_images),
            kv("frames_dropped", dropped),
            kv(
                "publish_failures",
                out.image.failed + out.depth.failed + out.odom.failed + out.tf.failed,
            ),
            kv("cmd_vel_refused", gate.refused()),
            kv("driven_from_ros2", gate.driving(ms3l_ipc::monotonic_ns())),
            kv("estop", gate.estopped()),
        ],
    };
    ros::DiagnosticArray {
        header: ros::Header { stamp, frame_id: String::new() },
        status: vec![status],
    }
}

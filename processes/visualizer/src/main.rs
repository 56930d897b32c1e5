//! `ms3l-visualizer`: a Foxglove WebSocket server (default `ws://127.0.0.1:8765`) showing the live
//! topics: both cameras, sonar, base state and command, every policy decision, trainer status and
//! the simulator's true pose, optionally over the scene's map. Foxglove or Lichtblick connect and
//! leave at any time.
//!
//! It never slows a producer down: it subscribes latest-wins (decisions buffered, so each one is
//! seen, but a full buffer overwrites the oldest instead of blocking the publisher), copies a frame
//! only when a client watches that stream and the image rate allows, and the server drops a slow
//! client's oldest queued messages. The mapping from ms3l samples to Foxglove messages is in the
//! library half of this crate.
//!
//! Prints `listening on HOST:PORT` on stdout once the server is up (with `--port 0`, the port the
//! OS picked) and runs until SIGINT/SIGTERM.

use std::collections::HashMap;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{
    CallbackProgression, ImageSubscriber, Ipc, IpcError, Message, Subscriber, shutdown,
};
use ms3l_schemas::*;
use ms3l_visualizer::{DepthColourMap, Options, Outputs, VisError};

#[derive(Parser)]
#[command(name = "ms3l-visualizer", version, about = "Foxglove WebSocket view of the ms3l topics")]
struct Args {
    /// Address to listen on (`0.0.0.0` to let other machines connect).
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// TCP port; 0 lets the OS pick a free one (printed on stdout).
    #[arg(long, default_value_t = 8765)]
    port: u16,
    /// Most frames per second per camera stream sent to clients (0 = every frame).
    #[arg(long, default_value_t = 10.0)]
    image_hz: f64,
    /// Depth drawn red (m); nearer is clamped.
    #[arg(long, default_value_t = DepthColourMap::DEFAULT_NEAR_M)]
    depth_near_m: f32,
    /// Depth drawn blue (m); farther is clamped.
    #[arg(long, default_value_t = DepthColourMap::DEFAULT_FAR_M)]
    depth_far_m: f32,
    /// Scene name (scenes/NAME.toml) or path: draws its walls, obstacles and route in `world`.
    #[arg(long)]
    scene: Option<String>,
    /// Messages queued per client before its oldest are dropped. Small, because a live view
    /// wants the present: 32 messages is a few hundred milliseconds of every topic.
    #[arg(long, default_value_t = 32)]
    backlog: usize,
}

/// Every subscription the visualizer holds.
struct Topics {
    left: ImageSubscriber,
    depth: ImageSubscriber,
    ranges: Subscriber<UltrasonicRanges>,
    decision: Subscriber<PolicyDecision>,
    state: Subscriber<BaseState>,
    cmd: Subscriber<BaseCmd>,
    trainer: Subscriber<TrainerStatus>,
    truth: Subscriber<SimTruth>,
}

impl Topics {
    fn new(ipc: &Ipc) -> Result<Self, IpcError> {
        Ok(Self {
            left: ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::LatestWins)?,
            depth: ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::LatestWins)?,
            ranges: ipc.subscriber(Delivery::LatestWins)?,
            // Every decision is shown, so they queue (the publisher overwrites the oldest when
            // the visualizer falls 16 behind; it never waits).
            decision: ipc.subscriber(Delivery::Buffered(topics::POLICY_DECISION.max_buffer))?,
            state: ipc.subscriber(Delivery::LatestWins)?,
            cmd: ipc.subscriber(Delivery::LatestWins)?,
            trainer: ipc.subscriber(Delivery::LatestWins)?,
            truth: ipc.subscriber(Delivery::LatestWins)?,
        })
    }
}

/// Logs the 1st, 10th, 100th … failure per topic, so a stream of bad samples cannot flood the log
/// while the first one is still seen.
#[derive(Default)]
struct Complaints(HashMap<&'static str, u64>);

impl Complaints {
    fn note(&mut self, topic: &'static str, error: impl Into<anyhow::Error>) {
        let n = self.0.entry(topic).or_default();
        *n += 1;
        let mut k = *n;
        while k.is_multiple_of(10) {
            k /= 10;
        }
        if k == 1 {
            let error: anyhow::Error = error.into();
            tracing::warn!(topic, count = *n, "sample not forwarded: {error:#}");
        }
    }
}

fn main() -> ExitCode {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    // One line with the whole cause chain (like `ms3l`), not a backtrace: the usual failures are
    // a busy port or a missing scene, and the message names them.
    match visualize(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn visualize(args: &Args) -> Result<()> {
    let scene = match &args.scene {
        Some(name) => {
            let load = || ms3l_sim::scene::load(&ms3l_sim::scene::resolve(name)?);
            Some(load().with_context(|| format!("load scene {name:?}"))?)
        }
        None => None,
    };
    let options = Options {
        image_hz: args.image_hz,
        depth: DepthColourMap::new(args.depth_near_m, args.depth_far_m)?,
    };
    // Our own context, so the server serves exactly these channels.
    let ctx = foxglove::Context::new();
    let mut outputs = Outputs::new(&ctx, options)?;
    let latched = Arc::new(outputs.latched_scene(scene.as_ref()));
    let address = format!("{}:{}", args.host, args.port);
    // The server before IPC: a busy port fails before this process touches shared memory.
    let server = foxglove::WebSocketServer::new()
        .name("ms3l-visualizer")
        .bind(args.host.as_str(), args.port)
        .context(&ctx)
        .listener(latched)
        .message_backlog_size(args.backlog.max(1))
        .start_blocking()
        .with_context(|| format!("start the Foxglove WebSocket server on {address}"))?;
    let ipc = Ipc::new("visualizer").context("join the iceoryx2 domain")?;
    let topics = Topics::new(&ipc).context("subscribe to the ms3l topics")?;
    // Printed once everything is wired, so it doubles as a readiness signal.
    println!("listening on {}:{}", args.host, server.port());
    tracing::info!(
        url = %format!("ws://{}:{}", args.host, server.port()),
        prefix = ipc.config().prefix(),
        scene = scene.as_ref().map(|s| s.name.as_str()).unwrap_or("-"),
        image_hz = args.image_hz,
        "visualizer up"
    );
    let result = run(&ipc, &topics, &mut outputs, &server);
    let counts = outputs.counts();
    tracing::info!(?counts, "visualizer done");
    // Graceful: clients get a close frame instead of a reset.
    server.stop().wait_blocking();
    result
}

/// Drains a message subscriber into `forward`.
fn drain<M: Message>(
    sub: &Subscriber<M>,
    complaints: &mut Complaints,
    mut forward: impl FnMut(&Header, &M) -> Result<bool, VisError>,
) {
    let topic = sub.topic().name;
    if let Err(e) = sub.drain_events() {
        complaints.note(topic, e);
    }
    loop {
        match sub.receive() {
            Ok(Some((h, m))) => {
                if let Err(e) = forward(&h, &m) {
                    complaints.note(topic, e);
                }
            }
            Ok(None) => break,
            // Leave the rest for the next wake-up rather than spin on a broken port.
            Err(e) => {
                complaints.note(topic, e);
                break;
            }
        }
    }
}

/// Drains an image subscriber into `forward` (latest wins: at most one frame per wake-up).
fn drain_images(
    sub: &ImageSubscriber,
    complaints: &mut Complaints,
    mut forward: impl FnMut(&ImageHeader, &[u8]) -> Result<bool, VisError>,
) {
    let topic = sub.topic().name;
    if let Err(e) = sub.drain_events() {
        complaints.note(topic, e);
    }
    match sub.receive() {
        // The sample goes back to the publisher when `frame` drops, right after the copy.
        Ok(Some(frame)) => {
            if let Err(e) = forward(frame.header(), frame.pixels()) {
                complaints.note(topic, e);
            }
        }
        Ok(None) => {}
        Err(e) => complaints.note(topic, e),
    }
}

fn run(
    ipc: &Ipc,
    t: &Topics,
    out: &mut Outputs,
    server: &foxglove::WebSocketServerHandle,
) -> Result<()> {
    let waitset = ipc.waitset()?;
    let attach_err = |e| IpcError::waitset("attach", e);
    let left = waitset.attach_notification(t.left.listener()).map_err(attach_err)?;
    let depth = waitset.attach_notification(t.depth.listener()).map_err(attach_err)?;
    let ranges = waitset.attach_notification(t.ranges.listener()).map_err(attach_err)?;
    let decision = waitset.attach_notification(t.decision.listener()).map_err(attach_err)?;
    let state = waitset.attach_notification(t.state.listener()).map_err(attach_err)?;
    let cmd = waitset.attach_notification(t.cmd.listener()).map_err(attach_err)?;
    let trainer = waitset.attach_notification(t.trainer.listener()).map_err(attach_err)?;
    let truth = waitset.attach_notification(t.truth.listener()).map_err(attach_err)?;
    let report = waitset.attach_interval(Duration::from_secs(10)).map_err(attach_err)?;
    let mut complaints = Complaints::default();
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(ipc)?;
    // The timeout bounds how late SIGINT/SIGTERM is noticed and the heartbeat's gaps; samples
    // wake the WaitSet.
    while !shutdown::requested() {
        pulse.beat()?;
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    let now = Instant::now();
                    let c = &mut complaints;
                    if id.has_event_from(&left) {
                        drain_images(&t.left, c, |h, p| out.left(h, p, now));
                    }
                    if id.has_event_from(&depth) {
                        drain_images(&t.depth, c, |h, p| out.depth(h, p, now));
                    }
                    if id.has_event_from(&ranges) {
                        drain(&t.ranges, c, |h, m| out.ultrasonic(h, m));
                    }
                    if id.has_event_from(&decision) {
                        drain(&t.decision, c, |h, m| out.decision(h, m));
                    }
                    if id.has_event_from(&state) {
                        drain(&t.state, c, |h, m| out.base_state(h, m));
                    }
                    if id.has_event_from(&cmd) {
                        drain(&t.cmd, c, |h, m| out.base_cmd(h, m));
                    }
                    if id.has_event_from(&trainer) {
                        drain(&t.trainer, c, |h, m| out.trainer_status(h, m));
                    }
                    if id.has_event_from(&truth) {
                        drain(&t.truth, c, |h, m| out.sim_truth(h, m));
                    }
                    if id.has_event_from(&report) {
                        tracing::debug!(
                            clients = server.client_count(),
                            counts = ?out.counts(),
                            decisions_lost = t.decision.dropped(),
                            "forwarding"
                        );
                    }
                    CallbackProgression::Continue
                },
                Duration::from_millis(100),
            )
            .map_err(|e| IpcError::waitset("wait", e))?;
    }
    Ok(())
}

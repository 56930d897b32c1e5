//! `ms3l-base --port PATH`: the iRobot Create 2 driver. Subscribes `base/cmd` (and the gamepad's
//! e-stop on `teleop/cmd`, and `run/control` for episode boundaries), drives the robot with Drive
//! Direct, streams its sensors and publishes `base/state` at the stream rate (every 15 ms). The
//! safety rules are in `ms3l_drivers::create2::driver`; this file only moves bytes. Reconnects
//! when the port disappears; on SIGINT/SIGTERM stops the wheels, then Passive, then Stop.
//! Each episode's metrics (and the session's at exit) go to stdout as a JSON line.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_drivers::create2::driver::{
    BaseDriver, CommandMeta, DriverConfig, DriverEvent, SHUTDOWN_BYTES,
};
use ms3l_drivers::serial::{Link, LinkEvent, poll_readable};
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, monotonic_ns, shutdown};
use ms3l_schemas::{BaseCmd, BaseState, RunCommand, RunControl, TeleopCmd};

#[derive(Parser)]
#[command(name = "ms3l-base", version, about = "The iRobot Create 2 base driver")]
struct Args {
    /// Serial port of the robot (a stable udev symlink such as /dev/create2).
    #[arg(long)]
    port: String,
    #[arg(long, default_value_t = ms3l_schemas::limits::create2::DEFAULT_BAUD)]
    baud: u32,
    /// Full mode instead of Safe: the robot ignores cliffs and wheel drops (test stands only).
    #[arg(long)]
    full: bool,
    /// Zero velocity after this long without a base/cmd (ms).
    #[arg(long, default_value_t = 250)]
    command_timeout_ms: u64,
    /// Write one CSV line per Drive Direct written to the port (`frame_seq,cmd_stamp_ns,
    /// received_ns,written_ns`; frame_seq −1 for writes no new command caused), for
    /// `ms3l bench latency`.
    #[arg(long)]
    trace: Option<std::path::PathBuf>,
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let config = DriverConfig {
        full_mode: args.full,
        command_timeout_ns: args.command_timeout_ms * 1_000_000,
        ..DriverConfig::default()
    };
    let mut driver = BaseDriver::new(config, monotonic_ns())?;
    ms3l_runtime::priority::apply_requested_realtime(
        ms3l_runtime::priority::DRIVER_FIFO_PRIORITY,
        "driver thread",
    );
    let mut trace = match &args.trace {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("create {}", path.display()))?,
        )),
        None => None,
    };
    // The robot first: the Open Interface has no watchdog, so after a crash or a hang of the
    // driver before this one, the wheels run until a driver says zero. The connect sequence
    // carries that zero; joining the shared-memory domain can wait.
    let mut link = Link::new(&args.port, args.baud, true);
    keep_connected(&mut link, &mut driver, &mut trace)?;
    let ipc = Ipc::new("base").context("join the iceoryx2 domain")?;
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    let state = ipc.publisher::<BaseState>()?;
    let cmd = ipc.subscriber::<BaseCmd>(Delivery::LatestWins)?;
    let teleop = ipc.subscriber::<TeleopCmd>(Delivery::Buffered(4))?;
    let control = ipc.subscriber::<RunControl>(Delivery::Buffered(16))?;
    let mut traced_at = None;
    tracing::info!(port = %args.port, baud = args.baud, prefix = ipc.config().prefix(), "base driver up");
    let mut buf = [0u8; 1024];
    let mut out = Vec::with_capacity(64);
    let mut episode = 0u32;
    let report = |what: &str, episode: u32, driver: &BaseDriver| -> Result<()> {
        let m = driver.metrics(monotonic_ns());
        tracing::info!(episode, ?m, "{what}");
        println!("{}", serde_json::json!({ "episode": episode, "metrics": m }));
        Ok(())
    };
    while !shutdown::requested() {
        pulse.beat()?;
        keep_connected(&mut link, &mut driver, &mut trace)?;
        let now = monotonic_ns();
        let until = Duration::from_nanos(driver.next_deadline_ns(now).saturating_sub(now));
        let retry = link.retry_at().saturating_duration_since(Instant::now());
        let timeout =
            until.min(if link.is_open() { until } else { retry }).min(Duration::from_millis(50));
        let [serial, cmd_ready, teleop_ready, control_ready] = poll_readable(
            [link.fd(), Some(cmd.wake_fd()), Some(teleop.wake_fd()), Some(control.wake_fd())],
            timeout,
        )?;
        let now = monotonic_ns();
        if cmd_ready {
            cmd.drain_events()?;
        }
        if let Some((h, c)) = cmd.receive()? {
            let meta = CommandMeta {
                frame_seq: h.source_frame().map(|(seq, _)| seq),
                stamp_ns: h.stamp_ns,
                received_ns: now,
            };
            driver.on_command_from(now, &c, meta);
        }
        if teleop_ready {
            teleop.drain_events()?;
        }
        while let Some((_, t)) = teleop.receive()? {
            driver.on_estop(t.buttons & TeleopCmd::BUTTON_ESTOP != 0);
        }
        if control_ready {
            control.drain_events()?;
        }
        while let Some((_, c)) = control.receive()? {
            match c.command() {
                Ok(RunCommand::EpisodeStart) => {
                    episode = c.episode;
                    driver.start_episode(now);
                }
                Ok(RunCommand::EpisodeStop) => report("episode done", episode, &driver)?,
                _ => {}
            }
        }
        if serial {
            match link.read(&mut buf) {
                Ok(n) => {
                    let mut failed = None;
                    driver.on_bytes(
                        now,
                        &buf[..n],
                        |s| {
                            if let Err(e) = state.publish_now(s) {
                                failed.get_or_insert(e);
                            }
                        },
                        log_driver,
                    );
                    if let Some(e) = failed {
                        return Err(e).context("publish base/state");
                    }
                }
                Err(e) => log_link(&e),
            }
        }
        out.clear();
        if let Some(e) = driver.tick(now, &mut out) {
            log_driver(e);
        }
        if !out.is_empty() {
            match link.write(&out) {
                Ok(()) => {
                    let written = monotonic_ns();
                    if let Some(w) = driver.last_write()
                        && traced_at != Some(w.at_ns)
                    {
                        traced_at = Some(w.at_ns);
                        trace_line(&mut trace, w.command, written)?;
                    }
                }
                Err(e) => log_link(&e),
            }
        }
    }
    if link.is_open() {
        // Wheels stopped, then Passive, then Stop: the robot must not stay in Safe mode.
        match link.write(&SHUTDOWN_BYTES) {
            Ok(()) => tracing::info!("robot stopped and released (Passive, Stop)"),
            Err(e) => log_link(&e),
        }
    } else {
        tracing::warn!("shutdown without a port: the robot could not be told to stop");
    }
    if let Some(t) = trace.as_mut() {
        std::io::Write::flush(t).context("write the trace")?;
    }
    let stats = driver.stream_stats();
    tracing::info!(?stats, connects = link.connects, "base driver done");
    report("session", episode, &driver)
}

/// Opens the port when it is closed and it is time to retry, and starts the robot (Safe mode,
/// wheels at zero, the sensor stream).
fn keep_connected(
    link: &mut Link,
    driver: &mut BaseDriver,
    trace: &mut Option<std::io::BufWriter<std::fs::File>>,
) -> Result<()> {
    match link.ensure(Instant::now()) {
        Some(LinkEvent::Connected) => {
            tracing::info!(port = link.path(), connects = link.connects, "robot connected");
            match link.write(&driver.connect_bytes()) {
                // The start sequence carries one Drive Direct (zero wheels).
                Ok(()) => trace_line(trace, None, monotonic_ns())?,
                Err(e) => log_link(&e),
            }
        }
        Some(other) => log_link(&other),
        None => {}
    }
    Ok(())
}

/// One line of the latency trace (written without allocating).
fn trace_line(
    trace: &mut Option<std::io::BufWriter<std::fs::File>>,
    command: Option<CommandMeta>,
    written_ns: u64,
) -> Result<()> {
    use std::io::Write;
    let Some(t) = trace.as_mut() else { return Ok(()) };
    match command {
        Some(c) => writeln!(
            t,
            "{},{},{},{written_ns}",
            c.frame_seq.map_or(-1, |s| s as i64),
            c.stamp_ns,
            c.received_ns
        ),
        None => writeln!(t, "-1,0,0,{written_ns}"),
    }
    .context("write the trace")
}

fn log_link(e: &LinkEvent) {
    match e {
        LinkEvent::Connected => {}
        LinkEvent::Lost(why) => tracing::warn!("robot link lost ({why}); reconnecting"),
        LinkEvent::OpenFailed(why) => tracing::warn!("{why}; retrying every 250 ms"),
    }
}

fn log_driver(e: DriverEvent) {
    match e {
        DriverEvent::Armed(mode) => tracing::info!(?mode, "robot armed"),
        DriverEvent::SafeTrip { wheel_drops, cliffs } => tracing::warn!(
            wheel_drops,
            cliffs,
            "Safe mode tripped: the robot stopped itself; clear the cause, then press and release the e-stop to re-arm"
        ),
        DriverEvent::Timeout => tracing::info!("no base/cmd for the timeout: wheels stopped"),
        DriverEvent::Bump => tracing::info!("bump"),
    }
}

//! `ms3l-ultrasonic --port PATH`: the two front sonars. Reads the ms3l line protocol from the
//! microcontroller (`drivers/firmware/ultrasonic_pair/`), or two MaxBotix sensors
//! (`--protocol maxbotix --port LEFT --right-port RIGHT`), and publishes `ultrasonic/ranges` for
//! each reading, stamped when its line ended. No echo is published as NoEcho (never as 0 m);
//! with no line for `--timeout-ms` a Fault reading is published, so π_s does not act on an old
//! range. Bad lines are counted and logged at most once per 5 s; the port is reopened after a
//! disconnect. The counters go to stdout as a JSON line at exit.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use ms3l_drivers::serial::{Link, LinkEvent, poll_readable};
use ms3l_drivers::ultrasonic::{
    Echo, LineSplitter, RateLimit, SeqTracker, SonarStats, parse_maxbotix, parse_pair, to_ranges,
};
use ms3l_ipc::{Ipc, monotonic_ns, shutdown};
use ms3l_schemas::UltrasonicRanges;

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Protocol {
    /// The ms3l pair protocol: `$U,seq,left_mm,right_mm,ls,rs*CS`.
    Pair,
    /// MaxBotix `R####` lines, one sensor per port.
    Maxbotix,
}

#[derive(Parser)]
#[command(name = "ms3l-ultrasonic", version, about = "The front ultrasonic sensor pair")]
struct Args {
    /// The microcontroller's port (pair), or the left sensor's (maxbotix).
    #[arg(long)]
    port: String,
    /// The right sensor's port (maxbotix only).
    #[arg(long)]
    right_port: Option<String>,
    #[arg(long, value_enum, default_value_t = Protocol::Pair)]
    protocol: Protocol,
    /// Baud rate (default: 115200 for pair, 9600 for maxbotix).
    #[arg(long)]
    baud: Option<u32>,
    /// A MaxBotix reading at or above this (mm) means no echo.
    #[arg(long, default_value_t = 5000)]
    maxbotix_max_mm: u16,
    /// Publish a Fault reading when no line came for this long (ms).
    #[arg(long, default_value_t = 250)]
    timeout_ms: u64,
}

/// One port and what came from it.
struct Side {
    link: Link,
    lines: LineSplitter,
    /// The last reading from this port and when it came (maxbotix: one sensor).
    last: Option<(u64, Echo)>,
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let baud = args.baud.unwrap_or(if args.protocol == Protocol::Pair { 115_200 } else { 9600 });
    let start = if args.protocol == Protocol::Pair { b'$' } else { b'R' };
    // DTR stays low: opening the port must not reset an Arduino (an Arduino resets on the DTR edge).
    let side = |port: &str| Side {
        link: Link::new(port, baud, false),
        lines: LineSplitter::starting_with(start),
        last: None,
    };
    let mut sides = vec![side(&args.port)];
    match (args.protocol, &args.right_port) {
        (Protocol::Maxbotix, Some(right)) => sides.push(side(right)),
        (Protocol::Maxbotix, None) => anyhow::bail!("--protocol maxbotix needs --right-port"),
        (Protocol::Pair, Some(_)) => anyhow::bail!("--right-port is for --protocol maxbotix"),
        (Protocol::Pair, None) => {}
    }
    let ipc = Ipc::new("ultrasonic").context("join the iceoryx2 domain")?;
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    let ranges = ipc.publisher::<UltrasonicRanges>()?;
    ms3l_runtime::priority::apply_requested_realtime(
        ms3l_runtime::priority::DRIVER_FIFO_PRIORITY,
        "driver thread",
    );
    tracing::info!(port = %args.port, baud, prefix = ipc.config().prefix(), "ultrasonic driver up");
    let timeout_ns = args.timeout_ms * 1_000_000;
    let mut stats = SonarStats::default();
    let mut seq = SeqTracker::default();
    let mut bad_log = RateLimit::new(5_000_000_000);
    let mut last_line_ns = monotonic_ns();
    let mut buf = [0u8; 512];
    while !shutdown::requested() {
        pulse.beat()?;
        for s in sides.iter_mut() {
            match s.link.ensure(Instant::now()) {
                Some(LinkEvent::Connected) => {
                    tracing::info!(port = s.link.path(), "sonar connected")
                }
                Some(e) => log_link(&e),
                None => {}
            }
        }
        let fds = [sides[0].link.fd(), sides.get(1).and_then(|s| s.link.fd())];
        let ready = poll_readable(fds, Duration::from_millis(50))?;
        for i in 0..sides.len() {
            if !ready[i] {
                continue;
            }
            let s = &mut sides[i];
            let n = match s.link.read(&mut buf) {
                Ok(n) => n,
                Err(e) => {
                    log_link(&e);
                    if s.lines.reset() {
                        stats.partial += 1;
                    }
                    continue;
                }
            };
            let now = monotonic_ns();
            let (mut got_maxbotix, mut failed) = (false, None);
            s.lines.push(&buf[..n], |line| {
                let reading = line.and_then(|line| match args.protocol {
                    Protocol::Pair => parse_pair(line).map(Some),
                    Protocol::Maxbotix => parse_maxbotix(line, args.maxbotix_max_mm).map(|echo| {
                        s.last = Some((now, echo));
                        got_maxbotix = true;
                        None
                    }),
                });
                match reading {
                    Ok(Some(p)) => {
                        last_line_ns = now;
                        stats.lost += seq.observe(p.seq);
                        stats.count(p.left, p.right);
                        if let Err(e) = ranges.publish_now(&to_ranges(p.left, p.right)) {
                            failed.get_or_insert(e);
                        }
                    }
                    Ok(None) => {}
                    Err(e) => {
                        stats.count_error(&e);
                        if let Some(held) = bad_log.allow(now) {
                            tracing::warn!(held, "sonar line refused: {e}");
                        }
                    }
                }
            });
            if let Some(e) = failed {
                return Err(e).context("publish ultrasonic/ranges");
            }
            if got_maxbotix {
                // The newest reading of each sensor; one silent for the timeout is a fault.
                last_line_ns = now;
                let echo = |s: &Side| match s.last {
                    Some((t, e)) if now - t < timeout_ns => e,
                    _ => Echo::Fault,
                };
                let (l, r) = (echo(&sides[0]), echo(&sides[1]));
                stats.count(l, r);
                ranges.publish_now(&to_ranges(l, r))?;
            }
        }
        let now = monotonic_ns();
        if now.saturating_sub(last_line_ns) >= timeout_ns {
            last_line_ns = now;
            stats.timeouts += 1;
            ranges.publish_now(&to_ranges(Echo::Fault, Echo::Fault))?;
            if let Some(held) = bad_log.allow(now) {
                tracing::warn!(held, "no sonar line for {} ms: published a fault", args.timeout_ms);
            }
        }
    }
    tracing::info!(?stats, "ultrasonic driver done");
    println!("{}", serde_json::to_string(&stats)?);
    Ok(())
}

fn log_link(e: &LinkEvent) {
    match e {
        LinkEvent::Connected => {}
        LinkEvent::Lost(why) => tracing::warn!("sonar link lost ({why}); reconnecting"),
        LinkEvent::OpenFailed(why) => tracing::warn!("{why}; retrying every 250 ms"),
    }
}

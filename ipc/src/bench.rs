//! `ms3l bench ipc`: process-to-process latency of the frame transport.
//!
//! Two processes play ping-pong. The pinger stamps a frame with CLOCK_MONOTONIC right before it
//! hands it to the transport; the ponger stamps the moment the whole frame is available to it and
//! sends that stamp back in a small acknowledgement. One-way latency = ponger stamp − pinger stamp
//! (one clock, one host). The pinger waits for each acknowledgement before the next frame, so
//! frames never queue.
//!
//! Transports:
//! - `iceoryx2`: the pipeline's own [`ImagePublisher`]/[`ImageSubscriber`]. The frame already
//!   lies in shared memory (the producer wrote it there); the consumer reads it in place.
//! - `uds`: a copying baseline, a Unix stream socket. The frame lies in the sender's memory; the
//!   sender writes it into the socket and the receiver reads every byte into its own buffer.
//!
//! Wake-up styles: `event` sleeps until data arrives (iceoryx2 event / blocking read); `poll`
//! spins (iceoryx2 `receive` / non-blocking read).

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;
use ms3l_schemas::{Header, ImageEncoding};
use serde::{Deserialize, Serialize};

use crate::IpcError;
use crate::clock::monotonic_ns;
use crate::config::IpcConfig;
use crate::pubsub::{ImagePublisher, ImageSubscriber, Ipc, Publisher, Subscriber};
use crate::topics::{Delivery, Message, TopicSpec};

/// The payloads of the issue: 64 B, 128×128×3, 672×376×3, 2×672×376×3, 1280×720×3.
pub const DEFAULT_PAYLOADS: [usize; 5] =
    [64, 128 * 128 * 3, 672 * 376 * 3, 2 * 672 * 376 * 3, 1280 * 720 * 3];

/// Environment variable carrying the peer's settings (JSON) to the spawned process.
pub const PEER_ENV: &str = "MS3L_BENCH_PEER";

/// How long either side waits for the other before declaring it gone.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);
/// How long the pinger waits for a handshake acknowledgement before sending another probe.
const HANDSHAKE_RETRY: Duration = Duration::from_millis(20);

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    Iceoryx2,
    Uds,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Wake {
    Event,
    Poll,
}

/// What to measure.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchConfig {
    pub payloads: Vec<usize>,
    /// Measured round trips per cell (after the warm-up).
    pub samples: usize,
    pub warmup: usize,
    pub transports: Vec<Transport>,
    pub wakes: Vec<Wake>,
    /// Pin the pinger to CPU 0 and the ponger to CPU 1 (when the machine has two).
    pub pin: bool,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            payloads: DEFAULT_PAYLOADS.to_vec(),
            samples: 10_000,
            warmup: 1_000,
            transports: vec![Transport::Iceoryx2, Transport::Uds],
            wakes: vec![Wake::Event, Wake::Poll],
            pin: true,
        }
    }
}

/// Settings handed to the peer process.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PeerSettings {
    pub config: BenchConfig,
    pub prefix: String,
    pub socket: PathBuf,
}

/// One cell of the result table, in microseconds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CellResult {
    pub transport: Transport,
    pub wake: Wake,
    pub payload_bytes: usize,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub samples: usize,
}

impl CellResult {
    fn from_latencies(transport: Transport, wake: Wake, payload: usize, ns: &mut [u64]) -> Self {
        ns.sort_unstable();
        let us = |q: f64| percentile(ns, q) as f64 / 1000.0;
        Self {
            transport,
            wake,
            payload_bytes: payload,
            p50_us: us(0.50),
            p90_us: us(0.90),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: ns.last().copied().unwrap_or(0) as f64 / 1000.0,
            samples: ns.len(),
        }
    }
}

/// Nearest-rank percentile of sorted values.
pub fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Acknowledgement from the ponger: which frame it got and when.
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::bench::Ack")]
#[repr(C)]
pub struct Ack {
    pub echo_seq: u64,
    pub recv_stamp_ns: u64,
}

const BENCH_QOS: TopicSpec = TopicSpec {
    name: "",
    max_publishers: 1,
    max_subscribers: 1,
    max_buffer: 1,
    max_borrowed: 1,
    history: 0,
    max_loaned: 1,
};

impl Message for Ack {
    const TOPIC: TopicSpec = BENCH_QOS.renamed("bench/b2a");
}

fn frame_topic(wake: Wake) -> TopicSpec {
    match wake {
        Wake::Event => BENCH_QOS.renamed("bench/a2b/event"),
        Wake::Poll => BENCH_QOS.renamed("bench/a2b/poll"),
    }
}

fn ack_topic(wake: Wake) -> TopicSpec {
    match wake {
        Wake::Event => BENCH_QOS.renamed("bench/b2a/event"),
        Wake::Poll => BENCH_QOS.renamed("bench/b2a/poll"),
    }
}

/// Frame stamp that ends a phase (one transport × wake style).
const END_OF_PHASE: u64 = 0;

/// Runs the benchmark. `peer` must start a process that calls [`run_peer_from_env`] (the CLI
/// spawns itself); the settings travel in [`PEER_ENV`].
pub fn run(
    config: &BenchConfig,
    mut peer: Command,
    mut progress: impl FnMut(&CellResult),
) -> Result<Vec<CellResult>, IpcError> {
    if config.payloads.is_empty() || config.samples == 0 {
        return Err(IpcError::Bench("need at least one payload and one sample".into()));
    }
    let ipc_config = IpcConfig::unique("ms3l_bench")?;
    let socket = std::env::temp_dir().join(format!("ms3l-bench-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&socket);
    let listener =
        UnixListener::bind(&socket).map_err(|e| io_err(format!("bind {}", socket.display()), e))?;
    let settings =
        PeerSettings { config: config.clone(), prefix: ipc_config.prefix().into(), socket };
    let json = serde_json::to_string(&settings).map_err(|e| IpcError::Bench(e.to_string()))?;
    let child = peer
        .env(PEER_ENV, json)
        .spawn()
        .map_err(|e| io_err("spawn the benchmark peer".into(), e))?;
    let mut child = ChildGuard(child);
    if config.pin {
        pin_to_cpu(0);
    }

    let ipc = Ipc::with_config("bench-ping", ipc_config.clone())?;
    let (stream, _) = accept_with_timeout(&listener, &mut child.0)?;
    let _ = std::fs::remove_file(&settings.socket);
    let mut stream = stream;
    let max_payload = *config.payloads.iter().max().unwrap_or(&64);

    let mut results = Vec::new();
    for &transport in &config.transports {
        for &wake in &config.wakes {
            match transport {
                Transport::Iceoryx2 => {
                    let mut frames = ipc.image_publisher(frame_topic(wake), max_payload)?;
                    let mut acks: Subscriber<Ack> =
                        ipc.subscriber_on(ack_topic(wake), Delivery::Buffered(1))?;
                    for &payload in &config.payloads {
                        let mut ns = ping_iceoryx2(
                            &mut frames,
                            &mut acks,
                            wake,
                            payload,
                            config,
                            &mut child.0,
                        )?;
                        let cell = CellResult::from_latencies(transport, wake, payload, &mut ns);
                        progress(&cell);
                        results.push(cell);
                    }
                    let _ = ping_iceoryx2_frame(
                        &mut frames,
                        &mut acks,
                        wake,
                        1,
                        FrameKind::EndOfPhase,
                        &mut child.0,
                    )?;
                }
                Transport::Uds => {
                    stream
                        .set_nonblocking(wake == Wake::Poll)
                        .map_err(|e| io_err("set socket mode".into(), e))?;
                    let frame = vec![0x5au8; max_payload];
                    for &payload in &config.payloads {
                        let mut ns = ping_uds(&mut stream, &frame[..payload], config)?;
                        let cell = CellResult::from_latencies(transport, wake, payload, &mut ns);
                        progress(&cell);
                        results.push(cell);
                    }
                    uds_send(&mut stream, END_OF_PHASE, &[])?;
                    uds_recv_ack(&mut stream)?;
                }
            }
        }
    }
    let status = child.0.wait().map_err(|e| io_err("wait for the peer".into(), e))?;
    if !status.success() {
        return Err(IpcError::Bench(format!("peer exited with {status}")));
    }
    drop(ipc);
    let _ = ipc_config.remove_leftover_files();
    Ok(results)
}

/// Ratio UDS p50 / iceoryx2 p50 per (wake, payload), where both were measured.
pub fn p50_ratios(results: &[CellResult]) -> Vec<(Wake, usize, f64)> {
    results
        .iter()
        .filter(|r| r.transport == Transport::Iceoryx2)
        .filter_map(|iox| {
            results
                .iter()
                .find(|u| {
                    u.transport == Transport::Uds
                        && u.wake == iox.wake
                        && u.payload_bytes == iox.payload_bytes
                })
                .map(|uds| (iox.wake, iox.payload_bytes, uds.p50_us / iox.p50_us.max(1e-3)))
        })
        .collect()
}

struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn io_err(context: String, source: std::io::Error) -> IpcError {
    IpcError::Io { context, source }
}

fn check_peer(child: &mut Child) -> Result<(), IpcError> {
    match child.try_wait() {
        Ok(Some(status)) => Err(IpcError::Bench(format!("peer exited early with {status}"))),
        Ok(None) => Ok(()),
        Err(e) => Err(io_err("poll the peer".into(), e)),
    }
}

fn accept_with_timeout(
    listener: &UnixListener,
    child: &mut Child,
) -> Result<(UnixStream, std::os::unix::net::SocketAddr), IpcError> {
    listener.set_nonblocking(true).map_err(|e| io_err("listener mode".into(), e))?;
    let deadline = Instant::now() + PEER_TIMEOUT;
    loop {
        match listener.accept() {
            Ok((s, a)) => {
                s.set_nonblocking(false).map_err(|e| io_err("socket mode".into(), e))?;
                return Ok((s, a));
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                check_peer(child)?;
                if Instant::now() > deadline {
                    return Err(IpcError::Bench("peer did not connect within 10 s".into()));
                }
                // Start-up only, not the measured path.
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(io_err("accept the peer".into(), e)),
        }
    }
}

fn ping_iceoryx2(
    frames: &mut ImagePublisher,
    acks: &mut Subscriber<Ack>,
    wake: Wake,
    payload: usize,
    config: &BenchConfig,
    child: &mut Child,
) -> Result<Vec<u64>, IpcError> {
    // Handshake: the ponger's ports may not be connected yet, so probe until one comes back.
    let deadline = Instant::now() + PEER_TIMEOUT;
    loop {
        if ping_iceoryx2_frame(frames, acks, wake, payload, FrameKind::Probe, child)?.is_some() {
            break;
        }
        if Instant::now() > deadline {
            return Err(IpcError::Bench("iceoryx2 handshake with the peer timed out".into()));
        }
    }
    let mut ns = Vec::with_capacity(config.samples);
    for i in 0..config.warmup + config.samples {
        let latency = ping_iceoryx2_frame(frames, acks, wake, payload, FrameKind::Measured, child)?
            .ok_or_else(|| IpcError::Bench(format!("no acknowledgement for frame {i}")))?;
        if i >= config.warmup {
            ns.push(latency);
        }
    }
    Ok(ns)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrameKind {
    /// Handshake probe: its acknowledgement may never come (ports not connected yet).
    Probe,
    /// Stamped now and timed.
    Measured,
    /// Tells the ponger the phase is over.
    EndOfPhase,
}

/// Sends one frame and waits for its acknowledgement; returns the one-way latency (ns), or None
/// when a probe got no answer.
fn ping_iceoryx2_frame(
    frames: &mut ImagePublisher,
    acks: &mut Subscriber<Ack>,
    wake: Wake,
    payload: usize,
    kind: FrameKind,
    child: &mut Child,
) -> Result<Option<u64>, IpcError> {
    let mut loan = frames.loan(Header::default(), payload as u32, 1, ImageEncoding::Mono8)?;
    // The frame's content was produced earlier (a camera writes it in place); mark one byte so
    // the receiver has something to check.
    loan.pixels_mut()[payload - 1] = 0xa5;
    let stamp = match kind {
        FrameKind::Measured => monotonic_ns(),
        FrameKind::EndOfPhase => END_OF_PHASE,
        FrameKind::Probe => 1,
    };
    loan.header_mut().header.stamp_ns = stamp;
    let sent = loan.send()?;
    let timeout = if kind == FrameKind::Probe { HANDSHAKE_RETRY } else { PEER_TIMEOUT };
    let deadline = Instant::now() + timeout;
    loop {
        let ack = match wake {
            Wake::Event => acks.wait(deadline.saturating_duration_since(Instant::now()))?,
            Wake::Poll => acks.receive()?,
        };
        if let Some((_, ack)) = ack {
            if ack.echo_seq == sent.header.seq {
                return Ok(Some(ack.recv_stamp_ns.saturating_sub(stamp)));
            }
            continue; // a late acknowledgement of an earlier probe
        }
        if Instant::now() > deadline {
            if kind == FrameKind::Probe {
                return Ok(None);
            }
            check_peer(child)?;
            return Err(IpcError::Bench(format!("no acknowledgement within {timeout:?}")));
        }
    }
}

fn ping_uds(
    stream: &mut UnixStream,
    frame: &[u8],
    config: &BenchConfig,
) -> Result<Vec<u64>, IpcError> {
    let mut ns = Vec::with_capacity(config.samples);
    for i in 0..config.warmup + config.samples {
        let stamp = monotonic_ns();
        uds_send(stream, stamp, frame)?;
        let (echo, recv) = uds_recv_ack(stream)?;
        if echo != stamp {
            return Err(IpcError::Bench(format!("uds: acknowledgement {echo} for frame {stamp}")));
        }
        if i >= config.warmup {
            ns.push(recv.saturating_sub(stamp));
        }
    }
    Ok(ns)
}

/// Frame on the socket: stamp (u64), length (u64), payload.
fn uds_send(stream: &mut UnixStream, stamp: u64, payload: &[u8]) -> Result<(), IpcError> {
    let mut head = [0u8; 16];
    head[..8].copy_from_slice(&stamp.to_ne_bytes());
    head[8..].copy_from_slice(&(payload.len() as u64).to_ne_bytes());
    write_all_spin(stream, &head)?;
    write_all_spin(stream, payload)
}

fn uds_recv_ack(stream: &mut UnixStream) -> Result<(u64, u64), IpcError> {
    let mut ack = [0u8; 16];
    read_exact_spin(stream, &mut ack)?;
    let echo = u64::from_ne_bytes(ack[..8].try_into().expect("8 bytes"));
    let recv = u64::from_ne_bytes(ack[8..].try_into().expect("8 bytes"));
    Ok((echo, recv))
}

/// `write_all` that also works on a non-blocking socket (spins on WouldBlock: the poll style).
fn write_all_spin(stream: &mut UnixStream, mut buf: &[u8]) -> Result<(), IpcError> {
    while !buf.is_empty() {
        match stream.write(buf) {
            Ok(0) => return Err(IpcError::Bench("uds: peer closed the socket".into())),
            Ok(n) => buf = &buf[n..],
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
            Err(e) => return Err(io_err("uds write".into(), e)),
        }
    }
    Ok(())
}

fn read_exact_spin(stream: &mut UnixStream, mut buf: &mut [u8]) -> Result<(), IpcError> {
    while !buf.is_empty() {
        match stream.read(buf) {
            Ok(0) => return Err(IpcError::Bench("uds: peer closed the socket".into())),
            Ok(n) => buf = &mut buf[n..],
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
            Err(e) => return Err(io_err("uds read".into(), e)),
        }
    }
    Ok(())
}

/// Entry point of the peer process: reads [`PEER_ENV`] and answers every phase.
pub fn run_peer_from_env() -> Result<(), IpcError> {
    let json = std::env::var(PEER_ENV).map_err(|_| {
        IpcError::Bench(format!("{PEER_ENV} is not set; this is the peer of `ms3l bench ipc`"))
    })?;
    let settings: PeerSettings =
        serde_json::from_str(&json).map_err(|e| IpcError::Bench(format!("{PEER_ENV}: {e}")))?;
    run_peer(&settings)
}

fn run_peer(settings: &PeerSettings) -> Result<(), IpcError> {
    let config = &settings.config;
    if config.pin {
        pin_to_cpu(1);
    }
    let ipc = Ipc::with_config("bench-pong", IpcConfig::with_prefix(&settings.prefix)?)?;
    let mut stream = UnixStream::connect(&settings.socket)
        .map_err(|e| io_err(format!("connect {}", settings.socket.display()), e))?;
    let max_payload = *config.payloads.iter().max().unwrap_or(&64);
    let mut buf = vec![0u8; max_payload];
    for &transport in &config.transports {
        for &wake in &config.wakes {
            match transport {
                Transport::Iceoryx2 => {
                    let mut frames =
                        ipc.image_subscriber(frame_topic(wake), Delivery::Buffered(1))?;
                    let mut acks: Publisher<Ack> = ipc.publisher_on(ack_topic(wake))?;
                    pong_iceoryx2(&mut frames, &mut acks, wake)?;
                }
                Transport::Uds => {
                    stream
                        .set_nonblocking(wake == Wake::Poll)
                        .map_err(|e| io_err("set socket mode".into(), e))?;
                    pong_uds(&mut stream, &mut buf)?;
                }
            }
        }
    }
    Ok(())
}

fn pong_iceoryx2(
    frames: &mut ImageSubscriber,
    acks: &mut Publisher<Ack>,
    wake: Wake,
) -> Result<(), IpcError> {
    loop {
        let frame = match wake {
            Wake::Event => frames.wait(PEER_TIMEOUT)?,
            Wake::Poll => spin_receive(frames)?,
        }
        .ok_or_else(|| IpcError::Bench("peer: no frame from the pinger".into()))?;
        let recv_stamp_ns = monotonic_ns();
        let pixels = frame.pixels();
        if pixels.last() != Some(&0xa5) {
            return Err(IpcError::Bench("peer: frame content is wrong".into()));
        }
        let header = frame.header().header;
        drop(frame);
        acks.publish(Header::default(), &Ack { echo_seq: header.seq, recv_stamp_ns })?;
        if header.stamp_ns == END_OF_PHASE {
            return Ok(());
        }
    }
}

fn spin_receive(frames: &mut ImageSubscriber) -> Result<Option<crate::ImageSample>, IpcError> {
    let deadline = Instant::now() + PEER_TIMEOUT;
    loop {
        if let Some(f) = frames.receive()? {
            return Ok(Some(f));
        }
        if Instant::now() > deadline {
            return Ok(None);
        }
    }
}

fn pong_uds(stream: &mut UnixStream, buf: &mut [u8]) -> Result<(), IpcError> {
    loop {
        let mut head = [0u8; 16];
        read_exact_spin(stream, &mut head)?;
        let stamp = u64::from_ne_bytes(head[..8].try_into().expect("8 bytes"));
        let len = u64::from_ne_bytes(head[8..].try_into().expect("8 bytes")) as usize;
        if len > buf.len() {
            return Err(IpcError::Bench(format!("uds: frame of {len} B exceeds {} B", buf.len())));
        }
        read_exact_spin(stream, &mut buf[..len])?;
        let recv = monotonic_ns();
        let mut ack = [0u8; 16];
        ack[..8].copy_from_slice(&stamp.to_ne_bytes());
        ack[8..].copy_from_slice(&recv.to_ne_bytes());
        write_all_spin(stream, &ack)?;
        if stamp == END_OF_PHASE {
            return Ok(());
        }
    }
}

/// Pins the calling thread to `cpu` when the machine has it; a failure only costs precision.
fn pin_to_cpu(cpu: usize) {
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    if cpus < 2 {
        return;
    }
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes within it; sched_setaffinity reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu % cpus, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            tracing::warn!(cpu, "could not pin the benchmark to a CPU");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<u64> = (1..=1000).collect();
        assert_eq!(percentile(&v, 0.5), 500);
        assert_eq!(percentile(&v, 0.99), 990);
        assert_eq!(percentile(&v, 0.999), 999);
        assert_eq!(percentile(&v, 1.0), 1000);
        assert_eq!(percentile(&[7], 0.5), 7);
        assert_eq!(percentile(&[], 0.5), 0);
    }

    #[test]
    fn cell_statistics_in_microseconds() {
        let mut ns: Vec<u64> = (1..=10_000).map(|i| i * 1000).collect();
        ns.reverse();
        let c = CellResult::from_latencies(Transport::Uds, Wake::Poll, 64, &mut ns);
        assert_eq!(c.p50_us, 5000.0);
        assert_eq!(c.p99_us, 9900.0);
        assert_eq!(c.p999_us, 9990.0);
        assert_eq!(c.max_us, 10_000.0);
        assert_eq!(c.samples, 10_000);
    }

    #[test]
    fn json_field_names_match_the_issue() {
        let c = CellResult::from_latencies(Transport::Iceoryx2, Wake::Event, 64, &mut [1000]);
        let j = serde_json::to_value(&c).unwrap();
        for key in [
            "transport",
            "wake",
            "payload_bytes",
            "p50_us",
            "p90_us",
            "p99_us",
            "p999_us",
            "max_us",
            "samples",
        ] {
            assert!(j.get(key).is_some(), "{key}");
        }
        assert_eq!(j["transport"], "iceoryx2");
        assert_eq!(j["wake"], "event");
    }
}

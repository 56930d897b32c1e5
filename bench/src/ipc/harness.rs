//! The two processes of `ms3l bench ipc`: the pinger ([`run`]) and the ponger
//! ([`run_peer_from_env`]), one phase per transport × wake-up style, payloads in turn.

use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;
use ms3l_ipc::topics::{Delivery, Message, TopicSpec};
use ms3l_ipc::uds::{UdsConnection, UdsListener, UdsReceiver, UdsSender};
use ms3l_ipc::{
    ImagePublisher, ImageSample, ImageSubscriber, Ipc, IpcConfig, Publisher, Subscriber,
    monotonic_ns,
};
use ms3l_schemas::{Header, ImageEncoding};
use serde::{Deserialize, Serialize};

use super::{BenchConfig, CellResult, Transport, Wake};

/// Environment variable carrying the peer's settings (JSON) to the spawned process.
pub const PEER_ENV: &str = "MS3L_BENCH_PEER";

/// How long either side waits for the other before declaring it gone.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);
/// How long the pinger waits for a handshake acknowledgement before sending another probe.
const HANDSHAKE_RETRY: Duration = Duration::from_millis(20);
/// How often the pinger checks that the peer is still alive while it waits for it to connect.
const CONNECT_POLL: Duration = Duration::from_millis(100);

/// Settings handed to the peer process.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PeerSettings {
    config: BenchConfig,
    prefix: String,
    socket: PathBuf,
}

/// Acknowledgement from the ponger over iceoryx2: which frame it got and when.
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::bench::Ack")]
#[repr(C)]
struct Ack {
    echo_seq: u64,
    recv_stamp_ns: u64,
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
/// spawns itself as `ms3l bench ipc-peer`); the settings travel in [`PEER_ENV`]. `progress` sees
/// each cell as it is done.
pub fn run(
    config: &BenchConfig,
    mut peer: Command,
    mut progress: impl FnMut(&CellResult),
) -> Result<Vec<CellResult>> {
    ensure!(
        !config.payloads.is_empty() && config.samples > 0,
        "need at least one payload and one sample"
    );
    ensure!(config.payloads.iter().all(|&p| p > 0), "payloads must be at least 1 byte");
    let max_payload = config.payloads.iter().copied().max().unwrap_or(64);
    let ipc_config = IpcConfig::unique("ms3l_bench")?;
    // Named after the domain (pid and a counter), so runs in parallel never share a socket.
    let socket = std::env::temp_dir().join(format!("{}bench.sock", ipc_config.prefix()));
    let listener = UdsListener::bind(&socket)?;
    let settings = PeerSettings {
        config: config.clone(),
        prefix: ipc_config.prefix().into(),
        socket: socket.clone(),
    };
    let child = peer
        .env(PEER_ENV, serde_json::to_string(&settings)?)
        .spawn()
        .context("spawn the benchmark peer")?;
    let mut child = ChildGuard(child);
    // Restored when `run` returns: a caller in the same process (the latency harness measures
    // its floor here) must not stay pinned, nor the processes it starts afterwards.
    let _affinity = AffinityGuard::save();
    if config.pin {
        pin_to_cpu(0);
    }

    let ipc = Ipc::with_config("bench-ping", ipc_config.clone())?;
    let mut uds = accept_peer(&listener, max_payload, &mut child.0)?;
    drop(listener); // removes the socket file

    let mut results = Vec::new();
    for &transport in &config.transports {
        for &wake in &config.wakes {
            let mut cell_done = |payload, mut ns: Vec<u64>| {
                let cell = CellResult::from_latencies(transport, wake, payload, &mut ns);
                progress(&cell);
                results.push(cell);
            };
            match transport {
                Transport::Iceoryx2 => {
                    let frames = ipc.image_publisher(frame_topic(wake), max_payload)?;
                    let acks: Subscriber<Ack> =
                        ipc.subscriber_on(ack_topic(wake), Delivery::Buffered(1))?;
                    let mut ping = IoxPing { frames, acks, wake };
                    for &payload in &config.payloads {
                        cell_done(payload, ping.cell(payload, config, &mut child.0)?);
                    }
                    ping.frame(1, FrameKind::EndOfPhase, &mut child.0)?;
                }
                Transport::Uds => {
                    let frame = vec![0x5au8; max_payload];
                    for &payload in &config.payloads {
                        cell_done(payload, ping_uds(&mut uds, wake, &frame[..payload], config)?);
                    }
                    uds_send(&mut uds.sender, wake, header(END_OF_PHASE), &[])?;
                    uds_wait(&mut uds.receiver, wake)?;
                }
            }
        }
    }
    let status = child.0.wait().context("wait for the peer")?;
    ensure!(status.success(), "peer exited with {status}");
    drop(ipc);
    let _ = ipc_config.remove_leftover_files();
    Ok(results)
}

/// Kills the peer if the pinger gives up early.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn check_peer(child: &mut Child) -> Result<()> {
    match child.try_wait().context("poll the peer")? {
        Some(status) => bail!("peer exited early with {status}"),
        None => Ok(()),
    }
}

fn accept_peer(
    listener: &UdsListener,
    max_payload: usize,
    child: &mut Child,
) -> Result<UdsConnection> {
    let deadline = Instant::now() + PEER_TIMEOUT;
    loop {
        if let Some(c) = listener.accept(CONNECT_POLL, max_payload)? {
            return Ok(c);
        }
        check_peer(child)?;
        ensure!(Instant::now() < deadline, "peer did not connect within {PEER_TIMEOUT:?}");
    }
}

fn header(stamp_ns: u64) -> Header {
    Header { stamp_ns, ..Header::default() }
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

/// The pinger's side of one iceoryx2 phase.
struct IoxPing {
    frames: ImagePublisher,
    acks: Subscriber<Ack>,
    wake: Wake,
}

impl IoxPing {
    /// Warm-up and measured round trips of one payload; one-way latencies (ns).
    fn cell(
        &mut self,
        payload: usize,
        config: &BenchConfig,
        child: &mut Child,
    ) -> Result<Vec<u64>> {
        // Handshake: the ponger's ports may not be connected yet, so probe until one comes back.
        let deadline = Instant::now() + PEER_TIMEOUT;
        while self.frame(payload, FrameKind::Probe, child)?.is_none() {
            ensure!(Instant::now() < deadline, "iceoryx2 handshake with the peer timed out");
        }
        let mut ns = Vec::with_capacity(config.samples);
        for i in 0..config.warmup + config.samples {
            gap(config);
            let latency = self
                .frame(payload, FrameKind::Measured, child)?
                .with_context(|| format!("no acknowledgement for frame {i}"))?;
            if i >= config.warmup {
                ns.push(latency);
            }
        }
        Ok(ns)
    }

    /// Sends one frame and waits for its acknowledgement; returns the one-way latency (ns), or
    /// None when a probe got no answer.
    fn frame(&mut self, payload: usize, kind: FrameKind, child: &mut Child) -> Result<Option<u64>> {
        let width = u32::try_from(payload).context("payload too large for one image row")?;
        let mut loan = self.frames.loan(Header::default(), width, 1, ImageEncoding::Mono8)?;
        // The frame's content was produced earlier (a camera writes it in place); mark one byte so
        // the receiver has something to check.
        if let Some(last) = loan.pixels_mut().last_mut() {
            *last = 0xa5;
        }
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
            let ack = match self.wake {
                Wake::Event => {
                    self.acks.wait(deadline.saturating_duration_since(Instant::now()))?
                }
                Wake::Poll => self.acks.receive()?,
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
                bail!("no acknowledgement within {timeout:?}");
            }
        }
    }
}

/// Sleeps the configured pause between round trips (meanwhile the peer sleeps on its event, or,
/// measuring busy-polling, keeps polling).
fn gap(config: &BenchConfig) {
    if config.gap_us > 0 {
        std::thread::sleep(Duration::from_micros(config.gap_us));
    }
}

fn ping_uds(
    uds: &mut UdsConnection,
    wake: Wake,
    frame: &[u8],
    config: &BenchConfig,
) -> Result<Vec<u64>> {
    let mut ns = Vec::with_capacity(config.samples);
    for i in 0..config.warmup + config.samples {
        gap(config);
        let stamp = monotonic_ns();
        let sent = uds_send(&mut uds.sender, wake, header(stamp), frame)?;
        let ack = uds_wait(&mut uds.receiver, wake)?;
        ensure!(
            ack.source_frame() == Some((sent.seq, stamp)),
            "uds: acknowledgement {:?} for frame {} ({stamp})",
            ack.source_frame(),
            sent.seq
        );
        if i >= config.warmup {
            ns.push(ack.stamp_ns.saturating_sub(stamp));
        }
    }
    Ok(ns)
}

fn uds_send(sender: &mut UdsSender, wake: Wake, header: Header, payload: &[u8]) -> Result<Header> {
    Ok(match wake {
        Wake::Event => sender.send(header, payload)?,
        Wake::Poll => sender.send_spinning(header, payload)?,
    })
}

/// The next acknowledgement's header (its stamp: arrival at the ponger; its source frame: the
/// frame acknowledged).
fn uds_wait(receiver: &mut UdsReceiver, wake: Wake) -> Result<Header> {
    let (header, _) = uds_next(receiver, wake)?.context("uds: no acknowledgement from the peer")?;
    Ok(header)
}

/// The next frame's header and last payload byte, sleeping or spinning; None after
/// [`PEER_TIMEOUT`] without a frame.
fn uds_next(receiver: &mut UdsReceiver, wake: Wake) -> Result<Option<(Header, Option<u8>)>> {
    let summary = |f: ms3l_ipc::uds::UdsFrame<'_>| (f.header, f.payload.last().copied());
    match wake {
        Wake::Event => Ok(receiver.wait(PEER_TIMEOUT)?.map(summary)),
        Wake::Poll => {
            let deadline = Instant::now() + PEER_TIMEOUT;
            loop {
                if let Some(frame) = receiver.receive()? {
                    return Ok(Some(summary(frame)));
                }
                if Instant::now() > deadline {
                    return Ok(None);
                }
            }
        }
    }
}

/// Entry point of the peer process: reads [`PEER_ENV`] and answers every phase.
pub fn run_peer_from_env() -> Result<()> {
    let json = std::env::var(PEER_ENV).map_err(|_| {
        anyhow::anyhow!("{PEER_ENV} is not set; this is the peer of `ms3l bench ipc`")
    })?;
    let settings: PeerSettings = serde_json::from_str(&json).context(PEER_ENV)?;
    run_peer(&settings)
}

fn run_peer(settings: &PeerSettings) -> Result<()> {
    let config = &settings.config;
    if config.pin {
        pin_to_cpu(1);
    }
    let ipc = Ipc::with_config("bench-pong", IpcConfig::with_prefix(&settings.prefix)?)?;
    let max_payload = config.payloads.iter().copied().max().unwrap_or(64);
    let mut uds = UdsConnection::connect(&settings.socket, max_payload)?;
    for &transport in &config.transports {
        for &wake in &config.wakes {
            match transport {
                Transport::Iceoryx2 => {
                    let frames = ipc.image_subscriber(frame_topic(wake), Delivery::Buffered(1))?;
                    let acks: Publisher<Ack> = ipc.publisher_on(ack_topic(wake))?;
                    pong_iceoryx2(&frames, &acks, wake)?;
                }
                Transport::Uds => pong_uds(&mut uds, wake)?,
            }
        }
    }
    Ok(())
}

fn pong_iceoryx2(frames: &ImageSubscriber, acks: &Publisher<Ack>, wake: Wake) -> Result<()> {
    loop {
        let frame = match wake {
            Wake::Event => frames.wait(PEER_TIMEOUT)?,
            Wake::Poll => spin_receive(frames)?,
        }
        .context("peer: no frame from the pinger")?;
        let recv_stamp_ns = monotonic_ns();
        ensure!(frame.pixels().last() == Some(&0xa5), "peer: frame content is wrong");
        let header = frame.header().header;
        drop(frame);
        acks.publish(Header::default(), &Ack { echo_seq: header.seq, recv_stamp_ns })?;
        if header.stamp_ns == END_OF_PHASE {
            return Ok(());
        }
    }
}

fn spin_receive(frames: &ImageSubscriber) -> Result<Option<ImageSample>> {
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

fn pong_uds(uds: &mut UdsConnection, wake: Wake) -> Result<()> {
    loop {
        let (sent, last) =
            uds_next(&mut uds.receiver, wake)?.context("peer: no uds frame from the pinger")?;
        let recv = monotonic_ns();
        ensure!(last.is_none_or(|b| b == 0x5a), "peer: uds frame content is wrong");
        let mut ack = header(recv);
        ack.derive_from_frame(&sent);
        uds_send(&mut uds.sender, wake, ack, &[])?;
        if sent.stamp_ns == END_OF_PHASE {
            return Ok(());
        }
    }
}

/// Pins the calling thread to `cpu` when the machine has it; a failure only costs precision.
/// The calling thread's CPU affinity, put back on drop.
struct AffinityGuard(Option<libc::cpu_set_t>);

impl AffinityGuard {
    fn save() -> Self {
        // SAFETY: a zeroed cpu_set_t is valid; sched_getaffinity fills it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            let ok =
                libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0;
            Self(ok.then_some(set))
        }
    }
}

impl Drop for AffinityGuard {
    fn drop(&mut self) {
        if let Some(set) = &self.0 {
            // SAFETY: restores a set sched_getaffinity returned.
            unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) };
        }
    }
}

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

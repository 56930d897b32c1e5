//! `ms3l bench latency`: end-to-end latency of a real process set, from the moment a frame exists
//! to the moment the Create 2 (its emulator, behind a pseudo-terminal) reads the drive command
//! decided on it. The set runs through `ms3l launch`: `ms3l-sim` at 30 fps (the frame stamped
//! when rendering ends, the moment a camera would deliver it; render time reported apart),
//! `ms3l-inference`, `ms3l-base` on `ms3l-create2-emu`, plus what the variant adds.
//!
//! Per frame, every stage from clocks on one machine (CLOCK_MONOTONIC in every process):
//! transport + wake-up into inference (`PolicyDecision::wake_us`), the depth join
//! (`join_us`), the control step (`total_us`), the rest of inference up to publishing
//! `base/cmd` (its stamp), the base driver's wake-up and write (`ms3l-base --trace`), and the
//! serial link up to the emulator's read (`ms3l-create2-emu --trace`). The stages add up to the
//! end-to-end time by construction; the test checks that they do and that every frame is counted.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig};
use ms3l_schemas::{Header, PolicyDecision, SimTruth};
use serde::Serialize;

use crate::ipc::{self, BenchConfig, Transport, Wake, percentile};

mod loads;
mod report;

use loads::{free_port, keep_training, watch_visualizer};
pub use report::{CopyingOverIdle, copying_over_idle, frame_csvs, histograms, json, table};

/// What runs beside the measured chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Nothing else.
    Idle,
    /// The idle set with camera frames passed through Unix sockets (`ms3l_ipc::uds`: copied into
    /// the kernel and out again) instead of shared memory: the peer line the others are read
    /// against.
    Copying,
    /// The recorder writing every frame (tele-operation: every frame is a demonstration frame).
    Recorder,
    /// `ms3l-trainer` at background priority training the whole time, on the dataset the
    /// `recorder` variant recorded earlier in the same run (asked again each time it finishes).
    Trainer,
    /// `ms3l-visualizer` with a Foxglove WebSocket client connected and subscribed to every
    /// channel it advertises (images, depth, sonar, decisions, …), reading all of it.
    Visualizer,
    /// `ms3l-ros2` with a real rclpy node (Fast DDS) subscribed to every bridged topic.
    Ros2,
    /// The recorder writing every frame (closing an episode every 5 s) and `ms3l-uplink` putting
    /// a backlog of the recorder variant's episodes and the new ones into an S3 server.
    Uplink,
    /// The idle set again, last: the A/A repeat that shows how far two runs of the same set
    /// differ on this machine, so a variant's difference can be read against it.
    IdleAgain,
}

impl Variant {
    /// Every variant, in the order `bench latency` runs them (the trainer needs the recorder's
    /// dataset, so it comes after it).
    pub const ALL: [Variant; 8] = [
        Variant::Idle,
        Variant::Copying,
        Variant::Recorder,
        Variant::Trainer,
        Variant::Visualizer,
        Variant::Ros2,
        Variant::Uplink,
        Variant::IdleAgain,
    ];

    /// The variant's name in tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Idle => "idle",
            Variant::Copying => "copying",
            Variant::Recorder => "recorder",
            Variant::Trainer => "trainer",
            Variant::Visualizer => "visualizer",
            Variant::Ros2 => "ros2",
            Variant::Uplink => "uplink",
            Variant::IdleAgain => "idle-again",
        }
    }
}

/// Settings of one run.
#[derive(Debug, Clone)]
pub struct LatencyConfig {
    /// Frames measured per variant (after the warm-up).
    pub frames: usize,
    /// Frames skipped at the start of each variant.
    pub warmup: usize,
    /// Variants, in order.
    pub variants: Vec<Variant>,
    /// Rendered frame size.
    pub width: u32,
    /// Rendered frame size.
    pub height: u32,
    /// 64 B Unix-socket round trips for the wake-up floor.
    pub floor_samples: usize,
    /// `ms3l-inference --spin-us` (0: it sleeps on each frame's event).
    pub spin_us: u64,
    /// Where the launch files, traces and run folders go.
    pub work_dir: PathBuf,
    /// The `ms3l` executable (it launches the sets and the floor's peer).
    pub ms3l: PathBuf,
}

/// One frame's journey (ns on CLOCK_MONOTONIC, µs where the decision reports durations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTimes {
    /// Camera frame sequence number.
    pub seq: u64,
    /// When the frame existed (rendering ended).
    pub captured_ns: u64,
    /// Rendering time before that (µs; 0 when unknown).
    pub render_us: f64,
    /// Frame stamp → inference took it (µs).
    pub wake_us: f64,
    /// Waiting for its depth map (µs).
    pub join_us: f64,
    /// The control step (µs).
    pub compute_us: f64,
    /// `base/cmd` published.
    pub cmd_ns: u64,
    /// The base driver received it.
    pub base_received_ns: u64,
    /// The base driver's write returned.
    pub written_ns: u64,
    /// The emulator read the bytes.
    pub read_ns: u64,
}

/// The stages of one frame (µs); they add up to `e2e_us`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stages {
    /// Transport and wake-up into inference.
    pub transport_us: f64,
    /// Depth join.
    pub join_us: f64,
    /// Control step.
    pub inference_us: f64,
    /// Rest of inference up to publishing `base/cmd`.
    pub inference_other_us: f64,
    /// `base/cmd` published → base driver received.
    pub base_wake_us: f64,
    /// Base driver: received → write returned.
    pub base_write_us: f64,
    /// Write returned → emulator read (pty, the emulator's wake-up).
    pub serial_us: f64,
    /// Frame stamp → emulator read.
    pub e2e_us: f64,
}

impl FrameTimes {
    /// The stages; `inference_other_us` is what remains of inference between the measured parts.
    pub fn stages(&self) -> Stages {
        let us = |a: u64, b: u64| (a as f64 - b as f64) / 1e3;
        let to_cmd = us(self.cmd_ns, self.captured_ns);
        Stages {
            transport_us: self.wake_us,
            join_us: self.join_us,
            inference_us: self.compute_us,
            inference_other_us: to_cmd - self.wake_us - self.join_us - self.compute_us,
            base_wake_us: us(self.base_received_ns, self.cmd_ns),
            base_write_us: us(self.written_ns, self.base_received_ns),
            serial_us: us(self.read_ns, self.written_ns),
            e2e_us: us(self.read_ns, self.captured_ns),
        }
    }
}

/// Percentiles of one quantity (µs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Dist {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
}

impl Dist {
    /// Of `values` (µs).
    pub fn of(values: impl Iterator<Item = f64>) -> Self {
        // Nanosecond integers so the percentile rule is the IPC benchmark's.
        let mut ns: Vec<u64> = values.map(|v| (v.max(0.0) * 1e3).round() as u64).collect();
        ns.sort_unstable();
        let q = |q: f64| percentile(&ns, q) as f64 / 1e3;
        Self { p50: q(0.5), p90: q(0.9), p99: q(0.99), p999: q(0.999), max: q(1.0) }
    }
}

/// One variant's result.
#[derive(Debug, Clone, Serialize)]
pub struct VariantResult {
    /// Variant name.
    pub name: &'static str,
    /// Frames measured (each with every stage).
    pub frames: usize,
    /// Frames the simulator published in the window that inference never decided on.
    pub dropped: u64,
    /// Decided frames whose command could not be matched to a write and a read.
    pub unmatched: usize,
    /// Per stage.
    pub e2e: Dist,
    /// Transport + wake-up into inference.
    pub transport: Dist,
    /// The control step.
    pub inference: Dist,
    /// `base/cmd` published → emulator read.
    pub to_emulator: Dist,
    /// End to end minus the control step: what the pipeline adds.
    pub overhead: Dist,
    /// Render time (reported apart; not in end to end).
    pub render: Dist,
    /// The per-frame stages (for the histogram and the self-check).
    #[serde(skip)]
    pub stages: Vec<Stages>,
    /// What the load beside the chain did (the ROS 2 bridge's CPU and what its client received).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub load: Option<String>,
}

impl VariantResult {
    /// Statistics of `frames` (in any order); `published` frames were in the window.
    pub fn from_frames(
        name: &'static str,
        frames: &[FrameTimes],
        published: u64,
        unmatched: usize,
    ) -> Self {
        let stages: Vec<Stages> = frames.iter().map(FrameTimes::stages).collect();
        let d = |f: fn(&Stages) -> f64| Dist::of(stages.iter().map(f));
        Self {
            name,
            frames: frames.len(),
            dropped: published.saturating_sub((frames.len() + unmatched) as u64),
            unmatched,
            e2e: d(|s| s.e2e_us),
            transport: d(|s| s.transport_us),
            inference: d(|s| s.inference_us),
            to_emulator: d(|s| s.base_wake_us + s.base_write_us + s.serial_us),
            overhead: d(|s| s.e2e_us - s.inference_us),
            render: Dist::of(frames.iter().map(|f| f.render_us)),
            stages,
            load: None,
        }
    }
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyReport {
    /// 64 B Unix-socket event wake-up p99 of this run (µs), as `ms3l bench ipc` measures it.
    pub floor_p99_us: f64,
    /// Its median (µs).
    pub floor_p50_us: f64,
    /// The same wake-up after the peer slept a 30 fps frame period between messages, as the
    /// pipeline's threads do (µs): (p50, p99). On CPUs that halt when idle it is several times
    /// the back-to-back floor.
    pub sleeping_floor_us: (f64, f64),
    /// Per variant.
    pub variants: Vec<VariantResult>,
}

/// Reads `ms3l-base --trace` lines: (frame_seq or −1, cmd stamp, received, written).
pub fn read_base_trace(path: &Path) -> Result<Vec<(i64, u64, u64, u64)>> {
    read_csv(path, |f| {
        let [seq, stamp, recv, written] = f else { return None };
        Some((seq.parse().ok()?, stamp.parse().ok()?, recv.parse().ok()?, written.parse().ok()?))
    })
}

/// Reads `ms3l-create2-emu --trace` lines: the read stamp of each Drive Direct.
pub fn read_emulator_trace(path: &Path) -> Result<Vec<u64>> {
    read_csv(path, |f| {
        let [read, _, _] = f else { return None };
        read.parse().ok()
    })
}

fn read_csv<T>(path: &Path, parse: impl Fn(&[&str]) -> Option<T>) -> Result<Vec<T>> {
    let file = std::fs::File::open(path).with_context(|| format!("open {}", path.display()))?;
    let mut out = vec![];
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let line = line.with_context(|| format!("read {}", path.display()))?;
        let fields: Vec<&str> = line.split(',').collect();
        match parse(&fields) {
            Some(v) => out.push(v),
            None => bail!("{}:{}: not a trace line: {line:?}", path.display(), i + 1),
        }
    }
    Ok(out)
}

/// Joins the decisions (by frame) with the two traces: the base driver's writes and the
/// emulator's reads are the same Drive Directs in the same order (the pty loses nothing).
/// Returns the frames with every stage and the number of decisions without a matched write.
pub fn join(
    decisions: &[(Header, PolicyDecision)],
    render_us: &BTreeMap<u64, u32>,
    base: &[(i64, u64, u64, u64)],
    reads: &[u64],
) -> (Vec<FrameTimes>, usize) {
    let mut by_frame: BTreeMap<u64, (u64, u64, u64, u64)> = BTreeMap::new();
    // The k-th command written is the k-th the emulator read, give or take a few at the ends: the
    // driver's first commands can go out before the emulator reads its pty (lost, as a UART drops
    // bytes nobody reads), and its last zero at shutdown is read but not traced by the driver. So
    // the pairing is shifted by the offset under which no frame's command is read before it was
    // written and the median write → read time is shortest (one frame off is 33 ms more).
    let offset = pairing_offset(base, reads);
    let frame_lines = (0..base.len()).filter(|&k| base[k].0 >= 0);
    for (k, j) in frame_lines.map(|k| (k, k as i64 + offset)) {
        let (seq, stamp, recv, written) = base[k];
        let Some(&read) = usize::try_from(j).ok().and_then(|j| reads.get(j)) else { continue };
        // A frame's command written twice (never, but a resend would be) counts once.
        by_frame.entry(seq as u64).or_insert((stamp, recv, written, read));
    }
    let mut frames = vec![];
    let mut unmatched = 0;
    for (h, d) in decisions {
        let Some((seq, captured)) = h.source_frame() else { continue };
        match by_frame.get(&seq) {
            Some(&(stamp, recv, written, read)) if stamp == h.stamp_ns => frames.push(FrameTimes {
                seq,
                captured_ns: captured,
                render_us: render_us.get(&seq).map_or(0.0, |&r| f64::from(r)),
                wake_us: f64::from(d.wake_us),
                join_us: f64::from(d.join_us),
                compute_us: f64::from(d.total_us),
                cmd_ns: h.stamp_ns,
                base_received_ns: recv,
                written_ns: written,
                read_ns: read,
            }),
            _ => unmatched += 1,
        }
    }
    (frames, unmatched)
}

#[cfg(test)]
mod join_tests {
    /// Two commands lost before the emulator listened and one extra zero read at shutdown: the
    /// pairing finds the shift (a plain zip would put every frame 66 ms late).
    #[test]
    fn the_pairing_survives_commands_lost_at_start_up() {
        let ms = 1_000_000u64;
        // Pre-frame zeros every 100 ms, then frames every 33 ms, each read 0.3 ms after it went out.
        let mut base: Vec<(i64, u64, u64, u64)> =
            (0..4).map(|k| (-1, 0, 0, k * 100 * ms)).collect();
        base.extend((0..50).map(|f| (f as i64, 0, 0, 400 * ms + f as u64 * 33 * ms)));
        let mut reads: Vec<u64> = base.iter().skip(2).map(|b| b.3 + 300_000).collect();
        reads.push(reads[reads.len() - 1] + 10 * ms);
        let frame_lines: Vec<usize> = (0..base.len()).filter(|&k| base[k].0 >= 0).collect();
        assert_eq!(frame_lines.len(), 50);
        // What join pairs, without decisions: the offset it picks gives 0.3 ms everywhere.
        let lag = |d: i64| -> Option<u64> {
            let mut worst = 0;
            for &k in &frame_lines {
                let read = *reads.get(usize::try_from(k as i64 + d).ok()?)?;
                worst = worst.max(read.checked_sub(base[k].3)?);
            }
            Some(worst)
        };
        assert_eq!(lag(-2), Some(300_000));
        assert!(lag(-1).is_some_and(|l| l > 30 * ms), "one off is a frame late");
        assert_eq!(lag(-3), None, "a read before its write rules an offset out");
        assert_eq!(super::pairing_offset(&base, &reads), -2);
    }
}

/// The shift of the emulator's reads against the driver's writes (see [`join`]).
fn pairing_offset(base: &[(i64, u64, u64, u64)], reads: &[u64]) -> i64 {
    let frame_lines: Vec<usize> = (0..base.len()).filter(|&k| base[k].0 >= 0).collect();
    let best = (-8i64..=8)
        .filter_map(|d| {
            let mut lags = Vec::with_capacity(frame_lines.len());
            for &k in &frame_lines {
                // A frame whose read is not in the trace (the run's last) is skipped, as `join`
                // skips it; one read before its write rules the shift out.
                let Some(&read) = usize::try_from(k as i64 + d).ok().and_then(|j| reads.get(j))
                else {
                    continue;
                };
                lags.push(read.checked_sub(base[k].3)?);
            }
            // Most frames must pair, or the shift only fits a remnant.
            if lags.is_empty() || lags.len() * 2 < frame_lines.len() {
                return None;
            }
            lags.sort_unstable();
            Some((lags[lags.len() / 2], d))
        })
        .min();
    match best {
        Some((_, d)) => {
            if d.abs() == 8 {
                tracing::warn!(
                    shift = d,
                    "driver and emulator traces paired at the edge of the search"
                );
            }
            d
        }
        None => {
            tracing::warn!(
                "no shift pairs the driver's and the emulator's traces; paired as written"
            );
            0
        }
    }
}

/// Decisions as received, with their headers.
type Decisions = Vec<(Header, PolicyDecision)>;

/// Collects `policy/decision` and `sim/truth` on a thread of its own.
struct Collector {
    decisions: Arc<Mutex<Decisions>>,
    render: Arc<Mutex<BTreeMap<u64, u32>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<()>>>,
}

impl Collector {
    fn start(prefix: &str) -> Result<Self> {
        let decisions = Arc::new(Mutex::new(Vec::new()));
        let render = Arc::new(Mutex::new(BTreeMap::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (d, r, s, prefix) =
            (decisions.clone(), render.clone(), stop.clone(), prefix.to_owned());
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || -> Result<()> {
            let ipc = Ipc::with_config("bench-latency", IpcConfig::with_prefix(&prefix)?)?;
            let decisions = ipc.subscriber::<PolicyDecision>(Delivery::Buffered(16))?;
            let truth = ipc.subscriber::<SimTruth>(Delivery::Buffered(16))?;
            let _ = ready_tx.send(());
            while !s.load(Ordering::Relaxed) {
                if let Some(x) = decisions.wait(Duration::from_millis(20))? {
                    lock(&d).push(x);
                    while let Some(x) = decisions.receive()? {
                        lock(&d).push(x);
                    }
                }
                while let Some((h, t)) = truth.receive()? {
                    if let Some((seq, _)) = h.source_frame() {
                        lock(&r).insert(seq, t.render_us);
                    }
                }
            }
            Ok(())
        });
        ready.recv().context("the collector thread did not start")?;
        Ok(Self { decisions, render, stop, thread: Some(thread) })
    }

    fn count(&self) -> usize {
        lock(&self.decisions).len()
    }

    fn finish(mut self) -> Result<(Decisions, BTreeMap<u64, u32>)> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().map_err(|_| anyhow::anyhow!("collector panicked"))??;
        }
        Ok((std::mem::take(&mut *lock(&self.decisions)), std::mem::take(&mut *lock(&self.render))))
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Removes a folder when dropped.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Where the copying variant's sockets go: a short path (a socket address holds 107 bytes, the
/// work folder may be deep).
fn socket_dir() -> PathBuf {
    std::env::temp_dir().join(format!("ms3l-lat-{}", std::process::id()))
}

/// The launch file of a variant (`port`: the visualizer's).
fn launch_file(variant: Variant, config: &LatencyConfig, dir: &Path, port: u16) -> String {
    let link = dir.join("create2");
    let q = |p: &Path| p.display().to_string().replace('\\', "\\\\").replace('"', "\\\"");
    // The copying variant's frames go over sockets; the simulator is ready at its first frame's
    // truth (no `camera/left` in shared memory then).
    let (sim_extra, inference_extra, sim_ready) = match variant {
        Variant::Copying => {
            let uds = format!(r#", "--camera-uds", "{}""#, q(&socket_dir()));
            (uds.clone(), uds, "sim/truth")
        }
        _ => (String::new(), String::new(), "camera/left"),
    };
    let mut text = format!(
        r#"[launch]
name = "latency-{name}"

[[process]]
name = "create2"
command = "ms3l-create2-emu"
args = ["--link", "{link}", "--trace", "{emu}"]
priority = "realtime"

[[process]]
name = "base"
command = "ms3l-base"
args = ["--port", "{link}", "--trace", "{base}"]
priority = "realtime"
after = ["create2"]
ready = {{ topic = "base/state" }}

[[process]]
name = "sim"
command = "ms3l-sim"
args = ["--realtime", "--no-base-state", "--scene", "hallway", "--width", "{w}", "--height", "{h}", "--mode", "teleop"{sim_extra}]
priority = "realtime"
after = ["base"]
ready = {{ topic = "{sim_ready}" }}

[[process]]
name = "inference"
command = "ms3l-inference"
args = ["--preset", "quick", "--mode", "teleop", "--spin-us", "{spin}"{inference_extra}]
priority = "realtime"
after = ["sim"]
ready = {{ topic = "policy/decision" }}
"#,
        name = variant.name(),
        link = q(&link),
        emu = q(&dir.join("emulator.csv")),
        base = q(&dir.join("base.csv")),
        w = config.width,
        h = config.height,
        spin = config.spin_us,
    );
    match variant {
        Variant::Idle | Variant::Copying | Variant::IdleAgain => {}
        Variant::Ros2 => text.push_str(&format!(
            r#"
[[process]]
name = "ros2"
command = "ms3l-ros2"
args = ["--domain", "{domain}", "--localhost-only", "--image-hz", "10"]
after = ["inference"]
"#,
            domain = loads::ros2_domain()
        )),
        Variant::Uplink => text.push_str(&format!(
            r#"
[[process]]
name = "recorder"
command = "ms3l-recorder"
args = ["--preset", "quick", "--scene", "hallway", "--dataset", "datasets/live", "--rotate-s", "5"]
after = ["inference"]
ready = {{ topic = "recorder/status" }}

[[process]]
name = "uplink"
command = "ms3l-uplink"
args = ["--robot", "bench", "--store-config", "{store}", "--zenoh-listen", "tcp/127.0.0.1:{zenoh}", "--every-s", "1"]
after = ["recorder"]
"#,
            store = q(&dir.join("store.toml")),
            zenoh = free_port().unwrap_or(7447),
        )),
        // Into D_n⁰'s place, so the trainer variant trains on it.
        Variant::Recorder => text.push_str(
            r#"
[[process]]
name = "recorder"
command = "ms3l-recorder"
args = ["--preset", "quick", "--scene", "hallway", "--dataset", "datasets/dn-0000"]
after = ["inference"]
ready = { topic = "recorder/status" }
"#,
        ),
        Variant::Trainer => text.push_str(&format!(
            r#"
[[process]]
name = "trainer"
command = "ms3l-trainer"
args = ["--preset", "quick", "--device", "cpu", "--run-dir", "{run}"]
priority = "background"
after = ["inference"]
ready = {{ topic = "trainer/status" }}
"#,
            run = q(&trainer_run_dir(config)),
        )),
        Variant::Visualizer => text.push_str(&format!(
            r#"
[[process]]
name = "visualizer"
command = "ms3l-visualizer"
args = ["--port", "{port}"]
after = ["inference"]
"#
        )),
    }
    text
}

/// The recorder variant's run folder: its D_n⁰ (and the same data as D_r) is what the trainer
/// variant trains on, and where its models go.
fn trainer_run_dir(config: &LatencyConfig) -> PathBuf {
    config.work_dir.join(Variant::Recorder.name()).join("run")
}

/// Stops the launcher (SIGINT, as Ctrl-C) and waits for it.
fn stop_launch(child: &mut Child) -> Result<()> {
    let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(status) = child.try_wait()? {
            ensure!(status.success(), "the launch ended with {status}");
            return Ok(());
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            bail!("the launch did not stop within 30 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs one variant and measures it.
pub fn run_variant(variant: Variant, config: &LatencyConfig) -> Result<VariantResult> {
    let dir = config.work_dir.join(variant.name());
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    let file = dir.join("set.toml");
    let port = free_port()?;
    // The uplink's store, and its backlog: the recorder variant's episodes, four times over.
    let s3 = match variant {
        Variant::Uplink => {
            let server = loads::S3Server::start(&config.ms3l, &dir)?;
            let from = trainer_run_dir(config).join("datasets/dn-0000");
            ensure!(
                from.is_dir(),
                "the uplink variant uploads the recorder variant's dataset: run `recorder` before it"
            );
            for k in 1..=4 {
                let to = dir.join("run/datasets").join(format!("backlog-{k}"));
                std::fs::create_dir_all(&to)?;
                for entry in std::fs::read_dir(&from)? {
                    let entry = entry?;
                    std::fs::copy(entry.path(), to.join(entry.file_name()))?;
                }
            }
            Some(server)
        }
        _ => None,
    };
    std::fs::write(&file, launch_file(variant, config, &dir, port))?;
    let prefix = format!("ms3l_lat_{}_{}_", variant.name(), std::process::id());
    if variant == Variant::Trainer {
        let data = trainer_run_dir(config).join("datasets");
        ensure!(
            data.join("dn-0000").is_dir(),
            "the trainer variant trains on the recorder variant's dataset: run `recorder` before it"
        );
        // D_r: the same frames (the load is what matters here, not the recording policy).
        let dr = data.join("dr");
        if !dr.exists() {
            std::os::unix::fs::symlink("dn-0000", &dr).context("link D_r to D_n⁰")?;
        }
    }
    // The copying variant's sockets go however the run ends.
    let _sockets = (variant == Variant::Copying).then(|| RemoveOnDrop(socket_dir()));
    let collector = Collector::start(&prefix)?;
    let log = std::fs::File::create(dir.join("launch.log"))?;
    let mut child = Command::new(&config.ms3l)
        .arg("launch")
        .arg(&file)
        .arg("--run-dir")
        .arg(dir.join("run"))
        .arg("--prefix")
        .arg(&prefix)
        .env("RUST_LOG", "warn,ms3l=info")
        .stdout(log.try_clone()?)
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()
        .context("start `ms3l launch`")?;
    let trainer_stop = Arc::new(AtomicBool::new(false));
    let trainer = (variant == Variant::Trainer).then(|| {
        let (p, r, s) = (prefix.clone(), trainer_run_dir(config), trainer_stop.clone());
        std::thread::spawn(move || keep_training(p, r, s))
    });
    let client_stop = Arc::new(AtomicBool::new(false));
    let client = (variant == Variant::Visualizer).then(|| {
        let s = client_stop.clone();
        std::thread::spawn(move || watch_visualizer(port, s))
    });
    let ros2 = match variant {
        Variant::Ros2 => Some(loads::Ros2Client::start(&config.ms3l)?),
        _ => None,
    };
    let want = config.warmup + config.frames;
    // 30 fps plus start-up (libtorch, the first frames) with room for a slow machine.
    let deadline =
        Instant::now() + Duration::from_secs(60) + Duration::from_millis(80 * want as u64);
    while collector.count() < want + 5 {
        if let Some(status) = child.try_wait()? {
            bail!(
                "the {} set ended early ({status}); see {}",
                variant.name(),
                dir.join("launch.log").display()
            );
        }
        if Instant::now() > deadline {
            let _ = stop_launch(&mut child);
            bail!(
                "{} decisions of {want} in time; see {}",
                collector.count(),
                dir.join("launch.log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // The harness's nodes go before the launcher removes the domain's files.
    let (decisions, render) = collector.finish()?;
    trainer_stop.store(true, Ordering::Relaxed);
    if let Some(t) = trainer {
        let requests = t.join().map_err(|_| anyhow::anyhow!("trainer driver panicked"))??;
        tracing::info!(requests, "trainer asked to train");
    }
    client_stop.store(true, Ordering::Relaxed);
    if let Some(c) = client {
        let (messages, bytes) = c.join().map_err(|_| anyhow::anyhow!("client panicked"))??;
        tracing::info!(messages, mib = bytes as f64 / 1048576.0, "the Foxglove client received");
        ensure!(messages > 0, "the Foxglove client received nothing from the visualizer");
    }
    let load = match (ros2, s3) {
        (Some(client), _) => Some(client.finish(&dir.join("launch.log"))?),
        (None, Some(server)) => Some(server.finish(&dir.join("launch.log"), &dir.join("run"))?),
        (None, None) => None,
    };
    stop_launch(&mut child)?;
    let base = read_base_trace(&dir.join("base.csv"))?;
    let reads = read_emulator_trace(&dir.join("emulator.csv"))?;
    // The window: `frames` decisions after the warm-up.
    let mut decisions = decisions;
    decisions.sort_by_key(|(h, _)| h.frame_seq);
    let window: Vec<_> = decisions.into_iter().skip(config.warmup).take(config.frames).collect();
    let (first, last) = match (window.first(), window.last()) {
        (Some(a), Some(b)) => (a.0.frame_seq, b.0.frame_seq),
        _ => bail!("no decisions"),
    };
    let (frames, unmatched) = join(&window, &render, &base, &reads);
    let mut result =
        VariantResult::from_frames(variant.name(), &frames, last - first + 1, unmatched);
    result.load = load;
    Ok(result)
}

/// The wake-up floor of this machine now: 64 B over a Unix socket, event wake-up, as
/// `ms3l bench ipc` measures it, with `gap` between round trips. Returns (p50, p99) in µs.
pub fn floor(config: &LatencyConfig, samples: usize, gap: Duration) -> Result<(f64, f64)> {
    let bench = BenchConfig {
        samples,
        warmup: samples / 10,
        payloads: vec![64],
        transports: vec![Transport::Uds],
        wakes: vec![Wake::Event],
        pin: true,
        gap_us: gap.as_micros() as u64,
    };
    let mut peer = Command::new(&config.ms3l);
    peer.args(["bench", "ipc-peer"]);
    let cells = ipc::run(&bench, peer, |_| {})?;
    let cell = cells.first().context("the floor measured nothing")?;
    Ok((cell.p50_us, cell.p99_us))
}

/// Runs the floor and every variant.
pub fn run(config: &LatencyConfig, mut progress: impl FnMut(&str)) -> Result<LatencyReport> {
    let (floor_p50_us, floor_p99_us) =
        floor(config, config.floor_samples, Duration::ZERO).context("wake-up floor")?;
    progress(&format!(
        "floor: 64 B Unix-socket wake-up p50 {floor_p50_us:.1} µs, p99 {floor_p99_us:.1} µs"
    ));
    // A tenth of the samples: each waits a frame period.
    let sleeping_floor_us =
        floor(config, (config.floor_samples / 10).max(20), Duration::from_nanos(33_333_333))
            .context("wake-up floor after a frame period of sleep")?;
    progress(&format!(
        "the same after 33 ms of sleep: p50 {:.1} µs, p99 {:.1} µs",
        sleeping_floor_us.0, sleeping_floor_us.1
    ));
    let mut variants = vec![];
    for &v in &config.variants {
        let r = run_variant(v, config).with_context(|| format!("variant {}", v.name()))?;
        progress(&format!(
            "{}: {} frames, {} dropped, e2e p50 {:.2} ms p99 {:.2} ms",
            r.name,
            r.frames,
            r.dropped,
            r.e2e.p50 / 1e3,
            r.e2e.p99 / 1e3
        ));
        variants.push(r);
    }
    Ok(LatencyReport { floor_p99_us, floor_p50_us, sleeping_floor_us, variants })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u64) -> FrameTimes {
        FrameTimes {
            seq,
            captured_ns: 1_000_000,
            render_us: 900.0,
            wake_us: 40.0,
            join_us: 10.0,
            compute_us: 2_000.0,
            cmd_ns: 1_000_000 + 2_100_000,
            base_received_ns: 1_000_000 + 2_150_000,
            written_ns: 1_000_000 + 2_170_000,
            read_ns: 1_000_000 + 2_230_000,
        }
    }

    #[test]
    fn stages_add_up_to_end_to_end() {
        let s = frame(0).stages();
        let sum = s.transport_us
            + s.join_us
            + s.inference_us
            + s.inference_other_us
            + s.base_wake_us
            + s.base_write_us
            + s.serial_us;
        assert!((sum - s.e2e_us).abs() < 1e-9, "{s:?}");
        assert_eq!((s.e2e_us, s.inference_other_us, s.serial_us), (2_230.0, 50.0, 60.0));
    }

    #[test]
    fn traces_join_in_order_and_misses_are_counted() {
        let header = |seq: u64, stamp: u64| {
            let mut h = Header { stamp_ns: stamp, ..Header::default() };
            h.derive_from_frame(&Header { seq, stamp_ns: 10, ..Header::default() });
            h
        };
        let decisions: Vec<_> =
            (0..3).map(|s| (header(s, 100 + s), PolicyDecision::default())).collect();
        // A start-up write (−1), frames 0 and 2; frame 1's command never written.
        let base = vec![(-1, 0, 0, 5), (0, 100, 101, 102), (2, 102, 103, 104)];
        let reads = vec![6, 110, 120];
        let (frames, unmatched) = join(&decisions, &BTreeMap::new(), &base, &reads);
        assert_eq!(unmatched, 1);
        assert_eq!(
            frames.iter().map(|f| (f.seq, f.read_ns)).collect::<Vec<_>>(),
            [(0, 110), (2, 120)]
        );
        let r = VariantResult::from_frames("idle", &frames, 4, unmatched);
        assert_eq!((r.frames, r.dropped), (2, 1));
    }
}

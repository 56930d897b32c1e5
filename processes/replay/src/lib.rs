//! `ms3l replay`: republishes a full log (`ms3l-recorder --full`) on the live topics, so the rest
//! of the pipeline (inference, recorder, visualizer) runs on recorded data as if the robot or the
//! simulator were there.
//!
//! # Stamps, sequence numbers and frame links
//!
//! Every sample keeps its recorded `Header` except three things:
//!
//! - `stamp_ns` and `frame_stamp_ns` are shifted by one offset per pass, `offset = now − (log
//!   time of the pass's first sample)` (plus a few milliseconds of lead), logged at the start of
//!   each pass and reported in the summary. One offset for everything, rather than "now" at each
//!   publish, keeps the recorded spacing between samples exact: inference ages its sonar, base
//!   state and tele-op readings against the frame's stamp, so a per-sample "now" would make its
//!   decisions depend on how fast the replay ran. In `recorded` pace a sample goes out when its
//!   shifted stamp comes round, so its stamp is "now" within the sleep's jitter; `lockstep` never
//!   publishes before that moment either (stamps never lie in the future), and falls behind it
//!   when inference is slower than the recording.
//! - `seq` is assigned by each replay publisher (from 0, +1 per sample), as for any publisher.
//! - `frame_seq` of a sample derived from a camera frame (depth map, base state, truth) is
//!   rewritten to the sequence number the replayed `camera/left` frame got, so joins by frame
//!   (`FrameJoin`, the recorder's decision → frame match) work on the replay. A sample whose
//!   frame is not in the log (lost by the recorder, or `camera/left` not replayed) is sent with
//!   `HAS_FRAME` cleared and counted as `unlinked`: a stale number could name another frame.
//!
//! `sim_time_ns` and the flags stay as recorded (inference ages simulated readings on simulated
//! time, which therefore replays exactly). With `--loop`, each later pass moves simulated time on
//! by the passes before it, so a simulated clock keeps increasing like the monotonic one.
//!
//! # Paces
//!
//! - `recorded`: every sample at its recorded gap, by an absolute-deadline sleep on
//!   CLOCK_MONOTONIC (no drift accumulates, no busy loop).
//! - `lockstep`: a camera frame goes out with everything logged up to it (and the samples derived
//!   from it that the recorder wrote after it, such as its depth map), those first and the frame
//!   last; then the replay waits until `policy/decision` reports a decision on that frame, or
//!   fails after `lockstep_timeout` naming the frame. Given the same log, inference then sees the
//!   same inputs for every frame, so its decisions are reproducible.

pub mod cli;

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use ms3l_formats::full::{FullLogReader, LoggedSample, SampleKind};
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{ImagePublisher, Ipc, Message, Publisher, Subscriber, monotonic_ns, shutdown};
use ms3l_schemas::*;
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_nanosleep};

/// How fast the log is played.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// The recorded gaps between samples, on the wall clock.
    Recorded,
    /// Frame by frame, each released only once inference decided the one before.
    Lockstep,
}

/// Topics replayed unless others are asked for: what the sensors and the operator produce.
/// `base/cmd` and `policy/decision` are left out: inference produces them live.
pub const DEFAULT_TOPICS: [&str; 6] = [
    topics::CAMERA_LEFT.name,
    topics::CAMERA_DEPTH.name,
    topics::ULTRASONIC_RANGES.name,
    topics::BASE_STATE.name,
    topics::TELEOP_CMD.name,
    topics::SIM_TRUTH.name,
];

/// Simulated time between two passes of `--loop`: one frame at 30 fps.
const PASS_GAP_NS: u64 = 33_333_333;
/// How far ahead of "now" the first sample of a pass is scheduled, so it is not late already.
const LEAD_NS: u64 = 20_000_000;

/// What to replay and how.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// A full-log file or a folder of them.
    pub log: PathBuf,
    /// Recorded gaps or lockstep with inference.
    pub pace: Pace,
    /// Live topics to republish (service names).
    pub topics: Vec<String>,
    /// Longest wait for the decision on a frame (lockstep).
    pub lockstep_timeout: Duration,
    /// Start again at the end, until SIGINT/SIGTERM.
    pub repeat: bool,
}

/// A file that was cut short, as the summary reports it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct CutReport {
    /// The file.
    pub file: String,
    /// Bytes that could not be read.
    pub unreadable_bytes: u64,
    /// Frames lost at the cut.
    pub lost_frames: u64,
}

/// What a replay did (printed as one JSON line by `ms3l replay`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReplaySummary {
    /// The pace.
    pub pace: Pace,
    /// Samples published per topic.
    pub samples: BTreeMap<String, u64>,
    /// `camera/left` frames published.
    pub frames: u64,
    /// Frames inference decided on (lockstep; 0 in recorded pace, where nothing waits).
    pub decided: u64,
    /// Wall time of the replay (s).
    pub seconds: f64,
    /// Passes through the log (more than one with `--loop`).
    pub passes: u64,
    /// Stamp shift of the first pass: replayed stamp = recorded stamp + offset (ns).
    pub offset_ns: i64,
    /// Samples whose camera frame was not replayed (sent without a frame link).
    pub unlinked: u64,
    /// Samples in the log on topics not replayed.
    pub skipped: BTreeMap<String, u64>,
    /// Files cut short (first pass).
    pub cut: Vec<CutReport>,
    /// Stopped by SIGINT/SIGTERM before the end.
    pub interrupted: bool,
}

/// Every topic a full log can hold.
fn known_topics() -> Vec<&'static str> {
    let mut all: Vec<&'static str> = topics::IMAGE_TOPICS.iter().map(|t| t.name).collect();
    all.extend(topics::MESSAGE_TOPICS.iter().map(|(t, _)| t.name));
    all
}

/// Sends a message given as its recorded payload bytes.
trait RawPort {
    fn send_raw(&self, header: Header, payload: &[u8]) -> Result<Header>;
}

impl<M: Message> RawPort for Publisher<M> {
    fn send_raw(&self, header: Header, payload: &[u8]) -> Result<Header> {
        if payload.len() != size_of::<M>() {
            bail!(
                "{}: a logged payload of {} bytes is not a {}-byte {}",
                self.topic().name,
                payload.len(),
                size_of::<M>(),
                std::any::type_name::<M>()
            );
        }
        let msg: M = bytemuck::pod_read_unaligned(payload);
        Ok(self.publish(header, &msg)?)
    }
}

/// The publisher of a fixed-size topic, by service name.
fn message_port(ipc: &Ipc, topic: &str) -> Result<Option<Box<dyn RawPort>>> {
    macro_rules! ports {
        ($($ty:ty),+ $(,)?) => {
            $(if topic == <$ty as Message>::TOPIC.name {
                let port = ipc.publisher::<$ty>().with_context(|| format!("publisher on {topic}"))?;
                return Ok(Some(Box::new(port)));
            })+
        };
    }
    ms3l_ipc::for_each_message_type!(ports);
    Ok(None)
}

/// A logged sample on its way out.
struct Pending {
    sample: LoggedSample,
    /// The recorded header.
    header: Header,
    /// For a `camera/left` frame: the `seq` its replay publisher will give it.
    new_seq: Option<u64>,
}

/// The log read a little ahead: through the second camera frame after the head, so the samples
/// around a frame (and those derived from it) are known before it goes out.
struct Lookahead {
    reader: FullLogReader,
    ahead: VecDeque<Pending>,
    frames_ahead: usize,
    selected: HashSet<String>,
    skipped: BTreeMap<String, u64>,
}

impl Lookahead {
    fn fill(&mut self, state: &mut FrameMap) -> Result<()> {
        while self.frames_ahead < 2 {
            let Some(next) = self.reader.next() else { return Ok(()) };
            let sample = next.context("reading the log")?;
            if !self.selected.contains(&sample.topic) {
                *self.skipped.entry(sample.topic).or_default() += 1;
                continue;
            }
            let header = sample
                .header()
                .ok_or_else(|| anyhow!("{}: a sample without a header", sample.topic))?;
            let new_seq = (sample.topic == topics::CAMERA_LEFT.name).then(|| {
                let seq = state.next_seq;
                state.next_seq += 1;
                // The newest frame with this number wins: a camera that restarted during the
                // recording numbers from 0 again, and its derived samples follow its frames.
                state.frames.insert(header.seq, seq);
                self.frames_ahead += 1;
                seq
            });
            self.ahead.push_back(Pending { sample, header, new_seq });
        }
        Ok(())
    }

    fn pop(&mut self) -> Option<Pending> {
        let p = self.ahead.pop_front()?;
        if p.new_seq.is_some() {
            self.frames_ahead -= 1;
        }
        Some(p)
    }
}

/// Recorded `camera/left` seq → replayed seq.
#[derive(Default)]
struct FrameMap {
    frames: HashMap<u64, u64>,
    next_seq: u64,
}

/// The replay's ports and clocks.
struct Replay<'a> {
    ipc: &'a Ipc,
    config: &'a ReplayConfig,
    ports: HashMap<String, Box<dyn RawPort>>,
    images: HashMap<String, ImagePublisher>,
    decisions: Option<Subscriber<PolicyDecision>>,
    map: FrameMap,
    /// Stamp shift of the current pass (ns).
    offset: i128,
    /// Simulated-time shift of the current pass (ns).
    sim_shift: u64,
    /// Largest recorded simulated time of the current pass.
    max_sim: u64,
    /// Largest stamp published (replayed clock).
    last_stamp: u64,
    summary: ReplaySummary,
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns`; false when a stop was requested first.
fn sleep_until(deadline_ns: u64) -> bool {
    loop {
        if shutdown::requested() {
            return false;
        }
        let now = monotonic_ns();
        if now >= deadline_ns {
            return true;
        }
        // Absolute deadlines: a late wake-up does not push every later sample back. At most
        // 200 ms per call, so a stop request is seen promptly even if its signal went elsewhere.
        let target = deadline_ns.min(now + 200_000_000);
        let ts = TimeSpec::from(Duration::from_nanos(target));
        // An early return (EINTR) only shortens this wait; the loop checks the clock again.
        let _ = clock_nanosleep(ClockId::CLOCK_MONOTONIC, ClockNanosleepFlags::TIMER_ABSTIME, &ts);
    }
}

impl Replay<'_> {
    fn shift(&self, stamp: u64) -> u64 {
        (stamp as i128 + self.offset).clamp(0, u64::MAX as i128) as u64
    }

    /// The header as replayed: stamps shifted, frame link remapped (see the module doc).
    fn rewrite(&mut self, recorded: &Header) -> Header {
        let mut h = *recorded;
        h.stamp_ns = self.shift(h.stamp_ns);
        if h.flags & Header::HAS_FRAME != 0 {
            h.frame_stamp_ns = self.shift(h.frame_stamp_ns);
            match self.map.frames.get(&h.frame_seq) {
                Some(&seq) => h.frame_seq = seq,
                None => {
                    h.flags &= !Header::HAS_FRAME;
                    h.frame_seq = 0;
                    self.summary.unlinked += 1;
                }
            }
        }
        if h.flags & Header::SIMULATED != 0 {
            self.max_sim = self.max_sim.max(h.sim_time_ns);
            h.sim_time_ns = h.sim_time_ns.saturating_add(self.sim_shift);
        }
        h
    }

    fn publish(&mut self, p: &Pending) -> Result<()> {
        let header = self.rewrite(&p.header);
        let topic = p.sample.topic.as_str();
        match p.sample.kind {
            SampleKind::Image => {
                let (image, pixels) = p
                    .sample
                    .image()
                    .ok_or_else(|| anyhow!("{topic}: an image sample without its header"))?;
                let encoding = image.encoding().with_context(|| format!("{topic} frame"))?;
                let row = (image.width * encoding.bytes_per_pixel()) as usize;
                if !self.images.contains_key(topic) {
                    // Sized by the first frame: a log keeps one camera mode.
                    let spec = *topics::IMAGE_TOPICS
                        .iter()
                        .find(|t| t.name == topic)
                        .ok_or_else(|| anyhow!("{topic} is not an image topic"))?;
                    let publisher = self
                        .ipc
                        .image_publisher(spec, row * image.height as usize)
                        .with_context(|| format!("image publisher on {topic}"))?;
                    self.images.insert(topic.to_string(), publisher);
                }
                let publisher =
                    self.images.get(topic).ok_or_else(|| anyhow!("no publisher on {topic}"))?;
                let mut loan = publisher
                    .loan(header, image.width, image.height, encoding)
                    .with_context(|| format!("{topic}: frame {} of the log", p.header.seq))?;
                let out = loan.pixels_mut();
                let stride = image.stride_bytes as usize;
                if stride == row {
                    out.copy_from_slice(&pixels[..out.len()]);
                } else {
                    // A padded recording is sent tightly packed (what `loan` gives).
                    for (dst, src) in out.chunks_exact_mut(row).zip(pixels.chunks(stride)) {
                        dst.copy_from_slice(&src[..row]);
                    }
                }
                let sent = loan.send().with_context(|| format!("{topic}: send"))?;
                if let Some(want) = p.new_seq
                    && sent.header.seq != want
                {
                    bail!("{topic}: the frame went out as seq {}, not {want}", sent.header.seq);
                }
            }
            SampleKind::Message => {
                let port =
                    self.ports.get(topic).ok_or_else(|| anyhow!("no publisher on {topic}"))?;
                port.send_raw(header, p.sample.payload())?;
            }
        }
        self.last_stamp = self.last_stamp.max(header.stamp_ns);
        *self.summary.samples.entry(topic.to_string()).or_default() += 1;
        if p.new_seq.is_some() {
            self.summary.frames += 1;
        }
        Ok(())
    }

    /// Waits for the decision on replayed frame `seq`; false when a stop was requested.
    fn wait_for_decision(&self, frame: &Pending, seq: u64) -> Result<bool> {
        let decisions = self.decisions.as_ref().ok_or_else(|| anyhow!("no decision subscriber"))?;
        let deadline = Instant::now() + self.config.lockstep_timeout;
        loop {
            if shutdown::requested() {
                return Ok(false);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                bail!(
                    "frame {} of the log (logged at {} ns, replayed as camera/left seq {seq}): no \
                     policy/decision on it within {} ms; is ms3l-inference running with \
                     MS3L_IPC_PREFIX={}?",
                    frame.header.seq,
                    frame.sample.log_time_ns,
                    self.config.lockstep_timeout.as_millis(),
                    self.ipc.config().prefix()
                );
            }
            // Decisions on earlier frames (a slow consumer's leftovers) are passed over.
            if let Some((h, _)) = decisions.wait(left.min(Duration::from_millis(100)))?
                && h.source_frame().is_some_and(|(s, _)| s == seq)
            {
                return Ok(true);
            }
        }
    }

    /// One pass through the log; false when a stop was requested.
    fn pass(&mut self, pass: u64) -> Result<bool> {
        let reader = FullLogReader::open(&self.config.log)?;
        let mut look = Lookahead {
            reader,
            ahead: VecDeque::new(),
            frames_ahead: 0,
            selected: self.config.topics.iter().cloned().collect(),
            skipped: BTreeMap::new(),
        };
        self.map.frames.clear();
        look.fill(&mut self.map)?;
        let Some(first) = look.ahead.front().map(|p| p.sample.log_time_ns) else {
            bail!("{}: no samples on the topics to replay", self.config.log.display());
        };
        // The pass starts a little ahead of now, and after everything the last pass sent.
        let start = (monotonic_ns() + LEAD_NS).max(self.last_stamp + PASS_GAP_NS);
        self.offset = start as i128 - first as i128;
        if pass == 0 {
            self.summary.offset_ns = self.offset.clamp(i64::MIN as i128, i64::MAX as i128) as i64;
        }
        tracing::info!(pass, offset_ns = %self.offset, "replay: stamps = recorded + offset");
        let go_on = match self.config.pace {
            Pace::Recorded => self.recorded(&mut look)?,
            Pace::Lockstep => self.lockstep(&mut look)?,
        };
        if pass == 0 {
            self.summary.skipped = look.skipped;
            self.summary.cut = look
                .reader
                .cuts()
                .iter()
                .map(|c| CutReport {
                    file: c.path.display().to_string(),
                    unreadable_bytes: c.unreadable_bytes,
                    lost_frames: c.lost_frames,
                })
                .collect();
        }
        self.summary.passes += 1;
        if self.max_sim > 0 {
            self.sim_shift = self.sim_shift.saturating_add(self.max_sim + PASS_GAP_NS);
            self.max_sim = 0;
        }
        Ok(go_on)
    }

    fn recorded(&mut self, look: &mut Lookahead) -> Result<bool> {
        loop {
            look.fill(&mut self.map)?;
            let Some(p) = look.pop() else { return Ok(true) };
            if !sleep_until(self.shift(p.sample.log_time_ns)) {
                return Ok(false);
            }
            self.publish(&p)?;
        }
    }

    fn lockstep(&mut self, look: &mut Lookahead) -> Result<bool> {
        loop {
            look.fill(&mut self.map)?;
            if look.ahead.is_empty() {
                return Ok(true);
            }
            let Some(at) = look.ahead.iter().position(|p| p.new_seq.is_some()) else {
                // No frame left: what follows the last one goes out at its recorded gaps.
                return self.recorded(look);
            };
            let mut group: Vec<Pending> = Vec::new();
            for _ in 0..at {
                group.extend(look.pop());
            }
            let frame = look.pop().ok_or_else(|| anyhow!("the frame vanished from the queue"))?;
            let (frame_time, frame_seq) = (frame.sample.log_time_ns, frame.header.seq);
            // The samples after the frame that belong with it: logged at its time or derived from
            // it. A topic stays in order: once one of its samples waits for a later frame, the
            // ones after it wait too.
            let mut waiting: HashSet<String> = HashSet::new();
            let mut i = 0;
            while let Some(p) = look.ahead.get(i) {
                if p.new_seq.is_some() {
                    break;
                }
                let derived = p.header.source_frame().is_some_and(|(s, _)| s == frame_seq);
                if !waiting.contains(&p.sample.topic)
                    && (p.sample.log_time_ns <= frame_time || derived)
                {
                    group.extend(look.ahead.remove(i));
                } else {
                    waiting.insert(p.sample.topic.clone());
                    i += 1;
                }
            }
            // Never ahead of the recorded timeline: no stamp goes out before its time.
            let due = group.iter().map(|p| p.sample.log_time_ns).fold(frame_time, u64::max);
            if !sleep_until(self.shift(due)) {
                return Ok(false);
            }
            // Everything the frame is decided with is in its subscribers' queues before the
            // frame wakes them.
            for p in &group {
                self.publish(p)?;
            }
            self.publish(&frame)?;
            let seq = frame.new_seq.ok_or_else(|| anyhow!("a frame without its replay seq"))?;
            if !self.wait_for_decision(&frame, seq)? {
                return Ok(false);
            }
            self.summary.decided += 1;
        }
    }
}

/// Checks the configuration and every file of the log (format, version) without touching the
/// IPC domain: what `run` refuses, refused before a node or port exists.
pub fn check(config: &ReplayConfig) -> Result<()> {
    let known = known_topics();
    for t in &config.topics {
        if !known.contains(&t.as_str()) {
            bail!("--topics: unknown topic {t:?} (known: {})", known.join(", "));
        }
    }
    if config.pace == Pace::Lockstep {
        if !config.topics.iter().any(|t| t == topics::CAMERA_LEFT.name) {
            bail!("--pace lockstep needs camera/left among the replayed topics");
        }
        if config.topics.iter().any(|t| t == topics::POLICY_DECISION.name) {
            bail!("--pace lockstep waits for inference's policy/decision: do not replay it");
        }
    }
    FullLogReader::open(&config.log)?;
    Ok(())
}

/// Replays `config.log` on `ipc`'s domain until the end (or, with `repeat`, until SIGINT/SIGTERM).
pub fn run(ipc: &Ipc, config: &ReplayConfig) -> Result<ReplaySummary> {
    check(config)?;
    let mut ports = HashMap::new();
    for t in &config.topics {
        if let Some(port) = message_port(ipc, t)? {
            ports.insert(t.clone(), port);
        }
    }
    // Subscribed before the first frame goes out, so no decision can be missed.
    let decisions = match config.pace {
        Pace::Lockstep => Some(
            ipc.subscriber::<PolicyDecision>(Delivery::Buffered(16))
                .context("subscribing to policy/decision")?,
        ),
        Pace::Recorded => None,
    };
    let mut replay = Replay {
        ipc,
        config,
        ports,
        images: HashMap::new(),
        decisions,
        map: FrameMap::default(),
        offset: 0,
        sim_shift: 0,
        max_sim: 0,
        last_stamp: 0,
        summary: ReplaySummary {
            pace: config.pace,
            samples: BTreeMap::new(),
            frames: 0,
            decided: 0,
            seconds: 0.0,
            passes: 0,
            offset_ns: 0,
            unlinked: 0,
            skipped: BTreeMap::new(),
            cut: Vec::new(),
            interrupted: false,
        },
    };
    let started = Instant::now();
    let mut pass = 0;
    loop {
        if !replay.pass(pass)? {
            replay.summary.interrupted = true;
            break;
        }
        pass += 1;
        if !config.repeat || shutdown::requested() {
            replay.summary.interrupted = shutdown::requested();
            break;
        }
    }
    replay.summary.seconds = started.elapsed().as_secs_f64();
    Ok(replay.summary)
}

//! `ms3l-recorder`: writes the frames inference decided to keep into MCAP datasets. Every
//! `camera/left` frame (and its depth map) is brought to the network's input size as it arrives;
//! each `policy/decision` that says recorded takes its frame and label from there. Compression and
//! disk writes happen on a writer thread; a writer that falls behind loses frames (counted), it
//! never slows the receiving thread or any publisher.
//!
//! Episodes: `run/control` starts and stops them (the dataset folder comes with the start); with
//! `--dataset` an episode is also opened at start-up, for a launch without an executor. On stop,
//! the decisions of frames already received are still written before the file is closed.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_formats::dataset::EpisodeMeta;
use ms3l_formats::full::FullLogOptions;
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{Ipc, shutdown};
use ms3l_policy::profile::Profile;
use ms3l_recorder::full_thread::FullLogThread;
use ms3l_recorder::{FrameCache, Job, Refused, Report, WriterThread, sample_record};
use ms3l_schemas::*;

#[derive(Parser)]
#[command(name = "ms3l-recorder", version, about = "Writes recorded frames into MCAP datasets")]
struct Args {
    /// Profile whose network input size the frames are stored at (`quick`, `code`, `paper`, a path).
    #[arg(long, default_value = "code")]
    preset: String,
    /// Open an episode in this dataset folder at start-up (else wait for `run/control`). A
    /// relative path is inside the launch's run folder (`$MS3L_RUN_DIR`) when there is one.
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Mode and iteration written into a start-up episode's metadata.
    #[arg(long, default_value = "teleop")]
    mode: ControlMode,
    #[arg(long, default_value_t = 0)]
    iteration: u32,
    /// Scene name for the metadata, in simulation.
    #[arg(long)]
    scene: Option<String>,
    /// Close the episode and open the next after this many seconds of frames (0 = never).
    #[arg(long, default_value_t = 0.0)]
    rotate_s: f64,
    /// Compressed chunk size (KiB): what a killed recorder loses at most.
    #[arg(long, default_value_t = 4096)]
    chunk_kib: u64,
    /// Also log every sample of every topic at full resolution into this folder
    /// (`full-NNNNNN.mcap`, for `ms3l replay` and debugging). Relative: inside the run folder.
    #[arg(long)]
    full: Option<PathBuf>,
}

/// The topics only the full log needs (every sample, buffered).
struct FullTopics {
    log: FullLogThread,
    ranges: ms3l_ipc::Subscriber<UltrasonicRanges>,
    state: ms3l_ipc::Subscriber<BaseState>,
    cmd: ms3l_ipc::Subscriber<BaseCmd>,
    teleop: ms3l_ipc::Subscriber<TeleopCmd>,
    model: ms3l_ipc::Subscriber<ModelAnnounce>,
    trainer: ms3l_ipc::Subscriber<TrainerStatus>,
    truth: ms3l_ipc::Subscriber<SimTruth>,
}

impl FullTopics {
    fn new(ipc: &Ipc, dir: &std::path::Path) -> Result<Self> {
        let log = FullLogThread::spawn(dir, FullLogOptions::default(), 256 << 20)
            .with_context(|| format!("opening the full log in {}", dir.display()))?;
        Ok(Self {
            log,
            ranges: ipc.subscriber(Delivery::Buffered(4))?,
            state: ipc.subscriber(Delivery::Buffered(4))?,
            cmd: ipc.subscriber(Delivery::Buffered(4))?,
            teleop: ipc.subscriber(Delivery::Buffered(4))?,
            model: ipc.subscriber(Delivery::Buffered(4))?,
            trainer: ipc.subscriber(Delivery::Buffered(4))?,
            truth: ipc.subscriber(Delivery::Buffered(16))?,
        })
    }

    /// Logs what arrived on the topics the dataset does not use.
    fn drain(&self) -> Result<()> {
        fn each<M: ms3l_ipc::Message>(
            sub: &ms3l_ipc::Subscriber<M>,
            log: &FullLogThread,
        ) -> Result<()> {
            while let Some((h, m)) = sub.receive()? {
                // Refused: counted by the log (behind, or stopped on a disk error it reports).
                let _ = log.message(&h, &m);
            }
            Ok(())
        }
        each(&self.ranges, &self.log)?;
        each(&self.state, &self.log)?;
        each(&self.cmd, &self.log)?;
        each(&self.teleop, &self.log)?;
        each(&self.model, &self.log)?;
        each(&self.trainer, &self.log)?;
        each(&self.truth, &self.log)
    }
}

struct Topics {
    left: ms3l_ipc::ImageSubscriber,
    depth: ms3l_ipc::ImageSubscriber,
    decision: ms3l_ipc::Subscriber<PolicyDecision>,
    control: ms3l_ipc::Subscriber<RunControl>,
    status: ms3l_ipc::Publisher<RecorderStatus>,
}

/// The open episode, as the receiving thread sees it.
struct Open {
    number: u32,
    meta: EpisodeMeta,
    dir: PathBuf,
    since: Instant,
    /// `dropped()` of left, depth and decision when it opened.
    drops_at_start: [u64; 3],
    frames_sent: u64,
    frames_missed: u64,
    decisions: u64,
    /// Stop requested at this instant: close once the frames received so far are decided.
    closing: Option<Instant>,
    /// The episode's first camera frame; decisions on earlier frames (still in flight when the
    /// episode started) belong to the one before. In simulation it is the first frame of the
    /// reset world (simulated time 0), elsewhere the first frame received after the start.
    first_frame: Option<u64>,
    /// Started by `run/control` (the simulator resets): wait for the reset world's first frame.
    after_reset: bool,
}

struct Recorder {
    writer: WriterThread,
    cache: FrameCache,
    open: Option<Open>,
    last_left_seq: Option<u64>,
    /// Highest frame any decision was about.
    last_decided_seq: Option<u64>,
    /// Episodes handed to the writer to close, oldest first (matched with its reports).
    closing_numbers: std::collections::VecDeque<u32>,
    chunk_bytes: u64,
    rotate: Option<Duration>,
    path: Option<PathBuf>,
    full: Option<FullTopics>,
}

/// How long a stopping episode waits for the decisions of frames already received.
const CLOSE_WAIT: Duration = Duration::from_millis(500);

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let profile = Profile::load(&args.preset).context("loading the profile")?;
    let ipc = Ipc::new("recorder").context("join the iceoryx2 domain")?;
    // From the loop that hands frames to the writer thread: a writer stuck on the disk fills
    // their channel, the loop blocks, and the beat stops.
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    let topics = Topics {
        left: ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::Buffered(4))?,
        depth: ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4))?,
        decision: ipc.subscriber(Delivery::Buffered(16))?,
        control: ipc.subscriber(Delivery::Buffered(16))?,
        status: ipc.publisher()?,
    };
    let mut rec = Recorder {
        writer: WriterThread::spawn(256).context("starting the writer thread")?,
        // Two seconds of frames: decisions lag their frames by the control step.
        cache: FrameCache::new(profile.train.input as usize, 60),
        open: None,
        last_left_seq: None,
        last_decided_seq: None,
        closing_numbers: Default::default(),
        chunk_bytes: args.chunk_kib.max(1) << 10,
        rotate: (args.rotate_s > 0.0).then(|| Duration::from_secs_f64(args.rotate_s)),
        path: None,
        full: None,
    };
    let in_run = |d: &PathBuf| match std::env::var_os("MS3L_RUN_DIR") {
        Some(run) if d.is_relative() => PathBuf::from(run).join(d),
        _ => d.clone(),
    };
    let dataset = args.dataset.as_ref().map(in_run);
    rec.full = match args.full.as_ref().map(in_run) {
        Some(dir) => Some(FullTopics::new(&ipc, &dir)?),
        None => None,
    };
    if let Some(dir) = &dataset {
        let meta = EpisodeMeta {
            mode: args.mode.as_str().into(),
            iteration: args.iteration,
            scene: args.scene.clone(),
            preset: Some(args.preset.clone()),
            ..Default::default()
        };
        rec.begin(&topics, 0, dir.clone(), meta, false)?;
    }
    tracing::info!(
        prefix = ipc.config().prefix(),
        side = rec.cache.side(),
        dataset = ?dataset,
        "recorder up"
    );
    // The first status says the recorder is up (a launch's readiness probe waits for it).
    rec.publish_status(&topics, RecorderState::Recording)?;
    let mut last_status = Instant::now();
    while !shutdown::requested() {
        pulse.beat()?;
        // Decisions come last in a frame's life, so they are the wake-up; frames are drained too.
        let first = topics.decision.wait(Duration::from_millis(50))?;
        rec.drain_control(&topics)?;
        rec.drain_frames(&topics)?;
        if let Some((h, d)) = first {
            rec.decision(&h, &d);
        }
        while let Some((h, d)) = topics.decision.receive()? {
            rec.drain_frames(&topics)?;
            rec.decision(&h, &d);
        }
        if let Some(full) = &rec.full {
            full.drain()?;
        }
        rec.maybe_close(&topics)?;
        rec.reports(&topics)?;
        if last_status.elapsed() > Duration::from_secs(1) {
            rec.publish_status(&topics, RecorderState::Recording)?;
            last_status = Instant::now();
        }
    }
    // Shutting down: what was received is written, the episode closed and indexed.
    rec.drain_frames(&topics)?;
    while let Some((h, d)) = topics.decision.receive()? {
        rec.decision(&h, &d);
    }
    rec.finish(&topics)?;
    let Recorder { writer, full, .. } = rec;
    for r in writer.shut_down() {
        log_report(&r);
    }
    if let Some(full) = full {
        full.drain()?;
        let dropped = full.log.dropped();
        let summary = full.log.finish().context("closing the full log")?;
        tracing::info!(?summary, dropped, "full log closed");
    }
    Ok(())
}

fn log_report(r: &Report) {
    match r {
        Report::Opened(path) => tracing::info!(path = %path.display(), "episode opened"),
        Report::Closed { path, entry } => tracing::info!(
            path = %path.display(),
            frames = entry.frames,
            dropped = ?entry.dropped,
            "episode closed"
        ),
        Report::Failed { why, no_space: true } => tracing::error!(
            %why,
            "disk full: the episode stops here (what was synced stays readable); the set goes on \
             and the next episode tries again"
        ),
        Report::Failed { why, .. } => tracing::error!(%why, "episode writing failed"),
    }
}

impl Recorder {
    fn drops(topics: &Topics) -> [u64; 3] {
        [topics.left.dropped(), topics.depth.dropped(), topics.decision.dropped()]
    }

    fn begin(
        &mut self,
        topics: &Topics,
        number: u32,
        dir: PathBuf,
        meta: EpisodeMeta,
        after_reset: bool,
    ) -> Result<()> {
        self.finish(topics)?;
        let job =
            Job::Begin { dir: dir.clone(), meta: meta.clone(), chunk_bytes: self.chunk_bytes };
        self.writer.send(job).map_err(|_| anyhow::anyhow!("the writer thread has ended"))?;
        self.open = Some(Open {
            number,
            meta,
            dir,
            since: Instant::now(),
            drops_at_start: Self::drops(topics),
            frames_sent: 0,
            frames_missed: 0,
            decisions: 0,
            closing: None,
            first_frame: None,
            after_reset,
        });
        Ok(())
    }

    fn finish(&mut self, topics: &Topics) -> Result<()> {
        let Some(open) = self.open.take() else { return Ok(()) };
        let now = Self::drops(topics);
        let names =
            [topics::CAMERA_LEFT.name, topics::CAMERA_DEPTH.name, topics::POLICY_DECISION.name];
        let mut dropped: BTreeMap<String, u64> = names
            .iter()
            .zip(now.iter().zip(open.drops_at_start))
            .map(|(n, (now, start))| (n.to_string(), now - start))
            .filter(|(_, d)| *d > 0)
            .collect();
        if open.frames_missed > 0 {
            dropped.insert("recorder/frames_missed".into(), open.frames_missed);
        }
        self.closing_numbers.push_back(open.number);
        tracing::info!(
            episode = open.number,
            frames = open.frames_sent,
            decisions = open.decisions,
            missed = open.frames_missed,
            "closing episode"
        );
        self.writer
            .send(Job::Finish { dropped })
            .map_err(|_| anyhow::anyhow!("the writer thread has ended"))?;
        Ok(())
    }

    fn drain_control(&mut self, topics: &Topics) -> Result<()> {
        while let Some((h, c)) = topics.control.receive()? {
            if let Some(full) = &self.full {
                let _ = full.log.message(&h, &c);
            }
            match c.command() {
                Ok(RunCommand::EpisodeStart) => {
                    let dir = c.dataset.as_str().unwrap_or_default();
                    if dir.is_empty() {
                        // An episode that is not recorded: close the previous, open nothing.
                        self.finish(topics)?;
                        continue;
                    }
                    let meta = EpisodeMeta {
                        mode: c.mode().map_or("unknown", ControlMode::as_str).into(),
                        iteration: c.iteration,
                        seed: Some(c.seed),
                        direction: Some(if c.reverse != 0 { "reverse" } else { "forward" }.into()),
                        ..self.open.as_ref().map(|o| o.meta.clone()).unwrap_or_default()
                    };
                    self.begin(topics, c.episode, PathBuf::from(dir), meta, true)?;
                }
                Ok(RunCommand::EpisodeStop) => {
                    if let Some(open) = self.open.as_mut() {
                        open.closing.get_or_insert_with(Instant::now);
                    }
                }
                Ok(_) => {}
                Err(e) => tracing::warn!(%e, "run/control: ignored"),
            }
        }
        Ok(())
    }

    fn drain_frames(&mut self, topics: &Topics) -> Result<()> {
        while let Some(written) = self.writer.written_frame() {
            self.cache.recycle(written);
        }
        while let Some(frame) = topics.left.receive()? {
            let h = *frame.header();
            if let Err(e) = h.validate(frame.pixels().len()) {
                tracing::warn!(%e, "camera/left: frame ignored");
                continue;
            }
            if let Some(full) = &self.full {
                let _ = full.log.image(topics::CAMERA_LEFT.name, &h, frame.pixels());
            }
            let size = (h.width as usize, h.height as usize);
            self.cache.add_rgb(h.header.seq, frame.pixels(), size, h.stride_bytes as usize)?;
            self.last_left_seq = Some(h.header.seq);
            if let Some(open) = self.open.as_mut()
                && open.first_frame.is_none()
                && (!open.after_reset || h.header.sim_time_ns().is_none_or(|t| t == 0))
            {
                open.first_frame = Some(h.header.seq);
            }
        }
        while let Some(depth) = topics.depth.receive()? {
            let h = *depth.header();
            if let Some(full) = &self.full {
                let _ = full.log.image(topics::CAMERA_DEPTH.name, &h, depth.pixels());
            }
            let (Some((seq, _)), Some(values)) = (h.header.source_frame(), depth.depth()) else {
                continue;
            };
            let size = (h.width as usize, h.height as usize);
            if values.len() == size.0 * size.1 {
                self.cache.add_depth(seq, values, size)?;
            }
        }
        Ok(())
    }

    fn decision(&mut self, h: &Header, d: &PolicyDecision) {
        if let Some(full) = &self.full {
            let _ = full.log.message(h, d);
        }
        if let Some((seq, _)) = h.source_frame() {
            self.last_decided_seq = self.last_decided_seq.max(Some(seq));
        }
        let Some(open) = self.open.as_mut() else { return };
        let frame = h.source_frame().map(|(seq, _)| seq);
        if open.first_frame.is_none_or(|first| frame.is_none_or(|f| f < first)) {
            return;
        }
        open.decisions += 1;
        let Some(record) = sample_record(h, d) else { return };
        let Some(frame) = self.cache.take(record.frame_seq) else {
            open.frames_missed += 1;
            return;
        };
        match self.writer.try_send(Job::Frame(Box::new((frame, record)))) {
            Ok(()) => open.frames_sent += 1,
            Err(Refused::Full | Refused::Gone) => open.frames_missed += 1,
        }
    }

    /// Closes a stopping episode once the frames received have been decided (or the wait ran
    /// out), and rotates a long one.
    fn maybe_close(&mut self, topics: &Topics) -> Result<()> {
        let Some(open) = self.open.as_ref() else { return Ok(()) };
        if let Some(since) = open.closing {
            let decided = self.cache_is_decided();
            if decided || since.elapsed() > CLOSE_WAIT {
                self.finish(topics)?;
            }
        } else if self.rotate.is_some_and(|r| open.since.elapsed() >= r) {
            let (number, dir, meta) = (open.number, open.dir.clone(), open.meta.clone());
            self.begin(topics, number, dir, meta, false)?;
        }
        Ok(())
    }

    /// Every frame received has had its decision.
    fn cache_is_decided(&self) -> bool {
        self.last_left_seq.is_none_or(|last| self.last_decided_seq >= Some(last))
    }

    fn reports(&mut self, topics: &Topics) -> Result<()> {
        while let Some(r) = self.writer.poll() {
            log_report(&r);
            match &r {
                Report::Opened(path) => {
                    self.path = Some(path.clone());
                    self.publish_status(topics, RecorderState::Recording)?;
                }
                Report::Closed { path, entry } => {
                    self.path = Some(path.clone());
                    let number = self.closing_numbers.pop_front().unwrap_or_default();
                    self.publish_closed(topics, number, RecorderState::Closed, entry.frames)?;
                }
                Report::Failed { no_space, .. } => {
                    let number = self.closing_numbers.front().copied().unwrap_or_default();
                    let state =
                        if *no_space { RecorderState::DiskFull } else { RecorderState::Failed };
                    self.publish_closed(topics, number, state, 0)?;
                }
            }
        }
        Ok(())
    }

    /// The open episode's progress (or `Idle`).
    fn publish_status(&self, topics: &Topics, state: RecorderState) -> Result<()> {
        let status = match &self.open {
            Some(o) => RecorderStatus {
                frames_written: o.frames_sent,
                decisions: o.decisions,
                frames_missed: o.frames_missed,
                episode: o.number,
                state: state.raw(),
                ..self.status_base(topics)
            },
            None => RecorderStatus { state: RecorderState::Idle.raw(), ..self.status_base(topics) },
        };
        topics.status.publish_now(&status)?;
        Ok(())
    }

    /// An episode closed (or failed) on the writer thread.
    fn publish_closed(
        &self,
        topics: &Topics,
        episode: u32,
        state: RecorderState,
        frames: u64,
    ) -> Result<()> {
        let status = RecorderStatus {
            frames_written: frames,
            episode,
            state: state.raw(),
            ..self.status_base(topics)
        };
        topics.status.publish_now(&status)?;
        Ok(())
    }

    fn status_base(&self, topics: &Topics) -> RecorderStatus {
        let path = self.path.as_ref().and_then(|p| FixedPath::new(&p.display().to_string()).ok());
        RecorderStatus {
            dropped: Self::drops(topics),
            path: path.unwrap_or_default(),
            ..Default::default()
        }
    }
}

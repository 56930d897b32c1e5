//! The logic of `ms3l-recorder` that is not wiring: the cache of recent frames brought to the
//! network's input size, the dataset record built from a decision exactly as inference made it,
//! and the writer thread that compresses and writes episodes off the receiving thread.

pub mod full_thread;

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::mpsc;

use ms3l_formats::dataset::{DatasetError, DatasetWriter, EpisodeEntry, EpisodeMeta, Frame};
use ms3l_formats::image::{ImageError, Resizer, resize_depth_nearest};
use ms3l_formats::sample::{LabelSource, SampleRecord};
use ms3l_runtime::logging::error_chain;
use ms3l_schemas::{CommandSource, ControlMode, Header, LabelOrigin, PolicyDecision};

/// A camera frame (and, once it arrived, its depth map) at the network's input size.
#[derive(Debug, Clone, PartialEq)]
pub struct SmallFrame {
    /// `camera/left` sequence number.
    pub seq: u64,
    /// HWC RGB8, side × side.
    pub rgb: Vec<u8>,
    /// Metres, side × side (nearest neighbour), when the depth map arrived.
    pub depth: Option<Vec<f32>>,
}

/// The last few frames, resized as they arrive so the shared-memory samples are released at once
/// (a subscriber may hold only two). A decision arrives a frame or two after its frame. Buffers
/// are reused: an evicted frame's, and those the writer thread hands back (`recycle`), so the
/// per-frame path allocates no image memory once warm.
#[derive(Debug)]
pub struct FrameCache {
    side: usize,
    capacity: usize,
    resizer: Option<Resizer>,
    frames: VecDeque<SmallFrame>,
    spare_rgb: Vec<Vec<u8>>,
    spare_depth: Vec<Vec<f32>>,
}

impl FrameCache {
    /// Keeps up to `capacity` frames of `side` × `side`.
    pub fn new(side: usize, capacity: usize) -> Self {
        Self {
            side,
            capacity: capacity.max(1),
            resizer: None,
            frames: VecDeque::new(),
            spare_rgb: Vec::new(),
            spare_depth: Vec::new(),
        }
    }

    /// Takes back the buffers of a frame that was written (or dropped).
    pub fn recycle(&mut self, frame: SmallFrame) {
        // Bounded: a burst of returns must not grow the pool past the cache's own size.
        if self.spare_rgb.len() < self.capacity {
            self.spare_rgb.push(frame.rgb);
        }
        if let Some(d) = frame.depth
            && self.spare_depth.len() < self.capacity
        {
            self.spare_depth.push(d);
        }
    }

    /// The input side frames are stored at.
    pub fn side(&self) -> usize {
        self.side
    }

    /// A `camera/left` frame: resized with the control step's resizer, so the stored image is the
    /// one the network saw.
    pub fn add_rgb(
        &mut self,
        seq: u64,
        pixels: &[u8],
        size: (usize, usize),
        stride: usize,
    ) -> Result<(), ImageError> {
        let dst = (self.side, self.side);
        if self.resizer.as_ref().is_none_or(|r| r.source() != size || r.destination() != dst) {
            self.resizer = Some(Resizer::new(size, dst));
        }
        // Reuse the oldest frame's buffers once the cache is full, else a recycled one.
        let evicted =
            if self.frames.len() == self.capacity { self.frames.pop_front() } else { None };
        let mut frame = match evicted {
            Some(mut f) => {
                if let Some(d) = f.depth.take() {
                    self.spare_depth.push(d);
                }
                f
            }
            None => SmallFrame { seq, rgb: self.spare_rgb.pop().unwrap_or_default(), depth: None },
        };
        frame.seq = seq;
        frame.rgb.resize(self.side * self.side * 3, 0);
        if let Some(r) = self.resizer.as_mut() {
            r.resize(pixels, stride, &mut frame.rgb)?;
        }
        self.frames.push_back(frame);
        Ok(())
    }

    /// A `camera/depth` map of frame `frame_seq`; ignored when that frame is not cached.
    pub fn add_depth(
        &mut self,
        frame_seq: u64,
        values: &[f32],
        size: (usize, usize),
    ) -> Result<(), ImageError> {
        let side = self.side;
        if let Some(f) = self.frames.iter_mut().find(|f| f.seq == frame_seq) {
            let mut small = f.depth.take().or_else(|| self.spare_depth.pop()).unwrap_or_default();
            small.resize(side * side, 0.0);
            resize_depth_nearest(values, size, &mut small, (side, side))?;
            f.depth = Some(small);
        }
        Ok(())
    }

    /// Takes frame `seq` out, dropping the older ones (decisions come in frame order).
    pub fn take(&mut self, seq: u64) -> Option<SmallFrame> {
        while self.frames.front().is_some_and(|f| f.seq < seq) {
            self.frames.pop_front();
        }
        match self.frames.front() {
            Some(f) if f.seq == seq => self.frames.pop_front(),
            _ => None,
        }
    }
}

/// The dataset record of a decision that says recorded, with its label and label source, exactly
/// as the control step decided them; `None` for a frame not recorded (or a malformed decision).
pub fn sample_record(header: &Header, d: &PolicyDecision) -> Option<SampleRecord> {
    let label = d.label()?;
    let label_source = match d.label_source().ok()? {
        LabelOrigin::None => return None,
        LabelOrigin::Human => LabelSource::Human,
        LabelOrigin::Sensor => LabelSource::Sensor,
    };
    let (frame_seq, _) = header.source_frame()?;
    let has = |flag| d.flags & flag != 0;
    let name = |s: Option<String>| s.unwrap_or_else(|| "unknown".into());
    let (left, right) = d.sonar();
    Some(SampleRecord {
        frame_seq,
        // Simulated data is stamped with simulated time (as the in-process runner stamps it).
        stamp_ns: header.sim_time_ns().unwrap_or(header.frame_stamp_ns),
        mode: d.mode().map_or("unknown", ControlMode::as_str).into(),
        label,
        label_source,
        human: has(PolicyDecision::HAS_HUMAN).then_some([d.human_v, d.human_omega]),
        human_from: (has(PolicyDecision::HAS_HUMAN) && has(PolicyDecision::HUMAN_EXTERNAL))
            .then(|| "ros2".to_string()),
        sensor: [d.sensor_v, d.sensor_omega],
        sensor_state: name(d.sensor_state().ok().map(|s| s.name().to_string())),
        sensor_reason: name(d.sensor_reason().ok().map(|r| r.name().to_string())),
        nav: has(PolicyDecision::HAS_NAV).then_some([d.nav_v, d.nav_omega]),
        executed: [d.executed_v, d.executed_omega],
        executed_source: d.executed_source().unwrap_or(CommandSource::Stop).name().to_lowercase(),
        p_record: has(PolicyDecision::HAS_NAV).then_some(d.p_record),
        deviation: has(PolicyDecision::HAS_NAV).then_some(d.deviation),
        sonar_m: [left, right],
    })
}

/// Work for the writer thread.
#[derive(Debug)]
pub enum Job {
    /// Open an episode in `dir` (the folder's writer lock is taken on first use).
    Begin {
        /// The dataset folder.
        dir: PathBuf,
        /// The episode's metadata.
        meta: EpisodeMeta,
        /// Bytes per compressed chunk (what a killed recorder can lose at most).
        chunk_bytes: u64,
    },
    /// One recorded frame of the open episode.
    Frame(Box<(SmallFrame, SampleRecord)>),
    /// Close the open episode and add it to the index, with the topics' drop counts.
    Finish {
        /// Samples lost per topic during the episode.
        dropped: BTreeMap<String, u64>,
    },
}

/// What the writer thread did.
#[derive(Debug)]
pub enum Report {
    /// An episode file was opened.
    Opened(PathBuf),
    /// The episode was closed and indexed.
    Closed {
        /// The file.
        path: PathBuf,
        /// Its index entry.
        entry: Box<EpisodeEntry>,
    },
    /// Writing failed; the episode is abandoned (what was synced stays readable).
    Failed {
        /// The error chain.
        why: String,
        /// The disk (or quota) is full: the next episode may work once there is room.
        no_space: bool,
    },
}

/// The thread that owns the dataset writers: compression and disk writes happen here, never on
/// the thread receiving frames.
pub struct WriterThread {
    jobs: mpsc::SyncSender<Job>,
    reports: mpsc::Receiver<Report>,
    written: mpsc::Receiver<SmallFrame>,
    handle: Option<std::thread::JoinHandle<()>>,
}

/// Why a job was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// The writer is behind by the whole queue: the frame is dropped, not waited for.
    Full,
    /// The writer thread has ended.
    Gone,
}

impl WriterThread {
    /// Starts the thread with room for `queue` jobs.
    pub fn spawn(queue: usize) -> std::io::Result<Self> {
        let (jobs, inbox) = mpsc::sync_channel::<Job>(queue.max(1));
        let (out, reports) = mpsc::channel();
        let (give_back, written) = mpsc::channel();
        let handle =
            std::thread::Builder::new().name("episode-writer".into()).spawn(move || {
                write_loop(&inbox, &out, &give_back);
            })?;
        Ok(Self { jobs, reports, written, handle: Some(handle) })
    }

    /// Queues a job without waiting.
    pub fn try_send(&self, job: Job) -> Result<(), Refused> {
        self.jobs.try_send(job).map_err(|e| match e {
            mpsc::TrySendError::Full(_) => Refused::Full,
            mpsc::TrySendError::Disconnected(_) => Refused::Gone,
        })
    }

    /// Queues a control job (begin, finish), waiting for room: these must not be lost.
    pub fn send(&self, job: Job) -> Result<(), Refused> {
        self.jobs.send(job).map_err(|_| Refused::Gone)
    }

    /// A report, without waiting.
    pub fn poll(&self) -> Option<Report> {
        self.reports.try_recv().ok()
    }

    /// A frame the thread has written (or skipped), for its buffers to be reused.
    pub fn written_frame(&self) -> Option<SmallFrame> {
        self.written.try_recv().ok()
    }

    /// Closes the queue and waits until everything queued is written; returns the last reports.
    pub fn shut_down(mut self) -> Vec<Report> {
        let (jobs, _) = mpsc::sync_channel(1);
        drop(std::mem::replace(&mut self.jobs, jobs));
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
        self.reports.try_iter().collect()
    }
}

fn write_loop(
    inbox: &mpsc::Receiver<Job>,
    out: &mpsc::Sender<Report>,
    give_back: &mpsc::Sender<SmallFrame>,
) {
    let mut dataset: Option<(PathBuf, DatasetWriter)> = None;
    let mut episode = None;
    let report = |r: Report| {
        let _ = out.send(r);
    };
    let failed =
        |e: DatasetError| Report::Failed { no_space: e.is_no_space(), why: error_chain(&e) };
    while let Ok(job) = inbox.recv() {
        match job {
            Job::Begin { dir, meta, chunk_bytes } => {
                if let (Some(ep), Some((_, ds))) = (episode.take(), dataset.as_mut()) {
                    // A begin without a finish: close the open one first, nothing is lost.
                    match ds.finish(ep) {
                        Ok(entry) => report(Report::Closed {
                            path: PathBuf::from(&entry.file),
                            entry: Box::new(entry),
                        }),
                        Err(e) => report(failed(e)),
                    }
                }
                if dataset.as_ref().is_none_or(|(d, _)| *d != dir) {
                    dataset = None; // releases the previous folder's lock first
                    match DatasetWriter::open(&dir) {
                        Ok(ds) => dataset = Some((dir.clone(), ds)),
                        Err(e) => {
                            report(failed(e));
                            continue;
                        }
                    }
                }
                if let Some((_, ds)) = dataset.as_mut() {
                    ds.set_chunk_bytes(chunk_bytes);
                    match ds.begin(meta) {
                        Ok(ep) => {
                            report(Report::Opened(ep.path().to_path_buf()));
                            episode = Some(ep);
                        }
                        Err(e) => report(failed(e)),
                    }
                }
            }
            Job::Frame(boxed) => {
                let (frame, record) = *boxed;
                if let Some(ep) = episode.as_mut() {
                    let side = (frame.rgb.len() / 3).isqrt() as u32;
                    let written = ep.write(&Frame {
                        image: &frame.rgb,
                        image_size: (side, side),
                        depth: frame.depth.as_deref().map(|d| (d, (side, side))),
                        record: &record,
                    });
                    if let Err(e) = written {
                        // The file keeps what was synced; the episode is abandoned, not the process.
                        report(failed(e));
                        episode = None;
                    }
                }
                // The receiving thread reuses the buffers (it may be gone at shutdown).
                let _ = give_back.send(frame);
            }
            Job::Finish { dropped } => {
                let (Some(mut ep), Some((_, ds))) = (episode.take(), dataset.as_mut()) else {
                    continue;
                };
                ep.set_dropped(dropped);
                let path = ep.path().to_path_buf();
                match ds.finish(ep) {
                    Ok(entry) => report(Report::Closed { path, entry: Box::new(entry) }),
                    Err(e) => report(failed(e)),
                }
            }
        }
    }
    if let (Some(ep), Some((_, ds))) = (episode.take(), dataset.as_mut()) {
        let path = ep.path().to_path_buf();
        match ds.finish(ep) {
            Ok(entry) => report(Report::Closed { path, entry: Box::new(entry) }),
            Err(e) => report(failed(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_formats::dataset::SampleSet;

    fn frame_header(seq: u64) -> Header {
        let frame = Header { seq, stamp_ns: 1000 + seq, ..Default::default() };
        let mut h = Header { stamp_ns: 2000 + seq, ..Default::default() };
        h.derive_from_frame(&frame);
        h
    }

    fn recorded(label: [f32; 2], origin: LabelOrigin) -> PolicyDecision {
        PolicyDecision {
            flags: PolicyDecision::RECORDED,
            label_v: label[0],
            label_omega: label[1],
            label_source: origin.raw(),
            mode: ControlMode::SelfSupervised.raw(),
            sensor_state: ms3l_schemas::SensorState::DepthTurnLeft.raw(),
            sonar_left_m: 1.5,
            sonar_right_m: f32::NAN,
            executed_source: CommandSource::Nav.raw(),
            ..Default::default()
        }
    }

    #[test]
    fn the_record_is_the_decision_as_made() {
        let d = recorded([0.5, -0.25], LabelOrigin::Sensor);
        let r = sample_record(&frame_header(7), &d).unwrap();
        assert_eq!((r.frame_seq, r.label, r.label_source), (7, [0.5, -0.25], LabelSource::Sensor));
        assert_eq!(
            (r.mode.as_str(), r.sensor_state.as_str()),
            ("self_supervised", "DepthTurnLeft")
        );
        assert_eq!((r.sonar_m, r.executed_source.as_str()), ([Some(1.5), None], "nav"));
        assert_eq!(r.nav, None, "no network output claimed when the decision had none");
        let not_recorded = PolicyDecision { flags: 0, ..d };
        assert!(sample_record(&frame_header(7), &not_recorded).is_none());
        let no_frame = Header::default();
        assert!(sample_record(&no_frame, &d).is_none());
    }

    #[test]
    fn the_cache_stores_what_the_network_saw_and_forgets_old_frames() {
        let (w, h) = (32, 24);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        let mut cache = FrameCache::new(8, 3);
        for seq in 10..15 {
            cache.add_rgb(seq, &rgb, (w, h), w * 3).unwrap();
        }
        cache.add_depth(13, &vec![2.0; w * h], (w, h)).unwrap();
        cache.add_depth(99, &vec![2.0; w * h], (w, h)).unwrap(); // not cached: ignored
        assert_eq!(cache.take(11), None, "evicted: only the last 3 are kept");
        let f = cache.take(13).unwrap();
        let mut expected = vec![0u8; 8 * 8 * 3];
        Resizer::new((w, h), (8, 8)).resize(&rgb, w * 3, &mut expected).unwrap();
        assert_eq!(f.rgb, expected);
        assert_eq!(f.depth.as_deref(), Some(&[2.0f32; 64][..]));
        assert_eq!(cache.take(12), None, "older than what was taken");
        assert_eq!(cache.take(14).map(|f| f.depth), Some(None));
    }

    #[test]
    fn buffers_handed_back_are_reused_for_new_frames() {
        let (w, h) = (16, 12);
        let rgb = vec![7u8; w * h * 3];
        let mut cache = FrameCache::new(8, 3);
        cache.add_rgb(1, &rgb, (w, h), w * 3).unwrap();
        cache.add_depth(1, &vec![1.0; w * h], (w, h)).unwrap();
        let taken = cache.take(1).unwrap();
        let (rgb_at, depth_at) = (taken.rgb.as_ptr(), taken.depth.as_ref().unwrap().as_ptr());
        cache.recycle(taken);
        cache.add_rgb(2, &rgb, (w, h), w * 3).unwrap();
        cache.add_depth(2, &vec![2.0; w * h], (w, h)).unwrap();
        let again = cache.take(2).unwrap();
        assert_eq!(again.rgb.as_ptr(), rgb_at, "the image buffer was reused");
        assert_eq!(again.depth.as_ref().unwrap().as_ptr(), depth_at, "the depth buffer too");
        assert_eq!(again.depth.unwrap(), vec![2.0; 64]);
    }

    #[test]
    fn the_writer_thread_writes_an_episode_a_reader_reads() {
        let dir = std::env::temp_dir().join(format!("ms3l-recorder-lib-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let writer = WriterThread::spawn(16).unwrap();
        let meta = EpisodeMeta { mode: "teleop".into(), ..Default::default() };
        writer.send(Job::Begin { dir: dir.clone(), meta, chunk_bytes: 1 << 16 }).unwrap();
        for seq in 0..5u64 {
            let frame = SmallFrame { seq, rgb: vec![seq as u8; 8 * 8 * 3], depth: None };
            let d = recorded([0.1 * seq as f32, 0.0], LabelOrigin::Human);
            let record = sample_record(&frame_header(seq), &d).unwrap();
            writer.send(Job::Frame(Box::new((frame, record)))).unwrap();
        }
        let dropped = BTreeMap::from([("camera/left".to_string(), 2)]);
        writer.send(Job::Finish { dropped }).unwrap();
        let reports = writer.shut_down();
        assert!(matches!(reports.first(), Some(Report::Opened(_))), "{reports:?}");
        let Some(Report::Closed { entry, .. }) = reports.last() else { panic!("{reports:?}") };
        assert_eq!((entry.frames, entry.dropped["camera/left"]), (5, 2));
        let set = SampleSet::load(std::slice::from_ref(&dir), 8).unwrap();
        assert_eq!(set.len(), 5);
        assert!((set.labels[3][0] - 0.3).abs() < 1e-6);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_second_writer_on_one_folder_is_refused() {
        let dir = std::env::temp_dir().join(format!("ms3l-recorder-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let first = DatasetWriter::open(&dir).unwrap();
        let err = DatasetWriter::open(&dir).unwrap_err();
        assert!(matches!(err, DatasetError::Busy(_)), "{err}");
        drop(first);
        DatasetWriter::open(&dir).unwrap();
        std::fs::remove_dir_all(dir).unwrap();
    }
}

//! The full log: every sample of every topic at full resolution, in MCAP, so a run can be looked
//! at in Foxglove and replayed exactly (`ms3l replay`).
//!
//! # File layout (format 1)
//!
//! A log is a folder of `full-NNNNNN.mcap` files (a new file every [`FullLogOptions::file_bytes`]),
//! read in name order. Each file starts with the MCAP header profile [`PROFILE`] and a metadata
//! record [`RECORDING_METADATA`] whose `json` entry is `{"format": 1, "topics": [...], ...}`; a
//! reader refuses any other format. Channels (each carries `ms3l.topic` and `ms3l.layout` in its
//! metadata, which is what the reader goes by):
//!
//! - `/raw/<topic>` for every fixed-size topic, message encoding [`RAW_ENCODING`], schema named
//!   after the Rust type (`ms3l::BaseState`, schema encoding empty: the bytes are the `Pod`
//!   layout asserted in `ms3l-schemas`): the 48-byte `Header` followed by the payload, exactly as
//!   they were in shared memory (layout `message`);
//! - `/raw/camera/left`, `/raw/camera/depth`: the 64-byte `ImageHeader` of each frame (layout
//!   `image_header`), and `/camera/left`, `/camera/depth`: the pixels as `foxglove.RawImage`
//!   (layout `image_pixels`; `rgb8`, and depth as `32FC1` f32 metres, so NaN and every bit of a
//!   range survive). Both messages of a frame carry the frame's `seq` as MCAP `sequence`, the
//!   header first. The pixels are stored once, in the message Foxglove shows: storing them a
//!   second time on the raw channel would double the disk bandwidth (≈ 53 MB/s at 672×376 and
//!   30 fps) for no extra information, since `RawImage.data` is the payload byte for byte.
//!
//! Log time and publish time are the sample's own `Header::stamp_ns` (CLOCK_MONOTONIC, where the
//! data was born), not the time the recorder received it.
//!
//! # Crash safety
//!
//! As in the datasets: chunks (LZ4) are assembled in memory and written whole, with no seeking
//! back, and the file is fsynced whenever bytes reached it. A writer killed at any moment leaves
//! every earlier chunk readable and loses at most the chunk being assembled
//! ([`FullLogOptions::chunk_bytes`]). The reader frames top-level records itself, so it reads a
//! file cut anywhere up to the cut and says how many bytes after it were unreadable.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use bytemuck::Pod;
use mcap::records::{self, Record, op};
use ms3l_ipc::Message;
use ms3l_learn::dataset::CountingFile;
use ms3l_learn::protobuf::{RawImageRef, decode_raw_image, encode_raw_image};
use ms3l_schemas::*;

use crate::Refused;

/// MCAP header profile of a full log.
pub const PROFILE: &str = "ms3l-full";
/// The format this build writes and the only one it reads.
pub const FORMAT: u64 = 1;
/// Name of the metadata record that carries the format and the topics.
pub const RECORDING_METADATA: &str = "ms3l.recording";
/// Message encoding of the raw channels: the `Pod` bytes of the header and payload.
pub const RAW_ENCODING: &str = "ms3l.raw";
/// Channel metadata key: the live topic (service name) a channel logs.
pub const TOPIC_KEY: &str = "ms3l.topic";
/// Channel metadata key: how a channel's messages are laid out (`message`, `image_header`,
/// `image_pixels`).
pub const LAYOUT_KEY: &str = "ms3l.layout";
/// Bytes of `Header` at the start of every message sample (and of every `ImageHeader`).
pub const HEADER_BYTES: usize = size_of::<Header>();
/// Bytes of `ImageHeader` at the start of every image sample.
pub const IMAGE_HEADER_BYTES: usize = size_of::<ImageHeader>();

/// Every fixed-size message type with its topic, Rust type name and payload size, so a file names
/// what it holds without unsafe calls into iceoryx2's type-name trait.
macro_rules! message_types {
    ($($ty:ident),+ $(,)?) => {
        const MESSAGE_TYPES: &[(&str, &str, usize)] = &[
            $((<$ty as Message>::TOPIC.name, concat!("ms3l::", stringify!($ty)), size_of::<$ty>())),+
        ];
    };
}

ms3l_ipc::for_each_message_type!(message_types);

/// The image topics a full log knows.
const IMAGE_TOPICS: [&str; 2] = ["camera/left", "camera/depth"];

/// A full log that could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum FullLogError {
    /// Reading or writing a file or folder failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP library refused to write or parse something.
    #[error("{path}: {why}")]
    Mcap {
        /// The log file.
        path: PathBuf,
        /// The library's message.
        why: String,
    },
    /// The file is not a full log (another MCAP file, such as a dataset episode, or no MCAP).
    #[error("{path}: not an ms3l full log: {why}")]
    NotFullLog {
        /// The file.
        path: PathBuf,
        /// What is missing or different.
        why: String,
    },
    /// The file is a full log of another format version.
    #[error("{path}: full-log format {found}; this build reads format {FORMAT} only")]
    Version {
        /// The file.
        path: PathBuf,
        /// The format the file declares.
        found: String,
    },
    /// A sample that cannot be written (an image whose header does not describe its pixels) or a
    /// message in the file that does not decode although its chunk's CRC was right.
    #[error("{path}: {topic}: {why}")]
    Sample {
        /// The log file.
        path: PathBuf,
        /// The sample's topic.
        topic: String,
        /// What is wrong.
        why: String,
    },
    /// A folder without any `*.mcap` file.
    #[error("{0}: no *.mcap files")]
    Empty(PathBuf),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> FullLogError + '_ {
    move |source| FullLogError::Io { path: path.to_path_buf(), source }
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> FullLogError + '_ {
    move |e| FullLogError::Mcap { path: path.to_path_buf(), why: e.to_string() }
}

/// How a full log is cut into chunks and files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FullLogOptions {
    /// Uncompressed bytes per chunk: what a killed writer loses at most (default 4 MiB, a few
    /// frames).
    pub chunk_bytes: u64,
    /// A new file is started once a file holds this many bytes (default 2 GiB), so a long run
    /// does not become one file that every tool must read whole.
    pub file_bytes: u64,
}

impl Default for FullLogOptions {
    fn default() -> Self {
        Self { chunk_bytes: 4 << 20, file_bytes: 2 << 30 }
    }
}

/// What a writer wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FullLogSummary {
    /// The files, in order.
    pub files: Vec<PathBuf>,
    /// Samples written per topic.
    pub samples: BTreeMap<String, u64>,
    /// Bytes that reached the files.
    pub bytes: u64,
}

/// One open file of the log.
struct OpenFile {
    path: PathBuf,
    mcap: mcap::Writer<CountingFile>,
    sync: File,
    written: Arc<AtomicU64>,
    synced: u64,
    /// Raw channel of each fixed-size topic.
    messages: HashMap<String, u16>,
    /// Header and pixel channels of each image topic.
    images: HashMap<String, (u16, u16)>,
    raw_image_schema: Option<u16>,
}

/// Writes a full log into a folder: call [`FullLogWriter::message`] for every fixed-size sample
/// and [`FullLogWriter::image`] for every frame, as they arrive.
///
/// It compresses and writes on the calling thread (a chunk at a time, then fsync); a process
/// receiving live topics should use [`FullLogThread`], which does that on a thread of its own.
pub struct FullLogWriter {
    dir: PathBuf,
    options: FullLogOptions,
    file: Option<OpenFile>,
    summary: FullLogSummary,
    buf: Vec<u8>,
}

impl std::fmt::Debug for FullLogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FullLogWriter")
            .field("dir", &self.dir)
            .field("files", &self.summary.files)
            .finish()
    }
}

/// Number of a `full-NNNNNN.mcap` name.
fn file_number(name: &str) -> Option<u64> {
    name.strip_prefix("full-")?.strip_suffix(".mcap")?.parse().ok()
}

/// The `json` entry of the recording metadata: the format and what the file can hold.
fn recording_json() -> String {
    let mut topics: Vec<serde_json::Value> = IMAGE_TOPICS
        .iter()
        .map(|t| {
            serde_json::json!({
                "topic": t,
                "type": "ms3l::ImageHeader",
                "layout": "image",
                "header_bytes": IMAGE_HEADER_BYTES,
            })
        })
        .collect();
    topics.extend(MESSAGE_TYPES.iter().map(|(topic, ty, bytes)| {
        serde_json::json!({
            "topic": topic,
            "type": ty,
            "layout": "message",
            "header_bytes": HEADER_BYTES,
            "payload_bytes": bytes,
        })
    }));
    serde_json::json!({
        "format": FORMAT,
        "clock": "CLOCK_MONOTONIC",
        "library": concat!("ms3l ", env!("CARGO_PKG_VERSION")),
        "topics": topics,
    })
    .to_string()
}

/// The Foxglove name of an image encoding.
fn foxglove_encoding(encoding: ImageEncoding) -> &'static str {
    match encoding {
        ImageEncoding::Rgb8 => "rgb8",
        ImageEncoding::Bgr8 => "bgr8",
        ImageEncoding::Mono8 => "mono8",
        ImageEncoding::Depth32F => "32FC1",
    }
}

impl OpenFile {
    fn create(path: PathBuf, options: &FullLogOptions) -> Result<Self, FullLogError> {
        let out = File::create_new(&path).map_err(io(&path))?;
        let sync = out.try_clone().map_err(io(&path))?;
        let (out, written) = CountingFile::new(out);
        let mut mcap = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("ms3l ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(options.chunk_bytes.max(1)))
            // Whole chunks, written once complete (no placeholder header patched later).
            .disable_seeking(true)
            .create(out)
            .map_err(mcap_err(&path))?;
        mcap.write_metadata(&records::Metadata {
            name: RECORDING_METADATA.into(),
            metadata: BTreeMap::from([
                ("format".to_string(), FORMAT.to_string()),
                ("json".to_string(), recording_json()),
            ]),
        })
        .map_err(mcap_err(&path))?;
        let mut file = Self {
            path,
            mcap,
            sync,
            written,
            synced: 0,
            messages: HashMap::new(),
            images: HashMap::new(),
            raw_image_schema: None,
        };
        // The header and the format are on disk before the first sample.
        file.sync_new_bytes()?;
        Ok(file)
    }

    fn channel_metadata(topic: &str, layout: &str) -> BTreeMap<String, String> {
        BTreeMap::from([
            (TOPIC_KEY.to_string(), topic.to_string()),
            (LAYOUT_KEY.to_string(), layout.to_string()),
        ])
    }

    fn message_channel(&mut self, topic: &str, type_name: &str) -> Result<u16, FullLogError> {
        if let Some(&id) = self.messages.get(topic) {
            return Ok(id);
        }
        let err = mcap_err(&self.path);
        let schema = self.mcap.add_schema(type_name, "", &[]).map_err(&err)?;
        let id = self
            .mcap
            .add_channel(
                schema,
                &format!("/raw/{topic}"),
                RAW_ENCODING,
                &Self::channel_metadata(topic, "message"),
            )
            .map_err(&err)?;
        self.messages.insert(topic.to_string(), id);
        Ok(id)
    }

    fn image_channels(&mut self, topic: &str) -> Result<(u16, u16), FullLogError> {
        use foxglove::Encode;
        if let Some(&ids) = self.images.get(topic) {
            return Ok(ids);
        }
        let err = mcap_err(&self.path);
        let header_schema = self.mcap.add_schema("ms3l::ImageHeader", "", &[]).map_err(&err)?;
        let header = self
            .mcap
            .add_channel(
                header_schema,
                &format!("/raw/{topic}"),
                RAW_ENCODING,
                &Self::channel_metadata(topic, "image_header"),
            )
            .map_err(&err)?;
        let raw_schema = match self.raw_image_schema {
            Some(id) => id,
            None => {
                let raw = foxglove::schemas::RawImage::get_schema().ok_or_else(|| {
                    FullLogError::Mcap {
                        path: self.path.clone(),
                        why: "the foxglove SDK has no RawImage schema".into(),
                    }
                })?;
                let id = self.mcap.add_schema(&raw.name, &raw.encoding, &raw.data).map_err(&err)?;
                self.raw_image_schema = Some(id);
                id
            }
        };
        let pixels = self
            .mcap
            .add_channel(
                raw_schema,
                &format!("/{topic}"),
                "protobuf",
                &Self::channel_metadata(topic, "image_pixels"),
            )
            .map_err(&err)?;
        self.images.insert(topic.to_string(), (header, pixels));
        Ok((header, pixels))
    }

    fn write(
        &mut self,
        channel_id: u16,
        sequence: u32,
        stamp: u64,
        data: &[u8],
    ) -> Result<(), FullLogError> {
        let header =
            records::MessageHeader { channel_id, sequence, log_time: stamp, publish_time: stamp };
        self.mcap.write_to_known_channel(&header, data).map_err(mcap_err(&self.path))
    }

    /// fsync when bytes reached the file since the last sync (a chunk was completed).
    fn sync_new_bytes(&mut self) -> Result<(), FullLogError> {
        let written = self.written.load(Ordering::Relaxed);
        if written != self.synced {
            self.sync.sync_data().map_err(io(&self.path))?;
            self.synced = written;
        }
        Ok(())
    }

    fn bytes(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    fn close(mut self) -> Result<u64, FullLogError> {
        self.mcap.finish().map_err(mcap_err(&self.path))?;
        self.sync.sync_all().map_err(io(&self.path))?;
        Ok(self.bytes())
    }
}

impl FullLogWriter {
    /// Starts a log in `dir` (created when missing). Its first file is numbered after the
    /// highest `full-NNNNNN.mcap` already there, so the folder reads in recording order.
    pub fn create(dir: &Path, options: FullLogOptions) -> Result<Self, FullLogError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let mut writer = Self {
            dir: dir.to_path_buf(),
            options,
            file: None,
            summary: FullLogSummary::default(),
            buf: Vec::new(),
        };
        writer.open_next()?;
        Ok(writer)
    }

    fn open_next(&mut self) -> Result<(), FullLogError> {
        let mut next = 0;
        for entry in std::fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let entry = entry.map_err(io(&self.dir))?;
            if let Some(n) = entry.file_name().to_str().and_then(file_number) {
                next = next.max(n + 1);
            }
        }
        // `create_new` makes a second writer in the same folder take the next number instead of
        // overwriting (the listing above may be stale by then).
        loop {
            let path = self.dir.join(format!("full-{next:06}.mcap"));
            match OpenFile::create(path.clone(), &self.options) {
                Ok(file) => {
                    self.summary.files.push(path);
                    self.file = Some(file);
                    return Ok(());
                }
                Err(FullLogError::Io { source, .. })
                    if source.kind() == std::io::ErrorKind::AlreadyExists =>
                {
                    next += 1;
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn file(&mut self) -> Result<&mut OpenFile, FullLogError> {
        if self.file.is_none() {
            self.open_next()?;
        }
        self.file.as_mut().ok_or_else(|| FullLogError::Io {
            path: self.dir.clone(),
            source: std::io::Error::other("no log file open"),
        })
    }

    /// After a sample: sync what reached the disk, and start the next file once this one is full.
    fn after_sample(&mut self, topic: &str) -> Result<(), FullLogError> {
        *self.summary.samples.entry(topic.to_string()).or_default() += 1;
        let file = self.file()?;
        file.sync_new_bytes()?;
        if file.bytes() >= self.options.file_bytes {
            if let Some(full) = self.file.take() {
                self.summary.bytes += full.close()?;
            }
            self.open_next()?;
        }
        Ok(())
    }

    /// Logs one fixed-size sample (`header` as received, with its `seq`) on `M`'s topic.
    pub fn message<M: Message>(&mut self, header: &Header, msg: &M) -> Result<(), FullLogError> {
        let mut bytes = std::mem::take(&mut self.buf);
        bytes.clear();
        bytes.extend_from_slice(bytemuck::bytes_of(header));
        bytes.extend_from_slice(bytemuck::bytes_of(msg));
        let result = self.raw_message(M::TOPIC.name, &type_name::<M>(), &bytes);
        self.buf = bytes;
        result
    }

    /// Logs one fixed-size sample given as its bytes: the 48-byte `Header`, then the payload.
    /// `type_name` names the payload type (`ms3l::BaseState`); the log time is the header's
    /// `stamp_ns`.
    pub fn raw_message(
        &mut self,
        topic: &str,
        type_name: &str,
        bytes: &[u8],
    ) -> Result<(), FullLogError> {
        let Some(header) = bytes.get(..HEADER_BYTES) else {
            return Err(FullLogError::Sample {
                path: self.dir.clone(),
                topic: topic.into(),
                why: format!("{} bytes cannot hold a {HEADER_BYTES}-byte header", bytes.len()),
            });
        };
        let header: Header = bytemuck::pod_read_unaligned(header);
        let file = self.file()?;
        let channel = file.message_channel(topic, type_name)?;
        file.write(channel, header.seq as u32, header.stamp_ns, bytes)?;
        self.after_sample(topic)
    }

    /// Logs one frame of an image topic: `image` as received (with its `seq`) and its pixels
    /// (`height` rows of `stride_bytes`; what `ImageSample::pixels` gives). An image whose header
    /// does not describe `pixels` is refused.
    pub fn image(
        &mut self,
        topic: &str,
        image: &ImageHeader,
        pixels: &[u8],
    ) -> Result<(), FullLogError> {
        let encoding = image.validate(pixels.len()).map_err(|e| FullLogError::Sample {
            path: self.dir.clone(),
            topic: topic.into(),
            why: format!("frame {}: {e}", image.header.seq),
        })?;
        let pixels = &pixels[..image.payload_bytes()];
        let stamp = image.header.stamp_ns;
        let sequence = image.header.seq as u32;
        let mut buf = std::mem::take(&mut self.buf);
        encode_raw_image(
            &mut buf,
            &RawImageRef {
                stamp_ns: stamp,
                // The depth map lies on the left camera's grid (DESIGN.md §3).
                frame_id: if topic.starts_with("camera/") { "camera_left" } else { topic },
                width: image.width,
                height: image.height,
                encoding: foxglove_encoding(encoding),
                step: image.stride_bytes,
                data: pixels,
            },
        );
        let result = (|| {
            let file = self.file()?;
            let (header_channel, pixel_channel) = file.image_channels(topic)?;
            // The header first: a reader that finds pixels without it knows the frame is cut.
            file.write(header_channel, sequence, stamp, bytemuck::bytes_of(image))?;
            file.write(pixel_channel, sequence, stamp, &buf)
        })();
        self.buf = buf;
        result?;
        self.after_sample(topic)
    }

    /// The file being written.
    pub fn path(&self) -> Option<&Path> {
        self.file.as_ref().map(|f| f.path.as_path())
    }

    /// Samples written per topic so far.
    pub fn samples(&self) -> &BTreeMap<String, u64> {
        &self.summary.samples
    }

    /// Closes the open file (summary, footer, fsync) and says what was written.
    pub fn finish(mut self) -> Result<FullLogSummary, FullLogError> {
        if let Some(file) = self.file.take() {
            self.summary.bytes += file.close()?;
        }
        Ok(std::mem::take(&mut self.summary))
    }
}

/// `ms3l::TypeName` of a message type: from the table of known types, else from the Rust path.
fn type_name<M: Message>() -> String {
    if let Some((_, name, _)) =
        MESSAGE_TYPES.iter().find(|(t, _, n)| *t == M::TOPIC.name && *n == size_of::<M>())
    {
        return (*name).to_string();
    }
    let full = std::any::type_name::<M>();
    format!("ms3l::{}", full.rsplit("::").next().unwrap_or(full))
}

/// Work for the log thread.
enum Entry {
    Message { topic: &'static str, type_name: String, bytes: Vec<u8> },
    Image { topic: &'static str, header: ImageHeader, pixels: Vec<u8> },
}

impl Entry {
    fn bytes(&self) -> usize {
        match self {
            Entry::Message { bytes, .. } => bytes.len(),
            Entry::Image { pixels, .. } => pixels.len(),
        }
    }
}

/// A [`FullLogWriter`] on a thread of its own: the receiving thread copies each sample out of
/// shared memory into a queue (so the sample is released at once) and never waits for the disk.
/// When the writer falls behind by the queue's bytes or entries, samples are dropped and counted.
pub struct FullLogThread {
    jobs: Option<mpsc::SyncSender<Entry>>,
    /// Pixel buffers the thread is done with, reused so a frame costs no allocation.
    spare: mpsc::Receiver<Vec<u8>>,
    queued: Arc<AtomicUsize>,
    max_queued_bytes: usize,
    dropped: AtomicU64,
    handle: Option<std::thread::JoinHandle<Result<FullLogSummary, FullLogError>>>,
}

impl FullLogThread {
    /// Opens the log in `dir` here (so a bad folder is an error now, not later) and starts the
    /// thread, with room for `max_queued_bytes` of samples (at least one frame) waiting to be
    /// written.
    pub fn spawn(
        dir: &Path,
        options: FullLogOptions,
        max_queued_bytes: usize,
    ) -> Result<Self, FullLogError> {
        let mut writer = FullLogWriter::create(dir, options)?;
        let (jobs, inbox) = mpsc::sync_channel::<Entry>(4096);
        let (give_back, spare) = mpsc::channel::<Vec<u8>>();
        let queued = Arc::new(AtomicUsize::new(0));
        let in_queue = queued.clone();
        let handle = std::thread::Builder::new()
            .name("full-log".into())
            .spawn(move || {
                while let Ok(entry) = inbox.recv() {
                    in_queue.fetch_sub(entry.bytes(), Ordering::Relaxed);
                    let written = match entry {
                        Entry::Message { topic, type_name, bytes } => {
                            writer.raw_message(topic, &type_name, &bytes)
                        }
                        Entry::Image { topic, header, pixels } => {
                            let written = writer.image(topic, &header, &pixels);
                            let _ = give_back.send(pixels);
                            written
                        }
                    };
                    match written {
                        Ok(()) => {}
                        // One malformed sample from another process is skipped, not the log.
                        Err(e @ FullLogError::Sample { .. }) => {
                            tracing::warn!(error = %e, "full log: sample skipped");
                        }
                        // The disk or the MCAP writer failed: what was synced stays readable.
                        Err(e) => return Err(e),
                    }
                }
                writer.finish()
            })
            .map_err(io(dir))?;
        Ok(Self {
            jobs: Some(jobs),
            spare,
            queued,
            max_queued_bytes,
            dropped: AtomicU64::new(0),
            handle: Some(handle),
        })
    }

    fn queue(&self, entry: Entry) -> Result<(), Refused> {
        let Some(jobs) = self.jobs.as_ref() else { return Err(Refused::Gone) };
        let bytes = entry.bytes();
        // One sample is always admitted into an empty queue, so a frame larger than the limit
        // is still logged when the writer keeps up.
        let queued = self.queued.load(Ordering::Relaxed);
        if queued > 0 && queued + bytes > self.max_queued_bytes {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return Err(Refused::Full);
        }
        self.queued.fetch_add(bytes, Ordering::Relaxed);
        jobs.try_send(entry).map_err(|e| {
            self.queued.fetch_sub(bytes, Ordering::Relaxed);
            match e {
                mpsc::TrySendError::Full(_) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                    Refused::Full
                }
                mpsc::TrySendError::Disconnected(_) => Refused::Gone,
            }
        })
    }

    /// Queues one fixed-size sample (`header` as received).
    pub fn message<M: Message>(&self, header: &Header, msg: &M) -> Result<(), Refused> {
        let mut bytes = Vec::with_capacity(HEADER_BYTES + size_of::<M>());
        bytes.extend_from_slice(bytemuck::bytes_of(header));
        bytes.extend_from_slice(bytemuck::bytes_of(msg));
        self.queue(Entry::Message { topic: M::TOPIC.name, type_name: type_name::<M>(), bytes })
    }

    /// Queues one frame of `topic` (e.g. `topics::CAMERA_LEFT.name`): its header and pixels, as
    /// `ImageSample::header` and `ImageSample::pixels` give them. The pixels are copied here, so
    /// the sample can be dropped right after.
    pub fn image(
        &self,
        topic: &'static str,
        header: &ImageHeader,
        pixels: &[u8],
    ) -> Result<(), Refused> {
        let mut buf = self.spare.try_recv().unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(&pixels[..header.payload_bytes().min(pixels.len())]);
        self.queue(Entry::Image { topic, header: *header, pixels: buf })
    }

    /// Samples dropped because the writer was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Writes what is queued, closes the file and says what was written (or why writing
    /// stopped: the files keep what was synced before the error).
    pub fn finish(mut self) -> Result<FullLogSummary, FullLogError> {
        self.jobs = None;
        match self.handle.take().map(std::thread::JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(FullLogError::Io {
                path: PathBuf::new(),
                source: std::io::Error::other("the full-log thread panicked"),
            }),
            None => Ok(FullLogSummary::default()),
        }
    }
}

impl Drop for FullLogThread {
    fn drop(&mut self) {
        // Closing the queue ends the thread after what was queued; the file is closed properly.
        self.jobs = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// What a sample of a full log is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleKind {
    /// A fixed-size message: `Header` (48 bytes) then the payload.
    Message,
    /// A frame: `ImageHeader` (64 bytes) then `height × stride_bytes` bytes of pixels.
    Image,
}

/// One sample read back from a full log, byte for byte as it was in shared memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggedSample {
    /// The live topic (`camera/left`, `base/state`, …).
    pub topic: String,
    /// The sample's `Header::stamp_ns` when it was logged (CLOCK_MONOTONIC of the recording).
    pub log_time_ns: u64,
    /// Message or image.
    pub kind: SampleKind,
    /// [`SampleKind::Message`]: header + payload; [`SampleKind::Image`]: image header + pixels.
    pub bytes: Vec<u8>,
}

impl LoggedSample {
    /// The sample's header (an image header starts with it).
    pub fn header(&self) -> Option<Header> {
        self.bytes.get(..HEADER_BYTES).map(bytemuck::pod_read_unaligned)
    }

    /// An image sample's header and pixels.
    pub fn image(&self) -> Option<(ImageHeader, &[u8])> {
        if self.kind != SampleKind::Image {
            return None;
        }
        let header: ImageHeader =
            bytemuck::pod_read_unaligned(self.bytes.get(..IMAGE_HEADER_BYTES)?);
        Some((header, &self.bytes[IMAGE_HEADER_BYTES..]))
    }

    /// The payload of a message sample whose payload is exactly an `M`.
    pub fn message<M: Pod>(&self) -> Option<(Header, M)> {
        if self.kind != SampleKind::Message || self.bytes.len() != HEADER_BYTES + size_of::<M>() {
            return None;
        }
        let header = self.header()?;
        Some((header, bytemuck::pod_read_unaligned(&self.bytes[HEADER_BYTES..])))
    }

    /// The payload bytes after the header (message or image).
    pub fn payload(&self) -> &[u8] {
        let at = match self.kind {
            SampleKind::Message => HEADER_BYTES,
            SampleKind::Image => IMAGE_HEADER_BYTES,
        };
        self.bytes.get(at..).unwrap_or_default()
    }
}

/// A file that ended before its summary: everything before `offset` was read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cut {
    /// The file.
    pub path: PathBuf,
    /// Where reading stopped (bytes from the start).
    pub offset: u64,
    /// Bytes that could not be read: from `offset` to the end of the file, plus any chunk in
    /// between whose CRC did not match.
    pub unreadable_bytes: u64,
    /// Frames whose header or pixels were on the other side of the cut.
    pub lost_frames: u64,
    /// Why reading stopped.
    pub why: String,
}

/// How a channel's messages are to be read.
#[derive(Debug, Clone)]
enum Layout {
    Message(String),
    ImageHeader(String),
    ImagePixels(String),
}

/// A frame's header waiting for its pixels.
struct PendingFrame {
    sequence: u32,
    log_time: u64,
    header: Vec<u8>,
}

/// One file being read, a top-level record at a time.
struct FileStream {
    path: PathBuf,
    file: BufReader<File>,
    len: u64,
    offset: u64,
    body: Vec<u8>,
    channels: HashMap<u16, Layout>,
    pending: HashMap<String, PendingFrame>,
    decoded: VecDeque<LoggedSample>,
    corrupt_bytes: u64,
    lost_frames: u64,
    corrupt_why: Option<String>,
    done: bool,
    cut: Option<Cut>,
}

/// Largest top-level record the reader accepts (a chunk of several full-HD frames is far below).
const MAX_RECORD_BYTES: u64 = 1 << 30;

/// Reads until `buf` is full or the file ends; returns the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

impl FileStream {
    /// Opens `path` and checks that it is a full log of this format (header profile, then the
    /// recording metadata before any data).
    fn open(path: &Path) -> Result<Self, FullLogError> {
        let file = File::open(path).map_err(io(path))?;
        let len = file.metadata().map_err(io(path))?.len();
        let mut stream = Self {
            path: path.to_path_buf(),
            file: BufReader::with_capacity(1 << 20, file),
            len,
            offset: 0,
            body: Vec::new(),
            channels: HashMap::new(),
            pending: HashMap::new(),
            decoded: VecDeque::new(),
            corrupt_bytes: 0,
            lost_frames: 0,
            corrupt_why: None,
            done: false,
            cut: None,
        };
        let not_full =
            |why: &str| FullLogError::NotFullLog { path: path.to_path_buf(), why: why.to_string() };
        let mut magic = [0u8; 8];
        let n = read_full(&mut stream.file, &mut magic).map_err(io(path))?;
        if n < magic.len() {
            if magic[..n] == mcap::MAGIC[..n] {
                // The writer died while creating the file: nothing to read, nothing wrong.
                stream.stop("the file ends inside the MCAP magic");
                return Ok(stream);
            }
            return Err(not_full("not an MCAP file"));
        }
        if magic != mcap::MAGIC {
            return Err(not_full("not an MCAP file"));
        }
        stream.offset = 8;
        let mut profile_ok = false;
        loop {
            let Some(opcode) = stream.next_record()? else {
                return Ok(stream); // cut before the metadata: no samples
            };
            let record = mcap::parse_record(opcode, &stream.body).map_err(mcap_err(path))?;
            match record {
                Record::Header(h) => {
                    if h.profile != PROFILE {
                        return Err(not_full(&format!(
                            "MCAP profile {:?}, not {PROFILE:?} (a dataset episode? those are \
                             read by `ms3l train`)",
                            h.profile
                        )));
                    }
                    profile_ok = true;
                }
                Record::Metadata(m) if m.name == RECORDING_METADATA => {
                    if !profile_ok {
                        return Err(not_full("no MCAP header before the recording metadata"));
                    }
                    let json = m.metadata.get("json").ok_or_else(|| {
                        not_full(&format!("{RECORDING_METADATA} metadata without its json"))
                    })?;
                    let v: serde_json::Value = serde_json::from_str(json)
                        .map_err(|e| not_full(&format!("{RECORDING_METADATA} metadata: {e}")))?;
                    return match v.get("format").and_then(serde_json::Value::as_u64) {
                        Some(FORMAT) => Ok(stream),
                        _ => Err(FullLogError::Version {
                            path: path.to_path_buf(),
                            found: v.get("format").map_or("none".into(), |f| f.to_string()),
                        }),
                    };
                }
                Record::Metadata(_) => {}
                _ => {
                    return Err(not_full(&format!(
                        "no {RECORDING_METADATA} metadata before the data"
                    )));
                }
            }
        }
    }

    /// Stops reading here: the rest of the file is unreadable.
    fn stop(&mut self, why: &str) {
        self.done = true;
        self.lost_frames += self.pending.len() as u64;
        self.pending.clear();
        let why = match self.corrupt_why.take() {
            Some(c) => format!("{why}; earlier: {c}"),
            None => why.to_string(),
        };
        self.cut = Some(Cut {
            path: self.path.clone(),
            offset: self.offset,
            unreadable_bytes: self.len.saturating_sub(self.offset) + self.corrupt_bytes,
            lost_frames: self.lost_frames,
            why,
        });
    }

    /// The next top-level record into `self.body`; `None` at the end of the data (or a cut,
    /// which is recorded).
    fn next_record(&mut self) -> Result<Option<u8>, FullLogError> {
        if self.done {
            return Ok(None);
        }
        let mut head = [0u8; 9];
        let n = read_full(&mut self.file, &mut head).map_err(io(&self.path))?;
        if n == 0 {
            self.stop("the file ends without its summary (the writer did not finish)");
            return Ok(None);
        }
        if n < head.len() {
            self.stop("the file ends inside a record header");
            return Ok(None);
        }
        let opcode = head[0];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&head[1..]);
        let len = u64::from_le_bytes(len_bytes);
        let left = self.len.saturating_sub(self.offset + 9);
        if opcode == 0 {
            // Zeros where a record should start: space the file system allocated but the
            // writer never filled (power loss).
            self.stop("zeros where a record should start");
            return Ok(None);
        }
        if len > left {
            self.stop(&format!("a record of {len} bytes is cut after {left} bytes"));
            return Ok(None);
        }
        if len > MAX_RECORD_BYTES {
            // No writer of this format makes such a record (a chunk holds a few frames): a
            // damaged length, which must not become an allocation of that size.
            self.stop(&format!("a record claims {len} bytes"));
            return Ok(None);
        }
        self.body.resize(len as usize, 0);
        let got = read_full(&mut self.file, &mut self.body).map_err(io(&self.path))?;
        if got as u64 != len {
            self.stop("the file ends inside a record");
            return Ok(None);
        }
        self.offset += 9 + len;
        Ok(Some(opcode))
    }

    /// Decodes records until at least one sample is ready or the file is done.
    fn next_sample(&mut self) -> Result<Option<LoggedSample>, FullLogError> {
        loop {
            if let Some(s) = self.decoded.pop_front() {
                return Ok(Some(s));
            }
            let Some(opcode) = self.next_record()? else { return Ok(None) };
            let start = self.offset - 9 - self.body.len() as u64;
            let body = std::mem::take(&mut self.body);
            let result = self.handle_top(opcode, &body, start);
            self.body = body;
            result?;
        }
    }

    fn handle_top(&mut self, opcode: u8, body: &[u8], start: u64) -> Result<(), FullLogError> {
        match opcode {
            op::CHUNK => {
                // Every record of the chunk is decoded (and its CRC checked) before any is used,
                // so a damaged chunk contributes nothing rather than half a chunk.
                let records: Result<Vec<Record<'static>>, mcap::McapError> =
                    match mcap::parse_record(opcode, body) {
                        // The chunk reader already hands out owned records: `into_owned` moves.
                        Ok(Record::Chunk { header, data }) => {
                            mcap::read::ChunkReader::new(header, &data)
                                .and_then(|r| r.map(|r| r.map(Record::into_owned)).collect())
                        }
                        Ok(_) => Ok(Vec::new()),
                        Err(e) => Err(e),
                    };
                match records {
                    Ok(records) => {
                        for r in records {
                            self.handle(r)?;
                        }
                    }
                    Err(e) => {
                        // The framing is intact, so the records after this chunk still read.
                        self.corrupt_bytes += 9 + body.len() as u64;
                        self.corrupt_why = Some(format!("chunk at byte {start}: {e}"));
                        tracing::warn!(
                            file = %self.path.display(),
                            at = start,
                            error = %e,
                            "full log: damaged chunk skipped"
                        );
                    }
                }
            }
            op::SCHEMA | op::CHANNEL | op::MESSAGE => {
                let record = mcap::parse_record(opcode, body).map_err(mcap_err(&self.path))?;
                self.handle(record)?;
            }
            op::DATA_END | op::FOOTER => {
                // The data section is complete; the summary after it is not needed.
                self.done = true;
                self.lost_frames += self.pending.len() as u64;
                self.pending.clear();
                if self.corrupt_bytes > 0 || self.lost_frames > 0 {
                    let why = self.corrupt_why.take().unwrap_or_else(|| "frames lost".into());
                    self.cut = Some(Cut {
                        path: self.path.clone(),
                        offset: self.offset,
                        unreadable_bytes: self.corrupt_bytes,
                        lost_frames: self.lost_frames,
                        why,
                    });
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn handle(&mut self, record: Record<'_>) -> Result<(), FullLogError> {
        match record {
            Record::Channel(ch) => {
                let topic = ch.metadata.get(TOPIC_KEY).cloned();
                let layout = match (topic, ch.metadata.get(LAYOUT_KEY).map(String::as_str)) {
                    (Some(t), Some("message")) => Layout::Message(t),
                    (Some(t), Some("image_header")) => Layout::ImageHeader(t),
                    (Some(t), Some("image_pixels")) => Layout::ImagePixels(t),
                    // A channel a later version added: not ours to read.
                    _ => return Ok(()),
                };
                self.channels.insert(ch.id, layout);
            }
            Record::Message { header, data } => {
                let Some(layout) = self.channels.get(&header.channel_id).cloned() else {
                    return Ok(());
                };
                let bad = |topic: &str, why: String| FullLogError::Sample {
                    path: self.path.clone(),
                    topic: topic.to_string(),
                    why,
                };
                match layout {
                    Layout::Message(topic) => {
                        if data.len() < HEADER_BYTES {
                            return Err(bad(&topic, format!("message of {} bytes", data.len())));
                        }
                        self.decoded.push_back(LoggedSample {
                            topic,
                            log_time_ns: header.log_time,
                            kind: SampleKind::Message,
                            bytes: data.into_owned(),
                        });
                    }
                    Layout::ImageHeader(topic) => {
                        if data.len() != IMAGE_HEADER_BYTES {
                            return Err(bad(
                                &topic,
                                format!("image header of {} bytes", data.len()),
                            ));
                        }
                        let frame = PendingFrame {
                            sequence: header.sequence,
                            log_time: header.log_time,
                            header: data.into_owned(),
                        };
                        if self.pending.insert(topic, frame).is_some() {
                            self.lost_frames += 1;
                        }
                    }
                    Layout::ImagePixels(topic) => {
                        let Some(frame) = self.pending.remove(&topic) else {
                            self.lost_frames += 1;
                            return Ok(());
                        };
                        if frame.sequence != header.sequence {
                            // Both are lost: the header's pixels and these pixels' header.
                            self.lost_frames += 2;
                            return Ok(());
                        }
                        let raw =
                            decode_raw_image(&data).map_err(|e| bad(&topic, e.to_string()))?;
                        let image: ImageHeader = bytemuck::pod_read_unaligned(&frame.header);
                        if image.payload_bytes() != raw.data.len() {
                            return Err(bad(
                                &topic,
                                format!(
                                    "frame {}: header says {} bytes of pixels, image has {}",
                                    image.header.seq,
                                    image.payload_bytes(),
                                    raw.data.len()
                                ),
                            ));
                        }
                        let mut bytes = frame.header;
                        bytes.extend_from_slice(raw.data);
                        self.decoded.push_back(LoggedSample {
                            topic,
                            log_time_ns: frame.log_time,
                            kind: SampleKind::Image,
                            bytes,
                        });
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// A sample waiting in the reorder window, ordered by log time, then by when it was read.
struct Queued {
    log_time: u64,
    arrival: u64,
    sample: LoggedSample,
}

impl PartialEq for Queued {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time, self.arrival) == (other.log_time, other.arrival)
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.log_time, self.arrival).cmp(&(other.log_time, other.arrival))
    }
}

/// Reads a full log (one file, or every `*.mcap` of a folder in name order) as samples in log-time
/// order.
///
/// Samples are written in the order the recorder received them, which differs from stamp order
/// by the pipeline's latency (a depth map arrives after a sonar reading born later). The reader
/// puts them in order through a window ([`FullLogReader::with_reorder_window`], 1 s by default,
/// and at most 256 MiB): a sample is handed out once one logged a window later has been read.
/// Samples with equal log times keep the order they were written in.
pub struct FullLogReader {
    files: Vec<PathBuf>,
    next_file: usize,
    stream: Option<FileStream>,
    heap: BinaryHeap<Reverse<Queued>>,
    arrival: u64,
    newest: u64,
    window_ns: u64,
    queued_bytes: usize,
    max_queued_bytes: usize,
    cuts: Vec<Cut>,
    exhausted: bool,
}

impl std::fmt::Debug for FullLogReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FullLogReader").field("files", &self.files).finish()
    }
}

impl FullLogReader {
    /// Opens a log file or a folder of them. Every file's format is checked here, so a log of
    /// another version is refused before anything is read.
    pub fn open(path: &Path) -> Result<Self, FullLogError> {
        let files = if path.is_dir() {
            let mut files = Vec::new();
            for entry in std::fs::read_dir(path).map_err(io(path))? {
                let p = entry.map_err(io(path))?.path();
                if p.extension().is_some_and(|e| e == "mcap") && p.is_file() {
                    files.push(p);
                }
            }
            files.sort();
            if files.is_empty() {
                return Err(FullLogError::Empty(path.to_path_buf()));
            }
            files
        } else {
            vec![path.to_path_buf()]
        };
        for f in &files {
            FileStream::open(f)?;
        }
        Ok(Self {
            files,
            next_file: 0,
            stream: None,
            heap: BinaryHeap::new(),
            arrival: 0,
            newest: 0,
            window_ns: 1_000_000_000,
            queued_bytes: 0,
            max_queued_bytes: 256 << 20,
            cuts: Vec::new(),
            exhausted: false,
        })
    }

    /// How far out of stamp order samples may have been written and still come out in order.
    pub fn with_reorder_window(mut self, window: Duration) -> Self {
        self.window_ns = window.as_nanos().min(u64::MAX as u128) as u64;
        self
    }

    /// The files, in the order they are read.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// The files read so far that were cut short (or had damaged chunks), with what was lost.
    pub fn cuts(&self) -> &[Cut] {
        &self.cuts
    }

    /// The next sample in file order, across files.
    fn pull(&mut self) -> Result<Option<LoggedSample>, FullLogError> {
        loop {
            if self.stream.is_none() {
                let Some(path) = self.files.get(self.next_file) else { return Ok(None) };
                self.next_file += 1;
                self.stream = Some(FileStream::open(path)?);
            }
            let Some(stream) = self.stream.as_mut() else { continue };
            if let Some(s) = stream.next_sample()? {
                return Ok(Some(s));
            }
            if let Some(cut) = stream.cut.take() {
                tracing::warn!(
                    file = %cut.path.display(),
                    at = cut.offset,
                    unreadable_bytes = cut.unreadable_bytes,
                    lost_frames = cut.lost_frames,
                    why = %cut.why,
                    "full log cut short; the samples before the cut were read"
                );
                self.cuts.push(cut);
            }
            self.stream = None;
        }
    }
}

impl Iterator for FullLogReader {
    type Item = Result<LoggedSample, FullLogError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(Reverse(top)) = self.heap.peek() {
                let ripe = self.exhausted
                    || top.log_time.saturating_add(self.window_ns) < self.newest
                    || self.queued_bytes > self.max_queued_bytes;
                if ripe {
                    let Reverse(q) = self.heap.pop()?;
                    self.queued_bytes -= q.sample.bytes.len();
                    return Some(Ok(q.sample));
                }
            }
            if self.exhausted {
                return None;
            }
            match self.pull() {
                Ok(Some(sample)) => {
                    self.newest = self.newest.max(sample.log_time_ns);
                    self.queued_bytes += sample.bytes.len();
                    self.heap.push(Reverse(Queued {
                        log_time: sample.log_time_ns,
                        arrival: self.arrival,
                        sample,
                    }));
                    self.arrival += 1;
                }
                Ok(None) => self.exhausted = true,
                Err(e) => {
                    self.exhausted = true;
                    return Some(Err(e));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ms3l-full-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    const W: u32 = 40;
    const H: u32 = 30;

    fn frame_header(seq: u64) -> Header {
        Header {
            stamp_ns: 1_000_000_000 + seq * 33_333_333,
            seq,
            sim_time_ns: seq * 33_333_333,
            flags: Header::SIMULATED,
            ..Default::default()
        }
    }

    /// What was written, as the reader should give it back: (topic, log time, bytes).
    type Expected = Vec<(String, u64, Vec<u8>)>;

    /// Writes `frames` frames the way `ms3l-sim` publishes them (left, depth of that frame, base
    /// state and truth derived from it, tele-op and sonar born with it), with the base state
    /// written *before* the frame it is stamped with to exercise the reorder window.
    fn write_frames(w: &mut FullLogWriter, frames: u64) -> Expected {
        let mut expected = Vec::new();
        for i in 0..frames {
            let born = frame_header(i);
            let rgb: Vec<u8> = (0..W * H * 3).map(|p| (p as u64 * 7 + i * 13) as u8).collect();
            let left = ImageHeader::packed(born, W, H, ImageEncoding::Rgb8);
            let mut derived = Header { seq: i, ..born };
            derived.derive_from_frame(&born);
            let depth_values: Vec<f32> = (0..W * H)
                .map(|p| if p % 17 == 0 { f32::NAN } else { 0.5 + (p + i as u32) as f32 * 0.01 })
                .collect();
            let depth = ImageHeader::packed(derived, W, H, ImageEncoding::Depth32F);
            let state = BaseState { x_m: i as f64 * 0.1, v_mps: 0.3, ..Default::default() };
            // Born 10 ms before the frame but logged after it: the reader must put it first.
            let mut late_state = derived;
            late_state.stamp_ns -= 10_000_000;
            w.image("camera/left", &left, &rgb).unwrap();
            w.image("camera/depth", &depth, bytemuck::cast_slice(&depth_values)).unwrap();
            let teleop = TeleopCmd { linear: 0.5, angular: -0.1, deadman: 1, ..Default::default() };
            w.message(&born, &teleop).unwrap();
            w.message(&late_state, &state).unwrap();
            let bytes = |h: &ImageHeader, px: &[u8]| {
                let mut b = bytemuck::bytes_of(h).to_vec();
                b.extend_from_slice(px);
                b
            };
            expected.push(("camera/left".into(), born.stamp_ns, bytes(&left, &rgb)));
            expected.push((
                "camera/depth".into(),
                born.stamp_ns,
                bytes(&depth, bytemuck::cast_slice(&depth_values)),
            ));
            expected.push(("teleop/cmd".into(), born.stamp_ns, {
                let mut b = bytemuck::bytes_of(&born).to_vec();
                b.extend_from_slice(bytemuck::bytes_of(&teleop));
                b
            }));
            expected.push(("base/state".into(), late_state.stamp_ns, {
                let mut b = bytemuck::bytes_of(&late_state).to_vec();
                b.extend_from_slice(bytemuck::bytes_of(&state));
                b
            }));
        }
        expected
    }

    fn read_all(path: &Path) -> (Vec<LoggedSample>, Vec<Cut>) {
        let mut reader = FullLogReader::open(path).unwrap();
        let samples: Vec<LoggedSample> = reader.by_ref().map(|s| s.unwrap()).collect();
        (samples, reader.cuts().to_vec())
    }

    fn sorted(mut expected: Expected) -> Expected {
        // Stable: equal stamps keep the written order, as the reader keeps it.
        expected.sort_by_key(|(_, t, _)| *t);
        expected
    }

    #[test]
    fn every_sample_comes_back_byte_identical_in_log_time_order() {
        let dir = scratch("roundtrip");
        let mut w = FullLogWriter::create(&dir, FullLogOptions::default()).unwrap();
        let expected = sorted(write_frames(&mut w, 6));
        let summary = w.finish().unwrap();
        assert_eq!(summary.files.len(), 1);
        assert_eq!(summary.samples["camera/left"], 6);
        assert_eq!(summary.samples.values().sum::<u64>(), 24);
        let (samples, cuts) = read_all(&dir);
        assert_eq!(cuts, Vec::new());
        let got: Expected =
            samples.iter().map(|s| (s.topic.clone(), s.log_time_ns, s.bytes.clone())).collect();
        assert_eq!(got.len(), expected.len());
        assert!(got == expected, "samples differ from what was written");
        // Typed access.
        let (h, state) = samples[0].message::<BaseState>().unwrap();
        assert_eq!((h.seq, state.x_m), (0, 0.0));
        let depth = samples.iter().find(|s| s.topic == "camera/depth").unwrap();
        let (image, px) = depth.image().unwrap();
        assert_eq!(image.encoding().unwrap(), ImageEncoding::Depth32F);
        let values: Vec<f32> =
            px.chunks_exact(4).map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]])).collect();
        assert!(values[0].is_nan() && values[1] == 0.5 + 0.01);
        assert_eq!(image.header.source_frame().map(|f| f.0), Some(0));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_file_is_a_foxglove_image_log_with_the_format_declared() {
        let dir = scratch("foxglove");
        let mut w = FullLogWriter::create(&dir, FullLogOptions::default()).unwrap();
        write_frames(&mut w, 2);
        let summary = w.finish().unwrap();
        let bytes = std::fs::read(&summary.files[0]).unwrap();
        let summary_section = mcap::Summary::read(&bytes).unwrap().unwrap();
        let topics: Vec<(&str, &str)> = summary_section
            .channels
            .values()
            .map(|c| (c.topic.as_str(), c.schema.as_ref().map_or("", |s| s.name.as_str())))
            .collect();
        assert!(topics.contains(&("/camera/left", "foxglove.RawImage")), "{topics:?}");
        assert!(topics.contains(&("/camera/depth", "foxglove.RawImage")), "{topics:?}");
        assert!(topics.contains(&("/raw/base/state", "ms3l::BaseState")), "{topics:?}");
        assert!(topics.contains(&("/raw/camera/left", "ms3l::ImageHeader")), "{topics:?}");
        let depth = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .find(|m| m.channel.topic == "/camera/depth")
            .unwrap();
        let image = decode_raw_image(&depth.data).unwrap();
        assert_eq!((image.encoding, image.step, image.width), ("32FC1", W * 4, W));
        let index = &summary_section.metadata_indexes;
        assert_eq!(index.iter().filter(|m| m.name == RECORDING_METADATA).count(), 1);
        let meta = mcap::read::metadata(&bytes, &index[0]).unwrap();
        let v: serde_json::Value = serde_json::from_str(&meta.metadata["json"]).unwrap();
        assert_eq!(v["format"], 1);
        assert!(v["topics"].as_array().unwrap().iter().any(|t| t["type"] == "ms3l::SimTruth"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// (start, end) of every top-level chunk record, found by walking the records.
    fn chunk_spans(file: &[u8]) -> Vec<(usize, usize)> {
        let mut chunks = Vec::new();
        let mut at = 8;
        while at + 9 <= file.len() {
            let len = u64::from_le_bytes(file[at + 1..at + 9].try_into().unwrap()) as usize;
            if file[at] == op::CHUNK {
                chunks.push((at, at + 9 + len));
            }
            if file[at] == op::DATA_END {
                break;
            }
            at += 9 + len;
        }
        chunks
    }

    #[test]
    fn a_file_cut_mid_chunk_yields_the_complete_chunks() {
        let dir = scratch("cut");
        let options = FullLogOptions { chunk_bytes: 16 << 10, ..Default::default() };
        let mut w = FullLogWriter::create(&dir, options).unwrap();
        let expected = write_frames(&mut w, 20);
        let summary = w.finish().unwrap();
        let path = &summary.files[0];
        let full = std::fs::read(path).unwrap();
        let chunks = chunk_spans(&full);
        assert!(chunks.len() > 4, "{} chunks", chunks.len());
        // Cut in the middle of the 4th chunk: the first three are whole.
        let (start, end) = chunks[3];
        let cut_at = (start + end) / 2;
        std::fs::write(path, &full[..cut_at]).unwrap();
        let (samples, cuts) = read_all(&dir);
        assert_eq!(cuts.len(), 1, "{cuts:?}");
        assert_eq!(cuts[0].unreadable_bytes, (cut_at - start) as u64, "{cuts:?}");
        assert_eq!(cuts[0].offset, start as u64);
        assert!(cuts[0].path == *path);
        // Independently: the samples the three whole chunks hold (a frame is its header and
        // pixel messages; a header whose pixels are in the lost chunk is no sample).
        let mut topics = HashMap::new();
        let (mut whole, mut open_header) = (0usize, false);
        for &(s, e) in &chunks[..3] {
            let Record::Chunk { header, data } =
                mcap::parse_record(op::CHUNK, &full[s + 9..e]).unwrap()
            else {
                panic!("not a chunk")
            };
            for r in mcap::read::ChunkReader::new(header, &data).unwrap() {
                match r.unwrap() {
                    Record::Channel(c) => {
                        topics.insert(c.id, c.metadata[LAYOUT_KEY].clone());
                    }
                    Record::Message { header, .. } => match topics[&header.channel_id].as_str() {
                        "image_header" => open_header = true,
                        "image_pixels" => {
                            whole += 1;
                            open_header = false;
                        }
                        _ => whole += 1,
                    },
                    _ => {}
                }
            }
        }
        assert_eq!(samples.len(), whole);
        assert_eq!(cuts[0].lost_frames, u64::from(open_header), "{cuts:?}");
        // And they are the first ones written, byte for byte.
        let mut positions: Vec<usize> = samples
            .iter()
            .map(|s| {
                expected
                    .iter()
                    .position(|(t, time, b)| {
                        *t == s.topic && *time == s.log_time_ns && *b == s.bytes
                    })
                    .unwrap()
            })
            .collect();
        positions.sort();
        assert!(positions.iter().copied().eq(0..whole), "{positions:?}");
        // A file that ends exactly after a chunk (a writer killed between chunks) is read whole
        // up to there, with nothing unreadable.
        std::fs::write(path, &full[..chunks[3].0]).unwrap();
        let (again, cuts) = read_all(&dir);
        assert_eq!((cuts.len(), cuts[0].unreadable_bytes), (1, 0), "{cuts:?}");
        assert!(again.len() <= samples.len());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_damaged_chunk_is_skipped_and_the_rest_still_reads() {
        let dir = scratch("crc");
        let options = FullLogOptions { chunk_bytes: 16 << 10, ..Default::default() };
        let mut w = FullLogWriter::create(&dir, options).unwrap();
        let expected = write_frames(&mut w, 10);
        let path = w.finish().unwrap().files[0].clone();
        let mut bytes = std::fs::read(&path).unwrap();
        // Flip a byte in the middle of the third chunk's compressed data (bit rot).
        let chunks = chunk_spans(&bytes);
        assert!(chunks.len() > 4, "{} chunks", chunks.len());
        let (start, end) = chunks[2];
        bytes[(start + end) / 2] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        let (samples, cuts) = read_all(&dir);
        assert_eq!(cuts.len(), 1, "{cuts:?}");
        assert_eq!(cuts[0].unreadable_bytes, (end - start) as u64, "{cuts:?}");
        assert!(cuts[0].why.contains(&format!("chunk at byte {start}")), "{cuts:?}");
        assert!(samples.len() < expected.len() && samples.len() > expected.len() / 3);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_folder_is_read_across_files_in_order() {
        let dir = scratch("rotate");
        let options = FullLogOptions { chunk_bytes: 8 << 10, file_bytes: 40 << 10 };
        let mut w = FullLogWriter::create(&dir, options).unwrap();
        let expected = sorted(write_frames(&mut w, 20));
        let summary = w.finish().unwrap();
        assert!(summary.files.len() > 2, "{:?}", summary.files);
        let (samples, cuts) = read_all(&dir);
        assert!(cuts.is_empty(), "{cuts:?}");
        let got: Expected =
            samples.into_iter().map(|s| (s.topic, s.log_time_ns, s.bytes)).collect();
        assert!(got == expected, "{} of {} samples", got.len(), expected.len());
        // A second writer in the same folder continues the numbering.
        let w = FullLogWriter::create(&dir, options).unwrap();
        let next = w.path().unwrap().to_path_buf();
        assert!(next > *summary.files.last().unwrap(), "{}", next.display());
        drop(w);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn another_format_or_another_mcap_is_refused_naming_the_file() {
        let dir = scratch("version");
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, profile: &str, format: &str| {
            let path = dir.join(name);
            let mut mcap = mcap::WriteOptions::new()
                .profile(profile)
                .create(std::io::BufWriter::new(File::create(&path).unwrap()))
                .unwrap();
            mcap.write_metadata(&records::Metadata {
                name: RECORDING_METADATA.into(),
                metadata: BTreeMap::from([(
                    "json".to_string(),
                    format!(r#"{{"format": {format}, "topics": []}}"#),
                )]),
            })
            .unwrap();
            mcap.finish().unwrap();
            path
        };
        let v2 = write("full-000000.mcap", PROFILE, "2");
        let err = FullLogReader::open(&v2).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, FullLogError::Version { .. }), "{text}");
        assert!(text.contains("full-000000.mcap") && text.contains("format 2"), "{text}");
        // In a folder, the bad file is found before anything is read.
        let err = FullLogReader::open(&dir).unwrap_err().to_string();
        assert!(err.contains("full-000000.mcap"), "{err}");
        let other = write("episode.mcap", "", "1");
        let err = FullLogReader::open(&other).unwrap_err().to_string();
        assert!(err.contains("episode.mcap") && err.contains("not an ms3l full log"), "{err}");
        std::fs::write(dir.join("junk.mcap"), b"hello world").unwrap();
        let err = FullLogReader::open(&dir.join("junk.mcap")).unwrap_err().to_string();
        assert!(err.contains("junk.mcap") && err.contains("not an MCAP file"), "{err}");
        let err = FullLogReader::open(&scratch("empty-missing")).unwrap_err().to_string();
        assert!(err.contains("empty-missing"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_thread_logs_what_the_receiving_thread_hands_it() {
        let dir = scratch("thread");
        let log = FullLogThread::spawn(&dir, FullLogOptions::default(), 64 << 20).unwrap();
        let mut expected = 0;
        for i in 0..10u64 {
            let born = frame_header(i);
            let rgb = vec![i as u8; (W * H * 3) as usize];
            log.image("camera/left", &ImageHeader::packed(born, W, H, ImageEncoding::Rgb8), &rgb)
                .unwrap();
            log.message(&born, &UltrasonicRanges { left_m: 1.0, ..Default::default() }).unwrap();
            expected += 2;
        }
        // A frame whose header does not describe its pixels is skipped; the log goes on.
        let bad = ImageHeader::packed(frame_header(10), W, H, ImageEncoding::Rgb8);
        log.image("camera/left", &bad, &[1, 2, 3]).unwrap();
        log.message(&frame_header(11), &UltrasonicRanges::default()).unwrap();
        expected += 1;
        assert_eq!(log.dropped(), 0);
        let summary = log.finish().unwrap();
        assert_eq!(summary.samples.values().sum::<u64>(), expected);
        let (samples, _) = read_all(&dir);
        assert_eq!(samples.len() as u64, expected);
        let last = samples.iter().rfind(|s| s.topic == "camera/left").unwrap();
        assert_eq!(last.image().unwrap().1, &vec![9u8; (W * H * 3) as usize][..]);
        let sonar = samples.iter().find(|s| s.topic == "ultrasonic/ranges").unwrap();
        assert_eq!(sonar.message::<UltrasonicRanges>().unwrap().1.left_m, 1.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_frame_whose_header_does_not_fit_its_pixels_is_refused() {
        let dir = scratch("badframe");
        let mut w = FullLogWriter::create(&dir, FullLogOptions::default()).unwrap();
        let h = ImageHeader::packed(frame_header(3), W, H, ImageEncoding::Rgb8);
        let err = w.image("camera/left", &h, &[0u8; 10]).unwrap_err().to_string();
        assert!(err.contains("camera/left") && err.contains("frame 3"), "{err}");
        drop(w);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

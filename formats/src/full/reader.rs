//! Reading a full log back, across files, up to where a killed writer stopped.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::protobuf::decode_raw_image;
use bytemuck::Pod;
use mcap::records::{Record, op};
use ms3l_schemas::*;

use super::*;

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
                // Through the bounded reader: mcap's chunk reader trusts the lengths inside a
                // chunk and allocates them up front (a flipped byte aborted the process).
                let mut chunk = crate::bounded::Records::chunk(body);
                let mut records: Result<Vec<Record<'static>>, mcap::McapError> = Ok(Vec::new());
                while let Some(r) = chunk.next_record() {
                    match (r, records.as_mut()) {
                        (Ok(r), Ok(all)) => all.push(r),
                        (Err(e), _) => {
                            records = Err(e);
                            break;
                        }
                        _ => break,
                    }
                }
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

//! Writing episodes: one MCAP file per episode, appended to a dataset folder's index.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::protobuf::{RawImageRef, encode_raw_image};

use super::*;
use crate::sample::{Action, LabelSource, SampleRecord, clip};

/// Metres → millimetres as `16UC1` stores them: 0 for invalid (NaN, ±∞, out of range).
pub fn depth_to_mm(d: f32) -> u16 {
    if d.is_finite() && d > 0.0 && d < 65.535 { (d * 1000.0).round() as u16 } else { 0 }
}

/// One frame to write.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Packed RGB8, `image_size.0 × image_size.1 × 3`.
    pub image: &'a [u8],
    /// (width, height) of `image` in px; must stay the same through an episode.
    pub image_size: (u32, u32),
    /// Metres, row-major, NaN invalid.
    pub depth: Option<(&'a [f32], (u32, u32))>,
    /// The `/ms3l/sample` record; its `stamp_ns` stamps all of the frame's messages.
    pub record: &'a SampleRecord,
}

/// Appends episodes to a dataset folder. One writer owns a folder at a time (an advisory lock on
/// `dir/.lock`, held while the writer lives), so two writers cannot lose each other's index entries.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    index: DatasetIndex,
    chunk_bytes: u64,
    _lock: File,
}

/// Name of the lock file in a dataset folder.
pub const LOCK_FILE: &str = ".lock";

fn lock_folder(dir: &Path) -> Result<File, DatasetError> {
    let path = dir.join(LOCK_FILE);
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&path)
        .map_err(io(&path))?;
    // An advisory lock (flock), released when the file is closed or the process dies.
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            return Err(DatasetError::Busy(dir.to_path_buf()));
        }
        Err(std::fs::TryLockError::Error(source)) => return Err(DatasetError::Io { path, source }),
    }
    // The owner's pid, for the person who finds the folder busy.
    let _ = file.set_len(0).and_then(|()| writeln!(file, "{}", std::process::id()));
    Ok(file)
}

impl DatasetWriter {
    /// Opens (or creates) the dataset in `dir`; new episodes are appended to its index. Fails with
    /// `DatasetError::Busy` while another writer has the folder.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let lock = lock_folder(dir)?;
        let index = if dir.join(INDEX_FILE).exists() {
            DatasetIndex::read(dir)?
        } else {
            DatasetIndex { format: INDEX_FORMAT, episodes: Vec::new() }
        };
        Ok(Self { dir: dir.to_path_buf(), index, chunk_bytes: CHUNK_BYTES, _lock: lock })
    }

    /// The index as it stands: the episodes already in the folder plus those finished here.
    pub fn index(&self) -> &DatasetIndex {
        &self.index
    }

    /// Bytes per compressed chunk (default 4 MiB): what a cut file can lose at most.
    pub fn set_chunk_bytes(&mut self, bytes: u64) {
        self.chunk_bytes = bytes;
    }

    /// Starts a new episode file, `episode-NNNN.mcap` with the first free number; it joins the
    /// index only at `finish`.
    pub fn begin(&mut self, meta: EpisodeMeta) -> Result<EpisodeWriter, DatasetError> {
        let mut n = self.index.episodes.len();
        let file = loop {
            let name = format!("episode-{n:04}.mcap");
            if !self.dir.join(&name).exists() {
                break name;
            }
            n += 1;
        };
        EpisodeWriter::create(&self.dir, file, meta, self.chunk_bytes)
    }

    /// Closes the episode's file and records it in the index.
    pub fn finish(&mut self, episode: EpisodeWriter) -> Result<EpisodeEntry, DatasetError> {
        let entry = episode.close()?;
        self.index.episodes.push(entry.clone());
        self.index.write(&self.dir)?;
        Ok(entry)
    }
}

/// A file under an MCAP writer, counting the bytes that reach it: with buffered chunks
/// (`disable_seeking`), bytes reach the file only when a chunk is complete, so a change in the count
/// is a chunk boundary, the moment to fsync (the episode writer here, the recorder's full log).
pub struct CountingFile {
    file: File,
    written: Arc<AtomicU64>,
}

impl CountingFile {
    /// Wraps `file`; the counter is shared with whoever decides when to sync.
    pub fn new(file: File) -> (Self, Arc<AtomicU64>) {
        let written = Arc::new(AtomicU64::new(0));
        (Self { file, written: written.clone() }, written)
    }
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.written.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

/// One episode's MCAP file being written; hand it to `DatasetWriter::finish` to close it.
///
/// Chunks are assembled in memory and written whole, then the file is synced: a writer killed at
/// any moment leaves every chunk before the current one on disk, readable, and loses at most the
/// chunk being assembled.
pub struct EpisodeWriter {
    path: PathBuf,
    file: String,
    mcap: mcap::Writer<CountingFile>,
    sync: File,
    written: Arc<AtomicU64>,
    synced: u64,
    image_channel: u16,
    depth_channel: u16,
    sample_channel: u16,
    buf: Vec<u8>,
    depth_mm: Vec<u16>,
    frames: u64,
    image_size: Option<(u32, u32)>,
    depth_size: Option<(u32, u32)>,
    labels: BTreeMap<LabelSource, u64>,
    meta: EpisodeMeta,
    dropped: BTreeMap<String, u64>,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter")
            .field("path", &self.path)
            .field("frames", &self.frames)
            .finish()
    }
}

const SAMPLE_SCHEMA: &str = r#"{"title":"ms3l.Sample","type":"object","properties":{
"frame_seq":{"type":"integer"},"stamp_ns":{"type":"integer"},"mode":{"type":"string"},
"label":{"type":"array","items":{"type":"number"}},"label_source":{"type":"string","enum":["human","sensor"]},
"human":{"type":["array","null"],"items":{"type":"number"}},"human_from":{"type":"string"},"sensor":{"type":"array","items":{"type":"number"}},
"sensor_state":{"type":"string"},"sensor_reason":{"type":"string"},
"nav":{"type":["array","null"],"items":{"type":"number"}},"executed":{"type":"array","items":{"type":"number"}},
"executed_source":{"type":"string"},"p_record":{"type":["number","null"]},"deviation":{"type":["number","null"]},
"sonar_m":{"type":"array","items":{"type":["number","null"]}}}}"#;

impl EpisodeWriter {
    fn create(
        dir: &Path,
        file: String,
        meta: EpisodeMeta,
        chunk_bytes: u64,
    ) -> Result<Self, DatasetError> {
        use foxglove::Encode;
        let path = dir.join(&file);
        let mcap_err = |e: mcap::McapError| DatasetError::from_mcap(&path, e);
        let out = File::create_new(&path).map_err(io(&path))?;
        let sync = out.try_clone().map_err(io(&path))?;
        let (out, written) = CountingFile::new(out);
        let mut mcap = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("ms3l ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(chunk_bytes))
            // Whole chunks, written once complete (no placeholder header patched later).
            .disable_seeking(true)
            .create(out)
            .map_err(mcap_err)?;
        let raw = foxglove::schemas::RawImage::get_schema().ok_or_else(|| DatasetError::Mcap {
            path: path.clone(),
            why: "the foxglove SDK has no RawImage schema".into(),
        })?;
        let image_schema =
            mcap.add_schema(&raw.name, &raw.encoding, &raw.data).map_err(mcap_err)?;
        let sample_schema = mcap
            .add_schema("ms3l.Sample", "jsonschema", SAMPLE_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let none = BTreeMap::new();
        let image_channel =
            mcap.add_channel(image_schema, IMAGE_TOPIC, "protobuf", &none).map_err(mcap_err)?;
        let depth_channel =
            mcap.add_channel(image_schema, DEPTH_TOPIC, "protobuf", &none).map_err(mcap_err)?;
        let sample_channel =
            mcap.add_channel(sample_schema, SAMPLE_TOPIC, "json", &none).map_err(mcap_err)?;
        let json = serde_json::to_string(&meta)
            .map_err(|e| DatasetError::Mcap { path: path.clone(), why: e.to_string() })?;
        mcap.write_metadata(&mcap::records::Metadata {
            name: "ms3l.episode".into(),
            metadata: BTreeMap::from([("json".to_string(), json)]),
        })
        .map_err(mcap_err)?;
        let mut writer = Self {
            path,
            file,
            mcap,
            sync,
            written,
            synced: 0,
            image_channel,
            depth_channel,
            sample_channel,
            buf: Vec::new(),
            depth_mm: Vec::new(),
            frames: 0,
            image_size: None,
            depth_size: None,
            labels: BTreeMap::new(),
            meta,
            dropped: BTreeMap::new(),
        };
        // The header, schemas, channels and metadata are on disk before the first frame.
        writer.sync_new_bytes()?;
        Ok(writer)
    }

    /// fsync when bytes reached the file since the last sync (a chunk was completed).
    fn sync_new_bytes(&mut self) -> Result<(), DatasetError> {
        let written = self.written.load(Ordering::Relaxed);
        if written != self.synced {
            self.sync.sync_data().map_err(io(&self.path))?;
            self.synced = written;
        }
        Ok(())
    }

    /// The episode file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Records how many samples each live topic lost during the episode (kept in the index).
    pub fn set_dropped(&mut self, dropped: BTreeMap<String, u64>) {
        self.dropped = dropped;
    }

    /// Appends one frame: image, depth (when given) and sample, all with the frame's index as
    /// MCAP `sequence`. Sizes that do not match or that change, or a non-finite label, sensor or
    /// executed action, are an error.
    pub fn write(&mut self, frame: &Frame<'_>) -> Result<(), DatasetError> {
        let seq = u32::try_from(self.frames).map_err(|_| self.frame_err("episode too long"))?;
        let (w, h) = frame.image_size;
        if frame.image.len() != (w * h * 3) as usize {
            return Err(
                self.frame_err(&format!("image of {} bytes is not {w}×{h}×3", frame.image.len()))
            );
        }
        let r = frame.record;
        if !(r.label.iter().chain(&r.sensor).chain(&r.executed).all(|x| x.is_finite())) {
            return Err(self.frame_err("a label is not finite"));
        }
        // Everything is checked before the first message is written, so a refused frame leaves
        // nothing behind (no image without its sample under this frame's sequence).
        if let Some((depth, (dw, dh))) = frame.depth {
            if depth.len() != (dw * dh) as usize {
                return Err(self.frame_err("depth size does not match its dimensions"));
            }
            if self.depth_size.is_some_and(|s| s != (dw, dh)) {
                return Err(self.frame_err("depth size changed within the episode"));
            }
        }
        if self.image_size.is_some_and(|s| s != (w, h)) {
            return Err(self.frame_err("image size changed within the episode"));
        }
        self.image_size = Some((w, h));
        let stamp = r.stamp_ns;
        let header = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: seq,
            log_time: stamp,
            publish_time: stamp,
        };
        let image = RawImageRef {
            stamp_ns: stamp,
            frame_id: "camera_left",
            width: w,
            height: h,
            encoding: "rgb8",
            step: w * 3,
            data: frame.image,
        };
        encode_raw_image(&mut self.buf, &image);
        let path = self.path.clone();
        let mcap_err = |e: mcap::McapError| DatasetError::from_mcap(&path, e);
        self.mcap
            .write_to_known_channel(&header(self.image_channel), &self.buf)
            .map_err(mcap_err)?;
        if let Some((depth, (dw, dh))) = frame.depth {
            self.depth_size = Some((dw, dh));
            self.depth_mm.clear();
            self.depth_mm.extend(depth.iter().map(|&d| depth_to_mm(d)));
            let depth_image = RawImageRef {
                encoding: "16UC1",
                width: dw,
                height: dh,
                step: dw * 2,
                data: bytemuck::cast_slice(&self.depth_mm),
                ..image
            };
            encode_raw_image(&mut self.buf, &depth_image);
            self.mcap
                .write_to_known_channel(&header(self.depth_channel), &self.buf)
                .map_err(mcap_err)?;
        }
        let mut clipped = r.clone();
        clipped.label = clipped.label.map(clip);
        // JSON has no NaN: a non-finite optional value (a diverged network) is stored as absent, so
        // the file stays readable; the label itself was checked above.
        let finite = |a: &Action| a.iter().all(|x| x.is_finite());
        clipped.nav = clipped.nav.filter(finite);
        clipped.human = clipped.human.filter(finite);
        clipped.p_record = clipped.p_record.filter(|p| p.is_finite());
        clipped.deviation = clipped.deviation.filter(|d| d.is_finite());
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &clipped).map_err(|e| DatasetError::Frame {
            path: self.path.clone(),
            seq: self.frames as u32,
            why: e.to_string(),
        })?;
        self.mcap
            .write_to_known_channel(&header(self.sample_channel), &self.buf)
            .map_err(mcap_err)?;
        *self.labels.entry(r.label_source).or_default() += 1;
        self.frames += 1;
        self.sync_new_bytes()
    }

    fn frame_err(&self, why: &str) -> DatasetError {
        DatasetError::Frame { path: self.path.clone(), seq: self.frames as u32, why: why.into() }
    }

    fn close(mut self) -> Result<EpisodeEntry, DatasetError> {
        let path = self.path.clone();
        self.mcap.finish().map_err(|e| DatasetError::from_mcap(&path, e))?;
        self.sync.sync_all().map_err(io(&self.path))?;
        // Read back from what reached the file, so the digest is of the bytes a reader will see.
        let sha256 = crate::digest::sha256_file(&self.path).map_err(io(&self.path))?;
        let (w, h) = self.image_size.unwrap_or((0, 0));
        Ok(EpisodeEntry {
            file: self.file,
            frames: self.frames,
            image_size: [w, h],
            depth_size: self.depth_size.map(|(w, h)| [w, h]),
            labels: self.labels,
            meta: self.meta,
            dropped: self.dropped,
            sha256: Some(sha256),
        })
    }
}

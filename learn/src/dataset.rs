//! Datasets: one MCAP file per episode plus a JSON index per dataset folder.
//!
//! Channels (all messages of one frame share the MCAP `sequence`, the frame's index in the episode):
//! - `/camera/image`: `foxglove.RawImage` `rgb8`, the image the network sees (Foxglove shows it);
//! - `/camera/depth`: `foxglove.RawImage` `16UC1`, millimetres, 0 = invalid (the ROS depth
//!   convention; half the bytes of f32 and it compresses), kept so the sensor policy can be re-run
//!   offline;
//! - `/ms3l/sample`: JSON (`SampleRecord`): sonar, every reference label with its source, the
//!   executed command, p_record, deviation and the decision.
//!
//! Labels are normalised (v/0.5 m/s, ω/4.25 rad/s) and clipped to [-1, 1] when written and again when
//! read. The reader puts all images of all datasets into one CHW byte buffer; a training batch is one
//! gather from it (`Batches`), with no allocation per sample. An episode file cut short (power loss)
//! yields the frames before the cut; an episode missing from the index is found and read.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use ms3l_schemas::limits::normalised::{OMEGA_SCALE_RADPS, V_SCALE_MPS};
use tch::{Device, Kind, Tensor};

use crate::image::Resizer;
use crate::objectives::Action;
use crate::protobuf::{RawImageRef, decode_raw_image, encode_raw_image};

pub const IMAGE_TOPIC: &str = "/camera/image";
pub const DEPTH_TOPIC: &str = "/camera/depth";
pub const SAMPLE_TOPIC: &str = "/ms3l/sample";
pub const INDEX_FILE: &str = "index.json";
pub const INDEX_FORMAT: u32 = 1;
/// Chunks are compressed with LZ4 (fast enough for 30 fps); a cut file loses at most one chunk.
const CHUNK_BYTES: u64 = 4 << 20;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {why}")]
    Mcap { path: PathBuf, why: String },
    #[error("{path}: {why}")]
    Index { path: PathBuf, why: String },
    #[error("{path}: frame {seq}: {why}")]
    Frame { path: PathBuf, seq: u32, why: String },
    #[error("no samples in {0}")]
    Empty(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

/// Where a training label comes from.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum LabelSource {
    /// The human (gamepad or the simulated expert): D_n⁰, D_r, DAgger labels.
    Human,
    /// The sensor policy π_s: self-supervised samples.
    Sensor,
}

/// (v m/s, ω rad/s) → normalised and clipped to [-1, 1].
pub fn normalise(v_mps: f32, omega_radps: f32) -> Action {
    [clip(v_mps / V_SCALE_MPS), clip(omega_radps / OMEGA_SCALE_RADPS)]
}

fn clip(x: f32) -> f32 {
    x.clamp(-1.0, 1.0)
}

/// The per-frame JSON record on `/ms3l/sample`. Actions are normalised.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleRecord {
    pub frame_seq: u64,
    pub stamp_ns: u64,
    /// `ControlMode` name: teleop, self_supervised, autonomous, sensor, dagger.
    pub mode: String,
    /// The reference the navigation net is trained towards.
    pub label: Action,
    pub label_source: LabelSource,
    pub human: Option<Action>,
    pub sensor: Action,
    pub sensor_state: String,
    pub sensor_reason: String,
    pub nav: Option<Action>,
    pub executed: Action,
    /// `CommandSource` name of the executed command.
    pub executed_source: String,
    pub p_record: Option<f32>,
    pub deviation: Option<f32>,
    /// Sonar (left, right) in metres; `None` = no echo.
    pub sonar_m: [Option<f32>; 2],
}

/// What an episode was (kept in the index and as MCAP metadata `ms3l.episode`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMeta {
    pub mode: String,
    pub iteration: u32,
    #[serde(default)]
    pub scene: Option<String>,
    #[serde(default)]
    pub seed: Option<u64>,
    /// `forward` (D_n) or `reverse` (D_r), where the route has directions.
    #[serde(default)]
    pub direction: Option<String>,
    #[serde(default)]
    pub preset: Option<String>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeEntry {
    pub file: String,
    pub frames: u64,
    pub image_size: [u32; 2],
    pub depth_size: Option<[u32; 2]>,
    /// Samples per label source.
    pub labels: BTreeMap<LabelSource, u64>,
    pub meta: EpisodeMeta,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatasetIndex {
    pub format: u32,
    pub episodes: Vec<EpisodeEntry>,
}

impl DatasetIndex {
    pub fn read(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join(INDEX_FILE);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let index: DatasetIndex = serde_json::from_str(&text).map_err(|e| DatasetError::Index {
            path: path.clone(),
            why: format!("line {}, column {}: {e}", e.line(), e.column()),
        })?;
        if index.format != INDEX_FORMAT {
            return Err(DatasetError::Index {
                path,
                why: format!("format {} (this build reads {INDEX_FORMAT})", index.format),
            });
        }
        Ok(index)
    }

    /// Written to a temporary file and renamed, so a crash never leaves a half index.
    fn write(&self, dir: &Path) -> Result<(), DatasetError> {
        let path = dir.join(INDEX_FILE);
        let tmp = dir.join(format!(".{INDEX_FILE}.tmp"));
        let text = serde_json::to_string_pretty(self).expect("index serialises");
        // Synced before the rename, so a power cut leaves the old index or the new one, never an
        // empty file.
        let mut file = File::create(&tmp).map_err(io(&tmp))?;
        std::io::Write::write_all(&mut file, text.as_bytes()).map_err(io(&tmp))?;
        file.sync_all().map_err(io(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir))
    }
}

/// Metres → millimetres as `16UC1` stores them: 0 for invalid (NaN, ±∞, out of range).
pub fn depth_to_mm(d: f32) -> u16 {
    if d.is_finite() && d > 0.0 && d < 65.535 { (d * 1000.0).round() as u16 } else { 0 }
}

/// One frame to write.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Packed RGB8, `image_size.0 × image_size.1 × 3`.
    pub image: &'a [u8],
    pub image_size: (u32, u32),
    /// Metres, row-major, NaN invalid.
    pub depth: Option<(&'a [f32], (u32, u32))>,
    pub record: &'a SampleRecord,
}

/// Appends episodes to a dataset folder.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    index: DatasetIndex,
    chunk_bytes: u64,
}

impl DatasetWriter {
    /// Opens (or creates) the dataset in `dir`; new episodes are appended to its index.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let index = if dir.join(INDEX_FILE).exists() {
            DatasetIndex::read(dir)?
        } else {
            DatasetIndex { format: INDEX_FORMAT, episodes: Vec::new() }
        };
        Ok(Self { dir: dir.to_path_buf(), index, chunk_bytes: CHUNK_BYTES })
    }

    pub fn index(&self) -> &DatasetIndex {
        &self.index
    }

    /// Bytes per compressed chunk (default 4 MiB): what a cut file can lose at most.
    pub fn set_chunk_bytes(&mut self, bytes: u64) {
        self.chunk_bytes = bytes;
    }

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

pub struct EpisodeWriter {
    path: PathBuf,
    file: String,
    mcap: mcap::Writer<BufWriter<File>>,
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
"human":{"type":["array","null"],"items":{"type":"number"}},"sensor":{"type":"array","items":{"type":"number"}},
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
        let mcap_err =
            |e: mcap::McapError| DatasetError::Mcap { path: path.clone(), why: e.to_string() };
        let out = File::create_new(&path).map_err(io(&path))?;
        let mut mcap = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("ms3l ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(chunk_bytes))
            .create(BufWriter::new(out))
            .map_err(mcap_err)?;
        let raw = foxglove::schemas::RawImage::get_schema().expect("RawImage has a schema");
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
        let json = serde_json::to_string(&meta).expect("meta serialises");
        mcap.write_metadata(&mcap::records::Metadata {
            name: "ms3l.episode".into(),
            metadata: BTreeMap::from([("json".to_string(), json)]),
        })
        .map_err(mcap_err)?;
        Ok(Self {
            path,
            file,
            mcap,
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
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    pub fn write(&mut self, frame: &Frame<'_>) -> Result<(), DatasetError> {
        let seq = u32::try_from(self.frames).map_err(|_| self.frame_err("episode too long"))?;
        let (w, h) = frame.image_size;
        if frame.image.len() != (w * h * 3) as usize {
            return Err(
                self.frame_err(&format!("image of {} bytes is not {w}×{h}×3", frame.image.len()))
            );
        }
        if *self.image_size.get_or_insert((w, h)) != (w, h) {
            return Err(self.frame_err("image size changed within the episode"));
        }
        let r = frame.record;
        if !(r.label.iter().chain(&r.sensor).chain(&r.executed).all(|x| x.is_finite())) {
            return Err(self.frame_err("a label is not finite"));
        }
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
        let mcap_err =
            |e: mcap::McapError| DatasetError::Mcap { path: path.clone(), why: e.to_string() };
        self.mcap
            .write_to_known_channel(&header(self.image_channel), &self.buf)
            .map_err(mcap_err)?;
        if let Some((depth, (dw, dh))) = frame.depth {
            if depth.len() != (dw * dh) as usize {
                return Err(self.frame_err("depth size does not match its dimensions"));
            }
            if *self.depth_size.get_or_insert((dw, dh)) != (dw, dh) {
                return Err(self.frame_err("depth size changed within the episode"));
            }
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
        serde_json::to_writer(&mut self.buf, &clipped).expect("record serialises");
        self.mcap
            .write_to_known_channel(&header(self.sample_channel), &self.buf)
            .map_err(mcap_err)?;
        *self.labels.entry(r.label_source).or_default() += 1;
        self.frames += 1;
        Ok(())
    }

    fn frame_err(&self, why: &str) -> DatasetError {
        DatasetError::Frame { path: self.path.clone(), seq: self.frames as u32, why: why.into() }
    }

    fn close(mut self) -> Result<EpisodeEntry, DatasetError> {
        let path = self.path.clone();
        self.mcap.finish().map_err(|e| DatasetError::Mcap { path, why: e.to_string() })?;
        let (w, h) = self.image_size.unwrap_or((0, 0));
        Ok(EpisodeEntry {
            file: self.file,
            frames: self.frames,
            image_size: [w, h],
            depth_size: self.depth_size.map(|(w, h)| [w, h]),
            labels: self.labels,
            meta: self.meta,
        })
    }
}

/// Every sample of one or more datasets, images at `side`×`side`, ready for batching.
#[derive(Debug, Clone, Default)]
pub struct SampleSet {
    pub side: usize,
    /// N × 3 × side × side bytes (CHW, the layout of the network's input).
    pub images: Vec<u8>,
    /// The training label of each sample.
    pub labels: Vec<Action>,
    pub sources: Vec<LabelSource>,
    pub human: Vec<Option<Action>>,
    pub sensor: Vec<Action>,
    /// Index into `episodes` per sample.
    pub episode: Vec<u32>,
    /// `dataset/file` of each episode read.
    pub episodes: Vec<String>,
    /// Labels that were outside [-1, 1] and were clipped.
    pub clipped: u64,
    /// Frames lost at the end of cut files.
    pub lost_frames: u64,
}

impl SampleSet {
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    pub fn image(&self, i: usize) -> &[u8] {
        let n = 3 * self.side * self.side;
        &self.images[i * n..(i + 1) * n]
    }

    /// Reads every episode of `dirs` (D_n⁰ ∪ … ∪ D_nⁱ ∪ D_r, in order), resizing images to `side`.
    pub fn load(dirs: &[PathBuf], side: usize) -> Result<Self, DatasetError> {
        let mut set = SampleSet { side, ..Default::default() };
        for dir in dirs {
            for file in episode_files(dir)? {
                set.read_episode(dir, &file)?;
            }
        }
        if set.is_empty() {
            let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
            return Err(DatasetError::Empty(names.join(", ")));
        }
        Ok(set)
    }

    fn read_episode(&mut self, dir: &Path, file: &str) -> Result<(), DatasetError> {
        let path = dir.join(file);
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        let episode = self.episodes.len() as u32;
        self.episodes.push(format!("{}/{file}", dir.display()));
        let stream = mcap::read::RawMessageStream::new(&bytes)
            .map_err(|e| DatasetError::Mcap { path: path.clone(), why: e.to_string() })?;
        let per_image = 3 * self.side * self.side;
        let mut resizer: Option<Resizer> = None;
        let mut hwc = vec![0u8; per_image];
        let mut pending: Option<u32> = None;
        let mut stream = stream;
        loop {
            let msg = match stream.next() {
                None => break,
                Some(Ok(m)) => m,
                Some(Err(e)) => {
                    // A cut file: keep what was read, say what was lost.
                    tracing::warn!(
                        "{}: read stopped: {e}; frames before it are kept",
                        path.display()
                    );
                    break;
                }
            };
            let Some(channel) = stream.get_channel(msg.header.channel_id) else { continue };
            let seq = msg.header.sequence;
            let frame_err = |why: String| DatasetError::Frame { path: path.clone(), seq, why };
            match channel.topic.as_str() {
                IMAGE_TOPIC => {
                    let img = decode_raw_image(&msg.data).map_err(|e| frame_err(e.to_string()))?;
                    if img.encoding != "rgb8" {
                        return Err(frame_err(format!(
                            "image encoding {} (want rgb8)",
                            img.encoding
                        )));
                    }
                    let (w, h) = (img.width as usize, img.height as usize);
                    if w == 0 || h == 0 || (img.step as usize) < 3 * w {
                        return Err(frame_err(format!(
                            "image {w}×{h} with step {} is not a valid rgb8 image",
                            img.step
                        )));
                    }
                    if resizer.as_ref().is_none_or(|r| r.source() != (w, h)) {
                        resizer = Some(Resizer::new((w, h), (self.side, self.side)));
                    }
                    let r = resizer.as_mut().expect("just set");
                    r.resize(img.data, img.step as usize, &mut hwc);
                    if pending.is_some() {
                        self.images.truncate(self.images.len() - per_image);
                    }
                    // HWC → CHW, appended to the one buffer.
                    let plane = self.side * self.side;
                    let at = self.images.len();
                    self.images.resize(at + per_image, 0);
                    let chw = &mut self.images[at..];
                    for (p, px) in hwc.chunks_exact(3).enumerate() {
                        chw[p] = px[0];
                        chw[plane + p] = px[1];
                        chw[2 * plane + p] = px[2];
                    }
                    pending = Some(seq);
                }
                SAMPLE_TOPIC => {
                    if pending != Some(seq) {
                        return Err(frame_err("sample record without its image".into()));
                    }
                    pending = None;
                    let r: SampleRecord = serde_json::from_slice(&msg.data)
                        .map_err(|e| frame_err(format!("sample record: {e}")))?;
                    if !r.label.iter().all(|x| x.is_finite()) {
                        return Err(frame_err("label is not finite".into()));
                    }
                    let label = r.label.map(clip);
                    if label != r.label {
                        self.clipped += 1;
                    }
                    self.labels.push(label);
                    self.sources.push(r.label_source);
                    self.human.push(r.human.map(|h| h.map(clip)));
                    self.sensor.push(r.sensor.map(clip));
                    self.episode.push(episode);
                }
                _ => {}
            }
        }
        if pending.is_some() {
            self.images.truncate(self.images.len() - per_image);
            self.lost_frames += 1;
        }
        Ok(())
    }
}

/// The episode files of a dataset: those in its index, then any `*.mcap` the index does not name
/// (an episode whose recorder died before it could update the index).
pub fn episode_files(dir: &Path) -> Result<Vec<String>, DatasetError> {
    let mut files: Vec<String> = if dir.join(INDEX_FILE).exists() {
        DatasetIndex::read(dir)?.episodes.into_iter().map(|e| e.file).collect()
    } else {
        Vec::new()
    };
    let mut found: Vec<String> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.ends_with(".mcap") && !files.contains(n))
        .collect();
    found.sort();
    for f in &found {
        tracing::warn!("{}: {f} is not in the index; reading it anyway", dir.display());
    }
    files.extend(found);
    Ok(files)
}

/// A sample set as tensors on the training device: batches are gathered by index.
#[derive(Debug)]
pub struct Batches {
    /// u8 [N, 3, S, S].
    images: Tensor,
    /// f32 [N, 2].
    labels: Tensor,
}

impl Batches {
    pub fn new(set: &SampleSet, device: Device) -> Self {
        let (n, s) = (set.len() as i64, set.side as i64);
        let images = Tensor::from_slice(&set.images).view([n, 3, s, s]).to_device(device);
        let flat: &[f32] = bytemuck::cast_slice(&set.labels);
        let labels = Tensor::from_slice(flat).view([n, 2]).to_device(device);
        Self { images, labels }
    }

    pub fn len(&self) -> i64 {
        self.labels.size()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// (images f32 [B, 3, S, S] in [0, 1], labels [B, 2]) for the sample indices `idx` (i64).
    pub fn get(&self, idx: &Tensor) -> (Tensor, Tensor) {
        let x = self.images.index_select(0, idx).to_kind(Kind::Float) / 255.0;
        (x, self.labels.index_select(0, idx))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn record(i: u64, source: LabelSource) -> SampleRecord {
        let v = (i as f32 * 0.1).sin();
        SampleRecord {
            frame_seq: i,
            stamp_ns: 1_000_000_000 + i * 33_333_333,
            mode: "teleop".into(),
            label: [v, -v * 1.5],
            label_source: source,
            human: (source == LabelSource::Human).then_some([v, -v]),
            sensor: [1.0, 0.0],
            sensor_state: "DepthForward".into(),
            sensor_reason: "Clear".into(),
            nav: None,
            executed: [v, -v],
            executed_source: "human".into(),
            p_record: None,
            deviation: None,
            sonar_m: [Some(1.5), None],
        }
    }

    fn image(i: u64, w: u32, h: u32) -> Vec<u8> {
        (0..w * h * 3).map(|k| ((k as u64 * 7 + i * 13) % 251) as u8).collect()
    }

    pub(crate) fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ms3l-ds-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn write_episode(dir: &Path, frames: u64, source: LabelSource, side: u32) -> EpisodeEntry {
        let mut ds = DatasetWriter::open(dir).unwrap();
        ds.set_chunk_bytes(64 << 10);
        let mut ep = ds.begin(EpisodeMeta { mode: "teleop".into(), ..Default::default() }).unwrap();
        let depth = vec![2.5f32; 16];
        for i in 0..frames {
            let img = image(i, side, side);
            let r = record(i, source);
            let f = Frame {
                image: &img,
                image_size: (side, side),
                depth: Some((&depth, (4, 4))),
                record: &r,
            };
            ep.write(&f).unwrap();
        }
        ds.finish(ep).unwrap()
    }

    #[test]
    fn round_trip_keeps_images_and_labels() {
        let d = dir("rt");
        let entry = write_episode(&d, 5, LabelSource::Human, 8);
        assert_eq!(entry.frames, 5);
        assert_eq!(entry.labels[&LabelSource::Human], 5);
        assert_eq!(entry.depth_size, Some([4, 4]));
        let set = SampleSet::load(std::slice::from_ref(&d), 8).unwrap();
        assert_eq!(set.len(), 5);
        for i in 0..5u64 {
            let r = record(i, LabelSource::Human);
            assert_eq!(set.labels[i as usize], r.label.map(clip));
            assert_eq!(set.human[i as usize], r.human);
            // CHW of the HWC image written.
            let hwc = image(i, 8, 8);
            let chw = set.image(i as usize);
            for p in 0..64 {
                for c in 0..3 {
                    assert_eq!(chw[c * 64 + p], hwc[p * 3 + c]);
                }
            }
        }
        assert!(set.labels.iter().all(|l| l.iter().all(|x| (-1.0..=1.0).contains(x))));
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn non_finite_optional_values_are_stored_as_absent_and_bad_labels_refused() {
        let d = dir("nan");
        let mut ds = DatasetWriter::open(&d).unwrap();
        let mut ep = ds.begin(EpisodeMeta::default()).unwrap();
        let img = image(0, 4, 4);
        let mut r = record(0, LabelSource::Sensor);
        r.nav = Some([f32::NAN, 0.0]);
        r.p_record = Some(f32::NAN);
        ep.write(&Frame { image: &img, image_size: (4, 4), depth: None, record: &r }).unwrap();
        r.label = [f32::INFINITY, 0.0];
        let e = ep.write(&Frame { image: &img, image_size: (4, 4), depth: None, record: &r });
        assert!(e.unwrap_err().to_string().contains("frame 1: a label is not finite"));
        ds.finish(ep).unwrap();
        let set = SampleSet::load(std::slice::from_ref(&d), 4).unwrap();
        assert_eq!(set.len(), 1);
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn datasets_aggregate_and_resize_and_batch() {
        let (a, b) = (dir("agg-a"), dir("agg-b"));
        write_episode(&a, 4, LabelSource::Human, 16);
        write_episode(&a, 3, LabelSource::Human, 16);
        write_episode(&b, 6, LabelSource::Sensor, 16);
        let index = DatasetIndex::read(&a).unwrap();
        assert_eq!(index.episodes.len(), 2);
        assert_eq!(index.episodes[1].file, "episode-0001.mcap");
        let set = SampleSet::load(&[a.clone(), b.clone()], 8).unwrap();
        assert_eq!(set.len(), 13);
        assert_eq!(set.episodes.len(), 3);
        assert_eq!(set.sources.iter().filter(|s| **s == LabelSource::Sensor).count(), 6);
        let batches = Batches::new(&set, Device::Cpu);
        let idx = Tensor::from_slice(&[12i64, 0, 5]);
        let (x, y) = batches.get(&idx);
        assert_eq!(x.size(), [3, 3, 8, 8]);
        let first = f64::try_from(x.get(1).get(0).get(0).get(0)).unwrap();
        assert!((first - set.image(0)[0] as f64 / 255.0).abs() < 1e-6);
        let y12: Vec<f32> = Vec::try_from(y.get(0)).unwrap();
        assert_eq!(y12, set.labels[12].to_vec());
        std::fs::remove_dir_all(a).unwrap();
        std::fs::remove_dir_all(b).unwrap();
    }

    #[test]
    fn a_cut_file_keeps_its_frames_and_an_unindexed_file_is_found() {
        let d = dir("cut");
        write_episode(&d, 40, LabelSource::Human, 64);
        // Simulate a recorder that died: the file is cut and the index never mentions it.
        std::fs::remove_file(d.join(INDEX_FILE)).unwrap();
        let path = d.join("episode-0000.mcap");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() * 3 / 4]).unwrap();
        let set = SampleSet::load(std::slice::from_ref(&d), 64).unwrap();
        // 40 frames of ~12.5 kB in 64 kB chunks: the complete chunks before the cut survive.
        assert!((20..40).contains(&set.len()), "{} frames kept", set.len());
        assert_eq!(set.labels[19], record(19, LabelSource::Human).label.map(clip));
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn depth_is_stored_in_millimetres_with_zero_for_invalid() {
        assert_eq!(depth_to_mm(2.5), 2500);
        assert_eq!(depth_to_mm(0.0004), 0);
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, 70.0] {
            assert_eq!(depth_to_mm(bad), 0, "{bad}");
        }
        // And the depth channel decodes as 16UC1 with those values.
        let d = dir("depth");
        write_episode(&d, 1, LabelSource::Human, 8);
        let bytes = std::fs::read(d.join("episode-0000.mcap")).unwrap();
        let stream = mcap::MessageStream::new(&bytes).unwrap();
        let depth: Vec<_> =
            stream.map(|m| m.unwrap()).filter(|m| m.channel.topic == DEPTH_TOPIC).collect();
        assert_eq!(depth.len(), 1);
        let img = decode_raw_image(&depth[0].data).unwrap();
        assert_eq!((img.encoding, img.width, img.step), ("16UC1", 4, 8));
        assert_eq!(u16::from_le_bytes([img.data[0], img.data[1]]), 2500);
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn bad_index_names_file_and_line() {
        let d = dir("badidx");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(INDEX_FILE), "{\n  \"format\": 1,\n  \"episodes\": [ oops ]\n}")
            .unwrap();
        let e = SampleSet::load(std::slice::from_ref(&d), 8).unwrap_err().to_string();
        assert!(e.contains("index.json") && e.contains("line 3"), "{e}");
        std::fs::remove_dir_all(d).unwrap();
    }
}

//! Writing a full log: files, channels, chunks.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::dataset::CountingFile;
use crate::protobuf::{RawImageRef, encode_raw_image};
use mcap::records::{self};
use ms3l_ipc::Message;
use ms3l_schemas::*;

use super::*;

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
                // The depth map lies on the left camera's grid (the depth topic's contract).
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

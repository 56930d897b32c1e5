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

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ms3l_ipc::Message;
use ms3l_schemas::*;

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

/// `ms3l::TypeName` of a message type: from the table of known types, else from the Rust path.
pub fn type_name<M: Message>() -> String {
    if let Some((_, name, _)) =
        MESSAGE_TYPES.iter().find(|(t, _, n)| *t == M::TOPIC.name && *n == size_of::<M>())
    {
        return (*name).to_string();
    }
    let full = std::any::type_name::<M>();
    format!("ms3l::{}", full.rsplit("::").next().unwrap_or(full))
}

mod reader;
mod writer;

pub use reader::{Cut, FullLogReader, LoggedSample, SampleKind};
pub use writer::FullLogWriter;

#[cfg(test)]
mod tests;

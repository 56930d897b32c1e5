//! ms3l-ipc: typed, zero-copy topics over iceoryx2 0.10.
//!
//! - [`topics`]: the topics of DESIGN.md §3 with their QoS, and the shared-memory plan.
//! - [`pubsub`]: publishers that write in place and notify, subscribers that wake on events,
//!   latest-wins or buffered delivery with exact drop counts, dead-node cleanup.
//! - [`config`]: isolation by prefix (`MS3L_IPC_PREFIX`).
//! - [`bench`]: the process-to-process latency benchmark against a Unix-socket transport.

pub mod bench;
pub mod clock;
pub mod config;
pub mod pubsub;
pub mod shutdown;
pub mod topics;

pub use clock::monotonic_ns;
pub use config::IpcConfig;
/// What a WaitSet callback returns.
pub use iceoryx2::prelude::CallbackProgression;
pub use pubsub::{
    CleanupReport, ImageLoan, ImagePublisher, ImageSample, ImageSubscriber, Ipc, Publisher,
    Subscriber,
};
pub use topics::{Delivery, ImageLimits, Message, TopicSpec};

/// An iceoryx2 operation failed; names the topic and what was being done.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("iceoryx2 prefix {prefix:?} is not usable: {why}")]
    BadPrefix { prefix: String, why: String },
    #[error("node {name:?}: {detail}")]
    Node { name: String, detail: String },
    #[error("topic {topic}: {op} failed: {detail}")]
    Port { topic: String, op: &'static str, detail: String },
    #[error("benchmark: {0}")]
    Bench(String),
    #[error("{context}: {source}")]
    Io {
        context: String,
        #[source]
        source: std::io::Error,
    },
}

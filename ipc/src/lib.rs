//! ms3l-ipc: typed, zero-copy topics over iceoryx2 0.10.
//!
//! - [`topics`]: the topics (ARCHITECTURE.md) with their QoS, and the shared-memory plan.
//! - [`pubsub`]: publishers that write in place and notify, subscribers that wake on events,
//!   latest-wins or buffered delivery with exact drop counts, dead-node cleanup.
//! - [`image`]: image topics, frames written and read in place in shared memory.
//! - [`config`]: isolation by prefix (`MS3L_IPC_PREFIX`).
//! - [`uds`]: the copying baseline, frames over a Unix stream socket, for latency comparisons.
//!
//! The latency benchmark that compares the two (`ms3l bench ipc`) lives in `ms3l-bench`.

pub mod clock;
pub mod config;
pub mod image;
mod port;
pub mod pubsub;
pub mod shutdown;
pub mod topics;
pub mod uds;

pub use clock::monotonic_ns;
pub use config::{IpcConfig, ScopedDomain};
/// What a WaitSet callback returns.
pub use iceoryx2::prelude::CallbackProgression;
pub use image::{ImageLoan, ImagePublisher, ImageSample, ImageSubscriber};
pub use pubsub::{CleanupReport, Ipc, Publisher, Subscriber};
pub use topics::{Delivery, ImageLimits, Message, TopicSpec};

/// The underlying error of a failed iceoryx2 call (an iceoryx2 error type such as
/// `PublisherCreateError`; `downcast_ref` it to match on the variant).
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// An IPC operation failed; names the topic (or node) and what was being done. The cause, when
/// there is one, is the error's [`source`](std::error::Error::source), not part of its message:
/// print the chain (`{:#}` with anyhow) to see it.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The iceoryx2 prefix (the domain, from `MS3L_IPC_PREFIX`) cannot be used.
    #[error("iceoryx2 prefix {prefix:?} is not usable: {why}")]
    BadPrefix {
        /// The prefix as given.
        prefix: String,
        /// What is wrong with it.
        why: String,
        /// iceoryx2's refusal, when it was iceoryx2 that refused.
        #[source]
        source: Option<BoxError>,
    },
    /// Creating or using an iceoryx2 node failed.
    #[error("node {name:?}: {op} failed")]
    Node {
        /// The node's name.
        name: String,
        /// What was being done (`create`, `list`…).
        op: &'static str,
        /// The iceoryx2 error.
        #[source]
        source: BoxError,
    },
    /// An iceoryx2 call on a topic's service or port failed.
    #[error("topic {topic}: {op} failed")]
    Port {
        /// The topic's service name.
        topic: String,
        /// What was being done (`open service`, `create publisher`, `loan`, `send`…).
        op: &'static str,
        /// The iceoryx2 error.
        #[source]
        source: BoxError,
    },
    /// A request the topic's limits do not allow (frame larger than the publisher's maximum,
    /// queue deeper than the service's).
    #[error("topic {topic}: {op} refused: {reason}")]
    Refused {
        /// The topic's service name.
        topic: String,
        /// What was asked for.
        op: &'static str,
        /// Why it cannot be done.
        reason: String,
    },
    /// A received frame whose image header does not describe its payload.
    #[error("topic {topic}: frame seq {seq} is malformed")]
    BadFrame {
        /// The topic's service name.
        topic: String,
        /// The frame's sequence number.
        seq: u64,
        /// What is inconsistent.
        #[source]
        source: ms3l_schemas::SchemaError,
    },
    /// Creating or using a WaitSet failed.
    #[error("waitset: {op} failed")]
    WaitSet {
        /// What was being done (`create`, `attach`, `wait`).
        op: &'static str,
        /// The iceoryx2 error.
        #[source]
        source: BoxError,
    },
    /// An operating-system call failed (Unix socket, files).
    #[error("{context}")]
    Io {
        /// What was being done.
        context: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

impl IpcError {
    /// A [`IpcError::WaitSet`] from an iceoryx2 WaitSet error (attach, run), for callers that
    /// drive a WaitSet themselves.
    pub fn waitset(
        op: &'static str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::WaitSet { op, source: Box::new(source) }
    }
}

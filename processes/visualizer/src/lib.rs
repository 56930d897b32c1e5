//! ms3l-visualizer: what the `ms3l-visualizer` process forwards to Foxglove, and how. The process
//! (`main.rs`) only parses arguments, wires the iceoryx2 subscribers to a WaitSet and runs the
//! Foxglove WebSocket server; everything that turns an ms3l sample into a Foxglove message lives
//! here, so it can be tested without processes or sockets.
//!
//! - [`outputs`]: the Foxglove channels, one per topic, and the per-topic forwarding rules
//!   (nobody subscribed → nothing is built; images at most `image_hz`; decisions all of them).
//! - [`image`] and [`depth`]: camera frames to `foxglove.RawImage`, depth colour-mapped to RGB8.
//! - [`json`]: the fixed-size topic messages as JSON, in SI units, with a JSON schema derived from
//!   a full example so Foxglove can offer field paths.
//! - [`map`]: a scene's walls, obstacles and route as a `foxglove.SceneUpdate` in frame `world`.
//! - [`rate`]: the image rate limiter. [`clock`]: monotonic stamps onto the wall clock.
//!
//! # Timestamps
//!
//! Foxglove orders and displays messages by Unix time, ms3l stamps are `CLOCK_MONOTONIC`
//! (every `Header` stamp). So: the Foxglove *log time* of every message is the wall-clock time at which
//! the visualizer forwarded it (the SDK's default), and the *message timestamps* inside Foxglove
//! schemas (`RawImage.timestamp`, `FrameTransform.timestamp`) are the sample's header `stamp_ns`
//! moved onto the wall clock by the `CLOCK_REALTIME − CLOCK_MONOTONIC` offset measured once at
//! start-up ([`clock::WallClock`]). JSON messages carry the untouched monotonic stamps in their
//! `header` object, so latencies can be read off directly.

pub mod clock;
pub mod depth;
pub mod image;
pub mod json;
pub mod map;
pub mod outputs;

pub use clock::WallClock;
pub use depth::DepthColourMap;
pub use ms3l_runtime::rate::RateLimiter;
pub use outputs::{LatchedScene, Options, Outputs};

/// Something the visualizer cannot forward. None of these stops the process: the sample is
/// skipped and the caller logs why.
#[derive(Debug, thiserror::Error)]
pub enum VisError {
    /// An image whose header does not describe the bytes that came with it.
    #[error("image {width}×{height}: {why}")]
    BadImage {
        /// Width from the header (pixels).
        width: u32,
        /// Height from the header (rows).
        height: u32,
        /// What does not fit.
        why: String,
    },
    /// An option out of its range (colour-map limits, rate).
    #[error("{0}")]
    BadOption(String),
    /// A message could not be serialised to JSON.
    #[error("JSON encoding of {what} failed")]
    Json {
        /// The message type.
        what: &'static str,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// The Foxglove SDK refused to create a channel.
    #[error("Foxglove channel {topic}")]
    Channel {
        /// The channel's topic.
        topic: String,
        /// The SDK's error.
        #[source]
        source: foxglove::FoxgloveError,
    },
}

//! ms3l message schemas: every message that crosses a process boundary, its units, and the physical
//! limits of the robot. Types here are plain data, laid out for iceoryx2 zero-copy transport.

pub mod clock;
pub mod limits;
pub mod messages;

pub use messages::*;

/// A value read from another process or a file does not fit its schema.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SchemaError {
    /// An enum-like field holds a value no variant has.
    #[error("{field}: invalid value {value}")]
    InvalidEnum {
        /// `Message.field` of the value.
        field: &'static str,
        /// The raw value found.
        value: u64,
    },
    /// An image header contradicts itself or its payload.
    #[error("bad image header: {0}")]
    BadImage(String),
    /// A path is too long for `FixedPath` or contains a NUL byte.
    #[error("path of {len} bytes does not fit (max {max}, no NUL bytes)")]
    PathTooLong {
        /// Bytes in the path.
        len: usize,
        /// Most bytes that fit.
        max: usize,
    },
    /// A `FixedPath` does not hold UTF-8.
    #[error("path is not valid UTF-8")]
    NotUtf8,
}

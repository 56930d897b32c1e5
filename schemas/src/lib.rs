//! ms3l message schemas: every message that crosses a process boundary, its units, and the physical
//! limits of the robot. Types here are plain data, laid out for iceoryx2 zero-copy transport.

pub mod limits;
pub mod messages;

pub use messages::*;

/// A value read from another process or a file does not fit its schema.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SchemaError {
    #[error("{field}: invalid value {value}")]
    InvalidEnum { field: &'static str, value: u64 },
    #[error("bad image header: {0}")]
    BadImage(String),
    #[error("path of {len} bytes does not fit (max {max}, no NUL bytes)")]
    PathTooLong { len: usize, max: usize },
    #[error("path is not valid UTF-8")]
    NotUtf8,
}

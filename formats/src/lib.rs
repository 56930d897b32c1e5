//! ms3l-formats: what ms3l writes to disk and reads back, with no libtorch, so the recorder,
//! replay and the tools that read recordings stay light.
//!
//! - [`dataset`]: one MCAP file per episode plus a JSON index per dataset folder;
//! - [`full`]: the full log (every topic at full resolution) that `ms3l replay` republishes;
//! - [`protobuf`]: the Foxglove `RawImage` codec both use;
//! - [`sample`]: the per-frame record stored on `/ms3l/sample`;
//! - [`image`]: the resizer into the network's input (and the depth map's nearest-neighbour one);
//! - [`json`]: reading back numbers that serde writes as `null`;
//! - [`digest`]: the SHA-256 digests kept in sidecars (episode files, model weights).
//!
//! Module graph (no cycles): `sample`, `image`, `protobuf`, `json` and `digest` are leaves; `dataset` uses
//! them; `full` uses `protobuf` and the dataset's counting file.

mod bounded;
pub mod dataset;
pub mod digest;
pub mod full;
pub mod image;
pub mod json;
pub mod protobuf;
pub mod sample;

//! ms3l-learn: the MS3L learning system — the sensor policy π_s (both presets), the recording label
//! (deviation e and ε), the navigation CNN and recording head (tch), the control step shared by the
//! inference process and the experiment runner, MCAP datasets, training and checkpoints.
//!
//! Module graph (no cycles): `config` is the leaf the others configure from; `profile` fills it
//! from `profiles/*.toml`; `control` (the step) and `train` read it; `sample` (the per-frame
//! record, no tch) is shared by `control` and `dataset`.
#![warn(missing_docs)]
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used))]

pub mod checkpoint;
pub mod config;
pub mod control;
pub mod dataset;
pub mod device;
pub mod episode;
pub mod eval;
pub mod experiment;
pub mod image;
pub mod json;
pub mod nets;
pub mod objectives;
pub mod optim;
pub mod policy;
pub mod profile;
pub mod protobuf;
pub mod protocol;
pub mod retrain;
pub mod sample;
pub mod sensor_policy;
pub mod train;

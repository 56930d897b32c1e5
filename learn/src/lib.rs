//! ms3l-learn: the MS3L learning system — the sensor policy π_s (both presets), the recording label
//! (deviation e and ε), the navigation CNN and recording head (tch), the control step shared by the
//! inference process and the experiment runner, MCAP datasets, training and checkpoints.

pub mod checkpoint;
pub mod control;
pub mod dataset;
pub mod device;
pub mod image;
pub mod nets;
pub mod objectives;
pub mod optim;
pub mod policy;
pub mod profile;
pub mod protobuf;
pub mod sensor_policy;
pub mod train;

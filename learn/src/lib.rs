//! ms3l-learn: the MS3L learning system. Today: the sensor policy π_s (both presets), the
//! recording label (deviation e and ε), the navigation CNN and recording head (tch) with
//! safetensors checkpoints. Datasets, training and the control step follow (issue 4).

pub mod checkpoint;
pub mod nets;
pub mod objectives;
pub mod sensor_policy;

//! ms3l-learn: the MS3L learning system. Today: the sensor policy π_s (both presets) and the
//! recording label (deviation e and ε). The networks (tch), datasets, training, checkpoints and the
//! control step follow (issue 4).

pub mod objectives;
pub mod sensor_policy;

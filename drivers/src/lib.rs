//! ms3l-drivers: device protocols and sensor processing, without processes. Today: stereo depth by
//! OpenCV StereoSGBM, shared by the camera driver and the simulator's `sgbm` depth mode.

pub mod stereo;

/// An OpenCV call failed.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("opencv: {context}: {source}")]
    OpenCv {
        context: &'static str,
        #[source]
        source: opencv::Error,
    },
    #[error("{0}")]
    Input(String),
}

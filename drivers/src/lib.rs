//! ms3l-drivers: device protocols and sensor processing, without processes: stereo depth by OpenCV
//! StereoSGBM (shared by the camera driver and the simulator's `sgbm` depth mode) and the Create 2
//! Open Interface (commands, stream parser, odometry, the drive kinematics the simulator shares).

pub mod create2;
pub mod pty;
pub mod serial;
pub mod sonar_emulator;
pub mod source_faults;
pub mod stereo;
pub mod teleop;
pub mod ultrasonic;
pub mod zed;

/// CLOCK_MONOTONIC in nanoseconds: the clock every ms3l stamp uses, so stamps from the
/// emulators compare with the pipeline's.
pub use ms3l_schemas::clock::monotonic_ns;

/// A driver operation failed.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// An OpenCV call failed.
    #[error("opencv: {context}: {source}")]
    OpenCv {
        /// The call that failed.
        context: &'static str,
        /// OpenCV's error.
        #[source]
        source: opencv::Error,
    },
    /// The caller's data does not fit the operation (e.g. buffer sizes).
    #[error("{0}")]
    Input(String),
}

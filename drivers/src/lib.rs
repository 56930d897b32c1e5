//! ms3l-drivers: device protocols and sensor processing, without processes: stereo depth by OpenCV
//! StereoSGBM (shared by the camera driver and the simulator's `sgbm` depth mode) and the Create 2
//! Open Interface (commands, stream parser, odometry, the drive kinematics the simulator shares).
#![warn(missing_docs)]
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used))]

pub mod create2;
pub mod pty;
pub mod serial;
pub mod sonar_emulator;
pub mod stereo;
pub mod teleop;
pub mod ultrasonic;
pub mod zed;

/// CLOCK_MONOTONIC in nanoseconds: the clock every ms3l stamp uses (`ms3l_ipc::monotonic_ns`),
/// so stamps from the emulators compare with the pipeline's.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the struct; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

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

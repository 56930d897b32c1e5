//! The camera, tele-op and ultrasonic driver processes against their inputs and emulators over
//! real pseudo-terminal pairs and real shared memory, in one test binary (one link, not three).
//! The base driver's test has a binary of its own: its watchdog and odometry timings are asserted
//! to tens of milliseconds, which the camera test's stereo matching on the same cores would upset.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod camera;
mod common;
mod teleop;
mod ultrasonic;

//! The simulator library end to end — scenes, sensors, whole episodes, and its base against the
//! Create 2 emulator — in one test binary (one link of OpenCV, not four).

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod create2_cross;
mod episodes;
mod scenes;
mod sensors;

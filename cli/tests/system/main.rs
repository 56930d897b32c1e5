//! The process-set tests of the `ms3l` command line, in one test binary: the launcher, the robot
//! set on the device emulators, the live MS3L loop, replay, and the benchmark commands. Each test
//! isolates itself with its own iceoryx2 prefix and folder, so they run in parallel.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod bench_ipc;
mod bench_latency;
mod cli;
mod common;
mod devices;
mod faults;
mod fleet;
mod launch;
mod pipeline;
mod replay;
mod robot;
mod ros2;

//! The networks: parity with PyTorch and training behaviour, in one test binary (one link of
//! libtorch, not two).

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod parity;
mod training;

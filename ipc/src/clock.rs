//! The one clock of the pipeline: `CLOCK_MONOTONIC`, comparable across processes on one host.

pub use ms3l_schemas::clock::monotonic_ns;

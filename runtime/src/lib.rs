//! ms3l-runtime: what every ms3l process shares, so process crates stay thin — priority classes
//! (SCHED_FIFO for the control path, SCHED_IDLE for the trainer, with fallbacks that say what they
//! got), logging set-up (colour only on a terminal), freshness of the latest reading of a topic, and
//! the launch-file model that `ms3l launch` supervises.

pub mod alloc_count;
pub mod freshness;
pub mod heartbeat;
pub mod inputs;
pub mod join;
pub mod launchfile;
pub mod logging;
pub mod priority;
pub mod rate;
pub mod shm;
pub mod supervisor;

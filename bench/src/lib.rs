//! ms3l-bench: the benchmarks behind `ms3l bench …` and the machine check behind `ms3l doctor`.
//! Every benchmark reports its result as a ratio against a baseline measured in the same run, on
//! the same machine, so a number means something on any machine.
//!
//! - [`ipc`]: iceoryx2 against Unix sockets, per payload size, across two processes;
//! - [`latency`]: the whole set end to end (simulator → inference → base driver → Create 2
//!   emulator), with the copying Unix-socket variant as its baseline;
//! - [`learn`]: inference and training against PyTorch eager on the same nets;
//! - [`recorder`]: the dataset writer against plain sequential writes of the same bytes;
//! - [`sim`]: the simulator's steps;
//! - [`all`]: every one of them into `BENCHMARKS.md`;
//! - [`doctor`]: shared memory, iceoryx2, libtorch, OpenCV, serial ports and real-time limits;
//! - [`ipc_stats`]: rates and ages of the running pipeline's topics (`ms3l ipc stats`).
//!
//! Module graph (no cycles): `all` runs the others; `latency` measures its floor with `ipc`.

pub mod all;
pub mod doctor;
pub mod ipc;
pub mod ipc_stats;
pub mod latency;
pub mod learn;
pub mod recorder;
pub mod sim;

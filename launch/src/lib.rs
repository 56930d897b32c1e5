//! Library half of the `ms3l` CLI: command implementations that tests can call directly.

pub mod bench_all;
pub mod bench_ipc;
pub mod bench_latency;
pub mod bench_learn;
pub mod bench_recorder;
pub mod doctor;
pub mod executor;
pub mod ipc_stats;
pub mod replay;
pub mod sim_bench;
pub mod sim_snapshot;
pub mod train_cmd;

//! `ms3l bench ipc`: process-to-process latency of the frame transport.
//!
//! Two processes play ping-pong. The pinger stamps a frame with CLOCK_MONOTONIC right before it
//! hands it to the transport; the ponger stamps the moment the whole frame is available to it and
//! sends that stamp back in a small acknowledgement. One-way latency = ponger stamp − pinger stamp
//! (one clock, one host). The pinger waits for each acknowledgement before the next frame, so
//! frames never queue.
//!
//! Transports:
//! - `iceoryx2`: the pipeline's own [`ImagePublisher`](ms3l_ipc::ImagePublisher) and
//!   [`ImageSubscriber`](ms3l_ipc::ImageSubscriber). The frame already lies in shared memory (the
//!   producer wrote it there); the consumer reads it in place.
//! - `uds`: the copying baseline [`ms3l_ipc::uds`], a Unix stream socket. The frame lies in the
//!   sender's memory; the sender writes it into the socket and the receiver reads every byte into
//!   its own buffer.
//!
//! Wake-up styles: `event` sleeps until data arrives (iceoryx2 event / blocking read); `poll`
//! spins (iceoryx2 `receive` / non-blocking read).
//!
//! - [`harness`]: the two processes (pinger [`run`], ponger [`run_peer_from_env`]), CPU pinning.
//! - [`report`]: the table, the JSON and the transport targets.

pub mod harness;
pub mod report;

pub use harness::{PEER_ENV, run, run_peer_from_env};
pub use report::{Target, Verdict, json, table, targets};

use serde::{Deserialize, Serialize};

/// The payloads of the issue: 64 B, 128×128×3, 672×376×3, 2×672×376×3, 1280×720×3.
pub const DEFAULT_PAYLOADS: [usize; 5] =
    [64, 128 * 128 * 3, 672 * 376 * 3, 2 * 672 * 376 * 3, 1280 * 720 * 3];

/// Which transport carries the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// Zero-copy: the pipeline's iceoryx2 image topics.
    Iceoryx2,
    /// Copying: a Unix stream socket; the receiver reads every byte.
    Uds,
}

impl Transport {
    /// The name on the command line and in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Uds => "uds",
        }
    }
}

/// How the receiving side waits for data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Wake {
    /// Sleep until woken (iceoryx2 event, blocking read).
    Event,
    /// Spin on a non-blocking receive.
    Poll,
}

impl Wake {
    /// The name on the command line and in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Wake::Event => "event",
            Wake::Poll => "poll",
        }
    }
}

/// What to measure.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchConfig {
    /// Frame sizes (bytes), one cell each per transport and wake-up style.
    pub payloads: Vec<usize>,
    /// Measured round trips per cell (after the warm-up).
    pub samples: usize,
    /// Round trips per cell before measuring.
    pub warmup: usize,
    /// Transports to measure.
    pub transports: Vec<Transport>,
    /// Wake-up styles to measure.
    pub wakes: Vec<Wake>,
    /// Pin the pinger to CPU 0 and the ponger to CPU 1 (when the machine has two).
    pub pin: bool,
    /// Pause between two round trips (µs; 0: back to back). A pipeline's threads sleep a frame
    /// period between frames, and a CPU that idled that long wakes slower than one kept busy.
    #[serde(default)]
    pub gap_us: u64,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            payloads: DEFAULT_PAYLOADS.to_vec(),
            samples: 10_000,
            warmup: 1_000,
            transports: vec![Transport::Iceoryx2, Transport::Uds],
            wakes: vec![Wake::Event, Wake::Poll],
            pin: true,
            gap_us: 0,
        }
    }
}

/// One cell of the result table, in microseconds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CellResult {
    /// The transport measured.
    pub transport: Transport,
    /// The wake-up style measured.
    pub wake: Wake,
    /// Frame size (bytes).
    pub payload_bytes: usize,
    /// Median one-way latency (µs).
    pub p50_us: f64,
    /// 90th percentile (µs).
    pub p90_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// 99.9th percentile (µs).
    pub p999_us: f64,
    /// Slowest sample (µs).
    pub max_us: f64,
    /// Measured round trips.
    pub samples: usize,
}

impl CellResult {
    /// Statistics of one-way latencies `ns` (nanoseconds; sorted in place).
    pub fn from_latencies(
        transport: Transport,
        wake: Wake,
        payload: usize,
        ns: &mut [u64],
    ) -> Self {
        ns.sort_unstable();
        let us = |q: f64| percentile(ns, q) as f64 / 1000.0;
        Self {
            transport,
            wake,
            payload_bytes: payload,
            p50_us: us(0.50),
            p90_us: us(0.90),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: ns.last().copied().unwrap_or(0) as f64 / 1000.0,
            samples: ns.len(),
        }
    }
}

/// Nearest-rank percentile `q` (0..=1) of sorted values; 0 for none.
pub fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// The cell of `transport`/`wake`/`payload`, if it was measured.
pub fn cell(
    results: &[CellResult],
    transport: Transport,
    wake: Wake,
    payload: usize,
) -> Option<&CellResult> {
    results
        .iter()
        .find(|r| r.transport == transport && r.wake == wake && r.payload_bytes == payload)
}

/// Ratio UDS p50 / iceoryx2 p50 per (wake, payload), where both were measured.
pub fn p50_ratios(results: &[CellResult]) -> Vec<(Wake, usize, f64)> {
    results
        .iter()
        .filter(|r| r.transport == Transport::Iceoryx2)
        .filter_map(|iox| {
            cell(results, Transport::Uds, iox.wake, iox.payload_bytes)
                .map(|uds| (iox.wake, iox.payload_bytes, uds.p50_us / iox.p50_us.max(1e-3)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<u64> = (1..=1000).collect();
        assert_eq!(percentile(&v, 0.5), 500);
        assert_eq!(percentile(&v, 0.99), 990);
        assert_eq!(percentile(&v, 0.999), 999);
        assert_eq!(percentile(&v, 1.0), 1000);
        assert_eq!(percentile(&[7], 0.5), 7);
        assert_eq!(percentile(&[], 0.5), 0);
    }

    #[test]
    fn cell_statistics_in_microseconds() {
        let mut ns: Vec<u64> = (1..=10_000).map(|i| i * 1000).collect();
        ns.reverse();
        let c = CellResult::from_latencies(Transport::Uds, Wake::Poll, 64, &mut ns);
        assert_eq!(c.p50_us, 5000.0);
        assert_eq!(c.p99_us, 9900.0);
        assert_eq!(c.p999_us, 9990.0);
        assert_eq!(c.max_us, 10_000.0);
        assert_eq!(c.samples, 10_000);
    }

    #[test]
    fn json_field_names_match_the_issue() {
        let c = CellResult::from_latencies(Transport::Iceoryx2, Wake::Event, 64, &mut [1000]);
        let j = serde_json::to_value(&c).unwrap();
        for key in [
            "transport",
            "wake",
            "payload_bytes",
            "p50_us",
            "p90_us",
            "p99_us",
            "p999_us",
            "max_us",
            "samples",
        ] {
            assert!(j.get(key).is_some(), "{key}");
        }
        assert_eq!(j["transport"], "iceoryx2");
        assert_eq!(j["wake"], "event");
    }

    #[test]
    fn command_line_names_are_the_json_names() {
        use clap::ValueEnum;
        for t in Transport::value_variants() {
            let pv = t.to_possible_value().unwrap();
            assert_eq!(pv.get_name(), t.name());
            assert_eq!(serde_json::to_value(t).unwrap(), t.name());
        }
        for w in Wake::value_variants() {
            let pv = w.to_possible_value().unwrap();
            assert_eq!(pv.get_name(), w.name());
            assert_eq!(serde_json::to_value(w).unwrap(), w.name());
        }
    }

    #[test]
    fn ratios_pair_cells_of_the_same_wake_and_payload() {
        let c = |t, w, p, p50| CellResult {
            p50_us: p50,
            ..CellResult::from_latencies(t, w, p, &mut [1000])
        };
        let results = [
            c(Transport::Iceoryx2, Wake::Event, 64, 10.0),
            c(Transport::Uds, Wake::Event, 64, 5.0),
            c(Transport::Iceoryx2, Wake::Poll, 64, 1.0),
        ];
        assert_eq!(p50_ratios(&results), vec![(Wake::Event, 64, 0.5)]);
    }
}

//! The IPC benchmark harness across two real processes: this test is the pinger, the `ms3l`
//! binary (`ms3l bench ipc-peer`) the ponger.

use ms3l_bench::ipc::{self as bench_ipc, BenchConfig, Transport, Verdict, Wake};

fn peer() -> std::process::Command {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_ms3l"));
    cmd.args(["bench", "ipc-peer"]);
    cmd
}

#[test]
fn ipc_benchmark_runs_across_two_processes() {
    let config = BenchConfig {
        payloads: vec![64, 2 * 672 * 376 * 3],
        samples: 300,
        warmup: 30,
        pin: false,
        ..Default::default()
    };
    let mut seen = 0;
    let results = bench_ipc::run(&config, peer(), |_| seen += 1).unwrap();
    assert_eq!(results.len(), 2 * 2 * 2);
    assert_eq!(seen, results.len());
    for r in &results {
        assert_eq!(r.samples, 300);
        assert!(r.p50_us > 0.0 && r.p50_us <= r.p90_us && r.p90_us <= r.p99_us, "{r:?}");
        assert!(r.p99_us <= r.p999_us && r.p999_us <= r.max_us, "{r:?}");
    }
    assert_eq!(bench_ipc::p50_ratios(&results).len(), 4);
    // Every cell the targets need is in this run, so both are judged (the outcome depends on the
    // machine).
    let targets = bench_ipc::targets(&results);
    assert_eq!(targets.len(), 2);
    assert!(targets.iter().all(|t| t.verdict != Verdict::NotMeasured), "{targets:?}");
}

#[test]
fn one_transport_and_wake_style_alone() {
    let config = BenchConfig {
        payloads: vec![4096],
        samples: 50,
        warmup: 5,
        transports: vec![Transport::Uds],
        wakes: vec![Wake::Poll],
        pin: false,
        gap_us: 2_000,
    };
    let start = std::time::Instant::now();
    let results = bench_ipc::run(&config, peer(), |_| {}).unwrap();
    // 55 round trips, each after a 2 ms pause.
    assert!(start.elapsed() >= std::time::Duration::from_millis(110), "{:?}", start.elapsed());
    assert_eq!(results.len(), 1);
    assert_eq!((results[0].transport, results[0].wake), (Transport::Uds, Wake::Poll));
    // Neither target can be judged on this run.
    assert!(bench_ipc::targets(&results).iter().all(|t| t.verdict == Verdict::NotMeasured));
}

#[test]
fn a_peer_that_dies_is_an_error_not_a_hang() {
    let config = BenchConfig { samples: 10, warmup: 0, pin: false, ..Default::default() };
    let mut dead = std::process::Command::new("/bin/false");
    dead.arg("ignored");
    let start = std::time::Instant::now();
    let err = bench_ipc::run(&config, dead, |_| {}).unwrap_err();
    assert!(format!("{err:#}").contains("peer exited early"), "{err:#}");
    assert!(start.elapsed() < std::time::Duration::from_secs(5), "{:?}", start.elapsed());
}

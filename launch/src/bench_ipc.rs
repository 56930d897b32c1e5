//! Presentation of `ms3l bench ipc`: the table, the ratios, the targets of DESIGN.md §7.

use ms3l_ipc::bench::{CellResult, Transport, Wake, p50_ratios};

/// The payload the DESIGN.md targets are stated for: a VGA stereo pair, 2×672×376×3 bytes.
pub const TARGET_PAYLOAD: usize = 2 * 672 * 376 * 3;
/// p99 target for that payload with event wake-up (µs).
pub const TARGET_P99_US: f64 = 30.0;
/// The copying transport must be at least this many times slower at p50.
pub const TARGET_RATIO: f64 = 10.0;

pub fn json(results: &[CellResult]) -> serde_json::Value {
    serde_json::json!({ "results": results })
}

fn name(t: Transport) -> &'static str {
    match t {
        Transport::Iceoryx2 => "iceoryx2",
        Transport::Uds => "uds",
    }
}

fn wake(w: Wake) -> &'static str {
    match w {
        Wake::Event => "event",
        Wake::Poll => "poll",
    }
}

pub fn table(results: &[CellResult]) -> String {
    let mut out = format!(
        "{:<9} {:<5} {:>10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}\n",
        "transport",
        "wake",
        "payload B",
        "p50 µs",
        "p90 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "samples"
    );
    for r in results {
        out.push_str(&format!(
            "{:<9} {:<5} {:>10} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.1} {:>8}\n",
            name(r.transport),
            wake(r.wake),
            r.payload_bytes,
            r.p50_us,
            r.p90_us,
            r.p99_us,
            r.p999_us,
            r.max_us,
            r.samples
        ));
    }
    let ratios = p50_ratios(results);
    if !ratios.is_empty() {
        out.push_str("\np50 ratio uds / iceoryx2 (how many times faster zero-copy is):\n");
        for (w, payload, ratio) in ratios {
            out.push_str(&format!("  {:<5} {:>10} B  {:>8.1}×\n", wake(w), payload, ratio));
        }
    }
    out
}

/// The targets of the issue for the VGA stereo payload, when it was measured.
pub fn targets(results: &[CellResult]) -> Vec<(String, bool)> {
    let mut verdicts = Vec::new();
    let cell = |t| {
        results.iter().find(|r| {
            r.transport == t && r.wake == Wake::Event && r.payload_bytes == TARGET_PAYLOAD
        })
    };
    if let Some(iox) = cell(Transport::Iceoryx2) {
        verdicts.push((
            format!(
                "iceoryx2 event p99 {:.1} µs ≤ {TARGET_P99_US} µs at {TARGET_PAYLOAD} B",
                iox.p99_us
            ),
            iox.p99_us <= TARGET_P99_US,
        ));
        if let Some(uds) = cell(Transport::Uds) {
            let ratio = uds.p50_us / iox.p50_us.max(1e-3);
            verdicts.push((
                format!(
                    "uds/iceoryx2 p50 ratio {ratio:.1}× ≥ {TARGET_RATIO}× at {TARGET_PAYLOAD} B"
                ),
                ratio >= TARGET_RATIO,
            ));
        }
    }
    verdicts
}

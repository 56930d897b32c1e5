//! Presentation of `ms3l bench ipc`: the table, the JSON, the ratios and the transport targets
//! (docs/benchmarks.md states them).

use std::fmt;

use super::{CellResult, Transport, Wake, cell, p50_ratios};

/// The payload the transport targets are stated for: a VGA stereo pair, 2×672×376×3 bytes.
pub const TARGET_PAYLOAD: usize = 2 * 672 * 376 * 3;
/// The wake-up the zero-copy p99 is held against: the Unix socket's with a 64 B message.
pub const REFERENCE_PAYLOAD: usize = 64;
/// iceoryx2's event p99 at [`TARGET_PAYLOAD`] may be at most this many times the Unix socket's
/// event p99 at [`REFERENCE_PAYLOAD`] of the same run (the frame costs no more than a wake-up).
pub const TARGET_P99_FACTOR: f64 = 1.3;
/// The copying transport must be at least this many times slower at p50 at [`TARGET_PAYLOAD`].
pub const TARGET_RATIO: f64 = 10.0;

/// One `{"results":[...]}` object.
pub fn json(results: &[CellResult]) -> serde_json::Value {
    serde_json::json!({ "results": results })
}

/// The result table and the p50 ratios, as printed.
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
            r.transport.name(),
            r.wake.name(),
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
            out.push_str(&format!("  {:<5} {:>10} B  {:>8.1}×\n", w.name(), payload, ratio));
        }
    }
    out
}

/// Outcome of one target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Met.
    Pass,
    /// Measured and not met.
    Miss,
    /// A cell it needs was not measured in this run.
    NotMeasured,
}

/// One transport target with the numbers it was judged on.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// The outcome.
    pub verdict: Verdict,
    /// What was compared, with both numbers and their ratio (or which cells are missing).
    pub text: String,
}

impl fmt::Display for Target {
    /// `PASS …`, `MISS …` or `SKIP …`: one line.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let tag = match self.verdict {
            Verdict::Pass => "PASS",
            Verdict::Miss => "MISS",
            Verdict::NotMeasured => "SKIP",
        };
        write!(f, "{tag} {}", self.text)
    }
}

fn judged(ok: bool, text: String) -> Target {
    Target { verdict: if ok { Verdict::Pass } else { Verdict::Miss }, text }
}

fn not_measured(what: &str, needs: &[(Transport, Wake, usize)], results: &[CellResult]) -> Target {
    let missing: Vec<String> = needs
        .iter()
        .filter(|(t, w, p)| cell(results, *t, *w, *p).is_none())
        .map(|(t, w, p)| format!("{} {} {p} B", t.name(), w.name()))
        .collect();
    Target {
        verdict: Verdict::NotMeasured,
        text: format!("{what}: not measured (run lacks {})", missing.join(", ")),
    }
}

/// The two transport targets, judged on this run's cells (event wake-up):
/// 1. iceoryx2 p99 at [`TARGET_PAYLOAD`] ≤ [`TARGET_P99_FACTOR`] × Unix-socket p99 at
///    [`REFERENCE_PAYLOAD`];
/// 2. Unix-socket p50 / iceoryx2 p50 at [`TARGET_PAYLOAD`] ≥ [`TARGET_RATIO`].
///
/// Always two entries; a target whose cells are missing is [`Verdict::NotMeasured`].
pub fn targets(results: &[CellResult]) -> Vec<Target> {
    let iox_cell = (Transport::Iceoryx2, Wake::Event, TARGET_PAYLOAD);
    let uds_ref_cell = (Transport::Uds, Wake::Event, REFERENCE_PAYLOAD);
    let uds_cell = (Transport::Uds, Wake::Event, TARGET_PAYLOAD);
    let get = |(t, w, p)| cell(results, t, w, p);

    let p99_what = format!(
        "iceoryx2 event p99 at {TARGET_PAYLOAD} B ≤ {TARGET_P99_FACTOR} × uds event p99 at \
         {REFERENCE_PAYLOAD} B"
    );
    let p99 = match (get(iox_cell), get(uds_ref_cell)) {
        (Some(iox), Some(uds)) => judged(
            iox.p99_us <= TARGET_P99_FACTOR * uds.p99_us,
            format!(
                "iceoryx2 event p99 at {TARGET_PAYLOAD} B {:.1} µs = {:.2} × uds event p99 at \
                 {REFERENCE_PAYLOAD} B {:.1} µs (target ≤ {TARGET_P99_FACTOR}×)",
                iox.p99_us,
                iox.p99_us / uds.p99_us.max(1e-3),
                uds.p99_us
            ),
        ),
        _ => not_measured(&p99_what, &[iox_cell, uds_ref_cell], results),
    };

    let ratio_what =
        format!("uds/iceoryx2 event p50 ratio at {TARGET_PAYLOAD} B ≥ {TARGET_RATIO}×");
    let ratio = match (get(iox_cell), get(uds_cell)) {
        (Some(iox), Some(uds)) => {
            let ratio = uds.p50_us / iox.p50_us.max(1e-3);
            judged(
                ratio >= TARGET_RATIO,
                format!(
                    "uds/iceoryx2 event p50 at {TARGET_PAYLOAD} B {:.1} µs / {:.1} µs = {ratio:.2}× \
                     (target ≥ {TARGET_RATIO}×)",
                    uds.p50_us, iox.p50_us
                ),
            )
        }
        _ => not_measured(&ratio_what, &[iox_cell, uds_cell], results),
    };
    vec![p99, ratio]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(transport: Transport, wake: Wake, payload: usize, p50: f64, p99: f64) -> CellResult {
        CellResult {
            transport,
            wake,
            payload_bytes: payload,
            p50_us: p50,
            p90_us: p50,
            p99_us: p99,
            p999_us: p99,
            max_us: p99,
            samples: 100,
        }
    }

    use Transport::{Iceoryx2, Uds};
    use Wake::{Event, Poll};

    fn full_run(iox_p99: f64, uds_64_p99: f64, iox_p50: f64, uds_p50: f64) -> Vec<CellResult> {
        vec![
            c(Iceoryx2, Event, REFERENCE_PAYLOAD, 12.0, 30.0),
            c(Uds, Event, REFERENCE_PAYLOAD, 7.0, uds_64_p99),
            c(Iceoryx2, Event, TARGET_PAYLOAD, iox_p50, iox_p99),
            c(Uds, Event, TARGET_PAYLOAD, uds_p50, 2.0 * uds_p50),
            // Poll cells must not be taken for event cells.
            c(Iceoryx2, Poll, TARGET_PAYLOAD, 0.7, 1.2),
            c(Uds, Poll, REFERENCE_PAYLOAD, 3.0, 1000.0),
        ]
    }

    #[test]
    fn both_targets_pass_with_their_numbers_printed() {
        let t = targets(&full_run(14.0, 11.6, 12.6, 308.8));
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].verdict, Verdict::Pass, "{}", t[0]);
        assert_eq!(
            t[0].to_string(),
            "PASS iceoryx2 event p99 at 1516032 B 14.0 µs = 1.21 × uds event p99 at 64 B 11.6 µs \
             (target ≤ 1.3×)"
        );
        assert_eq!(t[1].verdict, Verdict::Pass, "{}", t[1]);
        assert_eq!(
            t[1].to_string(),
            "PASS uds/iceoryx2 event p50 at 1516032 B 308.8 µs / 12.6 µs = 24.51× (target ≥ 10×)"
        );
    }

    #[test]
    fn the_p99_target_is_a_ratio_to_the_small_message_wake_up() {
        // 22.8 µs would pass an absolute 30 µs; against an 11.6 µs wake-up it is 1.97×.
        let t = targets(&full_run(22.8, 11.6, 12.6, 308.8));
        assert_eq!(t[0].verdict, Verdict::Miss);
        assert!(t[0].to_string().starts_with("MISS iceoryx2 event p99"), "{}", t[0]);
        assert!(t[0].text.contains("1.97 ×"), "{}", t[0]);
        // Exactly at the factor passes; the same slow wake-up makes a slow frame fine.
        assert_eq!(targets(&full_run(13.0, 10.0, 12.6, 308.8))[0].verdict, Verdict::Pass);
        assert_eq!(targets(&full_run(40.0, 32.0, 40.0, 420.0))[0].verdict, Verdict::Pass);
    }

    #[test]
    fn the_ratio_target_misses_below_ten() {
        let t = targets(&full_run(14.0, 11.6, 40.0, 380.0));
        assert_eq!(t[1].verdict, Verdict::Miss);
        assert!(t[1].text.contains("= 9.50×"), "{}", t[1]);
        // Just below the target reads below it (not a rounded 10.0×).
        let t = targets(&full_run(14.0, 11.6, 40.0, 399.0));
        assert_eq!(t[1].verdict, Verdict::Miss);
        assert!(t[1].text.contains("= 9.97×"), "{}", t[1]);
        assert_eq!(targets(&full_run(14.0, 11.6, 40.0, 400.0))[1].verdict, Verdict::Pass);
    }

    #[test]
    fn missing_cells_are_reported_not_judged() {
        assert!(targets(&[]).iter().all(|t| t.verdict == Verdict::NotMeasured));

        // Only the frame payload measured (`--payloads 1516032`): the wake-up reference is missing.
        let run: Vec<_> = full_run(14.0, 11.6, 12.6, 308.8)
            .into_iter()
            .filter(|r| r.payload_bytes == TARGET_PAYLOAD)
            .collect();
        let t = targets(&run);
        assert_eq!(t[0].verdict, Verdict::NotMeasured);
        assert!(t[0].to_string().starts_with("SKIP "), "{}", t[0]);
        assert!(t[0].text.contains("run lacks uds event 64 B"), "{}", t[0]);
        assert!(!t[0].text.contains("iceoryx2 event 1516032 B,"), "{}", t[0]);
        assert_eq!(t[1].verdict, Verdict::Pass);

        // Only iceoryx2 measured: both targets lack a Unix-socket cell.
        let run: Vec<_> = full_run(14.0, 11.6, 12.6, 308.8)
            .into_iter()
            .filter(|r| r.transport == Iceoryx2)
            .collect();
        let t = targets(&run);
        assert!(t.iter().all(|t| t.verdict == Verdict::NotMeasured));
        assert!(t[1].text.contains("run lacks uds event 1516032 B"), "{}", t[1]);

        // Only poll measured: poll cells never stand in for event cells.
        let run: Vec<_> = full_run(14.0, 11.6, 12.6, 308.8)
            .into_iter()
            .map(|r| CellResult { wake: Poll, ..r })
            .collect();
        let t = targets(&run);
        assert!(t.iter().all(|t| t.verdict == Verdict::NotMeasured));
        assert!(t[0].text.contains("iceoryx2 event 1516032 B, uds event 64 B"), "{}", t[0]);
    }

    #[test]
    fn the_table_has_every_cell_and_the_ratios() {
        let run = full_run(14.0, 11.6, 12.6, 308.8);
        let text = table(&run);
        assert_eq!(
            text.lines().filter(|l| l.starts_with("iceoryx2") || l.starts_with("uds")).count(),
            6
        );
        assert!(text.contains("p50 ratio uds / iceoryx2"), "{text}");
        assert!(text.contains("24.5×"), "{text}");
        let j = json(&run);
        assert_eq!(j["results"].as_array().map(Vec::len), Some(6));
    }
}

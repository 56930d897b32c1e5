//! The latency report: the JSON, the Markdown table, per-frame CSVs and histograms.

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::LatencyReport;

/// The JSON of issue 11: `{"floor_p99_us":..,"variants":[{"name":..,"frames":N,"dropped":N,
/// "e2e_p50_ms":..,"e2e_p99_ms":..,"transport_p99_us":..,"inference_p99_ms":..},...]}` plus the
/// full distributions.
pub fn json(report: &LatencyReport) -> serde_json::Value {
    let variants: Vec<_> = report
        .variants
        .iter()
        .map(|v| {
            serde_json::json!({
                "name": v.name,
                "frames": v.frames,
                "dropped": v.dropped,
                "unmatched": v.unmatched,
                "e2e_p50_ms": v.e2e.p50 / 1e3,
                "e2e_p99_ms": v.e2e.p99 / 1e3,
                "transport_p99_us": v.transport.p99,
                "inference_p99_ms": v.inference.p99 / 1e3,
                "overhead_p99_ms": v.overhead.p99 / 1e3,
                "to_emulator_p99_us": v.to_emulator.p99,
                "e2e_us": v.e2e,
                "transport_us": v.transport,
                "inference_us": v.inference,
                "to_emulator_us": v.to_emulator,
                "overhead_us": v.overhead,
                "render_us": v.render,
            })
        })
        .collect();
    serde_json::json!({
        "floor_p99_us": report.floor_p99_us,
        "floor_p50_us": report.floor_p50_us,
        "variants": variants,
    })
}

/// The Markdown table, with the targets read against the floor and the idle variant.
pub fn table(report: &LatencyReport) -> String {
    let mut s = format!(
        "wake-up floor (64 B Unix socket, event): p50 {:.1} µs, p99 {:.1} µs\n\n",
        report.floor_p50_us, report.floor_p99_us
    );
    s.push_str("| variant | frames | dropped | e2e p50 | e2e p90 | e2e p99 | e2e p99.9 | e2e max | transport p99 (× floor) | inference p50 / p99 | inference → emulator p99 | overhead p99 |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let ms = |us: f64| format!("{:.2} ms", us / 1e3);
    for v in &report.variants {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} µs ({:.2}×) | {} / {} | {:.0} µs | {} |\n",
            v.name,
            v.frames,
            v.dropped,
            ms(v.e2e.p50),
            ms(v.e2e.p90),
            ms(v.e2e.p99),
            ms(v.e2e.p999),
            ms(v.e2e.max),
            v.transport.p99,
            v.transport.p99 / report.floor_p99_us.max(1e-9),
            ms(v.inference.p50),
            ms(v.inference.p99),
            v.to_emulator.p99,
            ms(v.overhead.p99),
        ));
    }
    s
}

/// Every frame's stages per variant as CSV (`frames-<variant>.csv`, µs), for a reader who wants
/// the raw numbers; returns the paths.
pub fn frame_csvs(report: &LatencyReport, dir: &Path) -> Result<Vec<PathBuf>> {
    use std::io::Write;
    let mut paths = vec![];
    for v in &report.variants {
        let path = dir.join(format!("frames-{}.csv", v.name));
        let mut f = std::io::BufWriter::new(std::fs::File::create(&path)?);
        writeln!(
            f,
            "transport_us,join_us,inference_us,inference_other_us,base_wake_us,base_write_us,serial_us,e2e_us"
        )?;
        for s in &v.stages {
            writeln!(
                f,
                "{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
                s.transport_us,
                s.join_us,
                s.inference_us,
                s.inference_other_us,
                s.base_wake_us,
                s.base_write_us,
                s.serial_us,
                s.e2e_us
            )?;
        }
        f.flush()?;
        paths.push(path);
    }
    Ok(paths)
}

/// One PNG histogram of end-to-end latency per variant, in `dir`; returns the paths.
pub fn histograms(report: &LatencyReport, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut paths = vec![];
    for v in &report.variants {
        // Up to 1.5 × the p99: the rare long tail would squeeze the body into one bin; it is
        // counted in the last bin and its maximum named in the title.
        let hi = (v.e2e.p99 / 1e3 * 1.5).max(1.0);
        const BINS: usize = 60;
        let bin = |us: f64| (((us / 1e3) / hi * BINS as f64) as usize).min(BINS - 1);
        let mut e2e = vec![0u64; BINS];
        let mut inference = vec![0u64; BINS];
        for s in &v.stages {
            e2e[bin(s.e2e_us)] += 1;
            inference[bin(s.inference_us)] += 1;
        }
        let path = dir.join(format!("latency-{}.png", v.name));
        ms3l_learn::experiment::histogram_png(
            &path,
            &format!(
                "{}: end to end and control step, {} frames (max {:.1} ms in the last bin)",
                v.name,
                v.frames,
                v.e2e.max / 1e3
            ),
            "ms",
            (0.0, hi),
            &[("end to end".into(), e2e), ("control step".into(), inference)],
        )?;
        paths.push(path);
    }
    Ok(paths)
}

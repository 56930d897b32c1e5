//! The latency report: the JSON, the Markdown table, per-frame CSVs and histograms.

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::LatencyReport;

/// The JSON report: `{"floor_p99_us":..,"variants":[{"name":..,"frames":N,"dropped":N,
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
        "sleeping_floor_p50_us": report.sleeping_floor_us.0,
        "sleeping_floor_p99_us": report.sleeping_floor_us.1,
        "variants": variants,
        "copying_over_idle": copying_over_idle(report),
    })
}

/// The Markdown table, with the targets read against the floor and the idle variant.
pub fn table(report: &LatencyReport) -> String {
    let (sleeping_p50, sleeping_p99) = report.sleeping_floor_us;
    let mut s = format!(
        "wake-up floor (64 B Unix socket, event): p50 {:.1} µs, p99 {:.1} µs back to back; \
         p50 {sleeping_p50:.1} µs, p99 {sleeping_p99:.1} µs after 33 ms of sleep (a frame period, \
         as the pipeline's threads sleep)\n\n",
        report.floor_p50_us, report.floor_p99_us
    );
    s.push_str("| variant | frames | dropped | e2e p50 | e2e p90 | e2e p99 | e2e p99.9 | e2e max | transport p50 / p99 | p99 × floor (× after sleep) | inference p50 / p99 | inference → emulator p99 | overhead p99 |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let ms = |us: f64| format!("{:.2} ms", us / 1e3);
    for v in &report.variants {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} / {:.0} µs | {:.2}× ({:.2}×) | {} / {} | {:.0} µs | {} |\n",
            v.name,
            v.frames,
            v.dropped,
            ms(v.e2e.p50),
            ms(v.e2e.p90),
            ms(v.e2e.p99),
            ms(v.e2e.p999),
            ms(v.e2e.max),
            v.transport.p50,
            v.transport.p99,
            v.transport.p99 / report.floor_p99_us.max(1e-9),
            v.transport.p99 / sleeping_p99.max(1e-9),
            ms(v.inference.p50),
            ms(v.inference.p99),
            v.to_emulator.p99,
            ms(v.overhead.p99),
        ));
    }
    for v in &report.variants {
        if let Some(load) = &v.load {
            s.push_str(&format!("\n{}: {load}\n", v.name));
        }
    }
    if let Some(r) = copying_over_idle(report) {
        s.push_str(&format!(
            "\nShared memory against the copying baseline (frames through Unix sockets, same set, \
             same run): copying ÷ idle — transport p50 {:.2}×, p99 {:.2}×; overhead (end to end \
             minus the control step) p50 {:.2}×, p99 {:.2}×; end to end p50 {:.2}×, p99 {:.2}×.\n",
            r.transport_p50, r.transport_p99, r.overhead_p50, r.overhead_p99, r.e2e_p50, r.e2e_p99
        ));
    }
    s
}

/// The `copying` variant's figures over the `idle` variant's (> 1: shared memory is faster).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CopyingOverIdle {
    /// Transport + wake-up, median.
    pub transport_p50: f64,
    /// Transport + wake-up, p99.
    pub transport_p99: f64,
    /// End to end minus the control step, median.
    pub overhead_p50: f64,
    /// End to end minus the control step, p99.
    pub overhead_p99: f64,
    /// End to end, median.
    pub e2e_p50: f64,
    /// End to end, p99.
    pub e2e_p99: f64,
}

/// The ratios, when the run has both variants.
pub fn copying_over_idle(report: &LatencyReport) -> Option<CopyingOverIdle> {
    let find = |name: &str| report.variants.iter().find(|v| v.name == name);
    let (idle, copying) = (find("idle")?, find("copying")?);
    let r = |a: f64, b: f64| a / b.max(1e-9);
    Some(CopyingOverIdle {
        transport_p50: r(copying.transport.p50, idle.transport.p50),
        transport_p99: r(copying.transport.p99, idle.transport.p99),
        overhead_p50: r(copying.overhead.p50, idle.overhead.p50),
        overhead_p99: r(copying.overhead.p99, idle.overhead.p99),
        e2e_p50: r(copying.e2e.p50, idle.e2e.p50),
        e2e_p99: r(copying.e2e.p99, idle.e2e.p99),
    })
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
        ms3l_experiment::histogram_png(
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

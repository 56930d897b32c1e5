//! `ms3l bench all` (`make bench`): every benchmark, each against the baseline it measures in the
//! same run, into one `BENCHMARKS.md` with the machine's description. The sub-benchmarks run as
//! `ms3l` child processes with `--json` (as a user would run them), the latency harness in-process.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use serde_json::Value;

use crate::latency::{self, LatencyConfig, LatencyReport};
use crate::recorder::{self, RecorderBench};

/// Everything one run measured.
pub struct AllResults {
    /// The machine, in words.
    pub machine: String,
    /// (section, seconds it took, its JSON).
    pub children: Vec<(&'static str, f64, Value)>,
    /// The recorder against the disk.
    pub recorder: RecorderBench,
    /// The latency harness.
    pub latency: LatencyReport,
    /// Wall time of the whole run (s).
    pub seconds: f64,
}

/// The machine: CPU model, cores, memory, kernel.
pub fn machine() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name").and_then(|r| r.split(':').nth(1)))
        .map_or("unknown CPU".to_string(), |m| m.trim().to_string());
    // Online CPUs of the machine (not this process's affinity).
    let cores = cpuinfo.lines().filter(|l| l.starts_with("processor")).count();
    let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let mem_gib = meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemTotal:"))
        .and_then(|r| r.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(0.0, |kib| kib / 1024.0 / 1024.0);
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    format!("{model}, {cores} cores, {mem_gib:.1} GiB, Linux {}", kernel.trim())
}

fn child_json(ms3l: &Path, args: &[&str]) -> Result<(f64, Value)> {
    let started = Instant::now();
    let out = Command::new(ms3l)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .with_context(|| format!("run ms3l {}", args.join(" ")))?;
    ensure!(
        out.status.success(),
        "ms3l {} failed: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let json = text
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<Value>(l).ok())
        .with_context(|| format!("ms3l {}: no JSON on stdout", args.join(" ")))?;
    Ok((started.elapsed().as_secs_f64(), json))
}

/// Runs every benchmark; `out` holds the latency harness's files.
pub fn run(ms3l: &Path, out: &Path, mut progress: impl FnMut(&str)) -> Result<AllResults> {
    let started = Instant::now();
    let mut children = vec![];
    let plan: [(&'static str, &[&str]); 4] = [
        ("sim", &["sim", "bench", "--json"]),
        ("ipc", &["bench", "ipc", "--json"]),
        ("inference", &["bench", "inference", "--json", "--arch", "code"]),
        ("training", &["bench", "training", "--json", "--arch", "code"]),
    ];
    for (name, args) in plan {
        progress(&format!("{name}: ms3l {}", args.join(" ")));
        let (secs, json) = child_json(ms3l, args)?;
        children.push((name, secs, json));
    }
    progress("recorder: the dataset writer against plain sequential writes");
    let recorder = recorder::run(&out.join("recorder"), 3000)?;
    progress("latency: ms3l bench latency");
    let config = LatencyConfig {
        frames: 900,
        warmup: 60,
        variants: latency::Variant::ALL.to_vec(),
        width: 336,
        height: 188,
        floor_samples: 5000,
        spin_us: 0,
        work_dir: out.join("latency"),
        ms3l: ms3l.to_path_buf(),
    };
    let latency = latency::run(&config, &mut progress)?;
    latency::histograms(&latency, &out.join("latency"))?;
    latency::frame_csvs(&latency, &out.join("latency"))?;
    Ok(AllResults {
        machine: machine(),
        children,
        recorder,
        latency,
        seconds: started.elapsed().as_secs_f64(),
    })
}

fn results<'a>(all: &'a AllResults, name: &str) -> &'a [Value] {
    all.children
        .iter()
        .find(|(n, _, _)| *n == name)
        .and_then(|(_, _, j)| j["results"].as_array())
        .map_or(&[], |v| v.as_slice())
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// The line in `BENCHMARKS.md` after which sections measured outside `make bench` (the fleet's,
/// from its system test) are kept when the file is written again.
pub const KEPT_MARKER: &str =
    "<!-- Kept when `make bench` rewrites this file: measured outside it, by the named test. -->";

/// `new` (a fresh [`markdown`]) with whatever followed [`KEPT_MARKER`] in `old`.
pub fn with_kept_sections(new: &str, old: &str) -> String {
    match old.find(KEPT_MARKER) {
        Some(at) => format!("{}\n{}", new.trim_end(), &old[at..]),
        None => new.to_string(),
    }
}

/// `BENCHMARKS.md`.
pub fn markdown(all: &AllResults, date: &str) -> String {
    let mut s = format!(
        "# Benchmarks\n\nWritten by `ms3l bench all` (`make bench`) on {date}, in {:.1} min.\n\
         Machine: {}.\n\nEvery figure is read against a baseline measured in the same run; absolute \
         numbers move with the machine (this VM's scheduling moves them by ±30 % between runs).\n\n",
        all.seconds / 60.0,
        all.machine
    );
    s.push_str("## Simulator (`ms3l sim bench`, one core) — baseline: real time (30 steps/s)\n\n");
    s.push_str("| size | depth | both eyes | steps/s | × real time |\n|---|---|---|---|---|\n");
    for r in results(all, "sim") {
        s.push_str(&format!(
            "| {}×{} | {} | {} | {:.0} | {:.1}× |\n",
            r["width"],
            r["height"],
            r["depth_mode"].as_str().unwrap_or("?"),
            r["stereo"],
            f(&r["steps_per_s"]),
            f(&r["steps_per_s"]) / 30.0
        ));
    }
    s.push_str(
        "\n## Transport (`ms3l bench ipc`) — baseline: a Unix socket copying the frame, same run\n\n\
         | payload B | iceoryx2 event p50 / p99 µs | UDS event p50 / p99 µs | UDS ÷ iceoryx2 p50 (event) | iceoryx2 poll p50 µs | UDS ÷ iceoryx2 p50 (poll) |\n|---|---|---|---|---|---|\n",
    );
    let ipc = results(all, "ipc");
    let cell = |t: &str, w: &str, p: &Value| {
        ipc.iter().find(|r| r["transport"] == t && r["wake"] == w && r["payload_bytes"] == *p)
    };
    let mut payloads: Vec<&Value> = vec![];
    for r in ipc {
        if !payloads.contains(&&r["payload_bytes"]) {
            payloads.push(&r["payload_bytes"]);
        }
    }
    for p in payloads {
        let (ie, ue, ip, up) = (
            cell("iceoryx2", "event", p),
            cell("uds", "event", p),
            cell("iceoryx2", "poll", p),
            cell("uds", "poll", p),
        );
        let pr = |c: Option<&Value>| {
            c.map_or("–".into(), |c| format!("{:.1} / {:.1}", f(&c["p50_us"]), f(&c["p99_us"])))
        };
        let ratio = |a: Option<&Value>, b: Option<&Value>| match (a, b) {
            (Some(a), Some(b)) => format!("{:.1}×", f(&a["p50_us"]) / f(&b["p50_us"])),
            _ => "–".into(),
        };
        s.push_str(&format!(
            "| {p} | {} | {} | {} | {} | {} |\n",
            pr(ie),
            pr(ue),
            ratio(ue, ie),
            ip.map_or("–".into(), |c| format!("{:.2}", f(&c["p50_us"]))),
            ratio(up, ip)
        ));
    }
    for (name, title) in [("inference", "Forward pass"), ("training", "Training step")] {
        s.push_str(&format!(
            "\n## {title} (`ms3l bench {name}`) — baseline: PyTorch eager, same network, threads and inputs\n\n\
             | arch | batch | Rust ms | PyTorch ms | Rust ÷ PyTorch |\n|---|---|---|---|---|\n"
        ));
        for r in results(all, name) {
            s.push_str(&format!(
                "| {} | {} | {:.2} | {:.2} | {:.3} |\n",
                r["arch"].as_str().unwrap_or("?"),
                r["batch"],
                f(&r["rust_ms"]),
                f(&r["torch_ms"]),
                f(&r["ratio"])
            ));
        }
    }
    let r = &all.recorder;
    s.push_str(&format!(
        "\n## Recorder (`ms3l bench recorder`) — baseline: plain sequential writes of the same bytes + fsync, same folder\n\n\
         | frames | MB | frames/s | writer MB/s | disk MB/s | writer ÷ disk | share of a 30 fps budget |\n|---|---|---|---|---|---|---|\n\
         | {} | {:.1} | {:.0} | {:.1} | {:.1} | {:.2} | {:.1} % |\n",
        r.frames,
        r.bytes as f64 / 1e6,
        r.frames_per_s,
        r.writer_mb_s,
        r.disk_mb_s,
        r.ratio,
        100.0 * r.load_at_30fps
    ));
    s.push_str(
        "\n## End-to-end latency (`ms3l bench latency`) — baseline: the 64 B Unix-socket wake-up, same run\n\n",
    );
    s.push_str(&latency::table(&all.latency));
    let idle = all.latency.variants.iter().find(|v| v.name == "idle");
    if let Some(idle) = idle {
        s.push_str("\n| variant | e2e p99 ÷ idle | inference p99 ÷ idle | overhead p99 ÷ idle |\n|---|---|---|---|\n");
        for v in &all.latency.variants {
            s.push_str(&format!(
                "| {} | {:.2} | {:.2} | {:.2} |\n",
                v.name,
                v.e2e.p99 / idle.e2e.p99,
                v.inference.p99 / idle.inference.p99,
                v.overhead.p99 / idle.overhead.p99
            ));
        }
    }
    s.push_str("\nHistograms and every frame's stages: the run's `latency/` folder (`latency-<variant>.png`, `frames-<variant>.csv`).\n");
    s
}

#[cfg(test)]
mod kept_tests {
    use super::*;

    #[test]
    fn sections_after_the_marker_survive_a_rewrite() {
        let old = format!("# Benchmarks\nold numbers\n\n{KEPT_MARKER}\n\n## Off the robot\n46 s\n");
        let new = with_kept_sections("# Benchmarks\nnew numbers\n", &old);
        assert!(new.contains("new numbers") && !new.contains("old numbers"), "{new}");
        assert!(new.ends_with(&format!("{KEPT_MARKER}\n\n## Off the robot\n46 s\n")), "{new}");
        assert_eq!(with_kept_sections("x\n", "no marker"), "x\n");
    }
}

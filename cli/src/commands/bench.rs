//! `ms3l bench ipc|inference|training|latency` (and the hidden peer of `bench ipc`).

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Subcommand;
use ms3l_bench::ipc::{self as bench_ipc, BenchConfig, Transport, Wake};
use ms3l_bench::learn::What;

/// Benchmarks (results as ratios against a baseline measured in the same run).
#[derive(Subcommand)]
pub enum Command {
    /// Process-to-process frame latency: iceoryx2 zero-copy against a Unix socket.
    Ipc {
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Measured round trips per cell.
        #[arg(long, default_value_t = 10_000)]
        samples: usize,
        /// Round trips before measuring.
        #[arg(long, default_value_t = 1_000)]
        warmup: usize,
        /// Payload sizes in bytes (default: 64, 128×128×3, 672×376×3, 2×672×376×3, 1280×720×3).
        #[arg(long, value_delimiter = ',')]
        payloads: Vec<usize>,
        /// Transports to measure (default both).
        #[arg(long, value_enum, value_delimiter = ',')]
        transport: Vec<Transport>,
        /// Wake-up styles to measure (default both).
        #[arg(long, value_enum, value_delimiter = ',')]
        wake: Vec<Wake>,
        /// Do not pin the two processes to CPUs 0 and 1.
        #[arg(long)]
        no_pin: bool,
        /// Pause between round trips (µs): 33333 measures the wake-up of a thread that slept a
        /// 30 fps frame period, as the pipeline's do (0: back to back).
        #[arg(long, default_value_t = 0)]
        gap_us: u64,
    },
    /// Forward pass: Rust (tch) against PyTorch eager on the same network, threads and inputs.
    Inference {
        #[command(flatten)]
        args: LearnBenchArgs,
    },
    /// Training step (forward, loss, backward, Adam): Rust against PyTorch eager.
    Training {
        #[command(flatten)]
        args: LearnBenchArgs,
    },
    /// End-to-end latency of a real process set: frame → inference → base driver → the Create 2
    /// emulator's read, per stage, per variant, against the wake-up floor of the same run.
    Latency(LatencyArgs),
    /// The dataset writer against the disk's plain sequential write speed, same run.
    Recorder {
        #[arg(long)]
        json: bool,
        /// Frames written (64×64 with depth and a record each).
        #[arg(long, default_value_t = 3000)]
        frames: u64,
        /// Folder on the file system to measure (default: the system's temp folder).
        #[arg(long)]
        dir: Option<std::path::PathBuf>,
    },
    /// Every benchmark into BENCHMARKS.md (`make bench`): sim, ipc, inference, training,
    /// recorder, latency, each against its baseline.
    All {
        /// Where BENCHMARKS.md goes.
        #[arg(long, default_value = "BENCHMARKS.md")]
        report: std::path::PathBuf,
        /// Folder for the latency harness's files (default: runs/bench-all-<unix seconds>).
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
    /// The second process of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer,
}

#[derive(clap::Args)]
pub struct LatencyArgs {
    /// Print the JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Frames measured per variant (after the warm-up).
    #[arg(long, default_value_t = 900)]
    pub frames: usize,
    /// Frames skipped at the start of each variant.
    #[arg(long, default_value_t = 60)]
    pub warmup: usize,
    /// Variants (default all).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub variants: Vec<ms3l_bench::latency::Variant>,
    /// Rendered frame size (the quick preset's 336×188 by default).
    #[arg(long, default_value_t = 336)]
    pub width: u32,
    #[arg(long, default_value_t = 188)]
    pub height: u32,
    /// Round trips of the 64 B wake-up floor.
    #[arg(long, default_value_t = 5_000)]
    pub floor_samples: usize,
    /// Folder for the report (latency.md, latency.json, one PNG per variant) and each
    /// variant's launch file, traces and logs (default: runs/bench-latency-<unix seconds>).
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
    /// `ms3l-inference --spin-us`: busy-poll for each frame from this long before it is due
    /// (µs; 0 sleeps on the frame's event).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
}

#[derive(clap::Args)]
pub struct LearnBenchArgs {
    #[arg(long)]
    pub json: bool,
    /// Architectures (default both).
    #[arg(long, value_delimiter = ',', default_value = "code,paper")]
    pub arch: Vec<ms3l_learn::nets::Arch>,
    #[arg(long, value_delimiter = ',', default_value = "1,64")]
    pub batch: Vec<i64>,
    /// Square input side (px).
    #[arg(long, default_value_t = 128)]
    pub input: i64,
    /// Threads for both sides (default: all cores).
    #[arg(long)]
    pub threads: Option<i32>,
    /// Rust measuring time per cell that sets the iteration count (s).
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    #[arg(long, default_value_t = 5)]
    pub min_iters: usize,
    #[arg(long, default_value_t = 200)]
    pub max_iters: usize,
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// `cpu`, `cuda` or `auto`.
    #[arg(long, default_value = "cpu")]
    pub device: ms3l_learn::device::DeviceChoice,
    /// PyTorch runs, each between two Rust runs.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Both sides with glibc's default malloc settings instead of ms3l's (see the README).
    #[arg(long)]
    pub default_allocator: bool,
}

/// Runs one `ms3l bench` subcommand.
pub fn run(what: Command) -> Result<ExitCode> {
    match what {
        Command::Inference { args } => learn_bench(What::Inference, args),
        Command::Training { args } => learn_bench(What::Training, args),
        Command::Latency(args) => latency(args),
        Command::Recorder { json, frames, dir } => {
            let dir = dir
                .unwrap_or_else(std::env::temp_dir)
                .join(format!("ms3l-bench-recorder-{}", std::process::id()));
            let r = ms3l_bench::recorder::run(&dir, frames.max(1))?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!(
                    "{} frames, {:.1} MB: {:.0} frames/s, writer {:.1} MB/s, plain writes {:.1} MB/s (writer ÷ disk {:.2}); a 30 fps recording uses {:.1} % of it",
                    r.frames,
                    r.bytes as f64 / 1e6,
                    r.frames_per_s,
                    r.writer_mb_s,
                    r.disk_mb_s,
                    r.ratio,
                    100.0 * r.load_at_30fps
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::All { report, out } => {
            let out = out.unwrap_or_else(|| default_out("bench-all"));
            std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;
            let out = out.canonicalize()?;
            let exe = std::env::current_exe().context("locate the ms3l executable")?;
            let all = ms3l_bench::all::run(&exe, &out, |line| tracing::info!("{line}"))?;
            let date = std::process::Command::new("date")
                .arg("+%Y-%m-%d %H:%M %Z")
                .output()
                .ok()
                .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
                .unwrap_or_default();
            let old = std::fs::read_to_string(&report).unwrap_or_default();
            let md =
                ms3l_bench::all::with_kept_sections(&ms3l_bench::all::markdown(&all, &date), &old);
            std::fs::write(&report, &md).with_context(|| format!("write {}", report.display()))?;
            print!("{md}");
            Ok(ExitCode::SUCCESS)
        }
        Command::IpcPeer => {
            bench_ipc::run_peer_from_env().context("benchmark peer")?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Ipc { json, samples, warmup, payloads, transport, wake, no_pin, gap_us } => {
            let mut config =
                BenchConfig { samples, warmup, pin: !no_pin, gap_us, ..BenchConfig::default() };
            if !payloads.is_empty() {
                config.payloads = payloads;
            }
            if !transport.is_empty() {
                config.transports = transport;
            }
            if !wake.is_empty() {
                config.wakes = wake;
            }
            let exe = std::env::current_exe().context("locate the ms3l executable")?;
            let mut peer = std::process::Command::new(exe);
            peer.args(["bench", "ipc-peer"]);
            let results = bench_ipc::run(&config, peer, |cell| {
                tracing::info!(
                    transport = ?cell.transport,
                    wake = ?cell.wake,
                    payload = cell.payload_bytes,
                    p50_us = cell.p50_us,
                    p99_us = cell.p99_us,
                    "cell done"
                );
            })
            .context("ipc benchmark")?;
            if json {
                println!("{}", bench_ipc::json(&results));
            } else {
                print!("{}", bench_ipc::table(&results));
                for target in bench_ipc::targets(&results) {
                    println!("{target}");
                }
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `runs/<kind>-<unix seconds>`: where a benchmark's files go unless `--out` says.
fn default_out(kind: &str) -> std::path::PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    std::path::PathBuf::from(format!("runs/{kind}-{secs}"))
}

fn latency(args: LatencyArgs) -> Result<ExitCode> {
    use ms3l_bench::latency::{self as lat, LatencyConfig, Variant};
    let LatencyArgs { json, frames, warmup, variants, width, height, floor_samples, out, spin_us } =
        args;
    anyhow::ensure!(frames > 0, "--frames must be at least 1");
    let out = out.unwrap_or_else(|| default_out("bench-latency"));
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;
    let out = out.canonicalize().with_context(|| format!("resolve {}", out.display()))?;
    let config = LatencyConfig {
        frames,
        warmup,
        variants: if variants.is_empty() { Variant::ALL.to_vec() } else { variants },
        width,
        height,
        floor_samples: floor_samples.max(100),
        spin_us,
        work_dir: out.clone(),
        ms3l: std::env::current_exe().context("locate the ms3l executable")?,
    };
    let report = lat::run(&config, |line| tracing::info!("{line}"))?;
    let table = lat::table(&report);
    let json_text = serde_json::to_string_pretty(&lat::json(&report))?;
    std::fs::write(out.join("latency.md"), &table)?;
    std::fs::write(out.join("latency.json"), &json_text)?;
    let figures = lat::histograms(&report, &out)?;
    lat::frame_csvs(&report, &out)?;
    if json {
        println!("{json_text}");
    } else {
        print!("{table}");
        println!("\nreport: {} ({} figures)", out.join("latency.md").display(), figures.len());
    }
    Ok(ExitCode::SUCCESS)
}

fn learn_bench(what: What, args: LearnBenchArgs) -> Result<ExitCode> {
    let archs = args.arch;
    let device = ms3l_learn::device::pick(args.device).map_err(anyhow::Error::msg)?;
    let root = ms3l_bench::learn::repo_root();
    let config = ms3l_bench::learn::LearnBenchConfig {
        what,
        archs,
        batches: args.batch,
        input: args.input,
        threads: args.threads.unwrap_or_else(super::cores),
        seconds: args.seconds,
        min_iters: args.min_iters,
        max_iters: args.max_iters,
        warmup: args.warmup,
        device,
        python: root.join(".venv/bin/python"),
        script: root.join("scripts/bench_torch.py"),
        rounds: args.rounds.max(1),
        tuned_allocator: !args.default_allocator,
    };
    let results = ms3l_bench::learn::run(&config, |r| {
        tracing::info!(arch = ?r.arch, batch = r.batch, rust_ms = r.rust_ms, torch_ms = r.torch_ms, ratio = r.ratio, "cell done");
    })?;
    if args.json {
        println!("{}", ms3l_bench::learn::json(&results));
    } else {
        print!("{}", ms3l_bench::learn::table(&results));
    }
    Ok(ExitCode::SUCCESS)
}

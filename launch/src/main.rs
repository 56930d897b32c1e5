//! `ms3l`: the command line of the ms3l robot stack.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use ms3l::{bench_ipc, doctor};
use ms3l_ipc::ImageLimits;
use ms3l_ipc::bench::{self, BenchConfig, Transport, Wake};
use ms3l_schemas::limits::zed;

#[derive(Parser)]
#[command(
    name = "ms3l",
    version,
    about = "ms3l: a robot that learns to navigate from one demonstration"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Benchmarks (results as ratios against a baseline measured in the same run).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// The simulator: snapshots and benchmarks (the process itself is `ms3l-sim`).
    Sim {
        #[command(subcommand)]
        what: SimCommand,
    },
    /// Looks at the running pipeline's topics.
    Ipc {
        #[command(subcommand)]
        what: IpcCommand,
    },
    /// Checks shared memory, iceoryx2, libtorch, OpenCV, serial ports and real-time priority.
    Doctor {
        /// Camera mode the topics are sized for.
        #[arg(long, value_enum, default_value_t = CameraMode::Hd720)]
        camera_mode: CameraMode,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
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
        transport: Vec<TransportArg>,
        /// Wake-up styles to measure (default both).
        #[arg(long, value_enum, value_delimiter = ',')]
        wake: Vec<WakeArg>,
        /// Do not pin the two processes to CPUs 0 and 1.
        #[arg(long)]
        no_pin: bool,
    },
    /// The second process of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer,
}

#[derive(Subcommand)]
enum IpcCommand {
    /// Rate, age (now − stamp) and drops of every sensor topic, in the domain of MS3L_IPC_PREFIX.
    Hz {
        /// Listening window (s).
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum SimCommand {
    /// Writes left.png, right.png, depth.png (colour-mapped) and map.png of one frame.
    Snapshot {
        /// Scene name (scenes/NAME.toml) or path.
        #[arg(long, default_value = "hallway")]
        scene: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: std::path::PathBuf,
        /// Frames the expert drives before the snapshot.
        #[arg(long, default_value_t = 0)]
        steps: u32,
        #[arg(long, default_value_t = 672)]
        width: u32,
        #[arg(long, default_value_t = 376)]
        height: u32,
        /// `model` or `sgbm`.
        #[arg(long, default_value = "model")]
        depth_mode: ms3l_sim::DepthMode,
        /// Start in the reverse route direction (the D_r data).
        #[arg(long)]
        reverse: bool,
    },
    /// Steps per second of physics + stereo render + depth + sonar on one core.
    Bench {
        #[arg(long)]
        json: bool,
        #[arg(long, default_value = "hallway")]
        scene: String,
        /// Steps per configuration.
        #[arg(long, default_value_t = 200)]
        steps: usize,
    },
    /// Drives an evaluation episode and prints its metrics (travelled m, time to first collision,
    /// collisions) as JSON.
    Episode {
        /// `expert` (the human baseline) or `sensor` (the sensor policy π_s).
        #[arg(long, value_enum, default_value_t = DriverArg::Expert)]
        driver: DriverArg,
        /// Sensor-policy preset: `paper` or `code`.
        #[arg(long, default_value = "code")]
        preset: String,
        #[arg(long, default_value = "hallway")]
        scene: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Episode length (s).
        #[arg(long, default_value_t = 250.0)]
        seconds: f64,
        /// The paper's third task: N(0,1)·0.5 rad/s added to ω at 60 Hz.
        #[arg(long)]
        omega_noise: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum DriverArg {
    Expert,
    Sensor,
}

#[derive(Clone, Copy, ValueEnum)]
enum CameraMode {
    Vga,
    Hd720,
    Hd1080,
    Hd2k,
}

#[derive(Clone, Copy, ValueEnum)]
enum TransportArg {
    Iceoryx2,
    Uds,
}

#[derive(Clone, Copy, ValueEnum)]
enum WakeArg {
    Event,
    Poll,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Doctor { camera_mode } => {
            let mode = match camera_mode {
                CameraMode::Vga => zed::Mode::Vga,
                CameraMode::Hd720 => zed::Mode::Hd720,
                CameraMode::Hd1080 => zed::Mode::Hd1080,
                CameraMode::Hd2k => zed::Mode::Hd2k,
            };
            let checks = doctor::run_all(ImageLimits::for_mode(mode));
            print!("{}", doctor::render(&checks));
            let failed = checks.iter().any(|c| c.level == doctor::Level::Fail);
            Ok(if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
        }
        Command::Sim { what } => sim_command(what),
        Command::Ipc { what: IpcCommand::Hz { seconds, json } } => {
            ms3l_ipc::shutdown::install();
            let ipc = ms3l_ipc::Ipc::new("ms3l-ipc-hz")?;
            let stats =
                ms3l::ipc_stats::measure(&ipc, std::time::Duration::from_secs_f64(seconds))?;
            if json {
                println!("{}", serde_json::json!({ "topics": stats }));
            } else {
                print!("{}", ms3l::ipc_stats::table(&stats));
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchCommand::IpcPeer } => {
            bench::run_peer_from_env().context("benchmark peer")?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench {
            what: BenchCommand::Ipc { json, samples, warmup, payloads, transport, wake, no_pin },
        } => {
            let mut config =
                BenchConfig { samples, warmup, pin: !no_pin, ..BenchConfig::default() };
            if !payloads.is_empty() {
                config.payloads = payloads;
            }
            if !transport.is_empty() {
                config.transports = transport
                    .iter()
                    .map(|t| match t {
                        TransportArg::Iceoryx2 => Transport::Iceoryx2,
                        TransportArg::Uds => Transport::Uds,
                    })
                    .collect();
            }
            if !wake.is_empty() {
                config.wakes = wake
                    .iter()
                    .map(|w| match w {
                        WakeArg::Event => Wake::Event,
                        WakeArg::Poll => Wake::Poll,
                    })
                    .collect();
            }
            let exe = std::env::current_exe().context("locate the ms3l executable")?;
            let mut peer = std::process::Command::new(exe);
            peer.args(["bench", "ipc-peer"]);
            let results = bench::run(&config, peer, |cell| {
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
                for (line, ok) in bench_ipc::targets(&results) {
                    println!("{} {line}", if ok { "PASS" } else { "MISS" });
                }
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn load_scene(name: &str) -> Result<ms3l_sim::Scene> {
    let path = ms3l_sim::scene::resolve(name)?;
    Ok(ms3l_sim::scene::load(&path)?)
}

fn sim_command(what: SimCommand) -> Result<ExitCode> {
    use ms3l_sim::{Direction, Sim, SimConfig};
    match what {
        SimCommand::Snapshot { scene, seed, out, steps, width, height, depth_mode, reverse } => {
            let scene = load_scene(&scene)?;
            let direction = if reverse { Direction::Reverse } else { Direction::Normal };
            let config =
                SimConfig { seed, width, height, depth_mode, direction, ..SimConfig::default() };
            let mut sim = Sim::new(scene, config)?;
            for _ in 0..steps {
                sim.step(sim.expert_twist());
            }
            ms3l_sim::snapshot::write_snapshot(&mut sim, &out)
                .with_context(|| format!("snapshot into {}", out.display()))?;
            println!("wrote left.png right.png depth.png map.png to {}", out.display());
        }
        SimCommand::Bench { json, scene, steps } => {
            let scene = load_scene(&scene)?;
            use ms3l_sim::DepthMode::{Model, Sgbm};
            let results = ms3l_sim::bench::run(
                &scene,
                steps,
                &[(672, 376), (128, 128)],
                &[(Model, false), (Model, true), (Sgbm, true)],
            )?;
            if json {
                println!("{}", serde_json::json!({ "results": results }));
            } else {
                println!(
                    "{:>5} {:>6} {:>6} {:>11} {:>9} {:>8}",
                    "width", "height", "depth", "eyes", "steps/s", "ms/step"
                );
                for r in &results {
                    println!(
                        "{:>5} {:>6} {:>6} {:>11} {:>9.1} {:>8.2}",
                        r.width,
                        r.height,
                        format!("{:?}", r.depth_mode).to_lowercase(),
                        if r.stereo { "left+right" } else { "left" },
                        r.steps_per_s,
                        1000.0 / r.steps_per_s
                    );
                }
                let pipeline = results.iter().find(|r| {
                    r.width == 672 && r.depth_mode == ms3l_sim::DepthMode::Model && !r.stereo
                });
                if let Some(r) = pipeline {
                    let ok = r.steps_per_s >= 100.0;
                    println!(
                        "{} 672×376 model step {:.2} ms (target ≤ 10 ms)",
                        if ok { "PASS" } else { "MISS" },
                        1000.0 / r.steps_per_s
                    );
                }
            }
        }
        SimCommand::Episode { driver, preset, scene, seed, seconds, omega_noise } => {
            let scene = load_scene(&scene)?;
            let driver = match driver {
                DriverArg::Expert => ms3l::episode::Driver::Expert,
                DriverArg::Sensor => ms3l::episode::Driver::Sensor(
                    ms3l_learn::sensor_policy::SensorPolicyParams::preset(&preset).with_context(
                        || format!("unknown sensor-policy preset {preset:?} (paper | code)"),
                    )?,
                ),
            };
            let metrics = ms3l::episode::run(scene, driver, seed, seconds, omega_noise, (128, 96))?;
            println!("{}", serde_json::to_string(&metrics)?);
        }
    }
    Ok(ExitCode::SUCCESS)
}

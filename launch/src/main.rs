//! `ms3l`: the command line of the ms3l robot stack.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use ms3l::bench_ipc::{BenchConfig, Transport, Wake};
use ms3l::{bench_ipc, doctor};
use ms3l_ipc::ImageLimits;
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
    /// Trains π_θn and then π_θr from MCAP datasets into a checkpoint folder.
    Train {
        /// Navigation datasets (folders with index.json), aggregated: D_n⁰ ∪ … ∪ D_nⁱ.
        #[arg(long, num_args = 1.., required = true)]
        data: Vec<std::path::PathBuf>,
        /// Recording-policy datasets (D_r ∪ D_n); default: the navigation data.
        #[arg(long, num_args = 1..)]
        record_data: Vec<std::path::PathBuf>,
        /// Profile: `paper`, `code`, `quick` (launch/profiles/) or a path to a .toml profile.
        #[arg(long, default_value = "code")]
        preset: String,
        /// Output folder: nav.safetensors, record.safetensors, sidecars, report.json.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Warm start from the previous iteration's checkpoint folder.
        #[arg(long)]
        init: Option<std::path::PathBuf>,
        #[arg(long)]
        epochs: Option<u32>,
        #[arg(long)]
        record_epochs: Option<u32>,
        #[arg(long)]
        batch: Option<i64>,
        /// Square input side (px).
        #[arg(long)]
        input: Option<i64>,
        /// Stop after this many epochs without a better validation loss.
        #[arg(long)]
        patience: Option<u32>,
        #[arg(long)]
        seed: Option<u64>,
        /// MS3L iteration these weights belong to (0 = human pre-training).
        #[arg(long, default_value_t = 0)]
        iteration: u32,
        /// `auto` (CUDA when visible), `cpu` or `cuda`.
        #[arg(long, default_value = "auto")]
        device: ms3l_learn::device::DeviceChoice,
        /// libtorch intra-op threads (default: all cores).
        #[arg(long)]
        threads: Option<i32>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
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
        transport: Vec<Transport>,
        /// Wake-up styles to measure (default both).
        #[arg(long, value_enum, value_delimiter = ',')]
        wake: Vec<Wake>,
        /// Do not pin the two processes to CPUs 0 and 1.
        #[arg(long)]
        no_pin: bool,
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
    /// The second process of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer,
}

#[derive(clap::Args)]
struct LearnBenchArgs {
    #[arg(long)]
    json: bool,
    /// Architectures (default both).
    #[arg(long, value_delimiter = ',', default_value = "code,paper")]
    arch: Vec<String>,
    #[arg(long, value_delimiter = ',', default_value = "1,64")]
    batch: Vec<i64>,
    /// Square input side (px).
    #[arg(long, default_value_t = 128)]
    input: i64,
    /// Threads for both sides (default: all cores).
    #[arg(long)]
    threads: Option<i32>,
    /// Rust measuring time per cell that sets the iteration count (s).
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    #[arg(long, default_value_t = 5)]
    min_iters: usize,
    #[arg(long, default_value_t = 200)]
    max_iters: usize,
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// `cpu`, `cuda` or `auto`.
    #[arg(long, default_value = "cpu")]
    device: ms3l_learn::device::DeviceChoice,
    /// PyTorch runs, each between two Rust runs.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Both sides with glibc's default malloc settings instead of ms3l's (see the README).
    #[arg(long)]
    default_allocator: bool,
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
    /// Drives an episode through the control step and prints its metrics (travelled m, time to
    /// first collision, collisions, recorded frames) as JSON; optionally records a dataset.
    Episode {
        /// Control mode: teleop (the expert drives: the human baseline and D_n/D_r data),
        /// sensor (π_s), autonomous (π_θn), self_supervised (MS3L), dagger (expert labels).
        #[arg(long, default_value = "teleop")]
        mode: String,
        /// Profile of the sensor policy and the recording rule: `paper`, `code`, `quick` or a .toml path.
        #[arg(long, default_value = "code")]
        preset: String,
        /// Checkpoint folder with nav.safetensors and record.safetensors (network modes).
        #[arg(long)]
        model: Option<std::path::PathBuf>,
        /// Record the frames the step keeps into this dataset folder.
        #[arg(long)]
        record: Option<std::path::PathBuf>,
        /// Record threshold β on p_record (self_supervised).
        #[arg(long)]
        beta: Option<f32>,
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
        /// Drive the route the other way (the D_r data).
        #[arg(long)]
        reverse: bool,
        /// Rendered camera size (the network input is resized from it).
        #[arg(long, default_value_t = 336)]
        width: u32,
        #[arg(long, default_value_t = 188)]
        height: u32,
        /// MS3L iteration, for the dataset index.
        #[arg(long, default_value_t = 0)]
        iteration: u32,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum CameraMode {
    Vga,
    Hd720,
    Hd1080,
    Hd2k,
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
        Command::Train {
            data,
            record_data,
            preset,
            out,
            init,
            epochs,
            record_epochs,
            batch,
            input,
            patience,
            seed,
            iteration,
            device,
            threads,
            json,
        } => {
            let mut config = ms3l_learn::profile::Profile::load(&preset)?.train;
            config.epochs = epochs.unwrap_or(config.epochs);
            config.record_epochs = record_epochs.unwrap_or(config.record_epochs);
            config.batch = batch.unwrap_or(config.batch);
            config.input = input.unwrap_or(config.input);
            config.seed = seed.unwrap_or(config.seed);
            if patience.is_some() {
                config.patience = patience;
            }
            tch::set_num_threads(threads.unwrap_or_else(cores));
            ms3l_learn::device::tune_allocator();
            let args = ms3l::train_cmd::TrainArgs {
                data,
                record_data,
                config,
                out,
                init,
                device,
                iteration,
            };
            let report = ms3l::train_cmd::run(&args)?;
            if json {
                // serde_json writes a NaN (a loss not measured) as null.
                println!("{}", serde_json::to_string(&report)?);
            } else {
                let nav = report.nav_kept();
                let rec = report.record_kept();
                println!(
                    "trained on {} (+{} held out) in {:.1} s on {}: nav val MSE {:.4} (epoch {}), \
                     ε rate {:.2}, record val BCE {:.4} (accuracy {}, chance {}); wrote {}",
                    report.nav_train_samples,
                    report.nav_val_samples,
                    report.seconds,
                    report.device,
                    nav.map_or(f64::NAN, |e| e.val_loss),
                    nav.map_or(0, |e| e.epoch),
                    report.epsilon_rate,
                    rec.map_or(f64::NAN, |e| e.val_loss),
                    rec.and_then(|e| e.val_accuracy).map_or("-".into(), |a| format!("{a:.2}")),
                    report.record_chance_accuracy.map_or("-".into(), |a| format!("{a:.2}")),
                    args.out.display()
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what: BenchCommand::Inference { args } } => {
            learn_bench(ms3l::bench_learn::What::Inference, args)
        }
        Command::Bench { what: BenchCommand::Training { args } } => {
            learn_bench(ms3l::bench_learn::What::Training, args)
        }
        Command::Bench { what: BenchCommand::IpcPeer } => {
            bench_ipc::run_peer_from_env().context("benchmark peer")?;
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

fn cores() -> i32 {
    std::thread::available_parallelism().map_or(1, |n| n.get() as i32)
}

fn learn_bench(what: ms3l::bench_learn::What, args: LearnBenchArgs) -> Result<ExitCode> {
    let archs = args
        .arch
        .iter()
        .map(|a| {
            ms3l_learn::nets::Arch::parse(a)
                .with_context(|| format!("unknown arch {a:?} (code, paper)"))
        })
        .collect::<Result<Vec<_>>>()?;
    let device = ms3l_learn::device::pick(args.device).map_err(anyhow::Error::msg)?;
    let root = ms3l::bench_learn::repo_root();
    let config = ms3l::bench_learn::LearnBenchConfig {
        what,
        archs,
        batches: args.batch,
        input: args.input,
        threads: args.threads.unwrap_or_else(cores),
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
    let results = ms3l::bench_learn::run(&config, |r| {
        tracing::info!(arch = ?r.arch, batch = r.batch, rust_ms = r.rust_ms, torch_ms = r.torch_ms, ratio = r.ratio, "cell done");
    })?;
    if args.json {
        println!("{}", ms3l::bench_learn::json(&results));
    } else {
        print!("{}", ms3l::bench_learn::table(&results));
    }
    Ok(ExitCode::SUCCESS)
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
            ms3l::sim_snapshot::write_snapshot(&mut sim, &out)
                .with_context(|| format!("snapshot into {}", out.display()))?;
            println!("wrote left.png right.png depth.png map.png to {}", out.display());
        }
        SimCommand::Bench { json, scene, steps } => {
            let scene = load_scene(&scene)?;
            use ms3l_sim::DepthMode::{Model, Sgbm};
            let results = ms3l::sim_bench::run(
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
        SimCommand::Episode {
            mode,
            preset,
            model,
            record,
            beta,
            scene: scene_name,
            seed,
            seconds,
            omega_noise,
            reverse,
            width,
            height,
            iteration,
        } => {
            let scene = load_scene(&scene_name)?;
            let mode = ms3l_learn::control::parse_mode(&mode).with_context(|| {
                format!(
                    "unknown mode {mode:?} (teleop, self_supervised, autonomous, sensor, dagger)"
                )
            })?;
            let mut control = ms3l_learn::profile::Profile::load(&preset)?.control;
            if let Some(beta) = beta {
                control.beta = beta;
            }
            let policy = match &model {
                None => None,
                Some(dir) => {
                    let device = ms3l_learn::device::pick(ms3l_learn::device::DeviceChoice::Auto)
                        .map_err(anyhow::Error::msg)?;
                    let (policy, _) = ms3l_learn::policy::Policy::load(dir, device)
                        .with_context(|| format!("loading the model in {}", dir.display()))?;
                    Some(policy)
                }
            };
            use ms3l_schemas::ControlMode;
            if policy.is_none()
                && matches!(
                    mode,
                    ControlMode::Autonomous | ControlMode::SelfSupervised | ControlMode::Dagger
                )
            {
                anyhow::bail!("mode {mode:?} runs the networks: give --model DIR");
            }
            let opts = ms3l::episode::EpisodeOptions {
                seed,
                seconds,
                omega_noise,
                direction: if reverse { Direction::Reverse } else { Direction::Normal },
                mode,
                camera: (width, height),
                control,
                record,
                scene_name,
                preset,
                iteration,
            };
            let result = ms3l::episode::run(scene, policy, &opts)?;
            println!("{}", serde_json::to_string(&result)?);
        }
    }
    Ok(ExitCode::SUCCESS)
}

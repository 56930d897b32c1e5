//! `ms3l sim snapshot|bench|episode`: the simulator from the command line (the process itself is
//! `ms3l-sim`).

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Subcommand;

/// The simulator: snapshots, benchmarks and episodes.
#[derive(Subcommand)]
pub enum Command {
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
        mode: ms3l_schemas::ControlMode,
        /// Profile of the sensor policy and the recording rule: `paper`, `code`, `quick`, `selective` or a .toml path.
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
        /// The noise task: N(0, σ) rad/s added to the commanded ω at 60 Hz, before the wheel clamp;
        /// `--omega-noise` alone is the paper's unit σ of the normalised command (4.25 rad/s),
        /// `--omega-noise 0.5` the authors' code.
        #[arg(long, value_name = "SIGMA_RADPS", num_args = 0..=1, default_missing_value = "4.25")]
        omega_noise: Option<f32>,
        /// Drive the route the other way (the D_r data).
        #[arg(long)]
        reverse: bool,
        /// Rendered camera size (the network input is resized from it).
        #[arg(long, default_value_t = 336)]
        width: u32,
        #[arg(long, default_value_t = 188)]
        height: u32,
        /// Depth π_s sees: `sgbm` (the camera driver's matcher on the rendered pair, as on the
        /// robot) or `model` (faster; fails differently on plain walls).
        #[arg(long, default_value = "sgbm")]
        depth_mode: ms3l_sim::DepthMode,
        /// MS3L iteration, for the dataset index.
        #[arg(long, default_value_t = 0)]
        iteration: u32,
    },
}

fn load_scene(name: &str) -> Result<ms3l_sim::Scene> {
    let path = ms3l_sim::scene::resolve(name)?;
    Ok(ms3l_sim::scene::load(&path)?)
}

/// Runs one `ms3l sim` subcommand.
pub fn run(what: Command) -> Result<ExitCode> {
    use ms3l_sim::{Direction, Sim, SimConfig};
    match what {
        Command::Snapshot { scene, seed, out, steps, width, height, depth_mode, reverse } => {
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
        Command::Bench { json, scene, steps } => {
            let scene = load_scene(&scene)?;
            use ms3l_sim::DepthMode::{Model, Sgbm};
            let results = ms3l_bench::sim::run(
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
        Command::Episode {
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
            depth_mode,
            iteration,
        } => {
            let scene = load_scene(&scene_name)?;

            let mut control = ms3l_policy::profile::Profile::load(&preset)?.control;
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
            let opts = ms3l_experiment::episode::EpisodeOptions {
                seed,
                seconds,
                omega_noise_radps: omega_noise.unwrap_or(0.0),
                direction: if reverse { Direction::Reverse } else { Direction::Normal },
                mode,
                camera: (width, height),
                depth_mode,
                control,
                record,
                scene_name,
                preset,
                iteration,
                stop_at_first_collision: false,
                random_subset: None,
                operator_labels: false,
            };
            let result = ms3l_experiment::episode::run(scene, policy, &opts)?;
            println!("{}", serde_json::to_string(&result)?);
        }
    }
    Ok(ExitCode::SUCCESS)
}

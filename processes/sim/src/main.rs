//! `ms3l-sim`: the simulator as a process. It publishes exactly the topics of the camera,
//! ultrasonic and base drivers (plus `sim/truth` and the expert's `teleop/cmd`) and consumes
//! `base/cmd`, so the rest of the pipeline cannot tell it from the robot.
//!
//! The simulated operator holds the dead-man (so its sticks count as π_h) only while it drives or
//! labels: in `teleop` and `dagger` mode (`--mode`, then `run/control`). In every other mode the
//! inference process gets no human command, so no hidden human label reaches a self-supervised run.
//! `run/control` also starts episodes (reset to a seed and direction) and stops them (the world
//! holds still and nothing is published until the next start).
//!
//! Clocks: `--realtime` produces 30 frames per wall-clock second (a WaitSet interval, no sleeps);
//! `--lockstep` produces frame N+1 only once the command for frame N has arrived, which makes a
//! run deterministic for a given scene, seed and command sequence.

use std::cell::RefCell;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{
    CallbackProgression, ImageLimits, Ipc, Publisher, Subscriber, monotonic_ns, shutdown,
};
use ms3l_schemas::limits::create2;
use ms3l_schemas::*;
use ms3l_sim::{DepthMode, Direction, Sim, SimConfig, Twist};

mod camera;

use camera::{CameraOut, CopyingCamera, ShmCameraOut};

#[derive(Parser)]
#[command(name = "ms3l-sim", version, about = "The ms3l simulator process")]
struct Args {
    /// Scene name (scenes/NAME.toml) or path.
    #[arg(long, default_value = "hallway")]
    scene: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 672)]
    width: u32,
    #[arg(long, default_value_t = 376)]
    height: u32,
    /// `sgbm` (the camera driver's StereoSGBM on the rendered pair: the depth the robot's π_s
    /// gets) or `model` (faster; fails differently on plain walls).
    #[arg(long, default_value = "sgbm")]
    depth_mode: DepthMode,
    /// 30 fps on the wall clock (the default).
    #[arg(long, conflicts_with = "lockstep")]
    realtime: bool,
    /// Frame N+1 only after the command for frame N.
    #[arg(long)]
    lockstep: bool,
    /// Drive the reverse route direction (the recording-policy data D_r).
    #[arg(long)]
    reverse: bool,
    /// The noise task: N(0, σ) rad/s added to the commanded ω at 60 Hz, before the wheel clamp;
    /// `--omega-noise` alone is the paper's unit σ of the normalised command (4.25 rad/s),
    /// `--omega-noise 0.5` the authors' code.
    #[arg(long, value_name = "SIGMA_RADPS", num_args = 0..=1, default_missing_value = "4.25")]
    omega_noise: Option<f32>,
    /// Who moves the robot: `cmd` (base/cmd, the inference process) or `expert` (the simulated
    /// tele-operator directly, for demonstrations without an inference process).
    #[arg(long, value_enum, default_value_t = Drive::Cmd)]
    drive: Drive,
    /// Stop after this many frames (0 = run until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    frames: u64,
    /// Do not publish `base/state`: a real base driver does (`ms3l bench latency` runs `ms3l-base`
    /// on the Create 2 emulator beside the simulator).
    #[arg(long)]
    no_base_state: bool,
    /// The control mode at start, for the simulated operator (`run/control` changes it): it holds
    /// the dead-man only in `teleop` and `dagger`.
    #[arg(long, default_value = "teleop")]
    mode: ControlMode,
    /// Send camera frames over Unix sockets in DIR (`camera_left.sock`, `camera_depth.sock`; one
    /// consumer each, `ms3l-inference --camera-uds DIR`) instead of shared memory: the copying
    /// baseline of `ms3l bench latency`. Every other topic stays in shared memory.
    /// Realtime only: a lockstep frame sent before its consumer connected would never be sent
    /// again (shared memory hands its history to late subscribers; a socket has none).
    #[arg(long, value_name = "DIR", conflicts_with = "lockstep")]
    camera_uds: Option<std::path::PathBuf>,
}

/// The episode state that `run/control` changes.
struct Episode {
    mode: ControlMode,
    number: u32,
    /// Frames left before the episode holds by itself (`None`: until `EpisodeStop`).
    frames_left: Option<u64>,
    paused: bool,
}

impl Episode {
    /// The operator drives (teleop) or labels (DAgger): only then is its dead-man held.
    fn operator_active(&self) -> bool {
        matches!(self.mode, ControlMode::Teleop | ControlMode::Dagger)
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Drive {
    Cmd,
    Expert,
}

struct Topics {
    /// In a `RefCell`: sending needs `&mut`, while the topics are shared by the clock's callbacks.
    camera: RefCell<Box<dyn CameraOut>>,
    ranges: Publisher<UltrasonicRanges>,
    state: Option<Publisher<BaseState>>,
    truth: Publisher<SimTruth>,
    teleop: Publisher<TeleopCmd>,
    cmd: Subscriber<BaseCmd>,
    control: Subscriber<RunControl>,
    pulse: RefCell<ms3l_runtime::heartbeat::Pulse>,
}

impl Topics {
    fn new(ipc: &Ipc, args: &Args) -> Result<Self> {
        let (width, height) = (args.width, args.height);
        let limits = ImageLimits { width, height };
        let camera: Box<dyn CameraOut> = match &args.camera_uds {
            Some(dir) => Box::new(CopyingCamera::new(dir, width, height)?),
            None => Box::new(ShmCameraOut::new(ipc, limits)?),
        };
        let base_state = !args.no_base_state;
        Ok(Self {
            camera: RefCell::new(camera),
            ranges: ipc.publisher()?,
            state: if base_state { Some(ipc.publisher()?) } else { None },
            truth: ipc.publisher()?,
            teleop: ipc.publisher()?,
            cmd: ipc.subscriber(Delivery::LatestWins)?,
            control: ipc.subscriber(Delivery::Buffered(16))?,
            pulse: RefCell::new(ms3l_runtime::heartbeat::Pulse::start(ipc)?),
        })
    }

    /// The main loop's heartbeat (every wait below is at most 100 ms).
    fn beat(&self) -> Result<()> {
        Ok(self.pulse.borrow_mut().beat()?)
    }

    /// Hands the last samples (the topics' history) to subscribers that joined since they were
    /// sent: in lockstep the next frame waits for a command on this one, so a late inference
    /// process must get it.
    fn update_connections(&self) -> Result<()> {
        self.camera.borrow().update_connections()?;
        self.ranges.update_connections()?;
        if let Some(state) = &self.state {
            state.update_connections()?;
        }
        self.truth.update_connections()?;
        self.teleop.update_connections()?;
        Ok(())
    }

    /// Renders the current state straight into loaned shared memory and publishes every sensor.
    fn publish(&self, sim: &mut Sim, episode: &Episode) -> Result<Header> {
        let mut born = sim.header();
        born.stamp_ns = monotonic_ns();
        // The gamepad and the sonar go out before the frame that wakes inference, so the frame is
        // decided with this step's readings (on the first frame of an episode the previous
        // world's readings are stale and there would be none).
        let mut operator = sim.expert_command();
        operator.deadman = u8::from(episode.operator_active());
        self.teleop.publish(born, &operator)?;
        if let Some(r) = sim.take_sonar() {
            self.ranges.publish(born, &r)?;
        }
        let (frame, render_ns) = self.camera.borrow_mut().publish(sim, born)?;
        let render_us = (render_ns / 1000) as u32;
        let mut derived = born;
        derived.derive_from_frame(&frame);
        if let Some(state) = &self.state {
            state.publish(derived, &sim.base_state())?;
        }
        self.truth
            .publish(derived, &SimTruth { episode: episode.number, render_us, ..sim.truth() })?;
        Ok(frame)
    }
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let path = ms3l_sim::scene::resolve(&args.scene)?;
    let scene = ms3l_sim::scene::load(&path)?;
    let mut config = SimConfig {
        seed: args.seed,
        width: args.width,
        height: args.height,
        depth_mode: args.depth_mode,
        direction: if args.reverse { Direction::Reverse } else { Direction::Normal },
        ..SimConfig::default()
    };
    let noise = args.omega_noise.unwrap_or(0.0);
    anyhow::ensure!(noise.is_finite() && noise >= 0.0, "--omega-noise {noise}: σ must be ≥ 0");
    config.base.omega_noise_radps = noise;
    let mut sim = Sim::new(scene.clone(), config.clone())?;
    let mut episode = Episode { mode: args.mode, number: 0, frames_left: None, paused: false };
    let world = World { scene, config };
    let ipc = Ipc::new("sim").context("join the iceoryx2 domain")?;
    let topics = Topics::new(&ipc, &args)?;
    tracing::info!(
        scene = %path.display(),
        seed = args.seed,
        prefix = ipc.config().prefix(),
        mode = if args.lockstep { "lockstep" } else { "realtime" },
        "simulator up"
    );
    if args.lockstep {
        lockstep(&mut sim, &mut episode, &world, &topics, &args)?;
    } else {
        realtime(&mut sim, &mut episode, &world, &topics, &ipc, &args)?;
    }
    let metrics = sim.metrics();
    tracing::info!(?metrics, "simulator done");
    println!("{}", serde_json::to_string(&metrics)?);
    Ok(())
}

/// What an episode starts from.
struct World {
    scene: ms3l_sim::Scene,
    config: SimConfig,
}

/// Applies the `run/control` commands that arrived. Returns whether the world was reset.
fn handle_control(
    sim: &mut Sim,
    episode: &mut Episode,
    world: &World,
    topics: &Topics,
) -> Result<bool> {
    let mut reset = false;
    while let Some((_, c)) = topics.control.receive()? {
        reset |= apply_control(sim, episode, world, &c)?;
    }
    Ok(reset)
}

/// One `run/control` command; returns whether it reset the world.
fn apply_control(
    sim: &mut Sim,
    episode: &mut Episode,
    world: &World,
    c: &RunControl,
) -> Result<bool> {
    let (Ok(command), Ok(mode)) = (c.command(), c.mode()) else {
        tracing::warn!(?c, "run/control: ignored");
        return Ok(false);
    };
    match command {
        RunCommand::SetMode => episode.mode = mode,
        RunCommand::EpisodeStart => {
            let config = SimConfig {
                seed: c.seed,
                direction: if c.reverse != 0 { Direction::Reverse } else { Direction::Normal },
                ..world.config.clone()
            };
            *sim = Sim::new(world.scene.clone(), config)?;
            *episode = Episode {
                mode,
                number: c.episode,
                frames_left: (c.frames > 0).then_some(c.frames),
                paused: false,
            };
            tracing::info!(
                episode = c.episode,
                seed = c.seed,
                %mode,
                reverse = c.reverse != 0,
                "episode"
            );
            return Ok(true);
        }
        RunCommand::EpisodeStop => episode.paused = true,
        RunCommand::DatasetClosed => {}
    }
    Ok(false)
}

/// Publishes a frame unless the episode holds; counts the episode's frames down.
fn publish_frame(sim: &mut Sim, episode: &mut Episode, topics: &Topics) -> Result<Option<Header>> {
    if episode.paused {
        return Ok(None);
    }
    let frame = topics.publish(sim, episode)?;
    if let Some(left) = episode.frames_left.as_mut() {
        *left -= 1;
        if *left == 0 {
            episode.paused = true;
            tracing::info!(episode = episode.number, metrics = ?sim.metrics(), "episode done");
        }
    }
    Ok(Some(frame))
}

fn lockstep(
    sim: &mut Sim,
    episode: &mut Episode,
    world: &World,
    topics: &Topics,
    args: &Args,
) -> Result<()> {
    let mut waited = Instant::now();
    loop {
        topics.beat()?;
        handle_control(sim, episode, world, topics)?;
        let Some(frame) = publish_frame(sim, episode, topics)? else {
            // Held between episodes: wake on the next control message (or shutdown).
            if shutdown::requested() {
                return Ok(());
            }
            if let Some((_, c)) = topics.control.wait(Duration::from_millis(100))? {
                apply_control(sim, episode, world, &c)?;
            }
            continue;
        };
        if args.frames > 0 && frame.seq + 1 >= args.frames {
            return Ok(());
        }
        let command = if args.drive == Drive::Expert {
            Some(sim.expert_twist())
        } else {
            loop {
                topics.beat()?;
                if shutdown::requested() {
                    return Ok(());
                }
                // A new episode (or a stop) while waiting abandons this frame's step.
                if handle_control(sim, episode, world, topics)? || episode.paused {
                    break None;
                }
                match topics.cmd.wait(Duration::from_millis(100))? {
                    // Only a command decided on this frame (or later) releases the next one.
                    Some((h, cmd)) if h.source_frame().is_some_and(|(seq, _)| seq >= frame.seq) => {
                        waited = Instant::now();
                        break Some(Twist::from(cmd));
                    }
                    Some(_) => continue,
                    None => {
                        topics.update_connections()?;
                        if waited.elapsed() > Duration::from_secs(5) {
                            tracing::info!(
                                frame = frame.seq,
                                "lockstep: waiting for base/cmd of this frame"
                            );
                            waited = Instant::now();
                        }
                    }
                }
            }
        };
        if let Some(command) = command {
            sim.step(command);
        }
        if shutdown::requested() {
            return Ok(());
        }
    }
}

fn realtime(
    sim: &mut Sim,
    episode: &mut Episode,
    world: &World,
    topics: &Topics,
    ipc: &Ipc,
    args: &Args,
) -> Result<()> {
    let waitset = ipc.waitset()?;
    let tick = waitset
        .attach_interval(Duration::from_nanos(ms3l_sim::world::FRAME_NS))
        .map_err(|e| anyhow::anyhow!("attach the frame clock: {e:?}"))?;
    let mut last_cmd: Option<(Twist, Instant)> = None;
    let mut failure = None;
    publish_frame(sim, episode, topics)?;
    while !shutdown::requested() && failure.is_none() {
        topics.beat()?;
        let result = waitset.wait_and_process_once_with_timeout(
            |id| {
                if !id.has_event_from(&tick) {
                    return CallbackProgression::Continue;
                }
                let step = (|| -> Result<bool> {
                    if handle_control(sim, episode, world, topics)? {
                        let frame = publish_frame(sim, episode, topics)?;
                        return Ok(
                            args.frames > 0 && frame.is_some_and(|f| f.seq + 1 >= args.frames)
                        );
                    }
                    if episode.paused {
                        return Ok(false);
                    }
                    let command = if args.drive == Drive::Expert {
                        sim.expert_twist()
                    } else {
                        if let Some((_, cmd)) = topics.cmd.receive()? {
                            last_cmd = Some((Twist::from(cmd), Instant::now()));
                        }
                        // The base driver's dead-man: no command for 250 ms means stop.
                        match last_cmd {
                            Some((c, at))
                                if at.elapsed()
                                    < Duration::from_nanos(create2::COMMAND_TIMEOUT_NS) =>
                            {
                                c
                            }
                            _ => Twist::ZERO,
                        }
                    };
                    sim.step(command);
                    let frame = publish_frame(sim, episode, topics)?;
                    Ok(args.frames > 0 && frame.is_some_and(|f| f.seq + 1 >= args.frames))
                })();
                match step {
                    Ok(false) => CallbackProgression::Continue,
                    Ok(true) => {
                        shutdown::request();
                        CallbackProgression::Stop
                    }
                    Err(e) => {
                        failure = Some(e);
                        CallbackProgression::Stop
                    }
                }
            },
            Duration::from_millis(200),
        );
        if let Err(e) = result {
            bail!("frame clock: {e:?}");
        }
    }
    match failure {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

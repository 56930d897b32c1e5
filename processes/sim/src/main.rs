//! `ms3l-sim`: the simulator as a process. It publishes exactly the topics of the camera,
//! ultrasonic and base drivers (plus `sim/truth` and the expert's `teleop/cmd`) and consumes
//! `base/cmd`, so the rest of the pipeline cannot tell it from the robot.
//!
//! Clocks: `--realtime` produces 30 frames per wall-clock second (a WaitSet interval, no sleeps);
//! `--lockstep` produces frame N+1 only once the command for frame N has arrived, which makes a
//! run deterministic for a given scene, seed and command sequence.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{
    CallbackProgression, ImageLimits, ImagePublisher, Ipc, Publisher, Subscriber, monotonic_ns,
    shutdown,
};
use ms3l_schemas::limits::create2;
use ms3l_schemas::*;
use ms3l_sim::{DepthMode, Direction, Sim, SimConfig, Twist};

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
    /// `model` or `sgbm`.
    #[arg(long, default_value = "model")]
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
    /// The paper's third task: N(0,1)·0.5 rad/s added to the commanded ω at 60 Hz.
    #[arg(long)]
    omega_noise: bool,
    /// Who moves the robot: `cmd` (base/cmd, the inference process) or `expert` (the simulated
    /// tele-operator directly, for demonstrations without an inference process).
    #[arg(long, value_enum, default_value_t = Drive::Cmd)]
    drive: Drive,
    /// Stop after this many frames (0 = run until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    frames: u64,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Drive {
    Cmd,
    Expert,
}

struct Topics {
    left: ImagePublisher,
    depth: ImagePublisher,
    ranges: Publisher<UltrasonicRanges>,
    state: Publisher<BaseState>,
    truth: Publisher<SimTruth>,
    teleop: Publisher<TeleopCmd>,
    cmd: Subscriber<BaseCmd>,
}

impl Topics {
    fn new(ipc: &Ipc, width: u32, height: u32) -> Result<Self> {
        let limits = ImageLimits { width, height };
        Ok(Self {
            left: ipc.image_publisher(
                topics::CAMERA_LEFT,
                limits.max_payload_bytes(&topics::CAMERA_LEFT),
            )?,
            depth: ipc.image_publisher(
                topics::CAMERA_DEPTH,
                limits.max_payload_bytes(&topics::CAMERA_DEPTH),
            )?,
            ranges: ipc.publisher()?,
            state: ipc.publisher()?,
            truth: ipc.publisher()?,
            teleop: ipc.publisher()?,
            cmd: ipc.subscriber(Delivery::LatestWins)?,
        })
    }

    /// Renders the current state straight into loaned shared memory and publishes every sensor.
    fn publish(&self, sim: &mut Sim) -> Result<Header> {
        let cam = *sim.camera();
        let mut born = sim.header();
        born.stamp_ns = monotonic_ns();
        let mut left = self.left.loan(born, cam.width, cam.height, ImageEncoding::Rgb8)?;
        let mut depth = self.depth.loan(born, cam.width, cam.height, ImageEncoding::Depth32F)?;
        sim.render(left.pixels_mut(), depth.depth_mut())?;
        let frame = left.send()?.header;
        depth.header_mut().header.derive_from_frame(&frame);
        depth.send()?;
        let mut derived = born;
        derived.derive_from_frame(&frame);
        self.state.publish(derived, &sim.base_state())?;
        self.truth.publish(derived, &sim.truth())?;
        self.teleop.publish(born, &sim.expert_command())?;
        if let Some(r) = sim.take_sonar() {
            self.ranges.publish(born, &r)?;
        }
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
    if args.omega_noise {
        config.base.omega_noise_radps = 0.5;
    }
    let mut sim = Sim::new(scene, config)?;
    let ipc = Ipc::new("sim").context("join the iceoryx2 domain")?;
    let topics = Topics::new(&ipc, args.width, args.height)?;
    tracing::info!(
        scene = %path.display(),
        seed = args.seed,
        prefix = ipc.config().prefix(),
        mode = if args.lockstep { "lockstep" } else { "realtime" },
        "simulator up"
    );
    if args.lockstep {
        lockstep(&mut sim, &topics, &args)?;
    } else {
        realtime(&mut sim, &topics, &ipc, &args)?;
    }
    let metrics = sim.metrics();
    tracing::info!(?metrics, "simulator done");
    println!("{}", serde_json::to_string(&metrics)?);
    Ok(())
}

fn lockstep(sim: &mut Sim, topics: &Topics, args: &Args) -> Result<()> {
    let mut waited = Instant::now();
    loop {
        let frame = topics.publish(sim)?;
        if args.frames > 0 && frame.seq + 1 >= args.frames {
            return Ok(());
        }
        let command = if args.drive == Drive::Expert {
            sim.expert_twist()
        } else {
            loop {
                if shutdown::requested() {
                    return Ok(());
                }
                match topics.cmd.wait(Duration::from_millis(100))? {
                    // Only a command decided on this frame (or later) releases the next one.
                    Some((h, cmd)) if h.source_frame().is_some_and(|(seq, _)| seq >= frame.seq) => {
                        waited = Instant::now();
                        break Twist::from(cmd);
                    }
                    Some(_) => continue,
                    None => {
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
        sim.step(command);
        if shutdown::requested() {
            return Ok(());
        }
    }
}

fn realtime(sim: &mut Sim, topics: &Topics, ipc: &Ipc, args: &Args) -> Result<()> {
    let waitset = ipc.waitset()?;
    let tick = waitset
        .attach_interval(Duration::from_nanos(ms3l_sim::world::FRAME_NS))
        .map_err(|e| anyhow::anyhow!("attach the frame clock: {e:?}"))?;
    let mut last_cmd: Option<(Twist, Instant)> = None;
    let mut failure = None;
    topics.publish(sim)?;
    while !shutdown::requested() && failure.is_none() {
        let result = waitset.wait_and_process_once_with_timeout(
            |id| {
                if !id.has_event_from(&tick) {
                    return CallbackProgression::Continue;
                }
                let step = (|| -> Result<bool> {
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
                    let frame = topics.publish(sim)?;
                    Ok(args.frames > 0 && frame.seq + 1 >= args.frames)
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

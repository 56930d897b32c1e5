//! `ms3l-inference`: woken by each `camera/left` frame, joins the depth map of that frame (bounded
//! wait) and the newest fresh sonar, base state and tele-op command, runs the control step in the
//! current mode and publishes `base/cmd` and `policy/decision`. Reads `run/control` (mode, episode
//! boundaries) and the gamepad's buttons; hot-reloads weights announced on `policy/model` between
//! two frames. Never waits on a consumer: every publish is a non-blocking loan-and-send.

use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_inference::{FramePacer, ModelLoader, Overrides, apply_overrides};
use ms3l_ipc::topics::{self, Delivery, ImageLimits, TopicSpec};
use ms3l_ipc::uds::{self, UdsConnection, UdsFrame, UdsImage, UdsReceiver};
use ms3l_ipc::{Ipc, monotonic_ns, shutdown};
use ms3l_learn::control::{Controller, Observation};
use ms3l_learn::device::{DeviceChoice, pick};
use ms3l_learn::policy::Policy;
use ms3l_learn::profile::Profile;
use ms3l_learn::sensor_policy::CameraMount;
use ms3l_runtime::inputs::{FrameInputs, Inputs, MaxAges, next_mode};
use ms3l_runtime::join::{FrameJoin, Missing, UdsFrameJoin};
use ms3l_runtime::logging::error_chain;
use ms3l_runtime::priority::{self, PriorityClass};
use ms3l_schemas::*;

#[derive(Parser)]
#[command(name = "ms3l-inference", version, about = "The ms3l real-time control loop")]
struct Args {
    /// Profile (`paper`, `code`, `quick`, `selective` or a TOML path): sensor policy preset, β, γ, τ, recovery.
    #[arg(long, default_value = "code")]
    preset: String,
    /// Mode at start: teleop, self_supervised, autonomous, sensor, dagger (`run/control` and the
    /// gamepad's mode button change it).
    #[arg(long, default_value = "teleop")]
    mode: ControlMode,
    /// Checkpoint folder to start with (else the network modes run π_s until one is announced).
    #[arg(long)]
    model: Option<std::path::PathBuf>,
    /// Recording threshold β of the self-supervised mode (default: the profile's).
    #[arg(long)]
    beta: Option<f32>,
    /// libtorch intra-op threads.
    #[arg(long, default_value_t = 1)]
    threads: i32,
    /// cpu or auto (CUDA when present).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// Longest wait for the depth map of a frame (ms); without it π_s falls back to the sonars.
    #[arg(long, default_value_t = 20)]
    depth_wait_ms: u64,
    /// Height of the camera's optical centre above the floor (m): π_s counts the floor it sees as
    /// open space (profiles with `remove_floor = false` ignore it).
    #[arg(long, default_value_t = CameraMount::CREATE2_ZED.height_m)]
    camera_height_m: f32,
    /// Downward pitch of the camera (degrees).
    #[arg(long, default_value_t = 0.0)]
    camera_tilt_deg: f32,
    /// Take camera frames over Unix sockets in DIR (`camera_left.sock`, `camera_depth.sock`, the
    /// simulator's `--camera-uds`) instead of shared memory: the copying baseline of
    /// `ms3l bench latency`. Every frame arrives, in order, copied through the kernel.
    #[arg(long, value_name = "DIR")]
    camera_uds: Option<std::path::PathBuf>,
    /// Busy-poll for each camera frame from this long before it is due until as long after
    /// (µs; the period is learnt from the frames' stamps), instead of sleeping on its event: a
    /// thread woken from a frame period of sleep starts ~0.1 ms late on CPUs that halt when idle.
    /// Costs 2 × this of CPU per frame. 0 sleeps.
    #[arg(long, default_value_t = 0)]
    spin_us: u64,
}

/// Where camera frames come from.
enum Camera {
    /// Shared memory: frames read in place.
    Shm { left: ms3l_ipc::ImageSubscriber, depth: FrameJoin<ms3l_ipc::ImageSubscriber> },
    /// The copying baseline: frames copied out of Unix sockets.
    Uds { left: UdsReceiver, depth: UdsFrameJoin },
}

impl Camera {
    fn shm(ipc: &Ipc) -> Result<Self> {
        Ok(Self::Shm {
            left: ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::LatestWins)?,
            depth: FrameJoin::new(
                ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4))?,
                topics::CAMERA_DEPTH.max_borrowed,
            ),
        })
    }

    /// Connects to the producer's sockets in `dir`, waiting for them to appear. `None` when
    /// shutdown was asked for first.
    fn uds(dir: &std::path::Path) -> Result<Option<Self>> {
        let limits = ImageLimits::default();
        let connect = |topic: &TopicSpec| -> Result<Option<UdsReceiver>> {
            let path = uds::socket_path(dir, topic.name)?;
            // The image header travels in front of the pixels.
            let max = size_of::<ImageHeader>() + limits.max_payload_bytes(topic);
            let start = std::time::Instant::now();
            loop {
                match UdsConnection::connect(&path, max) {
                    Ok(c) => return Ok(Some(c.receiver)),
                    Err(e) if start.elapsed() > Duration::from_secs(30) => {
                        return Err(e).context("the frame producer's socket");
                    }
                    Err(_) if shutdown::requested() => return Ok(None),
                    Err(_) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        };
        let Some(left) = connect(&topics::CAMERA_LEFT)? else { return Ok(None) };
        let Some(depth) = connect(&topics::CAMERA_DEPTH)? else { return Ok(None) };
        tracing::info!(dir = %dir.display(), "camera frames over Unix sockets (copying)");
        Ok(Some(Self::Uds { left, depth: UdsFrameJoin::new(depth, topics::CAMERA_DEPTH.name) }))
    }

    /// Frames the shared-memory subscriber skipped for a newer one (the sockets skip none).
    fn dropped(&self) -> u64 {
        match self {
            Camera::Shm { left, .. } => left.dropped(),
            Camera::Uds { .. } => 0,
        }
    }
}

struct Topics {
    teleop: ms3l_ipc::Subscriber<TeleopCmd>,
    sonar: ms3l_ipc::Subscriber<UltrasonicRanges>,
    base: ms3l_ipc::Subscriber<BaseState>,
    control: ms3l_ipc::Subscriber<RunControl>,
    model: ms3l_ipc::Subscriber<ModelAnnounce>,
    cmd: ms3l_ipc::Publisher<BaseCmd>,
    decision: ms3l_ipc::Publisher<PolicyDecision>,
}

impl Topics {
    fn new(ipc: &Ipc) -> Result<Self> {
        Ok(Self {
            // Every tele-op sample, so no button press between two frames is missed.
            teleop: ipc.subscriber(Delivery::Buffered(4))?,
            sonar: ipc.subscriber(Delivery::LatestWins)?,
            base: ipc.subscriber(Delivery::LatestWins)?,
            control: ipc.subscriber(Delivery::Buffered(16))?,
            model: ipc.subscriber(Delivery::Buffered(4))?,
            cmd: ipc.publisher()?,
            decision: ipc.publisher()?,
        })
    }
}

/// The loop's state besides the controller.
struct Loop {
    controller: Controller,
    inputs: Inputs,
    loader: ModelLoader,
    model_version: u64,
    recording_off: bool,
    no_depth: Vec<f32>,
    depth_missing: u64,
    depth_wait: Duration,
}

fn main() -> Result<()> {
    // libtorch's OpenMP workers must sleep when idle instead of spinning: on two cores a spinning
    // pool would starve the other processes of the set. Set before libtorch starts its pool.
    if std::env::var_os("OMP_WAIT_POLICY").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("OMP_WAIT_POLICY", "PASSIVE") };
    }
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    tch::set_num_threads(args.threads.max(1));
    let mut profile = Profile::load(&args.preset).context("loading the profile")?;
    if let Some(beta) = args.beta {
        anyhow::ensure!((0.0..=1.0).contains(&beta), "--beta {beta} is not in [0, 1]");
        profile.control.beta = beta;
    }
    anyhow::ensure!(
        args.camera_height_m > 0.05 && args.camera_tilt_deg.abs() < 60.0,
        "--camera-height-m {} / --camera-tilt-deg {}: not a camera on a robot",
        args.camera_height_m,
        args.camera_tilt_deg
    );
    if profile.control.camera_mount.is_some() {
        profile.control.camera_mount = Some(CameraMount {
            height_m: args.camera_height_m,
            tilt_rad: args.camera_tilt_deg.to_radians(),
        });
    }
    let device = pick(args.device).map_err(anyhow::Error::msg).context("choosing the device")?;
    let policy = match &args.model {
        None => None,
        Some(dir) => Some(
            Policy::load(dir, device)
                .with_context(|| format!("loading the networks from {}", dir.display()))?
                .0,
        ),
    };
    let ipc = Ipc::new("inference").context("join the iceoryx2 domain")?;
    let topics = Topics::new(&ipc)?;
    let mut state = Loop {
        controller: Controller::new(profile.control, args.mode, policy),
        inputs: Inputs::new(MaxAges::default()),
        loader: ModelLoader::spawn(device).context("starting the model loader")?,
        model_version: 0,
        recording_off: false,
        no_depth: Vec::new(),
        depth_missing: 0,
        depth_wait: Duration::from_millis(args.depth_wait_ms),
    };
    warm_up(&mut state.controller)?;
    // Only now, with libtorch's thread pool and the loader thread started at normal priority, may
    // the control thread take SCHED_FIFO (threads inherit their creator's class).
    if std::env::var("MS3L_PRIORITY_CLASS").as_deref() == Ok("realtime") {
        priority::apply_to_current_thread(PriorityClass::Realtime, priority::CONTROL_FIFO_PRIORITY)
            .log("control thread");
        lock_memory();
    }
    tracing::info!(
        prefix = ipc.config().prefix(),
        mode = %state.controller.mode(),
        preset = %args.preset,
        networks = state.controller.policy().is_some(),
        "inference up"
    );
    let camera = match &args.camera_uds {
        None => Some(Camera::shm(&ipc)?),
        Some(dir) => Camera::uds(dir)?,
    };
    let Some(mut camera) = camera else { return Ok(()) };
    let mut pacer = FramePacer::new(Duration::from_micros(args.spin_us));
    let mut frames = 0u64;
    while !shutdown::requested() {
        let stepped = match &mut camera {
            Camera::Shm { left, depth } => {
                let Some(frame) = next_shm(left, &pacer)? else {
                    drain_side_topics(&topics, &mut state)?;
                    continue;
                };
                let taken_ns = monotonic_ns();
                drain_side_topics(&topics, &mut state)?;
                swap_in_loaded_model(&mut state);
                let image = *frame.header();
                image.validate(frame.pixels().len()).context("camera/left header")?;
                pacer.observe(image.header.stamp_ns);
                let join_start = monotonic_ns();
                let map = depth.take(image.header.seq, state.depth_wait)?;
                let map = found(&mut state, image.header.seq, map);
                let depth = map.as_ref().and_then(|d| d.depth().map(|v| (v, size(d.header()))));
                let times = Times { taken_ns, join_ns: monotonic_ns() - join_start };
                step(&topics, &mut state, &image, frame.pixels(), depth, times)?
            }
            Camera::Uds { left, depth } => {
                let Some(frame) = next_uds(left, &pacer)? else {
                    drain_side_topics(&topics, &mut state)?;
                    continue;
                };
                let taken_ns = monotonic_ns();
                let frame = UdsImage::parse(frame, topics::CAMERA_LEFT.name)?;
                drain_side_topics(&topics, &mut state)?;
                swap_in_loaded_model(&mut state);
                let image = *frame.header();
                pacer.observe(image.header.stamp_ns);
                let join_start = monotonic_ns();
                let map = depth.take(image.header.seq, state.depth_wait)?;
                let map = found(&mut state, image.header.seq, map);
                let depth = map.as_ref().and_then(|d| d.depth().map(|v| (v, size(d.header()))));
                let times = Times { taken_ns, join_ns: monotonic_ns() - join_start };
                step(&topics, &mut state, &image, frame.pixels(), depth, times)?
            }
        };
        frames += u64::from(stepped);
    }
    tracing::info!(
        frames,
        dropped_frames = camera.dropped(),
        depth_missing = state.depth_missing,
        "inference done"
    );
    Ok(())
}

/// How long to sleep on the frame's event when no busy-poll window is open.
const FRAME_WAIT: Duration = Duration::from_millis(100);

/// The next shared-memory frame: sleeps until the pacer's window opens, spins through it, and
/// sleeps on the event when there is no window (or the frame is later than it).
fn next_shm(
    left: &ms3l_ipc::ImageSubscriber,
    pacer: &FramePacer,
) -> Result<Option<ms3l_ipc::ImageSample>> {
    if let Some((start, end)) = pacer.window() {
        let now = monotonic_ns();
        if now < start
            && let Some(frame) = left.wait(Duration::from_nanos(start - now))?
        {
            return Ok(Some(frame));
        }
        while monotonic_ns() < end {
            if let Some(frame) = left.receive()? {
                // Its wake-up is still pending: clear it so the next sleep does not end at once.
                left.drain_events()?;
                return Ok(Some(frame));
            }
            std::hint::spin_loop();
        }
    }
    Ok(left.wait(FRAME_WAIT)?)
}

/// The same over the copying transport.
fn next_uds<'a>(left: &'a mut UdsReceiver, pacer: &FramePacer) -> Result<Option<UdsFrame<'a>>> {
    if let Some((start, end)) = pacer.window() {
        let now = monotonic_ns();
        let mut got = now < start && left.wait(Duration::from_nanos(start - now))?.is_some();
        while !got && monotonic_ns() < end {
            got = left.receive()?.is_some();
            std::hint::spin_loop();
        }
        if got {
            return Ok(left.last());
        }
    }
    Ok(left.wait(FRAME_WAIT)?)
}

fn size(image: &ImageHeader) -> (usize, usize) {
    (image.width as usize, image.height as usize)
}

/// The depth join's answer; a missing map is counted and logged (at powers of two).
fn found<T>(state: &mut Loop, frame: u64, joined: Result<T, Missing>) -> Option<T> {
    match joined {
        Ok(d) => Some(d),
        Err(missing) => {
            state.depth_missing += 1;
            if state.depth_missing.is_power_of_two() {
                let why = match missing {
                    Missing::Timeout => "not in time".to_string(),
                    Missing::Skipped { later } => format!("lost (frame {later} came first)"),
                };
                tracing::warn!(frame, total = state.depth_missing, "depth {why}");
            }
            None
        }
    }
}

/// When inference took the frame, and how long its depth join took (ns).
#[derive(Clone, Copy)]
struct Times {
    taken_ns: u64,
    join_ns: u64,
}

/// One step on a dummy frame: builds the resize tables and libtorch's pool before the loop, so the
/// first real frame costs what every other one does.
fn warm_up(controller: &mut Controller) -> Result<()> {
    let (w, h) = (64, 48);
    let rgb = vec![0u8; w * h * 3];
    let depth = vec![f32::NAN; w * h];
    let obs = Observation {
        rgb: &rgb,
        rgb_size: (w, h),
        rgb_stride: w * 3,
        depth: &depth,
        depth_size: (w, h),
        sonar: (None, None),
        human: None,
        takeover: false,
        base: BaseState::default(),
    };
    let mode = controller.mode();
    controller.set_mode(ControlMode::Autonomous);
    controller.step(&obs).context("warm-up step")?;
    controller.set_mode(mode);
    Ok(())
}

/// mlockall(MCL_CURRENT) once the buffers exist: a page fault on the control path costs more than
/// the step. Not MCL_FUTURE: under a small RLIMIT_MEMLOCK it would make libtorch's later
/// allocations fail instead of only this call.
fn lock_memory() {
    // SAFETY: mlockall only changes this process's paging.
    if unsafe { libc::mlockall(libc::MCL_CURRENT) } != 0 {
        tracing::warn!(
            error = %std::io::Error::last_os_error(),
            "memory not locked (raise RLIMIT_MEMLOCK to lock it): page faults may delay frames"
        );
    }
}

fn drain_side_topics(topics: &Topics, state: &mut Loop) -> Result<()> {
    while let Some((h, t)) = topics.teleop.receive()? {
        state.inputs.teleop(&h, t);
    }
    if let Some((h, s)) = topics.sonar.receive()? {
        state.inputs.sonar(&h, s);
    }
    if let Some((h, b)) = topics.base.receive()? {
        state.inputs.base(&h, b);
    }
    while let Some((_, announce)) = topics.model.receive()? {
        if announce.version > state.model_version {
            state.loader.request(announce);
        }
    }
    while let Some((_, c)) = topics.control.receive()? {
        let mode = match c.command() {
            Ok(RunCommand::SetMode | RunCommand::EpisodeStart) => c.mode(),
            Ok(_) => continue,
            Err(e) => Err(e),
        };
        if c.command().ok() == Some(RunCommand::EpisodeStart) && state.loader.pending() > 0 {
            // Between episodes nothing is real-time: let the announced networks finish loading,
            // so the episode's first frame already runs them.
            if let Some(loaded) = state.loader.wait_timeout(Duration::from_secs(10)) {
                swap_in(state, loaded);
            }
        }
        match mode {
            Ok(mode) => {
                if mode != state.controller.mode() {
                    tracing::info!(%mode, episode = c.episode, "mode");
                }
                state.controller.set_mode(mode);
                state.recording_off = false;
            }
            Err(e) => tracing::warn!(%e, "run/control: ignored"),
        }
    }
    let presses = state.inputs.take_presses();
    for _ in 0..presses.mode_next {
        let mode = next_mode(state.controller.mode());
        tracing::info!(%mode, "mode (gamepad)");
        state.controller.set_mode(mode);
    }
    if presses.record % 2 == 1 {
        state.recording_off = !state.recording_off;
        tracing::info!(recording = !state.recording_off, "record button");
    }
    Ok(())
}

fn swap_in_loaded_model(state: &mut Loop) {
    while let Some(loaded) = state.loader.poll() {
        swap_in(state, loaded);
    }
}

fn swap_in(state: &mut Loop, loaded: Result<ms3l_inference::LoadedModel, String>) {
    match loaded {
        Ok(m) if m.version > state.model_version => {
            tracing::info!(
                version = m.version,
                iteration = m.iteration,
                dir = %m.dir.display(),
                "networks swapped in"
            );
            state.model_version = m.version;
            state.controller.set_policy(m.policy);
        }
        Ok(m) => tracing::debug!(version = m.version, "older model ignored"),
        // The networks in use stay: a bad checkpoint must not take the robot's control away.
        Err(e) => {
            tracing::error!(error = %e, "announced model not loaded; keeping the current one")
        }
    }
}

/// One frame with its depth map (`None`: not joined); the latency harness reads the stages off
/// the decision: wake-up, depth join, control step. Returns whether a command went out.
fn step(
    topics: &Topics,
    state: &mut Loop,
    image: &ImageHeader,
    pixels: &[u8],
    depth: Option<(&[f32], (usize, usize))>,
    times: Times,
) -> Result<bool> {
    let (w, h) = size(image);
    let (depth_values, depth_size) = match depth {
        Some(d) => d,
        None => {
            // No depth: an all-invalid map, so π_s distrusts the camera and uses the sonars.
            state.no_depth.resize(w * h, f32::NAN);
            (&state.no_depth[..w * h], (w, h))
        }
    };
    let inputs: FrameInputs = state.inputs.for_frame(&image.header);
    let obs = Observation {
        rgb: pixels,
        rgb_size: (w, h),
        rgb_stride: image.stride_bytes as usize,
        depth: depth_values,
        depth_size,
        sonar: inputs.sonar,
        human: inputs.human,
        takeover: inputs.takeover,
        base: inputs.base,
    };
    let out = match state.controller.step(&obs) {
        Ok(out) => out,
        Err(e) => {
            // A bad frame from another process is skipped, not fatal; the base driver's own
            // timeout stops the robot if bad frames persist.
            tracing::warn!(frame = image.header.seq, error = %error_chain(&e), "frame skipped");
            return Ok(false);
        }
    };
    let (mut cmd, mut decision) = (out.command, out.decision);
    let overrides = Overrides { estop: inputs.estop, recording_off: state.recording_off };
    apply_overrides(&mut cmd, &mut decision, overrides);
    decision.model_version = state.model_version as u32;
    decision.wake_us = times.taken_ns.saturating_sub(image.header.stamp_ns) as f32 / 1e3;
    decision.join_us = times.join_ns as f32 / 1e3;
    let mut header = Header { stamp_ns: monotonic_ns(), ..Default::default() };
    header.derive_from_frame(&image.header);
    topics.cmd.publish(header, &cmd)?;
    topics.decision.publish(header, &decision)?;
    Ok(true)
}

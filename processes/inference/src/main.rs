//! `ms3l-inference`: woken by each `camera/left` frame, joins the depth map of that frame (bounded
//! wait) and the newest fresh sonar, base state and tele-op command, runs the control step in the
//! current mode and publishes `base/cmd` and `policy/decision`. Reads `run/control` (mode, episode
//! boundaries) and the gamepad's buttons; hot-reloads weights announced on `policy/model` between
//! two frames. Never waits on a consumer: every publish is a non-blocking loan-and-send.

use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_inference::ModelLoader;
use ms3l_inference::camera::{CameraSource, ShmCamera};
use ms3l_inference::control_loop::{ControlLoop, LoopCounts, LoopSettings};
use ms3l_inference::copying::UdsCamera;
use ms3l_ipc::{Ipc, shutdown};
use ms3l_learn::device::{DeviceChoice, pick};
use ms3l_learn::policy::Policy;
use ms3l_policy::control::{Controller, Observation};
use ms3l_policy::profile::Profile;
use ms3l_policy::sensor_policy::CameraMount;
use ms3l_runtime::priority::{self, PriorityClass};
use ms3l_schemas::{BaseState, ControlMode};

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
    let pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    let mut controller = Controller::new(profile.control, args.mode, policy);
    warm_up(&mut controller)?;
    let loader = ModelLoader::spawn(device).context("starting the model loader")?;
    // Only now, with libtorch's thread pool and the loader thread started at normal priority, may
    // the control thread take SCHED_FIFO (threads inherit their creator's class).
    if std::env::var("MS3L_PRIORITY_CLASS").as_deref() == Ok("realtime") {
        priority::apply_to_current_thread(PriorityClass::Realtime, priority::CONTROL_FIFO_PRIORITY)
            .log("control thread");
        lock_memory();
    }
    tracing::info!(
        prefix = ipc.config().prefix(),
        mode = %controller.mode(),
        preset = %args.preset,
        networks = controller.policy().is_some(),
        "inference up"
    );
    let settings = LoopSettings {
        depth_wait: Duration::from_millis(args.depth_wait_ms),
        spin: Duration::from_micros(args.spin_us),
    };
    // The transport is chosen here, once: each loop is compiled for its own camera source.
    let counts = match &args.camera_uds {
        None => {
            let camera = ShmCamera::new(&ipc)?;
            run(ControlLoop::new(&ipc, camera, controller, loader, settings)?.with_pulse(pulse))?
        }
        Some(dir) => match UdsCamera::connect(dir).context("the frame producer's sockets")? {
            Some(camera) => {
                run(ControlLoop::new(&ipc, camera, controller, loader, settings)?.with_pulse(pulse))?
            }
            None => return Ok(()),
        },
    };
    tracing::info!(
        frames = counts.frames,
        dropped_frames = counts.dropped_frames,
        depth_missing = counts.depth_missing,
        "inference done"
    );
    Ok(())
}

/// Turns the loop until shutdown is asked for; a turn waits at most `camera::FRAME_WAIT` for a
/// frame, so the heartbeat keeps coming while the camera is silent.
fn run<C: CameraSource>(mut control: ControlLoop<C>) -> Result<LoopCounts> {
    while !shutdown::requested() {
        control.beat()?;
        control.turn()?;
    }
    Ok(control.counts())
}

/// One step on a dummy frame: builds the resize tables and libtorch's pool before the loop, so the
/// first real frame costs what every other one does.
fn warm_up(controller: &mut Controller<Policy>) -> Result<()> {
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

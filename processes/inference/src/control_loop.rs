//! The control loop of `ms3l-inference`, one frame per [`ControlLoop::turn`]: take the camera
//! frame from its [`CameraSource`] (shared memory on the robot), drain the side topics, join the
//! frame's depth map, run the control step and publish `base/cmd` and `policy/decision`. Here
//! rather than in the binary so tests can drive it (the allocation test counts what one turn
//! allocates).

use std::time::{Duration, Instant};

use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, monotonic_ns};
use ms3l_learn::policy::Policy;
use ms3l_policy::control::{Controller, Observation};
use ms3l_runtime::heartbeat::Pulse;
use ms3l_runtime::inputs::{FrameInputs, Inputs, MaxAges, next_mode};
use ms3l_runtime::join::Missing;
use ms3l_runtime::logging::error_chain;
use ms3l_schemas::*;

use crate::camera::{CameraFrame, CameraSource, DepthJoin, DepthMap, size};
// The loop's error and frame wait are the frame sources' (they fail and wait the same way).
pub use crate::camera::{FRAME_WAIT, LoopError};
use crate::{FramePacer, LoadedModel, ModelLoader, Overrides, apply_overrides};

type Result<T> = std::result::Result<T, LoopError>;

/// Settings of the loop.
#[derive(Debug, Clone, Copy)]
pub struct LoopSettings {
    /// Longest wait for a frame's depth map; without it π_s falls back to the sonars.
    pub depth_wait: Duration,
    /// Busy-poll from this long before a frame is due ([`FramePacer`]; zero sleeps).
    pub spin: Duration,
}

/// The topics besides the camera's.
struct Topics {
    teleop: ms3l_ipc::Subscriber<TeleopCmd>,
    external: ms3l_ipc::Subscriber<TeleopCmd>,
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
            external: ipc.subscriber_on(ms3l_ipc::topics::TELEOP_EXTERNAL, Delivery::LatestWins)?,
            sonar: ipc.subscriber(Delivery::LatestWins)?,
            base: ipc.subscriber(Delivery::LatestWins)?,
            control: ipc.subscriber(Delivery::Buffered(16))?,
            model: ipc.subscriber(Delivery::Buffered(4))?,
            cmd: ipc.publisher()?,
            decision: ipc.publisher()?,
        })
    }
}

/// The loop's state besides the ports.
struct Loop {
    controller: Controller<Policy>,
    inputs: Inputs,
    loader: ModelLoader,
    model_version: u64,
    recording_off: bool,
    no_depth: Vec<f32>,
    depth_missing: u64,
    depth_wait: Duration,
    /// The process's heartbeat, beaten by every turn and inside the turn's longer waits.
    pulse: Option<Pulse>,
}

impl Loop {
    fn beat(&mut self) -> Result<()> {
        if let Some(pulse) = self.pulse.as_mut() {
            pulse.beat()?;
        }
        Ok(())
    }
}

/// The longest an episode's start waits for an announced model to finish loading.
const MODEL_WAIT: Duration = Duration::from_secs(10);

/// The loop: its ports, its state and the controller.
pub struct ControlLoop<C: CameraSource> {
    camera: C,
    topics: Topics,
    state: Loop,
    pacer: FramePacer,
    frames: u64,
}

/// What the loop counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopCounts {
    /// Frames that produced a command.
    pub frames: u64,
    /// Frames the camera subscriber skipped for a newer one.
    pub dropped_frames: u64,
    /// Frames run without their depth map.
    pub depth_missing: u64,
}

impl<C: CameraSource> ControlLoop<C> {
    /// The loop on `camera`, with the side topics of `ipc`.
    pub fn new(
        ipc: &Ipc,
        camera: C,
        controller: Controller<Policy>,
        loader: ModelLoader,
        settings: LoopSettings,
    ) -> Result<Self> {
        Ok(Self {
            camera,
            topics: Topics::new(ipc)?,
            state: Loop {
                controller,
                inputs: Inputs::new(MaxAges::default()),
                loader,
                model_version: 0,
                recording_off: false,
                no_depth: Vec::new(),
                depth_missing: 0,
                depth_wait: settings.depth_wait,
                pulse: None,
            },
            pacer: FramePacer::new(settings.spin),
            frames: 0,
        })
    }

    /// The controller (its mode, its networks).
    pub fn controller(&self) -> &Controller<Policy> {
        &self.state.controller
    }

    /// What the loop counted so far.
    pub fn counts(&self) -> LoopCounts {
        LoopCounts {
            frames: self.frames,
            dropped_frames: self.camera.dropped(),
            depth_missing: self.state.depth_missing,
        }
    }

    /// The loop beats `pulse` on every turn (see [`ControlLoop::beat`]) and while a turn waits
    /// longer than a beat period.
    pub fn with_pulse(mut self, pulse: Pulse) -> Self {
        self.state.pulse = Some(pulse);
        self
    }

    /// Beats the heartbeat given by [`ControlLoop::with_pulse`], if any.
    pub fn beat(&mut self) -> Result<()> {
        self.state.beat()
    }

    /// One turn: waits for the next frame (at most [`FRAME_WAIT`] when no busy-poll window is
    /// open) and runs it, or only drains the side topics when none came. Returns whether a
    /// command went out.
    pub fn turn(&mut self) -> Result<bool> {
        match self.turn_once() {
            Err(e) if self.camera.recover(&e)? => {
                self.pacer.reset();
                Ok(false)
            }
            other => other,
        }
    }

    fn turn_once(&mut self) -> Result<bool> {
        let Self { camera, topics, state, pacer, frames, .. } = self;
        let Some((frame, depth)) = camera.next(pacer)? else {
            drain_side_topics(topics, state)?;
            return Ok(false);
        };
        let taken_ns = monotonic_ns();
        let frame_in = FrameIn { image: frame.header(), pixels: frame.pixels(), taken_ns };
        let stepped = run_frame(topics, state, pacer, frame_in, depth)?;
        *frames += u64::from(stepped);
        Ok(stepped)
    }
}

/// A camera frame as taken: its header, its pixels, and when inference took it.
struct FrameIn<'a> {
    image: &'a ImageHeader,
    pixels: &'a [u8],
    taken_ns: u64,
}

/// The rest of a turn once a frame is taken: the side topics, a model that finished loading, the
/// frame's depth map, the control step.
fn run_frame<J: DepthJoin>(
    topics: &Topics,
    state: &mut Loop,
    pacer: &mut FramePacer,
    frame: FrameIn<'_>,
    join: &mut J,
) -> Result<bool> {
    drain_side_topics(topics, state)?;
    swap_in_loaded_model(state);
    let seq = frame.image.header.seq;
    pacer.observe(frame.image.header.stamp_ns);
    let join_start = monotonic_ns();
    let map = join.take(seq, state.depth_wait)?;
    let map = found(state, seq, map);
    let depth = map.as_ref().and_then(DepthMap::values);
    let times = Times { taken_ns: frame.taken_ns, join_ns: monotonic_ns() - join_start };
    step(topics, state, frame.image, frame.pixels, depth, times)
}

/// The depth join's answer; a missing map is counted and logged (at powers of two).
fn found<T>(state: &mut Loop, frame: u64, joined: std::result::Result<T, Missing>) -> Option<T> {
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

fn drain_side_topics(topics: &Topics, state: &mut Loop) -> Result<()> {
    while let Some((h, t)) = topics.teleop.receive()? {
        state.inputs.teleop(&h, t);
    }
    if let Some((h, t)) = topics.external.receive()? {
        state.inputs.external(&h, t);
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
            // In slices, beating between them: a slow load is not a hung loop.
            let deadline = Instant::now() + MODEL_WAIT;
            while state.loader.pending() > 0 && Instant::now() < deadline {
                if let Some(loaded) = state.loader.wait_timeout(Pulse::max_wait()) {
                    swap_in(state, loaded);
                    break;
                }
                state.beat()?;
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

fn swap_in(state: &mut Loop, loaded: std::result::Result<LoadedModel, String>) {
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
    if inputs.human_external && decision.flags & PolicyDecision::HAS_HUMAN != 0 {
        decision.flags |= PolicyDecision::HUMAN_EXTERNAL;
    }
    decision.model_version = state.model_version as u32;
    decision.wake_us = times.taken_ns.saturating_sub(image.header.stamp_ns) as f32 / 1e3;
    decision.join_us = times.join_ns as f32 / 1e3;
    let mut header = Header { stamp_ns: monotonic_ns(), ..Default::default() };
    header.derive_from_frame(&image.header);
    topics.cmd.publish(header, &cmd)?;
    topics.decision.publish(header, &decision)?;
    Ok(true)
}

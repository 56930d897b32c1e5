//! The control loop of `ms3l-inference`, one frame per [`ControlLoop::turn`]: take the camera
//! frame (shared memory, or the copying baseline's Unix sockets), drain the side topics, join the
//! frame's depth map, run the control step and publish `base/cmd` and `policy/decision`. Here
//! rather than in the binary so tests can drive it (the allocation test counts what one turn
//! allocates).

use std::path::Path;
use std::time::Duration;

use ms3l_ipc::topics::{self, Delivery, ImageLimits, TopicSpec};
use ms3l_ipc::uds::{self, UdsConnection, UdsFrame, UdsImage, UdsReceiver};
use ms3l_ipc::{Ipc, IpcError, monotonic_ns, shutdown};
use ms3l_learn::control::{Controller, Observation};
use ms3l_runtime::inputs::{FrameInputs, Inputs, MaxAges, next_mode};
use ms3l_runtime::join::{FrameJoin, Missing, UdsFrameJoin};
use ms3l_runtime::logging::error_chain;
use ms3l_schemas::*;

use crate::{FramePacer, LoadedModel, ModelLoader, Overrides, apply_overrides};

/// A turn of the loop failed; the process ends with it. (A frame the control step cannot use is
/// skipped and logged; a frame whose header does not describe its bytes, or a failed port, is
/// this error.)
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// A topic or socket failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A camera frame whose header does not describe its pixels.
    #[error("camera/left frame {seq}: bad header")]
    BadFrame {
        /// The frame's sequence number.
        seq: u64,
        /// What is inconsistent.
        #[source]
        source: SchemaError,
    },
}

type Result<T> = std::result::Result<T, LoopError>;

/// How long a turn sleeps on the frame's event when no busy-poll window is open.
pub const FRAME_WAIT: Duration = Duration::from_millis(100);

/// Settings of the loop.
#[derive(Debug, Clone, Copy)]
pub struct LoopSettings {
    /// Longest wait for a frame's depth map; without it π_s falls back to the sonars.
    pub depth_wait: Duration,
    /// Busy-poll from this long before a frame is due ([`FramePacer`]; zero sleeps).
    pub spin: Duration,
}

/// Where camera frames come from: [`Camera::shm`] or [`Camera::uds`].
pub struct Camera(Source);

// One per process, built once and never moved on the frame path: the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
enum Source {
    /// Shared memory: frames read in place.
    Shm { left: ms3l_ipc::ImageSubscriber, depth: FrameJoin<ms3l_ipc::ImageSubscriber> },
    /// The copying baseline: frames copied out of Unix sockets in `dir`.
    Uds { left: UdsReceiver, depth: UdsFrameJoin, dir: std::path::PathBuf },
}

impl Camera {
    /// The camera topics in shared memory.
    pub fn shm(ipc: &Ipc) -> Result<Self> {
        Ok(Self(Source::Shm {
            left: ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::LatestWins)?,
            depth: FrameJoin::new(
                ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4))?,
                topics::CAMERA_DEPTH.max_borrowed,
            ),
        }))
    }

    /// Connects to the producer's sockets in `dir` (`ms3l-sim --camera-uds`), waiting up to 30 s
    /// for them to appear. `None` when shutdown was asked for first.
    pub fn uds(dir: &Path) -> Result<Option<Self>> {
        // A bound against a corrupt length, not the producer's size: the receive buffer grows
        // to the largest frame that arrives (4096×4096 and the image header at most).
        let limits = ImageLimits { width: 4096, height: 4096 };
        let connect = |topic: &TopicSpec| -> Result<Option<UdsReceiver>> {
            let path = uds::socket_path(dir, topic.name)?;
            let max = size_of::<ImageHeader>() + limits.max_payload_bytes(topic);
            let start = std::time::Instant::now();
            loop {
                match UdsConnection::connect(&path, max) {
                    Ok(c) => return Ok(Some(c.receiver)),
                    Err(e) if start.elapsed() > Duration::from_secs(30) => return Err(e.into()),
                    Err(_) if shutdown::requested() => return Ok(None),
                    Err(_) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        };
        let Some(left) = connect(&topics::CAMERA_LEFT)? else { return Ok(None) };
        let Some(depth) = connect(&topics::CAMERA_DEPTH)? else { return Ok(None) };
        tracing::info!(dir = %dir.display(), "camera frames over Unix sockets (copying)");
        let depth = UdsFrameJoin::new(depth, topics::CAMERA_DEPTH.name);
        Ok(Some(Self(Source::Uds { left, depth, dir: dir.to_path_buf() })))
    }

    /// The socket folder of the copying transport.
    fn socket_dir(&self) -> Option<&Path> {
        match &self.0 {
            Source::Shm { .. } => None,
            Source::Uds { dir, .. } => Some(dir),
        }
    }

    /// Frames the shared-memory subscriber skipped for a newer one (the sockets skip none).
    pub fn dropped(&self) -> u64 {
        match &self.0 {
            Source::Shm { left, .. } => left.dropped(),
            Source::Uds { .. } => 0,
        }
    }
}

/// The topics besides the camera's.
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

/// The loop's state besides the ports.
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

/// The loop: its ports, its state and the controller.
pub struct ControlLoop {
    camera: Camera,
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

impl ControlLoop {
    /// The loop on `camera`, with the side topics of `ipc`.
    pub fn new(
        ipc: &Ipc,
        camera: Camera,
        controller: Controller,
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
            },
            pacer: FramePacer::new(settings.spin),
            frames: 0,
        })
    }

    /// The controller (its mode, its networks).
    pub fn controller(&self) -> &Controller {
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

    /// One turn: waits for the next frame (at most [`FRAME_WAIT`] when no busy-poll window is
    /// open) and runs it, or only drains the side topics when none came. Returns whether a
    /// command went out.
    pub fn turn(&mut self) -> Result<bool> {
        match self.turn_once() {
            // The socket producer went away (ended, restarted, or dropped this consumer after a
            // stall): connect again, as a shared-memory subscriber would simply wait.
            Err(LoopError::Ipc(e @ IpcError::Io { .. })) if self.camera.socket_dir().is_some() => {
                tracing::warn!(error = %error_chain(&e), "camera sockets lost; reconnecting");
                let dir = self.camera.socket_dir().map(Path::to_path_buf).unwrap_or_default();
                match Camera::uds(&dir)? {
                    Some(camera) => self.camera = camera,
                    None => return Ok(false), // shutdown asked for meanwhile
                }
                self.pacer.reset();
                Ok(false)
            }
            other => other,
        }
    }

    fn turn_once(&mut self) -> Result<bool> {
        let Self { camera, topics, state, pacer, frames, .. } = self;
        let stepped = match &mut camera.0 {
            Source::Shm { left, depth } => {
                let Some(frame) = next_shm(left, pacer)? else {
                    drain_side_topics(topics, state)?;
                    return Ok(false);
                };
                let taken_ns = monotonic_ns();
                let image = *frame.header();
                image
                    .validate(frame.pixels().len())
                    .map_err(|source| LoopError::BadFrame { seq: image.header.seq, source })?;
                let frame_in = FrameIn { image: &image, pixels: frame.pixels(), taken_ns };
                // Moving the reference in makes the closure FnOnce, so the map may borrow it.
                run_frame(topics, state, pacer, frame_in, move |seq, wait| {
                    let join = depth;
                    join.take(seq, wait)
                })?
            }
            Source::Uds { left, depth, .. } => {
                let Some(frame) = next_uds(left, depth, pacer)? else {
                    drain_side_topics(topics, state)?;
                    return Ok(false);
                };
                let taken_ns = monotonic_ns();
                let frame = UdsImage::parse(frame, topics::CAMERA_LEFT.name)?;
                let frame_in = FrameIn { image: frame.header(), pixels: frame.pixels(), taken_ns };
                run_frame(topics, state, pacer, frame_in, move |seq, wait| {
                    let join = depth;
                    join.take(seq, wait)
                })?
            }
        };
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

/// A depth map as either transport delivers it.
trait DepthMap {
    /// The values and their grid, for a `Depth32F` map.
    fn values(&self) -> Option<(&[f32], (usize, usize))>;
}

impl DepthMap for ms3l_ipc::ImageSample {
    fn values(&self) -> Option<(&[f32], (usize, usize))> {
        self.depth().map(|v| (v, size(self.header())))
    }
}

impl DepthMap for UdsImage<'_> {
    fn values(&self) -> Option<(&[f32], (usize, usize))> {
        self.depth().map(|v| (v, size(self.header())))
    }
}

/// The rest of a turn once a frame is taken: the side topics, a model that finished loading, the
/// frame's depth map (`take_depth(frame, wait)`), the control step.
fn run_frame<D: DepthMap>(
    topics: &Topics,
    state: &mut Loop,
    pacer: &mut FramePacer,
    frame: FrameIn<'_>,
    take_depth: impl FnOnce(
        u64,
        Duration,
    ) -> std::result::Result<std::result::Result<D, Missing>, IpcError>,
) -> Result<bool> {
    drain_side_topics(topics, state)?;
    swap_in_loaded_model(state);
    let seq = frame.image.header.seq;
    pacer.observe(frame.image.header.stamp_ns);
    let join_start = monotonic_ns();
    let map = take_depth(seq, state.depth_wait)?;
    let map = found(state, seq, map);
    let depth = map.as_ref().and_then(DepthMap::values);
    let times = Times { taken_ns: frame.taken_ns, join_ns: monotonic_ns() - join_start };
    step(topics, state, frame.image, frame.pixels, depth, times)
}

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
    left.wait(FRAME_WAIT).map_err(Into::into)
}

/// The same over the copying transport. While it waits for the frame it also drains the depth
/// socket: the producer writes a map whole before the next frame, and a map larger than the
/// socket's buffer would otherwise hold both ends (it blocked on the map, this on the frame).
fn next_uds<'a>(
    left: &'a mut UdsReceiver,
    depth: &mut UdsFrameJoin,
    pacer: &FramePacer,
) -> Result<Option<UdsFrame<'a>>> {
    let mut got = false;
    if let Some((start, end)) = pacer.window() {
        if monotonic_ns() < start {
            got = poll_both(left, depth, start)?;
        }
        while !got && monotonic_ns() < end {
            depth.pump()?;
            got = left.receive()?.is_some();
            std::hint::spin_loop();
        }
    }
    if !got {
        let wait = u64::try_from(FRAME_WAIT.as_nanos()).unwrap_or(u64::MAX);
        got = poll_both(left, depth, monotonic_ns().saturating_add(wait))?;
    }
    Ok(if got { left.last() } else { None })
}

/// Sleeps in `poll(2)` on both sockets until a whole frame is in on `left` or `until` (ns)
/// passes, draining `depth` whenever it has bytes. Returns whether the frame is in.
fn poll_both(left: &mut UdsReceiver, depth: &mut UdsFrameJoin, until: u64) -> Result<bool> {
    loop {
        depth.pump()?;
        if left.receive()?.is_some() {
            return Ok(true);
        }
        let now = monotonic_ns();
        if now >= until {
            return Ok(false);
        }
        let mut fds = [
            libc::pollfd { fd: left.as_raw_fd(), events: libc::POLLIN, revents: 0 },
            libc::pollfd { fd: depth.as_raw_fd(), events: libc::POLLIN, revents: 0 },
        ];
        // Rounded up, so a wait shorter than a millisecond still sleeps instead of spinning.
        let ms =
            libc::c_int::try_from((until - now).div_ceil(1_000_000)).unwrap_or(libc::c_int::MAX);
        // SAFETY: two valid pollfds for sockets this process owns; poll only writes `revents`.
        if unsafe { libc::poll(fds.as_mut_ptr(), 2, ms) } < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(IpcError::Io {
                    context: "uds: poll the camera sockets".into(),
                    source: e,
                }
                .into());
            }
            if shutdown::requested() {
                return Ok(false);
            }
        }
    }
}

fn size(image: &ImageHeader) -> (usize, usize) {
    (image.width as usize, image.height as usize)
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
    decision.model_version = state.model_version as u32;
    decision.wake_us = times.taken_ns.saturating_sub(image.header.stamp_ns) as f32 / 1e3;
    decision.join_us = times.join_ns as f32 / 1e3;
    let mut header = Header { stamp_ns: monotonic_ns(), ..Default::default() };
    header.derive_from_frame(&image.header);
    topics.cmd.publish(header, &cmd)?;
    topics.decision.publish(header, &decision)?;
    Ok(true)
}

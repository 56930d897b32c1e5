//! Episodes in the simulator in one process, driven through the control step (`control`) exactly
//! as the inference process drives the robot: the expert as the human (teleop), the sensor policy,
//! the networks (autonomous), self-supervised MS3L or DAgger. Optionally records the frames the step
//! keeps into an MCAP dataset. 250 s by default, with the paper's metrics. The in-process twin of
//! the process set, for experiments that need many episodes fast (`ms3l sim episode`).

use std::path::PathBuf;

use ms3l_schemas::{CommandSource, ControlMode};

use ms3l_formats::sample::LabelSource;
use ms3l_sim::{DepthMode, Direction, Metrics, Scene, Sim, SimConfig, SimError, Twist};

use ms3l_formats::dataset::{DatasetError, DatasetWriter, EpisodeEntry, EpisodeMeta, Frame};
use ms3l_formats::image::{ImageError, resize_depth_nearest};
use ms3l_learn::policy::Policy;
use ms3l_policy::config::CRASH_FRAMES;
use ms3l_policy::control::{ControlConfig, ControlError, Controller, Observation};
use ms3l_policy::sensor_policy::CameraMount;

/// How to run an episode.
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    /// Episode seed.
    pub seed: u64,
    /// Length (s).
    pub seconds: f64,
    /// The noise task's σ on the commanded ω (rad/s, 0: none; `ms3l_sim::base::PAPER_OMEGA_NOISE_RADPS`).
    pub omega_noise_radps: f32,
    /// Route direction.
    pub direction: Direction,
    /// Control mode.
    pub mode: ControlMode,
    /// Camera resolution rendered (the network input is resized from it).
    pub camera: (u32, u32),
    /// How the depth π_s sees is made: `Sgbm` runs the camera driver's matcher on the rendered
    /// pair (what the robot's π_s gets); `Model` is faster and fails differently on plain walls.
    pub depth_mode: DepthMode,
    /// Sensor policy, β, γ/τ, recovery.
    pub control: ControlConfig,
    /// Where recorded frames go (`None`: nothing is written).
    pub record: Option<PathBuf>,
    /// Name of the scene, for the dataset index.
    pub scene_name: String,
    /// Name of the preset, for the dataset index.
    pub preset: String,
    /// MS3L iteration of the recorded data.
    pub iteration: u32,
    /// End the episode at its first collision (an evaluation trial: the paper's metrics are
    /// distance and time *to* the first collision, so the rest of the cap changes none of them).
    pub stop_at_first_collision: bool,
    /// The random-subset control: instead of the recording head's choice, record this many
    /// frames drawn at random (seeded by the episode seed) among the frames the network drives,
    /// labelled by π_s as the head's frames are. `None`: the mode's own rule.
    pub random_subset: Option<u64>,
    /// The head-selected, operator-labelled control: the recording head chooses the frames as in
    /// MS3L, but each is labelled with the operator's sticks (as DAgger labels), not π_s's.
    pub operator_labels: bool,
}

/// The frames a random subset of `count` records out of `frames`: `count` distinct indices drawn
/// uniformly (a partial Fisher–Yates shuffle, seeded), as a per-frame mask.
pub fn random_frames(frames: u64, count: u64, seed: u64) -> Vec<bool> {
    let mut order: Vec<u64> = (0..frames).collect();
    let mut rng = ms3l_sim::rng::Rng::new(seed ^ 0x5eed_5b5e_7000_0000);
    let count = count.min(frames);
    for i in 0..count {
        let j = i + rng.next_u64() % (frames - i);
        order.swap(i as usize, j as usize);
    }
    let mut mask = vec![false; frames as usize];
    for &k in &order[..count as usize] {
        mask[k as usize] = true;
    }
    mask
}

/// Bins of [`EpisodeStats::p_record_histogram`] on [0, 1].
pub const P_RECORD_BINS: usize = 20;
/// Bins of [`EpisodeStats::recorded_omega_histogram`] on [-1, 1] (odd: ω = 0 is the middle bin's
/// centre).
pub const OMEGA_BINS: usize = 21;

/// What the policies did over an episode, for the report: π_s's states, the recording head's
/// outputs, the ω of the recorded labels.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeStats {
    /// Frames per π_s FSM state, on every frame π_s ran (every frame of a recorded episode or of
    /// π_s driving; where an unrecorded episode could skip it, it did not run).
    pub sensor_states: std::collections::BTreeMap<String, u64>,
    /// p_record over the frames the networks ran on, [`P_RECORD_BINS`] bins on [0, 1].
    pub p_record_histogram: Vec<u64>,
    /// Largest p_record seen (NaN when the networks did not run).
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub p_record_max: f64,
    /// Normalised ω of the recorded labels, [`OMEGA_BINS`] bins on [-1, 1].
    pub recorded_omega_histogram: Vec<u64>,
    /// Recorded labels whose ω is exactly 0 (the stick at rest, π_s cruising).
    pub recorded_omega_zero: u64,
    /// Frames recorded by the crash-frame rule (`ControlConfig::crash_frames`), included in the
    /// recorded counts.
    #[serde(default)]
    pub crash_frames: u64,
    /// π_s as the teacher: on each frame the network drove in a self-supervised episode, π_s's
    /// label against the command of the simulator's operator (the planner that drove the
    /// demonstration, which knows the scene), per π_s state, for the frames the recording rule
    /// kept and for those it dropped.
    #[serde(default)]
    pub teacher: std::collections::BTreeMap<String, TeacherCell>,
    /// Where each collision happened and how near the nearest person was: what the robot hit.
    #[serde(default)]
    pub collisions_at: Vec<CollisionAt>,
}

/// One collision of an episode.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CollisionAt {
    /// Simulated time (s).
    pub time_s: f32,
    /// The robot's true position in the scene (m).
    pub position_m: [f32; 2],
    /// From the robot's centre to the nearest person's centre (m; a contact with a person is
    /// under ≈ 0.5 m, the two radii; `None`: nobody in the scene).
    pub nearest_person_m: Option<f32>,
}

/// [`EpisodeStats::teacher`] for one π_s state.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TeacherCell {
    /// Frames the recording rule kept (π_s's label went into the data).
    pub kept: TeacherCounts,
    /// Frames it dropped.
    pub dropped: TeacherCounts,
}

/// π_s's label against the planner's command over some frames (normalised units).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TeacherCounts {
    /// Frames.
    pub frames: u64,
    /// Of those, frames where the planner turns (normalised |ω| ≥ `heldout::TURN_OMEGA`).
    pub planner_turns: u64,
    /// Of those, frames where π_s turns the planner's way (an ω of zero turns no way).
    pub sign_agree: u64,
    /// Σ |ω_πs − ω_planner| over all the frames.
    pub abs_omega_error_sum: f64,
    /// The rule `sign_agree` was counted with (`heldout::TURN_COUNTING`; 0 in older files).
    #[serde(default)]
    pub turn_counting: u8,
}

impl TeacherCounts {
    /// Adds one frame.
    pub fn add(&mut self, sensor_omega: f32, planner_omega: f32) {
        if self.frames == 0 {
            self.turn_counting = ms3l_learn::heldout::TURN_COUNTING;
        }
        self.frames += 1;
        self.abs_omega_error_sum += f64::from((sensor_omega - planner_omega).abs());
        if planner_omega.abs() >= ms3l_learn::heldout::TURN_OMEGA {
            self.planner_turns += 1;
            self.sign_agree += u64::from(ms3l_learn::heldout::turns_same_way(
                f64::from(sensor_omega),
                f64::from(planner_omega),
            ));
        }
    }

    /// Adds `other`'s frames.
    pub fn merge(&mut self, other: &TeacherCounts) {
        if other.frames > 0 {
            self.turn_counting = if self.frames == 0 {
                other.turn_counting
            } else {
                self.turn_counting.min(other.turn_counting)
            };
        }
        self.frames += other.frames;
        self.planner_turns += other.planner_turns;
        self.sign_agree += other.sign_agree;
        self.abs_omega_error_sum += other.abs_omega_error_sum;
    }

    /// Whether these frames were counted with an older turn-agreement rule.
    pub fn counted_the_old_way(&self) -> bool {
        self.frames > 0 && self.turn_counting < ms3l_learn::heldout::TURN_COUNTING
    }

    /// Where the planner turns, the fraction of frames π_s turns its way (NaN: it never turned).
    pub fn sign_agreement(&self) -> f64 {
        self.sign_agree as f64 / self.planner_turns as f64
    }

    /// Mean |Δω| (NaN without frames).
    pub fn mean_abs_omega_error(&self) -> f64 {
        self.abs_omega_error_sum / self.frames as f64
    }
}

impl EpisodeStats {
    fn new() -> Self {
        Self {
            p_record_histogram: vec![0; P_RECORD_BINS],
            p_record_max: f64::NAN,
            recorded_omega_histogram: vec![0; OMEGA_BINS],
            ..Self::default()
        }
    }

    /// Adds `other`'s counts to these.
    pub fn add(&mut self, other: &EpisodeStats) {
        for (state, n) in &other.sensor_states {
            *self.sensor_states.entry(state.clone()).or_default() += n;
        }
        let sum = |a: &mut Vec<u64>, b: &[u64]| {
            a.resize(a.len().max(b.len()), 0);
            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        };
        sum(&mut self.p_record_histogram, &other.p_record_histogram);
        sum(&mut self.recorded_omega_histogram, &other.recorded_omega_histogram);
        self.p_record_max = self.p_record_max.max(other.p_record_max);
        self.recorded_omega_zero += other.recorded_omega_zero;
        self.crash_frames += other.crash_frames;
        for (state, cell) in &other.teacher {
            let mine = self.teacher.entry(state.clone()).or_default();
            mine.kept.merge(&cell.kept);
            mine.dropped.merge(&cell.dropped);
        }
        self.collisions_at.extend_from_slice(&other.collisions_at);
    }
}

/// The bin of `x` among `bins` equal bins on [lo, hi] (the ends clamp).
pub fn bin_of(x: f32, lo: f32, hi: f32, bins: usize) -> usize {
    let t = ((x - lo) / (hi - lo) * bins as f32).floor();
    (t.max(0.0) as usize).min(bins - 1)
}

/// The frames the network drove just before now, for the crash-frame rule: fixed slots reused
/// frame after frame (no allocation once full).
struct CrashRing {
    slots: Vec<CrashSlot>,
    /// Slots filled, oldest first from `start`.
    len: usize,
    start: usize,
}

struct CrashSlot {
    out: Option<ms3l_policy::control::StepOutput>,
    frame: u64,
    stamp_ns: u64,
    sonar: (Option<f32>, Option<f32>),
    /// Whether the frame was recorded already (p_record > β).
    recorded: bool,
    image: Vec<u8>,
    depth: Vec<f32>,
}

impl CrashRing {
    fn new() -> Self {
        Self { slots: Vec::with_capacity(CRASH_FRAMES), len: 0, start: 0 }
    }

    fn clear(&mut self) {
        self.len = 0;
        self.start = 0;
    }

    /// The slot the next frame goes into (the oldest once full).
    fn push(&mut self) -> &mut CrashSlot {
        if self.slots.len() < CRASH_FRAMES {
            self.slots.push(CrashSlot {
                out: None,
                frame: 0,
                stamp_ns: 0,
                sonar: (None, None),
                recorded: false,
                image: Vec::new(),
                depth: Vec::new(),
            });
        }
        let i = if self.len < CRASH_FRAMES {
            self.len += 1;
            (self.start + self.len - 1) % CRASH_FRAMES
        } else {
            let i = self.start;
            self.start = (self.start + 1) % CRASH_FRAMES;
            i
        };
        &mut self.slots[i]
    }

    /// The frames in order, oldest first.
    fn frames(&self) -> impl Iterator<Item = &CrashSlot> {
        (0..self.len).map(|k| &self.slots[(self.start + k) % CRASH_FRAMES])
    }
}

/// What an episode did.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EpisodeResult {
    /// The simulator's metrics.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Frames run.
    pub frames: u64,
    /// Frames recorded.
    pub recorded: u64,
    /// Frames per executed command source.
    pub executed: std::collections::BTreeMap<String, u64>,
    /// The recorded episode's index entry.
    pub episode: Option<EpisodeEntry>,
    /// The policies' statistics.
    pub stats: EpisodeStats,
    /// Where an evaluation trial started, when not from the scene's own start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<TrialStart>,
}

/// A start pose as the results name it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrialStart {
    /// Position on the floor plan (m).
    pub x_m: f32,
    /// Position on the floor plan (m).
    pub y_m: f32,
    /// Heading (degrees, CCW from +x).
    pub yaw_deg: f32,
    /// Which way round the route (`normal` or `reverse`).
    pub reverse: bool,
}

impl From<ms3l_sim::scene::StartPose> for TrialStart {
    fn from(s: ms3l_sim::scene::StartPose) -> Self {
        Self {
            x_m: s.position.x,
            y_m: s.position.y,
            yaw_deg: s.yaw_rad.to_degrees(),
            reverse: s.direction == Direction::Reverse,
        }
    }
}

/// An episode that could not be run to its end.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The simulator refused the scene or a buffer.
    #[error("simulator")]
    Sim(#[from] SimError),
    /// The control step failed.
    #[error("control step")]
    Control(#[from] ControlError),
    /// The depth map could not be resized for the dataset.
    #[error("resizing the depth map")]
    Image(#[from] ImageError),
    /// The dataset could not be written.
    #[error("recording")]
    Dataset(#[from] DatasetError),
    /// The net to drive could not be loaded.
    #[error("loading the net")]
    Checkpoint(#[from] ms3l_learn::checkpoint::CheckpointError),
}

/// The modes in which the (simulated) operator holds the dead-man: it drives or it labels.
pub fn operator_drives(mode: ControlMode) -> bool {
    matches!(mode, ControlMode::Teleop | ControlMode::Dagger)
}

/// The simulator's set-up for an episode of `opts`.
pub fn sim_config(opts: &EpisodeOptions) -> SimConfig {
    let (width, height) = opts.camera;
    let mut config = SimConfig {
        seed: opts.seed,
        width,
        height,
        direction: opts.direction,
        depth_mode: opts.depth_mode,
        ..SimConfig::default()
    };
    config.base.omega_noise_radps = opts.omega_noise_radps;
    config
}

/// Runs one episode with `policy` (required by the network modes).
pub fn run(
    scene: Scene,
    policy: Option<Policy>,
    opts: &EpisodeOptions,
) -> Result<EpisodeResult, EpisodeError> {
    let sim = Sim::new(scene, sim_config(opts))?;
    drive(sim, policy, opts, |_, _| Ok(()))
}

/// Drives `sim` from where it stands for `opts.seconds` (its seed, camera, depth mode and noise
/// are the simulator's own; the rest of `opts` applies), with a fresh control step.
/// `before_frame(k, &sim)` hears of each frame `k` before it is rendered, and may stop the
/// episode with an error. A fork of a running episode is driven on exactly as the episode would
/// be, so what-if drives from one moment need nothing else.
pub fn drive(
    mut sim: Sim,
    policy: Option<Policy>,
    opts: &EpisodeOptions,
    mut before_frame: impl FnMut(u64, &Sim) -> Result<(), EpisodeError>,
) -> Result<EpisodeResult, EpisodeError> {
    let (width, height) = (sim.camera().width, sim.camera().height);
    let scene = &sim.scene;
    let mut control = opts.control;
    if opts.random_subset.is_some() {
        // Only the drawn frames are recorded, never the head's.
        control.beta = f32::INFINITY;
    }
    if control.camera_mount.is_some() {
        // π_s knows the mount of the robot it runs on: the scene's.
        control.camera_mount = Some(CameraMount {
            height_m: scene.robot.camera_height_m,
            tilt_rad: scene.robot.camera_tilt_rad,
        });
    }
    let mut controller = Controller::new(control, opts.mode, policy);
    let side = controller.input_side();
    let mut writer = match &opts.record {
        None => None,
        Some(dir) => {
            let mut ds = DatasetWriter::open(dir)?;
            let meta = EpisodeMeta {
                mode: opts.mode.as_str().into(),
                iteration: opts.iteration,
                scene: Some(opts.scene_name.clone()),
                seed: Some(opts.seed),
                direction: Some(format!("{:?}", opts.direction).to_lowercase()),
                preset: Some(opts.preset.clone()),
            };
            let ep = ds.begin(meta)?;
            Some((ds, ep))
        }
    };
    let n = sim.camera().pixels();
    let (mut left, mut depth) = (vec![0u8; n * 3], vec![0f32; n]);
    let mut small_depth = vec![0f32; side * side];
    // A fork goes on with the last reading its episode had; a new episode's first frame has one.
    let mut sonar = if sim.frame() == 0 { (None, None) } else { sim.last_sonar_ranges() };
    // The random subset's size already counts the crash frames MS3L recorded; the operator's
    // labels have no crash frames (π_s's ω is what a crash frame carries).
    let crash_rule = control.crash_frames
        && opts.mode == ControlMode::SelfSupervised
        && opts.random_subset.is_none()
        && !opts.operator_labels;
    let mut crash_ring = CrashRing::new();
    let total_frames = (opts.seconds * 30.0).round() as u64;
    let random_mask = opts.random_subset.map(|n| random_frames(total_frames, n, opts.seed));
    // A drawn frame on which the network did not drive (the recovery did) passes to the next one
    // it drives, so the subset keeps its size.
    let mut random_owed = 0u64;
    // Frames per `CommandSource` (by raw value), named once at the end.
    let mut executed = [0u64; 256];
    let mut result = EpisodeResult {
        metrics: sim.metrics(),
        frames: 0,
        recorded: 0,
        executed: Default::default(),
        episode: None,
        stats: EpisodeStats::new(),
        start: None,
    };
    // Stereo matching is most of a frame's cost; an episode that records nothing needs π_s's
    // depth only where π_s can change the command (`Controller::sensor_matters`), and skipping
    // it elsewhere leaves every command, and so the whole episode, as it was.
    let depth_on_demand = opts.record.is_none();
    for frame in 0..total_frames {
        before_frame(frame, &sim)?;
        let sensor_runs = !depth_on_demand || controller.sensor_matters(&sim.base_state());
        sim.render_view(&mut left, &mut depth)?;
        if sensor_runs {
            sim.finish_depth(&left, &mut depth)?;
        }
        if let Some(r) = sim.take_sonar() {
            sonar = (r.left().ok().flatten(), r.right().ok().flatten());
        }
        let teleop = sim.expert_command();
        // The operator holds the dead-man only while it drives (teleop) or labels (DAgger), as in
        // the process set: no hidden human command may reach the other modes.
        let human = (operator_drives(opts.mode) && teleop.deadman_held())
            .then_some([teleop.linear, teleop.angular]);
        let obs = Observation {
            rgb: &left,
            rgb_size: (width as usize, height as usize),
            rgb_stride: width as usize * 3,
            depth: &depth,
            depth_size: (width as usize, height as usize),
            sonar,
            human,
            takeover: false,
            base: sim.base_state(),
        };
        let mut out = if sensor_runs {
            controller.step(&obs)?
        } else {
            controller.step_without_sensor(&obs)?
        };
        if let Some(mask) = &random_mask {
            random_owed += u64::from(mask[frame as usize]);
            let nav_drives = out.command.source().is_ok_and(|s| s == CommandSource::Nav);
            if random_owed > 0 && nav_drives {
                random_owed -= 1;
                out.record = Some(([out.sensor.v, out.sensor.omega], LabelSource::Sensor));
            }
        }
        executed[out.command.source().unwrap_or(CommandSource::Stop).raw() as usize] += 1;
        let stats = &mut result.stats;
        // The map's key is allocated once per state, not per frame.
        let state_name = out.sensor.state.name();
        if sensor_runs {
            match stats.sensor_states.get_mut(state_name) {
                Some(n) => *n += 1,
                None => {
                    stats.sensor_states.insert(state_name.into(), 1);
                }
            }
        }
        if out.decision.flags & ms3l_schemas::PolicyDecision::HAS_NAV != 0 {
            let p = out.decision.p_record;
            stats.p_record_histogram[bin_of(p, 0.0, 1.0, P_RECORD_BINS)] += 1;
            stats.p_record_max = stats.p_record_max.max(f64::from(p));
        }
        let stamp_ns = sim.time_ns();
        let mut record = out.sample_record(frame, stamp_ns, sonar);
        if opts.operator_labels
            && let Some(r) = record.as_mut()
            && r.label_source == LabelSource::Sensor
        {
            // The operator labels the head's frame (unseen by the control step, as DAgger's).
            r.label = [teleop.linear, teleop.angular];
            r.label_source = LabelSource::Human;
            r.human = Some(r.label);
        }
        let recorded = record.is_some();
        let nav_drove = out.command.source().is_ok_and(|s| s == CommandSource::Nav);
        if nav_drove && opts.mode == ControlMode::SelfSupervised {
            let add = |cell: &mut TeacherCell| {
                let counts = if recorded { &mut cell.kept } else { &mut cell.dropped };
                counts.add(out.sensor.omega, teleop.angular);
            };
            let teacher = &mut result.stats.teacher;
            match teacher.get_mut(state_name) {
                Some(cell) => add(cell),
                None => {
                    let mut cell = TeacherCell::default();
                    add(&mut cell);
                    teacher.insert(state_name.into(), cell);
                }
            }
        }
        if let (Some(record), Some((_, ep))) = (record, writer.as_mut()) {
            resize_depth_nearest(
                &depth,
                (width as usize, height as usize),
                &mut small_depth,
                (side, side),
            )?;
            ep.write(&Frame {
                image: controller.net_input(),
                image_size: (side as u32, side as u32),
                depth: Some((&small_depth, (side as u32, side as u32))),
                record: &record,
            })?;
            result.recorded += 1;
            let omega = record.label[1];
            result.stats.recorded_omega_histogram[bin_of(omega, -1.0, 1.0, OMEGA_BINS)] += 1;
            result.stats.recorded_omega_zero += u64::from(omega == 0.0);
        }
        if crash_rule && nav_drove {
            let slot = crash_ring.push();
            slot.out = Some(out);
            (slot.frame, slot.stamp_ns, slot.sonar, slot.recorded) =
                (frame, stamp_ns, sonar, recorded);
            // A frame already recorded is not written again on a crash: keep only its place.
            if !recorded {
                slot.image.clear();
                slot.image.extend_from_slice(controller.net_input());
                slot.depth.resize(side * side, 0.0);
                resize_depth_nearest(
                    &depth,
                    (width as usize, height as usize),
                    &mut slot.depth,
                    (side, side),
                )?;
            }
        } else {
            crash_ring.clear();
        }
        let collisions = sim.metrics().collisions;
        sim.step(Twist::from(out.command));
        result.frames += 1;
        let collided = sim.metrics().collisions > collisions;
        if collided {
            let p = sim.base.position;
            result.stats.collisions_at.push(CollisionAt {
                time_s: sim.metrics().time_s as f32,
                position_m: [p.x, p.y],
                nearest_person_m: Some(sim.nearest_person_m()).filter(|d| d.is_finite()),
            });
        }
        if crash_rule && collided {
            // recorder.py: the frames before the bump, v falling to 0 towards it, π_s's ω.
            if let Some((_, ep)) = writer.as_mut() {
                let n = crash_ring.len;
                for (i, slot) in crash_ring.frames().enumerate() {
                    let i = i + CRASH_FRAMES - n;
                    let Some(mut labelled) = slot.out.filter(|_| !slot.recorded) else {
                        continue;
                    };
                    let v = 1.0 - (i + 1) as f32 / CRASH_FRAMES as f32;
                    let omega = labelled.sensor.omega.clamp(-1.0, 1.0);
                    labelled.record = Some(([v, omega], LabelSource::Sensor));
                    if let Some(record) =
                        labelled.sample_record(slot.frame, slot.stamp_ns, slot.sonar)
                    {
                        ep.write(&Frame {
                            image: &slot.image,
                            image_size: (side as u32, side as u32),
                            depth: Some((&slot.depth, (side as u32, side as u32))),
                            record: &record,
                        })?;
                        result.recorded += 1;
                        result.stats.crash_frames += 1;
                        result.stats.recorded_omega_histogram
                            [bin_of(omega, -1.0, 1.0, OMEGA_BINS)] += 1;
                        result.stats.recorded_omega_zero += u64::from(omega == 0.0);
                    }
                }
            }
            crash_ring.clear();
        }
        if collided && opts.stop_at_first_collision {
            break;
        }
    }
    if let Some((mut ds, ep)) = writer {
        result.episode = Some(ds.finish(ep)?);
    }
    result.executed = CommandSource::ALL
        .iter()
        .filter(|s| executed[s.raw() as usize] > 0)
        .map(|s| (s.name().to_lowercase(), executed[s.raw() as usize]))
        .collect();
    result.metrics = sim.metrics();
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_formats::dataset::SampleSet;
    use ms3l_formats::sample::LabelSource;

    #[test]
    fn a_straight_teacher_agrees_with_no_planner_turn() {
        // π_s driving straight while the planner turns left, then right, then turning the
        // planner's way, then against it; a planner going straight is not a turn at all.
        let mut t = TeacherCounts::default();
        t.add(0.0, 0.25);
        t.add(0.0, -0.25);
        t.add(0.5, 0.125);
        t.add(-0.5, 0.375);
        t.add(0.0, 0.0);
        assert_eq!((t.frames, t.planner_turns, t.sign_agree), (5, 4, 1));
        assert_eq!(t.sign_agreement(), 0.25);
        assert!(!t.counted_the_old_way());
        let old =
            TeacherCounts { frames: 3, planner_turns: 2, sign_agree: 2, ..Default::default() };
        t.merge(&old);
        assert!(t.counted_the_old_way(), "a merge with counts of the old rule is marked");
    }

    fn hallway() -> Scene {
        ms3l_sim::scene::load(&ms3l_sim::scene::resolve("hallway").unwrap()).unwrap()
    }

    fn options(mode: ControlMode, seconds: f64) -> EpisodeOptions {
        EpisodeOptions {
            seed: 1,
            seconds,
            omega_noise_radps: 0.0,
            direction: Direction::Normal,
            mode,
            camera: (128, 96),
            depth_mode: DepthMode::Sgbm,
            control: ms3l_policy::profile::Profile::builtin("code").unwrap().control,
            record: None,
            scene_name: "hallway".into(),
            preset: "code".into(),
            iteration: 0,
            stop_at_first_collision: false,
            random_subset: None,
            operator_labels: false,
        }
    }

    #[test]
    fn the_sensor_policy_drives_the_simulated_robot() {
        let sensor = run(hallway(), None, &options(ControlMode::Sensor, 40.0)).unwrap();
        // It moves along the corridor on its own sensors (how well is the evaluation's business).
        assert!(sensor.metrics.travelled_m > 8.0, "{sensor:?}");
        assert_eq!(sensor.recorded, 0);
        let expert = run(hallway(), None, &options(ControlMode::Teleop, 40.0)).unwrap();
        assert!(
            expert.metrics.travelled_m > sensor.metrics.travelled_m,
            "the expert is the better driver: {expert:?} vs {sensor:?}"
        );
    }

    #[test]
    fn no_human_command_reaches_a_self_supervised_episode() {
        let dir = std::env::temp_dir().join(format!("ms3l-episode-ss-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        tch::manual_seed(3);
        let policy = Policy::new(ms3l_learn::nets::Arch::Code, 64, tch::Device::Cpu);
        let mut opts = EpisodeOptions {
            record: Some(dir.clone()),
            ..options(ControlMode::SelfSupervised, 3.0)
        };
        opts.control.beta = 0.0; // keep every frame the network drives
        let r = run(hallway(), Some(policy), &opts).unwrap();
        assert!(r.recorded > 0, "{r:?}");
        let set = SampleSet::load(std::slice::from_ref(&dir), 64).unwrap();
        assert!(set.sources.iter().all(|s| *s == LabelSource::Sensor));
        assert!(set.human.iter().all(Option::is_none), "a human command leaked into the data");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn operator_labels_keep_the_heads_frames_and_take_the_operators_sticks() {
        // The same net, seed and β: the head keeps the same frames, driving is unchanged, and
        // only the labels differ: π_s's in MS3L, the operator's in the control line.
        let base = std::env::temp_dir().join(format!("ms3l-episode-op-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let mut sets = Vec::new();
        for operator_labels in [false, true] {
            let dir = base.join(operator_labels.to_string());
            tch::manual_seed(3);
            let policy = Policy::new(ms3l_learn::nets::Arch::Code, 64, tch::Device::Cpu);
            let mut opts = EpisodeOptions {
                record: Some(dir.clone()),
                operator_labels,
                ..options(ControlMode::SelfSupervised, 4.0)
            };
            opts.control.beta = 0.0;
            let r = run(hallway(), Some(policy), &opts).unwrap();
            assert!(r.recorded > 30, "{r:?}");
            sets.push((r, SampleSet::load(std::slice::from_ref(&dir), 64).unwrap()));
        }
        let ((ms3l, sensor), (control, operator)) = (&sets[0], &sets[1]);
        assert_eq!(ms3l.recorded, control.recorded);
        assert_eq!(ms3l.metrics.travelled_m, control.metrics.travelled_m);
        assert_eq!(sensor.images, operator.images, "the same frames");
        assert!(sensor.sources.iter().all(|s| *s == LabelSource::Sensor));
        assert!(operator.sources.iter().all(|s| *s == LabelSource::Human));
        assert_eq!(sensor.sensor, operator.sensor, "π_s's action is still stored beside");
        for (label, human) in operator.labels.iter().zip(&operator.human) {
            assert_eq!(Some(*label), *human);
        }
        assert_ne!(sensor.labels, operator.labels);
        // The operator's sticks move in its steps, π_s's commands do not.
        let step = ms3l_sim::expert::STICK_STEP;
        assert!(operator.labels.iter().all(|l| (l[1] / step).fract() == 0.0));
        std::fs::remove_dir_all(base).unwrap();
    }

    #[test]
    fn crash_frames_record_the_frames_before_a_bump_slowing_to_zero() {
        let dir = std::env::temp_dir().join(format!("ms3l-episode-crash-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // A network that drives straight on at full speed into a wall 1.5 m ahead.
        let policy = Policy::new(ms3l_learn::nets::Arch::Code, 64, tch::Device::Cpu);
        tch::no_grad(|| {
            for (name, mut t) in policy.nav_vs.variables() {
                match name.as_str() {
                    "out.weight" => _ = t.zero_(),
                    "out.bias" => t.copy_(&tch::Tensor::from_slice(&[3.0f32, 0.0])),
                    _ => {}
                }
            }
        });
        let scene = ms3l_sim::scene::wall_ahead("paint", 1.5).unwrap();
        let mut opts = EpisodeOptions {
            record: Some(dir.clone()),
            depth_mode: DepthMode::Model,
            ..options(ControlMode::SelfSupervised, 6.0)
        };
        opts.control.beta = 1.0; // the head keeps nothing: every recorded frame is a crash frame
        assert!(opts.control.crash_frames, "the code preset records crash frames");
        let r = run(scene, Some(policy), &opts).unwrap();
        assert!(r.metrics.collisions >= 1, "{r:?}");
        // Each collision is located: the wall 1.5 m ahead, nobody in the scene.
        assert_eq!(r.stats.collisions_at.len(), r.metrics.collisions as usize);
        let hit = r.stats.collisions_at[0];
        assert!(hit.nearest_person_m.is_none() && hit.time_s > 0.0, "{hit:?}");
        assert!((1.0..1.5).contains(&hit.position_m[0]), "{hit:?}");
        assert!(r.recorded > 0 && r.recorded == r.stats.crash_frames, "{r:?}");
        assert!(r.recorded <= 8 * u64::from(r.metrics.collisions), "{r:?}");
        let set = SampleSet::load(std::slice::from_ref(&dir), 64).unwrap();
        assert!(set.sources.iter().all(|s| *s == LabelSource::Sensor));
        // v falls to 0 at the bump in steps of 1/8; ω is π_s's.
        let first: Vec<f32> = set.labels.iter().take(8).map(|l| l[0]).collect();
        let want: Vec<f32> = (0..8).map(|i| 1.0 - (i + 1) as f32 / 8.0).collect();
        assert_eq!(first, want[8 - first.len()..]);
        assert!(set.labels.iter().zip(&set.sensor).all(|(l, s)| l[1] == s[1]));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_teleop_episode_records_the_expert_into_a_dataset() {
        let dir = std::env::temp_dir().join(format!("ms3l-episode-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let opts =
            EpisodeOptions { record: Some(dir.clone()), ..options(ControlMode::Teleop, 4.0) };
        let r = run(hallway(), None, &opts).unwrap();
        assert_eq!(r.frames, 120);
        // The expert holds the dead-man throughout, so every frame is a human-labelled sample.
        assert_eq!(r.recorded, 120);
        let set = SampleSet::load(std::slice::from_ref(&dir), 64).unwrap();
        assert_eq!(set.len(), 120);
        assert!(set.sources.iter().all(|s| *s == LabelSource::Human));
        // The expert drives forward down the corridor: labels are mostly positive speed.
        let mean_v: f32 = set.labels.iter().map(|l| l[0]).sum::<f32>() / 120.0;
        assert!(mean_v > 0.3, "{mean_v}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}

//! The control step: one observation and a mode in, the command to execute and the decision record
//! out. The inference process and the experiment runner both call `Controller::step`; there is no
//! second implementation of the arbitration.
//!
//! | mode | executes | records (label) |
//! |---|---|---|
//! | `teleop` | π_h (stop when the dead-man is released) | every frame with a human command (human) |
//! | `self_supervised` | π_θn | frames with p_record > β (sensor) |
//! | `autonomous` | π_θn | nothing |
//! | `sensor` | π_s | nothing |
//! | `dagger` | π_θn | every frame the expert labels (human) |
//!
//! In every mode but `teleop` a bumper press starts the authors' recovery manoeuvre (back off, then
//! turn away from the bumped side) and a held take-over button hands the robot to the human.
//! Frames driven by recovery or take-over are not recorded as self-supervised samples.

use std::time::Instant;

use ms3l_schemas::limits::normalised::{OMEGA_SCALE_RADPS, V_SCALE_MPS};
use ms3l_schemas::{BaseCmd, BaseState, CommandSource, ControlMode, LabelOrigin, PolicyDecision};

use ms3l_formats::image::{ImageError, Resizer};
use ms3l_formats::sample::{LabelSource, SampleRecord};

pub use crate::config::{ControlConfig, RecoveryParams};
use crate::objectives::{Action, deviation};
use crate::sensor_policy::{FloorMask, SensorDecision, SensorReason, SensorState, decide_masked};

/// Why a net's forward pass failed (its own error, boxed: this crate knows no network library).
pub type NetError = Box<dyn std::error::Error + Send + Sync>;

/// What the control step needs of the networks π_θn and π_θr: one image in, the action and the
/// recording probability out. ms3l-learn implements it with libtorch; the step itself, and every
/// process that runs it without a net, need no network library.
pub trait Networks {
    /// Side of the square input image (px).
    fn input_side(&self) -> usize;
    /// Evaluation-mode forward of one HWC RGB8 image, `input_side()`² pixels: (π_θn's normalised
    /// (v, ω), π_θr's p_record). Called once per frame: it should not allocate.
    fn act_on_image(&self, hwc: &[u8]) -> Result<(Action, f32), NetError>;
}

/// No networks at all: the type of a controller that only ever runs π_h, π_s and the recovery
/// (a sensor-policy run, a test), so it needs no network library.
#[derive(Debug)]
pub enum NoNetworks {}

impl Networks for NoNetworks {
    fn input_side(&self) -> usize {
        match *self {}
    }
    fn act_on_image(&self, _: &[u8]) -> Result<(Action, f32), NetError> {
        match *self {}
    }
}

/// One observation. Images are borrowed where they lie (shared memory in the inference process).
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// RGB8 rows of `rgb_stride` bytes.
    pub rgb: &'a [u8],
    /// RGB frame (width, height) in px.
    pub rgb_size: (usize, usize),
    /// Bytes from one RGB row to the next; at least 3 × width.
    pub rgb_stride: usize,
    /// Metres, NaN/±∞ invalid, row-major.
    pub depth: &'a [f32],
    /// Depth map (width, height) in px; `depth` holds exactly width × height values.
    pub depth_size: (usize, usize),
    /// Left and right sonar (m); `None` = no echo or fault.
    pub sonar: (Option<f32>, Option<f32>),
    /// The human's normalised command, when the dead-man is held (or the expert's, in simulation).
    pub human: Option<Action>,
    /// The human holds the take-over button.
    pub takeover: bool,
    /// Odometry and bumpers from the base; a bump starts the recovery manoeuvre.
    pub base: BaseState,
}

/// A step that could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The observation's buffers do not match their stated sizes.
    #[error("bad observation: {0}")]
    BadObservation(String),
    /// The image could not be brought to the network's input.
    #[error("bad observation")]
    Image(#[from] ImageError),
    /// The networks failed.
    #[error("networks")]
    Nets(#[source] NetError),
}

impl Observation<'_> {
    fn check(&self) -> Result<(), ControlError> {
        let bad = |why: String| Err(ControlError::BadObservation(why));
        let (w, h) = self.rgb_size;
        if w == 0 || h == 0 || self.rgb_stride < 3 * w {
            return bad(format!("RGB {w}×{h} with a stride of {} bytes", self.rgb_stride));
        }
        let need = self.rgb_stride * (h - 1) + 3 * w;
        if self.rgb.len() < need {
            return bad(format!("RGB {w}×{h} needs {need} bytes, got {}", self.rgb.len()));
        }
        let (dw, dh) = self.depth_size;
        if self.depth.len() != dw * dh {
            return bad(format!(
                "depth {dw}×{dh} needs {} values, got {}",
                dw * dh,
                self.depth.len()
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Recovery {
    Reverse { from: (f64, f64), turn_sign: f32, frames: u32 },
    Turn { from_theta: f64, turn_sign: f32, frames: u32 },
}

/// What the step decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// The command for `base/cmd`, in m/s and rad/s, with the source that produced it.
    pub command: BaseCmd,
    /// The `policy/decision` record: every policy's action, p_record, deviation, flags, timings.
    pub decision: PolicyDecision,
    /// The frame is kept for the dataset with this label.
    pub record: Option<(Action, LabelSource)>,
    /// π_s's full decision on this frame, statistics included.
    pub sensor: SensorDecision,
}

impl StepOutput {
    /// The dataset record of this step, when the step keeps the frame. `sonar` is what the step saw.
    pub fn sample_record(
        &self,
        frame_seq: u64,
        stamp_ns: u64,
        sonar: (Option<f32>, Option<f32>),
    ) -> Option<SampleRecord> {
        let (label, label_source) = self.record?;
        let d = &self.decision;
        let has = |flag| d.flags & flag != 0;
        let source = d.executed_source().unwrap_or(CommandSource::Stop);
        Some(SampleRecord {
            frame_seq,
            stamp_ns,
            mode: d.mode().map_or("unknown", ControlMode::as_str).into(),
            label,
            label_source,
            human: has(PolicyDecision::HAS_HUMAN).then_some([d.human_v, d.human_omega]),
            human_from: None,
            sensor: [d.sensor_v, d.sensor_omega],
            sensor_state: format!("{:?}", self.sensor.state),
            sensor_reason: format!("{:?}", self.sensor.reason),
            nav: has(PolicyDecision::HAS_NAV).then_some([d.nav_v, d.nav_omega]),
            executed: [d.executed_v, d.executed_omega],
            executed_source: source.name().to_lowercase(),
            p_record: has(PolicyDecision::HAS_NAV).then_some(d.p_record),
            deviation: has(PolicyDecision::HAS_NAV).then_some(d.deviation),
            sonar_m: [sonar.0, sonar.1],
        })
    }
}

/// The arbitration between π_h, π_θn, π_s and recovery, with the state it keeps between frames
/// (mode, networks, resize tables, recovery phase).
#[derive(Debug)]
pub struct Controller<N> {
    /// Sensor-policy preset, β, γ/τ and the recovery parameters.
    pub config: ControlConfig,
    mode: ControlMode,
    policy: Option<N>,
    resizer: Option<Resizer>,
    /// The last network input, HWC RGB8 at the input size (what the recorder stores).
    net_input: Vec<u8>,
    recovery: Option<Recovery>,
    /// The floor rows of the depth map's size, built on the first frame of that size.
    floor: Option<FloorMask>,
}

fn to_base(a: Action, source: CommandSource) -> BaseCmd {
    BaseCmd::new(a[0] * V_SCALE_MPS, a[1] * OMEGA_SCALE_RADPS, source)
}

impl<N: Networks> Controller<N> {
    /// A controller in `mode`; without a policy the modes that need π_θn run π_s instead.
    pub fn new(config: ControlConfig, mode: ControlMode, policy: Option<N>) -> Self {
        Self {
            config,
            mode,
            policy,
            resizer: None,
            net_input: Vec::new(),
            recovery: None,
            floor: None,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    /// Switches mode; a recovery manoeuvre in progress is abandoned.
    pub fn set_mode(&mut self, mode: ControlMode) {
        self.mode = mode;
        self.recovery = None;
    }

    /// The networks in use, if any.
    pub fn policy(&self) -> Option<&N> {
        self.policy.as_ref()
    }

    /// Swaps in new networks between frames (hot reload).
    pub fn set_policy(&mut self, policy: N) {
        self.policy = Some(policy);
    }

    /// The image the network saw (or, without a policy, would see) on the last step: HWC RGB8,
    /// input × input; what the recorder stores.
    pub fn net_input(&self) -> &[u8] {
        &self.net_input
    }

    /// The input side the recorder should store: the network's, or 128 without one.
    pub fn input_side(&self) -> usize {
        self.policy.as_ref().map_or(128, Networks::input_side)
    }

    /// Resizes the frame to the network's input into `net_input` (also used without a policy, so
    /// tele-operated data is stored at the size the network will see).
    fn prepare(&mut self, obs: &Observation<'_>) -> Result<(), ControlError> {
        let side = self.input_side();
        if self
            .resizer
            .as_ref()
            .is_none_or(|r| r.source() != obs.rgb_size || r.destination() != (side, side))
        {
            self.resizer = Some(Resizer::new(obs.rgb_size, (side, side)));
        }
        self.net_input.resize(side * side * 3, 0);
        if let Some(resizer) = self.resizer.as_mut() {
            resizer.resize(obs.rgb, obs.rgb_stride, &mut self.net_input)?;
        }
        Ok(())
    }

    /// Whether π_s's decision can change the command or the label of the next step with the
    /// base in `base`: it drives (sensor mode, or no networks), it labels (self-supervised), or a
    /// bump on both sides starts a recovery, which turns the way π_s would. Where it cannot, a
    /// caller that makes depth on demand (the simulator's evaluation) may skip it with
    /// [`Self::step_without_sensor`]: the commands are the same.
    pub fn sensor_matters(&self, base: &BaseState) -> bool {
        // As `update_recovery` decides: only a bump on exactly one side says which way to turn.
        let left = base.bumpers & BaseState::BUMP_LEFT != 0;
        let right = base.bumpers & BaseState::BUMP_RIGHT != 0;
        match self.mode {
            ControlMode::Teleop => false,
            ControlMode::Sensor | ControlMode::SelfSupervised => true,
            _ if self.policy.is_none() => true,
            _ => self.recovery.is_none() && base.bumped() && left == right,
        }
    }

    /// One decision. An observation whose buffers do not match their stated sizes (a bad image
    /// header from another process) is an error, not a panic.
    pub fn step(&mut self, obs: &Observation<'_>) -> Result<StepOutput, ControlError> {
        self.decide(obs, true)
    }

    /// One decision without running π_s, for a step where [`Self::sensor_matters`] is false
    /// (checked: where it matters, π_s runs on `obs.depth`). The decision's π_s fields and its
    /// deviation are NaN (so `EPSILON` is never set) and π_s's state is reported as cruising; the
    /// command and label are those of [`Self::step`].
    pub fn step_without_sensor(
        &mut self,
        obs: &Observation<'_>,
    ) -> Result<StepOutput, ControlError> {
        let run = self.sensor_matters(&obs.base);
        self.decide(obs, run)
    }

    fn decide(
        &mut self,
        obs: &Observation<'_>,
        run_sensor: bool,
    ) -> Result<StepOutput, ControlError> {
        obs.check()?;
        let start = Instant::now();
        self.prepare(obs)?;
        let prepared = Instant::now();
        let nav = match self.policy.as_ref() {
            Some(p) => Some(p.act_on_image(&self.net_input).map_err(ControlError::Nets)?),
            None => None,
        };
        let nav_done = Instant::now();
        let (dw, dh) = obs.depth_size;
        let floor = match self.config.camera_mount {
            Some(mount) => {
                if self.floor.as_ref().is_none_or(|f| f.rows() != dh || f.width() != dw) {
                    self.floor = Some(FloorMask::zed(mount, dw, dh));
                }
                self.floor.as_ref()
            }
            None => None,
        };
        let sensor = if run_sensor {
            decide_masked(&self.config.sensor, floor, obs.depth, dw, dh, obs.sonar.0, obs.sonar.1)
        } else {
            SensorDecision {
                v: f32::NAN,
                omega: f32::NAN,
                state: SensorState::DepthForward,
                reason: SensorReason::Clear,
                valid_fraction: f32::NAN,
                mean_m: [f32::NAN; 3],
                near_fraction: [f32::NAN; 3],
            }
        };
        let sensor_done = Instant::now();
        let sensor_action = [sensor.v, sensor.omega];

        let recovering = self.update_recovery(obs, &sensor);
        let takeover = if obs.takeover { obs.human } else { None };
        let (executed, source, label) = match (self.mode, recovering, takeover) {
            (ControlMode::Teleop, _, _) => match obs.human {
                Some(h) => (h, CommandSource::Human, Some((h, LabelSource::Human))),
                None => ([0.0, 0.0], CommandSource::Stop, None),
            },
            // The human's take-over wins over everything, recovery included.
            (_, _, Some(h)) => {
                self.recovery = None;
                (h, CommandSource::Human, Some((h, LabelSource::Human)))
            }
            (_, Some(a), None) => (a, CommandSource::Recovery, None),
            (ControlMode::Sensor, None, None) => (sensor_action, CommandSource::Sensor, None),
            (mode, None, None) => match nav {
                // Without networks there is nothing to run but the sensor policy.
                None => (sensor_action, CommandSource::Sensor, None),
                Some((a, p)) => {
                    let label = match mode {
                        ControlMode::SelfSupervised if p > self.config.beta => {
                            Some((sensor_action, LabelSource::Sensor))
                        }
                        ControlMode::Dagger => obs.human.map(|h| (h, LabelSource::Human)),
                        _ => None,
                    };
                    (a, CommandSource::Nav, label)
                }
            },
        };

        let mut d = PolicyDecision {
            sensor_v: sensor.v,
            sensor_omega: sensor.omega,
            executed_v: executed[0],
            executed_omega: executed[1],
            p_record: f32::NAN,
            deviation: f32::NAN,
            sonar_left_m: obs.sonar.0.unwrap_or(f32::NAN),
            sonar_right_m: obs.sonar.1.unwrap_or(f32::NAN),
            sensor_state: sensor.state as u8,
            sensor_reason: sensor.reason as u8,
            mode: self.mode.raw(),
            executed_source: source.raw(),
            ..Default::default()
        };
        if let Some(h) = obs.human {
            d.human_v = h[0];
            d.human_omega = h[1];
            d.flags |= PolicyDecision::HAS_HUMAN;
        }
        if let Some((a, p)) = nav {
            d.nav_v = a[0];
            d.nav_omega = a[1];
            d.p_record = p;
            d.flags |= PolicyDecision::HAS_NAV;
            let e = deviation(&self.config.deviation, a, obs.human, sensor_action);
            d.deviation = e;
            if e > self.config.deviation.tau {
                d.flags |= PolicyDecision::EPSILON;
            }
        }
        // The decision carries the label itself, so a recorder writes exactly what was decided.
        if let Some((l, origin)) = label {
            d.flags |= PolicyDecision::RECORDED;
            d.label_v = l[0];
            d.label_omega = l[1];
            d.label_source = LabelOrigin::from(origin).raw();
        }
        let us = |a: Instant, b: Instant| (b - a).as_secs_f32() * 1e6;
        d.preprocess_us = us(start, prepared);
        d.nav_us = us(prepared, nav_done);
        d.sensor_us = us(nav_done, sensor_done);
        d.total_us = us(start, Instant::now());
        Ok(StepOutput { command: to_base(executed, source), decision: d, record: label, sensor })
    }

    /// Advances the recovery manoeuvre; `Some(action)` while it drives.
    fn update_recovery(
        &mut self,
        obs: &Observation<'_>,
        sensor: &SensorDecision,
    ) -> Option<Action> {
        if self.mode == ControlMode::Teleop {
            self.recovery = None;
            return None;
        }
        let b = &obs.base;
        let r = self.config.recovery;
        if self.recovery.is_none() && b.bumped() {
            // Turn away from the bumped side; both bumpers: the way the sensor policy would turn.
            let left = b.bumpers & BaseState::BUMP_LEFT != 0;
            let right = b.bumpers & BaseState::BUMP_RIGHT != 0;
            let turn_sign = match (left, right) {
                (true, false) => -1.0,
                (false, true) => 1.0,
                _ if sensor.omega < 0.0 => -1.0,
                _ => 1.0,
            };
            self.recovery = Some(Recovery::Reverse { from: (b.x_m, b.y_m), turn_sign, frames: 0 });
        }
        loop {
            match self.recovery? {
                Recovery::Reverse { from, turn_sign, frames } => {
                    let moved = (b.x_m - from.0).hypot(b.y_m - from.1);
                    if moved < r.reverse_m && frames < r.max_phase_frames {
                        self.recovery =
                            Some(Recovery::Reverse { from, turn_sign, frames: frames + 1 });
                        return Some([r.reverse_mps / V_SCALE_MPS, 0.0]);
                    }
                    self.recovery =
                        Some(Recovery::Turn { from_theta: b.theta_rad, turn_sign, frames: 0 });
                }
                Recovery::Turn { from_theta, turn_sign, frames } => {
                    let turned = (b.theta_rad - from_theta + std::f64::consts::PI)
                        .rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI;
                    if turned.abs() < r.turn_rad && frames < r.max_phase_frames {
                        self.recovery =
                            Some(Recovery::Turn { from_theta, turn_sign, frames: frames + 1 });
                        return Some([0.0, turn_sign * r.turn_radps / OMEGA_SCALE_RADPS]);
                    }
                    self.recovery = None;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A net that always answers the same: the arbitration is tested against known numbers (the
    /// real networks run through this step in ms3l-learn's and the inference process's tests).
    #[derive(Debug)]
    struct FixedNet {
        action: Action,
        p_record: f32,
    }

    impl Networks for FixedNet {
        fn input_side(&self) -> usize {
            32
        }
        fn act_on_image(&self, hwc: &[u8]) -> Result<(Action, f32), NetError> {
            if hwc.len() != 32 * 32 * 3 {
                return Err(format!("{} bytes for a 32² input", hwc.len()).into());
            }
            Ok((self.action, self.p_record))
        }
    }

    struct Frame {
        rgb: Vec<u8>,
        depth: Vec<f32>,
    }

    fn frame(depth_m: f32) -> Frame {
        Frame { rgb: vec![120; 64 * 48 * 3], depth: vec![depth_m; 64 * 48] }
    }

    fn obs<'a>(f: &'a Frame, human: Option<Action>, base: BaseState) -> Observation<'a> {
        Observation {
            rgb: &f.rgb,
            rgb_size: (64, 48),
            rgb_stride: 64 * 3,
            depth: &f.depth,
            depth_size: (64, 48),
            sonar: (None, None),
            human,
            takeover: false,
            base,
        }
    }

    const NET_ACTION: Action = [0.3, -0.2];

    fn policy() -> FixedNet {
        FixedNet { action: NET_ACTION, p_record: 0.6 }
    }

    fn config(beta: f32) -> ControlConfig {
        ControlConfig { beta, ..crate::profile::Profile::builtin("code").unwrap().control }
    }

    #[test]
    fn a_failing_net_is_an_error_of_the_step() {
        #[derive(Debug)]
        struct Broken;
        impl Networks for Broken {
            fn input_side(&self) -> usize {
                16
            }
            fn act_on_image(&self, _: &[u8]) -> Result<(Action, f32), NetError> {
                Err("device lost".into())
            }
        }
        let f = frame(5.0);
        let mut c = Controller::new(config(0.99), ControlMode::Autonomous, Some(Broken));
        let e = c.step(&obs(&f, None, BaseState::default())).unwrap_err();
        assert!(matches!(e, ControlError::Nets(_)));
        assert_eq!(std::error::Error::source(&e).unwrap().to_string(), "device lost");
    }

    #[test]
    fn teleop_executes_and_records_the_human_and_stops_without_one() {
        let f = frame(5.0);
        let mut c = Controller::<FixedNet>::new(config(0.99), ControlMode::Teleop, None);
        let out = c.step(&obs(&f, Some([0.5, -0.25]), BaseState::default())).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Human);
        assert!((out.command.linear_mps - 0.25).abs() < 1e-6);
        assert!((out.command.angular_radps + 0.25 * 4.25).abs() < 1e-6);
        assert_eq!(out.record, Some(([0.5, -0.25], LabelSource::Human)));
        assert_eq!(out.decision.label(), Some([0.5, -0.25]));
        assert_eq!(out.decision.label_source(), Ok(LabelOrigin::Human));
        assert_eq!(c.net_input().len(), 128 * 128 * 3);
        let out = c.step(&obs(&f, None, BaseState::default())).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Stop);
        assert_eq!((out.command.linear_mps, out.command.angular_radps), (0.0, 0.0));
        assert!(out.record.is_none());
    }

    #[test]
    fn a_kept_step_becomes_a_dataset_record_and_modes_have_names() {
        let f = frame(5.0);
        let mut c = Controller::<FixedNet>::new(config(0.99), ControlMode::Teleop, None);
        let out = c.step(&obs(&f, Some([0.5, -0.25]), BaseState::default())).unwrap();
        let r = out.sample_record(7, 99, (Some(1.2), None)).unwrap();
        assert_eq!((r.frame_seq, r.stamp_ns, r.mode.as_str()), (7, 99, "teleop"));
        assert_eq!((r.label, r.label_source), ([0.5, -0.25], LabelSource::Human));
        assert_eq!(r.human, Some([0.5, -0.25]));
        assert_eq!((r.executed_source.as_str(), r.nav, r.p_record), ("human", None, None));
        assert_eq!(r.sensor_state, "DepthForward");
        assert_eq!(r.sonar_m, [Some(1.2), None]);
        let stopped = c.step(&obs(&f, None, BaseState::default())).unwrap();
        assert!(stopped.sample_record(8, 100, (None, None)).is_none());
        for m in ControlMode::ALL {
            assert_eq!(m.as_str().parse::<ControlMode>(), Ok(*m));
        }
        assert!("manual".parse::<ControlMode>().unwrap_err().contains("manual"));
    }

    #[test]
    fn an_observation_that_lies_about_its_size_is_an_error() {
        let f = frame(5.0);
        let mut c = Controller::<FixedNet>::new(config(0.99), ControlMode::Sensor, None);
        let mut o = obs(&f, None, BaseState::default());
        o.rgb_size = (65, 48);
        let e = c.step(&o).unwrap_err().to_string();
        assert!(e.contains("RGB 65×48"), "{e}");
        let mut o = obs(&f, None, BaseState::default());
        o.depth_size = (64, 49);
        assert!(c.step(&o).unwrap_err().to_string().contains("depth 64×49"));
        assert!(c.step(&obs(&f, None, BaseState::default())).is_ok());
    }

    #[test]
    fn skipping_the_sensor_policy_where_it_cannot_matter_changes_no_command() {
        // Near depth makes π_s turn, so a recovery's tie-break on a double bump depends on it.
        let f = frame(0.5);
        let both = BaseState {
            bumpers: BaseState::BUMP_LEFT | BaseState::BUMP_RIGHT,
            ..BaseState::default()
        };
        let left = BaseState { bumpers: BaseState::BUMP_LEFT, ..BaseState::default() };
        let mut bases = vec![BaseState::default(); 3];
        bases.push(both);
        bases.extend(vec![BaseState::default(); 100]);
        bases.push(left);
        bases.extend(vec![BaseState::default(); 100]);
        bases.push(both);
        for mode in [ControlMode::Autonomous, ControlMode::Dagger, ControlMode::Teleop] {
            let mut full = Controller::new(config(0.99), mode, Some(policy()));
            let mut lazy = Controller::new(config(0.99), mode, Some(policy()));
            let mut skipped = 0;
            for (k, base) in bases.iter().enumerate() {
                let human = Some([0.4, 0.1]);
                let matters = lazy.sensor_matters(base);
                let fresh_double_bump = mode != ControlMode::Teleop && base.bumpers == both.bumpers;
                assert_eq!(matters, fresh_double_bump, "{mode:?} frame {k}");
                skipped += usize::from(!matters);
                let a = full.step(&obs(&f, human, *base)).unwrap();
                let b = lazy.step_without_sensor(&obs(&f, human, *base)).unwrap();
                assert_eq!(a.command, b.command, "{mode:?} frame {k}");
                assert_eq!(a.record, b.record, "{mode:?} frame {k}");
                assert_eq!(b.sensor.omega.is_nan(), !matters);
            }
            assert!(skipped >= bases.len() - 2, "{mode:?}: {skipped}");
        }
        // Where π_s drives or labels it always runs.
        for mode in [ControlMode::Sensor, ControlMode::SelfSupervised] {
            let c = Controller::new(config(0.99), mode, Some(policy()));
            assert!(c.sensor_matters(&BaseState::default()), "{mode:?}");
        }
        let c = Controller::<FixedNet>::new(config(0.99), ControlMode::Autonomous, None);
        assert!(c.sensor_matters(&BaseState::default()), "without networks π_s drives");
    }

    #[test]
    fn sensor_mode_executes_the_fsm() {
        let f = frame(5.0);
        let mut c = Controller::new(config(0.99), ControlMode::Sensor, Some(policy()));
        let out = c.step(&obs(&f, None, BaseState::default())).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Sensor);
        assert_eq!(
            [out.decision.executed_v, out.decision.executed_omega],
            [out.sensor.v, out.sensor.omega]
        );
        assert!(out.decision.flags & PolicyDecision::HAS_NAV != 0);
        assert!(out.record.is_none());
    }

    #[test]
    fn self_supervised_records_with_the_sensor_label_exactly_when_p_exceeds_beta() {
        let f = frame(5.0);
        let mut c = Controller::new(config(0.99), ControlMode::Autonomous, Some(policy()));
        let out = c.step(&obs(&f, None, BaseState::default())).unwrap();
        let p = out.decision.p_record;
        assert_eq!(p, 0.6);
        assert_eq!([out.decision.nav_v, out.decision.nav_omega], NET_ACTION);
        assert_eq!(c.net_input().len(), 32 * 32 * 3, "the input is the net's size");
        c.set_mode(ControlMode::SelfSupervised);
        for (beta, recorded) in [(p - 0.01, true), (p + 0.01, false)] {
            c.config.beta = beta;
            let out = c.step(&obs(&f, None, BaseState::default())).unwrap();
            assert_eq!(out.command.source().unwrap(), CommandSource::Nav);
            assert!((out.command.linear_mps - NET_ACTION[0] * V_SCALE_MPS).abs() < 1e-6);
            assert!((out.command.angular_radps - NET_ACTION[1] * OMEGA_SCALE_RADPS).abs() < 1e-6);
            assert_eq!(out.record.is_some(), recorded, "beta {beta} p {p}");
            if let Some((label, source)) = out.record {
                assert_eq!(source, LabelSource::Sensor);
                assert_eq!(label, [out.sensor.v, out.sensor.omega]);
            }
            // The published decision says the same, and nothing when the frame is not kept.
            assert_eq!(out.decision.label(), out.record.map(|(l, _)| l));
            let origin = if recorded { LabelOrigin::Sensor } else { LabelOrigin::None };
            assert_eq!(out.decision.label_source(), Ok(origin));
            let e = out.decision.deviation;
            let want = deviation(
                &config(beta).deviation,
                [out.decision.nav_v, out.decision.nav_omega],
                None,
                [out.sensor.v, out.sensor.omega],
            );
            assert_eq!(e, want);
            assert_eq!(
                out.decision.flags & PolicyDecision::EPSILON != 0,
                e > config(beta).deviation.tau
            );
        }
    }

    #[test]
    fn dagger_drives_the_net_and_records_the_expert() {
        let f = frame(5.0);
        let mut c = Controller::new(config(0.99), ControlMode::Dagger, Some(policy()));
        let out = c.step(&obs(&f, Some([1.0, 0.1]), BaseState::default())).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Nav);
        assert_eq!(out.record, Some(([1.0, 0.1], LabelSource::Human)));
        let mut auto = Controller::new(config(0.0), ControlMode::Autonomous, Some(policy()));
        assert!(
            auto.step(&obs(&f, Some([1.0, 0.1]), BaseState::default())).unwrap().record.is_none()
        );
    }

    #[test]
    fn a_bump_backs_off_then_turns_away_then_hands_back() {
        let f = frame(5.0);
        let mut c = Controller::new(config(0.99), ControlMode::Autonomous, Some(policy()));
        let mut base = BaseState { bumpers: BaseState::BUMP_LEFT, ..Default::default() };
        let out = c.step(&obs(&f, None, base)).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Recovery);
        assert!(out.command.linear_mps < 0.0);
        // Moved back 2 cm: now it turns right (away from the left bumper).
        base.bumpers = 0;
        base.x_m = -0.02;
        let out = c.step(&obs(&f, None, base)).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Recovery);
        assert!(out.command.angular_radps < 0.0 && out.command.linear_mps == 0.0);
        base.theta_rad = -0.5; // beyond π/8
        let out = c.step(&obs(&f, None, base)).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Nav);
    }

    #[test]
    fn a_pinned_robot_gives_up_recovery_and_takeover_beats_recovery() {
        let f = frame(5.0);
        let pinned = BaseState { bumpers: BaseState::BUMP_RIGHT, ..Default::default() };
        let limit = config(0.99).recovery.max_phase_frames as usize;
        // The odometry never moves: reverse for the limit, then turn for the limit, then hand back.
        let mut c = Controller::new(config(0.99), ControlMode::Autonomous, Some(policy()));
        c.step(&obs(&f, None, pinned)).unwrap();
        let mut reversing = 1;
        let mut turning = 0;
        loop {
            let out = c.step(&obs(&f, None, BaseState { bumpers: 0, ..pinned })).unwrap();
            match out.command.source().unwrap() {
                CommandSource::Recovery if out.command.linear_mps < 0.0 => reversing += 1,
                CommandSource::Recovery => turning += 1,
                _ => break,
            }
            assert!(reversing + turning <= 2 * limit + 2, "recovery never ends");
        }
        assert_eq!((reversing, turning), (limit, limit));
        // A bump starts recovery; the human holding take-over gets the robot at once.
        let mut c = Controller::new(config(0.99), ControlMode::Autonomous, Some(policy()));
        assert_eq!(
            c.step(&obs(&f, None, pinned)).unwrap().command.source().unwrap(),
            CommandSource::Recovery
        );
        let mut o = obs(&f, Some([0.1, 0.0]), BaseState::default());
        o.takeover = true;
        assert_eq!(c.step(&o).unwrap().command.source().unwrap(), CommandSource::Human);
        o.takeover = false;
        o.human = None;
        assert_eq!(
            c.step(&o).unwrap().command.source().unwrap(),
            CommandSource::Nav,
            "recovery was cancelled"
        );
    }

    #[test]
    fn takeover_hands_the_robot_to_the_human() {
        let f = frame(5.0);
        let mut c = Controller::new(config(0.0), ControlMode::SelfSupervised, Some(policy()));
        let mut o = obs(&f, Some([0.2, 0.3]), BaseState::default());
        o.takeover = true;
        let out = c.step(&o).unwrap();
        assert_eq!(out.command.source().unwrap(), CommandSource::Human);
        assert_eq!(out.record, Some(([0.2, 0.3], LabelSource::Human)));
    }
}

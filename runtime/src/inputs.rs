//! Topic → observation adapters: the newest sonar, base state and tele-op command, each checked for
//! age against the camera frame being decided on, and the gamepad's buttons turned into what the
//! control step and the inference process act on (take-over, e-stop, record toggle, mode cycling).
//!
//! Ages are measured on the frame's clock: simulated time when both the frame and the reading come
//! from the simulator (so a lockstep run slower than real time does not age its readings), else
//! the CLOCK_MONOTONIC birth stamps. A reading slightly after the frame counts as age 0; one more
//! than its limit ahead (the simulator's clock restarted with a new episode) is no reading.

use ms3l_schemas::limits::create2;
use ms3l_schemas::{BaseState, ControlMode, Header, TeleopCmd, UltrasonicRanges};

use crate::freshness::Latest;

/// How old each input may be when a frame is decided on (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MaxAges {
    /// Tele-op command: the base driver's own command timeout (250 ms), so a gamepad that stopped
    /// publishing cannot keep driving.
    pub teleop_ns: u64,
    /// Sonar: an HC-SR04 pair alternating at 30 ms each reports every ~60–100 ms; 500 ms is several
    /// missed readings.
    pub sonar_ns: u64,
    /// Base state: the Create 2 streams every 15 ms; 250 ms is many missed packets.
    pub base_ns: u64,
}

impl Default for MaxAges {
    fn default() -> Self {
        Self { teleop_ns: create2::COMMAND_TIMEOUT_NS, sonar_ns: 500_000_000, base_ns: 250_000_000 }
    }
}

/// The clock a sample is aged on: simulated time when simulated, else its birth stamp.
fn clock(h: &Header, simulated: bool) -> u64 {
    if simulated { h.sim_time_ns } else { h.stamp_ns }
}

/// The inputs of one frame, ready for the control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameInputs {
    /// Left and right sonar (m); `None` = no echo, fault, or no fresh reading.
    pub sonar: (Option<f32>, Option<f32>),
    /// The human's normalised (v, ω) while the dead-man is held and the command is fresh: the
    /// gamepad's, else the external source's (`teleop/external`).
    pub human: Option<[f32; 2]>,
    /// `human` came from the external source (ROS 2's `/cmd_vel`), not the gamepad.
    pub human_external: bool,
    /// The take-over button is held (on a fresh command).
    pub takeover: bool,
    /// The e-stop button is held (on a fresh command, of the gamepad or the external source):
    /// the base must stop.
    pub estop: bool,
    /// The newest fresh base state; zeroed (no bump) when stale.
    pub base: BaseState,
    /// Which inputs were stale or absent: `STALE_TELEOP | STALE_SONAR | STALE_BASE`.
    pub stale: u8,
}

impl FrameInputs {
    /// No fresh tele-op command.
    pub const STALE_TELEOP: u8 = 1 << 0;
    /// No fresh sonar reading.
    pub const STALE_SONAR: u8 = 1 << 1;
    /// No fresh base state.
    pub const STALE_BASE: u8 = 1 << 2;
}

/// Button presses since the last frame (rising edges, so a held button acts once).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Presses {
    /// The record button went down this many times.
    pub record: u32,
    /// The next-mode button went down this many times.
    pub mode_next: u32,
}

/// The latest reading of each input topic, and the button edges seen.
#[derive(Debug, Clone)]
pub struct Inputs {
    teleop: Latest<TeleopCmd>,
    external: Latest<TeleopCmd>,
    sonar: Latest<UltrasonicRanges>,
    base: Latest<BaseState>,
    simulated: (bool, bool, bool),
    external_simulated: bool,
    external_estop: bool,
    buttons: u32,
    presses: Presses,
}

impl Inputs {
    /// No readings yet.
    pub fn new(ages: MaxAges) -> Self {
        Self {
            teleop: Latest::new(ages.teleop_ns),
            external: Latest::new(ages.teleop_ns),
            sonar: Latest::new(ages.sonar_ns),
            base: Latest::new(ages.base_ns),
            simulated: (false, false, false),
            external_simulated: false,
            external_estop: false,
            buttons: 0,
            presses: Presses::default(),
        }
    }

    /// A `teleop/cmd` sample arrived.
    pub fn teleop(&mut self, h: &Header, cmd: TeleopCmd) {
        let rising = cmd.buttons & !self.buttons;
        if rising & TeleopCmd::BUTTON_RECORD != 0 {
            self.presses.record += 1;
        }
        if rising & TeleopCmd::BUTTON_MODE_NEXT != 0 {
            self.presses.mode_next += 1;
        }
        self.buttons = cmd.buttons;
        self.simulated.0 = h.sim_time_ns().is_some();
        self.teleop.update(cmd, clock(h, self.simulated.0));
    }

    /// A `teleop/external` sample arrived: sticks and e-stop only (its other buttons are not the
    /// gamepad's and do nothing). Its e-stop latches: it holds until a sample releases it, so a
    /// source that dies while it is set leaves the robot stopped.
    pub fn external(&mut self, h: &Header, cmd: TeleopCmd) {
        self.external_estop = cmd.buttons & TeleopCmd::BUTTON_ESTOP != 0;
        self.external_simulated = h.sim_time_ns().is_some();
        self.external.update(cmd, clock(h, self.external_simulated));
    }

    /// An `ultrasonic/ranges` sample arrived.
    pub fn sonar(&mut self, h: &Header, r: UltrasonicRanges) {
        self.simulated.1 = h.sim_time_ns().is_some();
        self.sonar.update(r, clock(h, self.simulated.1));
    }

    /// A `base/state` sample arrived.
    pub fn base(&mut self, h: &Header, s: BaseState) {
        self.simulated.2 = h.sim_time_ns().is_some();
        self.base.update(s, clock(h, self.simulated.2));
    }

    /// Button presses since the last call.
    pub fn take_presses(&mut self) -> Presses {
        std::mem::take(&mut self.presses)
    }

    /// The inputs for the camera frame with header `frame`. A sonar status out of range counts as
    /// a fault (no reading), never as a panic.
    pub fn for_frame(&self, frame: &Header) -> FrameInputs {
        let frame_sim = frame.sim_time_ns().is_some();
        // A reading is aged on the frame's clock when both share it, else on the birth stamps.
        let now = |sim: bool| if sim && frame_sim { frame.sim_time_ns } else { frame.stamp_ns };
        let mut stale = 0;
        let teleop = self.teleop.get(now(self.simulated.0)).copied();
        if teleop.is_none() {
            stale |= FrameInputs::STALE_TELEOP;
        }
        let sonar = match self.sonar.get(now(self.simulated.1)) {
            Some(r) => (r.left().ok().flatten(), r.right().ok().flatten()),
            None => {
                stale |= FrameInputs::STALE_SONAR;
                (None, None)
            }
        };
        let base = match self.base.get(now(self.simulated.2)) {
            Some(s) => *s,
            None => {
                stale |= FrameInputs::STALE_BASE;
                BaseState::default()
            }
        };
        let held = |bit| teleop.is_some_and(|t| t.buttons & bit != 0);
        let external = self.external.get(now(self.external_simulated)).copied();
        let sticks =
            |t: Option<TeleopCmd>| t.filter(TeleopCmd::deadman_held).map(|t| [t.linear, t.angular]);
        // The gamepad in hand wins; the external source drives only while it is let go.
        let (human, human_external) = match (sticks(teleop), sticks(external)) {
            (Some(h), _) => (Some(h), false),
            (None, Some(e)) => (Some(e), true),
            (None, None) => (None, false),
        };
        FrameInputs {
            sonar,
            human,
            human_external,
            // Take-over hands the robot to the gamepad's sticks, never to the external source.
            takeover: held(TeleopCmd::BUTTON_TAKEOVER) && !human_external,
            estop: held(TeleopCmd::BUTTON_ESTOP) || self.external_estop,
            base,
            stale,
        }
    }
}

/// The mode after the gamepad's next-mode button: teleop → self-supervised → autonomous → sensor
/// → dagger → teleop.
pub fn next_mode(mode: ControlMode) -> ControlMode {
    let all = ControlMode::ALL;
    let i = all.iter().position(|m| *m == mode).unwrap_or(0);
    all[(i + 1) % all.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn at(stamp_ns: u64) -> Header {
        Header { stamp_ns, ..Default::default() }
    }

    fn sim_at(stamp_ns: u64, sim_time_ns: u64) -> Header {
        Header { stamp_ns, sim_time_ns, flags: Header::SIMULATED, ..Default::default() }
    }

    fn stick(v: f32, w: f32, deadman: bool, buttons: u32) -> TeleopCmd {
        TeleopCmd { linear: v, angular: w, buttons, deadman: deadman as u8, _pad: [0; 3] }
    }

    #[test]
    fn a_stale_gamepad_is_no_command_and_a_stale_sonar_no_reading() {
        let mut inputs = Inputs::new(MaxAges::default());
        assert_eq!(inputs.for_frame(&at(0)).stale, 0b111);
        inputs.teleop(&at(1000 * MS), stick(0.5, -0.2, true, 0));
        let mut r = UltrasonicRanges { left_m: 1.0, right_m: f32::NAN, ..Default::default() };
        r.right_status = ms3l_schemas::RangeStatus::NoEcho.raw();
        inputs.sonar(&at(1000 * MS), r);
        let fresh = inputs.for_frame(&at(1100 * MS));
        assert_eq!(fresh.human, Some([0.5, -0.2]));
        assert_eq!(fresh.sonar, (Some(1.0), None));
        assert_eq!(fresh.stale, FrameInputs::STALE_BASE);
        // 250 ms is the limit for the gamepad, 500 ms for the sonar.
        let later = inputs.for_frame(&at(1251 * MS));
        assert_eq!((later.human, later.stale & FrameInputs::STALE_TELEOP != 0), (None, true));
        assert_eq!(later.sonar, (Some(1.0), None));
        assert_eq!(inputs.for_frame(&at(1501 * MS)).sonar, (None, None));
    }

    #[test]
    fn the_external_source_drives_only_while_the_gamepad_is_let_go_and_its_e_stop_counts() {
        let mut inputs = Inputs::new(MaxAges::default());
        inputs.external(&at(0), stick(0.4, 0.1, true, 0));
        let f = inputs.for_frame(&at(MS));
        assert_eq!((f.human, f.human_external), (Some([0.4, 0.1]), true));
        inputs.teleop(&at(2 * MS), stick(-0.2, 0.0, true, 0));
        let f = inputs.for_frame(&at(3 * MS));
        assert_eq!((f.human, f.human_external), (Some([-0.2, 0.0]), false), "the gamepad wins");
        inputs.teleop(&at(4 * MS), stick(0.0, 0.0, false, 0));
        assert!(inputs.for_frame(&at(5 * MS)).human_external, "gamepad let go");
        // Stale after 250 ms, as the gamepad; its mode button is not the gamepad's.
        assert_eq!(inputs.for_frame(&at(251 * MS)).human, None);
        inputs.external(
            &at(300 * MS),
            stick(0.0, 0.0, false, TeleopCmd::BUTTON_ESTOP | TeleopCmd::BUTTON_MODE_NEXT),
        );
        let f = inputs.for_frame(&at(301 * MS));
        assert!(f.estop && f.human.is_none());
        assert_eq!(inputs.take_presses(), Presses::default());
    }

    #[test]
    fn the_deadman_gates_the_sticks_and_buttons_act_on_their_edges() {
        let mut inputs = Inputs::new(MaxAges::default());
        inputs.teleop(&at(0), stick(1.0, 0.0, false, TeleopCmd::BUTTON_ESTOP));
        let f = inputs.for_frame(&at(MS));
        assert_eq!((f.human, f.estop, f.takeover), (None, true, false));
        // Held for three samples, pressed once; released and pressed again, twice.
        for _ in 0..3 {
            inputs.teleop(&at(2 * MS), stick(0.0, 0.0, true, TeleopCmd::BUTTON_MODE_NEXT));
        }
        assert_eq!(inputs.take_presses(), Presses { record: 0, mode_next: 1 });
        assert_eq!(inputs.take_presses(), Presses::default());
        inputs.teleop(&at(3 * MS), stick(0.0, 0.0, true, 0));
        inputs.teleop(&at(4 * MS), stick(0.0, 0.0, true, TeleopCmd::BUTTON_RECORD));
        inputs.teleop(&at(5 * MS), stick(0.0, 0.0, true, 0));
        inputs.teleop(&at(6 * MS), stick(0.0, 0.0, true, TeleopCmd::BUTTON_RECORD));
        assert_eq!(inputs.take_presses().record, 2);
        inputs.teleop(&at(7 * MS), stick(0.3, 0.1, true, TeleopCmd::BUTTON_TAKEOVER));
        let f = inputs.for_frame(&at(8 * MS));
        assert_eq!((f.human, f.takeover, f.estop), (Some([0.3, 0.1]), true, false));
    }

    #[test]
    fn simulated_readings_age_on_simulated_time() {
        let mut inputs = Inputs::new(MaxAges::default());
        // Lockstep slower than real time: 2 s of wall clock but 100 ms of simulated time.
        inputs.sonar(&sim_at(0, 1000 * MS), UltrasonicRanges { left_m: 2.0, ..Default::default() });
        let frame = sim_at(2000 * MS, 1100 * MS);
        assert_eq!(inputs.for_frame(&frame).sonar.0, Some(2.0));
        assert_eq!(inputs.for_frame(&sim_at(0, 1600 * MS)).sonar.0, None);
        // A real frame ages a simulated reading by the birth stamps.
        assert_eq!(inputs.for_frame(&at(2000 * MS)).sonar.0, None);
    }

    #[test]
    fn the_mode_button_cycles_through_every_mode() {
        let mut m = ControlMode::Teleop;
        let mut seen = vec![m];
        for _ in 0..ControlMode::ALL.len() - 1 {
            m = next_mode(m);
            seen.push(m);
        }
        assert_eq!(seen, ControlMode::ALL);
        assert_eq!(next_mode(m), ControlMode::Teleop);
    }
}

//! The base driver's logic without I/O, on an injected clock (ns): what to send the robot and
//! what to publish, given the commands, the gamepad's e-stop and the bytes the robot streamed.
//! The `ms3l-base` process only moves bytes between this, the serial port and shared memory.
//!
//! Safety rules (the Open Interface's Safe mode and its lack of a command watchdog):
//! * the wheels get zero until the first `base/cmd`, and again when none arrived for the command
//!   timeout (the OI has no watchdog of its own: the last Drive Direct keeps executing);
//! * zero while the e-stop is held, whatever `base/cmd` says (held until a gamepad message
//!   without it arrives, so a vanished gamepad does not release it);
//! * a Safe-mode trip (the stream reports Passive after Safe was seen) is reported once and not
//!   fought: the driver does not send Safe again until the cause is gone (no wheel drop, no cliff)
//!   and the e-stop is pressed and released, a deliberate human act;
//! * shutdown: zero wheels, then Passive (128), then Stop (173), as libcreate does, so the robot
//!   does not stay in Safe mode (where it neither sleeps nor charges).

use super::odometry::Odometry;
use super::oi::{self, opcode};
use super::stream::{SensorFrame, StreamError, StreamParser};
use ms3l_schemas::{BaseCmd, BaseState, OiMode};

/// Packets the driver streams (Open Interface spec, sensor packets): bumps and wheel drops, the four cliffs,
/// charging state, battery voltage / current / temperature / charge / capacity, OI mode,
/// requested right / left velocity, both encoders, light bumper, stasis: 50-byte frames every
/// 15 ms, 29 % of 115200 baud.
pub const STREAM_IDS: [u8; 18] =
    [7, 9, 10, 11, 12, 21, 22, 23, 24, 25, 26, 35, 41, 42, 43, 44, 45, 58];

/// The bytes that end a session: wheels stopped, Passive, then Stop.
pub const SHUTDOWN_BYTES: [u8; 7] = [opcode::DRIVE_DIRECT, 0, 0, 0, 0, opcode::START, opcode::STOP];

/// Settings of the driver.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    /// Full mode instead of Safe (no cliff / wheel-drop reaction by the robot: for a test stand).
    pub full_mode: bool,
    /// Zero velocity when no command arrived for this long (ns).
    pub command_timeout_ns: u64,
    /// The wheel command is sent again after this long even when unchanged (ns), so one lost
    /// byte cannot leave the robot on a stale command.
    pub resend_ns: u64,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            full_mode: false,
            command_timeout_ns: ms3l_schemas::limits::create2::COMMAND_TIMEOUT_NS,
            resend_ns: 100_000_000,
        }
    }
}

/// Where a command came from, for the latency trace.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommandMeta {
    /// The camera frame it was decided on (`base/cmd`'s source frame).
    pub frame_seq: Option<u64>,
    /// When it was published (`base/cmd`'s stamp, ns).
    pub stamp_ns: u64,
    /// When the driver received it (ns).
    pub received_ns: u64,
}

/// One Drive Direct the driver produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveWrite {
    /// When `tick` produced it (ns).
    pub at_ns: u64,
    /// The command it carries, when a new one caused it (else a resend, a stop or a hold).
    pub command: Option<CommandMeta>,
    /// Right wheel (mm/s).
    pub right_mmps: i16,
    /// Left wheel (mm/s).
    pub left_mmps: i16,
}

/// Why the wheels get zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hold {
    /// Commands are executed.
    None,
    /// No command since start-up (or since a reconnect).
    NoCommandYet,
    /// The last command is older than the timeout.
    Timeout,
    /// The gamepad's e-stop is held.
    EStop,
    /// The robot left Safe mode by itself (cliff, wheel drop, charger).
    SafeTrip,
}

/// Something the process should log (each is reported once per occurrence).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverEvent {
    /// The robot reported the mode the driver asked for.
    Armed(OiMode),
    /// Safe mode tripped; the bits say why (wheel drops, cliffs as in `BaseState`).
    SafeTrip {
        /// `BaseState::wheel_drops` bits when it tripped.
        wheel_drops: u8,
        /// `BaseState::cliffs` bits when it tripped.
        cliffs: u8,
    },
    /// The command watchdog stopped the wheels.
    Timeout,
    /// A bumper closed (the episode meter counts it).
    Bump,
}

/// The driver's state.
#[derive(Debug)]
pub struct BaseDriver {
    config: DriverConfig,
    parser: StreamParser,
    odometry: Odometry,
    command: Option<(u64, (i16, i16))>,
    estop: bool,
    tripped: bool,
    estop_seen_while_tripped: bool,
    armed: bool,
    sent: Option<(u64, (i16, i16))>,
    /// A command arrived since the last write: it is written at once, changed or not.
    fresh: Option<CommandMeta>,
    last_write: Option<DriveWrite>,
    timeout_reported: bool,
    state: BaseState,
    /// The poses of the last frames (receive time, x, y, θ), oldest first once full.
    recent: PoseWindow,
    meter: EpisodeMeter,
}

/// The last [`PoseWindow::LEN`] frames' poses: v and ω are taken across them on the robot's
/// clock (the OI sends a frame every 15 ms), not on the host's receive times, which jitter by
/// milliseconds on a USB serial link (one frame's speed read 0.32 m/s at a steady 0.25). Where the
/// receive times say frames were lost (their span is off the frames' by more than half), the
/// receive times are used.
#[derive(Debug, Clone, Copy, Default)]
struct PoseWindow {
    poses: [(u64, f64, f64, f64); PoseWindow::LEN],
    /// Poses held (≤ LEN).
    len: usize,
    /// Where the next pose goes.
    next: usize,
}

impl PoseWindow {
    /// 8 frames: 105 ms of a 15 ms stream.
    const LEN: usize = 8;
    /// The OI's stream period.
    const FRAME_NS: u64 = 15_000_000;

    /// Seconds between the oldest pose and one received at `now_ns`, `len` frames on.
    fn span_s(&self, then_ns: u64, now_ns: u64) -> f64 {
        let received = now_ns.saturating_sub(then_ns) as f64;
        let frames = (self.len as u64 * Self::FRAME_NS) as f64;
        let dt = if (0.5 * frames..=1.5 * frames).contains(&received) { frames } else { received };
        dt / 1e9
    }

    fn clear(&mut self) {
        self.len = 0;
        self.next = 0;
    }

    /// The oldest pose held.
    fn oldest(&self) -> Option<(u64, f64, f64, f64)> {
        match self.len {
            0 => None,
            n if n < Self::LEN => Some(self.poses[0]),
            _ => Some(self.poses[self.next]),
        }
    }

    fn push(&mut self, pose: (u64, f64, f64, f64)) {
        self.poses[self.next] = pose;
        self.next = (self.next + 1) % Self::LEN;
        self.len = (self.len + 1).min(Self::LEN);
    }
}

impl BaseDriver {
    /// A driver that has sent nothing yet; `now_ns` starts the first episode.
    pub fn new(config: DriverConfig, now_ns: u64) -> Result<Self, StreamError> {
        Ok(Self {
            config,
            parser: StreamParser::new(&STREAM_IDS)?,
            odometry: Odometry::default(),
            command: None,
            estop: false,
            tripped: false,
            estop_seen_while_tripped: false,
            armed: false,
            sent: None,
            fresh: None,
            last_write: None,
            timeout_reported: false,
            state: BaseState::default(),
            recent: PoseWindow::default(),
            meter: EpisodeMeter::new(now_ns),
        })
    }

    /// The bytes that (re)start a session on a freshly opened port: Start, Safe (or Full),
    /// zero wheels, the stream request. Forgets the previous port's partial frames and the
    /// encoder baseline (the robot may have been power-cycled), keeps the pose; the wheels stay
    /// at zero until a new command arrives.
    pub fn connect_bytes(&mut self) -> Vec<u8> {
        self.parser.reset();
        self.odometry.rebase();
        self.command = None;
        self.armed = false;
        self.sent = None;
        self.recent.clear();
        let mode = if self.config.full_mode { opcode::FULL } else { opcode::SAFE };
        let mut bytes = vec![opcode::START, mode];
        bytes.extend_from_slice(&oi::STOP_WHEELS);
        bytes.extend_from_slice(&oi::stream(&STREAM_IDS));
        bytes
    }

    /// A `base/cmd` arrived at `now_ns`.
    pub fn on_command(&mut self, now_ns: u64, cmd: &BaseCmd) {
        self.on_command_from(now_ns, cmd, CommandMeta::default());
    }

    /// A `base/cmd` arrived at `now_ns`, decided on camera frame `meta.frame_seq` and published at
    /// `meta.stamp_ns` (for the latency trace of the write it causes).
    pub fn on_command_from(&mut self, now_ns: u64, cmd: &BaseCmd, meta: CommandMeta) {
        let (left, right) = super::wheel_speeds_mps(cmd.linear_mps, cmd.angular_radps);
        let mm = |w: f32| (w * 1000.0).round() as i16;
        self.command = Some((now_ns, (mm(right), mm(left))));
        self.fresh = Some(CommandMeta { received_ns: now_ns, ..meta });
        self.timeout_reported = false;
    }

    /// The last Drive Direct `tick` produced and the command behind it (`None`: none yet).
    pub fn last_write(&self) -> Option<DriveWrite> {
        self.last_write
    }

    /// A gamepad message arrived: whether its e-stop button is held.
    pub fn on_estop(&mut self, held: bool) {
        if self.tripped && held {
            self.estop_seen_while_tripped = true;
        }
        self.estop = held;
    }

    /// Why the wheels are held at zero now (`Hold::None`: the last command is executed).
    pub fn hold(&self, now_ns: u64) -> Hold {
        if self.tripped {
            Hold::SafeTrip
        } else if self.estop {
            Hold::EStop
        } else {
            match self.command {
                None => Hold::NoCommandYet,
                Some((at, _)) if now_ns.saturating_sub(at) >= self.config.command_timeout_ns => {
                    Hold::Timeout
                }
                Some(_) => Hold::None,
            }
        }
    }

    /// The wheel speeds (right, left) in mm/s the robot should run now.
    pub fn wanted_mmps(&self, now_ns: u64) -> (i16, i16) {
        match (self.hold(now_ns), self.command) {
            (Hold::None, Some((_, w))) => w,
            _ => (0, 0),
        }
    }

    /// Appends what must be written now (a changed or due wheel command, a re-arm) to `out`;
    /// returns an event to log, if any.
    pub fn tick(&mut self, now_ns: u64, out: &mut Vec<u8>) -> Option<DriverEvent> {
        let mut event = None;
        if self.tripped && self.estop_seen_while_tripped && !self.estop && self.cause_cleared() {
            // The human acknowledged the trip with the e-stop and the cause is gone: re-arm.
            self.tripped = false;
            self.estop_seen_while_tripped = false;
            self.armed = false;
            out.push(if self.config.full_mode { opcode::FULL } else { opcode::SAFE });
            self.sent = None;
        }
        let hold = self.hold(now_ns);
        if hold == Hold::Timeout && !self.timeout_reported {
            self.timeout_reported = true;
            event = Some(DriverEvent::Timeout);
        }
        let want = self.wanted_mmps(now_ns);
        // In Passive the robot ignores Drive Direct; sending it anyway is harmless and keeps
        // the byte stream the same in every mode. Each new command is written at once (a
        // command per camera frame is a few bytes at 115200 baud), so its latency is one write.
        let fresh = self.fresh.take();
        let due = fresh.is_some()
            || match self.sent {
                None => true,
                Some((at, w)) => w != want || now_ns.saturating_sub(at) >= self.config.resend_ns,
            };
        if due {
            out.extend_from_slice(&oi::drive_direct_mmps(i32::from(want.0), i32::from(want.1)));
            self.sent = Some((now_ns, want));
            self.last_write = Some(DriveWrite {
                at_ns: now_ns,
                command: fresh,
                right_mmps: want.0,
                left_mmps: want.1,
            });
        }
        event
    }

    /// When `tick` next has something to do (ns): the watchdog's expiry or the next resend.
    pub fn next_deadline_ns(&self, now_ns: u64) -> u64 {
        let resend = self.sent.map_or(now_ns, |(at, _)| at + self.config.resend_ns);
        match (self.hold(now_ns), self.command) {
            (Hold::None, Some((at, _))) => resend.min(at + self.config.command_timeout_ns),
            _ => resend,
        }
    }

    fn cause_cleared(&self) -> bool {
        self.state.wheel_drops == 0 && self.state.cliffs == 0
    }

    /// Bytes read from the port at `now_ns`. `on_state` gets each decoded frame's `BaseState`
    /// (at the stream rate), `on_event` what is worth logging.
    pub fn on_bytes(
        &mut self,
        now_ns: u64,
        bytes: &[u8],
        mut on_state: impl FnMut(&BaseState),
        mut on_event: impl FnMut(DriverEvent),
    ) {
        // The parser is moved out for the call so the frame handler may borrow the rest.
        let mut parser = std::mem::take(&mut self.parser);
        parser.push(bytes, |frame| {
            for event in self.on_frame(now_ns, frame) {
                on_event(event);
            }
            on_state(&self.state);
        });
        self.parser = parser;
    }

    fn on_frame(&mut self, now_ns: u64, f: &SensorFrame) -> impl Iterator<Item = DriverEvent> {
        let get = |id: u8| f.get(id).unwrap_or(0);
        let s = &mut self.state;
        let bumps_drops = get(7) as u8;
        s.bumpers = bumps_drops & 0b11;
        s.wheel_drops = (bumps_drops >> 2) & 0b11;
        s.cliffs = [9, 10, 11, 12]
            .iter()
            .enumerate()
            .fold(0u8, |acc, (bit, &id)| acc | (u8::from(get(id) != 0) << bit));
        s.charging_state = get(21) as u8;
        s.battery_mv = get(22) as u16;
        s.battery_current_ma = get(23) as i16;
        s.battery_temp_c = get(24) as i8;
        s.battery_charge_mah = get(25) as u16;
        s.battery_capacity_mah = get(26) as u16;
        s.oi_mode = get(35) as u8;
        s.requested_right_mmps = get(41) as i16;
        s.requested_left_mmps = get(42) as i16;
        s.left_encoder_counts = get(43) as u16;
        s.right_encoder_counts = get(44) as u16;
        s.light_bumper = get(45) as u8;
        s.stasis = get(58) as u8;
        self.odometry.update(
            (get(43) as i16, get(44) as i16),
            (s.requested_left_mmps, s.requested_right_mmps),
        );
        let o = &self.odometry;
        if let Some((before, x0, y0, th0)) = self.recent.oldest() {
            let dt = self.recent.span_s(before, now_ns);
            if dt > 0.0 {
                let ds = ((o.x - x0).powi(2) + (o.y - y0).powi(2)).sqrt();
                let forward = (o.x - x0) * th0.cos() + (o.y - y0) * th0.sin();
                s.v_mps = (ds.copysign(forward) / dt) as f32;
                s.omega_radps = ((o.theta - th0) / dt) as f32;
            }
        }
        self.recent.push((now_ns, o.x, o.y, o.theta));
        (s.x_m, s.y_m, s.theta_rad) = (o.x, o.y, o.theta);

        let mut events = [None, None];
        let mode = OiMode::from_raw(s.oi_mode, "OI mode").ok();
        let asked = if self.config.full_mode { OiMode::Full } else { OiMode::Safe };
        if !self.armed && mode == Some(asked) {
            self.armed = true;
            events[0] = Some(DriverEvent::Armed(asked));
        } else if self.armed && !self.tripped && mode == Some(OiMode::Passive) {
            self.tripped = true;
            self.estop_seen_while_tripped = false;
            events[0] =
                Some(DriverEvent::SafeTrip { wheel_drops: s.wheel_drops, cliffs: s.cliffs });
        }
        if self.meter.observe(now_ns, self.odometry.distance, s.bumped()) {
            events[1] = Some(DriverEvent::Bump);
        }
        events.into_iter().flatten()
    }

    /// The last published state.
    pub fn state(&self) -> &BaseState {
        &self.state
    }

    /// The stream parser's counters.
    pub fn stream_stats(&self) -> super::stream::StreamStats {
        self.parser.stats()
    }

    /// Metrics of the episode so far.
    pub fn metrics(&self, now_ns: u64) -> EpisodeMetrics {
        self.meter.metrics(now_ns, self.odometry.distance)
    }

    /// Starts a new episode at `now_ns` (the path length counts from here).
    pub fn start_episode(&mut self, now_ns: u64) {
        self.meter = EpisodeMeter::new(now_ns);
        self.meter.start_distance = self.odometry.distance;
    }
}

/// The paper's metrics of one episode on the robot, as the simulator reports them (same names):
/// from odometry and the bumpers.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EpisodeMetrics {
    /// Odometry path length (m).
    pub travelled_m: f64,
    /// Seconds until the first bump, capped at 250 s.
    pub time_to_first_collision_s: f64,
    /// Path length until the first bump (m) within the cap (all of it without a bump).
    pub distance_to_first_collision_m: f64,
    /// Bumps (contacts closer together than 0.5 s count once).
    pub collisions: u32,
    /// Episode time so far (s).
    pub time_s: f64,
}

/// The paper's evaluation cap (s).
const CAP_NS: u64 = 250_000_000_000;
/// Contacts closer together than this count as one collision (as the simulator counts them).
const MERGE_NS: u64 = 500_000_000;

#[derive(Debug, Clone)]
struct EpisodeMeter {
    start_ns: u64,
    start_distance: f64,
    first: Option<(u64, f64)>,
    at_cap: Option<f64>,
    collisions: u32,
    in_contact: bool,
    contact_end_ns: Option<u64>,
}

impl EpisodeMeter {
    fn new(now_ns: u64) -> Self {
        Self {
            start_ns: now_ns,
            start_distance: 0.0,
            first: None,
            at_cap: None,
            collisions: 0,
            in_contact: false,
            contact_end_ns: None,
        }
    }

    /// One reading; returns whether a new collision was counted.
    fn observe(&mut self, now_ns: u64, distance: f64, bumped: bool) -> bool {
        let t = now_ns.saturating_sub(self.start_ns);
        let d = distance - self.start_distance;
        if self.at_cap.is_none() && t >= CAP_NS {
            self.at_cap = Some(d);
        }
        let mut new = false;
        if bumped && !self.in_contact {
            let merged = self.contact_end_ns.is_some_and(|end| now_ns - end < MERGE_NS);
            if !merged {
                self.collisions += 1;
                new = true;
                if self.first.is_none() {
                    self.first = Some((t, d));
                }
            }
        } else if !bumped && self.in_contact {
            self.contact_end_ns = Some(now_ns);
        }
        self.in_contact = bumped;
        new
    }

    fn metrics(&self, now_ns: u64, distance: f64) -> EpisodeMetrics {
        let t = now_ns.saturating_sub(self.start_ns);
        let travelled = distance - self.start_distance;
        let (first_ns, first_m) = match self.first {
            Some((t, m)) if t <= CAP_NS => (t, m),
            _ => (t.min(CAP_NS), self.at_cap.unwrap_or(travelled)),
        };
        EpisodeMetrics {
            travelled_m: travelled,
            time_to_first_collision_s: first_ns as f64 / 1e9,
            distance_to_first_collision_m: first_m,
            collisions: self.collisions,
            time_s: t as f64 / 1e9,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::emulator::{Emulator, Mode};
    use super::*;
    use ms3l_schemas::CommandSource;

    const MS: u64 = 1_000_000;

    /// The driver and the emulator on one injected clock, 1 ms per step.
    struct Bench {
        driver: BaseDriver,
        emu: Emulator,
        now: u64,
        states: Vec<BaseState>,
        events: Vec<DriverEvent>,
        /// Wheel commands the emulator executed: (time, right, left).
        executed: Vec<(u64, i16, i16)>,
    }

    impl Bench {
        fn new(config: DriverConfig) -> Self {
            let mut driver = BaseDriver::new(config, 0).unwrap();
            let mut emu = Emulator::new();
            emu.receive(&driver.connect_bytes());
            Self { driver, emu, now: 0, states: vec![], events: vec![], executed: vec![] }
        }

        fn run_ms(&mut self, ms: u64, mut each: impl FnMut(&mut BaseDriver, u64)) {
            for _ in 0..ms {
                self.now += MS;
                each(&mut self.driver, self.now);
                let mut out = vec![];
                if let Some(e) = self.driver.tick(self.now, &mut out) {
                    self.events.push(e);
                }
                let (now, executed) = (self.now, &mut self.executed);
                self.emu.receive_logged(&out, |cmd, e| {
                    if cmd[0] == opcode::DRIVE_DIRECT {
                        executed.push((now, e.requested_mmps.0, e.requested_mmps.1));
                    }
                });
                let mut back = vec![];
                self.emu.advance(0.001, &mut back);
                let (states, events) = (&mut self.states, &mut self.events);
                self.driver.on_bytes(self.now, &back, |s| states.push(*s), |e| events.push(e));
            }
        }
    }

    fn cmd(v: f32, w: f32) -> BaseCmd {
        BaseCmd::new(v, w, CommandSource::Nav)
    }

    #[test]
    fn it_never_drives_on_its_own_and_the_watchdog_stops_after_250_ms() {
        let mut b = Bench::new(DriverConfig::default());
        b.run_ms(500, |_, _| {});
        assert_eq!(b.emu.mode, Mode::Safe);
        assert_eq!(b.emu.pose.0, 0.0, "moved before any command");
        assert!(b.executed.iter().all(|&(_, r, l)| (r, l) == (0, 0)));
        assert!(b.events.contains(&DriverEvent::Armed(OiMode::Safe)));
        // One command at t = 501 ms, then silence.
        let sent_at = b.now + MS;
        b.run_ms(1000, |d, now| {
            if now == sent_at {
                d.on_command(now, &cmd(0.2, 0.0));
            }
        });
        let moving: Vec<_> = b.executed.iter().filter(|e| e.0 >= sent_at).collect();
        assert_eq!((moving[0].0, moving[0].1, moving[0].2), (sent_at, 200, 200));
        let stop = moving.iter().find(|e| (e.1, e.2) == (0, 0)).unwrap();
        assert_eq!(stop.0 - sent_at, 250 * MS, "the watchdog fired at {} ms", stop.0 / MS);
        assert!(b.events.contains(&DriverEvent::Timeout));
        // 250 ms at 0.2 m/s, to the millisecond tick.
        assert!((b.emu.pose.0 - 0.05).abs() < 0.001, "{:?}", b.emu.pose);
        // Odometry in base/state agrees with the emulated body to the encoder count.
        let last = b.states.last().unwrap();
        assert!((last.x_m - b.emu.pose.0).abs() < 0.001, "{} vs {}", last.x_m, b.emu.pose.0);
        // The unchanged zero is re-sent every 100 ms, nothing more.
        let zeros_after = b.executed.iter().filter(|e| e.0 > stop.0).count();
        assert!((7..=8).contains(&zeros_after), "{zeros_after}");
    }

    #[test]
    fn the_estop_overrides_commands_and_a_safe_trip_is_not_fought() {
        let mut b = Bench::new(DriverConfig::default());
        b.run_ms(300, |d, now| d.on_command(now, &cmd(0.3, 0.0)));
        assert!(b.emu.pose.0 > 0.08);
        b.run_ms(200, |d, now| {
            d.on_estop(true);
            d.on_command(now, &cmd(0.3, 0.0));
        });
        assert_eq!(b.emu.requested_mmps, (0, 0));
        b.run_ms(50, |d, now| {
            d.on_estop(false);
            d.on_command(now, &cmd(0.3, 0.0));
        });
        assert_eq!(b.emu.requested_mmps, (300, 300));
        // A wheel drops: the OI stops and falls back to Passive; the driver reports and waits.
        b.emu.trip_safe_mode();
        b.run_ms(300, |d, now| d.on_command(now, &cmd(0.3, 0.0)));
        assert!(b.events.iter().any(|e| matches!(e, DriverEvent::SafeTrip { wheel_drops: 3, .. })));
        assert_eq!(b.emu.mode, Mode::Passive);
        assert_eq!(b.driver.hold(b.now), Hold::SafeTrip);
        // E-stop pressed and released while the wheel still hangs: still not re-armed.
        b.run_ms(20, |d, _| d.on_estop(true));
        b.run_ms(20, |d, _| d.on_estop(false));
        assert_eq!(b.emu.mode, Mode::Passive);
        // Wheels back on the floor, then press and release: Safe again, driving resumes.
        b.emu.bumps = 0;
        b.run_ms(30, |_, _| {});
        b.run_ms(20, |d, _| d.on_estop(true));
        b.run_ms(50, |d, now| {
            d.on_estop(false);
            d.on_command(now, &cmd(0.1, 0.0));
        });
        assert_eq!(b.emu.mode, Mode::Safe);
        assert_eq!(b.emu.requested_mmps, (100, 100));
    }

    #[test]
    fn episode_metrics_come_from_odometry_and_bumpers() {
        let mut b = Bench::new(DriverConfig::default());
        b.emu.wall_x_m = Some(0.3 + 0.17);
        b.run_ms(3000, |d, now| d.on_command(now, &cmd(0.2, 0.0)));
        let m = b.driver.metrics(b.now);
        // 0.3 m at 0.2 m/s: the bump at ≈ 1.5 s (within a stream period), at ≈ 0.3 m.
        assert!((m.time_to_first_collision_s - 1.5).abs() < 0.03, "{m:?}");
        assert!((m.distance_to_first_collision_m - 0.3).abs() < 0.005, "{m:?}");
        assert_eq!(m.collisions, 1);
        assert!(b.events.contains(&DriverEvent::Bump));
        // Back off and drive into it again: a second collision.
        b.run_ms(1000, |d, now| d.on_command(now, &cmd(-0.2, 0.0)));
        b.run_ms(1500, |d, now| d.on_command(now, &cmd(0.2, 0.0)));
        let m = b.driver.metrics(b.now);
        assert_eq!(m.collisions, 2);
        assert!((m.travelled_m - 0.7).abs() < 0.01, "{m:?}");
        assert_eq!(b.driver.stream_stats().bad_checksum, 0);
    }

    #[test]
    fn speed_is_steady_when_frames_arrive_in_bursts() {
        // The stream's bytes reach the driver in lumps at irregular times (a USB serial
        // adapter's latency timer, a busy host): 1–25 ms apart, pseudo-randomly.
        let mut b = Bench::new(DriverConfig::default());
        let mut pending = vec![];
        let mut speeds = vec![];
        for ms in 1..=1500u64 {
            b.now = ms * MS;
            b.driver.on_command(b.now, &cmd(0.25, 0.0));
            let mut out = vec![];
            b.driver.tick(b.now, &mut out);
            b.emu.receive(&out);
            b.emu.advance(0.001, &mut pending);
            let lump = (ms.wrapping_mul(2_654_435_761) >> 7) % 25 == 0 || ms % 25 == 0;
            if lump {
                let bytes = std::mem::take(&mut pending);
                b.driver.on_bytes(b.now, &bytes, |s| speeds.push((ms, s.v_mps)), |_| {});
            }
        }
        let steady: Vec<f32> = speeds.iter().filter(|(ms, _)| *ms > 600).map(|s| s.1).collect();
        assert!(steady.len() > 50, "{} states", steady.len());
        for v in &steady {
            assert!((v - 0.25).abs() < 0.01, "v {v} at a steady 0.25 m/s: {steady:?}");
        }
    }

    #[test]
    fn shutdown_stops_the_wheels_then_leaves_the_oi() {
        let mut emu = Emulator::new();
        let mut driver = BaseDriver::new(DriverConfig::default(), 0).unwrap();
        emu.receive(&driver.connect_bytes());
        driver.on_command(1, &cmd(0.3, 0.0));
        let mut out = vec![];
        driver.tick(1, &mut out);
        emu.receive(&out);
        assert_eq!(emu.requested_mmps, (300, 300));
        let mut modes = vec![];
        emu.receive_logged(&SHUTDOWN_BYTES, |c, e| modes.push((c[0], e.mode, e.requested_mmps)));
        assert_eq!(
            modes,
            [
                (opcode::DRIVE_DIRECT, Mode::Safe, (0, 0)),
                (opcode::START, Mode::Passive, (0, 0)),
                (opcode::STOP, Mode::Off, (0, 0)),
            ]
        );
    }
}

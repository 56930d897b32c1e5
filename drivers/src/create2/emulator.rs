//! A Create 2 that follows the Open Interface specification, without I/O:
//! bytes in (`receive`), time advanced (`advance`) and bytes out (stream frames every 15 ms). The
//! emulator binary puts it behind one end of a pseudo-terminal pair so the base driver's real
//! serial code talks to it; tests drive it directly. Fault injection: a Safe-mode trip (wheel drop),
//! bumps, corrupted or dropped output bytes.

use super::stream::{members, packet_size};
use super::{ramp_wheel, wheel_speeds_mps};
use ms3l_schemas::limits::create2::{FOOTPRINT_RADIUS_M, METRES_PER_COUNT, WHEEL_BASE_M};

/// OI modes (packet 35).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Before Start.
    Off = 0,
    /// After Start: sensors only.
    Passive = 1,
    /// Drive commands accepted; cliffs and wheel drops stop the robot and fall back to Passive.
    Safe = 2,
    /// Drive commands accepted, no safety reactions.
    Full = 3,
}

/// The emulated robot.
#[derive(Debug, Clone)]
pub struct Emulator {
    /// Current OI mode.
    pub mode: Mode,
    /// Last Drive Direct request (right, left) mm/s, packets 41/42.
    pub requested_mmps: (i16, i16),
    /// Bumps and wheel drops (packet 7): bit0 bump right, bit1 bump left, bit2/3 wheel drops.
    pub bumps: u8,
    encoders: (f64, f64),
    stream: Vec<u8>,
    streaming: bool,
    since_frame_s: f64,
    input: Vec<u8>,
    /// Position and heading of the emulated body (m, rad), for tests.
    pub pose: (f64, f64, f64),
    /// Every `n`th output byte is flipped (0: none), to test the driver's resynchronisation.
    pub corrupt_every: usize,
    /// Every `n`th output byte is left out (0: none), as a noisy cable loses them.
    pub drop_every: usize,
    /// Per-wheel acceleration limit (m/s²); infinite (the default) jumps to the requested speed.
    pub wheel_accel_mps2: f64,
    /// Actual wheel speeds (left, right) in m/s.
    pub wheels_mps: (f64, f64),
    /// A wall across the path at this x (m): the body stops against it with both bumpers
    /// pressed (the encoders stop too, as if the wheels had grip).
    pub wall_x_m: Option<f64>,
    sent: usize,
}

/// Data bytes that follow each opcode the emulator understands.
fn data_len(op: u8, next: Option<u8>) -> Option<usize> {
    Some(match op {
        128 | 131 | 132 | 173 | 7 | 130 | 133 => 0,
        129 | 142 | 150 | 138 | 141 | 165 => 1,
        144 => 3,
        137 | 145 | 146 | 139 | 163 | 164 => 4,
        148 | 149 => 1 + usize::from(next?),
        140 => 2,            // a song's notes follow; `receive` reads its length byte
        _ => return Some(0), // unknown opcodes are ignored, one byte each
    })
}

impl Default for Emulator {
    fn default() -> Self {
        Self::new()
    }
}

impl Emulator {
    /// Off, at rest.
    pub fn new() -> Self {
        Self {
            mode: Mode::Off,
            requested_mmps: (0, 0),
            bumps: 0,
            encoders: (0.0, 0.0),
            stream: vec![],
            streaming: false,
            since_frame_s: 0.0,
            input: vec![],
            pose: (0.0, 0.0, 0.0),
            corrupt_every: 0,
            drop_every: 0,
            wheel_accel_mps2: f64::INFINITY,
            wheels_mps: (0.0, 0.0),
            wall_x_m: None,
            sent: 0,
        }
    }

    /// Bytes from the driver; whole commands take effect, a partial one waits for its rest.
    pub fn receive(&mut self, bytes: &[u8]) {
        self.receive_logged(bytes, |_, _| {});
    }

    /// As `receive`, calling `executed` with each whole command and the state after it.
    pub fn receive_logged(&mut self, bytes: &[u8], mut executed: impl FnMut(&[u8], &Emulator)) {
        self.input.extend_from_slice(bytes);
        loop {
            let Some(&op) = self.input.first() else { return };
            let Some(n) = data_len(op, self.input.get(1).copied()) else { return };
            let n = if op == 140 {
                // [140][song][len][note, dur]…
                match self.input.get(2) {
                    Some(&len) => 2 + 2 * usize::from(len),
                    None => return,
                }
            } else {
                n
            };
            if self.input.len() < 1 + n {
                return;
            }
            let cmd: Vec<u8> = self.input.drain(..1 + n).collect();
            self.execute(&cmd);
            executed(&cmd, self);
        }
    }

    fn execute(&mut self, cmd: &[u8]) {
        let drives = matches!(self.mode, Mode::Safe | Mode::Full);
        match cmd[0] {
            128 => self.mode = Mode::Passive,
            130 | 131 if self.mode != Mode::Off => self.mode = Mode::Safe,
            132 if self.mode != Mode::Off => self.mode = Mode::Full,
            173 => {
                self.mode = Mode::Off;
                self.streaming = false;
                self.requested_mmps = (0, 0);
            }
            7 => {
                *self = Self {
                    corrupt_every: self.corrupt_every,
                    drop_every: self.drop_every,
                    wheel_accel_mps2: self.wheel_accel_mps2,
                    wall_x_m: self.wall_x_m,
                    ..Self::new()
                }
            }
            145 if drives => {
                let r = i16::from_be_bytes([cmd[1], cmd[2]]).clamp(-500, 500);
                let l = i16::from_be_bytes([cmd[3], cmd[4]]).clamp(-500, 500);
                self.requested_mmps = (r, l);
            }
            137 if drives => {
                // Drive (velocity, radius) as wheel speeds.
                let v = f32::from(i16::from_be_bytes([cmd[1], cmd[2]])) / 1000.0;
                let radius = i16::from_be_bytes([cmd[3], cmd[4]]);
                let omega = match radius {
                    -32768 | 32767 => 0.0,
                    1 => 2.0 * v.abs() / WHEEL_BASE_M,
                    -1 => -2.0 * v.abs() / WHEEL_BASE_M,
                    r => v / (f32::from(r) / 1000.0),
                };
                let (l, r) = wheel_speeds_mps(v, omega);
                self.requested_mmps = ((r * 1000.0) as i16, (l * 1000.0) as i16);
            }
            148 if self.mode != Mode::Off => {
                self.stream = cmd[2..].to_vec();
                self.streaming = !self.stream.is_empty();
                self.since_frame_s = 0.0;
            }
            150 if self.mode != Mode::Off => {
                self.streaming = cmd[1] == 1 && !self.stream.is_empty()
            }
            _ => {}
        }
    }

    /// A wheel drops (or a cliff is seen): in Safe mode the OI stops the wheels and falls back to
    /// Passive; in Full it only reports it.
    pub fn trip_safe_mode(&mut self) {
        self.bumps |= 0b1100;
        if self.mode == Mode::Safe {
            self.mode = Mode::Passive;
            self.requested_mmps = (0, 0);
        }
    }

    /// Advances `dt_s` seconds: the wheels turn as requested (in Safe/Full), the encoders count,
    /// and a stream frame is appended to `out` every 15 ms while streaming.
    pub fn advance(&mut self, dt_s: f64, out: &mut Vec<u8>) {
        let (target_r, target_l) = if matches!(self.mode, Mode::Safe | Mode::Full) {
            (f64::from(self.requested_mmps.0) / 1000.0, f64::from(self.requested_mmps.1) / 1000.0)
        } else {
            (0.0, 0.0)
        };
        let ramp = |now: f64, target: f64| ramp_wheel(now, target, self.wheel_accel_mps2, dt_s);
        self.wheels_mps = (ramp(self.wheels_mps.0, target_l), ramp(self.wheels_mps.1, target_r));
        let (l, r) = self.wheels_mps;
        let (dl, dr) = (l * dt_s, r * dt_s);
        let ds = (dl + dr) / 2.0;
        let dth = (dr - dl) / f64::from(WHEEL_BASE_M);
        let mid = self.pose.2 + dth / 2.0;
        let next = (self.pose.0 + ds * mid.cos(), self.pose.1 + ds * mid.sin(), self.pose.2 + dth);
        // The front of the body (footprint radius ahead of the centre) against the wall.
        let front = |x: f64| x + f64::from(FOOTPRINT_RADIUS_M);
        let blocked = self.wall_x_m.is_some_and(|w| front(next.0) >= w && next.0 > self.pose.0);
        if blocked {
            self.bumps |= 0b11;
        } else {
            if self.wall_x_m.is_some_and(|w| front(next.0) < w - 0.005) {
                self.bumps &= !0b11;
            }
            self.encoders.0 += dl / f64::from(METRES_PER_COUNT);
            self.encoders.1 += dr / f64::from(METRES_PER_COUNT);
            self.pose = next;
        }
        if !self.streaming {
            return;
        }
        self.since_frame_s += dt_s;
        while self.since_frame_s >= 0.015 {
            self.since_frame_s -= 0.015;
            let frame = self.frame();
            for b in frame {
                self.sent += 1;
                let every = |n: usize| n > 0 && self.sent.is_multiple_of(n);
                if every(self.drop_every) {
                    continue;
                }
                out.push(if every(self.corrupt_every) { b ^ 0x5a } else { b });
            }
        }
    }

    /// The value of single packet `id` now.
    fn value(&self, id: u8) -> i32 {
        let counts = |c: f64| i32::from((c.floor() as i64).rem_euclid(65_536) as u16 as i16);
        match id {
            7 => i32::from(self.bumps),
            35 => self.mode as i32,
            41 => i32::from(self.requested_mmps.0),
            42 => i32::from(self.requested_mmps.1),
            43 => counts(self.encoders.0),
            44 => counts(self.encoders.1),
            21 => 0,
            22 => 15_000,
            23 => -1_200,
            24 => 28,
            25 => 2_000,
            26 => 2_696,
            _ => 0,
        }
    }

    fn frame(&self) -> Vec<u8> {
        let mut f = vec![super::stream::HEADER, 0];
        for &id in &self.stream {
            f.push(id);
            for m in members(id).into_iter().flatten() {
                let Some((size, _)) = packet_size(m) else { continue };
                let v = self.value(m);
                if size == 1 {
                    f.push(v as u8);
                } else {
                    f.extend_from_slice(&(v as i16).to_be_bytes());
                }
            }
        }
        f[1] = (f.len() - 2) as u8;
        let sum = f.iter().fold(0u8, |a, &b| a.wrapping_add(b));
        f.push(0u8.wrapping_sub(sum));
        f
    }
}

#[cfg(test)]
mod tests {
    use super::super::odometry::Odometry;
    use super::super::oi;
    use super::super::stream::StreamParser;
    use super::*;

    const IDS: [u8; 6] = [7, 35, 41, 42, 43, 44];

    /// What the driver side saw while driving.
    #[derive(Default)]
    struct Seen {
        modes: Vec<i32>,
        /// The emulator's pose when the first and the last frame was emitted.
        first: Option<(f64, f64, f64)>,
        last: Option<(f64, f64, f64)>,
    }

    /// Runs the driver side (commands, parser, odometry) against the emulator for `seconds`.
    fn drive(
        emu: &mut Emulator,
        v: f32,
        omega: f32,
        seconds: f64,
        odo: &mut Odometry,
        parser: &mut StreamParser,
    ) -> Seen {
        emu.receive(&oi::drive_direct_twist(v, omega));
        let mut seen = Seen::default();
        for _ in 0..(seconds * 1000.0).round() as usize {
            let mut out = vec![];
            emu.advance(0.001, &mut out);
            let mut got = false;
            parser.push(&out, |f| {
                let (Some(l), Some(r), Some(rl), Some(rr)) =
                    (f.get(43), f.get(44), f.get(42), f.get(41))
                else {
                    return;
                };
                odo.update((l as i16, r as i16), (rl as i16, rr as i16));
                seen.modes.push(f.get(35).unwrap_or(-1));
                got = true;
            });
            if got {
                seen.first.get_or_insert(emu.pose);
                seen.last = Some(emu.pose);
            }
        }
        seen
    }

    #[test]
    fn the_driver_side_follows_the_emulated_robot() {
        let mut emu = Emulator::new();
        emu.receive(&[oi::opcode::START, oi::opcode::SAFE]);
        emu.receive(&oi::stream(&IDS));
        assert_eq!(emu.mode, Mode::Safe);
        let mut parser = StreamParser::new(&IDS).unwrap();
        let mut odo = Odometry::default();
        let seen = drive(&mut emu, 0.2, 0.0, 1.0, &mut odo, &mut parser);
        // 1 s at 15 ms per frame.
        assert!((66..=67).contains(&seen.modes.len()), "{}", seen.modes.len());
        assert!(seen.modes.iter().all(|&m| m == 2));
        // Odometry covers the path between the first and the last frame, to the encoder count.
        let moved = seen.last.unwrap().0 - seen.first.unwrap().0;
        assert!((odo.x - moved).abs() < 0.01 * moved, "{odo:?} vs {moved}");
        assert!((emu.pose.0 - 0.2).abs() < 1e-9);
        // A quarter turn on the spot.
        drive(
            &mut emu,
            0.0,
            1.0,
            std::f64::consts::FRAC_PI_2 / (0.118 * 2.0 / 0.235),
            &mut odo,
            &mut parser,
        );
        assert!((odo.theta - emu.pose.2).abs() < 0.02, "{} vs {}", odo.theta, emu.pose.2);
        assert_eq!(parser.stats().bad_checksum, 0);
    }

    #[test]
    fn a_safe_mode_trip_stops_the_wheels_and_corruption_is_survived() {
        let mut emu = Emulator::new();
        // Drive commands before Safe do nothing.
        emu.receive(&[oi::opcode::START]);
        emu.receive(&oi::drive_direct_mmps(200, 200));
        emu.advance(0.1, &mut vec![]);
        assert_eq!(emu.pose.0, 0.0);
        emu.receive(&[oi::opcode::SAFE]);
        emu.receive(&oi::stream(&IDS));
        emu.corrupt_every = 97;
        let mut parser = StreamParser::new(&IDS).unwrap();
        let mut odo = Odometry::default();
        drive(&mut emu, 0.3, 0.0, 0.5, &mut odo, &mut parser);
        emu.trip_safe_mode();
        let seen = drive(&mut emu, 0.3, 0.0, 0.3, &mut odo, &mut parser);
        // The driver sees Passive and the wheel drops; the robot stopped where it tripped.
        assert!(!seen.modes.is_empty() && seen.modes.iter().all(|&m| m == 1), "{:?}", seen.modes);
        assert!((emu.pose.0 - 0.15).abs() < 1e-9);
        let s = parser.stats();
        assert!(s.bad_checksum + s.bad_layout > 0 && s.frames > 40, "{s:?}");
        // A command split across reads waits for its last byte.
        let bytes = oi::drive_direct_mmps(100, 100);
        emu.receive(&[oi::opcode::SAFE]);
        emu.receive(&bytes[..3]);
        assert_eq!(emu.requested_mmps, (0, 0));
        emu.receive(&bytes[3..]);
        assert_eq!(emu.requested_mmps, (100, 100));
    }
}

//! Tele-operation input as `teleop/cmd` (normalised sticks; inference scales them by 0.5 m/s and
//! 4.25 rad/s): the gamepad mapping and the keyboard mode, without the devices, so both are
//! tested here; the `ms3l-teleop` process reads gilrs or the terminal.
//!
//! Gamepad (PlayStation layout; gilrs names in brackets):
//! * left stick up/down → v, right stick left/right → ω (left = CCW, positive);
//! * L1 [LeftTrigger] dead-man: the sticks count only while it is held;
//! * R1 [RightTrigger] take-over: held, the human's sticks override the policy;
//! * ○ [East] e-stop: held, the base stops whatever `base/cmd` says (press and release it to
//!   re-arm the base after a Safe-mode trip);
//! * ✕ [South] record on/off, △ [North] next control mode (inference acts on the press).

use ms3l_schemas::TeleopCmd;

/// Stick deflection below this counts as centred (worn sticks rest a few percent off).
pub const DEADZONE: f32 = 0.08;

/// What the gamepad shows now.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PadState {
    /// Left stick, up positive, −1…1.
    pub left_y: f32,
    /// Right stick, right positive, −1…1.
    pub right_x: f32,
    /// L1 held.
    pub deadman: bool,
    /// R1 held.
    pub takeover: bool,
    /// ○ held.
    pub estop: bool,
    /// ✕ held.
    pub record: bool,
    /// △ held.
    pub mode_next: bool,
}

fn shape(x: f32) -> f32 {
    if !x.is_finite() || x.abs() < DEADZONE {
        return 0.0;
    }
    // Rescaled past the dead zone so small commands stay reachable.
    (x.signum() * (x.abs() - DEADZONE) / (1.0 - DEADZONE)).clamp(-1.0, 1.0)
}

impl PadState {
    /// The command for this state. The sticks are zero unless the dead-man is held.
    pub fn to_cmd(&self) -> TeleopCmd {
        let (v, w) =
            if self.deadman { (shape(self.left_y), -shape(self.right_x)) } else { (0.0, 0.0) };
        let bit = |on: bool, b: u32| if on { b } else { 0 };
        TeleopCmd {
            linear: v,
            angular: w,
            buttons: bit(self.record, TeleopCmd::BUTTON_RECORD)
                | bit(self.mode_next, TeleopCmd::BUTTON_MODE_NEXT)
                | bit(self.estop, TeleopCmd::BUTTON_ESTOP)
                | bit(self.takeover, TeleopCmd::BUTTON_TAKEOVER),
            deadman: u8::from(self.deadman),
            _pad: [0; 3],
        }
    }
}

/// Keyboard tele-op (a terminal gives key presses, not releases, so speeds are set in steps and
/// stay until changed): `w`/`s` faster/slower (forward/back), `a`/`d` turn left/right, space or
/// `x` stop, Enter toggles the dead-man, `e` toggles the e-stop, `t` toggles take-over, `r`
/// record (one press), `m` next mode (one press), `q` quits.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Keyboard {
    /// Normalised forward command.
    pub v: f32,
    /// Normalised turn command (positive = left).
    pub w: f32,
    /// The dead-man is on.
    pub deadman: bool,
    /// The e-stop is on.
    pub estop: bool,
    /// Take-over is on.
    pub takeover: bool,
    record_pulse: bool,
    mode_pulse: bool,
    /// `q` was pressed.
    pub quit: bool,
}

/// Step of one key press (normalised).
pub const KEY_STEP: f32 = 0.1;

impl Keyboard {
    /// Applies one key.
    pub fn key(&mut self, k: u8) {
        let step = |x: &mut f32, d: f32| *x = ((*x + d) * 10.0).round().clamp(-10.0, 10.0) / 10.0;
        match k {
            b'w' => step(&mut self.v, KEY_STEP),
            b's' => step(&mut self.v, -KEY_STEP),
            b'a' => step(&mut self.w, KEY_STEP),
            b'd' => step(&mut self.w, -KEY_STEP),
            b' ' | b'x' => (self.v, self.w) = (0.0, 0.0),
            b'\r' | b'\n' => {
                self.deadman = !self.deadman;
                // Engaging starts from standstill; releasing stops.
                (self.v, self.w) = (0.0, 0.0);
            }
            b'e' => self.estop = !self.estop,
            b't' => self.takeover = !self.takeover,
            b'r' => self.record_pulse = true,
            b'm' => self.mode_pulse = true,
            b'q' | 3 => self.quit = true, // 3: Ctrl-C in raw mode
            _ => {}
        }
    }

    /// The command now; the record and mode presses are reported once.
    pub fn take_cmd(&mut self) -> TeleopCmd {
        let pad = PadState {
            // Key steps are exact: no dead zone (shape() would eat the first step).
            left_y: 0.0,
            right_x: 0.0,
            deadman: self.deadman,
            takeover: self.takeover,
            estop: self.estop,
            record: std::mem::take(&mut self.record_pulse),
            mode_next: std::mem::take(&mut self.mode_pulse),
        };
        let mut cmd = pad.to_cmd();
        if self.deadman {
            (cmd.linear, cmd.angular) = (self.v, self.w);
        }
        cmd
    }

    /// One status line for the terminal.
    pub fn status(&self) -> String {
        format!(
            "v {:+.1} ({:+.2} m/s)  ω {:+.1} ({:+.2} rad/s)  dead-man {}  e-stop {}  take-over {}",
            self.v,
            self.v * ms3l_schemas::limits::normalised::V_SCALE_MPS,
            self.w,
            self.w * ms3l_schemas::limits::normalised::OMEGA_SCALE_RADPS,
            if self.deadman { "ON" } else { "off" },
            if self.estop { "ON" } else { "off" },
            if self.takeover { "ON" } else { "off" },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sticks_count_only_with_the_deadman_and_map_to_v_and_omega() {
        let mut pad = PadState { left_y: 1.0, right_x: 0.5, ..PadState::default() };
        let c = pad.to_cmd();
        assert_eq!((c.linear, c.angular, c.deadman), (0.0, 0.0, 0));
        pad.deadman = true;
        let c = pad.to_cmd();
        assert_eq!(c.linear, 1.0);
        // Right stick to the right turns clockwise: negative ω.
        assert!((c.angular + (0.5 - DEADZONE) / (1.0 - DEADZONE)).abs() < 1e-6, "{}", c.angular);
        // Resting sticks inside the dead zone give exactly zero.
        pad.left_y = 0.05;
        pad.right_x = -0.07;
        assert_eq!((pad.to_cmd().linear, pad.to_cmd().angular), (0.0, 0.0));
        let all = PadState { estop: true, takeover: true, record: true, mode_next: true, ..pad };
        assert_eq!(all.to_cmd().buttons, 0b1111);
    }

    #[test]
    fn keys_step_latch_and_pulse() {
        let mut k = Keyboard::default();
        for b in b"www" {
            k.key(*b);
        }
        assert_eq!(k.take_cmd().linear, 0.0, "no motion without the dead-man");
        k.key(b'\n');
        for b in b"wwwad" {
            k.key(*b);
        }
        k.key(b'a');
        let c = k.take_cmd();
        assert_eq!((c.linear, c.angular, c.deadman), (0.3, 0.1, 1));
        for _ in 0..15 {
            k.key(b'w');
        }
        assert_eq!(k.take_cmd().linear, 1.0);
        k.key(b'r');
        k.key(b'e');
        let c = k.take_cmd();
        assert_eq!(c.buttons, TeleopCmd::BUTTON_RECORD | TeleopCmd::BUTTON_ESTOP);
        assert_eq!(k.take_cmd().buttons, TeleopCmd::BUTTON_ESTOP, "record is one press");
        k.key(b' ');
        assert_eq!((k.v, k.w), (0.0, 0.0));
        k.key(b'q');
        assert!(k.quit);
    }
}

//! `/cmd_vel` from ROS 2 as an external tele-op source, with the gamepad's safety: a command counts
//! only while commands keep coming (stale after the base driver's 250 ms command timeout), the
//! e-stop wins over everything and holds until released, velocities are clamped to the Create 2's
//! limits, and anything not finite is no command. The output is a [`TeleopCmd`] as the gamepad
//! sends it (normalised sticks, dead-man held while a fresh command is there), which inference
//! treats as the human's and records with its origin.

use ms3l_schemas::TeleopCmd;
use ms3l_schemas::limits::{create2, normalised};

use crate::msg::Twist;

/// The gate between ROS 2 and `teleop/external`.
#[derive(Debug, Clone)]
pub struct CmdVelGate {
    stale_ns: u64,
    last: Option<(Twist, u64)>,
    estop: bool,
    refused: u64,
}

impl Default for CmdVelGate {
    fn default() -> Self {
        Self::new(create2::COMMAND_TIMEOUT_NS)
    }
}

impl CmdVelGate {
    /// A gate whose commands go stale after `stale_ns`.
    pub fn new(stale_ns: u64) -> Self {
        Self { stale_ns, last: None, estop: false, refused: 0 }
    }

    /// A `/cmd_vel` message arrived at `now_ns` (CLOCK_MONOTONIC). Not finite: refused, counted,
    /// and the previous command dropped (a broken publisher must not leave the last one driving).
    /// During an e-stop: ignored.
    pub fn twist(&mut self, twist: Twist, now_ns: u64) {
        let finite = [twist.linear.x, twist.angular.z].iter().all(|v| v.is_finite());
        if self.estop {
            // Nothing that arrives during an e-stop drives after it is released.
        } else if finite {
            self.last = Some((twist, now_ns));
        } else {
            self.refused += 1;
            self.last = None;
        }
    }

    /// The ROS 2 e-stop was set (`true`) or released.
    pub fn estop(&mut self, pressed: bool) {
        self.estop = pressed;
        if pressed {
            self.last = None;
        }
    }

    /// When the command in hand arrived (CLOCK_MONOTONIC ns), if there is one.
    pub fn last_at(&self) -> Option<u64> {
        self.last.map(|(_, at)| at)
    }

    /// Messages refused as not finite.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// The e-stop is set.
    pub fn estopped(&self) -> bool {
        self.estop
    }

    /// The tele-op command to publish at `now_ns`: the last twist if fresh, normalised and clamped,
    /// with the dead-man held; else sticks at rest and the dead-man released. The e-stop button
    /// is set while the e-stop is.
    pub fn command(&self, now_ns: u64) -> TeleopCmd {
        let mut cmd = TeleopCmd::default();
        if self.estop {
            cmd.buttons |= TeleopCmd::BUTTON_ESTOP;
            return cmd;
        }
        if let Some((t, at)) = self.last
            && now_ns.saturating_sub(at) <= self.stale_ns
        {
            let v = (t.linear.x as f32)
                .clamp(-create2::MAX_LINEAR_SPEED_MPS, create2::MAX_LINEAR_SPEED_MPS);
            let w = (t.angular.z as f32)
                .clamp(-create2::MAX_ANGULAR_SPEED_RADPS, create2::MAX_ANGULAR_SPEED_RADPS);
            cmd.linear = (v / normalised::V_SCALE_MPS).clamp(-1.0, 1.0);
            cmd.angular = (w / normalised::OMEGA_SCALE_RADPS).clamp(-1.0, 1.0);
            cmd.deadman = 1;
        }
        cmd
    }

    /// A fresh command is there (the robot is being driven from ROS 2).
    pub fn driving(&self, now_ns: u64) -> bool {
        !self.estop && self.last.is_some_and(|(_, at)| now_ns.saturating_sub(at) <= self.stale_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Vector3;

    fn twist(v: f64, w: f64) -> Twist {
        Twist {
            linear: Vector3 { x: v, ..Default::default() },
            angular: Vector3 { z: w, ..Default::default() },
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn a_fresh_command_drives_and_a_stale_one_stops() {
        let mut g = CmdVelGate::default();
        assert_eq!(g.command(0).deadman, 0, "nothing received");
        g.twist(twist(0.25, -2.125), 1_000 * MS);
        let c = g.command(1_100 * MS);
        assert_eq!((c.linear, c.angular, c.deadman), (0.5, -0.5, 1));
        assert!(g.driving(1_250 * MS));
        let c = g.command(1_251 * MS);
        assert_eq!((c.linear, c.angular, c.deadman), (0.0, 0.0, 0), "stale after 250 ms");
        assert!(!g.driving(1_251 * MS));
    }

    #[test]
    fn velocities_are_clamped_to_the_create_2() {
        let mut g = CmdVelGate::default();
        g.twist(twist(3.0, -40.0), 0);
        let c = g.command(0);
        assert_eq!((c.linear, c.angular), (1.0, -1.0));
    }

    #[test]
    fn the_e_stop_wins_and_holds_until_released() {
        let mut g = CmdVelGate::default();
        g.twist(twist(0.5, 0.0), 0);
        g.estop(true);
        let c = g.command(MS);
        assert_eq!(c.deadman, 0);
        assert_ne!(c.buttons & TeleopCmd::BUTTON_ESTOP, 0);
        g.twist(twist(0.5, 0.0), 2 * MS);
        assert_eq!(g.command(2 * MS).deadman, 0, "commands during the e-stop do not drive");
        g.estop(false);
        assert_eq!(g.command(3 * MS).deadman, 0, "the command seen during the e-stop is not kept");
        g.twist(twist(0.5, 0.0), 4 * MS);
        assert_eq!(g.command(4 * MS).deadman, 1);
    }

    #[test]
    fn a_command_that_is_not_finite_stops_the_robot() {
        let mut g = CmdVelGate::default();
        g.twist(twist(0.5, 0.0), 0);
        g.twist(twist(f64::NAN, 0.0), MS);
        assert_eq!(g.command(MS).deadman, 0);
        assert_eq!(g.refused(), 1);
    }
}

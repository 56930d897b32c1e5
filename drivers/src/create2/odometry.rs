//! Odometry from the wheel encoders (packets 43/44): 16-bit counters that wrap
//! at ≈ 14.5 m, unwrapped by wrapping subtraction. They are not quadrature: the OI takes the
//! direction from the commanded wheel velocity and counts up when a wheel turns with none
//! commanded, so counts are ignored for a wheel commanded to 0.

use ms3l_schemas::limits::create2::{METRES_PER_COUNT, WHEEL_BASE_M};

/// Pose and path length integrated from encoder readings.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Odometry {
    last: Option<(i16, i16)>,
    /// Position (m) in the start frame, x forward.
    pub x: f64,
    /// Position (m).
    pub y: f64,
    /// Heading (rad, CCW positive).
    pub theta: f64,
    /// Path length (m), the sum of |Δs|.
    pub distance: f64,
}

impl Odometry {
    /// Forgets the last encoder reading (a new port, perhaps a power-cycled robot): the next
    /// reading is a new baseline, the pose stays.
    pub fn rebase(&mut self) {
        self.last = None;
    }

    /// Adds one reading (left, right counts) taken while the wheels were commanded
    /// `commanded_mmps` (left, right).
    pub fn update(&mut self, counts: (i16, i16), commanded_mmps: (i16, i16)) {
        let Some(last) = self.last.replace(counts) else { return };
        let wheel = |now: i16, before: i16, cmd: i16| {
            if cmd == 0 {
                0.0
            } else {
                f64::from(now.wrapping_sub(before)) * f64::from(METRES_PER_COUNT)
            }
        };
        let dl = wheel(counts.0, last.0, commanded_mmps.0);
        let dr = wheel(counts.1, last.1, commanded_mmps.1);
        let ds = (dl + dr) / 2.0;
        let dth = (dr - dl) / f64::from(WHEEL_BASE_M);
        let mid = self.theta + dth / 2.0;
        self.x += ds * mid.cos();
        self.y += ds * mid.sin();
        self.theta += dth;
        self.distance += ds.abs();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_driving_across_the_encoder_wrap() {
        let mut o = Odometry::default();
        let mut c: i16 = 32_000;
        o.update((c, c), (200, 200));
        for _ in 0..10 {
            c = c.wrapping_add(300); // crosses 32767 → −32768
            o.update((c, c), (200, 200));
        }
        let want = 3000.0 * f64::from(METRES_PER_COUNT);
        assert!((o.x - want).abs() < 1e-9 && o.y.abs() < 1e-9 && o.theta.abs() < 1e-12, "{o:?}");
        assert!((o.distance - want).abs() < 1e-9);
    }

    #[test]
    fn spinning_in_place_turns_and_uncommanded_counts_are_ignored() {
        let mut o = Odometry::default();
        o.update((0, 0), (-100, 100));
        o.update((-100, 100), (-100, 100));
        let want = 200.0 * f64::from(METRES_PER_COUNT) / f64::from(WHEEL_BASE_M);
        assert!((o.theta - want).abs() < 1e-9 && o.x.abs() < 1e-12, "{o:?}");
        // Pushed with no command: the counters go up, the robot did not drive.
        let before = o;
        o.update((-50, 150), (0, 0));
        assert_eq!((o.x, o.theta), (before.x, before.theta));
    }
}

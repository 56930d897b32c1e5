//! The iRobot Create 2 Open Interface (OI): command bytes, the sensor-stream parser and odometry
//! from the wheel encoders, as iRobot's Create 2 Open Interface
//! specification gives them. No I/O here: the base driver process and the emulator put these on a serial port.
//! The differential-drive kinematics (`wheel_speeds_mps`) live here once and the simulator's base
//! uses them too.

pub mod driver;
pub mod emulator;
pub mod emulator_link;
pub mod odometry;
pub mod oi;
pub mod stream;

use ms3l_schemas::limits::create2::{MAX_WHEEL_SPEED_MPS, WHEEL_BASE_M};

/// Wheel speeds (left, right) in m/s for a twist (v m/s, ω rad/s, positive = CCW), each clamped to
/// ±0.5 m/s on its own, as the OI clamps Drive Direct's wheels (so a fast turn at full speed keeps
/// its outer wheel at the limit rather than scaling both).
pub fn wheel_speeds_mps(v_mps: f32, omega_radps: f32) -> (f32, f32) {
    let half = WHEEL_BASE_M / 2.0;
    let clamp = |w: f32| {
        if w.is_finite() { w.clamp(-MAX_WHEEL_SPEED_MPS, MAX_WHEEL_SPEED_MPS) } else { 0.0 }
    };
    (clamp(v_mps - omega_radps * half), clamp(v_mps + omega_radps * half))
}

/// One wheel's speed after `dt_s` seconds of driving from `current` toward `target` (m/s) with
/// at most `accel_mps2` of acceleration (infinite: it jumps). The simulator's base and the
/// emulator both step their wheels through this.
pub fn ramp_wheel(current: f64, target: f64, accel_mps2: f64, dt_s: f64) -> f64 {
    let dv = accel_mps2 * dt_s;
    if dv.is_finite() { current + (target - current).clamp(-dv, dv) } else { target }
}

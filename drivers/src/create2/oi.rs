//! OI commands as bytes (the Open Interface spec's command list). Multi-byte values are big-endian two's complement.

use super::wheel_speeds_mps;

/// Opcodes a navigation driver sends.
pub mod opcode {
    /// → Passive.
    pub const START: u8 = 128;
    /// → Safe (the OI stops the wheels itself on a cliff or wheel drop and falls back to Passive).
    pub const SAFE: u8 = 131;
    /// → Full (no safety reactions).
    pub const FULL: u8 = 132;
    /// Stops the OI and its streams → Off.
    pub const STOP: u8 = 173;
    /// Right and left wheel velocity, mm/s, right first.
    pub const DRIVE_DIRECT: u8 = 145;
    /// Velocity and radius.
    pub const DRIVE: u8 = 137;
    /// Requests a sensor stream every 15 ms.
    pub const STREAM: u8 = 148;
    /// Pauses (0) or resumes (1) the stream.
    pub const PAUSE_RESUME_STREAM: u8 = 150;
    /// One-shot sensor request.
    pub const SENSORS: u8 = 142;
}

/// Largest wheel speed Drive Direct accepts (mm/s).
pub const MAX_WHEEL_MMPS: i16 = 500;

/// `[145][R_hi][R_lo][L_hi][L_lo]`: each wheel clamped to ±500 mm/s, the right wheel first.
pub fn drive_direct_mmps(right_mmps: i32, left_mmps: i32) -> [u8; 5] {
    let clamp = |w: i32| w.clamp(-i32::from(MAX_WHEEL_MMPS), i32::from(MAX_WHEEL_MMPS)) as i16;
    let (r, l) = (clamp(right_mmps).to_be_bytes(), clamp(left_mmps).to_be_bytes());
    [opcode::DRIVE_DIRECT, r[0], r[1], l[0], l[1]]
}

/// Drive Direct for a twist (v m/s, ω rad/s): the wheel speeds of [`wheel_speeds_mps`] rounded
/// to mm/s. A non-finite input drives nothing.
pub fn drive_direct_twist(v_mps: f32, omega_radps: f32) -> [u8; 5] {
    let (left, right) = wheel_speeds_mps(v_mps, omega_radps);
    let mm = |w: f32| (w * 1000.0).round() as i32;
    drive_direct_mmps(mm(right), mm(left))
}

/// The bytes that stop the wheels.
pub const STOP_WHEELS: [u8; 5] = [opcode::DRIVE_DIRECT, 0, 0, 0, 0];

/// `[148][N][ids…]`: a stream of these packet ids every 15 ms (at most 255 ids).
pub fn stream(ids: &[u8]) -> Vec<u8> {
    let ids = &ids[..ids.len().min(255)];
    let mut v = Vec::with_capacity(ids.len() + 2);
    v.push(opcode::STREAM);
    v.push(ids.len() as u8);
    v.extend_from_slice(ids);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drive_direct_bytes_are_right_wheel_first_and_clamped() {
        // The spec's Drive Direct example: right +200, left −200 (spin CCW) → 145 0 200 255 56.
        assert_eq!(drive_direct_mmps(200, -200), [145, 0, 200, 255, 56]);
        assert_eq!(drive_direct_mmps(900, -900), [145, 1, 244, 254, 12]); // ±500
        assert_eq!(STOP_WHEELS, drive_direct_mmps(0, 0));
        // Straight at 0.3 m/s: both wheels 300 mm/s.
        assert_eq!(drive_direct_twist(0.3, 0.0), [145, 1, 44, 1, 44]);
        // Spinning CCW at 1 rad/s: right +117.5 → 118, left −118 (half the 235 mm base).
        assert_eq!(drive_direct_twist(0.0, 1.0), drive_direct_mmps(118, -118));
        // Full speed and a hard left: the right wheel stays at the limit, the left slows.
        let [_, rh, rl, lh, ll] = drive_direct_twist(0.5, 2.0);
        assert_eq!(i16::from_be_bytes([rh, rl]), 500);
        assert_eq!(i16::from_be_bytes([lh, ll]), 265);
        assert_eq!(drive_direct_twist(f32::NAN, 1.0), STOP_WHEELS);
    }

    #[test]
    fn a_stream_request_lists_its_ids() {
        assert_eq!(stream(&[29, 13]), [148, 2, 29, 13]);
    }
}

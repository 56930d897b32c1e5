//! The two front sonars: a 15° cone sampled by rays, the nearest echo wins, echoes off surfaces
//! met steeper than ~22.5° are lost (the sensor reads "no echo", it does not mean free space).

use ms3l_schemas::limits::sonar;
use ms3l_schemas::{RangeStatus, UltrasonicRanges};

use crate::geometry::{Shape, Vec2};
use crate::rng::Rng;

/// Where one sonar sits on the robot and where it points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarMount {
    /// Position in the robot frame (forward, left) (m).
    pub offset: Vec2,
    /// Axis direction relative to the robot heading (rad, CCW).
    pub yaw: f32,
}

/// The pair of sonars and how a reading is simulated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarParams {
    /// The front-left sensor.
    pub left: SonarMount,
    /// The front-right sensor.
    pub right: SonarMount,
    /// Height of both sensors above the floor (m).
    pub height_m: f32,
    /// Rays sampled across the cone horizontally.
    pub rays_h: usize,
    /// Rays sampled across the cone vertically.
    pub rays_v: usize,
    /// Range noise (m, standard deviation).
    pub sigma_m: f32,
    /// Chance per reading that the other sensor's ping is heard instead (free-running sensors).
    pub crosstalk: f32,
}

impl SonarParams {
    /// The robot's pair: 15 cm forward, ±8 cm to the side, turned ±20° outwards, at
    /// `height_m`; 7 × 3 rays, 5 mm noise, no cross-talk.
    pub fn new(height_m: f32) -> Self {
        Self {
            left: SonarMount { offset: Vec2::new(0.15, 0.08), yaw: 20f32.to_radians() },
            right: SonarMount { offset: Vec2::new(0.15, -0.08), yaw: (-20f32).to_radians() },
            height_m,
            rays_h: 7,
            rays_v: 3,
            sigma_m: 0.005,
            crosstalk: 0.0,
        }
    }
}

/// A prism the sonar can hear: shape and height range.
pub type Reflector = (Shape, f32, f32);

/// Range seen by one sensor, before noise: `None` = no echo.
pub fn true_range(
    mount: SonarMount,
    params: &SonarParams,
    position: Vec2,
    yaw: f32,
    reflectors: &[Reflector],
) -> Option<f32> {
    let origin = position + mount.offset.rotate(yaw);
    let axis = yaw + mount.yaw;
    let half = sonar::CONE_RAD / 2.0;
    let mut best: Option<f32> = None;
    for i in 0..params.rays_h {
        let a = if params.rays_h == 1 {
            0.0
        } else {
            -half + 2.0 * half * i as f32 / (params.rays_h - 1) as f32
        };
        let dir = Vec2::from_angle(axis + a);
        for j in 0..params.rays_v {
            let e = if params.rays_v == 1 {
                0.0
            } else {
                -half + 2.0 * half * j as f32 / (params.rays_v - 1) as f32
            };
            let slope = e.tan();
            // The nearest surface this ray meets, echo or not: a lost echo still blocks the ray.
            let mut nearest: Option<(f32, f32)> = None; // (t, |cos incidence|)
            for (shape, z0, z1) in reflectors {
                if let Some(hit) = shape.ray(origin, dir) {
                    let z = params.height_m + slope * hit.t_in;
                    if z >= *z0 && z <= *z1 && nearest.is_none_or(|(t, _)| hit.t_in < t) {
                        nearest = Some((hit.t_in, hit.normal.dot(dir).abs()));
                    }
                }
            }
            if let Some((t, cos_inc)) = nearest {
                let range = t / e.cos();
                if cos_inc >= sonar::MAX_INCIDENCE_RAD.cos() && best.is_none_or(|b| range < b) {
                    best = Some(range);
                }
            }
        }
    }
    best
}

/// One reading of both sensors with noise, 1 cm quantisation, the 0.05–4.0 m window and optional
/// cross-talk.
pub fn measure(
    params: &SonarParams,
    position: Vec2,
    yaw: f32,
    reflectors: &[Reflector],
    rng: &mut Rng,
) -> UltrasonicRanges {
    let mut left = true_range(params.left, params, position, yaw, reflectors);
    let mut right = true_range(params.right, params, position, yaw, reflectors);
    if params.crosstalk > 0.0 && rng.chance(params.crosstalk) {
        std::mem::swap(&mut left, &mut right);
    }
    let mut out = UltrasonicRanges::default();
    let finish = |r: Option<f32>, rng: &mut Rng| -> (f32, u8) {
        match r {
            Some(r) => {
                let noisy = ((r + params.sigma_m * rng.normal()) * 100.0).round() / 100.0;
                if noisy > sonar::MAX_RANGE_M {
                    (f32::NAN, RangeStatus::NoEcho.raw())
                } else {
                    (noisy.max(sonar::MIN_RANGE_M), RangeStatus::Ok.raw())
                }
            }
            None => (f32::NAN, RangeStatus::NoEcho.raw()),
        }
    };
    (out.left_m, out.left_status) = finish(left, rng);
    (out.right_m, out.right_status) = finish(right, rng);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight() -> SonarParams {
        let mut p = SonarParams::new(0.15);
        p.left = SonarMount { offset: Vec2::default(), yaw: 0.0 };
        p
    }

    /// A wall whose normal makes `angle` with the sensor axis, `d` metres away perpendicularly.
    fn wall(d: f32, angle: f32) -> Reflector {
        let n = Vec2::from_angle(angle);
        let p = n * d;
        let along = n.perp() * 10.0;
        (Shape::Segment { a: p - along, b: p + along }, 0.0, 2.5)
    }

    #[test]
    fn range_to_a_wall_at_known_angles() {
        let p = straight();
        for (angle_deg, expected) in
            [(0.0f32, 2.0f32), (5.0, 2.0), (12.0, 2.0 / (4.5f32).to_radians().cos())]
        {
            let r =
                true_range(p.left, &p, Vec2::default(), 0.0, &[wall(2.0, angle_deg.to_radians())])
                    .unwrap();
            assert!((r - expected).abs() < 1e-3, "{angle_deg}°: {r} vs {expected}");
        }
    }

    #[test]
    fn steep_incidence_loses_the_echo() {
        let p = straight();
        assert!(
            true_range(p.left, &p, Vec2::default(), 0.0, &[wall(1.0, 40f32.to_radians())])
                .is_none()
        );
        let mut rng = Rng::new(1);
        let m = measure(&p, Vec2::default(), 0.0, &[wall(1.0, 40f32.to_radians())], &mut rng);
        assert_eq!(m.left().unwrap(), None);
        assert_eq!(m.left_status, RangeStatus::NoEcho.raw());
    }

    #[test]
    fn window_and_quantisation() {
        let p = straight();
        let mut rng = Rng::new(2);
        let far = measure(&p, Vec2::default(), 0.0, &[wall(6.0, 0.0)], &mut rng);
        assert_eq!(far.left_status, RangeStatus::NoEcho.raw());
        let near = measure(&p, Vec2::default(), 0.0, &[wall(1.234, 0.0)], &mut rng);
        let r = near.left().unwrap().unwrap();
        assert!((r - 1.23).abs() < 0.03, "{r}");
        assert!(((r * 100.0).round() - r * 100.0).abs() < 1e-3);
    }

    #[test]
    fn low_obstacles_below_the_cone_are_missed() {
        let p = straight();
        // A 5 cm high box at 2 m is below every ray of a sensor 15 cm up with a ±7.5° cone.
        let low = (Shape::rect(Vec2::new(2.2, 0.0), Vec2::new(0.2, 1.0), 0.0), 0.0, 0.05);
        assert!(true_range(p.left, &p, Vec2::default(), 0.0, &[low]).is_none());
    }
}

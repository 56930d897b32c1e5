//! The iRobot Create 2 as the simulator drives it: differential drive with the OI's per-wheel
//! clamp, acceleration limits, a round footprint colliding with walls, furniture legs and people,
//! the front bumper's left/right/both by contact angle, and wheel-encoder odometry with slip.

use ms3l_drivers::create2 as create2_kinematics;
use ms3l_schemas::BaseCmd;
use ms3l_schemas::limits::create2;

use crate::geometry::{Shape, Vec2, wrap_angle};
use crate::rng::Rng;

/// Obstacles lower than this (their bottom) touch the robot; table tops and seats pass over it.
pub const BODY_HEIGHT_M: f32 = 0.4;
/// Contacts closer together than this are one collision (a person shoving, a wheel scraping).
pub const COLLISION_DEBOUNCE_S: f32 = 0.5;
/// Contacts within ±this angle of straight ahead press both bumper switches.
pub const BUMP_BOTH_RAD: f32 = 15.0 * std::f32::consts::PI / 180.0;

/// A body velocity of the base: forward speed and turn rate. Commands to the simulator and the
/// velocities it reports are twists.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Twist {
    /// Forward speed (m/s, negative = backwards).
    pub linear_mps: f32,
    /// Turn rate (rad/s, CCW positive).
    pub angular_radps: f32,
}

impl Twist {
    /// Standing still.
    pub const ZERO: Twist = Twist { linear_mps: 0.0, angular_radps: 0.0 };

    /// A twist of `linear_mps` (m/s) and `angular_radps` (rad/s, CCW positive).
    pub const fn new(linear_mps: f32, angular_radps: f32) -> Self {
        Self { linear_mps, angular_radps }
    }

    /// The same twist with NaN or ±∞ components replaced by 0 (commands from other processes
    /// must not poison the world).
    pub fn finite_or_zero(self) -> Self {
        let finite = |x: f32| if x.is_finite() { x } else { 0.0 };
        Self::new(finite(self.linear_mps), finite(self.angular_radps))
    }
}

/// The velocity of a `base/cmd` message (its source is dropped).
impl From<BaseCmd> for Twist {
    fn from(cmd: BaseCmd) -> Self {
        Self::new(cmd.linear_mps, cmd.angular_radps)
    }
}

/// The paper's noise task (§IV.C): "zero-mean, unit-standard-deviation Gaussian noise" on the
/// controller, whose ω output is normalised to [-1, 1] = ±4.25 rad/s; so σ = 4.25 rad/s, added to
/// the commanded ω before the wheel clamp and acceleration limit, resampled at the authors' 60 Hz
/// command rate.
pub const PAPER_OMEGA_NOISE_RADPS: f32 = 4.25;
/// The authors' code (`commander.py`): N(0, 1)·0.5 rad/s at 60 Hz.
pub const CODE_OMEGA_NOISE_RADPS: f32 = 0.5;

/// How the simulated base responds: acceleration, encoder slip and the ω-noise task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseParams {
    /// Per-wheel acceleration limit (m/s²).
    pub wheel_accel_mps2: f32,
    /// Relative standard deviation of wheel slip in the encoders.
    pub slip_sigma: f32,
    /// The noise task: N(0,1)·this (rad/s) added to the commanded ω, resampled at 60 Hz
    /// ([`PAPER_OMEGA_NOISE_RADPS`], [`CODE_OMEGA_NOISE_RADPS`]).
    pub omega_noise_radps: f32,
}

impl Default for BaseParams {
    fn default() -> Self {
        Self { wheel_accel_mps2: 1.0, slip_sigma: 0.02, omega_noise_radps: 0.0 }
    }
}

/// Wheel speeds (left, right) for a twist, each clamped to ±0.5 m/s on its own, like the OI's
/// Drive Direct: a saturated wheel bends the path instead of slowing the other wheel.
pub fn wheel_speeds(v_mps: f32, omega_radps: f32) -> (f32, f32) {
    // One implementation for the simulator and the base driver.
    ms3l_drivers::create2::wheel_speeds_mps(v_mps, omega_radps)
}

/// A circular obstacle that moves (a pedestrian).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingObstacle {
    /// Centre on the floor plan (m).
    pub position: Vec2,
    /// Radius of its round footprint (m).
    pub radius: f32,
}

/// The front bumper's two switches, as the OI reports them (packet 7).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Bumpers {
    /// Pressed by a contact on the left front (or straight ahead).
    pub left: bool,
    /// Pressed by a contact on the right front (or straight ahead).
    pub right: bool,
}

/// The simulated Create 2: true pose and wheel speeds, odometry, encoders, bumpers, collisions.
#[derive(Debug, Clone)]
pub struct Base {
    /// How it responds (fixed for an episode).
    pub params: BaseParams,
    /// True position of the centre on the floor plan (m).
    pub position: Vec2,
    /// True heading (rad, CCW from +x).
    pub yaw: f32,
    /// Actual left wheel speed (m/s).
    pub wheel_left: f32,
    /// Actual right wheel speed (m/s).
    pub wheel_right: f32,
    /// Odometry position from the encoders, in the start frame (m).
    pub odom_position: Vec2,
    /// Odometry heading from the encoders, relative to the start (rad).
    pub odom_yaw: f32,
    /// Path length integrated from odometry (m).
    pub odom_travelled_m: f64,
    /// Raw left encoder count, wrapping like packet 43.
    pub encoder_left: u16,
    /// Raw right encoder count, wrapping like packet 44.
    pub encoder_right: u16,
    encoder_frac: (f64, f64),
    /// Bumper switches after the last step.
    pub bumpers: Bumpers,
    /// The footprint touches an obstacle or a person after the last step.
    pub in_contact: bool,
    /// Collisions so far (contacts closer than `COLLISION_DEBOUNCE_S` count once).
    pub collisions: u32,
    /// Requested wheel speeds (left, right) of the last command (mm/s).
    pub requested_mmps: (i16, i16),
    omega_noise: f32,
    noise_clock: f32,
    since_contact_s: f32,
}

impl Base {
    /// A base standing still at `position` with heading `yaw` (rad); odometry starts at zero.
    pub fn new(position: Vec2, yaw: f32, params: BaseParams) -> Self {
        Self {
            params,
            position,
            yaw,
            wheel_left: 0.0,
            wheel_right: 0.0,
            odom_position: Vec2::default(),
            odom_yaw: 0.0,
            odom_travelled_m: 0.0,
            encoder_left: 0,
            encoder_right: 0,
            encoder_frac: (0.0, 0.0),
            bumpers: Bumpers::default(),
            in_contact: false,
            collisions: 0,
            requested_mmps: (0, 0),
            omega_noise: 0.0,
            noise_clock: 0.0,
            since_contact_s: f32::INFINITY,
        }
    }

    /// The actual body velocity, from the wheel speeds.
    pub fn twist(&self) -> Twist {
        Twist::new(
            (self.wheel_left + self.wheel_right) / 2.0,
            (self.wheel_right - self.wheel_left) / create2::WHEEL_BASE_M,
        )
    }

    /// Advances `dt` seconds under `command`. Returns true when a new contact began (a
    /// collision).
    pub fn step(
        &mut self,
        dt: f32,
        command: Twist,
        solids: &[(Shape, f32)],
        moving: &[MovingObstacle],
        rng: &mut Rng,
    ) -> bool {
        if self.params.omega_noise_radps > 0.0 {
            self.noise_clock -= dt;
            if self.noise_clock <= 0.0 {
                self.omega_noise = rng.normal() * self.params.omega_noise_radps;
                self.noise_clock += 1.0 / 60.0;
            }
        }
        let (target_l, target_r) =
            wheel_speeds(command.linear_mps, command.angular_radps + self.omega_noise);
        self.requested_mmps = ((target_l * 1000.0) as i16, (target_r * 1000.0) as i16);
        let ramp = |current: f32, target: f32| {
            let accel = f64::from(self.params.wheel_accel_mps2);
            create2_kinematics::ramp_wheel(current.into(), target.into(), accel, dt.into()) as f32
        };
        self.wheel_left = ramp(self.wheel_left, target_l);
        self.wheel_right = ramp(self.wheel_right, target_r);

        // Encoders count what the wheels turn, slipping a little, even when the body is blocked.
        let slip_l = 1.0 + self.params.slip_sigma * rng.normal();
        let slip_r = 1.0 + self.params.slip_sigma * rng.normal();
        let dl = self.wheel_left * dt * slip_l;
        let dr = self.wheel_right * dt * slip_r;
        self.count_encoders(dl, dr);
        let ds = (dl + dr) / 2.0;
        let dth = (dr - dl) / create2::WHEEL_BASE_M;
        let mid = self.odom_yaw + dth / 2.0;
        self.odom_position = self.odom_position + Vec2::from_angle(mid) * ds;
        self.odom_yaw = wrap_angle(self.odom_yaw + dth);
        self.odom_travelled_m += ds.abs() as f64;

        // True motion (no slip), then contact resolution.
        let Twist { linear_mps: v, angular_radps: w } = self.twist();
        let mid = self.yaw + w * dt / 2.0;
        let previous = self.position;
        self.position = self.position + Vec2::from_angle(mid) * (v * dt);
        self.yaw = wrap_angle(self.yaw + w * dt);
        let contact = self.resolve_contacts(solids, moving);
        let began =
            contact.is_some() && !self.in_contact && self.since_contact_s >= COLLISION_DEBOUNCE_S;
        self.in_contact = contact.is_some();
        self.since_contact_s = if self.in_contact { 0.0 } else { self.since_contact_s + dt };
        self.bumpers = Bumpers::default();
        if let Some(point) = contact {
            let angle = wrap_angle((point - self.position).angle() - self.yaw);
            if angle.abs() <= BUMP_BOTH_RAD {
                self.bumpers = Bumpers { left: true, right: true };
            } else if angle > 0.0 && angle < std::f32::consts::FRAC_PI_2 {
                self.bumpers.left = true;
            } else if angle < 0.0 && angle > -std::f32::consts::FRAC_PI_2 {
                self.bumpers.right = true;
            }
            // Pushing into the obstacle goes nowhere; stop the wheels' progress into it.
            let into = (point - previous).normalized();
            if Vec2::from_angle(self.yaw).dot(into) * v > 0.0 {
                self.wheel_left *= 0.5;
                self.wheel_right *= 0.5;
            }
        }
        if began {
            self.collisions += 1;
        }
        began
    }

    fn count_encoders(&mut self, dl: f32, dr: f32) {
        let per_count = create2::METRES_PER_COUNT as f64;
        // Not quadrature: counts only go up, whatever the direction (OI spec, packets 43/44).
        self.encoder_frac.0 += dl.abs() as f64 / per_count;
        self.encoder_frac.1 += dr.abs() as f64 / per_count;
        let whole_l = self.encoder_frac.0.floor();
        let whole_r = self.encoder_frac.1.floor();
        self.encoder_frac.0 -= whole_l;
        self.encoder_frac.1 -= whole_r;
        self.encoder_left = self.encoder_left.wrapping_add(whole_l as u16);
        self.encoder_right = self.encoder_right.wrapping_add(whole_r as u16);
    }

    /// Pushes the footprint out of every obstacle it overlaps; returns the deepest contact point.
    fn resolve_contacts(
        &mut self,
        solids: &[(Shape, f32)],
        moving: &[MovingObstacle],
    ) -> Option<Vec2> {
        let r = create2::FOOTPRINT_RADIUS_M;
        let mut deepest: Option<(f32, Vec2)> = None;
        for _ in 0..3 {
            let mut moved = false;
            for (shape, z0) in solids {
                if *z0 >= BODY_HEIGHT_M {
                    continue;
                }
                let (q, d) = shape.closest(self.position);
                if d < r {
                    let push = if d > 1e-6 {
                        (self.position - q) * (1.0 / d)
                    } else {
                        -Vec2::from_angle(self.yaw)
                    };
                    self.position = q + push * r;
                    if deepest.is_none_or(|(depth, _)| r - d > depth) {
                        deepest = Some((r - d, q));
                    }
                    moved = true;
                }
            }
            for m in moving {
                let rel = self.position - m.position;
                let d = rel.length();
                let min = r + m.radius;
                if d < min {
                    let n = if d > 1e-6 { rel * (1.0 / d) } else { -Vec2::from_angle(self.yaw) };
                    self.position = m.position + n * min;
                    let point = m.position + n * m.radius;
                    if deepest.is_none_or(|(depth, _)| min - d > depth) {
                        deepest = Some((min - d, point));
                    }
                    moved = true;
                }
            }
            if !moved {
                break;
            }
        }
        // A touch within a millimetre still counts as contact, so resting against a wall is one
        // collision, not one per step.
        if deepest.is_none() {
            for (shape, z0) in solids {
                if *z0 < BODY_HEIGHT_M {
                    let (q, d) = shape.closest(self.position);
                    if d < r + 1e-3 {
                        return Some(q);
                    }
                }
            }
            for m in moving {
                let rel = self.position - m.position;
                if rel.length() < r + m.radius + 1e-3 {
                    return Some(m.position + rel.normalized() * m.radius);
                }
            }
        }
        deepest.map(|(_, p)| p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wheels_clamp_independently() {
        // Spin in place saturates both wheels at ±0.5.
        assert_eq!(wheel_speeds(0.0, 10.0), (-0.5, 0.5));
        // Full speed with a turn: the outer wheel saturates, the inner one keeps its value.
        let (l, r) = wheel_speeds(0.5, 1.0);
        assert!((l - (0.5 - 0.1175)).abs() < 1e-6, "{l}");
        assert_eq!(r, 0.5);
        assert_eq!(wheel_speeds(0.3, 0.0), (0.3, 0.3));
    }

    #[test]
    fn acceleration_is_limited_and_odometry_tracks_a_straight_line() {
        let mut b =
            Base::new(Vec2::default(), 0.0, BaseParams { slip_sigma: 0.0, ..Default::default() });
        let mut rng = Rng::new(1);
        b.step(0.1, Twist::new(0.5, 0.0), &[], &[], &mut rng);
        assert!((b.wheel_left - 0.1).abs() < 1e-6);
        for _ in 0..100 {
            b.step(0.01, Twist::new(0.5, 0.0), &[], &[], &mut rng);
        }
        assert!((b.twist().linear_mps - 0.5).abs() < 1e-6);
        assert!((b.odom_position.x - b.position.x).abs() < 1e-4);
        let counts = b.encoder_left as f32 * create2::METRES_PER_COUNT;
        assert!((counts - b.position.x).abs() < 0.001, "{counts} vs {}", b.position.x);
    }

    fn drive_into(wall: Shape, yaw: f32) -> Base {
        let mut b = Base::new(Vec2::default(), yaw, BaseParams::default());
        let mut rng = Rng::new(2);
        let solids = [(wall, 0.0)];
        let mut hits = 0;
        for _ in 0..400 {
            if b.step(1.0 / 60.0, Twist::new(0.3, 0.0), &solids, &[], &mut rng) {
                hits += 1;
            }
        }
        assert_eq!(hits, 1, "pressing against a wall is one collision");
        assert_eq!(b.collisions, 1);
        // The footprint stays outside the wall.
        assert!(wall.closest(b.position).1 >= create2::FOOTPRINT_RADIUS_M - 1e-3);
        b
    }

    #[test]
    fn bumper_side_follows_the_contact_angle() {
        let wall = Shape::Segment { a: Vec2::new(1.0, -5.0), b: Vec2::new(1.0, 5.0) };
        let head_on = drive_into(wall, 0.0);
        assert_eq!(head_on.bumpers, Bumpers { left: true, right: true });
        // Heading 40° to the right of the wall normal: the wall is met on the left front.
        let left = drive_into(wall, (-40f32).to_radians());
        assert_eq!(left.bumpers, Bumpers { left: true, right: false });
        let right = drive_into(wall, 40f32.to_radians());
        assert_eq!(right.bumpers, Bumpers { left: false, right: true });
    }

    #[test]
    fn table_tops_pass_over_but_legs_and_people_collide() {
        let mut b = Base::new(Vec2::default(), 0.0, BaseParams::default());
        let mut rng = Rng::new(3);
        let top = (Shape::rect(Vec2::new(0.6, 0.0), Vec2::new(0.3, 0.3), 0.0), 0.71);
        for _ in 0..60 {
            assert!(!b.step(1.0 / 30.0, Twist::new(0.3, 0.0), &[top], &[], &mut rng));
        }
        let person = MovingObstacle { position: b.position + Vec2::new(0.6, 0.0), radius: 0.25 };
        let mut hit = false;
        for _ in 0..60 {
            hit |= b.step(1.0 / 30.0, Twist::new(0.3, 0.0), &[top], &[person], &mut rng);
        }
        assert!(hit);
        assert!((b.position - person.position).length() >= 0.17 + 0.25 - 1e-3);
    }

    /// The authors' ω noise as the base applies it.
    const SIGMA: f32 = CODE_OMEGA_NOISE_RADPS;

    fn noisy(seed: u64) -> (Base, Rng) {
        let params = BaseParams { omega_noise_radps: SIGMA, ..Default::default() };
        (Base::new(Vec2::default(), 0.0, params), Rng::new(seed))
    }

    /// The noise added to ω before the wheel clamp, after each of `steps` steps of `dt` under a
    /// straight command.
    fn noise_trace(seed: u64, dt: f32, steps: usize) -> Vec<f32> {
        let (mut b, mut rng) = noisy(seed);
        (0..steps)
            .map(|_| {
                b.step(dt, Twist::new(0.3, 0.0), &[], &[], &mut rng);
                b.omega_noise
            })
            .collect()
    }

    /// Std of the executed ω over 60 s of a straight command under N(0, σ) at 60 Hz.
    fn executed_omega_std(sigma: f32) -> (f64, f64) {
        let params = BaseParams { omega_noise_radps: sigma, ..Default::default() };
        let (mut b, mut rng) = (Base::new(Vec2::default(), 0.0, params), Rng::new(11));
        let (mut sum, mut sq, n) = (0.0f64, 0.0f64, 3600);
        for _ in 0..n {
            b.step(1.0 / 60.0, Twist::new(0.3, 0.0), &[], &[], &mut rng);
            let w = b.twist().angular_radps as f64;
            sum += w;
            sq += w * w;
        }
        let mean = sum / n as f64;
        ((sq / n as f64 - mean * mean).sqrt(), mean)
    }

    /// The noise task's actual effect: the wheels' acceleration limit (1 m/s²) lets only part of
    /// N(0, σ) at 60 Hz reach the executed ω.
    #[test]
    fn the_wheel_acceleration_limit_passes_a_fraction_of_the_omega_noise() {
        // A per-step change of at most 2·(1 m/s²·1/60 s)/0.235 m = 0.14 rad/s cannot follow a
        // target that jumps by ~0.7 σ every step: the executed ω is smoother and smaller.
        let (code, mean) = executed_omega_std(CODE_OMEGA_NOISE_RADPS);
        let (paper, _) = executed_omega_std(PAPER_OMEGA_NOISE_RADPS);
        eprintln!(
            "executed ω std: {code:.3} rad/s under σ {CODE_OMEGA_NOISE_RADPS} (code), {paper:.3} \
             rad/s under σ {PAPER_OMEGA_NOISE_RADPS} (paper)"
        );
        let passed = code / CODE_OMEGA_NOISE_RADPS as f64;
        assert!((0.35..0.47).contains(&passed), "{passed}");
        assert!(mean.abs() < 0.05, "zero-mean noise stays zero-mean: {mean}");
        // The paper's σ is 8.5 times the code's; the wheels pass a smaller share of it (0.57 against
        // 0.20 rad/s executed: the acceleration limit, not the noise, bounds the executed ω).
        let paper_passed = paper / PAPER_OMEGA_NOISE_RADPS as f64;
        assert!(paper > 2.0 * code && paper_passed < passed, "{paper} vs {code}");
    }

    #[test]
    fn omega_noise_turns_a_straight_command() {
        let (mut b, mut rng) = noisy(4);
        let mut max_turn = 0.0f32;
        for _ in 0..600 {
            b.step(1.0 / 60.0, Twist::new(0.3, 0.0), &[], &[], &mut rng);
            // The noise reaches the wheels: the requested wheel speeds differ by ω_noise · base
            // (1 mm/s quantisation; no clamp at 0.3 m/s unless |ω_noise| > 1.7 rad/s).
            let (l, r) = b.requested_mmps;
            let implied = (r - l) as f32 / 1000.0 / create2::WHEEL_BASE_M;
            if b.omega_noise.abs() < 1.7 {
                assert!((implied - b.omega_noise).abs() < 0.01, "{implied} vs {}", b.omega_noise);
            }
            max_turn = max_turn.max(b.twist().angular_radps.abs());
        }
        assert!(max_turn > 0.3, "{max_turn}");
        assert!(b.yaw.abs() > 1e-3 && b.position.y.abs() > 1e-4, "the path bends: {b:?}");

        // Without the noise the same command drives exactly straight.
        let mut quiet = Base::new(Vec2::default(), 0.0, BaseParams::default());
        let mut rng = Rng::new(4);
        for _ in 0..600 {
            quiet.step(1.0 / 60.0, Twist::new(0.3, 0.0), &[], &[], &mut rng);
            assert_eq!(quiet.omega_noise, 0.0);
            assert_eq!(quiet.requested_mmps, (300, 300));
            assert_eq!(quiet.twist().angular_radps, 0.0);
        }
        assert_eq!((quiet.yaw, quiet.position.y), (0.0, 0.0));
    }

    #[test]
    fn omega_noise_is_zero_mean_normal_with_the_stated_sigma() {
        let xs = noise_trace(5, 1.0 / 60.0, 6000);
        let n = xs.len() as f32;
        let mean = xs.iter().sum::<f32>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n;
        // 6000 draws: the mean's standard error is σ/√n ≈ 0.0065, the std's ≈ 0.9 %.
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var.sqrt() - SIGMA).abs() < 0.025, "std {}", var.sqrt());
        // Normal, not merely the right spread: ≈ 68.3 % within 1σ and ≈ 95.4 % within 2σ (a
        // uniform of that std would give 57.7 % and 100 %).
        let within = |k: f32| xs.iter().filter(|x| x.abs() <= k * SIGMA).count() as f32 / n;
        assert!((within(1.0) - 0.683).abs() < 0.03, "{}", within(1.0));
        assert!((within(2.0) - 0.954).abs() < 0.015, "{}", within(2.0));
        // Fresh draws, not a drifting or filtered signal: no lag-1 correlation.
        let lag1 = xs.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum::<f32>() / n / var;
        assert!(lag1.abs() < 0.05, "lag-1 correlation {lag1}");
    }

    #[test]
    fn omega_noise_is_resampled_at_60_hz_whatever_the_step() {
        // One new value per 1/60 s of simulated time: every step at 60 Hz (the simulator's
        // physics rate, two substeps per 30 fps frame), every 2nd at 120 Hz, every 4th at 240 Hz.
        for (dt, per_draw) in [(1.0 / 60.0, 1usize), (1.0 / 120.0, 2), (1.0 / 240.0, 4)] {
            let steps = 1200;
            let xs = noise_trace(6, dt, steps);
            let changes = xs.windows(2).filter(|w| w[0] != w[1]).count() + 1;
            let expected = steps / per_draw;
            assert!(changes.abs_diff(expected) <= 1, "dt {dt}: {changes} draws, not {expected}");
            // Between draws the value holds (a step within a period changes nothing).
            let longest_hold = xs.chunk_by(|a, b| a == b).map(<[f32]>::len).max();
            assert_eq!(longest_hold, Some(per_draw), "dt {dt}");
        }
    }

    #[test]
    fn omega_noise_is_deterministic_for_a_seed() {
        let a = noise_trace(7, 1.0 / 60.0, 300);
        assert_eq!(a, noise_trace(7, 1.0 / 60.0, 300));
        assert_ne!(a, noise_trace(8, 1.0 / 60.0, 300));
    }
}

//! One Create 2 kinematics for the simulator and the emulator: the same command
//! sequence, sent every frame as inference sends it, gives the same odometry in the simulator's
//! base and in the real base driver's odometry from the emulated robot's encoder stream.

use ms3l_drivers::create2::driver::{BaseDriver, DriverConfig};
use ms3l_drivers::create2::emulator::Emulator;
use ms3l_schemas::{BaseCmd, CommandSource};
use ms3l_sim::Twist;
use ms3l_sim::base::{Base, BaseParams};
use ms3l_sim::geometry::Vec2;
use ms3l_sim::rng::Rng;

const FRAME_S: f64 = 1.0 / 30.0;
/// (v m/s, ω rad/s, seconds): straight, arcs, a spin, a clamped fast turn, reversing.
const SEQUENCE: [(f32, f32, f64); 6] = [
    (0.3, 0.0, 2.0),
    (0.2, 1.0, 1.5),
    (0.0, -2.0, 1.0),
    (0.5, 1.5, 2.0),
    (-0.2, 0.0, 1.0),
    (0.4, -0.6, 2.5),
];

#[test]
fn simulator_and_emulator_give_the_same_odometry_for_the_same_commands() {
    for accel in [1.0f32, f32::INFINITY] {
        let params =
            BaseParams { wheel_accel_mps2: accel, slip_sigma: 0.0, omega_noise_radps: 0.0 };
        let mut sim = Base::new(Vec2::default(), 0.0, params);
        let mut rng = Rng::new(7);

        let mut emu = Emulator::new();
        emu.wheel_accel_mps2 = f64::from(accel);
        let mut driver = BaseDriver::new(DriverConfig::default(), 0).unwrap();
        emu.receive(&driver.connect_bytes());
        let (mut now_ns, mut out) = (0u64, vec![]);

        for &(v, w, seconds) in &SEQUENCE {
            for _ in 0..(seconds / FRAME_S).round() as usize {
                // As the simulator's world steps its base.
                let substeps = ms3l_sim::world::PHYSICS_SUBSTEPS;
                for _ in 0..substeps {
                    let dt = (FRAME_S / f64::from(substeps)) as f32;
                    sim.step(dt, Twist::new(v, w), &[], &[], &mut rng);
                }
                // The same command reaches the driver, which drives the emulator in ≈ 1 ms steps.
                driver.on_command(now_ns, &BaseCmd::new(v, w, CommandSource::Nav));
                const STEPS: usize = 32;
                for _ in 0..STEPS {
                    now_ns += (FRAME_S * 1e9) as u64 / STEPS as u64;
                    out.clear();
                    driver.tick(now_ns, &mut out);
                    emu.receive(&out);
                    out.clear();
                    emu.advance(FRAME_S / STEPS as f64, &mut out);
                    driver.on_bytes(now_ns, &out, |_| {}, |_| {});
                }
            }
        }
        let s = *driver.state();
        let path = sim.odom_travelled_m;
        let m = driver.metrics(now_ns);
        let dx = f64::from(sim.odom_position.x) - s.x_m;
        let dy = f64::from(sim.odom_position.y) - s.y_m;
        let heading = ms3l_sim::geometry::wrap_angle(sim.odom_yaw - s.theta_rad as f32);
        let total_turn: f64 = SEQUENCE.iter().map(|&(_, w, t)| f64::from(w.abs()) * t).sum();
        assert!(path > 2.5, "{path}");
        assert!(
            (m.travelled_m - path).abs() < 0.01 * path,
            "accel {accel}: path {} vs {path}",
            m.travelled_m
        );
        assert!(
            (dx * dx + dy * dy).sqrt() < 0.01 * path,
            "accel {accel}: position off by ({dx}, {dy}) over {path} m"
        );
        assert!(
            f64::from(heading.abs()) < 0.01 * total_turn,
            "accel {accel}: heading off by {heading} rad"
        );
    }
}

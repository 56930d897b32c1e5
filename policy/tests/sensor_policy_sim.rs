//! The sensor policy on the simulator's frames, with the camera driver's StereoSGBM depth (what
//! π_s gets on the robot): it cruises in clear corridors and turns near walls.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use ms3l_policy::control::{Controller, NoNetworks, Observation};
use ms3l_policy::profile::Profile;
use ms3l_policy::sensor_policy::{self, CameraMount, SensorPolicyParams, SensorState};
use ms3l_schemas::ControlMode;
use ms3l_sim::{DepthMode, Scene, Sim, SimConfig};

const W: u32 = 336;
const H: u32 = 188;

fn scene(name: &str) -> Scene {
    ms3l_sim::scene::load(&ms3l_sim::scene::resolve(name).unwrap()).unwrap()
}

fn controller(scene: &Scene) -> Controller<NoNetworks> {
    let mut control = Profile::builtin("code").unwrap().control;
    control.camera_mount = Some(CameraMount {
        height_m: scene.robot.camera_height_m,
        tilt_rad: scene.robot.camera_tilt_rad,
    });
    Controller::new(control, ControlMode::Sensor, None)
}

/// What the robot senses now, with no operator.
fn observation<'a>(sim: &Sim, rgb: &'a [u8], depth: &'a [f32]) -> Observation<'a> {
    Observation {
        rgb,
        rgb_size: (W as usize, H as usize),
        rgb_stride: W as usize * 3,
        depth,
        depth_size: (W as usize, H as usize),
        sonar: sim.last_sonar_ranges(),
        human: None,
        takeover: false,
        base: sim.base_state(),
    }
}

/// Straight, centred and clear: the expert goes straight, nothing within 3 m ahead of the
/// footprint, at least 0.75 m to either wall, nobody within 3 m.
fn clear_straight_corridor(sim: &Sim) -> bool {
    let r = ms3l_schemas::limits::create2::FOOTPRINT_RADIUS_M;
    let ahead =
        [-r, 0.0, r].map(|off| sim.clearance(0.0, off)).into_iter().fold(f32::MAX, f32::min);
    let sides = sim
        .clearance(std::f32::consts::FRAC_PI_2, 0.0)
        .min(sim.clearance(-std::f32::consts::FRAC_PI_2, 0.0));
    sim.expert_twist().angular_radps.abs() < 0.05
        && ahead > 3.0
        && sides > 0.75
        && sim.nearest_person_m() > 3.0
}

/// (clear frames, cruising with the floor mask, cruising without it) over the expert's drive.
fn cruise_on_clear_frames(name: &str, seconds: f64) -> (u32, u32, u32) {
    let scene = scene(name);
    let mut control = controller(&scene);
    let config = SimConfig {
        seed: 1,
        width: W,
        height: H,
        depth_mode: DepthMode::Sgbm,
        ..SimConfig::default()
    };
    let mut sim = Sim::new(scene, config).unwrap();
    let n = sim.camera().pixels();
    let (mut rgb, mut depth) = (vec![0u8; n * 3], vec![0f32; n]);
    let (mut clear, mut masked, mut raw) = (0, 0, 0);
    for _ in 0..(seconds * 30.0) as u64 {
        sim.render(&mut rgb, &mut depth).unwrap();
        let sonar = sim.last_sonar_ranges();
        if clear_straight_corridor(&sim) {
            let out = control.step(&observation(&sim, &rgb, &depth)).unwrap();
            let before = sensor_policy::decide(
                &SensorPolicyParams::code(),
                &depth,
                W as usize,
                H as usize,
                sonar.0,
                sonar.1,
            );
            clear += 1;
            masked += u32::from(out.sensor.omega == 0.0);
            raw += u32::from(before.omega == 0.0);
        }
        let expert = sim.expert_twist();
        sim.step(expert);
    }
    (clear, masked, raw)
}

#[test]
fn the_sensor_policy_cruises_in_clear_straight_corridors() {
    for (name, at_least) in [("hallway", 0.75), ("atrium", 0.9)] {
        let (clear, masked, raw) = cruise_on_clear_frames(name, 60.0);
        let (m, r) = (masked as f64 / clear as f64, raw as f64 / clear as f64);
        eprintln!(
            "{name}: {clear} clear frames, cruising {:.1} % (floor counted as near: {:.1} %)",
            100.0 * m,
            100.0 * r
        );
        assert!(clear > 300, "{name}: only {clear} clear frames");
        assert!(m >= at_least, "{name}: cruises on {:.1} % of clear frames", 100.0 * m);
        // Before the floor was known, the floor alone made every clear frame a turn.
        assert!(r < 0.05, "{name}: {:.1} % cruising with the floor as an obstacle", 100.0 * r);
    }
}

fn decide_facing(material: &str, distance_m: f32) -> sensor_policy::SensorDecision {
    let scene = ms3l_sim::scene::wall_ahead(material, distance_m).unwrap();
    let mut control = controller(&scene);
    let config =
        SimConfig { width: W, height: H, depth_mode: DepthMode::Sgbm, ..SimConfig::default() };
    let mut sim = Sim::new(scene, config).unwrap();
    let n = sim.camera().pixels();
    let (mut rgb, mut depth) = (vec![0u8; n * 3], vec![0f32; n]);
    // A few frames, so the sonars have pinged.
    for _ in 0..4 {
        sim.render(&mut rgb, &mut depth).unwrap();
        sim.step(ms3l_sim::Twist { linear_mps: 0.0, angular_radps: 0.0 });
    }
    sim.render(&mut rgb, &mut depth).unwrap();
    control.step(&observation(&sim, &rgb, &depth)).unwrap().sensor
}

#[test]
fn the_sensor_policy_turns_near_a_wall() {
    // A textured wall 1.2 m ahead: the depth sees it and π_s turns (the floor mask keeps it).
    let d = decide_facing("poster", 1.2);
    assert!(
        matches!(d.state, SensorState::DepthTurnLeft | SensorState::DepthTurnRight)
            && d.omega != 0.0,
        "{d:?}"
    );
    // A plain wall 0.35 m ahead: stereo has next to nothing there (SGBM's few matches on plain
    // paint this close are wrong), yet π_s must not drive on.
    let d = decide_facing("paint", 0.35 + 0.1);
    assert!(d.omega != 0.0 || d.v < 0.0, "{d:?}");
    assert!(d.valid_fraction < 0.5, "{d:?}");
    // A far brick wall with open floor: cruise.
    let d = decide_facing("brick", 6.0);
    assert_eq!(d.omega, 0.0, "{d:?}");
}

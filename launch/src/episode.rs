//! Evaluation episodes in the simulator with a given driver: the expert (human baseline) or the
//! sensor policy (sensor baseline), 250 s, the paper's metrics.

use ms3l_learn::sensor_policy::{SensorPolicyParams, decide};
use ms3l_schemas::limits::normalised::{OMEGA_SCALE_RADPS, V_SCALE_MPS};
use ms3l_sim::{Metrics, Scene, Sim, SimConfig, SimError};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Driver {
    Expert,
    Sensor(SensorPolicyParams),
}

/// Runs one episode of `seconds`. The sensor policy sees what the robot would: `model` depth at
/// `width`×`height` and the latest sonar reading.
pub fn run(
    scene: Scene,
    driver: Driver,
    seed: u64,
    seconds: f64,
    omega_noise: bool,
    (width, height): (u32, u32),
) -> Result<Metrics, SimError> {
    let mut config = SimConfig { seed, width, height, ..SimConfig::default() };
    if omega_noise {
        config.base.omega_noise_radps = 0.5;
    }
    let mut sim = Sim::new(scene, config)?;
    let n = sim.camera().pixels();
    let (mut left, mut depth) = (vec![0u8; n * 3], vec![0f32; n]);
    let mut sonar = (None, None);
    for _ in 0..(seconds * 30.0).round() as u64 {
        let command = match driver {
            Driver::Expert => sim.expert_twist(),
            Driver::Sensor(params) => {
                sim.render(&mut left, &mut depth)?;
                if let Some(r) = sim.take_sonar() {
                    sonar = (r.left().ok().flatten(), r.right().ok().flatten());
                }
                let d = decide(&params, &depth, width as usize, height as usize, sonar.0, sonar.1);
                (d.v * V_SCALE_MPS, d.omega * OMEGA_SCALE_RADPS)
            }
        };
        sim.step(command);
    }
    Ok(sim.metrics())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hallway() -> Scene {
        ms3l_sim::scene::load(&ms3l_sim::scene::resolve("hallway").unwrap()).unwrap()
    }

    #[test]
    fn the_sensor_policy_drives_the_simulated_robot() {
        let m =
            run(hallway(), Driver::Sensor(SensorPolicyParams::code()), 1, 40.0, false, (128, 96))
                .unwrap();
        // It moves along the corridor on its own sensors (how well is the evaluation's business).
        assert!(m.travelled_m > 8.0, "{m:?}");
        let expert = run(hallway(), Driver::Expert, 1, 40.0, false, (16, 16)).unwrap();
        assert!(
            expert.travelled_m > m.travelled_m,
            "the expert is the better driver: {expert:?} vs {m:?}"
        );
    }
}

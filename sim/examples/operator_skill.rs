//! The simulated operator's skill: distance to the first collision and collisions per scene and
//! noise σ, over seeds (`cargo run --release -p ms3l-sim --example operator_skill -- SECONDS SEEDS`).

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]
use ms3l_sim::OperatorModel;
use ms3l_sim::base::{CODE_OMEGA_NOISE_RADPS, PAPER_OMEGA_NOISE_RADPS};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(250.0);
    let seeds: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    for operator in [OperatorModel::Human, OperatorModel::Oracle] {
        for (scene_name, noise) in [
            ("hallway", 0.0),
            ("hallway-busy", 0.0),
            ("classroom", 0.0),
            ("hallway", CODE_OMEGA_NOISE_RADPS),
            ("hallway", PAPER_OMEGA_NOISE_RADPS),
        ] {
            let scene =
                ms3l_sim::scene::load(&ms3l_sim::scene::resolve(scene_name).unwrap()).unwrap();
            let mut line = format!("{operator:?} {scene_name:13} noise {noise:4} rad/s:");
            let (mut collided, mut first) = (0, 0.0);
            for seed in 0..seeds {
                let m = ms3l_sim::world::run_operator_episode(
                    scene.clone(),
                    seed,
                    seconds,
                    noise,
                    operator,
                )
                .unwrap();
                collided += u32::from(m.collisions > 0);
                first += m.distance_to_first_collision_m;
                line += &format!(" {:.0}m/{}c", m.distance_to_first_collision_m, m.collisions);
            }
            println!(
                "{line}  | {collided}/{seeds} trials collided, mean distance to first {:.0} m",
                first / seeds as f64
            );
        }
    }
}

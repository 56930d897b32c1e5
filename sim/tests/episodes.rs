//! Whole episodes: determinism, the expert's skill, metrics.

use ms3l_sim::scene;
use ms3l_sim::world::{EPISODE_CAP_S, run_expert_episode};
use ms3l_sim::{DepthMode, Sim, SimConfig, Twist};

fn load(name: &str) -> ms3l_sim::Scene {
    scene::load(&scene::resolve(name).unwrap()).unwrap()
}

fn frames(seed: u64, n: usize) -> (Vec<Vec<u8>>, Vec<Vec<u32>>, ms3l_schemas::SimTruth) {
    let config = SimConfig {
        seed,
        width: 128,
        height: 96,
        depth_mode: DepthMode::Model,
        ..SimConfig::default()
    };
    let mut sim = Sim::new(load("hallway-busy"), config).unwrap();
    let (mut images, mut depths) = (vec![], vec![]);
    for k in 0..n {
        let mut left = vec![0u8; 128 * 96 * 3];
        let mut depth = vec![0f32; 128 * 96];
        sim.render(&mut left, &mut depth).unwrap();
        images.push(left);
        depths.push(depth.iter().map(|d| d.to_bits()).collect());
        sim.step(Twist::new(0.3, 0.4 * (k as f32 / 7.0).sin()));
    }
    (images, depths, sim.truth())
}

#[test]
fn same_seed_and_commands_give_identical_frames_and_trajectory() {
    let a = frames(11, 40);
    let b = frames(11, 40);
    assert!(a == b);
    let c = frames(12, 40);
    assert!(a.0 != c.0, "another seed, another world");
}

#[test]
fn the_expert_drives_the_hallway_without_collisions() {
    // The bar: ≥ 200 s of 250 s without a collision in at least 4 of 5 seeds. It must also
    // drive the route, not stand still: ≥ 80 m (the loop is 38 m).
    let mut good = 0;
    let mut report = Vec::new();
    for seed in 0..5 {
        let m = run_expert_episode(load("hallway"), seed, EPISODE_CAP_S, false).unwrap();
        report.push(format!(
            "seed {seed}: {:.0} s clear, {:.0} m",
            m.time_to_first_collision_s, m.travelled_m
        ));
        if m.time_to_first_collision_s >= 200.0 && m.travelled_m >= 80.0 {
            good += 1;
        }
    }
    assert!(good >= 4, "{report:?}");
}

#[test]
fn metrics_count_collisions_and_cap_at_250_s() {
    let mut sim =
        Sim::new(load("hallway"), SimConfig { width: 16, height: 16, ..SimConfig::default() })
            .unwrap();
    // Turn left towards the inner wall and drive into it.
    for _ in 0..15 {
        sim.step(Twist::new(0.0, 3.0));
    }
    let mut frames = 0;
    while sim.metrics().collisions == 0 && frames < 300 {
        sim.step(Twist::new(0.3, 0.0));
        frames += 1;
    }
    let m = sim.metrics();
    assert_eq!(m.collisions, 1);
    assert!(m.time_to_first_collision_s > 0.5 && m.time_to_first_collision_s < 10.0, "{m:?}");
    let at_collision = m.distance_to_first_collision_m;
    assert!(at_collision > 0.1 && (at_collision - m.travelled_m).abs() < 0.02, "{m:?}");
    // Pressing on is the same collision; backing off and hitting again is a new one.
    for _ in 0..30 {
        sim.step(Twist::new(0.3, 0.0));
    }
    assert_eq!(sim.metrics().collisions, 1);
    assert!(sim.base_state().bumpers != 0);
    for _ in 0..45 {
        sim.step(Twist::new(-0.2, 0.0));
    }
    for _ in 0..90 {
        sim.step(Twist::new(0.3, 0.0));
    }
    let m = sim.metrics();
    assert_eq!(m.collisions, 2);
    // Distance counts up to the first collision only; the total goes on (reversing included).
    assert_eq!(m.distance_to_first_collision_m, at_collision);
    assert!(m.travelled_m > at_collision + 0.3, "{m:?}");
    let long = run_expert_episode(load("hallway"), 0, 300.0, false).unwrap();
    assert!(long.time_to_first_collision_s <= EPISODE_CAP_S);
    assert!(long.travelled_m > 0.0 && long.time_s > 299.0);
    // Within the cap: never more than what was driven by 250 s.
    assert!(long.distance_to_first_collision_m < long.travelled_m, "{long:?}");
}

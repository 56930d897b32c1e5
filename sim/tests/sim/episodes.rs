//! Whole episodes: determinism, the expert's skill, metrics.

use ms3l_sim::OperatorModel;
use ms3l_sim::base::PAPER_OMEGA_NOISE_RADPS;
use ms3l_sim::scene;
use ms3l_sim::world::{EPISODE_CAP_S, run_expert_episode, run_operator_episode};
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

/// What one frame of an episode shows and where the robot is, as bits.
fn frame_record(sim: &mut Sim, w: usize, h: usize) -> (Vec<u8>, Vec<u32>, String) {
    let mut left = vec![0u8; w * h * 3];
    let mut depth = vec![0f32; w * h];
    sim.render(&mut left, &mut depth).unwrap();
    let state = format!(
        "{:?} {:?} {:?} {:?} {:?}",
        sim.truth(),
        sim.base_state(),
        sim.last_sonar_ranges(),
        sim.expert_command(),
        sim.metrics()
    );
    (left, depth.iter().map(|d| d.to_bits()).collect(), state)
}

#[test]
fn a_fork_goes_on_bit_for_bit_as_the_episode_and_then_its_own_way() {
    // The operator drives the busy hallway (people, sonar noise, its own delayed decisions);
    // a fork after 3 s, driven by the same operator, shows exactly what the episode shows for
    // the next 2 s, and driving the fork otherwise leaves the episode untouched.
    for depth_mode in [DepthMode::Model, DepthMode::Sgbm] {
        let (w, h) = (96, 54);
        let config = SimConfig {
            seed: 5,
            width: w as u32,
            height: h as u32,
            depth_mode,
            ..SimConfig::default()
        };
        let (branch_at, after) = (90, 60);
        let mut reference = Sim::new(load("hallway-busy"), config.clone()).unwrap();
        let mut recorded = Vec::new();
        for _ in 0..branch_at + after {
            recorded.push(frame_record(&mut reference, w, h));
            let cmd = reference.expert_twist();
            reference.step(cmd);
        }
        let mut episode = Sim::new(load("hallway-busy"), config).unwrap();
        for expected in &recorded[..branch_at] {
            // Rendered as the reference was, in case a frame leaves anything behind.
            assert!(frame_record(&mut episode, w, h) == *expected);
            let cmd = episode.expert_twist();
            episode.step(cmd);
        }
        let mut fork = episode.fork().unwrap();
        let mut other = episode.fork().unwrap();
        for (k, expected) in recorded.iter().enumerate().skip(branch_at) {
            assert!(
                frame_record(&mut fork, w, h) == *expected,
                "{depth_mode:?}: the fork at frame {k}"
            );
            let cmd = fork.expert_twist();
            fork.step(cmd);
            // Another fork spins on the spot meanwhile.
            frame_record(&mut other, w, h);
            other.step(Twist::new(0.0, 1.5));
            assert!(
                frame_record(&mut episode, w, h) == *expected,
                "{depth_mode:?}: the episode at frame {k}"
            );
            let cmd = episode.expert_twist();
            episode.step(cmd);
        }
        let (a, b) = (other.truth(), episode.truth());
        assert!((a.theta_rad - b.theta_rad).abs() > 0.5, "the spinning fork went its own way");
    }
}

#[test]
fn the_oracle_drives_the_hallway_without_collisions() {
    // The privileged planner (every person's true state, perfect judgement): ≥ 200 s of 250 s
    // without a collision in at least 4 of 5 seeds, and it drives the route: ≥ 80 m (the loop
    // is 38 m).
    let mut good = 0;
    let mut report = Vec::new();
    for seed in 0..5 {
        let m =
            run_operator_episode(load("hallway"), seed, EPISODE_CAP_S, 0.0, OperatorModel::Oracle)
                .unwrap();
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

/// (trials with a collision, mean distance to the first collision) of the camera-only operator.
fn operator_trials(scene: &str, noise_radps: f32, seeds: u64) -> (u32, f64, Vec<String>) {
    let (mut collided, mut distance, mut report) = (0, 0.0, Vec::new());
    for seed in 0..seeds {
        let m = run_expert_episode(load(scene), seed, EPISODE_CAP_S, noise_radps).unwrap();
        collided += u32::from(m.collisions > 0);
        distance += m.distance_to_first_collision_m;
        report.push(format!("{:.0} m/{}", m.distance_to_first_collision_m, m.collisions));
    }
    (collided, distance / seeds as f64, report)
}

#[test]
fn the_camera_only_operator_collides_in_some_classroom_trials_and_fails_under_noise() {
    // As the paper's operators (§IV.C): mostly clean in the classroom, but not always (furniture
    // is where they think it is only to a few centimetres).
    let (collided, _, report) = operator_trials("classroom", 0.0, 8);
    assert!((1..=4).contains(&collided), "classroom: {collided}/8 collided: {report:?}");
    // The paper's noise task makes them clearly worse in the hallway.
    let (calm, calm_m, calm_report) = operator_trials("hallway", 0.0, 6);
    let (noisy, noisy_m, noisy_report) = operator_trials("hallway", PAPER_OMEGA_NOISE_RADPS, 6);
    assert!(
        noisy >= calm + 2 && noisy_m < 0.7 * calm_m,
        "hallway {calm}/6 collided ({calm_m:.0} m to the first) vs {noisy}/6 under noise \
         ({noisy_m:.0} m): {calm_report:?} / {noisy_report:?}"
    );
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
    let long = run_expert_episode(load("hallway"), 0, 300.0, 0.0).unwrap();
    assert!(long.time_to_first_collision_s <= EPISODE_CAP_S);
    assert!(long.travelled_m > 0.0 && long.time_s > 299.0);
    // Within the cap: never more than what was driven by 250 s.
    assert!(long.distance_to_first_collision_m < long.travelled_m, "{long:?}");
}

#[test]
fn the_operator_leaves_the_turn_stick_centred_on_straights() {
    // The paper's Fig. 5: most human labels are exactly ω = 0.
    let mut sim =
        Sim::new(load("hallway"), SimConfig { width: 16, height: 16, ..SimConfig::default() })
            .unwrap();
    let (mut frames, mut centred, mut fine) = (0u32, 0u32, 0u32);
    for _ in 0..30 * 120 {
        let cmd = sim.expert_command();
        frames += 1;
        centred += u32::from(cmd.angular == 0.0);
        // Off the coarse 1/8 grid: the stick held between its eighths.
        fine += u32::from((cmd.angular * 8.0).fract() != 0.0);
        let step = ms3l_sim::expert::STICK_STEP;
        assert_eq!((cmd.angular / step).fract(), 0.0, "{cmd:?} is not on the stick's steps");
        sim.step(sim.expert_twist());
    }
    let share = centred as f32 / frames as f32;
    let fine_share = fine as f32 / frames as f32;
    eprintln!(
        "turn stick centred on {:.1} %, between eighths on {:.1} % of 3600 frames",
        100.0 * share,
        100.0 * fine_share
    );
    assert!(share > 0.5, "{share}");
    assert!(fine_share > 0.05, "the operator uses the stick's fine steps: {fine_share}");
}

#[test]
fn progress_along_the_route_follows_the_operator_and_ignores_circling() {
    // The operator drives the loop: its progress is about its odometer's distance.
    let driven =
        run_operator_episode(load("hallway"), 0, 40.0, 0.0, OperatorModel::Oracle).unwrap();
    let progress = driven.progress_to_first_collision_m.unwrap();
    assert!(driven.distance_to_first_collision_m > 10.0, "{driven:?}");
    assert!(
        (progress - driven.distance_to_first_collision_m).abs()
            < 0.15 * driven.distance_to_first_collision_m,
        "{driven:?}"
    );
    // Circling on the spot (0.2 m/s at 1 rad/s: a 0.2 m radius) travels without getting anywhere.
    let mut sim =
        Sim::new(load("hallway"), SimConfig { width: 16, height: 16, ..SimConfig::default() })
            .unwrap();
    for _ in 0..30 * 40 {
        sim.step(Twist::new(0.2, 1.0));
    }
    // (A person walking by may bump into it: progress then stops where it was, still near 0.)
    let m = sim.metrics();
    assert!(m.travelled_m > 5.0, "{m:?}");
    assert!(m.progress_to_first_collision_m.unwrap().abs() < 0.5, "{m:?}");
}

#[test]
fn an_operator_by_the_camera_learns_the_building_as_it_drives_and_still_drives() {
    // The comparison's operator knows the walls and the furniture only once the camera has shown
    // them; the demonstration's knows the building from the start.
    let config = |operator| SimConfig { width: 16, height: 16, operator, ..SimConfig::default() };
    let knows = Sim::new(load("classroom"), config(OperatorModel::Human)).unwrap();
    let (all, total) = knows.operator_knows();
    assert_eq!(all, total);
    let mut sim = Sim::new(load("classroom"), config(OperatorModel::Camera)).unwrap();
    sim.step(sim.expert_twist());
    let (first, _) = sim.operator_knows();
    assert!(first > 0 && first < total, "after one look: {first} of {total}");
    for _ in 0..30 * 30 {
        sim.step(sim.expert_twist());
    }
    let (later, _) = sim.operator_knows();
    assert!(later > first, "it learns as it drives: {first} → {later} of {total}");
    let m = sim.metrics();
    assert!(m.travelled_m > 5.0, "it still drives: {m:?}");
}

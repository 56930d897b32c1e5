//! Splits a simulation step into its parts (render, depth model, physics + expert).

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]
use std::time::Instant;

fn main() {
    let scene = ms3l_sim::scene::load(&ms3l_sim::scene::resolve("hallway").unwrap()).unwrap();
    let mut sim = ms3l_sim::Sim::new(scene, ms3l_sim::SimConfig::default()).unwrap();
    let n = sim.camera().pixels();
    let (mut l, mut d) = (vec![0u8; n * 3], vec![0f32; n]);
    let steps: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(100);
    let t = Instant::now();
    for _ in 0..steps {
        sim.render(&mut l, &mut d).unwrap();
    }
    println!("render+depth {:.2} ms", t.elapsed().as_secs_f64() * 1000.0 / steps as f64);
    let t = Instant::now();
    for _ in 0..steps {
        sim.step(sim.expert_twist());
    }
    println!("step {:.2} ms", t.elapsed().as_secs_f64() * 1000.0 / steps as f64);
}

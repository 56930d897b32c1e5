//! Criterion bench of the renderer (colour and modelled depth at 336×188, the quick preset's
//! frame), so a regression shows. `cargo bench -p ms3l-sim` (release profile).

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use ms3l_sim::{DepthMode, Sim, SimConfig};

fn benches(c: &mut Criterion) {
    let path = ms3l_sim::scene::resolve("hallway").expect("the hallway scene");
    let scene = ms3l_sim::scene::load(&path).expect("it loads");
    let config =
        SimConfig { width: 336, height: 188, depth_mode: DepthMode::Model, ..SimConfig::default() };
    let mut sim = Sim::new(scene, config).expect("a simulator");
    let mut rgb = vec![0u8; 336 * 188 * 3];
    let mut depth = vec![0f32; 336 * 188];
    c.bench_function("render_336x188_model_depth", |b| {
        b.iter(|| sim.render(&mut rgb, &mut depth).unwrap())
    });
}

criterion_group!(render, benches);
criterion_main!(render);

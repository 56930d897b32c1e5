//! `ms3l sim bench`: simulation steps per second on one core (physics + stereo render + depth +
//! sonar + people + expert), at 672×376 and 128×128, for both depth modes.

use std::time::Instant;

use ms3l_sim::{DepthMode, Scene, Sim, SimConfig, SimError};

/// The rate of one (size, depth mode, eyes) configuration.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BenchResult {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// How depth was made.
    pub depth_mode: DepthMode,
    /// Full simulation steps per second (the median chunk's rate).
    pub steps_per_s: f64,
    /// Both eyes rendered every step (in `model` mode the right eye is otherwise skipped).
    pub stereo: bool,
}

/// Steps per timed chunk; the reported rate is the median chunk's, so a hypervisor hiccup in one
/// chunk does not move the result.
const CHUNK: usize = 10;

/// Runs `steps` full simulation steps per configuration, driven by the expert. `(mode, stereo)`
/// pairs choose the depth mode and whether the right eye is rendered even when unused.
pub fn run(
    scene: &Scene,
    steps: usize,
    sizes: &[(u32, u32)],
    modes: &[(DepthMode, bool)],
) -> Result<Vec<BenchResult>, SimError> {
    ms3l_drivers::stereo::set_threads(1)?;
    let mut results = Vec::new();
    for &(width, height) in sizes {
        for &(depth_mode, stereo) in modes {
            let config =
                SimConfig { width, height, depth_mode, stereo, seed: 1, ..SimConfig::default() };
            let mut sim = Sim::new(scene.clone(), config)?;
            let n = sim.camera().pixels();
            let (mut left, mut depth) = (vec![0u8; n * 3], vec![0f32; n]);
            // Warm-up: first frames touch every buffer.
            for _ in 0..3 {
                sim.render(&mut left, &mut depth)?;
                sim.step(sim.expert_twist());
            }
            let mut chunks = Vec::new();
            for _ in 0..steps.div_ceil(CHUNK).max(1) {
                let start = Instant::now();
                for _ in 0..CHUNK {
                    sim.render(&mut left, &mut depth)?;
                    let cmd = sim.expert_twist();
                    sim.step(cmd);
                    let _ = sim.take_sonar();
                }
                chunks.push(CHUNK as f64 / start.elapsed().as_secs_f64());
            }
            chunks.sort_by(f64::total_cmp);
            let steps_per_s = chunks[chunks.len() / 2];
            results.push(BenchResult { width, height, depth_mode, steps_per_s, stereo });
        }
    }
    Ok(results)
}

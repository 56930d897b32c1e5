//! Criterion benches of the control step's hot functions, so a regression shows: the sensor
//! policy on a 336×188 depth map, and the resize of a 336×188 frame into the quick preset's
//! 64×64 network input. `cargo bench -p ms3l-policy` (release profile).

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use ms3l_formats::image::Resizer;
use ms3l_policy::sensor_policy::{SensorPolicyParams, decide};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let (w, h) = (336usize, 188usize);
    let depth: Vec<f32> = (0..w * h)
        .map(|i| if i % 17 == 0 { f32::NAN } else { 0.6 + (i % 113) as f32 * 0.04 })
        .collect();
    let params = SensorPolicyParams::preset("code").expect("the code preset");
    c.bench_function("sensor_policy_336x188", |b| {
        b.iter(|| decide(&params, black_box(&depth), w, h, Some(1.2), None))
    });
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 31 % 251) as u8).collect();
    let mut resizer = Resizer::new((w, h), (64, 64));
    let mut out = vec![0u8; 64 * 64 * 3];
    c.bench_function("resize_336x188_to_64x64", |b| {
        b.iter(|| resizer.resize(black_box(&rgb), w * 3, &mut out).unwrap())
    });
}

criterion_group!(hot_paths, benches);
criterion_main!(hot_paths);

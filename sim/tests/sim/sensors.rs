//! Rendered depth and stereo matching on known geometry.

use ms3l_sim::geometry::Vec2;
use ms3l_sim::render::{CameraModel, Renderer};
use ms3l_sim::scene::{self, Material};
use ms3l_sim::{DepthMode, Sim, SimConfig};

/// The plain wall 2 m ahead the stereo tests use.
fn wall_scene(material: &str) -> ms3l_sim::Scene {
    scene::wall_ahead(material, 2.0).unwrap()
}

/// Fraction of wall pixels SGBM leaves invalid (outside the left band where no match can exist),
/// and the fraction of valid ones within 0.25 m of the truth.
fn sgbm_invalid_on_wall(material: &str) -> (f32, f32) {
    let scene = wall_scene(material);
    let config = SimConfig { depth_mode: DepthMode::Sgbm, ..SimConfig::default() };
    let mut sim = Sim::new(scene, config).unwrap();
    let cam = *sim.camera();
    let (mut left, mut depth) = (vec![0u8; cam.pixels() * 3], vec![0f32; cam.pixels()]);
    sim.render(&mut left, &mut depth).unwrap();
    let band = ms3l_drivers::stereo::SgbmParams::for_width(cam.width).num_disparities as usize;
    let wall =
        Material::ALL.iter().position(|m| format!("{m:?}").eq_ignore_ascii_case(material)).unwrap()
            as u8;
    let (mut on_wall, mut invalid, mut right) = (0usize, 0usize, 0usize);
    for (i, (&m, d)) in sim.materials().iter().zip(&depth).enumerate() {
        if m == wall && i % cam.width as usize >= band + 8 {
            on_wall += 1;
            if !d.is_finite() {
                invalid += 1;
            } else if (d - 1.9).abs() < 0.25 {
                // The wall is 1.9 m from the eyes.
                right += 1;
            }
        }
    }
    assert!(on_wall > 50_000, "{on_wall} wall pixels");
    (invalid as f32 / on_wall as f32, right as f32 / (on_wall - invalid).max(1) as f32)
}

#[test]
fn sgbm_fails_on_plain_paint_and_works_on_posters() {
    let (paint, _) = sgbm_invalid_on_wall("paint");
    let (poster, correct) = sgbm_invalid_on_wall("poster");
    eprintln!(
        "SGBM invalid: paint {:.1} %, poster {:.1} % (matches correct {:.1} %)",
        paint * 100.0,
        poster * 100.0,
        correct * 100.0
    );
    assert!(paint > 0.5, "paint: {:.0} % invalid", paint * 100.0);
    assert!(poster < 0.1, "poster: {:.0} % invalid", poster * 100.0);
    assert!(correct > 0.95, "poster: {:.0} % of matches correct", correct * 100.0);
}

#[test]
fn model_depth_has_noise_holes_and_limits() {
    let n_valid = |material: &str, distance: f32| {
        let scene = scene::wall_ahead(material, distance).unwrap();
        let mut sim = Sim::new(scene, SimConfig::default()).unwrap();
        let cam = *sim.camera();
        let (mut left, mut depth) = (vec![0u8; cam.pixels() * 3], vec![0f32; cam.pixels()]);
        sim.render(&mut left, &mut depth).unwrap();
        let row = cam.height as usize / 2;
        let wall: Vec<f32> =
            (0..cam.width as usize).map(|u| depth[row * cam.width as usize + u]).collect();
        let valid: Vec<f32> = wall.iter().copied().filter(|d| d.is_finite()).collect();
        (valid.len() as f32 / wall.len() as f32, valid)
    };
    let (brick, values) = n_valid("brick", 3.0);
    assert!(brick > 0.9, "{brick}");
    let mean = values.iter().sum::<f32>() / values.len() as f32;
    assert!((mean - 2.9).abs() < 0.05, "{mean}");
    let (paint, _) = n_valid("paint", 3.0);
    assert!(paint < 0.6, "holes on plain paint: {paint}");
    // Closer than 0.5 m: invalid, as on the ZED.
    let (near, _) = n_valid("brick", 0.45);
    assert!(near < 0.05, "{near}");
}

#[test]
fn exact_depth_is_the_truth_within_the_zeds_range() {
    // Plain paint 3 m ahead: the noise model leaves most of it without depth, the exact mode
    // every pixel of it, at the truth; nearer than 0.5 m it is invalid as on the ZED.
    let wall = |distance: f32| {
        let scene = scene::wall_ahead("paint", distance).unwrap();
        let config = SimConfig { depth_mode: DepthMode::Exact, ..SimConfig::default() };
        let mut sim = Sim::new(scene, config).unwrap();
        let cam = *sim.camera();
        let (mut left, mut depth) = (vec![0u8; cam.pixels() * 3], vec![0f32; cam.pixels()]);
        sim.render(&mut left, &mut depth).unwrap();
        let row = cam.height as usize / 2;
        (0..cam.width as usize).map(|u| depth[row * cam.width as usize + u]).collect::<Vec<f32>>()
    };
    let far = wall(3.0);
    assert!(far.iter().all(|d| d.is_finite()), "{far:?}");
    // The wall is 2.9 m from the eyes; the row's depth along the optical axis is constant.
    assert!(far.iter().all(|d| (d - 2.9).abs() < 0.01), "{far:?}");
    assert!(wall(0.45).iter().all(|d| d.is_nan()));
    assert_eq!("exact".parse::<DepthMode>(), Ok(DepthMode::Exact));
}

#[test]
fn renderer_depth_matches_a_rotated_wall() {
    // A wall at 45°: depth along the optical axis follows the plane x + y = 3.
    let scene = scene::from_str(
        "diag.toml",
        r#"
[[walls]]
points = [[13, -10], [-7, 10]]
material = "brick"
[route]
waypoints = [[0, 0], [1, 0]]
[[starts]]
pose = [0, 0, 0]
direction = "normal"
"#,
    )
    .unwrap();
    let cam = CameraModel::zed(672, 376, 0.35, 0.0);
    let mut r = Renderer::new(cam, &scene);
    let n = cam.pixels();
    let (mut l, mut rr, mut d) = (vec![0; n * 3], vec![0; n * 3], vec![0.0; n]);
    r.render(&scene, &[], Vec2::new(0.0, 0.0), 0.0, 1, &mut l, &mut rr, &mut d);
    let (eye, _) = cam.eyes(Vec2::new(0.0, 0.0), 0.0);
    let row = 188;
    for u in [100usize, 336, 600] {
        // Ray: x = eye.x + z, y = eye.y − z·(u + 0.5 − cx)/fx; on the plane x + y = 3.
        let s = (u as f32 + 0.5 - cam.cx) / cam.fx;
        let z = (3.0 - eye.x - eye.y) / (1.0 - s);
        let got = d[row * 672 + u];
        assert!((got - z).abs() / z < 0.005, "u {u}: {got} vs {z}");
    }
}

/// Fraction of valid plain-paint pixels at `distance` m (outside SGBM's left band), per mode.
fn paint_valid_at(distance: f32, mode: DepthMode) -> f32 {
    let scene = scene::wall_ahead("paint", distance).unwrap();
    let config = SimConfig { width: 336, height: 188, depth_mode: mode, ..SimConfig::default() };
    let mut sim = Sim::new(scene, config).unwrap();
    let cam = *sim.camera();
    let (mut left, mut depth) = (vec![0u8; cam.pixels() * 3], vec![0f32; cam.pixels()]);
    let band = ms3l_drivers::stereo::SgbmParams::for_width(cam.width).num_disparities as usize;
    let (mut on_wall, mut valid) = (0usize, 0usize);
    // Several frames: the model's holes are random per block.
    for _ in 0..8 {
        sim.render(&mut left, &mut depth).unwrap();
        for (i, (&m, d)) in sim.materials().iter().zip(&depth).enumerate() {
            if m == Material::Paint as u8 && i % cam.width as usize >= band + 8 {
                on_wall += 1;
                valid += usize::from(d.is_finite());
            }
        }
        sim.step(ms3l_sim::Twist { linear_mps: 0.0, angular_radps: 0.0 });
    }
    valid as f32 / on_wall.max(1) as f32
}

#[test]
fn model_holes_on_plain_paint_follow_sgbm_with_range() {
    // SGBM finds plain paint the harder the closer it is; the model must fail the same way, or
    // π_s sees walls in the simulator that the robot's matcher would not.
    let at = [1.0, 2.0, 4.0]
        .map(|d| (paint_valid_at(d, DepthMode::Model), paint_valid_at(d, DepthMode::Sgbm)));
    eprintln!("plain paint valid (model, sgbm) at 1, 2, 4 m: {at:?}");
    // Close by, both mostly holes and within a few points of each other.
    for (model, sgbm) in &at[..2] {
        assert!((model - sgbm).abs() < 0.15, "{at:?}");
    }
    assert!(at[0].0 < 0.35 && at[0].1 < 0.35, "{at:?}");
    // Farther, both find more of the wall (SGBM less on this one dimly lit facing wall than on
    // the corridors' walls at 4-5 m, where it finds 90 %).
    assert!(at[2].0 > at[1].0 && at[2].1 > at[0].1, "{at:?}");
}

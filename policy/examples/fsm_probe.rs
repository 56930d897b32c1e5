//! Sensor-policy state histograms on the expert's drive, with and without the floor mask:
//! `cargo run --release -p ms3l-policy --example fsm_probe -- SCENE SECONDS model|sgbm [PRESET]`
//! (PRESET: `code`, the default, `code-valid` or `paper`).

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]
use ms3l_policy::sensor_policy::{CameraMount, FloorMask, SensorPolicyParams, decide_masked};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scene_name = args.get(1).map(String::as_str).unwrap_or("hallway");
    let seconds: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(60.0);
    let scene = ms3l_sim::scene::load(&ms3l_sim::scene::resolve(scene_name).unwrap()).unwrap();
    let mount = CameraMount {
        height_m: scene.robot.camera_height_m,
        tilt_rad: scene.robot.camera_tilt_rad,
    };
    let (w, h) = (336usize, 188usize);
    let depth_mode = args.get(3).map(|m| m.parse().unwrap()).unwrap_or(ms3l_sim::DepthMode::Model);
    let config = ms3l_sim::SimConfig {
        seed: 1,
        width: w as u32,
        height: h as u32,
        depth_mode,
        ..Default::default()
    };
    let mut sim = ms3l_sim::Sim::new(scene, config).unwrap();
    let mask = FloorMask::zed(mount, w, h);
    let preset = args.get(4).map(String::as_str).unwrap_or("code");
    let p = SensorPolicyParams::preset(preset).expect("a sensor-policy preset");
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0f32; w * h];
    let mut hist: std::collections::BTreeMap<String, [u32; 4]> = Default::default();
    let (mut clear, mut clear_cruise) = ([0u32; 2], [0u32; 2]);
    let mut fr = [[0f32; 3]; 2];
    let mut nb = [(0u32, 0u32); 2];
    let mut near_mat: std::collections::BTreeMap<u8, u64> = Default::default();
    for _ in 0..(seconds * 30.0) as u64 {
        sim.render(&mut rgb, &mut depth).unwrap();
        let (l, r) = sim.last_sonar_ranges();
        let pos = sim.base.position;
        let person =
            sim.crowd.people.iter().map(|q| (q.position - pos).length()).fold(f32::MAX, f32::min);
        let ex = sim.expert_twist();
        let ahead =
            [-0.17, 0.0, 0.17].map(|o| sim.clearance(0.0, o)).into_iter().fold(f32::MAX, f32::min);
        let (lw, rw) = (
            sim.clearance(std::f32::consts::FRAC_PI_2, 0.0),
            sim.clearance(-std::f32::consts::FRAC_PI_2, 0.0),
        );
        let is_clear =
            ex.angular_radps.abs() < 0.05 && person > 3.0 && ahead > 3.0 && lw.min(rw) > 0.75;
        let blocked = ahead < 1.2 || person < 1.2;
        for (k, m) in [None, Some(&mask)].into_iter().enumerate() {
            let d = decide_masked(&p, m, &depth, w, h, l, r);
            let e = hist.entry(format!("{:?}/{:?}", d.state, d.reason)).or_default();
            e[k * 2] += 1;
            if blocked {
                nb[k].1 += 1;
                if d.omega != 0.0 || d.v < 0.0 {
                    nb[k].0 += 1;
                }
            }
            if is_clear && k == 1 && d.reason == ms3l_policy::sensor_policy::SensorReason::SideNear
            {
                let mats = sim.materials();
                for (i, &z) in depth.iter().enumerate() {
                    let (u, v) = (i % w, i / w);
                    if u * 3 / w != 1 && z.is_finite() && z <= 1.5 && !mask.is_floor(v, z) {
                        *near_mat.entry(mats[i]).or_insert(0u64) += 1;
                    }
                }
            }
            if is_clear {
                let e = hist.entry(format!("clear {:?}/{:?}", d.state, d.reason)).or_default();
                e[k * 2 + 1] += 1;
                clear[k] += 1;
                if d.omega == 0.0 {
                    clear_cruise[k] += 1;
                }
                for (acc, f) in fr[k].iter_mut().zip(d.near_fraction) {
                    *acc += f;
                }
            }
        }
        sim.step(ex);
    }
    // Valid fraction per material (the last frame).
    for (k, v) in &hist {
        println!(
            "{k:40} raw {:5}  masked {:5}  (clear: raw {:5} masked {:5})",
            v[0], v[2], v[1], v[3]
        );
    }
    for (m, n) in &near_mat {
        println!("side-near pixels on {:?}: {n}", ms3l_sim::scene::Material::from_index(*m));
    }
    for k in 0..2 {
        println!(
            "blocked frames {} avoiding {:.1}%",
            nb[k].1,
            100.0 * nb[k].0 as f32 / nb[k].1.max(1) as f32
        );
        println!(
            "{}: clear frames {} cruise {:.1}% mean near fractions {:?}",
            ["raw", "masked"][k],
            clear[k],
            100.0 * clear_cruise[k] as f32 / clear[k].max(1) as f32,
            fr[k].map(|f| f / clear[k].max(1) as f32)
        );
    }
}

//! The shipped scenes load, inherit and fail with file, line and field.

use std::path::PathBuf;

use ms3l_sim::scene::{self, Direction, Material};

fn shipped(name: &str) -> ms3l_sim::Scene {
    scene::load(&scene::resolve(name).unwrap()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn every_shipped_scene_loads() {
    for name in ["hallway", "hallway-busy", "classroom", "atrium"] {
        let s = shipped(name);
        assert_eq!(s.name, name);
        assert!(
            s.start_for(Direction::Normal).is_some() && s.start_for(Direction::Reverse).is_some(),
            "{name}"
        );
        assert!(!s.solids.is_empty() && s.route.len() >= 2, "{name}");
    }
    let hallway = shipped("hallway");
    let walls: f32 = hallway.route.windows(2).map(|w| (w[1] - w[0]).length()).sum::<f32>()
        + (hallway.route[0] - hallway.route[hallway.route.len() - 1]).length();
    assert!((35.0..=45.0).contains(&walls), "hallway loop is {walls} m");
    let classroom = shipped("classroom");
    let legs = classroom.solids.iter().filter(|s| s.surface.material == Material::Metal).count();
    assert!(legs >= 100, "{legs} table and chair legs");
}

#[test]
fn busy_hallway_inherits_the_geometry_and_replaces_the_people() {
    let (calm, busy) = (shipped("hallway"), shipped("hallway-busy"));
    assert_eq!(calm.solids, busy.solids);
    assert_eq!(calm.route, busy.route);
    let count = |s: &ms3l_sim::Scene| s.pedestrians.iter().map(|g| g.count).sum::<u32>();
    assert_eq!(count(&calm), 2);
    assert_eq!(count(&busy), 10);
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ms3l-scenes-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn errors_name_the_file_line_and_field() {
    let dir = temp_dir("err");
    let base = std::fs::read_to_string(scene::resolve("hallway").unwrap()).unwrap();
    std::fs::write(dir.join("base.toml"), &base).unwrap();
    // A child whose own pedestrian is wrong: the error is in the child, at the item's line.
    std::fs::write(
        dir.join("child.toml"),
        "base = \"base.toml\"\nname = \"x\"\n\n[[pedestrians]]\nroute = [[0, 0], [1, 0]]\nspeed_mps = [2.0, 1.0]\n",
    )
    .unwrap();
    let e = scene::load(&dir.join("child.toml")).unwrap_err();
    assert_eq!(e.file, dir.join("child.toml"));
    assert_eq!(e.line, 4);
    assert_eq!(e.field, "pedestrians[0].speed_mps");
    // A broken base is reported in the base file.
    std::fs::write(
        dir.join("base.toml"),
        base.replace("ceiling_height_m = 2.6", "ceiling_height_m = 0.5"),
    )
    .unwrap();
    let e = scene::load(&dir.join("child.toml")).unwrap_err();
    assert_eq!(e.file, dir.join("base.toml"));
    assert_eq!(e.field, "ceiling_height_m");
    assert!(e.to_string().contains("base.toml:"), "{e}");
    // A missing file.
    let e = scene::load(&dir.join("nope.toml")).unwrap_err();
    assert_eq!(e.field, "file");
    std::fs::remove_dir_all(dir).unwrap();
    assert!(scene::resolve("no-such-scene").is_err());
}

#[test]
fn spread_start_poses_are_free_inside_the_scene_and_spread_both_ways() {
    let footprint = ms3l_schemas::limits::create2::FOOTPRINT_RADIUS_M;
    for name in ["hallway", "hallway-busy", "classroom", "atrium"] {
        let s = shipped(name);
        let starts = s.spread_starts(4).unwrap_or_else(|| panic!("{name}: no room for a start"));
        assert_eq!(starts.len(), 8, "{name}");
        let (lo, hi) = s.bounds();
        for (i, p) in starts.iter().enumerate() {
            let inside =
                (lo.x..=hi.x).contains(&p.position.x) && (lo.y..=hi.y).contains(&p.position.y);
            assert!(inside, "{name} start {i} at {:?} outside {lo:?}–{hi:?}", p.position);
            for solid in s.solids.iter().filter(|b| b.z0 < ms3l_sim::base::BODY_HEIGHT_M) {
                let d = solid.shape.closest(p.position).1;
                assert!(
                    d >= footprint + 0.1 - 1e-4,
                    "{name} start {i} {:?}: {d} m from a solid",
                    p.position
                );
            }
        }
        for direction in [Direction::Normal, Direction::Reverse] {
            let mine: Vec<_> = starts.iter().filter(|p| p.direction == direction).collect();
            assert_eq!(mine.len(), 4, "{name} {direction:?}");
            for (i, a) in mine.iter().enumerate() {
                for b in &mine[i + 1..] {
                    let apart = (a.position - b.position).length();
                    assert!(apart > 2.0, "{name} {direction:?}: two starts {apart} m apart");
                }
            }
        }
        // The first normal start is the scene's own (it lies on the route already).
        let own = s.start_for(Direction::Normal).unwrap();
        assert!((starts[0].position - own.position).length() < 1e-3, "{name}: {:?}", starts[0]);
        assert!((starts[0].yaw_rad - own.yaw_rad).abs() < 1e-3, "{name}");
    }
}

#[test]
fn the_operator_drives_on_along_the_route_from_every_spread_start() {
    // A start part-way along the route begins the operator and the progress count on the
    // segment it lies on: the operator drives on along the route from there, not back to the
    // first waypoint.
    // Without the two people, so that nothing but the route decides where it goes.
    let mut s = shipped("hallway");
    s.pedestrians.clear();
    for (i, start) in s.spread_starts(4).unwrap().into_iter().enumerate() {
        let config = ms3l_sim::SimConfig {
            seed: 7,
            width: 16,
            height: 16,
            direction: start.direction,
            operator: ms3l_sim::OperatorModel::Oracle,
            start: Some(start),
            ..ms3l_sim::SimConfig::default()
        };
        let mut sim = ms3l_sim::Sim::new(s.clone(), config).unwrap();
        assert!((sim.base.position - start.position).length() < 1e-4, "start {i}");
        for _ in 0..(20 * 30) {
            let cmd = sim.expert_twist();
            sim.step(cmd);
        }
        let m = sim.metrics();
        let progress = m.progress_to_first_collision_m.unwrap();
        assert_eq!(m.collisions, 0, "start {i}: {m:?}");
        assert!(progress > 0.8 * m.travelled_m && m.travelled_m > 6.0, "start {i}: {m:?}");
    }
    // A pose for the other direction is refused.
    let mut wrong = s.spread_starts(1).unwrap()[1];
    wrong.direction = Direction::Reverse;
    let config =
        ms3l_sim::SimConfig { start: Some(wrong), width: 16, height: 16, ..Default::default() };
    let e = ms3l_sim::Sim::new(s, config).err().unwrap().to_string();
    assert!(e.contains("start pose for the Reverse direction"), "{e}");
}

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

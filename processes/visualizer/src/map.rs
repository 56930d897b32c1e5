//! A scene's static geometry as a `foxglove.SceneUpdate` in frame `world` (the scene's floor
//! plan, x/y in metres, z up; `sim/truth` poses are in the same frame), plus the robot's body in
//! `base_link`. Walls are thin boxes, boxes are boxes, discs are cylinders, the route is a line on
//! the floor. Pedestrians move, so they are not part of the map.

use foxglove::schemas::{
    Color, CubePrimitive, CylinderPrimitive, LinePrimitive, Point3, Pose, Quaternion, SceneEntity,
    SceneUpdate, Timestamp, Vector3, line_primitive,
};
use ms3l_sim::Scene;
use ms3l_sim::geometry::{Shape, Vec2};

/// The fixed frame: the scene's floor plan.
pub const WORLD_FRAME: &str = "world";
/// The robot's frame: x forward, y left, z up, origin on the floor between the wheels.
pub const BASE_FRAME: &str = "base_link";

/// Drawn thickness of a wall (m). Scene walls are zero-thickness segments; a thin box reads better
/// in 3D than a line and hides nothing.
const WALL_THICKNESS_M: f64 = 0.04;

/// The rotation about +z by `yaw` (rad).
pub fn yaw_quaternion(yaw: f64) -> Quaternion {
    let half = yaw / 2.0;
    Quaternion { x: 0.0, y: 0.0, z: half.sin(), w: half.cos() }
}

/// Scene colours are linear RGB; Foxglove takes sRGB-ish values, so gamma-encode them.
fn colour(linear: [f32; 3], a: f64) -> Color {
    let enc = |c: f32| (c.clamp(0.0, 1.0) as f64).powf(1.0 / 2.2);
    Color { r: enc(linear[0]), g: enc(linear[1]), b: enc(linear[2]), a }
}

fn pose(c: Vec2, z: f64, yaw: f64) -> Pose {
    Pose {
        position: Some(Vector3 { x: c.x as f64, y: c.y as f64, z }),
        orientation: Some(yaw_quaternion(yaw)),
    }
}

fn entity(id: &str, frame: &str, timestamp: Timestamp) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp),
        frame_id: frame.into(),
        id: id.into(),
        // No lifetime: the map stays until replaced. Frame-locked, so Foxglove draws it with the
        // newest transform instead of looking one up at the (old, latched) timestamp.
        lifetime: None,
        frame_locked: true,
        ..SceneEntity::default()
    }
}

/// The scene's walls (entity `walls`), other solids (`obstacles`) and route (`route`).
pub fn scene_update(scene: &Scene, timestamp: Timestamp) -> SceneUpdate {
    let mut walls = entity("walls", WORLD_FRAME, timestamp);
    let mut obstacles = entity("obstacles", WORLD_FRAME, timestamp);
    for solid in &scene.solids {
        let (z0, z1) = (solid.z0 as f64, solid.z1 as f64);
        let z = (z0 + z1) / 2.0;
        let height = z1 - z0;
        match solid.shape {
            Shape::Segment { a, b } => {
                let d = b - a;
                walls.cubes.push(CubePrimitive {
                    pose: Some(pose((a + b) * 0.5, z, d.angle() as f64)),
                    size: Some(Vector3 { x: d.length() as f64, y: WALL_THICKNESS_M, z: height }),
                    // See-through, so the robot stays visible behind a wall.
                    color: Some(colour(solid.surface.colour, 0.6)),
                });
            }
            Shape::Rect { c, half, axis } => obstacles.cubes.push(CubePrimitive {
                pose: Some(pose(c, z, axis.angle() as f64)),
                size: Some(Vector3 { x: 2.0 * half.x as f64, y: 2.0 * half.y as f64, z: height }),
                color: Some(colour(solid.surface.colour, 1.0)),
            }),
            Shape::Circle { c, r } => obstacles.cylinders.push(CylinderPrimitive {
                pose: Some(pose(c, z, 0.0)),
                size: Some(Vector3 { x: 2.0 * r as f64, y: 2.0 * r as f64, z: height }),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Some(colour(solid.surface.colour, 1.0)),
            }),
        }
    }
    let mut route = entity("route", WORLD_FRAME, timestamp);
    if !scene.route.is_empty() {
        let kind = if scene.route_closed {
            line_primitive::Type::LineLoop
        } else {
            line_primitive::Type::LineStrip
        };
        route.lines.push(LinePrimitive {
            r#type: kind as i32,
            pose: Some(pose(Vec2::new(0.0, 0.0), 0.0, 0.0)),
            thickness: 0.03,
            scale_invariant: false,
            // 1 cm above the floor so it is not hidden in the floor plane.
            points: scene
                .route
                .iter()
                .map(|p| Point3 { x: p.x as f64, y: p.y as f64, z: 0.01 })
                .collect(),
            color: Some(Color { r: 0.1, g: 0.8, b: 0.2, a: 0.8 }),
            ..LinePrimitive::default()
        });
    }
    SceneUpdate { deletions: vec![], entities: vec![walls, obstacles, route] }
}

/// The robot's round body (Create 2 footprint, 10 cm tall) with a nose showing forward, in
/// `base_link`.
pub fn robot_entity(timestamp: Timestamp) -> SceneEntity {
    let radius = ms3l_schemas::limits::create2::FOOTPRINT_RADIUS_M as f64;
    let mut robot = entity("robot", BASE_FRAME, timestamp);
    robot.cylinders.push(CylinderPrimitive {
        pose: Some(pose(Vec2::new(0.0, 0.0), 0.05, 0.0)),
        size: Some(Vector3 { x: 2.0 * radius, y: 2.0 * radius, z: 0.1 }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(Color { r: 0.2, g: 0.4, b: 0.9, a: 1.0 }),
    });
    robot.cubes.push(CubePrimitive {
        pose: Some(pose(Vec2::new(radius as f32 * 0.75, 0.0), 0.11, 0.0)),
        size: Some(Vector3 { x: radius * 0.5, y: 0.04, z: 0.02 }),
        color: Some(Color { r: 1.0, g: 0.9, b: 0.1, a: 1.0 }),
    });
    robot
}

#[cfg(test)]
mod tests {
    use super::*;

    const BOX: &str = r#"
name = "box"
[[walls]]
points = [[0, 0], [4, 0], [4, 3], [0, 3]]
closed = true
material = "paint"
[route]
waypoints = [[1, 1], [3, 1]]
[[starts]]
pose = [1, 1, 0]
direction = "normal"
"#;

    fn scene() -> Scene {
        ms3l_sim::scene::from_str("box.toml", BOX).unwrap()
    }

    #[test]
    fn walls_become_boxes_along_their_segments() {
        let update = scene_update(&scene(), Timestamp::new(1, 0));
        let walls = update.entities.iter().find(|e| e.id == "walls").unwrap();
        assert_eq!(walls.frame_id, WORLD_FRAME);
        assert_eq!(walls.cubes.len(), 4, "closed loop of 4 points = 4 walls");
        // The first wall runs (0,0) → (4,0): centred at (2,0), 4 m long, unrotated.
        let first = walls
            .cubes
            .iter()
            .find(|c| {
                let p = c.pose.unwrap().position.unwrap();
                (p.x - 2.0).abs() < 1e-6 && p.y.abs() < 1e-6
            })
            .unwrap();
        assert!((first.size.unwrap().x - 4.0).abs() < 1e-6);
        assert!(first.pose.unwrap().orientation.unwrap().z.abs() < 1e-6);
        // The east wall (4,0) → (4,3) is turned by 90°.
        let east = walls
            .cubes
            .iter()
            .find(|c| (c.pose.unwrap().position.unwrap().x - 4.0).abs() < 1e-6)
            .unwrap();
        let q = east.pose.unwrap().orientation.unwrap();
        assert!((q.z.abs() - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-6, "{q:?}");
        let route = update.entities.iter().find(|e| e.id == "route").unwrap();
        assert_eq!(route.lines[0].points.len(), 2);
    }

    #[test]
    fn shipped_scenes_convert() {
        for name in ["hallway", "classroom", "atrium", "hallway-busy"] {
            let path = ms3l_sim::scene::resolve(name).unwrap();
            let scene = ms3l_sim::scene::load(&path).unwrap();
            let update = scene_update(&scene, Timestamp::new(1, 0));
            let primitives: usize =
                update.entities.iter().map(|e| e.cubes.len() + e.cylinders.len()).sum();
            assert_eq!(primitives, scene.solids.len(), "{name}: one primitive per solid");
        }
    }

    #[test]
    fn yaw_quaternion_is_unit_and_turns_about_z() {
        let q = yaw_quaternion(std::f64::consts::PI);
        assert!((q.z - 1.0).abs() < 1e-12 && q.w.abs() < 1e-12);
        let q = yaw_quaternion(0.3);
        assert!((q.z * q.z + q.w * q.w - 1.0).abs() < 1e-12);
    }

    #[test]
    fn robot_is_in_base_link() {
        let robot = robot_entity(Timestamp::new(1, 0));
        assert_eq!(robot.frame_id, BASE_FRAME);
        assert_eq!(robot.cylinders.len(), 1);
    }
}

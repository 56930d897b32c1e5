//! Scenes are data: TOML files in `scenes/`. A file describes walls (segments with height and
//! surface), furniture (boxes, cylinders, tables, chairs), pedestrians with routes, ceiling lights,
//! the robot's route and start poses. `base = "other.toml"` inherits every section the file does
//! not set itself. Errors name the file, the line and the field.
//!
//! The module is split by job: `file` is the TOML schema as serde reads it, `load` finds and reads
//! files (following `base`), `compile` validates the parsed files and builds the [`Scene`], and
//! `furniture` turns tables and chairs into their parts.

use std::path::PathBuf;

use serde::Deserialize;

use crate::geometry::{Shape, Vec2};

mod compile;
mod file;
mod furniture;
mod load;

pub use load::{from_str, load, resolve, wall_ahead};

/// What a surface is made of: decides its look, how stereo matching fares on it, and its echo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Material {
    /// Plain painted wall: no texture, stereo matching fails on it.
    Paint,
    /// Posters and notice boards: strong texture.
    Poster,
    /// Brick: regular texture.
    Brick,
    /// Glass: stereo sees through or fails; sonar reflects off it.
    Glass,
    /// Door: painted panel with a frame and a handle.
    Door,
    /// Wood grain (tables).
    Wood,
    /// Painted metal (legs).
    Metal,
    /// Upholstery (chairs).
    Fabric,
    /// Floor tiles with grout lines.
    Tiles,
    /// Speckled carpet.
    Carpet,
    /// Ceiling panels.
    Ceiling,
    /// Clothing of a pedestrian.
    Clothing,
}

/// Plain surfaces: the footprint (m per pixel) at which half their pixels get a stereo match.
const PLAIN_HALF_VALID_M_PER_PX: f32 = 2.1 / 175.0;
/// Plain surfaces: the logistic's width in the same unit (0.8 m at fx = 175 px).
const PLAIN_SCALE_M_PER_PX: f32 = 0.8 / 175.0;

impl Material {
    /// Every material, in discriminant order (`Material as u8` indexes this).
    pub const ALL: [Material; 12] = [
        Material::Paint,
        Material::Poster,
        Material::Brick,
        Material::Glass,
        Material::Door,
        Material::Wood,
        Material::Metal,
        Material::Fabric,
        Material::Tiles,
        Material::Carpet,
        Material::Ceiling,
        Material::Clothing,
    ];

    /// The material whose discriminant is `i` (`Material as u8`), `None` past the last one.
    pub fn from_index(i: u8) -> Option<Material> {
        Self::ALL.get(i as usize).copied()
    }

    /// Default colour (linear RGB in [0, 1]).
    pub fn default_colour(self) -> [f32; 3] {
        match self {
            Material::Paint => [0.82, 0.80, 0.74],
            Material::Poster => [0.70, 0.55, 0.40],
            Material::Brick => [0.62, 0.30, 0.22],
            Material::Glass => [0.45, 0.55, 0.60],
            Material::Door => [0.55, 0.38, 0.22],
            Material::Wood => [0.60, 0.45, 0.28],
            Material::Metal => [0.35, 0.35, 0.38],
            Material::Fabric => [0.20, 0.28, 0.50],
            Material::Tiles => [0.70, 0.70, 0.66],
            Material::Carpet => [0.35, 0.33, 0.38],
            Material::Ceiling => [0.92, 0.92, 0.90],
            Material::Clothing => [0.30, 0.30, 0.45],
        }
    }

    /// Probability that the `model` depth mode leaves a pixel of this surface invalid, for a
    /// pixel covering `metres_per_px` of it (optical-axis depth / fx).
    ///
    /// SGBM finds no unique match on transparent surfaces, and on plain ones it fails where the
    /// surface is magnified: a plain wall close by fills the 5 px matching block with one shade,
    /// far away its edges, marks and shading fit in the block. Measured with the driver's SGBM on
    /// the simulator's plain paint at 336 px (fx 175): valid 2 % at 0.5–1 m, 32 % at 1–2 m, 60 %
    /// at 2–3 m, 75 % at 3–4 m, 90 % at 4–5 m, 96 % beyond 5 m; the logistic below follows that
    /// (half valid at 12 mm per pixel, 2.1 m at 336 px) and scales with the resolution as the
    /// block does.
    pub fn depth_hole_probability(self, metres_per_px: f32) -> f32 {
        match self {
            Material::Paint | Material::Ceiling => {
                1.0 / (1.0
                    + ((metres_per_px - PLAIN_HALF_VALID_M_PER_PX) / PLAIN_SCALE_M_PER_PX).exp())
            }
            Material::Glass => 0.85,
            Material::Door => 0.3,
            Material::Metal => 0.15,
            _ => 0.02,
        }
    }
}

/// A material with its colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// What it is made of (texture, stereo holes, echo).
    pub material: Material,
    /// Base colour, linear RGB in [0, 1].
    pub colour: [f32; 3],
}

/// A static solid: a vertical prism from `z0` to `z1` over a 2-D shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Solid {
    /// Footprint on the floor plan.
    pub shape: Shape,
    /// Bottom above the floor (m).
    pub z0: f32,
    /// Top above the floor (m), > `z0`.
    pub z1: f32,
    /// What every face of the prism looks like.
    pub surface: Surface,
}

/// A ceiling light: brightens the floor plan around it (the renderer's light map).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Position on the floor plan (m); the light hangs at the ceiling.
    pub position: Vec2,
    /// Relative brightness (1 = a standard panel), ≥ 0.
    pub intensity: f32,
}

/// People walking a route.
#[derive(Debug, Clone, PartialEq)]
pub struct PedestrianGroup {
    /// Waypoints (m), at least 2.
    pub route: Vec<Vec2>,
    /// Walk the route as a loop; otherwise there and back.
    pub closed: bool,
    /// How many people walk this route.
    pub count: u32,
    /// Range (min, max) of the walking speeds drawn per person (m/s).
    pub speed_mps: [f32; 2],
    /// Chance per second that a walking person stops.
    pub stop_rate_per_s: f32,
    /// Range (min, max) of how long a stop lasts (s).
    pub stop_s: [f32; 2],
    /// Chance that a person notices the robot and waits for it instead of walking into it.
    pub yield_probability: f32,
}

/// Which way round the route the robot drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// The direction of the route: human data D_n⁰ and the self-supervised runs.
    Normal,
    /// The opposite direction: the recording-policy data D_r.
    Reverse,
}

/// Where the robot starts an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPose {
    /// Robot centre on the floor plan (m).
    pub position: Vec2,
    /// Heading (rad, CCW from +x).
    pub yaw_rad: f32,
    /// The route direction this pose starts.
    pub direction: Direction,
}

/// A spread start pose's room: the robot's footprint radius (m) ...
const START_FOOTPRINT_M: f32 = ms3l_schemas::limits::create2::FOOTPRINT_RADIUS_M;
/// ... clear of every solid by this much (m) ...
const START_CLEARANCE_M: f32 = 0.1;
/// ... with this much of its segment ahead (m), so a start does not face a corner's wall.
const START_AHEAD_M: f32 = 2.0;
/// A start without room moves on along the route by this (m) ...
const START_STEP_M: f32 = 0.25;
/// ... at most this far (m).
const START_SEARCH_M: f32 = 4.0;

/// Where the sensors sit on the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotMount {
    /// Height of the camera's optical centres above the floor (m).
    pub camera_height_m: f32,
    /// Downward tilt of the camera (rad, positive = looking down).
    pub camera_tilt_rad: f32,
    /// Height of the two sonars above the floor (m).
    pub sonar_height_m: f32,
}

impl Default for RobotMount {
    fn default() -> Self {
        Self { camera_height_m: 0.35, camera_tilt_rad: 0.0, sonar_height_m: 0.15 }
    }
}

/// A loaded, validated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// `name` of the file, or its file stem.
    pub name: String,
    /// Free text for people (may be empty).
    pub description: String,
    /// Floor to ceiling (m), in (1, 20).
    pub ceiling_height_m: f32,
    /// The floor plane's look (default tiles).
    pub floor: Surface,
    /// The ceiling plane's look (default ceiling panels).
    pub ceiling: Surface,
    /// Light level everywhere before the ceiling lights add theirs (0–1).
    pub ambient: f32,
    /// Walls and furniture parts, in file order (walls, boxes, cylinders, tables, chairs).
    pub solids: Vec<Solid>,
    /// Ceiling lights.
    pub lights: Vec<Light>,
    /// The people and the routes they walk.
    pub pedestrians: Vec<PedestrianGroup>,
    /// The robot's route in the normal direction (m), at least 2 waypoints.
    pub route: Vec<Vec2>,
    /// The route is a loop (last waypoint back to the first).
    pub route_closed: bool,
    /// Start poses, at least one.
    pub starts: Vec<StartPose>,
    /// Where the sensors sit on the robot.
    pub robot: RobotMount,
}

impl Scene {
    /// The route the robot drives in `direction`.
    pub fn route_for(&self, direction: Direction) -> Vec<Vec2> {
        let mut r = self.route.clone();
        if direction == Direction::Reverse {
            r.reverse();
        }
        r
    }

    /// The first start pose for `direction`.
    pub fn start_for(&self, direction: Direction) -> Option<StartPose> {
        self.starts.iter().copied().find(|s| s.direction == direction)
    }

    /// `per_direction` start poses in each direction, spread evenly along the route from where
    /// the scene's own start for that direction lies (so the first is that start, moved onto
    /// the route), each heading along its segment. A pose too near the end of its segment (it
    /// would face the corner's wall at once) or too near a solid for the robot's footprint moves
    /// on along the route in 0.25 m steps; `None` when one finds no room within 4 m.
    pub fn spread_starts(&self, per_direction: usize) -> Option<Vec<StartPose>> {
        let mut out = Vec::with_capacity(2 * per_direction);
        for direction in [Direction::Normal, Direction::Reverse] {
            let Some(own) = self.start_for(direction) else { continue };
            let route = self.route_for(direction);
            let total = crate::route::route_length(&route, self.route_closed);
            let seg =
                crate::route::segment_at(&route, self.route_closed, own.position, own.yaw_rad);
            let mut progress =
                crate::route::RouteProgress::starting_on(route.clone(), self.route_closed, seg);
            let first = progress.update(own.position) as f32;
            for k in 0..per_direction {
                let mut along = first + total * k as f32 / per_direction as f32;
                let found = loop {
                    let p = crate::route::point_along(&route, self.route_closed, along)?;
                    if self.start_has_room(&route, p) {
                        break p;
                    }
                    along += START_STEP_M;
                    if along > first + total * k as f32 / per_direction as f32 + START_SEARCH_M {
                        return None;
                    }
                };
                out.push(StartPose { position: found.position, yaw_rad: found.yaw_rad, direction });
            }
        }
        Some(out)
    }

    /// Whether a start at `p` leaves the robot room: its footprint clear of every solid it
    /// could hit by `START_CLEARANCE_M`, and `START_AHEAD_M` of its segment still ahead.
    fn start_has_room(&self, route: &[Vec2], p: crate::route::RoutePoint) -> bool {
        let end = route[(p.segment + 1) % route.len()];
        let ahead = (end - p.position).length();
        let clear = self
            .solids
            .iter()
            .filter(|s| s.z0 < crate::base::BODY_HEIGHT_M)
            .all(|s| s.shape.closest(p.position).1 >= START_FOOTPRINT_M + START_CLEARANCE_M);
        ahead >= START_AHEAD_M && clear
    }

    /// Axis-aligned bounds of all solids and routes.
    pub fn bounds(&self) -> (Vec2, Vec2) {
        let mut lo = Vec2::new(f32::MAX, f32::MAX);
        let mut hi = Vec2::new(f32::MIN, f32::MIN);
        let mut add = |p: Vec2| {
            lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
        };
        for s in &self.solids {
            let (a, b) = s.shape.bounds();
            add(a);
            add(b);
        }
        self.route.iter().copied().for_each(&mut add);
        (lo, hi)
    }
}

/// A scene file could not be used. `line` is 1-based; 0 when the problem is not on one line.
#[derive(Debug, thiserror::Error)]
#[error("{}:{line}: {field}: {message}", file.display())]
pub struct SceneError {
    /// The file the problem is in (the base file when the base is wrong).
    pub file: PathBuf,
    /// 1-based line of the offending item; 0 when not on one line.
    pub line: usize,
    /// Dotted path of the field, e.g. `pedestrians[0].speed_mps`.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

/// A small valid scene for the unit tests of the submodules.
#[cfg(test)]
pub(crate) const MINIMAL: &str = r#"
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

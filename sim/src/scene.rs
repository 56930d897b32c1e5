//! Scenes are data: TOML files in `scenes/`. A file describes walls (segments with height and
//! surface), furniture (boxes, cylinders, tables, chairs), pedestrians with routes, ceiling lights,
//! the robot's route and start poses. `base = "other.toml"` inherits every section the file does
//! not set itself. Errors name the file, the line and the field.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;
use toml::Spanned;

use crate::geometry::{Shape, Vec2};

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

    /// Fraction of pixels the `model` depth mode leaves invalid on this surface (SGBM finds no
    /// unique match on plain or transparent surfaces).
    pub fn depth_hole_fraction(self) -> f32 {
        match self {
            Material::Paint | Material::Ceiling => 0.6,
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
    pub material: Material,
    pub colour: [f32; 3],
}

/// A static solid: a vertical prism from `z0` to `z1` over a 2-D shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Solid {
    pub shape: Shape,
    pub z0: f32,
    pub z1: f32,
    pub surface: Surface,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    pub position: Vec2,
    pub intensity: f32,
}

/// People walking a route.
#[derive(Debug, Clone, PartialEq)]
pub struct PedestrianGroup {
    pub route: Vec<Vec2>,
    pub closed: bool,
    pub count: u32,
    pub speed_mps: [f32; 2],
    /// Chance per second that a walking person stops.
    pub stop_rate_per_s: f32,
    pub stop_s: [f32; 2],
    /// Chance that a person notices the robot and waits for it instead of walking into it.
    pub yield_probability: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// The direction of the route: human data D_n⁰ and the self-supervised runs.
    Normal,
    /// The opposite direction: the recording-policy data D_r.
    Reverse,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPose {
    pub position: Vec2,
    pub yaw_rad: f32,
    pub direction: Direction,
}

/// Where the sensors sit on the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotMount {
    pub camera_height_m: f32,
    /// Downward tilt of the camera (rad, positive = looking down).
    pub camera_tilt_rad: f32,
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
    pub name: String,
    pub description: String,
    pub ceiling_height_m: f32,
    pub floor: Surface,
    pub ceiling: Surface,
    pub ambient: f32,
    pub solids: Vec<Solid>,
    pub lights: Vec<Light>,
    pub pedestrians: Vec<PedestrianGroup>,
    pub route: Vec<Vec2>,
    pub route_closed: bool,
    pub starts: Vec<StartPose>,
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
    pub file: PathBuf,
    pub line: usize,
    pub field: String,
    pub message: String,
}

// ---- file format -------------------------------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SurfaceSpec {
    material: Material,
    colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WallSpec {
    /// Polyline; each consecutive pair is one wall.
    points: Vec<[f32; 2]>,
    #[serde(default)]
    closed: bool,
    /// Bottom and top (m); default floor to ceiling.
    z_m: Option<[f32; 2]>,
    material: Material,
    colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxSpec {
    center: [f32; 2],
    size_m: [f32; 2],
    #[serde(default)]
    yaw_deg: f32,
    z_m: [f32; 2],
    material: Material,
    colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CylinderSpec {
    center: [f32; 2],
    radius_m: f32,
    z_m: [f32; 2],
    material: Material,
    colour: Option<[f32; 3]>,
}

fn default_table_size() -> [f32; 2] {
    [1.2, 0.6]
}
fn default_table_height() -> f32 {
    0.75
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TableSpec {
    center: [f32; 2],
    #[serde(default = "default_table_size")]
    size_m: [f32; 2],
    #[serde(default)]
    yaw_deg: f32,
    #[serde(default = "default_table_height")]
    height_m: f32,
    colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChairSpec {
    center: [f32; 2],
    /// Direction the sitter faces.
    #[serde(default)]
    yaw_deg: f32,
    colour: Option<[f32; 3]>,
}

fn default_speed() -> [f32; 2] {
    [0.8, 1.5]
}
fn default_stop_s() -> [f32; 2] {
    [1.0, 4.0]
}
fn default_yield() -> f32 {
    0.5
}
fn default_count() -> u32 {
    1
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PedestrianSpec {
    route: Vec<[f32; 2]>,
    #[serde(default)]
    closed: bool,
    #[serde(default = "default_count")]
    count: u32,
    #[serde(default = "default_speed")]
    speed_mps: [f32; 2],
    #[serde(default)]
    stop_rate_per_s: f32,
    #[serde(default = "default_stop_s")]
    stop_s: [f32; 2],
    #[serde(default = "default_yield")]
    yield_probability: f32,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LightSpec {
    position: [f32; 2],
    #[serde(default = "one")]
    intensity: f32,
}

fn one() -> f32 {
    1.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RouteSpec {
    waypoints: Vec<[f32; 2]>,
    #[serde(default)]
    closed: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StartSpec {
    /// x (m), y (m), yaw (degrees, CCW from +x).
    pose: [f32; 3],
    direction: Direction,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotSpec {
    camera_height_m: Option<f32>,
    camera_tilt_deg: Option<f32>,
    sonar_height_m: Option<f32>,
}

type Items<T> = Option<Vec<Spanned<T>>>;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    base: Option<String>,
    name: Option<String>,
    description: Option<String>,
    ceiling_height_m: Option<Spanned<f32>>,
    ambient: Option<f32>,
    floor: Option<SurfaceSpec>,
    ceiling: Option<SurfaceSpec>,
    walls: Items<WallSpec>,
    boxes: Items<BoxSpec>,
    cylinders: Items<CylinderSpec>,
    tables: Items<TableSpec>,
    chairs: Items<ChairSpec>,
    pedestrians: Items<PedestrianSpec>,
    lights: Items<LightSpec>,
    route: Option<Spanned<RouteSpec>>,
    starts: Items<StartSpec>,
    robot: Option<RobotSpec>,
}

/// One parsed file with its text, so spans become line numbers.
struct Source {
    path: Arc<PathBuf>,
    text: String,
}

impl Source {
    fn line(&self, offset: usize) -> usize {
        self.text[..offset.min(self.text.len())].bytes().filter(|&b| b == b'\n').count() + 1
    }

    fn err(
        &self,
        offset: usize,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> SceneError {
        SceneError {
            file: self.path.as_ref().clone(),
            line: self.line(offset),
            field: field.into(),
            message: message.into(),
        }
    }
}

/// Finds a scene by name (`hallway`) or path: the path itself, `scenes/<name>.toml` under the
/// current directory, under `$MS3L_SCENES`, then the repository's `scenes/`.
pub fn resolve(name: &str) -> Result<PathBuf, SceneError> {
    let direct = PathBuf::from(name);
    if direct.is_file() {
        return Ok(direct);
    }
    let file = if name.ends_with(".toml") { name.to_string() } else { format!("{name}.toml") };
    let mut dirs = vec![PathBuf::from("scenes")];
    if let Some(d) = std::env::var_os("MS3L_SCENES") {
        dirs.push(PathBuf::from(d));
    }
    dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes"));
    for d in &dirs {
        let p = d.join(&file);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(SceneError {
        file: direct,
        line: 0,
        field: "scene".into(),
        message: format!(
            "not found (looked in {})",
            dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
        ),
    })
}

/// Loads `path`, following `base` files.
pub fn load(path: &Path) -> Result<Scene, SceneError> {
    let mut files = Vec::new();
    let mut next = Some(path.to_path_buf());
    while let Some(p) = next.take() {
        if files.len() > 8 {
            return Err(SceneError {
                file: p,
                line: 0,
                field: "base".into(),
                message: "more than 8 nested base files (a cycle?)".into(),
            });
        }
        let text = std::fs::read_to_string(&p).map_err(|e| SceneError {
            file: p.clone(),
            line: 0,
            field: "file".into(),
            message: e.to_string(),
        })?;
        let source = Source { path: Arc::new(p.clone()), text };
        let parsed: SceneFile = toml::from_str(&source.text).map_err(|e| {
            let offset = e.span().map(|s| s.start).unwrap_or(0);
            source.err(offset, "toml", e.message().to_string())
        })?;
        if let Some(base) = &parsed.base {
            next = Some(p.parent().unwrap_or(Path::new(".")).join(base));
        }
        files.push((source, parsed));
    }
    compile(files)
}

/// Parses one scene from text (no `base`), for tests and tools.
pub fn from_str(name: &str, text: &str) -> Result<Scene, SceneError> {
    let source = Source { path: Arc::new(PathBuf::from(name)), text: text.to_string() };
    let parsed: SceneFile = toml::from_str(text).map_err(|e| {
        let offset = e.span().map(|s| s.start).unwrap_or(0);
        source.err(offset, "toml", e.message().to_string())
    })?;
    if parsed.base.is_some() {
        return Err(source.err(0, "base", "base files need `load` with a path"));
    }
    compile(vec![(source, parsed)])
}

/// Picks, for each section, the first file (child before base) that sets it.
macro_rules! pick {
    ($files:expr, $field:ident) => {
        $files.iter().find_map(|(src, f)| f.$field.as_ref().map(|v| (src, v)))
    };
}

fn check_colour(
    src: &Source,
    at: usize,
    field: &str,
    c: Option<[f32; 3]>,
    m: Material,
) -> Result<[f32; 3], SceneError> {
    let c = c.unwrap_or_else(|| m.default_colour());
    if c.iter().any(|v| !(0.0..=1.0).contains(v)) {
        return Err(src.err(at, field, format!("colour components must be in [0, 1], got {c:?}")));
    }
    Ok(c)
}

fn check_z(src: &Source, at: usize, field: &str, z: [f32; 2]) -> Result<(), SceneError> {
    if !(z[0] >= 0.0 && z[1] > z[0]) {
        return Err(src.err(at, field, format!("need 0 ≤ bottom < top, got {z:?}")));
    }
    Ok(())
}

fn v(p: [f32; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

fn compile(files: Vec<(Source, SceneFile)>) -> Result<Scene, SceneError> {
    let top = &files[0].0;
    let name = pick!(files, name).map(|(_, n)| n.clone()).unwrap_or_else(|| {
        top.path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    });
    let description = pick!(files, description).map(|(_, d)| d.clone()).unwrap_or_default();
    let ceiling_height_m = match pick!(files, ceiling_height_m) {
        Some((src, h)) => {
            let value = *h.get_ref();
            if !(value > 1.0 && value < 20.0) {
                return Err(src.err(
                    h.span().start,
                    "ceiling_height_m",
                    format!("must be in (1, 20) m, got {value}"),
                ));
            }
            value
        }
        None => 2.6,
    };
    let surface = |spec: Option<(&Source, &SurfaceSpec)>,
                   default: Material,
                   field: &str|
     -> Result<Surface, SceneError> {
        match spec {
            Some((src, s)) => Ok(Surface {
                material: s.material,
                colour: check_colour(src, 0, field, s.colour, s.material)?,
            }),
            None => Ok(Surface { material: default, colour: default.default_colour() }),
        }
    };
    let floor = surface(pick!(files, floor), Material::Tiles, "floor.colour")?;
    let ceiling = surface(pick!(files, ceiling), Material::Ceiling, "ceiling.colour")?;
    let ambient = pick!(files, ambient).map(|(_, a)| *a).unwrap_or(0.35);

    let mut solids = Vec::new();
    if let Some((src, walls)) = pick!(files, walls) {
        for (i, w) in walls.iter().enumerate() {
            let at = w.span().start;
            let w = w.get_ref();
            let field = |f: &str| format!("walls[{i}].{f}");
            if w.points.len() < 2 {
                return Err(src.err(at, field("points"), "a wall needs at least 2 points"));
            }
            let z = w.z_m.unwrap_or([0.0, ceiling_height_m]);
            check_z(src, at, &field("z_m"), z)?;
            let colour = check_colour(src, at, &field("colour"), w.colour, w.material)?;
            let mut pts: Vec<Vec2> = w.points.iter().map(|p| v(*p)).collect();
            if w.closed {
                pts.push(pts[0]);
            }
            for (k, pair) in pts.windows(2).enumerate() {
                if (pair[1] - pair[0]).length() < 1e-3 {
                    return Err(src.err(
                        at,
                        field(&format!("points[{}]", k + 1)),
                        "repeats the previous point",
                    ));
                }
                solids.push(Solid {
                    shape: Shape::Segment { a: pair[0], b: pair[1] },
                    z0: z[0],
                    z1: z[1],
                    surface: Surface { material: w.material, colour },
                });
            }
        }
    }
    if let Some((src, boxes)) = pick!(files, boxes) {
        for (i, b) in boxes.iter().enumerate() {
            let at = b.span().start;
            let b = b.get_ref();
            if b.size_m.iter().any(|s| *s <= 0.0) {
                return Err(src.err(
                    at,
                    format!("boxes[{i}].size_m"),
                    format!("sizes must be > 0, got {:?}", b.size_m),
                ));
            }
            check_z(src, at, &format!("boxes[{i}].z_m"), b.z_m)?;
            let colour =
                check_colour(src, at, &format!("boxes[{i}].colour"), b.colour, b.material)?;
            solids.push(Solid {
                shape: Shape::rect(v(b.center), v(b.size_m) * 0.5, b.yaw_deg.to_radians()),
                z0: b.z_m[0],
                z1: b.z_m[1],
                surface: Surface { material: b.material, colour },
            });
        }
    }
    if let Some((src, cyls)) = pick!(files, cylinders) {
        for (i, c) in cyls.iter().enumerate() {
            let at = c.span().start;
            let c = c.get_ref();
            if c.radius_m <= 0.0 {
                return Err(src.err(
                    at,
                    format!("cylinders[{i}].radius_m"),
                    format!("must be > 0, got {}", c.radius_m),
                ));
            }
            check_z(src, at, &format!("cylinders[{i}].z_m"), c.z_m)?;
            let colour =
                check_colour(src, at, &format!("cylinders[{i}].colour"), c.colour, c.material)?;
            solids.push(Solid {
                shape: Shape::Circle { c: v(c.center), r: c.radius_m },
                z0: c.z_m[0],
                z1: c.z_m[1],
                surface: Surface { material: c.material, colour },
            });
        }
    }
    if let Some((src, tables)) = pick!(files, tables) {
        for (i, t) in tables.iter().enumerate() {
            let at = t.span().start;
            let t = t.get_ref();
            if t.size_m.iter().any(|s| *s < 0.2) || !(0.3..=1.5).contains(&t.height_m) {
                return Err(src.err(
                    at,
                    format!("tables[{i}]"),
                    "size_m must be ≥ 0.2 m and height_m in [0.3, 1.5]",
                ));
            }
            let colour =
                check_colour(src, at, &format!("tables[{i}].colour"), t.colour, Material::Wood)?;
            solids.extend(table(
                v(t.center),
                v(t.size_m),
                t.yaw_deg.to_radians(),
                t.height_m,
                colour,
            ));
        }
    }
    if let Some((src, chairs)) = pick!(files, chairs) {
        for (i, c) in chairs.iter().enumerate() {
            let at = c.span().start;
            let c = c.get_ref();
            let colour =
                check_colour(src, at, &format!("chairs[{i}].colour"), c.colour, Material::Fabric)?;
            solids.extend(chair(v(c.center), c.yaw_deg.to_radians(), colour));
        }
    }
    let mut pedestrians = Vec::new();
    if let Some((src, groups)) = pick!(files, pedestrians) {
        for (i, g) in groups.iter().enumerate() {
            let at = g.span().start;
            let g = g.get_ref();
            let field = |f: &str| format!("pedestrians[{i}].{f}");
            if g.route.len() < 2 {
                return Err(src.err(at, field("route"), "needs at least 2 points"));
            }
            if !(g.speed_mps[0] > 0.0 && g.speed_mps[1] >= g.speed_mps[0] && g.speed_mps[1] < 3.0) {
                return Err(src.err(
                    at,
                    field("speed_mps"),
                    format!("need 0 < min ≤ max < 3, got {:?}", g.speed_mps),
                ));
            }
            if !(0.0..=1.0).contains(&g.yield_probability) || g.stop_rate_per_s < 0.0 {
                return Err(src.err(
                    at,
                    field("yield_probability"),
                    "must be in [0, 1] (and stop_rate_per_s ≥ 0)",
                ));
            }
            if !(g.stop_s[0] >= 0.0 && g.stop_s[1] >= g.stop_s[0]) {
                return Err(src.err(
                    at,
                    field("stop_s"),
                    format!("need 0 ≤ min ≤ max, got {:?}", g.stop_s),
                ));
            }
            pedestrians.push(PedestrianGroup {
                route: g.route.iter().map(|p| v(*p)).collect(),
                closed: g.closed,
                count: g.count,
                speed_mps: g.speed_mps,
                stop_rate_per_s: g.stop_rate_per_s,
                stop_s: g.stop_s,
                yield_probability: g.yield_probability,
            });
        }
    }
    let lights = match pick!(files, lights) {
        Some((src, ls)) => {
            let mut out = Vec::new();
            for (i, l) in ls.iter().enumerate() {
                let at = l.span().start;
                let l = l.get_ref();
                if l.intensity < 0.0 {
                    return Err(src.err(at, format!("lights[{i}].intensity"), "must be ≥ 0"));
                }
                out.push(Light { position: v(l.position), intensity: l.intensity });
            }
            out
        }
        None => Vec::new(),
    };
    let (route, route_closed) = match pick!(files, route) {
        Some((src, r)) => {
            let at = r.span().start;
            let r = r.get_ref();
            if r.waypoints.len() < 2 {
                return Err(src.err(at, "route.waypoints", "needs at least 2 waypoints"));
            }
            (r.waypoints.iter().map(|p| v(*p)).collect::<Vec<_>>(), r.closed)
        }
        None => {
            return Err(SceneError {
                file: top.path.as_ref().clone(),
                line: 0,
                field: "route".into(),
                message: "missing [route]".into(),
            });
        }
    };
    let starts = match pick!(files, starts) {
        Some((_, s)) if !s.is_empty() => s
            .iter()
            .map(|s| {
                let s = s.get_ref();
                StartPose {
                    position: Vec2::new(s.pose[0], s.pose[1]),
                    yaw_rad: s.pose[2].to_radians(),
                    direction: s.direction,
                }
            })
            .collect(),
        _ => {
            return Err(SceneError {
                file: top.path.as_ref().clone(),
                line: 0,
                field: "starts".into(),
                message: "need at least one [[starts]] pose".into(),
            });
        }
    };
    let mut robot = RobotMount::default();
    if let Some((_, r)) = pick!(files, robot) {
        robot.camera_height_m = r.camera_height_m.unwrap_or(robot.camera_height_m);
        robot.camera_tilt_rad =
            r.camera_tilt_deg.map(f32::to_radians).unwrap_or(robot.camera_tilt_rad);
        robot.sonar_height_m = r.sonar_height_m.unwrap_or(robot.sonar_height_m);
    }
    if !(robot.camera_height_m > 0.05 && robot.camera_height_m < ceiling_height_m) {
        return Err(SceneError {
            file: top.path.as_ref().clone(),
            line: 0,
            field: "robot.camera_height_m".into(),
            message: "must be between 0.05 m and the ceiling".into(),
        });
    }
    Ok(Scene {
        name,
        description,
        ceiling_height_m,
        floor,
        ceiling,
        ambient,
        solids,
        lights,
        pedestrians,
        route,
        route_closed,
        starts,
        robot,
    })
}

/// A table: top slab and four legs.
fn table(center: Vec2, size: Vec2, yaw: f32, height: f32, colour: [f32; 3]) -> Vec<Solid> {
    let top = 0.04;
    let leg = 0.025;
    let mut out = vec![Solid {
        shape: Shape::rect(center, size * 0.5, yaw),
        z0: height - top,
        z1: height,
        surface: Surface { material: Material::Wood, colour },
    }];
    let inset = Vec2::new(size.x * 0.5 - 0.06, size.y * 0.5 - 0.06);
    for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
        let offset = Vec2::new(sx * inset.x, sy * inset.y).rotate(yaw);
        out.push(Solid {
            shape: Shape::Circle { c: center + offset, r: leg },
            z0: 0.0,
            z1: height - top,
            surface: Surface {
                material: Material::Metal,
                colour: Material::Metal.default_colour(),
            },
        });
    }
    out
}

/// A chair: four legs, a seat and a back (behind the sitter, opposite to `yaw`).
fn chair(center: Vec2, yaw: f32, colour: [f32; 3]) -> Vec<Solid> {
    let half = 0.21;
    let seat = 0.45;
    let mut out = vec![Solid {
        shape: Shape::rect(center, Vec2::new(half, half), yaw),
        z0: seat - 0.05,
        z1: seat,
        surface: Surface { material: Material::Fabric, colour },
    }];
    for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
        let offset = Vec2::new(sx * (half - 0.03), sy * (half - 0.03)).rotate(yaw);
        out.push(Solid {
            shape: Shape::Circle { c: center + offset, r: 0.015 },
            z0: 0.0,
            z1: seat - 0.05,
            surface: Surface {
                material: Material::Metal,
                colour: Material::Metal.default_colour(),
            },
        });
    }
    let back = center + Vec2::new(-(half - 0.02), 0.0).rotate(yaw);
    out.push(Solid {
        shape: Shape::rect(back, Vec2::new(0.02, half), yaw),
        z0: seat,
        z1: seat + 0.4,
        surface: Surface { material: Material::Fabric, colour },
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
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

    #[test]
    fn minimal_scene_loads() {
        let s = from_str("mem.toml", MINIMAL).unwrap();
        assert_eq!(s.solids.len(), 4);
        assert_eq!(s.ceiling_height_m, 2.6);
        assert_eq!(s.solids[0].z1, 2.6);
        assert_eq!(s.start_for(Direction::Normal).unwrap().position, Vec2::new(1.0, 1.0));
        assert_eq!(s.route_for(Direction::Reverse)[0], Vec2::new(3.0, 1.0));
    }

    fn err(text: &str) -> SceneError {
        from_str("bad.toml", text).unwrap_err()
    }

    #[test]
    fn unknown_material_names_line_and_field() {
        let e = err(&MINIMAL.replace("\"paint\"", "\"marble\""));
        assert_eq!(e.line, 6, "{e}");
        assert!(e.message.contains("marble"), "{e}");
        assert!(e.to_string().starts_with("bad.toml:6:"), "{e}");
    }

    #[test]
    fn semantic_errors_name_the_item() {
        let text = format!(
            "{MINIMAL}\n[[boxes]]\ncenter = [1, 1]\nsize_m = [0, 1]\nz_m = [0, 1]\nmaterial = \"wood\"\n"
        );
        let e = err(&text);
        assert_eq!(e.field, "boxes[0].size_m");
        assert_eq!(e.line, 13, "{e}"); // the [[boxes]] header of the item
        let text = format!(
            "{MINIMAL}\n[[cylinders]]\ncenter = [1, 1]\nradius_m = 0.1\nz_m = [1, 0.5]\nmaterial = \"metal\"\n"
        );
        assert_eq!(err(&text).field, "cylinders[0].z_m");
    }

    #[test]
    fn typos_and_missing_sections_are_errors() {
        let e = err(&MINIMAL.replace("closed = true", "closd = true"));
        assert!(e.message.contains("closd"), "{e}");
        assert_eq!(e.line, 5);
        let e = err(&MINIMAL.replace("[route]\nwaypoints = [[1, 1], [3, 1]]", ""));
        assert_eq!(e.field, "route");
        let e = err(&MINIMAL.replace("pose = [1, 1, 0]", "pose = [1, 1]"));
        assert_eq!(e.line, 10, "{e}");
    }

    #[test]
    fn tables_and_chairs_are_built_from_parts() {
        let text =
            format!("{MINIMAL}\n[[tables]]\ncenter = [2, 1.5]\n[[chairs]]\ncenter = [2, 1]\n");
        let s = from_str("t.toml", &text).unwrap();
        // 4 walls + (top + 4 legs) + (seat + 4 legs + back)
        assert_eq!(s.solids.len(), 4 + 5 + 6);
        let legs = s.solids.iter().filter(|x| x.surface.material == Material::Metal).count();
        assert_eq!(legs, 8);
    }
}

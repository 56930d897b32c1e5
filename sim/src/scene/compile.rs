//! From parsed files to a validated [`Scene`]: each section comes from the first file (child
//! before base) that sets it, is checked, and is turned into solids, people, lights, the route,
//! the start poses and the robot mount. Errors name the file, the item's line and the field.

use toml::Spanned;

use super::file::{RobotSpec, SceneFile, Source, SurfaceSpec, WallSpec};
use super::furniture::{chair, table};
use super::{
    Light, Material, PedestrianGroup, RobotMount, Scene, SceneError, Solid, StartPose, Surface,
};
use crate::geometry::{Shape, Vec2};

/// The parsed files of one scene, the scene's own file first, then its bases in order.
type Files = [(Source, SceneFile)];

/// Picks, for each section, the first file (child before base) that sets it.
macro_rules! pick {
    ($files:expr, $field:ident) => {
        $files.iter().find_map(|(src, f)| f.$field.as_ref().map(|v| (src, v)))
    };
}

/// Ceiling height when no file sets one (m).
const DEFAULT_CEILING_M: f32 = 2.6;
/// Ambient light when no file sets it.
const DEFAULT_AMBIENT: f32 = 0.35;

/// Builds the scene from `files` (non-empty: `load` and `from_str` always pass one at least).
pub(super) fn compile(files: &Files) -> Result<Scene, SceneError> {
    let Some((top, _)) = files.first() else {
        return Err(SceneError {
            file: Default::default(),
            line: 0,
            field: "file".into(),
            message: "no scene file".into(),
        });
    };
    let name = pick!(files, name).map(|(_, n)| n.clone()).unwrap_or_else(|| {
        top.path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    });
    let description = pick!(files, description).map(|(_, d)| d.clone()).unwrap_or_default();
    let ceiling_height_m = ceiling_height(files)?;
    let floor = surface(pick!(files, floor), Material::Tiles, "floor.colour")?;
    let ceiling = surface(pick!(files, ceiling), Material::Ceiling, "ceiling.colour")?;
    let ambient = pick!(files, ambient).map(|(_, a)| *a).unwrap_or(DEFAULT_AMBIENT);
    let mut solids = Vec::new();
    walls(files, ceiling_height_m, &mut solids)?;
    boxes(files, &mut solids)?;
    cylinders(files, &mut solids)?;
    tables(files, &mut solids)?;
    chairs(files, &mut solids)?;
    let pedestrians = pedestrians(files)?;
    let lights = lights(files)?;
    let (route, route_closed) = route(files, top)?;
    let starts = starts(files, top)?;
    let robot = robot(pick!(files, robot).map(|(_, r)| r), top, ceiling_height_m)?;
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

/// Calls `f(source, index, byte offset of the item, item)` for every item of a list section.
fn each<T>(
    section: Option<(&Source, &Vec<Spanned<T>>)>,
    mut f: impl FnMut(&Source, usize, usize, &T) -> Result<(), SceneError>,
) -> Result<(), SceneError> {
    let Some((src, items)) = section else { return Ok(()) };
    for (i, item) in items.iter().enumerate() {
        f(src, i, item.span().start, item.get_ref())?;
    }
    Ok(())
}

/// An error of a whole section (not on one line) in the scene's own file.
fn section_error(top: &Source, field: &str, message: &str) -> SceneError {
    SceneError {
        file: top.path.as_ref().clone(),
        line: 0,
        field: field.into(),
        message: message.into(),
    }
}

/// The colour given, or the material's default; every component in [0, 1].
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

/// A height range `[bottom, top]` with 0 ≤ bottom < top.
fn check_z(src: &Source, at: usize, field: &str, z: [f32; 2]) -> Result<(), SceneError> {
    if !(z[0] >= 0.0 && z[1] > z[0]) {
        return Err(src.err(at, field, format!("need 0 ≤ bottom < top, got {z:?}")));
    }
    Ok(())
}

fn v(p: [f32; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

fn ceiling_height(files: &Files) -> Result<f32, SceneError> {
    let Some((src, h)) = pick!(files, ceiling_height_m) else { return Ok(DEFAULT_CEILING_M) };
    let value = *h.get_ref();
    if !(value > 1.0 && value < 20.0) {
        return Err(src.err(
            h.span().start,
            "ceiling_height_m",
            format!("must be in (1, 20) m, got {value}"),
        ));
    }
    Ok(value)
}

/// The floor or ceiling surface; `default` when no file sets it.
fn surface(
    spec: Option<(&Source, &SurfaceSpec)>,
    default: Material,
    field: &str,
) -> Result<Surface, SceneError> {
    match spec {
        Some((src, s)) => Ok(Surface {
            material: s.material,
            colour: check_colour(src, 0, field, s.colour, s.material)?,
        }),
        None => Ok(Surface { material: default, colour: default.default_colour() }),
    }
}

/// Every wall polyline as one segment per consecutive pair of points.
fn walls(files: &Files, ceiling_height_m: f32, solids: &mut Vec<Solid>) -> Result<(), SceneError> {
    each(pick!(files, walls), |src, i, at, w| wall(src, i, at, w, ceiling_height_m, solids))
}

fn wall(
    src: &Source,
    i: usize,
    at: usize,
    w: &WallSpec,
    ceiling_height_m: f32,
    solids: &mut Vec<Solid>,
) -> Result<(), SceneError> {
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
    Ok(())
}

fn boxes(files: &Files, solids: &mut Vec<Solid>) -> Result<(), SceneError> {
    each(pick!(files, boxes), |src, i, at, b| {
        if b.size_m.iter().any(|s| *s <= 0.0) {
            return Err(src.err(
                at,
                format!("boxes[{i}].size_m"),
                format!("sizes must be > 0, got {:?}", b.size_m),
            ));
        }
        check_z(src, at, &format!("boxes[{i}].z_m"), b.z_m)?;
        let colour = check_colour(src, at, &format!("boxes[{i}].colour"), b.colour, b.material)?;
        solids.push(Solid {
            shape: Shape::rect(v(b.center), v(b.size_m) * 0.5, b.yaw_deg.to_radians()),
            z0: b.z_m[0],
            z1: b.z_m[1],
            surface: Surface { material: b.material, colour },
        });
        Ok(())
    })
}

fn cylinders(files: &Files, solids: &mut Vec<Solid>) -> Result<(), SceneError> {
    each(pick!(files, cylinders), |src, i, at, c| {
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
        Ok(())
    })
}

fn tables(files: &Files, solids: &mut Vec<Solid>) -> Result<(), SceneError> {
    each(pick!(files, tables), |src, i, at, t| {
        if t.size_m.iter().any(|s| *s < 0.2) || !(0.3..=1.5).contains(&t.height_m) {
            return Err(src.err(
                at,
                format!("tables[{i}]"),
                "size_m must be ≥ 0.2 m and height_m in [0.3, 1.5]",
            ));
        }
        let colour =
            check_colour(src, at, &format!("tables[{i}].colour"), t.colour, Material::Wood)?;
        solids.extend(table(v(t.center), v(t.size_m), t.yaw_deg.to_radians(), t.height_m, colour));
        Ok(())
    })
}

fn chairs(files: &Files, solids: &mut Vec<Solid>) -> Result<(), SceneError> {
    each(pick!(files, chairs), |src, i, at, c| {
        let colour =
            check_colour(src, at, &format!("chairs[{i}].colour"), c.colour, Material::Fabric)?;
        solids.extend(chair(v(c.center), c.yaw_deg.to_radians(), colour));
        Ok(())
    })
}

fn pedestrians(files: &Files) -> Result<Vec<PedestrianGroup>, SceneError> {
    let mut pedestrians = Vec::new();
    each(pick!(files, pedestrians), |src, i, at, g| {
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
        Ok(())
    })?;
    Ok(pedestrians)
}

fn lights(files: &Files) -> Result<Vec<Light>, SceneError> {
    let mut lights = Vec::new();
    each(pick!(files, lights), |src, i, at, l| {
        if l.intensity < 0.0 {
            return Err(src.err(at, format!("lights[{i}].intensity"), "must be ≥ 0"));
        }
        lights.push(Light { position: v(l.position), intensity: l.intensity });
        Ok(())
    })?;
    Ok(lights)
}

/// The route's waypoints and whether it is a loop; a scene without `[route]` is an error.
fn route(files: &Files, top: &Source) -> Result<(Vec<Vec2>, bool), SceneError> {
    let Some((src, r)) = pick!(files, route) else {
        return Err(section_error(top, "route", "missing [route]"));
    };
    let at = r.span().start;
    let r = r.get_ref();
    if r.waypoints.len() < 2 {
        return Err(src.err(at, "route.waypoints", "needs at least 2 waypoints"));
    }
    Ok((r.waypoints.iter().map(|p| v(*p)).collect(), r.closed))
}

fn starts(files: &Files, top: &Source) -> Result<Vec<StartPose>, SceneError> {
    match pick!(files, starts) {
        Some((_, s)) if !s.is_empty() => Ok(s
            .iter()
            .map(|s| {
                let s = s.get_ref();
                StartPose {
                    position: Vec2::new(s.pose[0], s.pose[1]),
                    yaw_rad: s.pose[2].to_radians(),
                    direction: s.direction,
                }
            })
            .collect()),
        _ => Err(section_error(top, "starts", "need at least one [[starts]] pose")),
    }
}

/// The mount: each field from the file or the default; the camera below the ceiling.
fn robot(
    spec: Option<&RobotSpec>,
    top: &Source,
    ceiling_height_m: f32,
) -> Result<RobotMount, SceneError> {
    let mut robot = RobotMount::default();
    if let Some(r) = spec {
        robot.camera_height_m = r.camera_height_m.unwrap_or(robot.camera_height_m);
        robot.camera_tilt_rad =
            r.camera_tilt_deg.map(f32::to_radians).unwrap_or(robot.camera_tilt_rad);
        robot.sonar_height_m = r.sonar_height_m.unwrap_or(robot.sonar_height_m);
    }
    if !(robot.camera_height_m > 0.05 && robot.camera_height_m < ceiling_height_m) {
        return Err(section_error(
            top,
            "robot.camera_height_m",
            "must be between 0.05 m and the ceiling",
        ));
    }
    Ok(robot)
}

#[cfg(test)]
mod tests {
    use super::super::{MINIMAL, from_str};

    #[test]
    fn semantic_errors_name_the_item() {
        let text = format!(
            "{MINIMAL}\n[[boxes]]\ncenter = [1, 1]\nsize_m = [0, 1]\nz_m = [0, 1]\nmaterial = \"wood\"\n"
        );
        let e = from_str("bad.toml", &text).unwrap_err();
        assert_eq!(e.field, "boxes[0].size_m");
        assert_eq!(e.line, 13, "{e}"); // the [[boxes]] header of the item
        let text = format!(
            "{MINIMAL}\n[[cylinders]]\ncenter = [1, 1]\nradius_m = 0.1\nz_m = [1, 0.5]\nmaterial = \"metal\"\n"
        );
        assert_eq!(from_str("bad.toml", &text).unwrap_err().field, "cylinders[0].z_m");
    }
}

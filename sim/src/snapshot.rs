//! `ms3l sim snapshot`: what the robot sees and where it is, as PNG files.

use std::path::Path;

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

use crate::Sim;
use crate::geometry::{Shape, Vec2};
use crate::pedestrians::RADIUS_M;
use crate::scene::Material;
use crate::sonar::SonarParams;
use ms3l_schemas::limits::{create2, sonar};

/// A snapshot could not be rendered or written.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// Creating the folder or a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The folder or file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Encoding a PNG failed.
    #[error("{path}: png: {source}")]
    Png {
        /// The file.
        path: String,
        /// The encoder's error.
        #[source]
        source: png::EncodingError,
    },
    /// The scene's bounds give a map canvas tiny-skia cannot allocate.
    #[error("map canvas {0}×{1} px is not drawable")]
    Canvas(u32, u32),
    /// Rendering the frame failed.
    #[error(transparent)]
    Sim(#[from] crate::SimError),
}

/// Writes an 8-bit RGB or RGBA PNG.
pub fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    data: &[u8],
    rgba: bool,
) -> Result<(), SnapshotError> {
    let name = path.display().to_string();
    let file = std::fs::File::create(path)
        .map_err(|source| SnapshotError::Io { path: name.clone(), source })?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(if rgba { png::ColorType::Rgba } else { png::ColorType::Rgb });
    enc.set_depth(png::BitDepth::Eight);
    let png_err = |source| SnapshotError::Png { path: name.clone(), source };
    let mut writer = enc.write_header().map_err(png_err)?;
    writer.write_image_data(data).map_err(png_err)?;
    writer.finish().map_err(png_err)
}

/// Turbo-like colour map of depth: near red, far blue; invalid black. Range 0.5–10 m.
pub fn colour_depth(depth: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(depth.len() * 3);
    for &d in depth {
        if !d.is_finite() {
            out.extend_from_slice(&[0, 0, 0]);
            continue;
        }
        // Jet with near = red, far = blue.
        let t = 1.0 - ((d - 0.5) / 9.5).clamp(0.0, 1.0);
        let ramp = |x: f32| ((1.5 - (4.0 * t - x).abs()).clamp(0.0, 1.0) * 255.0) as u8;
        out.extend_from_slice(&[ramp(3.0), ramp(2.0), ramp(1.0)]);
    }
    out
}

fn colour(c: [f32; 3], alpha: u8) -> Color {
    Color::from_rgba8((c[0] * 255.0) as u8, (c[1] * 255.0) as u8, (c[2] * 255.0) as u8, alpha)
}

/// Top view: walls, furniture, people, the robot with its camera field of view and sonar cones,
/// and the route.
pub fn draw_map(sim: &Sim) -> Result<Pixmap, SnapshotError> {
    let (lo, hi) = sim.scene.bounds();
    let margin = 0.5;
    let span = (hi.x - lo.x + 2.0 * margin).max(hi.y - lo.y + 2.0 * margin);
    let scale = (1000.0 / span).clamp(20.0, 120.0);
    let w = ((hi.x - lo.x + 2.0 * margin) * scale) as u32;
    let h = ((hi.y - lo.y + 2.0 * margin) * scale) as u32;
    let mut pm = Pixmap::new(w.max(1), h.max(1)).ok_or(SnapshotError::Canvas(w, h))?;
    pm.fill(Color::from_rgba8(245, 245, 240, 255));
    // World → pixels, y up.
    let tf = Transform::from_row(
        scale,
        0.0,
        0.0,
        -scale,
        (margin - lo.x) * scale,
        (hi.y + margin) * scale,
    );
    let mut paint = Paint { anti_alias: true, ..Paint::default() };
    let fill = |pm: &mut Pixmap, path: &tiny_skia::Path, c: Color, paint: &mut Paint| {
        paint.set_color(c);
        pm.fill_path(path, paint, FillRule::Winding, tf, None);
    };
    let stroke =
        |pm: &mut Pixmap, path: &tiny_skia::Path, c: Color, width_m: f32, paint: &mut Paint| {
            paint.set_color(c);
            pm.stroke_path(path, paint, &Stroke { width: width_m, ..Stroke::default() }, tf, None);
        };
    let circle = |c: Vec2, r: f32| PathBuilder::from_circle(c.x, c.y, r);
    let polygon = |pts: &[Vec2]| {
        let (first, rest) = pts.split_first()?;
        let mut pb = PathBuilder::new();
        pb.move_to(first.x, first.y);
        for p in rest {
            pb.line_to(p.x, p.y);
        }
        pb.close();
        pb.finish()
    };
    // Furniture first, walls on top.
    for solid in &sim.scene.solids {
        let c = colour(solid.surface.colour, 255);
        match solid.shape {
            Shape::Rect { .. } => {
                let (pts, _) = solid.shape.outline();
                if let Some(p) = polygon(&pts) {
                    fill(&mut pm, &p, c, &mut paint);
                }
            }
            Shape::Circle { c: centre, r } => {
                if let Some(p) = circle(centre, r) {
                    fill(&mut pm, &p, c, &mut paint);
                }
            }
            Shape::Segment { .. } => {}
        }
    }
    for solid in &sim.scene.solids {
        if let Shape::Segment { a, b } = solid.shape {
            let mut pb = PathBuilder::new();
            pb.move_to(a.x, a.y);
            pb.line_to(b.x, b.y);
            if let Some(p) = pb.finish() {
                let (c, width) = match solid.surface.material {
                    Material::Glass => (Color::from_rgba8(90, 160, 220, 255), 0.08),
                    Material::Paint => (Color::from_rgba8(40, 40, 40, 255), 0.08),
                    _ => (colour(solid.surface.colour, 255), 0.12),
                };
                stroke(&mut pm, &p, c, width, &mut paint);
            }
        }
    }
    // Route.
    let route = sim.scene.route_for(sim.config.direction);
    if let Some((first, rest)) = route.split_first() {
        let mut pb = PathBuilder::new();
        pb.move_to(first.x, first.y);
        for p in rest {
            pb.line_to(p.x, p.y);
        }
        if sim.scene.route_closed {
            pb.close();
        }
        if let Some(p) = pb.finish() {
            stroke(&mut pm, &p, Color::from_rgba8(40, 170, 60, 160), 0.05, &mut paint);
        }
    }
    // People.
    for person in &sim.crowd.people {
        if let Some(p) = circle(person.position, RADIUS_M) {
            fill(&mut pm, &p, colour(person.colour, 255), &mut paint);
            stroke(&mut pm, &p, Color::BLACK, 0.02, &mut paint);
        }
    }
    // Camera field of view and sonar cones.
    let (pos, yaw) = (sim.base.position, sim.base.yaw);
    let cam = sim.camera();
    let half_fov = (cam.width as f32 / 2.0 / cam.fx).atan();
    let fov = [
        pos,
        pos + Vec2::from_angle(yaw + half_fov) * 3.0,
        pos + Vec2::from_angle(yaw - half_fov) * 3.0,
    ];
    if let Some(p) = polygon(&fov) {
        fill(&mut pm, &p, Color::from_rgba8(250, 200, 60, 70), &mut paint);
    }
    let mount = SonarParams::new(sim.scene.robot.sonar_height_m);
    let reading = sim.last_sonar_ranges();
    for (mount, range) in [(mount.left, reading.0), (mount.right, reading.1)] {
        let o = pos + mount.offset.rotate(yaw);
        let axis = yaw + mount.yaw;
        let half = sonar::CONE_RAD / 2.0;
        let r = range.unwrap_or(sonar::MAX_RANGE_M);
        let cone =
            [o, o + Vec2::from_angle(axis + half) * r, o + Vec2::from_angle(axis - half) * r];
        if let Some(p) = polygon(&cone) {
            let c = if range.is_some() {
                Color::from_rgba8(220, 60, 200, 90)
            } else {
                Color::from_rgba8(120, 120, 120, 50)
            };
            fill(&mut pm, &p, c, &mut paint);
        }
    }
    // Robot.
    if let Some(p) = circle(pos, create2::FOOTPRINT_RADIUS_M) {
        fill(&mut pm, &p, Color::from_rgba8(60, 60, 70, 255), &mut paint);
    }
    let mut pb = PathBuilder::new();
    pb.move_to(pos.x, pos.y);
    let nose = pos + Vec2::from_angle(yaw) * 0.25;
    pb.line_to(nose.x, nose.y);
    if let Some(p) = pb.finish() {
        stroke(&mut pm, &p, Color::from_rgba8(250, 250, 250, 255), 0.04, &mut paint);
    }
    Ok(pm)
}

/// Renders the current frame of `sim` and writes `left.png`, `right.png`, `depth.png` (colour
/// mapped) and `map.png` into `dir`.
pub fn write_snapshot(sim: &mut Sim, dir: &Path) -> Result<(), SnapshotError> {
    std::fs::create_dir_all(dir)
        .map_err(|source| SnapshotError::Io { path: dir.display().to_string(), source })?;
    let cam = *sim.camera();
    let mut left = vec![0u8; cam.pixels() * 3];
    let mut depth = vec![0f32; cam.pixels()];
    sim.render(&mut left, &mut depth)?;
    write_png(&dir.join("left.png"), cam.width, cam.height, &left, false)?;
    let right = sim.right().to_vec();
    write_png(&dir.join("right.png"), cam.width, cam.height, &right, false)?;
    write_png(&dir.join("depth.png"), cam.width, cam.height, &colour_depth(&depth), false)?;
    let map = draw_map(sim)?;
    write_png(&dir.join("map.png"), map.width(), map.height(), map.data(), true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_colours_run_from_red_near_to_blue_far_and_black_invalid() {
        let c = colour_depth(&[0.5, 10.0, f32::NAN, f32::INFINITY]);
        assert_eq!(c.len(), 12);
        let (near, far) = (&c[0..3], &c[3..6]);
        assert!(near[0] > 100 && near[2] == 0, "near {near:?}");
        assert!(far[2] > 100 && far[0] == 0, "far {far:?}");
        assert_eq!(&c[6..12], &[0; 6]);
    }

    #[test]
    fn a_snapshot_writes_the_four_images() {
        let scene = crate::scene::load(&crate::scene::resolve("hallway").unwrap()).unwrap();
        let config = crate::SimConfig { width: 64, height: 48, ..Default::default() };
        let mut sim = Sim::new(scene, config).unwrap();
        let dir = std::env::temp_dir().join(format!("ms3l-snapshot-{}", std::process::id()));
        write_snapshot(&mut sim, &dir).unwrap();
        for name in ["left.png", "right.png", "depth.png", "map.png"] {
            let bytes = std::fs::read(dir.join(name)).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{name}");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}

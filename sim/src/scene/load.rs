//! Finding scene files and reading them, `base` files included; the parsed files go to
//! `compile`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::file::Source;
use super::{Scene, SceneError, compile};

/// Most `base` files one scene may chain (a longer chain is taken for a cycle).
const MAX_BASES: usize = 8;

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
        if files.len() > MAX_BASES {
            return Err(SceneError {
                file: p,
                line: 0,
                field: "base".into(),
                message: format!("more than {MAX_BASES} nested base files (a cycle?)"),
            });
        }
        let text = std::fs::read_to_string(&p).map_err(|e| SceneError {
            file: p.clone(),
            line: 0,
            field: "file".into(),
            message: e.to_string(),
        })?;
        let source = Source { path: Arc::new(p.clone()), text };
        let parsed = source.parse()?;
        if let Some(base) = &parsed.base {
            next = Some(p.parent().unwrap_or(Path::new(".")).join(base));
        }
        files.push((source, parsed));
    }
    compile::compile(&files)
}

/// Parses one scene from text (no `base`), for tests and tools.
pub fn from_str(name: &str, text: &str) -> Result<Scene, SceneError> {
    let source = Source { path: Arc::new(PathBuf::from(name)), text: text.to_string() };
    let parsed = source.parse()?;
    if parsed.base.is_some() {
        return Err(source.err(0, "base", "base files need `load` with a path"));
    }
    compile::compile(&[(source, parsed)])
}

/// A scene of one straight wall of `material` across the robot's path, `distance_m` ahead of its
/// start (facing +x, camera at the origin's height of the robot), lit from just behind the
/// robot: the fixture for checking depth, stereo and the sensor policy against a known distance.
pub fn wall_ahead(material: &str, distance_m: f32) -> Result<Scene, SceneError> {
    from_str(
        "wall.toml",
        &format!(
            r#"
ceiling_height_m = 2.6
[[walls]]
points = [[{distance_m}, -30], [{distance_m}, 30]]
material = "{material}"
[[lights]]
position = [0.5, 0]
[route]
waypoints = [[0, 0], [1, 0]]
[[starts]]
pose = [0, 0, 0]
direction = "normal"
"#
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::super::{Direction, MINIMAL};
    use super::*;
    use crate::geometry::Vec2;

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
    fn typos_and_missing_sections_are_errors() {
        let e = err(&MINIMAL.replace("closed = true", "closd = true"));
        assert!(e.message.contains("closd"), "{e}");
        assert_eq!(e.line, 5);
        let e = err(&MINIMAL.replace("[route]\nwaypoints = [[1, 1], [3, 1]]", ""));
        assert_eq!(e.field, "route");
        let e = err(&MINIMAL.replace("pose = [1, 1, 0]", "pose = [1, 1]"));
        assert_eq!(e.line, 10, "{e}");
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        /// `text` with the byte at `at` replaced, `cut` bytes cut off its end and `tail` added.
        fn damage(text: &str, at: usize, byte: u8, cut: usize, tail: &str) -> String {
            let mut bytes = text.as_bytes().to_vec();
            let at = at % bytes.len();
            bytes[at] = byte;
            bytes.truncate(bytes.len() - cut % bytes.len());
            let mut text = String::from_utf8_lossy(&bytes).into_owned();
            text.push_str(tail);
            text
        }

        proptest! {
            /// A shipped scene with a byte changed, cut short or grown compiles or is refused
            /// naming the file and a line it has (0: the file as a whole): never a panic.
            #[test]
            fn a_damaged_scene_compiles_or_is_refused_naming_its_line(
                at in 0usize..20_000,
                byte in any::<u8>(),
                cut in 0usize..20_000,
                tail in ".{0,40}",
            ) {
                let text = damage(include_str!("../../../scenes/hallway.toml"), at, byte, cut, &tail);
                if let Err(e) = from_str("bad.toml", &text) {
                    prop_assert_eq!(e.file.as_path(), Path::new("bad.toml"));
                    prop_assert!(e.line <= text.lines().count() + 1, "{}", e);
                }
            }
        }
    }
}

//! The scene file as serde reads it: every section optional (a `base` file may supply it),
//! unknown fields refused, list items kept with their byte span so errors can name the line.

use std::path::PathBuf;
use std::sync::Arc;

use serde::Deserialize;
use toml::Spanned;

use super::{Direction, Material, SceneError};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SurfaceSpec {
    pub(super) material: Material,
    pub(super) colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct WallSpec {
    /// Polyline; each consecutive pair is one wall.
    pub(super) points: Vec<[f32; 2]>,
    #[serde(default)]
    pub(super) closed: bool,
    /// Bottom and top (m); default floor to ceiling.
    pub(super) z_m: Option<[f32; 2]>,
    pub(super) material: Material,
    pub(super) colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct BoxSpec {
    pub(super) center: [f32; 2],
    pub(super) size_m: [f32; 2],
    #[serde(default)]
    pub(super) yaw_deg: f32,
    pub(super) z_m: [f32; 2],
    pub(super) material: Material,
    pub(super) colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct CylinderSpec {
    pub(super) center: [f32; 2],
    pub(super) radius_m: f32,
    pub(super) z_m: [f32; 2],
    pub(super) material: Material,
    pub(super) colour: Option<[f32; 3]>,
}

fn default_table_size() -> [f32; 2] {
    [1.2, 0.6]
}
fn default_table_height() -> f32 {
    0.75
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct TableSpec {
    pub(super) center: [f32; 2],
    #[serde(default = "default_table_size")]
    pub(super) size_m: [f32; 2],
    #[serde(default)]
    pub(super) yaw_deg: f32,
    #[serde(default = "default_table_height")]
    pub(super) height_m: f32,
    pub(super) colour: Option<[f32; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ChairSpec {
    pub(super) center: [f32; 2],
    /// Direction the sitter faces.
    #[serde(default)]
    pub(super) yaw_deg: f32,
    pub(super) colour: Option<[f32; 3]>,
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
pub(super) struct PedestrianSpec {
    pub(super) route: Vec<[f32; 2]>,
    #[serde(default)]
    pub(super) closed: bool,
    #[serde(default = "default_count")]
    pub(super) count: u32,
    #[serde(default = "default_speed")]
    pub(super) speed_mps: [f32; 2],
    #[serde(default)]
    pub(super) stop_rate_per_s: f32,
    #[serde(default = "default_stop_s")]
    pub(super) stop_s: [f32; 2],
    #[serde(default = "default_yield")]
    pub(super) yield_probability: f32,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct LightSpec {
    pub(super) position: [f32; 2],
    #[serde(default = "one")]
    pub(super) intensity: f32,
}

fn one() -> f32 {
    1.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RouteSpec {
    pub(super) waypoints: Vec<[f32; 2]>,
    #[serde(default)]
    pub(super) closed: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct StartSpec {
    /// x (m), y (m), yaw (degrees, CCW from +x).
    pub(super) pose: [f32; 3],
    pub(super) direction: Direction,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RobotSpec {
    pub(super) camera_height_m: Option<f32>,
    pub(super) camera_tilt_deg: Option<f32>,
    pub(super) sonar_height_m: Option<f32>,
}

pub(super) type Items<T> = Option<Vec<Spanned<T>>>;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SceneFile {
    pub(super) base: Option<String>,
    pub(super) name: Option<String>,
    pub(super) description: Option<String>,
    pub(super) ceiling_height_m: Option<Spanned<f32>>,
    pub(super) ambient: Option<f32>,
    pub(super) floor: Option<SurfaceSpec>,
    pub(super) ceiling: Option<SurfaceSpec>,
    pub(super) walls: Items<WallSpec>,
    pub(super) boxes: Items<BoxSpec>,
    pub(super) cylinders: Items<CylinderSpec>,
    pub(super) tables: Items<TableSpec>,
    pub(super) chairs: Items<ChairSpec>,
    pub(super) pedestrians: Items<PedestrianSpec>,
    pub(super) lights: Items<LightSpec>,
    pub(super) route: Option<Spanned<RouteSpec>>,
    pub(super) starts: Items<StartSpec>,
    pub(super) robot: Option<RobotSpec>,
}

/// One parsed file with its text, so spans become line numbers.
pub(super) struct Source {
    pub(super) path: Arc<PathBuf>,
    pub(super) text: String,
}

impl Source {
    /// Parses the text; a TOML or schema error names the line it starts on.
    pub(super) fn parse(&self) -> Result<SceneFile, SceneError> {
        toml::from_str(&self.text).map_err(|e| {
            let offset = e.span().map(|s| s.start).unwrap_or(0);
            self.err(offset, "toml", e.message().to_string())
        })
    }

    /// 1-based line of byte `offset`.
    pub(super) fn line(&self, offset: usize) -> usize {
        self.text[..offset.min(self.text.len())].bytes().filter(|&b| b == b'\n').count() + 1
    }

    /// An error at byte `offset` of this file.
    pub(super) fn err(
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

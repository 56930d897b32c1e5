//! What the simulated operator knows of the people around the robot. The paper's operators drove
//! by the robot's camera (§IV.C): they see a person only inside the camera's field of view and
//! line of sight, remember for a few seconds where someone went out of view, and judge distance
//! from a flat image imperfectly. The privileged `Oracle` knows everyone's true position and
//! velocity (for tests that need a perfect driver).

use crate::geometry::{Shape, Vec2, wrap_angle};
use crate::rng::Rng;

/// How the operator perceives people.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OperatorModel {
    /// The camera's view, memory, misjudged distance and clearance (the human baseline).
    #[default]
    Human,
    /// Every person's true state, perfect judgement (an oracle for tests).
    Oracle,
    /// As `Human`, and the building too only as the camera showed it: a wall or a piece of
    /// furniture is known once it has been in the field of view and line of sight (within
    /// [`SIGHT_RANGE_M`]) or bumped into, and then remembered. Only the route (the task) is
    /// known beforehand. The paper's operators drove the test tasks by the first-person view.
    Camera,
}

impl OperatorModel {
    /// The operator knows every wall and piece of furniture from the start.
    pub fn knows_the_building(self) -> bool {
        self != OperatorModel::Camera
    }
}

/// Half the ZED's horizontal field of view (85° at HD720, 87° at VGA).
pub const HALF_FOV_RAD: f32 = 42.5 * std::f32::consts::PI / 180.0;
/// Farther than this a person is not made out on the operator's screen (m).
pub const SIGHT_RANGE_M: f32 = 12.0;
/// How long the operator keeps a person who left the view in mind (s).
pub const MEMORY_S: f32 = 3.0;
/// Spread of the operator's per-person range misjudgement (fraction of the distance): depth from
/// one flat image is a guess.
pub const RANGE_ERROR: f32 = 0.12;
/// Spread of the operator's per-episode misjudgement of the robot's clearance (m): sometimes they
/// think a gap is wider than it is.
pub const CLEARANCE_ERROR_M: f32 = 0.04;
/// Spread of where the operator places furniture, per axis (m): seen on a screen from a robot's
/// height, a chair leg is a few centimetres from where one thinks it is.
pub const FURNITURE_ERROR_M: f32 = 0.10;
/// Furniture within one cell of this size shares its misplacement (the legs of one chair move
/// together in the operator's mind).
const FURNITURE_CELL_M: f32 = 1.0;

/// The static solids (shape, bottom height) as the operator pictures them: walls where they are
/// (they know the building), furniture (anything that is not a wall segment) misplaced by a
/// per-cell error for `Human`; exact for `Oracle`.
pub fn judged_solids(
    model: OperatorModel,
    solids: &[(Shape, f32)],
    seed: u64,
) -> Vec<(Shape, f32)> {
    solids
        .iter()
        .map(|&(shape, z0)| {
            let centre = match shape {
                Shape::Segment { .. } => return (shape, z0),
                Shape::Rect { c, .. } | Shape::Circle { c, .. } => c,
            };
            if model == OperatorModel::Oracle {
                return (shape, z0);
            }
            let cell = (
                (centre.x / FURNITURE_CELL_M).floor() as i64,
                (centre.y / FURNITURE_CELL_M).floor() as i64,
            );
            let key = seed
                ^ (cell.0 as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
                ^ (cell.1 as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
            let mut rng = Rng::new(key);
            let error = Vec2::new(rng.normal(), rng.normal()) * FURNITURE_ERROR_M;
            (shape.shifted(error), z0)
        })
        .collect()
}

#[derive(Debug, Clone, Copy)]
struct Memory {
    /// Where the person was when last seen, as the operator judged it.
    position: Vec2,
    velocity: Vec2,
    radius: f32,
    seen_at: f32,
    /// The operator's range factor for this person (drawn when first seen).
    range_scale: f32,
    /// Still in view at the last observation.
    visible: bool,
}

/// The operator's picture of the people, updated once per frame.
#[derive(Debug, Clone)]
pub struct Sight {
    model: OperatorModel,
    memory: Vec<Option<Memory>>,
    /// Per-episode clearance misjudgement (m; positive = thinks there is more room).
    clearance_bias_m: f32,
    rng: Rng,
}

impl Sight {
    /// A fresh operator; `rng` draws its misjudgements.
    pub fn new(model: OperatorModel, mut rng: Rng) -> Self {
        let clearance_bias_m = match model {
            OperatorModel::Human | OperatorModel::Camera => rng.normal() * CLEARANCE_ERROR_M,
            OperatorModel::Oracle => 0.0,
        };
        Self { model, memory: Vec::new(), clearance_bias_m, rng }
    }

    /// The operator's misjudgement of the room around the robot (m).
    pub fn clearance_bias_m(&self) -> f32 {
        self.clearance_bias_m
    }

    /// Whether a person at `target` is in the view of a camera at `eye` looking along `yaw`, with
    /// no `occluders` (opaque, tall solids) in between.
    pub fn in_view(eye: Vec2, yaw: f32, target: Vec2, occluders: &[Shape]) -> bool {
        let to = target - eye;
        let range = to.length();
        if !(1e-3..=SIGHT_RANGE_M).contains(&range) {
            return false;
        }
        if wrap_angle(to.angle() - yaw).abs() > HALF_FOV_RAD {
            return false;
        }
        let dir = to * (1.0 / range);
        !occluders.iter().any(|s| s.ray(eye, dir).is_some_and(|h| h.t_in >= 0.0 && h.t_in < range))
    }

    /// Whether any part of `shape` is in view of a camera at `eye` looking along `yaw`: its
    /// nearest point, its centre, or (a wall) a point every 0.5 m along it, with no occluder
    /// in between (the shape itself, when it occludes, does not hide its own surface).
    pub fn shape_in_view(eye: Vec2, yaw: f32, shape: &Shape, occluders: &[Shape]) -> bool {
        let visible = |target: Vec2| {
            let to = target - eye;
            let range = to.length();
            if !(1e-3..=SIGHT_RANGE_M).contains(&range)
                || wrap_angle(to.angle() - yaw).abs() > HALF_FOV_RAD
            {
                return false;
            }
            let dir = to * (1.0 / range);
            !occluders
                .iter()
                .any(|s| s.ray(eye, dir).is_some_and(|h| h.t_in >= 0.0 && h.t_in < range - 0.05))
        };
        match *shape {
            Shape::Segment { a, b } => {
                let n = ((b - a).length() / 0.5).ceil().max(1.0) as usize;
                (0..=n).any(|k| visible(a + (b - a) * (k as f32 / n as f32)))
                    || visible(shape.closest(eye).0)
            }
            Shape::Rect { c, .. } | Shape::Circle { c, .. } => {
                visible(shape.closest(eye).0) || visible(c)
            }
        }
    }

    /// Updates the picture at time `t` (s) and writes into `out` the people the operator
    /// believes in: (position, velocity, radius).
    pub fn observe(
        &mut self,
        t: f32,
        eye: Vec2,
        yaw: f32,
        people: &[(Vec2, Vec2, f32)],
        occluders: &[Shape],
        out: &mut Vec<(Vec2, Vec2, f32)>,
    ) {
        out.clear();
        if self.model == OperatorModel::Oracle {
            out.extend_from_slice(people);
            return;
        }
        if self.memory.len() < people.len() {
            self.memory.resize(people.len(), None);
        }
        for (slot, &(p, v, r)) in self.memory.iter_mut().zip(people) {
            if Self::in_view(eye, yaw, p, occluders) {
                let range_scale = match slot {
                    Some(m) => m.range_scale,
                    None => (1.0 + self.rng.normal() * RANGE_ERROR).clamp(0.6, 1.4),
                };
                // Seen along the true bearing at a misjudged range.
                let judged = eye + (p - eye) * range_scale;
                *slot = Some(Memory {
                    position: judged,
                    velocity: v,
                    radius: r,
                    seen_at: t,
                    range_scale,
                    visible: true,
                });
            } else if let Some(m) = slot {
                m.visible = false;
                if t - m.seen_at > MEMORY_S {
                    *slot = None;
                }
            }
        }
        out.extend(self.memory.iter().flatten().map(|m| {
            // Out of view, a person is where the operator expects them to have walked.
            let since = if m.visible { 0.0 } else { t - m.seen_at };
            (m.position + m.velocity * since, m.velocity, m.radius)
        }));
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_shape_is_seen_in_the_view_unless_a_wall_hides_it() {
        let eye = Vec2::new(0.0, 0.0);
        let wall = Shape::Segment { a: Vec2::new(3.0, -2.0), b: Vec2::new(3.0, 2.0) };
        let chair = Shape::Circle { c: Vec2::new(5.0, 0.0), r: 0.2 };
        let behind = Shape::Circle { c: Vec2::new(-3.0, 0.0), r: 0.2 };
        // A long wall mostly outside the view is seen by the part inside it.
        let side_wall = Shape::Segment { a: Vec2::new(-5.0, 1.0), b: Vec2::new(8.0, 1.0) };
        let occluders = [wall];
        assert!(Sight::shape_in_view(eye, 0.0, &wall, &occluders), "its own surface");
        assert!(!Sight::shape_in_view(eye, 0.0, &chair, &occluders), "hidden by the wall");
        assert!(Sight::shape_in_view(eye, 0.0, &chair, &[]));
        assert!(!Sight::shape_in_view(eye, 0.0, &behind, &[]), "behind the camera");
        assert!(Sight::shape_in_view(eye, 0.0, &side_wall, &[]));
        assert!(!Sight::shape_in_view(eye, std::f32::consts::PI, &chair, &[]));
    }

    use super::*;

    #[test]
    fn a_person_behind_a_wall_or_outside_the_view_is_not_seen() {
        let wall = [Shape::Segment { a: Vec2::new(2.0, -1.0), b: Vec2::new(2.0, 1.0) }];
        let eye = Vec2::new(0.0, 0.0);
        assert!(Sight::in_view(eye, 0.0, Vec2::new(3.0, 0.0), &[]));
        assert!(!Sight::in_view(eye, 0.0, Vec2::new(3.0, 0.0), &wall), "through a wall");
        assert!(Sight::in_view(eye, 0.0, Vec2::new(1.5, 0.0), &wall), "in front of the wall");
        assert!(!Sight::in_view(eye, 0.0, Vec2::new(-2.0, 0.0), &[]), "behind the robot");
        assert!(!Sight::in_view(eye, 0.0, Vec2::new(1.0, 1.5), &[]), "56° to the side");
        assert!(!Sight::in_view(eye, 0.0, Vec2::new(20.0, 0.0), &[]), "too far to make out");
    }

    #[test]
    fn the_operator_remembers_a_person_for_a_while_and_the_oracle_knows_everyone() {
        let wall = [Shape::Segment { a: Vec2::new(2.0, -1.0), b: Vec2::new(2.0, 1.0) }];
        let eye = Vec2::new(0.0, 0.0);
        let walking = |x: f32| [(Vec2::new(x, 0.0), Vec2::new(1.0, 0.0), 0.25)];
        let mut human = Sight::new(OperatorModel::Human, Rng::new(1));
        let mut out = Vec::new();
        // Hidden from the start: unknown.
        human.observe(0.0, eye, 0.0, &walking(3.0), &wall, &mut out);
        assert!(out.is_empty());
        // Seen in front of the wall, then gone behind it: remembered, walking on, then forgotten.
        human.observe(0.1, eye, 0.0, &walking(1.5), &wall, &mut out);
        assert_eq!(out.len(), 1);
        let judged = out[0].0.x;
        assert!((judged - 1.5).abs() < 1.5 * 0.4, "{judged}");
        human.observe(1.1, eye, 0.0, &walking(2.5), &wall, &mut out);
        assert_eq!(out.len(), 1);
        assert!((out[0].0.x - (judged + 1.0)).abs() < 1e-4, "expected where it walked: {out:?}");
        human.observe(0.1 + MEMORY_S + 0.1, eye, 0.0, &walking(4.0), &wall, &mut out);
        assert!(out.is_empty(), "{out:?}");
        let mut oracle = Sight::new(OperatorModel::Oracle, Rng::new(1));
        oracle.observe(0.0, eye, 0.0, &walking(3.0), &wall, &mut out);
        assert_eq!(out, walking(3.0).to_vec());
        assert_eq!(oracle.clearance_bias_m(), 0.0);
    }
}

//! Furniture made of parts: a table is a top slab on four metal legs, a chair a seat on four legs
//! with a back. The robot passes under a table top but hits the legs.

use super::{Material, Solid, Surface};
use crate::geometry::{Shape, Vec2};

/// A table: top slab and four legs.
pub(super) fn table(
    center: Vec2,
    size: Vec2,
    yaw: f32,
    height: f32,
    colour: [f32; 3],
) -> Vec<Solid> {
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
pub(super) fn chair(center: Vec2, yaw: f32, colour: [f32; 3]) -> Vec<Solid> {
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
    use super::super::{MINIMAL, Material, from_str};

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

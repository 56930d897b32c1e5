//! 2-D geometry of the floor plan: shapes, ray intervals and closest points.

use std::ops::{Add, Mul, Neg, Sub};

/// A point or direction on the floor plan (m; x east, y north, angles CCW from +x).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vec2 {
    /// First coordinate (m).
    pub x: f32,
    /// Second coordinate (m).
    pub y: f32,
}

impl Vec2 {
    /// The vector (x, y).
    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }
    /// The unit vector at angle `a` (rad, CCW from +x).
    pub fn from_angle(a: f32) -> Self {
        let (s, c) = a.sin_cos();
        Self { x: c, y: s }
    }
    /// Scalar product.
    pub fn dot(self, o: Self) -> f32 {
        self.x * o.x + self.y * o.y
    }
    /// z of the 3-D cross product: > 0 when `o` is CCW of `self`.
    pub fn cross(self, o: Self) -> f32 {
        self.x * o.y - self.y * o.x
    }
    /// Euclidean length.
    pub fn length(self) -> f32 {
        self.dot(self).sqrt()
    }
    /// Unit vector in the same direction; the zero vector stays zero.
    pub fn normalized(self) -> Self {
        let l = self.length();
        if l > 0.0 { self * (1.0 / l) } else { self }
    }
    /// Rotated CCW by `a` radians.
    pub fn rotate(self, a: f32) -> Self {
        let (s, c) = a.sin_cos();
        Self { x: c * self.x - s * self.y, y: s * self.x + c * self.y }
    }
    /// Perpendicular, CCW.
    pub fn perp(self) -> Self {
        Self { x: -self.y, y: self.x }
    }
    /// Direction (rad, CCW from +x, in (-π, π]).
    pub fn angle(self) -> f32 {
        self.y.atan2(self.x)
    }
}

impl Add for Vec2 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y)
    }
}
impl Sub for Vec2 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y)
    }
}
impl Mul<f32> for Vec2 {
    type Output = Self;
    fn mul(self, k: f32) -> Self {
        Self::new(self.x * k, self.y * k)
    }
}
impl Neg for Vec2 {
    type Output = Self;
    fn neg(self) -> Self {
        Self::new(-self.x, -self.y)
    }
}

/// Wraps an angle to (-π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let mut a = a % std::f32::consts::TAU;
    if a > std::f32::consts::PI {
        a -= std::f32::consts::TAU;
    } else if a <= -std::f32::consts::PI {
        a += std::f32::consts::TAU;
    }
    a
}

/// A floor-plan shape. Rectangles store their axes so ray tests need no trigonometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A zero-thickness wall from `a` to `b`.
    Segment {
        /// One end (m).
        a: Vec2,
        /// The other end (m).
        b: Vec2,
    },
    /// An oriented rectangle: centre, half extents along its own axes, unit x axis.
    Rect {
        /// Centre (m).
        c: Vec2,
        /// Half the size along its own x and y axes (m).
        half: Vec2,
        /// Its own x axis (unit vector).
        axis: Vec2,
    },
    /// A disc (a column, a leg, a person).
    Circle {
        /// Centre (m).
        c: Vec2,
        /// Radius (m).
        r: f32,
    },
}

/// Where a ray crosses a shape: entry and exit distance, the entry normal (pointing back at the ray
/// origin side) and a coordinate along the surface for texturing (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    /// Distance along the ray where it enters the shape (m).
    pub t_in: f32,
    /// Distance where it leaves (m; = `t_in` for a segment).
    pub t_out: f32,
    /// Unit normal of the entry side, facing the ray's origin.
    pub normal: Vec2,
    /// Texture coordinate along the surface at the entry point (m).
    pub u: f32,
}

impl Shape {
    /// The same shape moved by `d`.
    pub fn shifted(self, d: Vec2) -> Self {
        match self {
            Shape::Segment { a, b } => Shape::Segment { a: a + d, b: b + d },
            Shape::Rect { c, half, axis } => Shape::Rect { c: c + d, half, axis },
            Shape::Circle { c, r } => Shape::Circle { c: c + d, r },
        }
    }

    /// A rectangle centred at `c` with half extents `half`, turned by `yaw` (rad, CCW).
    pub fn rect(c: Vec2, half: Vec2, yaw: f32) -> Self {
        Shape::Rect { c, half, axis: Vec2::from_angle(yaw) }
    }

    /// Axis-aligned bounding box (min corner, max corner).
    pub fn bounds(&self) -> (Vec2, Vec2) {
        match *self {
            Shape::Segment { a, b } => {
                (Vec2::new(a.x.min(b.x), a.y.min(b.y)), Vec2::new(a.x.max(b.x), a.y.max(b.y)))
            }
            Shape::Rect { c, half, axis } => {
                let ex = (axis.x * half.x).abs() + (axis.y * half.y).abs();
                let ey = (axis.y * half.x).abs() + (axis.x * half.y).abs();
                (Vec2::new(c.x - ex, c.y - ey), Vec2::new(c.x + ex, c.y + ey))
            }
            Shape::Circle { c, r } => (Vec2::new(c.x - r, c.y - r), Vec2::new(c.x + r, c.y + r)),
        }
    }

    /// The corners (rectangle), end points (segment) or a bounding set of points (circle), used
    /// to find the angular extent seen from a point.
    pub fn outline(&self) -> ([Vec2; 4], usize) {
        match *self {
            Shape::Segment { a, b } => ([a, b, a, b], 2),
            Shape::Rect { c, half, axis } => {
                let ax = axis * half.x;
                let ay = axis.perp() * half.y;
                ([c + ax + ay, c - ax + ay, c - ax - ay, c + ax - ay], 4)
            }
            Shape::Circle { c, .. } => ([c, c, c, c], 1),
        }
    }

    /// Intersection of the ray `o + t·d` (`d` unit length) with the shape, for `t > 0`.
    pub fn ray(&self, o: Vec2, d: Vec2) -> Option<RayHit> {
        match *self {
            Shape::Segment { a, b } => {
                let e = b - a;
                let denom = d.cross(e);
                if denom.abs() < 1e-9 {
                    return None;
                }
                let w = a - o;
                let t = w.cross(e) / denom;
                let s = w.cross(d) / denom;
                if t > 1e-4 && (0.0..=1.0).contains(&s) {
                    let mut n = e.perp().normalized();
                    if n.dot(d) > 0.0 {
                        n = -n;
                    }
                    Some(RayHit { t_in: t, t_out: t, normal: n, u: s * e.length() })
                } else {
                    None
                }
            }
            Shape::Rect { c, half, axis } => {
                // Slabs in the rectangle's frame.
                let rel = o - c;
                let ay = axis.perp();
                let (ox, oy) = (rel.dot(axis), rel.dot(ay));
                let (dx, dy) = (d.dot(axis), d.dot(ay));
                let mut t0 = f32::NEG_INFINITY;
                let mut t1 = f32::INFINITY;
                let mut enter_axis = 0;
                for (k, (oo, dd, h)) in [(ox, dx, half.x), (oy, dy, half.y)].into_iter().enumerate()
                {
                    if dd.abs() < 1e-9 {
                        if oo.abs() > h {
                            return None;
                        }
                        continue;
                    }
                    let (mut ta, mut tb) = ((-h - oo) / dd, (h - oo) / dd);
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                    }
                    if ta > t0 {
                        t0 = ta;
                        enter_axis = k;
                    }
                    t1 = t1.min(tb);
                }
                if t0 > t1 || t1 <= 1e-4 || t0 <= 1e-4 {
                    return None;
                }
                let (normal, u) = if enter_axis == 0 {
                    let n = if dx > 0.0 { -axis } else { axis };
                    (n, oy + t0 * dy + half.y)
                } else {
                    let n = if dy > 0.0 { -ay } else { ay };
                    (n, ox + t0 * dx + half.x)
                };
                Some(RayHit { t_in: t0, t_out: t1, normal, u })
            }
            Shape::Circle { c, r } => {
                let rel = o - c;
                let b = rel.dot(d);
                let cc = rel.dot(rel) - r * r;
                let disc = b * b - cc;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let (t0, t1) = (-b - sq, -b + sq);
                if t0 <= 1e-4 {
                    return None;
                }
                let p = rel + d * t0;
                Some(RayHit { t_in: t0, t_out: t1, normal: p * (1.0 / r), u: p.angle() * r })
            }
        }
    }

    /// The point of the shape closest to `p`, and the distance (0 inside a rectangle or circle).
    pub fn closest(&self, p: Vec2) -> (Vec2, f32) {
        match *self {
            Shape::Segment { a, b } => {
                let e = b - a;
                let s = ((p - a).dot(e) / e.dot(e)).clamp(0.0, 1.0);
                let q = a + e * s;
                (q, (p - q).length())
            }
            Shape::Rect { c, half, axis } => {
                let ay = axis.perp();
                let rel = p - c;
                let lx = rel.dot(axis).clamp(-half.x, half.x);
                let ly = rel.dot(ay).clamp(-half.y, half.y);
                let q = c + axis * lx + ay * ly;
                (q, (p - q).length())
            }
            Shape::Circle { c, r } => {
                let rel = p - c;
                let d = rel.length();
                if d <= r { (p, 0.0) } else { (c + rel * (r / d), d - r) }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_hit_distance_and_normal() {
        let wall = Shape::Segment { a: Vec2::new(2.0, -1.0), b: Vec2::new(2.0, 1.0) };
        let h = wall.ray(Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0)).unwrap();
        assert!((h.t_in - 2.0).abs() < 1e-6);
        assert_eq!(h.normal, Vec2::new(-1.0, 0.0));
        assert!((h.u - 1.0).abs() < 1e-6);
        assert!(wall.ray(Vec2::new(0.0, 0.0), Vec2::new(-1.0, 0.0)).is_none());
    }

    #[test]
    fn rect_and_circle_intervals() {
        let r = Shape::rect(Vec2::new(3.0, 0.0), Vec2::new(0.5, 0.5), 0.0);
        let h = r.ray(Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0)).unwrap();
        assert!((h.t_in - 2.5).abs() < 1e-5 && (h.t_out - 3.5).abs() < 1e-5);
        let rotated =
            Shape::rect(Vec2::new(3.0, 0.0), Vec2::new(0.5, 0.5), std::f32::consts::FRAC_PI_4);
        let h = rotated.ray(Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0)).unwrap();
        assert!((h.t_in - (3.0 - 0.5 * 2f32.sqrt())).abs() < 1e-5);
        let c = Shape::Circle { c: Vec2::new(0.0, 5.0), r: 1.0 };
        let h = c.ray(Vec2::new(0.0, 0.0), Vec2::new(0.0, 1.0)).unwrap();
        assert!((h.t_in - 4.0).abs() < 1e-5 && (h.t_out - 6.0).abs() < 1e-5);
        assert!((h.normal.y + 1.0).abs() < 1e-5);
    }

    #[test]
    fn closest_points() {
        let r = Shape::rect(Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.5), 0.0);
        let (q, d) = r.closest(Vec2::new(3.0, 0.0));
        assert_eq!(q, Vec2::new(1.0, 0.0));
        assert!((d - 2.0).abs() < 1e-6);
        assert_eq!(r.closest(Vec2::new(0.2, 0.1)).1, 0.0);
        assert!((wrap_angle(3.0 * std::f32::consts::PI) - std::f32::consts::PI).abs() < 1e-5);
    }
}

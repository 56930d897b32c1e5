//! How far along its route the robot has got: the distance that says whether it navigated.
//!
//! The paper scores a run by the odometer's distance to the first collision. A robot that turns on
//! the spot or circles near its start travels far without colliding and scores well on that,
//! without going anywhere; progress along the route it was meant to drive does not reward it.

use crate::geometry::{Shape, Vec2};

/// The robot's progress along a route (a loop when `closed`): its position projected onto the
/// route, the projection allowed to move on to the next segment only (as the operator does), laps
/// counted. Moving backwards along the current segment takes progress back, never past its start.
#[derive(Debug, Clone)]
pub struct RouteProgress {
    route: Vec<Vec2>,
    closed: bool,
    /// Segments passed since the start (across laps on a loop).
    passed: usize,
    /// Route length before the current segment (m).
    before_m: f64,
    /// Progress now (m).
    progress_m: f64,
}

impl RouteProgress {
    /// Progress 0 at the route's first waypoint (`route` needs at least 2 points; with fewer there
    /// is no route and progress stays 0).
    pub fn new(route: Vec<Vec2>, closed: bool) -> Self {
        Self { route, closed, passed: 0, before_m: 0.0, progress_m: 0.0 }
    }

    fn segments(&self) -> usize {
        if self.closed { self.route.len() } else { self.route.len().saturating_sub(1) }
    }

    fn seg(&self, i: usize) -> (Vec2, Vec2) {
        let n = self.route.len();
        (self.route[i % n], self.route[(i + 1) % n])
    }

    /// The current segment's index and whether there is one after it.
    fn current(&self) -> (usize, bool) {
        let n = self.segments().max(1);
        let last = !self.closed && self.passed + 1 >= n;
        (self.passed % n, !last)
    }

    /// Progress at `p` on the current segment, without moving on.
    fn along(&self, p: Vec2) -> f64 {
        let (a, b) = self.seg(self.current().0);
        let e = b - a;
        let s = ((p - a).dot(e) / e.dot(e).max(1e-12)).clamp(0.0, 1.0);
        self.before_m + f64::from(s * e.length())
    }

    /// Updates the projection with the robot at `p`; returns the progress (m).
    pub fn update(&mut self, p: Vec2) -> f64 {
        if self.route.len() < 2 {
            return 0.0;
        }
        // On to the next segment once the robot is nearer to it than to the current one.
        for _ in 0..self.segments() {
            let (i, has_next) = self.current();
            if !has_next {
                break;
            }
            let (a, b) = self.seg(i);
            let (c, d) = self.seg(i + 1);
            let to_current = Shape::Segment { a, b }.closest(p).1;
            let to_next = Shape::Segment { a: c, b: d }.closest(p).1;
            if to_next < to_current {
                self.before_m += f64::from((b - a).length());
                self.passed += 1;
            } else {
                break;
            }
        }
        self.progress_m = self.along(p);
        self.progress_m
    }

    /// Progress counted from the route's first waypoint, the robot starting on `segment`
    /// (where a start pose part-way along the route lies): the segments before it are passed.
    pub fn starting_on(route: Vec<Vec2>, closed: bool, segment: usize) -> Self {
        let mut r = Self::new(route, closed);
        let n = r.segments();
        if n > 0 {
            let segment = segment.min(n - 1);
            for i in 0..segment {
                let (a, b) = r.seg(i);
                r.before_m += f64::from((b - a).length());
            }
            r.passed = segment;
        }
        r
    }

    /// Progress so far (m).
    pub fn progress_m(&self) -> f64 {
        self.progress_m
    }
}

/// The segment of `route` (a loop when `closed`) a robot at `p` heading `yaw_rad` is on: the
/// nearest, and of segments as near (within 1 cm: a corner), the one it faces along.
pub fn segment_at(route: &[Vec2], closed: bool, p: Vec2, yaw_rad: f32) -> usize {
    let n = if closed { route.len() } else { route.len().saturating_sub(1) };
    let heading = Vec2::from_angle(yaw_rad);
    let mut best: Option<(usize, f32, f32)> = None;
    for i in 0..n {
        let (a, b) = (route[i], route[(i + 1) % route.len()]);
        let d = Shape::Segment { a, b }.closest(p).1;
        let along = (b - a).normalized().dot(heading);
        let better = match best {
            None => true,
            Some((_, bd, ba)) => d < bd - 0.01 || (d < bd + 0.01 && along > ba),
        };
        if better {
            best = Some((i, d, along));
        }
    }
    best.map_or(0, |(i, _, _)| i)
}

/// A point on the route and the way along it there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoutePoint {
    /// On the route (m).
    pub position: Vec2,
    /// Along the route's segment (rad, CCW from +x).
    pub yaw_rad: f32,
    /// The segment it lies on.
    pub segment: usize,
    /// Distance along the route from its first waypoint (m).
    pub along_m: f32,
}

/// The point `along_m` along `route` (wrapping round a loop; clamped to an open route's ends).
pub fn point_along(route: &[Vec2], closed: bool, along_m: f32) -> Option<RoutePoint> {
    let n = if closed { route.len() } else { route.len().saturating_sub(1) };
    let total: f32 = (0..n).map(|i| (route[(i + 1) % route.len()] - route[i]).length()).sum();
    if n == 0 || total <= 0.0 {
        return None;
    }
    let mut left = if closed { along_m.rem_euclid(total) } else { along_m.clamp(0.0, total) };
    let at = left;
    for i in 0..n {
        let (a, b) = (route[i], route[(i + 1) % route.len()]);
        let len = (b - a).length();
        if left <= len || i + 1 == n {
            let e = (b - a).normalized();
            return Some(RoutePoint {
                position: a + e * left.min(len),
                yaw_rad: e.angle(),
                segment: i,
                along_m: at,
            });
        }
        left -= len;
    }
    None
}

/// The route's length (m), round the loop when `closed`.
pub fn route_length(route: &[Vec2], closed: bool) -> f32 {
    let n = if closed { route.len() } else { route.len().saturating_sub(1) };
    (0..n).map(|i| (route[(i + 1) % route.len()] - route[i]).length()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hallway_loop() -> RouteProgress {
        let pts = [(1.0, 1.0), (14.0, 1.0), (14.0, 7.0), (1.0, 7.0)];
        RouteProgress::new(pts.iter().map(|&(x, y)| Vec2::new(x, y)).collect(), true)
    }

    #[test]
    fn driving_the_loop_counts_its_length_and_laps() {
        let mut r = hallway_loop();
        // 0.3 m beside the route, one step every 5 cm, twice round (perimeter 38 m).
        let corners = [(1.0, 1.3), (13.7, 1.3), (13.7, 6.7), (1.3, 6.7), (1.3, 1.3)];
        let mut last = 0.0;
        for lap in 0..2 {
            for w in corners.windows(2) {
                let (a, b) = (Vec2::new(w[0].0, w[0].1), Vec2::new(w[1].0, w[1].1));
                let steps = ((b - a).length() / 0.05).ceil() as usize;
                for k in 0..=steps {
                    let p = a + (b - a) * (k as f32 / steps as f32);
                    let now = r.update(p);
                    assert!(now >= last - 1e-3, "lap {lap}: {now} after {last} at {p:?}");
                    last = now;
                }
            }
        }
        // Projected, the path 0.3 m inside the loop covers all of it but the last 0.3 m of a lap.
        assert!((r.progress_m() - 2.0 * 38.0).abs() < 2.5, "{}", r.progress_m());
    }

    #[test]
    fn turning_on_the_spot_or_circling_at_the_start_goes_nowhere() {
        let mut r = hallway_loop();
        let centre = Vec2::new(1.5, 1.5);
        let mut odometer = 0.0;
        let mut prev = centre + Vec2::new(0.4, 0.0);
        for k in 0..2000 {
            let a = k as f32 * 0.05;
            let p = centre + Vec2::new(0.4 * a.cos(), 0.4 * a.sin());
            odometer += (p - prev).length();
            prev = p;
            r.update(p);
        }
        assert!(odometer > 30.0, "{odometer}");
        assert!(r.progress_m() < 1.0, "{}", r.progress_m());
    }

    #[test]
    fn backing_up_takes_progress_back_and_an_open_route_ends_at_its_end() {
        let pts = vec![Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0), Vec2::new(10.0, 5.0)];
        let mut r = RouteProgress::new(pts, false);
        assert!((r.update(Vec2::new(6.0, 0.2)) - 6.0).abs() < 1e-4);
        assert!((r.update(Vec2::new(4.0, 0.2)) - 4.0).abs() < 1e-4);
        assert!((r.update(Vec2::new(-3.0, 0.0)) - 0.0).abs() < 1e-4);
        assert!((r.update(Vec2::new(10.1, 3.0)) - 13.0).abs() < 1e-4);
        assert!((r.update(Vec2::new(10.0, 40.0)) - 15.0).abs() < 1e-4);
    }
}

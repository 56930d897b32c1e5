//! People walking their routes at 0.8–1.5 m/s: they keep apart, sometimes stop, and some of them
//! wait for the robot while others walk into it.

use crate::geometry::Vec2;
use crate::render::DynamicBody;
use crate::rng::Rng;
use crate::scene::PedestrianGroup;

/// Radius of every person's round footprint (m), for collisions, sonar and rendering.
pub const RADIUS_M: f32 = 0.25;
/// Distance ahead at which a person slows for someone in the way.
const LOOK_AHEAD_M: f32 = 1.2;
/// Distance at which a person stops behind someone (or a robot they yield to).
const STOP_GAP_M: f32 = 0.35;
/// How long a person waits for the robot before squeezing past it.
const PATIENCE_S: f32 = 2.0;

/// One person walking a group's route.
#[derive(Debug, Clone, PartialEq)]
pub struct Pedestrian {
    /// Centre on the floor plan (m).
    pub position: Vec2,
    /// Walking velocity of the last step (m/s).
    pub velocity: Vec2,
    /// Body height (m), 1.55–1.9.
    pub height: f32,
    /// Shirt colour, linear RGB in [0, 1].
    pub colour: [f32; 3],
    group: usize,
    target: usize,
    /// +1 or −1 along an open route (walk there and back).
    step: i32,
    cruise: f32,
    stopped_for: f32,
    yields: bool,
    /// Seconds spent waiting for the robot; past `PATIENCE_S` the person walks around it.
    waited_s: f32,
}

/// Everyone in the scene, stepped together.
#[derive(Debug, Clone)]
pub struct Crowd {
    /// The people, group by group.
    pub people: Vec<Pedestrian>,
    groups: Vec<PedestrianGroup>,
    /// Everyone's (position, velocity) at the start of a step, reused between steps.
    before: Vec<(Vec2, Vec2)>,
}

fn route_length(route: &[Vec2], closed: bool) -> f32 {
    let mut l: f32 = route.windows(2).map(|w| (w[1] - w[0]).length()).sum();
    if closed {
        l += (route[0] - route[route.len() - 1]).length();
    }
    l
}

/// The point at arc length `s` along the route, and the index of the next waypoint.
fn point_at(route: &[Vec2], closed: bool, mut s: f32) -> (Vec2, usize) {
    let n = route.len();
    let segments = if closed { n } else { n - 1 };
    for i in 0..segments {
        let (a, b) = (route[i], route[(i + 1) % n]);
        let l = (b - a).length();
        if s <= l {
            return (a + (b - a) * (s / l.max(1e-6)), (i + 1) % n);
        }
        s -= l;
    }
    (route[n - 1], n - 1)
}

impl Crowd {
    /// Spreads each group along its route, keeping everyone `keep_clear` metres from `robot`.
    pub fn new(groups: &[PedestrianGroup], robot: Vec2, keep_clear: f32, rng: &mut Rng) -> Self {
        let mut people = Vec::new();
        for (g, group) in groups.iter().enumerate() {
            let length = route_length(&group.route, group.closed);
            for k in 0..group.count {
                let mut s = length * (k as f32 + rng.range(0.0, 0.6)) / group.count.max(1) as f32;
                let (mut position, mut target) = point_at(&group.route, group.closed, s);
                for _ in 0..100 {
                    if (position - robot).length() >= keep_clear {
                        break;
                    }
                    s = (s + 0.25) % length.max(0.25);
                    (position, target) = point_at(&group.route, group.closed, s);
                }
                let shirt = [rng.range(0.1, 0.9), rng.range(0.1, 0.9), rng.range(0.1, 0.9)];
                people.push(Pedestrian {
                    position,
                    velocity: Vec2::default(),
                    height: rng.range(1.55, 1.9),
                    colour: shirt,
                    group: g,
                    target,
                    step: 1,
                    cruise: rng.range(group.speed_mps[0], group.speed_mps[1]),
                    stopped_for: 0.0,
                    yields: rng.chance(group.yield_probability),
                    waited_s: 0.0,
                });
            }
        }
        Self { people, groups: groups.to_vec(), before: Vec::new() }
    }

    /// Moves everyone by `dt`; `robot` is the robot's centre (people who yield wait for it).
    pub fn step(&mut self, dt: f32, robot: Vec2, robot_radius: f32, rng: &mut Rng) {
        self.before.clear();
        self.before.extend(self.people.iter().map(|p| (p.position, p.velocity)));
        let positions = &self.before;
        for (i, p) in self.people.iter_mut().enumerate() {
            let group = &self.groups[p.group];
            let route = &group.route;
            if (route[p.target] - p.position).length() < 0.3 {
                let n = route.len() as i32;
                let next = p.target as i32 + p.step;
                p.target = if group.closed {
                    next.rem_euclid(n) as usize
                } else if next < 0 || next >= n {
                    p.step = -p.step;
                    (p.target as i32 + p.step) as usize
                } else {
                    next as usize
                };
            }
            if p.stopped_for > 0.0 {
                p.stopped_for -= dt;
                p.velocity = Vec2::default();
                continue;
            }
            if rng.chance(group.stop_rate_per_s * dt) {
                p.stopped_for = rng.range(group.stop_s[0], group.stop_s[1]);
                p.velocity = Vec2::default();
                continue;
            }
            let heading = (route[p.target] - p.position).normalized();
            let mut speed = p.cruise;
            let mut steer = Vec2::default();
            let ahead_gap = |other: Vec2, other_radius: f32, steer: &mut Vec2| {
                let rel = other - p.position;
                let along = rel.dot(heading);
                let lateral = rel.cross(heading).abs();
                let gap = rel.length() - RADIUS_M - other_radius;
                if along > 0.0 && lateral < RADIUS_M + other_radius + 0.1 && gap < LOOK_AHEAD_M {
                    // Pass on the side with more room, and slow down while doing it.
                    let side = if rel.cross(heading) > 0.0 { 1.0 } else { -1.0 };
                    *steer = *steer + heading.perp() * (-side * 0.6);
                    return Some(gap);
                }
                None
            };
            for (j, &(q, qv)) in positions.iter().enumerate() {
                if j == i {
                    continue;
                }
                {
                    if let Some(gap) = ahead_gap(q, RADIUS_M, &mut steer) {
                        let oncoming = qv.dot(heading) <= 0.1;
                        if oncoming {
                            // Face to face (or someone standing): slow down and pass beside.
                            speed = speed.min((p.cruise * gap / LOOK_AHEAD_M).max(0.3));
                            steer = steer * 1.5;
                        } else {
                            // Someone walking the same way: queue behind them.
                            speed = speed.min(p.cruise * (gap / LOOK_AHEAD_M).max(0.0));
                            if gap < STOP_GAP_M {
                                speed = 0.0;
                            }
                        }
                    }
                }
            }
            if let Some(gap) = ahead_gap(robot, robot_radius, &mut steer) {
                if p.yields && p.waited_s < PATIENCE_S {
                    if gap < STOP_GAP_M + 0.3 {
                        speed = 0.0;
                        p.waited_s += dt;
                    } else {
                        speed = speed.min(p.cruise * (gap / LOOK_AHEAD_M).max(0.2));
                    }
                } else {
                    // Out of patience (or never looking): side-step past the robot, slowly.
                    speed = speed.min(0.4);
                    steer = steer * 2.0;
                }
            } else {
                p.waited_s = 0.0;
            }
            let dir = (heading + steer).normalized();
            let mut velocity = dir * speed;
            // Nobody walks into another person, and an attentive person not into the robot:
            // near them, only the part of the motion that goes around remains.
            let others = positions
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, (q, _))| (*q, RADIUS_M));
            let robot_if_seen = p.yields.then_some((robot, robot_radius));
            for (q, r) in others.chain(robot_if_seen) {
                let rel = p.position - q;
                let d = rel.length();
                if d < RADIUS_M + r + 0.15 && d > 1e-6 {
                    let n = rel * (1.0 / d);
                    let towards = velocity.dot(n);
                    if towards < 0.0 {
                        velocity = velocity - n * towards;
                    }
                }
            }
            p.velocity = velocity;
            p.position = p.position + p.velocity * dt;
        }
    }

    /// Render bodies for the camera, into a buffer the caller reuses.
    pub fn fill_bodies(&self, out: &mut Vec<DynamicBody>) {
        out.clear();
        out.extend(self.people.iter().map(|p| DynamicBody {
            position: p.position,
            radius: RADIUS_M,
            height: p.height,
            colour: p.colour,
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corridor(count: u32) -> PedestrianGroup {
        PedestrianGroup {
            route: vec![Vec2::new(0.0, 0.0), Vec2::new(20.0, 0.0)],
            closed: false,
            count,
            speed_mps: [0.8, 1.5],
            stop_rate_per_s: 0.0,
            stop_s: [1.0, 2.0],
            yield_probability: 1.0,
        }
    }

    #[test]
    fn people_walk_at_their_speed_and_turn_at_the_end() {
        let mut rng = Rng::new(1);
        let mut crowd = Crowd::new(&[corridor(1)], Vec2::new(100.0, 100.0), 0.0, &mut rng);
        let start = crowd.people[0].position;
        let far = Vec2::new(100.0, 100.0);
        for _ in 0..30 {
            crowd.step(1.0 / 30.0, far, 0.17, &mut rng);
        }
        let speed = (crowd.people[0].position - start).length();
        assert!((0.7..=1.6).contains(&speed), "{speed} m in 1 s");
        for _ in 0..30 * 60 {
            crowd.step(1.0 / 30.0, far, 0.17, &mut rng);
            assert!(crowd.people[0].position.x > -0.5 && crowd.people[0].position.x < 20.5);
        }
    }

    #[test]
    fn a_yielding_person_stops_for_the_robot() {
        let mut rng = Rng::new(2);
        let mut crowd = Crowd::new(&[corridor(1)], Vec2::new(100.0, 100.0), 0.0, &mut rng);
        crowd.people[0].position = Vec2::new(5.0, 0.0);
        crowd.people[0].target = 1;
        let robot = Vec2::new(6.0, 0.0);
        for _ in 0..90 {
            crowd.step(1.0 / 30.0, robot, 0.17, &mut rng);
        }
        let gap = (crowd.people[0].position - robot).length() - RADIUS_M - 0.17;
        assert!(gap > 0.2, "{gap}");
    }

    #[test]
    fn people_keep_apart() {
        let mut rng = Rng::new(3);
        let mut g = corridor(6);
        g.closed = true;
        g.route = vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(10.0, 0.0),
            Vec2::new(10.0, 3.0),
            Vec2::new(0.0, 3.0),
        ];
        let mut crowd = Crowd::new(&[g], Vec2::new(100.0, 100.0), 0.0, &mut rng);
        let mut closest = f32::MAX;
        for _ in 0..30 * 60 {
            crowd.step(1.0 / 30.0, Vec2::new(50.0, 50.0), 0.17, &mut rng);
            for a in 0..crowd.people.len() {
                for b in a + 1..crowd.people.len() {
                    closest =
                        closest.min((crowd.people[a].position - crowd.people[b].position).length());
                }
            }
        }
        assert!(closest > 2.0 * RADIUS_M * 0.8, "{closest}");
    }
}

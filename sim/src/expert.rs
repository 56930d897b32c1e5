//! The expert tele-operator: the human policy in simulation. It knows the building (the route and
//! the static obstacles), knows the people only as the camera showed them (`operator::Sight`:
//! field of view, line of sight, a few seconds of memory, misjudged range), misjudges the room
//! around the robot by a per-episode bias, decides like a driver watching a video link with a
//! ~300 ms delay, and moves quantised sticks like a gamepad, centring the turn stick unless a
//! turn is needed.
//!
//! Decisions sample the stick positions, roll each one out for 1.5 s against the obstacles and
//! the people's predicted motion, and pick the best trade-off of progress along the route,
//! heading and clearance.

use std::collections::VecDeque;

use ms3l_schemas::TeleopCmd;
use ms3l_schemas::limits::{create2, normalised};

use crate::base::{BODY_HEIGHT_M, wheel_speeds};
use crate::geometry::{Shape, Vec2, wrap_angle};

/// Stick resolution the expert holds: a gamepad's whole range in 1/32 steps, finer than a person
/// repeats a position but as fine as π_s's turns are told apart in the labels.
pub const STICK_STEP: f32 = 1.0 / 32.0;
/// The first, coarse search over the sticks (the choice is then refined around its best).
const COARSE_STEP: f32 = 0.125;
/// The refinement looks this many fine steps either side of the coarse choice, on each stick.
const REFINE_STEPS: i32 = 3;
/// Reaction delay (s): ~100 ms of video link and ~200 ms of a person.
pub const REACTION_S: f32 = 0.3;
/// Score a centred turn stick is worth: a person leaves the stick at zero on a straight unless a
/// correction is clearly better (the paper's Fig. 5: most human labels are exactly ω = 0).
const CENTRE_HABIT: f32 = 0.04;
/// Standing still this long with somewhere to go means stuck (s).
const STUCK_S: f32 = 1.5;
/// How long the operator backs off when stuck (s).
const BACK_OFF_S: f32 = 1.0;
const HORIZON_S: f32 = 1.5;
const ROLLOUT_STEPS: usize = 8;
const DECIDE_EVERY_S: f32 = 0.1;
const LOOKAHEAD_M: f32 = 2.0;
/// Cell size of the planner's occupancy grid (m).
const CELL_M: f32 = 0.1;
/// Extra margin kept from static obstacles by the planner (m).
const MARGIN_M: f32 = 0.04;
/// The planner's cost-to-go field covers this radius around the robot (m).
const FIELD_RADIUS_M: f32 = 7.0;

/// The simulated human operator: route progress, the pending (delayed) decisions, the planner.
#[derive(Debug, Clone)]
pub struct Expert {
    route: Vec<Vec2>,
    closed: bool,
    /// Index of the route segment the robot is on (progress only moves forward).
    segment: usize,
    pending: VecDeque<(f32, TeleopCmd)>,
    current: TeleopCmd,
    next_decision: f32,
    time: f32,
    grid: Option<Grid>,
    field: Vec<f32>,
    /// The operator's misjudgement of the room around the robot (m; positive: more than there is).
    clearance_bias_m: f32,
    /// Backing off from a place it was stuck in until this time (s).
    backing_until: f32,
    /// Since when the chosen sticks have been centred (s).
    still_since: f32,
}

/// What the expert knows at one instant.
pub struct ExpertView<'a> {
    /// The robot's true position (m).
    pub position: Vec2,
    /// The robot's true heading (rad, CCW from +x).
    pub yaw: f32,
    /// Static solids (shape, bottom height).
    pub solids: &'a [(Shape, f32)],
    /// People: position, velocity, radius.
    pub people: &'a [(Vec2, Vec2, f32)],
}

impl Expert {
    /// An expert driving `route` (a loop when `closed`), sticks centred, dead-man held, who
    /// believes the robot has `clearance_bias_m` more room than it has (0: perfect judgement).
    pub fn new(route: Vec<Vec2>, closed: bool, clearance_bias_m: f32) -> Self {
        Self {
            route,
            closed,
            segment: 0,
            pending: VecDeque::new(),
            current: TeleopCmd { deadman: 1, ..TeleopCmd::default() },
            next_decision: 0.0,
            time: 0.0,
            grid: None,
            field: Vec::new(),
            clearance_bias_m,
            backing_until: f32::NEG_INFINITY,
            still_since: 0.0,
        }
    }

    /// The expert begins on route segment `segment` (a start part-way along the route).
    pub fn starting_on(mut self, segment: usize) -> Self {
        self.segment = segment.min(self.segments().saturating_sub(1));
        self
    }

    /// The solids the expert knows of changed (an operator learning the building as it
    /// drives): its planner's grid is built again from the next view.
    pub fn map_changed(&mut self) {
        self.grid = None;
    }

    /// Advances the expert's clock by `dt`; returns the stick state the operator holds now.
    pub fn step(&mut self, dt: f32, view: &ExpertView) -> TeleopCmd {
        self.time += dt;
        if self.time >= self.next_decision {
            self.next_decision = self.time + DECIDE_EVERY_S;
            let decided = self.decide(view);
            self.pending.push_back((self.time + REACTION_S, decided));
        }
        while let Some((at, cmd)) = self.pending.front() {
            if *at > self.time {
                break;
            }
            self.current = *cmd;
            self.pending.pop_front();
        }
        self.current
    }

    fn segments(&self) -> usize {
        if self.closed { self.route.len() } else { self.route.len() - 1 }
    }

    fn seg(&self, i: usize) -> (Vec2, Vec2) {
        let n = self.route.len();
        (self.route[i % n], self.route[(i + 1) % n])
    }

    /// Where on the route the robot is, and the point `LOOKAHEAD_M` further along.
    fn target(&mut self, p: Vec2) -> Vec2 {
        // Move to the next segment once the robot is closer to it than to the current one.
        for _ in 0..self.segments() {
            let next = (self.segment + 1) % self.segments().max(1);
            if !self.closed && self.segment + 1 >= self.segments() {
                break;
            }
            let (a, b) = self.seg(self.segment);
            let (c, d) = self.seg(next);
            let dist_cur = Shape::Segment { a, b }.closest(p).1;
            let dist_next = Shape::Segment { a: c, b: d }.closest(p).1;
            let (_, end) = self.seg(self.segment);
            if dist_next < dist_cur || (end - p).length() < 0.5 {
                self.segment = next;
            } else {
                break;
            }
        }
        let (a, b) = self.seg(self.segment);
        let e = b - a;
        let s = ((p - a).dot(e) / e.dot(e)).clamp(0.0, 1.0);
        let mut left = LOOKAHEAD_M;
        let mut point = a + e * s;
        let mut i = self.segment;
        let mut from = point;
        for _ in 0..=self.segments() {
            let (_, end) = self.seg(i);
            let l = (end - from).length();
            if l >= left {
                point = from + (end - from) * (left / l.max(1e-6));
                break;
            }
            left -= l;
            point = end;
            if !self.closed && i + 1 >= self.segments() {
                break;
            }
            i = (i + 1) % self.segments();
            from = end;
        }
        point
    }

    fn decide(&mut self, view: &ExpertView) -> TeleopCmd {
        let target = self.target(view.position);
        // Boxed in for a while (every move looks like a collision, so standing still wins): a
        // person backs off and turns towards the way on instead of waiting for ever.
        if self.time - self.still_since > STUCK_S {
            self.still_since = self.time;
            self.backing_until = self.time + BACK_OFF_S;
        }
        if self.time < self.backing_until {
            let turn = if wrap_angle((target - view.position).angle() - view.yaw) > 0.0 {
                0.5
            } else {
                -0.5
            };
            return TeleopCmd {
                linear: -0.25,
                angular: turn,
                buttons: 0,
                deadman: 1,
                _pad: [0; 3],
            };
        }
        let grid = self.grid.get_or_insert_with(|| Grid::new(view.solids, &self.route));
        // People count as obstacles for the path too, so the way around someone standing in the
        // corridor is progress (the rollouts below also predict where they walk).
        grid.mark_people(view.people, view.position);
        grid.cost_to_go(target, view.position, &mut self.field);
        let grid: &Grid = grid;
        let field_at = |p: Vec2| grid.index(p).map(|i| self.field[i]).unwrap_or(f32::INFINITY);
        let start_cost = field_at(view.position);
        let near: Vec<(Shape, f32)> = view
            .solids
            .iter()
            .filter(|(s, z0)| *z0 < BODY_HEIGHT_M && s.closest(view.position).1 < 3.0)
            .copied()
            .collect();
        let clearance_now =
            clearance(view.position, 0.0, &near, view.people) + self.clearance_bias_m;
        // The score of holding (v_n, ω_n) for the horizon; `None` when it would hit something.
        let score_of = |v_n: f32, w_n: f32| -> Option<f32> {
            let (l, r) =
                wheel_speeds(v_n * normalised::V_SCALE_MPS, w_n * normalised::OMEGA_SCALE_RADPS);
            let v = (l + r) / 2.0;
            let w = (r - l) / create2::WHEEL_BASE_M;
            let dt = HORIZON_S / ROLLOUT_STEPS as f32;
            let (mut p, mut yaw) = (view.position, view.yaw);
            let mut min_clear = f32::MAX;
            for k in 1..=ROLLOUT_STEPS {
                yaw += w * dt;
                p = p + Vec2::from_angle(yaw) * (v * dt);
                min_clear = min_clear.min(clearance(p, k as f32 * dt, &near, view.people));
            }
            let min_clear = min_clear + self.clearance_bias_m;
            if min_clear < 0.03 && min_clear < clearance_now {
                return None; // would hit something (unless already wedged: then allow escaping)
            }
            // Progress is measured along the planner's obstacle-free path, so going around a
            // chair counts as progress and facing it head-on does not.
            let end_cost = field_at(p);
            let progress = if start_cost.is_finite() && end_cost.is_finite() {
                start_cost - end_cost
            } else {
                (target - view.position).length() - (target - p).length()
            };
            let heading_err = wrap_angle(
                grid.descent_angle(&self.field, p).unwrap_or((target - p).angle()) - yaw,
            )
            .abs();
            Some(
                2.0 * progress - 0.15 * heading_err + 0.8 * min_clear.min(0.4) - 0.02 * w_n.abs()
                    + if w_n == 0.0 { CENTRE_HABIT } else { 0.0 }
                    - if v_n < 0.0 { 0.3 } else { 0.0 },
            )
        };
        let mut best = (f32::NEG_INFINITY, 0.0f32, 0.0f32);
        let consider = |v_n: f32, w_n: f32, best: &mut (f32, f32, f32)| {
            if let Some(score) = score_of(v_n, w_n)
                && score > best.0
            {
                *best = (score, v_n, w_n);
            }
        };
        // Coarse first: the whole range in 1/8 steps (backwards only slowly) ...
        let coarse = (1.0 / COARSE_STEP) as i32;
        for vi in -1..=coarse {
            for wi in -coarse..=coarse {
                consider(vi as f32 * COARSE_STEP, wi as f32 * COARSE_STEP, &mut best);
            }
        }
        // ... then the fine steps around the coarse choice, within the same range.
        if best.0 > f32::NEG_INFINITY {
            let (v0, w0) = (best.1, best.2);
            for dv in -REFINE_STEPS..=REFINE_STEPS {
                for dw in -REFINE_STEPS..=REFINE_STEPS {
                    let v_n = v0 + dv as f32 * STICK_STEP;
                    let w_n = w0 + dw as f32 * STICK_STEP;
                    if (dv, dw) != (0, 0) && (-COARSE_STEP..=1.0).contains(&v_n) && w_n.abs() <= 1.0
                    {
                        consider(v_n, w_n, &mut best);
                    }
                }
            }
        }
        if best.0 == f32::NEG_INFINITY {
            // Boxed in: back off slowly and turn towards the route.
            best = (
                0.0,
                -0.25,
                if wrap_angle((target - view.position).angle() - view.yaw) > 0.0 {
                    0.5
                } else {
                    -0.5
                },
            );
        }
        if best.1 != 0.0 || best.2 != 0.0 {
            self.still_since = self.time;
        }
        TeleopCmd { linear: best.1, angular: best.2, buttons: 0, deadman: 1, _pad: [0; 3] }
    }
}

/// Occupancy of the floor plan for the robot's centre: a cell is blocked when the footprint
/// (plus a margin) would touch a low obstacle there.
#[derive(Debug, Clone)]
struct Grid {
    origin: Vec2,
    nx: usize,
    ny: usize,
    blocked: Vec<bool>,
    /// Cells taken by people at decision `epoch` (no clearing between decisions).
    people: Vec<u32>,
    epoch: u32,
}

impl Grid {
    fn new(solids: &[(Shape, f32)], route: &[Vec2]) -> Self {
        let mut lo = Vec2::new(f32::MAX, f32::MAX);
        let mut hi = Vec2::new(f32::MIN, f32::MIN);
        let mut add = |p: Vec2| {
            lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
        };
        for (s, _) in solids {
            let (a, b) = s.bounds();
            add(a);
            add(b);
        }
        route.iter().copied().for_each(&mut add);
        let origin = lo - Vec2::new(0.5, 0.5);
        let nx = (((hi.x - lo.x) + 1.0) / CELL_M).ceil() as usize + 1;
        let ny = (((hi.y - lo.y) + 1.0) / CELL_M).ceil() as usize + 1;
        let low: Vec<&Shape> =
            solids.iter().filter(|(_, z0)| *z0 < BODY_HEIGHT_M).map(|(s, _)| s).collect();
        let keep = create2::FOOTPRINT_RADIUS_M + MARGIN_M;
        let mut blocked = vec![false; nx * ny];
        for (j, row) in blocked.chunks_mut(nx).enumerate() {
            for (i, cell) in row.iter_mut().enumerate() {
                let p = origin + Vec2::new((i as f32 + 0.5) * CELL_M, (j as f32 + 0.5) * CELL_M);
                *cell = low.iter().any(|s| {
                    let (smin, smax) = s.bounds();
                    p.x > smin.x - keep
                        && p.x < smax.x + keep
                        && p.y > smin.y - keep
                        && p.y < smax.y + keep
                        && s.closest(p).1 < keep
                });
            }
        }
        Self { origin, nx, ny, people: vec![0; blocked.len()], blocked, epoch: 0 }
    }

    fn mark_people(&mut self, people: &[(Vec2, Vec2, f32)], robot: Vec2) {
        self.epoch = self.epoch.wrapping_add(1).max(1);
        let keep_extra = create2::FOOTPRINT_RADIUS_M + MARGIN_M;
        for (p, _, r) in people {
            if (*p - robot).length() > FIELD_RADIUS_M {
                continue;
            }
            let reach = r + keep_extra;
            let cells = (reach / CELL_M).ceil() as i64;
            let Some(c) = self.index(*p) else { continue };
            let (ci, cj) = ((c % self.nx) as i64, (c / self.nx) as i64);
            for dj in -cells..=cells {
                for di in -cells..=cells {
                    let (i, j) = (ci + di, cj + dj);
                    if i < 0 || j < 0 || i as usize >= self.nx || j as usize >= self.ny {
                        continue;
                    }
                    let idx = j as usize * self.nx + i as usize;
                    if (self.centre(idx) - *p).length() < reach {
                        self.people[idx] = self.epoch;
                    }
                }
            }
        }
    }

    fn is_blocked(&self, idx: usize) -> bool {
        self.blocked[idx] || self.people[idx] == self.epoch
    }

    fn index(&self, p: Vec2) -> Option<usize> {
        let i = ((p.x - self.origin.x) / CELL_M).floor();
        let j = ((p.y - self.origin.y) / CELL_M).floor();
        if i < 0.0 || j < 0.0 || i as usize >= self.nx || j as usize >= self.ny {
            return None;
        }
        Some(j as usize * self.nx + i as usize)
    }

    fn centre(&self, idx: usize) -> Vec2 {
        self.origin
            + Vec2::new(
                ((idx % self.nx) as f32 + 0.5) * CELL_M,
                ((idx / self.nx) as f32 + 0.5) * CELL_M,
            )
    }

    /// Path length from every free cell near `robot` to `goal` (Dijkstra, 8-connected).
    fn cost_to_go(&self, goal: Vec2, robot: Vec2, field: &mut Vec<f32>) {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        field.clear();
        field.resize(self.nx * self.ny, f32::INFINITY);
        let Some(mut start) = self.index(goal) else { return };
        if self.is_blocked(start) {
            // The route passes through furniture here: aim at the nearest free cell instead.
            let mut best = None;
            for idx in 0..self.blocked.len() {
                let d = (self.centre(idx) - goal).length();
                if !self.is_blocked(idx) && d < 1.5 && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, idx));
                }
            }
            match best {
                Some((_, idx)) => start = idx,
                None => return,
            }
        }
        let mut heap = BinaryHeap::new();
        field[start] = 0.0;
        heap.push(Reverse((0u32, start)));
        let reach = FIELD_RADIUS_M * FIELD_RADIUS_M;
        while let Some(Reverse((cost_mm, idx))) = heap.pop() {
            let cost = cost_mm as f32 / 1000.0;
            if cost > field[idx] + 1e-4 {
                continue;
            }
            let (i, j) = ((idx % self.nx) as i64, (idx / self.nx) as i64);
            for (di, dj, step) in [
                (1, 0, CELL_M),
                (-1, 0, CELL_M),
                (0, 1, CELL_M),
                (0, -1, CELL_M),
                (1, 1, CELL_M * std::f32::consts::SQRT_2),
                (1, -1, CELL_M * std::f32::consts::SQRT_2),
                (-1, 1, CELL_M * std::f32::consts::SQRT_2),
                (-1, -1, CELL_M * std::f32::consts::SQRT_2),
            ] {
                let (ni, nj) = (i + di, j + dj);
                if ni < 0 || nj < 0 || ni as usize >= self.nx || nj as usize >= self.ny {
                    continue;
                }
                let n = nj as usize * self.nx + ni as usize;
                if self.is_blocked(n) {
                    continue;
                }
                let c = cost + step;
                if c < field[n] && (self.centre(n) - robot).dot(self.centre(n) - robot) < reach {
                    field[n] = c;
                    heap.push(Reverse(((c * 1000.0) as u32, n)));
                }
            }
        }
    }

    /// Direction of steepest descent of the field at `p`.
    fn descent_angle(&self, field: &[f32], p: Vec2) -> Option<f32> {
        let idx = self.index(p)?;
        let here = field[idx];
        if !here.is_finite() {
            return None;
        }
        let (i, j) = ((idx % self.nx) as i64, (idx / self.nx) as i64);
        let mut best: Option<(f32, Vec2)> = None;
        for dj in -1i64..=1 {
            for di in -1i64..=1 {
                let (ni, nj) = (i + di, j + dj);
                if (di, dj) == (0, 0)
                    || ni < 0
                    || nj < 0
                    || ni as usize >= self.nx
                    || nj as usize >= self.ny
                {
                    continue;
                }
                let v = field[nj as usize * self.nx + ni as usize];
                if v < here && best.is_none_or(|(b, _)| v < b) {
                    best = Some((v, Vec2::new(di as f32, dj as f32)));
                }
            }
        }
        best.map(|(_, d)| d.angle())
    }
}

/// Free distance between the footprint at `p` and the nearest obstacle `dt` seconds from now.
fn clearance(p: Vec2, dt: f32, solids: &[(Shape, f32)], people: &[(Vec2, Vec2, f32)]) -> f32 {
    let mut best = f32::MAX;
    for (s, _) in solids {
        best = best.min(s.closest(p).1);
    }
    for (q, vel, r) in people {
        let future = *q + *vel * dt;
        best = best.min((future - p).length() - r);
    }
    best - create2::FOOTPRINT_RADIUS_M
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reaction_is_delayed_and_sticks_are_quantised() {
        let mut e = Expert::new(vec![Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0)], false, 0.0);
        let view = ExpertView { position: Vec2::default(), yaw: 0.0, solids: &[], people: &[] };
        let first = e.step(1.0 / 30.0, &view);
        assert_eq!(first.linear, 0.0, "nothing happens before the reaction delay");
        let mut cmd = first;
        for _ in 0..9 {
            cmd = e.step(1.0 / 30.0, &view);
        }
        assert!(cmd.linear > 0.5, "{cmd:?}");
        for x in [cmd.linear, cmd.angular] {
            assert!(((x / STICK_STEP).round() * STICK_STEP - x).abs() < 1e-6);
        }
        assert!(cmd.deadman_held());
    }

    #[test]
    fn drives_past_an_obstacle_on_the_route_without_touching_it() {
        use crate::base::{Base, BaseParams};
        use crate::rng::Rng;
        let mut e = Expert::new(vec![Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0)], false, 0.0);
        let solids = [
            (Shape::Circle { c: Vec2::new(2.0, 0.0), r: 0.3 }, 0.0),
            (Shape::Segment { a: Vec2::new(-1.0, 1.0), b: Vec2::new(11.0, 1.0) }, 0.0),
            (Shape::Segment { a: Vec2::new(-1.0, -1.0), b: Vec2::new(11.0, -1.0) }, 0.0),
        ];
        let mut base = Base::new(Vec2::default(), 0.0, BaseParams::default());
        let mut rng = Rng::new(1);
        for _ in 0..30 * 20 {
            let view =
                ExpertView { position: base.position, yaw: base.yaw, solids: &solids, people: &[] };
            let cmd = e.step(1.0 / 30.0, &view);
            let twist = crate::base::Twist::new(
                cmd.linear * normalised::V_SCALE_MPS,
                cmd.angular * normalised::OMEGA_SCALE_RADPS,
            );
            base.step(1.0 / 30.0, twist, &solids, &[], &mut rng);
        }
        assert_eq!(base.collisions, 0);
        assert!(base.position.x > 6.0, "{:?}", base.position);
    }
}

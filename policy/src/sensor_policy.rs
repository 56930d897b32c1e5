//! The sensor policy π_s: the paper's finite-state machine on the depth map and the two sonars.
//!
//! A pure function of (depth map, left sonar, right sonar) → (action, state, reason). The depth map
//! is split into three vertical parts; values further than 2σ from the mean are rejected; when too
//! few pixels survive (a plain wall, something only one eye sees) the depth map is not trusted and
//! the sonars decide. Only the sonars may back the robot up: the ZED sees nothing under 0.5 m.
//!
//! Two presets: `paper` (the text of §III: mean depth of the middle part under 0.8 m means avoid,
//! statistics over the whole map) and `code` (the authors' `depth_control.py`, see
//! github.com/JunhongXu/tx1-neural-navigation: per-part statistics, fraction of pixels within 1.5 m, turn
//! rate proportional to that fraction, 0.3/0.2 fractions, 70 % valid, 30 cm sonar), and
//! `code-valid`: the code's rule on the pixels a stereo matcher can match at all, its sides
//! compared by mean depth (see [`Windows::MatchableMeans`]).
//! Actions are normalised (v/0.5 m/s, ω/4.25 rad/s) and clipped to [-1, 1].

use ms3l_schemas::limits::normalised::{OMEGA_SCALE_RADPS, V_SCALE_MPS};
use ms3l_schemas::limits::zed;

/// How the depth statistics are taken and the avoidance decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rules {
    /// The paper: mean and σ of the whole map; avoid when the middle part's mean is near; turn
    /// towards the side whose mean depth is larger.
    Paper,
    /// The authors' code: mean and σ per part; avoid when the fraction of near pixels is large in
    /// the middle or on a side; turn rate = 4.5 rad/s × that fraction.
    Code,
}

/// Which pixels the three windows cover, and how the two sides are compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Windows {
    /// The authors' code: the whole map in thirds (`x·3/width`), the sides compared by the sums
    /// of their kept depths, so a side with fewer measured pixels counts as more cluttered.
    WholeMapSums,
    /// Only the region a semi-global stereo matcher can match (the shipped matcher's
    /// parameters for the map's width: its unmatched left band and half-block edges left out),
    /// split into a left and a right third of equal width and the middle between; the sides
    /// compared by the mean of their kept depths (a side with none kept has no room), ties by
    /// the near fractions. Symmetric by construction: a mirrored map (and swapped sonars) gives
    /// the mirrored command exactly; a scene that is its own mirror gives ω = 0.
    MatchableMeans,
}

/// The thresholds and speeds of π_s; `paper()` and `code()` are the two presets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorPolicyParams {
    /// Which statistics and avoidance rule apply.
    pub rules: Rules,
    /// Which pixels the windows cover and how the sides are compared.
    pub windows: Windows,
    /// Depth under which a pixel (code) or the middle mean (paper) counts as an obstacle (m).
    pub near_m: f32,
    /// Code: fraction of near pixels in the middle part that triggers avoidance.
    pub centre_fraction: f32,
    /// Code: fraction of near pixels in a side part that triggers avoidance.
    pub side_fraction: f32,
    /// Below this fraction of valid, non-rejected pixels the depth map is distrusted.
    pub min_valid_fraction: f32,
    /// A sonar reading at or under this (m) is an obstacle.
    pub sonar_near_m: f32,
    /// Cruise speed (m/s).
    pub cruise_mps: f32,
    /// Speed while turning away from a sonar obstacle (m/s).
    pub sonar_turn_mps: f32,
    /// Backing-up speed (m/s, negative).
    pub backup_mps: f32,
    /// Full turn rate of the rules (rad/s): 4.5 in the authors' code.
    pub turn_radps: f32,
}

impl SensorPolicyParams {
    /// The `paper` preset (§III): whole-map statistics, avoid when the middle mean is under 0.8 m.
    pub const fn paper() -> Self {
        Self {
            rules: Rules::Paper,
            windows: Windows::WholeMapSums,
            near_m: 0.8,
            centre_fraction: 0.3,
            side_fraction: 0.2,
            min_valid_fraction: 0.7,
            sonar_near_m: 0.3,
            cruise_mps: 0.5,
            sonar_turn_mps: 0.3,
            backup_mps: -0.3,
            turn_radps: 4.5,
        }
    }

    /// The `code` preset (the authors' `depth_control.py`): per-part statistics, near = 1.5 m.
    pub const fn code() -> Self {
        Self { rules: Rules::Code, near_m: 1.5, ..Self::paper() }
    }

    /// The `code-valid` preset: `code` on the pixels the stereo matcher can match, its sides
    /// compared by mean depth ([`Windows::MatchableMeans`]).
    pub const fn code_valid() -> Self {
        Self { windows: Windows::MatchableMeans, ..Self::code() }
    }

    /// The preset names [`Self::preset`] knows.
    pub const PRESETS: [&'static str; 3] = ["paper", "code", "code-valid"];

    /// The preset called `"paper"`, `"code"` or `"code-valid"`; `None` for any other name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "code" => Some(Self::code()),
            "code-valid" => Some(Self::code_valid()),
            _ => None,
        }
    }
}

// The FSM's states and reasons are wire enums (they travel in `PolicyDecision`), defined with the
// messages so every process can name them without libtorch.
pub use ms3l_schemas::{SensorReason, SensorState};

/// The decision: normalised action, state and reason, plus the statistics it was based on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorDecision {
    /// Linear speed, normalised (v/0.5 m/s) to [-1, 1].
    pub v: f32,
    /// Turn rate, normalised (ω/4.25 rad/s) to [-1, 1]; positive is left (CCW).
    pub omega: f32,
    /// The FSM state the decision leaves the machine in.
    pub state: SensorState,
    /// What triggered that state.
    pub reason: SensorReason,
    /// Fraction of all pixels that are valid and not rejected.
    pub valid_fraction: f32,
    /// Per part (left, middle, right): mean of the kept depths (m; NaN when none kept).
    pub mean_m: [f32; 3],
    /// Per part: fraction of kept pixels nearer than `near_m`.
    pub near_fraction: [f32; 3],
}

fn normalise(v_mps: f32, omega_radps: f32) -> (f32, f32) {
    ((v_mps / V_SCALE_MPS).clamp(-1.0, 1.0), (omega_radps / OMEGA_SCALE_RADPS).clamp(-1.0, 1.0))
}

#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    n: u64,
    sum: f64,
    sum_sq: f64,
}

impl Moments {
    fn add(&mut self, d: f32) {
        self.n += 1;
        self.sum += d as f64;
        self.sum_sq += (d as f64) * (d as f64);
    }
    /// Both together; `a.plus(b)` equals `b.plus(a)` bit for bit (float addition commutes).
    fn plus(self, other: Self) -> Self {
        Self { n: self.n + other.n, sum: self.sum + other.sum, sum_sq: self.sum_sq + other.sum_sq }
    }
    fn mean_sigma(&self) -> (f32, f32) {
        if self.n == 0 {
            return (f32::NAN, 0.0);
        }
        let mean = self.sum / self.n as f64;
        let var = (self.sum_sq / self.n as f64 - mean * mean).max(0.0);
        (mean as f32, var.sqrt() as f32)
    }
}

/// Where the camera sits on the robot: enough to tell the floor from an obstacle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMount {
    /// Optical centre above the floor (m).
    pub height_m: f32,
    /// Downward pitch of the optical axis (rad).
    pub tilt_rad: f32,
}

impl CameraMount {
    /// The shipped robot: the ZED level, 0.35 m above the floor on the Create 2 (as the scenes).
    pub const CREATE2_ZED: Self = Self { height_m: 0.35, tilt_rad: 0.0 };
}

/// Points this close to the floor plane (m) are floor, not obstacles: the Create 2 drives over
/// thresholds and cables this low, and a mount calibrated to a centimetre keeps the floor out.
pub const FLOOR_TOLERANCE_M: f32 = 0.03;

/// Per row of a depth map, the optical-axis depth from which a pixel lies on the floor.
///
/// Why: a level camera 0.35 m up sees the floor nearer than 1.5 m on the bottom quarter of its
/// rows, so a "near pixel" count that includes the floor calls every open corridor blocked. The
/// floor is measured (it counts as valid depth) but is not an obstacle. A point at depth Z on row
/// v lies Z·((v − cy)/fy·cos t + sin t) below the optical centre.
#[derive(Debug, Clone, PartialEq)]
pub struct FloorMask {
    from_m: Vec<f32>,
    /// The map width it was built for (the ZED geometry scales with it).
    width: usize,
}

impl FloorMask {
    /// The mask of a pinhole camera with vertical focal length `fy` and principal row `cy` (px),
    /// for a `width`×`height` map.
    pub fn new(mount: CameraMount, fy: f32, cy: f32, width: usize, height: usize) -> Self {
        let (sin_t, cos_t) = mount.tilt_rad.sin_cos();
        let drop_needed = mount.height_m - FLOOR_TOLERANCE_M;
        let from_m = (0..height)
            .map(|v| {
                let per_metre = (v as f32 + 0.5 - cy) / fy * cos_t + sin_t;
                if per_metre > 1e-6 { drop_needed / per_metre } else { f32::INFINITY }
            })
            .collect();
        Self { from_m, width }
    }

    /// The mask of the ZED's field of view at `width`×`height` (fx = fy scaled with the width,
    /// principal point at the centre: the geometry the camera driver and the simulator deliver).
    pub fn zed(mount: CameraMount, width: usize, height: usize) -> Self {
        let f = ms3l_schemas::limits::zed::fx_for_width(width as u32);
        Self::new(mount, f, height as f32 / 2.0, width, height)
    }

    /// Rows the mask covers.
    pub fn rows(&self) -> usize {
        self.from_m.len()
    }

    /// The map width it was built for.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Whether depth `d` on row `v` is floor.
    pub fn is_floor(&self, v: usize, d: f32) -> bool {
        self.from_m.get(v).is_some_and(|&from| d >= from)
    }
}

/// A side of the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

/// The side with more room (larger mean depth), then the one with fewer near pixels; `None`
/// when both tie, so a symmetric scene has no side.
fn roomier_side(room: [f32; 2], near: [f32; 2]) -> Option<Side> {
    use std::cmp::Ordering::*;
    match room[0].total_cmp(&room[1]).then(near[1].total_cmp(&near[0])) {
        Greater => Some(Side::Left),
        Less => Some(Side::Right),
        Equal => None,
    }
}

/// Columns `start..start + len` of a row, visited in rising or falling order.
#[derive(Debug, Clone, Copy, Default)]
struct Run {
    start: usize,
    len: usize,
    falling: bool,
}

/// Which rows and columns each of the three windows covers, as up to three runs per window.
/// Each run is summed on its own and a window is `(run 0 + run 1) + run 2`: with the right
/// window's run the left one's mirror and the middle's two halves mirrors of each other, a
/// mirrored map sums the same numbers in the same order, so its statistics are bit-identical.
struct WindowLayout {
    rows: std::ops::Range<usize>,
    runs: [[Run; 3]; 3],
}

impl WindowLayout {
    fn new(windows: Windows, width: usize, height: usize) -> Self {
        let rising = |start: usize, end: usize| Run { start, len: end - start, falling: false };
        let falling = |start: usize, end: usize| Run { start, len: end - start, falling: true };
        let none = Run::default();
        match windows {
            Windows::WholeMapSums => {
                let part = |x: usize| (x * 3 / width.max(1)).min(2);
                let bounds = |p: usize| {
                    let start = (0..width).find(|&x| part(x) == p).unwrap_or(width);
                    let end = (start..width).find(|&x| part(x) != p).unwrap_or(width);
                    rising(start, end)
                };
                Self { rows: 0..height, runs: [0, 1, 2].map(|p| [bounds(p), none, none]) }
            }
            Windows::MatchableMeans => {
                let r = zed::sgbm_valid_region(
                    width as u32,
                    height as u32,
                    zed::sgbm_num_disparities(width as u32),
                    zed::SGBM_BLOCK_SIZE,
                );
                let side = (r.x1 - r.x0) / 3;
                let (m0, m1) = (r.x0 + side, r.x1 - side);
                let half = (m1 - m0) / 2;
                Self {
                    rows: r.y0..r.y1,
                    runs: [
                        [rising(r.x0, m0), none, none],
                        [
                            rising(m0, m0 + half),
                            falling(m1 - half, m1),
                            rising(m0 + half, m1 - half),
                        ],
                        [falling(m1, r.x1), none, none],
                    ],
                }
            }
        }
    }

    /// Pixels the windows cover.
    fn area(&self) -> usize {
        let cols: usize = self.runs.iter().flatten().map(|r| r.len).sum();
        cols * self.rows.len()
    }

    /// Calls `f(window, run, depth)` for each covered pixel of `row`, in each run's order.
    fn visit(&self, row: &[f32], mut f: impl FnMut(usize, usize, f32)) {
        for (p, runs) in self.runs.iter().enumerate() {
            for (r, run) in runs.iter().enumerate() {
                let cols = &row[run.start..run.start + run.len];
                if run.falling {
                    cols.iter().rev().for_each(|&d| f(p, r, d));
                } else {
                    cols.iter().for_each(|&d| f(p, r, d));
                }
            }
        }
    }

    fn combine(runs: [Moments; 3]) -> Moments {
        runs[0].plus(runs[1]).plus(runs[2])
    }
}

/// Decides on one observation. `depth` is row-major `width`×`height` metres (NaN/±∞ invalid);
/// a sonar reading of `None` is "no echo" (nothing within range).
pub fn decide(
    params: &SensorPolicyParams,
    depth: &[f32],
    width: usize,
    height: usize,
    sonar_left_m: Option<f32>,
    sonar_right_m: Option<f32>,
) -> SensorDecision {
    decide_masked(params, None, depth, width, height, sonar_left_m, sonar_right_m)
}

/// [`decide`], with the pixels `floor` marks counted as valid depth but never as obstacles (out
/// of the statistics and the near counts). `floor` must have `height` rows.
pub fn decide_masked(
    params: &SensorPolicyParams,
    floor: Option<&FloorMask>,
    depth: &[f32],
    width: usize,
    height: usize,
    sonar_left_m: Option<f32>,
    sonar_right_m: Option<f32>,
) -> SensorDecision {
    let layout = WindowLayout::new(params.windows, width, height);
    let on_floor = |v: usize, d: f32| floor.is_some_and(|f| f.is_floor(v, d));
    let rows = || depth.chunks_exact(width.max(1)).take(height).enumerate();
    // Pass 1: moments of the valid depths, per run of each window, and over all in visiting order.
    let mut runs = [[Moments::default(); 3]; 3];
    let mut visited = Moments::default();
    let mut floor_n = [0u64; 3];
    for (v, row) in rows().filter(|(v, _)| layout.rows.contains(v)) {
        layout.visit(row, |p, r, d| {
            if d.is_finite() {
                if on_floor(v, d) {
                    floor_n[p] += 1;
                } else {
                    runs[p][r].add(d);
                    visited.add(d);
                }
            }
        });
    }
    let parts = runs.map(WindowLayout::combine);
    let whole = match params.windows {
        // Row-major over the whole map, as the authors' code sums it.
        Windows::WholeMapSums => visited,
        // Sides first, so a mirrored map sums the same numbers in the same order.
        Windows::MatchableMeans => parts[0].plus(parts[2]).plus(parts[1]),
    };
    let windows: [(f32, f32); 3] = match params.rules {
        Rules::Paper => [whole.mean_sigma(); 3],
        Rules::Code => [parts[0].mean_sigma(), parts[1].mean_sigma(), parts[2].mean_sigma()],
    };
    // Pass 2: keep values within 2σ of the mean; count near ones.
    let mut kept_runs = [[Moments::default(); 3]; 3];
    let mut near = [0u64; 3];
    for (v, row) in rows().filter(|(v, _)| layout.rows.contains(v)) {
        layout.visit(row, |p, r, d| {
            let (mean, sigma) = windows[p];
            if d.is_finite() && !on_floor(v, d) && (d - mean).abs() <= 2.0 * sigma {
                kept_runs[p][r].add(d);
                if d <= params.near_m {
                    near[p] += 1;
                }
            }
        });
    }
    let kept = kept_runs.map(WindowLayout::combine);
    let total = layout.area().max(1) as f32;
    let kept_n: u64 = kept.iter().map(|m| m.n).sum::<u64>() + floor_n.iter().sum::<u64>();
    let valid_fraction = kept_n as f32 / total;
    let mean_m = [kept[0].mean_sigma().0, kept[1].mean_sigma().0, kept[2].mean_sigma().0];
    // Floor pixels are measured open space: in the denominator, never near.
    let near_fraction = [0, 1, 2].map(|p| {
        let measured = kept[p].n + floor_n[p];
        if measured == 0 { 0.0 } else { near[p] as f32 / measured as f32 }
    });
    let finish = |(v, omega): (f32, f32), state, reason| SensorDecision {
        v,
        omega,
        state,
        reason,
        valid_fraction,
        mean_m,
        near_fraction,
    };
    let trusted = valid_fraction >= params.min_valid_fraction;
    let sonar = || {
        let near = |r: Option<f32>| r.is_some_and(|d| d <= params.sonar_near_m);
        let (l, r) = (near(sonar_left_m), near(sonar_right_m));
        // The code turns at 4.5 − sigmoid(d/10) with d in centimetres: a little less the farther.
        let rate = |d: f32| params.turn_radps - 1.0 / (1.0 + (-(d * 100.0) / 10.0).exp());
        match (l, r) {
            (true, true) => finish(
                normalise(params.backup_mps, 0.0),
                SensorState::SonarBackUp,
                SensorReason::DepthUntrusted,
            ),
            (true, false) => finish(
                normalise(params.sonar_turn_mps, -rate(sonar_left_m.unwrap_or(0.0))),
                SensorState::SonarTurnRight,
                SensorReason::DepthUntrusted,
            ),
            (false, true) => finish(
                normalise(params.sonar_turn_mps, rate(sonar_right_m.unwrap_or(0.0))),
                SensorState::SonarTurnLeft,
                SensorReason::DepthUntrusted,
            ),
            (false, false) => finish(
                normalise(params.cruise_mps, 0.0),
                SensorState::SonarForward,
                SensorReason::DepthUntrusted,
            ),
        }
    };
    match params.rules {
        Rules::Paper => {
            if !trusted {
                return sonar();
            }
            let middle = mean_m[1];
            if middle.is_finite() && middle < params.near_m {
                // Turn towards the side with more room (a side without data counts as open).
                let room = |m: f32| if m.is_finite() { m } else { f32::INFINITY };
                let (state, omega) = match params.windows {
                    Windows::WholeMapSums if room(mean_m[0]) >= room(mean_m[2]) => {
                        (SensorState::DepthTurnLeft, params.turn_radps)
                    }
                    Windows::WholeMapSums => (SensorState::DepthTurnRight, -params.turn_radps),
                    Windows::MatchableMeans => match roomier_side(
                        [room(mean_m[0]), room(mean_m[2])],
                        [near_fraction[0], near_fraction[2]],
                    ) {
                        Some(Side::Left) => (SensorState::DepthTurnLeft, params.turn_radps),
                        Some(Side::Right) => (SensorState::DepthTurnRight, -params.turn_radps),
                        None => (SensorState::DepthForward, 0.0),
                    },
                };
                return finish(
                    normalise(params.cruise_mps, omega),
                    state,
                    SensorReason::MiddleNear,
                );
            }
            finish(
                normalise(params.cruise_mps, 0.0),
                SensorState::DepthForward,
                SensorReason::Clear,
            )
        }
        Rules::Code => {
            // The code looks at the near fractions first and only then at the valid ratio.
            let middle = near_fraction[1] >= params.centre_fraction;
            let side =
                near_fraction[0] > params.side_fraction || near_fraction[2] > params.side_fraction;
            if middle || side {
                let reason = if middle { SensorReason::MiddleNear } else { SensorReason::SideNear };
                let towards = match params.windows {
                    // Less total depth on the left means the left is more cluttered: turn right.
                    Windows::WholeMapSums if kept[0].sum < kept[2].sum => Some(Side::Right),
                    Windows::WholeMapSums => Some(Side::Left),
                    // A side without kept depth has no room known.
                    Windows::MatchableMeans => {
                        let room = |m: f32| if m.is_finite() { m } else { 0.0 };
                        roomier_side(
                            [room(mean_m[0]), room(mean_m[2])],
                            [near_fraction[0], near_fraction[2]],
                        )
                    }
                };
                let (state, omega) = match towards {
                    Some(Side::Right) => {
                        (SensorState::DepthTurnRight, -params.turn_radps * near_fraction[0])
                    }
                    Some(Side::Left) => {
                        (SensorState::DepthTurnLeft, params.turn_radps * near_fraction[2])
                    }
                    None => (SensorState::DepthForward, 0.0),
                };
                return finish(normalise(params.cruise_mps, omega), state, reason);
            }
            if !trusted {
                return sonar();
            }
            finish(
                normalise(params.cruise_mps, 0.0),
                SensorState::DepthForward,
                SensorReason::Clear,
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 60;
    const H: usize = 30;

    /// A depth map from a per-column function.
    fn map(f: impl Fn(usize, usize) -> f32) -> Vec<f32> {
        (0..H).flat_map(|y| (0..W).map(move |x| (x, y))).map(|(x, y)| f(x, y)).collect()
    }

    fn run(p: &SensorPolicyParams, d: &[f32], l: Option<f32>, r: Option<f32>) -> SensorDecision {
        decide(p, d, W, H, l, r)
    }

    #[test]
    fn open_space_cruises_at_full_speed() {
        for p in [SensorPolicyParams::paper(), SensorPolicyParams::code()] {
            let d = run(&p, &map(|x, _| 3.0 + x as f32 * 0.01), None, None);
            assert_eq!(
                (d.v, d.omega, d.state, d.reason),
                (1.0, 0.0, SensorState::DepthForward, SensorReason::Clear)
            );
            assert!(d.valid_fraction > 0.9);
        }
    }

    #[test]
    fn paper_avoids_a_near_middle_towards_the_open_side() {
        let p = SensorPolicyParams::paper();
        // Middle at 0.6 m, left open (4 m), right at 2 m: turn left, at the full (clipped) rate.
        let scene = map(|x, _| match x * 3 / W {
            0 => 4.0,
            1 => 0.6,
            _ => 2.0,
        });
        let d = run(&p, &scene, None, None);
        assert_eq!(d.state, SensorState::DepthTurnLeft);
        assert_eq!(d.reason, SensorReason::MiddleNear);
        assert_eq!(d.omega, 1.0, "4.5 rad/s clips to the normalised limit");
        // Mirror: open on the right.
        let mirrored = map(|x, _| match x * 3 / W {
            0 => 2.0,
            1 => 0.6,
            _ => 4.0,
        });
        let d = run(&p, &mirrored, None, None);
        assert_eq!((d.state, d.omega), (SensorState::DepthTurnRight, -1.0));
    }

    #[test]
    fn state_and_reason_codes_round_trip() {
        for s in SensorState::ALL {
            assert_eq!(SensorState::from_raw(s.raw(), "state").unwrap(), *s);
        }
        for r in SensorReason::ALL {
            assert_eq!(SensorReason::from_raw(r.raw(), "reason").unwrap(), *r);
        }
        assert!(SensorState::from_raw(7, "state").is_err());
    }

    #[test]
    fn code_turns_by_the_near_fraction_of_a_side() {
        let p = SensorPolicyParams::code();
        // 30 % of the left part within 1.5 m (rows 0..9), the rest far.
        let scene = map(|x, y| if x < W / 3 && y < 9 { 1.0 } else { 3.0 });
        let d = run(&p, &scene, None, None);
        assert_eq!((d.state, d.reason), (SensorState::DepthTurnRight, SensorReason::SideNear));
        assert!((d.near_fraction[0] - 0.3).abs() < 1e-6);
        assert!((d.omega - (-4.5 * 0.3 / 4.25)).abs() < 1e-5, "{}", d.omega);
        assert_eq!(d.v, 1.0);
    }

    #[test]
    fn code_reproduces_the_blind_spot_of_a_centred_obstacle() {
        // The authors' rule scales the turn by the *side* fractions: an obstacle only in the
        // middle, with clear sides, gives ω = 0 — the suboptimality MS3L's recording policy guards
        // against. Reproduced on purpose.
        let p = SensorPolicyParams::code();
        let scene = map(|x, _| if x * 3 / W == 1 { 1.0 } else { 3.0 });
        let d = run(&p, &scene, None, None);
        assert_eq!(d.reason, SensorReason::MiddleNear);
        assert_eq!(d.omega, 0.0);
    }

    #[test]
    fn outliers_beyond_two_sigma_are_rejected() {
        // A wall at 3 m with a few speckle pixels at 0.55 m in the middle: the speckle is rejected
        // and nothing is avoided.
        let scene = map(|x, y| {
            if x * 3 / W == 1 && (x + y) % 40 == 0 { 0.55 } else { 3.0 + (y % 3) as f32 * 0.01 }
        });
        for p in [SensorPolicyParams::paper(), SensorPolicyParams::code()] {
            let d = run(&p, &scene, None, None);
            assert_eq!(d.state, SensorState::DepthForward, "{:?}", p.rules);
            assert_eq!(d.near_fraction[1], 0.0);
        }
    }

    #[test]
    fn an_untrusted_depth_map_hands_over_to_the_sonars() {
        // 60 % NaN: a plain wall.
        let holes = map(|x, y| if (x + 3 * y) % 5 < 3 { f32::NAN } else { 3.0 });
        for p in [SensorPolicyParams::paper(), SensorPolicyParams::code()] {
            let clear = run(&p, &holes, Some(2.0), None);
            assert_eq!(
                (clear.state, clear.reason),
                (SensorState::SonarForward, SensorReason::DepthUntrusted)
            );
            assert_eq!((clear.v, clear.omega), (1.0, 0.0));
            let both = run(&p, &holes, Some(0.2), Some(0.25));
            assert_eq!(both.state, SensorState::SonarBackUp);
            assert_eq!((both.v, both.omega), (-0.6, 0.0), "the only backing up");
            let left = run(&p, &holes, Some(0.25), Some(3.0));
            assert_eq!(left.state, SensorState::SonarTurnRight);
            assert!((left.v - 0.6).abs() < 1e-6);
            let expected = -(4.5 - 1.0 / (1.0 + (-2.5f32).exp())) / 4.25;
            assert!((left.omega - expected.max(-1.0)).abs() < 1e-5, "{}", left.omega);
            let right = run(&p, &holes, None, Some(0.1));
            assert_eq!(right.state, SensorState::SonarTurnLeft);
            assert!(right.omega > 0.0);
            // Exactly at the threshold counts as near.
            assert_eq!(run(&p, &holes, Some(0.3), Some(0.3)).state, SensorState::SonarBackUp);
        }
    }

    #[test]
    fn infinities_are_invalid_and_an_empty_map_is_untrusted() {
        let p = SensorPolicyParams::paper();
        let inf = map(|x, _| if x % 2 == 0 { f32::INFINITY } else { f32::NEG_INFINITY });
        let d = run(&p, &inf, None, None);
        assert_eq!(d.valid_fraction, 0.0);
        assert_eq!(d.state, SensorState::SonarForward);
        let d = decide(&p, &[], 0, 0, Some(0.1), Some(0.1));
        assert_eq!(d.state, SensorState::SonarBackUp);
    }

    /// An index below `n` from the simulator's seeded stream: the random maps are the same on
    /// every run.
    fn below(rng: &mut ms3l_sim::rng::Rng, n: usize) -> usize {
        (rng.next_u64() % n as u64) as usize
    }

    fn mirrored_state(s: SensorState) -> SensorState {
        match s {
            SensorState::DepthTurnLeft => SensorState::DepthTurnRight,
            SensorState::DepthTurnRight => SensorState::DepthTurnLeft,
            SensorState::SonarTurnLeft => SensorState::SonarTurnRight,
            SensorState::SonarTurnRight => SensorState::SonarTurnLeft,
            other => other,
        }
    }

    #[test]
    fn code_valid_gives_the_mirrored_command_on_a_mirrored_map() {
        let p = SensorPolicyParams::code_valid();
        let mut rng = ms3l_sim::rng::Rng::new(7);
        let mut seen = std::collections::BTreeMap::<String, usize>::new();
        for case in 0..1000 {
            let (w, h) = [(84, 47), (128, 72), (97, 40), (336, 188)][case % 4];
            let r = zed::sgbm_valid_region(
                w as u32,
                h as u32,
                zed::sgbm_num_disparities(w as u32),
                zed::SGBM_BLOCK_SIZE,
            );
            // A far background, a few boxes at random depths, holes where matching failed.
            let mut depth: Vec<f32> = (0..w * h).map(|_| rng.range(1.0, 6.0)).collect();
            for _ in 0..below(&mut rng, 5) {
                let (bx, by) = (below(&mut rng, w), below(&mut rng, h));
                let (bw, bh) = (1 + below(&mut rng, w / 2), 1 + below(&mut rng, h));
                let z = rng.range(0.5, 3.0);
                for y in by..(by + bh).min(h) {
                    for x in bx..(bx + bw).min(w) {
                        depth[y * w + x] = z + rng.range(0.0, 0.05);
                    }
                }
            }
            let holes = rng.range(0.0, 0.6);
            for d in depth.iter_mut() {
                if rng.uniform() < holes {
                    *d = f32::NAN;
                }
            }
            // The mirror inside the matchable region; outside it, anything at all.
            let mut mirror: Vec<f32> = (0..w * h).map(|_| rng.range(0.0, 9.0)).collect();
            for y in r.y0..r.y1 {
                for x in r.x0..r.x1 {
                    mirror[y * w + x] = depth[y * w + (r.x0 + r.x1 - 1 - x)];
                }
            }
            let sonar = |rng: &mut ms3l_sim::rng::Rng| match below(rng, 3) {
                0 => None,
                _ => Some(rng.range(0.1, 1.0)),
            };
            let (l, rr) = (sonar(&mut rng), sonar(&mut rng));
            let floor = (case % 3 == 0).then(|| FloorMask::zed(CameraMount::CREATE2_ZED, w, h));
            let a = decide_masked(&p, floor.as_ref(), &depth, w, h, l, rr);
            let b = decide_masked(&p, floor.as_ref(), &mirror, w, h, rr, l);
            let bits = |m: [f32; 3]| m.map(f32::to_bits);
            let flip = |m: [f32; 3]| [m[2], m[1], m[0]];
            assert_eq!(
                (b.v.to_bits(), b.omega, b.state, b.reason, b.valid_fraction.to_bits()),
                (
                    a.v.to_bits(),
                    -a.omega,
                    mirrored_state(a.state),
                    a.reason,
                    a.valid_fraction.to_bits()
                ),
                "case {case} ({w}×{h}): {a:?} against {b:?}"
            );
            assert_eq!(bits(b.mean_m), bits(flip(a.mean_m)), "case {case}");
            assert_eq!(bits(b.near_fraction), bits(flip(a.near_fraction)), "case {case}");
            *seen.entry(format!("{:?}", a.state)).or_default() += 1;
        }
        // Every branch was tried: both depth turns, straight on, and the sonar states.
        for state in ["DepthTurnLeft", "DepthTurnRight", "DepthForward", "SonarForward"] {
            assert!(seen.get(state).is_some_and(|&n| n >= 20), "{state}: {seen:?}");
        }
        let sonar_turns =
            seen.get("SonarTurnLeft").unwrap_or(&0) + seen.get("SonarTurnRight").unwrap_or(&0);
        assert!(sonar_turns >= 20, "{seen:?}");
    }

    #[test]
    fn the_matchers_blind_band_biases_code_to_the_right_and_not_code_valid() {
        // A corridor the same on both sides (walls 1 m off, open ahead), seen through a matcher
        // that matches nothing in its left band: the authors' sums call the left emptier of depth
        // and turn right; the matchable region is symmetric and has no side to prefer.
        let (w, h) = (336, 188);
        let r = zed::sgbm_valid_region(w as u32, h as u32, zed::sgbm_num_disparities(w as u32), 5);
        let centre = (r.x0 + r.x1) as f32 / 2.0;
        let depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let inside = (r.x0..r.x1).contains(&x) && (r.y0..r.y1).contains(&y);
                let off = ((x as f32 + 0.5 - centre).abs() / (r.x1 - r.x0) as f32 * 2.0).min(1.0);
                if !inside {
                    f32::NAN
                } else if off > 0.6 {
                    1.0
                } else {
                    4.0
                }
            })
            .collect();
        let code = decide(&SensorPolicyParams::code(), &depth, w, h, None, None);
        assert_eq!(code.state, SensorState::DepthTurnRight, "{code:?}");
        assert!(code.omega < 0.0);
        let valid = decide(&SensorPolicyParams::code_valid(), &depth, w, h, None, None);
        assert_eq!((valid.state, valid.omega), (SensorState::DepthForward, 0.0), "{valid:?}");
        assert_eq!(valid.reason, SensorReason::SideNear);
        assert_eq!(valid.near_fraction[0], valid.near_fraction[2]);
        // Shifted towards the left wall by a few columns, it turns away from it: right.
        let nearer_left: Vec<f32> =
            (0..w * h).map(|i| if i % w == r.x0 + 70 { 1.0 } else { depth[i] }).collect();
        let d = decide(&SensorPolicyParams::code_valid(), &nearer_left, w, h, None, None);
        assert_eq!(d.state, SensorState::DepthTurnRight, "{d:?}");
    }

    #[test]
    fn presets_by_name() {
        assert_eq!(SensorPolicyParams::preset("paper").unwrap().near_m, 0.8);
        let code = SensorPolicyParams::preset("code").unwrap();
        assert_eq!((code.near_m, code.centre_fraction, code.side_fraction), (1.5, 0.3, 0.2));
        assert_eq!((code.min_valid_fraction, code.sonar_near_m), (0.7, 0.3));
        assert!(SensorPolicyParams::preset("quick").is_none());
        for name in SensorPolicyParams::PRESETS {
            assert!(SensorPolicyParams::preset(name).is_some(), "{name}");
        }
        assert_eq!(
            SensorPolicyParams::preset("code-valid").unwrap().windows,
            Windows::MatchableMeans
        );
    }

    /// Optical-axis depth a level camera `h` up sees on row `v` of a ZED map `w`×`h_px`: the
    /// floor below the horizon, a wall at `wall_m` above it.
    fn corridor_floor(w: usize, h_px: usize, cam_h: f32, wall_m: f32) -> Vec<f32> {
        let f = ms3l_schemas::limits::zed::fx_for_width(w as u32);
        let cy = h_px as f32 / 2.0;
        (0..h_px)
            .flat_map(|v| {
                let slope = (v as f32 + 0.5 - cy) / f;
                let z = if slope > 0.0 { (cam_h / slope).min(wall_m) } else { wall_m };
                std::iter::repeat_n(z, w)
            })
            .collect()
    }

    #[test]
    fn the_floor_is_open_space_once_the_camera_mount_is_known() {
        let (w, h) = (84, 47);
        let mount = CameraMount::CREATE2_ZED;
        let mask = FloorMask::zed(mount, w, h);
        // An open floor up to a far wall: the raw rule calls the floor near and turns.
        let d = corridor_floor(w, h, mount.height_m, 6.0);
        let p = SensorPolicyParams::code();
        let raw = decide(&p, &d, w, h, None, None);
        assert!(raw.near_fraction.iter().all(|&f| f > 0.2) && raw.omega != 0.0, "{raw:?}");
        let masked = decide_masked(&p, Some(&mask), &d, w, h, None, None);
        assert_eq!((masked.state, masked.omega), (SensorState::DepthForward, 0.0), "{masked:?}");
        // The floor still counts as measured depth.
        assert!(masked.valid_fraction > 0.95, "{masked:?}");
        // A wall 1 m ahead is near however the floor is treated.
        let wall = corridor_floor(w, h, mount.height_m, 1.0);
        let near = decide_masked(&p, Some(&mask), &wall, w, h, None, None);
        assert_eq!(near.reason, SensorReason::MiddleNear, "{near:?}");
        assert!(near.omega != 0.0);
    }

    #[test]
    fn the_floor_mask_follows_the_mount() {
        let (w, h) = (84, 47);
        let level = FloorMask::zed(CameraMount { height_m: 0.35, tilt_rad: 0.0 }, w, h);
        let f = ms3l_schemas::limits::zed::fx_for_width(w as u32);
        // Bottom row: the floor 0.32 m (height less the tolerance) below the optical centre.
        let slope = (h as f32 - 0.5 - h as f32 / 2.0) / f;
        let from = (0.35 - FLOOR_TOLERANCE_M) / slope;
        assert!(level.is_floor(h - 1, from + 0.01) && !level.is_floor(h - 1, from - 0.01));
        // Rows at and above the horizon never see the floor of a level camera.
        assert!(!level.is_floor(h / 2 - 1, 100.0));
        // Tilted down 10°, the floor rises into the upper half of the image.
        let tilted = FloorMask::zed(CameraMount { height_m: 0.35, tilt_rad: 0.1745 }, w, h);
        assert!(tilted.is_floor(h / 2 - 2, 5.0));
        // A box 20 cm tall 1 m ahead stands above the tolerance: not floor.
        let v_box_top = (h as f32 / 2.0 + (0.35 - 0.2) / 1.0 * f) as usize;
        assert!(!level.is_floor(v_box_top, 1.0));
    }
}

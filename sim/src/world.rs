//! One simulated episode: scene, robot, people, sensors and the expert, advanced frame by frame.
//! Everything random comes from the seed, so the same seed and commands give the same frames.

use ms3l_schemas::limits::{create2, normalised, sonar as sonar_limits};
use ms3l_schemas::{BaseState, Header, OiMode, SimTruth, TeleopCmd, UltrasonicRanges};

use crate::base::{Base, BaseParams, MovingObstacle, Twist};
use crate::depth::{DepthMode, SgbmDepth, apply_exact, apply_model};
use crate::expert::{Expert, ExpertView};
use crate::geometry::{Shape, Vec2};
use crate::operator::{OperatorModel, Sight, judged_solids};
use crate::pedestrians::{Crowd, RADIUS_M};
use crate::render::{CameraModel, DynamicBody, Renderer};
use crate::rng::Rng;
use crate::route::RouteProgress;
use crate::scene::{Direction, Material, Scene, StartPose};
use crate::sonar::{Reflector, SonarParams, measure};

/// 30 frames per second.
pub const FRAME_NS: u64 = 1_000_000_000 / 30;
/// Physics runs at 60 Hz (the paper's ω noise is applied at 60 Hz).
pub const PHYSICS_SUBSTEPS: u32 = 2;
/// Evaluation episodes are capped at 250 s.
pub const EPISODE_CAP_S: f64 = 250.0;

/// How an episode is set up; everything but the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Seeds every random stream (people, base noise, sonar, depth noise).
    pub seed: u64,
    /// Which way round the route the robot starts and the expert drives.
    pub direction: Direction,
    /// Camera image width (px).
    pub width: u32,
    /// Camera image height (px).
    pub height: u32,
    /// How depth is made from the rendered frames.
    pub depth_mode: DepthMode,
    /// The base's response (acceleration, slip, ω noise).
    pub base: BaseParams,
    /// Chance per sonar reading that the two sensors' echoes swap.
    pub sonar_crosstalk: f32,
    /// Render the right eye every frame even when the depth mode does not use it.
    pub stereo: bool,
    /// What the simulated operator knows of the people: the camera's view (`Human`) or all.
    pub operator: OperatorModel,
    /// Where the episode starts: `None` for the scene's first start pose for `direction`; a
    /// pose of its own (one of [`Scene::spread_starts`]) must start that direction.
    pub start: Option<StartPose>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            direction: Direction::Normal,
            width: 672,
            height: 376,
            depth_mode: DepthMode::Model,
            base: BaseParams::default(),
            sonar_crosstalk: 0.0,
            stereo: false,
            operator: OperatorModel::Human,
            start: None,
        }
    }
}

/// An episode could not be set up or a frame not rendered.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scene has no `[[starts]]` pose for the configured direction.
    #[error("scene {scene:?} has no start pose for the {direction:?} direction")]
    NoStart {
        /// The scene's name.
        scene: String,
        /// The direction asked for.
        direction: Direction,
    },
    /// A hand-built scene breaks what the loader guarantees (routes of at least 2 points).
    #[error("scene {scene:?}: {problem}")]
    InvalidScene {
        /// The scene's name.
        scene: String,
        /// What is wrong.
        problem: String,
    },
    /// A caller's image or depth buffer does not match the camera size.
    #[error("buffer of {got} elements for a {width}×{height} frame (need {need})")]
    Buffer {
        /// Elements the caller passed.
        got: usize,
        /// Elements the frame needs.
        need: usize,
        /// Frame width (px).
        width: u32,
        /// Frame height (px).
        height: u32,
    },
    /// Stereo matching (the `sgbm` depth mode) failed.
    #[error(transparent)]
    Stereo(#[from] ms3l_drivers::DriverError),
}

/// Evaluation metrics of an episode.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Metrics {
    /// Odometry path length (m).
    pub travelled_m: f64,
    /// Seconds until the first collision, capped at 250 s.
    pub time_to_first_collision_s: f64,
    /// Odometry path length until the first collision (m), within the 250 s cap: the paper's
    /// "travelled distance" (all of it when there was no collision).
    pub distance_to_first_collision_m: f64,
    /// Progress along the route the robot was meant to drive until the first collision (m), by
    /// the same cap: unlike the odometer's distance, turning on the spot or circling gains
    /// nothing. `None` in results stored before it was measured.
    #[serde(default)]
    pub progress_to_first_collision_m: Option<f64>,
    /// Collisions (contacts closer together than 0.5 s count once).
    pub collisions: u32,
    /// Simulated time so far (s).
    pub time_s: f64,
}

/// One episode: the world advanced frame by frame under velocity commands.
pub struct Sim {
    /// The scene being driven.
    pub scene: Scene,
    /// The episode's set-up.
    pub config: SimConfig,
    /// The robot's base (true pose, odometry, bumpers).
    pub base: Base,
    /// The people walking the scene.
    pub crowd: Crowd,
    expert: Expert,
    expert_cmd: TeleopCmd,
    camera: CameraModel,
    renderer: Renderer,
    sgbm: Option<SgbmDepth>,
    sonar: SonarParams,
    solids2d: Vec<(Shape, f32)>,
    reflectors: Vec<Reflector>,
    rng_base: Rng,
    rng_crowd: Rng,
    rng_sonar: Rng,
    time_ns: u64,
    frame: u64,
    next_sonar_ns: u64,
    fresh_sonar: Option<UltrasonicRanges>,
    last_sonar: UltrasonicRanges,
    /// Time, odometry path length and route progress of the first collision.
    first_collision: Option<(u64, f64, f64)>,
    /// Odometry path length and route progress when the 250 s cap was reached.
    at_cap: Option<(f64, f64)>,
    /// Progress along the route (from its first waypoint), and where the start pose projects.
    route: RouteProgress,
    route_start_m: f64,
    right: Vec<u8>,
    /// Frame whose right image `right` holds.
    right_frame: Option<u64>,
    // Per-frame lists of the people, kept so a frame allocates nothing.
    bodies: Vec<DynamicBody>,
    movers: Vec<MovingObstacle>,
    people_view: Vec<(Vec2, Vec2, f32)>,
    /// The people as the operator believes them to be.
    people_seen: Vec<(Vec2, Vec2, f32)>,
    /// What the operator knows of the people.
    sight: Sight,
    /// Opaque solids a person cannot be seen through (walls, not glass or tables).
    occluders: Vec<Shape>,
    /// The static solids where the operator believes them to be.
    solids_judged: Vec<(Shape, f32)>,
    /// Which of them the operator knows of (all, unless it knows only what the camera showed).
    solids_known: Vec<bool>,
    /// The known ones, as the operator's planner gets them (`OperatorModel::Camera` only).
    solids_view: Vec<(Shape, f32)>,
}

/// A bump at `p` teaches the operator where a solid this close really is, and that it is there.
fn touched_by_bump(solid: &Shape, p: Vec2) -> bool {
    solid.closest(p).1 < create2::FOOTPRINT_RADIUS_M + 0.3
}

impl Sim {
    /// Sets the episode up at the scene's first start pose for `config.direction`, with the
    /// first sonar reading taken.
    pub fn new(scene: Scene, config: SimConfig) -> Result<Self, SimError> {
        check_routes(&scene)?;
        let start = match config.start {
            Some(s) if s.direction == config.direction => s,
            Some(s) => {
                return Err(SimError::InvalidScene {
                    scene: scene.name.clone(),
                    problem: format!(
                        "a start pose for the {:?} direction given to an episode driving {:?}",
                        s.direction, config.direction
                    ),
                });
            }
            None => scene.start_for(config.direction).ok_or_else(|| SimError::NoStart {
                scene: scene.name.clone(),
                direction: config.direction,
            })?,
        };
        // The operator and the progress count both begin on the segment the start lies on.
        let start_segment = crate::route::segment_at(
            &scene.route_for(config.direction),
            scene.route_closed,
            start.position,
            start.yaw_rad,
        );
        let mut rng = Rng::new(config.seed);
        let rng_crowd_init = &mut rng.fork(1);
        let crowd = Crowd::new(&scene.pedestrians, start.position, 2.0, rng_crowd_init);
        let camera = CameraModel::zed(
            config.width,
            config.height,
            scene.robot.camera_height_m,
            scene.robot.camera_tilt_rad,
        );
        let renderer = Renderer::new(camera, &scene);
        let sgbm = match config.depth_mode {
            DepthMode::Sgbm => Some(SgbmDepth::new(&camera)?),
            DepthMode::Model | DepthMode::Exact => None,
        };
        let mut sonar = SonarParams::new(scene.robot.sonar_height_m);
        sonar.crosstalk = config.sonar_crosstalk;
        let solids2d: Vec<(Shape, f32)> = scene.solids.iter().map(|s| (s.shape, s.z0)).collect();
        let solids_judged = judged_solids(config.operator, &solids2d, config.seed ^ 0x6f70);
        let reflectors = scene.solids.iter().map(|s| (s.shape, s.z0, s.z1)).collect();
        let sight = Sight::new(config.operator, rng.fork(5));
        let expert = Expert::new(
            scene.route_for(config.direction),
            scene.route_closed,
            sight.clearance_bias_m(),
        )
        .starting_on(start_segment);
        let occluders = scene
            .solids
            .iter()
            .filter(|s| s.z1 > OCCLUDER_MIN_HEIGHT_M && s.surface.material != Material::Glass)
            .map(|s| s.shape)
            .collect();
        let mut route = RouteProgress::starting_on(
            scene.route_for(config.direction),
            scene.route_closed,
            start_segment,
        );
        let route_start_m = route.update(start.position);
        Ok(Self {
            route,
            route_start_m,
            base: Base::new(start.position, start.yaw_rad, config.base),
            crowd,
            expert,
            expert_cmd: TeleopCmd { deadman: 1, ..TeleopCmd::default() },
            camera,
            renderer,
            sgbm,
            sonar,
            solids2d,
            reflectors,
            rng_base: rng.fork(2),
            rng_crowd: rng.fork(3),
            rng_sonar: rng.fork(4),
            time_ns: 0,
            frame: 0,
            next_sonar_ns: 0,
            fresh_sonar: None,
            last_sonar: UltrasonicRanges::default(),
            first_collision: None,
            at_cap: None,
            right: vec![0; camera.pixels() * 3],
            right_frame: None,
            bodies: Vec::new(),
            movers: Vec::new(),
            people_view: Vec::new(),
            people_seen: Vec::new(),
            sight,
            occluders,
            solids_known: vec![config.operator.knows_the_building(); solids_judged.len()],
            solids_view: Vec::new(),
            solids_judged,
            scene,
            config,
        })
        .map(|mut sim| {
            sim.sample_sonar();
            sim
        })
    }

    /// A second episode in exactly this state (world, people, operator, every random stream),
    /// which from here on goes its own way: what-if drives from one moment, each with another
    /// driver. Stepped with the same commands, the fork renders, senses and moves bit for bit
    /// as this one does. Only the stereo matcher is built anew (it keeps no state between
    /// frames).
    pub fn fork(&self) -> Result<Self, SimError> {
        let sgbm = match self.sgbm {
            Some(_) => Some(SgbmDepth::new(&self.camera)?),
            None => None,
        };
        Ok(Self {
            scene: self.scene.clone(),
            config: self.config.clone(),
            base: self.base.clone(),
            crowd: self.crowd.clone(),
            expert: self.expert.clone(),
            expert_cmd: self.expert_cmd,
            camera: self.camera,
            renderer: self.renderer.clone(),
            sgbm,
            sonar: self.sonar,
            solids2d: self.solids2d.clone(),
            reflectors: self.reflectors.clone(),
            rng_base: self.rng_base.clone(),
            rng_crowd: self.rng_crowd.clone(),
            rng_sonar: self.rng_sonar.clone(),
            time_ns: self.time_ns,
            frame: self.frame,
            next_sonar_ns: self.next_sonar_ns,
            fresh_sonar: self.fresh_sonar,
            last_sonar: self.last_sonar,
            first_collision: self.first_collision,
            at_cap: self.at_cap,
            route: self.route.clone(),
            route_start_m: self.route_start_m,
            right: self.right.clone(),
            right_frame: self.right_frame,
            bodies: self.bodies.clone(),
            movers: self.movers.clone(),
            people_view: self.people_view.clone(),
            people_seen: self.people_seen.clone(),
            sight: self.sight.clone(),
            occluders: self.occluders.clone(),
            solids_judged: self.solids_judged.clone(),
            solids_known: self.solids_known.clone(),
            solids_view: self.solids_view.clone(),
        })
    }

    /// How many of the scene's static solids the operator knows of, and how many there are.
    pub fn operator_knows(&self) -> (usize, usize) {
        (self.solids_known.iter().filter(|k| **k).count(), self.solids_known.len())
    }

    /// The operator who knows only what the camera showed looks (every third frame, 10 Hz) and
    /// remembers the solids now in view or touched; true when it learnt of one.
    fn learn_the_building(&mut self, eye: Vec2) -> bool {
        let (position, in_contact) = (self.base.position, self.base.in_contact);
        let look = self.frame % 3 == 1; // the first step looks
        let mut learnt = false;
        for (i, (judged, _)) in self.solids_judged.iter().enumerate() {
            if self.solids_known[i] {
                continue;
            }
            let touched = in_contact && touched_by_bump(judged, position);
            if touched
                || (look && Sight::shape_in_view(eye, self.base.yaw, judged, &self.occluders))
            {
                self.solids_known[i] = true;
                learnt = true;
            }
        }
        // A bump also moves a known solid to where it really is: the view follows the judged.
        if learnt || in_contact {
            self.solids_view.clear();
            self.solids_view.extend(
                self.solids_judged
                    .iter()
                    .zip(&self.solids_known)
                    .filter(|(_, k)| **k)
                    .map(|(s, _)| *s),
            );
        }
        learnt
    }

    /// Makes the depth map the robot sees from now on by `mode` (a fork that asks what a rule
    /// would do on other depth). The depth mode touches nothing else in the world.
    pub fn set_depth_mode(&mut self, mode: DepthMode) -> Result<(), SimError> {
        self.sgbm = match mode {
            DepthMode::Sgbm => Some(SgbmDepth::new(&self.camera)?),
            DepthMode::Model | DepthMode::Exact => None,
        };
        self.config.depth_mode = mode;
        Ok(())
    }

    /// The camera's intrinsics and mounting (the image size of `render`'s buffers).
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Frames stepped so far.
    pub fn frame(&self) -> u64 {
        self.frame
    }

    /// Simulated time since the episode started (ns).
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// Header for data born now in simulated time (`stamp_ns` is left for the caller's clock).
    pub fn header(&self) -> Header {
        Header { seq: 0, sim_time_ns: self.time_ns, flags: Header::SIMULATED, ..Header::default() }
    }

    /// Renders the current state: left RGB8 and depth (per the depth mode) into the caller's
    /// buffers — in the simulator process these are loaned shared-memory samples.
    pub fn render(&mut self, left: &mut [u8], depth: &mut [f32]) -> Result<(), SimError> {
        self.render_view(left, depth)?;
        self.finish_depth(left, depth)
    }

    /// The first half of [`Self::render`]: the left RGB8 and the true depth, without the depth
    /// mode's stereo matching or noise. A caller that needs the depth mode's map only on some
    /// frames (an evaluation whose driver ignores depth) calls [`Self::finish_depth`] on those;
    /// skipping it changes nothing else in the world.
    pub fn render_view(&mut self, left: &mut [u8], depth: &mut [f32]) -> Result<(), SimError> {
        self.check_buffers(left.len(), depth.len())?;
        self.crowd.fill_bodies(&mut self.bodies);
        let noise = self.noise_seed();
        let (p, yaw) = (self.base.position, self.base.yaw);
        self.renderer.render_left(&self.scene, &self.bodies, p, yaw, noise, left, depth);
        self.right_frame = None;
        Ok(())
    }

    /// The second half of [`Self::render`]: turns the true depth [`Self::render_view`] left in
    /// `depth` into the depth mode's map (stereo matching on `left` and the right eye, or the
    /// noise model), in place.
    pub fn finish_depth(&mut self, left: &[u8], depth: &mut [f32]) -> Result<(), SimError> {
        self.check_buffers(left.len(), depth.len())?;
        // The right eye feeds stereo matching only; in `model` mode it is rendered on demand.
        if self.sgbm.is_some() || self.config.stereo {
            self.render_right();
        }
        match &mut self.sgbm {
            None if self.config.depth_mode == DepthMode::Exact => {
                apply_exact(&self.renderer.materials, depth)
            }
            None => apply_model(
                &self.camera,
                &self.renderer.materials,
                depth,
                self.frame,
                self.config.seed,
            ),
            Some(sgbm) => sgbm.compute(&self.camera, left, &self.right, depth)?,
        }
        Ok(())
    }

    fn check_buffers(&self, left: usize, depth: usize) -> Result<(), SimError> {
        let n = self.camera.pixels();
        let (w, h) = (self.camera.width, self.camera.height);
        if left != n * 3 {
            return Err(SimError::Buffer { got: left, need: n * 3, width: w, height: h });
        }
        if depth != n {
            return Err(SimError::Buffer { got: depth, need: n, width: w, height: h });
        }
        Ok(())
    }

    fn noise_seed(&self) -> u32 {
        (self.config.seed as u32) ^ (self.frame as u32).wrapping_mul(0x9e37_79b1)
    }

    fn render_right(&mut self) {
        if self.right_frame != Some(self.frame) {
            self.crowd.fill_bodies(&mut self.bodies);
            let (p, yaw, noise) = (self.base.position, self.base.yaw, self.noise_seed());
            self.renderer.render_right(&self.scene, &self.bodies, p, yaw, noise, &mut self.right);
            self.right_frame = Some(self.frame);
        }
    }

    /// The right image of the current frame (rendered now if `render` did not need it).
    pub fn right(&mut self) -> &[u8] {
        self.render_right();
        &self.right
    }

    /// Material seen by each left pixel in the last `render` (`Material as u8`; 255 = nothing).
    pub fn materials(&self) -> &[u8] {
        &self.renderer.materials
    }

    /// Advances one frame period under `command`. Returns true on a new collision.
    pub fn step(&mut self, command: Twist) -> bool {
        let dt = 1.0 / 30.0;
        // Commands come from other processes: a NaN or ∞ must not poison the world.
        let command = command.finite_or_zero();
        self.movers.clear();
        self.movers.extend(
            self.crowd
                .people
                .iter()
                .map(|p| MovingObstacle { position: p.position, radius: RADIUS_M }),
        );
        let mut collided = false;
        for _ in 0..PHYSICS_SUBSTEPS {
            collided |= self.base.step(
                dt / PHYSICS_SUBSTEPS as f32,
                command,
                &self.solids2d,
                &self.movers,
                &mut self.rng_base,
            );
        }
        self.crowd.step(dt, self.base.position, create2::FOOTPRINT_RADIUS_M, &mut self.rng_crowd);
        self.time_ns += FRAME_NS;
        self.frame += 1;
        let progress = self.route.update(self.base.position) - self.route_start_m;
        if collided && self.first_collision.is_none() {
            self.first_collision = Some((self.time_ns, self.base.odom_travelled_m, progress));
        }
        if self.at_cap.is_none() && self.time_ns >= cap_ns() {
            self.at_cap = Some((self.base.odom_travelled_m, progress));
        }
        self.people_view.clear();
        self.people_view
            .extend(self.crowd.people.iter().map(|p| (p.position, p.velocity, RADIUS_M)));
        if self.base.in_contact {
            // A bump teaches the operator where the furniture it touched really is.
            let p = self.base.position;
            for (judged, truth) in self.solids_judged.iter_mut().zip(&self.solids2d) {
                if touched_by_bump(&truth.0, p) {
                    *judged = *truth;
                }
            }
        }
        let eye = self.base.position + Vec2::from_angle(self.base.yaw) * self.camera.forward_m;
        self.sight.observe(
            self.time_ns as f32 / 1e9,
            eye,
            self.base.yaw,
            &self.people_view,
            &self.occluders,
            &mut self.people_seen,
        );
        if !self.config.operator.knows_the_building() && self.learn_the_building(eye) {
            self.expert.map_changed();
        }
        let view = ExpertView {
            position: self.base.position,
            yaw: self.base.yaw,
            solids: if self.config.operator.knows_the_building() {
                &self.solids_judged
            } else {
                &self.solids_view
            },
            people: &self.people_seen,
        };
        self.expert_cmd = self.expert.step(dt, &view);
        if self.time_ns >= self.next_sonar_ns {
            self.sample_sonar();
        }
        collided
    }

    fn sample_sonar(&mut self) {
        // The static solids stay at the front of the list; people are appended each time (no
        // allocation once the capacity is there).
        self.reflectors.truncate(self.scene.solids.len());
        self.reflectors.extend(
            self.crowd
                .people
                .iter()
                .map(|p| (Shape::Circle { c: p.position, r: RADIUS_M }, 0.0, p.height)),
        );
        let reading = measure(
            &self.sonar,
            self.base.position,
            self.base.yaw,
            &self.reflectors,
            &mut self.rng_sonar,
        );
        self.last_sonar = reading;
        self.fresh_sonar = Some(reading);
        self.next_sonar_ns += (1e9 / sonar_limits::RATE_HZ) as u64;
    }

    /// The reading taken since the last call, if any (20 Hz).
    pub fn take_sonar(&mut self) -> Option<UltrasonicRanges> {
        self.fresh_sonar.take()
    }

    /// Ground truth for evaluation and tests: the free distance (m) from the robot's centre,
    /// shifted `lateral_m` to its left, along `rel_angle_rad` from its heading, to the first
    /// static solid low enough to hit (people not included; +∞ when nothing is in the way).
    pub fn clearance(&self, rel_angle_rad: f32, lateral_m: f32) -> f32 {
        let heading = Vec2::from_angle(self.base.yaw);
        let origin = self.base.position + heading.perp() * lateral_m;
        let dir = Vec2::from_angle(self.base.yaw + rel_angle_rad);
        self.scene
            .solids
            .iter()
            .filter(|s| s.z0 < crate::base::BODY_HEIGHT_M)
            .filter_map(|s| s.shape.ray(origin, dir))
            .map(|hit| hit.t_in)
            .filter(|&t| t >= 0.0)
            .fold(f32::INFINITY, f32::min)
    }

    /// The distance (m) from the robot's centre to the nearest person's centre (+∞: nobody).
    pub fn nearest_person_m(&self) -> f32 {
        let p = self.base.position;
        self.crowd.people.iter().map(|q| (q.position - p).length()).fold(f32::INFINITY, f32::min)
    }

    /// The latest sonar ranges (left, right), `None` for no echo.
    pub fn last_sonar_ranges(&self) -> (Option<f32>, Option<f32>) {
        (self.last_sonar.left().ok().flatten(), self.last_sonar.right().ok().flatten())
    }

    /// The expert's stick state now (already delayed by its reaction time).
    pub fn expert_command(&self) -> TeleopCmd {
        self.expert_cmd
    }

    /// The expert's sticks as a velocity command.
    pub fn expert_twist(&self) -> Twist {
        Twist::new(
            self.expert_cmd.linear * normalised::V_SCALE_MPS,
            self.expert_cmd.angular * normalised::OMEGA_SCALE_RADPS,
        )
    }

    /// `base/state` as the Create 2 driver would publish it now (odometry, bumpers, a fixed
    /// healthy battery).
    pub fn base_state(&self) -> BaseState {
        let b = &self.base;
        let Twist { linear_mps: v, angular_radps: w } = b.twist();
        BaseState {
            x_m: b.odom_position.x as f64,
            y_m: b.odom_position.y as f64,
            theta_rad: b.odom_yaw as f64,
            v_mps: v,
            omega_radps: w,
            left_encoder_counts: b.encoder_left,
            right_encoder_counts: b.encoder_right,
            requested_left_mmps: b.requested_mmps.0,
            requested_right_mmps: b.requested_mmps.1,
            battery_mv: 15_600,
            battery_charge_mah: 2_400,
            battery_capacity_mah: 2_696,
            battery_current_ma: -900,
            battery_temp_c: 28,
            charging_state: 0,
            oi_mode: OiMode::Safe.raw(),
            bumpers: (if b.bumpers.left { BaseState::BUMP_LEFT } else { 0 })
                | (if b.bumpers.right { BaseState::BUMP_RIGHT } else { 0 }),
            wheel_drops: 0,
            cliffs: 0,
            light_bumper: 0,
            stasis: u8::from(v.abs() > 0.01),
        }
    }

    /// `sim/truth`: the true pose and motion, for evaluation.
    pub fn truth(&self) -> SimTruth {
        let b = &self.base;
        let Twist { linear_mps: v, angular_radps: w } = b.twist();
        SimTruth {
            x_m: b.position.x as f64,
            y_m: b.position.y as f64,
            theta_rad: b.yaw as f64,
            travelled_m: b.odom_travelled_m,
            v_mps: v,
            omega_radps: w,
            collisions: b.collisions,
            in_collision: u8::from(b.in_contact),
            _pad: [0; 3],
            episode: 0,
            render_us: 0,
        }
    }

    /// The evaluation metrics so far.
    pub fn metrics(&self) -> Metrics {
        let time_s = self.time_ns as f64 / 1e9;
        let travelled = self.base.odom_travelled_m;
        // A collision after the cap does not count; without one, the episode up to the cap.
        let now = (travelled, self.route.progress_m() - self.route_start_m);
        let (first_ns, (first_m, first_progress)) = match self.first_collision {
            Some((t, m, r)) if t <= cap_ns() => (t, (m, r)),
            _ => (self.time_ns.min(cap_ns()), self.at_cap.unwrap_or(now)),
        };
        Metrics {
            travelled_m: travelled,
            time_to_first_collision_s: first_ns as f64 / 1e9,
            distance_to_first_collision_m: first_m,
            progress_to_first_collision_m: Some(first_progress),
            collisions: self.base.collisions,
            time_s,
        }
    }
}

/// Solids at least this tall hide a person from the operator's camera (m).
const OCCLUDER_MIN_HEIGHT_M: f32 = 1.2;

/// The 250 s cap in simulated nanoseconds.
fn cap_ns() -> u64 {
    (EPISODE_CAP_S * 1e9) as u64
}

/// The expert and the people index their routes: a `Scene` built by hand (not by the loader,
/// which checks this) must still have at least 2 points in every route.
fn check_routes(scene: &Scene) -> Result<(), SimError> {
    let invalid = |problem: String| SimError::InvalidScene { scene: scene.name.clone(), problem };
    if scene.route.len() < 2 {
        return Err(invalid("the route needs at least 2 waypoints".into()));
    }
    match scene.pedestrians.iter().position(|g| g.route.len() < 2) {
        Some(i) => Err(invalid(format!("pedestrians[{i}].route needs at least 2 points"))),
        None => Ok(()),
    }
}

/// Drives the simulated operator for `seconds` without rendering (fast): its skill, and the
/// human baseline of the evaluation. `omega_noise_radps` is the noise task's σ (0: none).
pub fn run_expert_episode(
    scene: Scene,
    seed: u64,
    seconds: f64,
    omega_noise_radps: f32,
) -> Result<Metrics, SimError> {
    run_operator_episode(scene, seed, seconds, omega_noise_radps, OperatorModel::Human)
}

/// [`run_expert_episode`] with the operator's perception chosen (`Oracle` for a perfect driver).
pub fn run_operator_episode(
    scene: Scene,
    seed: u64,
    seconds: f64,
    omega_noise_radps: f32,
    operator: OperatorModel,
) -> Result<Metrics, SimError> {
    let mut config = SimConfig { seed, width: 16, height: 16, operator, ..SimConfig::default() };
    config.base.omega_noise_radps = omega_noise_radps;
    let mut sim = Sim::new(scene, config)?;
    let frames = (seconds * 30.0).round() as u64;
    for _ in 0..frames {
        let cmd = sim.expert_twist();
        sim.step(cmd);
    }
    Ok(sim.metrics())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_built_scene_with_a_short_route_is_an_error() {
        let good = crate::scene::from_str("s.toml", crate::scene::MINIMAL).unwrap();
        let small = SimConfig { width: 16, height: 16, ..SimConfig::default() };
        assert!(Sim::new(good.clone(), small.clone()).is_ok());
        let mut bad = good.clone();
        bad.route.truncate(1);
        let e = Sim::new(bad, small.clone()).err().unwrap().to_string();
        assert!(e.contains("route needs at least 2"), "{e}");
        let mut bad = good;
        bad.pedestrians.push(crate::scene::PedestrianGroup {
            route: vec![Vec2::default()],
            closed: false,
            count: 1,
            speed_mps: [1.0, 1.0],
            stop_rate_per_s: 0.0,
            stop_s: [1.0, 1.0],
            yield_probability: 0.0,
        });
        let e = Sim::new(bad, small).err().unwrap().to_string();
        assert!(e.contains("pedestrians[0].route"), "{e}");
    }
}

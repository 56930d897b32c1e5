//! The experiment's schedule and sizes: the `[experiment]` section of a profile.

/// The simulator's depth modes a profile may name (`ms3l_sim::DepthMode` parses each; the
/// experiment crate's tests keep the two in step).
pub const DEPTH_MODES: [&str; 2] = ["model", "sgbm"];

/// How long each phase of `ms3l experiment` runs, how many trials, at what camera size.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Scenes the operator demonstrates in and the self-supervised iterations run in (the
    /// paper's robot trained in its hallway and its classroom).
    pub scenes: Vec<String>,
    /// The forward demonstration D_n⁰ (s in all, split evenly over the scenes; the paper: 250 s at
    /// 30 fps, 7,500 frames).
    pub demo_s: f64,
    /// The reversed drive D_r (s in all, split over the scenes; the paper does not say).
    pub reverse_s: f64,
    /// Self-supervised iterations k (the paper: 4).
    pub iterations: u32,
    /// Each iteration's episode (s in all, split over the scenes; the paper: 250 s).
    pub iteration_s: f64,
    /// Evaluation episodes' cap (s; the paper: 250 s).
    pub eval_s: f64,
    /// Trials of the evaluation after every iteration (the training hallway, Fig. 4b).
    pub iteration_trials: u32,
    /// Trials per task and driver in the final comparison (the paper: 5).
    pub trials: u32,
    /// Rendered camera [width, height] (px).
    pub camera: [u32; 2],
    /// The depth π_s sees: `sgbm` (the camera driver's matcher, as on the robot) or `model`.
    pub depth: String,
    /// Epochs of π_θn when retraining after a self-supervised iteration, warm-started from the
    /// previous networks (the head always trains its `record_epochs`). Absent: the profile's epochs from fresh weights (the paper
    /// retrains on the aggregate and does not say it warm-starts).
    #[serde(default)]
    pub retrain_epochs: Option<u32>,
    /// β values of the β study (Fig. 7 of the β section); the main line runs the profile's β,
    /// every other value branches off at `beta_iteration`.
    pub betas: Vec<f32>,
    /// The iteration whose self-supervised episode the β study re-runs with each β; the branch is
    /// trained and evaluated like the main line (the paper evaluates at iteration 3).
    pub beta_iteration: u32,
    /// Run DAgger on the same schedule (the operator labels every frame).
    #[serde(default = "yes")]
    pub dagger: bool,
    /// Run evaluation trials to the cap (total distance, collisions over the whole cap) instead
    /// of ending each at its first collision.
    #[serde(default)]
    pub eval_to_cap: bool,
    /// Run the two control lines beside MS3L on the same seeds and epochs: `no-new-data`
    /// (iterations retrain on D_n⁰ alone) and `random-subset` (each iteration adds a random
    /// subset of its own net's frames, as many as MS3L recorded, labelled by π_s).
    #[serde(default = "yes")]
    pub controls: bool,
    /// Start poses per route direction for every evaluation (after each iteration and in the
    /// comparison): the trials cycle through them, spread along the loop both ways. 0: every
    /// trial from the scene's own start (one start pose per task).
    #[serde(default)]
    pub start_poses: usize,
    /// Each seed and iteration trains from its own draw (initial weights, shuffles, validation
    /// split): `train.seed + 1000·seed + iteration`, shared by every line's iteration, so two
    /// lines of a seed differ at an iteration by their data alone, and the seeds are independent
    /// nets. Off: every training draws from `train.seed` (the seeds' nets differ by their data).
    #[serde(default)]
    pub train_seed_per_iteration: bool,
    /// The version of the pre-registered protocol (`docs/protocol.md`) this schedule follows,
    /// named in the report and `results.json`; `None` outside one.
    #[serde(default)]
    pub protocol: Option<String>,
}

fn yes() -> bool {
    true
}

impl Default for ExperimentConfig {
    /// The paper's schedule (§IV): 250 s demonstration, k = 4 iterations of 250 s, 250 s cap,
    /// 5 trials, β ∈ {0.99, 0.5, 0.1} at iteration 3.
    fn default() -> Self {
        Self {
            scenes: vec!["hallway".into(), "classroom".into()],
            demo_s: 250.0,
            reverse_s: 125.0,
            iterations: 4,
            iteration_s: 250.0,
            eval_s: 250.0,
            iteration_trials: 5,
            trials: 5,
            camera: [336, 188],
            depth: "sgbm".into(),
            retrain_epochs: None,
            betas: vec![0.99, 0.5, 0.1],
            beta_iteration: 3,
            dagger: true,
            eval_to_cap: false,
            controls: true,
            start_poses: 0,
            train_seed_per_iteration: false,
            protocol: None,
        }
    }
}

impl ExperimentConfig {
    /// Why the numbers cannot be run, if they cannot.
    pub fn check(&self) -> Result<(), String> {
        if !DEPTH_MODES.contains(&self.depth.as_str()) {
            return Err(format!("unknown depth mode {:?} (model | sgbm)", self.depth));
        }
        if self.scenes.is_empty() {
            return Err("experiment.scenes is empty".into());
        }
        if self.iterations == 0 {
            return Err("experiment.iterations must be ≥ 1".into());
        }
        let lengths = [self.demo_s, self.reverse_s, self.iteration_s, self.eval_s];
        if lengths.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err("experiment.demo_s, reverse_s, iteration_s and eval_s must be > 0".into());
        }
        if self.trials == 0 || self.iteration_trials == 0 {
            return Err("experiment.trials and iteration_trials must be ≥ 1".into());
        }
        if self.camera.iter().any(|&c| c < 16) {
            return Err("experiment.camera must be at least 16×16".into());
        }
        if self.betas.iter().any(|b| !(0.0..=1.0).contains(b)) {
            return Err("experiment.betas must lie in [0, 1]".into());
        }
        if !(1..=self.iterations).contains(&self.beta_iteration) {
            return Err(format!(
                "experiment.beta_iteration {} is not one of the iterations 1..={}",
                self.beta_iteration, self.iterations
            ));
        }
        if self.retrain_epochs == Some(0) {
            return Err("experiment.retrain_epochs must be ≥ 1".into());
        }
        Ok(())
    }
}

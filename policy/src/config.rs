//! Plain configuration structs, filled from a profile (`profiles/*.toml`, see `profile`). A
//! leaf module: the control step, training and the profile loader all depend on it, it on none of
//! them.

use crate::arch::Arch;
use crate::objectives::DeviationParams;
use crate::sensor_policy::{CameraMount, SensorPolicyParams};

/// The bumper recovery (the authors' `commander.py`): reverse at `reverse_mps` until moved
/// `reverse_m`, then rotate at `turn_radps` until turned `turn_rad`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoveryParams {
    /// Reverse speed (m/s, negative).
    pub reverse_mps: f32,
    /// Distance to back off (m).
    pub reverse_m: f64,
    /// Turn rate away from the bumped side (rad/s, positive).
    pub turn_radps: f32,
    /// Angle to turn (rad).
    pub turn_rad: f64,
    /// A phase that has not reached its goal after this many frames ends anyway (a pinned robot or
    /// slipping wheels must not reverse blind for ever).
    pub max_phase_frames: u32,
}

/// The control rule: what the control step needs besides the networks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    /// The sensor policy's thresholds.
    pub sensor: SensorPolicyParams,
    /// Where the camera sits, so π_s counts the floor as open space, not as an obstacle (`None`:
    /// every valid pixel is a candidate obstacle, as the authors' code has it).
    pub camera_mount: Option<CameraMount>,
    /// γ and τ of the deviation label.
    pub deviation: DeviationParams,
    /// Record a self-supervised frame when p_record > β (paper: 0.99).
    pub beta: f32,
    /// The bumper recovery manoeuvre.
    pub recovery: RecoveryParams,
    /// The authors' crash frames (`recorder.py`): when the network drove the robot into
    /// something in a self-supervised episode, the last [`CRASH_FRAMES`] frames are recorded
    /// too, with v falling to 0 towards the bump and π_s's ω.
    pub crash_frames: bool,
}

/// Frames before a bump that the crash-frame rule records.
pub const CRASH_FRAMES: usize = 8;

/// The spread ratio of π_s's labels to the operator's above which `balance_sources` weighs them.
pub const SOURCE_BALANCE_RATIO: f64 = 4.0;

/// The training numbers of one profile (`[train]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The profile's name (set when it is loaded, not written in the file).
    #[serde(skip_deserializing)]
    pub preset: String,
    /// Network architecture.
    pub arch: Arch,
    /// Square input side (px).
    pub input: i64,
    /// Epochs of the navigation net.
    pub epochs: u32,
    /// Epochs of the recording head.
    pub record_epochs: u32,
    /// Samples per batch.
    pub batch: i64,
    /// Adam learning rate of the navigation net.
    pub nav_lr: f64,
    /// Adam learning rate of the recording head.
    pub record_lr: f64,
    /// L2 weight decay, added to the gradient as `torch.optim.Adam` does.
    pub weight_decay: f64,
    /// Fraction of the data held out for validation (in one-second blocks).
    pub val_fraction: f64,
    /// Stop when the validation loss has not improved for this many epochs (and keep the best).
    #[serde(default)]
    pub patience: Option<u32>,
    /// Early stopping applies to the recording head too (default). `false`: the head trains all
    /// `record_epochs` and keeps its last weights, as the paper's 50 epochs do; a head stopped at
    /// its best validation BCE is calibrated on noisy ε labels and rarely 99 % sure.
    #[serde(default = "yes")]
    pub record_early_stop: bool,
    /// Weight of the code's "go forward" term MSE(v, 1).
    pub forward_weight: f64,
    /// Fraction of each batch colour-randomised.
    pub augment_fraction: f64,
    /// Drop the operator's idle frames (a human label of exactly (0, 0), sticks centred) from
    /// the training data: a robot at rest before the operator reacts looks like the robot a
    /// moment later, so these frames contradict the next ones and dominate v's spread (and a
    /// validation block that holds an episode's start dominates early stopping).
    #[serde(default)]
    pub drop_idle: bool,
    /// π_θn ends as the exponential moving average of its weights over the steps, with this
    /// decay (0: off, the last step's weights); validation and early stopping see the average.
    #[serde(default)]
    pub weight_average: f64,
    /// Fraction of each batch mirrored: the image flipped left for right and ω negated.
    #[serde(default)]
    pub mirror_fraction: f64,
    /// Each training image moved by up to this many pixels along each axis, its own random
    /// shift, the edges repeated (0: none).
    #[serde(default)]
    pub shift_px: i64,
    /// Weigh each sample of π_θn's loss by its label source when the sources' labels differ in
    /// spread: where π_s's labels vary more than [`SOURCE_BALANCE_RATIO`] times the operator's
    /// (total variance of (v, ω) over the training data), each π_s sample counts
    /// var(operator) / var(π_s), so each source weighs in by its share of the samples and not
    /// by the spread of its labels. Below the ratio, or with one source only: every sample 1.
    #[serde(default)]
    pub balance_sources: bool,
    /// γ of the deviation e = γ‖π_n − π_h‖² + (1 − γ)‖π_n − π_s‖².
    pub gamma: f32,
    /// ε = [e > τ].
    pub tau: f32,
    /// When set, τ is this quantile of e over the recording data under the navigation net the
    /// head is trained with (π_θn⁰ in pre-training): ε marks the (1 − q) share of frames it
    /// follows worst, whatever the scale of e in this world. `tau` is then unused.
    #[serde(default)]
    pub tau_quantile: Option<f64>,
    /// The recording rule's threshold fixed in advance: p_record is the head's probability
    /// ranked among the frames it was trained on (its empirical distribution, stored with the
    /// head when it is trained, before the iteration it gates), so `p_record > β` keeps the
    /// frames the head rates above a share β of everything it has seen. `false`: the head's
    /// probability itself, as the paper.
    #[serde(default)]
    pub record_rank: bool,
    /// Seed of shuffles, splits and initial weights.
    pub seed: u64,
    /// Which try of one training job this is (0 the first). A retry draws other initial
    /// weights, shuffles and augmentation but keeps the validation split, so every try is
    /// measured on the same held-out frames. Set by the job, never by a profile.
    #[serde(skip)]
    pub attempt: u32,
    /// π_θn starts from a trained net's weights (a warm start): early stopping then counts those
    /// weights as epoch 0, so a retraining never ends worse on validation than where it started.
    /// Set by the job, never by a profile.
    #[serde(skip)]
    pub warm_start: bool,
}

impl TrainConfig {
    /// The seed of everything random in a training but the validation split.
    pub fn draw_seed(&self) -> u64 {
        self.seed.wrapping_add(1_000_003u64.wrapping_mul(u64::from(self.attempt)))
    }

    /// γ and τ as the deviation label takes them.
    pub fn deviation(&self) -> DeviationParams {
        DeviationParams { gamma: self.gamma, tau: self.tau }
    }
}

fn yes() -> bool {
    true
}

//! The topics of the pipeline (who publishes and reads each: ARCHITECTURE.md) and their QoS. Every process builds a service from the same spec, so
//! the creator's QoS always satisfies the openers (iceoryx2 treats an opener's values as minimum
//! requirements).

use ms3l_schemas::limits::zed;
use ms3l_schemas::*;

/// How a subscriber wants its samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Only the newest sample matters (inference, latest-value state). Older ones are skipped and
    /// counted as dropped.
    LatestWins,
    /// Every sample in order, up to `n` queued; when the consumer falls behind the publisher
    /// overwrites the oldest (it never blocks) and the subscriber counts exactly how many it lost.
    Buffered(usize),
}

/// Static description of one topic: its service name and the QoS its service is created with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicSpec {
    /// Service name, e.g. `camera/left`.
    pub name: &'static str,
    /// Publishers the service admits at once.
    pub max_publishers: usize,
    /// Subscribers the service admits at once.
    pub max_subscribers: usize,
    /// Deepest queue a subscriber may ask for.
    pub max_buffer: usize,
    /// Samples one subscriber may hold at once.
    pub max_borrowed: usize,
    /// Samples a late subscriber gets on connecting.
    pub history: usize,
    /// Samples a publisher may have loaned and not yet sent.
    pub max_loaned: usize,
}

impl TopicSpec {
    const fn new(name: &'static str) -> Self {
        Self {
            name,
            max_publishers: 1,
            max_subscribers: 8,
            max_buffer: 4,
            max_borrowed: 2,
            history: 1,
            max_loaned: 2,
        }
    }

    /// Samples each publisher pre-allocates in shared memory (iceoryx2 0.10:
    /// `required_amount_of_samples_per_data_segment`).
    pub const fn samples_per_publisher(&self) -> usize {
        self.max_subscribers * (self.max_buffer + self.max_borrowed)
            + self.history
            + self.max_loaned
    }

    /// The same QoS under another service name (echo services in tests, benchmarks).
    pub const fn renamed(self, name: &'static str) -> Self {
        Self { name, ..self }
    }
}

/// A fixed-size message type with its topic.
pub trait Message:
    bytemuck::Pod + iceoryx2::prelude::ZeroCopySend + std::fmt::Debug + Send + 'static
{
    /// The topic this type travels on by default.
    const TOPIC: TopicSpec;
}

/// Subscribers the image topics admit: the set's inference, recorder and visualizer, plus two
/// attached tools (`ms3l ipc hz`, the latency harness or a second recorder). Each one costs
/// `max_buffer + max_borrowed` frames of shared memory per publisher, so this is the budget knob.
pub const IMAGE_SUBSCRIBERS: usize = 5;

/// `camera/left`: RGB8 frames. Recorder needs a buffer ≥ 4; inference takes the latest.
pub const CAMERA_LEFT: TopicSpec = TopicSpec {
    max_subscribers: IMAGE_SUBSCRIBERS,
    max_buffer: 4,
    ..TopicSpec::new("camera/left")
};
/// `camera/depth`: f32 metres on the left grid, NaN = invalid.
pub const CAMERA_DEPTH: TopicSpec = TopicSpec {
    max_subscribers: IMAGE_SUBSCRIBERS,
    max_buffer: 4,
    ..TopicSpec::new("camera/depth")
};
/// `ultrasonic/ranges`: the front-left and front-right sonar ranges.
pub const ULTRASONIC_RANGES: TopicSpec = TopicSpec::new("ultrasonic/ranges");
/// `base/state`: odometry, wheel encoders and battery of the Create 2 base.
pub const BASE_STATE: TopicSpec = TopicSpec::new("base/state");
/// One publisher by design: only the inference process commands the base.
pub const BASE_CMD: TopicSpec = TopicSpec::new("base/cmd");
/// The gamepad driver and the simulated expert may both be up.
pub const TELEOP_CMD: TopicSpec = TopicSpec { max_publishers: 2, ..TopicSpec::new("teleop/cmd") };
/// `teleop/external`: tele-op commands from outside ms3l (the ROS 2 bridge's `/cmd_vel`), the
/// gamepad's message on a topic of its own, so the two never interleave. Inference drives by it
/// only while the gamepad's dead-man is not held.
pub const TELEOP_EXTERNAL: TopicSpec = TopicSpec::new("teleop/external");
/// Per-frame decisions; the recorder keeps every one.
pub const POLICY_DECISION: TopicSpec =
    TopicSpec { max_buffer: 16, ..TopicSpec::new("policy/decision") };
/// `policy/model`: a new checkpoint of the networks is ready (version, paths). Its publisher is
/// the trainer (or, training off board, the uplink), and one operator tool may join it
/// (`ms3l-uplink --rollback`).
pub const POLICY_MODEL: TopicSpec =
    TopicSpec { max_publishers: 2, ..TopicSpec::new("policy/model") };
/// `trainer/status`: progress of the background trainer (iteration, epoch, phase).
pub const TRAINER_STATUS: TopicSpec = TopicSpec::new("trainer/status");
/// `sim/truth`: the simulator's ground truth, for metrics; every sample is kept.
pub const SIM_TRUTH: TopicSpec = TopicSpec { max_buffer: 16, ..TopicSpec::new("sim/truth") };

/// `run/control`: phase switches from the executor (and one operator tool); every command is kept,
/// and a process that (re)starts late gets the last one.
pub const RUN_CONTROL: TopicSpec =
    TopicSpec { max_publishers: 2, max_buffer: 16, ..TopicSpec::new("run/control") };
/// `recorder/status`: episodes opened and closed by the recorder; every report is kept.
pub const RECORDER_STATUS: TopicSpec =
    TopicSpec { max_buffer: 16, ..TopicSpec::new("recorder/status") };

/// `health/heartbeat`: every process of a launch beats here (its pid in the payload), the
/// launcher listens. Not in [`MESSAGE_TOPICS`]: a liveness signal of this run's processes, which
/// the full log does not record and replay must not republish.
pub const HEARTBEAT: TopicSpec = TopicSpec {
    max_publishers: 32,
    max_subscribers: 4,
    max_buffer: 8,
    history: 0,
    ..TopicSpec::new("health/heartbeat")
};

impl Message for ms3l_schemas::Heartbeat {
    const TOPIC: TopicSpec = HEARTBEAT;
}

/// Image topics, in the order the doctor reports them.
pub const IMAGE_TOPICS: [TopicSpec; 2] = [CAMERA_LEFT, CAMERA_DEPTH];

macro_rules! message_topics {
    ($($ty:ty => $spec:expr),+ $(,)?) => {
        $(impl Message for $ty { const TOPIC: TopicSpec = $spec; })+
        /// Every fixed-size topic with its payload size (bytes).
        pub const MESSAGE_TOPICS: &[(TopicSpec, usize)] = &[$(($spec, core::mem::size_of::<$ty>())),+];
    };
}

message_topics! {
    UltrasonicRanges => ULTRASONIC_RANGES,
    BaseState => BASE_STATE,
    BaseCmd => BASE_CMD,
    TeleopCmd => TELEOP_CMD,
    PolicyDecision => POLICY_DECISION,
    ModelAnnounce => POLICY_MODEL,
    TrainerStatus => TRAINER_STATUS,
    SimTruth => SIM_TRUTH,
    RunControl => RUN_CONTROL,
    RecorderStatus => RECORDER_STATUS,
}

/// Calls `$callback!(UltrasonicRanges, BaseState, …)` with every fixed-size message type, in the
/// order of [`MESSAGE_TOPICS`]: the one list that the recorder's full log, replay and the
/// supervisor's readiness probe expand, so a new message cannot be forgotten in one of them. The
/// caller names the types in scope (`use ms3l_schemas::*`).
#[macro_export]
macro_rules! for_each_message_type {
    ($callback:ident) => {
        $callback! {
            UltrasonicRanges,
            BaseState,
            BaseCmd,
            TeleopCmd,
            PolicyDecision,
            ModelAnnounce,
            TrainerStatus,
            SimTruth,
            RunControl,
            RecorderStatus,
        }
    };
}

/// Largest images the camera topics are sized for: the per-eye mode of the camera (or simulator).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLimits {
    /// Largest image width (pixels).
    pub width: u32,
    /// Largest image height (pixels).
    pub height: u32,
}

impl ImageLimits {
    /// The per-eye image size of a camera mode.
    pub const fn for_mode(mode: zed::Mode) -> Self {
        let (width, height) = mode.size();
        Self { width, height }
    }

    /// Largest payload (bytes) of `topic` under these limits.
    pub fn max_payload_bytes(&self, topic: &TopicSpec) -> usize {
        let bpp = if topic.name == CAMERA_DEPTH.name {
            ImageEncoding::Depth32F.bytes_per_pixel()
        } else {
            ImageEncoding::Rgb8.bytes_per_pixel()
        };
        self.width as usize * self.height as usize * bpp as usize
    }
}

impl Default for ImageLimits {
    /// HD720, the largest mode the pipeline runs at 30 fps.
    fn default() -> Self {
        Self::for_mode(zed::Mode::Hd720)
    }
}

/// Shared memory one publisher of each topic pre-allocates, per topic, in bytes.
pub fn shared_memory_plan(limits: ImageLimits) -> Vec<(&'static str, usize)> {
    // Per-sample bookkeeping (iceoryx2 header + user header + alignment), rounded up generously.
    const PER_SAMPLE_OVERHEAD: usize = 256;
    let mut plan: Vec<(&'static str, usize)> = IMAGE_TOPICS
        .iter()
        .map(|t| {
            (
                t.name,
                t.samples_per_publisher() * (limits.max_payload_bytes(t) + PER_SAMPLE_OVERHEAD),
            )
        })
        .collect();
    plan.extend(MESSAGE_TOPICS.iter().map(|(t, size)| {
        (t.name, t.max_publishers * t.samples_per_publisher() * (size + PER_SAMPLE_OVERHEAD))
    }));
    plan
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_message_type_list_is_the_message_topic_list() {
        use ms3l_schemas::*;
        macro_rules! names {
            ($($ty:ident),+ $(,)?) => { vec![$(<$ty as Message>::TOPIC.name),+] };
        }
        let listed: Vec<&str> = crate::for_each_message_type!(names);
        let topics: Vec<&str> = MESSAGE_TOPICS.iter().map(|(t, _)| t.name).collect();
        assert_eq!(listed, topics);
    }

    use crate::{Ipc, IpcConfig};

    /// Bytes of the data segment iceoryx2 creates for one image publisher on a service with
    /// `spec`'s QoS whose frames can be up to `max_bytes`, in a domain of its own.
    fn data_segment_bytes(spec: TopicSpec, max_bytes: usize) -> u64 {
        let config = IpcConfig::unique("t_budget").unwrap();
        let bytes = {
            let ipc = Ipc::with_config("budget", config.clone()).unwrap();
            let _publisher = ipc.image_publisher(spec, max_bytes).unwrap();
            let segments: Vec<u64> = std::fs::read_dir("/dev/shm")
                .unwrap()
                .map(|e| e.unwrap())
                .filter(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    name.starts_with(config.prefix()) && name.ends_with(".data")
                })
                .map(|e| e.metadata().unwrap().len())
                .collect();
            assert_eq!(segments.len(), 1, "{}: data segments {segments:?}", spec.name);
            segments[0]
        };
        config.remove_leftover_files().unwrap();
        bytes
    }

    #[test]
    fn sample_budget_follows_iceoryx2_formula() {
        // Ask iceoryx2 itself: when a publisher's maximum frame grows by Δ bytes, its data segment
        // grows by Δ per pre-allocated sample (per-sample headers and management stay the same).
        const DELTA: usize = 4096;
        let mut specs: Vec<TopicSpec> = IMAGE_TOPICS.to_vec();
        specs.extend(MESSAGE_TOPICS.iter().map(|(t, _)| *t));
        for spec in specs {
            let small = data_segment_bytes(spec, DELTA);
            let large = data_segment_bytes(spec, 2 * DELTA);
            let grown = (large - small) as usize;
            assert_eq!(grown % DELTA, 0, "{}: grew by {grown} B", spec.name);
            assert_eq!(
                grown / DELTA,
                spec.samples_per_publisher(),
                "{}: iceoryx2 pre-allocates {} samples, our formula says {}",
                spec.name,
                grown / DELTA,
                spec.samples_per_publisher()
            );
        }
        // 5 subscribers × (4 buffer + 2 borrowed) + 1 history + 2 loaned.
        assert_eq!(CAMERA_LEFT.samples_per_publisher(), 33);
    }

    #[test]
    fn memory_plan_covers_what_iceoryx2_allocates() {
        let limits = ImageLimits::for_mode(zed::Mode::Vga);
        for (name, planned) in shared_memory_plan(limits) {
            let Some(spec) = IMAGE_TOPICS.iter().find(|t| t.name == name) else { continue };
            let actual = data_segment_bytes(*spec, limits.max_payload_bytes(spec));
            assert!(actual as usize <= planned, "{name}: iceoryx2 {actual} B, plan {planned} B");
            assert!(
                actual as usize > planned * 9 / 10,
                "{name}: iceoryx2 {actual} B, plan {planned} B"
            );
        }
    }

    #[test]
    fn memory_plan_is_dominated_by_images() {
        let plan = shared_memory_plan(ImageLimits::default());
        let total: usize = plan.iter().map(|(_, b)| b).sum();
        let left = plan.iter().find(|(n, _)| *n == "camera/left").unwrap().1;
        assert!(left >= 33 * 1280 * 720 * 3);
        // HD720 with five image subscribers: ≈ 204 MiB, nearly all of it the two image topics.
        assert!(total < 256 << 20, "{total}");
        let vga: usize =
            shared_memory_plan(ImageLimits::for_mode(zed::Mode::Vga)).iter().map(|(_, b)| b).sum();
        assert!(vga < total / 2);
    }

    #[test]
    fn topic_names_are_unique() {
        let mut names: Vec<_> = MESSAGE_TOPICS.iter().map(|(t, _)| t.name).collect();
        names.extend(IMAGE_TOPICS.iter().map(|t| t.name));
        let n = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), n);
    }
}

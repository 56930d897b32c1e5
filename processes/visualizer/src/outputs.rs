//! The Foxglove side: one channel per forwarded topic, and the rules for when a sample is turned
//! into a message. A channel nobody is subscribed to costs nothing (no copy, no encoding), images
//! go out at most `image_hz` per stream, everything else goes out as it comes, every decision
//! included. Logging into a channel never blocks: the WebSocket server queues per client and drops
//! that client's oldest messages when its queue is full.

use std::marker::PhantomData;
use std::sync::Arc;
use std::time::Instant;

use foxglove::schemas::{FrameTransform, RawImage, SceneUpdate, Vector3};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Channel, ChannelBuilder, Context, RawChannel, Schema};
use ms3l_schemas::{
    BaseCmd, BaseState, Header, ImageEncoding, ImageHeader, PolicyDecision, SimTruth,
    TrainerStatus, UltrasonicRanges,
};
use ms3l_sim::Scene;

use crate::json::{
    BaseCmdJson, BaseStateJson, DecisionJson, JsonMessage, SimTruthJson, TrainerStatusJson,
    UltrasonicJson, schema_of,
};
use crate::map::{BASE_FRAME, WORLD_FRAME, robot_entity, scene_update, yaw_quaternion};
use crate::{DepthColourMap, RateLimiter, VisError, WallClock, image};

/// Foxglove topic names.
pub mod topic {
    /// `camera/left` as `foxglove.RawImage`.
    pub const CAMERA_LEFT: &str = "/camera/left";
    /// `camera/depth`, colour-mapped, as `foxglove.RawImage`.
    pub const CAMERA_DEPTH: &str = "/camera/depth";
    /// `sim/truth` as `foxglove.FrameTransform` world → base_link.
    pub const TF: &str = "/tf";
    /// The map and the robot body as `foxglove.SceneUpdate` (latched).
    pub const SCENE: &str = "/scene";
    /// `ultrasonic/ranges` (JSON).
    pub const ULTRASONIC: &str = "/ultrasonic";
    /// `policy/decision` (JSON).
    pub const DECISION: &str = "/policy/decision";
    /// `base/state` (JSON).
    pub const BASE_STATE: &str = "/base/state";
    /// `base/cmd` (JSON).
    pub const BASE_CMD: &str = "/base/cmd";
    /// `trainer/status` (JSON).
    pub const TRAINER_STATUS: &str = "/trainer/status";
    /// `sim/truth` (JSON).
    pub const SIM_TRUTH: &str = "/sim/truth";
}

/// What the visualizer is asked to do.
#[derive(Debug, Clone)]
pub struct Options {
    /// Most images per second per camera stream (≤ 0: every frame).
    pub image_hz: f64,
    /// How depth is coloured.
    pub depth: DepthColourMap,
}

impl Default for Options {
    fn default() -> Self {
        Self { image_hz: 10.0, depth: DepthColourMap::default() }
    }
}

/// A JSON channel of one message type.
struct JsonChannel<T> {
    raw: Arc<RawChannel>,
    _type: PhantomData<fn(&T)>,
}

impl<T: JsonMessage> JsonChannel<T> {
    fn new(ctx: &Arc<Context>, topic: &str) -> Result<Self, VisError> {
        let json_err = |source| VisError::Json { what: T::SCHEMA_NAME, source };
        let schema = serde_json::to_vec(&schema_of::<T>().map_err(json_err)?).map_err(json_err)?;
        let raw = ChannelBuilder::new(topic)
            .message_encoding("json")
            .schema(Schema::new(T::SCHEMA_NAME, "jsonschema", schema))
            .context(ctx)
            .build_raw()
            .map_err(|source| VisError::Channel { topic: topic.into(), source })?;
        Ok(Self { raw, _type: PhantomData })
    }

    /// Builds and sends the message only when someone is subscribed.
    fn log(&self, build: impl FnOnce() -> T) -> Result<bool, VisError> {
        if !self.raw.has_sinks() {
            return Ok(false);
        }
        let bytes = serde_json::to_vec(&build())
            .map_err(|source| VisError::Json { what: T::SCHEMA_NAME, source })?;
        self.raw.log(&bytes);
        Ok(true)
    }
}

/// What went out so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Images sent (both cameras).
    pub images: u64,
    /// Images not sent because of `image_hz`.
    pub images_rate_limited: u64,
    /// Other messages sent.
    pub messages: u64,
}

/// Every Foxglove channel of the visualizer and the state of its forwarding rules.
pub struct Outputs {
    left: Channel<RawImage>,
    depth: Channel<RawImage>,
    tf: Channel<FrameTransform>,
    scene: Arc<Channel<SceneUpdate>>,
    ultrasonic: JsonChannel<UltrasonicJson>,
    decision: JsonChannel<DecisionJson>,
    base_state: JsonChannel<BaseStateJson>,
    base_cmd: JsonChannel<BaseCmdJson>,
    trainer: JsonChannel<TrainerStatusJson>,
    truth: JsonChannel<SimTruthJson>,
    left_rate: RateLimiter,
    depth_rate: RateLimiter,
    colours: DepthColourMap,
    clock: WallClock,
    counts: Counts,
}

impl Outputs {
    /// Creates the channels in `ctx` (the context the WebSocket server serves).
    pub fn new(ctx: &Arc<Context>, options: Options) -> Result<Self, VisError> {
        let typed = |t: &str| ChannelBuilder::new(t).context(ctx);
        Ok(Self {
            left: typed(topic::CAMERA_LEFT).build(),
            depth: typed(topic::CAMERA_DEPTH).build(),
            tf: typed(topic::TF).build(),
            scene: Arc::new(typed(topic::SCENE).build()),
            ultrasonic: JsonChannel::new(ctx, topic::ULTRASONIC)?,
            decision: JsonChannel::new(ctx, topic::DECISION)?,
            base_state: JsonChannel::new(ctx, topic::BASE_STATE)?,
            base_cmd: JsonChannel::new(ctx, topic::BASE_CMD)?,
            trainer: JsonChannel::new(ctx, topic::TRAINER_STATUS)?,
            truth: JsonChannel::new(ctx, topic::SIM_TRUTH)?,
            left_rate: RateLimiter::new(options.image_hz),
            depth_rate: RateLimiter::new(options.image_hz),
            colours: options.depth,
            clock: WallClock::now(),
            counts: Counts::default(),
        })
    }

    /// What went out so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// The latched `/scene` content: the map of `scene` (if any) and the robot's body.
    pub fn latched_scene(&self, scene: Option<&Scene>) -> LatchedScene {
        let now = self.clock.timestamp(ms3l_ipc::monotonic_ns());
        let mut update = match scene {
            Some(s) => scene_update(s, now),
            None => SceneUpdate::default(),
        };
        update.entities.push(robot_entity(now));
        LatchedScene { channel: self.scene.clone(), update }
    }

    /// Whether an image at `now` goes out on `channel`: someone watches and the rate allows.
    fn image_due(
        channel: &Channel<RawImage>,
        rate: &mut RateLimiter,
        counts: &mut Counts,
        now: Instant,
    ) -> bool {
        if !channel.has_sinks() {
            return false;
        }
        let due = rate.admit(now);
        if !due {
            counts.images_rate_limited += 1;
        }
        due
    }

    /// A `camera/left` frame (any encoding, forwarded as it is). Returns whether it went out.
    pub fn left(
        &mut self,
        frame: &ImageHeader,
        pixels: &[u8],
        now: Instant,
    ) -> Result<bool, VisError> {
        if !Self::image_due(&self.left, &mut self.left_rate, &mut self.counts, now) {
            return Ok(false);
        }
        self.left.log(&image::raw_image(frame, pixels, &self.clock)?);
        self.counts.images += 1;
        Ok(true)
    }

    /// A `camera/depth` frame: `Depth32F` is colour-mapped, any other encoding goes out as it is.
    /// Returns whether it went out.
    pub fn depth(
        &mut self,
        frame: &ImageHeader,
        pixels: &[u8],
        now: Instant,
    ) -> Result<bool, VisError> {
        if !Self::image_due(&self.depth, &mut self.depth_rate, &mut self.counts, now) {
            return Ok(false);
        }
        let msg = if frame.encoding().ok() == Some(ImageEncoding::Depth32F) {
            let usable = pixels.len() / 4 * 4;
            match bytemuck::try_cast_slice::<u8, f32>(&pixels[..usable]) {
                Ok(depth) => image::depth_image(frame, depth, &self.colours, &self.clock)?,
                // Frames from shared memory are 64-byte aligned; only a caller's own buffer can be
                // misaligned, and then a copy is the price.
                Err(_) => {
                    let depth: Vec<f32> = pixels[..usable]
                        .chunks_exact(4)
                        .map(|b| f32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
                        .collect();
                    image::depth_image(frame, &depth, &self.colours, &self.clock)?
                }
            }
        } else {
            image::raw_image(frame, pixels, &self.clock)?
        };
        self.depth.log(&msg);
        self.counts.images += 1;
        Ok(true)
    }

    fn counted(&mut self, sent: bool) -> bool {
        self.counts.messages += sent as u64;
        sent
    }

    /// A `policy/decision` sample.
    pub fn decision(&mut self, h: &Header, d: &PolicyDecision) -> Result<bool, VisError> {
        let sent = self.decision.log(|| DecisionJson::new(h, d))?;
        Ok(self.counted(sent))
    }

    /// An `ultrasonic/ranges` sample.
    pub fn ultrasonic(&mut self, h: &Header, r: &UltrasonicRanges) -> Result<bool, VisError> {
        let sent = self.ultrasonic.log(|| UltrasonicJson::new(h, r))?;
        Ok(self.counted(sent))
    }

    /// A `base/state` sample.
    pub fn base_state(&mut self, h: &Header, s: &BaseState) -> Result<bool, VisError> {
        let sent = self.base_state.log(|| BaseStateJson::new(h, s))?;
        Ok(self.counted(sent))
    }

    /// A `base/cmd` sample.
    pub fn base_cmd(&mut self, h: &Header, c: &BaseCmd) -> Result<bool, VisError> {
        let sent = self.base_cmd.log(|| BaseCmdJson::new(h, c))?;
        Ok(self.counted(sent))
    }

    /// A `trainer/status` sample.
    pub fn trainer_status(&mut self, h: &Header, t: &TrainerStatus) -> Result<bool, VisError> {
        let sent = self.trainer.log(|| TrainerStatusJson::new(h, t))?;
        Ok(self.counted(sent))
    }

    /// A `sim/truth` sample: the transform world → base_link and the JSON.
    pub fn sim_truth(&mut self, h: &Header, t: &SimTruth) -> Result<bool, VisError> {
        let tf = self.tf.has_sinks();
        if tf {
            self.tf.log(&truth_transform(h, t, &self.clock));
        }
        let json = self.truth.log(|| SimTruthJson::new(h, t))?;
        Ok(self.counted(tf) | self.counted(json))
    }
}

/// The true pose as the transform world → base_link (the robot drives on the floor: z = 0).
pub fn truth_transform(h: &Header, t: &SimTruth, clock: &WallClock) -> FrameTransform {
    FrameTransform {
        timestamp: Some(clock.timestamp(h.stamp_ns)),
        parent_frame_id: WORLD_FRAME.into(),
        child_frame_id: BASE_FRAME.into(),
        translation: Some(Vector3 { x: t.x_m, y: t.y_m, z: 0.0 }),
        rotation: Some(yaw_quaternion(t.theta_rad)),
    }
}

/// The `/scene` message, sent to each client as it subscribes (a client that connects late still
/// gets the map, which is published only once). Install it as the server's listener.
pub struct LatchedScene {
    channel: Arc<Channel<SceneUpdate>>,
    update: SceneUpdate,
}

impl LatchedScene {
    /// The message every subscriber gets.
    pub fn update(&self) -> &SceneUpdate {
        &self.update
    }
}

impl ServerListener for LatchedScene {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        // The SDK registers the subscription before calling back, so this reaches the client;
        // only that client gets it, the others already have it.
        if channel.id() == self.channel.id() {
            self.channel.log_to_sink(&self.update, client.sink_id());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_is_built_for_channels_nobody_watches() {
        let ctx = Context::new();
        let mut out = Outputs::new(&ctx, Options::default()).unwrap();
        let frame = ImageHeader::packed(Header::default(), 2, 2, ImageEncoding::Rgb8);
        // Even a malformed frame is no error when nobody looks: it is never read.
        assert!(!out.left(&frame, &[], Instant::now()).unwrap());
        assert!(!out.depth(&frame, &[], Instant::now()).unwrap());
        assert!(!out.decision(&Header::default(), &PolicyDecision::default()).unwrap());
        assert!(!out.sim_truth(&Header::default(), &SimTruth::default()).unwrap());
        assert_eq!(out.counts(), Counts::default());
    }

    #[test]
    fn channels_have_the_advertised_topics_and_schemas() {
        let ctx = Context::new();
        let out = Outputs::new(&ctx, Options::default()).unwrap();
        assert_eq!(out.left.topic(), topic::CAMERA_LEFT);
        assert_eq!(out.left.schema().unwrap().name, "foxglove.RawImage");
        assert_eq!(out.tf.schema().unwrap().name, "foxglove.FrameTransform");
        assert_eq!(out.scene.schema().unwrap().name, "foxglove.SceneUpdate");
        let decision = out.decision.raw.schema().unwrap();
        assert_eq!(decision.name, "ms3l.PolicyDecision");
        assert_eq!(decision.encoding, "jsonschema");
        assert_eq!(out.decision.raw.message_encoding(), "json");
        let schema: serde_json::Value = serde_json::from_slice(&decision.data).unwrap();
        assert!(schema["properties"]["executed"]["properties"]["omega_radps"].is_object());
    }

    #[test]
    fn truth_is_a_transform_from_world_to_base_link() {
        let t = SimTruth {
            x_m: 3.0,
            y_m: -1.0,
            theta_rad: std::f64::consts::FRAC_PI_2,
            ..SimTruth::default()
        };
        let tf = truth_transform(
            &Header { stamp_ns: 7, ..Header::default() },
            &t,
            &WallClock::with_offset(0),
        );
        assert_eq!(
            (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
            ("world", "base_link")
        );
        let p = tf.translation.unwrap();
        assert_eq!((p.x, p.y, p.z), (3.0, -1.0, 0.0));
        let q = tf.rotation.unwrap();
        assert!((q.z - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert_eq!(tf.timestamp.unwrap().total_nanos(), 7);
    }

    #[test]
    fn latched_scene_always_has_the_robot() {
        let ctx = Context::new();
        let out = Outputs::new(&ctx, Options::default()).unwrap();
        let latched = out.latched_scene(None);
        assert_eq!(latched.update().entities.len(), 1);
        assert_eq!(latched.update().entities[0].id, "robot");
    }
}

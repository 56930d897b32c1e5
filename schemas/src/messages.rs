//! Every message of the pipeline (the topic table is in ARCHITECTURE.md). All types are `#[repr(C)]`, `Pod` (no implicit padding, any bit
//! pattern valid) and `ZeroCopySend`, so they live in iceoryx2 shared memory as they are. Enum-like
//! fields are stored as integers and read through checked accessors, because a value coming from
//! another process must never be transmuted into a Rust enum.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::SchemaError;

/// Declares a `u8`/`u32`-backed enum with a checked conversion from the raw value.
macro_rules! wire_enum {
    ($(#[$meta:meta])* $name:ident : $repr:ty { $($(#[$vmeta:meta])* $variant:ident = $value:expr),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr($repr)]
        pub enum $name { $($(#[$vmeta])* $variant = $value),+ }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// Converts the raw wire value; `field` names the field for the error message.
            pub fn from_raw(raw: $repr, field: &'static str) -> Result<Self, SchemaError> {
                match raw {
                    $($value => Ok($name::$variant),)+
                    other => Err(SchemaError::InvalidEnum { field, value: other as u64 }),
                }
            }

            /// The value stored on the wire.
            pub const fn raw(self) -> $repr { self as $repr }

            /// The variant's name, for logs and reports.
            pub const fn name(self) -> &'static str {
                match self { $($name::$variant => stringify!($variant)),+ }
            }
        }
    };
}

/// Header of every sample. Stamps are `CLOCK_MONOTONIC` nanoseconds taken where the data was born
/// (frame exposure, serial byte arrival), so they are comparable across processes on one host.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::Header")]
#[repr(C)]
pub struct Header {
    /// Birth time of this sample's data (CLOCK_MONOTONIC, ns).
    pub stamp_ns: u64,
    /// Per-publisher sequence number, +1 per sample; gaps are drops.
    pub seq: u64,
    /// Birth time of the camera frame this sample derives from (valid when `HAS_FRAME`).
    pub frame_stamp_ns: u64,
    /// Sequence number of that camera frame (valid when `HAS_FRAME`).
    pub frame_seq: u64,
    /// Simulated time (ns since the episode started; valid when `SIMULATED`).
    pub sim_time_ns: u64,
    /// `Header::HAS_FRAME | Header::SIMULATED`.
    pub flags: u32,
    /// Zero; keeps the layout free of implicit padding.
    pub _reserved: u32,
}

impl Header {
    /// `frame_seq`/`frame_stamp_ns` refer to a source camera frame.
    pub const HAS_FRAME: u32 = 1 << 0;
    /// The data comes from the simulator; `sim_time_ns` is set.
    pub const SIMULATED: u32 = 1 << 1;

    /// The source frame `(seq, stamp_ns)`, if this sample derives from one.
    pub fn source_frame(&self) -> Option<(u64, u64)> {
        (self.flags & Self::HAS_FRAME != 0).then_some((self.frame_seq, self.frame_stamp_ns))
    }

    /// Marks this sample as derived from the frame with `header` (a camera header).
    pub fn derive_from_frame(&mut self, frame: &Header) {
        self.frame_seq = frame.seq;
        self.frame_stamp_ns = frame.stamp_ns;
        self.flags |= Self::HAS_FRAME;
        if frame.flags & Self::SIMULATED != 0 {
            self.sim_time_ns = frame.sim_time_ns;
            self.flags |= Self::SIMULATED;
        }
    }

    /// Simulated time of the data, if it comes from the simulator.
    pub fn sim_time_ns(&self) -> Option<u64> {
        (self.flags & Self::SIMULATED != 0).then_some(self.sim_time_ns)
    }
}

wire_enum! {
    /// Pixel encoding of an image payload.
    ImageEncoding: u32 {
        /// 3 bytes per pixel, R G B.
        Rgb8 = 1,
        /// 3 bytes per pixel, B G R (OpenCV's order).
        Bgr8 = 2,
        /// 1 byte per pixel.
        Mono8 = 3,
        /// 4 bytes per pixel: depth in metres as f32, NaN = invalid.
        Depth32F = 4,
    }
}

impl ImageEncoding {
    /// Bytes one pixel takes.
    pub const fn bytes_per_pixel(self) -> u32 {
        match self {
            ImageEncoding::Rgb8 | ImageEncoding::Bgr8 => 3,
            ImageEncoding::Mono8 => 1,
            ImageEncoding::Depth32F => 4,
        }
    }
}

/// User header of image topics (`camera/left`, `camera/depth`); the pixels are the `[u8]` payload,
/// `height` rows of `stride_bytes` each.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::ImageHeader")]
#[repr(C)]
pub struct ImageHeader {
    /// Stamps and sequence number of the frame.
    pub header: Header,
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Bytes from the start of one row to the next (≥ width · bytes per pixel).
    pub stride_bytes: u32,
    /// `ImageEncoding` as its raw value.
    pub encoding: u32,
}

impl ImageHeader {
    /// A tightly packed image (stride = width · bytes per pixel).
    pub fn packed(header: Header, width: u32, height: u32, encoding: ImageEncoding) -> Self {
        Self {
            header,
            width,
            height,
            stride_bytes: width * encoding.bytes_per_pixel(),
            encoding: encoding.raw(),
        }
    }

    /// The pixel encoding, checked.
    pub fn encoding(&self) -> Result<ImageEncoding, SchemaError> {
        ImageEncoding::from_raw(self.encoding, "ImageHeader.encoding")
    }

    /// Bytes of pixel data this header describes.
    pub fn payload_bytes(&self) -> usize {
        self.stride_bytes as usize * self.height as usize
    }

    /// Checks that the header is self-consistent and fits a payload of `available` bytes.
    pub fn validate(&self, available: usize) -> Result<ImageEncoding, SchemaError> {
        let encoding = self.encoding()?;
        let min_stride = self.width as u64 * encoding.bytes_per_pixel() as u64;
        if (self.stride_bytes as u64) < min_stride {
            return Err(SchemaError::BadImage(format!(
                "stride {} B is smaller than width {} × {} B",
                self.stride_bytes,
                self.width,
                encoding.bytes_per_pixel()
            )));
        }
        if encoding == ImageEncoding::Depth32F && !self.stride_bytes.is_multiple_of(4) {
            return Err(SchemaError::BadImage(format!(
                "depth stride {} B is not a multiple of 4",
                self.stride_bytes
            )));
        }
        if self.payload_bytes() > available {
            return Err(SchemaError::BadImage(format!(
                "{}×{} image with stride {} needs {} B, payload has {} B",
                self.width,
                self.height,
                self.stride_bytes,
                self.payload_bytes(),
                available
            )));
        }
        Ok(encoding)
    }
}

wire_enum! {
    /// State of one ultrasonic reading.
    RangeStatus: u8 {
        /// A valid echo; the range is in [0.05, 4.0] m.
        Ok = 0,
        /// Nothing within range, or the echo was lost at steep incidence.
        NoEcho = 1,
        /// The sensor did not answer or sent garbage.
        Fault = 2,
    }
}

/// `ultrasonic/ranges`: the two front sonars.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::UltrasonicRanges")]
#[repr(C)]
pub struct UltrasonicRanges {
    /// Front-left range (m); NaN unless `left_status` is Ok.
    pub left_m: f32,
    /// Front-right range (m); NaN unless `right_status` is Ok.
    pub right_m: f32,
    /// `RangeStatus` of the left sensor.
    pub left_status: u8,
    /// `RangeStatus` of the right sensor.
    pub right_status: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 6],
}

impl UltrasonicRanges {
    /// The left range (m): `None` for no echo or a fault; an error for an invalid status.
    pub fn left(&self) -> Result<Option<f32>, SchemaError> {
        Ok(match RangeStatus::from_raw(self.left_status, "UltrasonicRanges.left_status")? {
            RangeStatus::Ok => Some(self.left_m),
            _ => None,
        })
    }

    /// The right range (m): `None` for no echo or a fault; an error for an invalid status.
    pub fn right(&self) -> Result<Option<f32>, SchemaError> {
        Ok(match RangeStatus::from_raw(self.right_status, "UltrasonicRanges.right_status")? {
            RangeStatus::Ok => Some(self.right_m),
            _ => None,
        })
    }
}

wire_enum! {
    /// Open Interface mode (packet 35).
    OiMode: u8 {
        /// Listens only for Start (after power-on, a reset or Stop).
        Off = 0,
        /// Sensors readable, actuators not commandable; sleeps after 5 min idle.
        Passive = 1,
        /// Drivable; a cliff, a wheel drop or the charger stops the motors and reverts to Passive.
        Safe = 2,
        /// Drivable with the cliff, wheel-drop and charger safety disabled.
        Full = 3,
    }
}

/// `base/state`: odometry, safety sensors and battery of the Create 2.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::BaseState")]
#[repr(C)]
pub struct BaseState {
    /// Odometry x in the start frame (m).
    pub x_m: f64,
    /// Odometry y in the start frame (m).
    pub y_m: f64,
    /// Odometry heading relative to the start (rad, CCW positive).
    pub theta_rad: f64,
    /// Measured forward speed (m/s).
    pub v_mps: f32,
    /// Measured turn rate (rad/s, CCW positive).
    pub omega_radps: f32,
    /// Raw left wheel encoder count (packet 43, wraps at 2¹⁶).
    pub left_encoder_counts: u16,
    /// Raw right wheel encoder count (packet 44, wraps at 2¹⁶).
    pub right_encoder_counts: u16,
    /// Last requested left wheel speed (mm/s, packet 42).
    pub requested_left_mmps: i16,
    /// Last requested right wheel speed (mm/s, packet 41).
    pub requested_right_mmps: i16,
    /// Battery voltage (mV).
    pub battery_mv: u16,
    /// Battery charge (mAh).
    pub battery_charge_mah: u16,
    /// Battery capacity (mAh).
    pub battery_capacity_mah: u16,
    /// Battery current (mA, negative = discharging).
    pub battery_current_ma: i16,
    /// Battery temperature (°C).
    pub battery_temp_c: i8,
    /// Packet 21: 0 not charging … 5 fault.
    pub charging_state: u8,
    /// `OiMode` raw value.
    pub oi_mode: u8,
    /// `BaseState::BUMP_LEFT | BUMP_RIGHT`.
    pub bumpers: u8,
    /// `BaseState::WHEEL_DROP_LEFT | WHEEL_DROP_RIGHT`.
    pub wheel_drops: u8,
    /// `CLIFF_LEFT | CLIFF_FRONT_LEFT | CLIFF_FRONT_RIGHT | CLIFF_RIGHT`.
    pub cliffs: u8,
    /// Light bumper bits (packet 45): bit0 left … bit5 right.
    pub light_bumper: u8,
    /// Packet 58: bit0 forward progress, bit1 caster dirty.
    pub stasis: u8,
}

impl BaseState {
    /// `bumpers` bit: the right bumper switch is pressed.
    pub const BUMP_RIGHT: u8 = 1 << 0;
    /// `bumpers` bit: the left bumper switch is pressed.
    pub const BUMP_LEFT: u8 = 1 << 1;
    /// `wheel_drops` bit: the right wheel hangs down.
    pub const WHEEL_DROP_RIGHT: u8 = 1 << 0;
    /// `wheel_drops` bit: the left wheel hangs down.
    pub const WHEEL_DROP_LEFT: u8 = 1 << 1;
    /// `cliffs` bit: the left cliff sensor sees no floor.
    pub const CLIFF_LEFT: u8 = 1 << 0;
    /// `cliffs` bit: the front-left cliff sensor sees no floor.
    pub const CLIFF_FRONT_LEFT: u8 = 1 << 1;
    /// `cliffs` bit: the front-right cliff sensor sees no floor.
    pub const CLIFF_FRONT_RIGHT: u8 = 1 << 2;
    /// `cliffs` bit: the right cliff sensor sees no floor.
    pub const CLIFF_RIGHT: u8 = 1 << 3;

    /// The OI mode, checked.
    pub fn oi_mode(&self) -> Result<OiMode, SchemaError> {
        OiMode::from_raw(self.oi_mode, "BaseState.oi_mode")
    }

    /// Either bumper switch is pressed.
    pub fn bumped(&self) -> bool {
        self.bumpers != 0
    }
}

wire_enum! {
    /// Who produced the command the base executes.
    CommandSource: u8 {
        /// Zero velocity by decision (timeout, shutdown, e-stop). Zeroed memory reads as Stop.
        Stop = 0,
        /// The human (gamepad, or the simulated expert).
        Human = 1,
        /// The sensor policy π_s.
        Sensor = 2,
        /// The navigation network π_θn.
        Nav = 3,
        /// A recovery manoeuvre (backing off a bump).
        Recovery = 4,
    }
}

wire_enum! {
    /// Where the training label of a recorded frame comes from (`PolicyDecision::label_source`).
    LabelOrigin: u8 {
        /// No label: the frame is not recorded.
        None = 0,
        /// The human (gamepad or the simulated operator): demonstrations, DAgger, take-over.
        Human = 1,
        /// The sensor policy π_s: self-supervised samples.
        Sensor = 2,
    }
}

/// `base/cmd`: the velocity the base must execute. The header's source frame names the camera frame
/// the decision was made on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::BaseCmd")]
#[repr(C)]
pub struct BaseCmd {
    /// Forward speed (m/s).
    pub linear_mps: f32,
    /// Turn rate (rad/s, CCW positive).
    pub angular_radps: f32,
    /// `CommandSource` raw value.
    pub source: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 7],
}

impl BaseCmd {
    /// A command of `linear_mps` (m/s) and `angular_radps` (rad/s, CCW) from `source`.
    pub fn new(linear_mps: f32, angular_radps: f32, source: CommandSource) -> Self {
        Self { linear_mps, angular_radps, source: source.raw(), _pad: [0; 7] }
    }

    /// Who produced the command, checked.
    pub fn source(&self) -> Result<CommandSource, SchemaError> {
        CommandSource::from_raw(self.source, "BaseCmd.source")
    }
}

/// `teleop/cmd`: stick values from the gamepad or the simulated expert.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::TeleopCmd")]
#[repr(C)]
pub struct TeleopCmd {
    /// Forward stick, normalised to [-1, 1] (1 = 0.5 m/s).
    pub linear: f32,
    /// Turn stick, normalised to [-1, 1] (1 = 4.25 rad/s CCW).
    pub angular: f32,
    /// `TeleopCmd::BUTTON_*` bits.
    pub buttons: u32,
    /// 1 while the dead-man button is held; motion commands are ignored otherwise.
    pub deadman: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 3],
}

impl TeleopCmd {
    /// `buttons` bit: the record button is pressed.
    pub const BUTTON_RECORD: u32 = 1 << 0;
    /// `buttons` bit: the next-mode button is pressed (cycles the control mode).
    pub const BUTTON_MODE_NEXT: u32 = 1 << 1;
    /// `buttons` bit: the emergency-stop button is pressed (the base must stop).
    pub const BUTTON_ESTOP: u32 = 1 << 2;
    /// `buttons` bit: the take-over button is held (the human's sticks override the policy).
    pub const BUTTON_TAKEOVER: u32 = 1 << 3;

    /// The dead-man button is held, so motion commands count.
    pub fn deadman_held(&self) -> bool {
        self.deadman != 0
    }
}

wire_enum! {
    /// Control mode of the inference process (the control step).
    ControlMode: u8 {
        /// The human drives (π_h); frames are recorded as demonstrations.
        Teleop = 0,
        /// π_θn drives; π_θr decides what to record, labelled by π_s.
        SelfSupervised = 1,
        /// π_θn drives; nothing is recorded.
        Autonomous = 2,
        /// The sensor policy π_s drives (baseline).
        Sensor = 3,
        /// π_θn drives while the human's commands are recorded as labels.
        Dagger = 4,
    }
}

impl ControlMode {
    /// The mode's name on the command line and in datasets: `teleop`, `self_supervised`,
    /// `autonomous`, `sensor`, `dagger`.
    pub const fn as_str(self) -> &'static str {
        match self {
            ControlMode::Teleop => "teleop",
            ControlMode::SelfSupervised => "self_supervised",
            ControlMode::Autonomous => "autonomous",
            ControlMode::Sensor => "sensor",
            ControlMode::Dagger => "dagger",
        }
    }
}

impl std::fmt::Display for ControlMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for ControlMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        ControlMode::ALL.iter().copied().find(|m| m.as_str() == s).ok_or_else(|| {
            format!("unknown mode {s:?} (teleop, self_supervised, autonomous, sensor, dagger)")
        })
    }
}

wire_enum! {
    /// Where the sensor policy π_s's state machine is after a decision (`PolicyDecision::sensor_state`).
    SensorState: u8 {
        /// Depth trusted, nothing near: cruise.
        DepthForward = 0,
        /// Depth trusted, obstacle: turning left (CCW).
        DepthTurnLeft = 1,
        /// Depth trusted, obstacle: turning right (CW).
        DepthTurnRight = 2,
        /// Depth distrusted, sonars clear: cruise.
        SonarForward = 3,
        /// Depth distrusted, right sonar near: turning left.
        SonarTurnLeft = 4,
        /// Depth distrusted, left sonar near: turning right.
        SonarTurnRight = 5,
        /// Depth distrusted, both sonars near: backing up.
        SonarBackUp = 6,
    }
}

wire_enum! {
    /// Why π_s decided what it did (`PolicyDecision::sensor_reason`).
    SensorReason: u8 {
        /// Depth trusted and nothing near: no avoidance.
        Clear = 0,
        /// The middle part is near.
        MiddleNear = 1,
        /// A side part is near (code rules).
        SideNear = 2,
        /// Too few valid pixels after rejection.
        DepthUntrusted = 3,
    }
}

/// `policy/decision`: what every policy said about one frame and what was executed. Actions are
/// normalised (v/0.5 m/s, ω/4.25 rad/s). The header's source frame is the frame decided on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::PolicyDecision")]
#[repr(C)]
pub struct PolicyDecision {
    /// π_θn linear output (valid when `HAS_NAV`).
    pub nav_v: f32,
    /// π_θn angular output (valid when `HAS_NAV`).
    pub nav_omega: f32,
    /// π_s linear output.
    pub sensor_v: f32,
    /// π_s angular output.
    pub sensor_omega: f32,
    /// π_h linear (valid when `HAS_HUMAN`).
    pub human_v: f32,
    /// π_h angular (valid when `HAS_HUMAN`).
    pub human_omega: f32,
    /// Linear part of the command sent to the base.
    pub executed_v: f32,
    /// Angular part of the command sent to the base.
    pub executed_omega: f32,
    /// π_θr output: probability that this frame is worth recording.
    pub p_record: f32,
    /// Deviation e = γ‖π_n − π_h‖² + (1 − γ)‖π_n − π_s‖².
    pub deviation: f32,
    /// Time spent preparing the image (µs).
    pub preprocess_us: f32,
    /// Time spent in the network (µs).
    pub nav_us: f32,
    /// Time spent in the sensor FSM (µs).
    pub sensor_us: f32,
    /// Time of the whole control step (µs).
    pub total_us: f32,
    /// From the camera frame's stamp to inference taking it (µs): transport and wake-up.
    pub wake_us: f32,
    /// Waiting for that frame's depth map (µs).
    pub join_us: f32,
    /// Linear part of the training label the frame was recorded with (valid when `RECORDED`).
    pub label_v: f32,
    /// Angular part of that label (valid when `RECORDED`).
    pub label_omega: f32,
    /// `ModelAnnounce::version` of the networks that ran (0 = none loaded, or the weights given at
    /// start-up without an announcement).
    pub model_version: u32,
    /// Left sonar range the step saw (m); NaN = no echo, fault or no fresh reading.
    pub sonar_left_m: f32,
    /// Right sonar range the step saw (m); NaN as for the left.
    pub sonar_right_m: f32,
    /// `SensorState` raw value: the sensor FSM's state.
    pub sensor_state: u8,
    /// `SensorReason` raw value: why the sensor FSM decided.
    pub sensor_reason: u8,
    /// `ControlMode` raw value.
    pub mode: u8,
    /// `CommandSource` raw value of the executed command.
    pub executed_source: u8,
    /// `PolicyDecision::HAS_NAV | HAS_HUMAN | RECORDED | EPSILON | HUMAN_EXTERNAL`.
    pub flags: u8,
    /// `LabelOrigin` raw value: where the label comes from (`None` unless `RECORDED`).
    pub label_source: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 2],
}

impl PolicyDecision {
    /// `nav_v`/`nav_omega` hold a network output.
    pub const HAS_NAV: u8 = 1 << 0;
    /// `human_v`/`human_omega` hold the human's command.
    pub const HAS_HUMAN: u8 = 1 << 1;
    /// The frame was kept for the dataset.
    pub const RECORDED: u8 = 1 << 2;
    /// The deviation label ε = [e > τ] is 1.
    pub const EPSILON: u8 = 1 << 3;
    /// `human_v`/`human_omega` came from the external tele-op source (ROS 2's `/cmd_vel`), not
    /// the gamepad.
    pub const HUMAN_EXTERNAL: u8 = 1 << 4;

    /// The control mode, checked.
    pub fn mode(&self) -> Result<ControlMode, SchemaError> {
        ControlMode::from_raw(self.mode, "PolicyDecision.mode")
    }

    /// The sensor FSM's state, checked.
    pub fn sensor_state(&self) -> Result<SensorState, SchemaError> {
        SensorState::from_raw(self.sensor_state, "PolicyDecision.sensor_state")
    }

    /// The sensor FSM's reason, checked.
    pub fn sensor_reason(&self) -> Result<SensorReason, SchemaError> {
        SensorReason::from_raw(self.sensor_reason, "PolicyDecision.sensor_reason")
    }

    /// Where the recorded label comes from, checked.
    pub fn label_source(&self) -> Result<LabelOrigin, SchemaError> {
        LabelOrigin::from_raw(self.label_source, "PolicyDecision.label_source")
    }

    /// The label the frame was recorded with, `None` when it was not recorded.
    pub fn label(&self) -> Option<[f32; 2]> {
        (self.flags & Self::RECORDED != 0).then_some([self.label_v, self.label_omega])
    }

    /// The sonar ranges the step saw, `None` where there was no reading.
    pub fn sonar(&self) -> (Option<f32>, Option<f32>) {
        let some = |m: f32| (!m.is_nan()).then_some(m);
        (some(self.sonar_left_m), some(self.sonar_right_m))
    }

    /// Who produced the executed command, checked.
    pub fn executed_source(&self) -> Result<CommandSource, SchemaError> {
        CommandSource::from_raw(self.executed_source, "PolicyDecision.executed_source")
    }
}

/// A NUL-padded UTF-8 path of at most 255 bytes, for file names inside messages.
#[derive(Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::FixedPath")]
#[repr(C)]
pub struct FixedPath {
    /// The UTF-8 bytes, then NULs to the end.
    pub bytes: [u8; FixedPath::CAPACITY],
}

impl FixedPath {
    /// Size of the buffer; a path holds at most one byte less.
    pub const CAPACITY: usize = 256;

    /// `text` stored in place; an error when it is 256 bytes or longer or contains a NUL.
    pub fn new(text: &str) -> Result<Self, SchemaError> {
        if text.len() >= Self::CAPACITY || text.as_bytes().contains(&0) {
            return Err(SchemaError::PathTooLong { len: text.len(), max: Self::CAPACITY - 1 });
        }
        let mut bytes = [0u8; Self::CAPACITY];
        bytes[..text.len()].copy_from_slice(text.as_bytes());
        Ok(Self { bytes })
    }

    /// The path up to the first NUL; an error when it is not UTF-8.
    pub fn as_str(&self) -> Result<&str, SchemaError> {
        let len = self.bytes.iter().position(|&b| b == 0).unwrap_or(Self::CAPACITY);
        std::str::from_utf8(&self.bytes[..len]).map_err(|_| SchemaError::NotUtf8)
    }
}

impl Default for FixedPath {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl std::fmt::Debug for FixedPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.as_str() {
            Ok(s) => write!(f, "{s:?}"),
            Err(_) => write!(f, "<invalid utf-8>"),
        }
    }
}

/// `policy/model`: the trainer wrote new weights; inference reloads them between frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::ModelAnnounce")]
#[repr(C)]
pub struct ModelAnnounce {
    /// Monotonic model version (+1 per publication).
    pub version: u64,
    /// MS3L iteration that produced the weights (0 = pre-training on human data).
    pub iteration: u32,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: u32,
    /// Navigation network checkpoint (safetensors).
    pub nav_path: FixedPath,
    /// Recording head checkpoint (safetensors).
    pub record_path: FixedPath,
}

wire_enum! {
    /// What the trainer is doing.
    TrainerPhase: u8 {
        /// Waiting for data.
        Idle = 0,
        /// Reading the aggregated datasets.
        LoadingData = 1,
        /// Training the navigation network π_θn.
        TrainingNav = 2,
        /// Training the recording head π_θr.
        TrainingRecord = 3,
        /// Writing the checkpoints.
        Saving = 4,
        /// The last training produced no model (diverged, learned nothing, no data): the active
        /// model stays; see the trainer's log.
        Failed = 5,
    }
}

/// `trainer/status`: progress of the background trainer.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::TrainerStatus")]
#[repr(C)]
pub struct TrainerStatus {
    /// MS3L iteration being trained (0 = pre-training on human data).
    pub iteration: u32,
    /// Current epoch of the phase (0-based).
    pub epoch: u32,
    /// Epochs the phase runs at most.
    pub epochs: u32,
    /// `TrainerPhase` raw value.
    pub phase: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 3],
    /// Fraction of the current phase done, in [0, 1].
    pub progress: f32,
    /// Mean training loss of the last epoch.
    pub train_loss: f32,
    /// Validation loss of the last epoch.
    pub val_loss: f32,
    /// Binary cross-entropy of the recording head.
    pub record_loss: f32,
    /// The newest announced model's skill ratio on the run's held-out set: its MSE over that of
    /// always answering the training data's mean label (1: it learned nothing that carries over
    /// to frames no training saw; 0: perfect), each part weighing the same; carried through the
    /// next training's progress. NaN until a model was scored, or without a held-out set.
    pub heldout_skill: f32,
    /// The same on ω alone.
    pub heldout_omega_skill: f32,
    /// Training samples in the aggregated dataset.
    pub samples: u64,
}

impl Default for TrainerStatus {
    /// Nothing trained yet: zeros, and no held-out score.
    fn default() -> Self {
        Self {
            iteration: 0,
            epoch: 0,
            epochs: 0,
            phase: 0,
            _pad: [0; 3],
            progress: 0.0,
            train_loss: 0.0,
            val_loss: 0.0,
            record_loss: 0.0,
            heldout_skill: f32::NAN,
            heldout_omega_skill: f32::NAN,
            samples: 0,
        }
    }
}

impl TrainerStatus {
    /// The phase, checked.
    pub fn phase(&self) -> Result<TrainerPhase, SchemaError> {
        TrainerPhase::from_raw(self.phase, "TrainerStatus.phase")
    }
}

/// `sim/truth`: ground truth from the simulator, for evaluation only.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::SimTruth")]
#[repr(C)]
pub struct SimTruth {
    /// True x in the scene frame (m).
    pub x_m: f64,
    /// True y in the scene frame (m).
    pub y_m: f64,
    /// True heading in the scene frame (rad, CCW from +x).
    pub theta_rad: f64,
    /// Odometry path length since the episode started (m).
    pub travelled_m: f64,
    /// True forward speed (m/s).
    pub v_mps: f32,
    /// True turn rate (rad/s, CCW positive).
    pub omega_radps: f32,
    /// Collisions since the episode started.
    pub collisions: u32,
    /// 1 while the robot touches an obstacle or a pedestrian.
    pub in_collision: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 3],
    /// `RunControl::episode` of the episode this truth belongs to (0 before any).
    pub episode: u32,
    /// Time the frame took to render, colour and depth (µs): before the camera frame's stamp,
    /// which is taken when rendering ends (the moment a camera would deliver it).
    pub render_us: u32,
}

wire_enum! {
    /// What a `run/control` message asks of the process set.
    RunCommand: u8 {
        /// Switch the control mode (inference) and what the simulated operator does; no episode
        /// boundary.
        SetMode = 0,
        /// A new episode starts: the simulator resets to `seed`/`direction`, inference switches to
        /// `mode`, the recorder opens an episode file in `dataset` (when it is not empty).
        EpisodeStart = 1,
        /// The episode ends: the simulator holds still, the recorder closes the episode file and
        /// reports it on `recorder/status`.
        EpisodeStop = 2,
        /// The datasets of `iteration` are complete: the trainer trains on them.
        DatasetClosed = 3,
    }
}

/// `run/control`: the executor of a protocol (or an operator's tool) switching phases. Every
/// process of the set reads the commands that concern it; nobody polls files or sleeps for a phase.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::RunControl")]
#[repr(C)]
pub struct RunControl {
    /// Episode seed (simulator: pedestrians, start jitter, noise).
    pub seed: u64,
    /// MS3L iteration the command belongs to (0 = pre-training).
    pub iteration: u32,
    /// Episode number within the run (+1 per `EpisodeStart`).
    pub episode: u32,
    /// Episode length the executor intends (frames; 0 = until `EpisodeStop`).
    pub frames: u64,
    /// `RunCommand` raw value.
    pub command: u8,
    /// `ControlMode` raw value.
    pub mode: u8,
    /// Route direction in simulation: 0 = normal, 1 = reverse (the recording data D_r).
    pub reverse: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 5],
    /// Dataset folder of the episode (`EpisodeStart`: empty = do not record) or of the iteration
    /// (`DatasetClosed`).
    pub dataset: FixedPath,
}

impl RunControl {
    /// The command, checked.
    pub fn command(&self) -> Result<RunCommand, SchemaError> {
        RunCommand::from_raw(self.command, "RunControl.command")
    }

    /// The mode, checked.
    pub fn mode(&self) -> Result<ControlMode, SchemaError> {
        ControlMode::from_raw(self.mode, "RunControl.mode")
    }
}

wire_enum! {
    /// What the recorder is doing.
    RecorderState: u8 {
        /// No episode open.
        Idle = 0,
        /// An episode file is open and frames are being written.
        Recording = 1,
        /// The episode `episode` was closed and is in its dataset's index.
        Closed = 2,
        /// The last episode could not be written (see the recorder's log).
        Failed = 3,
        /// The last episode stopped because its disk is full: what was synced stays readable,
        /// the set goes on, and the next episode tries again.
        DiskFull = 4,
    }
}

/// `recorder/status`: what the recorder wrote; an executor waits for `Closed` before training.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::RecorderStatus")]
#[repr(C)]
pub struct RecorderStatus {
    /// Frames written into the current (or just closed) episode.
    pub frames_written: u64,
    /// Decisions seen in the episode (recorded or not).
    pub decisions: u64,
    /// Recorded decisions whose frame was gone before it could be written.
    pub frames_missed: u64,
    /// Samples lost on `camera/left`, `camera/depth` and `policy/decision` (publisher overran).
    pub dropped: [u64; 3],
    /// Episode number (as in `RunControl::episode`).
    pub episode: u32,
    /// `RecorderState` raw value.
    pub state: u8,
    /// Zero; keeps the layout free of implicit padding.
    pub _pad: [u8; 3],
    /// The episode file.
    pub path: FixedPath,
}

impl RecorderStatus {
    /// The state, checked.
    pub fn state(&self) -> Result<RecorderState, SchemaError> {
        RecorderState::from_raw(self.state, "RecorderStatus.state")
    }
}

/// `health/heartbeat`: a process's main loop is turning. Every process of a launch publishes one
/// at least every [`Heartbeat::PERIOD_MS`] from the loop that does its work (not from a thread of
/// its own, so a deadlocked or stopped loop goes silent), and the launcher kills and restarts one
/// that stays silent past its `heartbeat` timeout. Independent of the data a process publishes:
/// a driver whose device is unplugged, or an inference process waiting for a camera, still beats.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("ms3l::Heartbeat")]
#[repr(C)]
pub struct Heartbeat {
    /// The publishing process (`getpid`): how the launcher tells its children apart.
    pub pid: u32,
    /// Beats sent by this process so far (from 0).
    pub beat: u32,
}

impl Heartbeat {
    /// The longest a process waits between two beats (ms).
    pub const PERIOD_MS: u64 = 100;
}

// Layout is part of the wire format: a change here must be deliberate.
macro_rules! assert_layout {
    ($($ty:ty => ($size:expr, $align:expr)),+ $(,)?) => {
        $(const _: () = {
            assert!(core::mem::size_of::<$ty>() == $size);
            assert!(core::mem::align_of::<$ty>() == $align);
        };)+
    };
}

assert_layout! {
    Header => (48, 8),
    ImageHeader => (64, 8),
    UltrasonicRanges => (16, 4),
    BaseState => (56, 8),
    BaseCmd => (16, 4),
    TeleopCmd => (16, 4),
    PolicyDecision => (92, 4),
    FixedPath => (256, 1),
    ModelAnnounce => (528, 8),
    TrainerStatus => (48, 8),
    Heartbeat => (8, 4),
    SimTruth => (56, 8),
    RunControl => (288, 8),
    RecorderStatus => (312, 8),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enums_round_trip_and_reject_unknown_values() {
        for e in ImageEncoding::ALL {
            assert_eq!(ImageEncoding::from_raw(e.raw(), "f").unwrap(), *e);
        }
        for s in CommandSource::ALL {
            assert_eq!(CommandSource::from_raw(s.raw(), "f").unwrap(), *s);
        }
        let err = CommandSource::from_raw(9, "BaseCmd.source").unwrap_err();
        assert_eq!(err.to_string(), "BaseCmd.source: invalid value 9");
        assert!(ImageEncoding::from_raw(0, "e").is_err());
    }

    #[test]
    fn zeroed_command_means_stop() {
        assert_eq!(BaseCmd::zeroed().source().unwrap(), CommandSource::Stop);
    }

    #[test]
    fn image_header_validation() {
        let h = ImageHeader::packed(Header::default(), 672, 376, ImageEncoding::Rgb8);
        assert_eq!(h.stride_bytes, 2016);
        assert_eq!(h.payload_bytes(), 672 * 376 * 3);
        assert_eq!(h.validate(672 * 376 * 3).unwrap(), ImageEncoding::Rgb8);
        assert!(h.validate(672 * 376 * 3 - 1).is_err());
        let mut narrow = h;
        narrow.stride_bytes = 2000;
        assert!(narrow.validate(usize::MAX).unwrap_err().to_string().contains("stride"));
        let mut odd_depth = ImageHeader::packed(Header::default(), 10, 10, ImageEncoding::Depth32F);
        odd_depth.stride_bytes = 42;
        assert!(odd_depth.validate(usize::MAX).is_err());
    }

    #[test]
    fn source_frame_is_carried_forward() {
        let frame = Header {
            stamp_ns: 5,
            seq: 7,
            sim_time_ns: 9,
            flags: Header::SIMULATED,
            ..Default::default()
        };
        let mut cmd = Header { stamp_ns: 6, seq: 1, ..Default::default() };
        assert_eq!(cmd.source_frame(), None);
        cmd.derive_from_frame(&frame);
        assert_eq!(cmd.source_frame(), Some((7, 5)));
        assert_eq!(cmd.sim_time_ns(), Some(9));
    }

    #[test]
    fn fixed_path_round_trip_and_limits() {
        let p = FixedPath::new("runs/iter-3/nav.safetensors").unwrap();
        assert_eq!(p.as_str().unwrap(), "runs/iter-3/nav.safetensors");
        assert!(FixedPath::new(&"x".repeat(256)).is_err());
        assert_eq!(FixedPath::new(&"x".repeat(255)).unwrap().as_str().unwrap().len(), 255);
        assert!(FixedPath::new("a\0b").is_err());
    }
}

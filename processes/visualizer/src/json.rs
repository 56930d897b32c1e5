//! The fixed-size topics as JSON for Foxglove: SI units in the field names (normalised policy
//! actions are scaled to m/s and rad/s), enums by name, absent values (`HAS_NAV` unset, no echo,
//! NaN) as `null` so plots show a gap instead of a fake zero. Each message type also yields a JSON
//! schema, derived from a full example, which Foxglove uses to offer field paths in its panels.

use ms3l_schemas::limits::normalised::{OMEGA_SCALE_RADPS, V_SCALE_MPS};
use ms3l_schemas::*;
use serde::Serialize;
use serde_json::{Map, Value, json};

/// A message type with a JSON channel.
pub trait JsonMessage: Serialize {
    /// Schema name shown in Foxglove, `ms3l.<Type>`.
    const SCHEMA_NAME: &'static str;
    /// A message in which every optional field is present, so the schema lists them all.
    fn example() -> Self;
}

/// The JSON schema of a message type, derived from its example.
pub fn schema_of<T: JsonMessage>() -> Result<Value, serde_json::Error> {
    Ok(schema_for_value(&serde_json::to_value(T::example())?))
}

/// A JSON schema describing `value`'s shape (types only; every property may also be `null`).
pub fn schema_for_value(value: &Value) -> Value {
    match value {
        Value::Null => json!({}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Number(n) if n.is_f64() => json!({"type": "number"}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Array(items) => match items.first() {
            Some(first) => json!({"type": "array", "items": schema_for_value(first)}),
            None => json!({"type": "array"}),
        },
        Value::Object(fields) => {
            let properties: Map<String, Value> =
                fields.iter().map(|(k, v)| (k.clone(), schema_for_value(v))).collect();
            json!({"type": "object", "properties": properties})
        }
    }
}

/// The name of a checked enum value, or `invalid(N)` for a raw value no variant has: the
/// visualizer shows bad data rather than hiding it.
fn name_or_invalid<E>(
    checked: Result<E, SchemaError>,
    raw: u64,
    name: fn(&E) -> &'static str,
) -> String {
    match checked {
        Ok(e) => name(&e).to_string(),
        Err(_) => format!("invalid({raw})"),
    }
}

/// The ms3l header: monotonic stamps as they travelled (not moved onto the wall clock).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeaderJson {
    /// Birth time of the data (CLOCK_MONOTONIC, ns).
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u64,
    /// Sequence number of the camera frame the sample derives from.
    pub frame_seq: Option<u64>,
    /// Birth time of that camera frame (CLOCK_MONOTONIC, ns).
    pub frame_stamp_ns: Option<u64>,
    /// Simulated time (ns since the episode started), in simulation.
    pub sim_time_ns: Option<u64>,
}

impl From<&Header> for HeaderJson {
    fn from(h: &Header) -> Self {
        let frame = h.source_frame();
        Self {
            stamp_ns: h.stamp_ns,
            seq: h.seq,
            frame_seq: frame.map(|(seq, _)| seq),
            frame_stamp_ns: frame.map(|(_, stamp)| stamp),
            sim_time_ns: h.sim_time_ns(),
        }
    }
}

impl HeaderJson {
    fn example() -> Self {
        Self {
            stamp_ns: 1,
            seq: 1,
            frame_seq: Some(1),
            frame_stamp_ns: Some(1),
            sim_time_ns: Some(1),
        }
    }
}

/// A velocity command in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TwistJson {
    /// Forward speed (m/s).
    pub v_mps: f32,
    /// Turn rate (rad/s, CCW positive).
    pub omega_radps: f32,
}

impl TwistJson {
    /// A normalised action (v/0.5 m/s, ω/4.25 rad/s) in m/s and rad/s.
    pub fn from_normalised(v: f32, omega: f32) -> Self {
        Self { v_mps: v * V_SCALE_MPS, omega_radps: omega * OMEGA_SCALE_RADPS }
    }

    const EXAMPLE: Self = Self { v_mps: 0.5, omega_radps: 0.5 };
}

/// Where the time of one control step went (µs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TimingsJson {
    /// Preparing the image.
    pub preprocess_us: f32,
    /// The navigation network.
    pub nav_us: f32,
    /// The sensor FSM.
    pub sensor_us: f32,
    /// The whole control step.
    pub total_us: f32,
}

/// `policy/decision`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DecisionJson {
    /// Stamps; `frame_seq` is the frame decided on.
    pub header: HeaderJson,
    /// Control mode (`teleop`, `self_supervised`, `autonomous`, `sensor`, `dagger`).
    pub mode: String,
    /// π_h, when a human command was there (`HAS_HUMAN`).
    pub human: Option<TwistJson>,
    /// π_s.
    pub sensor: TwistJson,
    /// π_θn, when the network ran (`HAS_NAV`).
    pub nav: Option<TwistJson>,
    /// The command sent to the base.
    pub executed: TwistJson,
    /// Who produced the executed command (`Stop`, `Human`, `Sensor`, `Nav`, `Recovery`).
    pub executed_source: String,
    /// π_θr: probability that the frame is worth recording.
    pub p_record: f32,
    /// Deviation e = γ‖π_n − π_h‖² + (1 − γ)‖π_n − π_s‖² (normalised units).
    pub deviation: f32,
    /// The deviation label ε = [e > τ].
    pub epsilon: bool,
    /// The frame was kept for the dataset.
    pub recorded: bool,
    /// The label it was recorded with.
    pub label: Option<TwistJson>,
    /// Where that label comes from (`None`, `Human`, `Sensor`).
    pub label_source: String,
    /// Sensor FSM state (`DepthForward`, `DepthTurnLeft`, …).
    pub sensor_state: String,
    /// Why the sensor FSM decided (`Clear`, `MiddleNear`, …).
    pub sensor_reason: String,
    /// Control-step timings.
    pub timings: TimingsJson,
    /// From the frame's birth to the decision's stamp (ms).
    pub frame_to_decision_ms: Option<f64>,
}

impl DecisionJson {
    /// The JSON form of a decision sample.
    pub fn new(h: &Header, d: &PolicyDecision) -> Self {
        let flag = |f: u8| d.flags & f != 0;
        Self {
            header: h.into(),
            mode: name_or_invalid(d.mode(), d.mode as u64, |m| m.as_str()),
            human: flag(PolicyDecision::HAS_HUMAN)
                .then(|| TwistJson::from_normalised(d.human_v, d.human_omega)),
            sensor: TwistJson::from_normalised(d.sensor_v, d.sensor_omega),
            nav: flag(PolicyDecision::HAS_NAV)
                .then(|| TwistJson::from_normalised(d.nav_v, d.nav_omega)),
            executed: TwistJson::from_normalised(d.executed_v, d.executed_omega),
            executed_source: name_or_invalid(d.executed_source(), d.executed_source as u64, |s| {
                s.name()
            }),
            p_record: d.p_record,
            deviation: d.deviation,
            epsilon: flag(PolicyDecision::EPSILON),
            recorded: flag(PolicyDecision::RECORDED),
            label: d.label().map(|[v, omega]| TwistJson::from_normalised(v, omega)),
            label_source: name_or_invalid(d.label_source(), d.label_source as u64, |s| s.name()),
            sensor_state: name_or_invalid(d.sensor_state(), d.sensor_state as u64, |s| s.name()),
            sensor_reason: name_or_invalid(d.sensor_reason(), d.sensor_reason as u64, |r| r.name()),
            timings: TimingsJson {
                preprocess_us: d.preprocess_us,
                nav_us: d.nav_us,
                sensor_us: d.sensor_us,
                total_us: d.total_us,
            },
            frame_to_decision_ms: h
                .source_frame()
                .map(|(_, frame_ns)| (h.stamp_ns as f64 - frame_ns as f64) / 1e6),
        }
    }
}

impl JsonMessage for DecisionJson {
    const SCHEMA_NAME: &'static str = "ms3l.PolicyDecision";
    fn example() -> Self {
        let d = PolicyDecision {
            p_record: 0.5,
            deviation: 0.5,
            preprocess_us: 0.5,
            nav_us: 0.5,
            sensor_us: 0.5,
            total_us: 0.5,
            flags: PolicyDecision::HAS_NAV | PolicyDecision::HAS_HUMAN | PolicyDecision::RECORDED,
            ..PolicyDecision::default()
        };
        let mut out = Self::new(&Header::default(), &d);
        out.header = HeaderJson::example();
        out.human = Some(TwistJson::EXAMPLE);
        out.sensor = TwistJson::EXAMPLE;
        out.nav = Some(TwistJson::EXAMPLE);
        out.executed = TwistJson::EXAMPLE;
        out.label = Some(TwistJson::EXAMPLE);
        out.frame_to_decision_ms = Some(0.5);
        out
    }
}

/// `ultrasonic/ranges`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UltrasonicJson {
    /// Stamps.
    pub header: HeaderJson,
    /// Front-left range (m), `null` unless its status is `Ok`.
    pub left_m: Option<f32>,
    /// Front-right range (m), `null` unless its status is `Ok`.
    pub right_m: Option<f32>,
    /// `Ok`, `NoEcho`, `Fault`.
    pub left_status: String,
    /// `Ok`, `NoEcho`, `Fault`.
    pub right_status: String,
}

impl UltrasonicJson {
    /// The JSON form of a sonar sample.
    pub fn new(h: &Header, r: &UltrasonicRanges) -> Self {
        let status = |raw: u8, field| {
            name_or_invalid(RangeStatus::from_raw(raw, field), raw as u64, |s| s.name())
        };
        Self {
            header: h.into(),
            left_m: r.left().ok().flatten(),
            right_m: r.right().ok().flatten(),
            left_status: status(r.left_status, "UltrasonicRanges.left_status"),
            right_status: status(r.right_status, "UltrasonicRanges.right_status"),
        }
    }
}

impl JsonMessage for UltrasonicJson {
    const SCHEMA_NAME: &'static str = "ms3l.UltrasonicRanges";
    fn example() -> Self {
        let r = UltrasonicRanges { left_m: 1.5, right_m: 1.5, ..UltrasonicRanges::default() };
        Self { header: HeaderJson::example(), ..Self::new(&Header::default(), &r) }
    }
}

/// `base/state`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BaseStateJson {
    /// Stamps.
    pub header: HeaderJson,
    /// Odometry x in the start frame (m).
    pub x_m: f64,
    /// Odometry y in the start frame (m).
    pub y_m: f64,
    /// Odometry heading (rad, CCW).
    pub theta_rad: f64,
    /// Measured forward speed (m/s).
    pub v_mps: f32,
    /// Measured turn rate (rad/s).
    pub omega_radps: f32,
    /// Raw wheel encoder counts `[left, right]`.
    pub encoder_counts: [u16; 2],
    /// Last requested wheel speeds `[left, right]` (mm/s).
    pub requested_mmps: [i16; 2],
    /// Battery voltage (V).
    pub battery_v: f32,
    /// Battery charge (mAh).
    pub battery_charge_mah: u16,
    /// Battery capacity (mAh).
    pub battery_capacity_mah: u16,
    /// Battery current (A, negative = discharging).
    pub battery_current_a: f32,
    /// Battery temperature (°C).
    pub battery_temp_c: i8,
    /// Charging state (packet 21: 0 not charging … 5 fault).
    pub charging_state: u8,
    /// Open Interface mode (`Off`, `Passive`, `Safe`, `Full`).
    pub oi_mode: String,
    /// Bumper switches.
    pub bump_left: bool,
    /// Bumper switches.
    pub bump_right: bool,
    /// Wheel drops.
    pub wheel_drop_left: bool,
    /// Wheel drops.
    pub wheel_drop_right: bool,
    /// Cliff sensors `[left, front-left, front-right, right]`.
    pub cliffs: [bool; 4],
    /// Light bumper bits (packet 45).
    pub light_bumper: u8,
    /// Stasis bits (packet 58).
    pub stasis: u8,
}

impl BaseStateJson {
    /// The JSON form of a base state sample.
    pub fn new(h: &Header, s: &BaseState) -> Self {
        let bit = |bits: u8, b: u8| bits & b != 0;
        Self {
            header: h.into(),
            x_m: s.x_m,
            y_m: s.y_m,
            theta_rad: s.theta_rad,
            v_mps: s.v_mps,
            omega_radps: s.omega_radps,
            encoder_counts: [s.left_encoder_counts, s.right_encoder_counts],
            requested_mmps: [s.requested_left_mmps, s.requested_right_mmps],
            battery_v: s.battery_mv as f32 / 1000.0,
            battery_charge_mah: s.battery_charge_mah,
            battery_capacity_mah: s.battery_capacity_mah,
            battery_current_a: s.battery_current_ma as f32 / 1000.0,
            battery_temp_c: s.battery_temp_c,
            charging_state: s.charging_state,
            oi_mode: name_or_invalid(s.oi_mode(), s.oi_mode as u64, |m| m.name()),
            bump_left: bit(s.bumpers, BaseState::BUMP_LEFT),
            bump_right: bit(s.bumpers, BaseState::BUMP_RIGHT),
            wheel_drop_left: bit(s.wheel_drops, BaseState::WHEEL_DROP_LEFT),
            wheel_drop_right: bit(s.wheel_drops, BaseState::WHEEL_DROP_RIGHT),
            cliffs: [
                bit(s.cliffs, BaseState::CLIFF_LEFT),
                bit(s.cliffs, BaseState::CLIFF_FRONT_LEFT),
                bit(s.cliffs, BaseState::CLIFF_FRONT_RIGHT),
                bit(s.cliffs, BaseState::CLIFF_RIGHT),
            ],
            light_bumper: s.light_bumper,
            stasis: s.stasis,
        }
    }
}

impl JsonMessage for BaseStateJson {
    const SCHEMA_NAME: &'static str = "ms3l.BaseState";
    fn example() -> Self {
        let s = BaseState {
            x_m: 0.5,
            y_m: 0.5,
            theta_rad: 0.5,
            v_mps: 0.5,
            omega_radps: 0.5,
            battery_mv: 14_500,
            battery_current_ma: -500,
            ..BaseState::default()
        };
        Self { header: HeaderJson::example(), ..Self::new(&Header::default(), &s) }
    }
}

/// `base/cmd`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BaseCmdJson {
    /// Stamps; `frame_seq` is the frame the command was decided on.
    pub header: HeaderJson,
    /// The command.
    pub cmd: TwistJson,
    /// Who produced it (`Stop`, `Human`, `Sensor`, `Nav`, `Recovery`).
    pub source: String,
}

impl BaseCmdJson {
    /// The JSON form of a base command sample.
    pub fn new(h: &Header, c: &BaseCmd) -> Self {
        Self {
            header: h.into(),
            cmd: TwistJson { v_mps: c.linear_mps, omega_radps: c.angular_radps },
            source: name_or_invalid(c.source(), c.source as u64, |s| s.name()),
        }
    }
}

impl JsonMessage for BaseCmdJson {
    const SCHEMA_NAME: &'static str = "ms3l.BaseCmd";
    fn example() -> Self {
        let c = BaseCmd::new(0.5, 0.5, CommandSource::Nav);
        Self { header: HeaderJson::example(), ..Self::new(&Header::default(), &c) }
    }
}

/// `trainer/status`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainerStatusJson {
    /// Stamps.
    pub header: HeaderJson,
    /// MS3L iteration (0 = pre-training on human data).
    pub iteration: u32,
    /// Current epoch of the phase (0-based).
    pub epoch: u32,
    /// Epochs the phase runs at most.
    pub epochs: u32,
    /// `Idle`, `LoadingData`, `TrainingNav`, `TrainingRecord`, `Saving`.
    pub phase: String,
    /// Fraction of the phase done, in [0, 1].
    pub progress: f32,
    /// Mean training loss of the last epoch.
    pub train_loss: f32,
    /// Validation loss of the last epoch.
    pub val_loss: f32,
    /// Binary cross-entropy of the recording head.
    pub record_loss: f32,
    /// The newest model's skill ratio on the held-out set (null: none scored yet).
    pub heldout_skill: Option<f32>,
    /// The same on ω alone.
    pub heldout_omega_skill: Option<f32>,
    /// Training samples in the aggregated dataset.
    pub samples: u64,
}

impl TrainerStatusJson {
    /// The JSON form of a trainer status sample.
    pub fn new(h: &Header, t: &TrainerStatus) -> Self {
        Self {
            header: h.into(),
            iteration: t.iteration,
            epoch: t.epoch,
            epochs: t.epochs,
            phase: name_or_invalid(t.phase(), t.phase as u64, |p| p.name()),
            progress: t.progress,
            train_loss: t.train_loss,
            val_loss: t.val_loss,
            record_loss: t.record_loss,
            heldout_skill: t.heldout_skill.is_finite().then_some(t.heldout_skill),
            heldout_omega_skill: t.heldout_omega_skill.is_finite().then_some(t.heldout_omega_skill),
            samples: t.samples,
        }
    }
}

impl JsonMessage for TrainerStatusJson {
    const SCHEMA_NAME: &'static str = "ms3l.TrainerStatus";
    fn example() -> Self {
        let t = TrainerStatus {
            progress: 0.5,
            train_loss: 0.5,
            val_loss: 0.5,
            record_loss: 0.5,
            heldout_skill: 0.8,
            heldout_omega_skill: 0.9,
            ..TrainerStatus::default()
        };
        Self { header: HeaderJson::example(), ..Self::new(&Header::default(), &t) }
    }
}

/// `sim/truth`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimTruthJson {
    /// Stamps.
    pub header: HeaderJson,
    /// True x in the scene frame (m).
    pub x_m: f64,
    /// True y in the scene frame (m).
    pub y_m: f64,
    /// True heading (rad, CCW from +x).
    pub theta_rad: f64,
    /// Path length since the episode started (m).
    pub travelled_m: f64,
    /// True forward speed (m/s).
    pub v_mps: f32,
    /// True turn rate (rad/s).
    pub omega_radps: f32,
    /// Collisions since the episode started.
    pub collisions: u32,
    /// Touching an obstacle or a pedestrian now.
    pub in_collision: bool,
}

impl SimTruthJson {
    /// The JSON form of a ground-truth sample.
    pub fn new(h: &Header, t: &SimTruth) -> Self {
        Self {
            header: h.into(),
            x_m: t.x_m,
            y_m: t.y_m,
            theta_rad: t.theta_rad,
            travelled_m: t.travelled_m,
            v_mps: t.v_mps,
            omega_radps: t.omega_radps,
            collisions: t.collisions,
            in_collision: t.in_collision != 0,
        }
    }
}

impl JsonMessage for SimTruthJson {
    const SCHEMA_NAME: &'static str = "ms3l.SimTruth";
    fn example() -> Self {
        let t = SimTruth {
            x_m: 0.5,
            y_m: 0.5,
            theta_rad: 0.5,
            travelled_m: 0.5,
            v_mps: 0.5,
            omega_radps: 0.5,
            ..SimTruth::default()
        };
        Self { header: HeaderJson::example(), ..Self::new(&Header::default(), &t) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decision() -> PolicyDecision {
        PolicyDecision {
            nav_v: 0.4,
            nav_omega: -0.2,
            sensor_v: 1.0,
            sensor_omega: 0.5,
            human_v: 0.9,
            human_omega: 0.1,
            executed_v: 0.4,
            executed_omega: -0.2,
            p_record: 0.7,
            deviation: 0.3,
            total_us: 1234.0,
            label_v: 1.0,
            label_omega: 0.5,
            sensor_state: 2,
            sensor_reason: 1,
            mode: ControlMode::SelfSupervised.raw(),
            executed_source: CommandSource::Nav.raw(),
            flags: PolicyDecision::HAS_NAV | PolicyDecision::RECORDED,
            label_source: LabelOrigin::Sensor.raw(),
            ..PolicyDecision::default()
        }
    }

    #[test]
    fn decision_in_si_units_with_absent_parts_null() {
        let mut h = Header { stamp_ns: 5_000_000, seq: 9, ..Header::default() };
        h.derive_from_frame(&Header { stamp_ns: 2_000_000, seq: 4, ..Header::default() });
        let v = serde_json::to_value(DecisionJson::new(&h, &decision())).unwrap();
        assert_eq!(v["mode"], "self_supervised");
        assert_eq!(v["executed_source"], "Nav");
        assert_eq!(v["label_source"], "Sensor");
        let close = |path: &Value, want: f64| {
            let got = path.as_f64().unwrap();
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        };
        close(&v["nav"]["v_mps"], 0.2);
        close(&v["nav"]["omega_radps"], -0.85);
        close(&v["sensor"]["omega_radps"], 2.125);
        close(&v["executed"]["omega_radps"], -0.85);
        close(&v["label"]["v_mps"], 0.5);
        close(&v["p_record"], 0.7);
        close(&v["frame_to_decision_ms"], 3.0);
        assert!(v["human"].is_null(), "no HAS_HUMAN flag");
        assert_eq!(v["recorded"], true);
        assert_eq!(v["epsilon"], false);
        assert_eq!(v["sensor_state"], "DepthTurnRight");
        assert_eq!(v["sensor_reason"], "MiddleNear");
        assert_eq!(v["header"]["frame_seq"], 4);
        assert!(v["header"]["sim_time_ns"].is_null());
        close(&v["timings"]["total_us"], 1234.0);
    }

    #[test]
    fn bad_enum_values_are_shown_not_fatal() {
        let d = PolicyDecision { mode: 200, executed_source: 17, ..decision() };
        let j = DecisionJson::new(&Header::default(), &d);
        assert_eq!(j.mode, "invalid(200)");
        assert_eq!(j.executed_source, "invalid(17)");
        let r = UltrasonicRanges { left_status: 9, ..UltrasonicRanges::default() };
        assert_eq!(UltrasonicJson::new(&Header::default(), &r).left_status, "invalid(9)");
    }

    #[test]
    fn sonar_without_echo_is_null() {
        let r = UltrasonicRanges {
            left_m: 1.25,
            right_m: f32::NAN,
            left_status: RangeStatus::Ok.raw(),
            right_status: RangeStatus::NoEcho.raw(),
            _pad: [0; 6],
        };
        let v = serde_json::to_value(UltrasonicJson::new(&Header::default(), &r)).unwrap();
        assert_eq!(v["left_m"], 1.25);
        assert!(v["right_m"].is_null());
        assert_eq!(v["right_status"], "NoEcho");
    }

    #[test]
    fn base_state_bits_are_decoded() {
        let s = BaseState {
            bumpers: BaseState::BUMP_LEFT,
            cliffs: BaseState::CLIFF_FRONT_RIGHT,
            oi_mode: OiMode::Safe.raw(),
            battery_mv: 15_000,
            ..BaseState::default()
        };
        let j = BaseStateJson::new(&Header::default(), &s);
        assert!(j.bump_left && !j.bump_right);
        assert_eq!(j.cliffs, [false, false, true, false]);
        assert_eq!(j.oi_mode, "Safe");
        assert_eq!(j.battery_v, 15.0);
    }

    #[test]
    fn schemas_list_every_field_with_its_type() {
        let s = schema_of::<DecisionJson>().unwrap();
        let p = &s["properties"];
        assert_eq!(s["type"], "object");
        assert_eq!(p["executed"]["properties"]["omega_radps"]["type"], "number");
        assert_eq!(p["nav"]["properties"]["v_mps"]["type"], "number");
        assert_eq!(p["human"]["type"], "object");
        assert_eq!(p["label"]["type"], "object");
        assert_eq!(p["header"]["properties"]["frame_seq"]["type"], "integer");
        assert_eq!(p["mode"]["type"], "string");
        assert_eq!(p["recorded"]["type"], "boolean");
        assert_eq!(p["frame_to_decision_ms"]["type"], "number");
        for s in [
            schema_of::<DecisionJson>().unwrap(),
            schema_of::<UltrasonicJson>().unwrap(),
            schema_of::<BaseStateJson>().unwrap(),
            schema_of::<BaseCmdJson>().unwrap(),
            schema_of::<TrainerStatusJson>().unwrap(),
            schema_of::<SimTruthJson>().unwrap(),
        ] {
            // An example with a missing part would leave an untyped `{}` in the schema.
            assert!(!s.to_string().contains("{}"), "{s}");
        }
        assert_eq!(
            schema_of::<BaseStateJson>().unwrap()["properties"]["cliffs"]["items"]["type"],
            "boolean"
        );
    }
}

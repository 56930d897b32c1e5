//! The per-frame sample record and its label source: what the control step decides to keep and
//! what a dataset stores on `/ms3l/sample`. No tch here, so the control step does not depend on the
//! dataset reader or writer.

use ms3l_schemas::limits::normalised::{OMEGA_SCALE_RADPS, V_SCALE_MPS};

use ms3l_schemas::LabelOrigin;

/// A normalised action (v, ω), each in [-1, 1].
pub type Action = [f32; 2];

/// Where a training label comes from.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum LabelSource {
    /// The human (gamepad or the simulated expert): D_n⁰, D_r, DAgger labels.
    Human,
    /// The sensor policy π_s: self-supervised samples.
    Sensor,
}

/// (v m/s, ω rad/s) → normalised and clipped to [-1, 1].
pub fn normalise(v_mps: f32, omega_radps: f32) -> Action {
    [clip(v_mps / V_SCALE_MPS), clip(omega_radps / OMEGA_SCALE_RADPS)]
}

pub(crate) fn clip(x: f32) -> f32 {
    x.clamp(-1.0, 1.0)
}

/// The per-frame JSON record on `/ms3l/sample`. Actions are normalised.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleRecord {
    /// Sequence number of the camera frame the sample was taken from.
    pub frame_seq: u64,
    /// Time of that frame (ns); also the MCAP log and publish time of the frame's messages.
    pub stamp_ns: u64,
    /// `ControlMode` name: teleop, self_supervised, autonomous, sensor, dagger.
    pub mode: String,
    /// The reference the navigation net is trained towards.
    pub label: Action,
    /// Whose action `label` is.
    pub label_source: LabelSource,
    /// π_h's action, when the human (or simulated expert) gave one this frame.
    pub human: Option<Action>,
    /// Where `human` came from when not the gamepad (or the simulated expert): `ros2` for the
    /// bridge's `/cmd_vel`. Absent in older datasets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub human_from: Option<String>,
    /// π_s's action.
    pub sensor: Action,
    /// π_s's FSM state (`SensorState` variant name, e.g. `DepthForward`).
    pub sensor_state: String,
    /// Why π_s decided as it did (`SensorReason` variant name).
    pub sensor_reason: String,
    /// π_θn's action, when networks were loaded.
    pub nav: Option<Action>,
    /// The command actually sent to the base.
    pub executed: Action,
    /// `CommandSource` name of the executed command.
    pub executed_source: String,
    /// π_θr's recording probability, when networks were loaded.
    pub p_record: Option<f32>,
    /// Deviation e of π_θn from the references, when networks were loaded.
    pub deviation: Option<f32>,
    /// Sonar (left, right) in metres; `None` = no echo.
    pub sonar_m: [Option<f32>; 2],
}

impl From<LabelSource> for LabelOrigin {
    fn from(source: LabelSource) -> Self {
        match source {
            LabelSource::Human => LabelOrigin::Human,
            LabelSource::Sensor => LabelOrigin::Sensor,
        }
    }
}

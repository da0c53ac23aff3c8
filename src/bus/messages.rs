//! Every message on the bus (DESIGN §5), named by its direction of travel,
//! with the one codec (JSON via serde_json, `"v": 1`). serde_json writes an f64
//! so that it reads back to the same bits, which is what makes a bus run
//! reproduce the in-process run exactly.

use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::reference::ReferenceSpec;
use crate::scenario::RunSpec;
use crate::sim::RunMetrics;

/// The version every message carries in `"v"`.
pub const VERSION: u32 = 1;

fn version() -> u32 {
    VERSION
}

/// plant → controller, one per step: the sample, or `null` when the sensor link lost it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensorFrame {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub step: u64,
    pub t: f64,
    pub x: Option<Vec<f64>>,
}

/// controller → plant, one per step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CommandFrame {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub step: u64,
    pub u: Vec<f64>,
}

/// plant → recorder, one per step: what really happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TruthFrame {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub step: u64,
    pub t: f64,
    /// The state at `t`, before the command acted.
    pub x: Vec<f64>,
    /// The reference at `t`.
    pub x_d: Vec<f64>,
    pub u_applied: Vec<f64>,
    pub sensor_dropped: bool,
    pub actuator_dropped: bool,
    /// Whether the command did not arrive at all (lockstep timeout or real-time deadline).
    pub command_missing: bool,
    /// True input matrix `g(t, x)`, row-major `n_x × n_u`, for identifier alignment.
    pub g: Vec<f64>,
}

/// controller → recorder, one per step: the controller's internals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TelemetryFrame {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub step: u64,
    pub t: f64,
    pub x_s: Vec<f64>,
    pub x_d: Vec<f64>,
    pub e: Vec<f64>,
    pub u: Vec<f64>,
    /// `x_s` is the identifier's estimate (the sample was lost).
    pub estimated: bool,
    pub td_error: f64,
    pub value: f64,
    pub actor_objective: f64,
    pub actor_gradient_mean: f64,
    pub identifier_error: Vec<f64>,
    pub identifier_updated: bool,
    pub critic_weights: Vec<f64>,
    /// `ĝ`, row-major `n_x × n_u`.
    pub g_hat: Vec<f64>,
}

/// controller → plant, an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControlCommand {
    Stop,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControlEvent {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub command: ControlCommand,
}

/// Who sent a status event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Plant,
    Controller,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    Started,
    Finished,
    Failed,
    Stopped,
    Diverged,
}

impl RunState {
    /// The name on the wire (`"finished"`, …).
    pub fn name(&self) -> &'static str {
        match self {
            RunState::Started => "started",
            RunState::Finished => "finished",
            RunState::Failed => "failed",
            RunState::Stopped => "stopped",
            RunState::Diverged => "diverged",
        }
    }
}

/// Loop statistics of the plant side.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct LoopStats {
    /// Steps whose command never arrived (timeout in lockstep, deadline in real time).
    pub commands_missing: u64,
    /// The longest run of consecutive missing commands.
    pub max_consecutive_missing: u64,
    /// Malformed or wrong-version payloads received for this run.
    pub bad_payloads: u64,
    /// Real time: steps whose command came after the deadline.
    pub deadline_misses: u64,
    /// Sensor publish → command arrival, microseconds.
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
}

/// both → anyone, an event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StatusEvent {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub from: Side,
    pub state: RunState,
    #[serde(default)]
    pub reason: Option<String>,
    /// Steps done so far.
    pub steps: u64,
    /// Steps the run has in all.
    pub total_steps: u64,
    #[serde(default)]
    pub metrics: Option<RunMetrics>,
    #[serde(default)]
    pub stats: Option<LoopStats>,
}

/// One model a plant service simulates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelInfo {
    pub name: String,
    pub description: String,
    pub n_x: usize,
    pub n_u: usize,
    pub dt_s: f64,
    pub duration_s: f64,
    pub reference: ReferenceSpec,
    pub q: Vec<f64>,
    pub r: Vec<f64>,
}

/// plant → controller, the reply on `…/plants/{id}/models`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelsReply {
    #[serde(default = "version")]
    pub v: u32,
    pub plant: String,
    pub models: Vec<ModelInfo>,
}

/// controller → plant, the query payload on `…/plants/{id}/runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunRequest {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub spec: RunSpec,
}

/// plant → controller, the reply to a [`RunRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunReply {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub accepted: bool,
    /// The field of the spec that is wrong, when rejected.
    #[serde(default)]
    pub field: Option<String>,
    #[serde(default)]
    pub reason: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("malformed payload: {0}")]
    Malformed(#[from] serde_json::Error),
    #[error("payload has version {found}, this side speaks {VERSION}")]
    WrongVersion { found: u64 },
    #[error("payload has no version field `v`")]
    NoVersion,
}

/// Serialises a message.
pub fn encode<T: Serialize>(message: &T) -> Vec<u8> {
    serde_json::to_vec(message).expect("bus messages serialise: plain data, string keys")
}

#[derive(Deserialize)]
struct Envelope {
    v: Option<u64>,
}

/// Parses a message, refusing any version but [`VERSION`].
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    match serde_json::from_slice::<Envelope>(bytes)?.v {
        Some(v) if v == VERSION as u64 => Ok(serde_json::from_slice(bytes)?),
        Some(found) => Err(CodecError::WrongVersion { found }),
        None => Err(CodecError::NoVersion),
    }
}

/// Every message type with its schema file name, for `schemas/`.
pub fn schemas() -> Vec<(&'static str, schemars::Schema)> {
    vec![
        ("sensor_frame", schemars::schema_for!(SensorFrame)),
        ("command_frame", schemars::schema_for!(CommandFrame)),
        ("truth_frame", schemars::schema_for!(TruthFrame)),
        ("telemetry_frame", schemars::schema_for!(TelemetryFrame)),
        ("control_event", schemars::schema_for!(ControlEvent)),
        ("status_event", schemars::schema_for!(StatusEvent)),
        ("models_reply", schemars::schema_for!(ModelsReply)),
        ("run_request", schemars::schema_for!(RunRequest)),
        ("run_reply", schemars::schema_for!(RunReply)),
        ("run_spec", schemars::schema_for!(RunSpec)),
    ]
}

/// The files of `schemas/`: name and pretty JSON text, newline-terminated.
pub fn schema_files() -> Vec<(String, String)> {
    schemas()
        .into_iter()
        .map(|(name, schema)| {
            let text = serde_json::to_string_pretty(&schema).expect("schemas serialise") + "\n";
            (format!("{name}.schema.json"), text)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_round_trip_to_the_bit() {
        let xs = [
            0.1,
            1.0 / 3.0,
            -2.718281828459045e-300,
            5e-324,
            f64::MAX,
            12345.678901234567,
        ];
        let frame = SensorFrame {
            v: VERSION,
            run: "r".into(),
            step: 3,
            t: 0.003,
            x: Some(xs.to_vec()),
        };
        let back: SensorFrame = decode(&encode(&frame)).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(back.x.as_ref().unwrap()), bits(&xs));
        assert_eq!(back, frame);
    }

    #[test]
    fn lost_samples_are_null() {
        let frame = SensorFrame {
            v: VERSION,
            run: "r".into(),
            step: 0,
            t: 0.0,
            x: None,
        };
        assert_eq!(
            String::from_utf8(encode(&frame)).unwrap(),
            r#"{"v":1,"run":"r","step":0,"t":0.0,"x":null}"#
        );
    }

    #[test]
    fn wrong_versions_and_garbage_are_refused() {
        assert!(matches!(
            decode::<CommandFrame>(br#"{"v":2,"run":"r","step":0,"u":[1]}"#),
            Err(CodecError::WrongVersion { found: 2 })
        ));
        assert!(matches!(
            decode::<CommandFrame>(br#"{"run":"r","step":0,"u":[1]}"#),
            Err(CodecError::NoVersion)
        ));
        assert!(matches!(
            decode::<CommandFrame>(b"\xff\x00garbage"),
            Err(CodecError::Malformed(_))
        ));
        assert!(matches!(
            decode::<CommandFrame>(br#"{"v":1,"run":"r"}"#),
            Err(CodecError::Malformed(_))
        ));
        assert!(decode::<CommandFrame>(br#"{"v":1,"run":"r","step":0,"u":[1.5]}"#).is_ok());
    }
}

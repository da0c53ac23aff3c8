//! Every message on the bus (DESIGN §5), named by its direction of travel,
//! with the one codec (JSON via serde_json, `"v": 1`, or `"v": 2` for the
//! blocks and batches contract 2 added). serde_json writes an f64
//! so that it reads back to the same bits, which is what makes a bus run
//! reproduce the in-process run exactly.

use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::traffic::TrafficCounts;
use crate::aic::{Sample, Telemetry};
use crate::error::FieldError;
pub use crate::run::{LoopStats, Phase};
use crate::scenario::{RunParameters, RunSpec};
use crate::sim::{LinksStats, RunMetrics, TruthView};

/// The version the messages of contract 1 carry in `"v"` (every per-step
/// frame, every event and query), unchanged so that a peer of contract 1
/// reads them.
pub const VERSION: u32 = 1;

/// The newest contract this side speaks, and the `"v"` of the messages it
/// added: [`TruthBlock`], [`TelemetryBlock`], [`SensorBatch`] and
/// [`CommandBatch`]. A side sends them only to a peer that said it reads
/// them ([`RunRequest::contract`]); it reads both versions.
pub const CONTRACT_VERSION: u32 = 2;

fn version() -> u32 {
    VERSION
}

/// At most this many frames go in one [`TruthBlock`] or [`TelemetryBlock`].
pub const BLOCK_STEPS: usize = 64;

/// A block goes out at the latest this long after its first frame was made
/// (with the next step), so a live viewer lags by no more than that.
pub const BLOCK_AGE: std::time::Duration = std::time::Duration::from_millis(20);

/// plant → controller, one per step: the sample the sensor link delivers
/// at this step, or `null` when none does (lost, or nothing new due).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensorFrame {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub step: u64,
    pub t: f64,
    /// The step at which `x` was measured, when the link delayed it (so it
    /// is below `step`); absent when `x` was measured at `step`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured_step: Option<u64>,
    pub x: Option<Vec<f64>>,
    /// The actuator's acknowledgement: the command it applied at step
    /// `step − 1` (the one sent, an older one a delay let through, zero or
    /// the held one when none arrived). In every frame after the first,
    /// whether or not `x` was lost; absent from plants that do not
    /// acknowledge, and then a law that models the plant (`lqr_kf`)
    /// predicts with the command it sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_applied_last_step: Option<Vec<f64>>,
}

impl SensorFrame {
    /// The sample as the controller takes it; `None` when there is none or
    /// `measured_step` is after `step` (a frame that breaks the contract).
    pub fn sample(&self) -> Option<Sample<'_>> {
        let age_steps = self
            .step
            .checked_sub(self.measured_step.unwrap_or(self.step))?;
        self.x.as_deref().map(|x| Sample { x, age_steps })
    }
}

/// controller → plant, one per step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CommandFrame {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub step: u64,
    pub u: Vec<f64>,
    /// Set when the controller's command for this step was not finite (JSON
    /// cannot carry it): `u` is empty and the plant ends the run `diverged`
    /// with this reason at this step, before it acts, as the in-process loop does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diverged: Option<String>,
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
    /// The sensor link's loss stage dropped this step's sample; absent when
    /// that is `sensor_dropped` (a link without delay).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor_lost: Option<bool>,
    /// The actuator link's loss stage dropped this step's command; absent
    /// when that is `actuator_dropped`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuator_lost: Option<bool>,
    /// Steps the sample delivered at this step travelled; 0 when absent.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub sensor_delay_steps: u64,
    /// Steps the command applied at this step travelled; 0 when absent.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub actuator_delay_steps: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl TruthFrame {
    pub fn new(run: &str, step: &TruthView<'_>) -> Self {
        Self {
            v: VERSION,
            run: run.to_string(),
            step: step.step,
            t: step.t_s,
            x: step.x.to_vec(),
            x_d: step.x_d.to_vec(),
            u_applied: step.u_applied.to_vec(),
            sensor_dropped: step.sensor_dropped,
            actuator_dropped: step.actuator_dropped,
            command_missing: step.command_missing,
            g: step.g.to_vec(),
            sensor_lost: (step.sensor_lost != step.sensor_dropped).then_some(step.sensor_lost),
            actuator_lost: (step.actuator_lost != step.actuator_dropped)
                .then_some(step.actuator_lost),
            sensor_delay_steps: step.sensor_delay_steps,
            actuator_delay_steps: step.actuator_delay_steps,
        }
    }
    /// The frame as the plant side's per-step record.
    pub fn view(&self) -> TruthView<'_> {
        TruthView {
            step: self.step,
            t_s: self.t,
            x: &self.x,
            x_d: &self.x_d,
            u_applied: &self.u_applied,
            sensor_dropped: self.sensor_dropped,
            actuator_dropped: self.actuator_dropped,
            command_missing: self.command_missing,
            g: &self.g,
            sensor_lost: self.sensor_lost.unwrap_or(self.sensor_dropped),
            actuator_lost: self.actuator_lost.unwrap_or(self.actuator_dropped),
            sensor_delay_steps: self.sensor_delay_steps,
            actuator_delay_steps: self.actuator_delay_steps,
        }
    }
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
    /// Age in steps of the sample used this step; 0 when absent.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub sample_age_steps: u64,
    /// The delay-compensated estimate of the present state (see the
    /// controller's telemetry); absent without delay.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub x_present: Vec<f64>,
}

impl TelemetryFrame {
    pub fn new(run: &str, step: u64, t_s: f64, tel: &Telemetry<'_>) -> Self {
        Self {
            v: VERSION,
            run: run.to_string(),
            step,
            t: t_s,
            x_s: tel.x_s.to_vec(),
            x_d: tel.x_d.to_vec(),
            e: tel.e.to_vec(),
            u: tel.u.to_vec(),
            estimated: tel.estimated,
            td_error: tel.td_error,
            value: tel.value,
            actor_objective: tel.actor_objective,
            actor_gradient_mean: tel.actor_gradient_mean,
            identifier_error: tel.identifier_error.to_vec(),
            identifier_updated: tel.identifier_updated,
            critic_weights: tel.critic_weights.to_vec(),
            g_hat: tel.g_hat.to_vec(),
            sample_age_steps: tel.sample_age_steps,
            x_present: tel.x_present.to_vec(),
        }
    }
    /// The frame as the controller's own [`Telemetry`] (it does not carry `x̂_{k+1}`).
    pub fn view(&self) -> Telemetry<'_> {
        Telemetry {
            x_s: &self.x_s,
            x_d: &self.x_d,
            e: &self.e,
            u: &self.u,
            estimated: self.estimated,
            td_error: self.td_error,
            value: self.value,
            actor_objective: self.actor_objective,
            actor_gradient_mean: self.actor_gradient_mean,
            identifier_error: &self.identifier_error,
            identifier_updated: self.identifier_updated,
            critic_weights: &self.critic_weights,
            g_hat: &self.g_hat,
            x_hat_next: &[],
            sample_age_steps: self.sample_age_steps,
            x_present: &self.x_present,
        }
    }
}

/// plant → recorder (contract 2), on the run's `truth` key: the truth
/// frames of consecutive steps, in order, at most [`BLOCK_STEPS`] of them
/// and sent at the latest [`BLOCK_AGE`] after the first was made; the last
/// block of a run goes before the plant's final status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TruthBlock {
    pub v: u32,
    pub run: String,
    pub frames: Vec<TruthFrame>,
}

/// controller → recorder (contract 2), on the run's `telemetry` key: the
/// telemetry frames of consecutive steps, blocked as [`TruthBlock`]'s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TelemetryBlock {
    pub v: u32,
    pub run: String,
    pub frames: Vec<TelemetryFrame>,
}

/// plant → controller (contract 2), on `…/plants/{plant}/batches/{batch}/sensor`:
/// the sensor frames of one step of each of the runs of one controller
/// that asked for the batch ([`RunRequest::batch`]), stepped together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensorBatch {
    pub v: u32,
    pub frames: Vec<SensorFrame>,
}

/// controller → plant (contract 2), on `…/plants/{plant}/batches/{batch}/command`:
/// the answers to the frames of a [`SensorBatch`], one per run, each as it
/// would travel alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CommandBatch {
    pub v: u32,
    pub frames: Vec<CommandFrame>,
}

/// A payload on a run's `truth` key: one frame (contract 1) or a block.
pub fn decode_truth(bytes: &[u8]) -> Result<Vec<TruthFrame>, CodecError> {
    match version_of(bytes)? {
        VERSION => Ok(vec![serde_json::from_slice(bytes)?]),
        _ => Ok(serde_json::from_slice::<TruthBlock>(bytes)?.frames),
    }
}

/// A payload on a run's `telemetry` key: one frame (contract 1) or a block.
pub fn decode_telemetry(bytes: &[u8]) -> Result<Vec<TelemetryFrame>, CodecError> {
    match version_of(bytes)? {
        VERSION => Ok(vec![serde_json::from_slice(bytes)?]),
        _ => Ok(serde_json::from_slice::<TelemetryBlock>(bytes)?.frames),
    }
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

/// both → anyone, an event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StatusEvent {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub from: Side,
    /// `running` when a side starts the run (`started` is read as that),
    /// then how it ended.
    pub state: Phase,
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
    /// What the run's links did (the plant's final event, and the
    /// controller's after it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub links: Option<LinksStats>,
}

/// One model a plant service simulates, as it advertises it: the model
/// description of the core (the optional fields may be left out, so that
/// payloads from before they existed still read).
pub type ModelInfo = crate::model::ModelDescription;

/// plant → controller, the reply on `…/plants/{id}/models`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ModelsReply {
    #[serde(default = "version")]
    pub v: u32,
    pub plant: String,
    pub models: Vec<ModelInfo>,
}

/// plant → controller, the reply on `…/plants/{id}/load`: how busy the
/// plant is, for a controller choosing where to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LoadReply {
    #[serde(default = "version")]
    pub v: u32,
    pub plant: String,
    /// Runs the plant is running now.
    pub active_runs: u64,
    /// Runs it takes at once (`--capacity`); `null`: no limit.
    #[serde(default)]
    pub capacity: Option<u64>,
    /// Messages and payload bytes the plant service put (`sent`: sensor,
    /// truth, status) and received (`received`: command, control) on its
    /// runs' keys since it started, per key. Absent from plants that do not
    /// count (older ones, the Python kit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub traffic: Option<TrafficCounts>,
}

impl LoadReply {
    /// Whether the plant takes another run.
    pub fn has_room(&self) -> bool {
        self.capacity.is_none_or(|c| self.active_runs < c)
    }
    /// How full the plant is, in [0, 1] with a capacity; without one, the
    /// number of runs, scaled so that any limited plant with room comes first.
    pub fn fill(&self) -> f64 {
        match self.capacity {
            Some(0) => f64::INFINITY,
            Some(c) => self.active_runs as f64 / c as f64,
            None => 1.0 + self.active_runs as f64,
        }
    }
}

/// controller → plant, the query payload on `…/plants/{id}/runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunRequest {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub spec: RunSpec,
    /// The values the controller resolved the spec to (step, steps, initial
    /// state, reference, bound, machine). A plant that resolves the spec
    /// itself refuses the run (naming `resolved.…`) when it comes to other
    /// values; one that does not (a gateway, a rig) uses these. Absent from
    /// older controllers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolved: Option<RunParameters>,
    /// The newest contract the controller reads: 2 lets the plant send the
    /// run's truth in [`TruthBlock`]s. Absent: 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contract: Option<u32>,
    /// A lockstep run whose law this controller steps itself may be stepped
    /// with the controller's other runs on this plant: the plant sends its
    /// sensor frames in [`SensorBatch`]es on
    /// `…/plants/{plant}/batches/{batch}/sensor` and reads its commands from
    /// [`CommandBatch`]es on `…/command` (one wake-up a round instead of one
    /// a step). A plant that does not batch uses the run's own keys, which
    /// the controller reads too. Absent: the run's own keys.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch: Option<String>,
}

impl RunRequest {
    /// Whether the controller reads the messages of contract 2.
    pub fn reads_contract_2(&self) -> bool {
        self.contract.is_some_and(|c| c >= CONTRACT_VERSION)
    }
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

impl RunReply {
    pub fn accepted(run: &str) -> Self {
        Self {
            v: VERSION,
            run: run.to_string(),
            accepted: true,
            field: None,
            reason: None,
        }
    }
    pub fn rejected(run: &str, error: FieldError) -> Self {
        Self {
            v: VERSION,
            run: run.to_string(),
            accepted: false,
            field: Some(error.field),
            reason: Some(error.reason),
        }
    }
    /// Why the plant refused the run, if it did.
    pub fn rejection(&self) -> Option<FieldError> {
        (!self.accepted).then(|| {
            FieldError::new(
                self.field.clone().unwrap_or_default(),
                self.reason.clone().unwrap_or_default(),
            )
        })
    }
}

/// served controller → controller service, the reply on
/// `…/controllers/{id}/kinds`: the laws a controller service on the bus
/// offers (a user's own, e.g. the Python controller kit's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct KindsReply {
    #[serde(default = "version")]
    pub v: u32,
    pub controller: String,
    pub kinds: Vec<ServedKind>,
}

/// One law a controller service serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ServedKind {
    /// What a run spec names in `controller.kind`.
    pub name: String,
    #[serde(default)]
    pub description: String,
}

/// controller service → served controller, the query payload on
/// `…/controllers/{id}/runs`: a run whose law it serves, with what a law
/// may know of the run (never the plant's `f` or `g`). Once it replies
/// accepted (a [`RunReply`]), it has declared its subscriber on the run's
/// `sensor` key; it puts the run's `command` frames and ends the run's
/// law at a final `status` event (from either side). A law that fails puts
/// a status event `from: controller`, `state: failed` with the reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LawRequest {
    #[serde(default = "version")]
    pub v: u32,
    pub run: String,
    pub kind: String,
    /// The plant that will take the run, and its model's name.
    pub plant: String,
    pub model: String,
    pub n_x: usize,
    pub n_u: usize,
    pub dt_s: f64,
    pub steps: u64,
    pub x0: Vec<f64>,
    pub reference: crate::reference::ReferenceSpec,
    pub state_bound: f64,
    /// The diagonal weights the run's cost is in (the model's, or the spec's).
    pub q: Vec<f64>,
    pub r: Vec<f64>,
    /// The command bound: one for every input, one per input, or none.
    pub u_max: Option<crate::aic::UMax>,
    /// The run spec as given.
    pub spec: RunSpec,
}

#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("malformed payload: {0}")]
    Malformed(#[from] serde_json::Error),
    #[error("payload has version {found}, this side speaks {VERSION} to {CONTRACT_VERSION}")]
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

/// The `"v"` of a payload, when this side speaks it.
fn version_of(bytes: &[u8]) -> Result<u32, CodecError> {
    // Every encoder of this side writes `"v"` first: read it there instead
    // of parsing the whole payload twice (a block is 20 kB of numbers).
    if let [b'{', b'"', b'v', b'"', b':', digit @ b'0'..=b'9', b',', ..] = bytes {
        let v = u32::from(digit - b'0');
        if (VERSION..=CONTRACT_VERSION).contains(&v) {
            return Ok(v);
        }
    }
    match serde_json::from_slice::<Envelope>(bytes)?.v {
        Some(v) if (VERSION as u64..=CONTRACT_VERSION as u64).contains(&v) => Ok(v as u32),
        Some(found) => Err(CodecError::WrongVersion { found }),
        None => Err(CodecError::NoVersion),
    }
}

/// Parses a message of contract 1 (`"v": 1`), refusing any other version.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    decode_version(bytes, VERSION)
}

/// Parses a message contract 2 added (`"v": 2`: a block or a batch),
/// refusing any other version.
pub fn decode_v2<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    decode_version(bytes, CONTRACT_VERSION)
}

fn decode_version<T: DeserializeOwned>(bytes: &[u8], version: u32) -> Result<T, CodecError> {
    match version_of(bytes)? {
        v if v == version => Ok(serde_json::from_slice(bytes)?),
        found => Err(CodecError::WrongVersion {
            found: found.into(),
        }),
    }
}

/// Every message type with its schema file name, for `schemas/`.
pub fn schemas() -> Vec<(&'static str, schemars::Schema)> {
    vec![
        ("sensor_frame", schemars::schema_for!(SensorFrame)),
        ("command_frame", schemars::schema_for!(CommandFrame)),
        ("truth_frame", schemars::schema_for!(TruthFrame)),
        ("telemetry_frame", schemars::schema_for!(TelemetryFrame)),
        ("truth_block", schemars::schema_for!(TruthBlock)),
        ("telemetry_block", schemars::schema_for!(TelemetryBlock)),
        ("sensor_batch", schemars::schema_for!(SensorBatch)),
        ("command_batch", schemars::schema_for!(CommandBatch)),
        ("control_event", schemars::schema_for!(ControlEvent)),
        ("status_event", schemars::schema_for!(StatusEvent)),
        ("models_reply", schemars::schema_for!(ModelsReply)),
        ("load_reply", schemars::schema_for!(LoadReply)),
        ("run_request", schemars::schema_for!(RunRequest)),
        ("run_reply", schemars::schema_for!(RunReply)),
        ("kinds_reply", schemars::schema_for!(KindsReply)),
        ("law_request", schemars::schema_for!(LawRequest)),
        ("run_spec", schemars::schema_for!(RunSpec)),
    ]
}

/// The files of `schemas/`: name and pretty JSON text, newline-terminated.
pub fn schema_files() -> Vec<(String, String)> {
    crate::schema_files(schemas())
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
            measured_step: None,
            x: Some(xs.to_vec()),
            u_applied_last_step: Some(vec![xs[0], -xs[1]]),
        };
        let back: SensorFrame = decode(&encode(&frame)).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(back.x.as_ref().unwrap()), bits(&xs));
        assert_eq!(back, frame);
    }

    #[test]
    fn load_orders_limited_plants_with_room_first() {
        let load = |active_runs, capacity| LoadReply {
            v: VERSION,
            plant: "p".into(),
            active_runs,
            capacity,
            traffic: None,
        };
        assert!(load(1, Some(2)).has_room() && !load(2, Some(2)).has_room());
        assert!(load(100, None).has_room());
        assert_eq!(load(1, Some(4)).fill(), 0.25);
        // Any limited plant with room sorts before an unlimited one.
        assert!(load(3, Some(4)).fill() < load(0, None).fill());
        assert!(load(0, None).fill() < load(1, None).fill());
        // Old plants' replies without a capacity still read.
        let old: LoadReply = decode(br#"{"v":1,"plant":"p","active_runs":2}"#).unwrap();
        assert_eq!((old.capacity, old.traffic), (None, None));
        let json = String::from_utf8(encode(&load(0, None))).unwrap();
        assert!(!json.contains("traffic"), "{json}");
        // A plant that counts: its counts come back as they went.
        let mut counting = load(1, Some(2));
        let mut traffic = TrafficCounts::default();
        traffic.sent.sensor.messages = 2500;
        traffic.received.command.bytes = 120_000;
        counting.traffic = Some(traffic);
        assert_eq!(decode::<LoadReply>(&encode(&counting)).unwrap(), counting);
    }

    #[test]
    fn models_read_with_and_without_the_optional_fields() {
        // A reply from before `x0`, `u_max`, `state_bound` and `controller`.
        let old = r#"{"v": 1, "plant": "p", "models": [{"name": "tank", "description": "",
            "n_x": 2, "n_u": 1, "dt_s": 0.01, "duration_s": 5.0,
            "reference": [{"constant": 1.0}, {"constant": 0.0}], "q": [1, 1], "r": [0.1]}]}"#;
        let reply: ModelsReply = decode(old.as_bytes()).unwrap();
        let tank = &reply.models[0];
        assert_eq!((tank.x0.as_ref(), tank.u_max.as_ref()), (None, None));
        assert_eq!((tank.state_bound, tank.controller.as_ref()), (None, None));
        tank.validate().unwrap();
        // What our plant advertises: its presets' every field, and back.
        let ours = ModelsReply {
            v: VERSION,
            plant: "p".into(),
            models: crate::bus::plant::model_infos(),
        };
        assert_eq!(decode::<ModelsReply>(&encode(&ours)).unwrap(), ours);
        let simo = &ours.models[0];
        assert_eq!(simo.x0.as_deref(), Some(&[0.5, 0.5][..]));
        assert!(simo.u_max.is_some() && simo.state_bound == Some(1e3));
        assert!(
            simo.controller.is_none(),
            "no hints: presets run their presets"
        );
    }

    #[test]
    fn run_requests_read_with_and_without_the_resolved_values() {
        // From a controller before `resolved`, and with the new spec fields absent.
        let old = r#"{"v": 1, "run": "r1", "spec": {"scenario": "simo", "seed": 3}}"#;
        let request: RunRequest = decode(old.as_bytes()).unwrap();
        assert_eq!(request.resolved, None);
        assert_eq!(request.spec, RunSpec::new("simo", 1.0, 1.0, 3));
        let json = String::from_utf8(encode(&request)).unwrap();
        assert!(!json.contains("resolved") && !json.contains("x0"), "{json}");
        let run = request.spec.resolve().unwrap();
        let new = RunRequest {
            resolved: Some(run.parameters()),
            contract: Some(CONTRACT_VERSION),
            batch: Some("c1".into()),
            ..request.clone()
        };
        assert!(new.reads_contract_2() && !request.reads_contract_2());
        assert_eq!(decode::<RunRequest>(&encode(&new)).unwrap(), new);
    }

    #[test]
    fn lost_samples_are_null() {
        let frame = SensorFrame {
            v: VERSION,
            run: "r".into(),
            step: 0,
            t: 0.0,
            measured_step: None,
            x: None,
            u_applied_last_step: None,
        };
        assert_eq!(
            String::from_utf8(encode(&frame)).unwrap(),
            r#"{"v":1,"run":"r","step":0,"t":0.0,"x":null}"#
        );
    }

    #[test]
    fn wrong_versions_and_garbage_are_refused() {
        assert!(matches!(
            decode::<CommandFrame>(br#"{"v":3,"run":"r","step":0,"u":[1]}"#),
            Err(CodecError::WrongVersion { found: 3 })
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
        // A frame of contract 1 is `"v": 1` whoever sends it; a batch is 2.
        assert!(matches!(
            decode::<CommandFrame>(br#"{"v":2,"run":"r","step":0,"u":[1]}"#),
            Err(CodecError::WrongVersion { found: 2 })
        ));
        assert!(matches!(
            decode_v2::<CommandBatch>(br#"{"v":1,"frames":[]}"#),
            Err(CodecError::WrongVersion { found: 1 })
        ));
    }

    fn truth_frame(step: u64) -> TruthFrame {
        TruthFrame {
            v: VERSION,
            run: "r".into(),
            step,
            t: step as f64 * 0.01,
            x: vec![0.1 + step as f64, -2.5e-7],
            x_d: vec![1.0 / 3.0, 0.0],
            u_applied: vec![0.7],
            sensor_dropped: step == 1,
            actuator_dropped: false,
            command_missing: false,
            g: vec![1.0, 0.25],
            sensor_lost: None,
            actuator_lost: None,
            sensor_delay_steps: 0,
            actuator_delay_steps: 0,
        }
    }

    #[test]
    fn the_version_reads_the_same_first_or_anywhere() {
        for (payload, v) in [
            (&br#"{"v":1,"run":"r"}"#[..], Some(1)),
            (br#"{"v":2,"run":"r"}"#, Some(2)),
            (br#"{"run":"r","v":2}"#, Some(2)),
            (br#"{ "v": 1, "run": "r"}"#, Some(1)),
            (br#"{"v":3,"run":"r"}"#, None),
            (br#"{"v":12,"run":"r"}"#, None),
        ] {
            assert_eq!(
                version_of(payload).ok(),
                v,
                "{}",
                String::from_utf8_lossy(payload)
            );
        }
    }

    #[test]
    fn the_truth_key_reads_one_frame_or_a_block_of_them() {
        let single = encode(&truth_frame(4));
        assert_eq!(decode_truth(&single).unwrap(), vec![truth_frame(4)]);
        let frames: Vec<_> = (0..3).map(truth_frame).collect();
        let block = encode(&TruthBlock {
            v: CONTRACT_VERSION,
            run: "r".into(),
            frames: frames.clone(),
        });
        assert_eq!(decode_truth(&block).unwrap(), frames);
        // A block's `v` is 2; a frame of 2 is read as a block, and is not one.
        let not_a_block = String::from_utf8(single)
            .unwrap()
            .replace(r#""v":1"#, r#""v":2"#);
        assert!(matches!(
            decode_truth(not_a_block.as_bytes()),
            Err(CodecError::Malformed(_))
        ));
        assert!(matches!(
            decode_truth(br#"{"v":3,"run":"r","frames":[]}"#),
            Err(CodecError::WrongVersion { found: 3 })
        ));
    }

    #[test]
    fn batches_carry_the_frames_as_they_travel_alone() {
        let command = CommandFrame {
            v: VERSION,
            run: "r".into(),
            step: 7,
            u: vec![0.5, -1.0 / 7.0],
            diverged: None,
        };
        let batch = CommandBatch {
            v: CONTRACT_VERSION,
            frames: vec![command.clone()],
        };
        let json = String::from_utf8(encode(&batch)).unwrap();
        assert!(
            json.contains(&String::from_utf8(encode(&command)).unwrap()),
            "{json}"
        );
        assert_eq!(decode_v2::<CommandBatch>(json.as_bytes()).unwrap(), batch);
    }
}

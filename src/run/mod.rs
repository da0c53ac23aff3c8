//! A run's life, one model for the whole house: its [`Phase`] (queued,
//! running, ended with an [`Outcome`]), how it ended ([`Ending`]), the
//! plant's [`LoopStats`], and the one end-of-step rule ([`EndOfStep`]) that
//! the in-process loop and both bus loops apply. The wire (`status_event`),
//! the registry (`state.json`), the recordings, the sweeps and REST all speak
//! these types. Pure: no I/O, no async. What a run records step by step
//! (its trajectory and metrics) is [`trajectory`]'s.

use std::borrow::Cow;
use std::path::PathBuf;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub mod trajectory;

pub use trajectory::{LinksStats, RunMetrics, Trajectory, TruthView};

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Every step of the horizon was done.
    Finished,
    /// Someone asked it to stop.
    Stopped,
    /// The loop could not go on: a side went away, a publish failed, the
    /// service stopped while it ran.
    Failed,
    /// A non-finite command or state, or a state norm past the scenario's bound.
    Diverged,
}

impl Outcome {
    /// The name on the wire, on disk and in REST (`"finished"`, …).
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Finished => "finished",
            Outcome::Stopped => "stopped",
            Outcome::Failed => "failed",
            Outcome::Diverged => "diverged",
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where a run is in its life. Written as one flat name —
/// `queued`, `running`, or the outcome's (`finished`, `stopped`, `failed`,
/// `diverged`) — so that scripts compare one string; `started`, which plants
/// of wire version 1 send for their first status event, reads as `running`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    /// Accepted by the controller service, not yet by a plant.
    Queued,
    Running,
    Ended(Outcome),
}

impl Phase {
    pub const FINISHED: Phase = Phase::Ended(Outcome::Finished);

    pub fn name(self) -> &'static str {
        match self {
            Phase::Queued => "queued",
            Phase::Running => "running",
            Phase::Ended(o) => o.name(),
        }
    }
    pub fn outcome(self) -> Option<Outcome> {
        match self {
            Phase::Ended(o) => Some(o),
            _ => None,
        }
    }
    pub fn is_final(self) -> bool {
        matches!(self, Phase::Ended(_))
    }
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where a run is in its life: `queued` (accepted, no plant yet), `running`,
/// or how it ended. `started`, which version-1 plants may send, is read as
/// `running`.
#[derive(Serialize, Deserialize, JsonSchema)]
#[serde(rename = "Phase", rename_all = "snake_case")]
enum PhaseName {
    Queued,
    #[serde(alias = "started")]
    Running,
    Finished,
    Stopped,
    Failed,
    Diverged,
}

impl From<Phase> for PhaseName {
    fn from(p: Phase) -> Self {
        match p {
            Phase::Queued => PhaseName::Queued,
            Phase::Running => PhaseName::Running,
            Phase::Ended(Outcome::Finished) => PhaseName::Finished,
            Phase::Ended(Outcome::Stopped) => PhaseName::Stopped,
            Phase::Ended(Outcome::Failed) => PhaseName::Failed,
            Phase::Ended(Outcome::Diverged) => PhaseName::Diverged,
        }
    }
}

impl From<PhaseName> for Phase {
    fn from(p: PhaseName) -> Self {
        match p {
            PhaseName::Queued => Phase::Queued,
            PhaseName::Running => Phase::Running,
            PhaseName::Finished => Phase::Ended(Outcome::Finished),
            PhaseName::Stopped => Phase::Ended(Outcome::Stopped),
            PhaseName::Failed => Phase::Ended(Outcome::Failed),
            PhaseName::Diverged => Phase::Ended(Outcome::Diverged),
        }
    }
}

impl Serialize for Phase {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        PhaseName::from(*self).serialize(s)
    }
}

impl<'de> Deserialize<'de> for Phase {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        PhaseName::deserialize(d).map(Phase::from)
    }
}

impl JsonSchema for Phase {
    fn schema_name() -> Cow<'static, str> {
        PhaseName::schema_name()
    }
    fn json_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        PhaseName::json_schema(generator)
    }
}

/// How a run ended, with the reason when it is not `finished`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Ending {
    pub outcome: Outcome,
    #[serde(default)]
    pub reason: Option<String>,
}

impl Ending {
    pub const FINISHED: Ending = Ending {
        outcome: Outcome::Finished,
        reason: None,
    };
    pub fn new(outcome: Outcome, reason: impl Into<String>) -> Self {
        Self {
            outcome,
            reason: Some(reason.into()),
        }
    }
    pub fn failed(reason: impl Into<String>) -> Self {
        Self::new(Outcome::Failed, reason)
    }
    pub fn diverged(reason: impl Into<String>) -> Self {
        Self::new(Outcome::Diverged, reason)
    }
}

/// Loop statistics of the plant side of a run.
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

/// What became of a run's recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RecordingState {
    /// The complete file.
    Written(PathBuf),
    /// Why there is no complete file.
    Failed(String),
}

/// How a run went, as the controller service saw it: what its observers are
/// told at the end and what whoever started it gets back.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    pub run: String,
    pub plant: String,
    pub outcome: Outcome,
    pub reason: Option<String>,
    pub steps: u64,
    pub total_steps: u64,
    /// Every step the plant reported, with the controller's commands and `ĝ`.
    pub trajectory: Trajectory,
    /// `None` when no step was done.
    pub metrics: Option<RunMetrics>,
    pub plant_stats: Option<LoopStats>,
    /// What the links did, as the plant reported it.
    pub links: Option<LinksStats>,
    /// Payloads of this run the controller side could not use.
    pub bad_payloads: u64,
    /// Samples the recorder was told but could not use (vectors of the wrong
    /// length): left out of the recording, which is still written.
    pub recording_bad_payloads: u64,
    /// The run's recording, when it was recorded.
    pub recording: Option<RecordingState>,
}

impl RunReport {
    /// A run that ended before any step, e.g. its task was lost.
    pub fn without_steps(run: &str, plant: &str, ending: Ending) -> Self {
        Self {
            run: run.to_string(),
            plant: plant.to_string(),
            outcome: ending.outcome,
            reason: ending.reason,
            steps: 0,
            total_steps: 0,
            trajectory: Trajectory::default(),
            metrics: None,
            plant_stats: None,
            links: None,
            bad_payloads: 0,
            recording_bad_payloads: 0,
            recording: None,
        }
    }
    pub fn ending(&self) -> Ending {
        Ending {
            outcome: self.outcome,
            reason: self.reason.clone(),
        }
    }
}

/// The one end-of-step rule. A step's command is judged before it acts — a
/// non-finite command ends the run `diverged` at that step, which is not
/// integrated (over the bus it could not even be written: JSON has no NaN) —
/// and the state it led to is judged after: non-finite, or a norm past the
/// scenario's bound, ends the run `diverged` with that step done.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndOfStep {
    pub state_bound: f64,
}

impl EndOfStep {
    pub fn new(state_bound: f64) -> Self {
        Self { state_bound }
    }

    /// The reason a computed command ends the run, if it does.
    pub fn command(&self, u: &[f64]) -> Option<String> {
        u.iter()
            .any(|v| !v.is_finite())
            .then(|| "non-finite command".to_string())
    }

    /// The reason the state after a step ends the run, if it does.
    pub fn state(&self, x_next: &[f64]) -> Option<String> {
        if x_next.iter().any(|v| !v.is_finite()) {
            return Some("non-finite state".into());
        }
        let norm = x_next.iter().map(|v| v * v).sum::<f64>().sqrt();
        (norm > self.state_bound).then(|| {
            format!(
                "state norm {norm:.3e} exceeds the bound {:.3e}",
                self.state_bound
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_are_written_as_one_flat_name() {
        let all = [
            (Phase::Queued, "queued"),
            (Phase::Running, "running"),
            (Phase::FINISHED, "finished"),
            (Phase::Ended(Outcome::Stopped), "stopped"),
            (Phase::Ended(Outcome::Failed), "failed"),
            (Phase::Ended(Outcome::Diverged), "diverged"),
        ];
        for (phase, name) in all {
            assert_eq!(phase.name(), name);
            assert_eq!(
                serde_json::to_string(&phase).unwrap(),
                format!("\"{name}\"")
            );
            assert_eq!(
                serde_json::from_str::<Phase>(&format!("\"{name}\"")).unwrap(),
                phase
            );
            assert_eq!(phase.is_final(), phase.outcome().is_some());
        }
        // What plants of wire version 1 send first.
        assert_eq!(
            serde_json::from_str::<Phase>("\"started\"").unwrap(),
            Phase::Running
        );
        assert!(serde_json::from_str::<Phase>("\"done\"").is_err());
        let schema = serde_json::to_value(schemars::schema_for!(Phase)).unwrap();
        let names: Vec<&str> = schema["enum"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(
            names,
            ["queued", "running", "finished", "stopped", "failed", "diverged"]
        );
    }

    #[test]
    fn the_end_of_step_rule() {
        let rule = EndOfStep::new(10.0);
        assert_eq!(rule.command(&[1.0, -2.0]), None);
        assert_eq!(
            rule.command(&[1.0, f64::NAN]).as_deref(),
            Some("non-finite command")
        );
        assert_eq!(
            rule.command(&[f64::INFINITY]).as_deref(),
            Some("non-finite command")
        );
        assert_eq!(rule.state(&[6.0, 8.0]), None); // norm 10: on the bound
        assert!(rule
            .state(&[6.0, 8.1])
            .unwrap()
            .contains("exceeds the bound"));
        assert_eq!(
            rule.state(&[f64::NAN, 0.0]).as_deref(),
            Some("non-finite state")
        );
    }
}

//! The documents of single runs: `aic simulate --json` ([`SimulateReport`]),
//! a run over the bus as the controller saw it ([`BusRunReport`]), and the
//! documents made of those (`aic demo --json`, `aic controller --run … --json`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::run::{LoopStats, Outcome, RecordingState, RunReport};
use crate::scenario::{NetworkLinks, ResolvedRun, RunSpec};
use crate::sim::{LinksStats, RunMetrics, RunResult};

/// `aic simulate --json`: one in-process run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SimulateReport {
    pub scenario: String,
    /// The sensor link's long-run delivery probability (`γ̄_s`; the spec's
    /// `gamma_s` for a Bernoulli link).
    pub gamma_s: f64,
    /// The actuator link's long-run delivery probability (`γ̄_c`).
    pub gamma_c: f64,
    pub seed: u64,
    /// The steps the spec asks for; a diverged run stops before.
    pub steps: usize,
    /// The steps done (below `steps` when the run diverged).
    pub steps_done: usize,
    /// `finished` or `diverged`.
    pub outcome: Outcome,
    /// Why a run that did not finish ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub metrics: RunMetrics,
    /// The links the run used.
    pub network: NetworkLinks,
    /// What the links did.
    pub links: LinksStats,
    /// FNV-1a over every state and command: two runs with the same digest
    /// went through the same numbers.
    pub digest: String,
}

impl SimulateReport {
    /// `planned_steps`: the steps the resolved spec asks for.
    pub fn new(run: &ResolvedRun, result: &RunResult) -> Self {
        let spec = &run.spec;
        Self {
            scenario: spec.scenario.clone(),
            gamma_s: run.controller.gamma_s,
            gamma_c: run.controller.gamma_c,
            seed: spec.seed,
            steps: run.steps,
            steps_done: result.trajectory.steps(),
            outcome: result.ending.outcome,
            reason: result.ending.reason.clone(),
            metrics: result.metrics,
            network: run.links,
            links: result.links,
            digest: result.trajectory.digest(),
        }
    }
}

/// Where a bus run's recording went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum Recording {
    /// The `.rrd` file.
    Path(String),
    /// Why the recording failed (the run itself may have finished).
    Failed { error: String },
}

/// One run over the bus as the controller saw it: a line of
/// `aic controller --run …`, an element of its `--json` and of `aic demo --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BusRunReport {
    pub scenario: String,
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub seed: u64,
    pub run: String,
    pub plant: String,
    /// The run's final state: `finished`, `failed`, `stopped`, `diverged`.
    pub outcome: Outcome,
    pub reason: Option<String>,
    pub steps: u64,
    pub metrics: Option<RunMetrics>,
    /// The plant side's loop statistics.
    pub stats: Option<LoopStats>,
    /// What the links did, as the plant reported it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub links: Option<LinksStats>,
    pub digest: String,
    /// `null` when the service does not record.
    pub recording: Option<Recording>,
}

impl BusRunReport {
    pub fn new(spec: &RunSpec, report: &RunReport) -> Self {
        Self {
            scenario: spec.scenario.clone(),
            gamma_s: spec.gamma_s,
            gamma_c: spec.gamma_c,
            seed: spec.seed,
            run: report.run.clone(),
            plant: report.plant.clone(),
            outcome: report.outcome,
            reason: report.reason.clone(),
            steps: report.steps,
            metrics: report.metrics,
            stats: report.plant_stats,
            links: report.links,
            digest: report.trajectory.digest(),
            recording: report.recording.as_ref().map(|r| match r {
                RecordingState::Written(path) => Recording::Path(path.display().to_string()),
                RecordingState::Failed(error) => Recording::Failed {
                    error: error.clone(),
                },
            }),
        }
    }

    /// The recording's path, when one was written.
    pub fn recording_path(&self) -> Option<&str> {
        match &self.recording {
            Some(Recording::Path(path)) => Some(path),
            _ => None,
        }
    }

    /// Why the recording failed, when it did.
    pub fn recording_error(&self) -> Option<&str> {
        match &self.recording {
            Some(Recording::Failed { error }) => Some(error),
            _ => None,
        }
    }
}

/// One run of `aic demo`: the bus run and whether it is bit-identical to
/// `aic simulate` of the same spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DemoRunReport {
    #[serde(flatten)]
    pub run: BusRunReport,
    pub matches_simulate: bool,
}

/// `aic demo --json`: every scenario once over the embedded bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DemoReport {
    pub runs: Vec<DemoRunReport>,
}

/// `aic controller --run … --json`: the given specs, run concurrently.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerRunsReport {
    pub runs: Vec<BusRunReport>,
}

//! A sweep's runs as it keeps them: each run's state, tries and metrics
//! ([`SweepRun`]), the whole sweep's view ([`SweepView`], what
//! `GET /sweeps/{id}` shows and `sweep.json` keeps), and what an executor
//! gives back for one run of the grid ([`CellRun`]).

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{SweepSpec, TableRow};
use crate::control::ControllerKind;
use crate::model::ModelDescription;
use crate::run::{Ending, Outcome, Phase};
use crate::scenario::RunSpec;
use crate::sim::{LinksStats, RunMetrics, Trajectory};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SweepState {
    Running,
    Finished,
    /// The service stopped before every run ended (see `reason`).
    Failed,
}

/// One try at a run of a sweep: where it ran and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Attempt {
    /// The run's id, once it had one.
    pub run: Option<String>,
    /// The plant it ran on, or the one it was sent to when the bus failed
    /// on the way there; `null` when it never got that far.
    pub plant: Option<String>,
    pub outcome: Outcome,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// How many times a sweep tries a run whose plant failed it (the plant
/// went away, refused, or the run could not start) before it keeps the failure.
pub const MAX_ATTEMPTS: usize = 3;

/// One run of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepRun {
    pub scenario: String,
    /// The sensor link's long-run delivery probability.
    pub gamma_s: f64,
    /// The actuator link's long-run delivery probability.
    pub gamma_c: f64,
    /// The network condition (`links[].name`) of the run's cell, in a sweep
    /// of conditions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<String>,
    /// The run's controller (`aic` when absent, as in a sweep stored before
    /// sweeps had `controllers`).
    #[serde(default, skip_serializing_if = "is_aic")]
    pub controller: ControllerKind,
    pub seed: u64,
    /// The run's id once it has started (bus runs only).
    pub id: Option<String>,
    pub state: Phase,
    /// Why it did not finish, when it did not.
    #[serde(default)]
    pub reason: Option<String>,
    pub metrics: Option<RunMetrics>,
    /// Every try, when there was more than one (a run is deterministic, so
    /// a re-run on another plant gives what the first would have).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub attempts: Vec<Attempt>,
}

impl SweepRun {
    /// A run of the grid not yet started.
    pub fn queued(spec: &RunSpec, network: Option<&str>) -> Self {
        let (gamma_s, gamma_c) = spec
            .resolve_links()
            .map_or((spec.gamma_s, spec.gamma_c), |l| {
                (
                    l.sensor.delivery_probability(),
                    l.actuator.delivery_probability(),
                )
            });
        Self {
            scenario: spec.scenario.clone(),
            gamma_s,
            gamma_c,
            network: network.map(str::to_string),
            controller: spec
                .controller
                .as_ref()
                .and_then(|c| c.kind.as_ref().and_then(crate::control::KindName::built))
                .unwrap_or_default(),
            seed: spec.seed,
            id: None,
            state: Phase::Queued,
            reason: None,
            metrics: None,
            attempts: Vec::new(),
        }
    }
    /// How the sweep recording names the run.
    pub fn label(&self) -> String {
        let network = self
            .network
            .as_ref()
            .map_or(String::new(), |n| format!(" [{n}]"));
        let controller = match self.controller {
            ControllerKind::Aic => String::new(),
            other => format!(" {other}"),
        };
        format!(
            "{}{network}{controller} γ̄_s={} γ̄_c={} seed={} → {} ({})",
            self.scenario,
            self.gamma_s,
            self.gamma_c,
            self.seed,
            self.state,
            self.id.as_deref().unwrap_or(if self.metrics.is_some() {
                "in process"
            } else {
                "not started"
            })
        )
    }

    /// Takes in how the run ended. The tries of a run cut short by a
    /// restart of the service come first; the tries are kept when there
    /// was more than one.
    pub fn ended(&mut self, run: &CellRun) {
        let mut attempts = std::mem::take(&mut self.attempts);
        if run.attempts.is_empty() && !attempts.is_empty() {
            attempts.push(run.attempt(None));
        }
        attempts.extend(run.attempts.iter().cloned());
        if attempts.len() > 1 {
            self.attempts = attempts;
        }
        self.state = Phase::Ended(run.ending.outcome);
        self.reason = run.ending.reason.clone();
        if run.id.is_some() {
            self.id = run.id.clone();
        }
        self.metrics = run.metrics;
    }
}

/// A sweep as `GET /sweeps/{id}` shows it and `sweep.json` keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepView {
    pub id: String,
    pub state: SweepState,
    /// Why the sweep failed, when it did.
    #[serde(default)]
    pub reason: Option<String>,
    pub spec: SweepSpec,
    pub total: usize,
    pub done: usize,
    /// Runs that ended other than `finished`.
    pub failed: usize,
    pub runs: Vec<SweepRun>,
    /// Per scenario, one row per cell (dropout pair or network condition)
    /// and controller (as `aic table --json`), over the cells whose runs
    /// have all ended.
    pub table: BTreeMap<String, Vec<TableRow>>,
    /// The sweep's Rerun recording (each run's metrics, the table), once finished.
    pub recording: Option<String>,
    /// How many times the sweep was resumed after its service restarted:
    /// its ended runs kept, the others run again.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub resumes: u32,
    /// The controller service that runs it: only a restart of that service
    /// resumes it (another service on the same runs folder leaves it be).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    /// The scenarios that are plants' models, as they were advertised when
    /// the sweep was created: its runs (and a resumed sweep's) are resolved from these.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub models: Vec<ModelDescription>,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

/// AIC is left out of a run's and a row's JSON: what they were before
/// sweeps had `controllers`.
pub(super) fn is_aic(kind: &ControllerKind) -> bool {
    *kind == ControllerKind::Aic
}

/// What an executor gives back for one run of a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct CellRun {
    pub id: Option<String>,
    pub ending: Ending,
    /// `None` when no step was done.
    pub metrics: Option<RunMetrics>,
    pub trajectory: Trajectory,
    /// What the links did (`None` when the run did not start, or its plant did not say).
    pub links: Option<LinksStats>,
    /// Every try (over the bus; in process there is one and it is not kept).
    pub attempts: Vec<Attempt>,
}

impl CellRun {
    /// A run that never started, for `reason`.
    pub fn not_started(reason: String) -> Self {
        Self {
            id: None,
            ending: Ending::failed(reason),
            metrics: None,
            trajectory: Trajectory::default(),
            links: None,
            attempts: Vec::new(),
        }
    }
    /// This run as one try, on `plant`.
    pub fn attempt(&self, plant: Option<String>) -> Attempt {
        Attempt {
            run: self.id.clone(),
            plant,
            outcome: self.ending.outcome,
            reason: self.ending.reason.clone(),
        }
    }
}

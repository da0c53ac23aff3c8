//! Sweeps: a grid of scenarios × dropout pairs × seeds, run by one grid
//! runner ([`run_grid`]) over an [`Executor`] — in process ([`InProcess`],
//! what `aic table` uses) or over the bus through the controller service
//! ([`OverTheBus`], what `POST /sweeps` uses) — and aggregated into the
//! paper's table shape by one function ([`aggregate`]). A [`Sweep`] keeps its
//! view in the registry (`runs/sweeps/{id}/sweep.json`, rewritten as each run
//! ends), so a finished sweep is served again after a restart, and one that
//! a restart cut short resumes: its ended runs kept, the others run again
//! ([`Sweeps::load`], [`Sweep::resume`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::bus::controller::{ControllerService, StartError};
use crate::error::FieldError;
use crate::link::LinkSpec;
use crate::model::ModelDescription;
use crate::observe::lock;
use crate::record::SweepRecorder;
use crate::registry::{self, RegistryError};
use crate::run::{Ending, Outcome, Phase};
use crate::scenario::{ControllerOverrides, NetworkLinks, RunSpec};
use crate::sim::{simulate, LinksStats, RunMetrics, Trajectory};
use crate::table::{aggregate_metrics, TableRow, PAPER_PAIRS};

pub const MAX_SWEEP_RUNS: usize = 1000;
pub const MAX_CONCURRENT: usize = 16;

fn paper_scenarios() -> Vec<String> {
    vec!["simo".into(), "mimo".into()]
}
fn paper_pairs() -> Vec<[f64; 2]> {
    PAPER_PAIRS.iter().map(|&(s, c)| [s, c]).collect()
}
fn five() -> usize {
    5
}
fn four() -> usize {
    4
}

/// A sweep: every field has the paper's table as its default (`POST /sweeps {}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    #[serde(default = "paper_scenarios")]
    pub scenarios: Vec<String>,
    /// Dropout pairs `[γ̄_s, γ̄_c]`.
    #[serde(default = "paper_pairs")]
    pub pairs: Vec<[f64; 2]>,
    /// Repetitions per cell, seeds `first_seed … first_seed + reps − 1`.
    #[serde(default = "five")]
    pub reps: usize,
    #[serde(default)]
    pub first_seed: u64,
    /// Seconds per run; each scenario's horizon when absent.
    #[serde(default)]
    pub duration: Option<f64>,
    /// Runs at once.
    #[serde(default = "four")]
    pub max_concurrent: usize,
    /// Record every run (a Rerun file each); off by default to save disk.
    #[serde(default)]
    pub record: bool,
    /// Network conditions, one grid cell each, in place of `pairs` (which
    /// must then stay at its default): named link models for both links,
    /// with delay compensation on or off.
    #[serde(
        default,
        skip_serializing_if = "Vec::is_empty",
        deserialize_with = "crate::scenario::objects"
    )]
    pub links: Vec<NetworkCondition>,
    /// The plant services to spread the runs over; every alive one when empty.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plants: Vec<String>,
}

/// One network condition of a sweep: a cell of its grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NetworkCondition {
    /// The condition's label in the table, unique in the sweep (1..=64 characters).
    #[schemars(length(min = 1, max = 64))]
    pub name: String,
    pub sensor: LinkSpec,
    pub actuator: LinkSpec,
    /// The controller's `delay_compensation` (on when absent).
    #[serde(default = "yes")]
    pub delay_compensation: bool,
}

fn yes() -> bool {
    true
}

/// One cell of a sweep's grid, before its seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Cell<'a> {
    /// A dropout pair: Bernoulli links without delay.
    Pair(f64, f64),
    Links(&'a NetworkCondition),
}

impl Cell<'_> {
    fn spec(&self, scenario: &str, seed: u64, duration: Option<f64>) -> RunSpec {
        let mut spec = match *self {
            Cell::Pair(gs, gc) => RunSpec::new(scenario, gs, gc, seed),
            Cell::Links(l) => {
                let mut spec = RunSpec::new(scenario, 1.0, 1.0, seed).with_links(NetworkLinks {
                    sensor: l.sensor,
                    actuator: l.actuator,
                });
                spec.controller = Some(ControllerOverrides {
                    delay_compensation: Some(l.delay_compensation),
                    ..ControllerOverrides::default()
                });
                spec
            }
        };
        spec.duration = duration;
        spec
    }
    fn network(&self) -> Option<&str> {
        match self {
            Cell::Pair(..) => None,
            Cell::Links(l) => Some(&l.name),
        }
    }
}

impl SweepSpec {
    /// The paper's Table "tab:eval1": SIMO and MIMO × its five pairs × `reps` seeds.
    pub fn paper(reps: usize, first_seed: u64) -> Self {
        Self {
            scenarios: paper_scenarios(),
            pairs: paper_pairs(),
            reps,
            first_seed,
            duration: None,
            max_concurrent: four(),
            record: false,
            links: Vec::new(),
            plants: Vec::new(),
        }
    }

    /// The runs of `specs` (what [`Self::run_specs`] gave) as queued, each
    /// with its cell's network condition.
    pub fn queued_runs(&self, specs: &[RunSpec]) -> Vec<SweepRun> {
        let cells = self.cells();
        specs
            .iter()
            .enumerate()
            .map(|(i, spec)| {
                let cell = cells.get((i / self.reps.max(1)) % cells.len().max(1));
                SweepRun::queued(spec, cell.and_then(Cell::network))
            })
            .collect()
    }

    /// The grid's cells: the network conditions when there are any, else the pairs.
    fn cells(&self) -> Vec<Cell<'_>> {
        if self.links.is_empty() {
            self.pairs
                .iter()
                .map(|&[gs, gc]| Cell::Pair(gs, gc))
                .collect()
        } else {
            self.links.iter().map(Cell::Links).collect()
        }
    }

    fn check_links(&self) -> Result<(), FieldError> {
        if self.links.is_empty() {
            return Ok(());
        }
        if self.pairs != paper_pairs() {
            return Err(FieldError::new(
                "pairs",
                "give the grid's cells either as `pairs` or as `links`, not both",
            ));
        }
        for (i, l) in self.links.iter().enumerate() {
            if l.name.is_empty() || l.name.chars().count() > 64 {
                return Err(FieldError::new(
                    format!("links[{i}].name"),
                    "must be 1..=64 characters",
                ));
            }
            if self.links[..i].iter().any(|other| other.name == l.name) {
                return Err(FieldError::new(
                    format!("links[{i}].name"),
                    format!("`{}` names two conditions", l.name),
                ));
            }
        }
        Ok(())
    }

    /// The grid's run specs, scenario-major, then pair, then seed; checked,
    /// a bad value named by its place in the sweep spec. Scenarios are presets.
    pub fn run_specs(&self) -> Result<Vec<RunSpec>, FieldError> {
        self.run_specs_among(&[])
    }

    /// [`Self::run_specs`] where a scenario may also be one of `models`
    /// (what alive plants advertise).
    pub fn run_specs_among(&self, models: &[ModelDescription]) -> Result<Vec<RunSpec>, FieldError> {
        if self.scenarios.is_empty() {
            return Err(FieldError::new(
                "scenarios",
                "must name at least one scenario",
            ));
        }
        if self.pairs.is_empty() {
            return Err(FieldError::new(
                "pairs",
                "must hold at least one [gamma_s, gamma_c]",
            ));
        }
        self.check_links()?;
        let cells = self.cells();
        if self.reps == 0 {
            return Err(FieldError::new("reps", "must be ≥ 1"));
        }
        if self.max_concurrent == 0 || self.max_concurrent > MAX_CONCURRENT {
            return Err(FieldError::new(
                "max_concurrent",
                format!(
                    "must be in 1..={MAX_CONCURRENT}, got {}",
                    self.max_concurrent
                ),
            ));
        }
        if self.first_seed.checked_add(self.reps as u64 - 1).is_none() {
            return Err(FieldError::new(
                "first_seed",
                format!(
                    "the seeds first_seed … first_seed + reps − 1 must be ≤ {}; got first_seed {} and reps {}",
                    u64::MAX,
                    self.first_seed,
                    self.reps
                ),
            ));
        }
        let total = self
            .scenarios
            .len()
            .saturating_mul(cells.len())
            .saturating_mul(self.reps);
        if total > MAX_SWEEP_RUNS {
            return Err(FieldError::new(
                "reps",
                format!("the grid has {total} runs; at most {MAX_SWEEP_RUNS}"),
            ));
        }
        let mut specs = Vec::with_capacity(total);
        for (si, scenario) in self.scenarios.iter().enumerate() {
            for (ci, cell) in cells.iter().enumerate() {
                for rep in 0..self.reps as u64 {
                    let spec = cell.spec(scenario, self.first_seed + rep, self.duration);
                    spec.resolve_among(models).map_err(|e| {
                        let field = match (e.field.as_str(), cell) {
                            ("scenario", _) => format!("scenarios[{si}]"),
                            ("gamma_s", Cell::Pair(..)) => format!("pairs[{ci}][0]"),
                            ("gamma_c", Cell::Pair(..)) => format!("pairs[{ci}][1]"),
                            (other, Cell::Links(_)) => match other.strip_prefix("links.") {
                                Some(rest) => format!("links[{ci}].{rest}"),
                                None => other.to_string(),
                            },
                            (other, _) => other.to_string(),
                        };
                        e.at(field)
                    })?;
                    specs.push(spec);
                }
            }
        }
        Ok(specs)
    }
}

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
            seed: spec.seed,
            id: None,
            state: Phase::Queued,
            reason: None,
            metrics: None,
            attempts: Vec::new(),
        }
    }
    /// How the sweep recording names the run.
    fn label(&self) -> String {
        let network = self
            .network
            .as_ref()
            .map_or(String::new(), |n| format!(" [{n}]"));
        format!(
            "{}{network} γ̄_s={} γ̄_c={} seed={} → {} ({})",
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
    /// Per scenario, one row per dropout pair (as `aic table --json`), over
    /// the cells whose runs have all ended.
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
    fn not_started(reason: String) -> Self {
        Self {
            id: None,
            ending: Ending::failed(reason),
            metrics: None,
            trajectory: Trajectory::default(),
            links: None,
            attempts: Vec::new(),
        }
    }
    fn attempt(&self, plant: Option<String>) -> Attempt {
        Attempt {
            run: self.id.clone(),
            plant,
            outcome: self.ending.outcome,
            reason: self.ending.reason.clone(),
        }
    }
}

/// Runs one spec of a grid, blocking until it ends. `started(id)` is called
/// once the run has an id (bus runs), before it ends.
pub trait Executor: Sync {
    fn run(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> CellRun;
}

/// Runs each spec in this process ([`simulate`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct InProcess;

impl Executor for InProcess {
    fn run(&self, spec: &RunSpec, _started: &dyn Fn(&str)) -> CellRun {
        match spec
            .resolve()
            .map_err(|e| e.to_string())
            .and_then(|run| simulate(&run).map_err(|e| e.to_string()))
        {
            Ok(result) => CellRun {
                id: None,
                ending: result.ending,
                metrics: Some(result.metrics),
                trajectory: result.trajectory,
                links: Some(result.links),
                attempts: Vec::new(),
            },
            Err(reason) => CellRun::not_started(reason),
        }
    }
}

/// Runs each spec over the bus through a controller service, from the
/// grid's own threads (each blocks on the runtime for its run).
pub struct OverTheBus {
    pub runtime: tokio::runtime::Handle,
    pub controller: Arc<ControllerService>,
    /// Whether each run is recorded.
    pub record: bool,
    /// The plants to run on; any alive one when empty.
    pub plants: Vec<String>,
}

/// How long a sweep waits between tries of a run, and for a plant to have
/// room when all are full.
const RETRY_PAUSE: std::time::Duration = std::time::Duration::from_millis(200);
/// How long a run may wait for a plant with room before it fails.
const BUSY_PATIENCE: std::time::Duration = std::time::Duration::from_secs(600);

impl OverTheBus {
    /// One try: the run on the least-loaded plant, to its end.
    async fn try_once(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> (CellRun, Option<String>) {
        let patience = tokio::time::Instant::now() + BUSY_PATIENCE;
        loop {
            let start = self
                .controller
                .start_run_among(spec.clone(), None, self.record, &self.plants)
                .await;
            match start {
                Ok(handle) => {
                    started(&handle.run);
                    let plant = handle.plant.clone();
                    let report = handle.wait().await;
                    // A sweep keeps metrics, not trajectories: up to a
                    // thousand runs of them would stay in memory to its end.
                    let run = CellRun {
                        id: Some(report.run.clone()),
                        ending: report.ending(),
                        metrics: report.metrics,
                        trajectory: Trajectory::default(),
                        links: report.links,
                        attempts: Vec::new(),
                    };
                    return (run, Some(plant));
                }
                // Every plant is full: runs end, so wait for room.
                Err(StartError::Busy(_)) if tokio::time::Instant::now() < patience => {
                    tokio::time::sleep(RETRY_PAUSE).await;
                }
                Err(e) => {
                    tracing::warn!(error = %e, "a sweep run did not start");
                    // The plant it was sent to, when the bus failed on the way.
                    let plant = match &e {
                        StartError::PlantFailed { plant, .. } => Some(plant.clone()),
                        _ => None,
                    };
                    return (CellRun::not_started(format!("did not start: {e}")), plant);
                }
            }
        }
    }
}

impl Executor for OverTheBus {
    /// Runs the spec; a run that fails (its plant went away, the bus to it
    /// broke, it could not start) is tried again, on whichever plant is then
    /// least loaded, up to [`MAX_ATTEMPTS`] times. A run that finishes,
    /// diverges or is stopped is kept: those are the run's own.
    fn run(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> CellRun {
        self.runtime.block_on(async {
            let mut attempts = Vec::new();
            loop {
                let (mut run, plant) = self.try_once(spec, started).await;
                let failed = run.ending.outcome == Outcome::Failed;
                attempts.push(run.attempt(plant));
                if !failed || attempts.len() >= MAX_ATTEMPTS {
                    run.attempts = attempts;
                    return run;
                }
                tracing::info!(attempt = attempts.len(), reason = ?run.ending.reason, "a sweep run failed; running it again");
                tokio::time::sleep(RETRY_PAUSE).await;
            }
        })
    }
}

/// Runs `f` on every item over `threads` threads, keeping the items' order;
/// `progress(done, total)` is called after each item.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1).min(items.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= items.len() {
                    break;
                }
                let r = f(&items[i]);
                lock(&results)[i] = Some(r);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, items.len());
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .map(|r| r.expect("every item was run"))
        .collect()
}

/// The one grid runner: every spec through `executor`, at most `concurrent`
/// at once, the longest runs first so that no thread is left with a long
/// tail. `started(i, id)` and `done(i, run)` are told per spec index `i` as
/// they happen; the results come back in the specs' order.
pub fn run_grid(
    specs: &[RunSpec],
    concurrent: usize,
    executor: &dyn Executor,
    started: &(dyn Fn(usize, &str) + Sync),
    done: &(dyn Fn(usize, &CellRun) + Sync),
) -> Vec<CellRun> {
    let cost = |spec: &RunSpec| {
        spec.resolve()
            .map_or(0, |r| r.steps * r.controller.actor_hidden)
    };
    let mut order: Vec<usize> = (0..specs.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(cost(&specs[i])));
    let results = parallel_map(
        &order,
        concurrent,
        |&i| {
            let run = executor.run(&specs[i], &|id| started(i, id));
            done(i, &run);
            run
        },
        &|_, _| {},
    );
    let mut by_index: Vec<Option<CellRun>> = (0..specs.len()).map(|_| None).collect();
    for (i, run) in order.into_iter().zip(results) {
        by_index[i] = Some(run);
    }
    by_index
        .into_iter()
        .map(|r| r.expect("every spec was run"))
        .collect()
}

/// The table of a sweep's runs, one row per scenario and pair, over the
/// cells whose runs have all ended with metrics (`aic table` is this too).
pub fn aggregate(
    spec: &SweepSpec,
    models: &[ModelDescription],
    runs: &[SweepRun],
) -> BTreeMap<String, Vec<TableRow>> {
    let mut table = BTreeMap::new();
    for scenario in &spec.scenarios {
        let mut rows = Vec::new();
        for cell in spec.cells() {
            let network = cell.network();
            let in_cell = |r: &&SweepRun| match cell {
                Cell::Pair(gs, gc) => r.network.is_none() && r.gamma_s == gs && r.gamma_c == gc,
                Cell::Links(l) => r.network.as_deref() == Some(l.name.as_str()),
            };
            let cell_runs: Vec<&SweepRun> = runs
                .iter()
                .filter(|r| &r.scenario == scenario)
                .filter(in_cell)
                .collect();
            let ended: Vec<(RunMetrics, bool)> = cell_runs
                .iter()
                .filter_map(|r| r.metrics.map(|m| (m, r.state == Phase::FINISHED)))
                .collect();
            if !cell_runs.iter().all(|r| r.state.is_final()) || ended.is_empty() {
                continue;
            }
            let run_spec = cell.spec(scenario, 0, spec.duration);
            let duration_s = run_spec
                .resolve_among(models)
                .map_or(0.0, |r| r.scenario.duration_s);
            let (gs, gc) = cell_runs
                .first()
                .map_or((1.0, 1.0), |r| (r.gamma_s, r.gamma_c));
            let mut row = aggregate_metrics(gs, gc, &ended, duration_s);
            row.network = network.map(str::to_string);
            rows.push(row);
        }
        table.insert(scenario.clone(), rows);
    }
    table
}

/// The aggregated table as markdown, for the sweep recording's text panel.
fn table_markdown(id: &str, table: &BTreeMap<String, Vec<TableRow>>) -> String {
    let mut md = format!("# Sweep `{id}`\n\n");
    for (system, rows) in table {
        md += &format!("## {}\n\n| network | γ̄_s | γ̄_c | OTE NRMSE mean | OTE PCC mean | PCTE NRMSE mean | PCTE PCC mean | settle s mean | diverged |\n|---|---|---|---|---|---|---|---|---|\n", system.to_uppercase());
        for r in rows {
            md += &format!(
                "| {} | {} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.3} | {} |\n",
                r.network.as_deref().unwrap_or("bernoulli"),
                r.gamma_s,
                r.gamma_c,
                r.ote.nrmse.mean,
                r.ote.pcc.mean,
                r.pcte.nrmse.mean,
                r.pcte.pcc.mean,
                r.settle_s.mean,
                r.diverged
            );
        }
        md += "\n";
    }
    md
}

/// A sweep's folder in the registry: `{runs_dir}/sweeps/{id}/` with
/// `sweep.json` (its view) and `recording.rrd`.
#[derive(Debug, Clone)]
pub struct SweepDir {
    pub dir: PathBuf,
}

impl SweepDir {
    pub fn new(runs_dir: &Path, id: &str) -> Self {
        Self {
            dir: runs_dir.join("sweeps").join(id),
        }
    }
    pub fn view_path(&self) -> PathBuf {
        self.dir.join("sweep.json")
    }
    pub fn recording_path(&self) -> PathBuf {
        self.dir.join("recording.rrd")
    }
    pub fn write(&self, view: &SweepView) -> Result<(), RegistryError> {
        registry::create_dir(&self.dir)?;
        registry::write_json(&self.view_path(), view)
    }
    pub fn read(&self) -> Result<SweepView, RegistryError> {
        registry::read_json(&self.view_path())
    }
}

/// One sweep of a service: its view, kept in its folder as it changes.
pub struct Sweep {
    view: Mutex<SweepView>,
    dir: Option<SweepDir>,
}

impl Sweep {
    /// The current view, with the table over the cells that have ended.
    pub fn view(&self) -> SweepView {
        let mut v = lock(&self.view).clone();
        if v.state == SweepState::Running {
            v.table = aggregate(&v.spec, &v.models, &v.runs);
        }
        v
    }

    fn update(&self, change: impl FnOnce(&mut SweepView)) {
        let mut view = lock(&self.view);
        change(&mut view);
        if let Some(dir) = &self.dir {
            if let Err(e) = dir.write(&view) {
                tracing::warn!(sweep = %view.id, error = %e, "writing the sweep");
            }
        }
    }

    /// Runs the whole grid through `executor` (blocking), then records and
    /// aggregates it.
    pub fn run(&self, specs: &[RunSpec], executor: &dyn Executor) {
        let all: Vec<usize> = (0..specs.len()).collect();
        self.run_only(specs, &all, executor);
    }

    /// Runs what a restart of the service cut short (blocking): the runs
    /// that had not ended, the ended ones kept as they are.
    pub fn resume(&self, executor: &dyn Executor) {
        let (spec, pending, total, models) = {
            let v = lock(&self.view);
            let pending: Vec<usize> = (0..v.runs.len())
                .filter(|&i| !v.runs[i].state.is_final())
                .collect();
            (v.spec.clone(), pending, v.runs.len(), v.models.clone())
        };
        match spec.run_specs_among(&models) {
            Ok(specs) if specs.len() == total => self.run_only(&specs, &pending, executor),
            Ok(specs) => self.fail(format!(
                "cannot resume it: its spec now makes {} runs, it had {total}",
                specs.len()
            )),
            Err(e) => self.fail(format!("cannot resume it: {e}")),
        }
    }

    /// Whether some run has not ended.
    pub fn has_pending_runs(&self) -> bool {
        lock(&self.view).runs.iter().any(|r| !r.state.is_final())
    }

    /// Ends the sweep as failed for `reason`, each run that had not ended
    /// failed with it, the table over the runs that had.
    pub fn fail(&self, reason: String) {
        self.update(|v| {
            for r in v.runs.iter_mut().filter(|r| !r.state.is_final()) {
                r.state = Phase::Ended(Outcome::Failed);
                r.reason = Some(reason.clone());
                v.done += 1;
                v.failed += 1;
            }
            v.table = aggregate(&v.spec, &v.models, &v.runs);
            v.reason = Some(reason);
            v.state = SweepState::Failed;
        });
    }

    /// Runs `specs[i]` for each `i` of `indices` (the runs of the view with
    /// those indices), records every ended run, and aggregates the grid.
    fn run_only(&self, specs: &[RunSpec], indices: &[usize], executor: &dyn Executor) {
        let (sweep_id, spec) = {
            let v = lock(&self.view);
            (v.id.clone(), v.spec.clone())
        };
        let recorder = self.dir.as_ref().and_then(|dir| {
            SweepRecorder::create(
                &dir.recording_path(),
                &sweep_id,
                &serde_json::to_string_pretty(&spec).unwrap_or_default(),
            )
            .map_err(|e| tracing::warn!(sweep = %sweep_id, error = %e, "cannot record the sweep"))
            .ok()
        });
        let recorder = Mutex::new(recorder);
        let record = |i: usize, r: &SweepRun| {
            if let Some(rec) = lock(&recorder).as_mut() {
                if let Err(e) = rec.run(i, &r.scenario, &r.label(), r.metrics.as_ref()) {
                    tracing::warn!(error = %e, "recording a sweep run");
                }
            }
        };
        // A resumed sweep's recording is written anew: the runs it keeps first.
        for (i, r) in lock(&self.view).runs.iter().enumerate() {
            if r.state.is_final() {
                record(i, r);
            }
        }
        let pending: Vec<RunSpec> = indices.iter().map(|&i| specs[i].clone()).collect();
        run_grid(
            &pending,
            spec.max_concurrent,
            executor,
            &|j, id| {
                self.update(|v| {
                    v.runs[indices[j]].id = Some(id.to_string());
                    v.runs[indices[j]].state = Phase::Running;
                })
            },
            &|j, run| {
                self.update(|v| {
                    let r = &mut v.runs[indices[j]];
                    r.ended(run);
                    record(indices[j], r);
                    let failed = r.state != Phase::FINISHED;
                    v.done += 1;
                    if failed {
                        v.failed += 1;
                    }
                })
            },
        );
        let table = {
            let v = lock(&self.view);
            aggregate(&v.spec, &v.models, &v.runs)
        };
        let recording = lock(&recorder)
            .take()
            .map(|r| r.finish(&table_markdown(&sweep_id, &table)))
            .and_then(|written| match written {
                Ok(path) => Some(path.display().to_string()),
                Err(e) => {
                    tracing::warn!(sweep = %sweep_id, error = %e, "finishing the sweep recording");
                    None
                }
            });
        self.update(|v| {
            v.table = table;
            v.recording = recording;
            v.state = SweepState::Finished;
        });
    }
}

/// The sweeps of a service, kept in `{runs_dir}/sweeps/` when it has one.
#[derive(Default)]
pub struct Sweeps {
    next: AtomicU64,
    runs_dir: Option<PathBuf>,
    /// The controller service whose sweeps these are.
    owner: Option<String>,
    sweeps: Mutex<BTreeMap<String, Arc<Sweep>>>,
    unfinished: Mutex<Vec<Arc<Sweep>>>,
}

impl Sweeps {
    /// The sweeps in `runs_dir` (none without one), for the controller
    /// service `owner` (`None`: any). A sweep of `owner` that was running
    /// when the service stopped is to be resumed ([`Sweeps::take_unfinished`]):
    /// its ended runs are kept, the others queued again, each run that was
    /// in flight with a failed attempt saying so. Another service's running
    /// sweep is served as it is.
    pub fn load(runs_dir: Option<PathBuf>, owner: Option<&str>) -> Self {
        let mut sweeps = BTreeMap::new();
        let mut unfinished = Vec::new();
        if let Some(entries) = runs_dir
            .as_ref()
            .and_then(|d| std::fs::read_dir(d.join("sweeps")).ok())
        {
            for entry in entries.filter_map(Result::ok) {
                let dir = SweepDir { dir: entry.path() };
                let Ok(mut view) = dir.read() else { continue };
                let ours =
                    owner.is_none() || view.controller.as_deref().is_none_or(|c| Some(c) == owner);
                let cut_short = view.state == SweepState::Running && ours;
                if cut_short {
                    view.resumes += 1;
                    for r in view.runs.iter_mut().filter(|r| !r.state.is_final()) {
                        if let Some(run) = r.id.take() {
                            r.attempts.push(Attempt {
                                run: Some(run),
                                plant: None,
                                outcome: Outcome::Failed,
                                reason: Some(
                                    "the controller service stopped during the run".into(),
                                ),
                            });
                        }
                        (r.state, r.reason, r.metrics) = (Phase::Queued, None, None);
                    }
                    if let Err(e) = dir.write(&view) {
                        tracing::warn!(sweep = %view.id, error = %e, "queueing the sweep's runs again");
                    }
                }
                let id = view.id.clone();
                let sweep = Arc::new(Sweep {
                    view: Mutex::new(view),
                    dir: Some(dir),
                });
                if cut_short {
                    unfinished.push(sweep.clone());
                }
                sweeps.insert(id, sweep);
            }
        }
        Self {
            next: AtomicU64::new(0),
            runs_dir,
            owner: owner.map(str::to_string),
            sweeps: Mutex::new(sweeps),
            unfinished: Mutex::new(unfinished),
        }
    }

    /// The sweeps a restart cut short, once: whoever takes them resumes
    /// ([`Sweep::resume`]) or fails ([`Sweep::fail`]) each.
    pub fn take_unfinished(&self) -> Vec<Arc<Sweep>> {
        std::mem::take(&mut *lock(&self.unfinished))
    }

    pub fn get(&self, id: &str) -> Option<Arc<Sweep>> {
        lock(&self.sweeps).get(id).cloned()
    }

    /// Every sweep's view, newest first.
    pub fn list(&self) -> Vec<SweepView> {
        let mut views: Vec<SweepView> = lock(&self.sweeps).values().map(|s| s.view()).collect();
        views.reverse();
        views
    }

    /// A new sweep of `spec`, queued (nothing runs until [`Sweep::run`]),
    /// with its grid; `models` describe its scenarios that are not presets.
    pub fn create(
        &self,
        spec: SweepSpec,
        models: Vec<ModelDescription>,
    ) -> Result<(Arc<Sweep>, Vec<RunSpec>), FieldError> {
        let specs = spec.run_specs_among(&models)?;
        let n = self.next.fetch_add(1, Ordering::Relaxed) + 1;
        let id = format!("sweep-{}-{n}", registry::now_unix_ms());
        let view = SweepView {
            id: id.clone(),
            state: SweepState::Running,
            reason: None,
            total: specs.len(),
            done: 0,
            failed: 0,
            runs: spec.queued_runs(&specs),
            table: BTreeMap::new(),
            recording: None,
            resumes: 0,
            controller: self.owner.clone(),
            models,
            spec,
        };
        let dir = self.runs_dir.as_deref().map(|d| SweepDir::new(d, &id));
        let sweep = Arc::new(Sweep {
            view: Mutex::new(view),
            dir,
        });
        sweep.update(|_| {});
        lock(&self.sweeps).insert(id, sweep.clone());
        Ok((sweep, specs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_map_keeps_order_and_reports_progress() {
        let items: Vec<u64> = (0..50).collect();
        let calls = AtomicUsize::new(0);
        let out = parallel_map(&items, 3, |x| x * x, &|_, total| {
            assert_eq!(total, 50);
            calls.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(out, items.iter().map(|x| x * x).collect::<Vec<_>>());
        assert_eq!(calls.load(Ordering::Relaxed), 50);
    }

    #[test]
    fn bad_sweep_specs_name_their_place() {
        let mut spec = SweepSpec::paper(2, 0);
        spec.pairs[1][0] = 1.5;
        assert_eq!(spec.run_specs().unwrap_err().field, "pairs[1][0]");
        let mut spec = SweepSpec::paper(2, 0);
        spec.scenarios.push("nope".into());
        assert_eq!(spec.run_specs().unwrap_err().field, "scenarios[2]");
        let spec = SweepSpec::paper(1000, 0);
        assert_eq!(spec.run_specs().unwrap_err().field, "reps");
        let spec = SweepSpec::paper(5, u64::MAX - 1);
        assert_eq!(spec.run_specs().unwrap_err().field, "first_seed");
        assert_eq!(
            SweepSpec::paper(2, u64::MAX - 1).run_specs().unwrap().len(),
            20
        );
        assert_eq!(SweepSpec::paper(3, 7).run_specs().unwrap().len(), 30);
    }

    /// Runs a short grid in process and keeps it; a second service on the
    /// same folder serves it again; a sweep cut short resumes (or fails).
    #[test]
    fn sweeps_are_kept_in_the_registry_and_survive_a_restart() {
        let dir = std::env::temp_dir().join(format!("aic-sweep-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut spec = SweepSpec::paper(1, 0);
        spec.pairs.truncate(2);
        spec.duration = Some(0.5);
        let sweeps = Sweeps::load(Some(dir.clone()), Some("c1"));
        let (sweep, specs) = sweeps.create(spec.clone(), Vec::new()).unwrap();
        sweep.run(&specs, &InProcess);
        let done = sweep.view();
        assert_eq!(done.state, SweepState::Finished);
        assert_eq!((done.total, done.done, done.failed), (4, 4, 0));
        assert_eq!(done.table["simo"].len(), 2);
        assert!(done.recording.is_some());
        // The same numbers as running each spec alone.
        for (run, spec) in done.runs.iter().zip(&specs) {
            let alone = simulate(&spec.resolve().unwrap()).unwrap();
            assert_eq!(run.metrics, Some(alone.metrics));
        }
        // Cut short by a restart: one run ended, one in flight, two queued.
        let cut_short = |sweeps: &Sweeps| {
            let (cut, specs) = sweeps.create(spec.clone(), Vec::new()).unwrap();
            cut.update(|v| {
                v.runs[0].ended(&InProcess.run(&specs[0], &|_| {}));
                v.done = 1;
                v.runs[1].id = Some("c1-7".into());
                v.runs[1].state = Phase::Running;
            });
            cut.view().id
        };
        let (resumable, failing) = (cut_short(&sweeps), cut_short(&sweeps));

        // Another service on the same folder leaves c1's running sweeps be.
        let other = Sweeps::load(Some(dir.clone()), Some("c2"));
        assert!(other.take_unfinished().is_empty());
        let untouched = other.get(&resumable).unwrap().view();
        assert_eq!(
            (untouched.state, untouched.resumes),
            (SweepState::Running, 0)
        );
        assert_eq!(untouched.runs[1].state, Phase::Running);
        assert_eq!(untouched.controller.as_deref(), Some("c1"));

        let again = Sweeps::load(Some(dir.clone()), Some("c1"));
        assert_eq!(again.get(&done.id).unwrap().view(), done);
        let unfinished = again.take_unfinished();
        assert_eq!(unfinished.len(), 2);
        assert!(again.take_unfinished().is_empty(), "taken once");
        let queued = again.get(&resumable).unwrap().view();
        assert_eq!((queued.state, queued.resumes), (SweepState::Running, 1));
        assert_eq!(queued.runs[0].state, Phase::FINISHED);
        assert_eq!(queued.runs[1].state, Phase::Queued);
        assert_eq!(queued.runs[1].id, None);
        assert_eq!(queued.runs[1].attempts[0].run.as_deref(), Some("c1-7"));
        assert_eq!(queued.runs[1].attempts[0].outcome, Outcome::Failed);

        // Resumed, only the runs that had not ended run; the result is the
        // undisturbed sweep's.
        struct Counting(AtomicUsize);
        impl Executor for Counting {
            fn run(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> CellRun {
                self.0.fetch_add(1, Ordering::Relaxed);
                InProcess.run(spec, started)
            }
        }
        let counting = Counting(AtomicUsize::new(0));
        again.get(&resumable).unwrap().resume(&counting);
        assert_eq!(counting.0.load(Ordering::Relaxed), 3);
        let resumed = again.get(&resumable).unwrap().view();
        assert_eq!(resumed.state, SweepState::Finished);
        assert_eq!((resumed.total, resumed.done, resumed.failed), (4, 4, 0));
        assert_eq!(resumed.table, done.table);
        assert!(resumed.recording.is_some());
        for (r, d) in resumed.runs.iter().zip(&done.runs) {
            assert_eq!(r.metrics, d.metrics);
        }
        let tries: Vec<Outcome> = resumed.runs[1].attempts.iter().map(|a| a.outcome).collect();
        assert_eq!(tries, [Outcome::Failed, Outcome::Finished]);
        assert!(resumed.runs[2].attempts.is_empty());

        // One that cannot be resumed ends failed, saying why.
        again.get(&failing).unwrap().fail("no plant came up".into());
        let failed = again.get(&failing).unwrap().view();
        assert_eq!(failed.state, SweepState::Failed);
        assert_eq!(failed.reason.as_deref(), Some("no plant came up"));
        assert_eq!((failed.done, failed.failed), (4, 3));
        assert_eq!(failed.runs[0].state, Phase::FINISHED);
        assert_eq!(failed.runs[1].state, Phase::Ended(Outcome::Failed));

        // A third start: nothing left to resume, both served as they ended.
        let third = Sweeps::load(Some(dir.clone()), Some("c1"));
        assert!(third.take_unfinished().is_empty());
        assert_eq!(third.get(&resumable).unwrap().view(), resumed);
        assert_eq!(third.get(&failing).unwrap().view(), failed);
        assert_eq!(third.list().len(), 3);
        std::fs::remove_dir_all(&dir).ok();
    }
}

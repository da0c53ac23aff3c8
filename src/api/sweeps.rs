//! Sweeps: a grid of scenarios × dropout pairs × seeds run over the bus with
//! bounded concurrency, aggregated into the paper's table shape with the same
//! code as `aic table` ([`crate::table::aggregate_metrics`]). The paper's
//! table is the default grid: `POST /sweeps {}`.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::Json;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{ApiError, ApiJson, AppState};
use crate::bus::messages::RunState;
use crate::record::SweepRecorder;
use crate::scenario::RunSpec;
use crate::sim::RunMetrics;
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

/// `POST /sweeps`: every field has the paper's table as its default.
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
}

impl SweepSpec {
    /// The grid's run specs, scenario-major, then pair, then seed; checked.
    pub fn run_specs(&self) -> Result<Vec<RunSpec>, ApiError> {
        if self.scenarios.is_empty() {
            return Err(ApiError::invalid(
                "scenarios",
                "must name at least one scenario",
            ));
        }
        if self.pairs.is_empty() {
            return Err(ApiError::invalid(
                "pairs",
                "must hold at least one [gamma_s, gamma_c]",
            ));
        }
        if self.reps == 0 {
            return Err(ApiError::invalid("reps", "must be ≥ 1"));
        }
        if self.max_concurrent == 0 || self.max_concurrent > MAX_CONCURRENT {
            return Err(ApiError::invalid(
                "max_concurrent",
                format!(
                    "must be in 1..={MAX_CONCURRENT}, got {}",
                    self.max_concurrent
                ),
            ));
        }
        let total = self.scenarios.len() * self.pairs.len() * self.reps;
        if total > MAX_SWEEP_RUNS {
            return Err(ApiError::invalid(
                "reps",
                format!("the grid has {total} runs; at most {MAX_SWEEP_RUNS}"),
            ));
        }
        let mut specs = Vec::with_capacity(total);
        for (si, scenario) in self.scenarios.iter().enumerate() {
            for (pi, [gs, gc]) in self.pairs.iter().enumerate() {
                for rep in 0..self.reps as u64 {
                    let mut spec = RunSpec::new(scenario, *gs, *gc, self.first_seed + rep);
                    spec.duration = self.duration;
                    spec.resolve().map_err(|e| {
                        let field = match e.field_name() {
                            "scenario" => format!("scenarios[{si}]"),
                            "gamma_s" => format!("pairs[{pi}][0]"),
                            "gamma_c" => format!("pairs[{pi}][1]"),
                            other => other.to_string(),
                        };
                        let crate::scenario::SpecError::Field { reason, .. } = e;
                        ApiError::invalid(field, reason)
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
}

/// One run of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepRun {
    pub scenario: String,
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub seed: u64,
    /// The run's id once it has started.
    pub id: Option<String>,
    /// `queued`, `running`, or how it ended.
    pub state: String,
    pub metrics: Option<RunMetrics>,
}

/// `GET /sweeps/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepView {
    pub id: String,
    pub state: SweepState,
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
}

/// The answer to `POST /sweeps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepCreated {
    pub id: String,
    pub total: usize,
    pub links: SweepLinks,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepLinks {
    #[serde(rename = "self")]
    pub this: String,
}

/// The sweeps of this service (in memory: a sweep is a view over its runs,
/// which are in the registry).
#[derive(Default)]
pub struct Sweeps {
    next: std::sync::atomic::AtomicU64,
    sweeps: Mutex<BTreeMap<String, Arc<Mutex<SweepView>>>>,
}

impl Sweeps {
    fn get(&self, id: &str) -> Option<Arc<Mutex<SweepView>>> {
        self.sweeps
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(id)
            .cloned()
    }
}

fn lock(v: &Mutex<SweepView>) -> std::sync::MutexGuard<'_, SweepView> {
    v.lock().unwrap_or_else(|p| p.into_inner())
}

/// The table over the cells whose runs have all ended with metrics.
fn aggregate(view: &SweepView, specs: &[RunSpec]) -> BTreeMap<String, Vec<TableRow>> {
    let mut table = BTreeMap::new();
    for scenario in &view.spec.scenarios {
        let mut rows = Vec::new();
        for [gs, gc] in &view.spec.pairs {
            let cell: Vec<&SweepRun> = view
                .runs
                .iter()
                .filter(|r| &r.scenario == scenario && r.gamma_s == *gs && r.gamma_c == *gc)
                .collect();
            let ended: Vec<(RunMetrics, bool)> = cell
                .iter()
                .filter_map(|r| r.metrics.map(|m| (m, r.state == "finished")))
                .collect();
            let all_ended = cell
                .iter()
                .all(|r| r.state != "queued" && r.state != "running");
            if !all_ended || ended.is_empty() {
                continue;
            }
            let duration_s = specs
                .iter()
                .find(|s| &s.scenario == scenario)
                .and_then(|s| s.resolve().ok())
                .map_or(0.0, |r| r.scenario.duration_s);
            rows.push(aggregate_metrics(*gs, *gc, &ended, duration_s));
        }
        table.insert(scenario.clone(), rows);
    }
    table
}

pub async fn create_sweep(
    State(state): State<AppState>,
    ApiJson(spec): ApiJson<SweepSpec>,
) -> Result<(StatusCode, Json<SweepCreated>), ApiError> {
    let specs = spec.run_specs()?;
    state.runs_dir()?;
    let alive = state
        .controller
        .alive_plants()
        .await
        .map_err(|e| ApiError::Unavailable(e.to_string()))?;
    if alive.is_empty() {
        return Err(crate::bus::controller::StartError::NoPlant("the bus".into()).into());
    }
    let n = state
        .sweeps
        .next
        .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        + 1;
    let id = format!("sweep-{}-{n}", crate::registry::now_unix_ms());
    let view = Arc::new(Mutex::new(SweepView {
        id: id.clone(),
        state: SweepState::Running,
        total: specs.len(),
        done: 0,
        failed: 0,
        runs: specs
            .iter()
            .map(|s| SweepRun {
                scenario: s.scenario.clone(),
                gamma_s: s.gamma_s,
                gamma_c: s.gamma_c,
                seed: s.seed,
                id: None,
                state: "queued".into(),
                metrics: None,
            })
            .collect(),
        table: BTreeMap::new(),
        recording: None,
        spec: spec.clone(),
    }));
    state
        .sweeps
        .sweeps
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .insert(id.clone(), view.clone());
    let recording_path = state
        .runs_dir()?
        .join("sweeps")
        .join(&id)
        .join("recording.rrd");
    let recorder = SweepRecorder::create(
        &recording_path,
        &id,
        &serde_json::to_string_pretty(&spec).unwrap_or_default(),
    )
    .map_err(|e| ApiError::Internal(format!("cannot record the sweep: {e}")))?;
    tokio::spawn(run_sweep(
        state.clone(),
        view,
        specs.clone(),
        spec.max_concurrent,
        spec.record,
        recorder,
    ));
    Ok((
        StatusCode::CREATED,
        Json(SweepCreated {
            links: SweepLinks {
                this: format!("/sweeps/{id}"),
            },
            id,
            total: specs.len(),
        }),
    ))
}

async fn run_sweep(
    state: AppState,
    view: Arc<Mutex<SweepView>>,
    specs: Vec<RunSpec>,
    max_concurrent: usize,
    record: bool,
    recorder: SweepRecorder,
) {
    let recorder = Arc::new(Mutex::new(Some(recorder)));
    let permits = Arc::new(tokio::sync::Semaphore::new(max_concurrent));
    let mut tasks = Vec::new();
    for (index, spec) in specs.iter().cloned().enumerate() {
        let permit = permits.clone().acquire_owned().await;
        let (state, view, recorder) = (state.clone(), view.clone(), recorder.clone());
        tasks.push(tokio::spawn(async move {
            let _permit = permit;
            lock(&view).runs[index].state = "running".into();
            let (ended, id, metrics) =
                match state.controller.start_run_with(spec, None, record).await {
                    Ok(handle) => {
                        let id = handle.run.clone();
                        lock(&view).runs[index].id = Some(id.clone());
                        let report = handle.wait().await;
                        (report.state, Some(id), report.metrics)
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "a sweep run did not start");
                        (RunState::Failed, None, None)
                    }
                };
            let mut v = lock(&view);
            let r = &mut v.runs[index];
            // A run reported as merely started has not ended properly.
            r.state = match ended {
                RunState::Started => "failed",
                s => s.name(),
            }
            .into();
            if id.is_some() {
                r.id = id;
            }
            r.metrics = metrics;
            let label = format!(
                "{} γ̄_s={} γ̄_c={} seed={} → {} ({})",
                r.scenario,
                r.gamma_s,
                r.gamma_c,
                r.seed,
                r.state,
                r.id.as_deref().unwrap_or("not started")
            );
            if let Some(rec) = recorder.lock().unwrap_or_else(|p| p.into_inner()).as_mut() {
                if let Err(e) = rec.run(index, &r.scenario, &label, r.metrics.as_ref()) {
                    tracing::warn!(error = %e, "recording a sweep run");
                }
            }
            let failed = r.state != "finished";
            v.done += 1;
            if failed {
                v.failed += 1;
            }
        }));
    }
    for t in tasks {
        let _ = t.await;
    }
    let table = aggregate(&lock(&view), &specs);
    let recorder = recorder.lock().unwrap_or_else(|p| p.into_inner()).take();
    let recording = match recorder.map(|r| r.finish(&table_markdown(&lock(&view).id, &table))) {
        Some(Ok(path)) => Some(path.display().to_string()),
        Some(Err(e)) => {
            tracing::warn!(error = %e, "finishing the sweep recording");
            None
        }
        None => None,
    };
    let mut v = lock(&view);
    v.table = table;
    v.recording = recording;
    v.state = SweepState::Finished;
}

/// The aggregated table as markdown, for the sweep recording's text panel.
fn table_markdown(id: &str, table: &BTreeMap<String, Vec<TableRow>>) -> String {
    let mut md = format!("# Sweep `{id}`\n\n");
    for (system, rows) in table {
        md += &format!("## {}\n\n| γ̄_s | γ̄_c | OTE NRMSE mean | OTE PCC mean | PCTE NRMSE mean | PCTE PCC mean | settle s mean |\n|---|---|---|---|---|---|---|\n", system.to_uppercase());
        for r in rows {
            md += &format!(
                "| {} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.3} |\n",
                r.gamma_s,
                r.gamma_c,
                r.ote.nrmse.mean,
                r.ote.pcc.mean,
                r.pcte.nrmse.mean,
                r.pcte.pcc.mean,
                r.settle_s.mean
            );
        }
        md += "\n";
    }
    md
}

pub async fn get_sweep(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SweepView>, ApiError> {
    let view = state
        .sweeps
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no sweep `{id}`")))?;
    let mut v = lock(&view).clone();
    if v.state == SweepState::Running {
        let specs = v.spec.run_specs().unwrap_or_default();
        v.table = aggregate(&v, &specs);
    }
    Ok(Json(v))
}

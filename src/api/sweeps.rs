//! `POST /sweeps` and `GET /sweeps/{id}`: thin handlers over
//! [`crate::sweep`], whose grid runner runs each sweep over the bus
//! ([`OverTheBus`]) and keeps it in the registry. The paper's table is the
//! default grid: `POST /sweeps {}`.

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{ApiError, ApiJson, ApiPath, AppState};
use crate::model::ModelDescription;
use crate::scenario::scenario;
pub use crate::sweep::{SweepSpec, SweepView, MAX_CONCURRENT, MAX_SWEEP_RUNS};
use crate::sweeps::{wait_for_plants, OverTheBus};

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
    /// The sweep's recording, followed while the sweep runs.
    pub live_recording: String,
    /// The Rerun web viewer on the sweep's recording, for a browser.
    pub view: String,
}

pub async fn create_sweep(
    State(state): State<AppState>,
    ApiJson(spec): ApiJson<SweepSpec>,
) -> Result<(StatusCode, Json<SweepCreated>), ApiError> {
    // A grid of presets only is checked before the bus is asked anything.
    let presets_only = spec.scenarios.iter().all(|s| scenario(s).is_some());
    if presets_only {
        spec.run_specs()?;
    }
    state.runs_dir()?;
    let alive = state
        .controller
        .alive_plants()
        .await
        .map_err(|e| ApiError::Unavailable(e.to_string()))?;
    if alive.is_empty() {
        let prefix = state.controller.keys().prefix().to_string();
        return Err(crate::bus::controller::StartError::NoPlant(prefix).into());
    }
    if let Some((i, missing)) = spec
        .plants
        .iter()
        .enumerate()
        .find(|(_, p)| !alive.contains(p))
    {
        return Err(ApiError::invalid(
            format!("plants[{i}]"),
            format!(
                "plant `{missing}` is not alive (alive: {})",
                alive.join(", ")
            ),
        ));
    }
    let models = match presets_only {
        true => Vec::new(),
        false => advertised_models(&state, &spec).await?,
    };
    let executor = over_the_bus(state.controller.clone(), &spec);
    let (sweep, specs) = state.sweeps.create(spec, models)?;
    let id = sweep.view().id;
    // The grid runner blocks its threads on the runtime for each run.
    let total = specs.len();
    tokio::task::spawn_blocking(move || sweep.run(&specs, &executor));
    Ok((
        StatusCode::CREATED,
        Json(SweepCreated {
            links: SweepLinks {
                this: format!("/sweeps/{id}"),
                live_recording: format!("/sweeps/{id}/recording.rrd"),
                view: format!("/sweeps/{id}/view"),
            },
            id,
            total,
        }),
    ))
}

/// The answer to `GET /sweeps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepList {
    /// Every sweep of this service (kept in its runs folder), newest first.
    pub sweeps: Vec<SweepView>,
}

pub async fn list_sweeps(State(state): State<AppState>) -> Json<SweepList> {
    Json(SweepList {
        sweeps: state.sweeps.list(),
    })
}

/// How a sweep of `spec` runs its grid: over the bus on this runtime,
/// recorded and on the plants as `spec` says.
fn over_the_bus(
    controller: std::sync::Arc<crate::bus::controller::ControllerService>,
    spec: &SweepSpec,
) -> OverTheBus {
    OverTheBus {
        runtime: tokio::runtime::Handle::current(),
        controller,
        record: spec.record,
        plants: spec.plants.clone(),
    }
}

pub async fn get_sweep(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<SweepView>, ApiError> {
    let sweep = state
        .sweeps
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no sweep `{id}`")))?;
    Ok(Json(sweep.view()))
}

/// How long a restarted service waits for a sweep's plants (the ones it
/// names, else any) before it resumes on those that came up, or gives up.
pub const RESUME_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// Resumes, in the background, every sweep that a restart of the service
/// cut short, once the plants it names are alive (any plant for a sweep that
/// names none) or on those of them alive after [`RESUME_WAIT`]; with none, the
/// sweep fails saying so. Needs a tokio runtime; the returned tasks end with the
/// sweeps.
pub fn resume_sweeps(state: &AppState) -> Vec<tokio::task::JoinHandle<()>> {
    state
        .sweeps
        .take_unfinished()
        .into_iter()
        .map(|sweep| {
            let controller = state.controller.clone();
            tokio::spawn(async move {
                let view = sweep.view();
                // With nothing left to run it only needs its table and recording.
                let alive = if sweep.has_pending_runs() {
                    wait_for_plants(&controller, &view.spec.plants, RESUME_WAIT).await
                } else {
                    Ok(vec![String::new()])
                };
                if !matches!(&alive, Ok(plants) if !plants.is_empty()) {
                    let why = alive.err().map_or(String::new(), |e| format!(": {e}"));
                    sweep.fail(format!(
                        "not resumed: none of its plant services came up within {} s of the restart{why}",
                        RESUME_WAIT.as_secs()
                    ));
                    return;
                }
                tracing::info!(sweep = %view.id, done = view.done, total = view.total, "resuming the sweep");
                let executor = over_the_bus(controller, &view.spec);
                let resumed = tokio::task::spawn_blocking(move || sweep.resume(&executor)).await;
                if let Err(e) = resumed {
                    tracing::warn!(sweep = %view.id, error = %e, "resuming the sweep");
                }
            })
        })
        .collect()
}

/// The description of each of the sweep's scenarios that is not a preset,
/// as the first alive plant (of the sweep's `plants`, when it names some)
/// advertising it does; a scenario none advertises is left out, for the
/// grid's check to name.
async fn advertised_models(
    state: &AppState,
    spec: &SweepSpec,
) -> Result<Vec<ModelDescription>, ApiError> {
    let plants = state
        .controller
        .plants()
        .await
        .map_err(|e| ApiError::Unavailable(e.to_string()))?;
    let mut models: Vec<ModelDescription> = Vec::new();
    for name in spec.scenarios.iter().filter(|s| scenario(s).is_none()) {
        let found = plants
            .iter()
            .filter(|p| spec.plants.is_empty() || spec.plants.contains(&p.id))
            .flat_map(|p| &p.models)
            .find(|m| &m.name == name);
        if let (Some(model), false) = (found, models.iter().any(|m| &m.name == name)) {
            models.push(model.clone());
        }
    }
    Ok(models)
}

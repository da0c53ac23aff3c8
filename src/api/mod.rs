//! The REST API (DESIGN §6): start, watch and stop runs and sweeps over the
//! controller service, and serve their recordings. `app(state)` is the whole
//! router, so that tests drive it without a socket; [`serve`] hosts it.
//!
//! Handlers are thin: they validate, call [`ControllerService`], and read the
//! run registry ([`crate::registry`]). Every failure is an [`ApiError`], and
//! so is every rejection before a handler runs: bodies, query strings and path
//! parameters come through [`ApiJson`], [`ApiQuery`] and [`ApiPath`], which
//! name the offending field; an unknown route is a JSON 404, a method a route
//! lacks a JSON 405 with `Allow`; [`error::json_errors`] catches the rest.

pub mod auth;
pub mod error;
pub mod openapi;
pub mod page;
pub mod sweeps;
pub mod viewer;

use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::extract::path::ErrorKind as PathErrorKind;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, FromRequestParts, Path, Query, Request, State};
use axum::http::request::Parts;
use axum::http::{header, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::bus::controller::ControllerService;
use crate::observe::LiveRuns;
use crate::registry::{self, RunDir, RunOutcome};
use crate::run::Phase;
use crate::scenario::{ResolvedValues, RunSpec};
use crate::sweeps::Sweeps;
use crate::wiring::ControllerStack;
pub use error::{ApiError, ErrorBody};

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    pub controller: Arc<ControllerService>,
    /// Where each run of the controller is.
    pub live: Arc<LiveRuns>,
    runs_dir: Option<std::path::PathBuf>,
    pub sweeps: Arc<Sweeps>,
    /// The tokens it takes; `None`: open to whoever reaches it.
    pub tokens: Option<Arc<auth::Tokens>>,
}

impl AppState {
    /// The API over a controller service and its observers; the sweeps kept
    /// in its runs folder are served again.
    pub fn new(stack: &ControllerStack) -> Self {
        Self {
            sweeps: Arc::new(Sweeps::load(
                stack.runs_dir.clone(),
                Some(stack.service.id()),
            )),
            controller: stack.service.clone(),
            live: stack.live.clone(),
            runs_dir: stack.runs_dir.clone(),
            tokens: None,
        }
    }

    /// The API taking only `tokens` (`None`: open).
    pub fn with_tokens(mut self, tokens: Option<Arc<auth::Tokens>>) -> Self {
        self.tokens = tokens;
        self
    }
    fn runs_dir(&self) -> Result<&std::path::Path, ApiError> {
        self.runs_dir.as_deref().ok_or_else(|| {
            ApiError::Internal("this controller service keeps no runs folder".into())
        })
    }
}

/// The router with every endpoint.
pub fn app(state: AppState) -> Router {
    Router::new()
        .route("/runs", post(create_run).get(list_runs))
        .route("/runs/{id}", get(get_run))
        .route("/runs/{id}/stop", post(stop_run))
        .route("/runs/{id}/recording", get(get_recording))
        .route("/runs/{id}/recording.rrd", get(viewer::run_recording_rrd))
        .route("/runs/{id}/view", get(viewer::view_run))
        .route("/scenarios", get(list_scenarios))
        .route("/plants", get(list_plants))
        .route("/controllers", get(list_controllers))
        .route(
            "/sweeps",
            post(sweeps::create_sweep).get(sweeps::list_sweeps),
        )
        .route("/sweeps/{id}", get(sweeps::get_sweep))
        .route(
            "/sweeps/{id}/recording.rrd",
            get(viewer::sweep_recording_rrd),
        )
        .route("/sweeps/{id}/view", get(viewer::view_sweep))
        .route("/viewer", get(viewer::viewer_root))
        .route("/viewer/", get(viewer::viewer_index))
        .route("/viewer/{file}", get(viewer::viewer_file))
        .route("/openapi.json", get(openapi_json))
        .route("/healthz", get(healthz))
        // The web page and its forms' targets (HTML, not part of the REST contract).
        .route("/", get(page::index))
        .route("/ui/live", get(page::live))
        .route("/ui/runs", post(page::start_run))
        .route("/ui/sweeps", post(page::start_sweep))
        .route("/ui/runs/{id}/stop", post(page::stop_run))
        .route("/ui/signin", post(page::sign_in))
        .route("/ui/signout", post(page::sign_out))
        // After every route: it is set on the routes registered so far.
        .method_not_allowed_fallback(|method: Method, uri: Uri| async move {
            ApiError::MethodNotAllowed(format!(
                "{} does not answer {method}; the `Allow` header lists what it does",
                uri.path()
            ))
        })
        .fallback(|| async { ApiError::NotFound("no such endpoint; see GET /openapi.json".into()) })
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::require,
        ))
        .layer(axum::middleware::map_response(error::json_errors))
        .with_state(state)
}

/// Serves the API on `listener` until `shutdown` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: AppState,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, app(state))
        .with_graceful_shutdown(shutdown)
        .await
}

/// A JSON body: not declared as JSON → 415; over the body limit → 413; not
/// JSON → 400; JSON that does not fit `T` → 422 naming the field.
pub struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let content_type = req
            .headers()
            .get(header::CONTENT_TYPE)
            .map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned());
        if !content_type
            .as_deref()
            .is_some_and(error::is_json_content_type)
        {
            return Err(ApiError::UnsupportedMediaType(format!(
                "the body must be JSON, sent with `Content-Type: application/json` (got {})",
                content_type.map_or("no Content-Type".into(), |c| format!("`{c}`"))
            )));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|e| {
            if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::PayloadTooLarge(e.body_text())
            } else {
                ApiError::MalformedJson(e.body_text())
            }
        })?;
        parse_body(&bytes).map(ApiJson)
    }
}

/// Query parameters: a parameter that does not parse as its type → 422
/// naming it.
pub struct ApiQuery<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        Query::<T>::try_from_uri(&parts.uri)
            .map(|Query(value)| ApiQuery(value))
            .map_err(|rejection| match rejection {
                QueryRejection::FailedToDeserializeQueryString(e) => {
                    // The source is serde's message, without axum's preamble.
                    let message = std::error::Error::source(&e)
                        .map_or_else(|| e.body_text(), |inner| inner.to_string());
                    let (field, detail) = split_parameter(&message);
                    ApiError::invalid(field, detail)
                }
                other => ApiError::BadRequest(other.body_text()),
            })
    }
}

/// Splits a query deserialisation message into the parameter it blames and
/// why. `serde_path_to_error` puts the parameter first (`limit: invalid
/// digit found in string`); serde itself names an unknown, missing or
/// repeated one in backticks (``duplicate field `limit` ``).
fn split_parameter(message: &str) -> (String, String) {
    let named = ["unknown field", "missing field", "duplicate field"]
        .iter()
        .any(|p| message.starts_with(p))
        .then(|| message.split('`').nth(1))
        .flatten();
    if let Some(name) = named {
        return (name.to_string(), message.to_string());
    }
    match message.split_once(": ") {
        Some((path, why))
            if !path.is_empty()
                && path
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')) =>
        {
            (path.to_string(), why.to_string())
        }
        _ => ("query".to_string(), message.to_string()),
    }
}

/// Path parameters: a segment that does not decode or parse (`%FF` is no
/// UTF-8) → 422 naming the parameter.
pub struct ApiPath<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + Send> FromRequestParts<S> for ApiPath<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match Path::<T>::from_request_parts(parts, state).await {
            Ok(Path(value)) => Ok(ApiPath(value)),
            Err(PathRejection::FailedToDeserializePathParams(e)) => {
                let field = match e.kind() {
                    PathErrorKind::ParseErrorAtKey { key, .. }
                    | PathErrorKind::InvalidUtf8InPathParam { key }
                    | PathErrorKind::DeserializeError { key, .. } => key.clone(),
                    _ => "path".to_string(),
                };
                Err(ApiError::invalid(field, e.body_text()))
            }
            // The route has no such parameter: a bug here, not the caller's.
            Err(other) => Err(ApiError::Internal(other.body_text())),
        }
    }
}

/// Parses a request body as `T`, telling a syntax error from a bad field.
pub fn parse_body<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| ApiError::MalformedJson(e.to_string()))?;
    parse_value(value)
}

/// A JSON value as `T`, naming the bad field when it does not fit.
pub fn parse_value<T: DeserializeOwned>(value: serde_json::Value) -> Result<T, ApiError> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        // An unknown or missing field is named by serde, not by the path.
        let named = inner
            .split('`')
            .nth(1)
            .filter(|_| inner.starts_with("unknown field") || inner.starts_with("missing field"));
        // serde_path_to_error already ends the path with an unknown field's name.
        let field = match (path.as_str(), named) {
            (".", Some(n)) => n.to_string(),
            (p, Some(n)) if p == n || p.ends_with(&format!(".{n}")) => p.to_string(),
            (p, Some(n)) => format!("{p}.{n}"),
            (p, None) => p.to_string(),
        };
        ApiError::invalid(field, inner)
    })
}

/// Links of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunLinks {
    #[serde(rename = "self")]
    pub this: String,
    pub stop: String,
    pub recording: String,
    /// The recording followed while it is written (`.rrd`, as the viewer wants).
    pub live_recording: String,
    /// The Rerun web viewer on the recording, for a browser.
    pub view: String,
}

impl RunLinks {
    fn of(id: &str) -> Self {
        Self {
            this: format!("/runs/{id}"),
            stop: format!("/runs/{id}/stop"),
            recording: format!("/runs/{id}/recording"),
            live_recording: format!("/runs/{id}/recording.rrd"),
            view: format!("/runs/{id}/view"),
        }
    }
}

/// The answer to `POST /runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunCreated {
    pub id: String,
    pub state: Phase,
    pub plant: String,
    pub links: RunLinks,
}

/// A run as `GET /runs/{id}` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunView {
    pub id: String,
    pub scenario: String,
    pub state: Phase,
    pub reason: Option<String>,
    pub plant: Option<String>,
    pub steps: u64,
    pub total_steps: u64,
    /// `steps / total_steps`.
    pub progress: f64,
    pub created_unix_ms: u64,
    pub updated_unix_ms: u64,
    /// Final metrics and loop statistics, once the run has ended.
    pub outcome: Option<RunOutcome>,
    /// Whether `GET …/recording` has a file to give.
    pub recording_ready: bool,
    /// Samples the recorder could not use and left out of the recording.
    pub recording_bad_payloads: u64,
    /// The run's spec as it was posted (`spec.json`).
    pub spec: Option<RunSpec>,
    /// What the spec resolved to: step, steps, initial state, reference,
    /// machine and the exact controller (`resolved.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolved: Option<ResolvedValues>,
    pub links: RunLinks,
}

/// One page of `GET /runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunList {
    pub runs: Vec<RunView>,
    pub total: usize,
    pub offset: usize,
    pub limit: usize,
    /// The `offset` of the next page, if there is one.
    pub next_offset: Option<usize>,
}

/// Paging of `GET /runs` (unknown parameters are ignored).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
pub struct Paging {
    #[serde(default)]
    pub offset: Option<usize>,
    #[serde(default)]
    pub limit: Option<usize>,
}

pub const DEFAULT_PAGE: usize = 50;
pub const MAX_PAGE: usize = 500;

/// The answer to `POST /runs/{id}/stop`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StopAccepted {
    pub id: String,
    /// `stopping`: the plant was told; poll the run for `stopped`.
    pub state: String,
}

/// The answer to `GET /healthz`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Health {
    /// `ok` when the bus answers and a plant service is alive, else `degraded`.
    pub status: String,
    pub bus_connected: bool,
    pub controller: String,
    pub alive_plants: Vec<String>,
    /// Runs of this service still going.
    pub active_runs: usize,
}

/// The view of a run: live progress from the controller if it runs here,
/// the registry otherwise.
fn run_view(state: &AppState, id: &str) -> Result<RunView, ApiError> {
    let dir = RunDir::new(state.runs_dir()?, id);
    let mut st = dir
        .state()
        .map_err(|_| ApiError::NotFound(format!("no run `{id}`")))?;
    if let Some(live) = state.live.get(id) {
        if !st.state.is_final() {
            st.steps = live.steps();
        }
    }
    let outcome = if st.state.is_final() {
        dir.outcome()
    } else {
        None
    };
    Ok(RunView {
        progress: if st.total_steps > 0 {
            st.steps as f64 / st.total_steps as f64
        } else {
            0.0
        },
        recording_ready: st.state.is_final() && dir.recording_path().exists(),
        spec: dir.spec().ok(),
        resolved: dir.resolved(),
        links: RunLinks::of(id),
        outcome,
        id: st.id,
        scenario: st.scenario,
        state: st.state,
        reason: st.reason,
        plant: st.plant,
        steps: st.steps,
        total_steps: st.total_steps,
        recording_bad_payloads: st.recording_bad_payloads,
        created_unix_ms: st.created_unix_ms,
        updated_unix_ms: st.updated_unix_ms,
    })
}

fn check_id(id: &str) -> Result<(), ApiError> {
    crate::bus::keys::check_chunk("run id", id)
        .map_err(|_| ApiError::NotFound(format!("no run `{id}`")))
}

async fn create_run(
    State(state): State<AppState>,
    ApiJson(spec): ApiJson<RunSpec>,
) -> Result<(StatusCode, Json<RunCreated>), ApiError> {
    state.runs_dir()?;
    let handle = state.controller.start_run(spec, None).await?;
    Ok((
        StatusCode::CREATED,
        Json(RunCreated {
            links: RunLinks::of(&handle.run),
            id: handle.run,
            state: Phase::Running,
            plant: handle.plant,
        }),
    ))
}

async fn list_runs(
    State(state): State<AppState>,
    ApiQuery(paging): ApiQuery<Paging>,
) -> Result<Json<RunList>, ApiError> {
    let limit = paging.limit.unwrap_or(DEFAULT_PAGE);
    if limit == 0 || limit > MAX_PAGE {
        return Err(ApiError::invalid(
            "limit",
            format!("must be in 1..={MAX_PAGE}, got {limit}"),
        ));
    }
    let offset = paging.offset.unwrap_or(0);
    let all = registry::list(state.runs_dir()?);
    let total = all.len();
    let runs = all
        .iter()
        .skip(offset)
        .take(limit)
        .filter_map(|s| run_view(&state, &s.id).ok())
        .collect();
    Ok(Json(RunList {
        runs,
        total,
        offset,
        limit,
        // Checked: any `offset` up to `usize::MAX` is a valid (empty) page.
        next_offset: offset.checked_add(limit).filter(|&next| next < total),
    }))
}

async fn get_run(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<RunView>, ApiError> {
    check_id(&id)?;
    run_view(&state, &id).map(Json)
}

async fn stop_run(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<(StatusCode, Json<StopAccepted>), ApiError> {
    check_id(&id)?;
    let view = run_view(&state, &id)?;
    if view.state.is_final() {
        return Err(ApiError::Conflict(format!(
            "run `{id}` has already ended ({})",
            view.state
        )));
    }
    if state.controller.run(&id).is_none() {
        return Err(ApiError::Conflict(format!(
            "run `{id}` is not run by this controller service"
        )));
    }
    state
        .controller
        .stop_run(&id)
        .await
        .map_err(|e| ApiError::Unavailable(e.to_string()))?;
    Ok((
        StatusCode::ACCEPTED,
        Json(StopAccepted {
            id,
            state: "stopping".into(),
        }),
    ))
}

async fn get_recording(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let view = run_view(&state, &id)?;
    let path = RunDir::new(state.runs_dir()?, &id).recording_path();
    if !view.state.is_final() {
        return Err(ApiError::Conflict(format!(
            "run `{id}` is still going: its recording is complete when it ends"
        )));
    }
    let file = tokio::fs::File::open(&path)
        .await
        .map_err(|_| ApiError::NotFound(format!("run `{id}` has no recording")))?;
    let len = file.metadata().await.map(|m| m.len()).ok();
    let body = Body::from_stream(tokio_util::io::ReaderStream::new(file));
    let mut response = (
        [
            (
                header::CONTENT_TYPE,
                "application/vnd.rerun.rrd".to_string(),
            ),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.rrd\""),
            ),
        ],
        body,
    )
        .into_response();
    if let Some(len) = len {
        response
            .headers_mut()
            .insert(header::CONTENT_LENGTH, len.into());
    }
    Ok(response)
}

/// Where a scenario comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioSource {
    /// One of this service's presets: its parameters are in `preset`.
    Preset,
    /// A model only plant services advertise: as advertised in `model`.
    Plant,
}

/// One scenario a run or a sweep can name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ScenarioEntry {
    pub name: String,
    pub description: String,
    pub source: ScenarioSource,
    /// The alive plant services that advertise a model of this name.
    pub plants: Vec<String>,
    /// The preset's parameters, for a preset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<crate::scenario::Scenario>,
    /// The model as the first of `plants` advertises it, for a model that
    /// is not a preset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<crate::bus::messages::ModelInfo>,
}

/// The answer to `GET /scenarios`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ScenarioList {
    /// The presets, then every other model an alive plant advertises, by name.
    pub scenarios: Vec<ScenarioEntry>,
    /// Why the plants' models could not be read (the bus is down), if so:
    /// the presets are listed all the same.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plants_error: Option<String>,
}

pub(crate) async fn list_scenarios(State(state): State<AppState>) -> Json<ScenarioList> {
    let mut scenarios: Vec<ScenarioEntry> = crate::scenario::all_scenarios()
        .into_iter()
        .map(|sc| ScenarioEntry {
            name: sc.name.clone(),
            description: sc.description.clone(),
            source: ScenarioSource::Preset,
            plants: Vec::new(),
            preset: Some(sc),
            model: None,
        })
        .collect();
    let plants = state.controller.plants().await;
    let plants_error = plants.as_ref().err().map(|e| e.to_string());
    for plant in plants.unwrap_or_default() {
        for model in plant.models {
            match scenarios.iter_mut().find(|s| s.name == model.name) {
                Some(entry) => {
                    if !entry.plants.contains(&plant.id) {
                        entry.plants.push(plant.id.clone());
                    }
                }
                None => scenarios.push(ScenarioEntry {
                    name: model.name.clone(),
                    description: model.description.clone(),
                    source: ScenarioSource::Plant,
                    plants: vec![plant.id.clone()],
                    preset: None,
                    model: Some(model),
                }),
            }
        }
    }
    Json(ScenarioList {
        scenarios,
        plants_error,
    })
}

async fn openapi_json(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(openapi::document_with(state.tokens.is_some()))
}

/// The answer to `GET /plants`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlantList {
    /// Every alive plant service: its models and how loaded it is.
    pub plants: Vec<crate::bus::controller::PlantInfo>,
}

async fn list_plants(State(state): State<AppState>) -> Result<Json<PlantList>, ApiError> {
    let plants = state
        .controller
        .plants()
        .await
        .map_err(|e| ApiError::Unavailable(e.to_string()))?;
    Ok(Json(PlantList { plants }))
}

/// The answer to `GET /controllers`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerList {
    /// The kinds this service's own laws are, which `controller.kind` may name.
    pub built_in: Vec<crate::control::ControllerKind>,
    /// Every controller service on the bus that serves kinds of its own,
    /// with them: a run that names one goes to the first (by id) that serves it.
    pub served: Vec<crate::bus::messages::KindsReply>,
}

async fn list_controllers(State(state): State<AppState>) -> Result<Json<ControllerList>, ApiError> {
    let served = state
        .controller
        .served_kinds()
        .await
        .map_err(|e| ApiError::Unavailable(e.to_string()))?;
    Ok(Json(ControllerList {
        built_in: crate::control::ControllerKind::ALL.to_vec(),
        served,
    }))
}

async fn healthz(State(state): State<AppState>) -> (StatusCode, Json<Health>) {
    let plants = state.controller.alive_plants().await;
    let bus_connected = plants.is_ok();
    let alive_plants = plants.unwrap_or_default();
    let ok = bus_connected && !alive_plants.is_empty();
    let health = Health {
        status: if ok { "ok" } else { "degraded" }.into(),
        bus_connected,
        controller: state.controller.id().to_string(),
        alive_plants,
        active_runs: state.live.active(),
    };
    (
        if ok {
            StatusCode::OK
        } else {
            StatusCode::SERVICE_UNAVAILABLE
        },
        Json(health),
    )
}

#[cfg(test)]
mod tests;

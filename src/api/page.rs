//! The web page of the service: `GET /` for people, beside the REST API for
//! scripts. It is rendered on the server from the answers of the REST
//! handlers themselves (`/healthz`, `/plants`, `/runs`, `/sweeps`,
//! `/scenarios`), so it shows nothing a script could not read, and it needs
//! no JavaScript: the forms post to `/ui/…`, which call the same handlers as
//! `POST /runs`, `POST /sweeps` and `POST /runs/{id}/stop` and send the
//! browser back to `/` (or show the API's error, naming the field). The
//! live part (plants, runs, sweeps) is `GET /ui/live`, framed in `/` and
//! reloading itself every two seconds, so that a half-filled form is never
//! reloaded away.

use std::fmt::Write as _;

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Redirect, Response};
use axum::Extension;
use serde_json::{Map, Value};

use super::auth::{self, Access};
use super::{ApiError, ApiJson, ApiPath, ApiQuery, AppState, Paging, RunView};
use crate::control::ControllerKind;
use crate::sweep::{SweepState, SweepView};
use crate::table::{TableRow, PAPER_PAIRS};

/// Runs the live part lists, newest first.
const RUNS_SHOWN: usize = 50;

const STYLE: &str = "
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.4em; margin: 0 0 .2em; } h2 { font-size: 1.1em; margin: 1.2em 0 .4em; }
table { border-collapse: collapse; margin-bottom: .8em; }
th, td { border-bottom: 1px solid #ddd; padding: .25em .6em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
form { display: inline-block; vertical-align: top; } form.inline { display: inline; margin: 0; }
fieldset { display: inline-block; vertical-align: top; border: 1px solid #ccc; margin: 0 1em 1em 0; }
label { display: block; margin: .2em 0; } input[type=number] { width: 6em; }
.error { background: #fde8e8; border: 1px solid #e0a0a0; padding: .5em .8em; margin: .5em 0; }
.note { color: #666; } .state-finished { color: #167a2c; } .state-failed, .state-diverged { color: #b00020; }
iframe { border: 0; width: 100%; height: 70vh; }
";

pub(super) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `s` as one path segment of a URL.
pub(super) fn seg(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

pub(super) fn page(title: &str, body: &str) -> String {
    format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>{}</title><style>{STYLE}</style></head><body>{body}</body></html>\n",
        esc(title)
    )
}

fn num(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "—".into()
    }
}

/// `GET /`: the forms, and the live part framed below them; the sign-in
/// form alone to a browser without a token, when the API takes tokens.
pub async fn index(
    State(state): State<AppState>,
    access: Option<Extension<Access>>,
) -> Html<String> {
    match access.map(|Extension(a)| a) {
        Some(Access::Anonymous) => Html(sign_in_page(None)),
        _ => Html(index_page(&state, None).await),
    }
}

/// The page of a browser that has not signed in: the form and nothing of the service.
fn sign_in_page(error: Option<&str>) -> String {
    let mut body = String::from("<h1>aic-cosim</h1>");
    if let Some(e) = error {
        let _ = write!(body, "<div class=\"error\" role=\"alert\">{}</div>", esc(e));
    }
    body += "<form id=\"sign-in\" method=\"post\" action=\"/ui/signin\"><fieldset>\
             <legend>Sign in</legend><p class=\"note\">This service takes a token of its \
             <code>--tokens</code> file: <code>read</code> to watch, <code>operate</code> \
             also to start and stop runs and sweeps.</p>\
             <label>token <input type=\"password\" name=\"token\" autocomplete=\"current-password\" required></label>\
             <button type=\"submit\">Sign in</button></fieldset></form>";
    page("aic-cosim: sign in", &body)
}

/// `POST /ui/signin`: a valid token becomes the `HttpOnly; SameSite=Strict`
/// cookie the API reads, and the browser goes to the page; another is the
/// form again under 401.
pub async fn sign_in(State(state): State<AppState>, headers: HeaderMap, body: Bytes) -> Response {
    if let Err(e) = same_site(&headers) {
        return (e.status(), Html(sign_in_page(Some(&e.to_string())))).into_response();
    }
    let token = form_urlencoded::parse(&body)
        .find(|(k, _)| k == "token")
        .map(|(_, v)| v.into_owned())
        .unwrap_or_default();
    let Some(tokens) = &state.tokens else {
        return Redirect::to("/").into_response();
    };
    if tokens.role_of(token.trim()).is_none() {
        return (
            StatusCode::UNAUTHORIZED,
            Html(sign_in_page(Some("That is not a token of this service."))),
        )
            .into_response();
    }
    let cookie = format!(
        "{}={}; Path=/; HttpOnly; SameSite=Strict",
        auth::COOKIE,
        token.trim()
    );
    let mut response = Redirect::to("/").into_response();
    if let Ok(value) = HeaderValue::from_str(&cookie) {
        response.headers_mut().insert(header::SET_COOKIE, value);
    }
    response
}

/// `POST /ui/signout`: the cookie is cleared.
pub async fn sign_out(headers: HeaderMap) -> Response {
    if let Err(e) = same_site(&headers) {
        return e.into_response();
    }
    let mut response = Redirect::to("/").into_response();
    let cleared = format!(
        "{}=; Path=/; HttpOnly; SameSite=Strict; Max-Age=0",
        auth::COOKIE
    );
    if let Ok(value) = HeaderValue::from_str(&cleared) {
        response.headers_mut().insert(header::SET_COOKIE, value);
    }
    response
}

async fn index_page(state: &AppState, error: Option<&ApiError>) -> String {
    let mut body = String::new();
    let prefix = state.controller.keys().prefix().to_string();
    let _ = write!(
        body,
        "<h1>aic-cosim</h1><p class=\"note\">controller service <code>{}</code> on key \
         prefix <code>{}</code> · <a href=\"/openapi.json\">REST API</a> (what this page shows){}</p>",
        esc(state.controller.id()),
        esc(&prefix),
        if state.tokens.is_some() {
            " <form class=\"inline\" method=\"post\" action=\"/ui/signout\"><button type=\"submit\">sign out</button></form>"
        } else {
            ""
        }
    );
    if let Some(e) = error {
        let _ = write!(
            body,
            "<div class=\"error\" role=\"alert\"><b>{}</b>: {}</div>",
            e.status(),
            esc(&e.to_string())
        );
    }
    body += &forms(state).await;
    body += "<iframe id=\"live\" name=\"live\" src=\"/ui/live\" title=\"plants, runs and sweeps\"></iframe>";
    page("aic-cosim", &body)
}

/// The scenarios a run can name: the presets, then the plants' own models
/// (`GET /scenarios`).
async fn scenario_names(state: &AppState) -> Vec<String> {
    super::list_scenarios(State(state.clone()))
        .await
        .0
        .scenarios
        .into_iter()
        .map(|s| s.name)
        .collect()
}

async fn forms(state: &AppState) -> String {
    let names = scenario_names(state).await;
    let options: String = names
        .iter()
        .map(|n| format!("<option value=\"{0}\">{0}</option>", esc(n)))
        .collect();
    let checkboxes: String = names
        .iter()
        .map(|n| {
            let checked = if n == "simo" || n == "mimo" { " checked" } else { "" };
            format!(
                "<label><input type=\"checkbox\" name=\"scenarios\" value=\"{0}\"{checked}> {0}</label>",
                esc(n)
            )
        })
        .collect();
    let pairs: String = PAPER_PAIRS
        .iter()
        .map(|(s, c)| {
            format!(
                "<label><input type=\"checkbox\" name=\"pairs\" value=\"{s},{c}\" checked> ({s}, {c})</label>"
            )
        })
        .collect();
    format!(
        "<form id=\"start-run\" method=\"post\" action=\"/ui/runs\"><fieldset><legend>Start a run</legend>\
         <label>scenario <select name=\"scenario\">{options}</select></label>\
         <label>γ̄<sub>s</sub> <input type=\"number\" name=\"gamma_s\" value=\"0.8\" min=\"0\" max=\"1\" step=\"0.01\" required></label>\
         <label>γ̄<sub>c</sub> <input type=\"number\" name=\"gamma_c\" value=\"0.7\" min=\"0\" max=\"1\" step=\"0.01\" required></label>\
         <label>seed <input type=\"number\" name=\"seed\" value=\"0\" min=\"0\" step=\"1\" required></label>\
         <label>mode <select name=\"mode\"><option>lockstep</option><option>realtime</option></select></label>\
         <label>duration (s, empty: the scenario's) <input type=\"number\" name=\"duration\" min=\"0\" step=\"any\"></label>\
         <button type=\"submit\">Start run</button></fieldset></form>\
         <form id=\"start-sweep\" method=\"post\" action=\"/ui/sweeps\"><fieldset><legend>Start a sweep</legend>\
         <div style=\"display:flex;gap:2em\"><div>scenarios{checkboxes}</div><div>(γ̄<sub>s</sub>, γ̄<sub>c</sub>){pairs}</div></div>\
         <label>seeds per pair <input type=\"number\" name=\"reps\" value=\"5\" min=\"1\" step=\"1\" required></label>\
         <label>first seed <input type=\"number\" name=\"first_seed\" value=\"0\" min=\"0\" step=\"1\" required></label>\
         <label>runs at once <input type=\"number\" name=\"max_concurrent\" value=\"4\" min=\"1\" max=\"{}\" step=\"1\" required></label>\
         <label>duration (s, empty: the scenario's) <input type=\"number\" name=\"duration\" min=\"0\" step=\"any\"></label>\
         <label>controllers (comma list of {}; empty: aic) <input type=\"text\" name=\"controllers\" placeholder=\"aic, pid, lqr_kf\"></label>\
         <button type=\"submit\">Start sweep</button></fieldset></form>",
        crate::sweep::MAX_CONCURRENT,
        ControllerKind::ALL.map(ControllerKind::name).join(", ")
    )
}

/// `GET /ui/live`: plants, runs and sweeps, reloading itself.
pub async fn live(State(state): State<AppState>) -> Html<String> {
    let mut body =
        String::from("<meta http-equiv=\"refresh\" content=\"2\"><base target=\"_top\">");
    body += &plants_section(&state).await;
    body += &runs_section(&state).await;
    body += &sweeps_section(&state).await;
    Html(page("aic-cosim: live", &body))
}

async fn plants_section(state: &AppState) -> String {
    let mut s = String::from("<h2>Plant services</h2>");
    let plants = match super::list_plants(State(state.clone())).await {
        Ok(list) => list.0.plants,
        Err(e) => {
            let _ = write!(
                s,
                "<p class=\"error\">the bus does not answer: {}</p>",
                esc(&e.to_string())
            );
            return s;
        }
    };
    if plants.is_empty() {
        let prefix = state.controller.keys().prefix();
        let _ = write!(
            s,
            "<p id=\"no-plant\" class=\"error\">No plant service is alive on prefix <code>{0}</code>: \
             runs cannot start until one is (e.g. <code>aic plant --prefix {0}</code>).</p>",
            esc(prefix)
        );
        return s;
    }
    s += "<table id=\"plants\"><tr><th>plant</th><th>models</th><th>active runs</th><th>capacity</th></tr>";
    for p in &plants {
        let models: Vec<String> = p.models.iter().map(|m| esc(&m.name)).collect();
        let (active, capacity) = match &p.load {
            Some(l) => (
                l.active_runs.to_string(),
                l.capacity.map_or("no limit".into(), |c| c.to_string()),
            ),
            None => ("?".into(), "?".into()),
        };
        let error = p.error.as_ref().map_or(String::new(), |e| {
            format!(" <span class=\"error\">{}</span>", esc(e))
        });
        let _ = write!(
            s,
            "<tr><td>{}</td><td>{}{error}</td><td class=\"num\">{active}</td><td class=\"num\">{capacity}</td></tr>",
            esc(&p.id),
            models.join(", ")
        );
    }
    s + "</table>"
}

/// A synchronous machine's run in its own terms: frequency error over the
/// run and its last quarter, RoCoF, time in band, angle error, synchronism.
fn vsm_cell(v: &crate::metrics::VsmCase) -> String {
    format!(
        "|Δf| max {} · last ¼ {} Hz · RoCoF {} Hz/s · in band {} % · |δ−δ<sub>d</sub>| last ¼ {} rad · {}",
        num(v.max_dev_hz, 3),
        num(v.final_dev_hz, 4),
        num(v.rocof_max_hz_s, 2),
        num(100.0 * v.in_band_share, 1),
        num(v.angle_err_final_rad, 3),
        if v.lost_sync {
            "<span class=\"error\">lost synchronism</span>"
        } else {
            "in sync"
        }
    )
}

fn run_row(r: &RunView) -> String {
    let spec = r.spec.as_ref();
    let pair = spec.map_or("—".into(), |s| format!("({}, {})", s.gamma_s, s.gamma_c));
    let seed = spec.map_or("—".into(), |s| s.seed.to_string());
    let state = r.state.name();
    let progress = if r.state.is_final() {
        format!("{} steps", r.steps)
    } else {
        format!(
            "<progress value=\"{}\" max=\"{}\"></progress> {} / {}",
            r.steps, r.total_steps, r.steps, r.total_steps
        )
    };
    let metrics = r
        .outcome
        .as_ref()
        .and_then(|o| o.metrics)
        .map_or("—".into(), |m| match &m.vsm {
            Some(v) => vsm_cell(v),
            None => format!(
                "PCTE NRMSE {} · PCC {}",
                num(m.tracking.pcte.nrmse, 4),
                num(m.tracking.pcte.pcc, 4)
            ),
        });
    let (id, path) = (esc(&r.id), esc(&seg(&r.id)));
    // The viewer gets a tab of its own: the live part is framed and reloads.
    let mut actions = format!(
        "<a href=\"/runs/{path}/view\" target=\"_blank\">view{}</a> · <a href=\"/runs/{path}\">JSON</a>",
        if r.state.is_final() { "" } else { " live" }
    );
    if r.recording_ready {
        let _ = write!(
            actions,
            " · <a href=\"/runs/{path}/recording\">recording</a>"
        );
    }
    if !r.state.is_final() {
        let _ = write!(
            actions,
            " <form class=\"inline\" method=\"post\" action=\"/ui/runs/{path}/stop\"><button type=\"submit\">stop</button></form>"
        );
    }
    let mut reason = r.reason.as_ref().map_or(String::new(), |why| {
        format!("<br><span class=\"note\">{}</span>", esc(why))
    });
    if r.recording_bad_payloads > 0 {
        let _ = write!(
            reason,
            "<br><span class=\"note\">{} samples the recorder could not use, left out of the recording</span>",
            r.recording_bad_payloads
        );
    }
    format!(
        "<tr data-run=\"{id}\"><td>{id}</td><td>{}</td><td>{pair}</td><td class=\"num\">{seed}</td>\
         <td class=\"state state-{state}\">{state}{reason}</td><td>{progress}</td><td>{metrics}</td><td>{actions}</td></tr>",
        esc(&r.scenario)
    )
}

async fn runs_section(state: &AppState) -> String {
    let mut s = String::from("<h2>Runs</h2>");
    let paging = Paging {
        offset: None,
        limit: Some(RUNS_SHOWN),
    };
    let list = match super::list_runs(State(state.clone()), ApiQuery(paging)).await {
        Ok(list) => list.0,
        Err(e) => return s + &format!("<p class=\"error\">{}</p>", esc(&e.to_string())),
    };
    if list.runs.is_empty() {
        return s + "<p class=\"note\">No run yet.</p>";
    }
    if list.total > list.runs.len() {
        let _ = write!(
            s,
            "<p class=\"note\">the newest {} of {} (all: <a href=\"/runs\">/runs</a>)</p>",
            list.runs.len(),
            list.total
        );
    }
    s += "<table id=\"runs\"><tr><th>run</th><th>scenario</th><th>(γ̄<sub>s</sub>, γ̄<sub>c</sub>)</th>\
          <th>seed</th><th>state</th><th>progress</th><th>metrics</th><th></th></tr>";
    for r in &list.runs {
        s += &run_row(r);
    }
    s + "</table>"
}

/// The rows of one system's table; with `controller`, a column naming each
/// row's controller.
fn table_rows(system: &str, rows: &[TableRow], controller: bool) -> String {
    rows.iter()
        .map(|r| {
            let cell = r
                .network
                .as_ref()
                .map_or(format!("({}, {})", r.gamma_s, r.gamma_c), |n| esc(n));
            let controller = match controller {
                true => format!("<td>{}</td>", r.controller),
                false => String::new(),
            };
            format!(
                "<tr><td>{}</td><td>{cell}</td>{controller}<td class=\"num\">{}</td><td class=\"num\">{}</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
                esc(system),
                num(r.ote.nrmse.mean, 4),
                num(r.ote.pcc.mean, 4),
                num(r.pcte.nrmse.mean, 4),
                num(r.pcte.pcc.mean, 4),
                num(r.settle_s.mean, 3),
                r.diverged
            )
        })
        .collect()
}

fn sweep_block(v: &SweepView) -> String {
    let (id, path) = (esc(&v.id), esc(&seg(&v.id)));
    let state = match v.state {
        SweepState::Running => "running",
        SweepState::Finished => "finished",
        SweepState::Failed => "failed",
    };
    let reason = v.reason.as_ref().map_or(String::new(), |r| {
        format!(" <span class=\"note\">{}</span>", esc(r))
    });
    let mut s = format!(
        "<div data-sweep=\"{id}\"><p><a href=\"/sweeps/{path}\">{id}</a>: <span class=\"state state-{state}\">{state}</span>{reason} \
         <progress value=\"{}\" max=\"{}\"></progress> {} / {} runs, {} not finished \
         · <a href=\"/sweeps/{path}/view\" target=\"_blank\">view</a></p>",
        v.done, v.total, v.done, v.total, v.failed
    );
    if !v.table.values().all(Vec::is_empty) {
        // A sweep of AIC alone keeps the table it always had.
        let controller = v.spec.compares_controllers();
        s += "<table><tr><th>system</th><th>cell</th>";
        if controller {
            s += "<th>controller</th>";
        }
        s += "<th>OTE NRMSE</th><th>OTE PCC</th>\
              <th>PCTE NRMSE</th><th>PCTE PCC</th><th>settle s</th><th>diverged</th></tr>";
        for (system, rows) in &v.table {
            s += &table_rows(system, rows, controller);
        }
        s += "</table>";
    }
    s + "</div>"
}

async fn sweeps_section(state: &AppState) -> String {
    let sweeps = super::sweeps::list_sweeps(State(state.clone()))
        .await
        .0
        .sweeps;
    let mut s = String::from("<h2>Sweeps</h2>");
    if sweeps.is_empty() {
        return s + "<p class=\"note\">No sweep yet.</p>";
    }
    for v in &sweeps {
        s += &sweep_block(v);
    }
    s
}

/// A form's number: an integer as such (seeds up to `u64::MAX`), else a
/// finite float.
fn form_number(key: &str, value: &str) -> Result<Value, ApiError> {
    if let Ok(n) = value.parse::<i64>() {
        return Ok(Value::from(n));
    }
    if let Ok(n) = value.parse::<u64>() {
        return Ok(Value::from(n));
    }
    match value.parse::<f64>() {
        Ok(n) if n.is_finite() => Ok(Value::from(n)),
        _ => Err(ApiError::invalid(
            key,
            format!("`{value}` is not a finite number"),
        )),
    }
}

/// The form's fields as a JSON object: numbers where `numeric` says, lists
/// where `lists` says (a list with nothing ticked is an empty list, which
/// the API refuses, rather than its default); empty fields left out (the
/// defaults apply); any other field given twice is refused.
fn form_object(body: &Bytes, numeric: &[&str], lists: &[&str]) -> Result<Value, ApiError> {
    let mut object = Map::new();
    for list in lists {
        object.insert(list.to_string(), Value::Array(Vec::new()));
    }
    for (key, value) in form_urlencoded::parse(body) {
        let value = value.trim();
        if value.is_empty() {
            continue;
        }
        let parsed = if numeric.contains(&key.as_ref()) {
            form_number(&key, value)?
        } else {
            Value::from(value)
        };
        match object.get_mut(key.as_ref()) {
            Some(Value::Array(list)) if lists.contains(&key.as_ref()) => list.push(parsed),
            Some(_) => return Err(ApiError::invalid(key.as_ref(), "given twice")),
            None => {
                object.insert(key.to_string(), parsed);
            }
        }
    }
    Ok(Value::Object(object))
}

/// The forms act on the service: a post from another site's page (which a
/// browser sends without asking, unlike the API's JSON) is refused. A
/// browser says where a request comes from in `Sec-Fetch-Site`, or else in
/// `Origin`; a client that sends neither (curl, a script) is not a browser
/// on another site.
fn same_site(headers: &HeaderMap) -> Result<(), ApiError> {
    let text = |name: &str| headers.get(name).and_then(|v| v.to_str().ok());
    let refused = || {
        ApiError::Forbidden(
            "the page's forms take posts from the page itself only; scripts use the JSON API"
                .into(),
        )
    };
    if let Some(site) = text("sec-fetch-site") {
        return match site {
            "same-origin" | "none" => Ok(()),
            _ => Err(refused()),
        };
    }
    match (text("origin"), text("host")) {
        (Some(origin), Some(host)) if origin.split("://").nth(1) != Some(host) => Err(refused()),
        (Some(_), None) => Err(refused()),
        _ => Ok(()),
    }
}

/// Where a form sends the browser: back to the page when the API took it,
/// else the page again with the API's error on top, under its status.
async fn back_to_page<T>(state: &AppState, done: Result<T, ApiError>) -> Response {
    let Err(e) = done else {
        return Redirect::to("/").into_response();
    };
    (
        e.status(),
        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
        index_page(state, Some(&e)).await,
    )
        .into_response()
}

/// `POST /ui/runs`: the run form, through `POST /runs`'s handler.
pub async fn start_run(State(state): State<AppState>, headers: HeaderMap, body: Bytes) -> Response {
    let started = async {
        same_site(&headers)?;
        let object = form_object(&body, &["gamma_s", "gamma_c", "seed", "duration"], &[])?;
        super::create_run(State(state.clone()), ApiJson(super::parse_value(object)?)).await
    };
    back_to_page(&state, started.await).await
}

/// `POST /ui/sweeps`: the sweep form, through `POST /sweeps`'s handler.
/// Each `pairs` value is `γ̄_s,γ̄_c`; `controllers` is one comma list
/// (left out when empty: AIC alone).
pub async fn start_sweep(
    State(state): State<AppState>,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    let started = async {
        same_site(&headers)?;
        let numeric = ["reps", "first_seed", "max_concurrent", "duration"];
        let mut object = form_object(&body, &numeric, &["scenarios", "pairs"])?;
        if let Some(pairs) = object.get_mut("pairs").and_then(Value::as_array_mut) {
            for (i, pair) in pairs.iter_mut().enumerate() {
                let text = pair.as_str().unwrap_or_default().to_string();
                let parsed: Option<Vec<f64>> =
                    text.split(',').map(|p| p.trim().parse().ok()).collect();
                match parsed {
                    Some(p) if p.len() == 2 => *pair = Value::from(p),
                    _ => {
                        return Err(ApiError::invalid(
                            format!("pairs[{i}]"),
                            format!("`{text}` is not `γ̄_s,γ̄_c`"),
                        ))
                    }
                }
            }
        }
        // One text field, so that a name the API does not know is named
        // by its place in the list, as in the JSON.
        if let Some(list) = object.get_mut("controllers") {
            let text = list.as_str().unwrap_or_default().to_string();
            *list = text
                .split(',')
                .map(str::trim)
                .filter(|k| !k.is_empty())
                .map(Value::from)
                .collect();
        }
        super::sweeps::create_sweep(State(state.clone()), ApiJson(super::parse_value(object)?))
            .await
    };
    back_to_page(&state, started.await).await
}

/// `POST /ui/runs/{id}/stop`: the stop button, through `POST /runs/{id}/stop`'s handler.
pub async fn stop_run(
    State(state): State<AppState>,
    headers: HeaderMap,
    ApiPath(id): ApiPath<String>,
) -> Response {
    let stopped = async {
        same_site(&headers)?;
        super::stop_run(State(state.clone()), ApiPath(id)).await
    };
    back_to_page(&state, stopped.await).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_row_says_what_the_recorder_left_out() {
        let mut view: RunView = serde_json::from_value(serde_json::json!({
            "id": "c-1", "scenario": "simo", "state": "finished", "reason": null,
            "plant": "p", "steps": 10, "total_steps": 10, "progress": 1.0,
            "created_unix_ms": 0, "updated_unix_ms": 0, "outcome": null,
            "recording_ready": true, "recording_bad_payloads": 0, "spec": null,
            "links": {"self": "/runs/c-1", "stop": "/runs/c-1/stop",
                      "recording": "/runs/c-1/recording",
                      "live_recording": "/runs/c-1/recording.rrd", "view": "/runs/c-1/view"}
        }))
        .unwrap();
        assert!(!run_row(&view).contains("could not use"));
        view.recording_bad_payloads = 3;
        let row = run_row(&view);
        assert!(
            row.contains("3 samples the recorder could not use"),
            "{row}"
        );
        assert!(row.contains("href=\"/runs/c-1/view\""), "{row}");
    }
}

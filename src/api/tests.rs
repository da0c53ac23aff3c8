//! The API through the router, no socket: every endpoint and every error.
//! A real zenoh session (in process, no network) carries the controller and,
//! where a test needs one, a plant service.

use std::time::Duration;

use axum::body::Body;
use axum::http::{header, HeaderMap, Method, Request, StatusCode};
use serde_json::{json, Value};
use tower::ServiceExt;

use super::*;
use crate::bus::{BusConfig, KeySpace};
use crate::wiring::{start_controller, start_embedded, Embedded};

struct Harness {
    router: Router,
    state: AppState,
    dir: std::path::PathBuf,
    /// Kept for its services' lifetime.
    _embedded: Option<Embedded>,
}

impl Drop for Harness {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

async fn harness(name: &str, with_plant: bool) -> Harness {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    let keys = KeySpace::new(&format!("api{}-{name}-{nanos}", std::process::id())).unwrap();
    let dir = std::env::temp_dir().join(format!("aic-api-{}-{name}-{nanos}", std::process::id()));
    if with_plant {
        let embedded = start_embedded(&BusConfig::default(), keys, "p1", "c1", Some(dir.clone()))
            .await
            .unwrap();
        let state = AppState::new(&embedded.controller);
        return Harness {
            router: app(state.clone()),
            state,
            dir,
            _embedded: Some(embedded),
        };
    }
    let session = BusConfig::default().open().await.unwrap();
    let controller = start_controller(session, keys, "c1", Some(dir.clone()))
        .await
        .unwrap();
    let state = AppState::new(&controller);
    Harness {
        router: app(state.clone()),
        state,
        dir,
        _embedded: None,
    }
}

async fn call(
    router: &Router,
    method: Method,
    uri: &str,
    body: Option<&str>,
) -> (StatusCode, Vec<u8>) {
    let request = Request::builder()
        .method(method)
        .uri(uri)
        .header("content-type", "application/json")
        .body(body.map_or_else(Body::empty, |b| Body::from(b.to_string())))
        .unwrap();
    let (status, _, bytes) = send(router, request).await;
    (status, bytes)
}

async fn send(router: &Router, request: Request<Body>) -> (StatusCode, HeaderMap, Vec<u8>) {
    let response = tokio::time::timeout(Duration::from_secs(60), router.clone().oneshot(request))
        .await
        .expect("the handler answers in time")
        .unwrap();
    let status = response.status();
    let headers = response.headers().clone();
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    (status, headers, bytes.to_vec())
}

/// Sends `request` and checks that the answer has `status` and is the JSON
/// error shape with code `error`; the body.
async fn rejected(
    router: &Router,
    request: Request<Body>,
    status: StatusCode,
    error: &str,
) -> (HeaderMap, Value) {
    let what = format!("{} {}", request.method(), request.uri());
    let (got, headers, bytes) = send(router, request).await;
    let text = String::from_utf8_lossy(&bytes).to_string();
    assert_eq!(got, status, "{what}: {text}");
    assert_eq!(
        headers.get(header::CONTENT_TYPE).unwrap(),
        "application/json",
        "{what}: {text}"
    );
    let body: ErrorBody =
        serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{what}: {e}: {text}"));
    assert_eq!(body.error, error, "{what}: {text}");
    assert!(!body.detail.is_empty(), "{what}");
    (headers, serde_json::from_slice(&bytes).unwrap())
}

fn request(method: Method, uri: &str) -> Request<Body> {
    Request::builder()
        .method(method)
        .uri(uri)
        .body(Body::empty())
        .unwrap()
}

async fn call_json(
    router: &Router,
    method: Method,
    uri: &str,
    body: Option<&str>,
) -> (StatusCode, Value) {
    let (status, bytes) = call(router, method, uri, body).await;
    let value = serde_json::from_slice(&bytes)
        .unwrap_or_else(|e| panic!("{uri}: not JSON ({e}): {}", String::from_utf8_lossy(&bytes)));
    (status, value)
}

/// `POST /runs` with `spec`, which must be accepted: the new run's id and the reply.
async fn create_run(router: &Router, spec: &str) -> (String, Value) {
    let (status, created) = call_json(router, Method::POST, "/runs", Some(spec)).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    (id, created)
}

async fn wait_ended(router: &Router, id: &str) -> Value {
    tokio::time::timeout(Duration::from_secs(120), async {
        loop {
            let (status, run) = call_json(router, Method::GET, &format!("/runs/{id}"), None).await;
            assert_eq!(status, StatusCode::OK);
            if !matches!(run["state"].as_str(), Some("queued" | "running")) {
                return run;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the run ends")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_run_specs_are_refused_with_the_field_named() {
    let h = harness("bad", true).await;
    let (status, body) = call_json(&h.router, Method::POST, "/runs", Some("{not json")).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!(body["error"], "malformed_json");
    let cases = [
        (r#"{"scenario": 5}"#, "scenario"),
        (r#"{"scenario": "simo", "gamma_s": "high"}"#, "gamma_s"),
        (r#"{"gamma_s": 1.0}"#, "scenario"),
        (r#"{"scenario": "nope"}"#, "scenario"),
        (r#"{"scenario": "simo", "gamma_s": 1.5}"#, "gamma_s"),
        (r#"{"scenario": "simo", "gamma_c": -0.2}"#, "gamma_c"),
        (r#"{"scenario": "simo", "dt": 0}"#, "dt"),
        (r#"{"scenario": "simo", "dt": -1}"#, "dt"),
        (r#"{"scenario": "simo", "duration": 1e9}"#, "duration"),
        (r#"{"scenario": "simo", "gama_s": 1}"#, "gama_s"),
        (r#"{"scenario": "simo", "mode": "warp"}"#, "mode"),
        (
            r#"{"scenario": "simo", "controller": {"actor_hidden": 100000}}"#,
            "controller.actor_hidden",
        ),
        (
            r#"{"scenario": "simo", "controller": {"eta_actor_w": "fast"}}"#,
            "controller.eta_actor_w",
        ),
    ];
    for (spec, field) in cases {
        let (status, body) = call_json(&h.router, Method::POST, "/runs", Some(spec)).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{spec}: {body}");
        assert_eq!(body["error"], "invalid_field", "{spec}");
        assert_eq!(body["field"], field, "{spec}: {body}");
        assert!(!body["detail"].as_str().unwrap().is_empty());
    }
    let (status, body) = call_json(
        &h.router,
        Method::POST,
        "/runs",
        Some(r#"{"scenario": "simo", "plant": "no-such-plant"}"#),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["field"], "plant", "{body}");
    // Nothing was started by any of them.
    let (_, list) = call_json(&h.router, Method::GET, "/runs", None).await;
    assert_eq!(list["total"], 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_plant_alive_is_503_and_unknown_things_are_404() {
    let h = harness("noplant", false).await;
    let (status, body) = call_json(
        &h.router,
        Method::POST,
        "/runs",
        Some(r#"{"scenario": "simo"}"#),
    )
    .await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{body}");
    assert_eq!(body["error"], "unavailable");
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("no plant service is alive"),
        "{body}"
    );
    let (status, _) = call_json(&h.router, Method::POST, "/sweeps", Some("{}")).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
    let (status, health) = call_json(&h.router, Method::GET, "/healthz", None).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(health["bus_connected"], true);
    assert_eq!(health["alive_plants"], json!([]));
    for (method, uri) in [
        (Method::GET, "/runs/nope"),
        (Method::POST, "/runs/nope/stop"),
        (Method::GET, "/runs/nope/recording"),
        (Method::GET, "/runs/..%2F..%2Fetc"),
        (Method::GET, "/sweeps/nope"),
        (Method::GET, "/no/such/endpoint"),
    ] {
        let (status, body) = call_json(&h.router, method.clone(), uri, None).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{method} {uri}: {body}");
        assert_eq!(body["error"], "not_found");
    }
    let (status, body) = call_json(&h.router, Method::GET, "/runs?limit=0", None).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["field"], "limit");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_goes_from_post_to_recording() {
    let h = harness("run", true).await;
    let (status, health) = call_json(&h.router, Method::GET, "/healthz", None).await;
    assert_eq!(status, StatusCode::OK, "{health}");
    assert_eq!(health["alive_plants"], json!(["p1"]));
    let spec =
        r#"{"scenario": "simo", "gamma_s": 0.8, "gamma_c": 0.7, "seed": 4, "duration": 2.0}"#;
    let (id, created) = create_run(&h.router, spec).await;
    assert_eq!(
        created["links"]["recording"],
        format!("/runs/{id}/recording")
    );
    let run = wait_ended(&h.router, &id).await;
    assert_eq!(run["state"], "finished", "{run}");
    assert_eq!(run["steps"], run["total_steps"]);
    assert_eq!(run["progress"], 1.0);
    assert_eq!(run["recording_ready"], true);
    // The metrics are the in-process run's.
    let reference = crate::sim::simulate(
        &serde_json::from_str::<RunSpec>(spec)
            .unwrap()
            .resolve()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(run["outcome"]["digest"], reference.trajectory.digest());
    assert_eq!(
        run["outcome"]["metrics"],
        serde_json::to_value(reference.metrics).unwrap()
    );
    let (status, rrd) = call(
        &h.router,
        Method::GET,
        &format!("/runs/{id}/recording"),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let on_disk = std::fs::read(h.dir.join(&id).join("recording.rrd")).unwrap();
    assert_eq!(rrd, on_disk);
    assert!(rrd.starts_with(b"RRF"), "an .rrd starts with its magic");
    // A finished run cannot be stopped.
    let (status, body) =
        call_json(&h.router, Method::POST, &format!("/runs/{id}/stop"), None).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert_eq!(body["error"], "conflict");
    // Listing and paging, newest first.
    let (id2, _) = create_run(&h.router, r#"{"scenario": "vsm", "duration": 0.5}"#).await;
    let vsm = wait_ended(&h.router, &id2).await;
    // The VSM in its own terms, over REST and on the page: no NRMSE or PCC.
    let metrics = &vsm["outcome"]["metrics"];
    for key in [
        "max_dev_hz",
        "final_dev_hz",
        "rocof_max_hz_s",
        "in_band_share",
    ] {
        assert!(metrics["vsm"][key].is_number(), "{key}: {metrics}");
    }
    assert!(metrics["vsm"]["lost_sync"].is_boolean(), "{metrics}");
    assert!(
        metrics.get("pcte").is_none() && metrics.get("ote").is_none(),
        "{metrics}"
    );
    let live = get_html(&h.router, "/ui/live").await;
    let row = live
        .split("<tr data-run=")
        .find(|r| r.starts_with(&format!("\"{id2}\"")))
        .unwrap_or_else(|| panic!("{id2} not on the page: {live}"));
    let rocof = metrics["vsm"]["rocof_max_hz_s"].as_f64().unwrap();
    assert!(row.contains(&format!("RoCoF {rocof:.2} Hz/s")), "{row}");
    assert!(!row.contains("NRMSE") && !row.contains("PCC"), "{row}");
    let (_, page) = call_json(&h.router, Method::GET, "/runs?limit=1", None).await;
    assert_eq!(page["total"], 2);
    assert_eq!(page["runs"][0]["id"], id2.as_str());
    assert_eq!(page["next_offset"], 1);
    let (_, page2) = call_json(&h.router, Method::GET, "/runs?offset=1&limit=1", None).await;
    assert_eq!(page2["runs"][0]["id"], id.as_str());
    assert_eq!(page2["next_offset"], Value::Null);
    let (status, scenarios) = call_json(&h.router, Method::GET, "/scenarios", None).await;
    assert_eq!(status, StatusCode::OK);
    let scenarios = scenarios["scenarios"].as_array().unwrap();
    assert_eq!(scenarios.len(), 3);
    for (entry, name) in scenarios.iter().zip(crate::scenario::SCENARIO_NAMES) {
        assert_eq!(entry["name"], name);
        assert_eq!(entry["source"], "preset");
        assert_eq!(entry["plants"], json!(["p1"]), "{entry}");
        assert_eq!(
            entry["preset"],
            serde_json::to_value(crate::scenario::scenario(name).unwrap()).unwrap()
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_run_stops_and_keeps_a_recording() {
    let h = harness("stop", true).await;
    let (id, _) = create_run(&h.router, r#"{"scenario": "mimo", "duration": 600}"#).await;
    tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            let (_, run) = call_json(&h.router, Method::GET, &format!("/runs/{id}"), None).await;
            if run["steps"].as_u64().unwrap() > 500 {
                assert_eq!(run["state"], "running");
                assert_eq!(run["recording_ready"], false);
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .unwrap();
    let (status, _) = call_json(
        &h.router,
        Method::GET,
        &format!("/runs/{id}/recording"),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT, "no recording while it runs");
    let (status, body) =
        call_json(&h.router, Method::POST, &format!("/runs/{id}/stop"), None).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{body}");
    let run = wait_ended(&h.router, &id).await;
    assert_eq!(run["state"], "stopped", "{run}");
    assert!(run["steps"].as_u64().unwrap() < run["total_steps"].as_u64().unwrap());
    assert!(run["outcome"]["metrics"].is_object(), "{run}");
    let (status, rrd) = call(
        &h.router,
        Method::GET,
        &format!("/runs/{id}/recording"),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert!(rrd.len() > 1000);
}

/// `GET /sweeps/{id}` once the sweep has finished (at most two minutes).
async fn finished_sweep(router: &Router, id: &str) -> Value {
    tokio::time::timeout(Duration::from_secs(120), async {
        loop {
            let (_, s) = call_json(router, Method::GET, &format!("/sweeps/{id}"), None).await;
            if s["state"] == "finished" {
                return s;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
    .expect("the sweep finished within two minutes")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_aggregates_like_the_table() {
    let h = harness("sweep", true).await;
    let (status, body) = call_json(
        &h.router,
        Method::POST,
        "/sweeps",
        Some(r#"{"pairs": [[1, 1], [1.2, 1]]}"#),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["field"], "pairs[1][0]", "{body}");
    let (status, body) = call_json(
        &h.router,
        Method::POST,
        "/sweeps",
        Some(r#"{"scenarios": ["simo", "x"]}"#),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["field"], "scenarios[1]", "{body}");
    let (status, body) = call_json(
        &h.router,
        Method::POST,
        "/sweeps",
        Some(r#"{"max_concurrent": 0}"#),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["field"], "max_concurrent");
    let (status, body) = call_json(
        &h.router,
        Method::POST,
        "/sweeps",
        Some(r#"{"reps": 2, "colour": 1}"#),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["field"], "colour");
    // Seeds past u64::MAX are refused, not overflowed.
    let (status, body) = call_json(
        &h.router,
        Method::POST,
        "/sweeps",
        Some(r#"{"reps": 5, "first_seed": 18446744073709551614}"#),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["field"], "first_seed");

    let grid = r#"{"scenarios": ["simo", "mimo"], "pairs": [[1, 0.8], [0.8, 0.7]], "reps": 2, "first_seed": 3, "duration": 2.0, "max_concurrent": 4}"#;
    let (status, created) = call_json(&h.router, Method::POST, "/sweeps", Some(grid)).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    assert_eq!(created["total"], 8);
    let id = created["id"].as_str().unwrap();
    let sweep = finished_sweep(&h.router, id).await;
    assert_eq!(sweep["done"], 8);
    assert_eq!(sweep["failed"], 0);
    // The same grid in process, aggregated by the table's code.
    for scenario in ["simo", "mimo"] {
        let mut expected = Vec::new();
        for (gs, gc) in [(1.0, 0.8), (0.8, 0.7)] {
            let results: Vec<_> = (3..5)
                .map(|seed| {
                    let mut spec = RunSpec::new(scenario, gs, gc, seed);
                    spec.duration = Some(2.0);
                    crate::sim::simulate(&spec.resolve().unwrap()).unwrap()
                })
                .collect();
            let runs: Vec<_> = results
                .iter()
                .map(|r| (r.metrics, r.ending.outcome == crate::run::Outcome::Finished))
                .collect();
            expected.push(crate::table::aggregate_metrics(gs, gc, &runs, 2.0));
        }
        assert_eq!(
            sweep["table"][scenario],
            serde_json::to_value(&expected).unwrap(),
            "{scenario}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_is_served_checked_in_and_covers_every_route() {
    let h = harness("openapi", false).await;
    let (status, doc) = call_json(&h.router, Method::GET, "/openapi.json", None).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(doc["openapi"], "3.1.0");
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/openapi.json");
    let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
    assert_eq!(
        on_disk,
        openapi::document_text(),
        "schemas/openapi.json drifted from the code; run `aic schemas`"
    );
    for route in openapi::ROUTES {
        let uri = route.path.replace("{id}", "nope");
        let method = Method::from_bytes(route.method.to_uppercase().as_bytes()).unwrap();
        let body = route.body.map(|_| "{}");
        let (status, bytes) = call(&h.router, method, &uri, body).await;
        let body: Value = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
        // The fallback's 404 says "no such endpoint"; a routed 404 names the thing.
        assert!(
            !(status == StatusCode::NOT_FOUND
                && body["detail"]
                    .as_str()
                    .is_some_and(|d| d.starts_with("no such endpoint"))),
            "{} {} is documented but not routed",
            route.method,
            route.path
        );
        let documented: Vec<u16> = std::iter::once(route.ok.0)
            .chain(route.errors.iter().copied())
            .collect();
        assert!(
            documented.contains(&status.as_u16()),
            "{} {} answered {status}, documented {documented:?}",
            route.method,
            route.path
        );
        for schema in route.body.iter().chain(route.ok.1.iter()) {
            assert!(
                doc["components"]["schemas"][schema].is_object(),
                "{schema} is in the document"
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_query_and_path_parameters_are_named() {
    let h = harness("params", false).await;
    let cases = [
        ("/runs?offset=null", "offset"),
        ("/runs?offset=-1", "offset"),
        ("/runs?offset=1.5", "offset"),
        ("/runs?offset=", "offset"),
        ("/runs?offset=18446744073709551616", "offset"),
        ("/runs?limit=abc", "limit"),
        ("/runs?limit=0", "limit"),
        ("/runs?limit=501", "limit"),
        ("/runs?limit=1&limit=2", "limit"),
        ("/runs/%FF", "id"),
        ("/runs/%FF/stop", "id"),
        ("/runs/%C3%28/recording", "id"),
    ];
    for (uri, field) in cases {
        let method = if uri.ends_with("/stop") {
            Method::POST
        } else {
            Method::GET
        };
        let (_, body) = rejected(
            &h.router,
            request(method, uri),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_field",
        )
        .await;
        assert_eq!(body["field"], field, "{uri}: {body}");
    }
    // The sweep handler takes axum's own `Path`: its rejection still answers JSON.
    let (status, _, bytes) = send(&h.router, request(Method::GET, "/sweeps/%FF")).await;
    assert!(
        matches!(status.as_u16(), 400 | 422),
        "{status}: {}",
        String::from_utf8_lossy(&bytes)
    );
    let body: ErrorBody = serde_json::from_slice(&bytes).unwrap();
    assert!(!body.detail.is_empty());
    // Parameters the API does not know are ignored, and the largest offset is an empty page.
    let (status, page) = call_json(
        &h.router,
        Method::GET,
        "/runs?colour=red&offset=18446744073709551615",
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{page}");
    assert_eq!(page["next_offset"], Value::Null);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_routes_methods_and_bodies_answer_json() {
    let h = harness("routing", false).await;
    rejected(
        &h.router,
        request(Method::GET, "/no/such/endpoint"),
        StatusCode::NOT_FOUND,
        "not_found",
    )
    .await;
    for (method, uri, allowed) in [
        (Method::DELETE, "/runs", "GET,HEAD,POST"),
        (Method::PUT, "/runs/nope", "GET,HEAD"),
        (Method::GET, "/runs/nope/stop", "POST"),
        (Method::PATCH, "/sweeps", "GET,HEAD,POST"),
        (Method::POST, "/healthz", "GET,HEAD"),
    ] {
        let (headers, _) = rejected(
            &h.router,
            request(method.clone(), uri),
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
        )
        .await;
        let mut got: Vec<&str> = headers
            .get(header::ALLOW)
            .unwrap()
            .to_str()
            .unwrap()
            .split(',')
            .map(str::trim)
            .collect();
        got.sort_unstable();
        assert_eq!(got.join(","), allowed, "{method} {uri}");
    }
    let post = |content_type: Option<&str>, body: Body| {
        let mut builder = Request::builder().method(Method::POST).uri("/runs");
        if let Some(c) = content_type {
            builder = builder.header(header::CONTENT_TYPE, c);
        }
        builder.body(body).unwrap()
    };
    let spec = || Body::from(r#"{"scenario": "simo"}"#);
    for content_type in [None, Some("text/plain"), Some("application/jsonx")] {
        let (_, body) = rejected(
            &h.router,
            post(content_type, spec()),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
        )
        .await;
        assert!(body["field"].is_null(), "{body}");
    }
    // Over axum's 2 MB default body limit.
    let huge = format!(r#"{{"scenario": "{}"}}"#, "x".repeat(3 << 20));
    rejected(
        &h.router,
        post(Some("application/json"), Body::from(huge)),
        StatusCode::PAYLOAD_TOO_LARGE,
        "payload_too_large",
    )
    .await;
    // A JSON media type with parameters or a `+json` suffix is JSON: the
    // spec is read (and refused only for want of a plant).
    for content_type in [
        "application/json; charset=utf-8",
        "application/merge-patch+json",
    ] {
        let (status, _, bytes) = send(&h.router, post(Some(content_type), spec())).await;
        assert_eq!(
            status,
            StatusCode::SERVICE_UNAVAILABLE,
            "{content_type}: {}",
            String::from_utf8_lossy(&bytes)
        );
    }
}

#[tokio::test]
async fn plain_text_errors_are_answered_again_as_json() {
    let router = Router::new()
        .route(
            "/teapot",
            axum::routing::get(|| async {
                (
                    StatusCode::IM_A_TEAPOT,
                    [(header::ALLOW, "GET")],
                    "short and stout",
                )
            }),
        )
        .route(
            "/fine",
            axum::routing::get(|| async { (StatusCode::CREATED, "plain success stays") }),
        )
        .layer(axum::middleware::map_response(error::json_errors));
    let (headers, body) = rejected(
        &router,
        request(Method::GET, "/teapot"),
        StatusCode::IM_A_TEAPOT,
        "bad_request",
    )
    .await;
    assert_eq!(body["detail"], "short and stout");
    assert_eq!(
        headers.get(header::ALLOW).unwrap(),
        "GET",
        "headers are kept"
    );
    let (status, headers, bytes) = send(&router, request(Method::GET, "/fine")).await;
    assert_eq!(status, StatusCode::CREATED);
    assert_eq!(bytes, b"plain success stays");
    assert!(headers
        .get(header::CONTENT_TYPE)
        .is_some_and(|c| c.to_str().unwrap().starts_with("text/plain")));
}

#[test]
fn query_messages_name_their_parameter() {
    for (message, field, detail) in [
        (
            "limit: invalid digit found in string",
            "limit",
            "invalid digit found in string",
        ),
        (
            "duplicate field `offset`",
            "offset",
            "duplicate field `offset`",
        ),
        (
            "invalid type: string \"x\", expected usize",
            "query",
            "invalid type: string \"x\", expected usize",
        ),
    ] {
        assert_eq!(
            split_parameter(message),
            (field.to_string(), detail.to_string()),
            "{message}"
        );
    }
}

#[test]
fn every_documented_error_is_the_error_shape_and_every_parameter_is_bounded() {
    let doc = openapi::document();
    for route in openapi::ROUTES {
        let op = &doc["paths"][route.path][route.method];
        for status in route.errors {
            let schema = &op["responses"][status.to_string()]["content"]["application/json"]
                ["schema"]["$ref"];
            let expected = if route.path == "/healthz" {
                "#/components/schemas/Health"
            } else {
                "#/components/schemas/ErrorBody"
            };
            assert_eq!(schema, expected, "{} {} {status}", route.method, route.path);
        }
        if route.body.is_some() {
            for status in [400, 413, 415, 422] {
                assert!(
                    route.errors.contains(&status),
                    "{} {} reads a body: {status} is documented",
                    route.method,
                    route.path
                );
            }
        }
        for parameter in op["parameters"].as_array().into_iter().flatten() {
            let schema = &parameter["schema"];
            assert!(
                schema["maximum"].is_number() || schema["maxLength"].is_number(),
                "{} {}: {parameter}",
                route.method,
                route.path
            );
        }
    }
    let run_spec = &doc["components"]["schemas"]["RunSpec"]["properties"];
    assert_eq!(run_spec["gamma_s"]["maximum"], 1.0);
    assert_eq!(
        run_spec["scenario"]["enum"],
        json!(crate::scenario::SCENARIO_NAMES)
    );
    let sweep_spec = &doc["components"]["schemas"]["SweepSpec"]["properties"];
    assert_eq!(
        sweep_spec["max_concurrent"]["maximum"],
        sweeps::MAX_CONCURRENT
    );
}

/// A sweep of network conditions (`links`) over the bus aggregates per
/// condition exactly as the same grid in process; bad conditions are named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_of_network_conditions_aggregates_like_in_process() {
    let h = harness("netsweep", true).await;
    for (body, field) in [
        (
            r#"{"links": [{"name": "a", "sensor": {"model": "bernoulli", "gamma": 2}, "actuator": {"model": "delay"}}]}"#,
            "links[0].sensor.gamma",
        ),
        (
            r#"{"links": [{"name": "a", "sensor": {"model": "delay"}, "actuator": {"model": "delay"}}, {"name": "a", "sensor": {"model": "delay"}, "actuator": {"model": "delay"}}]}"#,
            "links[1].name",
        ),
        (
            r#"{"pairs": [[1, 1]], "links": [{"name": "a", "sensor": {"model": "delay"}, "actuator": {"model": "delay"}}]}"#,
            "pairs",
        ),
    ] {
        let (status, err) = call_json(&h.router, Method::POST, "/sweeps", Some(body)).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
        assert_eq!(err["field"], field, "{err}");
    }
    let grid = r#"{"scenarios": ["simo"], "reps": 2, "first_seed": 1, "duration": 1.5, "links": [
        {"name": "burst", "sensor": {"model": "gilbert_elliott", "p_gb": 0.05, "p_bg": 0.2, "loss_good": 0, "loss_bad": 1},
         "actuator": {"model": "bernoulli", "gamma": 0.9, "delay_steps": 4}},
        {"name": "delay off", "sensor": {"model": "delay", "delay_steps": 10, "jitter_steps": 3},
         "actuator": {"model": "delay", "delay_steps": 10}, "delay_compensation": false}]}"#;
    let (status, created) = call_json(&h.router, Method::POST, "/sweeps", Some(grid)).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    assert_eq!(created["total"], 4);
    let id = created["id"].as_str().unwrap();
    let sweep = finished_sweep(&h.router, id).await;
    assert_eq!(sweep["done"], 4, "{sweep}");
    assert_eq!(sweep["runs"][0]["network"], "burst");
    assert_eq!(sweep["table"], in_process_table(&sweep));
    assert_eq!(sweep["table"]["simo"][1]["network"], "delay off");
}

/// The table of a finished sweep's own spec, every run in process and
/// aggregated by the same code.
fn in_process_table(sweep: &Value) -> Value {
    let spec: crate::sweep::SweepSpec = serde_json::from_value(sweep["spec"].clone()).unwrap();
    let specs = spec.run_specs().unwrap();
    let mut runs = spec.queued_runs(&specs);
    for (run, spec) in runs.iter_mut().zip(&specs) {
        run.ended(&crate::sweep::Executor::run(
            &crate::sweep::InProcess,
            spec,
            &|_| {},
        ));
    }
    serde_json::to_value(crate::sweep::aggregate(&spec, &[], &runs)).unwrap()
}

/// A sweep of controllers (`controllers`) over the bus: each cell runs
/// each controller on the same seeds, the table has a row per controller,
/// exactly as the same grid in process, and the page shows the controller
/// column; bad lists are named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_of_controllers_has_a_row_per_controller() {
    let h = harness("ctlsweep", true).await;
    for (body, field) in [
        (
            r#"{"controllers": ["aic", "pid", "aic"]}"#,
            "controllers[2]",
        ),
        (r#"{"controllers": ["pid", "nope"]}"#, "controllers[1]"),
        // The VSM's law on a plant that is not a vsm: the run spec's
        // refusal, named by its place in the sweep.
        (
            r#"{"scenarios": ["vsm", "simo"], "controllers": ["aic", "vsm_droop"]}"#,
            "controllers[1]",
        ),
    ] {
        let (status, err) = call_json(&h.router, Method::POST, "/sweeps", Some(body)).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {err}");
        assert_eq!(err["field"], field, "{body}: {err}");
    }
    let grid = r#"{"scenarios": ["simo"], "pairs": [[0.8, 0.7]], "reps": 2, "first_seed": 1,
        "duration": 1.0, "controllers": ["aic", "pid", "lqr_kf"]}"#;
    let (status, created) = call_json(&h.router, Method::POST, "/sweeps", Some(grid)).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    assert_eq!(created["total"], 6);
    let id = created["id"].as_str().unwrap().to_string();
    let sweep = finished_sweep(&h.router, &id).await;
    assert_eq!(
        (&sweep["done"], &sweep["failed"]),
        (&json!(6), &json!(0)),
        "{sweep}"
    );
    let kinds: Vec<&Value> = sweep["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| &r["controller"])
        .collect();
    let (aic, pid, lqr) = (&Value::Null, &json!("pid"), &json!("lqr_kf"));
    assert_eq!(kinds, [aic, aic, pid, pid, lqr, lqr]);
    let rows = sweep["table"]["simo"].as_array().unwrap();
    let controllers: Vec<&Value> = rows.iter().map(|r| &r["controller"]).collect();
    assert_eq!(controllers, [aic, pid, lqr]);
    for row in rows {
        assert_eq!(
            (row["gamma_s"].as_f64(), row["gamma_c"].as_f64()),
            (Some(0.8), Some(0.7))
        );
        assert_eq!(row["diverged"], 0, "{row}");
    }
    // The same grid in process, aggregated by the same code.
    assert_eq!(sweep["table"], in_process_table(&sweep));
    assert_ne!(rows[0]["pcte"], rows[1]["pcte"], "AIC and PID differ");

    let live = get_html(&h.router, "/ui/live").await;
    let block = live
        .split("<div data-sweep=")
        .find(|b| b.starts_with(&format!("\"{id}\"")))
        .unwrap_or_else(|| panic!("{id} not on the page: {live}"));
    assert!(block.contains("<th>controller</th>"), "{block}");
    for kind in ["aic", "pid", "lqr_kf"] {
        assert!(
            block.contains(&format!("<td>(0.8, 0.7)</td><td>{kind}</td>")),
            "{kind} not in {block}"
        );
    }
    let rrd = std::fs::read(h.dir.join("sweeps").join(&id).join("recording.rrd")).unwrap();
    assert!(rrd.len() > 1000);

    // The form takes a comma list; a name it does not know is named in it.
    let (status, _, body) = post_form(
        &h.router,
        "/ui/sweeps",
        "scenarios=simo&pairs=1%2C1&reps=1&duration=0.5&controllers=aic%2C+pid",
    )
    .await;
    assert_eq!(status, StatusCode::SEE_OTHER, "{body}");
    let (_, sweeps) = call_json(&h.router, Method::GET, "/sweeps", None).await;
    assert_eq!(
        sweeps["sweeps"][0]["spec"]["controllers"],
        json!(["aic", "pid"])
    );
    assert_eq!(sweeps["sweeps"][0]["total"], 2);
    let (status, _, body) = post_form(
        &h.router,
        "/ui/sweeps",
        "scenarios=simo&pairs=1%2C1&reps=1&controllers=pid%2Cpd",
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert!(body.contains("field `controllers[1]`"), "{body}");
    let second = sweeps["sweeps"][0]["id"].as_str().unwrap().to_string();
    finished_sweep(&h.router, &second).await;
}

/// A form post as a browser sends it.
async fn post_form(router: &Router, uri: &str, form: &str) -> (StatusCode, HeaderMap, String) {
    let request = Request::builder()
        .method(Method::POST)
        .uri(uri)
        .header("content-type", "application/x-www-form-urlencoded")
        .body(Body::from(form.to_string()))
        .unwrap();
    let (status, headers, bytes) = send(router, request).await;
    (status, headers, String::from_utf8(bytes).unwrap())
}

async fn get_html(router: &Router, uri: &str) -> String {
    let (status, headers, bytes) = send(router, request(Method::GET, uri)).await;
    assert_eq!(status, StatusCode::OK, "{uri}");
    assert!(
        headers[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("text/html"),
        "{uri}: {headers:?}"
    );
    String::from_utf8(bytes).unwrap()
}

/// The page with no plant alive: its forms, and the live part saying why
/// nothing can run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_says_when_no_plant_is_alive() {
    let h = harness("page-noplant", false).await;
    let index = get_html(&h.router, "/").await;
    for needle in [
        "<form id=\"start-run\" method=\"post\" action=\"/ui/runs\"",
        "<form id=\"start-sweep\" method=\"post\" action=\"/ui/sweeps\"",
        "<option value=\"vsm\">vsm</option>",
        "src=\"/ui/live\"",
    ] {
        assert!(index.contains(needle), "{needle} not in {index}");
    }
    let live = get_html(&h.router, "/ui/live").await;
    assert!(live.contains("id=\"no-plant\""), "{live}");
    assert!(live.contains("No run yet."), "{live}");
    assert!(live.contains("http-equiv=\"refresh\""), "{live}");
    // A run from the form: the API's 503, on the page, in HTML.
    let (status, headers, body) = post_form(
        &h.router,
        "/ui/runs",
        "scenario=simo&gamma_s=0.8&gamma_c=0.7&seed=0&mode=lockstep&duration=",
    )
    .await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{body}");
    assert!(headers[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    assert!(body.contains("role=\"alert\""), "{body}");
    assert!(body.contains("no plant service is alive"), "{body}");
}

/// A run and a sweep started from the page's forms: the browser is sent
/// back to `/`, and the live part shows what `GET /runs` and `GET /sweeps`
/// say, with the run's metrics once it ends; bad fields are named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_and_sweeps_start_from_the_page() {
    let h = harness("page-forms", true).await;
    let (status, headers, body) = post_form(
        &h.router,
        "/ui/runs",
        "scenario=simo&gamma_s=0.8&gamma_c=0.7&seed=4&mode=lockstep&duration=1",
    )
    .await;
    assert_eq!(status, StatusCode::SEE_OTHER, "{body}");
    assert_eq!(headers[header::LOCATION], "/");
    let (_, list) = call_json(&h.router, Method::GET, "/runs", None).await;
    let id = list["runs"][0]["id"].as_str().unwrap().to_string();
    let spec = &list["runs"][0]["spec"];
    assert_eq!((&spec["gamma_s"], &spec["seed"]), (&json!(0.8), &json!(4)));
    let run = wait_ended(&h.router, &id).await;
    assert_eq!(run["state"], "finished", "{run}");
    let live = get_html(&h.router, "/ui/live").await;
    let row = live
        .split("<tr data-run=")
        .find(|r| r.starts_with(&format!("\"{id}\"")))
        .unwrap_or_else(|| panic!("{id} not on the page: {live}"));
    let nrmse = run["outcome"]["metrics"]["pcte"]["nrmse"].as_f64().unwrap();
    for needle in [
        "<td>simo</td>".to_string(),
        "<td>(0.8, 0.7)</td>".into(),
        ">4</td>".into(),
        "state-finished\">finished".into(),
        format!("PCTE NRMSE {nrmse:.4}"),
        format!("href=\"/runs/{id}/recording\""),
    ] {
        assert!(row.contains(&needle), "{needle} not in {row}");
    }
    assert!(live.contains("<table id=\"plants\">"), "{live}");
    assert!(!row.contains("stop</button>"), "{row}");

    // The stop button of a run that has ended: the API's 409, on the page.
    let (status, _, body) = post_form(&h.router, &format!("/ui/runs/{id}/stop"), "").await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert!(body.contains("has already ended"), "{body}");

    // Bad fields are named as the API names them.
    for (form, field) in [
        ("scenario=simo&gamma_s=1.5&gamma_c=0.7&seed=0", "gamma_s"),
        ("scenario=simo&gamma_s=abc&gamma_c=0.7&seed=0", "gamma_s"),
        ("scenario=nope&gamma_s=1&gamma_c=1&seed=0", "scenario"),
    ] {
        let (status, _, body) = post_form(&h.router, "/ui/runs", form).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{form}: {body}");
        assert!(body.contains(&format!("field `{field}`")), "{form}: {body}");
    }

    let (status, _, body) = post_form(
        &h.router,
        "/ui/sweeps",
        "scenarios=simo&pairs=1%2C1&pairs=0.8%2C0.7&reps=1&first_seed=0&max_concurrent=2&duration=0.5",
    )
    .await;
    assert_eq!(status, StatusCode::SEE_OTHER, "{body}");
    let (_, sweeps) = call_json(&h.router, Method::GET, "/sweeps", None).await;
    let sweep_id = sweeps["sweeps"][0]["id"].as_str().unwrap().to_string();
    let sweep = finished_sweep(&h.router, &sweep_id).await;
    assert_eq!(sweep["total"], 2);
    assert_eq!(sweep["spec"]["pairs"], json!([[1.0, 1.0], [0.8, 0.7]]));
    let live = get_html(&h.router, "/ui/live").await;
    let block = live
        .split("<div data-sweep=")
        .find(|b| b.starts_with(&format!("\"{sweep_id}\"")))
        .unwrap_or_else(|| panic!("{sweep_id} not on the page: {live}"));
    let row = &sweep["table"]["simo"][1];
    let pcte = row["pcte"]["nrmse"]["mean"].as_f64().unwrap();
    assert!(block.contains("state-finished\">finished"), "{block}");
    assert!(block.contains("2 / 2 runs"), "{block}");
    assert!(
        block.contains(&format!("{pcte:.4}")),
        "{pcte} not in {block}"
    );
    for (form, field) in [
        ("scenarios=simo&pairs=0.8", "pairs[0]"),
        // Nothing ticked is no scenario, not the paper's default.
        ("pairs=1%2C1&reps=1", "scenarios"),
        ("scenarios=simo&pairs=1%2C1&reps=1&duration=NaN", "duration"),
        ("scenarios=simo&pairs=1%2C1&reps=1&reps=2", "reps"),
    ] {
        let (status, _, body) = post_form(&h.router, "/ui/sweeps", form).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{form}: {body}");
        assert!(body.contains(&format!("field `{field}`")), "{form}: {body}");
    }
    // What a user typed comes back escaped.
    let (status, _, body) = post_form(&h.router, "/ui/runs", "scenario=%3Cscript%3Ex").await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert!(body.contains("&lt;script&gt;x"), "{body}");
    assert!(!body.contains("<script>"), "{body}");
}

/// A form post from another site's page is refused; the page's own, and
/// clients that are not browsers, are not.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_forms_refuse_posts_from_other_sites() {
    let h = harness("page-csrf", false).await;
    let post = |headers: &[(&str, &str)]| {
        let mut builder = Request::builder()
            .method(Method::POST)
            .uri("/ui/runs")
            .header("content-type", "application/x-www-form-urlencoded");
        for (name, value) in headers {
            builder = builder.header(*name, *value);
        }
        builder
            .body(Body::from("scenario=simo&gamma_s=1&gamma_c=1&seed=0"))
            .unwrap()
    };
    for headers in [
        &[("sec-fetch-site", "cross-site")][..],
        &[("sec-fetch-site", "same-site")][..],
        &[
            ("host", "127.0.0.1:8080"),
            ("origin", "http://evil.example"),
        ][..],
    ] {
        let (status, _, body) = send(&h.router, post(headers)).await;
        assert_eq!(status, StatusCode::FORBIDDEN, "{headers:?}");
        assert!(String::from_utf8_lossy(&body).contains("scripts use the JSON API"));
    }
    // Past the check (no plant here: the API's 503).
    for headers in [
        &[("sec-fetch-site", "same-origin")][..],
        &[
            ("host", "127.0.0.1:8080"),
            ("origin", "http://127.0.0.1:8080"),
        ][..],
        &[][..],
    ] {
        let (status, _, _) = send(&h.router, post(headers)).await;
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{headers:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_is_served_and_opens_runs_and_sweeps() {
    let h = harness("viewer", true).await;
    // The viewer's own files, relative to `/viewer/`.
    let (status, headers, _) = send(&h.router, request(Method::GET, "/viewer")).await;
    assert_eq!(status, StatusCode::PERMANENT_REDIRECT);
    assert_eq!(headers[header::LOCATION], "/viewer/");
    let (status, headers, index) = send(&h.router, request(Method::GET, "/viewer/")).await;
    assert_eq!(status, StatusCode::OK);
    assert!(headers[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    let index = String::from_utf8(index).unwrap();
    assert!(index.contains("re_viewer.js") && index.contains("./re_viewer_bg.wasm"));
    let (status, headers, wasm) =
        send(&h.router, request(Method::GET, "/viewer/re_viewer_bg.wasm")).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(headers[header::CONTENT_TYPE], "application/wasm");
    assert!(
        wasm.starts_with(b"\0asm"),
        "a Wasm module starts with its magic"
    );
    let (status, body) = call_json(&h.router, Method::GET, "/viewer/nope.js", None).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{body}");

    // A run's view: the viewer on its `.rrd`, by the address the browser used.
    let (id, created) = create_run(&h.router, r#"{"scenario": "simo", "duration": 1.0}"#).await;
    assert_eq!(created["links"]["view"], format!("/runs/{id}/view"));
    wait_ended(&h.router, &id).await;
    let view = Request::builder()
        .uri(format!("/runs/{id}/view"))
        .header(header::HOST, "10.1.2.3:8080")
        .body(Body::empty())
        .unwrap();
    let (status, headers, _) = send(&h.router, view).await;
    assert_eq!(status, StatusCode::SEE_OTHER);
    let location = headers[header::LOCATION].to_str().unwrap();
    let query = location.strip_prefix("/viewer/?").expect(location);
    let url: Vec<(String, String)> = form_urlencoded::parse(query.as_bytes())
        .into_owned()
        .filter(|(k, _)| k == "url")
        .collect();
    assert_eq!(
        url,
        [(
            "url".to_string(),
            format!("http://10.1.2.3:8080/runs/{id}/recording.rrd")
        )]
    );
    // That `.rrd` is the recording on disk, whole.
    let (status, headers, rrd) = send(
        &h.router,
        request(Method::GET, &format!("/runs/{id}/recording.rrd")),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(headers[header::CONTENT_TYPE], "application/vnd.rerun.rrd");
    assert_eq!(
        rrd,
        std::fs::read(h.dir.join(&id).join("recording.rrd")).unwrap()
    );

    // A run without a recording: the viewer could not say why, so the view does.
    let (id2, _) = create_run(&h.router, r#"{"scenario": "vsm", "duration": 0.2}"#).await;
    wait_ended(&h.router, &id2).await;
    std::fs::remove_file(h.dir.join(&id2).join("recording.rrd")).unwrap();
    let (status, headers, page) = send(
        &h.router,
        request(Method::GET, &format!("/runs/{id2}/view")),
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(headers[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    assert!(
        String::from_utf8(page)
            .unwrap()
            .contains(&format!("run `{id2}` has no recording")),
        "the page says why"
    );

    // Unknown ids: an HTML page for a browser, JSON for the `.rrd`.
    let (status, headers, page) = send(&h.router, request(Method::GET, "/runs/nope/view")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(headers[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    assert!(String::from_utf8(page).unwrap().contains("no run `nope`"));
    let (status, _, _) = send(&h.router, request(Method::GET, "/sweeps/nope/view")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let (status, body) = call_json(&h.router, Method::GET, "/runs/nope/recording.rrd", None).await;
    assert_eq!(
        (status, body["error"].as_str()),
        (StatusCode::NOT_FOUND, Some("not_found"))
    );

    // A sweep's view and recording.
    let (status, sweep) = call_json(
        &h.router,
        Method::POST,
        "/sweeps",
        Some(r#"{"scenarios": ["simo"], "pairs": [[1.0, 1.0]], "reps": 1, "duration": 0.5}"#),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{sweep}");
    let sweep_id = sweep["id"].as_str().unwrap().to_string();
    assert_eq!(sweep["links"]["view"], format!("/sweeps/{sweep_id}/view"));
    let (status, headers, _) = send(
        &h.router,
        request(Method::GET, &format!("/sweeps/{sweep_id}/view")),
    )
    .await;
    assert_eq!(status, StatusCode::SEE_OTHER);
    assert!(headers[header::LOCATION]
        .to_str()
        .unwrap()
        .contains(&format!("%2Fsweeps%2F{sweep_id}%2Frecording.rrd")));
    // Followed until the sweep's recording is complete, then the file.
    let (status, _, rrd) = send(
        &h.router,
        request(Method::GET, &format!("/sweeps/{sweep_id}/recording.rrd")),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    finished_sweep(&h.router, &sweep_id).await;
    let on_disk =
        std::fs::read(h.dir.join("sweeps").join(&sweep_id).join("recording.rrd")).unwrap();
    assert_eq!(rrd, on_disk);
}

/// Two starts with one run id at the same time: one over REST (its id is
/// the one the service makes up next, `c1-1`), one naming that id. One goes
/// on; the other is refused as a duplicate — over REST a 409 in the error
/// shape — before it touches the run's keys or files, so the run that goes
/// on keeps its folder. A later start with the id of that run, ended and on
/// disk, is refused the same way and leaves its files alone.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_starts_with_one_run_id_refuse_one_and_keep_the_others_files() {
    use crate::bus::controller::StartError;
    let h = harness("same-id", true).await;
    let service = h._embedded.as_ref().unwrap().controller.service.clone();
    let mut spec = crate::scenario::RunSpec::new("simo", 1.0, 1.0, 0);
    spec.duration = Some(1.0);
    let post = Request::builder()
        .method(Method::POST)
        .uri("/runs")
        .header("content-type", "application/json")
        .body(Body::from(r#"{"scenario": "simo", "duration": 1}"#))
        .unwrap();
    let (direct, (status, headers, bytes)) = tokio::join!(
        service.start_run(spec.clone(), Some("c1-1".into())),
        send(&h.router, post)
    );
    let text = String::from_utf8_lossy(&bytes).to_string();
    match (&direct, status) {
        (Ok(handle), StatusCode::CONFLICT) => {
            assert_eq!(handle.run, "c1-1");
            assert_eq!(
                headers.get(header::CONTENT_TYPE).unwrap(),
                "application/json"
            );
            let body: ErrorBody = serde_json::from_slice(&bytes).expect(&text);
            assert_eq!(body.error, "conflict", "{text}");
            assert!(body.detail.contains("`c1-1` exists already"), "{text}");
        }
        (Err(StartError::Duplicate(id)), StatusCode::CREATED) => {
            assert_eq!(id, "c1-1");
            let created: Value = serde_json::from_slice(&bytes).unwrap();
            assert_eq!(created["id"], "c1-1", "{text}");
        }
        (direct, status) => panic!(
            "one of the two starts must be refused as a duplicate: the named one {:?}, \
             the one over REST {status} {text}",
            direct.as_ref().map(|h| &h.run)
        ),
    }
    let run = wait_ended(&h.router, "c1-1").await;
    assert_eq!(run["state"], "finished", "{run}");
    let folder = h.dir.join("c1-1");
    for file in ["spec.json", "state.json", "metrics.json", "recording.rrd"] {
        assert!(folder.join(file).exists(), "{file} is gone from {folder:?}");
    }

    // Once the service has forgotten the run, its folder still holds the id.
    tokio::time::timeout(Duration::from_secs(10), async {
        while service.run("c1-1").is_some() {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await
    .unwrap();
    let state = std::fs::read(folder.join("state.json")).unwrap();
    let again = service.start_run(spec, Some("c1-1".into())).await;
    assert!(
        matches!(&again, Err(StartError::Duplicate(id)) if id == "c1-1"),
        "{:?}",
        again.map(|h| h.run)
    );
    assert_eq!(std::fs::read(folder.join("state.json")).unwrap(), state);
    assert!(folder.join("recording.rrd").exists());
    let (_, run) = call_json(&h.router, Method::GET, "/runs/c1-1", None).await;
    assert_eq!(run["state"], "finished", "{run}");
}

const READ_TOKEN: &str = "read-token-0123456789abcdef";
const OPERATE_TOKEN: &str = "operate-token-0123456789abcdef";

/// The harness's API taking a `read` and an `operate` token.
fn secured(h: &Harness) -> Router {
    // A second router over the same controller, with tokens: what `aic up --tokens` serves.
    let tokens = auth::Tokens::parse(
        &format!("read {READ_TOKEN}\noperate {OPERATE_TOKEN}\n"),
        std::path::Path::new("test.tokens"),
    )
    .unwrap();
    app(h
        .state
        .clone()
        .with_tokens(Some(std::sync::Arc::new(tokens))))
}

fn with_token(method: Method, uri: &str, token: &str, body: Option<&str>) -> Request<Body> {
    Request::builder()
        .method(method)
        .uri(uri)
        .header(header::AUTHORIZATION, format!("Bearer {token}"))
        .header("content-type", "application/json")
        .body(body.map_or_else(Body::empty, |b| Body::from(b.to_string())))
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_operation_takes_its_token_and_documents_its_refusals() {
    let h = harness("tokens", false).await;
    let router = secured(&h);
    let (status, doc) = call_json(&router, Method::GET, "/openapi.json", None).await;
    assert_eq!(status, StatusCode::OK, "the description is public");
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    for route in openapi::ROUTES {
        let uri = route.path.replace("{id}", "nope");
        let method = Method::from_bytes(route.method.to_uppercase().as_bytes()).unwrap();
        let body = route.body.map(|_| "{}");
        let op = &doc["paths"][route.path][route.method];
        let what = format!("{method} {uri}");
        match auth::needed(&method, route.path) {
            None => {
                assert_eq!(op["security"], json!([]), "{what}");
                let (status, _) = call(&router, method.clone(), &uri, body).await;
                assert_ne!(status, StatusCode::UNAUTHORIZED, "{what} is public");
            }
            Some(role) => {
                assert!(op["responses"]["401"].is_object(), "{what} documents 401");
                let (headers, no_token) = rejected(
                    &router,
                    request(method.clone(), &uri),
                    StatusCode::UNAUTHORIZED,
                    "unauthorized",
                )
                .await;
                assert_eq!(
                    headers.get(header::WWW_AUTHENTICATE).unwrap(),
                    "Bearer realm=\"aic-cosim\"",
                    "{what}"
                );
                assert!(
                    no_token["detail"].as_str().unwrap().contains("Bearer"),
                    "{what}"
                );
                let wrong = "wrong-token-0123456789abcdef";
                let (_, wrong_body) = rejected(
                    &router,
                    with_token(method.clone(), &uri, wrong, body),
                    StatusCode::UNAUTHORIZED,
                    "unauthorized",
                )
                .await;
                assert!(
                    !wrong_body.to_string().contains(wrong),
                    "{what} quotes no token"
                );
                let read = send(&router, with_token(method.clone(), &uri, READ_TOKEN, body))
                    .await
                    .0;
                let operate = send(
                    &router,
                    with_token(method.clone(), &uri, OPERATE_TOKEN, body),
                )
                .await
                .0;
                assert!(
                    ![StatusCode::UNAUTHORIZED, StatusCode::FORBIDDEN].contains(&operate),
                    "{what}: an operate token may do everything, got {operate}"
                );
                if role == auth::Role::Operate {
                    assert_eq!(read, StatusCode::FORBIDDEN, "{what} with a read token");
                    assert!(op["responses"]["403"].is_object(), "{what} documents 403");
                    rejected(
                        &router,
                        with_token(method.clone(), &uri, READ_TOKEN, body),
                        StatusCode::FORBIDDEN,
                        "forbidden",
                    )
                    .await;
                } else {
                    assert_eq!(read, operate, "{what}: a read token reads");
                    assert!(op["responses"]["403"].is_null(), "{what} has no 403");
                }
            }
        }
    }
    // Without tokens, the served description is the checked-in one: no security.
    let (_, open) = call_json(&h.router, Method::GET, "/openapi.json", None).await;
    assert_eq!(open, openapi::document());
    assert!(open["components"]["securitySchemes"].is_null());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_signs_a_browser_in_with_a_cookie_the_recordings_take() {
    let h = harness("signin", false).await;
    let router = secured(&h);
    let page = |cookie: Option<&str>| {
        let mut b = Request::builder().method(Method::GET).uri("/");
        if let Some(c) = cookie {
            b = b.header(header::COOKIE, c);
        }
        b.body(Body::empty()).unwrap()
    };
    let (status, _, bytes) = send(&router, page(None)).await;
    let html = String::from_utf8_lossy(&bytes);
    assert_eq!(status, StatusCode::OK);
    assert!(html.contains("id=\"sign-in\""), "{html}");
    assert!(
        !html.contains("start-run"),
        "nothing of the service before signing in"
    );

    let form = |token: &str| {
        Request::builder()
            .method(Method::POST)
            .uri("/ui/signin")
            .header("content-type", "application/x-www-form-urlencoded")
            .header("sec-fetch-site", "same-origin")
            .body(Body::from(format!("token={token}")))
            .unwrap()
    };
    let (status, headers, bytes) = send(&router, form("not-a-token-0123456789")).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert!(headers.get(header::SET_COOKIE).is_none());
    assert!(String::from_utf8_lossy(&bytes).contains("not a token of this service"));

    let (status, headers, _) = send(&router, form(READ_TOKEN)).await;
    assert_eq!(status, StatusCode::SEE_OTHER);
    let cookie = headers
        .get(header::SET_COOKIE)
        .unwrap()
        .to_str()
        .unwrap()
        .to_string();
    assert!(
        cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"),
        "{cookie}"
    );
    let pair = cookie.split(';').next().unwrap().to_string();
    assert_eq!(pair, format!("{}={READ_TOKEN}", auth::COOKIE));

    let (status, _, bytes) = send(&router, page(Some(&pair))).await;
    assert_eq!(status, StatusCode::OK);
    let html = String::from_utf8_lossy(&bytes);
    assert!(
        html.contains("start-run") && html.contains("sign out"),
        "{html}"
    );
    // The cookie opens what the hosted viewer fetches: a run's page and recording.
    let cookied = |uri: &str| {
        Request::builder()
            .method(Method::GET)
            .uri(uri)
            .header(header::COOKIE, &pair)
            .body(Body::empty())
            .unwrap()
    };
    let (status, _, _) = send(&router, cookied("/runs/nope/recording.rrd")).await;
    assert_eq!(
        status,
        StatusCode::NOT_FOUND,
        "past the door, to the run that is not there"
    );
    let (status, _, _) = send(&router, cookied("/runs")).await;
    assert_eq!(status, StatusCode::OK);
    // A read token's cookie still cannot start a run from the page.
    let start = Request::builder()
        .method(Method::POST)
        .uri("/ui/runs")
        .header(header::COOKIE, &pair)
        .header("content-type", "application/x-www-form-urlencoded")
        .header("sec-fetch-site", "same-origin")
        .body(Body::from("scenario=simo&gamma_s=1&gamma_c=1&seed=0"))
        .unwrap();
    assert_eq!(send(&router, start).await.0, StatusCode::FORBIDDEN);

    let out = Request::builder()
        .method(Method::POST)
        .uri("/ui/signout")
        .header("sec-fetch-site", "same-origin")
        .body(Body::empty())
        .unwrap();
    let (status, headers, _) = send(&router, out).await;
    assert_eq!(status, StatusCode::SEE_OTHER);
    assert!(headers
        .get(header::SET_COOKIE)
        .unwrap()
        .to_str()
        .unwrap()
        .contains("Max-Age=0"));
}

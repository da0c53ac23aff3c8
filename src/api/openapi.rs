//! The OpenAPI 3.1 document of the API, generated from the request and
//! response types (their JSON Schemas come from schemars, JSON Schema 2020-12,
//! which is OpenAPI 3.1's dialect) and the route table [`ROUTES`]. A test
//! checks that every route here answers in the router and that
//! `schemas/openapi.json` is this document; CI fuzzes `aic up` against it
//! with schemathesis (`.ci/run`), so every status an operation can answer is
//! listed, and the request schemas carry the bounds the server checks: a
//! request inside them is refused only for what JSON Schema cannot say (a
//! grid too large, controller overrides (or a sweep's controller) that do
//! not fit the plant, a duration of more steps than a run may have).

use schemars::generate::SchemaSettings;
use schemars::{JsonSchema, SchemaGenerator};
use serde_json::{json, Map, Value};

use super::auth;
use super::error::ErrorBody;
use super::sweeps::{SweepCreated, SweepList, SweepSpec, SweepView};
use super::sweeps::{MAX_CONCURRENT, MAX_SWEEP_RUNS};
use super::{
    ControllerList, Health, PlantList, RunCreated, RunList, RunView, ScenarioList, StopAccepted,
};
use crate::scenario::{RunSpec, MAX_STEPS, SCENARIO_NAMES};

/// A documented route.
pub struct Route {
    pub method: &'static str,
    pub path: &'static str,
    pub summary: &'static str,
    /// Request body schema name, if any.
    pub body: Option<&'static str>,
    /// Success status, its schema name (`None`: not JSON) and content type.
    pub ok: (u16, Option<&'static str>, &'static str),
    /// Error statuses it can answer.
    pub errors: &'static [u16],
}

/// What reading a JSON body can answer: not JSON (400), too large (413), not
/// declared JSON (415), a bad field (422); the run or sweep then needs a
/// runs folder (500) and a live plant (503).
const BODY_ERRORS: &[u16] = &[400, 413, 415, 422, 500, 503];

pub const ROUTES: &[Route] = &[
    Route {
        method: "post",
        path: "/runs",
        summary: "Start a run from a RunSpec",
        body: Some("RunSpec"),
        ok: (201, Some("RunCreated"), "application/json"),
        errors: BODY_ERRORS,
    },
    Route {
        method: "get",
        path: "/runs",
        summary: "List runs, newest first (`offset`, `limit`)",
        body: None,
        ok: (200, Some("RunList"), "application/json"),
        errors: &[422, 500],
    },
    Route {
        method: "get",
        path: "/runs/{id}",
        summary: "A run's state, progress and, once ended, metrics",
        body: None,
        ok: (200, Some("RunView"), "application/json"),
        errors: &[404, 422, 500],
    },
    Route {
        method: "post",
        path: "/runs/{id}/stop",
        summary: "Stop a running run",
        body: None,
        ok: (202, Some("StopAccepted"), "application/json"),
        errors: &[404, 409, 422, 500, 503],
    },
    Route {
        method: "get",
        path: "/runs/{id}/recording",
        summary: "The run's Rerun recording (.rrd), once it has ended",
        body: None,
        ok: (200, None, "application/vnd.rerun.rrd"),
        errors: &[404, 409, 422, 500],
    },
    Route {
        method: "get",
        path: "/runs/{id}/recording.rrd",
        summary: "The run's Rerun recording, followed while it is written (live), then whole",
        body: None,
        ok: (200, None, "application/vnd.rerun.rrd"),
        errors: &[404, 422, 500],
    },
    Route {
        method: "get",
        path: "/scenarios",
        summary: "The scenarios a run can name: the presets with all their parameters, then every other model an alive plant advertises, each with the plants that do",
        body: None,
        ok: (200, Some("ScenarioList"), "application/json"),
        errors: &[],
    },
    Route {
        method: "get",
        path: "/plants",
        summary: "The alive plant services: their models and load (active runs, capacity)",
        body: None,
        ok: (200, Some("PlantList"), "application/json"),
        errors: &[503],
    },
    Route {
        method: "get",
        path: "/controllers",
        summary: "The controller kinds a run may name: the built-in laws, and the kinds controller services on the bus serve (a user's own, e.g. from the Python controller kit)",
        body: None,
        ok: (200, Some("ControllerList"), "application/json"),
        errors: &[503],
    },
    Route {
        method: "post",
        path: "/sweeps",
        summary: "Start a sweep: scenarios × dropout pairs × seeds (default: the paper's table)",
        body: Some("SweepSpec"),
        ok: (201, Some("SweepCreated"), "application/json"),
        errors: BODY_ERRORS,
    },
    Route {
        method: "get",
        path: "/sweeps",
        summary: "Every sweep of the service, newest first",
        body: None,
        ok: (200, Some("SweepList"), "application/json"),
        errors: &[],
    },
    Route {
        method: "get",
        path: "/",
        summary:
            "The web page: plants, runs and sweeps from this API, forms to start runs and sweeps",
        body: None,
        ok: (200, None, "text/html"),
        errors: &[],
    },
    Route {
        method: "get",
        path: "/sweeps/{id}",
        summary: "A sweep's progress and aggregated table",
        body: None,
        ok: (200, Some("SweepView"), "application/json"),
        errors: &[404, 422],
    },
    Route {
        method: "get",
        path: "/sweeps/{id}/recording.rrd",
        summary: "The sweep's Rerun recording, followed while the sweep runs, then whole",
        body: None,
        ok: (200, None, "application/vnd.rerun.rrd"),
        errors: &[404, 422, 500],
    },
    Route {
        method: "get",
        path: "/openapi.json",
        summary: "This document",
        body: None,
        ok: (200, None, "application/json"),
        errors: &[],
    },
    Route {
        method: "get",
        path: "/healthz",
        summary: "Bus connectivity and alive plant services (503 when none)",
        body: None,
        ok: (200, Some("Health"), "application/json"),
        errors: &[503],
    },
];

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        201 => "Created",
        202 => "Accepted",
        400 => "Malformed request: the body is not JSON, or a parameter cannot be decoded",
        401 => "No token, or one this API does not take (`WWW-Authenticate: Bearer`)",
        403 => "A `read` token where this takes an `operate` one",
        404 => "Not found",
        409 => "Conflict with the run's state",
        413 => "The body is larger than the server takes",
        415 => "The body is not sent as `Content-Type: application/json`",
        422 => "A field or parameter is invalid (named in `field`)",
        500 => "The service cannot serve this (e.g. it keeps no runs folder)",
        503 => "No plant service alive, or the bus is down",
        _ => "Error",
    }
}

/// The `{id}` of a run or sweep: what a key chunk of the bus may hold
/// ([`crate::bus::keys::check_chunk`]); any other id is a 404.
fn id_parameter() -> Value {
    json!({
        "name": "id",
        "in": "path",
        "required": true,
        "schema": { "type": "string", "minLength": 1, "maxLength": 128, "pattern": "^[^/*$?#\\s]+$" }
    })
}

/// The query parameters of `GET /runs`.
fn paging_parameters() -> Value {
    json!([
        { "name": "offset", "in": "query", "required": false,
          "description": "Runs to skip, newest first (default 0)",
          "schema": { "type": "integer", "minimum": 0, "maximum": usize::MAX } },
        { "name": "limit", "in": "query", "required": false,
          "description": format!("Runs per page (default {})", super::DEFAULT_PAGE),
          "schema": { "type": "integer", "minimum": 1, "maximum": super::MAX_PAGE } }
    ])
}

/// Adds `bounds` to the schema of `property` of `schemas[name]`.
fn bound(schemas: &mut Map<String, Value>, name: &str, property: &str, bounds: Value) {
    let target = schemas
        .get_mut(name)
        .and_then(|s| s.get_mut("properties"))
        .and_then(|p| p.get_mut(property))
        .and_then(Value::as_object_mut);
    if let (Some(target), Value::Object(bounds)) = (target, bounds) {
        target.extend(bounds);
    }
}

/// The bounds that `RunSpec::resolve` and `SweepSpec::run_specs` check,
/// written into the request schemas (schemars knows the types, not the
/// ranges). A `dt` is at most 1 s, so `duration` (of at most `MAX_STEPS`
/// steps) is at most `MAX_STEPS` s.
fn bound_request_schemas(schemas: &mut Map<String, Value>) {
    let probability = json!({ "minimum": 0.0, "maximum": 1.0 });
    let seconds = json!({ "exclusiveMinimum": 0.0, "maximum": MAX_STEPS as f64 });
    bound(
        schemas,
        "RunSpec",
        "scenario",
        json!({ "enum": SCENARIO_NAMES }),
    );
    bound(schemas, "RunSpec", "gamma_s", probability.clone());
    bound(schemas, "RunSpec", "gamma_c", probability.clone());
    bound(schemas, "RunSpec", "seed", json!({ "maximum": u64::MAX }));
    bound(
        schemas,
        "RunSpec",
        "dt",
        json!({ "exclusiveMinimum": 0.0, "maximum": 1.0 }),
    );
    bound(schemas, "RunSpec", "duration", seconds.clone());
    bound(
        schemas,
        "SweepSpec",
        "scenarios",
        json!({ "minItems": 1, "maxItems": MAX_SWEEP_RUNS, "items": { "type": "string", "enum": SCENARIO_NAMES } }),
    );
    bound(
        schemas,
        "SweepSpec",
        "pairs",
        json!({
            "minItems": 1,
            "maxItems": MAX_SWEEP_RUNS,
            "items": { "type": "array", "items": { "type": "number", "minimum": 0.0, "maximum": 1.0 }, "minItems": 2, "maxItems": 2 }
        }),
    );
    bound(
        schemas,
        "SweepSpec",
        "reps",
        json!({ "minimum": 1, "maximum": MAX_SWEEP_RUNS }),
    );
    bound(
        schemas,
        "SweepSpec",
        "first_seed",
        json!({ "maximum": u64::MAX }),
    );
    bound(schemas, "SweepSpec", "duration", seconds);
    bound(
        schemas,
        "SweepSpec",
        "max_concurrent",
        json!({ "minimum": 1, "maximum": MAX_CONCURRENT }),
    );
    // A controller named twice is refused; `vsm_droop` on a plant that is
    // not a vsm is what the schema cannot say.
    bound(
        schemas,
        "SweepSpec",
        "controllers",
        json!({ "uniqueItems": true, "maxItems": crate::control::ControllerKind::ALL.len() }),
    );
}

fn schema_ref(name: &str) -> Value {
    json!({ "$ref": format!("#/components/schemas/{name}") })
}

/// The whole document, as `schemas/openapi.json` holds it: an API open to
/// whoever reaches it (loopback, no `--tokens`).
pub fn document() -> Value {
    document_with(false)
}

/// The document of an API that takes tokens (`secured`): its security
/// schemes, and per operation the `security` it needs (none for the public
/// ones) with its 401, and 403 where a `read` token is not enough.
pub fn document_with(secured: bool) -> Value {
    let mut settings = SchemaSettings::draft2020_12();
    settings.definitions_path = "/components/schemas".into();
    let mut generator = SchemaGenerator::new(settings);
    fn add<T: JsonSchema>(g: &mut SchemaGenerator, name: &str, out: &mut Map<String, Value>) {
        let schema = g.subschema_for::<T>();
        // Named types land in the definitions; inline ones are stored here.
        if schema.get("$ref").is_none() {
            out.insert(name.to_string(), schema.to_value());
        }
    }
    let mut inline = Map::new();
    add::<RunSpec>(&mut generator, "RunSpec", &mut inline);
    add::<RunCreated>(&mut generator, "RunCreated", &mut inline);
    add::<RunList>(&mut generator, "RunList", &mut inline);
    add::<RunView>(&mut generator, "RunView", &mut inline);
    add::<StopAccepted>(&mut generator, "StopAccepted", &mut inline);
    add::<SweepSpec>(&mut generator, "SweepSpec", &mut inline);
    add::<SweepCreated>(&mut generator, "SweepCreated", &mut inline);
    add::<SweepView>(&mut generator, "SweepView", &mut inline);
    add::<SweepList>(&mut generator, "SweepList", &mut inline);
    add::<Health>(&mut generator, "Health", &mut inline);
    add::<PlantList>(&mut generator, "PlantList", &mut inline);
    add::<ControllerList>(&mut generator, "ControllerList", &mut inline);
    add::<ScenarioList>(&mut generator, "ScenarioList", &mut inline);
    add::<ErrorBody>(&mut generator, "ErrorBody", &mut inline);
    let mut schemas: Map<String, Value> = generator.take_definitions(true).into_iter().collect();
    schemas.extend(inline);
    bound_request_schemas(&mut schemas);

    let mut paths = Map::new();
    for r in ROUTES {
        let mut op = Map::new();
        op.insert("summary".into(), json!(r.summary));
        op.insert(
            "operationId".into(),
            json!(format!(
                "{}_{}",
                r.method,
                r.path
                    .trim_start_matches('/')
                    .replace(['/', '.'], "_")
                    .replace(['{', '}'], "")
            )),
        );
        if r.path.contains("{id}") {
            op.insert("parameters".into(), json!([id_parameter()]));
        } else if r.method == "get" && r.path == "/runs" {
            op.insert("parameters".into(), paging_parameters());
        }
        if let Some(body) = r.body {
            op.insert(
                "requestBody".into(),
                json!({ "required": true, "content": { "application/json": { "schema": schema_ref(body) } } }),
            );
        }
        let mut responses = Map::new();
        let (status, schema, content_type) = r.ok;
        let content = match schema {
            Some(s) => json!({ content_type: { "schema": schema_ref(s) } }),
            None if content_type == "application/json" => json!({ content_type: { "schema": {} } }),
            None => json!({ content_type: { "schema": { "type": "string", "format": "binary" } } }),
        };
        responses.insert(
            status.to_string(),
            json!({ "description": reason(status), "content": content }),
        );
        // An API with tokens also refuses a request without one (401) and,
        // where `operate` is needed, one with a `read` token (403).
        let mut errors = r.errors.to_vec();
        if secured {
            let method = r.method.to_uppercase().parse().expect("a route's method");
            match auth::needed(&method, r.path) {
                None => {
                    op.insert("security".into(), json!([]));
                }
                Some(role) => {
                    op.insert(
                        "security".into(),
                        json!([{ "bearer": [] }, { "cookie": [] }]),
                    );
                    errors.push(401);
                    if role == auth::Role::Operate {
                        errors.push(403);
                    }
                }
            }
        }
        for e in errors {
            let schema = if e == 503 && r.path == "/healthz" {
                schema_ref("Health")
            } else {
                schema_ref("ErrorBody")
            };
            responses.insert(
                e.to_string(),
                json!({ "description": reason(e), "content": { "application/json": { "schema": schema } } }),
            );
        }
        op.insert("responses".into(), Value::Object(responses));
        let entry = paths
            .entry(r.path.to_string())
            .or_insert_with(|| Value::Object(Map::new()));
        entry
            .as_object_mut()
            .expect("paths are objects")
            .insert(r.method.to_string(), Value::Object(op));
    }
    let mut components = json!({ "schemas": schemas });
    if secured {
        components["securitySchemes"] = json!({
            "bearer": {
                "type": "http",
                "scheme": "bearer",
                "description": "A token of the API's `--tokens` file: `read` for every GET, `operate` also for what starts or stops runs and sweeps."
            },
            "cookie": {
                "type": "apiKey",
                "in": "cookie",
                "name": auth::COOKIE,
                "description": "The same token, as the web page's sign-in form sets it (HttpOnly, SameSite=Strict)."
            }
        });
    }
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "aic-cosim",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Start, watch and stop Actor-Identifier-Critic co-simulation runs and sweeps; download their Rerun recordings.",
        },
        "jsonSchemaDialect": "https://json-schema.org/draft/2020-12/schema",
        "paths": paths,
        "components": components,
    })
}

/// The document as `schemas/openapi.json` holds it.
pub fn document_text() -> String {
    serde_json::to_string_pretty(&document()).expect("the document serialises") + "\n"
}

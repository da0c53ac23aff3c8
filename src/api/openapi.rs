//! The OpenAPI 3.1 document of the API, generated from the request and
//! response types (their JSON Schemas come from schemars, JSON Schema 2020-12,
//! which is OpenAPI 3.1's dialect) and the route table [`ROUTES`]. A test
//! checks that every route here answers in the router and that
//! `schemas/openapi.json` is this document.

use schemars::generate::SchemaSettings;
use schemars::{JsonSchema, SchemaGenerator};
use serde_json::{json, Map, Value};

use super::error::ErrorBody;
use super::sweeps::{SweepCreated, SweepSpec, SweepView};
use super::{Health, RunCreated, RunList, RunView, StopAccepted};
use crate::scenario::RunSpec;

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

pub const ROUTES: &[Route] = &[
    Route {
        method: "post",
        path: "/runs",
        summary: "Start a run from a RunSpec",
        body: Some("RunSpec"),
        ok: (201, Some("RunCreated"), "application/json"),
        errors: &[400, 422, 503],
    },
    Route {
        method: "get",
        path: "/runs",
        summary: "List runs, newest first (`offset`, `limit`)",
        body: None,
        ok: (200, Some("RunList"), "application/json"),
        errors: &[422],
    },
    Route {
        method: "get",
        path: "/runs/{id}",
        summary: "A run's state, progress and, once ended, metrics",
        body: None,
        ok: (200, Some("RunView"), "application/json"),
        errors: &[404],
    },
    Route {
        method: "post",
        path: "/runs/{id}/stop",
        summary: "Stop a running run",
        body: None,
        ok: (202, Some("StopAccepted"), "application/json"),
        errors: &[404, 409, 503],
    },
    Route {
        method: "get",
        path: "/runs/{id}/recording",
        summary: "The run's Rerun recording (.rrd), once it has ended",
        body: None,
        ok: (200, None, "application/vnd.rerun.rrd"),
        errors: &[404, 409],
    },
    Route {
        method: "get",
        path: "/scenarios",
        summary: "Every scenario preset with all its parameters",
        body: None,
        ok: (200, None, "application/json"),
        errors: &[],
    },
    Route {
        method: "post",
        path: "/sweeps",
        summary: "Start a sweep: scenarios × dropout pairs × seeds (default: the paper's table)",
        body: Some("SweepSpec"),
        ok: (201, Some("SweepCreated"), "application/json"),
        errors: &[400, 422, 503],
    },
    Route {
        method: "get",
        path: "/sweeps/{id}",
        summary: "A sweep's progress and aggregated table",
        body: None,
        ok: (200, Some("SweepView"), "application/json"),
        errors: &[404],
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
        400 => "Malformed JSON",
        404 => "Not found",
        409 => "Conflict with the run's state",
        422 => "A field is invalid (named in `field`)",
        503 => "No plant service alive, or the bus is down",
        _ => "Error",
    }
}

fn schema_ref(name: &str) -> Value {
    json!({ "$ref": format!("#/components/schemas/{name}") })
}

/// The whole document.
pub fn document() -> Value {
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
    add::<Health>(&mut generator, "Health", &mut inline);
    add::<ErrorBody>(&mut generator, "ErrorBody", &mut inline);
    let mut schemas: Map<String, Value> = generator.take_definitions(true).into_iter().collect();
    schemas.extend(inline);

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
            op.insert(
                "parameters".into(),
                json!([{ "name": "id", "in": "path", "required": true, "schema": { "type": "string" } }]),
            );
        } else if r.method == "get" && r.path == "/runs" {
            op.insert(
                "parameters".into(),
                json!([
                    { "name": "offset", "in": "query", "schema": { "type": "integer", "minimum": 0 } },
                    { "name": "limit", "in": "query", "schema": { "type": "integer", "minimum": 1, "maximum": super::MAX_PAGE } }
                ]),
            );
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
        for e in r.errors {
            let schema = if *e == 503 && r.path == "/healthz" {
                schema_ref("Health")
            } else {
                schema_ref("ErrorBody")
            };
            responses.insert(
                e.to_string(),
                json!({ "description": reason(*e), "content": { "application/json": { "schema": schema } } }),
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
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "aic-cosim",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Start, watch and stop Actor-Identifier-Critic co-simulation runs and sweeps; download their Rerun recordings.",
        },
        "jsonSchemaDialect": "https://json-schema.org/draft/2020-12/schema",
        "paths": paths,
        "components": { "schemas": schemas },
    })
}

/// The document as `schemas/openapi.json` holds it.
pub fn document_text() -> String {
    serde_json::to_string_pretty(&document()).expect("the document serialises") + "\n"
}

//! The one error type of the REST API and its mapping to HTTP status codes.
//! Every error answers a JSON body `{error, field?, detail}`: the handlers'
//! own, the extractors' rejections ([`super::ApiJson`], [`super::ApiQuery`],
//! [`super::ApiPath`]), the fallbacks for unknown routes and methods, and,
//! through [`json_errors`], whatever else axum rejects in plain text.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use schemars::JsonSchema;
use serde::Serialize;

/// The body of every error response.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, JsonSchema)]
pub struct ErrorBody {
    /// A stable code: `malformed_json`, `invalid_field`, `not_found`,
    /// `unauthorized`, `forbidden`, `method_not_allowed`, `conflict`, `payload_too_large`,
    /// `unsupported_media_type`, `bad_request`, `unavailable`, `internal`.
    pub error: String,
    /// The offending field of the request body, or query or path parameter,
    /// when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    pub detail: String,
}

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The body is not JSON at all.
    #[error("malformed JSON: {0}")]
    MalformedJson(String),
    /// JSON, but a field is missing, of the wrong type, unknown, or out of
    /// range; or a query or path parameter that does not parse or fit.
    #[error("field `{field}`: {detail}")]
    InvalidField { field: String, detail: String },
    /// A request axum could not take apart, when no field is to blame.
    #[error("{0}")]
    BadRequest(String),
    #[error("{0}")]
    NotFound(String),
    /// No token, or one the API does not know, where one is needed.
    #[error("{0}")]
    Unauthorized(String),
    /// A form post of the web page sent from another site, or a `read`
    /// token where an `operate` one is needed.
    #[error("{0}")]
    Forbidden(String),
    /// The route exists, the method does not; the router adds `Allow`.
    #[error("{0}")]
    MethodNotAllowed(String),
    #[error("{0}")]
    Conflict(String),
    /// The body is over the router's limit.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// A body that is not declared as JSON.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// No plant service, or the bus is down.
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    pub fn invalid(field: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::InvalidField {
            field: field.into(),
            detail: detail.into(),
        }
    }

    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::MalformedJson(_) => StatusCode::BAD_REQUEST,
            ApiError::InvalidField { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::MethodNotAllowed(_) => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    pub fn body(&self) -> ErrorBody {
        let (error, field, detail) = match self {
            ApiError::MalformedJson(d) => ("malformed_json", None, d.clone()),
            ApiError::InvalidField { field, detail } => {
                ("invalid_field", Some(field.clone()), detail.clone())
            }
            ApiError::BadRequest(d) => ("bad_request", None, d.clone()),
            ApiError::NotFound(d) => ("not_found", None, d.clone()),
            ApiError::Unauthorized(d) => ("unauthorized", None, d.clone()),
            ApiError::Forbidden(d) => ("forbidden", None, d.clone()),
            ApiError::MethodNotAllowed(d) => ("method_not_allowed", None, d.clone()),
            ApiError::Conflict(d) => ("conflict", None, d.clone()),
            ApiError::PayloadTooLarge(d) => ("payload_too_large", None, d.clone()),
            ApiError::UnsupportedMediaType(d) => ("unsupported_media_type", None, d.clone()),
            ApiError::Unavailable(d) => ("unavailable", None, d.clone()),
            ApiError::Internal(d) => ("internal", None, d.clone()),
        };
        ErrorBody {
            error: error.into(),
            field,
            detail,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(d) = &self {
            tracing::error!(detail = %d, "internal error answering a request");
        }
        let mut response = (self.status(), axum::Json(self.body())).into_response();
        if let ApiError::Unauthorized(_) = &self {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"aic-cosim\""),
            );
        }
        response
    }
}

/// The longest plain-text body [`json_errors`] reads to quote as the detail;
/// axum's rejections are one line.
const MAX_QUOTED_BODY: usize = 4096;

/// Middleware that gives every error response the JSON shape: a response of
/// status ≥ 400 that is not JSON (axum's own rejections answer plain text,
/// e.g. an extractor this crate does not wrap) is answered again as an
/// [`ApiError`] of the same status, its text quoted as the detail. Headers
/// such as `Allow` are kept. Responses that are JSON already pass untouched.
pub async fn json_errors(response: Response) -> Response {
    let status = response.status();
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(is_json_content_type);
    // The web page's own error pages are for a browser.
    let is_html = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("text/html"));
    if status.as_u16() < 400 || is_json || is_html {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, MAX_QUOTED_BODY)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let detail = if text.is_empty() {
        status
            .canonical_reason()
            .unwrap_or("request refused")
            .to_string()
    } else {
        text
    };
    let error = match status {
        StatusCode::NOT_FOUND => ApiError::NotFound(detail),
        StatusCode::METHOD_NOT_ALLOWED => ApiError::MethodNotAllowed(detail),
        StatusCode::CONFLICT => ApiError::Conflict(detail),
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::PayloadTooLarge(detail),
        StatusCode::UNSUPPORTED_MEDIA_TYPE => ApiError::UnsupportedMediaType(detail),
        StatusCode::SERVICE_UNAVAILABLE => ApiError::Unavailable(detail),
        s if s.is_server_error() => ApiError::Internal(detail),
        _ => ApiError::BadRequest(detail),
    };
    let json = error.into_response();
    // The original status stays, even where the variant's would differ
    // (e.g. a 401 shown as `bad_request`): the status is the contract.
    let (json_parts, json_body) = json.into_parts();
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.insert(
        header::CONTENT_TYPE,
        json_parts
            .headers
            .get(header::CONTENT_TYPE)
            .cloned()
            .unwrap_or(HeaderValue::from_static("application/json")),
    );
    Response::from_parts(parts, json_body)
}

/// `application/json` or any `application/…+json`, parameters ignored.
pub fn is_json_content_type(value: &str) -> bool {
    let essence = value
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase();
    essence == "application/json"
        || (essence.starts_with("application/") && essence.ends_with("+json"))
}

impl From<crate::bus::controller::StartError> for ApiError {
    fn from(e: crate::bus::controller::StartError) -> Self {
        use crate::bus::controller::StartError as S;
        match e {
            S::NoPlant(_) => ApiError::Unavailable(format!(
                "{e}: start one with `aic plant` (or `aic up`), or name a live one in `plant`"
            )),
            // Some plant is alive, just not the one named: the request names
            // the wrong thing, which retrying as it is will not mend.
            S::PlantNotAlive(_) => ApiError::invalid(
                "plant",
                format!("{e}: name a live one (`GET /healthz` lists them) or leave `plant` out"),
            ),
            S::Rejected(e) => e.into(),
            S::UnknownModel { .. } | S::NoPlantWithModel { .. } => {
                ApiError::invalid("scenario", e.to_string())
            }
            S::NoServedKind { .. } => ApiError::invalid("controller.kind", e.to_string()),
            // Retrying later will do: runs end and free their plants.
            S::Busy(_) => ApiError::Unavailable(e.to_string()),
            S::Duplicate(_) => ApiError::Conflict(e.to_string()),
            S::Observer { .. } => ApiError::Internal(e.to_string()),
            S::Bus(_) | S::PlantFailed { .. } | S::LawFailed { .. } => {
                ApiError::Unavailable(e.to_string())
            }
        }
    }
}

impl From<crate::error::FieldError> for ApiError {
    fn from(e: crate::error::FieldError) -> Self {
        ApiError::InvalidField {
            field: e.field,
            detail: e.reason,
        }
    }
}

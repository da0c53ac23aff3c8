//! The one error type of the REST API and its mapping to HTTP status codes.
//! Every error answers a JSON body `{error, field?, detail}`.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use schemars::JsonSchema;
use serde::Serialize;

/// The body of every error response.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, JsonSchema)]
pub struct ErrorBody {
    /// A stable code: `malformed_json`, `invalid_field`, `not_found`, `conflict`,
    /// `unavailable`, `internal`.
    pub error: String,
    /// The offending field of the request body, when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    pub detail: String,
}

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The body is not JSON at all.
    #[error("malformed JSON: {0}")]
    MalformedJson(String),
    /// JSON, but a field is missing, of the wrong type, unknown, or out of range.
    #[error("field `{field}`: {detail}")]
    InvalidField { field: String, detail: String },
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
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
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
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
            ApiError::NotFound(d) => ("not_found", None, d.clone()),
            ApiError::Conflict(d) => ("conflict", None, d.clone()),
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
        (self.status(), axum::Json(self.body())).into_response()
    }
}

impl From<crate::bus::controller::StartError> for ApiError {
    fn from(e: crate::bus::controller::StartError) -> Self {
        use crate::bus::controller::StartError as S;
        match e {
            S::NoPlant(_) | S::PlantNotAlive(_) => ApiError::Unavailable(format!(
                "{e}: start one with `aic plant` (or `aic up`), or name a live one in `plant`"
            )),
            S::Rejected(e) => e.into(),
            S::UnknownModel { .. } => ApiError::invalid("scenario", e.to_string()),
            S::Duplicate(_) => ApiError::Conflict(e.to_string()),
            S::Observer { .. } => ApiError::Internal(e.to_string()),
            S::Bus(_) => ApiError::Unavailable(e.to_string()),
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

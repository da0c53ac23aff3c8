//! The one shape of a field-level rejection, [`FieldError`]: a controller
//! config, a run spec, a sweep spec, a plant's run reply and REST's
//! `invalid_field` answers all name the offending field and say why.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A bad value, named by its field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, Serialize, Deserialize, JsonSchema)]
#[error("field `{field}`: {reason}")]
pub struct FieldError {
    /// The offending field, as a path into what was sent (`gamma_s`,
    /// `controller.eta_actor_w`, `pairs[1][0]`).
    pub field: String,
    pub reason: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
    /// The same error with its field renamed, for a caller that knows where
    /// in a larger request the value came from.
    pub fn at(self, field: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: self.reason,
        }
    }
}

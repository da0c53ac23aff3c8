//! The one shape of a field-level rejection, [`FieldError`]: a controller
//! config, a run spec, a sweep spec, a plant's run reply and REST's
//! `invalid_field` answers all name the offending field and say why; and
//! the rule for a name that becomes a chunk of a bus key ([`check_chunk`]),
//! which the core checks too (a served controller kind).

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

/// A name that cannot be a chunk of a bus key (a run id, a plant id, a
/// served controller kind): what it names, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{value}` is not a valid {what}: {reason}")]
pub struct KeyError {
    pub what: &'static str,
    pub value: String,
    pub reason: &'static str,
}

/// Checks one chunk of a key: non-empty, and none of the characters that
/// zenoh key expressions reserve (`/ * $ ? #`) or whitespace.
pub fn check_chunk(what: &'static str, value: &str) -> Result<(), KeyError> {
    let err = |reason| KeyError {
        what,
        value: value.to_string(),
        reason,
    };
    if value.is_empty() {
        return Err(err("empty"));
    }
    if value.len() > 128 {
        return Err(err("longer than 128 characters"));
    }
    if value
        .chars()
        .any(|c| matches!(c, '/' | '*' | '$' | '?' | '#') || c.is_whitespace())
    {
        return Err(err("contains one of / * $ ? # or whitespace"));
    }
    Ok(())
}

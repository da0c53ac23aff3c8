//! The run spec: what a user asks for — a scenario or model by name, the
//! links, the seed, and what to change for this one run. Plain data with its
//! wire form; [`super::resolve`] checks it against a preset or a model.

use serde::{Deserialize, Serialize};

use super::overrides::ControllerOverrides;
use crate::link::LinkSpec;
use crate::plants::VsmOverrides;
use crate::reference::ReferenceSpec;

/// Longest run a spec may ask for, in steps (bounds memory and wall time).
pub const MAX_STEPS: usize = 10_000_000;

/// Lockstep (the plant waits for each command) or real time (the plant steps on the wall clock).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    #[default]
    Lockstep,
    Realtime,
}

fn one() -> f64 {
    1.0
}

/// What a user asks for: one run of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    pub scenario: String,
    /// Sensor link reliability `γ̄_s` (probability a sample arrives).
    #[serde(default = "one")]
    pub gamma_s: f64,
    /// Actuator link reliability `γ̄_c` (probability a command arrives).
    #[serde(default = "one")]
    pub gamma_c: f64,
    #[serde(default)]
    pub seed: u64,
    /// Seconds; the scenario's horizon when absent.
    #[serde(default)]
    pub duration: Option<f64>,
    /// Seconds; the scenario's step when absent.
    #[serde(default)]
    pub dt: Option<f64>,
    #[serde(default)]
    pub mode: Mode,
    /// Plant service id (bus runs); any alive one when absent.
    #[serde(default)]
    pub plant: Option<String>,
    /// Run the plant without a controller (the command is always zero).
    #[serde(default)]
    pub open_loop: bool,
    #[serde(default)]
    pub controller: Option<ControllerOverrides>,
    /// The initial state (`n_x` entries); the model's when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x0: Option<Vec<f64>>,
    /// The reference `x_d(t)`, one signal per state (a constant plus
    /// sinusoids); the model's when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<ReferenceSpec>,
    /// The plant's parameters; only `vsm` has any (its machine). Changing
    /// the machine moves its operating point, which is then the default
    /// reference and initial state.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "object_or_null"
    )]
    pub plant_params: Option<VsmOverrides>,
    /// The two links' models (loss, then delay). An absent link is Bernoulli
    /// with `gamma_s`/`gamma_c` and no delay; a link given here replaces that
    /// shorthand, which must then stay at its default 1.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "object_or_null"
    )]
    pub links: Option<LinksSpec>,
}

/// A struct from a JSON object (or `null`) only: serde would also take one
/// from an array of its fields in order, which the schema does not allow.
pub(crate) fn object_or_null<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::de::DeserializeOwned,
{
    let map = Option::<serde_json::Map<String, serde_json::Value>>::deserialize(d)?;
    map.map(|m| serde_json::from_value(serde_json::Value::Object(m)))
        .transpose()
        .map_err(serde::de::Error::custom)
}

/// A list of structs, each from a JSON object only (see [`object_or_null`]).
pub(crate) fn objects<'de, D, T>(d: D) -> Result<Vec<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::de::DeserializeOwned,
{
    Vec::<serde_json::Map<String, serde_json::Value>>::deserialize(d)?
        .into_iter()
        .map(|m| serde_json::from_value(serde_json::Value::Object(m)))
        .collect::<Result<_, _>>()
        .map_err(serde::de::Error::custom)
}

/// What a run spec says of its links; see [`RunSpec::links`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LinksSpec {
    /// Plant → controller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor: Option<LinkSpec>,
    /// Controller → plant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuator: Option<LinkSpec>,
}

/// The two links a run uses, resolved from its spec.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct NetworkLinks {
    pub sensor: LinkSpec,
    pub actuator: LinkSpec,
}

impl NetworkLinks {
    /// Both links Bernoulli without delay (the paper's).
    pub fn bernoulli(gamma_s: f64, gamma_c: f64) -> Self {
        Self {
            sensor: LinkSpec::bernoulli(gamma_s),
            actuator: LinkSpec::bernoulli(gamma_c),
        }
    }
}

impl RunSpec {
    pub fn new(scenario: &str, gamma_s: f64, gamma_c: f64, seed: u64) -> Self {
        Self {
            scenario: scenario.into(),
            gamma_s,
            gamma_c,
            seed,
            duration: None,
            dt: None,
            mode: Mode::Lockstep,
            plant: None,
            open_loop: false,
            controller: None,
            x0: None,
            reference: None,
            plant_params: None,
            links: None,
        }
    }

    /// The spec with these link models instead of the Bernoulli shorthand.
    pub fn with_links(mut self, links: NetworkLinks) -> Self {
        self.gamma_s = 1.0;
        self.gamma_c = 1.0;
        self.links = Some(LinksSpec {
            sensor: Some(links.sensor),
            actuator: Some(links.actuator),
        });
        self
    }
}

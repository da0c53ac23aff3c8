//! What a resolution yields: the checked run ([`ResolvedRun`]), the values
//! both sides of the bus must agree on ([`RunParameters`]) and what a run's
//! files keep of it ([`ResolvedValues`]).

use serde::{Deserialize, Serialize};

use super::presets::Scenario;
use super::spec::{NetworkLinks, RunSpec};
use crate::aic::AicConfig;
use crate::control::{ControllerKind, KindName};
use crate::error::FieldError;
use crate::plants::{PlantModel, VsmParams};
use crate::reference::ReferenceSpec;

/// The values a run uses, resolved from its spec and its model: what the
/// controller sends the plant with the run request (so that both sides use
/// the same reference), and what the run's files keep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RunParameters {
    pub dt_s: f64,
    pub steps: u64,
    pub x0: Vec<f64>,
    pub reference: ReferenceSpec,
    /// A run whose state norm exceeds this has diverged.
    pub state_bound: f64,
    /// The machine of a `vsm` run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant_params: Option<VsmParams>,
}

impl RunParameters {
    /// The first field in which `other` differs from these, if any.
    pub fn first_difference(&self, other: &RunParameters) -> Option<&'static str> {
        [
            ("dt_s", self.dt_s.to_bits() != other.dt_s.to_bits()),
            ("steps", self.steps != other.steps),
            ("x0", self.x0 != other.x0),
            ("reference", self.reference != other.reference),
            (
                "state_bound",
                self.state_bound.to_bits() != other.state_bound.to_bits(),
            ),
            ("plant_params", self.plant_params != other.plant_params),
        ]
        .into_iter()
        .find_map(|(field, differs)| differs.then_some(field))
    }
}

/// What a run's files keep of its resolution: the values and the exact controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ResolvedValues {
    #[serde(flatten)]
    pub parameters: RunParameters,
    /// Which controller ran; `aic` when absent.
    #[serde(default, skip_serializing_if = "is_aic")]
    pub controller_kind: KindName,
    pub controller: AicConfig,
}

fn is_aic(kind: &KindName) -> bool {
    *kind == KindName::Built(ControllerKind::Aic)
}

/// A checked run: the spec, its scenario with the run's step and horizon, and
/// the exact controller configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedRun {
    pub spec: RunSpec,
    pub links: NetworkLinks,
    pub scenario: Scenario,
    /// Which controller runs (`controller` is AIC's configuration, kept
    /// for every kind: the baselines and a served kind read its `q`, `r`
    /// and `u_max`).
    pub kind: KindName,
    pub controller: AicConfig,
    pub steps: usize,
}

impl ResolvedRun {
    /// The values the run uses (see [`RunParameters`]).
    pub fn parameters(&self) -> RunParameters {
        let sc = &self.scenario;
        RunParameters {
            dt_s: sc.dt_s,
            steps: self.steps as u64,
            x0: sc.x0.clone(),
            reference: sc.reference.clone(),
            state_bound: sc.state_bound,
            plant_params: match &sc.plant {
                PlantModel::Vsm(p) => Some(p.clone()),
                _ => None,
            },
        }
    }

    /// The parameters with the exact controller, as the run's files keep them.
    pub fn values(&self) -> ResolvedValues {
        ResolvedValues {
            parameters: self.parameters(),
            controller_kind: self.kind.clone(),
            controller: self.controller.clone(),
        }
    }
}

/// What a run spec that does not resolve reports: the field and why.
pub type SpecError = FieldError;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolved_parameters_name_their_first_difference() {
        let a = RunSpec::new("simo", 1.0, 1.0, 0)
            .resolve()
            .unwrap()
            .parameters();
        assert_eq!(a.first_difference(&a), None);
        let mut b = a.clone();
        b.x0[1] += 1e-12;
        assert_eq!(a.first_difference(&b), Some("x0"));
        let mut c = a.clone();
        c.steps += 1;
        assert_eq!(a.first_difference(&c), Some("steps"));
        let json = serde_json::to_string(&a).unwrap();
        assert!(!json.contains("plant_params"), "{json}");
        assert_eq!(serde_json::from_str::<RunParameters>(&json).unwrap(), a);
    }
}

//! What a plant advertises about a model it simulates ([`ModelDescription`])
//! and the unit a plant catalog holds ([`PlantEntry`]: the description with
//! the plant that simulates it); [`catalog`] holds the catalog itself and
//! [`suite`] the unseen-plant suite's entries.
//!
//! The description is all the controller side may know of a model: its
//! dimensions, step, horizon, reference, cost, actuator bound and optional
//! controller hints. A model without a preset runs with
//! [`crate::aic::default_controller`], which reads only the plain numbers
//! of [`ModelDescription::controller_inputs`] — never `f`, `g` or the
//! model's name. Pure: no I/O.

pub mod catalog;
pub mod family;
pub mod suite;

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::aic::defaults::{reference_scale, ControllerInputs, DefaultRule};
use crate::aic::{AicConfig, UMax};
use crate::error::FieldError;
use crate::plants::Plant;
use crate::reference::ReferenceSpec;
use crate::scenario::overrides::ControllerOverrides;
use crate::scenario::presets::Scenario;
use crate::scenario::spec::MAX_STEPS;

pub use catalog::PlantCatalog;

/// One model as a plant advertises it (the `models` reply of the bus).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ModelDescription {
    /// The model's name, unique within its plant.
    pub name: String,
    /// One line for people.
    pub description: String,
    /// Number of states.
    pub n_x: usize,
    /// Number of inputs.
    pub n_u: usize,
    /// The control period the model is meant to run at, in seconds.
    pub dt_s: f64,
    /// The default horizon of a run, in seconds.
    pub duration_s: f64,
    /// The default reference `x_d(t)`, one signal per state.
    pub reference: ReferenceSpec,
    /// Diagonal of the state-error weight `Q` (`n_x` entries, ≥ 0).
    pub q: Vec<f64>,
    /// Diagonal of the command weight `R` (`n_u` entries, ≥ 0).
    pub r: Vec<f64>,
    /// The initial state of a run (`n_x` entries); the reference at t = 0 when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x0: Option<Vec<f64>>,
    /// The actuator's bound `|u_i| ≤ u_max`: one number for every input, or one per input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_max: Option<UMax>,
    /// A run whose state norm exceeds this has diverged (the plant's safety bound).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_bound: Option<f64>,
    /// Hints for the controller, applied over the default controller (the
    /// same fields as a run spec's `controller` overrides).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<ControllerOverrides>,
}

/// The divergence bound of a model that advertises none: ‖x‖ beyond 10³
/// times the reference's size (at least 10³).
pub fn default_state_bound(reference: &ReferenceSpec) -> f64 {
    let size = reference
        .states
        .iter()
        .map(|s| s.constant.abs() + s.sinusoids.iter().map(|w| w.amplitude.abs()).sum::<f64>())
        .fold(1.0, f64::max);
    1e3 * size
}

impl ModelDescription {
    /// Checks every field; the error names the first one that is wrong.
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |field: &str, reason: String| Err(FieldError::new(field, reason));
        if self.name.is_empty() {
            return bad("name", "must not be empty".into());
        }
        if self.n_x == 0 || self.n_x > 64 {
            return bad("n_x", format!("must be in 1..=64, got {}", self.n_x));
        }
        if self.n_u == 0 || self.n_u > 64 {
            return bad("n_u", format!("must be in 1..=64, got {}", self.n_u));
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0 && self.dt_s <= 1.0) {
            return bad("dt_s", format!("must be in (0, 1] s, got {}", self.dt_s));
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return bad(
                "duration_s",
                format!("must be a number of seconds > 0, got {}", self.duration_s),
            );
        }
        let steps = (self.duration_s / self.dt_s).round();
        if steps < 1.0 || steps > MAX_STEPS as f64 {
            return bad(
                "duration_s",
                format!("gives {steps} steps of dt_s; allowed 1..={MAX_STEPS}"),
            );
        }
        if self.reference.n_x() != self.n_x {
            return bad(
                "reference",
                format!("has {} states, n_x is {}", self.reference.n_x(), self.n_x),
            );
        }
        if !self.reference.is_finite() {
            return bad("reference", "entries must be finite".into());
        }
        let diag = |field: &str, v: &[f64], n: usize| -> Result<(), FieldError> {
            if v.len() != n {
                return bad(field, format!("needs {n} entries, got {}", v.len()));
            }
            if v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                return bad(field, "entries must be finite numbers ≥ 0".into());
            }
            Ok(())
        };
        diag("q", &self.q, self.n_x)?;
        diag("r", &self.r, self.n_u)?;
        if let Some(x0) = &self.x0 {
            if x0.len() != self.n_x {
                return bad(
                    "x0",
                    format!("needs {} entries, got {}", self.n_x, x0.len()),
                );
            }
            if x0.iter().any(|x| !x.is_finite()) {
                return bad("x0", "entries must be finite".into());
            }
        }
        if let Some(u) = &self.u_max {
            u.validate("u_max", self.n_u)?;
        }
        if let Some(b) = self.state_bound {
            if !(b.is_finite() && b > 0.0) {
                return bad(
                    "state_bound",
                    format!("must be a finite number > 0, got {b}"),
                );
            }
        }
        Ok(())
    }

    /// The number of steps of a run at the model's `dt_s` over its `duration_s`.
    pub fn steps(&self) -> usize {
        (self.duration_s / self.dt_s).round() as usize
    }

    /// The initial state: `x0`, or the reference at t = 0.
    pub fn initial_state(&self) -> Vec<f64> {
        self.x0.clone().unwrap_or_else(|| self.reference.value(0.0))
    }

    /// The divergence bound: `state_bound`, or [`default_state_bound`].
    pub fn divergence_bound(&self) -> f64 {
        self.state_bound
            .unwrap_or_else(|| default_state_bound(&self.reference))
    }

    /// What the default controller reads of this model: dimensions, step,
    /// cost, bound and the reference's scales.
    pub fn controller_inputs(&self) -> ControllerInputs {
        ControllerInputs {
            n_x: self.n_x,
            n_u: self.n_u,
            dt_s: self.dt_s,
            q: self.q.clone(),
            r: self.r.clone(),
            u_max: self.u_max.clone(),
            scales: reference_scale(&self.reference),
        }
    }

    /// The controller of a run of this model without a preset: the default
    /// controller with the model's hints on top, for links of reliability
    /// `gamma_s`, `gamma_c`. The error names the field (`controller.…` for
    /// a hint that makes the configuration invalid).
    pub fn controller(&self, gamma_s: f64, gamma_c: f64) -> Result<AicConfig, FieldError> {
        self.controller_by(&DefaultRule::STANDARD, gamma_s, gamma_c)
    }

    /// [`Self::controller`] with another rule than the default (for experiments with the rule).
    pub fn controller_by(
        &self,
        rule: &DefaultRule,
        gamma_s: f64,
        gamma_c: f64,
    ) -> Result<AicConfig, FieldError> {
        self.validate()?;
        let mut c = rule.controller(&self.controller_inputs());
        c.gamma_s = gamma_s;
        c.gamma_c = gamma_c;
        if let Some(hints) = &self.controller {
            hints.apply(&mut c);
        }
        c.validate().map_err(|e| {
            let field = format!("controller.{}", e.field);
            e.at(field)
        })?;
        Ok(c)
    }

    /// What a plant serving a scenario advertises about it: its preset's
    /// dimensions, step, reference, cost, bounds and initial state — and no
    /// hints, so that [`Self::controller`] is the default controller, not the preset.
    pub fn of_scenario(sc: &Scenario) -> Self {
        let c = &sc.controller;
        Self {
            name: sc.name.clone(),
            description: sc.description.clone(),
            n_x: c.n_x,
            n_u: c.n_u,
            dt_s: sc.dt_s,
            duration_s: sc.duration_s,
            reference: sc.reference.clone(),
            q: c.q.clone(),
            r: c.r.clone(),
            x0: Some(sc.x0.clone()),
            u_max: c.u_max.clone(),
            state_bound: Some(sc.state_bound),
            controller: None,
        }
    }
}

/// A model and the plant that simulates it: what a plant catalog holds.
#[derive(Clone)]
pub struct PlantEntry {
    pub model: ModelDescription,
    pub plant: Arc<dyn Plant>,
}

impl std::fmt::Debug for PlantEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantEntry")
            .field("model", &self.model)
            .finish_non_exhaustive()
    }
}

impl PlantEntry {
    /// Checks the description and that the plant has its dimensions.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.model.validate()?;
        if self.plant.n_x() != self.model.n_x || self.plant.n_u() != self.model.n_u {
            return Err(FieldError::new(
                "n_x",
                format!(
                    "the plant has {} states and {} inputs, the description {} and {}",
                    self.plant.n_x(),
                    self.plant.n_u(),
                    self.model.n_x,
                    self.model.n_u
                ),
            ));
        }
        Ok(())
    }
}

/// Asserts that `entry`'s reference is a trajectory of its plant in the
/// states no input drives (`ẋ_d = f(x_d)` there, within
/// `abs_tol + rel_tol · |ẋ_d|`) at `times`: an error there would be no
/// controller's. The suite's and the family's tests share it.
#[cfg(test)]
pub(crate) fn assert_reference_consistent(
    entry: &PlantEntry,
    times: impl Iterator<Item = f64>,
    abs_tol: f64,
    rel_tol: f64,
) {
    let (n_x, n_u) = (entry.model.n_x, entry.model.n_u);
    let (mut f, mut g, mut rate) = (vec![0.0; n_x], vec![0.0; n_x * n_u], vec![0.0; n_x]);
    for t in times {
        let x_d = entry.model.reference.value(t);
        entry.plant.f(t, &x_d, &mut f);
        entry.plant.g(t, &x_d, &mut g);
        entry.model.reference.rate_into(t, &mut rate);
        for j in 0..n_x {
            if g[j * n_u..(j + 1) * n_u].iter().all(|v| *v == 0.0) {
                assert!(
                    (rate[j] - f[j]).abs() < abs_tol + rel_tol * rate[j].abs(),
                    "{} state {j} at t = {t}: ẋ_d {} vs f {}",
                    entry.model.name,
                    rate[j],
                    f[j]
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::all_scenarios;

    fn model() -> ModelDescription {
        ModelDescription::of_scenario(&crate::scenario::scenario("mimo").unwrap())
    }

    #[test]
    fn scenarios_describe_valid_models() {
        for sc in all_scenarios() {
            let m = ModelDescription::of_scenario(&sc);
            m.validate().unwrap();
            assert_eq!(m.steps(), (sc.duration_s / sc.dt_s).round() as usize);
            m.controller(0.8, 0.7).unwrap();
        }
    }

    #[test]
    fn bad_descriptions_name_the_field() {
        type Break = Box<dyn Fn(&mut ModelDescription)>;
        let cases: Vec<(&str, Break)> = vec![
            ("n_x", Box::new(|m| m.n_x = 0)),
            ("n_u", Box::new(|m| m.n_u = 0)),
            ("dt_s", Box::new(|m| m.dt_s = f64::NAN)),
            ("duration_s", Box::new(|m| m.duration_s = -1.0)),
            (
                "reference",
                Box::new(|m| m.reference.states.pop().map(drop).unwrap_or(())),
            ),
            (
                "reference",
                Box::new(|m| m.reference.states[0].constant = f64::INFINITY),
            ),
            ("q", Box::new(|m| m.q = vec![1.0])),
            ("r", Box::new(|m| m.r[1] = f64::NAN)),
            ("x0", Box::new(|m| m.x0 = Some(vec![0.0; 3]))),
            (
                "u_max",
                Box::new(|m| m.u_max = Some(UMax::PerInput(vec![1.0]))),
            ),
            ("u_max", Box::new(|m| m.u_max = Some(UMax::One(-1.0)))),
            ("state_bound", Box::new(|m| m.state_bound = Some(0.0))),
        ];
        for (field, break_it) in cases {
            let mut m = model();
            break_it(&mut m);
            assert_eq!(m.validate().unwrap_err().field, field);
        }
        let mut m = model();
        m.controller = Some(ControllerOverrides {
            a_c: Some(vec![1.0, -1.0]),
            ..Default::default()
        });
        assert_eq!(m.controller(1.0, 1.0).unwrap_err().field, "controller.a_c");
    }

    #[test]
    fn u_max_is_a_number_or_a_list() {
        let one: UMax = serde_json::from_str("2.5").unwrap();
        assert_eq!(one, UMax::One(2.5));
        let per: UMax = serde_json::from_str("[1, 2]").unwrap();
        assert_eq!(per, UMax::PerInput(vec![1.0, 2.0]));
        assert_eq!(per.of(1), 2.0);
        let json = serde_json::to_string(&model()).unwrap();
        let back: ModelDescription = serde_json::from_str(&json).unwrap();
        assert_eq!(back, model());
    }
}

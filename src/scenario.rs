//! Scenario presets and the run spec.
//!
//! A scenario is everything one system needs: the plant, its reference, the
//! initial state, the step and the horizon, and one controller preset that
//! serves every dropout pair (no per-cell tuning). A [`RunSpec`] names a
//! scenario and says what to change for one run; [`RunSpec::resolve`] checks
//! it and yields the exact parameters the run uses.
//!
//! Why each preset value was chosen is in the README ("Scenario presets").

use serde::{Deserialize, Serialize};

use crate::aic::{AicConfig, Preview, UMax};
pub use crate::error::FieldError;
use crate::link::LinkSpec;
use crate::model::ModelDescription;
use crate::plants::{PlantModel, VsmOverrides, VsmParams};
use crate::reference::{ReferenceSpec, SignalSpec};

/// Longest run a spec may ask for, in steps (bounds memory and wall time).
pub const MAX_STEPS: usize = 10_000_000;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub plant: PlantModel,
    pub reference: ReferenceSpec,
    pub x0: Vec<f64>,
    pub dt_s: f64,
    pub duration_s: f64,
    /// A run whose state norm exceeds this has diverged.
    pub state_bound: f64,
    /// Sensor and actuator reliabilities in `controller` are overwritten per run.
    pub controller: AicConfig,
}

pub const SCENARIO_NAMES: [&str; 3] = ["simo", "mimo", "vsm"];

/// The preset of a scenario by name.
pub fn scenario(name: &str) -> Option<Scenario> {
    match name {
        "simo" => Some(simo()),
        "mimo" => Some(mimo()),
        "vsm" => Some(vsm()),
        _ => None,
    }
}

pub fn all_scenarios() -> Vec<Scenario> {
    SCENARIO_NAMES.iter().filter_map(|n| scenario(n)).collect()
}

const HALF_PI: f64 = std::f64::consts::FRAC_PI_2;

fn simo() -> Scenario {
    let dt_s = 0.001;
    Scenario {
        name: "simo".into(),
        description: "Nonlinear SIMO benchmark (paper IV-A): 2 states, 1 input".into(),
        plant: PlantModel::Simo,
        // x_d = [sin t, cos t + sin t]
        reference: ReferenceSpec::new(vec![
            SignalSpec::sin(1.0, 1.0, 0.0),
            SignalSpec::sin(1.0, 1.0, 0.0).plus_sin(1.0, 1.0, HALF_PI),
        ]),
        x0: vec![0.5, 0.5],
        dt_s,
        duration_s: 20.0,
        state_bound: 1e3,
        controller: AicConfig {
            n_x: 2,
            n_u: 1,
            actor_hidden: 8,
            identifier_hidden: 8,
            dt_s,
            a_c: vec![-0.536, -0.536],
            q: vec![0.5, 1.0],
            r: vec![5e-4],
            gamma_s: 1.0,
            gamma_c: 1.0,
            eta_actor_w: 172.0,
            eta_actor_v: 52.3,
            eta_identifier_w: 2.68,
            eta_identifier_v: 0.407,
            eta_critic: 1e-9,
            rho: 0.00524,
            init_actor_w: 0.27,
            init_actor_v: 0.533,
            init_identifier_w: 0.634,
            init_identifier_v: 0.339,
            init_critic_diag: vec![3.41, 1.74],
            actor_normalized: false,
            identifier_origin: vec![],
            actor_bias: true,
            identifier_bias: true,
            u_max: Some(UMax::One(15.7)),
            preview: None,
            saturation_release: false,
            actor_input_scale: vec![],
            identifier_input_scale: vec![],
            delay_compensation: true,
            actuator_delay_steps: 0,
            delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
        },
    }
}

fn mimo() -> Scenario {
    let dt_s = 0.001;
    Scenario {
        name: "mimo".into(),
        description: "Nonlinear MIMO benchmark (paper IV-B): 2 states, 2 inputs".into(),
        plant: PlantModel::Mimo,
        // x_d = [sin t, cos t]
        reference: ReferenceSpec::new(vec![
            SignalSpec::sin(1.0, 1.0, 0.0),
            SignalSpec::sin(1.0, 1.0, HALF_PI),
        ]),
        x0: vec![0.5, 0.5],
        dt_s,
        duration_s: 30.0,
        state_bound: 1e3,
        controller: AicConfig {
            n_x: 2,
            n_u: 2,
            actor_hidden: 64,
            identifier_hidden: 2,
            dt_s,
            a_c: vec![-2.3, -2.3],
            q: vec![0.5, 1.0],
            r: vec![5e-3, 5e-3],
            gamma_s: 1.0,
            gamma_c: 1.0,
            eta_actor_w: 107.0,
            eta_actor_v: 0.874,
            eta_identifier_w: 56.8,
            eta_identifier_v: 0.0612,
            eta_critic: 1e-3,
            rho: 0.0702,
            init_actor_w: 0.245,
            init_actor_v: 0.807,
            init_identifier_w: 0.0337,
            init_identifier_v: 0.83,
            init_critic_diag: vec![15.6, 52.3],
            actor_normalized: true,
            identifier_origin: vec![],
            actor_bias: true,
            identifier_bias: true,
            u_max: Some(UMax::One(421.0)),
            preview: None,
            saturation_release: false,
            actor_input_scale: vec![],
            identifier_input_scale: vec![],
            delay_compensation: true,
            actuator_delay_steps: 0,
            delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
        },
    }
}

/// The VSM preset's machine.
pub fn vsm_params() -> VsmParams {
    VsmParams::default()
}

fn vsm() -> Scenario {
    vsm_with(vsm_params())
}

/// The VSM preset on another machine: the reference and the initial state
/// are that machine's operating point, the controller stays the preset's.
fn vsm_with(params: VsmParams) -> Scenario {
    let dt_s = 0.001;
    let op = params.operating_point();
    Scenario {
        name: "vsm".into(),
        description: "Virtual synchronous machine, power step beyond P_max at t = 0 (paper IV-D)"
            .into(),
        plant: PlantModel::Vsm(params),
        reference: ReferenceSpec::new(vec![
            SignalSpec::constant(op[0]),
            SignalSpec::constant(op[1]),
        ]),
        x0: op.to_vec(),
        dt_s,
        duration_s: 10.0,
        state_bound: 1e4,
        controller: AicConfig {
            n_x: 2,
            n_u: 1,
            actor_hidden: 8,
            identifier_hidden: 8,
            dt_s,
            a_c: vec![-0.591, -0.591],
            q: vec![1.0, 1.0],
            r: vec![1e-3],
            gamma_s: 1.0,
            gamma_c: 1.0,
            eta_actor_w: 77.5,
            eta_actor_v: 2.76,
            eta_identifier_w: 16.5,
            eta_identifier_v: 5.48,
            eta_critic: 0.0,
            rho: 5.76e-4,
            init_actor_w: 0.0391,
            init_actor_v: 0.0584,
            init_identifier_w: 0.146,
            init_identifier_v: 1.32,
            init_critic_diag: vec![3.31, 4.53],
            actor_normalized: true,
            identifier_origin: vec![0.0, op[1]],
            actor_bias: true,
            identifier_bias: true,
            u_max: Some(UMax::One(17.4)),
            preview: None,
            saturation_release: false,
            actor_input_scale: vec![],
            identifier_input_scale: vec![],
            delay_compensation: true,
            actuator_delay_steps: 0,
            delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
        },
    }
}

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

/// Controller parameters a run may change; everything else comes from the preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ControllerOverrides {
    pub actor_hidden: Option<usize>,
    pub identifier_hidden: Option<usize>,
    pub a_c: Option<Vec<f64>>,
    pub q: Option<Vec<f64>>,
    pub r: Option<Vec<f64>>,
    pub eta_actor_w: Option<f64>,
    pub eta_actor_v: Option<f64>,
    pub eta_identifier_w: Option<f64>,
    pub eta_identifier_v: Option<f64>,
    pub eta_critic: Option<f64>,
    pub rho: Option<f64>,
    pub init_actor_w: Option<f64>,
    pub init_actor_v: Option<f64>,
    pub init_identifier_w: Option<f64>,
    pub init_identifier_v: Option<f64>,
    pub init_critic_diag: Option<Vec<f64>>,
    pub identifier_origin: Option<Vec<f64>>,
    pub actor_normalized: Option<bool>,
    pub actor_bias: Option<bool>,
    pub identifier_bias: Option<bool>,
    pub u_max: Option<UMax>,
    /// The actor's look-ahead (see `AicConfig::preview`).
    pub preview: Option<Preview>,
    pub saturation_release: Option<bool>,
    /// Per-state divisor of the actor's input (see `AicConfig::actor_input_scale`).
    pub actor_input_scale: Option<Vec<f64>>,
    /// Per-entry divisor of the identifier's input `[x; u]`.
    pub identifier_input_scale: Option<Vec<f64>>,
    pub delay_compensation: Option<bool>,
    /// The actuator delay the controller assumes; the actuator link's
    /// `delay_steps + jitter_steps / 2` when absent.
    pub actuator_delay_steps: Option<u32>,
    /// The dead time at which the command weight doubles under delay (see
    /// `AicConfig::delay_detune_s`); 0: off.
    pub delay_detune_s: Option<f64>,
}

impl ControllerOverrides {
    /// Sets every field given here in `c`.
    pub fn apply(&self, c: &mut AicConfig) {
        macro_rules! set {
            ($($f:ident),*) => {$(if let Some(v) = &self.$f { c.$f = v.clone(); })*};
        }
        set!(
            actor_hidden,
            identifier_hidden,
            a_c,
            q,
            r,
            eta_actor_w,
            eta_actor_v,
            eta_identifier_w,
            eta_identifier_v,
            eta_critic,
            rho,
            init_actor_w,
            init_actor_v,
            init_identifier_w,
            init_identifier_v,
            init_critic_diag,
            identifier_origin,
            actor_normalized,
            actor_bias,
            identifier_bias,
            delay_compensation,
            actuator_delay_steps,
            delay_detune_s,
            actor_input_scale,
            identifier_input_scale,
            saturation_release
        );
        if let Some(p) = self.preview {
            c.preview = Some(p);
        }
        if let Some(u) = &self.u_max {
            c.u_max = Some(u.clone());
        }
    }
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

    /// The links this spec asks for, each checked, with errors named
    /// `links.sensor.…` / `links.actuator.…`.
    pub fn resolve_links(&self) -> Result<NetworkLinks, SpecError> {
        for (field, p) in [("gamma_s", self.gamma_s), ("gamma_c", self.gamma_c)] {
            if !(0.0..=1.0).contains(&p) {
                return Err(FieldError::new(
                    field,
                    format!("must be in [0, 1], got {p}"),
                ));
            }
        }
        let given = self.links.clone().unwrap_or_default();
        let one = |name: &str, shorthand: (&str, f64), given: Option<LinkSpec>| match given {
            None => Ok(LinkSpec::bernoulli(shorthand.1)),
            Some(_) if shorthand.1 != 1.0 => Err(FieldError::new(
                shorthand.0,
                format!(
                    "give the {name} link either as `{}` or as `links.{name}`, not both",
                    shorthand.0
                ),
            )),
            Some(spec) => spec.validate().map(|()| spec).map_err(|e| {
                let field = format!("links.{name}.{}", e.field);
                e.at(field)
            }),
        };
        Ok(NetworkLinks {
            sensor: one("sensor", ("gamma_s", self.gamma_s), given.sensor)?,
            actuator: one("actuator", ("gamma_c", self.gamma_c), given.actuator)?,
        })
    }

    /// Checks the spec and resolves it against its scenario preset.
    pub fn resolve(&self) -> Result<ResolvedRun, SpecError> {
        let mut sc =
            scenario(&self.scenario).ok_or_else(|| unknown_scenario(&self.scenario, &[]))?;
        let links = self.resolve_links()?;
        if let Some(overrides) = &self.plant_params {
            sc = match &sc.plant {
                PlantModel::Vsm(machine) => vsm_with(overrides.apply(machine).map_err(|e| {
                    let field = format!("plant_params.{}", e.field);
                    e.at(field)
                })?),
                _ => return Err(no_plant_params(&sc.name)),
            };
        }
        self.set_run_values(&mut sc)?;
        let base = sc.controller.clone();
        self.finish(sc, links, base)
    }

    /// Checks the spec and resolves it against a model a plant advertises:
    /// the default controller for the run's values (step, reference, cost,
    /// bound), then the model's hints, then the spec's `controller`.
    pub fn resolve_model(&self, model: &ModelDescription) -> Result<ResolvedRun, SpecError> {
        model.validate().map_err(|e| {
            FieldError::new(
                "scenario",
                format!(
                    "the plant's model `{}` is invalid: {}: {}",
                    model.name, e.field, e.reason
                ),
            )
        })?;
        let links = self.resolve_links()?;
        if self.plant_params.is_some() {
            return Err(no_plant_params(&model.name));
        }
        let mut sc = Scenario {
            name: model.name.clone(),
            description: model.description.clone(),
            plant: PlantModel::Advertised {
                n_x: model.n_x,
                n_u: model.n_u,
            },
            reference: model.reference.clone(),
            x0: Vec::new(),
            dt_s: model.dt_s,
            duration_s: model.duration_s,
            state_bound: model.divergence_bound(),
            // Replaced below by the default controller of the run's own values.
            controller: crate::aic::default_controller(model),
        };
        // The initial state follows a new reference unless the model fixes it.
        let reference = self.reference.as_ref().unwrap_or(&model.reference);
        sc.x0 = model.x0.clone().unwrap_or_else(|| reference.value(0.0));
        self.set_run_values(&mut sc)?;
        let run_model = ModelDescription {
            dt_s: sc.dt_s,
            duration_s: sc.duration_s,
            reference: sc.reference.clone(),
            x0: Some(sc.x0.clone()),
            ..model.clone()
        };
        let base = run_model.controller(
            links.sensor.delivery_probability(),
            links.actuator.delivery_probability(),
        )?;
        sc.controller = base.clone();
        self.finish(sc, links, base)
    }

    /// The step, horizon, initial state and reference this spec sets on `sc`, checked.
    fn set_run_values(&self, sc: &mut Scenario) -> Result<(), SpecError> {
        if let Some(dt) = self.dt {
            if !(dt.is_finite() && dt > 0.0) {
                return Err(FieldError::new(
                    "dt",
                    format!("must be a number of seconds > 0, got {dt}"),
                ));
            }
            if dt > 1.0 {
                return Err(FieldError::new("dt", format!("must be ≤ 1 s, got {dt}")));
            }
            sc.dt_s = dt;
        }
        if let Some(d) = self.duration {
            if !(d.is_finite() && d > 0.0) {
                return Err(FieldError::new(
                    "duration",
                    format!("must be a number of seconds > 0, got {d}"),
                ));
            }
            sc.duration_s = d;
        }
        let n_x = sc.plant.n_x();
        if let Some(reference) = &self.reference {
            if reference.n_x() != n_x {
                return Err(FieldError::new(
                    "reference",
                    format!(
                        "needs one signal per state ({n_x}), got {}",
                        reference.n_x()
                    ),
                ));
            }
            if !reference.is_finite() {
                return Err(FieldError::new("reference", "entries must be finite"));
            }
            sc.reference = reference.clone();
        }
        if let Some(x0) = &self.x0 {
            if x0.len() != n_x {
                return Err(FieldError::new(
                    "x0",
                    format!("needs {n_x} entries, got {}", x0.len()),
                ));
            }
            if let Some(bad) = x0.iter().position(|x| !x.is_finite()) {
                return Err(FieldError::new(
                    format!("x0[{bad}]"),
                    format!("must be finite, got {}", x0[bad]),
                ));
            }
            sc.x0 = x0.clone();
        }
        Ok(())
    }

    /// The run of `sc` with `base` as its controller before the links and
    /// the spec's overrides act on it.
    fn finish(
        &self,
        sc: Scenario,
        links: NetworkLinks,
        base: AicConfig,
    ) -> Result<ResolvedRun, SpecError> {
        let steps = (sc.duration_s / sc.dt_s).round();
        if steps < 1.0 || steps > MAX_STEPS as f64 {
            return Err(FieldError::new(
                "duration",
                format!(
                    "gives {steps} steps of dt = {} s; allowed 1..={MAX_STEPS}",
                    sc.dt_s
                ),
            ));
        }
        let mut controller = base;
        controller.dt_s = sc.dt_s;
        controller.gamma_s = links.sensor.delivery_probability();
        controller.gamma_c = links.actuator.delivery_probability();
        controller.actuator_delay_steps =
            links.actuator.delay_steps() + links.actuator.jitter_steps() / 2;
        if let Some(o) = &self.controller {
            o.apply(&mut controller);
        }
        controller
            .validate()
            .map_err(|e| FieldError::new(format!("controller.{}", e.field), e.reason))?;
        if controller.n_x != sc.plant.n_x() || controller.n_u != sc.plant.n_u() {
            return Err(FieldError::new(
                "controller",
                "dimensions do not match the plant",
            ));
        }
        Ok(ResolvedRun {
            spec: self.clone(),
            links,
            steps: steps as usize,
            controller,
            scenario: sc,
        })
    }

    /// Resolves against a preset, or else against the model of that name among `models`.
    pub fn resolve_among(&self, models: &[ModelDescription]) -> Result<ResolvedRun, SpecError> {
        if scenario(&self.scenario).is_some() {
            return self.resolve();
        }
        match models.iter().find(|m| m.name == self.scenario) {
            Some(model) => self.resolve_model(model),
            None => Err(unknown_scenario(
                &self.scenario,
                &models.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(),
            )),
        }
    }
}

/// The error of a scenario that is neither a preset nor among `advertised`.
pub fn unknown_scenario(name: &str, advertised: &[&str]) -> FieldError {
    let mut known: Vec<&str> = SCENARIO_NAMES.to_vec();
    for m in advertised {
        if !known.contains(m) {
            known.push(m);
        }
    }
    FieldError::new(
        "scenario",
        format!("unknown scenario `{name}` (known: {})", known.join(", ")),
    )
}

fn no_plant_params(model: &str) -> FieldError {
    FieldError::new(
        "plant_params",
        format!("model `{model}` has no parameters a run may set (only `vsm` has)"),
    )
}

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
    pub controller: AicConfig,
}

/// A checked run: the spec, its scenario with the run's step and horizon, and
/// the exact controller configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedRun {
    pub spec: RunSpec,
    pub links: NetworkLinks,
    pub scenario: Scenario,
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
    fn presets_are_valid_and_start_away_from_the_reference() {
        for sc in all_scenarios() {
            let run = RunSpec::new(&sc.name, 0.8, 0.7, 1).resolve().unwrap();
            assert_eq!(run.steps, (sc.duration_s / sc.dt_s).round() as usize);
            assert_eq!(run.controller.gamma_c, 0.7);
            let xd0 = sc.reference.value(0.0);
            let err: f64 = sc
                .x0
                .iter()
                .zip(&xd0)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            if sc.name != "vsm" {
                assert!(err >= 0.5, "{}: initial error {err}", sc.name);
            }
        }
    }

    #[test]
    fn paper_network_sizes() {
        let s = scenario("simo").unwrap().controller;
        assert_eq!(
            (
                s.actor_hidden,
                s.identifier_hidden,
                crate::aic::critic::basis_len(s.n_x)
            ),
            (8, 8, 3)
        );
        let m = scenario("mimo").unwrap().controller;
        assert_eq!(
            (
                m.actor_hidden,
                m.identifier_hidden,
                crate::aic::critic::basis_len(m.n_x)
            ),
            (64, 2, 3)
        );
    }

    #[test]
    fn bad_specs_name_the_field() {
        let cases: [(&str, &str); 6] = [
            (r#"{"scenario":"nope"}"#, "scenario"),
            (r#"{"scenario":"simo","gamma_s":1.5}"#, "gamma_s"),
            (r#"{"scenario":"simo","gamma_c":-0.1}"#, "gamma_c"),
            (r#"{"scenario":"simo","dt":0}"#, "dt"),
            (r#"{"scenario":"simo","duration":1e12}"#, "duration"),
            (
                r#"{"scenario":"simo","controller":{"a_c":[1.0,-1.0]}}"#,
                "controller.a_c",
            ),
        ];
        for (json, field) in cases {
            let spec: RunSpec = serde_json::from_str(json).unwrap();
            let err = spec.resolve().unwrap_err();
            assert_eq!(err.field, field, "{json}: {err}");
        }
        assert!(serde_json::from_str::<RunSpec>(r#"{"scenario":"simo","gama_s":1}"#).is_err());
    }

    #[test]
    fn links_resolve_into_the_controller_and_bad_ones_name_their_field() {
        let spec: RunSpec = serde_json::from_str(
            r#"{"scenario": "mimo", "links": {
                "sensor": {"model": "gilbert_elliott", "p_gb": 0.05, "p_bg": 0.2,
                           "loss_good": 0.0, "loss_bad": 1.0},
                "actuator": {"model": "bernoulli", "gamma": 0.8, "delay_steps": 20, "jitter_steps": 5}}}"#,
        )
        .unwrap();
        let run = spec.resolve().unwrap();
        assert!((run.controller.gamma_s - 0.8).abs() < 1e-12);
        assert_eq!(run.controller.gamma_c, 0.8);
        assert_eq!(run.controller.actuator_delay_steps, 22);
        assert!(run.controller.delay_compensation);
        // The shorthand is the Bernoulli link without delay.
        let plain = RunSpec::new("simo", 0.8, 0.7, 0).resolve().unwrap();
        assert_eq!(plain.links, NetworkLinks::bernoulli(0.8, 0.7));
        let cases: [(&str, &str); 5] = [
            (
                r#"{"scenario":"simo","links":{"sensor":{"model":"bernoulli","gamma":1.5}}}"#,
                "links.sensor.gamma",
            ),
            (
                r#"{"scenario":"simo","links":{"actuator":{"model":"delay","delay_steps":5000}}}"#,
                "links.actuator.delay_steps",
            ),
            (
                r#"{"scenario":"simo","links":{"sensor":{"model":"gilbert_elliott","p_gb":-1,"p_bg":0.2,"loss_good":0,"loss_bad":1}}}"#,
                "links.sensor.p_gb",
            ),
            (
                r#"{"scenario":"simo","gamma_s":0.8,"links":{"sensor":{"model":"delay","delay_steps":5}}}"#,
                "gamma_s",
            ),
            (
                r#"{"scenario":"simo","controller":{"actuator_delay_steps":5000}}"#,
                "controller.actuator_delay_steps",
            ),
        ];
        for (json, field) in cases {
            let spec: RunSpec = serde_json::from_str(json).unwrap();
            let err = spec.resolve().unwrap_err();
            assert_eq!(err.field, field, "{json}: {err}");
        }
        assert!(serde_json::from_str::<RunSpec>(
            r#"{"scenario":"simo","links":{"sensor":{"model":"bernoulli","gamma":1,"gama":1}}}"#
        )
        .is_err());
        // Only an object: not the array of its fields serde would take.
        assert!(
            serde_json::from_str::<RunSpec>(r#"{"scenario":"simo","links":[null,null]}"#).is_err()
        );
        assert!(serde_json::from_str::<RunSpec>(r#"{"scenario":"simo","links":null}"#).is_ok());
    }

    #[test]
    fn x0_reference_and_the_machine_can_be_set_per_run() {
        let spec: RunSpec = serde_json::from_str(
            r#"{"scenario": "simo", "x0": [0.1, -0.2],
                "reference": [{"constant": 0.5}, {"sinusoids": [{"amplitude": 2, "omega_rad_s": 3}]}]}"#,
        )
        .unwrap();
        let run = spec.resolve().unwrap();
        assert_eq!(run.scenario.x0, vec![0.1, -0.2]);
        assert_eq!(run.scenario.reference.value(0.0), vec![0.5, 0.0]);
        let p = run.parameters();
        assert_eq!(
            (p.x0.clone(), p.reference.clone()),
            (run.scenario.x0.clone(), run.scenario.reference.clone())
        );
        assert_eq!(p.plant_params, None);
        // Everything else stays the preset's.
        let preset = RunSpec::new("simo", 1.0, 1.0, 0).resolve().unwrap();
        assert_eq!(run.controller, preset.controller);
        assert_eq!(run.steps, preset.steps);

        // A heavier, weaker machine: its operating point moves, and with it
        // the default reference and initial state.
        let spec: RunSpec = serde_json::from_str(
            r#"{"scenario": "vsm", "plant_params": {"h": 0.8, "x_eq": 0.6, "p_m_before": 0.9, "p_m": 2.0, "step_time_s": 1.5}}"#,
        )
        .unwrap();
        let run = spec.resolve().unwrap();
        let PlantModel::Vsm(machine) = &run.scenario.plant else {
            panic!("not a VSM")
        };
        assert_eq!(
            (
                machine.h,
                machine.x_eq,
                machine.p_m_before,
                machine.p_m_after,
                machine.step_time_s
            ),
            (0.8, 0.6, 0.9, 2.0, 1.5)
        );
        assert_eq!(machine.d_p, vsm_params().d_p);
        let delta_0 = (0.9f64 / (1.0 / 0.6)).asin();
        assert_eq!(run.scenario.x0, vec![delta_0, 50.0]);
        assert_eq!(run.scenario.reference.value(3.0), vec![delta_0, 50.0]);
        assert_eq!(run.parameters().plant_params.as_ref(), Some(machine));
        assert_eq!(
            run.controller,
            RunSpec::new("vsm", 1.0, 1.0, 0)
                .resolve()
                .unwrap()
                .controller
        );
    }

    #[test]
    fn bad_run_values_name_their_field() {
        let cases: [(&str, &str); 9] = [
            (r#"{"scenario":"simo","x0":[1.0]}"#, "x0"),
            (r#"{"scenario":"mimo","x0":[1.0, 2.0, 3.0]}"#, "x0"),
            (
                r#"{"scenario":"simo","reference":[{"constant":1}]}"#,
                "reference",
            ),
            (
                r#"{"scenario":"simo","reference":[{"constant":1},{"sinusoids":[{"amplitude":1e309,"omega_rad_s":1}]}]}"#,
                "reference",
            ),
            (
                r#"{"scenario":"simo","plant_params":{"h":1}}"#,
                "plant_params",
            ),
            (
                r#"{"scenario":"vsm","plant_params":{"h":0}}"#,
                "plant_params.h",
            ),
            (
                r#"{"scenario":"vsm","plant_params":{"x_eq":-1}}"#,
                "plant_params.x_eq",
            ),
            (
                r#"{"scenario":"vsm","plant_params":{"p_m_before":5}}"#,
                "plant_params.p_m_before",
            ),
            (
                r#"{"scenario":"vsm","plant_params":{"step_time_s":-1}}"#,
                "plant_params.step_time_s",
            ),
        ];
        for (json, field) in cases {
            let spec: RunSpec = match serde_json::from_str(json) {
                Ok(s) => s,
                // 1e309 is not an f64: serde refuses it, which is a refusal too.
                Err(_) if json.contains("1e309") => continue,
                Err(e) => panic!("{json}: {e}"),
            };
            let err = spec.resolve().unwrap_err();
            assert_eq!(err.field, field, "{json}: {err}");
        }
        let mut spec = RunSpec::new("simo", 1.0, 1.0, 0);
        spec.x0 = Some(vec![0.0, f64::NAN]);
        assert_eq!(spec.resolve().unwrap_err().field, "x0[1]");
        assert!(serde_json::from_str::<RunSpec>(
            r#"{"scenario":"vsm","plant_params":{"inertia":1}}"#
        )
        .is_err());
    }

    /// A model as a plant of a new system would advertise it.
    fn advertised() -> ModelDescription {
        ModelDescription {
            name: "tank".into(),
            description: "a tank".into(),
            n_x: 2,
            n_u: 1,
            dt_s: 0.01,
            duration_s: 5.0,
            reference: ReferenceSpec::new(vec![
                SignalSpec::constant(1.0).plus_sin(0.2, 0.5, 0.0),
                SignalSpec::constant(0.5),
            ]),
            q: vec![1.0, 0.5],
            r: vec![1e-3],
            x0: None,
            u_max: Some(UMax::One(4.0)),
            state_bound: None,
            controller: Some(ControllerOverrides {
                rho: Some(0.5),
                eta_critic: Some(0.25),
                ..Default::default()
            }),
        }
    }

    #[test]
    fn a_model_resolves_to_the_default_controller_then_its_hints_then_the_spec() {
        let model = advertised();
        let mut spec = RunSpec::new("tank", 0.8, 0.7, 3);
        spec.controller = Some(ControllerOverrides {
            eta_critic: Some(0.125),
            ..Default::default()
        });
        let run = spec.resolve_model(&model).unwrap();
        let default = crate::aic::default_controller(&model);
        assert_eq!(run.controller.actor_hidden, default.actor_hidden);
        assert_eq!(run.controller.rho, 0.5, "the model's hint");
        assert_eq!(run.controller.eta_critic, 0.125, "the spec over the hint");
        assert_eq!((run.controller.gamma_s, run.controller.gamma_c), (0.8, 0.7));
        assert_eq!(run.steps, 500);
        assert_eq!(
            run.scenario.plant,
            PlantModel::Advertised { n_x: 2, n_u: 1 }
        );
        assert_eq!(run.scenario.x0, vec![1.0, 0.5], "the reference at t = 0");
        assert_eq!(run.scenario.state_bound, 1.2e3);
        // A new reference moves the default initial state and the
        // controller's scales with it.
        spec.reference = Some(ReferenceSpec::new(vec![
            SignalSpec::constant(3.0).plus_sin(1.0, 2.0, 0.0),
            SignalSpec::constant(2.0),
        ]));
        spec.dt = Some(0.005);
        let moved = spec.resolve_model(&model).unwrap();
        assert_eq!(moved.scenario.x0, vec![3.0, 2.0]);
        assert_eq!(moved.steps, 1000);
        assert_ne!(moved.controller, run.controller);
        // The default controller of a preset's description is not the preset.
        assert_ne!(
            RunSpec::new("x", 1.0, 1.0, 0)
                .resolve_model(&ModelDescription {
                    name: "x".into(),
                    ..ModelDescription::of_scenario(&scenario("simo").unwrap())
                })
                .unwrap()
                .controller,
            RunSpec::new("simo", 1.0, 1.0, 0)
                .resolve()
                .unwrap()
                .controller
        );
    }

    #[test]
    fn a_bad_model_or_a_bad_spec_of_it_names_the_field() {
        let mut bad = advertised();
        bad.q = vec![1.0];
        let err = RunSpec::new("tank", 1.0, 1.0, 0)
            .resolve_model(&bad)
            .unwrap_err();
        assert_eq!(err.field, "scenario");
        assert!(err.reason.contains("q: needs 2 entries"), "{err}");
        let mut spec = RunSpec::new("tank", 1.0, 1.0, 0);
        spec.plant_params = Some(Default::default());
        assert_eq!(
            spec.resolve_model(&advertised()).unwrap_err().field,
            "plant_params"
        );
        let mut spec = RunSpec::new("tank", 1.0, 1.0, 0);
        spec.x0 = Some(vec![1.0]);
        assert_eq!(spec.resolve_model(&advertised()).unwrap_err().field, "x0");
        let mut hinted = advertised();
        hinted.controller = Some(ControllerOverrides {
            a_c: Some(vec![1.0, 1.0]),
            ..Default::default()
        });
        let err = RunSpec::new("tank", 1.0, 1.0, 0)
            .resolve_model(&hinted)
            .unwrap_err();
        assert_eq!(err.field, "controller.a_c");
        let err = RunSpec::new("nope", 1.0, 1.0, 0)
            .resolve_among(&[advertised()])
            .unwrap_err();
        assert_eq!(err.field, "scenario");
        assert!(err.reason.contains("simo, mimo, vsm, tank"), "{err}");
        assert!(RunSpec::new("tank", 1.0, 1.0, 0)
            .resolve_among(&[advertised()])
            .is_ok());
    }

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

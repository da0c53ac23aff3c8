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
use crate::plants::{Plant, PlantModel, VsmParams};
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
        },
    }
}

/// The VSM preset's machine.
pub fn vsm_params() -> VsmParams {
    VsmParams::default()
}

fn vsm() -> Scenario {
    let dt_s = 0.001;
    let params = vsm_params();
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
        let mut sc = scenario(&self.scenario).ok_or_else(|| {
            FieldError::new(
                "scenario",
                format!(
                    "unknown scenario `{}` (known: {})",
                    self.scenario,
                    SCENARIO_NAMES.join(", ")
                ),
            )
        })?;
        let links = self.resolve_links()?;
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
        let mut controller = sc.controller.clone();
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
}

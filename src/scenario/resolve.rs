//! The one place a run spec is resolved: against its preset, against a
//! model a plant advertises (the default controller of the run's values,
//! then the model's hints, then the spec's overrides), among a list of
//! advertised models, or in a plant catalog (which also picks the plant).
//! Every path ends in the same checks (`RunSpec::finish`), so the
//! controller and the plant side resolve a spec to the same values.

use std::sync::Arc;

use super::presets::{scenario, vsm_with, Scenario, SCENARIO_NAMES};
use super::resolved::{ResolvedRun, SpecError};
use super::spec::{NetworkLinks, RunSpec, MAX_STEPS};
use crate::aic::AicConfig;
use crate::control::{ControllerKind, KindName};
use crate::error::FieldError;
use crate::link::LinkSpec;
use crate::model::catalog::PlantCatalog;
use crate::model::ModelDescription;
use crate::plants::{Plant, PlantModel};

impl RunSpec {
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
        let sensor = one("sensor", ("gamma_s", self.gamma_s), given.sensor)?;
        if !sensor.on_loss().is_zero() {
            return Err(FieldError::new(
                "links.sensor.on_loss",
                "only the actuator link has `on_loss` (what the controller does \
                 with a lost sample is the controller's choice: `controller.kind`)",
            ));
        }
        Ok(NetworkLinks {
            sensor,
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
            controller: crate::aic::default_controller(&model.controller_inputs()),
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
        controller.actuator_delay_steps = assumed_actuator_delay_steps(&links.actuator);
        if controller.detune_with_fresh_share {
            controller.delay_detune_s /= unmodelled_fresh_share(&links.actuator);
        }
        let kind = self
            .controller
            .as_ref()
            .and_then(|o| o.kind.clone())
            .unwrap_or_default();
        if let Some(o) = &self.controller {
            if let (false, Some(field)) = (kind.is_aic(), o.first_aic_only_field()) {
                let takes = match kind {
                    KindName::Built(_) => "(its gains follow from them)",
                    KindName::Served(_) => "(a controller service serves it and is told those)",
                };
                return Err(FieldError::new(
                    format!("controller.{field}"),
                    format!(
                        "is a parameter of AIC; `{kind}` takes only `q`, `r` and `u_max` {takes}"
                    ),
                ));
            }
            o.apply(&mut controller);
        }
        if kind == KindName::Built(ControllerKind::VsmDroop)
            && !matches!(sc.plant, PlantModel::Vsm(_))
        {
            return Err(FieldError::new(
                "controller.kind",
                format!("`vsm_droop` is the VSM's law; `{}` is not a vsm", sc.name),
            ));
        }
        controller.hold_on_loss = kind == KindName::Built(ControllerKind::AicHold);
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
            kind,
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

/// The actuator delay delay compensation assumes (docs/networks.md,
/// "Jitter"): the plant applies a command only in a step where a fresh one
/// arrives, and the commands that arrive fresh are mostly those that drew
/// little jitter, so the delay the controller rolls its commands through is
/// the link's fixed delay plus the mean jitter of the fresh commands
/// ([`LinkSpec::fresh_delivery`]), not of all of them (`J/2`). Without
/// jitter it is the fixed delay, as before.
fn assumed_actuator_delay_steps(actuator: &LinkSpec) -> u32 {
    let jitter = match actuator.jitter_steps() {
        0 => 0,
        _ => actuator.fresh_delivery().mean_jitter_steps.round() as u32,
    };
    actuator.delay_steps() + jitter
}

/// The share of steps in which a fresh command reaches the plant, over the
/// share the controller's `γ̄_c` already models (the loss): 1 without
/// jitter. With jitter the plant applies nothing in the other steps, the
/// identifier learns a loop gain this much smaller, and the controller's
/// bandwidth drops with it; dividing `delay_detune_s` by it gives back the
/// bandwidth the dead-time detune allows (docs/networks.md, "Jitter").
fn unmodelled_fresh_share(actuator: &LinkSpec) -> f64 {
    let gamma = actuator.delivery_probability();
    let share = actuator.fresh_delivery().share;
    match actuator.jitter_steps() {
        0 => 1.0,
        _ if gamma > 0.0 && share > 0.0 => share / gamma,
        _ => 1.0,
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

impl PlantCatalog {
    /// The run a spec asks for, with the plant that simulates it; the
    /// error names the field (`scenario` with the known names for a model
    /// this catalog does not hold).
    pub fn resolve(&self, spec: &RunSpec) -> Result<(ResolvedRun, Arc<dyn Plant>), FieldError> {
        if self.serves_presets() && scenario(&spec.scenario).is_some() {
            let run = spec.resolve()?;
            let plant = run
                .scenario
                .plant
                .shared_simulator()
                .expect("a preset has a built-in plant");
            return Ok((run, plant));
        }
        match self.entry(&spec.scenario) {
            Some(entry) => Ok((spec.resolve_model(&entry.model)?, entry.plant.clone())),
            None => {
                let names = self.entry_names();
                Err(match self.serves_presets() {
                    true => unknown_scenario(&spec.scenario, &names),
                    false => FieldError::new(
                        "scenario",
                        format!(
                            "unknown scenario `{}` (known here: {})",
                            spec.scenario,
                            names.join(", ")
                        ),
                    ),
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aic::UMax;
    use crate::reference::{ReferenceSpec, SignalSpec};
    use crate::scenario::{vsm_params, ControllerOverrides};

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
    fn a_kind_no_built_in_law_has_is_a_served_one_and_takes_no_aic_parameter() {
        let spec: RunSpec =
            serde_json::from_str(r#"{"scenario":"simo","controller":{"kind":"my_mpc"}}"#).unwrap();
        let run = spec.resolve().unwrap();
        assert_eq!(run.kind, KindName::Served("my_mpc".into()));
        assert_eq!(
            serde_json::to_value(run.values()).unwrap()["controller_kind"],
            "my_mpc"
        );
        let built: RunSpec =
            serde_json::from_str(r#"{"scenario":"simo","controller":{"kind":"pid"}}"#).unwrap();
        assert_eq!(built.resolve().unwrap().kind, ControllerKind::Pid.into());
        // It runs only where a controller service serves it.
        let err = crate::sim::simulate(&run).err().unwrap().to_string();
        assert!(
            err.contains("controller.kind") && err.contains("over the bus"),
            "{err}"
        );
        let spec: RunSpec =
            serde_json::from_str(r#"{"scenario":"simo","controller":{"kind":"my_mpc","rho":0.5}}"#)
                .unwrap();
        let err = spec.resolve().unwrap_err();
        assert_eq!(err.field, "controller.rho", "{err}");
        assert!(err.reason.contains("controller service"), "{err}");
        // A name that cannot be a key chunk is refused where it is read.
        for bad in ["a/b", "", "my mpc", "k*"] {
            let json = format!(r#"{{"scenario":"simo","controller":{{"kind":"{bad}"}}}}"#);
            let err = serde_json::from_str::<RunSpec>(&json)
                .unwrap_err()
                .to_string();
            assert!(err.contains("controller kind"), "{bad}: {err}");
        }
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
        assert_eq!(run.controller.actuator_delay_steps, 21);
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
    fn the_assumed_actuator_delay_is_the_fixed_delay_plus_the_fresh_commands_jitter() {
        let delay = |delay_steps, jitter_steps| LinkSpec::Delay {
            on_loss: Default::default(),
            delay_steps,
            jitter_steps,
        };
        // Without jitter, the fixed delay; with it, d + the mean jitter of the
        // fresh commands (0.59, 1.86, 3.28 steps), not d + J/2.
        for (link, want) in [
            (delay(20, 0), 20),
            (delay(5, 2), 6),
            (delay(20, 10), 22),
            (delay(50, 25), 53),
        ] {
            assert_eq!(assumed_actuator_delay_steps(&link), want, "{link:?}");
            let spec = RunSpec::new("simo", 1.0, 1.0, 0).with_links(NetworkLinks {
                sensor: LinkSpec::bernoulli(1.0),
                actuator: link,
            });
            assert_eq!(
                spec.resolve().unwrap().controller.actuator_delay_steps,
                want
            );
        }
    }

    #[test]
    fn a_preset_that_opts_in_detunes_less_by_the_share_of_fresh_commands() {
        let run = |scenario: &str, actuator: LinkSpec| {
            RunSpec::new(scenario, 1.0, 1.0, 0)
                .with_links(NetworkLinks {
                    sensor: LinkSpec::bernoulli(1.0),
                    actuator,
                })
                .resolve()
                .unwrap()
                .controller
        };
        let jittered = LinkSpec::Delay {
            on_loss: Default::default(),
            delay_steps: 50,
            jitter_steps: 25,
        };
        let tau = crate::aic::DEFAULT_DELAY_DETUNE_S;
        let share = jittered.fresh_delivery().share;
        assert!((share - 0.2337).abs() < 1e-4, "{share}");
        for scenario in ["simo", "mimo"] {
            assert!((run(scenario, jittered).delay_detune_s - tau / share).abs() < 1e-15);
            // Without jitter, or with a loss the controller is told of, as before.
            let plain = LinkSpec::Bernoulli {
                on_loss: Default::default(),
                gamma: 0.7,
                delay_steps: 20,
                jitter_steps: 0,
            };
            assert_eq!(run(scenario, plain).delay_detune_s, tau);
        }
        assert_eq!(run("vsm", jittered).delay_detune_s, tau);
        // A lossy jittered link: only the share the loss does not explain.
        let lossy = LinkSpec::Bernoulli {
            on_loss: Default::default(),
            gamma: 0.8,
            delay_steps: 20,
            jitter_steps: 10,
        };
        let unexplained = lossy.fresh_delivery().share / 0.8;
        assert!((run("mimo", lossy).delay_detune_s - tau / unexplained).abs() < 1e-15);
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
        let default = crate::aic::default_controller(&model.controller_inputs());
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
}

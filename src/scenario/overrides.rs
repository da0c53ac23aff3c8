//! The controller parameters a run (or a model's hints) may change over the
//! preset or the default controller: one partial [`AicConfig`]. It sits
//! apart from the run spec because a model's description carries it too,
//! and the model sits below the spec's resolution.

use serde::{Deserialize, Serialize};

use crate::aic::{AicConfig, Preview, UMax};
use crate::control::KindName;

/// Controller parameters a run may change; everything else comes from the preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ControllerOverrides {
    /// Which controller runs: `aic` when absent; a name no built-in law has
    /// goes to the controller service on the bus that offers it. The
    /// baselines (and served kinds) take only `q`, `r` and `u_max` of the
    /// fields below (the built-in ones' gains follow from them by the rule
    /// each documents); the rest are AIC's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<KindName>,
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
    /// `delay_steps` plus the mean jitter of the commands that arrive fresh
    /// when absent (`LinkSpec::fresh_delivery`).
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

    /// The first field set here that only AIC has (anything but `kind`,
    /// `q`, `r` and `u_max`), for refusing it on a baseline.
    pub fn first_aic_only_field(&self) -> Option<String> {
        let shared = ["kind", "q", "r", "u_max"];
        match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(fields)) => fields
                .into_iter()
                .find(|(name, value)| !value.is_null() && !shared.contains(&name.as_str()))
                .map(|(name, _)| name),
            _ => None,
        }
    }
}

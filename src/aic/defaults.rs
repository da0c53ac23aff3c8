//! The default controller: one rule that maps what a model advertises
//! ([`ControllerInputs`]: dimensions, `dt_s`, `Q`, `R`, `u_max`, the
//! reference's scales — plain numbers, which a model description gives) to
//! a full [`AicConfig`], with no per-plant tuning. It never reads the
//! plant's `f` or `g`, nor its name.
//!
//! What maps to what (the README's "The default controller" has the table):
//! - units: the identifier models the dynamics around the reference's
//!   centre (`identifier_origin`), and both networks see their inputs divided
//!   by their scale (errors and states by the reference's amplitude), so the
//!   sigmoids work near their linear range for any units. Commands start at
//!   a third of `u_max` and from then on follow 1.5×
//!   the RMS of the commands issued, over one second
//!   ([`super::AicConfig::command_scale_tracking_s`]): what a plant needs is
//!   `g⁻¹(ẋ_d − f)`, which neither the bound nor the reference tells;
//! - time: `A_c` comes from the reference's fastest frequency; the preview
//!   horizon from the reference (`0.1 / ω_ref`, at most 1 s) and from what the
//!   identifier learns of the plant, at most a hundredth of a radian of its
//!   linearisation's fastest mode ([`super::Preview::plant_cycles`]): a look-ahead
//!   longer than the plant's own motion predicts nothing its explicit Euler
//!   steps can follow; learning rates are per second (the controller
//!   multiplies them by `dt_s` where its updates are time derivatives);
//! - cost: `Q`, `R` as advertised; the critic starts at `V̂(e) = Σ q_j e_j² T`
//!   with `T` the preview horizon (the cost a constant error accrues over it)
//!   and from then on is the LQR value `eᵀPe` of the identifier's
//!   linearisation (a Riccati recursion at one second of pseudo-time per
//!   second, [`super::Preview::riccati_rate`]): its cross terms give a state
//!   that no input drives directly (a position) the feedback through the
//!   states that drive it, which a diagonal critic does not; the preview
//!   (`T = 0.1 / ω_ref`, at most 1 s)
//!   then prices the terminal error only, so the command it settles on holds
//!   the reference's feedforward instead of trading it against `R`;
//! - sizes: hidden layers grow with `n_x` and `n_u`;
//! - the actor takes the normalised (Gauss-Newton) step, which makes its
//!   learning rate independent of the input gain and of `R`; the
//!   identifier's hidden layer learns slower than its output layer
//!   (`η_v = 0.3`, `η_w = 10` per second), so that its features, and with
//!   them `ĝ`, do not drift while the output layer fits the dynamics.

use super::{AicConfig, Preview, UMax};
use crate::reference::ReferenceSpec;

/// What the rule reads of a model: its dimensions, step, cost, actuator
/// bound and the reference's scale per state. Plain numbers, so that the
/// controller core knows nothing of how a model is described.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerInputs {
    pub n_x: usize,
    pub n_u: usize,
    /// The control period, seconds.
    pub dt_s: f64,
    /// Diagonal of `Q` (`n_x` entries).
    pub q: Vec<f64>,
    /// Diagonal of `R` (`n_u` entries).
    pub r: Vec<f64>,
    pub u_max: Option<UMax>,
    /// One per state ([`reference_scale`] of the reference).
    pub scales: Vec<SignalScale>,
}

/// The reference's scale per state: where it is centred, how far it swings,
/// and how fast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalScale {
    pub centre: f64,
    /// `Σ |amplitude|` of its sinusoids.
    pub amplitude: f64,
    /// Its fastest sinusoid's frequency (rad/s; 0 for a constant).
    pub omega_rad_s: f64,
}

/// The scale of every state's reference.
pub fn reference_scale(reference: &ReferenceSpec) -> Vec<SignalScale> {
    reference
        .states
        .iter()
        .map(|s| SignalScale {
            centre: s.constant,
            amplitude: s.sinusoids.iter().map(|w| w.amplitude.abs()).sum(),
            omega_rad_s: s
                .sinusoids
                .iter()
                .filter(|w| w.amplitude != 0.0)
                .map(|w| w.omega_rad_s.abs())
                .fold(0.0, f64::max),
        })
        .collect()
}

/// The constants of the rule. [`DefaultRule::STANDARD`] is the default
/// controller; the fields are public so that an experiment can vary the rule
/// (never per plant).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DefaultRule {
    /// Actor hidden units per input.
    pub actor_hidden_per_input: usize,
    /// Identifier hidden units per state.
    pub identifier_hidden_per_state: usize,
    /// `A_c = −a_c_per_omega · ω_ref` (at least `a_c_min`).
    pub a_c_per_omega: f64,
    pub a_c_min: f64,
    /// Preview horizon `T = preview_cycles / ω_ref`, at most `preview_max_s`.
    pub preview_cycles: f64,
    pub preview_max_s: f64,
    /// The identifier's command scale starts at
    /// `s_u = min(u_scale_fraction · u_max, u_scale_per_rate · max_j a_j ω_j)`,
    /// `a_j ω_j` the fastest rate of state `j`'s reference (0: no such bound),
    /// and then follows the commands ([`Self::command_scale_tracking_s`]).
    pub u_scale_fraction: f64,
    pub u_scale_per_rate: f64,
    /// [`super::AicConfig::command_scale_tracking_s`]: from there on the
    /// command scale follows the commands' RMS over this time constant (0:
    /// the starting scale throughout).
    pub command_scale_tracking_s: f64,
    /// Euler steps of the preview.
    pub preview_steps: usize,
    /// [`super::Preview::plant_cycles`]: the horizon is at most this many
    /// radians of the identifier's fastest mode (0: the reference alone).
    pub preview_plant_cycles: f64,
    /// [`super::Preview::riccati_rate`]: the critic from the identifier's
    /// Riccati recursion (0: the fixed diagonal critic).
    pub riccati_rate: f64,
    pub eta_actor_w: f64,
    pub eta_actor_v: f64,
    pub eta_identifier_w: f64,
    pub eta_identifier_v: f64,
    pub eta_critic: f64,
    pub rho: f64,
    pub init_actor_w: f64,
    pub init_actor_v: f64,
    pub init_identifier_w: f64,
    pub init_identifier_v: f64,
    /// A state whose reference does not swing gets this fraction of the
    /// largest swing as its scale (at least `scale_floor`).
    pub flat_scale_fraction: f64,
    pub scale_floor: f64,
    /// The lowest reference frequency the rule assumes, rad/s.
    pub omega_floor: f64,
}

impl DefaultRule {
    pub const STANDARD: DefaultRule = DefaultRule {
        actor_hidden_per_input: 8,
        identifier_hidden_per_state: 4,
        a_c_per_omega: 1.0,
        a_c_min: 0.5,
        preview_cycles: 0.1,
        preview_max_s: 1.0,
        preview_steps: 4,
        preview_plant_cycles: 0.01,
        riccati_rate: 1.0,
        u_scale_fraction: 0.33,
        u_scale_per_rate: 0.0,
        command_scale_tracking_s: 1.0,
        eta_actor_w: 50.0,
        eta_actor_v: 1.0,
        eta_identifier_w: 10.0,
        eta_identifier_v: 0.3,
        eta_critic: 0.0,
        rho: 0.01,
        init_actor_w: 0.1,
        init_actor_v: 0.5,
        init_identifier_w: 0.1,
        init_identifier_v: 0.5,
        flat_scale_fraction: 0.1,
        scale_floor: 1e-3,
        omega_floor: 0.1,
    };

    /// The rule with the constants of a JSON object changed
    /// (`{"eta_actor_w": 80}`), for experiments with the rule as a whole;
    /// the error names an unknown field or a value that is not a number.
    pub fn with_json(mut self, json: &str) -> Result<Self, String> {
        let value: serde_json::Value = serde_json::from_str(json).map_err(|e| e.to_string())?;
        let fields = value
            .as_object()
            .ok_or("the rule's changes must be a JSON object")?;
        for (field, x) in fields {
            let x = x
                .as_f64()
                .ok_or_else(|| format!("`{field}`: not a number"))?;
            macro_rules! set {
                ($($f:ident),*; $($n:ident),*) => {
                    match field.as_str() {
                        $(stringify!($f) => self.$f = x,)*
                        $(stringify!($n) => self.$n = x as usize,)*
                        other => return Err(format!("unknown rule field `{other}`")),
                    }
                };
            }
            set!(a_c_per_omega, a_c_min, preview_cycles, preview_max_s, u_scale_fraction,
                u_scale_per_rate, command_scale_tracking_s, riccati_rate, preview_plant_cycles, eta_actor_w, eta_actor_v, eta_identifier_w,
                eta_identifier_v, eta_critic, rho, init_actor_w, init_actor_v, init_identifier_w,
                init_identifier_v, flat_scale_fraction, scale_floor, omega_floor;
                actor_hidden_per_input, identifier_hidden_per_state, preview_steps);
        }
        Ok(self)
    }

    /// The configuration this rule gives a model of these inputs (links
    /// fully reliable; the run sets `gamma_s`, `gamma_c`).
    pub fn controller(&self, inputs: &ControllerInputs) -> AicConfig {
        let (n_x, n_u) = (inputs.n_x, inputs.n_u);
        let scales = &inputs.scales;
        let widest = scales.iter().map(|s| s.amplitude).fold(0.0, f64::max);
        let x_scale: Vec<f64> = scales
            .iter()
            .map(|s| {
                if s.amplitude > 0.0 {
                    s.amplitude
                } else {
                    (self.flat_scale_fraction * widest).max(self.scale_floor)
                }
            })
            .collect();
        let omega = scales
            .iter()
            .map(|s| s.omega_rad_s)
            .fold(self.omega_floor, f64::max);
        let fastest_rate = scales
            .iter()
            .map(|s| s.amplitude * s.omega_rad_s)
            .fold(0.0, f64::max);
        let rate_bound = if self.u_scale_per_rate > 0.0 && fastest_rate > 0.0 {
            self.u_scale_per_rate * fastest_rate
        } else {
            f64::INFINITY
        };
        let u_scale: Vec<f64> = (0..n_u)
            .map(|i| {
                inputs
                    .u_max
                    .as_ref()
                    .map_or(1.0, |u| u.of(i) * self.u_scale_fraction)
                    .min(rate_bound)
            })
            .collect();
        let preview_s = (self.preview_cycles / omega).min(self.preview_max_s);
        let a = (self.a_c_per_omega * omega).max(self.a_c_min);
        AicConfig {
            n_x,
            n_u,
            actor_hidden: self.actor_hidden_per_input * n_u.max(1) + 2 * n_x,
            identifier_hidden: self.identifier_hidden_per_state * n_x + 2 * n_u,
            dt_s: inputs.dt_s,
            a_c: vec![-a; n_x],
            q: inputs.q.clone(),
            r: inputs.r.clone(),
            gamma_s: 1.0,
            gamma_c: 1.0,
            eta_actor_w: self.eta_actor_w,
            eta_actor_v: self.eta_actor_v,
            eta_identifier_w: self.eta_identifier_w,
            eta_identifier_v: self.eta_identifier_v,
            eta_critic: self.eta_critic,
            rho: self.rho,
            init_actor_w: self.init_actor_w,
            init_actor_v: self.init_actor_v,
            init_identifier_w: self.init_identifier_w,
            init_identifier_v: self.init_identifier_v,
            // V̂(e) = Σ q_j e_j² T: the cost of holding the error over the preview.
            init_critic_diag: inputs
                .q
                .iter()
                .map(|q| q * preview_s.max(inputs.dt_s))
                .collect(),
            actor_normalized: true,
            identifier_origin: scales.iter().map(|s| s.centre).collect(),
            actor_bias: true,
            identifier_bias: true,
            u_max: inputs.u_max.clone().map(|u| match u {
                UMax::PerInput(v) if v.len() == 1 => UMax::One(v[0]),
                u => u,
            }),
            saturation_release: true,
            preview: (self.preview_steps > 0).then_some(Preview {
                horizon_s: preview_s,
                steps: self.preview_steps as u32,
                riccati_rate: self.riccati_rate,
                plant_cycles: self.preview_plant_cycles,
                per_dead_time: 0.0,
            }),
            actor_input_scale: x_scale.clone(),
            identifier_input_scale: x_scale.into_iter().chain(u_scale).collect(),
            command_scale_tracking_s: self.command_scale_tracking_s,
            delay_compensation: true,
            actuator_delay_steps: 0,
            delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
            integral_rate: vec![],
            detune_with_fresh_share: false,
            hold_on_loss: false,
        }
    }
}

/// The default controller of a model: [`DefaultRule::STANDARD`] applied to
/// what it advertises. A model's own `controller` hints are not applied
/// here (`ModelDescription::controller` does).
pub fn default_controller(inputs: &ControllerInputs) -> AicConfig {
    DefaultRule::STANDARD.controller(inputs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::SignalSpec;

    fn model() -> ControllerInputs {
        ControllerInputs {
            n_x: 2,
            n_u: 1,
            dt_s: 0.002,
            q: vec![1.0, 0.5],
            r: vec![0.01],
            u_max: Some(UMax::One(4.0)),
            scales: reference_scale(&ReferenceSpec::new(vec![
                SignalSpec::constant(10.0).plus_sin(2.0, 0.5, 0.0),
                SignalSpec::constant(-1.0),
            ])),
        }
    }

    #[test]
    fn derives_from_what_the_model_advertises() {
        let m = model();
        let c = default_controller(&m);
        c.validate().unwrap();
        assert_eq!((c.n_x, c.n_u, c.dt_s), (2, 1, 0.002));
        assert_eq!(c.identifier_origin, vec![10.0, -1.0]);
        // The flat state gets a tenth of the widest swing as its scale.
        assert_eq!(c.actor_input_scale, vec![2.0, 0.2]);
        assert_eq!(c.identifier_input_scale, vec![2.0, 0.2, 4.0 * 0.33]);
        assert!(c.command_scale_tracking_s > 0.0);
        assert_eq!(c.u_max, Some(UMax::One(4.0)));
        assert_eq!((c.q.clone(), c.r.clone()), (m.q.clone(), m.r.clone()));
        assert!(c.a_c.iter().all(|a| *a < 0.0));
        // Units of the reference change the scales, not the rates.
        let mut scaled = m.clone();
        scaled.scales = reference_scale(&ReferenceSpec::new(vec![
            SignalSpec::constant(1000.0).plus_sin(200.0, 0.5, 0.0),
            SignalSpec::constant(-100.0),
        ]));
        let s = default_controller(&scaled);
        assert_eq!(s.eta_actor_w, c.eta_actor_w);
        assert_eq!(s.actor_input_scale, vec![200.0, 20.0]);
        // The critic follows the identifier's Riccati recursion.
        assert!(c.preview.unwrap().riccati_rate > 0.0);
    }

    #[test]
    fn the_command_scale_starts_at_a_third_of_the_bound_and_then_follows_the_commands() {
        let mut m = model();
        m.u_max = Some(UMax::One(400.0));
        let c = default_controller(&m);
        assert_eq!(c.identifier_input_scale, vec![2.0, 0.2, 400.0 * 0.33]);
        assert_eq!(c.u_max, Some(UMax::One(400.0)));
        assert_eq!(c.command_scale_tracking_s, 1.0);
        // An experiment may bound it by the reference's rate (2 · 0.5 = 1).
        let rule = DefaultRule::STANDARD
            .with_json(r#"{"u_scale_per_rate": 3}"#)
            .unwrap();
        assert_eq!(rule.controller(&m).identifier_input_scale[2], 3.0);
        // The preview's horizon follows the plant too.
        assert!(c.preview.unwrap().plant_cycles > 0.0);
    }

    #[test]
    fn rule_constants_change_by_name() {
        let rule = DefaultRule::STANDARD
            .with_json(r#"{"eta_actor_w": 80, "preview_steps": 2}"#)
            .unwrap();
        assert_eq!((rule.eta_actor_w, rule.preview_steps), (80.0, 2));
        assert_eq!(rule.rho, DefaultRule::STANDARD.rho);
        let err = DefaultRule::STANDARD
            .with_json(r#"{"eta": 1}"#)
            .unwrap_err();
        assert!(err.contains("`eta`"), "{err}");
        assert!(DefaultRule::STANDARD.with_json(r#"{"rho": "x"}"#).is_err());
        assert!(DefaultRule::STANDARD.with_json("[1]").is_err());
    }
}

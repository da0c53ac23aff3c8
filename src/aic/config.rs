//! What the controller is configured with ([`AicConfig`]) and the checks
//! that refuse a configuration that cannot work, one per part (sizes, weights,
//! rates, bounds, look-ahead, input scales, delay), so an error names its field.

use serde::{Deserialize, Serialize};

use super::MAX_SAMPLE_AGE_STEPS;

/// The actor's look-ahead ([`AicConfig::preview`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Preview {
    /// The horizon `T`, seconds.
    pub horizon_s: f64,
    /// Explicit Euler steps of the identifier's model over the horizon (1..=16).
    pub steps: u32,
    /// The critic from the identifier: each step, `riccati_rate · Δt` of
    /// pseudo-time of the Riccati recursion of the identifier's linearisation
    /// at `x_s` (`A = A_c + ∂F̂/∂x`, `B = ĝ`, the command delivered with
    /// probability `γ̄_c`), and `V̂(e) = eᵀPe` (the TD step is then off). Its
    /// fixed point is the LQR value of the identified model (the continuous
    /// `AᵀP + PA − γ̄_c² P B R⁻¹ Bᵀ P + Q = 0` as the rate's step shrinks), so
    /// the critic carries the cross terms (a position's error through its
    /// velocity) that a diagonal critic lacks. As that value already prices
    /// the commands of the corrections to come, the preview's objective then
    /// drops its `ûᵀRûT` (which would also price the feedforward a feasible
    /// reference needs, and so leave an error that holds it); the step's
    /// curvature keeps `2RT` as its floor. 0: off (the TD critic, `ûᵀRûT` in
    /// the preview).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub riccati_rate: f64,
    /// The horizon follows the plant: `T = min(horizon_s, plant_cycles / ρ̂)`
    /// with `ρ̂` the spectral radius of the identifier's linearisation
    /// (rad/s), so that the look-ahead spans this fraction of a radian of the
    /// plant's fastest motion however slow the reference. 0: the fixed
    /// `horizon_s`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub plant_cycles: f64,
    /// With delay compensation, the horizon in force is at least this many
    /// times the loop's dead time (the assumed actuator delay plus the mean
    /// age of the samples used). The preview asks for the predicted error to
    /// be gone `T` ahead, a closed loop of rate about `1/T`; a loop whose
    /// prediction errors show a dead time `τ` late keeps its phase margin
    /// only while its rate stays below about `0.6/τ` (a second-order plant
    /// under delay, docs/controller.md), so `T ≥ τ/0.6`. It replaces the
    /// command-weight detuning, which the Riccati critic's preview does not
    /// see. 0: off (the horizon is `horizon_s`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub per_dead_time: f64,
}

impl Preview {
    /// The time the preview prices the command over: the horizon, or none
    /// with the Riccati critic ([`Preview::riccati_rate`]).
    pub(super) fn command_cost_s(&self) -> f64 {
        if self.riccati_rate > 0.0 {
            0.0
        } else {
            self.horizon_s
        }
    }
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// A bound on the command: one value for every input, or one per input.
/// JSON: a number, or a list of numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum UMax {
    /// The same bound on every input.
    One(f64),
    /// One bound per input, in input order.
    PerInput(Vec<f64>),
}

impl UMax {
    /// The bound of input `i` (a list too short for `i` bounds nothing: validation rejects it).
    pub fn of(&self, i: usize) -> f64 {
        match self {
            UMax::One(u) => *u,
            UMax::PerInput(v) => v.get(i).copied().unwrap_or(f64::INFINITY),
        }
    }

    /// Checks the bound for `n_u` inputs; the error names `field`.
    pub fn validate(&self, field: &str, n_u: usize) -> Result<(), crate::error::FieldError> {
        let bad = |reason: String| Err(crate::error::FieldError::new(field, reason));
        let values: &[f64] = match self {
            UMax::One(u) => std::slice::from_ref(u),
            UMax::PerInput(v) if v.len() != n_u => {
                return bad(format!("needs 1 or {n_u} entries, got {}", v.len()))
            }
            UMax::PerInput(v) => v,
        };
        if values.iter().any(|u| !(u.is_finite() && *u > 0.0)) {
            return bad("must be finite numbers > 0".into());
        }
        Ok(())
    }
}

/// Everything the controller is configured with. Learning rates are per second
/// of simulated time where the update is a time derivative in the paper, so a
/// scenario keeps its behaviour when `dt_s` changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct AicConfig {
    pub n_x: usize,
    pub n_u: usize,
    pub actor_hidden: usize,
    pub identifier_hidden: usize,
    pub dt_s: f64,
    /// Diagonal of the Hurwitz matrix `A_c` (all entries < 0).
    pub a_c: Vec<f64>,
    /// Diagonal of the state-error weight `Q`.
    pub q: Vec<f64>,
    /// Diagonal of the command weight `R`.
    pub r: Vec<f64>,
    /// Reliability of the sensor link the controller assumes (`γ̄_s`).
    pub gamma_s: f64,
    /// Reliability of the actuator link the controller assumes (`γ̄_c`).
    pub gamma_c: f64,
    pub eta_actor_w: f64,
    pub eta_actor_v: f64,
    pub eta_identifier_w: f64,
    pub eta_identifier_v: f64,
    pub eta_critic: f64,
    /// e-modification gain `ρ` of the identifier update.
    pub rho: f64,
    /// Initial weights are drawn uniformly from `±scale`.
    pub init_actor_w: f64,
    pub init_actor_v: f64,
    pub init_identifier_w: f64,
    pub init_identifier_v: f64,
    /// Initial critic `V̂(e) = Σ p_j e_j²`: one `p_j` per state.
    pub init_critic_diag: Vec<f64>,
    /// Scale the actor's step by the curvature of `J_a` in `û` (a Gauss-Newton
    /// step size: `∂J_a/∂û_i / (2R_iΔt + 2γ̄_cΔt² V̂(ĝ_i))`) and by `1 + ‖σ‖²`, so that
    /// `eta_actor_*` is the fraction per second of the way to the one-step optimum
    /// whatever the input gain. The direction is the gradient's.
    #[serde(default)]
    pub actor_normalized: bool,
    /// Operating point the identifier models the dynamics around: it sees
    /// `x_s − identifier_origin` and its drift is `A_c (x_s − identifier_origin)`.
    /// Zeros when empty. A choice of coordinates (e.g. 50 Hz for a machine's
    /// frequency), not plant knowledge.
    #[serde(default)]
    pub identifier_origin: Vec<f64>,
    /// Append a constant 1 to the actor's input (a hidden-layer bias), so the
    /// actor can hold a nonzero command at zero error (feedforward).
    #[serde(default)]
    pub actor_bias: bool,
    /// Append a constant 1 to the identifier's input `[x_s; u]`.
    #[serde(default)]
    pub identifier_bias: bool,
    /// Bound on each command component, applied after the actor (`None`: no
    /// bound): one for all inputs or one per input.
    #[serde(default)]
    pub u_max: Option<UMax>,
    /// At the bound, let the actor's gradient through when it points back
    /// inside (off: the clamp's zero slope stops the actor while it is
    /// saturated, and a saturated actor may never return).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub saturation_release: bool,
    /// Look ahead with the identifier: the actor also descends
    /// `ûᵀRû T + V̂(x̂(t+T) − x_d(t+T))`, `x̂(t+T)` the identifier's model
    /// integrated over the horizon `T` with the command held (at its expected
    /// value `γ̄_c û`). The one-step objective sees the command only through
    /// the states it drives directly; the preview also sees the states those
    /// drive (a position through its velocity). `None`: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preview: Option<Preview>,
    /// Divides the actor's input `ê` per state (a choice of units, so that the
    /// sigmoids see errors of order 1 whatever the states' scales); empty: 1.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub actor_input_scale: Vec<f64>,
    /// Divides the identifier's input `[x_s − origin; u]` per entry (`n_x + n_u`
    /// entries; empty: 1), for the same reason.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub identifier_input_scale: Vec<f64>,
    /// The identifier's command scales follow the commands: each becomes
    /// [`COMMAND_SCALE_PER_RMS`](super::COMMAND_SCALE_PER_RMS) times the RMS of
    /// its command over this time constant (seconds), with the identifier's
    /// weights on it rescaled so that its model is unchanged
    /// (`identifier_input_scale`'s command entries are then the starting
    /// ones, and a controller's own copy holds the live ones). 0: fixed.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub command_scale_tracking_s: f64,
    /// Compensate network delay: a sample that arrives `a` steps after it was
    /// measured is rolled forward with the identifier through the commands
    /// applied since, to the step the new command will act on (the present
    /// plus `actuator_delay_steps`), and the identifier learns from it at the
    /// step it was measured. Off, a delayed sample is taken as the present
    /// state and commands as applied at once (what a delay-unaware controller
    /// does). Nothing changes for a run without delay.
    #[serde(default = "yes")]
    pub delay_compensation: bool,
    /// The actuator link's delay the controller assumes, in steps: a command
    /// sent at step `k` acts at `k + actuator_delay_steps`. Only used with
    /// `delay_compensation`; 0..=2000.
    #[serde(default)]
    pub actuator_delay_steps: u32,
    /// With `delay_compensation`, the command weight `R` the controller
    /// uses grows with the loop's dead time `T` as `R (1 + (T /
    /// delay_detune_s)²)`, `T` the assumed actuator delay plus the mean age
    /// of the samples used, in seconds. The roll-forward is only as good as
    /// the identifier, and a loop whose prediction is wrong by an error that
    /// shows `T` late must be slow against `T` to stay stable: its
    /// bandwidth goes as `1/√R`, so `R` grows as `T²`. 0: off. Nothing
    /// changes for a run without delay.
    #[serde(default = "default_delay_detune_s")]
    pub delay_detune_s: f64,
    /// Integral action: per state, a rate `k_j` (1/s). The controller
    /// regulates `ê_j + k_j z_j` instead of `ê_j`, `z_j = ∫ ê_j dt` (the
    /// reference it acts on is `x_d − k z`), so the actor, the critic and
    /// the preview are unchanged while a steady error that the learned
    /// feedforward leaves (a command delivered only with probability
    /// `γ̄_c`, an identifier's bias) integrates into a reference offset that
    /// cancels it: a constant error cannot persist, as `z` would grow. `z`
    /// stops while a command is at its bound (no wind-up). Empty or 0: off.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub integral_rate: Vec<f64>,
    /// With a jittered actuator link, divide `delay_detune_s` by the share of
    /// steps with a fresh command that the loss (`γ̄_c`) does not explain:
    /// the identifier learns the loop gain that share smaller, and the
    /// command weight is lowered to keep the slowed loop as fast against its
    /// dead time as without jitter (docs/networks.md, "Jitter"). Applied
    /// when the run is resolved, from the link's spec; a preset opts in
    /// where it was measured to help (SIMO, MIMO).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub detune_with_fresh_share: bool,
    /// On a lost sample, act on the last sample that arrived instead of the
    /// identifier's prediction (the `aic_hold` controller: the ablation of
    /// the paper's dropout handling). The identifier then learns only from
    /// predictions made from a sample, never from a held one.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hold_on_loss: bool,
}

fn yes() -> bool {
    true
}

/// The dead time at which the command weight doubles: chosen on `aic
/// network` (SIMO, MIMO and VSM at 5–50 steps of delay on both links, with
/// and without jitter, seeds 0–4), where 5–15 ms all helped and 8 ms left
/// no delayed MIMO run diverging (on seeds 5–9, 2 of 5 MIMO runs at 50
/// steps still diverge).
pub const DEFAULT_DELAY_DETUNE_S: f64 = 0.008;

fn default_delay_detune_s() -> f64 {
    DEFAULT_DELAY_DETUNE_S
}

/// A controller configuration that cannot work, named by its field.
pub type ConfigError = crate::error::FieldError;

pub(super) fn invalid(field: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::new(field, reason)
}

impl AicConfig {
    /// Checks every field; the error names the first one that is wrong.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_sizes()?;
        self.validate_weights()?;
        self.validate_rates()?;
        if let Some(u) = &self.u_max {
            u.validate("u_max", self.n_u)?;
        }
        if let Some(p) = &self.preview {
            p.validate()?;
        }
        self.validate_input_scales()?;
        if !self.integral_rate.is_empty() {
            diagonal("integral_rate", &self.integral_rate, self.n_x)?;
            if self.integral_rate.iter().any(|k| *k < 0.0) {
                return Err(invalid("integral_rate", "entries must be ≥ 0"));
            }
        }
        self.validate_delay()
    }

    /// The dimensions of the plant and the networks, and the step.
    fn validate_sizes(&self) -> Result<(), ConfigError> {
        if self.n_x == 0 || self.n_x > 64 {
            return Err(invalid("n_x", "must be in 1..=64"));
        }
        if self.n_u == 0 || self.n_u > 64 {
            return Err(invalid("n_u", "must be in 1..=64"));
        }
        if self.actor_hidden == 0 || self.actor_hidden > 4096 {
            return Err(invalid("actor_hidden", "must be in 1..=4096"));
        }
        if self.identifier_hidden == 0 || self.identifier_hidden > 4096 {
            return Err(invalid("identifier_hidden", "must be in 1..=4096"));
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return Err(invalid("dt_s", "must be a finite number > 0"));
        }
        Ok(())
    }

    /// The diagonals: `A_c` Hurwitz, the operating point, `Q`, `R` and the
    /// initial critic.
    fn validate_weights(&self) -> Result<(), ConfigError> {
        diagonal("a_c", &self.a_c, self.n_x)?;
        if self.a_c.iter().any(|a| *a >= 0.0) {
            return Err(invalid(
                "a_c",
                "A_c must be Hurwitz: every diagonal entry < 0",
            ));
        }
        if !self.identifier_origin.is_empty() {
            diagonal("identifier_origin", &self.identifier_origin, self.n_x)?;
        }
        diagonal("q", &self.q, self.n_x)?;
        diagonal("r", &self.r, self.n_u)?;
        diagonal("init_critic_diag", &self.init_critic_diag, self.n_x)?;
        if self.q.iter().any(|x| *x < 0.0) {
            return Err(invalid("q", "entries must be ≥ 0"));
        }
        if self.r.iter().any(|x| *x < 0.0) {
            return Err(invalid("r", "entries must be ≥ 0"));
        }
        Ok(())
    }

    /// The links' assumed reliabilities, the learning rates and the initial
    /// weights' scales.
    fn validate_rates(&self) -> Result<(), ConfigError> {
        for (field, p) in [("gamma_s", self.gamma_s), ("gamma_c", self.gamma_c)] {
            if !(0.0..=1.0).contains(&p) {
                return Err(invalid(field, "must be in [0, 1]"));
            }
        }
        for (field, v) in [
            ("eta_actor_w", self.eta_actor_w),
            ("eta_actor_v", self.eta_actor_v),
            ("eta_identifier_w", self.eta_identifier_w),
            ("eta_identifier_v", self.eta_identifier_v),
            ("eta_critic", self.eta_critic),
            ("rho", self.rho),
            ("init_actor_w", self.init_actor_w),
            ("init_actor_v", self.init_actor_v),
            ("init_identifier_w", self.init_identifier_w),
            ("init_identifier_v", self.init_identifier_v),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(field, "must be a finite number ≥ 0"));
            }
        }
        Ok(())
    }

    /// The actor's and the identifier's input scales.
    fn validate_input_scales(&self) -> Result<(), ConfigError> {
        input_scale("actor_input_scale", &self.actor_input_scale, self.n_x)?;
        input_scale(
            "identifier_input_scale",
            &self.identifier_input_scale,
            self.n_x + self.n_u,
        )?;
        if !(self.command_scale_tracking_s.is_finite() && self.command_scale_tracking_s >= 0.0) {
            return Err(invalid(
                "command_scale_tracking_s",
                "must be a finite number ≥ 0 (seconds)",
            ));
        }
        Ok(())
    }

    /// Delay compensation's detuning and assumed actuator delay.
    fn validate_delay(&self) -> Result<(), ConfigError> {
        if !(self.delay_detune_s.is_finite() && (0.0..=60.0).contains(&self.delay_detune_s)) {
            return Err(invalid("delay_detune_s", "must be in 0..=60 seconds"));
        }
        if u64::from(self.actuator_delay_steps) > MAX_SAMPLE_AGE_STEPS {
            return Err(invalid(
                "actuator_delay_steps",
                format!("must be at most {MAX_SAMPLE_AGE_STEPS} steps"),
            ));
        }
        Ok(())
    }
}

impl Preview {
    /// The horizon, its steps and the Riccati critic's rate.
    fn validate(&self) -> Result<(), ConfigError> {
        if !(self.horizon_s.is_finite() && self.horizon_s > 0.0 && self.horizon_s <= 100.0) {
            return Err(invalid("preview.horizon_s", "must be in (0, 100] s"));
        }
        if !(1..=16).contains(&self.steps) {
            return Err(invalid("preview.steps", "must be in 1..=16"));
        }
        if !(self.plant_cycles.is_finite() && self.plant_cycles >= 0.0) {
            return Err(invalid(
                "preview.plant_cycles",
                "must be a finite number ≥ 0",
            ));
        }
        if !(self.per_dead_time.is_finite() && (0.0..=100.0).contains(&self.per_dead_time)) {
            return Err(invalid("preview.per_dead_time", "must be in 0..=100"));
        }
        if !(self.riccati_rate.is_finite() && self.riccati_rate >= 0.0) {
            return Err(invalid(
                "preview.riccati_rate",
                "must be a finite number ≥ 0",
            ));
        }
        Ok(())
    }
}

/// A diagonal of `n` finite entries.
fn diagonal(field: &'static str, v: &[f64], n: usize) -> Result<(), ConfigError> {
    if v.len() != n {
        return Err(invalid(
            field,
            format!("needs {n} entries, got {}", v.len()),
        ));
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(invalid(field, "entries must be finite"));
    }
    Ok(())
}

/// Input scales: none, or `n` finite numbers > 0.
fn input_scale(field: &'static str, v: &[f64], n: usize) -> Result<(), ConfigError> {
    if v.is_empty() {
        return Ok(());
    }
    if v.len() != n {
        return Err(invalid(
            field,
            format!("needs {n} entries or none, got {}", v.len()),
        ));
    }
    if v.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(invalid(field, "entries must be finite numbers > 0"));
    }
    Ok(())
}

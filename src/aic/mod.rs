//! The Actor-Identifier-Critic controller of the paper (section III), in
//! discrete time with the signs made explicit (DESIGN §2).
//!
//! The controller is model-free: [`Controller::step`] receives the time and
//! what crossed the sensor link (`Some(x)` or `None` for a dropped sample) and
//! returns the command. It never sees the plant's `f` or `g`; the only thing it
//! knows of the plant is its dimensions and the reference it must track.
//!
//! One step `k` at `t = kΔt`:
//! 1. if the sample `x_k` arrived, the identifier learns from
//!    `x̃ = x_k − x̂_k` (the expected prediction made at `k−1`);
//!    `x_s = x_k`, else `x_s = x̂_k`;
//! 2. `ê = x_s − x_d(t)`;
//! 3. actor `û = Ŵ_a σ(V̂_a ê)`;
//! 4. identifier, for `u ∈ {û, 0}`: `x̂⁺(u) = x_s + Δt(A_c x_s + Ŵ_i σ(V̂_i [x_s; u]))`
//!    (`x_s` taken relative to the configured operating point),
//!    `ê⁺(u) = x̂⁺(u) − x_d(t+Δt)`;
//! 5. critic TD error of the Bernoulli HJB
//!    `δ = (êᵀQê + ûᵀRû)Δt + γ̄_c V̂(ê⁺(û)) + (1−γ̄_c) V̂(ê⁺(0)) − V̂(ê)` and the
//!    semi-gradient step `Ŵ_c += η_c δ Ψ(ê)`;
//! 6. actor: gradient descent on `J_a = (êᵀQê + ûᵀRû)Δt + γ̄_c V̂(ê⁺(û)) + (1−γ̄_c) V̂(ê⁺(0))`
//!    through critic → identifier → actor;
//! 7. keep `x̂_{k+1} = γ̄_c x̂⁺(û) + (1−γ̄_c) x̂⁺(0)`.
//!
//! The identifier step is the stable rule of Talebi et al. with e-modification:
//! `ΔŴ_i = η_i1 (−A_c⁻¹x̃) σ̄ᵀ − ρ‖x̃‖Ŵ_i`, and `ΔV̂_i` likewise through the hidden
//! layer, where `σ̄` is the expectation of the hidden activations over the
//! actuator dropout. Written as a loss, `ΔŴ_i = −η_i1 ∂L/∂Ŵ_i − ρ‖x̃‖Ŵ_i` with
//! `L = ½ x̃ᵀ diag(−1/(a_j Δt)) x̃`, which is what the gradient tests check.
//!
//! Additions for models without a preset ([`defaults`]), all off in the
//! presets: inputs divided by their scales, a bound per input released when
//! the gradient points back inside, a look-ahead ([`Preview`]) that adds
//! the identifier's prediction over a horizon to the actor's objective, and a
//! critic that is the LQR value of the identifier's linearisation, kept by a
//! Riccati recursion ([`Preview::riccati_rate`]).

pub mod critic;
pub mod defaults;
pub mod mlp;

use nalgebra::{DMatrix, DVector};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::reference::ReferenceSpec;
use crate::rng::{uniform, StreamRng};
pub use critic::QuadraticCritic;
pub use defaults::default_controller;
pub use mlp::{bipolar_sigmoid, MlpPass, SigmoidMlp};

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
}

impl Preview {
    /// The time the preview prices the command over: the horizon, or none
    /// with the Riccati critic ([`Preview::riccati_rate`]).
    fn command_cost_s(&self) -> f64 {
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

/// The oldest sample, in steps, the controller still uses: the longest delay
/// plus jitter a link may have. An older sample counts as lost.
pub const MAX_SAMPLE_AGE_STEPS: u64 =
    crate::link::MAX_DELAY_STEPS as u64 + crate::link::MAX_JITTER_STEPS as u64;

/// What crossed the sensor link this step: the state measured `age_steps`
/// steps ago (0: measured at this step).
#[derive(Debug, Clone, Copy)]
pub struct Sample<'a> {
    pub x: &'a [f64],
    pub age_steps: u64,
}

impl<'a> Sample<'a> {
    /// A sample measured at the present step.
    pub fn fresh(x: &'a [f64]) -> Self {
        Self { x, age_steps: 0 }
    }
}

/// A controller configuration that cannot work, named by its field.
pub type ConfigError = crate::error::FieldError;

fn invalid(field: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::new(field, reason)
}

impl AicConfig {
    /// Checks every field; the error names the first one that is wrong.
    pub fn validate(&self) -> Result<(), ConfigError> {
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
        let diag = |field: &'static str, v: &[f64], n: usize| -> Result<(), ConfigError> {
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
        };
        diag("a_c", &self.a_c, self.n_x)?;
        if self.a_c.iter().any(|a| *a >= 0.0) {
            return Err(invalid(
                "a_c",
                "A_c must be Hurwitz: every diagonal entry < 0",
            ));
        }
        if !self.identifier_origin.is_empty() {
            diag("identifier_origin", &self.identifier_origin, self.n_x)?;
        }
        diag("q", &self.q, self.n_x)?;
        diag("r", &self.r, self.n_u)?;
        diag("init_critic_diag", &self.init_critic_diag, self.n_x)?;
        if self.q.iter().any(|x| *x < 0.0) {
            return Err(invalid("q", "entries must be ≥ 0"));
        }
        if self.r.iter().any(|x| *x < 0.0) {
            return Err(invalid("r", "entries must be ≥ 0"));
        }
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
        if let Some(u) = &self.u_max {
            u.validate("u_max", self.n_u)?;
        }
        if let Some(p) = &self.preview {
            if !(p.horizon_s.is_finite() && p.horizon_s > 0.0 && p.horizon_s <= 100.0) {
                return Err(invalid("preview.horizon_s", "must be in (0, 100] s"));
            }
            if !(1..=16).contains(&p.steps) {
                return Err(invalid("preview.steps", "must be in 1..=16"));
            }
            if !(p.riccati_rate.is_finite() && p.riccati_rate >= 0.0) {
                return Err(invalid(
                    "preview.riccati_rate",
                    "must be a finite number ≥ 0",
                ));
            }
        }
        let scale = |field: &'static str, v: &[f64], n: usize| -> Result<(), ConfigError> {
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
        };
        scale("actor_input_scale", &self.actor_input_scale, self.n_x)?;
        scale(
            "identifier_input_scale",
            &self.identifier_input_scale,
            self.n_x + self.n_u,
        )?;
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

/// The controller's internals after a step, for telemetry and plots.
#[derive(Debug, Clone, Copy)]
pub struct Telemetry<'a> {
    /// The state the controller acted on (measured, or estimated when the sample was lost).
    pub x_s: &'a [f64],
    pub x_d: &'a [f64],
    /// `ê = x_s − x_d`.
    pub e: &'a [f64],
    pub u: &'a [f64],
    /// Whether `x_s` is an estimate because the sensor sample was lost.
    pub estimated: bool,
    /// Critic TD error `δ`.
    pub td_error: f64,
    /// Critic value `V̂(ê)`.
    pub value: f64,
    /// Actor objective `J_a` (the "actor error").
    pub actor_objective: f64,
    /// Mean of the actor weight gradients (`∂J_a/∂Ŵ_a` and `∂J_a/∂V̂_a`).
    pub actor_gradient_mean: f64,
    /// `x̃ = x_k − x̂_k` of the last identifier update (zeros when none happened).
    pub identifier_error: &'a [f64],
    /// Whether the identifier learned at this step.
    pub identifier_updated: bool,
    pub critic_weights: &'a [f64],
    /// `ĝ = ∂F̂/∂u` at `(x_s, û)`, row-major `n_x × n_u`.
    pub g_hat: &'a [f64],
    /// The expected next state `x̂_{k+1}`.
    pub x_hat_next: &'a [f64],
    /// How many steps before this one the sample used this step was
    /// measured (0 when it was fresh or none arrived).
    pub sample_age_steps: u64,
    /// With delay compensation, once a delay was seen: the controller's
    /// estimate of the plant's state at this step, rolled forward from the
    /// freshest sample (`x_s` is the state at the step the command acts on).
    /// Empty otherwise.
    pub x_present: &'a [f64],
}

/// What delay compensation remembers, per step `j` of the controller's own
/// count: its estimate of the plant state at `j` and the command it sent at
/// `j`. A ring long enough for the oldest usable sample
/// ([`MAX_SAMPLE_AGE_STEPS`]) plus the actuator delay.
#[derive(Debug, Clone)]
struct History {
    n_x: usize,
    n_u: usize,
    len: u64,
    x: Vec<f64>,
    u: Vec<f64>,
    /// The first step whose state estimate was written.
    x_from: Option<u64>,
    /// Whether a sample arrived late or commands act late: from then on the
    /// present estimate differs from what the controller acts on.
    delayed: bool,
}

impl History {
    fn new(n_x: usize, n_u: usize, actuator_delay_steps: u32) -> Self {
        let len = MAX_SAMPLE_AGE_STEPS + u64::from(actuator_delay_steps) + 3;
        Self {
            n_x,
            n_u,
            len,
            x: vec![0.0; len as usize * n_x],
            u: vec![0.0; len as usize * n_u],
            x_from: None,
            delayed: actuator_delay_steps > 0,
        }
    }
    fn slot(&self, step: u64) -> usize {
        (step % self.len) as usize
    }
    /// The state estimate of `step`, if one was written (callers stay within
    /// the ring's length of the newest step).
    fn x(&self, step: u64) -> Option<&[f64]> {
        let i = self.slot(step) * self.n_x;
        (self.x_from.is_some_and(|from| step >= from)).then(|| &self.x[i..i + self.n_x])
    }
    fn set_x(&mut self, step: u64, x: &[f64]) {
        let i = self.slot(step) * self.n_x;
        self.x[i..i + self.n_x].copy_from_slice(x);
        self.x_from = Some(self.x_from.map_or(step, |from| from.min(step)));
    }
    fn u(&self, step: u64) -> &[f64] {
        let i = self.slot(step) * self.n_u;
        &self.u[i..i + self.n_u]
    }
    fn set_u(&mut self, step: u64, u: &[f64]) {
        let i = self.slot(step) * self.n_u;
        self.u[i..i + self.n_u].copy_from_slice(u);
    }
}

/// Scratch and caches of one step; sized once at construction.
#[derive(Debug, Clone)]
struct Workspace {
    /// The command weight `R` in use ([`AicConfig::delay_detune_s`]).
    command_weight: Vec<f64>,
    x_s: DVector<f64>,
    x_d: DVector<f64>,
    x_d_next: DVector<f64>,
    e: DVector<f64>,
    /// The actor's input: `ê`, with a trailing 1 when the actor has a bias.
    actor_in: DVector<f64>,
    u: DVector<f64>,
    actor_pass: MlpPass,
    /// Identifier inputs `[x_s; û]` and `[x_s; 0]` with their passes.
    xbar_u: DVector<f64>,
    xbar_0: DVector<f64>,
    id_pass_u: MlpPass,
    id_pass_0: MlpPass,
    x_hat_u: DVector<f64>,
    x_hat_0: DVector<f64>,
    e_next_u: DVector<f64>,
    e_next_0: DVector<f64>,
    x_hat_next: DVector<f64>,
    g_hat: DMatrix<f64>,
    dv_de: DVector<f64>,
    g_col: DVector<f64>,
    dj_du: DVector<f64>,
    grad_actor_w: DMatrix<f64>,
    grad_actor_v: DMatrix<f64>,
    actor_dz: DVector<f64>,
    id_hidden_scratch: DVector<f64>,
    id_dz: DVector<f64>,
    id_m: DVector<f64>,
    grad_id_w: DMatrix<f64>,
    grad_id_v: DMatrix<f64>,
    x_tilde: DVector<f64>,
    psi: DVector<f64>,
    g_hat_row_major: Vec<f64>,
    /// Delay compensation's scratch: a state and the input applied with it.
    roll_x: DVector<f64>,
    roll_u: DVector<f64>,
    /// `roll_x − identifier_origin`, the coordinates of the identifier's drift.
    roll_shifted: DVector<f64>,
    /// The preview: its state, its input to the identifier and pass, the
    /// sensitivity `D = ∂x̂(t+T)/∂v` to the held input `v = γ̄_c û`, the
    /// identifier's Jacobians, its error `ê_p` and `∇V̂(ê_p)`.
    prev_y: DVector<f64>,
    prev_in: DVector<f64>,
    prev_pass: MlpPass,
    prev_d: DMatrix<f64>,
    prev_d_next: DMatrix<f64>,
    prev_jx: DMatrix<f64>,
    prev_ju: DMatrix<f64>,
    prev_e: DVector<f64>,
    prev_dv: DVector<f64>,
    /// The Riccati critic ([`Preview::riccati_rate`]): `P`, `F = I + hA`,
    /// `PF`, one column of `G` and `P g_i`.
    ric_p: DMatrix<f64>,
    ric_a: DMatrix<f64>,
    ric_m: DMatrix<f64>,
    ric_gi: DVector<f64>,
    ric_pg: DVector<f64>,
}

impl Workspace {
    fn new(c: &AicConfig) -> Self {
        let (nx, nu, na, ni) = (c.n_x, c.n_u, c.actor_hidden, c.identifier_hidden);
        Self {
            command_weight: c.r.clone(),
            x_s: DVector::zeros(nx),
            x_d: DVector::zeros(nx),
            x_d_next: DVector::zeros(nx),
            e: DVector::zeros(nx),
            actor_in: DVector::from_element(nx + c.actor_bias as usize, 1.0),
            u: DVector::zeros(nu),
            actor_pass: MlpPass::new(na, nu),
            xbar_u: DVector::from_element(nx + nu + c.identifier_bias as usize, 1.0),
            xbar_0: DVector::from_element(nx + nu + c.identifier_bias as usize, 1.0),
            id_pass_u: MlpPass::new(ni, nx),
            id_pass_0: MlpPass::new(ni, nx),
            x_hat_u: DVector::zeros(nx),
            x_hat_0: DVector::zeros(nx),
            e_next_u: DVector::zeros(nx),
            e_next_0: DVector::zeros(nx),
            x_hat_next: DVector::zeros(nx),
            g_hat: DMatrix::zeros(nx, nu),
            dv_de: DVector::zeros(nx),
            g_col: DVector::zeros(nx),
            dj_du: DVector::zeros(nu),
            grad_actor_w: DMatrix::zeros(nu, na),
            grad_actor_v: DMatrix::zeros(na, nx + c.actor_bias as usize),
            actor_dz: DVector::zeros(na),
            id_hidden_scratch: DVector::zeros(ni),
            id_dz: DVector::zeros(ni),
            id_m: DVector::zeros(nx),
            grad_id_w: DMatrix::zeros(nx, ni),
            grad_id_v: DMatrix::zeros(ni, nx + nu + c.identifier_bias as usize),
            x_tilde: DVector::zeros(nx),
            psi: DVector::zeros(critic::basis_len(nx)),
            g_hat_row_major: vec![0.0; nx * nu],
            roll_x: DVector::zeros(nx),
            roll_u: DVector::zeros(nu),
            roll_shifted: DVector::zeros(nx),
            prev_y: DVector::zeros(nx),
            prev_in: DVector::from_element(nx + nu + c.identifier_bias as usize, 1.0),
            prev_pass: MlpPass::new(ni, nx),
            prev_d: DMatrix::zeros(nx, nu),
            prev_d_next: DMatrix::zeros(nx, nu),
            prev_jx: DMatrix::zeros(nx, nx),
            prev_ju: DMatrix::zeros(nx, nu),
            prev_e: DVector::zeros(nx),
            prev_dv: DVector::zeros(nx),
            ric_p: DMatrix::from_diagonal(&DVector::from_column_slice(&c.init_critic_diag)),
            ric_a: DMatrix::zeros(nx, nx),
            ric_m: DMatrix::zeros(nx, nx),
            ric_gi: DVector::zeros(nx),
            ric_pg: DVector::zeros(nx),
        }
    }
}

/// The AIC controller: one instance per run.
#[derive(Debug, Clone)]
pub struct Controller {
    config: AicConfig,
    reference: ReferenceSpec,
    pub actor: SigmoidMlp,
    pub identifier: SigmoidMlp,
    pub critic: QuadraticCritic,
    ws: Workspace,
    /// Whether `ws.x_hat_next` and the identifier caches hold a prediction.
    has_prediction: bool,
    estimated: bool,
    identifier_updated: bool,
    td_error: f64,
    value: f64,
    actor_objective: f64,
    actor_gradient_mean: f64,
    /// Steps taken so far: the index of the next step.
    steps_taken: u64,
    /// `Some` with delay compensation on.
    history: Option<History>,
    /// The step the freshest sample used was measured at.
    freshest_measured: Option<u64>,
    sample_age_steps: u64,
    /// The ages of the samples used so far, summed, and their count: the
    /// loop's dead time for [`AicConfig::delay_detune_s`].
    used_age_sum_steps: u64,
    used_samples: u64,
}

impl Controller {
    /// Builds a controller whose initial weights are drawn from `weight_rng`.
    pub fn new(
        config: AicConfig,
        reference: ReferenceSpec,
        weight_rng: &mut StreamRng,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        if reference.n_x() != config.n_x {
            return Err(invalid(
                "reference",
                format!(
                    "has {} states, the controller {}",
                    reference.n_x(),
                    config.n_x
                ),
            ));
        }
        if !reference.is_finite() {
            return Err(invalid("reference", "entries must be finite"));
        }
        let (nx, nu, na, ni) = (
            config.n_x,
            config.n_u,
            config.actor_hidden,
            config.identifier_hidden,
        );
        let mut actor = SigmoidMlp::zeros(nx + config.actor_bias as usize, na, nu);
        let mut identifier = SigmoidMlp::zeros(nx + nu + config.identifier_bias as usize, ni, nx);
        fill_uniform(&mut actor.v, config.init_actor_v, weight_rng);
        fill_uniform(&mut actor.w, config.init_actor_w, weight_rng);
        fill_uniform(&mut identifier.v, config.init_identifier_v, weight_rng);
        fill_uniform(&mut identifier.w, config.init_identifier_w, weight_rng);
        let critic = QuadraticCritic::diagonal(&config.init_critic_diag);
        let ws = Workspace::new(&config);
        let history = config
            .delay_compensation
            .then(|| History::new(nx, nu, config.actuator_delay_steps));
        Ok(Self {
            config,
            reference,
            actor,
            identifier,
            critic,
            ws,
            has_prediction: false,
            estimated: false,
            identifier_updated: false,
            td_error: 0.0,
            value: 0.0,
            actor_objective: 0.0,
            actor_gradient_mean: 0.0,
            steps_taken: 0,
            history,
            freshest_measured: None,
            sample_age_steps: 0,
            used_age_sum_steps: 0,
            used_samples: 0,
        })
    }

    pub fn config(&self) -> &AicConfig {
        &self.config
    }

    pub fn reference(&self) -> &ReferenceSpec {
        &self.reference
    }

    /// One control step at time `t_s` with a sample measured at this step
    /// (or `None`: it was lost). Returns the command `û` to send.
    pub fn step(&mut self, t_s: f64, sample: Option<&[f64]>) -> &[f64] {
        self.step_sample(t_s, sample.map(Sample::fresh))
    }

    /// One control step at time `t_s` (the controller's next step, counted
    /// from 0) with what the sensor link delivered: a sample and its age, or
    /// `None`. Returns the command `û` to send. Allocation-free.
    ///
    /// A sample of the wrong length, with a non-finite entry, older than
    /// [`MAX_SAMPLE_AGE_STEPS`] or than the step, or (with delay
    /// compensation) not newer than the freshest one used is treated as lost:
    /// the caller validates frames; the controller must not panic on them.
    pub fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64] {
        let k = self.steps_taken;
        let sample = sample.filter(|s| {
            s.x.len() == self.config.n_x
                && s.x.iter().all(|v| v.is_finite())
                && s.age_steps <= k.min(MAX_SAMPLE_AGE_STEPS)
        });
        let actuator_delay = match &self.history {
            Some(_) => u64::from(self.config.actuator_delay_steps),
            None => 0,
        };
        // The step the command of this step acts on, and its time.
        let acting_step = k + actuator_delay;
        let acting_t_s = t_s + actuator_delay as f64 * self.config.dt_s;
        self.identifier_updated = false;
        self.sample_age_steps = 0;
        match sample {
            Some(s) if self.history.is_some() && (s.age_steps > 0 || actuator_delay > 0) => {
                let measured = k - s.age_steps;
                if self.freshest_measured.is_some_and(|m| measured <= m) {
                    self.predict_or_assume(acting_t_s);
                } else {
                    self.compensate(s.x, measured, acting_step);
                    self.sample_age_steps = s.age_steps;
                    self.freshest_measured = Some(measured);
                    self.estimated = false;
                }
            }
            Some(s) => {
                let x = s.x;
                if self.has_prediction {
                    for j in 0..self.config.n_x {
                        self.ws.x_tilde[j] = x[j] - self.ws.x_hat_next[j];
                    }
                    self.identifier_gradient();
                    self.apply_identifier_update();
                    self.identifier_updated = true;
                }
                self.ws.x_s.as_mut_slice().copy_from_slice(x);
                self.estimated = false;
                self.sample_age_steps = s.age_steps;
                self.freshest_measured = Some(k - s.age_steps);
            }
            None => self.predict_or_assume(acting_t_s),
        }
        if !self.identifier_updated {
            self.ws.x_tilde.fill(0.0);
        }
        if let Some(h) = &mut self.history {
            h.set_x(acting_step, self.ws.x_s.as_slice());
        }
        if !self.estimated {
            self.used_age_sum_steps += self.sample_age_steps;
            self.used_samples += 1;
        }
        self.detune_for_delay(actuator_delay);

        self.forward(acting_t_s);
        self.actor_gradient();
        let n_grad = (self.ws.grad_actor_w.len() + self.ws.grad_actor_v.len()) as f64;
        self.actor_gradient_mean =
            (self.ws.grad_actor_w.sum() + self.ws.grad_actor_v.sum()) / n_grad;
        let (mut eta_w, mut eta_v) = (self.config.eta_actor_w, self.config.eta_actor_v);
        if self.config.actor_normalized {
            self.normalize_actor_step();
            eta_w *= self.config.dt_s;
            eta_v *= self.config.dt_s;
        }
        axpy(&mut self.actor.w, -eta_w, &self.ws.grad_actor_w, 1.0);
        axpy(&mut self.actor.v, -eta_v, &self.ws.grad_actor_v, 1.0);

        match self.config.preview {
            Some(p) if p.riccati_rate > 0.0 => self.riccati_step(p.riccati_rate),
            _ => {
                // Critic: semi-gradient TD step, Ŵ_c += η_c δ Ψ(ê).
                critic::basis(&self.ws.e, &mut self.ws.psi);
                self.critic
                    .w
                    .axpy(self.config.eta_critic * self.td_error, &self.ws.psi, 1.0);
            }
        }

        let g = self.config.gamma_c;
        self.ws.x_hat_next.copy_from(&self.ws.x_hat_u);
        self.ws.x_hat_next.axpy(1.0 - g, &self.ws.x_hat_0, g);
        self.has_prediction = true;
        if let Some(h) = &mut self.history {
            h.set_u(k, self.ws.u.as_slice());
            h.set_x(acting_step + 1, self.ws.x_hat_next.as_slice());
        }
        self.steps_taken += 1;
        self.ws.u.as_slice()
    }

    /// The command weight of [`AicConfig::delay_detune_s`] for the dead time
    /// seen so far (exactly `R` while there is none).
    fn detune_for_delay(&mut self, actuator_delay_steps: u64) {
        let tau = self.config.delay_detune_s;
        if self.history.is_none() || tau <= 0.0 {
            return;
        }
        let mean_age_steps = match self.used_samples {
            0 => 0.0,
            n => self.used_age_sum_steps as f64 / n as f64,
        };
        let dead_s = (actuator_delay_steps as f64 + mean_age_steps) * self.config.dt_s;
        let factor = 1.0 + (dead_s / tau).powi(2);
        for (r, base) in self.ws.command_weight.iter_mut().zip(&self.config.r) {
            *r = base * factor;
        }
    }

    /// The command weight `R` in use: the configured one, grown with the
    /// loop's dead time by [`AicConfig::delay_detune_s`].
    pub fn command_weight(&self) -> &[f64] {
        &self.ws.command_weight
    }

    /// No usable sample: act on the prediction made last step, or, before any,
    /// as if on the reference (which commands zero).
    fn predict_or_assume(&mut self, acting_t_s: f64) {
        self.estimated = true;
        if self.has_prediction {
            self.ws.x_s.copy_from(&self.ws.x_hat_next);
        } else {
            self.reference
                .value_into(acting_t_s, self.ws.x_s.as_mut_slice());
        }
    }

    /// A sample measured at step `measured`, before the present or with
    /// commands acting late: the identifier learns from it against its
    /// one-step prediction from the estimate of the step before (treated as
    /// given, as a lost sample's estimate is), then the sample is rolled
    /// forward through the commands applied since, to `acting_step`, into
    /// `x_s`. The estimates along the way replace the older ones.
    fn compensate(&mut self, x: &[f64], measured: u64, acting_step: u64) {
        let Some(mut history) = self.history.take() else {
            return;
        };
        history.delayed = true;
        let actuator_delay = u64::from(self.config.actuator_delay_steps);
        let applied =
            |h: &History, step: u64, u: &mut DVector<f64>| match step.checked_sub(actuator_delay) {
                Some(sent) => u.as_mut_slice().copy_from_slice(h.u(sent)),
                None => u.fill(0.0),
            };
        if let (true, Some(before)) = (self.has_prediction, measured.checked_sub(1)) {
            if let Some(x_before) = history.x(before) {
                self.ws.roll_x.as_mut_slice().copy_from_slice(x_before);
                applied(&history, before, &mut self.ws.roll_u);
                self.late_identifier_gradient(x);
                self.apply_identifier_update();
                self.identifier_updated = true;
            }
        }
        history.set_x(measured, x);
        self.ws.roll_x.as_mut_slice().copy_from_slice(x);
        let g = self.config.gamma_c;
        for step in measured..acting_step {
            applied(&history, step, &mut self.ws.roll_u);
            self.identifier_branches();
            self.ws.roll_x.copy_from(&self.ws.x_hat_u);
            self.ws.roll_x.axpy(1.0 - g, &self.ws.x_hat_0, g);
            history.set_x(step + 1, self.ws.roll_x.as_slice());
        }
        self.ws.x_s.copy_from(&self.ws.roll_x);
        self.history = Some(history);
    }

    /// ∂L/∂Ŵ_i and ∂L/∂V̂_i (as [`Self::identifier_gradient`]) for a sample `x`
    /// that arrived late, against the identifier's expected one-step
    /// prediction from the state `ws.roll_x` of the step before it with the
    /// input `ws.roll_u` applied then; sets `x̃`.
    fn late_identifier_gradient(&mut self, x: &[f64]) {
        self.identifier_branches();
        let g = self.config.gamma_c;
        for j in 0..self.config.n_x {
            let predicted = g * self.ws.x_hat_u[j] + (1.0 - g) * self.ws.x_hat_0[j];
            self.ws.x_tilde[j] = x[j] - predicted;
        }
        self.identifier_gradient();
    }

    /// The identifier's one-step prediction from `ws.roll_x` with the input
    /// `ws.roll_u` and with none, into the passes and `x̂⁺` of both branches
    /// (the caches the identifier's gradient reads).
    fn identifier_branches(&mut self) {
        let c = &self.config;
        let ws = &mut self.ws;
        let nx = c.n_x;
        let scale = &c.identifier_input_scale;
        for j in 0..nx {
            let shifted = ws.roll_x[j] - c.identifier_origin.get(j).copied().unwrap_or(0.0);
            ws.roll_shifted[j] = shifted;
            let input = match scale.get(j) {
                Some(s) => shifted / s,
                None => shifted,
            };
            ws.xbar_u[j] = input;
            ws.xbar_0[j] = input;
        }
        for i in 0..c.n_u {
            ws.xbar_u[nx + i] = match scale.get(nx + i) {
                Some(s) => ws.roll_u[i] / s,
                None => ws.roll_u[i],
            };
            ws.xbar_0[nx + i] = 0.0;
        }
        self.identifier.forward(&ws.xbar_u, &mut ws.id_pass_u);
        self.identifier.forward(&ws.xbar_0, &mut ws.id_pass_0);
        for j in 0..nx {
            let drift = c.a_c[j] * ws.roll_shifted[j];
            ws.x_hat_u[j] = ws.roll_x[j] + c.dt_s * (drift + ws.id_pass_u.output[j]);
            ws.x_hat_0[j] = ws.roll_x[j] + c.dt_s * (drift + ws.id_pass_0.output[j]);
        }
    }

    /// Steps 2–5 without learning: observation error, actor, identifier for
    /// both branches, critic values and the TD error.
    fn forward(&mut self, t_s: f64) {
        let c = &self.config;
        let ws = &mut self.ws;
        let nx = c.n_x;
        self.reference.value_into(t_s, ws.x_d.as_mut_slice());
        self.reference
            .value_into(t_s + c.dt_s, ws.x_d_next.as_mut_slice());
        ws.e.copy_from(&ws.x_s);
        ws.e -= &ws.x_d;
        for j in 0..nx {
            ws.actor_in[j] = match c.actor_input_scale.get(j) {
                Some(s) => ws.e[j] / s,
                None => ws.e[j],
            };
        }

        self.actor.forward(&ws.actor_in, &mut ws.actor_pass);
        ws.u.copy_from(&ws.actor_pass.output);
        if let Some(u_max) = &c.u_max {
            for (i, u) in ws.u.iter_mut().enumerate() {
                let bound = u_max.of(i);
                *u = u.clamp(-bound, bound);
            }
        }

        ws.roll_x.copy_from(&ws.x_s);
        ws.roll_u.copy_from(&ws.u);
        self.identifier_branches();
        let c = &self.config;
        let ws = &mut self.ws;
        for j in 0..nx {
            ws.e_next_u[j] = ws.x_hat_u[j] - ws.x_d_next[j];
            ws.e_next_0[j] = ws.x_hat_0[j] - ws.x_d_next[j];
        }
        self.identifier
            .input_jacobian(&ws.id_pass_u, nx, &mut ws.g_hat, &mut ws.id_hidden_scratch);
        // The identifier sees u / s: ∂F̂/∂u = ∂F̂/∂(u/s) / s.
        for (i, s) in c.identifier_input_scale.iter().skip(nx).enumerate() {
            ws.g_hat.column_mut(i).apply(|g| *g /= s);
        }

        let stage = (quad(&c.q, &ws.e) + quad(&ws.command_weight, &ws.u)) * c.dt_s;
        let g = c.gamma_c;
        let v_u = self.critic.value(&ws.e_next_u);
        let v_0 = self.critic.value(&ws.e_next_0);
        self.value = self.critic.value(&ws.e);
        self.actor_objective = stage + g * v_u + (1.0 - g) * v_0;
        self.td_error = self.actor_objective - self.value;
        if let Some(p) = self.config.preview {
            self.actor_objective += self.preview(t_s, p);
        }
    }

    /// Integrates the identifier's model `ẋ = A_c(x − o) + F̂(x, v)` from
    /// `x_s` over the horizon with `v = γ̄_c û` held (explicit Euler, `steps`
    /// steps), with the sensitivity `D = ∂x̂(t+T)/∂v`; returns the preview
    /// objective `ûᵀRû T + V̂(x̂(t+T) − x_d(t+T))` and keeps `ê_p`, `D`.
    fn preview(&mut self, t_s: f64, p: Preview) -> f64 {
        let c = &self.config;
        let ws = &mut self.ws;
        let (nx, nu) = (c.n_x, c.n_u);
        let h = p.horizon_s / p.steps as f64;
        let scale = &c.identifier_input_scale;
        let by = |k: usize| scale.get(k).copied().unwrap_or(1.0);
        ws.prev_y.copy_from(&ws.x_s);
        ws.prev_d.fill(0.0);
        for i in 0..nu {
            ws.prev_in[nx + i] = c.gamma_c * ws.u[i] / by(nx + i);
        }
        for _ in 0..p.steps {
            for j in 0..nx {
                let shifted = ws.prev_y[j] - c.identifier_origin.get(j).copied().unwrap_or(0.0);
                ws.prev_in[j] = shifted / by(j);
            }
            self.identifier.forward(&ws.prev_in, &mut ws.prev_pass);
            self.identifier.input_jacobian(
                &ws.prev_pass,
                0,
                &mut ws.prev_jx,
                &mut ws.id_hidden_scratch,
            );
            self.identifier.input_jacobian(
                &ws.prev_pass,
                nx,
                &mut ws.prev_ju,
                &mut ws.id_hidden_scratch,
            );
            for k in 0..nx {
                ws.prev_jx.column_mut(k).apply(|v| *v /= by(k));
            }
            for i in 0..nu {
                ws.prev_ju.column_mut(i).apply(|v| *v /= by(nx + i));
            }
            // D ← D + h((A_c + ∂F̂/∂x) D + ∂F̂/∂v), then x ← x + h ẋ.
            ws.prev_d_next.copy_from(&ws.prev_d);
            ws.prev_d_next.gemm(h, &ws.prev_jx, &ws.prev_d, 1.0);
            for j in 0..nx {
                for i in 0..nu {
                    ws.prev_d_next[(j, i)] +=
                        h * (c.a_c[j] * ws.prev_d[(j, i)] + ws.prev_ju[(j, i)]);
                }
            }
            std::mem::swap(&mut ws.prev_d, &mut ws.prev_d_next);
            for j in 0..nx {
                let shifted = ws.prev_y[j] - c.identifier_origin.get(j).copied().unwrap_or(0.0);
                ws.prev_y[j] += h * (c.a_c[j] * shifted + ws.prev_pass.output[j]);
            }
        }
        self.reference
            .value_into(t_s + p.horizon_s, ws.prev_e.as_mut_slice());
        for j in 0..nx {
            ws.prev_e[j] = ws.prev_y[j] - ws.prev_e[j];
        }
        quad(&ws.command_weight, &ws.u) * p.command_cost_s() + self.critic.value(&ws.prev_e)
    }

    /// One step of the Riccati recursion of [`Preview::riccati_rate`] on the
    /// identifier's linearisation at the pass of this step (`x_s`, `û`), into
    /// `P` and the critic's weights: the value iteration of the model
    /// discretised over `h = riccati_rate · Δt`, `x⁺ = F x + δ G u` with
    /// `F = I + hA`, `G = hĝ`, `δ` the actuator's Bernoulli(γ̄_c) delivery and
    /// stage cost `(xᵀQx + uᵀRu) h`:
    /// `P ← hQ + Fᵀ(P − γ̄_c Σ_i (P g_i)(P g_i)ᵀ / (h R_i / γ̄_c + g_iᵀ P g_i))F`,
    /// the inputs taken one after the other (exact for γ̄_c = 1, where it is
    /// the information form of the joint update). Unlike the flow's explicit
    /// Euler step it cannot overshoot, whatever `h` and the input gain. A `P`
    /// that leaves the finite numbers starts again from the initial critic.
    fn riccati_step(&mut self, rate: f64) {
        let c = &self.config;
        let ws = &mut self.ws;
        let (nx, nu) = (c.n_x, c.n_u);
        let h = rate * c.dt_s;
        let g = c.gamma_c;
        // F = I + hA, A = A_c + ∂F̂/∂x (the identifier sees x / scale).
        self.identifier
            .input_jacobian(&ws.id_pass_u, 0, &mut ws.ric_a, &mut ws.id_hidden_scratch);
        for k in 0..nx {
            let s = c.identifier_input_scale.get(k).copied().unwrap_or(1.0);
            ws.ric_a.column_mut(k).apply(|v| *v *= h / s);
            ws.ric_a[(k, k)] += 1.0 + h * c.a_c[k];
        }
        if g > 0.0 {
            for i in 0..nu {
                ws.ric_gi.copy_from(&ws.g_hat.column(i));
                ws.ric_gi *= h;
                ws.ric_pg.gemv(1.0, &ws.ric_p, &ws.ric_gi, 0.0);
                let denominator = h * ws.command_weight[i] / g + ws.ric_gi.dot(&ws.ric_pg);
                if denominator > 0.0 {
                    ws.ric_p.ger(-g / denominator, &ws.ric_pg, &ws.ric_pg, 1.0);
                }
            }
        }
        ws.ric_m.gemm(1.0, &ws.ric_p, &ws.ric_a, 0.0);
        ws.ric_p.gemm_tr(1.0, &ws.ric_a, &ws.ric_m, 0.0);
        for i in 0..nx {
            ws.ric_p[(i, i)] += h * c.q[i];
            for j in i + 1..nx {
                let v = 0.5 * (ws.ric_p[(i, j)] + ws.ric_p[(j, i)]);
                ws.ric_p[(i, j)] = v;
                ws.ric_p[(j, i)] = v;
            }
        }
        if !ws.ric_p.iter().all(|v| v.is_finite()) {
            ws.ric_p.fill(0.0);
            ws.ric_p
                .set_diagonal(&DVector::from_column_slice(&c.init_critic_diag));
        }
        let mut k = 0;
        for i in 0..nx {
            for j in i..nx {
                let p = ws.ric_p[(i, j)];
                self.critic.w[k] = if i == j { p } else { 2.0 * p };
                k += 1;
            }
        }
    }

    /// ∂J_a/∂Ŵ_a and ∂J_a/∂V̂_a into the workspace (step 6, eqs. actor_update_1/2
    /// with the descent sign and the critic path weighted by γ̄_c).
    fn actor_gradient(&mut self) {
        let c = &self.config;
        let ws = &mut self.ws;
        self.critic.gradient(&ws.e_next_u, &mut ws.dv_de);
        // ∂J_a/∂û = 2Rû Δt + γ̄_c Δt ĝᵀ ∇V̂(ê⁺(û)).
        ws.dj_du
            .gemv_tr(c.gamma_c * c.dt_s, &ws.g_hat, &ws.dv_de, 0.0);
        for i in 0..c.n_u {
            ws.dj_du[i] += 2.0 * ws.command_weight[i] * ws.u[i] * c.dt_s;
        }
        if let Some(p) = &c.preview {
            // + 2RûT + γ̄_c Dᵀ ∇V̂(ê_p).
            self.critic.gradient(&ws.prev_e, &mut ws.prev_dv);
            ws.dj_du.gemv_tr(c.gamma_c, &ws.prev_d, &ws.prev_dv, 1.0);
            for i in 0..c.n_u {
                ws.dj_du[i] += 2.0 * ws.command_weight[i] * ws.u[i] * p.command_cost_s();
            }
        }
        if let Some(u_max) = &c.u_max {
            // The clamp has zero slope where it is active.
            for i in 0..c.n_u {
                let out = ws.actor_pass.output[i];
                // With `saturation_release`, a gradient that would bring the
                // output back inside the bound still passes (descent moves
                // the output by −∂J/∂û: inward when it has the output's sign).
                let inward = c.saturation_release && ws.dj_du[i] * out > 0.0;
                if out.abs() > u_max.of(i) && !inward {
                    ws.dj_du[i] = 0.0;
                }
            }
        }
        self.backpropagate_actor();
    }

    /// The actor's weight gradients from `∂/∂û` in `ws.dj_du`.
    fn backpropagate_actor(&mut self) {
        let ws = &mut self.ws;
        ws.grad_actor_w
            .ger(1.0, &ws.dj_du, &ws.actor_pass.hidden, 0.0);
        self.actor
            .hidden_gradient(&ws.actor_pass, &ws.dj_du, &mut ws.actor_dz);
        ws.grad_actor_v.ger(1.0, &ws.actor_dz, &ws.actor_in, 0.0);
    }

    /// Rescales the actor gradient in the workspace into the normalised step of
    /// [`AicConfig::actor_normalized`]: each output's component is divided by the
    /// curvature of `J_a` in that output, the whole by `1 + ‖σ(V̂_a ê)‖²`.
    fn normalize_actor_step(&mut self) {
        let c = &self.config;
        let ws = &mut self.ws;
        let norm = 1.0 + ws.actor_pass.hidden.norm_squared();
        for i in 0..c.n_u {
            // ĝ_iᵀ ∇²V̂ ĝ_i = 2 V̂(ĝ_i) for a quadratic V̂.
            ws.g_col.copy_from(&ws.g_hat.column(i));
            let quad_form = self.critic.value(&ws.g_col);
            let mut floor = 2.0 * ws.command_weight[i] * c.dt_s;
            let mut curvature = floor + 2.0 * c.gamma_c * c.dt_s * c.dt_s * quad_form;
            if let Some(p) = &c.preview {
                // The preview's Gauss-Newton curvature: 2RT + 2γ̄_c² V̂(D_i).
                ws.g_col.copy_from(&ws.prev_d.column(i));
                let preview_form = self.critic.value(&ws.g_col);
                let preview_floor = 2.0 * ws.command_weight[i] * p.horizon_s;
                floor += preview_floor;
                curvature += preview_floor + 2.0 * c.gamma_c * c.gamma_c * preview_form;
            }
            let curvature = curvature.max(floor).max(1e-12);
            ws.dj_du[i] /= curvature * norm;
        }
        self.backpropagate_actor();
    }

    /// ∂L/∂Ŵ_i and ∂L/∂V̂_i for `L = ½ x̃ᵀ diag(−1/(a_j Δt)) x̃` with the expected
    /// prediction `x̂ = γ̄_c x̂⁺(û) + (1−γ̄_c) x̂⁺(0)` cached from the previous step.
    fn identifier_gradient(&mut self) {
        let c = &self.config;
        let ws = &mut self.ws;
        // ∂L/∂x̂ = −diag(−1/(a Δt)) x̃; ∂x̂/∂F = Δt; so ∂L/∂F = −m with m = −A_c⁻¹ x̃.
        for j in 0..c.n_x {
            ws.id_m[j] = -ws.x_tilde[j] / c.a_c[j];
        }
        let g = c.gamma_c;
        ws.grad_id_w.ger(-g, &ws.id_m, &ws.id_pass_u.hidden, 0.0);
        ws.grad_id_w
            .ger(-(1.0 - g), &ws.id_m, &ws.id_pass_0.hidden, 1.0);
        self.identifier
            .hidden_gradient(&ws.id_pass_u, &ws.id_m, &mut ws.id_dz);
        ws.grad_id_v.ger(-g, &ws.id_dz, &ws.xbar_u, 0.0);
        self.identifier
            .hidden_gradient(&ws.id_pass_0, &ws.id_m, &mut ws.id_dz);
        ws.grad_id_v.ger(-(1.0 - g), &ws.id_dz, &ws.xbar_0, 1.0);
    }

    fn apply_identifier_update(&mut self) {
        let c = &self.config;
        let leak = 1.0 - c.rho * self.ws.x_tilde.norm();
        axpy(
            &mut self.identifier.w,
            -c.eta_identifier_w,
            &self.ws.grad_id_w,
            leak,
        );
        axpy(
            &mut self.identifier.v,
            -c.eta_identifier_v,
            &self.ws.grad_id_v,
            leak,
        );
    }

    /// The internals after the last [`step`](Self::step).
    pub fn telemetry(&mut self) -> Telemetry<'_> {
        let (nx, nu) = (self.config.n_x, self.config.n_u);
        for r in 0..nx {
            for col in 0..nu {
                self.ws.g_hat_row_major[r * nu + col] = self.ws.g_hat[(r, col)];
            }
        }
        Telemetry {
            x_s: self.ws.x_s.as_slice(),
            x_d: self.ws.x_d.as_slice(),
            e: self.ws.e.as_slice(),
            u: self.ws.u.as_slice(),
            estimated: self.estimated,
            td_error: self.td_error,
            value: self.value,
            actor_objective: self.actor_objective,
            actor_gradient_mean: self.actor_gradient_mean,
            identifier_error: self.ws.x_tilde.as_slice(),
            identifier_updated: self.identifier_updated,
            critic_weights: self.critic.w.as_slice(),
            g_hat: &self.ws.g_hat_row_major,
            x_hat_next: self.ws.x_hat_next.as_slice(),
            sample_age_steps: self.sample_age_steps,
            x_present: match &self.history {
                Some(h) if h.delayed => h.x(self.steps_taken.saturating_sub(1)).unwrap_or(&[]),
                _ => &[],
            },
        }
    }

    /// `ĝ = ∂F̂/∂u` at `(x_s, û)` after the last step (`n_x × n_u`).
    pub fn g_hat(&self) -> &DMatrix<f64> {
        &self.ws.g_hat
    }
}

/// `y ← a x + b y` for matrices of the same shape.
fn axpy(y: &mut DMatrix<f64>, a: f64, x: &DMatrix<f64>, b: f64) {
    for (yi, xi) in y.as_mut_slice().iter_mut().zip(x.as_slice()) {
        *yi = a * xi + b * *yi;
    }
}

fn quad(diag: &[f64], v: &DVector<f64>) -> f64 {
    diag.iter().zip(v.iter()).map(|(d, x)| d * x * x).sum()
}

fn fill_uniform(m: &mut DMatrix<f64>, scale: f64, rng: &mut StreamRng) {
    for w in m.iter_mut() {
        *w = scale * (2.0 * uniform(rng.next_u64()) - 1.0);
    }
}

#[cfg(test)]
mod tests;

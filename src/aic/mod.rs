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
//!
//! The parts, a file each: the configuration and its checks (`config.rs`),
//! one step (`step.rs`), the actor (`actor.rs`, with the look-ahead), the
//! identifier (`identifier.rs`), the critic (`critic.rs`), delay
//! compensation (`delay.rs`), what a step shows (`telemetry.rs`) and the
//! scratch a step works in (`workspace.rs`); here, the controller's state
//! and its construction.

mod actor;
mod command_scale;
mod config;
pub mod critic;
pub mod defaults;
mod delay;
mod identifier;
pub mod mlp;
mod step;
mod telemetry;
mod timescale;
mod workspace;

use nalgebra::{DMatrix, DVector};
use rand::RngCore;

use crate::reference::ReferenceSpec;
use crate::rng::{uniform, StreamRng};
pub use command_scale::COMMAND_SCALE_PER_RMS;
use config::invalid;
pub use config::{AicConfig, ConfigError, Preview, UMax, DEFAULT_DELAY_DETUNE_S};
pub use critic::QuadraticCritic;
pub use defaults::default_controller;
use delay::History;
pub use mlp::{bipolar_sigmoid, MlpPass, SigmoidMlp};
pub use step::{Sample, MAX_SAMPLE_AGE_STEPS};
pub use telemetry::Telemetry;
use workspace::Workspace;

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
    /// `Some` when the look-ahead's horizon follows the plant's rate
    /// ([`Preview::plant_cycles`]).
    plant_rate: Option<timescale::PlantRate>,
    /// `Some` when the identifier's command scales follow the commands
    /// ([`AicConfig::command_scale_tracking_s`]).
    command_scale: Option<command_scale::CommandScale>,
    /// The loop's dead time, seconds, for [`Preview::per_dead_time`]: the
    /// assumed actuator delay plus the mean age of the samples used (0
    /// without delay compensation).
    dead_time_s: f64,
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
        let plant_rate = config
            .preview
            .is_some_and(|p| p.plant_cycles > 0.0)
            .then(|| timescale::PlantRate::new(nx));
        let command_scale = command_scale::CommandScale::new(&config);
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
            plant_rate,
            command_scale,
            dead_time_s: 0.0,
        })
    }

    pub fn config(&self) -> &AicConfig {
        &self.config
    }

    pub fn reference(&self) -> &ReferenceSpec {
        &self.reference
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

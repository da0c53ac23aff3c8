//! What the controller shows of itself after a step ([`Telemetry`]): the
//! recorder and the bus read it; nothing in it feeds back into the control.

use nalgebra::DMatrix;

use super::Controller;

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

impl Controller {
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

//! One control step, [`Controller::step`]: take what crossed the sensor link
//! (fresh, late, or lost), evaluate actor, identifier and critic on it
//! (`forward`), then let each part learn and keep the prediction for the next
//! step. The parts' own rules live beside them (actor, identifier, critic,
//! delay).

use super::{quad, Controller};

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

impl Controller {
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
        self.dead_time_s = match (&self.history, self.used_samples) {
            (None, _) => 0.0,
            (Some(_), 0) => actuator_delay as f64 * self.config.dt_s,
            (Some(_), n) => {
                let mean_age = self.used_age_sum_steps as f64 / n as f64;
                (actuator_delay as f64 + mean_age) * self.config.dt_s
            }
        };

        self.forward(acting_t_s);
        self.actor_step();
        self.critic_step();
        self.track_plant_rate();
        self.integrate_error();

        let g = self.config.gamma_c;
        self.ws.x_hat_next.copy_from(&self.ws.x_hat_u);
        self.ws.x_hat_next.axpy(1.0 - g, &self.ws.x_hat_0, g);
        // A prediction from a held sample is of the wrong step: nothing to learn from.
        self.has_prediction = !(self.config.hold_on_loss && self.estimated);
        if let Some(h) = &mut self.history {
            h.set_u(k, self.ws.u.as_slice());
            h.set_x(acting_step + 1, self.ws.x_hat_next.as_slice());
        }
        self.track_command_scale();
        self.steps_taken += 1;
        self.ws.u.as_slice()
    }

    /// `z += Δt ê` for the states with integral action
    /// ([`AicConfig::integral_rate`](super::AicConfig::integral_rate)), `ê`
    /// the error from the reference itself; held while a command is at its
    /// bound, so that `z` does not wind up while the command cannot follow.
    pub(super) fn integrate_error(&mut self) {
        let c = &self.config;
        let ws = &mut self.ws;
        let saturated = c
            .u_max
            .as_ref()
            .is_some_and(|u_max| (0..c.n_u).any(|i| ws.actor_pass.output[i].abs() >= u_max.of(i)));
        if saturated {
            return;
        }
        for (j, k) in c.integral_rate.iter().enumerate() {
            if *k > 0.0 {
                // ê_j here is against the shifted reference: remove k z.
                let error = ws.e[j] - k * ws.integral[j];
                ws.integral[j] += c.dt_s * error;
            }
        }
    }

    /// The look-ahead of this step: the configured one, its horizon capped
    /// by the plant's rate ([`Preview::plant_cycles`](super::Preview::plant_cycles)),
    /// then stretched to [`Preview::per_dead_time`](super::Preview::per_dead_time)
    /// times the loop's dead time.
    pub(super) fn preview_in_force(&self) -> Option<super::Preview> {
        self.plant_capped_preview().map(|mut p| {
            p.horizon_s = p.horizon_s.max(p.per_dead_time * self.dead_time_s);
            p
        })
    }

    /// No usable sample: act on the prediction made last step, or, before any,
    /// as if on the reference (which commands zero).
    pub(super) fn predict_or_assume(&mut self, acting_t_s: f64) {
        self.estimated = true;
        if self.config.hold_on_loss && self.freshest_measured.is_some() {
            // `x_s` still holds the last sample: act on it again.
            return;
        }
        if self.has_prediction && !self.config.hold_on_loss {
            self.ws.x_s.copy_from(&self.ws.x_hat_next);
        } else {
            self.reference
                .value_into(acting_t_s, self.ws.x_s.as_mut_slice());
        }
    }

    /// Steps 2–5 without learning: observation error, actor, identifier for
    /// both branches, critic values and the TD error.
    pub(super) fn forward(&mut self, t_s: f64) {
        let c = &self.config;
        let ws = &mut self.ws;
        let nx = c.n_x;
        self.reference.value_into(t_s, ws.x_d.as_mut_slice());
        self.reference
            .value_into(t_s + c.dt_s, ws.x_d_next.as_mut_slice());
        shift_by_integral(c, &ws.integral, ws.x_d.as_mut_slice());
        shift_by_integral(c, &ws.integral, ws.x_d_next.as_mut_slice());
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
        if let Some(p) = self.preview_in_force() {
            self.actor_objective += self.preview(t_s, p);
        }
    }
}

/// The reference the controller regulates to under integral action:
/// `x_d − k z` ([`AicConfig::integral_rate`](super::AicConfig::integral_rate)).
pub(super) fn shift_by_integral(c: &super::AicConfig, z: &nalgebra::DVector<f64>, x_d: &mut [f64]) {
    for (j, k) in c.integral_rate.iter().enumerate() {
        x_d[j] -= k * z[j];
    }
}

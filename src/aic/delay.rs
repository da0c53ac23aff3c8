//! Delay compensation: what the controller remembers of its own past
//! ([`History`]), a late sample rolled forward through the commands applied
//! since, and the command weight grown with the loop's dead time
//! ([`super::AicConfig::delay_detune_s`]).

use nalgebra::DVector;

use super::{Controller, MAX_SAMPLE_AGE_STEPS};

/// What delay compensation remembers, per step `j` of the controller's own
/// count: its estimate of the plant state at `j` and the command it sent at
/// `j`. A ring long enough for the oldest usable sample
/// ([`MAX_SAMPLE_AGE_STEPS`]) plus the actuator delay.
#[derive(Debug, Clone)]
pub(super) struct History {
    n_x: usize,
    n_u: usize,
    len: u64,
    x: Vec<f64>,
    u: Vec<f64>,
    /// The first step whose state estimate was written.
    x_from: Option<u64>,
    /// Whether a sample arrived late or commands act late: from then on the
    /// present estimate differs from what the controller acts on.
    pub(super) delayed: bool,
}

impl History {
    pub(super) fn new(n_x: usize, n_u: usize, actuator_delay_steps: u32) -> Self {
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
    pub(super) fn x(&self, step: u64) -> Option<&[f64]> {
        let i = self.slot(step) * self.n_x;
        (self.x_from.is_some_and(|from| step >= from)).then(|| &self.x[i..i + self.n_x])
    }
    pub(super) fn set_x(&mut self, step: u64, x: &[f64]) {
        let i = self.slot(step) * self.n_x;
        self.x[i..i + self.n_x].copy_from_slice(x);
        self.x_from = Some(self.x_from.map_or(step, |from| from.min(step)));
    }
    pub(super) fn u(&self, step: u64) -> &[f64] {
        let i = self.slot(step) * self.n_u;
        &self.u[i..i + self.n_u]
    }
    pub(super) fn set_u(&mut self, step: u64, u: &[f64]) {
        let i = self.slot(step) * self.n_u;
        self.u[i..i + self.n_u].copy_from_slice(u);
    }
}

impl Controller {
    /// The command weight of [`super::AicConfig::delay_detune_s`] for the dead time
    /// seen so far (exactly `R` while there is none).
    pub(super) fn detune_for_delay(&mut self, actuator_delay_steps: u64) {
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
    /// loop's dead time by [`super::AicConfig::delay_detune_s`].
    pub fn command_weight(&self) -> &[f64] {
        &self.ws.command_weight
    }

    /// A sample measured at step `measured`, before the present or with
    /// commands acting late: the identifier learns from it against its
    /// one-step prediction from the estimate of the step before (treated as
    /// given, as a lost sample's estimate is), then the sample is rolled
    /// forward through the commands applied since, to `acting_step`, into
    /// `x_s`. The estimates along the way replace the older ones.
    pub(super) fn compensate(&mut self, x: &[f64], measured: u64, acting_step: u64) {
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
}

//! The loop's time scale from what the controller learns of the plant: the
//! spectral radius `ρ̂` of the identifier's linearisation
//! `A = A_c + ∂F̂/∂x`, estimated by power iteration (one matrix-vector
//! product a step, no allocation), and the look-ahead horizon it sets
//! ([`super::Preview::plant_cycles`]): `T = min(horizon_s, plant_cycles / ρ̂)`
//! (before the dead-time floor of [`super::Preview::per_dead_time`]).
//!
//! Why: a horizon taken from the reference alone (`0.1 / ω_ref`) is far too
//! long for a plant much faster than its reference (a lightly damped
//! pendulum asked to follow a slow sinusoid): over it the explicit Euler
//! preview of a fast oscillation grows without bound, and the actor's
//! look-ahead prices a prediction that means nothing. A tenth of a radian
//! of the plant's own fastest motion keeps it meaningful, whatever the
//! reference.
//!
//! The iteration runs in the identifier's scaled coordinates (`x / s`), where
//! `A` is similar to the physical one (same eigenvalues) and its entries are
//! of comparable size. The rate is the exponential average, over about
//! [`AVERAGED_STEPS`] steps, of the log growth `ln ‖A w‖/‖w‖`: for a complex
//! pair the growth of one product swings, its mean over many is `ln ρ`.

use nalgebra::{DMatrix, DVector};

use super::Controller;

/// The steps the log growth is averaged over.
pub const AVERAGED_STEPS: f64 = 200.0;

/// The power iteration's state.
#[derive(Debug, Clone)]
pub(super) struct PlantRate {
    probe: DVector<f64>,
    next: DVector<f64>,
    jacobian: DMatrix<f64>,
    /// The averaged `ln ρ̂`; `None` before the first product.
    log_rate: Option<f64>,
}

impl PlantRate {
    pub(super) fn new(n_x: usize) -> Self {
        Self {
            probe: DVector::from_element(n_x, 1.0 / (n_x as f64).sqrt()),
            next: DVector::zeros(n_x),
            jacobian: DMatrix::zeros(n_x, n_x),
            log_rate: None,
        }
    }

    /// `ρ̂`, rad/s (`None` before the first step).
    pub(super) fn rate(&self) -> Option<f64> {
        self.log_rate.map(f64::exp)
    }

    /// One power-iteration step on `self.jacobian` (already in scaled
    /// coordinates).
    fn iterate(&mut self) {
        self.next.gemv(1.0, &self.jacobian, &self.probe, 0.0);
        let growth = self.next.norm();
        if !(growth.is_finite() && growth > 0.0) {
            // A null or broken product: start again from the first probe.
            self.probe.fill(1.0 / (self.probe.len() as f64).sqrt());
            return;
        }
        let log_growth = growth.ln();
        self.log_rate = Some(match self.log_rate {
            None => log_growth,
            Some(l) => l + (log_growth - l) / AVERAGED_STEPS,
        });
        self.probe.copy_from(&self.next);
        self.probe /= growth;
    }
}

impl Controller {
    /// One step of the plant-rate estimate at this step's identifier pass.
    pub(super) fn track_plant_rate(&mut self) {
        let Some(rate) = self.plant_rate.as_mut() else {
            return;
        };
        let c = &self.config;
        let ws = &mut self.ws;
        self.identifier.input_jacobian(
            &ws.id_pass_u,
            0,
            &mut rate.jacobian,
            &mut ws.id_hidden_scratch,
        );
        // The identifier's pass is already in scaled inputs (∂F̂/∂(x/s));
        // the rows are rates of physical states: divide them by their scale.
        let n = c.n_x;
        let scale = |k: usize| c.identifier_input_scale.get(k).copied().unwrap_or(1.0);
        for j in 0..n {
            for k in 0..n {
                rate.jacobian[(j, k)] /= scale(j);
            }
            rate.jacobian[(j, j)] += c.a_c[j];
        }
        rate.iterate();
    }

    /// The look-ahead as this step uses it: the configured one with the
    /// horizon the plant's rate allows ([`super::Preview::plant_cycles`]).
    pub(super) fn plant_capped_preview(&self) -> Option<super::Preview> {
        let mut p = self.config.preview?;
        if p.plant_cycles > 0.0 {
            if let Some(rho) = self.plant_rate.as_ref().and_then(PlantRate::rate) {
                p.horizon_s = p.horizon_s.min(p.plant_cycles / rho).max(self.config.dt_s);
            }
        }
        Some(p)
    }

    /// The identifier's plant rate `ρ̂` (rad/s), when it is tracked.
    pub fn plant_rate_rad_s(&self) -> Option<f64> {
        self.plant_rate.as_ref().and_then(PlantRate::rate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On fixed matrices the estimate converges to the spectral radius: a
    /// real dominant eigenvalue, and a lightly damped complex pair (the
    /// growth of one product swings, its mean does not).
    #[test]
    fn power_iteration_finds_the_spectral_radius() {
        let real = DMatrix::from_row_slice(2, 2, &[-3.0, 1.0, 0.0, -0.5]);
        // A pendulum ω_n = 4, ζ = 0.05, in coordinates where the velocity is
        // scaled by 0.5 rad/s: eigenvalues −0.2 ± 3.995i, |λ| = 4.
        let w = 4.0f64;
        let pair = DMatrix::from_row_slice(2, 2, &[0.0, 0.5, -w * w / 0.5, -2.0 * 0.05 * w]);
        for (a, rho) in [(real, 3.0), (pair, 4.0)] {
            let mut r = PlantRate::new(2);
            r.jacobian = a;
            for _ in 0..5000 {
                r.iterate();
            }
            let got = r.rate().unwrap();
            assert!((got - rho).abs() / rho < 0.03, "ρ̂ {got} vs {rho}");
        }
    }

    #[test]
    fn a_null_product_restarts_the_probe() {
        let mut r = PlantRate::new(3);
        r.iterate();
        assert!(r.rate().is_none());
        r.jacobian = DMatrix::identity(3, 3);
        r.iterate();
        assert!((r.rate().unwrap() - 1.0).abs() < 1e-12);
    }
}

//! The identifier: the controller's model of the plant,
//! `x̂⁺(u) = x_s + Δt(A_c x_s + Ŵ_i σ(V̂_i [x_s; u]))`, its one-step
//! prediction for both actuator branches and its learning rule (the stable
//! rule of Talebi et al. with e-modification).

use super::{axpy, Controller};

impl Controller {
    /// ∂L/∂Ŵ_i and ∂L/∂V̂_i (as [`Self::identifier_gradient`]) for a sample `x`
    /// that arrived late, against the identifier's expected one-step
    /// prediction from the state `ws.roll_x` of the step before it with the
    /// input `ws.roll_u` applied then; sets `x̃`.
    pub(super) fn late_identifier_gradient(&mut self, x: &[f64]) {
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
    pub(super) fn identifier_branches(&mut self) {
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

    /// ∂L/∂Ŵ_i and ∂L/∂V̂_i for `L = ½ x̃ᵀ diag(−1/(a_j Δt)) x̃` with the expected
    /// prediction `x̂ = γ̄_c x̂⁺(û) + (1−γ̄_c) x̂⁺(0)` cached from the previous step.
    pub(super) fn identifier_gradient(&mut self) {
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

    pub(super) fn apply_identifier_update(&mut self) {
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
}

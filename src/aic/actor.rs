//! The actor: its gradient step on `J_a` through critic → identifier →
//! actor, the curvature-normalised step, the bound on the command and the
//! look-ahead over the identifier's model ([`super::Preview`]).

use super::{axpy, quad, Controller, Preview};

impl Controller {
    /// Step 6: the actor descends `J_a` (the gradient, normalised with
    /// [`AicConfig::actor_normalized`](super::AicConfig::actor_normalized)).
    pub(super) fn actor_step(&mut self) {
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
    }

    /// Integrates the identifier's model `ẋ = A_c(x − o) + F̂(x, v)` from
    /// `x_s` over the horizon with `v = γ̄_c û` held (explicit Euler, `steps`
    /// steps), with the sensitivity `D = ∂x̂(t+T)/∂v`; returns the preview
    /// objective `ûᵀRû T + V̂(x̂(t+T) − x_d(t+T))` and keeps `ê_p`, `D`.
    pub(super) fn preview(&mut self, t_s: f64, p: Preview) -> f64 {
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
        super::step::shift_by_integral(c, &ws.integral, ws.prev_e.as_mut_slice());
        for j in 0..nx {
            ws.prev_e[j] = ws.prev_y[j] - ws.prev_e[j];
        }
        quad(&ws.command_weight, &ws.u) * p.command_cost_s() + self.critic.value(&ws.prev_e)
    }

    /// ∂J_a/∂Ŵ_a and ∂J_a/∂V̂_a into the workspace (step 6, eqs. actor_update_1/2
    /// with the descent sign and the critic path weighted by γ̄_c).
    pub(super) fn actor_gradient(&mut self) {
        let preview = self.preview_in_force();
        let c = &self.config;
        let ws = &mut self.ws;
        self.critic.gradient(&ws.e_next_u, &mut ws.dv_de);
        // ∂J_a/∂û = 2Rû Δt + γ̄_c Δt ĝᵀ ∇V̂(ê⁺(û)).
        ws.dj_du
            .gemv_tr(c.gamma_c * c.dt_s, &ws.g_hat, &ws.dv_de, 0.0);
        for i in 0..c.n_u {
            ws.dj_du[i] += 2.0 * ws.command_weight[i] * ws.u[i] * c.dt_s;
        }
        if let Some(p) = &preview {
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
    pub(super) fn backpropagate_actor(&mut self) {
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
    pub(super) fn normalize_actor_step(&mut self) {
        let preview = self.preview_in_force();
        let c = &self.config;
        let ws = &mut self.ws;
        let norm = 1.0 + ws.actor_pass.hidden.norm_squared();
        for i in 0..c.n_u {
            // ĝ_iᵀ ∇²V̂ ĝ_i = 2 V̂(ĝ_i) for a quadratic V̂.
            ws.g_col.copy_from(&ws.g_hat.column(i));
            let quad_form = self.critic.value(&ws.g_col);
            let mut floor = 2.0 * ws.command_weight[i] * c.dt_s;
            let mut curvature = floor + 2.0 * c.gamma_c * c.dt_s * c.dt_s * quad_form;
            if let Some(p) = &preview {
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
}

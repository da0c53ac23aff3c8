//! The critic: a value estimate `V̂(e) = Ŵ_c · Ψ(e)` over the quadratic monomials
//! of the tracking error (`e₁², e₁e₂, e₂², …`), as in the paper's eq. (activations),
//! generalised to any state dimension. Quadratic features make `V̂` a quadratic
//! form `eᵀPe`, which is what a value function of a quadratic cost is near zero.
//!
//! Its learning in the controller is here too: the TD semi-gradient step, or
//! the Riccati recursion of the identifier's linearisation that replaces it
//! with the look-ahead's critic from the identifier.

use nalgebra::DVector;

use super::Controller;

/// Number of quadratic monomials of an `n`-vector: `n(n+1)/2`.
pub fn basis_len(n: usize) -> usize {
    n * (n + 1) / 2
}

/// The quadratic basis, ordered `(i, j)` with `i ≤ j`, row by row.
pub fn basis(e: &DVector<f64>, psi: &mut DVector<f64>) {
    let n = e.len();
    let mut k = 0;
    for i in 0..n {
        for j in i..n {
            psi[k] = e[i] * e[j];
            k += 1;
        }
    }
}

/// `Ŵ_c · Ψ(e)` for weights in the order of [`basis`]: the value a critic with
/// these weights gives `e` (the recorder draws the value surface with it).
pub fn quadratic_value(w: &[f64], e: &[f64]) -> f64 {
    let n = e.len();
    let mut k = 0;
    let mut v = 0.0;
    for i in 0..n {
        for j in i..n {
            v += w[k] * e[i] * e[j];
            k += 1;
        }
    }
    v
}

#[derive(Debug, Clone, PartialEq)]
pub struct QuadraticCritic {
    pub w: DVector<f64>,
}

impl QuadraticCritic {
    /// The critic that starts from `V̂(e) = Σ_j p_j e_j²`.
    pub fn diagonal(p: &[f64]) -> Self {
        let n = p.len();
        let mut w = DVector::zeros(basis_len(n));
        let mut k = 0;
        for i in 0..n {
            for j in i..n {
                if i == j {
                    w[k] = p[i];
                }
                k += 1;
            }
        }
        Self { w }
    }

    pub fn value(&self, e: &DVector<f64>) -> f64 {
        quadratic_value(self.w.as_slice(), e.as_slice())
    }

    /// ∇_e V̂(e), written into `grad`.
    pub fn gradient(&self, e: &DVector<f64>, grad: &mut DVector<f64>) {
        grad.fill(0.0);
        let n = e.len();
        let mut k = 0;
        for i in 0..n {
            for j in i..n {
                let w = self.w[k];
                if i == j {
                    grad[i] += 2.0 * w * e[i];
                } else {
                    grad[i] += w * e[j];
                    grad[j] += w * e[i];
                }
                k += 1;
            }
        }
    }
}

impl Controller {
    /// Step 5's learning: the TD semi-gradient step, or with
    /// [`Preview::riccati_rate`](super::Preview::riccati_rate) the Riccati
    /// recursion of the identifier's linearisation.
    pub(super) fn critic_step(&mut self) {
        match self.config.preview {
            Some(p) if p.riccati_rate > 0.0 => self.riccati_step(p.riccati_rate),
            _ => {
                // Critic: semi-gradient TD step, Ŵ_c += η_c δ Ψ(ê).
                basis(&self.ws.e, &mut self.ws.psi);
                self.critic
                    .w
                    .axpy(self.config.eta_critic * self.td_error, &self.ws.psi, 1.0);
            }
        }
    }

    /// One step of the Riccati recursion of [`super::Preview::riccati_rate`] on the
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
    pub(super) fn riccati_step(&mut self, rate: f64) {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    fn critic() -> QuadraticCritic {
        QuadraticCritic {
            w: DVector::from_vec(vec![0.7, -0.3, 1.4, 0.2, 0.5, -0.9]),
        }
    }

    #[test]
    fn quadratic_value_by_hand() {
        // w = [1, 2, 3] over (e1², e1 e2, e2²) at e = (2, −1): 4 − 4 + 3.
        assert_eq!(quadratic_value(&[1.0, 2.0, 3.0], &[2.0, -1.0]), 3.0);
        let c = QuadraticCritic::diagonal(&[2.0, 5.0]);
        assert_eq!(c.value(&DVector::from_vec(vec![1.0, 2.0])), 22.0);
    }

    #[test]
    fn basis_is_the_quadratic_monomials() {
        let e = DVector::from_vec(vec![2.0, 3.0]);
        let mut psi = DVector::zeros(3);
        basis(&e, &mut psi);
        assert_eq!(psi.as_slice(), &[4.0, 6.0, 9.0]);
        assert_eq!(basis_len(3), 6);
        let c = QuadraticCritic::diagonal(&[0.5, 1.0]);
        assert_eq!(c.w.as_slice(), &[0.5, 0.0, 1.0]);
        assert_eq!(c.value(&e), 0.5 * 4.0 + 9.0);
    }

    /// ∂V̂/∂e against central differences.
    #[test]
    fn gradient_wrt_error_matches_finite_difference() {
        let c = critic();
        let e = DVector::from_vec(vec![0.4, -1.2, 0.9]);
        let mut g = DVector::zeros(3);
        c.gradient(&e, &mut g);
        let h = 1e-6;
        for i in 0..3 {
            let (mut ep, mut em) = (e.clone(), e.clone());
            ep[i] += h;
            em[i] -= h;
            let fd = (c.value(&ep) - c.value(&em)) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-8, "e[{i}]: fd {fd} vs {}", g[i]);
        }
    }

    /// ∂V̂/∂Ŵ_c = Ψ(e), against central differences.
    #[test]
    fn gradient_wrt_weights_is_the_basis() {
        let c = critic();
        let e = DVector::from_vec(vec![0.4, -1.2, 0.9]);
        let mut psi = DVector::zeros(6);
        basis(&e, &mut psi);
        let h = 1e-6;
        for k in 0..6 {
            let (mut cp, mut cm) = (c.clone(), c.clone());
            cp.w[k] += h;
            cm.w[k] -= h;
            let fd = (cp.value(&e) - cm.value(&e)) / (2.0 * h);
            assert!((fd - psi[k]).abs() < 1e-8);
        }
    }
}

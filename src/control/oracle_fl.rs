//! Feedback linearisation with the true model ([`OracleFl`]): the upper
//! bound of the comparison, not a controller one could deploy — it knows
//! the plant's `f` and `g` exactly, which AIC has to learn from samples. An
//! upper bound on plants whose states the input reaches within two
//! integrations and whose `g` keeps its rank along the run; where it is not
//! one is said below ("Other structures", "Where `g` loses rank").
//! Built from [`LawContext::model`]; a run whose model is only advertised
//! cannot have it.
//!
//! # The law
//!
//! Input–output linearisation (Isidori, *Nonlinear Control Systems*, 3rd
//! ed., 1995, ch. 4–5; Khalil, *Nonlinear Systems*, 3rd ed., §13.2) at the
//! state `x̂` the law acts on and time `t`: `u` is chosen so that every
//! tracked state's error `e_i = x̂_i − x_d,i` obeys a stable linear error
//! dynamics, each state by the derivative through which the input reaches it.
//!
//! - **A state the input reaches directly** (row `g_i` of `g` non-zero):
//!   `ẋ_i = f_i + g_i u` is asked for `ė_i = −λ_i e_i`, the row
//!   `g_i u = ẋ_d,i − λ_i e_i − f_i`. With only such rows (MIMO, the
//!   tanks, Lotka–Volterra) this is `u = g⁺(ẋ_d − f − K_e e)`,
//!   `K_e = diag(λ_i)`.
//! - **A state one integration away** (`g_i = 0`, so `ẋ_i = f_i(t, x)`
//!   carries no `u`, but `b_i = ∇f_i · g ≠ 0`: relative degree 2, the top
//!   of a chain like SIMO's `x₁`, the VSM's `δ`, a pendulum's angle):
//!   `ẍ_i = ∂f_i/∂t + ∇f_i · f + b_i u` is asked for
//!   `ë_i + k₁ ė_i + k₀ e_i = 0`, with `ė_i = f_i − ẋ_d,i`: the row
//!   `b_i u = ẍ_d,i − (∂f_i/∂t + ∇f_i · f) − k₁ (f_i − ẋ_d,i) − k₀ e_i`.
//!   `∇f` and `∂f/∂t` are central differences of `f`; `ẍ_d` comes from
//!   the reference's sinusoids.
//!
//! The least squares over all rows together would not be an upper bound on
//! a chain: the lower state's direct row (SIMO's `x₂`) asks `ẋ₂` to follow
//! `x₂`'s reference, which does nothing for `x₁` (its error then decays at
//! the open-loop rate of `ẋ₁ = −x₁ + x₂`, or not at all on a pendulum's
//! `ẋ₁ = x₂`). So the relative-degree-2 rows `M₁ u = w₁` come first and the
//! direct rows `M₂ u = w₂` get what they leave (task-priority least squares,
//! Nakamura, Hanafusa & Yoshikawa, "Task-priority based redundancy control
//! of robot manipulators", IJRR 6(2), 1987):
//!
//! `u₁ = M₁⁺ w₁`, `N = I − M₁⁺ M₁`, `u = u₁ + N (M₂ N)⁺ (w₂ − M₂ u₁)`.
//!
//! Once the top state follows its reference with its derivative, the state
//! below follows its own wherever the reference is consistent with the
//! dynamics (SIMO's is: `ẋ_d,1 = −x_d,1 + x_d,2`). With as many
//! relative-degree-2 rows as inputs (SIMO, VSM, pendulums, Van der Pol, the
//! Duffing pair) the direct rows get nothing; with none, `u` is the plain
//! least squares above. Every pseudo-inverse is a damped least squares
//! (`lqr_kf::damping_of`, each stage damped at its own matrix's scale): where `g`
//! is near rank-deficient (MIMO's `g` at `x₁ = −1`, where `u₁` loses its
//! hold on `ẋ₂`) the command stays bounded rather than exploding, and the
//! bound `±u_max` clips it.
//!
//! # The gains: the run's `Q` and `R`
//!
//! Each row's error dynamics is the LQR of what the row leaves, under the
//! run's weights (`r̄` the mean of `R`'s diagonal, evaluated at `x̂` every
//! step, so the gains follow the plant's state-dependent input gain):
//!
//! - **direct row**: `ė_i = g_i u` with cost `q_i e_i² + r̄ ‖u‖²` is the
//!   scalar LQR of input gain `‖g_i‖`: `λ_i = ‖g_i‖ √(q_i / r̄)`. The
//!   feedback part of `u` is then `√(q_i/r̄) e_i` whatever `‖g_i‖`, so it
//!   stays bounded where `g_i` vanishes.
//! - **relative-degree-2 row**, a cascade of two scalar LQRs (the
//!   time-scale separation of singular perturbations: Kokotović, Khalil &
//!   O'Reilly, *Singular Perturbation Methods in Control*, 1986, ch. 6):
//!   the top link `ė_i ≈ a e_i + w`, `a = ∂f_i/∂x_i`, is driven by the
//!   errors of the directly reached states `j` it depends on,
//!   `w = Σ_j c_j e_j`, `c_j = ∂f_i/∂x_j`; the cheapest way to make `w`
//!   costs `ρ w²`, `1/ρ = Σ_j c_j² / q_j`. The scalar LQR of
//!   `ė = a e + w` with cost `q_i e² + ρ w²` has the closed-loop rate
//!   `κ = √(a² + q_i/ρ)`: the slow pole. The lower loop, `s = ė_i + κ e_i`
//!   with `ṡ = … + b_i u` and cost `ρ s² + r̄ ‖u‖²`, has the rate
//!   `μ = ‖b_i‖ √(ρ / r̄)`: the fast pole. So `k₁ = κ + μ`, `k₀ = κ μ`.
//!   On SIMO (`a = −1`, `c = 1`, `q = [0.5, 1]`) `κ = √1.5`: the top state
//!   converges at 1.2 /s while the state below stays within `0.22 e₁` of
//!   its reference, the compromise the LQR of the linearisation also finds
//!   (its cheap-control limit). Pulling the top state harder — the
//!   first-order rate on both poles, `√(q₁/r̄)` = 32 /s — swings `x₂` 4
//!   off its reference in the first 0.1 s, which costs more than it saves
//!   (NRMSE 0.056 over the preset's 20 s, against 0.04 for a Butterworth
//!   pair at `(q₁/r̄)^{1/4}` and 0.02 for the cascade). Where no weighted
//!   state carries the top state's derivative (`1/ρ` infinite or 0) the
//!   row falls back to the LQR of `ë = b_i u` with cost `q_i e² + r̄ u²`
//!   alone: the Butterworth pair `k₀ = ω²`, `k₁ = √2 ω`,
//!   `ω = (‖b_i‖² q_i / r̄)^{1/4}`.
//!
//! Every rate is capped at [`MAX_RATE_PER_STEP`]`/Δt`: with `λΔt ≤ 0.5`
//! holding the command over a step (the law is continuous-time, applied
//! sampled) still leaves the error dynamics close to the ones asked for. A
//! state of weight `q_i = 0` is not tracked (it gets no row).
//!
//! **Other structures.** A state of relative degree 3 or more (`g_i = 0`
//! and `∇f_i · g = 0`: the chain's `x₁` in [`crate::plants::suite::Chain3`],
//! the position of a mass behind an actuator lag) gets no row: it follows
//! its reference only through the states that drive it — when those track
//! and its own dynamics are stable (`ẋ₁ = −x₁ + x₂` is; a lagged mass's
//! `ṗ = v` keeps whatever position offset it had). On such plants this law
//! is not an upper bound. More relative-degree-2 rows than inputs, or rows
//! that contradict each other, get the least-squares compromise.
//!
//! **Where `g` loses rank on the way.** MIMO's reference takes `x₁` through
//! −1 once a period, where `g`'s first column vanishes and no command moves
//! `ẋ₂`. Tracking `x₁` exactly there, this law loses its hold on `x₂` for
//! about 0.1 s each time (`|e₂|` up to 0.05, the command at its bound),
//! while the LQR of the linearisation ([`super::lqr_kf`]) keeps `x₁` a few
//! thousandths off −1 and with it some authority over `x₂`: over the MIMO
//! preset's 30 s, NRMSE 0.0081 here against 0.0068 there. A decoupling law
//! is myopic about such points; only a law that looks ahead (MPC) would be
//! an upper bound through them.
//!
//! # Lost and late samples
//!
//! On a lost sample the law predicts with the true model: `x̂ ← RK4 of f +
//! g u over Δt` with the command it sent ([`crate::plants::Rk4`], the
//! simulator's integrator, so with every command applied the prediction is
//! the plant's next state to the bit). It assumes every command it sent
//! was applied (the step interface carries no actuator acknowledgement; see
//! [`super::lqr_kf`]). A sample measured `d > 0` steps ago replaces the
//! estimate at its step and is rolled forward `d` RK4 steps with the
//! commands sent since (a ring of them, [`MAX_SAMPLE_AGE_STEPS`] long). A
//! sample no newer than the freshest one used, older than
//! [`MAX_SAMPLE_AGE_STEPS`] or than the run, of the wrong length or not
//! finite counts as lost.

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use super::lqr_kf::{check_dimensions, damping_of, DampedLeastSquares, DIFF_STEP};
use super::{clip, usable, ControlLaw, ControllerKind, LawContext, LawSignals};
use crate::aic::{Sample, Telemetry, UMax, MAX_SAMPLE_AGE_STEPS};
use crate::error::FieldError;
use crate::plants::{Plant, Rk4};
use crate::reference::ReferenceSpec;

/// A row of `g` (or of `∇f · g`) whose entries are all at most this fraction
/// of `g`'s largest entry counts as structurally zero: the input does not
/// reach that state through that derivative. The zeros of the plants here
/// are exact; the margin absorbs the rounding of the central differences.
pub const STRUCTURAL_ZERO: f64 = 1e-6;
/// The error rate's bound, in steps: `λ_i Δt ≤ MAX_RATE_PER_STEP`.
pub const MAX_RATE_PER_STEP: f64 = 0.5;

/// Feedback linearisation with the true model, an upper bound (module doc).
pub struct OracleFl {
    model: Arc<dyn Plant>,
    n_x: usize,
    n_u: usize,
    dt_s: f64,
    reference: ReferenceSpec,
    q: Vec<f64>,
    r: Vec<f64>,
    u_max: UMax,
    x0: Vec<f64>,
    gains: GainRule,
    /// The state the law acts on: the sample, or the model's prediction.
    x_hat: Vec<f64>,
    /// The commands sent, a ring of [`MAX_SAMPLE_AGE_STEPS`] + 1 steps.
    sent: Vec<f64>,
    rk4: Rk4,
    ws: Workspace,
    u: Vec<f64>,
    signals: LawSignals,
    steps_taken: u64,
    freshest_measured: Option<u64>,
}

/// How the run's `Q` and `R` become each row's gains (module doc, "The
/// gains").
#[derive(Debug, Clone)]
struct GainRule {
    q: Vec<f64>,
    /// `r̄`, the mean of `R`'s diagonal.
    r_mean: f64,
    /// [`MAX_RATE_PER_STEP`]` / Δt`.
    max_rate: f64,
}

impl GainRule {
    /// `√(weight / r̄)`, the scalar LQR's gain per unit input gain
    /// (unbounded when commands cost nothing).
    fn per_input_gain(&self, weight: f64) -> f64 {
        if self.r_mean > 0.0 {
            (weight / self.r_mean).sqrt()
        } else {
            f64::INFINITY
        }
    }

    /// `λ_i` of a row the input reaches directly with gain `‖g_i‖`.
    fn direct(&self, i: usize, input_gain: f64) -> f64 {
        (input_gain * self.per_input_gain(self.q[i])).min(self.max_rate)
    }

    /// `(k₀, k₁)` of a relative-degree-2 row `i`: `drift` is `∇f_i`,
    /// `input_gain` is `‖b_i‖`, `reached(j)` whether the input reaches state
    /// `j` directly.
    fn chain(
        &self,
        i: usize,
        drift: &[f64],
        input_gain: f64,
        reached: impl Fn(usize) -> bool,
    ) -> (f64, f64) {
        let a = drift[i];
        let inverse_rho: f64 = (0..drift.len())
            .filter(|&j| j != i && reached(j) && drift[j] != 0.0)
            .map(|j| drift[j] * drift[j] / self.q[j])
            .sum();
        if inverse_rho > 0.0 && inverse_rho.is_finite() {
            let rho = 1.0 / inverse_rho;
            let slow = (a * a + self.q[i] / rho).sqrt().min(self.max_rate);
            let fast = (input_gain * self.per_input_gain(rho)).min(self.max_rate);
            (slow * fast, slow + fast)
        } else {
            let omega = (input_gain * self.per_input_gain(self.q[i]))
                .sqrt()
                .min(self.max_rate);
            (omega * omega, std::f64::consts::SQRT_2 * omega)
        }
    }
}

/// The buffers of one command, sized once.
struct Workspace {
    x_d_rate: Vec<f64>,
    x_d_acceleration: Vec<f64>,
    f: Vec<f64>,
    /// Row-major `n_x × n_u`, as [`Plant::g`] writes it.
    g: Vec<f64>,
    probe: Vec<f64>,
    f_plus: Vec<f64>,
    f_minus: Vec<f64>,
    /// `∇f`, row-major `n_x × n_x`.
    drift_jacobian: Vec<f64>,
    /// `∂f/∂t + (∇f) f`, per state.
    lie_f: Vec<f64>,
    /// `(∇f) g`, row-major `n_x × n_u`.
    lie_g: Vec<f64>,
    /// The relative-degree-2 rows `M₁`, `w₁` (zero rows: no equation).
    outer: DMatrix<f64>,
    outer_w: DVector<f64>,
    /// The direct rows `M₂`, `w₂`.
    inner: DMatrix<f64>,
    inner_w: DVector<f64>,
    least_squares: DampedLeastSquares,
    u_outer: DVector<f64>,
    /// `N = I − M₁⁺M₁`.
    null: DMatrix<f64>,
    inner_null: DMatrix<f64>,
    residual: DVector<f64>,
    z: DVector<f64>,
    command: DVector<f64>,
}

impl Workspace {
    fn new(n_x: usize, n_u: usize) -> Self {
        Self {
            x_d_rate: vec![0.0; n_x],
            x_d_acceleration: vec![0.0; n_x],
            f: vec![0.0; n_x],
            g: vec![0.0; n_x * n_u],
            probe: vec![0.0; n_x],
            f_plus: vec![0.0; n_x],
            f_minus: vec![0.0; n_x],
            drift_jacobian: vec![0.0; n_x * n_x],
            lie_f: vec![0.0; n_x],
            lie_g: vec![0.0; n_x * n_u],
            outer: DMatrix::zeros(n_x, n_u),
            outer_w: DVector::zeros(n_x),
            inner: DMatrix::zeros(n_x, n_u),
            inner_w: DVector::zeros(n_x),
            least_squares: DampedLeastSquares::new(n_u),
            u_outer: DVector::zeros(n_u),
            null: DMatrix::zeros(n_u, n_u),
            inner_null: DMatrix::zeros(n_x, n_u),
            residual: DVector::zeros(n_x),
            z: DVector::zeros(n_u),
            command: DVector::zeros(n_u),
        }
    }
}

impl OracleFl {
    pub fn new(ctx: &LawContext<'_>) -> Result<OracleFl, FieldError> {
        let model = ctx.require_model(ControllerKind::OracleFl)?;
        check_dimensions(ctx, model.as_ref())?;
        let (n_x, n_u) = (ctx.n_x, ctx.n_u);
        let ring = (MAX_SAMPLE_AGE_STEPS + 1) as usize;
        Ok(OracleFl {
            n_x,
            n_u,
            dt_s: ctx.dt_s,
            reference: ctx.reference.clone(),
            q: ctx.q.to_vec(),
            r: ctx.r.to_vec(),
            u_max: ctx.u_max.clone(),
            x0: ctx.x0.to_vec(),
            gains: GainRule {
                q: ctx.q.to_vec(),
                r_mean: ctx.r.iter().sum::<f64>() / n_u.max(1) as f64,
                max_rate: MAX_RATE_PER_STEP / ctx.dt_s,
            },
            x_hat: ctx.x0.to_vec(),
            sent: vec![0.0; ring * n_u],
            rk4: Rk4::new(n_x, n_u),
            ws: Workspace::new(n_x, n_u),
            u: vec![0.0; n_u],
            signals: LawSignals::new(n_x, n_u),
            steps_taken: 0,
            freshest_measured: None,
            model,
        })
    }

    fn slot(&self, step: u64) -> usize {
        (step % (MAX_SAMPLE_AGE_STEPS + 1)) as usize * self.n_u
    }

    /// The linearising command at `x̂` into `u` (module doc); `x_d` is in
    /// the signals already.
    fn linearising_command(&mut self, t_s: f64) {
        let model = self.model.as_ref();
        let (n_x, n_u) = (self.n_x, self.n_u);
        let ws = &mut self.ws;
        let x = &self.x_hat;
        let x_d = &self.signals.x_d;
        self.reference.rate_into(t_s, &mut ws.x_d_rate);
        reference_acceleration_into(&self.reference, t_s, &mut ws.x_d_acceleration);
        model.f(t_s, x, &mut ws.f);
        model.g(t_s, x, &mut ws.g);
        let zero = STRUCTURAL_ZERO * ws.g.iter().fold(0.0, |m: f64, g| m.max(g.abs()));
        let reaches = |row: &[f64]| row.iter().any(|v| v.abs() > zero);
        let norm = |row: &[f64]| row.iter().map(|v| v * v).sum::<f64>().sqrt();
        let tracked = |i: usize| self.q[i] > 0.0;
        if (0..n_x).any(|i| tracked(i) && !reaches(&ws.g[i * n_u..(i + 1) * n_u])) {
            drift_derivatives(model, t_s, x, n_u, ws);
        }
        ws.outer.fill(0.0);
        ws.outer_w.fill(0.0);
        ws.inner.fill(0.0);
        ws.inner_w.fill(0.0);
        for i in (0..n_x).filter(|&i| tracked(i)) {
            let e = x[i] - x_d[i];
            let row = i * n_u..(i + 1) * n_u;
            if reaches(&ws.g[row.clone()]) {
                for (c, g) in ws.g[row.clone()].iter().enumerate() {
                    ws.inner[(i, c)] = *g;
                }
                let rate = self.gains.direct(i, norm(&ws.g[row]));
                ws.inner_w[i] = ws.x_d_rate[i] - rate * e - ws.f[i];
            } else if reaches(&ws.lie_g[row.clone()]) {
                for (c, b) in ws.lie_g[row.clone()].iter().enumerate() {
                    ws.outer[(i, c)] = *b;
                }
                let g = &ws.g;
                let (k0, k1) = self.gains.chain(
                    i,
                    &ws.drift_jacobian[i * n_x..(i + 1) * n_x],
                    norm(&ws.lie_g[row]),
                    |j| reaches(&g[j * n_u..(j + 1) * n_u]),
                );
                let e_rate = ws.f[i] - ws.x_d_rate[i];
                ws.outer_w[i] = ws.x_d_acceleration[i] - ws.lie_f[i] - k1 * e_rate - k0 * e;
            }
        }
        prioritised_least_squares(ws);
        self.u.copy_from_slice(ws.command.as_slice());
        clip(&mut self.u, &self.u_max);
    }
}

/// `u = u₁ + N (M₂N)⁺ (w₂ − M₂u₁)`, `u₁ = M₁⁺w₁`, `N = I − M₁⁺M₁` into
/// `ws.command` (module doc). With no outer row `u₁ = 0` and `N = I`.
fn prioritised_least_squares(ws: &mut Workspace) {
    let lambda_outer = damping_of(&ws.outer);
    ws.least_squares
        .solve(&ws.outer, &ws.outer_w, lambda_outer, &mut ws.u_outer);
    ws.least_squares
        .reach(&ws.outer, lambda_outer, &mut ws.null);
    ws.null.neg_mut();
    for i in 0..ws.null.nrows() {
        ws.null[(i, i)] += 1.0;
    }
    ws.inner.mul_to(&ws.null, &mut ws.inner_null);
    ws.residual.copy_from(&ws.inner_w);
    ws.residual.gemv(-1.0, &ws.inner, &ws.u_outer, 1.0);
    // Damped at the direct rows' own scale, not at M₂N's: a direction the
    // outer rows took (N ≈ 0 there) must not be amplified back.
    let lambda_inner = damping_of(&ws.inner);
    ws.least_squares
        .solve(&ws.inner_null, &ws.residual, lambda_inner, &mut ws.z);
    ws.command.copy_from(&ws.u_outer);
    ws.command.gemv(1.0, &ws.null, &ws.z, 1.0);
}

/// `∇f` into `ws.drift_jacobian`, `∂f/∂t + (∇f) f` into `ws.lie_f` and
/// `(∇f) g` into `ws.lie_g`, by central differences of `f` in each state
/// (steps relative to the state's size) and in time (`ws.f`, `ws.g` hold
/// `f`, `g` at `x`).
fn drift_derivatives(model: &dyn Plant, t_s: f64, x: &[f64], n_u: usize, ws: &mut Workspace) {
    let n_x = x.len();
    ws.probe.copy_from_slice(x);
    for j in 0..n_x {
        let h = DIFF_STEP * x[j].abs().max(1.0);
        ws.probe[j] = x[j] + h;
        let h_plus = ws.probe[j] - x[j];
        model.f(t_s, &ws.probe, &mut ws.f_plus);
        ws.probe[j] = x[j] - h;
        let h_minus = x[j] - ws.probe[j];
        model.f(t_s, &ws.probe, &mut ws.f_minus);
        ws.probe[j] = x[j];
        for i in 0..n_x {
            ws.drift_jacobian[i * n_x + j] = (ws.f_plus[i] - ws.f_minus[i]) / (h_plus + h_minus);
        }
    }
    let tau = DIFF_STEP * t_s.abs().max(1.0);
    model.f(t_s + tau, x, &mut ws.f_plus);
    model.f(t_s - tau, x, &mut ws.f_minus);
    for i in 0..n_x {
        let row = &ws.drift_jacobian[i * n_x..(i + 1) * n_x];
        let along_f: f64 = row.iter().zip(&ws.f).map(|(d, f)| d * f).sum();
        ws.lie_f[i] = along_f + (ws.f_plus[i] - ws.f_minus[i]) / (2.0 * tau);
        for c in 0..n_u {
            ws.lie_g[i * n_u + c] = row
                .iter()
                .enumerate()
                .map(|(j, d)| d * ws.g[j * n_u + c])
                .sum();
        }
    }
}

/// `ẍ_d(t)` of a reference of sinusoids: `−Σ a ω² sin(ωt + φ)` per state.
fn reference_acceleration_into(reference: &ReferenceSpec, t_s: f64, out: &mut [f64]) {
    for (o, state) in out.iter_mut().zip(&reference.states) {
        *o = -state
            .sinusoids
            .iter()
            .map(|s| {
                s.amplitude * s.omega_rad_s.powi(2) * (s.omega_rad_s * t_s + s.phase_rad).sin()
            })
            .sum::<f64>();
    }
}

impl ControlLaw for OracleFl {
    fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64] {
        let k = self.steps_taken;
        let freshest = self.freshest_measured;
        let sample = usable(sample, self.n_x).filter(|s| {
            s.age_steps <= k.min(MAX_SAMPLE_AGE_STEPS)
                && freshest.is_none_or(|m| k - s.age_steps > m)
        });
        if let Some(s) = sample {
            let measured = k - s.age_steps;
            self.x_hat.copy_from_slice(s.x);
            for j in measured..k {
                let t_j = t_s - (k - j) as f64 * self.dt_s;
                let slot = self.slot(j);
                let u_j = &self.sent[slot..slot + self.n_u];
                self.rk4
                    .step(self.model.as_ref(), t_j, self.dt_s, &mut self.x_hat, u_j);
            }
            self.freshest_measured = Some(measured);
        }
        self.signals
            .observe(&self.x_hat, &self.reference, t_s, sample.is_none());
        self.linearising_command(t_s);
        self.signals.u.copy_from_slice(&self.u);
        self.signals.stage_cost(&self.q, &self.r);

        let slot = self.slot(k);
        self.sent[slot..slot + self.n_u].copy_from_slice(&self.u);
        self.rk4.step(
            self.model.as_ref(),
            t_s,
            self.dt_s,
            &mut self.x_hat,
            &self.u,
        );
        self.steps_taken += 1;
        &self.u
    }

    fn telemetry(&mut self) -> Telemetry<'_> {
        self.signals.telemetry()
    }

    fn reset(&mut self) {
        self.x_hat.copy_from_slice(&self.x0);
        self.u.fill(0.0);
        self.signals = LawSignals::new(self.n_x, self.n_u);
        self.steps_taken = 0;
        self.freshest_measured = None;
    }

    fn kind(&self) -> ControllerKind {
        ControllerKind::OracleFl
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::lqr_kf::tests::{
        closed_loop, late_sample_rolls_forward, DoubleIntegrator, Scalar, Setup,
    };
    use crate::plants::Simo;
    use crate::reference::SignalSpec;

    fn constant_setup(model: Arc<dyn Plant>, x_d: &[f64], q: &[f64], r: &[f64]) -> Setup {
        Setup {
            reference: ReferenceSpec::new(x_d.iter().map(|&v| SignalSpec::constant(v)).collect()),
            x0: vec![0.0; x_d.len()],
            q: q.to_vec(),
            r: r.to_vec(),
            u_max: UMax::One(1e9),
            dt_s: 0.01,
            model,
        }
    }

    #[test]
    fn one_command_by_hand_on_a_scalar_plant() {
        // ẋ = −x + 2u, x_d = 1, q = 4, r = 1: λ = |g| √(q/r) = 4, and at
        // x = 0.5 u = (ẋ_d − f − λ e) / g = (0 + 0.5 + 2) / 2 = 1.25.
        let setup = constant_setup(Arc::new(Scalar { a: -1.0, b: 2.0 }), &[1.0], &[4.0], &[1.0]);
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let u = law.step_sample(0.0, Some(Sample::fresh(&[0.5])))[0];
        assert!((u - 1.25).abs() < 1e-5, "{u}");
        // The bound clips it.
        let mut bounded = setup;
        bounded.u_max = UMax::One(0.5);
        let mut law = OracleFl::new(&bounded.context()).unwrap();
        assert_eq!(law.step_sample(0.0, Some(Sample::fresh(&[0.5]))), &[0.5]);
    }

    #[test]
    fn the_rate_is_capped_by_the_step() {
        // λ = 2 √(1e12) is capped at 0.5 / 0.01 = 50: u = (0.5 + 25) / 2.
        let setup = constant_setup(
            Arc::new(Scalar { a: -1.0, b: 2.0 }),
            &[1.0],
            &[1e6],
            &[1e-6],
        );
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let u = law.step_sample(0.0, Some(Sample::fresh(&[0.5])))[0];
        assert!((u - 12.75).abs() < 1e-4, "{u}");
    }

    #[test]
    fn a_chain_corrects_its_top_state_through_the_second_derivative() {
        // ẍ = u, x_d = 0, Q = I, R = 1: a = 0, c = 1, ρ = 1, so κ = 1,
        // μ = 1: ë + 2ė + e = 0. At x = [1, 0]: u = −1; at [0, 1]: ė = 1,
        // u = −2. The velocity's own row alone (λ = 1) would ask 0 and −1.
        let setup = constant_setup(
            Arc::new(DoubleIntegrator { b: 1.0 }),
            &[0.0, 0.0],
            &[1.0, 1.0],
            &[1.0],
        );
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let u = law.step_sample(0.0, Some(Sample::fresh(&[1.0, 0.0])))[0];
        assert!((u + 1.0).abs() < 1e-5, "{u}");
        law.reset();
        let u = law.step_sample(0.0, Some(Sample::fresh(&[0.0, 1.0])))[0];
        assert!((u + 2.0).abs() < 1e-5, "{u}");
    }

    #[test]
    fn a_chain_whose_lower_state_is_free_gets_the_butterworth_pair() {
        // q₂ = 0: no weighted state carries ẋ₁, so ω = (b² q₁/r)^{1/4} = 1,
        // ë + √2 ė + e = 0: at [0, 1] u = −√2.
        let setup = constant_setup(
            Arc::new(DoubleIntegrator { b: 1.0 }),
            &[0.0, 0.0],
            &[1.0, 0.0],
            &[1.0],
        );
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let u = law.step_sample(0.0, Some(Sample::fresh(&[0.0, 1.0])))[0];
        assert!((u + std::f64::consts::SQRT_2).abs() < 1e-5, "{u}");
    }

    #[test]
    fn simo_gains_by_hand() {
        // At x = x_d(0) = [0, 1] moving along the reference, the chain's row
        // has a = −1, c = 1, ρ = q₂ = 1: κ = √(1 + 0.5), μ = |g₂| √(1/r̄) =
        // 3 √2000; with e = 0 and ė = 0 only the feed-forward is left:
        // b u = ẍ_d − L_f f₁, b = g₂ = 3, L_f f₁ = −f₁ + f₂ = −1 + 4,
        // ẍ_d,1 = −sin 0 = 0: u = −1. An error of 0.01 in x₁ adds
        // −κ μ 0.01 / 3.
        let (setup, _) = Setup::of_preset("simo");
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let u = law.step_sample(0.0, Some(Sample::fresh(&[0.0, 1.0])))[0];
        assert!((u + 1.0).abs() < 1e-5, "{u}");
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let x = [0.01, 1.0];
        let u_off = law.step_sample(0.0, Some(Sample::fresh(&x)))[0];
        // The drift at x moves too: recompute the feed-forward there.
        let mut f = [0.0; 2];
        Simo.f(0.0, &x, &mut f);
        let b = (0.02f64).cos() + 2.0;
        // L_f f₁ = −f₁ + f₂; ė₁ = f₁ − ẋ_d,1 = f₁ − 1.
        let (kappa, mu) = (1.5f64.sqrt(), b * 2000f64.sqrt());
        let expected = (-(-f[0] + f[1]) - (kappa + mu) * (f[0] - 1.0) - kappa * mu * 0.01) / b;
        assert!(
            (u_off - expected).abs() < 1e-4 * expected.abs(),
            "{u_off} vs {expected}"
        );
    }

    #[test]
    fn on_simo_a_lost_sample_is_one_rk4_step_of_the_true_model() {
        let (setup, _) = Setup::of_preset("simo");
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let x = [0.3, -0.2];
        let u0 = law.step_sample(0.0, Some(Sample::fresh(&x))).to_vec();
        let mut expected = x.to_vec();
        Rk4::new(2, 1).step(&Simo, 0.0, setup.dt_s, &mut expected, &u0);
        law.step_sample(setup.dt_s, None);
        let tel = law.telemetry();
        assert!(tel.estimated);
        assert_eq!(tel.x_s, &expected[..]);
    }

    #[test]
    fn a_late_sample_is_rolled_forward_through_the_commands_sent() {
        let (setup, _) = Setup::of_preset("simo");
        // The true model's predictor: the roll-forward itself.
        late_sample_rolls_forward(&mut OracleFl::new(&setup.context()).unwrap(), 1e-14);
    }

    #[test]
    fn a_bad_sample_counts_as_lost() {
        let (setup, _) = Setup::of_preset("simo");
        let t = setup.dt_s;
        let mut reference = OracleFl::new(&setup.context()).unwrap();
        reference.step_sample(0.0, Some(Sample::fresh(&setup.x0)));
        let u_lost = reference.step_sample(t, None).to_vec();
        let too_old = Sample {
            x: &setup.x0,
            age_steps: 2,
        };
        let bad: [Sample<'_>; 4] = [
            Sample::fresh(&[f64::NAN, 0.0]),
            Sample::fresh(&[0.1, f64::NEG_INFINITY]),
            Sample::fresh(&[0.1]),
            too_old,
        ];
        for sample in bad {
            let mut law = OracleFl::new(&setup.context()).unwrap();
            law.step_sample(0.0, Some(Sample::fresh(&setup.x0)));
            assert_eq!(law.step_sample(t, Some(sample)), &u_lost[..]);
            assert!(law.telemetry().estimated);
        }
    }

    #[test]
    fn reset_replays_the_same_commands() {
        let (setup, sc) = Setup::of_preset("vsm");
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let run = |law: &mut OracleFl| {
            let mut x = sc.x0.clone();
            let mut out = Vec::new();
            for k in 0..200 {
                x[0] += 1e-4;
                let sample = (k % 4 != 1).then(|| Sample::fresh(&x));
                out.extend_from_slice(law.step_sample(k as f64 * sc.dt_s, sample));
            }
            out
        };
        let first = run(&mut law);
        law.reset();
        assert_eq!(first, run(&mut law));
    }

    #[test]
    fn needs_the_model() {
        let (setup, _) = Setup::of_preset("simo");
        let mut ctx = setup.context();
        ctx.model = None;
        let err = OracleFl::new(&ctx).err().unwrap();
        assert!(err.reason.contains("oracle_fl"), "{err}");
    }

    #[test]
    fn closed_loop_on_simo_without_loss_tracks_closely() {
        let (setup, sc) = Setup::of_preset("simo");
        let steps = (sc.duration_s / sc.dt_s).round() as usize;
        let mut law = OracleFl::new(&setup.context()).unwrap();
        let (nrmse, ns) = closed_loop(&mut law, &setup, steps, (0.0, 0.0), 1);
        eprintln!("oracle_fl simo: NRMSE {nrmse:.4} without loss; {ns:.0} ns/step");
        assert!(nrmse < 0.05, "{nrmse}");
    }

    #[test]
    fn closed_loop_with_loss_stays_close() {
        // Seen: SIMO 0.0211 in all three, MIMO 0.0081, 0.0081, 0.0120 (the
        // model is exact, so a lost sample costs nothing; a lost command
        // does).
        for name in ["simo", "mimo"] {
            let (setup, sc) = Setup::of_preset(name);
            let steps = (sc.duration_s / sc.dt_s).round() as usize;
            let mut law = OracleFl::new(&setup.context()).unwrap();
            for losses in [(0.0, 0.0), (0.2, 0.0), (0.2, 0.2)] {
                law.reset();
                let (nrmse, ns) = closed_loop(&mut law, &setup, steps, losses, 1);
                eprintln!(
                    "oracle_fl {name}: NRMSE {nrmse:.4} at (sensor, actuator) loss {losses:?}; \
                     {ns:.0} ns/step"
                );
                assert!(nrmse < 0.03, "{name} at {losses:?}: {nrmse}");
            }
        }
    }
}

//! LQR with a Kalman filter ([`LqrKf`]): the baseline a control engineer
//! would build from the plant's model, run over the same lossy links as AIC.
//! Model-based: it is built from [`LawContext::model`] and refuses a run
//! whose model is only advertised.
//!
//! # Regulator: LQR along the reference
//!
//! At step `k` (time `t`) the law linearises the discrete model the command
//! acts through, `x⁺ = x + Δt (f(t, x) + g(t, x) u)`, at the reference point
//! `x_d(t)` and the feed-forward `u_ff` that best makes the model follow the
//! reference there,
//!
//! `u_ff = argmin ‖g(t, x_d) u − (ẋ_d − f(t, x_d))‖²` (least squares
//! damped as `damping_of` says; clipped to `±u_max` before the model is
//! linearised at it, since a command beyond the bound never acts),
//!
//! `A = I + Δt ∂(f + g u_ff)/∂x |_{x_d}` (central differences of `f` and
//! `g`), `B = Δt g(t, x_d)`. The gain is the LQR of `(A, B)` with the run's
//! weights per step, `Q Δt` and `R Δt` (so that the sum of stage costs
//! approximates the integral the continuous weights mean), from the
//! discrete algebraic Riccati equation (DARE)
//!
//! `P = QΔt + AᵀPA − γ̄_c AᵀPB (RΔt + BᵀPB)⁻¹ BᵀPA`,
//! `K = (RΔt + BᵀPB)⁻¹ BᵀPA`,
//!
//! `γ̄_c` the actuator link's delivery probability: the optimal gain when
//! each command reaches the plant with probability `γ̄_c` and zero acts
//! otherwise (Schenato et al., "Foundations of control and estimation over
//! lossy networks", Proc. IEEE 95(1), 2007, TCP-like case); `γ̄_c = 1` is
//! the plain DARE.
//!
//! and the command is `u = clip(u_ff − K (x̂ − x_d), ±u_max)`, `x̂` the
//! filter's estimate.
//!
//! The DARE is solved by its fixed-point (Riccati) iteration, warm-started:
//! construction iterates it to convergence at `x_d(0)`; every step then
//! re-linearises and takes [`RICCATI_ITERATIONS_PER_STEP`] iterations from
//! the last `P`. One iteration brings `P` closer to the fixed point by about
//! `ρ(A − BK)² ≈ 1 − 2λΔt`, `λ` the slowest closed-loop rate, so `P` follows
//! the moving fixed point with a time constant of about `1/(2Nλ)` (0.1 s on
//! SIMO, whose slow pole is 1.2 /s) while the linearisation moves at the
//! reference's pace (about 1 rad/s): along the SIMO and MIMO presets `K`
//! stays within 0.1 % of the DARE of the same linearisation iterated to
//! convergence (checked every second of the first six). A failed iteration
//! (`RΔt + BᵀPB` not positive definite, a non-finite `P`) keeps the last
//! `P` and `K`.
//!
//! # Estimator: Kalman filter with intermittent observations
//!
//! The filter of Sinopoli et al., "Kalman filtering with intermittent
//! observations" (IEEE TAC 49(9), 2004), extended to the nonlinear model
//! (EKF): every step predicts, and corrects only when a sample arrived —
//! the arrival indicator `γ_k` of the paper multiplies the gain:
//!
//! - predict: `x̂⁺ = RK4 of the model over Δt` with the command sent,
//!   `Σ⁺ = F Σ Fᵀ + W`, `F = I + Δt ∂(f + g u)/∂x |_{x̂, u}`;
//! - update (sample `y`, the full state): `L = Σ (Σ + V)⁻¹`,
//!   `x̂ ← x̂ + L (y − x̂)`, `Σ ← (I − L) Σ`.
//!
//! The sensor is the full state and the model is the plant, so the
//! covariances say only how much to trust each: `W = `[`PROCESS_NOISE_RATE`]` Δt I`
//! stands for what the model misses (chiefly a command the actuator link
//! dropped, which the plant replaced by 0), `V = `[`MEASUREMENT_VARIANCE`]` I`
//! for a sensor far more precise than that. With `W ≫ V` an arrived sample
//! all but replaces the estimate (`L ≈ I − V/Σ`), and over a burst of losses
//! `Σ` grows as the model's uncertainty does. Before any sample the filter
//! starts at the run's initial state (known to the controller side,
//! [`LawContext::x0`]) with `Σ = W`.
//!
//! # Which command the plant applied
//!
//! The actuator link is acknowledged (TCP-like, Schenato et al.,
//! "Foundations of control and estimation over lossy networks", Proc. IEEE
//! 95(1), 2007): after each step the plant tells which command it applied
//! ([`ControlLaw::acknowledge`]; over the bus on the next sensor frame,
//! which crosses even when its sample is lost). The filter predicts with the
//! command it sent, and when the acknowledgement names another (zero or the
//! held command for a lost one, an older one a delay let through) it
//! predicts that step again from its posterior with the command applied, and
//! keeps that command in its history (a late sample re-rolls with it). With
//! the acknowledgement the estimation error does not depend on the commands
//! lost, which is what makes the `γ̄_c` Riccati above the optimal gain of the
//! TCP-like case. A plant that does not acknowledge (an older one, a plant
//! service that leaves the field out) leaves the filter predicting with the
//! command sent, as if every command arrived. An acknowledgement of any but
//! the last step, or of another length, is ignored.
//!
//! # A delayed actuator
//!
//! A command sent at step `k` over an actuator link that delays it `d`
//! steps ([`LawContext::actuator_delay_steps`]) acts at `k + d`. The law
//! then regulates the state it will act on: the estimate of step `k` rolled
//! forward over the `d` commands already in flight (sent at `k − d … k −
//! 1`, each expected to arrive; zero before any can have), with the model's
//! RK4 — a Smith predictor on the model — and linearises at the reference
//! of `k + d`. The filter's own prediction of step `k` uses the command
//! expected to act then (the one sent at `k − d`) until the acknowledgement
//! says which one did. The signals show that acting state and the reference
//! of its step. Without delay this is the estimate and the present
//! reference, as above.
//!
//! # A late sample
//!
//! A sample measured `d > 0` steps ago is fused at the step it was measured
//! and the estimate rolled forward again: the filter keeps, per step, its
//! prior (`x̂`, `Σ`) and the command it sent (`History`), restores the
//! prior of the measured step, corrects it with the sample and repeats
//! predict over the `d` steps since with the commands sent then. This is
//! re-filtering, the exact way to fuse an out-of-sequence measurement, at a
//! cost of `d` predictions. A sample no newer than the freshest one fused,
//! older than [`MAX_SAMPLE_AGE_STEPS`] or than the run counts as lost (its
//! information is already in the estimate, or out of the history).

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use super::{clip, usable, ControlLaw, ControllerKind, LawContext, LawSignals};
use crate::aic::{Sample, Telemetry, UMax, MAX_SAMPLE_AGE_STEPS};
use crate::error::FieldError;
use crate::plants::{Plant, Rk4};
use crate::reference::ReferenceSpec;

/// Riccati iterations per step after a re-linearisation (see the module doc
/// for why a few suffice once warm-started).
pub const RICCATI_ITERATIONS_PER_STEP: usize = 4;
/// Construction's Riccati iteration stops when no entry of `P` moves by more
/// than this fraction of `P`'s largest entry …
pub const RICCATI_TOLERANCE: f64 = 1e-12;
/// … or after this many iterations (a slow closed loop, `λΔt` ~ 1e-4,
/// converges in a few 10⁵; an unstabilisable one never does).
pub const RICCATI_MAX_ITERATIONS: usize = 200_000;
/// The filter's process-noise intensity (state units² per second): `W =
/// PROCESS_NOISE_RATE · Δt · I` per step.
pub const PROCESS_NOISE_RATE: f64 = 1e-2;
/// The filter's measurement variance (state units²): `V = MEASUREMENT_VARIANCE · I`.
pub const MEASUREMENT_VARIANCE: f64 = 1e-8;
/// Relative step of the central differences, about `ε^{1/3}` (the step that
/// balances the `O(h²)` truncation against rounding `ε/h`).
pub(super) const DIFF_STEP: f64 = 6e-6;
/// The damping of the least squares both model-based laws solve, relative to
/// the mean squared column norm of the matrix ([`damping_of`]).
pub(super) const LEAST_SQUARES_DAMPING: f64 = 1e-6;

/// LQR on the model's linearisation along the reference, with a Kalman
/// filter that predicts on a lost sample (module doc).
pub struct LqrKf {
    model: Arc<dyn Plant>,
    n_x: usize,
    dt_s: f64,
    reference: ReferenceSpec,
    q: Vec<f64>,
    r: Vec<f64>,
    u_max: UMax,
    x0: Vec<f64>,
    riccati: Riccati,
    /// The Riccati solution and gain at construction, restored by `reset`.
    constructed_p: DMatrix<f64>,
    constructed_k: DMatrix<f64>,
    kalman: Kalman,
    history: History,
    discretisation: Discretisation,
    least_squares: DampedLeastSquares,
    rk4: Rk4,
    x_d_rate: Vec<f64>,
    g_at_reference: DMatrix<f64>,
    model_mismatch: DVector<f64>,
    u_ff: DVector<f64>,
    error: DVector<f64>,
    command: DVector<f64>,
    u: Vec<f64>,
    /// The command of a step being re-rolled, copied out of the history.
    u_roll: Vec<f64>,
    signals: LawSignals,
    steps_taken: u64,
    freshest_measured: Option<u64>,
    /// The last step's posterior (after its sample, before its prediction)
    /// and time: where an acknowledgement predicts from again.
    posterior_x: DVector<f64>,
    posterior_p: DMatrix<f64>,
    last_t_s: f64,
    /// The steps a command takes to act (module doc, "A delayed actuator").
    actuator_delay_steps: u64,
    /// The commands sent, per step (a ring as long as the history): those
    /// still in flight act over the next `actuator_delay_steps` steps.
    sent: Vec<f64>,
    /// The state the command of this step acts on: the estimate rolled
    /// forward over the commands in flight.
    x_acting: Vec<f64>,
}

impl LqrKf {
    pub fn new(ctx: &LawContext<'_>) -> Result<LqrKf, FieldError> {
        let model = ctx.require_model(ControllerKind::LqrKf)?;
        check_dimensions(ctx, model.as_ref())?;
        let (n_x, n_u) = (ctx.n_x, ctx.n_u);
        let q_step: Vec<f64> = ctx.q.iter().map(|q| q * ctx.dt_s).collect();
        let r_step: Vec<f64> = ctx.r.iter().map(|r| r * ctx.dt_s).collect();
        let process_variance = PROCESS_NOISE_RATE * ctx.dt_s;
        let mut law = LqrKf {
            n_x,
            dt_s: ctx.dt_s,
            reference: ctx.reference.clone(),
            q: ctx.q.to_vec(),
            r: ctx.r.to_vec(),
            u_max: ctx.u_max.clone(),
            x0: ctx.x0.to_vec(),
            riccati: Riccati::new(&q_step, &r_step, ctx.gamma_c.clamp(0.0, 1.0)),
            constructed_p: DMatrix::zeros(n_x, n_x),
            constructed_k: DMatrix::zeros(n_u, n_x),
            kalman: Kalman::new(n_x, process_variance, MEASUREMENT_VARIANCE),
            history: History::new(n_x, n_u),
            discretisation: Discretisation::new(n_x, n_u),
            least_squares: DampedLeastSquares::new(n_u),
            rk4: Rk4::new(n_x, n_u),
            x_d_rate: vec![0.0; n_x],
            g_at_reference: DMatrix::zeros(n_x, n_u),
            model_mismatch: DVector::zeros(n_x),
            u_ff: DVector::zeros(n_u),
            error: DVector::zeros(n_x),
            command: DVector::zeros(n_u),
            u: vec![0.0; n_u],
            u_roll: vec![0.0; n_u],
            signals: LawSignals::new(n_x, n_u),
            steps_taken: 0,
            freshest_measured: None,
            posterior_x: DVector::zeros(n_x),
            posterior_p: DMatrix::zeros(n_x, n_x),
            last_t_s: 0.0,
            // A delay longer than the history cannot be rolled over; the
            // run spec's validation keeps links within it.
            actuator_delay_steps: u64::from(ctx.actuator_delay_steps).min(MAX_SAMPLE_AGE_STEPS),
            sent: vec![0.0; (MAX_SAMPLE_AGE_STEPS as usize + 1) * n_u],
            x_acting: vec![0.0; n_x],
            model,
        };
        law.linearise_along_reference(0.0);
        let d = &law.discretisation;
        law.riccati
            .converge(&d.a, &d.b, RICCATI_TOLERANCE, RICCATI_MAX_ITERATIONS);
        law.constructed_p.copy_from(&law.riccati.p);
        law.constructed_k.copy_from(&law.riccati.k);
        law.reset();
        Ok(law)
    }

    /// The current LQR gain `K` (`n_u × n_x`).
    pub fn gain(&self) -> &DMatrix<f64> {
        &self.riccati.k
    }

    /// The filter's covariance `Σ` after the last step's prediction.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.kalman.p
    }

    /// `x_d`, `u_ff` and the discretisation `(A, B)` at `t`; `x_d` lands in
    /// the signals (where the step reports it).
    fn linearise_along_reference(&mut self, t_s: f64) {
        let x_d = &mut self.signals.x_d;
        self.reference.value_into(t_s, x_d);
        self.reference.rate_into(t_s, &mut self.x_d_rate);
        let d = &mut self.discretisation;
        self.model.f(t_s, x_d, &mut d.f);
        self.model.g(t_s, x_d, &mut d.g);
        let n_u = self.u.len();
        for i in 0..self.n_x {
            self.model_mismatch[i] = self.x_d_rate[i] - d.f[i];
            for c in 0..n_u {
                self.g_at_reference[(i, c)] = d.g[i * n_u + c];
            }
        }
        let lambda = damping_of(&self.g_at_reference);
        self.least_squares.solve(
            &self.g_at_reference,
            &self.model_mismatch,
            lambda,
            &mut self.u_ff,
        );
        clip(self.u_ff.as_mut_slice(), &self.u_max);
        d.at(
            self.model.as_ref(),
            t_s,
            self.dt_s,
            x_d,
            self.u_ff.as_slice(),
        );
    }

    /// Fuses a sample measured at `measured < k` (module doc, "A late
    /// sample"). False when the correction failed (the estimate is then the
    /// prior of this step again).
    fn fuse_late(&mut self, t_s: f64, k: u64, measured: u64, y: &[f64]) -> bool {
        self.history.load(measured, &mut self.kalman);
        if !self.kalman.update(y) {
            self.history.load(k, &mut self.kalman);
            return false;
        }
        for j in measured..k {
            let t_j = t_s - (k - j) as f64 * self.dt_s;
            self.u_roll.copy_from_slice(self.history.u(j));
            self.predict(t_j);
            self.history.store(j + 1, &self.kalman);
        }
        true
    }

    /// The filter's prediction from step `j` at `t_j` to the next step with
    /// the command sent at `j` (in `u_roll`).
    fn predict(&mut self, t_j: f64) {
        self.discretisation.at(
            self.model.as_ref(),
            t_j,
            self.dt_s,
            self.kalman.x.as_slice(),
            &self.u_roll,
        );
        self.kalman.predict_covariance(&self.discretisation.a);
        let x = self.kalman.x.as_mut_slice();
        self.rk4
            .step(self.model.as_ref(), t_j, self.dt_s, x, &self.u_roll);
    }
}

impl LqrKf {
    /// The command the actuator is expected to apply at step `j`, into
    /// `u_roll`: the one sent `d` steps before (the one sent at `j` without
    /// delay), zero before any can have arrived.
    fn expected_applied(&mut self, j: u64) {
        match j.checked_sub(self.actuator_delay_steps) {
            Some(sent_at) => {
                let (slot, n_u) = (self.history.slot(sent_at), self.u.len());
                self.u_roll
                    .copy_from_slice(&self.sent[slot * n_u..(slot + 1) * n_u]);
            }
            None => self.u_roll.fill(0.0),
        }
    }

    /// `x_acting`: the estimate of step `k` (at `t_s`) rolled forward over
    /// the `d` commands in flight, each as the actuator is expected to
    /// apply it (a Smith predictor on the model); the estimate itself
    /// without delay.
    fn roll_to_acting_state(&mut self, t_s: f64, k: u64) {
        self.x_acting.copy_from_slice(self.kalman.x.as_slice());
        for i in 0..self.actuator_delay_steps {
            self.expected_applied(k + i);
            let t_i = t_s + i as f64 * self.dt_s;
            self.rk4.step(
                self.model.as_ref(),
                t_i,
                self.dt_s,
                &mut self.x_acting,
                &self.u_roll,
            );
        }
    }
}

impl ControlLaw for LqrKf {
    fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64] {
        let k = self.steps_taken;
        let freshest = self.freshest_measured;
        let sample = usable(sample, self.n_x).filter(|s| {
            s.age_steps <= k.min(MAX_SAMPLE_AGE_STEPS)
                && freshest.is_none_or(|m| k - s.age_steps > m)
        });
        self.history.store(k, &self.kalman);
        let fused = match sample {
            Some(s) if s.age_steps == 0 => self.kalman.update(s.x),
            Some(s) => self.fuse_late(t_s, k, k - s.age_steps, s.x),
            None => false,
        };
        if let (true, Some(s)) = (fused, sample) {
            self.freshest_measured = Some(k - s.age_steps);
        }

        // The command acts `d` steps on: at that step's state and reference.
        let delay = self.actuator_delay_steps;
        let acting_t_s = t_s + delay as f64 * self.dt_s;
        self.roll_to_acting_state(t_s, k);
        self.linearise_along_reference(acting_t_s);
        let d = &self.discretisation;
        self.riccati.follow(&d.a, &d.b, RICCATI_ITERATIONS_PER_STEP);
        let estimated = !fused;
        self.signals.x_s.copy_from_slice(&self.x_acting);
        self.signals.estimated = estimated;
        for j in 0..self.n_x {
            self.signals.e[j] = self.signals.x_s[j] - self.signals.x_d[j];
            self.error[j] = self.signals.e[j];
        }
        self.command.copy_from(&self.u_ff);
        self.command.gemv(-1.0, &self.riccati.k, &self.error, 1.0);
        clip(self.command.as_mut_slice(), &self.u_max);
        self.u.copy_from_slice(self.command.as_slice());
        self.signals.u.copy_from_slice(&self.u);
        self.signals.stage_cost(&self.q, &self.r);

        let n_u = self.u.len();
        let slot = self.history.slot(k);
        self.sent[slot * n_u..(slot + 1) * n_u].copy_from_slice(&self.u);
        self.expected_applied(k);
        self.history.set_u(k, &self.u_roll);
        self.posterior_x.copy_from(&self.kalman.x);
        self.posterior_p.copy_from(&self.kalman.p);
        self.last_t_s = t_s;
        self.predict(t_s);
        self.steps_taken += 1;
        &self.u
    }

    fn acknowledge(&mut self, step: u64, u_applied: &[f64]) {
        let last = self.steps_taken.checked_sub(1);
        if last != Some(step)
            || u_applied.len() != self.u.len()
            || !u_applied.iter().all(|u| u.is_finite())
            || u_applied == self.history.u(step)
        {
            return;
        }
        self.history.set_u(step, u_applied);
        self.kalman.x.copy_from(&self.posterior_x);
        self.kalman.p.copy_from(&self.posterior_p);
        self.u_roll.copy_from_slice(u_applied);
        self.predict(self.last_t_s);
    }

    fn telemetry(&mut self) -> Telemetry<'_> {
        self.signals.telemetry()
    }

    fn reset(&mut self) {
        self.riccati.p.copy_from(&self.constructed_p);
        self.riccati.k.copy_from(&self.constructed_k);
        self.kalman.x.as_mut_slice().copy_from_slice(&self.x0);
        self.kalman.p.fill_with_identity();
        self.kalman.p *= self.kalman.process_variance;
        self.u.fill(0.0);
        self.sent.fill(0.0);
        self.signals = LawSignals::new(self.n_x, self.u.len());
        self.steps_taken = 0;
        self.freshest_measured = None;
    }

    fn kind(&self) -> ControllerKind {
        ControllerKind::LqrKf
    }
}

/// The run's dimensions agree with the model's (a baseline indexes by them).
pub(super) fn check_dimensions(ctx: &LawContext<'_>, model: &dyn Plant) -> Result<(), FieldError> {
    let (n_x, n_u) = (ctx.n_x, ctx.n_u);
    let checks = [
        ("plant", model.n_x() == n_x && model.n_u() == n_u),
        ("reference", ctx.reference.n_x() == n_x),
        ("x0", ctx.x0.len() == n_x),
        ("controller.q", ctx.q.len() == n_x),
        ("controller.r", ctx.r.len() == n_u),
        ("dt_s", ctx.dt_s.is_finite() && ctx.dt_s > 0.0),
    ];
    match checks.iter().find(|(_, ok)| !ok) {
        None => Ok(()),
        Some((field, _)) => Err(FieldError::new(
            *field,
            format!(
                "does not fit a run of {n_x} states and {n_u} inputs (model: {} and {}, \
                 step {} s)",
                model.n_x(),
                model.n_u(),
                ctx.dt_s
            ),
        )),
    }
}

/// The discrete model's Jacobians at a point and the buffers they need.
struct Discretisation {
    /// `I + Δt ∂(f + g u)/∂x`.
    a: DMatrix<f64>,
    /// `Δt g`.
    b: DMatrix<f64>,
    f: Vec<f64>,
    /// Row-major `n_x × n_u`, as [`Plant::g`] writes it.
    g: Vec<f64>,
    probe: Vec<f64>,
    rate_plus: Vec<f64>,
    rate_minus: Vec<f64>,
}

impl Discretisation {
    fn new(n_x: usize, n_u: usize) -> Self {
        Self {
            a: DMatrix::zeros(n_x, n_x),
            b: DMatrix::zeros(n_x, n_u),
            f: vec![0.0; n_x],
            g: vec![0.0; n_x * n_u],
            probe: vec![0.0; n_x],
            rate_plus: vec![0.0; n_x],
            rate_minus: vec![0.0; n_x],
        }
    }

    /// `A` and `B` at `(t, x, u)`, by central differences in each state
    /// (steps relative to the state's size, so that a state of 50 Hz and one
    /// of 0.1 rad are both differentiated at their own scale).
    fn at(&mut self, model: &dyn Plant, t_s: f64, dt_s: f64, x: &[f64], u: &[f64]) {
        let n_x = x.len();
        let n_u = u.len();
        self.probe.copy_from_slice(x);
        for j in 0..n_x {
            let h = DIFF_STEP * x[j].abs().max(1.0);
            self.probe[j] = x[j] + h;
            // The step the probe really took (x + h rounds).
            let h_plus = self.probe[j] - x[j];
            rate_into(
                model,
                t_s,
                &self.probe,
                u,
                &mut self.f,
                &mut self.g,
                &mut self.rate_plus,
            );
            self.probe[j] = x[j] - h;
            let h_minus = x[j] - self.probe[j];
            rate_into(
                model,
                t_s,
                &self.probe,
                u,
                &mut self.f,
                &mut self.g,
                &mut self.rate_minus,
            );
            self.probe[j] = x[j];
            for i in 0..n_x {
                let slope = (self.rate_plus[i] - self.rate_minus[i]) / (h_plus + h_minus);
                self.a[(i, j)] = f64::from(u8::from(i == j)) + dt_s * slope;
            }
        }
        model.g(t_s, x, &mut self.g);
        for i in 0..n_x {
            for c in 0..n_u {
                self.b[(i, c)] = dt_s * self.g[i * n_u + c];
            }
        }
    }
}

/// `f(t, x) + g(t, x) u` into `out`, `f` and `g` the buffers it is built in.
pub(super) fn rate_into(
    model: &dyn Plant,
    t_s: f64,
    x: &[f64],
    u: &[f64],
    f: &mut [f64],
    g: &mut [f64],
    out: &mut [f64],
) {
    model.f(t_s, x, f);
    model.g(t_s, x, g);
    let n_u = u.len();
    for (i, o) in out.iter_mut().enumerate() {
        let gu: f64 = g[i * n_u..(i + 1) * n_u]
            .iter()
            .zip(u)
            .map(|(g, u)| g * u)
            .sum();
        *o = f[i] + gu;
    }
}

/// The damping `λ` of a least-squares solve in `M`: [`LEAST_SQUARES_DAMPING`]
/// times `M`'s mean squared column norm. A well-conditioned solve moves by a
/// relative ~1e-6; a direction `M` barely reaches (a singular value below
/// ~1e-3 of the typical one, e.g. MIMO's `g` at `x₁ = −1`) gets a bounded
/// command instead of an unbounded one. Positive even for `M = 0` (the
/// solve then returns 0).
pub(super) fn damping_of(m: &DMatrix<f64>) -> f64 {
    LEAST_SQUARES_DAMPING * m.norm_squared() / m.ncols().max(1) as f64 + f64::MIN_POSITIVE
}

/// `(MᵀM + λI)⁻¹ Mᵀ w` (damped least squares, Levenberg–Marquardt's
/// regularisation) with its scratch, sized for `M`'s column count.
#[derive(Debug, Clone)]
pub(super) struct DampedLeastSquares {
    normal: DMatrix<f64>,
    rhs: DVector<f64>,
}

impl DampedLeastSquares {
    pub(super) fn new(n: usize) -> Self {
        Self {
            normal: DMatrix::zeros(n, n),
            rhs: DVector::zeros(n),
        }
    }

    /// The solution into `out`; zeros when the system is not finite.
    pub(super) fn solve(
        &mut self,
        m: &DMatrix<f64>,
        w: &DVector<f64>,
        lambda: f64,
        out: &mut DVector<f64>,
    ) {
        m.tr_mul_to(m, &mut self.normal);
        m.tr_mul_to(w, &mut self.rhs);
        for i in 0..self.normal.nrows() {
            self.normal[(i, i)] += lambda;
        }
        if cholesky_solve(&mut self.normal, self.rhs.as_mut_slice()) {
            out.copy_from(&self.rhs);
        } else {
            out.fill(0.0);
        }
    }

    /// `(MᵀM + λI)⁻¹ MᵀM` into `out` (`n × n`): the near-projector onto the
    /// directions `M` reaches, from which a prioritised solve keeps the rest.
    pub(super) fn reach(&mut self, m: &DMatrix<f64>, lambda: f64, out: &mut DMatrix<f64>) {
        m.tr_mul_to(m, &mut self.normal);
        out.copy_from(&self.normal);
        for i in 0..self.normal.nrows() {
            self.normal[(i, i)] += lambda;
        }
        if !cholesky_solve(&mut self.normal, out.as_mut_slice()) {
            out.fill(0.0);
        }
    }
}

/// Solves `S X = B` for a symmetric positive definite `S` by Cholesky, `S`
/// overwritten by its factor (lower triangle), `b` (column-major, `S`'s
/// order of rows, any number of columns) by `X`. False when `S` is not
/// positive definite (a pivot ≤ 0 or not finite); `b` is then unspecified.
pub(super) fn cholesky_solve(s: &mut DMatrix<f64>, b: &mut [f64]) -> bool {
    let n = s.nrows();
    for j in 0..n {
        let mut pivot = s[(j, j)];
        for k in 0..j {
            pivot -= s[(j, k)] * s[(j, k)];
        }
        if pivot <= 0.0 || !pivot.is_finite() {
            return false;
        }
        let l = pivot.sqrt();
        s[(j, j)] = l;
        for i in j + 1..n {
            let mut v = s[(i, j)];
            for k in 0..j {
                v -= s[(i, k)] * s[(j, k)];
            }
            s[(i, j)] = v / l;
        }
    }
    for col in b.chunks_exact_mut(n.max(1)) {
        for i in 0..n {
            let mut v = col[i];
            for k in 0..i {
                v -= s[(i, k)] * col[k];
            }
            col[i] = v / s[(i, i)];
        }
        for i in (0..n).rev() {
            let mut v = col[i];
            for k in i + 1..n {
                v -= s[(k, i)] * col[k];
            }
            col[i] = v / s[(i, i)];
        }
    }
    true
}

/// `M ← (M + Mᵀ)/2`: keeps a covariance or Riccati iterate symmetric
/// against rounding.
fn symmetrise(m: &mut DMatrix<f64>) {
    for i in 0..m.nrows() {
        for j in i + 1..m.ncols() {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

/// The Riccati iterate `P` and gain `K` with the scratch of one iteration.
#[derive(Debug, Clone)]
struct Riccati {
    /// Diagonal of `QΔt`.
    q: Vec<f64>,
    /// Diagonal of `RΔt`.
    r: Vec<f64>,
    /// The probability a command is applied (the actuator link's `γ̄_c`):
    /// the Riccati recursion of control over a lossy actuator with
    /// acknowledgement (Schenato et al. 2007, TCP-like), which is the
    /// standard one at `γ̄_c = 1`.
    delivery: f64,
    p: DMatrix<f64>,
    k: DMatrix<f64>,
    pa: DMatrix<f64>,
    next: DMatrix<f64>,
    pb: DMatrix<f64>,
    s: DMatrix<f64>,
    btpa: DMatrix<f64>,
    saved_p: DMatrix<f64>,
    saved_k: DMatrix<f64>,
}

impl Riccati {
    /// Starts from `P = QΔt` (the one-step cost-to-go).
    fn new(q_step: &[f64], r_step: &[f64], delivery: f64) -> Self {
        let (n, m) = (q_step.len(), r_step.len());
        Self {
            q: q_step.to_vec(),
            r: r_step.to_vec(),
            delivery,
            p: DMatrix::from_diagonal(&DVector::from_column_slice(q_step)),
            k: DMatrix::zeros(m, n),
            pa: DMatrix::zeros(n, n),
            next: DMatrix::zeros(n, n),
            pb: DMatrix::zeros(n, m),
            s: DMatrix::zeros(m, m),
            btpa: DMatrix::zeros(m, n),
            saved_p: DMatrix::zeros(n, n),
            saved_k: DMatrix::zeros(m, n),
        }
    }

    /// One iteration `P ← QΔt + AᵀPA − γ̄_c AᵀPB K`, `K = (RΔt + BᵀPB)⁻¹BᵀPA`
    /// from the current `P`. Returns the largest change of an entry of `P`
    /// relative to its largest entry, `None` when it failed (`P`, `K` are
    /// then unspecified).
    fn iterate(&mut self, a: &DMatrix<f64>, b: &DMatrix<f64>) -> Option<f64> {
        self.p.mul_to(a, &mut self.pa);
        a.tr_mul_to(&self.pa, &mut self.next);
        self.p.mul_to(b, &mut self.pb);
        b.tr_mul_to(&self.pb, &mut self.s);
        for (i, r) in self.r.iter().enumerate() {
            self.s[(i, i)] += r;
        }
        b.tr_mul_to(&self.pa, &mut self.btpa);
        self.k.copy_from(&self.btpa);
        if !cholesky_solve(&mut self.s, self.k.as_mut_slice()) {
            return None;
        }
        self.next.gemm_tr(-self.delivery, &self.btpa, &self.k, 1.0);
        for (i, q) in self.q.iter().enumerate() {
            self.next[(i, i)] += q;
        }
        symmetrise(&mut self.next);
        let scale = self.next.amax();
        let change = self
            .next
            .iter()
            .zip(self.p.iter())
            .map(|(n, p)| (n - p).abs())
            .fold(0.0, f64::max);
        std::mem::swap(&mut self.p, &mut self.next);
        let relative = change / scale.max(f64::MIN_POSITIVE);
        relative.is_finite().then_some(relative)
    }

    /// Iterates until the relative change is below `tolerance` or
    /// `max_iterations`; returns how many it took.
    fn converge(
        &mut self,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        tolerance: f64,
        max_iterations: usize,
    ) -> usize {
        for i in 1..=max_iterations {
            self.saved_p.copy_from(&self.p);
            self.saved_k.copy_from(&self.k);
            match self.iterate(a, b) {
                Some(change) if change < tolerance => return i,
                Some(_) => {}
                None => {
                    self.p.copy_from(&self.saved_p);
                    self.k.copy_from(&self.saved_k);
                    return i;
                }
            }
        }
        max_iterations
    }

    /// `iterations` warm-started iterations at a new `(A, B)`; on a failure
    /// the `P` and `K` from before them stay.
    fn follow(&mut self, a: &DMatrix<f64>, b: &DMatrix<f64>, iterations: usize) {
        self.saved_p.copy_from(&self.p);
        self.saved_k.copy_from(&self.k);
        for _ in 0..iterations {
            if self.iterate(a, b).is_none() {
                self.p.copy_from(&self.saved_p);
                self.k.copy_from(&self.saved_k);
                return;
            }
        }
    }
}

/// The filter's estimate `x̂`, covariance `Σ` and the scratch of its
/// predict and update (Sinopoli et al. 2004, module doc).
#[derive(Debug, Clone)]
struct Kalman {
    x: DVector<f64>,
    p: DMatrix<f64>,
    /// `W = process_variance · I`.
    process_variance: f64,
    /// `V = measurement_variance · I`.
    measurement_variance: f64,
    fp: DMatrix<f64>,
    f_t: DMatrix<f64>,
    s: DMatrix<f64>,
    /// `Lᵀ = (Σ + V)⁻¹ Σ`, the gain transposed (what the solve gives).
    gain_t: DMatrix<f64>,
    next: DMatrix<f64>,
    innovation: DVector<f64>,
}

impl Kalman {
    fn new(n: usize, process_variance: f64, measurement_variance: f64) -> Self {
        Self {
            x: DVector::zeros(n),
            p: DMatrix::identity(n, n) * process_variance,
            process_variance,
            measurement_variance,
            fp: DMatrix::zeros(n, n),
            f_t: DMatrix::zeros(n, n),
            s: DMatrix::zeros(n, n),
            gain_t: DMatrix::zeros(n, n),
            next: DMatrix::zeros(n, n),
            innovation: DVector::zeros(n),
        }
    }

    /// `Σ ← F Σ Fᵀ + W`; the mean is moved by the caller, with the
    /// nonlinear model.
    fn predict_covariance(&mut self, f: &DMatrix<f64>) {
        f.mul_to(&self.p, &mut self.fp);
        f.transpose_to(&mut self.f_t);
        self.fp.mul_to(&self.f_t, &mut self.p);
        for i in 0..self.p.nrows() {
            self.p[(i, i)] += self.process_variance;
        }
        symmetrise(&mut self.p);
    }

    /// The correction by a full-state sample `y`: `L = Σ(Σ + V)⁻¹`,
    /// `x̂ ← x̂ + L(y − x̂)`, `Σ ← (I − L)Σ`. False, and nothing changed, when
    /// `Σ + V` is not positive definite.
    fn update(&mut self, y: &[f64]) -> bool {
        self.s.copy_from(&self.p);
        for i in 0..self.s.nrows() {
            self.s[(i, i)] += self.measurement_variance;
        }
        // Σ and Σ + V are symmetric: (Σ + V) Lᵀ = Σ.
        self.gain_t.copy_from(&self.p);
        if !cholesky_solve(&mut self.s, self.gain_t.as_mut_slice()) {
            return false;
        }
        for (nu, (y, x)) in self.innovation.iter_mut().zip(y.iter().zip(self.x.iter())) {
            *nu = y - x;
        }
        self.x.gemv_tr(1.0, &self.gain_t, &self.innovation, 1.0);
        self.next.copy_from(&self.p);
        self.next.gemm_tr(-1.0, &self.gain_t, &self.p, 1.0);
        symmetrise(&mut self.next);
        std::mem::swap(&mut self.p, &mut self.next);
        true
    }
}

/// What the filter remembers per step `j` of its own count: its prior
/// (`x̂`, `Σ`) for `j` given every sample fused so far from steps before
/// `j`, and the command it sent at `j`. A ring as long as the oldest usable
/// sample ([`MAX_SAMPLE_AGE_STEPS`]) plus one.
#[derive(Debug, Clone)]
struct History {
    len: u64,
    n_x: usize,
    n_u: usize,
    x: Vec<f64>,
    p: Vec<f64>,
    u: Vec<f64>,
}

impl History {
    fn new(n_x: usize, n_u: usize) -> Self {
        let len = MAX_SAMPLE_AGE_STEPS + 1;
        Self {
            len,
            n_x,
            n_u,
            x: vec![0.0; len as usize * n_x],
            p: vec![0.0; len as usize * n_x * n_x],
            u: vec![0.0; len as usize * n_u],
        }
    }

    fn slot(&self, step: u64) -> usize {
        (step % self.len) as usize
    }

    fn store(&mut self, step: u64, kalman: &Kalman) {
        let (s, n, nn) = (self.slot(step), self.n_x, self.n_x * self.n_x);
        self.x[s * n..(s + 1) * n].copy_from_slice(kalman.x.as_slice());
        self.p[s * nn..(s + 1) * nn].copy_from_slice(kalman.p.as_slice());
    }

    fn load(&self, step: u64, kalman: &mut Kalman) {
        let (s, n, nn) = (self.slot(step), self.n_x, self.n_x * self.n_x);
        kalman
            .x
            .as_mut_slice()
            .copy_from_slice(&self.x[s * n..(s + 1) * n]);
        kalman
            .p
            .as_mut_slice()
            .copy_from_slice(&self.p[s * nn..(s + 1) * nn]);
    }

    fn u(&self, step: u64) -> &[f64] {
        let s = self.slot(step);
        &self.u[s * self.n_u..(s + 1) * self.n_u]
    }

    /// The command of `step`: the one sent, or the one the actuator
    /// acknowledged (module doc, "Which command the plant applied").
    fn set_u(&mut self, step: u64, u: &[f64]) {
        let s = self.slot(step);
        self.u[s * self.n_u..(s + 1) * self.n_u].copy_from_slice(u);
    }
}

#[cfg(test)]
pub(super) mod tests {
    use rand::RngCore;

    use super::*;
    use crate::plants::{Mimo, Simo};
    use crate::reference::SignalSpec;
    use crate::rng::{stream, uniform, Stream};
    use crate::scenario::presets::{scenario, Scenario};

    /// `ẋ = a x + b u`, a scalar plant for hand-checked numbers.
    pub(in crate::control) struct Scalar {
        pub a: f64,
        pub b: f64,
    }
    impl Plant for Scalar {
        fn n_x(&self) -> usize {
            1
        }
        fn n_u(&self) -> usize {
            1
        }
        fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
            out[0] = self.a * x[0];
        }
        fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
            out[0] = self.b;
        }
    }

    /// `ẍ = b u`.
    pub(in crate::control) struct DoubleIntegrator {
        pub b: f64,
    }
    impl Plant for DoubleIntegrator {
        fn n_x(&self) -> usize {
            2
        }
        fn n_u(&self) -> usize {
            1
        }
        fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
            out[0] = x[1];
            out[1] = 0.0;
        }
        fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
            out[0] = 0.0;
            out[1] = self.b;
        }
    }

    /// The pieces of a [`LawContext`] a test owns.
    pub(in crate::control) struct Setup {
        pub reference: ReferenceSpec,
        pub x0: Vec<f64>,
        pub q: Vec<f64>,
        pub r: Vec<f64>,
        pub u_max: UMax,
        pub dt_s: f64,
        pub model: Arc<dyn Plant>,
    }

    impl Setup {
        pub fn of_preset(name: &str) -> (Setup, Scenario) {
            let sc = scenario(name).unwrap();
            let setup = Setup {
                reference: sc.reference.clone(),
                x0: sc.x0.clone(),
                q: sc.controller.q.clone(),
                r: sc.controller.r.clone(),
                u_max: sc.controller.u_max.clone().unwrap(),
                dt_s: sc.dt_s,
                model: sc.plant.shared_simulator().unwrap(),
            };
            (setup, sc)
        }

        pub fn context(&self) -> LawContext<'_> {
            LawContext {
                n_x: self.model.n_x(),
                n_u: self.model.n_u(),
                dt_s: self.dt_s,
                reference: &self.reference,
                x0: &self.x0,
                q: &self.q,
                r: &self.r,
                u_max: &self.u_max,
                gamma_c: 1.0,
                actuator_delay_steps: 0,
                model: Some(self.model.clone()),
                vsm: None,
            }
        }
    }

    /// The NRMSE of a closed loop on `setup`'s model for `steps` steps,
    /// each sensor sample lost with probability `sensor_loss` and each
    /// command with `actuator_loss` (Bernoulli, seeded; the plant then
    /// applies 0 and acknowledges it, as the simulator does). Returns the
    /// NRMSE and the mean wall time per control step (ns).
    pub(in crate::control) fn closed_loop(
        law: &mut dyn ControlLaw,
        setup: &Setup,
        steps: usize,
        (sensor_loss, actuator_loss): (f64, f64),
        seed: u64,
    ) -> (f64, f64) {
        let plant = setup.model.as_ref();
        let (n_x, n_u) = (plant.n_x(), plant.n_u());
        let mut sensor = stream(seed, Stream::SensorLink);
        let mut actuator = stream(seed, Stream::ActuatorLink);
        let mut rk4 = Rk4::new(n_x, n_u);
        let mut x = setup.x0.clone();
        let mut x_d = vec![0.0; n_x];
        let (mut ys, mut ds) = (Vec::new(), Vec::new());
        let mut u = vec![0.0; n_u];
        let mut law_time = std::time::Duration::ZERO;
        for k in 0..steps {
            let t = k as f64 * setup.dt_s;
            let arrived = uniform(sensor.next_u64()) >= sensor_loss;
            let sample = arrived.then(|| Sample::fresh(&x));
            let start = std::time::Instant::now();
            u.copy_from_slice(law.step_sample(t, sample));
            law_time += start.elapsed();
            if uniform(actuator.next_u64()) < actuator_loss {
                u.fill(0.0);
            }
            law.acknowledge(k as u64, &u);
            setup.reference.value_into(t, &mut x_d);
            ys.extend_from_slice(&x);
            ds.extend_from_slice(&x_d);
            rk4.step(plant, t, setup.dt_s, &mut x, &u);
        }
        let per_step_ns = law_time.as_nanos() as f64 / steps as f64;
        (crate::metrics::nrmse(&ys, &ds, n_x), per_step_ns)
    }

    fn scalar_setup(a: f64, b: f64, q: f64, r: f64, dt_s: f64) -> Setup {
        Setup {
            reference: ReferenceSpec::new(vec![SignalSpec::constant(0.0)]),
            x0: vec![0.0],
            q: vec![q],
            r: vec![r],
            u_max: UMax::One(1e9),
            dt_s,
            model: Arc::new(Scalar { a, b }),
        }
    }

    #[test]
    fn scalar_dare_matches_its_closed_form() {
        // x⁺ = a x + b u: P = q + a²P − a²b²P²/(r + b²P) is
        // b²P² + (r − qb² − a²r)P − qr = 0, whose positive root is P.
        let (a, b, q, r): (f64, f64, f64, f64) = (1.2, 0.5, 1.0, 2.0);
        let c = r - q * b * b - a * a * r;
        let p = (-c + (c * c + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
        let k = a * b * p / (r + b * b * p);
        let mut riccati = Riccati::new(&[q], &[r], 1.0);
        let am = DMatrix::from_element(1, 1, a);
        let bm = DMatrix::from_element(1, 1, b);
        let iterations = riccati.converge(&am, &bm, 1e-14, 10_000);
        assert!(iterations < 10_000);
        assert!(
            (riccati.p[(0, 0)] - p).abs() < 1e-10 * p,
            "{} vs {p}",
            riccati.p
        );
        assert!((riccati.k[(0, 0)] - k).abs() < 1e-10 * k);
        // The closed loop a − bK is stable although a is not.
        assert!((a - b * k).abs() < 1.0);
    }

    #[test]
    fn with_a_lossy_actuator_the_scalar_riccati_is_schenatos() {
        // P = q + a²P − γ a²b²P²/(r + b²P), i.e.
        // b²(1 − a²(1 − γ))P² + (r − qb² − a²r)P − qr = 0 once multiplied out:
        // (P − q − a²P)(r + b²P) + γa²b²P² = 0.
        let (a, b, q, r, gamma): (f64, f64, f64, f64, f64) = (1.2, 0.5, 1.0, 2.0, 0.7);
        let quad = b * b * (1.0 - a * a * (1.0 - gamma));
        let lin = r - q * b * b - a * a * r;
        let p = (-lin + (lin * lin + 4.0 * quad * q * r).sqrt()) / (2.0 * quad);
        let mut riccati = Riccati::new(&[q], &[r], gamma);
        let am = DMatrix::from_element(1, 1, a);
        let bm = DMatrix::from_element(1, 1, b);
        assert!(riccati.converge(&am, &bm, 1e-14, 10_000) < 10_000);
        assert!(
            (riccati.p[(0, 0)] - p).abs() < 1e-10 * p,
            "{} vs {p}",
            riccati.p
        );
        // Losing commands raises the cost to go and with it the gain.
        let mut reliable = Riccati::new(&[q], &[r], 1.0);
        reliable.converge(&am, &bm, 1e-14, 10_000);
        assert!(riccati.p[(0, 0)] > reliable.p[(0, 0)]);
        assert!(riccati.k[(0, 0)] > reliable.k[(0, 0)]);
    }

    #[test]
    fn scalar_law_linearises_and_discretises_as_documented() {
        // ẋ = 0.3x + 2u at Δt = 0.1: A = 1.03, B = 0.2, Q = 0.1q, R = 0.1r.
        let setup = scalar_setup(0.3, 2.0, 1.0, 0.5, 0.1);
        let law = LqrKf::new(&setup.context()).unwrap();
        let (a, b, q, r): (f64, f64, f64, f64) = (1.03, 0.2, 0.1, 0.05);
        let c = r - q * b * b - a * a * r;
        let p = (-c + (c * c + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
        let k = a * b * p / (r + b * b * p);
        assert!(
            (law.gain()[(0, 0)] - k).abs() < 1e-8 * k,
            "{} vs {k}",
            law.gain()
        );
    }

    #[test]
    fn double_integrator_gain_is_the_continuous_lqr_in_the_limit() {
        // ẍ = u, Q = I, R = 1: the continuous LQR is K = [1, √3],
        // P = [[√3, 1], [1, √3]]; QΔt, RΔt make the discrete one converge to
        // it as Δt → 0, with an O(Δt) difference.
        let setup = Setup {
            reference: ReferenceSpec::new(vec![SignalSpec::constant(0.0); 2]),
            x0: vec![0.0, 0.0],
            q: vec![1.0, 1.0],
            r: vec![1.0],
            u_max: UMax::One(1e9),
            dt_s: 1e-3,
            model: Arc::new(DoubleIntegrator { b: 1.0 }),
        };
        let law = LqrKf::new(&setup.context()).unwrap();
        let k = law.gain();
        let s3 = 3f64.sqrt();
        assert!((k[(0, 0)] - 1.0).abs() < 2e-3, "{k}");
        assert!((k[(0, 1)] - s3).abs() < 2e-3, "{k}");
        let p = &law.riccati.p;
        for (got, want) in p.iter().zip([s3, 1.0, 1.0, s3]) {
            assert!((got - want).abs() < 3e-3, "{p}");
        }
    }

    #[test]
    fn kalman_predict_and_update_by_hand() {
        let mut kf = Kalman::new(1, 0.5, 1.0);
        kf.x[0] = 1.0;
        kf.p[(0, 0)] = 2.0;
        // Σ = 0.9² · 2 + 0.5 = 2.12
        kf.predict_covariance(&DMatrix::from_element(1, 1, 0.9));
        assert!((kf.p[(0, 0)] - 2.12).abs() < 1e-15);
        // L = 2.12 / 3.12; x̂ = 1 + L (3 − 1); Σ = (1 − L) 2.12 = 2.12 / 3.12
        assert!(kf.update(&[3.0]));
        let l = 2.12 / 3.12;
        assert!((kf.x[0] - (1.0 + 2.0 * l)).abs() < 1e-14);
        assert!((kf.p[(0, 0)] - 2.12 / 3.12).abs() < 1e-14);
    }

    #[test]
    fn kalman_two_states_update_by_hand() {
        // Σ = diag(1, 3), V = I: L = diag(1/2, 3/4).
        let mut kf = Kalman::new(2, 0.0, 1.0);
        kf.p = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 3.0]));
        assert!(kf.update(&[2.0, 4.0]));
        assert!((kf.x[0] - 1.0).abs() < 1e-15 && (kf.x[1] - 3.0).abs() < 1e-15);
        assert!((kf.p[(0, 0)] - 0.5).abs() < 1e-15 && (kf.p[(1, 1)] - 0.75).abs() < 1e-15);
        assert_eq!(kf.p[(0, 1)], 0.0);
    }

    #[test]
    fn an_arrived_sample_all_but_replaces_the_estimate() {
        let (setup, _) = Setup::of_preset("simo");
        let mut law = LqrKf::new(&setup.context()).unwrap();
        law.step_sample(0.0, Some(Sample::fresh(&[1.5, -0.5])));
        let x_s = law.telemetry().x_s.to_vec();
        assert!(
            (x_s[0] - 1.5).abs() < 1e-2 && (x_s[1] + 0.5).abs() < 1e-2,
            "{x_s:?}"
        );
        assert!(!law.telemetry().estimated);
    }

    #[test]
    fn on_a_lost_sample_the_estimate_follows_the_model() {
        let (setup, _) = Setup::of_preset("simo");
        let mut law = LqrKf::new(&setup.context()).unwrap();
        let x0 = setup.x0.clone();
        let u0 = law.step_sample(0.0, Some(Sample::fresh(&x0))).to_vec();
        let mut expected = x0.clone();
        Rk4::new(2, 1).step(&Simo, 0.0, setup.dt_s, &mut expected, &u0);
        let sigma_before = law.covariance()[(0, 0)];
        law.step_sample(setup.dt_s, None);
        let tel = law.telemetry();
        assert!(tel.estimated);
        for (got, want) in tel.x_s.iter().zip(&expected) {
            assert!((got - want).abs() < 1e-12, "{:?} vs {expected:?}", tel.x_s);
        }
        // The uncertainty grows while no sample arrives.
        assert!(law.covariance()[(0, 0)] > sigma_before);
    }

    #[test]
    fn an_acknowledged_command_is_the_one_the_filter_predicts_with() {
        let (setup, _) = Setup::of_preset("simo");
        let t = setup.dt_s;
        // Step 0's posterior (its sample fused) is what step 1 predicts from.
        // Near the reference, where the command is not saturated.
        let mut x_near = vec![0.0; 2];
        setup.reference.value_into(0.0, &mut x_near);
        x_near[0] += 0.01;
        let first_step = |law: &mut LqrKf| {
            let u0 = law.step_sample(0.0, Some(Sample::fresh(&x_near))).to_vec();
            (u0, law.telemetry().x_s.to_vec())
        };
        let predicted = |x: &[f64], u: &[f64]| {
            let mut x = x.to_vec();
            Rk4::new(2, 1).step(&Simo, 0.0, t, &mut x, u);
            x
        };
        let mut unacked = LqrKf::new(&setup.context()).unwrap();
        let (u0, posterior) = first_step(&mut unacked);
        let u_max = 15.7;
        assert!(u0[0].abs() > 1e-3 && u0[0].abs() < u_max, "{u0:?}");
        // The command sent, acknowledged or not: the same prediction, to the bit.
        let mut acked_as_sent = LqrKf::new(&setup.context()).unwrap();
        first_step(&mut acked_as_sent);
        acked_as_sent.acknowledge(0, &u0);
        let sent = unacked.step_sample(t, None).to_vec();
        assert_eq!(acked_as_sent.step_sample(t, None), &sent[..]);
        assert_eq!(unacked.telemetry().x_s, &predicted(&posterior, &u0)[..]);
        // A lost command the plant replaced by zero: predicted with zero.
        let mut zeroed = LqrKf::new(&setup.context()).unwrap();
        first_step(&mut zeroed);
        zeroed.acknowledge(0, &[0.0]);
        let after_zero = zeroed.step_sample(t, None).to_vec();
        assert_eq!(zeroed.telemetry().x_s, &predicted(&posterior, &[0.0])[..]);
        assert_ne!(after_zero, sent);
        // Any other step's acknowledgement, a wrong length or a non-finite
        // entry: ignored.
        for (step, u) in [(1, &[0.0][..]), (0, &[0.0, 0.0]), (0, &[f64::NAN])] {
            let mut law = LqrKf::new(&setup.context()).unwrap();
            first_step(&mut law);
            law.acknowledge(step, u);
            assert_eq!(law.step_sample(t, None), &sent[..], "{step} {u:?}");
        }
        // A late sample re-rolls with the applied command, not the sent one.
        let late = |acknowledged: Option<&[f64]>| {
            let mut law = LqrKf::new(&setup.context()).unwrap();
            first_step(&mut law);
            if let Some(u) = acknowledged {
                law.acknowledge(0, u);
            }
            law.step_sample(t, None);
            let x1 = [x_near[0] + 0.001, x_near[1]];
            law.step_sample(
                2.0 * t,
                Some(Sample {
                    x: &x1,
                    age_steps: 1,
                }),
            );
            law.telemetry().x_s.to_vec()
        };
        assert_ne!(late(Some(&[0.0])), late(None));
        assert_eq!(late(Some(&u0)), late(None));
    }

    /// A law whose actuator does not acknowledge: every call but that one.
    struct Unacknowledged(LqrKf);

    impl ControlLaw for Unacknowledged {
        fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64] {
            self.0.step_sample(t_s, sample)
        }
        fn telemetry(&mut self) -> Telemetry<'_> {
            self.0.telemetry()
        }
        fn reset(&mut self) {
            self.0.reset()
        }
        fn kind(&self) -> ControllerKind {
            self.0.kind()
        }
    }

    /// The RMS error of `law`'s estimate against the true state over the
    /// steps whose sample was lost, in a closed loop on `setup`'s model with
    /// Bernoulli losses (the plant applying zero for a lost command and
    /// acknowledging what it applied; `law` may ignore it).
    fn estimation_error_on_lost_samples(
        law: &mut dyn ControlLaw,
        setup: &Setup,
        steps: usize,
        (sensor_loss, actuator_loss): (f64, f64),
        seed: u64,
    ) -> f64 {
        let plant = setup.model.as_ref();
        let (n_x, n_u) = (plant.n_x(), plant.n_u());
        let mut sensor = stream(seed, Stream::SensorLink);
        let mut actuator = stream(seed, Stream::ActuatorLink);
        let mut rk4 = Rk4::new(n_x, n_u);
        let (mut x, mut u) = (setup.x0.clone(), vec![0.0; n_u]);
        let (mut squares, mut count) = (0.0, 0usize);
        for k in 0..steps {
            let t = k as f64 * setup.dt_s;
            let arrived = uniform(sensor.next_u64()) >= sensor_loss;
            u.copy_from_slice(law.step_sample(t, arrived.then(|| Sample::fresh(&x))));
            if !arrived {
                let x_s = law.telemetry().x_s;
                squares += x_s
                    .iter()
                    .zip(&x)
                    .map(|(e, x)| (e - x).powi(2))
                    .sum::<f64>();
                count += n_x;
            }
            if uniform(actuator.next_u64()) < actuator_loss {
                u.fill(0.0);
            }
            law.acknowledge(k as u64, &u);
            rk4.step(plant, t, setup.dt_s, &mut x, &u);
        }
        (squares / count.max(1) as f64).sqrt()
    }

    #[test]
    fn an_acknowledged_actuator_keeps_the_estimate_closer_over_lost_samples() {
        // The filter's model is the plant: acknowledged, a lost sample's
        // estimate is the plant's own RK4 step on the same command. Seen:
        // exactly 0 against SIMO 3.05e-3 and MIMO 1.17e-3 unacknowledged.
        for name in ["simo", "mimo"] {
            let (setup, sc) = Setup::of_preset(name);
            let steps = (sc.duration_s / sc.dt_s).round() as usize;
            let losses = (0.5, 0.4);
            let mut acked = LqrKf::new(&setup.context()).unwrap();
            let mut unacked = Unacknowledged(LqrKf::new(&setup.context()).unwrap());
            let with = estimation_error_on_lost_samples(&mut acked, &setup, steps, losses, 3);
            let without = estimation_error_on_lost_samples(&mut unacked, &setup, steps, losses, 3);
            eprintln!(
                "lqr_kf {name} at {losses:?}: estimate RMS error on lost samples \
                 {with:.2e} acknowledged, {without:.2e} not"
            );
            assert!(with < 0.01 * without, "{name}: {with} vs {without}");
        }
    }

    /// The NRMSE of a closed loop on `setup`'s model whose actuator applies
    /// each command `delay` steps after it was sent (zero before the first
    /// arrives) and acknowledges it; every sample arrives fresh.
    fn closed_loop_with_actuator_delay(
        law: &mut dyn ControlLaw,
        setup: &Setup,
        steps: usize,
        delay: usize,
    ) -> f64 {
        let plant = setup.model.as_ref();
        let (n_x, n_u) = (plant.n_x(), plant.n_u());
        let mut rk4 = Rk4::new(n_x, n_u);
        let mut x = setup.x0.clone();
        let mut x_d = vec![0.0; n_x];
        let mut sent: Vec<Vec<f64>> = Vec::with_capacity(steps);
        let (mut ys, mut ds) = (Vec::new(), Vec::new());
        for k in 0..steps {
            let t = k as f64 * setup.dt_s;
            sent.push(law.step_sample(t, Some(Sample::fresh(&x))).to_vec());
            let applied = match k.checked_sub(delay) {
                Some(j) => sent[j].clone(),
                None => vec![0.0; n_u],
            };
            law.acknowledge(k as u64, &applied);
            setup.reference.value_into(t, &mut x_d);
            ys.extend_from_slice(&x);
            ds.extend_from_slice(&x_d);
            rk4.step(plant, t, setup.dt_s, &mut x, &applied);
        }
        crate::metrics::nrmse(&ys, &ds, n_x)
    }

    #[test]
    fn a_law_told_the_actuator_delay_acts_on_the_state_its_command_will_meet() {
        // Seen: SIMO 0.0213 told against 0.0803 not (0.0211 without
        // delay); MIMO 0.0092 against 0.0169 (0.0068).
        for name in ["simo", "mimo"] {
            let (setup, sc) = Setup::of_preset(name);
            let steps = (sc.duration_s / sc.dt_s).round() as usize;
            let delay = 20;
            let mut told_ctx = setup.context();
            told_ctx.actuator_delay_steps = delay as u32;
            let mut told = LqrKf::new(&told_ctx).unwrap();
            let mut untold = LqrKf::new(&setup.context()).unwrap();
            let with = closed_loop_with_actuator_delay(&mut told, &setup, steps, delay);
            let without = closed_loop_with_actuator_delay(&mut untold, &setup, steps, delay);
            let mut prompt = LqrKf::new(&setup.context()).unwrap();
            let undelayed = closed_loop_with_actuator_delay(&mut prompt, &setup, steps, 0);
            eprintln!(
                "lqr_kf {name}, actuator delayed {delay} steps: NRMSE {with:.4} told, \
                 {without:.4} not; {undelayed:.4} without delay"
            );
            assert!(
                with < 1.5 * undelayed,
                "{name}: {with} vs {undelayed} without delay"
            );
            assert!(with < 0.7 * without, "{name}: {with} vs {without} untold");
        }
    }

    #[test]
    fn a_bad_sample_counts_as_lost() {
        let (setup, _) = Setup::of_preset("simo");
        let mut lost = LqrKf::new(&setup.context()).unwrap();
        let mut bad = LqrKf::new(&setup.context()).unwrap();
        for law in [&mut lost, &mut bad] {
            law.step_sample(0.0, Some(Sample::fresh(&setup.x0)));
        }
        let t = setup.dt_s;
        let u_lost = lost.step_sample(t, None).to_vec();
        for x in [
            &[f64::NAN, 0.0][..],
            &[0.1, f64::INFINITY],
            &[0.1],
            &[0.1, 0.2, 0.3],
        ] {
            let mut law = LqrKf::new(&setup.context()).unwrap();
            law.step_sample(0.0, Some(Sample::fresh(&setup.x0)));
            assert_eq!(law.step_sample(t, Some(Sample::fresh(x))), &u_lost[..]);
            assert!(law.telemetry().estimated);
        }
        // A sample older than the run is as bad.
        let too_old = Sample {
            x: &setup.x0,
            age_steps: 2,
        };
        assert_eq!(bad.step_sample(t, Some(too_old)), &u_lost[..]);
    }

    /// A law on the SIMO preset sends three commands (a sample, then two
    /// lost); at step 3 the state of step 1 arrives, off the model by 0.2:
    /// the law must act on it rolled forward through the commands it sent
    /// (within `tolerance` of the true model's RK4), and take the same
    /// sample again, not newer than the one used, as lost.
    pub(in crate::control) fn late_sample_rolls_forward(law: &mut dyn ControlLaw, tolerance: f64) {
        let (setup, _) = Setup::of_preset("simo");
        let dt = setup.dt_s;
        let sent = [
            law.step_sample(0.0, Some(Sample::fresh(&setup.x0)))
                .to_vec(),
            law.step_sample(dt, None).to_vec(),
            law.step_sample(2.0 * dt, None).to_vec(),
        ];
        let y = [0.6, 0.3];
        law.step_sample(
            3.0 * dt,
            Some(Sample {
                x: &y,
                age_steps: 2,
            }),
        );
        let mut expected = y.to_vec();
        let mut rk4 = Rk4::new(2, 1);
        for (j, u) in sent.iter().enumerate().skip(1) {
            rk4.step(&Simo, j as f64 * dt, dt, &mut expected, u);
        }
        let tel = law.telemetry();
        assert!(!tel.estimated);
        for (got, want) in tel.x_s.iter().zip(&expected) {
            assert!(
                (got - want).abs() < tolerance,
                "{:?} vs {expected:?}",
                tel.x_s
            );
        }
        law.step_sample(
            4.0 * dt,
            Some(Sample {
                x: &y,
                age_steps: 3,
            }),
        );
        assert!(law.telemetry().estimated);
    }

    #[test]
    fn a_late_sample_is_fused_at_its_step_and_rolled_forward() {
        let (setup, _) = Setup::of_preset("simo");
        // The filter fuses it with its own estimate: near the roll-forward, not on it.
        late_sample_rolls_forward(&mut LqrKf::new(&setup.context()).unwrap(), 5e-4);
    }

    #[test]
    fn reset_returns_to_the_constructed_state() {
        let (setup, _) = Setup::of_preset("mimo");
        let mut law = LqrKf::new(&setup.context()).unwrap();
        let run = |law: &mut LqrKf| {
            let mut out = Vec::new();
            for k in 0..300 {
                let t = k as f64 * setup.dt_s;
                let x = [0.5 + 0.001 * k as f64, 0.4];
                let sample = (k % 3 != 0).then(|| Sample::fresh(&x));
                out.extend_from_slice(law.step_sample(t, sample));
            }
            out.push(law.covariance()[(0, 0)]);
            out
        };
        let first = run(&mut law);
        law.reset();
        let fresh = LqrKf::new(&setup.context()).unwrap();
        assert_eq!(law.gain(), fresh.gain());
        assert_eq!(first, run(&mut law));
    }

    #[test]
    fn needs_the_model() {
        let (setup, _) = Setup::of_preset("simo");
        let mut ctx = setup.context();
        ctx.model = None;
        let err = LqrKf::new(&ctx).err().unwrap();
        assert_eq!(err.field, "controller.kind");
        assert!(err.reason.contains("lqr_kf"), "{err}");
        let mut ctx = setup.context();
        ctx.model = Some(Arc::new(Mimo));
        assert_eq!(LqrKf::new(&ctx).err().unwrap().field, "plant");
    }

    #[test]
    fn closed_loop_tracks_on_simo_and_mimo_with_and_without_loss() {
        // Seen: SIMO 0.0211 in all three, MIMO 0.0068, 0.0068, 0.0083.
        for name in ["simo", "mimo"] {
            let (setup, sc) = Setup::of_preset(name);
            let steps = (sc.duration_s / sc.dt_s).round() as usize;
            let mut law = LqrKf::new(&setup.context()).unwrap();
            for (losses, bound) in [((0.0, 0.0), 0.03), ((0.2, 0.0), 0.03), ((0.2, 0.2), 0.03)] {
                law.reset();
                let (nrmse, ns) = closed_loop(&mut law, &setup, steps, losses, 1);
                eprintln!(
                    "lqr_kf {name}: NRMSE {nrmse:.4} at (sensor, actuator) loss {losses:?}; \
                     {ns:.0} ns/step"
                );
                assert!(nrmse < bound, "{name} at {losses:?}: {nrmse}");
            }
        }
    }
}

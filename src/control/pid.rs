//! The PID baseline: one PID loop per input, with back-calculation
//! anti-windup, the last sample held on a lost one, and gains that follow
//! from the run's own `dt_s`, `Q`, `R` and `u_max` by one rule, the same on
//! every plant (no per-plant tuning).
//!
//! # Pairing
//!
//! Input `i` drives the state `j` with the largest `|g_ji(0, x₀)|` of the
//! model (each state paired with at most one input: greedy over the entries
//! of `g` in decreasing size); the sign of `g_ji` is the loop's sign. When
//! that state feeds another state that no input drives — `ẋ_k = c x_j + …`,
//! `c = ∂f_k/∂x_j` at `(0, x₀)` by central differences, the largest such `|c|`
//! — the pair is a chain (SIMO, pendulums, the VSM with `δ̇ = 2π(ω − 50)`,
//! mass–spring systems), and a PID on the driven state alone would leave the
//! upstream state's error uncorrected. The loop is then what a control
//! engineer uses on a position loop with a velocity sensor: P and I on the
//! state at the top of the chain, D from the driven state (its error
//! `e_j = x_j − x_d,j` stands for `ė_k / c`, exactly so on a reference that
//! is consistent with the chain), i.e. PD + I with the derivative measured,
//! not differentiated (no derivative kick, no noise amplified by `1/Δt`).
//! Otherwise (both states driven, first-order loops: MIMO, tanks) the loop
//! is a PI on the driven state: a derivative adds nothing to a first-order
//! loop.
//!
//! Without a model (an advertised plant), input `i` drives state
//! `n_x − n_u + i` with a positive unit gain, and state `n_x − 2n_u + i`,
//! when it exists, sits above it with unit coupling: the `[positions;
//! velocities]` layout of mechanical models.
//!
//! # Gains
//!
//! *Chain* (`k` above `j`, `β = c g_ji`): with `y = e_k`, `ẏ = c e_j`,
//! `ÿ = β u` and `w = β u`, the run's cost `q_k e_k² + q_j e_j² + r u²` is
//! `q_k y² + (q_j/c²) ẏ² + (r/β²) w²`, whose LQR on the double integrator is
//! `w = −(k₁ y + k₂ ẏ)` with `k₁ = √(q_k/r')`, `k₂ = √(q_j/(c² r') + 2k₁)`,
//! `r' = r/β²`. Hence `u = −K_p e_k − K_d e_j − K_i ∫e_k` with
//! `K_p = k₁/β = sgn(β) √(q_k/r)`, `K_d = k₂ c/β`.
//!
//! *First order* (`ė_j = g_ji u`): the scalar LQR of `q_j e² + r u²` gives
//! `K_p = sgn(g_ji) √(q_j/r)`, the closed-loop pole `|g_ji| √(q_j/r)`.
//!
//! Two caps then slow the loop down uniformly (every pole scaled by the same
//! `α ≤ 1`, so the damping the LQR chose is kept: `k₁ → α²k₁`, `k₂ → αk₂`,
//! or `K_p → αK_p`):
//! - sampling: the fastest pole `p_f` obeys `p_f Δt ≤ 0.2`
//!   ([`MAX_POLE_PER_STEP`]), within the rule of thumb `ω Δt ≈ 0.15–0.5`
//!   under which a continuous design survives discretisation (Åström &
//!   Wittenmark, *Computer-Controlled Systems*, 3rd ed., 1997, ch. 8);
//! - the bound: an error of the tracked state's reference amplitude `A`
//!   (`Σ |amplitude|` of its sinusoids) commands at most `u_max`,
//!   `|K_p| A ≤ u_max`, so that the loop stays linear over the range the
//!   reference spans (no cap on a constant reference or an unbounded input).
//!
//! The integral comes last: its rate `λ_I` is a third of the slowest decay
//! rate `p_s` of the loop without it ([`INTEGRAL_SLOWDOWN`]), `K_i = K_p λ_I`
//! (`T_i = 1/λ_I`), so that it removes a steady offset without adding a slow
//! oscillation. Anti-windup by back-calculation (Åström & Hägglund,
//! *Advanced PID Control*, ISA 2006, on integrator windup): the integral,
//! kept in command units, moves by
//! `Δt (−K_i e_k + (u_clipped − u_unclipped)/T_t)`, with their tracking time
//! `T_t = √(T_i T_d)`, `T_d = k₂/k₁` in a chain and `1/p` (the loop's time
//! constant) in a first-order loop (floored at `Δt`). A sample lost, the
//! loop runs on the last one held (the integral keeps integrating its error).
//!
//! A loop whose states the cost does not weight (`q = 0`) has zero gains.

use crate::aic::{Sample, Telemetry, UMax};
use crate::error::FieldError;
use crate::plants::Plant;
use crate::reference::ReferenceSpec;

use super::{clip, usable, ControlLaw, ControllerKind, LawContext, LawSignals};

/// The fastest closed-loop pole times `Δt` the gain rule allows.
pub const MAX_POLE_PER_STEP: f64 = 0.2;

/// How many times slower than the loop's slowest pole the integral acts.
pub const INTEGRAL_SLOWDOWN: f64 = 3.0;

/// The command weight a zero `r` (which a model's description allows) is
/// designed with: the LQR's gain is then unbounded, and the caps set the loop.
const R_FLOOR: f64 = 1e-12;

/// One input's PID: `u = −K_p e_tracked − K_d e_damped + I`, `I` the
/// integral part (command units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidLoop {
    pub input: usize,
    /// The state the P and I parts act on: the top of a chain, or the driven state.
    pub tracked: usize,
    /// The driven state whose error is the D part's measured rate (a chain only).
    pub damped: Option<usize>,
    pub k_p: f64,
    pub k_i: f64,
    pub k_d: f64,
    /// The back-calculation's tracking time `T_t` (s).
    pub tracking_time_s: f64,
}

/// Which state an input drives, with what signed gain, and the undriven
/// state above it (with its signed coupling `∂f_k/∂x_j`), if any.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pairing {
    driven: usize,
    gain: f64,
    upstream: Option<(usize, f64)>,
}

/// The last usable sample, held while samples are lost; before the first
/// one, the run's initial state. Shared with the droop law.
#[derive(Debug, Clone)]
pub(crate) struct SampleHold {
    x0: Vec<f64>,
    x: Vec<f64>,
    /// The step the held sample was measured at (`None`: still `x₀`).
    measured_step: Option<u64>,
    steps_taken: u64,
}

impl SampleHold {
    pub(crate) fn new(x0: &[f64]) -> Self {
        Self {
            x0: x0.to_vec(),
            x: x0.to_vec(),
            measured_step: None,
            steps_taken: 0,
        }
    }

    /// Takes this step's sample; returns whether the held state is an
    /// estimate (nothing usable arrived). A sample of the wrong length, with
    /// a non-finite entry, older than the run or not newer than the one
    /// held counts as lost.
    pub(crate) fn take(&mut self, sample: Option<Sample<'_>>) -> bool {
        let k = self.steps_taken;
        self.steps_taken += 1;
        let fresh = usable(sample, self.x.len()).and_then(|s| {
            let measured = k.checked_sub(s.age_steps)?;
            let newer = self.measured_step.is_none_or(|m| measured > m);
            newer.then_some((s, measured))
        });
        match fresh {
            Some((s, measured)) => {
                self.x.copy_from_slice(s.x);
                self.measured_step = Some(measured);
                false
            }
            None => true,
        }
    }

    pub(crate) fn x(&self) -> &[f64] {
        &self.x
    }

    pub(crate) fn reset(&mut self) {
        self.x.copy_from_slice(&self.x0);
        self.measured_step = None;
        self.steps_taken = 0;
    }
}

/// The PID baseline (see the module's doc for the rule).
#[derive(Debug, Clone)]
pub struct Pid {
    loops: Vec<PidLoop>,
    dt_s: f64,
    reference: ReferenceSpec,
    q: Vec<f64>,
    r: Vec<f64>,
    u_max: UMax,
    hold: SampleHold,
    /// The integral part of each loop, in command units.
    integral: Vec<f64>,
    /// This step's commands before the bound.
    unclipped: Vec<f64>,
    signals: LawSignals,
}

impl Pid {
    pub fn new(ctx: &LawContext<'_>) -> Result<Pid, FieldError> {
        check_context(ctx)?;
        let pairings = match &ctx.model {
            Some(model) if (model.n_x(), model.n_u()) != (ctx.n_x, ctx.n_u) => {
                return Err(FieldError::new(
                    "plant",
                    format!(
                        "the model has {} states and {} inputs, the run {} and {}",
                        model.n_x(),
                        model.n_u(),
                        ctx.n_x,
                        ctx.n_u
                    ),
                ))
            }
            Some(model) => pair_from_model(model.as_ref(), ctx.x0, ctx.n_x, ctx.n_u),
            None => structural_pairing(ctx.n_x, ctx.n_u),
        };
        let amplitude = |state: usize| {
            ctx.reference.states[state]
                .sinusoids
                .iter()
                .map(|s| s.amplitude.abs())
                .sum::<f64>()
        };
        let loops = pairings
            .iter()
            .enumerate()
            .map(|(i, p)| design_loop(i, p, ctx.q, ctx.r[i], ctx.dt_s, ctx.u_max.of(i), amplitude))
            .collect();
        Ok(Pid {
            loops,
            dt_s: ctx.dt_s,
            reference: ctx.reference.clone(),
            q: ctx.q.to_vec(),
            r: ctx.r.to_vec(),
            u_max: ctx.u_max.clone(),
            hold: SampleHold::new(ctx.x0),
            integral: vec![0.0; ctx.n_u],
            unclipped: vec![0.0; ctx.n_u],
            signals: LawSignals::new(ctx.n_x, ctx.n_u),
        })
    }

    /// The loops the rule built, one per input.
    pub fn loops(&self) -> &[PidLoop] {
        &self.loops
    }
}

/// The context's dimensions agree and its numbers are usable; the error
/// names the offending field.
pub(crate) fn check_context(ctx: &LawContext<'_>) -> Result<(), FieldError> {
    let (n_x, n_u) = (ctx.n_x, ctx.n_u);
    if n_u == 0 || n_u > n_x {
        return Err(FieldError::new(
            "controller.n_u",
            format!("needs 1 ≤ n_u ≤ n_x = {n_x}, got {n_u}"),
        ));
    }
    if !(ctx.dt_s.is_finite() && ctx.dt_s > 0.0) {
        return Err(FieldError::new(
            "dt_s",
            format!("must be a finite number > 0, got {}", ctx.dt_s),
        ));
    }
    let lengths = [
        ("reference", ctx.reference.n_x(), n_x),
        ("x0", ctx.x0.len(), n_x),
        ("controller.q", ctx.q.len(), n_x),
        ("controller.r", ctx.r.len(), n_u),
    ];
    for (field, got, want) in lengths {
        if got != want {
            return Err(FieldError::new(
                field,
                format!("needs {want} entries, got {got}"),
            ));
        }
    }
    if !ctx.reference.is_finite() || ctx.x0.iter().any(|v| !v.is_finite()) {
        return Err(FieldError::new(
            "reference",
            "the reference and the initial state must be finite",
        ));
    }
    if ctx.q.iter().any(|q| !(q.is_finite() && *q >= 0.0)) {
        return Err(FieldError::new(
            "controller.q",
            "must be finite numbers ≥ 0",
        ));
    }
    if ctx.r.iter().any(|r| !(r.is_finite() && *r >= 0.0)) {
        return Err(FieldError::new(
            "controller.r",
            "must be finite numbers ≥ 0",
        ));
    }
    if (0..n_u).any(|i| ctx.u_max.of(i).is_nan() || ctx.u_max.of(i) <= 0.0) {
        return Err(FieldError::new("controller.u_max", "must be numbers > 0"));
    }
    Ok(())
}

/// Pairs each input with the state its column of `g(0, x₀)` drives most
/// (greedy over `|g_ji|`, a state taken once), and looks for the undriven
/// state above it in `∂f/∂x` at `(0, x₀)`. An input whose column is zero
/// (or not finite) at `x₀` gets the structural pairing's state, unit gain.
fn pair_from_model(model: &dyn Plant, x0: &[f64], n_x: usize, n_u: usize) -> Vec<Pairing> {
    let mut g = vec![0.0; n_x * n_u];
    model.g(0.0, x0, &mut g);
    let mut entries: Vec<(f64, usize, usize)> = (0..n_x)
        .flat_map(|j| (0..n_u).map(move |i| (j, i)))
        .map(|(j, i)| (g[j * n_u + i], i, j))
        .filter(|(gji, _, _)| gji.is_finite() && *gji != 0.0)
        .collect();
    entries.sort_by(|a, b| b.0.abs().total_cmp(&a.0.abs()));
    let mut driven_by: Vec<Option<(usize, f64)>> = vec![None; n_u];
    let mut state_taken = vec![false; n_x];
    for (gji, i, j) in entries {
        if driven_by[i].is_none() && !state_taken[j] {
            driven_by[i] = Some((j, gji));
            state_taken[j] = true;
        }
    }
    for (i, d) in driven_by.iter_mut().enumerate() {
        if d.is_none() {
            let structural = n_x - n_u + i;
            let j = if state_taken[structural] {
                (0..n_x).find(|j| !state_taken[*j]).unwrap_or(structural)
            } else {
                structural
            };
            state_taken[j] = true;
            *d = Some((j, 1.0));
        }
    }
    let jacobian_column = |j: usize| {
        let h = 1e-6 * x0[j].abs().max(1.0);
        let (mut plus, mut minus) = (x0.to_vec(), x0.to_vec());
        plus[j] += h;
        minus[j] -= h;
        let (mut f_plus, mut f_minus) = (vec![0.0; n_x], vec![0.0; n_x]);
        model.f(0.0, &plus, &mut f_plus);
        model.f(0.0, &minus, &mut f_minus);
        f_plus
            .iter()
            .zip(&f_minus)
            .map(|(a, b)| (a - b) / (2.0 * h))
            .collect::<Vec<f64>>()
    };
    driven_by
        .into_iter()
        .flatten()
        .map(|(driven, gain)| {
            let column = jacobian_column(driven);
            let upstream = (0..n_x)
                .filter(|k| !state_taken[*k] && column[*k].is_finite())
                .filter(|k| column[*k].abs() > 1e-9)
                .max_by(|a, b| column[*a].abs().total_cmp(&column[*b].abs()))
                .map(|k| (k, column[k]));
            Pairing {
                driven,
                gain,
                upstream,
            }
        })
        .collect()
}

/// The pairing without a model: the last `n_u` states are driven, each by
/// its input with unit gain, and the state `n_u` places above each sits
/// upstream with unit coupling.
fn structural_pairing(n_x: usize, n_u: usize) -> Vec<Pairing> {
    (0..n_u)
        .map(|i| {
            let driven = n_x - n_u + i;
            Pairing {
                driven,
                gain: 1.0,
                upstream: driven.checked_sub(n_u).map(|k| (k, 1.0)),
            }
        })
        .collect()
}

/// The slowest decay rate and the fastest pole magnitude of `s² + k₂ s + k₁`.
pub(crate) fn pd_poles(k1: f64, k2: f64) -> (f64, f64) {
    let disc = k2 * k2 - 4.0 * k1;
    if disc >= 0.0 {
        let root = disc.sqrt();
        (0.5 * (k2 - root), 0.5 * (k2 + root))
    } else {
        (0.5 * k2, k1.sqrt())
    }
}

/// The uniform slow-down `α ≤ 1` of a loop whose fastest pole is
/// `fastest_pole` and whose proportional gain is `k_p` (at `α = 1`) when
/// the gain scales as `α^gain_power`.
fn slow_down(fastest_pole: f64, dt_s: f64, k_p: f64, gain_power: i32, u_max: f64, a: f64) -> f64 {
    let mut alpha: f64 = 1.0;
    if fastest_pole * dt_s > MAX_POLE_PER_STEP {
        alpha = MAX_POLE_PER_STEP / (fastest_pole * dt_s);
    }
    if u_max.is_finite() && a > 0.0 && k_p.abs() * a > u_max {
        alpha = alpha.min((u_max / (k_p.abs() * a)).powf(1.0 / f64::from(gain_power)));
    }
    alpha
}

fn design_loop(
    input: usize,
    pairing: &Pairing,
    q: &[f64],
    r: f64,
    dt_s: f64,
    u_max: f64,
    amplitude: impl Fn(usize) -> f64,
) -> PidLoop {
    let r = r.max(R_FLOOR);
    let j = pairing.driven;
    let zero = |tracked: usize, damped: Option<usize>| PidLoop {
        input,
        tracked,
        damped,
        k_p: 0.0,
        k_i: 0.0,
        k_d: 0.0,
        tracking_time_s: f64::INFINITY,
    };
    match pairing.upstream {
        Some((k, c)) if q[k] > 0.0 => {
            let beta = c * pairing.gain;
            let r_w = r / (beta * beta);
            let k1 = (q[k] / r_w).sqrt();
            let k2 = (q[j] / (c * c * r_w) + 2.0 * k1).sqrt();
            let alpha = slow_down(pd_poles(k1, k2).1, dt_s, k1 / beta, 2, u_max, amplitude(k));
            let (k1, k2) = (alpha * alpha * k1, alpha * k2);
            let lambda_i = pd_poles(k1, k2).0 / INTEGRAL_SLOWDOWN;
            let k_p = k1 / beta;
            let t_d = k2 / k1;
            PidLoop {
                input,
                tracked: k,
                damped: Some(j),
                k_p,
                k_i: k_p * lambda_i,
                k_d: k2 * c / beta,
                tracking_time_s: (t_d / lambda_i).sqrt().max(dt_s),
            }
        }
        _ if q[j] > 0.0 => {
            let b = pairing.gain.abs();
            let k = (q[j] / r).sqrt();
            let alpha = slow_down(b * k, dt_s, k, 1, u_max, amplitude(j));
            let (k, pole) = (alpha * k, alpha * b * k);
            let lambda_i = pole / INTEGRAL_SLOWDOWN;
            let k_p = pairing.gain.signum() * k;
            PidLoop {
                input,
                tracked: j,
                damped: None,
                k_p,
                k_i: k_p * lambda_i,
                k_d: 0.0,
                tracking_time_s: (1.0 / (pole * lambda_i)).sqrt().max(dt_s),
            }
        }
        Some((k, _)) => zero(k, Some(j)),
        None => zero(j, None),
    }
}

impl ControlLaw for Pid {
    fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64] {
        let estimated = self.hold.take(sample);
        self.signals
            .observe(self.hold.x(), &self.reference, t_s, estimated);
        let e = &self.signals.e;
        for (l, unclipped) in self.loops.iter().zip(&mut self.unclipped) {
            let derivative = l.damped.map_or(0.0, |d| l.k_d * e[d]);
            *unclipped = -l.k_p * e[l.tracked] - derivative + self.integral[l.input];
        }
        self.signals.u.copy_from_slice(&self.unclipped);
        clip(&mut self.signals.u, &self.u_max);
        let e = &self.signals.e;
        for l in &self.loops {
            let i = l.input;
            let back_calculation = (self.signals.u[i] - self.unclipped[i]) / l.tracking_time_s;
            self.integral[i] += self.dt_s * (-l.k_i * e[l.tracked] + back_calculation);
        }
        self.signals.stage_cost(&self.q, &self.r);
        &self.signals.u
    }

    fn telemetry(&mut self) -> Telemetry<'_> {
        self.signals.telemetry()
    }

    fn reset(&mut self) {
        self.hold.reset();
        self.integral.fill(0.0);
        self.unclipped.fill(0.0);
        let (n_x, n_u) = (self.signals.x_s.len(), self.signals.u.len());
        self.signals = LawSignals::new(n_x, n_u);
    }

    fn kind(&self) -> ControllerKind {
        ControllerKind::Pid
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::f64::consts::SQRT_2;
    use std::sync::Arc;

    use super::*;
    // `ẋ₁ = x₂`, `ẋ₂ = b u`: the chain the gain rule is derived on.
    use crate::control::lqr_kf::tests::DoubleIntegrator;
    use crate::plants::{Rk4, VsmParams};
    use crate::reference::SignalSpec;

    /// `ẋ = b u`: a first-order loop.
    struct Integrator {
        b: f64,
    }
    impl Plant for Integrator {
        fn n_x(&self) -> usize {
            1
        }
        fn n_u(&self) -> usize {
            1
        }
        fn f(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
            out[0] = 0.0;
        }
        fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
            out[0] = self.b;
        }
    }

    /// What a [`LawContext`] borrows, owned by the test.
    pub(crate) struct Setup {
        pub reference: ReferenceSpec,
        pub x0: Vec<f64>,
        pub q: Vec<f64>,
        pub r: Vec<f64>,
        pub u_max: UMax,
        pub dt_s: f64,
        pub model: Option<Arc<dyn Plant>>,
        pub vsm: Option<VsmParams>,
    }

    impl Setup {
        pub(crate) fn ctx(&self) -> LawContext<'_> {
            LawContext {
                n_x: self.x0.len(),
                n_u: self.r.len(),
                dt_s: self.dt_s,
                reference: &self.reference,
                x0: &self.x0,
                q: &self.q,
                r: &self.r,
                u_max: &self.u_max,
                gamma_c: 1.0,
                actuator_delay_steps: 0,
                model: self.model.clone(),
                vsm: self.vsm.clone(),
            }
        }

        /// A preset's run, the model known.
        pub(crate) fn preset(name: &str) -> Self {
            let sc = crate::scenario::scenario(name).unwrap();
            let vsm = match &sc.plant {
                crate::plants::PlantModel::Vsm(p) => Some(p.clone()),
                _ => None,
            };
            Self {
                model: sc.plant.shared_simulator(),
                reference: sc.reference,
                x0: sc.x0,
                q: sc.controller.q,
                r: sc.controller.r,
                u_max: sc.controller.u_max.unwrap(),
                dt_s: sc.dt_s,
                vsm,
            }
        }
    }

    /// The double integrator with `b = 2`, `Q = I`, `R = 1`, `Δt = 0.01`,
    /// no bound, holding `x_d = [1, 0]`.
    fn double_integrator() -> Setup {
        Setup {
            reference: ReferenceSpec::new(vec![
                SignalSpec::constant(1.0),
                SignalSpec::constant(0.0),
            ]),
            x0: vec![0.0, 0.0],
            q: vec![1.0, 1.0],
            r: vec![1.0],
            u_max: UMax::One(f64::INFINITY),
            dt_s: 0.01,
            model: Some(Arc::new(DoubleIntegrator { b: 2.0 })),
            vsm: None,
        }
    }

    /// Equal to rounding: a double root's `√disc` is exact only to `√ε`.
    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-7 * (1.0 + b.abs())
    }

    #[test]
    fn chain_gains_by_hand() {
        // β = c b = 2, r' = r/β² = 1/4: k₁ = √(1/(1/4)) = 2,
        // k₂ = √(1/(1/4) + 2·2) = √8; s² + √8 s + 2 = (s + √2)².
        // K_p = k₁/β = 1, K_d = k₂ c/β = √2, λ_I = √2/3, K_i = √2/3,
        // T_d = k₂/k₁ = √2, T_i = 3/√2, T_t = √(T_i T_d) = √3.
        let pid = Pid::new(&double_integrator().ctx()).unwrap();
        let l = pid.loops()[0];
        assert_eq!((l.tracked, l.damped), (0, Some(1)));
        assert!(close(l.k_p, 1.0), "{l:?}");
        assert!(close(l.k_d, SQRT_2), "{l:?}");
        assert!(close(l.k_i, SQRT_2 / 3.0), "{l:?}");
        assert!(close(l.tracking_time_s, 3f64.sqrt()), "{l:?}");
    }

    #[test]
    fn first_order_gains_by_hand_with_the_sign_of_g() {
        // ẋ = −3u, q = 4, r = 1: K_p = −√(4/1) = −2, pole 3·2 = 6,
        // λ_I = 2, K_i = −4, T_t = √(T_i T_d) = √(½ · ⅙) = 1/√12.
        let setup = Setup {
            reference: ReferenceSpec::new(vec![SignalSpec::constant(0.0)]),
            x0: vec![0.0],
            q: vec![4.0],
            r: vec![1.0],
            u_max: UMax::One(f64::INFINITY),
            dt_s: 0.01,
            model: Some(Arc::new(Integrator { b: -3.0 })),
            vsm: None,
        };
        let l = Pid::new(&setup.ctx()).unwrap().loops()[0];
        assert_eq!((l.tracked, l.damped, l.k_d), (0, None, 0.0));
        assert!(close(l.k_p, -2.0), "{l:?}");
        assert!(close(l.k_i, -4.0), "{l:?}");
        assert!(close(l.tracking_time_s, 1.0 / 12f64.sqrt()), "{l:?}");
    }

    #[test]
    fn the_sampling_cap_slows_every_pole_alike() {
        // Δt = 0.5: the double pole √2 gives 0.71 rad per step, so
        // α = 0.2/(0.5·√2): k₁ = 2α² = 0.16, k₂ = √8 α = 0.8, (s + 0.4)².
        // K_p = 0.08, K_d = 0.4, λ_I = 0.4/3, K_i = 0.08·0.4/3,
        // T_d = 5, T_i = 7.5, T_t = √37.5.
        let setup = Setup {
            dt_s: 0.5,
            ..double_integrator()
        };
        let l = Pid::new(&setup.ctx()).unwrap().loops()[0];
        assert!(close(l.k_p, 0.08), "{l:?}");
        assert!(close(l.k_d, 0.4), "{l:?}");
        assert!(close(l.k_i, 0.08 * 0.4 / 3.0), "{l:?}");
        assert!(close(l.tracking_time_s, 37.5f64.sqrt()), "{l:?}");
    }

    #[test]
    fn the_bound_caps_the_gain_against_the_reference_amplitude() {
        // A = 1 (x_d,1 = 1 + sin t), u_max = 0.5 < K_p A = 1: α² = 0.5,
        // k₁ = 1, k₂ = 2, (s + 1)²: K_p = 0.5, K_d = 1, K_i = 1/6, T_t = √6.
        let setup = Setup {
            reference: ReferenceSpec::new(vec![
                SignalSpec::constant(1.0).plus_sin(-1.0, 1.0, 0.0),
                SignalSpec::sin(1.0, 1.0, 0.0),
            ]),
            u_max: UMax::One(0.5),
            ..double_integrator()
        };
        let l = Pid::new(&setup.ctx()).unwrap().loops()[0];
        assert!(close(l.k_p, 0.5), "{l:?}");
        assert!(close(l.k_d, 1.0), "{l:?}");
        assert!(close(l.k_i, 1.0 / 6.0), "{l:?}");
        assert!(close(l.tracking_time_s, 6f64.sqrt()), "{l:?}");
    }

    #[test]
    fn pairing_follows_the_model_and_falls_back_on_the_layout() {
        let simo = Pid::new(&Setup::preset("simo").ctx()).unwrap();
        assert_eq!(
            (simo.loops()[0].tracked, simo.loops()[0].damped),
            (0, Some(1))
        );
        // Unscaled LQR: K_p = sgn β √(q₁/r) = √(0.5/5e-4) ≈ 31.6 > u_max/A =
        // 15.7, so the bound's cap applies.
        assert!(close(simo.loops()[0].k_p, 15.7), "{:?}", simo.loops());
        // MIMO: g(x₀) = [[0, 3.5], [1.5, 0]]: input 0 drives x₂, input 1 x₁.
        let mimo = Pid::new(&Setup::preset("mimo").ctx()).unwrap();
        let pairs: Vec<_> = mimo.loops().iter().map(|l| (l.tracked, l.damped)).collect();
        assert_eq!(pairs, [(1, None), (0, None)]);
        assert!(close(mimo.loops()[0].k_p, (1.0f64 / 5e-3).sqrt()));
        // VSM: ω driven (g = 1/h), δ above it with c = 2π; no cap on a
        // constant reference: K_p = √(q_δ/r) = √1000.
        let vsm = Pid::new(&Setup::preset("vsm").ctx()).unwrap();
        let l = vsm.loops()[0];
        assert_eq!((l.tracked, l.damped), (0, Some(1)));
        assert!((l.k_p - 1000f64.sqrt()).abs() < 1e-6, "{l:?}");
        // No model: the last n_u states driven, the ones n_u above upstream.
        assert_eq!(
            structural_pairing(4, 2),
            [
                Pairing {
                    driven: 2,
                    gain: 1.0,
                    upstream: Some((0, 1.0))
                },
                Pairing {
                    driven: 3,
                    gain: 1.0,
                    upstream: Some((1, 1.0))
                },
            ]
        );
        let mut no_model = Setup::preset("simo");
        no_model.model = None;
        let l = Pid::new(&no_model.ctx()).unwrap().loops()[0];
        assert_eq!((l.tracked, l.damped), (0, Some(1)));
    }

    #[test]
    fn one_step_by_hand() {
        // x = [0.5, 0.2], x_d = [1, 0]: e = [−0.5, 0.2].
        // P = −K_p e₁ = 0.5, D = −K_d e₂ = −0.2√2, I = 0.
        let setup = double_integrator();
        let mut pid = Pid::new(&setup.ctx()).unwrap();
        let x = [0.5, 0.2];
        let u0 = pid.step_sample(0.0, Some(Sample::fresh(&x)))[0];
        assert!(close(u0, 0.5 - 0.2 * SQRT_2), "{u0}");
        let tel = pid.telemetry();
        assert_eq!(tel.e, [-0.5, 0.2]);
        assert!(!tel.estimated);
        assert!(close(tel.actor_objective, 0.25 + 0.04 + u0 * u0));
        // The integral moved by Δt(−K_i e₁) = 0.01·(√2/3)·0.5.
        let u1 = pid.step_sample(0.01, Some(Sample::fresh(&x)))[0];
        assert!(close(u1 - u0, 0.01 * SQRT_2 / 3.0 * 0.5), "{}", u1 - u0);
    }

    #[test]
    fn back_calculation_stops_the_integral_where_the_formula_says() {
        // At u_max = 0.1 the command saturates (P + D = 0.217); the integral
        // moves by Δt(K_i·0.5 + (0.1 − (P + D + I))/T_t) and stops at
        // I* = 0.1 + T_t K_i 0.5 − (P + D) = 0.1 + √3(√2/3)0.5 − 0.217.
        let setup = Setup {
            u_max: UMax::One(0.1),
            ..double_integrator()
        };
        let mut pid = Pid::new(&setup.ctx()).unwrap();
        let x = [0.5, 0.2];
        let l = pid.loops()[0];
        let (k_i, t_t) = (l.k_i, l.tracking_time_s);
        let pd = -l.k_p * -0.5 - l.k_d * 0.2;
        assert!(close(pd, 0.5 - 0.2 * SQRT_2) && close(k_i, SQRT_2 / 3.0));
        assert_eq!(pid.step_sample(0.0, Some(Sample::fresh(&x))), [0.1]);
        assert!(close(
            pid.integral[0],
            0.01 * (k_i * 0.5 + (0.1 - pd) / t_t)
        ));
        let mut last = pid.integral[0];
        for k in 1..20_000 {
            assert_eq!(
                pid.step_sample(k as f64 * 0.01, Some(Sample::fresh(&x))),
                [0.1]
            );
            assert!(pid.integral[0] >= last - 1e-15, "the integral turned back");
            last = pid.integral[0];
        }
        let fixed_point = 0.1 + t_t * k_i * 0.5 - pd;
        assert!(
            (last - fixed_point).abs() < 1e-12,
            "{last} vs {fixed_point}"
        );
        // Without back-calculation it would have reached 200 s · K_i · 0.5.
        assert!(last < 0.3);
    }

    #[test]
    fn a_lost_sample_holds_the_last_one() {
        let setup = double_integrator();
        let (mut lossy, mut twin) = (
            Pid::new(&setup.ctx()).unwrap(),
            Pid::new(&setup.ctx()).unwrap(),
        );
        let x = [0.5, 0.2];
        lossy.step_sample(0.0, Some(Sample::fresh(&x)));
        twin.step_sample(0.0, Some(Sample::fresh(&x)));
        let held = lossy.step_sample(0.01, None).to_vec();
        assert_eq!(held, twin.step_sample(0.01, Some(Sample::fresh(&x))));
        let tel = lossy.telemetry();
        assert!(tel.estimated);
        assert_eq!(tel.x_s, x);
    }

    #[test]
    fn a_bad_sample_counts_as_lost() {
        let setup = double_integrator();
        let mut reference = Pid::new(&setup.ctx()).unwrap();
        // Before any sample the law holds x₀.
        let expected: Vec<Vec<f64>> = (0..5)
            .map(|k| reference.step_sample(k as f64 * 0.01, None).to_vec())
            .collect();
        let mut pid = Pid::new(&setup.ctx()).unwrap();
        let bad: [&[f64]; 5] = [
            &[1.0],
            &[1.0, 2.0, 3.0],
            &[f64::NAN, 0.0],
            &[0.0, f64::INFINITY],
            &[],
        ];
        for (k, x) in bad.iter().enumerate() {
            let u = pid.step_sample(k as f64 * 0.01, Some(Sample::fresh(x)));
            assert_eq!(u, expected[k].as_slice());
            assert!(pid.telemetry().estimated);
            assert_eq!(pid.telemetry().x_s, [0.0, 0.0]);
        }
    }

    #[test]
    fn a_sample_older_than_the_held_one_is_ignored() {
        let mut hold = SampleHold::new(&[0.0]);
        assert!(!hold.take(Some(Sample::fresh(&[1.0]))));
        // Step 1, measured at step −1: older than the run.
        assert!(hold.take(Some(Sample {
            x: &[2.0],
            age_steps: 2
        })));
        // Step 2, measured at step 0: not newer than the one held.
        assert!(hold.take(Some(Sample {
            x: &[3.0],
            age_steps: 2
        })));
        assert_eq!(hold.x(), [1.0]);
        // Step 3, measured at step 2: newer, taken though late.
        assert!(!hold.take(Some(Sample {
            x: &[4.0],
            age_steps: 1
        })));
        assert_eq!(hold.x(), [4.0]);
    }

    #[test]
    fn reset_gives_the_same_commands_again() {
        let setup = Setup {
            u_max: UMax::One(0.3),
            ..double_integrator()
        };
        let mut pid = Pid::new(&setup.ctx()).unwrap();
        let run = |pid: &mut Pid| -> Vec<f64> {
            (0..50)
                .map(|k| {
                    let x = [0.01 * k as f64, -0.2];
                    let sample = (k % 3 != 0).then_some(Sample::fresh(&x));
                    pid.step_sample(k as f64 * 0.01, sample)[0]
                })
                .collect()
        };
        let first = run(&mut pid);
        pid.reset();
        assert_eq!(run(&mut pid), first);
    }

    /// Runs `law` on `plant` for `steps` without loss; returns the states
    /// and the reference, row-major.
    pub(crate) fn closed_loop(
        law: &mut dyn ControlLaw,
        plant: &dyn Plant,
        setup: &Setup,
        steps: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        closed_loop_with_loss(law, plant, setup, steps, 0.0)
    }

    /// [`closed_loop`] with each sensor sample lost with probability
    /// `loss` (a fixed pseudo-random sequence).
    pub(crate) fn closed_loop_with_loss(
        law: &mut dyn ControlLaw,
        plant: &dyn Plant,
        setup: &Setup,
        steps: usize,
        loss: f64,
    ) -> (Vec<f64>, Vec<f64>) {
        let n_x = plant.n_x();
        let mut rk = Rk4::new(n_x, plant.n_u());
        let mut x = setup.x0.clone();
        let (mut states, mut desired) = (Vec::new(), Vec::new());
        let mut x_d = vec![0.0; n_x];
        let mut lcg: u64 = 0x9E37_79B9_7F4A_7C15;
        for k in 0..steps {
            let t = k as f64 * setup.dt_s;
            lcg = lcg
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let lost = ((lcg >> 11) as f64 / (1u64 << 53) as f64) < loss;
            let sample = (!lost).then_some(Sample::fresh(&x));
            let u = law.step_sample(t, sample).to_vec();
            rk.step(plant, t, setup.dt_s, &mut x, &u);
            setup.reference.value_into(t + setup.dt_s, &mut x_d);
            states.extend_from_slice(&x);
            desired.extend_from_slice(&x_d);
        }
        (states, desired)
    }

    #[test]
    fn tracks_the_simo_and_mimo_references() {
        for (name, steps) in [("simo", 20_000), ("mimo", 30_000)] {
            let setup = Setup::preset(name);
            let mut pid = Pid::new(&setup.ctx()).unwrap();
            let plant = setup.model.clone().unwrap();
            let (y, y_d) = closed_loop(&mut pid, plant.as_ref(), &setup, steps);
            let nrmse = crate::metrics::nrmse(&y, &y_d, 2);
            pid.reset();
            let (y, y_d) = closed_loop_with_loss(&mut pid, plant.as_ref(), &setup, steps, 0.5);
            let lossy = crate::metrics::nrmse(&y, &y_d, 2);
            eprintln!("{name}: NRMSE {nrmse:.4}, {lossy:.4} at 50 % sensor loss");
            assert!(nrmse < 0.2, "{name}: NRMSE {nrmse}");
        }
    }

    #[test]
    fn keeps_the_vsm_synchronous_after_its_power_step() {
        let setup = Setup::preset("vsm");
        let mut pid = Pid::new(&setup.ctx()).unwrap();
        let plant = setup.model.clone().unwrap();
        let (y, _) = closed_loop(&mut pid, plant.as_ref(), &setup, 10_000);
        let slip: Vec<f64> = y.chunks(2).map(|x| (x[1] - 50.0).abs()).collect();
        let peak = slip.iter().copied().fold(0.0, f64::max);
        let last_second = slip[9_000..].iter().copied().fold(0.0, f64::max);
        let angle_error = (y[y.len() - 2] - setup.reference.value(0.0)[0]).abs();
        eprintln!(
            "vsm: peak |ω−50| {peak:.4} Hz, last second {last_second:.2e} Hz, \
             final |δ−δ_d| {angle_error:.2e} rad"
        );
        pid.reset();
        let (y, _) = closed_loop_with_loss(&mut pid, plant.as_ref(), &setup, 10_000, 0.5);
        let lossy_last_second = y[18_000..]
            .chunks(2)
            .map(|x| (x[1] - 50.0).abs())
            .fold(0.0, f64::max);
        eprintln!("vsm at 50 % sensor loss: last second {lossy_last_second:.2e} Hz");
        assert!(last_second < 0.01 && angle_error < 0.01);
    }

    #[test]
    fn runs_the_unseen_suite() {
        for entry in crate::model::suite::suite() {
            let m = &entry.model;
            let setup = Setup {
                reference: m.reference.clone(),
                x0: m.x0.clone().unwrap(),
                q: m.q.clone(),
                r: m.r.clone(),
                u_max: m.u_max.clone().unwrap(),
                dt_s: m.dt_s,
                model: Some(entry.plant.clone()),
                vsm: None,
            };
            let mut pid = Pid::new(&setup.ctx()).unwrap();
            let steps = (m.duration_s / m.dt_s).round() as usize;
            let (y, y_d) = closed_loop(&mut pid, entry.plant.as_ref(), &setup, steps);
            let nrmse = crate::metrics::nrmse(&y, &y_d, m.n_x);
            let pairs: Vec<_> = pid
                .loops()
                .iter()
                .map(|l| (l.tracked, l.damped, l.k_p, l.k_d, l.k_i))
                .collect();
            eprintln!("{}: NRMSE {nrmse:.4} {pairs:?}", m.name);
            assert!(nrmse < 0.2, "{}: NRMSE {nrmse}", m.name);
        }
    }
}

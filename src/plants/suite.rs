//! The unseen-plant suite: six systems from the control literature that no
//! preset was tuned on, each with the description a plant would advertise
//! ([`ModelDescription`]). They run with the default controller
//! ([`crate::aic::default_controller`]) and nothing else (`aic suite`), and a
//! plant service can serve them (`aic plant --models suite`).
//!
//! Together they cover `n_x` 2–4, `n_u` 1 and 2, a state-dependent input gain
//! (chain, Lotka–Volterra), strong nonlinearity in `f` (Van der
//! Pol, tanks, Duffing springs, Lotka–Volterra), unstable (Van der Pol,
//! inverted pendulum) and lightly damped (Duffing pair) open loops, and
//! references from 0.25 to 2 rad/s with amplitudes from 0.3 to 3 and offsets.
//!
//! Every reference is one the plant can follow exactly (`ẋ_d` consistent with
//! the states no input drives, e.g. `v_d = ṗ_d`): an error in a state no
//! input reaches could not be removed by any controller.

use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

use super::Plant;
use crate::aic::UMax;
use crate::model::{ModelDescription, PlantEntry};
use crate::reference::{ReferenceSpec, SignalSpec};

/// The names of the suite's models, in [`suite`]'s order.
pub const SUITE_NAMES: [&str; 6] = [
    "vanderpol",
    "inverted_pendulum",
    "two_tank",
    "chain3",
    "duffing_pair",
    "lotka_volterra",
];

/// The forced Van der Pol oscillator (van der Pol 1926; Khalil, *Nonlinear
/// Systems*, 3rd ed., §2.7): `ẋ₁ = x₂`, `ẋ₂ = μ(1 − x₁²)x₂ − x₁ + u`, μ = 1.
/// The origin is unstable (a stable limit cycle of amplitude ≈ 2 surrounds
/// it); the damping changes sign with `x₁`.
#[derive(Debug, Clone, Copy)]
pub struct VanDerPol {
    pub mu: f64,
}

impl Plant for VanDerPol {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = x[1];
        out[1] = self.mu * (1.0 - x[0] * x[0]) * x[1] - x[0];
    }
    fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 1.0;
    }
}

/// A pendulum balanced upright by a torque at its pivot (the inverted
/// pendulum of Åström & Murray, *Feedback Systems*, 2nd ed., §2.1, with a
/// motor at the pivot): `θ̈ = (g/l) sin θ − c θ̇ + u / (m l²)`, θ from
/// upright, `m` = 0.25 kg, `l` = 2 m, `c` = 0.1 /s, `u` in N·m. Unstable
/// open loop (pole ≈ +2.2 rad/s); gravity's torque `m g l sin θ` is the
/// nonlinearity, and up to 4.9 N·m of the 10 N·m bound go to holding it.
#[derive(Debug, Clone, Copy)]
pub struct InvertedPendulum {
    pub mass_kg: f64,
    pub length_m: f64,
    pub damping: f64,
}

impl Plant for InvertedPendulum {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = x[1];
        out[1] = 9.81 / self.length_m * x[0].sin() - self.damping * x[1];
    }
    fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 1.0 / (self.mass_kg * self.length_m * self.length_m);
    }
}

/// Two coupled tanks, each with its own pump, tank 1 draining into tank 2
/// (the lower half of Johansson's quadruple-tank process, IEEE TCST 8(3),
/// 2000, with a smaller rig's areas): `A ḣ₁ = k u₁ − a√(2g h₁)`,
/// `A ḣ₂ = a√(2g h₁) − a√(2g h₂) + k u₂`; levels in cm, `A` = 15 cm²,
/// `a` = 0.5 cm², `k` = 15 cm³/(V s), `g` = 981 cm/s². Torricelli's outflow
/// `√h` is stiff near empty; the pumps are reversible (u in volts, ±).
#[derive(Debug, Clone, Copy)]
pub struct TwoTank {
    pub area_cm2: f64,
    pub outlet_cm2: f64,
    pub pump_gain: f64,
}

impl TwoTank {
    fn outflow(&self, h: f64) -> f64 {
        self.outlet_cm2 * (2.0 * 981.0 * h.max(0.0)).sqrt()
    }
}

impl Plant for TwoTank {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        2
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        let (q1, q2) = (self.outflow(x[0]), self.outflow(x[1]));
        out[0] = -q1 / self.area_cm2;
        out[1] = (q1 - q2) / self.area_cm2;
    }
    fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
        let k = self.pump_gain / self.area_cm2;
        out.copy_from_slice(&[k, 0.0, 0.0, k]);
    }
}

/// A three-state chain in strict-feedback form (Krstić, Kanellakopoulos &
/// Kokotović, *Nonlinear and Adaptive Control Design*, 1995, ch. 2), each
/// link a first-order lag: `ẋ₁ = −x₁ + x₂`, `ẋ₂ = −x₂ + x₃`,
/// `ẋ₃ = −x₃ − x₁x₂ + (1.5 + cos x₂) u`. The input reaches `x₁` only through
/// two lags; its gain depends on the state.
#[derive(Debug, Clone, Copy)]
pub struct Chain3;

impl Plant for Chain3 {
    fn n_x(&self) -> usize {
        3
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = -x[0] + x[1];
        out[1] = -x[1] + x[2];
        out[2] = -x[2] - x[0] * x[1];
    }
    fn g(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 0.0;
        out[2] = 1.5 + x[1].cos();
    }
}

/// Two masses on hardening (Duffing) springs, coupled by a spring, each
/// pushed by its own force (the coupled Duffing oscillators of Kovacic &
/// Brennan, *The Duffing Equation*, 2011, ch. 1): state `[p₁, p₂, v₁, v₂]`,
/// `v̇ᵢ = −k pᵢ − k₃ pᵢ³ − c vᵢ + k_c (p_j − pᵢ) + uᵢ`, `k` = 1, `k₃` = 0.5,
/// `k_c` = 0.5, `c` = 0.05 (damping ratio ≈ 0.025: lightly damped).
#[derive(Debug, Clone, Copy)]
pub struct DuffingPair {
    pub k: f64,
    pub k3: f64,
    pub kc: f64,
    pub c: f64,
}

impl Plant for DuffingPair {
    fn n_x(&self) -> usize {
        4
    }
    fn n_u(&self) -> usize {
        2
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        let (p1, p2, v1, v2) = (x[0], x[1], x[2], x[3]);
        out[0] = v1;
        out[1] = v2;
        out[2] = -self.k * p1 - self.k3 * p1.powi(3) - self.c * v1 + self.kc * (p2 - p1);
        out[3] = -self.k * p2 - self.k3 * p2.powi(3) - self.c * v2 + self.kc * (p1 - p2);
    }
    fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
        // Row-major 4 × 2: the forces act on the velocities.
        out.copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
    }
}

/// Predator and prey with controlled growth (Lotka–Volterra; harvesting as
/// in Clark, *Mathematical Bioeconomics*, 1990): `ẋ₁ = x₁(α − βx₂ + u₁)`,
/// `ẋ₂ = x₂(δx₁ − γ + u₂)`, α = 1, β = 0.5, δ = 0.5, γ = 1 (equilibrium
/// (2, 2)). Neutrally stable cycles around it, bilinear `f`, and an input
/// gain proportional to each population.
#[derive(Debug, Clone, Copy)]
pub struct LotkaVolterra {
    pub alpha: f64,
    pub beta: f64,
    pub delta: f64,
    pub gamma: f64,
}

impl Plant for LotkaVolterra {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        2
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = x[0] * (self.alpha - self.beta * x[1]);
        out[1] = x[1] * (self.delta * x[0] - self.gamma);
    }
    fn g(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&[x[0], 0.0, 0.0, x[1]]);
    }
}

/// `a sin(ωt + φ)` as one state's reference.
fn sin(a: f64, omega: f64, phase: f64) -> SignalSpec {
    SignalSpec::sin(a, omega, phase)
}

/// A position `a sin(ωt + φ)` and its velocity.
fn position_and_velocity(a: f64, omega: f64, phase: f64) -> (SignalSpec, SignalSpec) {
    (
        sin(a, omega, phase),
        sin(a * omega, omega, phase + FRAC_PI_2),
    )
}

#[allow(clippy::too_many_arguments)]
fn entry(
    name: &str,
    description: &str,
    plant: Arc<dyn Plant>,
    dt_s: f64,
    duration_s: f64,
    reference: Vec<SignalSpec>,
    x0: Vec<f64>,
    q: Vec<f64>,
    r: Vec<f64>,
    u_max: UMax,
    state_bound: f64,
) -> PlantEntry {
    PlantEntry {
        model: ModelDescription {
            name: name.into(),
            description: description.into(),
            n_x: plant.n_x(),
            n_u: plant.n_u(),
            dt_s,
            duration_s,
            reference: ReferenceSpec::new(reference),
            q,
            r,
            x0: Some(x0),
            u_max: Some(u_max),
            state_bound: Some(state_bound),
            controller: None,
        },
        plant,
    }
}

/// The suite: each plant with the description it advertises.
pub fn suite() -> Vec<PlantEntry> {
    let (vdp_p, vdp_v) = position_and_velocity(1.5, 1.0, 0.0);
    let (pen_p, pen_v) = position_and_velocity(0.3, 1.5, 0.0);
    let (d1_p, d1_v) = position_and_velocity(0.8, 0.6, 0.0);
    let (d2_p, d2_v) = position_and_velocity(0.4, 1.2, 0.5);
    // Chain: x₁ = 0.5 sin 2t; x₂ = ẋ₁ + x₁; x₃ = ẋ₂ + x₂.
    let chain = vec![
        sin(0.5, 2.0, 0.0),
        sin(0.5, 2.0, 0.0).plus_sin(1.0, 2.0, FRAC_PI_2),
        sin(-1.5, 2.0, 0.0).plus_sin(2.0, 2.0, FRAC_PI_2),
    ];
    vec![
        entry(
            "vanderpol",
            "Van der Pol oscillator, μ = 1 (unstable origin): 2 states, 1 input",
            Arc::new(VanDerPol { mu: 1.0 }),
            0.001,
            30.0,
            vec![vdp_p, vdp_v],
            vec![0.5, 0.0],
            vec![1.0, 0.2],
            vec![1e-3],
            UMax::One(20.0),
            1e3,
        ),
        entry(
            "inverted_pendulum",
            "Inverted pendulum driven by a torque at its pivot (unstable): 2 states, 1 input",
            Arc::new(InvertedPendulum {
                mass_kg: 0.25,
                length_m: 2.0,
                damping: 0.1,
            }),
            0.001,
            20.0,
            vec![pen_p, pen_v],
            vec![0.2, 0.0],
            vec![1.0, 0.2],
            vec![1e-3],
            UMax::One(10.0),
            1e3,
        ),
        entry(
            "two_tank",
            "Two coupled tanks with a pump each, levels in cm: 2 states, 2 inputs",
            Arc::new(TwoTank {
                area_cm2: 15.0,
                outlet_cm2: 0.5,
                pump_gain: 15.0,
            }),
            0.002,
            40.0,
            vec![
                SignalSpec::constant(12.0).plus_sin(3.0, 0.4, 0.0),
                SignalSpec::constant(10.0).plus_sin(2.0, 0.25, 1.0),
            ],
            vec![9.0, 12.0],
            vec![1.0, 1.0],
            vec![1e-3, 1e-3],
            UMax::One(15.0),
            1e4,
        ),
        entry(
            "chain3",
            "Three-state strict-feedback chain, gain 1.5 + cos x₂: 3 states, 1 input",
            Arc::new(Chain3),
            0.001,
            20.0,
            chain,
            vec![0.5, 0.0, 1.0],
            vec![1.0, 1.0, 1.0],
            vec![1e-3],
            UMax::One(30.0),
            1e3,
        ),
        entry(
            "duffing_pair",
            "Two coupled Duffing oscillators, damping ratio 0.025: 4 states, 2 inputs",
            Arc::new(DuffingPair {
                k: 1.0,
                k3: 0.5,
                kc: 0.5,
                c: 0.05,
            }),
            0.001,
            30.0,
            vec![d1_p, d2_p, d1_v, d2_v],
            vec![0.3, -0.3, 0.0, 0.0],
            vec![1.0, 1.0, 0.2, 0.2],
            vec![1e-3, 1e-3],
            UMax::PerInput(vec![10.0, 10.0]),
            1e3,
        ),
        entry(
            "lotka_volterra",
            "Predator and prey with controlled growth rates, gain ∝ population: 2 states, 2 inputs",
            Arc::new(LotkaVolterra {
                alpha: 1.0,
                beta: 0.5,
                delta: 0.5,
                gamma: 1.0,
            }),
            0.002,
            40.0,
            vec![
                SignalSpec::constant(2.0).plus_sin(0.8, 0.3, 0.0),
                SignalSpec::constant(2.0).plus_sin(0.5, 0.5, 0.0),
            ],
            vec![1.5, 2.5],
            vec![1.0, 1.0],
            vec![1e-3, 1e-3],
            UMax::One(3.0),
            1e3,
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_is_valid_and_named_in_order() {
        let s = suite();
        assert_eq!(s.len(), SUITE_NAMES.len());
        for (e, name) in s.iter().zip(SUITE_NAMES) {
            e.validate().unwrap();
            assert_eq!(e.model.name, name);
            assert!(e.model.n_x >= 2);
        }
        let dims: Vec<(usize, usize)> = s.iter().map(|e| (e.model.n_x, e.model.n_u)).collect();
        assert!(dims.iter().any(|d| d.0 == 2) && dims.iter().any(|d| d.0 == 3));
        assert!(dims.iter().any(|d| d.0 == 4));
        assert!(dims.iter().any(|d| d.1 == 1) && dims.iter().any(|d| d.1 == 2));
    }

    /// The references are trajectories of the plant: in the states no input
    /// drives, `ẋ_d = f(x_d)` (so that an error there is the controller's).
    #[test]
    fn references_are_consistent_where_no_input_acts() {
        for e in suite() {
            let (n_x, n_u) = (e.model.n_x, e.model.n_u);
            let (mut f, mut g, mut rate) = (vec![0.0; n_x], vec![0.0; n_x * n_u], vec![0.0; n_x]);
            for k in 0..50 {
                let t = 0.37 * k as f64;
                let x_d = e.model.reference.value(t);
                e.plant.f(t, &x_d, &mut f);
                e.plant.g(t, &x_d, &mut g);
                e.model.reference.rate_into(t, &mut rate);
                for j in 0..n_x {
                    if g[j * n_u..(j + 1) * n_u].iter().all(|v| *v == 0.0) {
                        assert!(
                            (rate[j] - f[j]).abs() < 1e-12,
                            "{} state {j} at t = {t}: ẋ_d {} vs f {}",
                            e.model.name,
                            rate[j],
                            f[j]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn open_loops_are_as_documented() {
        let mut f = [0.0; 2];
        // Van der Pol: negative damping near the origin.
        VanDerPol { mu: 1.0 }.f(0.0, &[0.0, 1.0], &mut f);
        assert_eq!(f, [1.0, 1.0]);
        // The pendulum falls away from upright.
        let p = InvertedPendulum {
            mass_kg: 0.25,
            length_m: 2.0,
            damping: 0.1,
        };
        p.f(0.0, &[0.1, 0.0], &mut f);
        assert!(f[1] > 0.0);
        // Lotka–Volterra rests at (2, 2).
        let lv = LotkaVolterra {
            alpha: 1.0,
            beta: 0.5,
            delta: 0.5,
            gamma: 1.0,
        };
        lv.f(0.0, &[2.0, 2.0], &mut f);
        assert_eq!(f, [0.0, 0.0]);
    }
}

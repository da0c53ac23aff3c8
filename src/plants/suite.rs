//! The unseen-plant suite's six systems from the control literature, which
//! no preset was tuned on: pure plants (`f`, `g`). Their descriptions — what
//! a plant serving them advertises — are [`crate::model::suite`]'s.
//!
//! Together they cover `n_x` 2–4, `n_u` 1 and 2, a state-dependent input gain
//! (chain, Lotka–Volterra), strong nonlinearity in `f` (Van der
//! Pol, tanks, Duffing springs, Lotka–Volterra), unstable (Van der Pol,
//! inverted pendulum) and lightly damped (Duffing pair) open loops.

use super::Plant;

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

#[cfg(test)]
mod tests {
    use super::*;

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

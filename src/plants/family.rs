//! The plants of the test family ([`crate::model::family`] draws their
//! parameters): pure `f`, `g` of five textbook kinds, each written in terms
//! of a natural frequency `ω_n` and a damping ratio `ζ` so that one
//! generator can span them all.
//!
//! - [`Pendulum`]: `θ̈ = ∓ω_n² sin θ − 2ζω_n θ̇ + b(θ) u`, hanging or
//!   inverted (unstable);
//! - [`Duffing`]: `ẍ = −ω_n² x − k₃ x³ − 2ζω_n ẋ + b(x) u`, a hardening spring;
//! - [`VanDerPol`]: `ẍ = 2ζω_n (1 − x²) ẋ − ω_n² x + b(x) u`, an unstable
//!   origin inside a limit cycle;
//! - [`MassChain`]: masses on linear springs and dampers, 2–4 states: one
//!   mass, one mass behind a first-order actuator lag, or two coupled masses
//!   each pushed by its own force;
//! - [`TwoTank`]: two tanks, tank 1 draining into tank 2, a pump on each.
//!
//! A state-dependent input gain is `b (1 + κ cos x₁)` with `κ < 1`: it never
//! vanishes nor changes sign.

use super::Plant;

/// `b (1 + κ cos x)`: the input gain at first state `x`.
fn gain(b: f64, kappa: f64, x: f64) -> f64 {
    b * (1.0 + kappa * x.cos())
}

/// A pendulum driven by a torque at its pivot, hanging (`inverted: false`)
/// or balanced upright (θ from upright, unstable with pole `+ω_n`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pendulum {
    pub omega_n: f64,
    pub zeta: f64,
    pub b: f64,
    pub kappa: f64,
    pub inverted: bool,
}

impl Plant for Pendulum {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        let restoring = if self.inverted { -1.0 } else { 1.0 };
        out[0] = x[1];
        out[1] =
            -restoring * self.omega_n.powi(2) * x[0].sin() - 2.0 * self.zeta * self.omega_n * x[1];
    }
    fn g(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = gain(self.b, self.kappa, x[0]);
    }
}

/// A mass on a hardening spring (`k₃ > 0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Duffing {
    pub omega_n: f64,
    pub zeta: f64,
    pub k3: f64,
    pub b: f64,
    pub kappa: f64,
}

impl Plant for Duffing {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = x[1];
        out[1] = -self.omega_n.powi(2) * x[0]
            - self.k3 * x[0].powi(3)
            - 2.0 * self.zeta * self.omega_n * x[1];
    }
    fn g(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = gain(self.b, self.kappa, x[0]);
    }
}

/// The Van der Pol oscillator with negative damping `2ζω_n` at the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VanDerPol {
    pub omega_n: f64,
    pub zeta: f64,
    pub b: f64,
    pub kappa: f64,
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
        out[1] = 2.0 * self.zeta * self.omega_n * (1.0 - x[0] * x[0]) * x[1]
            - self.omega_n.powi(2) * x[0];
    }
    fn g(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = gain(self.b, self.kappa, x[0]);
    }
}

/// How the masses of a [`MassChain`] are arranged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChainLayout {
    /// One mass, state `[p, v]`, the force on it.
    Single,
    /// One mass behind an actuator lag of time constant `tau_s`, state
    /// `[p, v, F]`: `τ Ḟ = −F + b u`.
    Lagged { tau_s: f64 },
    /// Two masses coupled by a spring of stiffness `coupling · ω_n²`, state
    /// `[p₁, p₂, v₁, v₂]`, a force on each (`n_u` = 2).
    Coupled { coupling: f64 },
}

/// Unit masses on springs `ω_n²` and dampers `2ζω_n`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassChain {
    pub omega_n: f64,
    pub zeta: f64,
    pub b: f64,
    pub layout: ChainLayout,
}

impl MassChain {
    /// The spring and damper's force on a mass at `p` moving at `v`.
    fn restoring(&self, p: f64, v: f64) -> f64 {
        -self.omega_n.powi(2) * p - 2.0 * self.zeta * self.omega_n * v
    }
}

impl Plant for MassChain {
    fn n_x(&self) -> usize {
        match self.layout {
            ChainLayout::Single => 2,
            ChainLayout::Lagged { .. } => 3,
            ChainLayout::Coupled { .. } => 4,
        }
    }
    fn n_u(&self) -> usize {
        match self.layout {
            ChainLayout::Coupled { .. } => 2,
            _ => 1,
        }
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        match self.layout {
            ChainLayout::Single => {
                out[0] = x[1];
                out[1] = self.restoring(x[0], x[1]);
            }
            ChainLayout::Lagged { tau_s } => {
                out[0] = x[1];
                out[1] = self.restoring(x[0], x[1]) + x[2];
                out[2] = -x[2] / tau_s;
            }
            ChainLayout::Coupled { coupling } => {
                let k_c = coupling * self.omega_n.powi(2);
                out[0] = x[2];
                out[1] = x[3];
                out[2] = self.restoring(x[0], x[2]) + k_c * (x[1] - x[0]);
                out[3] = self.restoring(x[1], x[3]) + k_c * (x[0] - x[1]);
            }
        }
    }
    fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        match self.layout {
            ChainLayout::Single => out[1] = self.b,
            ChainLayout::Lagged { tau_s } => out[2] = self.b / tau_s,
            // Row-major 4 × 2: each force acts on its mass's velocity.
            ChainLayout::Coupled { .. } => {
                out[4] = self.b;
                out[7] = self.b;
            }
        }
    }
}

/// Two tanks of unit area, tank 1 draining into tank 2 through Torricelli
/// outlets `c √h`, a reversible pump of gain `b` on each. Around the level
/// `h₀` a tank is a first-order lag of rate `c / (2√h₀)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoTank {
    pub outlet: f64,
    pub b: f64,
}

impl TwoTank {
    fn outflow(&self, h: f64) -> f64 {
        self.outlet * h.max(0.0).sqrt()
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
        out[0] = -q1;
        out[1] = q1 - q2;
    }
    fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&[self.b, 0.0, 0.0, self.b]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_is_as_documented_at_a_hand_checked_point() {
        let mut f = [0.0; 4];
        let mut g = [0.0; 8];
        // Hanging pendulum at θ = π/2 at rest: −ω_n² of gravity.
        let p = Pendulum {
            omega_n: 2.0,
            zeta: 0.1,
            b: 3.0,
            kappa: 0.5,
            inverted: false,
        };
        p.f(0.0, &[std::f64::consts::FRAC_PI_2, 1.0], &mut f);
        assert!((f[1] - (-4.0 - 0.4)).abs() < 1e-12);
        p.g(0.0, &[0.0, 0.0], &mut g);
        assert_eq!(g[1], 4.5);
        // Inverted: falls away from upright.
        Pendulum {
            inverted: true,
            ..p
        }
        .f(0.0, &[0.1, 0.0], &mut f);
        assert!(f[1] > 0.0);
        // Duffing at x = 1, v = 0: −ω_n² − k₃.
        let d = Duffing {
            omega_n: 1.0,
            zeta: 0.5,
            k3: 2.0,
            b: 1.0,
            kappa: 0.0,
        };
        d.f(0.0, &[1.0, 0.0], &mut f);
        assert_eq!(f[1], -3.0);
        // Van der Pol: negative damping at the origin.
        let v = VanDerPol {
            omega_n: 1.0,
            zeta: 0.25,
            b: 1.0,
            kappa: 0.0,
        };
        v.f(0.0, &[0.0, 1.0], &mut f);
        assert_eq!(f[..2], [1.0, 0.5]);
        // The lagged chain: the force state decays at 1/τ and drives the mass.
        let c = MassChain {
            omega_n: 1.0,
            zeta: 0.0,
            b: 2.0,
            layout: ChainLayout::Lagged { tau_s: 0.5 },
        };
        assert_eq!((c.n_x(), c.n_u()), (3, 1));
        c.f(0.0, &[0.0, 0.0, 1.0], &mut f);
        assert_eq!(f[..3], [0.0, 1.0, -2.0]);
        c.g(0.0, &[0.0; 3], &mut g[..3]);
        assert_eq!(g[..3], [0.0, 0.0, 4.0]);
        // Tanks: tank 1 at level 4 drains 2c into tank 2.
        let t = TwoTank {
            outlet: 0.5,
            b: 1.0,
        };
        t.f(0.0, &[4.0, 0.0], &mut f);
        assert_eq!(f[..2], [-1.0, 1.0]);
    }
}

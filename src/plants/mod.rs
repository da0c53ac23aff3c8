//! The simulated plants of the paper (section IV): `ẋ = f(t, x) + g(t, x) u`,
//! integrated with classic RK4 while the input is held over the step.
//!
//! Only the plant side (the simulator, the metrics of identifier alignment)
//! reads `f` and `g`; the controller never does. [`suite`] holds the six
//! unseen plants the default controller is measured on.

pub mod family;
pub mod mimo;
pub mod simo;
pub mod suite;
pub mod vsm;

use serde::{Deserialize, Serialize};

pub use mimo::Mimo;
pub use simo::Simo;
pub use vsm::{Vsm, VsmOverrides, VsmParams};

/// An input-affine plant `ẋ = f(t, x) + g(t, x) u`.
pub trait Plant: Send + Sync {
    fn n_x(&self) -> usize;
    fn n_u(&self) -> usize;
    /// Drift `f(t, x)` into `out` (length `n_x`).
    fn f(&self, t_s: f64, x: &[f64], out: &mut [f64]);
    /// Input matrix `g(t, x)` into `out`, row-major `n_x × n_u`.
    fn g(&self, t_s: f64, x: &[f64], out: &mut [f64]);
}

/// The plant of a run: one of the built-in models, or a model that only the
/// plant service advertising it can simulate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "model", rename_all = "lowercase")]
pub enum PlantModel {
    Simo,
    Mimo,
    Vsm(VsmParams),
    /// A model a plant service advertises ([`crate::model::ModelDescription`]):
    /// its `f` and `g` live with that service, so nothing here can simulate it.
    Advertised {
        n_x: usize,
        n_u: usize,
    },
}

impl PlantModel {
    /// The built-in model that simulates this one; `None` for an advertised model.
    pub fn simulator(&self) -> Option<&dyn Plant> {
        match self {
            PlantModel::Simo => Some(&Simo),
            PlantModel::Mimo => Some(&Mimo),
            PlantModel::Vsm(p) => Some(p),
            PlantModel::Advertised { .. } => None,
        }
    }

    /// [`Self::simulator`], owned (for a run on its own task or thread).
    pub fn shared_simulator(&self) -> Option<std::sync::Arc<dyn Plant>> {
        Some(match self {
            PlantModel::Simo => std::sync::Arc::new(Simo),
            PlantModel::Mimo => std::sync::Arc::new(Mimo),
            PlantModel::Vsm(p) => std::sync::Arc::new(p.clone()),
            PlantModel::Advertised { .. } => return None,
        })
    }

    pub fn n_x(&self) -> usize {
        match self {
            PlantModel::Advertised { n_x, .. } => *n_x,
            built_in => built_in.simulator().map_or(0, |p| p.n_x()),
        }
    }

    pub fn n_u(&self) -> usize {
        match self {
            PlantModel::Advertised { n_u, .. } => *n_u,
            built_in => built_in.simulator().map_or(0, |p| p.n_u()),
        }
    }
}

/// RK4 integrator with its stage buffers, sized once for a plant.
#[derive(Debug, Clone)]
pub struct Rk4 {
    k: [Vec<f64>; 4],
    x_stage: Vec<f64>,
    f_buf: Vec<f64>,
    g_buf: Vec<f64>,
}

impl Rk4 {
    pub fn new(n_x: usize, n_u: usize) -> Self {
        Self {
            k: std::array::from_fn(|_| vec![0.0; n_x]),
            x_stage: vec![0.0; n_x],
            f_buf: vec![0.0; n_x],
            g_buf: vec![0.0; n_x * n_u],
        }
    }

    fn rate(&mut self, plant: &dyn Plant, t_s: f64, stage: usize, u: &[f64]) {
        let n_u = u.len();
        plant.f(t_s, &self.x_stage, &mut self.f_buf);
        plant.g(t_s, &self.x_stage, &mut self.g_buf);
        for (j, k) in self.k[stage].iter_mut().enumerate() {
            let gu: f64 = (0..n_u).map(|i| self.g_buf[j * n_u + i] * u[i]).sum();
            *k = self.f_buf[j] + gu;
        }
    }

    /// Advances `x` from `t_s` to `t_s + dt_s` with `u` held.
    pub fn step(&mut self, plant: &dyn Plant, t_s: f64, dt_s: f64, x: &mut [f64], u: &[f64]) {
        let half = 0.5 * dt_s;
        self.x_stage.copy_from_slice(x);
        self.rate(plant, t_s, 0, u);
        for (s, (x0, k)) in self.x_stage.iter_mut().zip(x.iter().zip(&self.k[0])) {
            *s = x0 + half * k;
        }
        self.rate(plant, t_s + half, 1, u);
        for (s, (x0, k)) in self.x_stage.iter_mut().zip(x.iter().zip(&self.k[1])) {
            *s = x0 + half * k;
        }
        self.rate(plant, t_s + half, 2, u);
        for (s, (x0, k)) in self.x_stage.iter_mut().zip(x.iter().zip(&self.k[2])) {
            *s = x0 + dt_s * k;
        }
        self.rate(plant, t_s + dt_s, 3, u);
        for (j, xj) in x.iter_mut().enumerate() {
            *xj += dt_s / 6.0
                * (self.k[0][j] + 2.0 * self.k[1][j] + 2.0 * self.k[2][j] + self.k[3][j]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ẋ = −x + u, a plant with a closed-form solution.
    struct FirstOrder;
    impl Plant for FirstOrder {
        fn n_x(&self) -> usize {
            1
        }
        fn n_u(&self) -> usize {
            1
        }
        fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
            out[0] = -x[0];
        }
        fn g(&self, _t: f64, _x: &[f64], out: &mut [f64]) {
            out[0] = 1.0;
        }
    }

    #[test]
    fn rk4_is_fourth_order_accurate() {
        // x(t) = u + (x0 − u) e^{−t}
        let exact = 2.0 + (1.0 - 2.0) * (-1.0f64).exp();
        let mut errors = Vec::new();
        for steps in [10, 20] {
            let dt = 1.0 / steps as f64;
            let mut rk = Rk4::new(1, 1);
            let mut x = [1.0];
            for k in 0..steps {
                rk.step(&FirstOrder, k as f64 * dt, dt, &mut x, &[2.0]);
            }
            errors.push((x[0] - exact).abs());
        }
        let order = (errors[0] / errors[1]).log2();
        assert!((order - 4.0).abs() < 0.2, "observed order {order}");
        assert!(errors[1] < 1e-7);
    }

    #[test]
    fn models_serialise_by_name() {
        let json = serde_json::to_string(&PlantModel::Simo).unwrap();
        assert_eq!(json, r#"{"model":"simo"}"#);
        let back: PlantModel = serde_json::from_str(r#"{"model":"mimo"}"#).unwrap();
        assert_eq!(back, PlantModel::Mimo);
    }
}

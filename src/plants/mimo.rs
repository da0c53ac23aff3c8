//! The paper's nonlinear MIMO benchmark (section IV-B, from Wang et al.):
//! `f = [x₂ − x₁; ½(x₁x₂ − x₁)]`, `g = [[0, 3 + x₂], [1 + x₁, 0]]`.

use super::Plant;

#[derive(Debug, Clone, Copy, Default)]
pub struct Mimo;

impl Plant for Mimo {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        2
    }
    fn f(&self, _t_s: f64, x: &[f64], out: &mut [f64]) {
        out[0] = x[1] - x[0];
        out[1] = 0.5 * (x[0] * x[1] - x[0]);
    }
    fn g(&self, _t_s: f64, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 3.0 + x[1];
        out[2] = 1.0 + x[0];
        out[3] = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drift_and_input_by_hand() {
        let mut f = [0.0; 2];
        let mut g = [0.0; 4];
        Mimo.f(0.0, &[2.0, 3.0], &mut f);
        Mimo.g(0.0, &[2.0, 3.0], &mut g);
        assert_eq!(f, [1.0, 0.5 * (6.0 - 2.0)]);
        assert_eq!(g, [0.0, 6.0, 3.0, 0.0]);
    }
}

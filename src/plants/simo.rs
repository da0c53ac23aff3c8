//! The paper's nonlinear SIMO benchmark (section IV-A, from Vamvoudakis & Lewis):
//! `f = [−x₁ + x₂; −½x₁ − ½x₂(1 − (cos 2x₁ + 2)²)]`, `g = [0; cos 2x₁ + 2]`.

use super::Plant;

#[derive(Debug, Clone, Copy, Default)]
pub struct Simo;

impl Plant for Simo {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t_s: f64, x: &[f64], out: &mut [f64]) {
        let c = (2.0 * x[0]).cos() + 2.0;
        out[0] = -x[0] + x[1];
        out[1] = -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c);
    }
    fn g(&self, _t_s: f64, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = (2.0 * x[0]).cos() + 2.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drift_and_input_by_hand() {
        let mut f = [0.0; 2];
        let mut g = [0.0; 2];
        Simo.f(0.0, &[0.0, 1.0], &mut f);
        Simo.g(0.0, &[0.0, 1.0], &mut g);
        // cos 0 + 2 = 3: ẋ₂ = −0.5·1·(1 − 9) = 4
        assert_eq!(f, [1.0, 4.0]);
        assert_eq!(g, [0.0, 3.0]);
    }
}

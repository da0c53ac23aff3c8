//! One-hidden-layer perceptron with the bipolar sigmoid, `y = W σ(V x)`, as the
//! paper uses for the actor and the identifier, plus the pieces of its
//! back-propagation that the controller needs. Every buffer is owned by the
//! caller so that a control step allocates nothing.

use nalgebra::{DMatrix, DVector};

/// Bipolar sigmoid `σ(z) = 2/(1+e^{-z}) - 1`, odd, with range (−1, 1).
#[inline]
pub fn bipolar_sigmoid(z: f64) -> f64 {
    2.0 / (1.0 + (-z).exp()) - 1.0
}

/// Derivative of the bipolar sigmoid written through its value `s = σ(z)`:
/// `σ'(z) = (1 − s²)/2` (the paper's `1 − σ²` drops the factor ½).
#[inline]
pub fn bipolar_sigmoid_slope(s: f64) -> f64 {
    0.5 * (1.0 - s * s)
}

/// Weights of `y = W σ(V x)`: `v` is hidden × inputs, `w` is outputs × hidden.
#[derive(Debug, Clone, PartialEq)]
pub struct SigmoidMlp {
    pub v: DMatrix<f64>,
    pub w: DMatrix<f64>,
}

/// The activations of one forward pass, kept for back-propagation.
#[derive(Debug, Clone)]
pub struct MlpPass {
    /// σ(V x), one entry per hidden neuron.
    pub hidden: DVector<f64>,
    /// W σ(V x).
    pub output: DVector<f64>,
}

impl MlpPass {
    pub fn new(n_hidden: usize, n_out: usize) -> Self {
        Self {
            hidden: DVector::zeros(n_hidden),
            output: DVector::zeros(n_out),
        }
    }
}

impl SigmoidMlp {
    pub fn zeros(n_in: usize, n_hidden: usize, n_out: usize) -> Self {
        Self {
            v: DMatrix::zeros(n_hidden, n_in),
            w: DMatrix::zeros(n_out, n_hidden),
        }
    }

    pub fn n_in(&self) -> usize {
        self.v.ncols()
    }
    pub fn n_hidden(&self) -> usize {
        self.v.nrows()
    }
    pub fn n_out(&self) -> usize {
        self.w.nrows()
    }

    /// Forward pass into `pass`, allocation-free.
    pub fn forward(&self, input: &DVector<f64>, pass: &mut MlpPass) {
        pass.hidden.gemv(1.0, &self.v, input, 0.0);
        pass.hidden.apply(|z| *z = bipolar_sigmoid(*z));
        pass.output.gemv(1.0, &self.w, &pass.hidden, 0.0);
    }

    /// Given `dl_dy` (∂loss/∂output), writes ∂loss/∂(V x), i.e. the gradient at the
    /// hidden pre-activations, into `dl_dz`.
    pub fn hidden_gradient(&self, pass: &MlpPass, dl_dy: &DVector<f64>, dl_dz: &mut DVector<f64>) {
        dl_dz.gemv_tr(1.0, &self.w, dl_dy, 0.0);
        for (g, s) in dl_dz.iter_mut().zip(pass.hidden.iter()) {
            *g *= bipolar_sigmoid_slope(*s);
        }
    }

    /// Jacobian of the output with respect to the inputs `first..first+cols` of
    /// `x`, i.e. `W diag(σ') V[:, first..]`, written into `jac` (outputs × cols).
    /// `scratch` holds one hidden-sized column.
    pub fn input_jacobian(
        &self,
        pass: &MlpPass,
        first: usize,
        jac: &mut DMatrix<f64>,
        scratch: &mut DVector<f64>,
    ) {
        for c in 0..jac.ncols() {
            for h in 0..self.n_hidden() {
                scratch[h] = bipolar_sigmoid_slope(pass.hidden[h]) * self.v[(h, first + c)];
            }
            let mut col = jac.column_mut(c);
            col.gemv(1.0, &self.w, scratch, 0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigmoid_slope_matches_finite_difference() {
        for &z in &[-3.0, -0.4, 0.0, 0.7, 2.5] {
            let h = 1e-6;
            let fd = (bipolar_sigmoid(z + h) - bipolar_sigmoid(z - h)) / (2.0 * h);
            let an = bipolar_sigmoid_slope(bipolar_sigmoid(z));
            assert!((fd - an).abs() < 1e-9, "z={z}: fd {fd} vs {an}");
        }
        assert_eq!(bipolar_sigmoid(0.0), 0.0);
        assert!((bipolar_sigmoid(1.0) + bipolar_sigmoid(-1.0)).abs() < 1e-15);
    }

    #[test]
    fn input_jacobian_matches_finite_difference() {
        let mut mlp = SigmoidMlp::zeros(4, 5, 3);
        for (i, v) in mlp.v.iter_mut().enumerate() {
            *v = ((i * 37 % 11) as f64 - 5.0) * 0.21;
        }
        for (i, w) in mlp.w.iter_mut().enumerate() {
            *w = ((i * 13 % 7) as f64 - 3.0) * 0.33;
        }
        let x = DVector::from_vec(vec![0.3, -0.8, 0.5, 1.1]);
        let mut pass = MlpPass::new(5, 3);
        mlp.forward(&x, &mut pass);
        let mut jac = DMatrix::zeros(3, 2);
        let mut scratch = DVector::zeros(5);
        mlp.input_jacobian(&pass, 2, &mut jac, &mut scratch);
        let h = 1e-6;
        for c in 0..2 {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[2 + c] += h;
            xm[2 + c] -= h;
            let (mut pp, mut pm) = (MlpPass::new(5, 3), MlpPass::new(5, 3));
            mlp.forward(&xp, &mut pp);
            mlp.forward(&xm, &mut pm);
            for r in 0..3 {
                let fd = (pp.output[r] - pm.output[r]) / (2.0 * h);
                assert!(
                    (fd - jac[(r, c)]).abs() < 1e-8,
                    "({r},{c}) fd {fd} vs {}",
                    jac[(r, c)]
                );
            }
        }
    }
}

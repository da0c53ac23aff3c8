//! The critic: a value estimate `V̂(e) = Ŵ_c · Ψ(e)` over the quadratic monomials
//! of the tracking error (`e₁², e₁e₂, e₂², …`), as in the paper's eq. (activations),
//! generalised to any state dimension. Quadratic features make `V̂` a quadratic
//! form `eᵀPe`, which is what a value function of a quadratic cost is near zero.

use nalgebra::DVector;

/// Number of quadratic monomials of an `n`-vector: `n(n+1)/2`.
pub fn basis_len(n: usize) -> usize {
    n * (n + 1) / 2
}

/// The quadratic basis, ordered `(i, j)` with `i ≤ j`, row by row.
pub fn basis(e: &DVector<f64>, psi: &mut DVector<f64>) {
    let n = e.len();
    let mut k = 0;
    for i in 0..n {
        for j in i..n {
            psi[k] = e[i] * e[j];
            k += 1;
        }
    }
}

/// `Ŵ_c · Ψ(e)` for weights in the order of [`basis`]: the value a critic with
/// these weights gives `e` (the recorder draws the value surface with it).
pub fn quadratic_value(w: &[f64], e: &[f64]) -> f64 {
    let n = e.len();
    let mut k = 0;
    let mut v = 0.0;
    for i in 0..n {
        for j in i..n {
            v += w[k] * e[i] * e[j];
            k += 1;
        }
    }
    v
}

#[derive(Debug, Clone, PartialEq)]
pub struct QuadraticCritic {
    pub w: DVector<f64>,
}

impl QuadraticCritic {
    /// The critic that starts from `V̂(e) = Σ_j p_j e_j²`.
    pub fn diagonal(p: &[f64]) -> Self {
        let n = p.len();
        let mut w = DVector::zeros(basis_len(n));
        let mut k = 0;
        for i in 0..n {
            for j in i..n {
                if i == j {
                    w[k] = p[i];
                }
                k += 1;
            }
        }
        Self { w }
    }

    pub fn value(&self, e: &DVector<f64>) -> f64 {
        quadratic_value(self.w.as_slice(), e.as_slice())
    }

    /// ∇_e V̂(e), written into `grad`.
    pub fn gradient(&self, e: &DVector<f64>, grad: &mut DVector<f64>) {
        grad.fill(0.0);
        let n = e.len();
        let mut k = 0;
        for i in 0..n {
            for j in i..n {
                let w = self.w[k];
                if i == j {
                    grad[i] += 2.0 * w * e[i];
                } else {
                    grad[i] += w * e[j];
                    grad[j] += w * e[i];
                }
                k += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn critic() -> QuadraticCritic {
        QuadraticCritic {
            w: DVector::from_vec(vec![0.7, -0.3, 1.4, 0.2, 0.5, -0.9]),
        }
    }

    #[test]
    fn quadratic_value_by_hand() {
        // w = [1, 2, 3] over (e1², e1 e2, e2²) at e = (2, −1): 4 − 4 + 3.
        assert_eq!(quadratic_value(&[1.0, 2.0, 3.0], &[2.0, -1.0]), 3.0);
        let c = QuadraticCritic::diagonal(&[2.0, 5.0]);
        assert_eq!(c.value(&DVector::from_vec(vec![1.0, 2.0])), 22.0);
    }

    #[test]
    fn basis_is_the_quadratic_monomials() {
        let e = DVector::from_vec(vec![2.0, 3.0]);
        let mut psi = DVector::zeros(3);
        basis(&e, &mut psi);
        assert_eq!(psi.as_slice(), &[4.0, 6.0, 9.0]);
        assert_eq!(basis_len(3), 6);
        let c = QuadraticCritic::diagonal(&[0.5, 1.0]);
        assert_eq!(c.w.as_slice(), &[0.5, 0.0, 1.0]);
        assert_eq!(c.value(&e), 0.5 * 4.0 + 9.0);
    }

    /// ∂V̂/∂e against central differences.
    #[test]
    fn gradient_wrt_error_matches_finite_difference() {
        let c = critic();
        let e = DVector::from_vec(vec![0.4, -1.2, 0.9]);
        let mut g = DVector::zeros(3);
        c.gradient(&e, &mut g);
        let h = 1e-6;
        for i in 0..3 {
            let (mut ep, mut em) = (e.clone(), e.clone());
            ep[i] += h;
            em[i] -= h;
            let fd = (c.value(&ep) - c.value(&em)) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-8, "e[{i}]: fd {fd} vs {}", g[i]);
        }
    }

    /// ∂V̂/∂Ŵ_c = Ψ(e), against central differences.
    #[test]
    fn gradient_wrt_weights_is_the_basis() {
        let c = critic();
        let e = DVector::from_vec(vec![0.4, -1.2, 0.9]);
        let mut psi = DVector::zeros(6);
        basis(&e, &mut psi);
        let h = 1e-6;
        for k in 0..6 {
            let (mut cp, mut cm) = (c.clone(), c.clone());
            cp.w[k] += h;
            cm.w[k] -= h;
            let fd = (cp.value(&e) - cm.value(&e)) / (2.0 * h);
            assert!((fd - psi[k]).abs() < 1e-8);
        }
    }
}

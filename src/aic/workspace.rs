//! The controller's scratch and caches, sized once at construction so that a
//! step allocates nothing.

use nalgebra::{DMatrix, DVector};

use super::{critic, AicConfig, MlpPass};

/// Scratch and caches of one step; sized once at construction.
#[derive(Debug, Clone)]
pub(super) struct Workspace {
    /// The command weight `R` in use ([`AicConfig::delay_detune_s`]).
    pub(super) command_weight: Vec<f64>,
    pub(super) x_s: DVector<f64>,
    pub(super) x_d: DVector<f64>,
    pub(super) x_d_next: DVector<f64>,
    pub(super) e: DVector<f64>,
    /// The actor's input: `ê`, with a trailing 1 when the actor has a bias.
    pub(super) actor_in: DVector<f64>,
    pub(super) u: DVector<f64>,
    pub(super) actor_pass: MlpPass,
    /// Identifier inputs `[x_s; û]` and `[x_s; 0]` with their passes.
    pub(super) xbar_u: DVector<f64>,
    pub(super) xbar_0: DVector<f64>,
    pub(super) id_pass_u: MlpPass,
    pub(super) id_pass_0: MlpPass,
    pub(super) x_hat_u: DVector<f64>,
    pub(super) x_hat_0: DVector<f64>,
    pub(super) e_next_u: DVector<f64>,
    pub(super) e_next_0: DVector<f64>,
    pub(super) x_hat_next: DVector<f64>,
    pub(super) g_hat: DMatrix<f64>,
    pub(super) dv_de: DVector<f64>,
    pub(super) g_col: DVector<f64>,
    pub(super) dj_du: DVector<f64>,
    pub(super) grad_actor_w: DMatrix<f64>,
    pub(super) grad_actor_v: DMatrix<f64>,
    pub(super) actor_dz: DVector<f64>,
    pub(super) id_hidden_scratch: DVector<f64>,
    pub(super) id_dz: DVector<f64>,
    pub(super) id_m: DVector<f64>,
    pub(super) grad_id_w: DMatrix<f64>,
    pub(super) grad_id_v: DMatrix<f64>,
    pub(super) x_tilde: DVector<f64>,
    pub(super) psi: DVector<f64>,
    pub(super) g_hat_row_major: Vec<f64>,
    /// Delay compensation's scratch: a state and the input applied with it.
    pub(super) roll_x: DVector<f64>,
    pub(super) roll_u: DVector<f64>,
    /// `roll_x − identifier_origin`, the coordinates of the identifier's drift.
    pub(super) roll_shifted: DVector<f64>,
    /// The preview: its state, its input to the identifier and pass, the
    /// sensitivity `D = ∂x̂(t+T)/∂v` to the held input `v = γ̄_c û`, the
    /// identifier's Jacobians, its error `ê_p` and `∇V̂(ê_p)`.
    pub(super) prev_y: DVector<f64>,
    pub(super) prev_in: DVector<f64>,
    pub(super) prev_pass: MlpPass,
    pub(super) prev_d: DMatrix<f64>,
    pub(super) prev_d_next: DMatrix<f64>,
    pub(super) prev_jx: DMatrix<f64>,
    pub(super) prev_ju: DMatrix<f64>,
    pub(super) prev_e: DVector<f64>,
    pub(super) prev_dv: DVector<f64>,
    /// The Riccati critic ([`super::Preview::riccati_rate`]): `P`, `F = I + hA`,
    /// `PF`, one column of `G` and `P g_i`.
    pub(super) ric_p: DMatrix<f64>,
    pub(super) ric_a: DMatrix<f64>,
    pub(super) ric_m: DMatrix<f64>,
    pub(super) ric_gi: DVector<f64>,
    pub(super) ric_pg: DVector<f64>,
    /// The integral of the tracking error, `z` of [`AicConfig::integral_rate`].
    pub(super) integral: DVector<f64>,
}

impl Workspace {
    pub(super) fn new(c: &AicConfig) -> Self {
        let (nx, nu, na, ni) = (c.n_x, c.n_u, c.actor_hidden, c.identifier_hidden);
        Self {
            command_weight: c.r.clone(),
            x_s: DVector::zeros(nx),
            x_d: DVector::zeros(nx),
            x_d_next: DVector::zeros(nx),
            e: DVector::zeros(nx),
            actor_in: DVector::from_element(nx + c.actor_bias as usize, 1.0),
            u: DVector::zeros(nu),
            actor_pass: MlpPass::new(na, nu),
            xbar_u: DVector::from_element(nx + nu + c.identifier_bias as usize, 1.0),
            xbar_0: DVector::from_element(nx + nu + c.identifier_bias as usize, 1.0),
            id_pass_u: MlpPass::new(ni, nx),
            id_pass_0: MlpPass::new(ni, nx),
            x_hat_u: DVector::zeros(nx),
            x_hat_0: DVector::zeros(nx),
            e_next_u: DVector::zeros(nx),
            e_next_0: DVector::zeros(nx),
            x_hat_next: DVector::zeros(nx),
            g_hat: DMatrix::zeros(nx, nu),
            dv_de: DVector::zeros(nx),
            g_col: DVector::zeros(nx),
            dj_du: DVector::zeros(nu),
            grad_actor_w: DMatrix::zeros(nu, na),
            grad_actor_v: DMatrix::zeros(na, nx + c.actor_bias as usize),
            actor_dz: DVector::zeros(na),
            id_hidden_scratch: DVector::zeros(ni),
            id_dz: DVector::zeros(ni),
            id_m: DVector::zeros(nx),
            grad_id_w: DMatrix::zeros(nx, ni),
            grad_id_v: DMatrix::zeros(ni, nx + nu + c.identifier_bias as usize),
            x_tilde: DVector::zeros(nx),
            psi: DVector::zeros(critic::basis_len(nx)),
            g_hat_row_major: vec![0.0; nx * nu],
            roll_x: DVector::zeros(nx),
            roll_u: DVector::zeros(nu),
            roll_shifted: DVector::zeros(nx),
            prev_y: DVector::zeros(nx),
            prev_in: DVector::from_element(nx + nu + c.identifier_bias as usize, 1.0),
            prev_pass: MlpPass::new(ni, nx),
            prev_d: DMatrix::zeros(nx, nu),
            prev_d_next: DMatrix::zeros(nx, nu),
            prev_jx: DMatrix::zeros(nx, nx),
            prev_ju: DMatrix::zeros(nx, nu),
            prev_e: DVector::zeros(nx),
            prev_dv: DVector::zeros(nx),
            ric_p: DMatrix::from_diagonal(&DVector::from_column_slice(&c.init_critic_diag)),
            ric_a: DMatrix::zeros(nx, nx),
            ric_m: DMatrix::zeros(nx, nx),
            ric_gi: DVector::zeros(nx),
            ric_pg: DVector::zeros(nx),
            integral: DVector::zeros(nx),
        }
    }
}

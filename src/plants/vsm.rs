//! A virtual synchronous machine on an infinite bus (paper section IV-D), with
//! state `x = [δ (rad), ω (Hz)]` and input `u` = extra power (p.u.) the
//! controller injects:
//!
//! `δ̇ = 2π (ω − ω_nom)`, `ω̇ = (P_m(t) − P_max sin δ − D_p (ω − ω_nom) + u) / H`,
//! `P_max = E V_c / X_eq`.
//!
//! The paper writes `δ̇ = ω − ω_nom`; with ω in Hz and δ in radians the 2π is
//! what makes the units agree. The mechanical (reference) power steps from
//! `p_m_before` to `p_m_after` at `step_time_s`: beyond `P_max` the machine has
//! no equilibrium and, uncontrolled, slips poles while ω drifts away from 50 Hz.

use std::f64::consts::TAU;

use serde::{Deserialize, Serialize};

use super::Plant;
use crate::error::FieldError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct VsmParams {
    /// Virtual inertia (p.u. power per Hz/s): small, so the machine is fragile.
    pub h: f64,
    /// Damping (p.u. power per Hz).
    pub d_p: f64,
    /// Inverter EMF (p.u.).
    pub e: f64,
    /// Grid voltage (p.u.).
    pub v_c: f64,
    /// Equivalent reactance (p.u.).
    pub x_eq: f64,
    pub omega_nom_hz: f64,
    pub p_m_before: f64,
    pub p_m_after: f64,
    pub step_time_s: f64,
}

impl Default for VsmParams {
    fn default() -> Self {
        Self {
            h: 0.5,
            d_p: 1.0,
            e: 1.0,
            v_c: 1.0,
            x_eq: 0.5,
            omega_nom_hz: 50.0,
            p_m_before: 1.0,
            p_m_after: 2.2,
            step_time_s: 0.0,
        }
    }
}

impl VsmParams {
    pub fn p_max(&self) -> f64 {
        self.e * self.v_c / self.x_eq
    }
    /// Mechanical power in force at `t_s`.
    pub fn p_m(&self, t_s: f64) -> f64 {
        if t_s >= self.step_time_s {
            self.p_m_after
        } else {
            self.p_m_before
        }
    }
    /// The pre-disturbance operating point `[δ₀, ω_nom]`, `P_max sin δ₀ = p_m_before`.
    pub fn operating_point(&self) -> [f64; 2] {
        [(self.p_m_before / self.p_max()).asin(), self.omega_nom_hz]
    }
}

impl VsmParams {
    /// Checks the machine; the error names the field (`h`, `x_eq`, …).
    pub fn validate(&self) -> Result<(), FieldError> {
        let positive = [
            ("h", self.h),
            ("e", self.e),
            ("v_c", self.v_c),
            ("x_eq", self.x_eq),
            ("omega_nom_hz", self.omega_nom_hz),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(FieldError::new(
                    field,
                    format!("must be a finite number > 0, got {v}"),
                ));
            }
        }
        let finite = [
            ("d_p", self.d_p),
            ("p_m_before", self.p_m_before),
            ("p_m_after", self.p_m_after),
        ];
        for (field, v) in finite {
            if !v.is_finite() {
                return Err(FieldError::new(field, format!("must be finite, got {v}")));
            }
        }
        if self.d_p < 0.0 {
            return Err(FieldError::new(
                "d_p",
                format!("must be ≥ 0, got {}", self.d_p),
            ));
        }
        if !(self.step_time_s.is_finite() && self.step_time_s >= 0.0) {
            return Err(FieldError::new(
                "step_time_s",
                format!("must be a number of seconds ≥ 0, got {}", self.step_time_s),
            ));
        }
        // The run starts at the operating point, which exists only below P_max.
        if self.p_m_before.abs() > self.p_max() {
            return Err(FieldError::new(
                "p_m_before",
                format!(
                    "must be within ±P_max = E·V_c/X_eq = {} for the machine to have an \
                     operating point before the step, got {}",
                    self.p_max(),
                    self.p_m_before
                ),
            ));
        }
        Ok(())
    }
}

/// The machine parameters a run may change (a `vsm` run spec's
/// `plant_params`); the others stay the preset's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VsmOverrides {
    /// Virtual inertia (p.u. power per Hz/s).
    pub h: Option<f64>,
    /// Damping (p.u. power per Hz).
    pub d_p: Option<f64>,
    /// Inverter EMF (p.u.).
    pub e: Option<f64>,
    /// Grid voltage (p.u.).
    pub v_c: Option<f64>,
    /// Equivalent reactance (p.u.).
    pub x_eq: Option<f64>,
    /// Mechanical power before the step (p.u.): sets the operating point
    /// the run starts from, `P_max sin δ₀ = p_m_before`.
    pub p_m_before: Option<f64>,
    /// Mechanical power after the step (p.u.; `p_m` is the same field).
    #[serde(alias = "p_m")]
    pub p_m_after: Option<f64>,
    /// When the mechanical power steps, in seconds from the run's start.
    pub step_time_s: Option<f64>,
}

impl VsmOverrides {
    /// `base` with every parameter given here, checked.
    pub fn apply(&self, base: &VsmParams) -> Result<VsmParams, FieldError> {
        let mut p = base.clone();
        macro_rules! set {
            ($($f:ident),*) => {$(if let Some(v) = self.$f { p.$f = v; })*};
        }
        set!(h, d_p, e, v_c, x_eq, p_m_before, p_m_after, step_time_s);
        p.validate()?;
        Ok(p)
    }
}

/// The VSM plant; the parameters are the plant.
pub type Vsm = VsmParams;

impl Plant for VsmParams {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, t_s: f64, x: &[f64], out: &mut [f64]) {
        let slip = x[1] - self.omega_nom_hz;
        out[0] = TAU * slip;
        out[1] = (self.p_m(t_s) - self.p_max() * x[0].sin() - self.d_p * slip) / self.h;
    }
    fn g(&self, _t_s: f64, _x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 1.0 / self.h;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plants::Rk4;

    #[test]
    fn operating_point_is_an_equilibrium_before_the_step() {
        let p = VsmParams {
            step_time_s: 1.0,
            ..VsmParams::default()
        };
        let x = p.operating_point();
        let mut f = [0.0; 2];
        p.f(0.0, &x, &mut f);
        assert!(f[0].abs() < 1e-12 && f[1].abs() < 1e-12, "{f:?}");
    }

    #[test]
    fn uncontrolled_machine_loses_synchronism_after_the_step() {
        let p = VsmParams::default();
        assert!(p.p_m_after > p.p_max());
        let mut x = p.operating_point();
        let mut rk = Rk4::new(2, 1);
        let dt = 1e-3;
        let mut max_dev: f64 = 0.0;
        for k in 0..5000 {
            rk.step(&p, k as f64 * dt, dt, &mut x, &[0.0]);
            max_dev = max_dev.max((x[1] - 50.0).abs());
        }
        assert!(max_dev > 0.5, "ω stayed within {max_dev} Hz of 50");
        assert!(
            x[0] > std::f64::consts::PI,
            "δ = {} rad: no pole slip",
            x[0]
        );
    }
}

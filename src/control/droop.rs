//! The VSM's domain baseline: the droop and damping law of a virtual
//! synchronous generator, with a slow integral on the angle so that the
//! machine returns to its reference angle after the power step, and gains
//! from the machine alone (`h`, `d_p`, `P_max`, `ω_nom`).
//!
//! # The law
//!
//! `u = −(K_droop + D_v)(ω − ω_d) − K_I ∫(δ − δ_d) dt`, clipped to `±u_max`,
//! the last sample held on a lost one.
//!
//! - `K_droop = P_rated / (R ω_nom)`, the primary frequency response of grid
//!   codes with droop `R` = 4 % ([`DROOP`], inside the 2–12 % of the EU
//!   network code *Requirements for Generators*, Regulation (EU) 2016/631)
//!   and `P_rated` = 1 p.u. (the machine's rating is the per-unit base):
//!   0.5 p.u./Hz at 50 Hz. It is also the synchronverter's frequency droop
//!   (Zhong & Weiss, "Synchronverters: inverters that mimic synchronous
//!   generators", IEEE Trans. Ind. Electron. 58(4), 2011).
//! - `D_v`, the virtual damping, tops up the machine's own `d_p` and the
//!   droop so that the swing equation linearised at the reference angle has
//!   the damping ratio `ζ = 1/√2` ([`DAMPING_RATIO`]). With `S = P_max cos δ_d`
//!   the synchronising coefficient, `h Δω̇ = −S Δδ − (d_p + K_ω) Δω`,
//!   `Δδ̇ = 2π Δω` gives `ω_n = √(2π S / h)` and `2ζω_n = (d_p + K_ω)/h`
//!   (Kundur, *Power System Stability and Control*, 1994, §12.3, in this
//!   model's units), so `D_v = max(0, 2ζω_n h − d_p − K_droop)`.
//! - `K_I`: without it nothing restores the angle. Beyond `P_max` (the
//!   preset's step) the machine has no equilibrium without a steady extra
//!   power, and droop alone leaves it slipping poles at a frequency offset of
//!   about `ΔP/(d_p + K_ω)`; nor can the law feed `p_m` forward, as it is not
//!   measured. The integral of the angle error plays the slow power-setpoint
//!   correction (secondary control, Kundur §11.1): it learns the change of
//!   `p_m` and settles at the power that holds `δ_d`. Its rate is a third of
//!   the swing mode's decay rate, `λ_I = ζω_n/3`, and `K_I = S λ_I`, for at
//!   low frequency the loop is `2πS s + 2πK_I`: a real pole at `−λ_I` that
//!   leaves the swing mode as designed (Routh: stable for `λ_I < 2ζω_n`).
//!   Back-calculation anti-windup as in [`super::pid`], with
//!   `T_t = √(T_i T_d)`, `T_i = 1/λ_I`, `T_d = 1/(ζω_n)`.
//!
//! No term on `ω̇`: the machine's inertia `h` is virtual already, and an
//! inertia term would need a differentiated (or held, when lost) frequency.
//!
//! The synchronising coefficient is floored at `0.1 P_max`
//! ([`MIN_SYNCHRONISING_SHARE`]): a reference angle at or beyond 90° has none,
//! and the rule then designs as if at 84°.

use std::f64::consts::{FRAC_1_SQRT_2, TAU};

use crate::aic::{Sample, Telemetry, UMax};
use crate::error::FieldError;
use crate::plants::VsmParams;
use crate::reference::ReferenceSpec;

use super::pid::{check_context, pd_poles, SampleHold, INTEGRAL_SLOWDOWN};
use super::{clip, ControlLaw, ControllerKind, LawContext, LawSignals};

/// Frequency droop `R`: a 4 % frequency change moves the power by its rating.
pub const DROOP: f64 = 0.04;

/// The rating the droop refers to (p.u.: the machine's rating is the base).
pub const RATED_POWER_PU: f64 = 1.0;

/// The damping ratio the linearised swing is given.
pub const DAMPING_RATIO: f64 = FRAC_1_SQRT_2;

/// The smallest synchronising coefficient the rule designs with, as a share of `P_max`.
pub const MIN_SYNCHRONISING_SHARE: f64 = 0.1;

/// The droop law's gains for one machine and reference angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroopGains {
    /// `K_droop` (p.u. per Hz).
    pub droop: f64,
    /// `D_v`, the virtual damping (p.u. per Hz).
    pub damping: f64,
    /// `K_I` on the angle error's integral (p.u. per rad·s).
    pub angle_integral: f64,
    /// `S = P_max cos δ_d` (floored), p.u. per rad.
    pub synchronising: f64,
    /// The linearised swing's natural frequency (rad/s).
    pub omega_n_rad_s: f64,
    /// The back-calculation's tracking time `T_t` (s).
    pub tracking_time_s: f64,
}

impl DroopGains {
    /// The rule of the module's doc for `machine` held at `delta_d` (rad).
    pub fn of(machine: &VsmParams, delta_d: f64, dt_s: f64) -> Self {
        let p_max = machine.p_max();
        let synchronising = (p_max * delta_d.cos()).max(MIN_SYNCHRONISING_SHARE * p_max);
        let omega_n = (TAU * synchronising / machine.h).sqrt();
        let droop = RATED_POWER_PU / (DROOP * machine.omega_nom_hz);
        let damping = (2.0 * DAMPING_RATIO * omega_n * machine.h - machine.d_p - droop).max(0.0);
        // The swing mode's slowest decay, the machine's damping included
        // (faster than ζω_n when the machine alone already damps more).
        let decay = pd_poles(
            omega_n * omega_n,
            (machine.d_p + droop + damping) / machine.h,
        )
        .0;
        let lambda_i = decay / INTEGRAL_SLOWDOWN;
        Self {
            droop,
            damping,
            angle_integral: synchronising * lambda_i,
            synchronising,
            omega_n_rad_s: omega_n,
            tracking_time_s: (1.0 / (lambda_i * decay)).sqrt().max(dt_s),
        }
    }

    /// The whole gain on the frequency error, `K_droop + D_v`.
    pub fn frequency(&self) -> f64 {
        self.droop + self.damping
    }
}

/// The droop and damping law of a virtual synchronous generator.
#[derive(Debug, Clone)]
pub struct VsmDroop {
    gains: DroopGains,
    dt_s: f64,
    reference: ReferenceSpec,
    q: Vec<f64>,
    r: Vec<f64>,
    u_max: UMax,
    hold: SampleHold,
    /// The integral part, in p.u. of command.
    integral: f64,
    signals: LawSignals,
}

impl VsmDroop {
    pub fn new(ctx: &LawContext<'_>) -> Result<VsmDroop, FieldError> {
        let machine = ctx.vsm.as_ref().ok_or_else(|| {
            FieldError::new(
                "controller.kind",
                "`vsm_droop` is the droop law of a virtual synchronous machine: it is for \
                 the `vsm` model only",
            )
        })?;
        machine.validate()?;
        if (ctx.n_x, ctx.n_u) != (2, 1) {
            return Err(FieldError::new(
                "controller.kind",
                format!(
                    "`vsm_droop` needs the VSM's 2 states [δ, ω] and 1 input, got {} and {}",
                    ctx.n_x, ctx.n_u
                ),
            ));
        }
        check_context(ctx)?;
        let delta_d = ctx.reference.states[0].value(0.0);
        Ok(VsmDroop {
            gains: DroopGains::of(machine, delta_d, ctx.dt_s),
            dt_s: ctx.dt_s,
            reference: ctx.reference.clone(),
            q: ctx.q.to_vec(),
            r: ctx.r.to_vec(),
            u_max: ctx.u_max.clone(),
            hold: SampleHold::new(ctx.x0),
            integral: 0.0,
            signals: LawSignals::new(2, 1),
        })
    }

    pub fn gains(&self) -> &DroopGains {
        &self.gains
    }
}

impl ControlLaw for VsmDroop {
    fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64] {
        let estimated = self.hold.take(sample);
        self.signals
            .observe(self.hold.x(), &self.reference, t_s, estimated);
        let (angle_error, frequency_error) = (self.signals.e[0], self.signals.e[1]);
        let unclipped = -self.gains.frequency() * frequency_error + self.integral;
        self.signals.u[0] = unclipped;
        clip(&mut self.signals.u, &self.u_max);
        let back_calculation = (self.signals.u[0] - unclipped) / self.gains.tracking_time_s;
        self.integral += self.dt_s * (-self.gains.angle_integral * angle_error + back_calculation);
        self.signals.stage_cost(&self.q, &self.r);
        &self.signals.u
    }

    fn telemetry(&mut self) -> Telemetry<'_> {
        self.signals.telemetry()
    }

    fn reset(&mut self) {
        self.hold.reset();
        self.integral = 0.0;
        self.signals = LawSignals::new(2, 1);
    }

    fn kind(&self) -> ControllerKind {
        ControllerKind::VsmDroop
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::pid::tests::{closed_loop, closed_loop_with_loss, Setup};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * (1.0 + b.abs())
    }

    #[test]
    fn gains_of_the_preset_machine_by_hand() {
        // h = 0.5, d_p = 1, P_max = 2, δ_d = asin ½ = 30°: S = √3,
        // ω_n = √(2π√3/0.5) = 4.66536 rad/s; 2ζω_n h = 3.29891, so
        // D_v = 3.29891 − 1 − 0.5 = 1.79891 and K_ω = 2.29891 p.u./Hz;
        // λ_I = ζω_n/3 = 1.09964 /s, K_I = √3 λ_I = 1.90463,
        // T_t = √3/(ζω_n) = 0.525038 s.
        let setup = Setup::preset("vsm");
        let law = VsmDroop::new(&setup.ctx()).unwrap();
        let g = law.gains();
        assert!(close(g.droop, 0.5), "{g:?}");
        assert!(close(g.synchronising, 3f64.sqrt()), "{g:?}");
        assert!((g.omega_n_rad_s - 4.665_360_9).abs() < 1e-6, "{g:?}");
        assert!((g.damping - 1.798_908_3).abs() < 1e-6, "{g:?}");
        assert!((g.frequency() - 2.298_908_3).abs() < 1e-6, "{g:?}");
        assert!((g.angle_integral - 1.904_625_6).abs() < 1e-6, "{g:?}");
        assert!((g.tracking_time_s - 0.525_037_6).abs() < 1e-6, "{g:?}");
    }

    #[test]
    fn a_machine_damped_enough_gets_no_virtual_damping() {
        let machine = VsmParams {
            d_p: 10.0,
            ..VsmParams::default()
        };
        let g = DroopGains::of(&machine, machine.operating_point()[0], 1e-3);
        assert_eq!(g.damping, 0.0);
        // Overdamped: s² + 21 s + 21.77 decays at its slow root, 1.0927 /s.
        let b = (10.0 + 0.5) / 0.5;
        let slow = 0.5 * (b - (b * b - 4.0 * g.omega_n_rad_s.powi(2)).sqrt());
        assert!(
            close(g.angle_integral, g.synchronising * slow / 3.0),
            "{g:?}"
        );
    }

    #[test]
    fn one_command_by_hand() {
        // δ = δ_d + 0.1, ω = 50.2: u = −K_ω·0.2 = −0.459782 (the integral
        // still 0); then the integral moves by Δt(−K_I·0.1).
        let setup = Setup::preset("vsm");
        let mut law = VsmDroop::new(&setup.ctx()).unwrap();
        let (k_omega, k_i) = (law.gains().frequency(), law.gains().angle_integral);
        let x = [setup.x0[0] + 0.1, 50.2];
        let u0 = law.step_sample(0.0, Some(Sample::fresh(&x)))[0];
        assert!((u0 + 0.459_781_67).abs() < 1e-6, "{u0}");
        assert!(close(u0, -k_omega * 0.2));
        let u1 = law.step_sample(0.001, Some(Sample::fresh(&x)))[0];
        assert!(close(u1 - u0, -0.001 * k_i * 0.1), "{}", u1 - u0);
        let tel = law.telemetry();
        assert!(!tel.estimated);
        assert!(close(tel.e[0], 0.1) && close(tel.e[1], 0.2));
    }

    #[test]
    fn a_lost_sample_holds_the_last_one() {
        let setup = Setup::preset("vsm");
        let (mut lossy, mut twin) = (
            VsmDroop::new(&setup.ctx()).unwrap(),
            VsmDroop::new(&setup.ctx()).unwrap(),
        );
        let x = [setup.x0[0] - 0.05, 49.9];
        lossy.step_sample(0.0, Some(Sample::fresh(&x)));
        twin.step_sample(0.0, Some(Sample::fresh(&x)));
        let held = lossy.step_sample(0.001, None).to_vec();
        assert_eq!(held, twin.step_sample(0.001, Some(Sample::fresh(&x))));
        let nan = [f64::NAN, 50.0];
        let bad = lossy.step_sample(0.002, Some(Sample::fresh(&nan))).to_vec();
        assert_eq!(bad, twin.step_sample(0.002, Some(Sample::fresh(&x))));
        let tel = lossy.telemetry();
        assert!(tel.estimated);
        assert_eq!(tel.x_s, x);
    }

    #[test]
    fn reset_gives_the_same_commands_again() {
        let setup = Setup::preset("vsm");
        let mut law = VsmDroop::new(&setup.ctx()).unwrap();
        let plant = setup.model.clone().unwrap();
        let first = closed_loop(&mut law, plant.as_ref(), &setup, 500);
        law.reset();
        assert_eq!(closed_loop(&mut law, plant.as_ref(), &setup, 500), first);
    }

    #[test]
    fn needs_a_vsm() {
        let setup = Setup::preset("simo");
        let err = VsmDroop::new(&setup.ctx()).unwrap_err();
        assert_eq!(err.field, "controller.kind");
        assert!(err.reason.contains("vsm_droop") && err.reason.contains("`vsm`"));
    }

    #[test]
    fn keeps_the_vsm_synchronous_after_its_power_step() {
        let setup = Setup::preset("vsm");
        let mut law = VsmDroop::new(&setup.ctx()).unwrap();
        let plant = setup.model.clone().unwrap();
        let (y, _) = closed_loop(&mut law, plant.as_ref(), &setup, 10_000);
        let slip: Vec<f64> = y.chunks(2).map(|x| (x[1] - 50.0).abs()).collect();
        let peak = slip.iter().copied().fold(0.0, f64::max);
        let last_second = slip[9_000..].iter().copied().fold(0.0, f64::max);
        let angle_error = (y[y.len() - 2] - setup.x0[0]).abs();
        let max_angle = y.chunks(2).map(|x| x[0]).fold(f64::MIN, f64::max);
        eprintln!(
            "vsm_droop: peak |ω−50| {peak:.4} Hz, last second {last_second:.2e} Hz, \
             final |δ−δ_d| {angle_error:.2e} rad, max δ {max_angle:.3} rad"
        );
        assert!(max_angle < std::f64::consts::PI, "a pole slipped");
        law.reset();
        let (y, _) = closed_loop_with_loss(&mut law, plant.as_ref(), &setup, 10_000, 0.5);
        let lossy_last_second = y[18_000..]
            .chunks(2)
            .map(|x| (x[1] - 50.0).abs())
            .fold(0.0, f64::max);
        eprintln!("vsm_droop at 50 % sensor loss: last second {lossy_last_second:.2e} Hz");
        assert!(last_second < 0.01, "{last_second} Hz");
        assert!(angle_error < 0.01, "{angle_error} rad");
    }
}

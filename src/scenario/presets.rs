//! The scenario presets: SIMO, MIMO and VSM as the paper runs them.
//!
//! A scenario is everything one system needs: the plant, its reference, the
//! initial state, the step and the horizon, and one controller preset that
//! serves every dropout pair (no per-cell tuning). Pure data: a run spec
//! names one and [`super::resolve`] turns the pair into a run.
//!
//! Why each preset value was chosen is in the README ("Scenario presets").

use serde::{Deserialize, Serialize};

use crate::aic::{AicConfig, Preview, UMax};
use crate::plants::{PlantModel, VsmParams};
use crate::reference::{ReferenceSpec, SignalSpec};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub plant: PlantModel,
    pub reference: ReferenceSpec,
    pub x0: Vec<f64>,
    pub dt_s: f64,
    pub duration_s: f64,
    /// A run whose state norm exceeds this has diverged.
    pub state_bound: f64,
    /// Sensor and actuator reliabilities in `controller` are overwritten per run.
    pub controller: AicConfig,
}

pub const SCENARIO_NAMES: [&str; 3] = ["simo", "mimo", "vsm"];

/// The preset of a scenario by name.
pub fn scenario(name: &str) -> Option<Scenario> {
    match name {
        "simo" => Some(simo()),
        "mimo" => Some(mimo()),
        "vsm" => Some(vsm()),
        _ => None,
    }
}

pub fn all_scenarios() -> Vec<Scenario> {
    SCENARIO_NAMES.iter().filter_map(|n| scenario(n)).collect()
}

const HALF_PI: f64 = std::f64::consts::FRAC_PI_2;

fn simo() -> Scenario {
    let dt_s = 0.001;
    Scenario {
        name: "simo".into(),
        description: "Nonlinear SIMO benchmark (paper IV-A): 2 states, 1 input".into(),
        plant: PlantModel::Simo,
        // x_d = [sin t, cos t + sin t]
        reference: ReferenceSpec::new(vec![
            SignalSpec::sin(1.0, 1.0, 0.0),
            SignalSpec::sin(1.0, 1.0, 0.0).plus_sin(1.0, 1.0, HALF_PI),
        ]),
        x0: vec![0.5, 0.5],
        dt_s,
        duration_s: 20.0,
        state_bound: 1e3,
        controller: AicConfig {
            n_x: 2,
            n_u: 1,
            actor_hidden: 8,
            identifier_hidden: 8,
            dt_s,
            a_c: vec![-0.536, -0.536],
            q: vec![0.5, 1.0],
            r: vec![5e-4],
            gamma_s: 1.0,
            gamma_c: 1.0,
            eta_actor_w: 172.0,
            eta_actor_v: 52.3,
            eta_identifier_w: 2.68,
            eta_identifier_v: 0.407,
            eta_critic: 1e-9,
            rho: 0.00524,
            init_actor_w: 0.27,
            init_actor_v: 0.533,
            init_identifier_w: 0.634,
            init_identifier_v: 0.339,
            init_critic_diag: vec![3.41, 1.74],
            actor_normalized: false,
            identifier_origin: vec![],
            actor_bias: true,
            identifier_bias: true,
            u_max: Some(UMax::One(15.7)),
            preview: None,
            saturation_release: false,
            actor_input_scale: vec![],
            identifier_input_scale: vec![],
            command_scale_tracking_s: 0.0,
            delay_compensation: true,
            actuator_delay_steps: 0,
            delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
            integral_rate: vec![],
            detune_with_fresh_share: true,
            hold_on_loss: false,
        },
    }
}

fn mimo() -> Scenario {
    let dt_s = 0.001;
    Scenario {
        name: "mimo".into(),
        description: "Nonlinear MIMO benchmark (paper IV-B): 2 states, 2 inputs".into(),
        plant: PlantModel::Mimo,
        // x_d = [sin t, cos t]
        reference: ReferenceSpec::new(vec![
            SignalSpec::sin(1.0, 1.0, 0.0),
            SignalSpec::sin(1.0, 1.0, HALF_PI),
        ]),
        x0: vec![0.5, 0.5],
        dt_s,
        duration_s: 30.0,
        state_bound: 1e3,
        controller: AicConfig {
            n_x: 2,
            n_u: 2,
            actor_hidden: 64,
            identifier_hidden: 2,
            dt_s,
            a_c: vec![-2.3, -2.3],
            q: vec![0.5, 1.0],
            r: vec![5e-3, 5e-3],
            gamma_s: 1.0,
            gamma_c: 1.0,
            eta_actor_w: 107.0,
            eta_actor_v: 0.874,
            eta_identifier_w: 56.8,
            eta_identifier_v: 0.0612,
            eta_critic: 1e-3,
            rho: 0.0702,
            init_actor_w: 0.245,
            init_actor_v: 0.807,
            init_identifier_w: 0.0337,
            init_identifier_v: 0.83,
            init_critic_diag: vec![15.6, 52.3],
            actor_normalized: true,
            identifier_origin: vec![],
            actor_bias: true,
            identifier_bias: true,
            u_max: Some(UMax::One(421.0)),
            preview: None,
            saturation_release: false,
            actor_input_scale: vec![],
            identifier_input_scale: vec![],
            command_scale_tracking_s: 0.0,
            delay_compensation: true,
            actuator_delay_steps: 0,
            delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
            integral_rate: vec![],
            detune_with_fresh_share: true,
            hold_on_loss: false,
        },
    }
}

/// The VSM preset's machine.
pub fn vsm_params() -> VsmParams {
    VsmParams::default()
}

/// The VSM's look-ahead `T` (s): the closed loop it asks for has a rate of
/// about `1/T` = 40 /s, well above the machine's swing (ω_n 4.7 rad/s) and
/// the loss noise it must reject, below the step rate. Chosen on seeds 0–4
/// of the paper pairs over 30 s (0.1 s leaves 0.1 Hz of loss noise at
/// (0.8, 0.7); 0.025 s, 0.038 Hz).
pub const VSM_PREVIEW_S: f64 = 0.025;

/// The VSM's horizon under delay, in dead times: `T ≥ τ/0.6`, the rate of a
/// second-order plant's loop that keeps its margin under a dead time `τ`
/// (docs/controller.md, "VSM").
pub const VSM_PER_DEAD_TIME: f64 = 1.7;

/// The VSM's integral action on the angle (1/s): three times slower than
/// the slow pole of the angle loop (about 6.4 /s, the LQR of the machine's
/// linearisation with the preset `Q`, `R`), so the loop stays a PI loop with
/// two real poles; a steady angle offset then decays as `e^{−2t}`, gone
/// long before the last quarter of a 10 s run.
pub const VSM_INTEGRAL_RATE: f64 = 2.0;

/// The scale the VSM's identifier sees the command in (p.u.): the largest
/// steady command the machine needs on the links of `aic network` (the
/// −1.2 p.u. that holds δ_d after the step, over the 23.5 % of fresh
/// commands of a 50 + 25 jittered link: about 5), so that the sigmoids
/// meet commands of order 1. Unscaled, a transient's ±17 p.u. saturates
/// them and `ĝ` collapses to 0 (seen at delay 50).
pub const VSM_COMMAND_SCALE: f64 = 5.0;

fn vsm() -> Scenario {
    vsm_with(vsm_params())
}

/// The VSM preset on another machine: the reference and the initial state
/// are that machine's operating point, the controller stays the preset's.
pub(crate) fn vsm_with(params: VsmParams) -> Scenario {
    let dt_s = 0.001;
    let op = params.operating_point();
    Scenario {
        name: "vsm".into(),
        description: "Virtual synchronous machine, power step beyond P_max at t = 0 (paper IV-D)"
            .into(),
        plant: PlantModel::Vsm(params),
        reference: ReferenceSpec::new(vec![
            SignalSpec::constant(op[0]),
            SignalSpec::constant(op[1]),
        ]),
        x0: op.to_vec(),
        dt_s,
        duration_s: 10.0,
        state_bound: 1e4,
        controller: AicConfig {
            n_x: 2,
            n_u: 1,
            actor_hidden: 8,
            identifier_hidden: 8,
            dt_s,
            a_c: vec![-0.591, -0.591],
            q: vec![1.0, 1.0],
            r: vec![1e-3],
            gamma_s: 1.0,
            gamma_c: 1.0,
            eta_actor_w: 77.5,
            eta_actor_v: 2.76,
            eta_identifier_w: 16.5,
            eta_identifier_v: 0.3,
            eta_critic: 0.0,
            rho: 5.76e-4,
            init_actor_w: 0.0391,
            init_actor_v: 0.0584,
            init_identifier_w: 0.146,
            init_identifier_v: 1.32,
            // The frequency's weight only: the angle's value and its cross
            // term with the frequency come from the Riccati recursion as
            // the identifier learns the coupling (a prior angle weight on a
            // model not yet learnt swings the first second: 1.46 Hz against
            // 0.38 Hz, seeds 0–4 at (0.8, 0.7)).
            init_critic_diag: vec![0.0, 4.53],
            actor_normalized: true,
            identifier_origin: vec![0.0, op[1]],
            actor_bias: true,
            identifier_bias: true,
            u_max: Some(UMax::One(17.4)),
            preview: Some(Preview {
                horizon_s: VSM_PREVIEW_S,
                steps: 4,
                riccati_rate: 1.0,
                per_dead_time: VSM_PER_DEAD_TIME,
                plant_cycles: 0.0,
            }),
            saturation_release: true,
            actor_input_scale: vec![],
            // The command in units of the largest steady command a link of
            // `aic network` asks for (|u_ss|/γ = 1.2/0.235 ≈ 5, jitter 25).
            identifier_input_scale: vec![1.0, 1.0, VSM_COMMAND_SCALE],
            command_scale_tracking_s: 0.0,
            delay_compensation: true,
            actuator_delay_steps: 0,
            delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
            integral_rate: vec![VSM_INTEGRAL_RATE, 0.0],
            detune_with_fresh_share: false,
            hold_on_loss: false,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::RunSpec;

    #[test]
    fn presets_are_valid_and_start_away_from_the_reference() {
        for sc in all_scenarios() {
            let run = RunSpec::new(&sc.name, 0.8, 0.7, 1).resolve().unwrap();
            assert_eq!(run.steps, (sc.duration_s / sc.dt_s).round() as usize);
            assert_eq!(run.controller.gamma_c, 0.7);
            let xd0 = sc.reference.value(0.0);
            let err: f64 = sc
                .x0
                .iter()
                .zip(&xd0)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            if sc.name != "vsm" {
                assert!(err >= 0.5, "{}: initial error {err}", sc.name);
            }
        }
    }

    #[test]
    fn paper_network_sizes() {
        let s = scenario("simo").unwrap().controller;
        assert_eq!(
            (
                s.actor_hidden,
                s.identifier_hidden,
                crate::aic::critic::basis_len(s.n_x)
            ),
            (8, 8, 3)
        );
        let m = scenario("mimo").unwrap().controller;
        assert_eq!(
            (
                m.actor_hidden,
                m.identifier_hidden,
                crate::aic::critic::basis_len(m.n_x)
            ),
            (64, 2, 3)
        );
    }
}

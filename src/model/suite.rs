//! The unseen-plant suite's entries: each of [`crate::plants::suite`]'s six
//! plants with the description it advertises ([`ModelDescription`]). They
//! run with the default controller ([`crate::aic::default_controller`]) and
//! nothing else (`aic suite`), and a plant service can serve them
//! (`aic plant --models suite`).
//!
//! References span 0.25 to 2 rad/s with amplitudes from 0.3 to 3 and
//! offsets. Every reference is one the plant can follow exactly (`ẋ_d`
//! consistent with the states no input drives, e.g. `v_d = ṗ_d`): an error
//! in a state no input reaches could not be removed by any controller.

use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

use super::{ModelDescription, PlantEntry};
use crate::aic::UMax;
use crate::plants::suite::{
    Chain3, DuffingPair, InvertedPendulum, LotkaVolterra, TwoTank, VanDerPol,
};
use crate::plants::Plant;
use crate::reference::{ReferenceSpec, SignalSpec};

/// The names of the suite's models, in [`suite`]'s order.
pub const SUITE_NAMES: [&str; 6] = [
    "vanderpol",
    "inverted_pendulum",
    "two_tank",
    "chain3",
    "duffing_pair",
    "lotka_volterra",
];

/// `a sin(ωt + φ)` as one state's reference.
fn sin(a: f64, omega: f64, phase: f64) -> SignalSpec {
    SignalSpec::sin(a, omega, phase)
}

/// A position `a sin(ωt + φ)` and its velocity.
fn position_and_velocity(a: f64, omega: f64, phase: f64) -> (SignalSpec, SignalSpec) {
    (
        sin(a, omega, phase),
        sin(a * omega, omega, phase + FRAC_PI_2),
    )
}

#[allow(clippy::too_many_arguments)]
fn entry(
    name: &str,
    description: &str,
    plant: Arc<dyn Plant>,
    dt_s: f64,
    duration_s: f64,
    reference: Vec<SignalSpec>,
    x0: Vec<f64>,
    q: Vec<f64>,
    r: Vec<f64>,
    u_max: UMax,
    state_bound: f64,
) -> PlantEntry {
    PlantEntry {
        model: ModelDescription {
            name: name.into(),
            description: description.into(),
            n_x: plant.n_x(),
            n_u: plant.n_u(),
            dt_s,
            duration_s,
            reference: ReferenceSpec::new(reference),
            q,
            r,
            x0: Some(x0),
            u_max: Some(u_max),
            state_bound: Some(state_bound),
            controller: None,
        },
        plant,
    }
}

/// The suite: each plant with the description it advertises, in
/// [`SUITE_NAMES`]' order.
pub fn suite() -> Vec<PlantEntry> {
    vec![
        vanderpol(),
        inverted_pendulum(),
        two_tank(),
        chain3(),
        duffing_pair(),
        lotka_volterra(),
    ]
}

/// Van der Pol: a position and its velocity, 1.5 sin t.
fn vanderpol() -> PlantEntry {
    let (vdp_p, vdp_v) = position_and_velocity(1.5, 1.0, 0.0);
    entry(
        "vanderpol",
        "Van der Pol oscillator, μ = 1 (unstable origin): 2 states, 1 input",
        Arc::new(VanDerPol { mu: 1.0 }),
        0.001,
        30.0,
        vec![vdp_p, vdp_v],
        vec![0.5, 0.0],
        vec![1.0, 0.2],
        vec![1e-3],
        UMax::One(20.0),
        1e3,
    )
}

/// The pendulum: 0.3 rad sin 1.5t from upright, and its rate.
fn inverted_pendulum() -> PlantEntry {
    let (pen_p, pen_v) = position_and_velocity(0.3, 1.5, 0.0);
    entry(
        "inverted_pendulum",
        "Inverted pendulum driven by a torque at its pivot (unstable): 2 states, 1 input",
        Arc::new(InvertedPendulum {
            mass_kg: 0.25,
            length_m: 2.0,
            damping: 0.1,
        }),
        0.001,
        20.0,
        vec![pen_p, pen_v],
        vec![0.2, 0.0],
        vec![1.0, 0.2],
        vec![1e-3],
        UMax::One(10.0),
        1e3,
    )
}

/// The tanks: each level swinging about its own offset.
fn two_tank() -> PlantEntry {
    entry(
        "two_tank",
        "Two coupled tanks with a pump each, levels in cm: 2 states, 2 inputs",
        Arc::new(TwoTank {
            area_cm2: 15.0,
            outlet_cm2: 0.5,
            pump_gain: 15.0,
        }),
        0.002,
        40.0,
        vec![
            SignalSpec::constant(12.0).plus_sin(3.0, 0.4, 0.0),
            SignalSpec::constant(10.0).plus_sin(2.0, 0.25, 1.0),
        ],
        vec![9.0, 12.0],
        vec![1.0, 1.0],
        vec![1e-3, 1e-3],
        UMax::One(15.0),
        1e4,
    )
}

/// The chain: x₁ = 0.5 sin 2t; x₂ = ẋ₁ + x₁; x₃ = ẋ₂ + x₂.
fn chain3() -> PlantEntry {
    let chain = vec![
        sin(0.5, 2.0, 0.0),
        sin(0.5, 2.0, 0.0).plus_sin(1.0, 2.0, FRAC_PI_2),
        sin(-1.5, 2.0, 0.0).plus_sin(2.0, 2.0, FRAC_PI_2),
    ];
    entry(
        "chain3",
        "Three-state strict-feedback chain, gain 1.5 + cos x₂: 3 states, 1 input",
        Arc::new(Chain3),
        0.001,
        20.0,
        chain,
        vec![0.5, 0.0, 1.0],
        vec![1.0, 1.0, 1.0],
        vec![1e-3],
        UMax::One(30.0),
        1e3,
    )
}

/// The Duffing pair: two positions at different rates, then their velocities.
fn duffing_pair() -> PlantEntry {
    let (d1_p, d1_v) = position_and_velocity(0.8, 0.6, 0.0);
    let (d2_p, d2_v) = position_and_velocity(0.4, 1.2, 0.5);
    entry(
        "duffing_pair",
        "Two coupled Duffing oscillators, damping ratio 0.025: 4 states, 2 inputs",
        Arc::new(DuffingPair {
            k: 1.0,
            k3: 0.5,
            kc: 0.5,
            c: 0.05,
        }),
        0.001,
        30.0,
        vec![d1_p, d2_p, d1_v, d2_v],
        vec![0.3, -0.3, 0.0, 0.0],
        vec![1.0, 1.0, 0.2, 0.2],
        vec![1e-3, 1e-3],
        UMax::PerInput(vec![10.0, 10.0]),
        1e3,
    )
}

/// Lotka–Volterra: both populations swinging about the equilibrium (2, 2).
fn lotka_volterra() -> PlantEntry {
    entry(
        "lotka_volterra",
        "Predator and prey with controlled growth rates, gain ∝ population: 2 states, 2 inputs",
        Arc::new(LotkaVolterra {
            alpha: 1.0,
            beta: 0.5,
            delta: 0.5,
            gamma: 1.0,
        }),
        0.002,
        40.0,
        vec![
            SignalSpec::constant(2.0).plus_sin(0.8, 0.3, 0.0),
            SignalSpec::constant(2.0).plus_sin(0.5, 0.5, 0.0),
        ],
        vec![1.5, 2.5],
        vec![1.0, 1.0],
        vec![1e-3, 1e-3],
        UMax::One(3.0),
        1e3,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_is_valid_and_named_in_order() {
        let s = suite();
        assert_eq!(s.len(), SUITE_NAMES.len());
        for (e, name) in s.iter().zip(SUITE_NAMES) {
            e.validate().unwrap();
            assert_eq!(e.model.name, name);
            assert!(e.model.n_x >= 2);
        }
        let dims: Vec<(usize, usize)> = s.iter().map(|e| (e.model.n_x, e.model.n_u)).collect();
        assert!(dims.iter().any(|d| d.0 == 2) && dims.iter().any(|d| d.0 == 3));
        assert!(dims.iter().any(|d| d.0 == 4));
        assert!(dims.iter().any(|d| d.1 == 1) && dims.iter().any(|d| d.1 == 2));
    }

    /// The references are trajectories of the plant: in the states no input
    /// drives, `ẋ_d = f(x_d)` (so that an error there is the controller's).
    #[test]
    fn references_are_consistent_where_no_input_acts() {
        for e in suite() {
            let times = (0..50).map(|k| 0.37 * k as f64);
            crate::model::assert_reference_consistent(&e, times, 1e-12, 0.0);
        }
    }
}

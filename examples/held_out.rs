//! The default controller on systems it was never iterated on (the rule was
//! iterated on `src/plants/suite.rs` only): a damped pendulum at three
//! references, a DC motor's speed, and a moored mass with quadratic drag.
//! Seeds 0–4 at γ̄ (1, 1) and (0.8, 0.7), the default controller and nothing
//! else: `cargo run --release --example held_out`.

use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

use aic_cosim::aic::UMax;
use aic_cosim::model::{ModelDescription, PlantEntry};
use aic_cosim::plants::Plant;
use aic_cosim::reference::{ReferenceSpec, SignalSpec};
use aic_cosim::suite::run_default;

/// `ẋ = f(x) + g u` with a constant `g = [0, g₁]` (all three systems here).
struct SecondOrder {
    f: fn(&[f64]) -> [f64; 2],
    g1: f64,
}

impl Plant for SecondOrder {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t_s: f64, x: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&(self.f)(x));
    }
    fn g(&self, _t_s: f64, _x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = self.g1;
    }
}

/// Damped pendulum, `θ̈ = −9.81 sin θ − 0.2 θ̇ + 2τ` (ω₀ = 3.1 rad/s, ζ = 0.03).
fn pendulum(x: &[f64]) -> [f64; 2] {
    [x[1], -9.81 * x[0].sin() - 0.2 * x[1]]
}

/// DC motor, speed ω and current i: `J ω̇ = K i − b ω`, `L i̇ = −R i − K ω + V`.
fn motor(x: &[f64]) -> [f64; 2] {
    let (j, b, k, r, l) = (0.01, 0.1, 0.05, 1.0, 0.5);
    [(k * x[1] - b * x[0]) / j, (-r * x[1] - k * x[0]) / l]
}

/// A moored mass: spring 2, quadratic drag 0.5 v|v|.
fn moored(x: &[f64]) -> [f64; 2] {
    [x[1], -2.0 * x[0] - 0.5 * x[1] * x[1].abs()]
}

fn entry(
    name: &str,
    plant: SecondOrder,
    reference: Vec<SignalSpec>,
    q: [f64; 2],
    u_max: f64,
    duration_s: f64,
) -> PlantEntry {
    PlantEntry {
        model: ModelDescription {
            name: name.into(),
            description: String::new(),
            n_x: 2,
            n_u: 1,
            dt_s: 0.001,
            duration_s,
            reference: ReferenceSpec::new(reference),
            q: q.to_vec(),
            r: vec![1e-3],
            x0: Some(vec![0.0, 0.0]),
            u_max: Some(UMax::One(u_max)),
            state_bound: None,
            controller: None,
        },
        plant: Arc::new(plant),
    }
}

/// A position `a sin ωt` and its velocity.
fn swing(a: f64, omega: f64) -> Vec<SignalSpec> {
    vec![
        SignalSpec::sin(a, omega, 0.0),
        SignalSpec::sin(a * omega, omega, FRAC_PI_2),
    ]
}

fn main() {
    let pend = || SecondOrder {
        f: pendulum,
        g1: 2.0,
    };
    let entries = [
        entry(
            "pendulum 0.5 sin 2t",
            pend(),
            swing(0.5, 2.0),
            [1.0, 0.2],
            20.0,
            20.0,
        ),
        entry(
            "pendulum 0.3 sin 1.5t",
            pend(),
            swing(0.3, 1.5),
            [1.0, 0.2],
            20.0,
            20.0,
        ),
        entry(
            "pendulum 0.8 sin t",
            pend(),
            swing(0.8, 1.0),
            [1.0, 0.2],
            20.0,
            40.0,
        ),
        entry(
            "pendulum 0.8 sin t/2",
            pend(),
            swing(0.8, 0.5),
            [1.0, 0.2],
            20.0,
            40.0,
        ),
        // ω_d = 10 + 5 sin t; the current that drives it, i_d = (J ω̇_d + b ω_d)/K.
        entry(
            "motor 10 ± 5 rad/s",
            SecondOrder { f: motor, g1: 2.0 },
            vec![
                SignalSpec::constant(10.0).plus_sin(5.0, 1.0, 0.0),
                SignalSpec::constant(20.0)
                    .plus_sin(10.0, 1.0, 0.0)
                    .plus_sin(1.0, 1.0, FRAC_PI_2),
            ],
            [1.0, 1.0],
            50.0,
            20.0,
        ),
        entry(
            "moored mass sin 0.8t",
            SecondOrder { f: moored, g1: 1.0 },
            swing(1.0, 0.8),
            [1.0, 0.2],
            10.0,
            30.0,
        ),
    ];
    println!(
        "{:24} {:>8}  {:>10} {:>8} {:>10} {:>9}  per seed: PCTE NRMSE @ settle s",
        "system", "γ̄", "PCTE NRMSE", "PCTE PCC", "OTE NRMSE", "settled"
    );
    for e in &entries {
        for (gs, gc) in [(1.0, 1.0), (0.8, 0.7)] {
            let runs: Vec<_> = (0..5)
                .map(|seed| run_default(e, gs, gc, seed).expect("a valid model"))
                .collect();
            let mean = |f: &dyn Fn(&aic_cosim::sim::RunResult) -> f64| {
                runs.iter().map(f).sum::<f64>() / runs.len() as f64
            };
            let per_seed: Vec<String> = runs
                .iter()
                .map(|r| {
                    format!(
                        "{:.3}@{}",
                        r.metrics.tracking.pcte.nrmse,
                        r.metrics
                            .tracking
                            .settle_s
                            .map_or("—".into(), |s| format!("{s:.1}"))
                    )
                })
                .collect();
            println!(
                "{:24} {:>8}  {:>10.4} {:>8.4} {:>10.4} {:>7}/5  {}",
                e.model.name,
                format!("{gs}/{gc}"),
                mean(&|r| r.metrics.tracking.pcte.nrmse),
                mean(&|r| r.metrics.tracking.pcte.pcc),
                mean(&|r| r.metrics.tracking.ote.nrmse),
                runs.iter().filter(|r| r.metrics.tracking.settled).count(),
                per_seed.join(" ")
            );
        }
    }
}

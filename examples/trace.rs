//! Prints the controller's internals step by step over a time window of one run:
//! `cargo run --release --example trace -- mimo 1 1 0 12.2 12.4`.

use aic_cosim::aic::Telemetry;
use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::{simulate_observed, StepObserver, TruthView};

struct Window(f64, f64);

impl StepObserver for Window {
    fn on_step(&mut self, truth: &TruthView<'_>, tel: Option<&Telemetry<'_>>) {
        if truth.t_s < self.0 || truth.t_s > self.1 {
            return;
        }
        let r = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:9.4}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        if let Some(t) = tel {
            println!(
                "t={:.3} x=[{}] e=[{}] u=[{}] ĝ=[{}] δ={:.2e} x̃=[{}] {}{}",
                truth.t_s,
                r(truth.x),
                r(t.e),
                r(t.u),
                r(t.g_hat),
                t.td_error,
                r(t.identifier_error),
                if truth.sensor_dropped { "S" } else { "" },
                if truth.actuator_dropped { "A" } else { "" },
            );
        }
    }
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let spec = RunSpec::new(
        &a[1],
        a[2].parse().unwrap(),
        a[3].parse().unwrap(),
        a[4].parse().unwrap(),
    );
    let mut w = Window(a[5].parse().unwrap(), a[6].parse().unwrap());
    simulate_observed(&spec.resolve().unwrap(), &mut w).unwrap();
}

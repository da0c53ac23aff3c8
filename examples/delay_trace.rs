//! Every step of one run as CSV: the true state, the reference, the
//! controller's present estimate and the state it acted on, the command, the
//! applied command, `ĝ` and the true `g`, the identifier error, and the
//! sample's age. For diagnosing delay compensation (compare `x_s` at step `k`
//! with the true `x` at `k + actuator delay`):
//! `cargo run --example delay_trace -- spec.json > trace.csv`.

use aic_cosim::aic::Telemetry;
use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::{simulate_observed, StepObserver, TruthView};

struct Csv {
    header: bool,
}

fn cols(name: &str, n: usize) -> String {
    (0..n)
        .map(|i| format!("{name}{i}"))
        .collect::<Vec<_>>()
        .join(",")
}

fn vals(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x}"))
        .collect::<Vec<_>>()
        .join(",")
}

impl StepObserver for Csv {
    fn on_step(&mut self, truth: &TruthView<'_>, tel: Option<&Telemetry<'_>>) {
        let Some(t) = tel else { return };
        let (nx, nu) = (truth.x.len(), truth.u_applied.len());
        if !self.header {
            self.header = true;
            println!(
                "step,{},{},{},{},{},{},{},{},{},identifier_updated,sample_age_steps",
                cols("x", nx),
                cols("x_d", nx),
                cols("x_present", nx),
                cols("x_s", nx),
                cols("u", nu),
                cols("u_applied", nu),
                cols("g_hat", nx * nu),
                cols("g", nx * nu),
                cols("x_tilde", nx),
            );
        }
        let present = if t.x_present.is_empty() {
            vec![f64::NAN; nx]
        } else {
            t.x_present.to_vec()
        };
        println!(
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            truth.step,
            vals(truth.x),
            vals(truth.x_d),
            vals(&present),
            vals(t.x_s),
            vals(t.u),
            vals(truth.u_applied),
            vals(t.g_hat),
            vals(truth.g),
            vals(t.identifier_error),
            u8::from(t.identifier_updated),
            t.sample_age_steps
        );
    }
}

fn main() {
    let path = std::env::args()
        .nth(1)
        .expect("usage: delay_trace SPEC.json");
    let text = std::fs::read_to_string(&path).expect("read the spec");
    let spec: RunSpec = serde_json::from_str(&text).expect("a run spec");
    let run = spec.resolve().expect("a valid spec");
    if let Err(e) = simulate_observed(&run, &mut Csv { header: false }) {
        eprintln!("{e}");
    }
}

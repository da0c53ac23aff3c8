//! The controller is model-free: it is built from its configuration and a
//! reference only, and driven only through `step(t, Option<sample>)`. The same
//! controller code tracks SIMO, MIMO and a plant that exists only in this test.

use aic_cosim::aic::Controller;
use aic_cosim::plants::Plant;
use aic_cosim::reference::{ReferenceSpec, SignalSpec};
use aic_cosim::rng::{stream, Stream};
use aic_cosim::run::{EndOfStep, Ending};
use aic_cosim::scenario::NetworkLinks;
use aic_cosim::scenario::{scenario, RunSpec};
use aic_cosim::sim::{run_loop, simulate, NoObserver};

/// A damped pendulum with a state-dependent input gain, unknown to the library.
struct Pendulum;

impl Plant for Pendulum {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = x[1];
        out[1] = -x[0].sin() - 0.2 * x[1];
    }
    fn g(&self, _t: f64, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 1.0 + 0.5 * x[0].cos();
    }
}

#[test]
fn the_same_controller_tracks_a_plant_it_was_never_told_about() {
    let reference = ReferenceSpec::new(vec![
        SignalSpec::sin(0.5, 1.0, 0.0),
        SignalSpec::sin(0.5, 1.0, std::f64::consts::FRAC_PI_2),
    ]);
    // The SIMO preset's controller, unchanged: same sizes, same rates.
    let preset = scenario("simo").unwrap();
    let mut config = preset.controller.clone();
    config.gamma_s = 0.9;
    config.gamma_c = 0.9;
    let mut controller = aic_cosim::control::AicLaw::new(
        Controller::new(
            config,
            reference.clone(),
            &mut stream(1, Stream::ControllerWeights),
        )
        .unwrap(),
    );
    let steps = (20.0 / preset.dt_s) as usize;
    let result = run_loop(
        &Pendulum,
        &[0.6, -0.4],
        preset.dt_s,
        steps,
        NetworkLinks::bernoulli(0.9, 0.9),
        1,
        EndOfStep::new(1e3),
        &reference,
        Some(&mut controller),
        &mut NoObserver,
    );
    assert_eq!(result.ending, Ending::FINISHED);
    let m = result.metrics.tracking;
    assert!(m.settled, "never settled: {m:?}");
    assert!(m.pcte.nrmse < 0.05, "{m:?}");
    assert!(m.pcte.pcc > 0.99, "{m:?}");
    // ĝ points where g does, learned from samples alone.
    assert!(
        result.metrics.alignment.unwrap() > 0.5,
        "{:?}",
        result.metrics.alignment
    );
}

#[test]
fn the_same_controller_code_tracks_simo_and_mimo() {
    for name in ["simo", "mimo"] {
        let run = RunSpec::new(name, 0.8, 0.7, 2).resolve().unwrap();
        let r = simulate(&run).unwrap();
        let m = r.metrics.tracking;
        assert_eq!(r.ending, Ending::FINISHED, "{name}");
        assert!(m.pcte.nrmse < 0.05 && m.pcte.pcc > 0.99, "{name}: {m:?}");
    }
}

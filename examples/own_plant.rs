//! Bring your own plant, in Rust: a damped pendulum driven by a torque,
//! served on the bus next to the presets, after one run in process.
//!
//! `cargo run --release --example own_plant -- --prefix aic`, then (with
//! `aic controller --http 127.0.0.1:8080` on the same bus, or `aic up
//! --models suite`) `POST /runs {"scenario": "pendulum"}`. Nothing of the
//! controller side is told about the pendulum but what it advertises.

use std::sync::Arc;

use aic_cosim::aic::UMax;
use aic_cosim::bus::plant::{serve_catalog, PlantOptions};
use aic_cosim::bus::{BusConfig, KeySpace};
use aic_cosim::model::{ModelDescription, PlantCatalog, PlantEntry};
use aic_cosim::plants::Plant;
use aic_cosim::reference::{ReferenceSpec, SignalSpec};
use aic_cosim::scenario::RunSpec;

/// `θ̈ = −(g/l) sin θ − b θ̇ + τ / (m l²)`, state `[θ (rad), θ̇ (rad/s)]`.
struct Pendulum {
    g_over_l: f64,
    damping: f64,
    inertia: f64,
}

impl Plant for Pendulum {
    fn n_x(&self) -> usize {
        2
    }
    fn n_u(&self) -> usize {
        1
    }
    fn f(&self, _t_s: f64, x: &[f64], out: &mut [f64]) {
        out[0] = x[1];
        out[1] = -self.g_over_l * x[0].sin() - self.damping * x[1];
    }
    fn g(&self, _t_s: f64, _x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 1.0 / self.inertia;
    }
}

/// What the plant advertises: all the controller will know of it.
fn pendulum_model() -> ModelDescription {
    // Swing ±0.5 rad at 2 rad/s: θ_d = 0.5 sin 2t, θ̇_d = cos 2t.
    let (amplitude, omega) = (0.5, 2.0);
    ModelDescription {
        name: "pendulum".into(),
        description: "Damped pendulum, torque input (examples/own_plant.rs)".into(),
        n_x: 2,
        n_u: 1,
        dt_s: 0.001,
        duration_s: 20.0,
        reference: ReferenceSpec::new(vec![
            SignalSpec::sin(amplitude, omega, 0.0),
            SignalSpec::sin(amplitude * omega, omega, std::f64::consts::FRAC_PI_2),
        ]),
        q: vec![1.0, 0.2],
        r: vec![1e-3],
        x0: Some(vec![0.0, 0.0]),
        u_max: Some(UMax::One(20.0)),
        state_bound: None,
        controller: None,
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let plant = Arc::new(Pendulum {
        g_over_l: 9.81,
        damping: 0.2,
        inertia: 0.5,
    });
    let catalog = PlantCatalog::presets().with(PlantEntry {
        model: pendulum_model(),
        plant,
    })?;

    // In process first: the same code the plant service runs, to the bit.
    let (_, result) = catalog.simulate(&RunSpec::new("pendulum", 0.8, 0.7, 1))?;
    let pcte = result.metrics.tracking.pcte;
    println!(
        "in process, γ̄ (0.8, 0.7): PCTE NRMSE {:.4}, PCC {:.4}",
        pcte.nrmse, pcte.pcc
    );
    if args.iter().any(|a| a == "--no-serve") {
        return Ok(());
    }

    let config = BusConfig {
        connect: flag("--connect").into_iter().collect(),
        listen: flag("--listen").into_iter().collect(),
        ..BusConfig::default()
    };
    let keys = KeySpace::new(&flag("--prefix").unwrap_or_else(|| "aic".into()))?;
    let session = config.open().await?;
    let (id, options) = ("pendulum-plant".to_string(), PlantOptions::default());
    println!("serving simo, mimo, vsm and pendulum as `{id}`; Ctrl-C stops");
    let shutdown = async { drop(tokio::signal::ctrl_c().await) };
    let counters = Default::default();
    serve_catalog(
        session,
        keys,
        id,
        Arc::new(catalog),
        options,
        counters,
        shutdown,
    )
    .await?;
    Ok(())
}

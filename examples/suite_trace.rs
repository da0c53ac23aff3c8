//! One run of the default controller on a suite plant (or simo/mimo), printed
//! every `EVERY` seconds: `cargo run --release --example suite_trace -- vanderpol 0.8 0.7 0`
//! (`RULE='{"riccati_rate": 2}'` varies some of the rule's fields, as in `suite_rule`).

use aic_cosim::aic::defaults::DefaultRule;
use aic_cosim::model::suite::suite;
use aic_cosim::suite::{run_by_rule, scenario_entry};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let name = a.get(1).cloned().unwrap_or("vanderpol".into());
    let gs: f64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let gc: f64 = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let seed: u64 = a.get(4).and_then(|s| s.parse().ok()).unwrap_or(0);
    let every: f64 = std::env::var("EVERY")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    let entry = suite()
        .into_iter()
        .find(|e| e.model.name == name)
        .or_else(|| scenario_entry(&name))
        .unwrap();
    let rule = match std::env::var("RULE") {
        Ok(json) => DefaultRule::STANDARD.with_json(&json).expect("RULE"),
        Err(_) => DefaultRule::STANDARD,
    };
    let c = entry.model.controller_by(&rule, gs, gc).unwrap();
    eprintln!("{}", serde_json::to_string(&c).unwrap());
    let r = run_by_rule(&entry, &rule, gs, gc, seed).unwrap();
    let tr = &r.trajectory;
    let (nx, nu) = (tr.n_x, tr.n_u);
    let stride = (every / entry.model.dt_s).round() as usize;
    for k in (0..tr.steps()).step_by(stride.max(1)) {
        let f = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:8.3}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        println!(
            "t {:6.2} x {} xd {} u {} ghat {}",
            tr.t_s[k],
            f(&tr.x[k * nx..(k + 1) * nx]),
            f(&tr.x_d[k * nx..(k + 1) * nx]),
            f(&tr.u[k * nu..(k + 1) * nu]),
            f(&tr.g_hat[k * nx * nu..(k + 1) * nx * nu]),
        );
    }
    println!("{:?} {:?}", r.ending, r.metrics);
}

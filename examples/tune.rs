//! Random search over a scenario's controller parameters, scored on every
//! dropout pair of the paper's table with seeds that `aic table` does not use.
//! This is how the presets were found: `cargo run --release --example tune -- simo 400`.

use aic_cosim::aic::UMax;
use aic_cosim::rng::uniform;
use aic_cosim::scenario::{ControllerOverrides, RunSpec};
use aic_cosim::sim::simulate;
use aic_cosim::table::PAPER_PAIRS;
use rand::{RngCore, SeedableRng};

fn log_uniform(rng: &mut rand_chacha::ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + uniform(rng.next_u64()) * (hi.ln() - lo.ln())).exp()
}

fn score(scenario: &str, o: &ControllerOverrides, seeds: std::ops::Range<u64>) -> (f64, String) {
    let mut total = 0.0;
    let mut worst = String::new();
    let mut n = 0.0;
    let pairs: Vec<(f64, f64)> = if scenario == "vsm" {
        vec![(1.0, 1.0), (0.8, 0.7)]
    } else {
        PAPER_PAIRS.to_vec()
    };
    for &(gs, gc) in pairs.iter() {
        for seed in seeds.clone() {
            let mut spec = RunSpec::new(scenario, gs, gc, seed);
            spec.controller = Some(o.clone());
            let r = simulate(&spec.resolve().unwrap()).unwrap();
            let m = r.metrics.tracking;
            let s = if r.ending.outcome != aic_cosim::run::Outcome::Finished
                || !m.ote.nrmse.is_finite()
                || !m.pcte.pcc.is_finite()
            {
                10.0
            } else if let Some(v) = r.metrics.vsm {
                v.final_dev_hz * 10.0 + v.max_dev_hz / 5.0 + v.settle_s.unwrap_or(20.0) / 5.0
            } else {
                m.ote.nrmse
                    + 3.0 * m.pcte.nrmse
                    + m.settle_s.unwrap_or(40.0) / 20.0
                    + (1.0 - m.pcte.pcc) * 3.0
            };
            if s > 5.0 {
                worst = format!("{gs}/{gc} seed {seed}");
            }
            total += s;
            n += 1.0;
        }
    }
    (total / n, worst)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scenario = args.get(1).cloned().unwrap_or("simo".into());
    let trials: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let base: ControllerOverrides = args
        .get(3)
        .map(|s| serde_json::from_str(s).unwrap())
        .unwrap_or_default();
    if let Ok(path) = std::env::var("EVAL") {
        // Re-score the configurations of an earlier search on other seeds.
        let first: u64 = std::env::var("SEEDBASE")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(200);
        let nseeds: u64 = std::env::var("SEEDS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(5);
        let text = std::fs::read_to_string(path).unwrap();
        for line in text.lines() {
            let json = line.splitn(3, ' ').nth(2).unwrap();
            let o: ControllerOverrides = serde_json::from_str(json).unwrap();
            let (sc, _) = score(&scenario, &o, first..first + nseeds);
            println!("{sc:.4} {}", &line[..line.find('{').unwrap()]);
        }
        return;
    }
    let results = std::sync::Mutex::new(Vec::new());
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= trials {
                    break;
                }
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64 + 1000);
                let mut o = base.clone();
                if i > 0 && std::env::var("LOCAL").is_ok() {
                    // Multiplicative steps around the preset (plus the given overrides).
                    let c = RunSpec::new(&scenario, 1.0, 1.0, 0)
                        .resolve()
                        .unwrap()
                        .controller;
                    let spread: f64 = std::env::var("LOCAL").unwrap().parse().unwrap_or(0.5);
                    let mut f = |v: f64| v * (spread * (2.0 * uniform(rng.next_u64()) - 1.0)).exp();
                    let pick = |o: Option<f64>, d: f64| o.unwrap_or(d);
                    o.eta_actor_w = Some(f(pick(base.eta_actor_w, c.eta_actor_w)));
                    o.eta_actor_v = Some(f(pick(base.eta_actor_v, c.eta_actor_v)));
                    o.eta_identifier_w = Some(f(pick(base.eta_identifier_w, c.eta_identifier_w)));
                    o.eta_identifier_v = Some(f(pick(base.eta_identifier_v, c.eta_identifier_v)));
                    o.init_identifier_v =
                        Some(f(pick(base.init_identifier_v, c.init_identifier_v)));
                    o.init_identifier_w =
                        Some(f(pick(base.init_identifier_w, c.init_identifier_w)));
                    o.init_actor_w = Some(f(pick(base.init_actor_w, c.init_actor_w)));
                    o.init_actor_v = Some(f(pick(base.init_actor_v, c.init_actor_v)));
                    let cd = base
                        .init_critic_diag
                        .clone()
                        .unwrap_or(c.init_critic_diag.clone());
                    o.init_critic_diag = Some(cd.iter().map(|v| f(*v)).collect());
                    let a = f(-base.a_c.clone().unwrap_or(c.a_c.clone())[0]);
                    o.a_c = Some(vec![-a; c.n_x]);
                    o.rho = Some(f(pick(base.rho, c.rho)));
                    let scalar = |u: &Option<UMax>| u.as_ref().map(|u| u.of(0));
                    let u = f(pick(scalar(&base.u_max), scalar(&c.u_max).unwrap_or(10.0)));
                    o.u_max = Some(UMax::One(u));
                } else if i > 0 {
                    let normalized = base
                        .actor_normalized
                        .unwrap_or(uniform(rng.next_u64()) < 0.5);
                    o.actor_normalized = Some(normalized);
                    let default_range = if normalized {
                        (0.3, 300.0)
                    } else {
                        (1.0, 2000.0)
                    };
                    let (alo, ahi): (f64, f64) = std::env::var("ACTOR")
                        .ok()
                        .and_then(|s| serde_json::from_str(&s).ok())
                        .unwrap_or(default_range);
                    let ea = log_uniform(&mut rng, alo, ahi);
                    o.eta_actor_w = Some(ea);
                    o.eta_actor_v = Some(ea * log_uniform(&mut rng, 0.01, 1.0));
                    o.eta_identifier_w = Some(log_uniform(&mut rng, 1.0, 1000.0));
                    o.eta_identifier_v = Some(log_uniform(&mut rng, 0.1, 1000.0));
                    o.init_identifier_v = Some(log_uniform(&mut rng, 0.05, 2.0));
                    o.init_identifier_w = Some(log_uniform(&mut rng, 0.05, 2.0));
                    o.init_actor_w = Some(log_uniform(&mut rng, 0.01, 1.0));
                    o.init_actor_v = Some(log_uniform(&mut rng, 0.05, 2.0));
                    let (clo, chi): (f64, f64) = std::env::var("CRIT")
                        .ok()
                        .and_then(|s| serde_json::from_str(&s).ok())
                        .unwrap_or((0.002, 2.0));
                    let c = log_uniform(&mut rng, clo, chi);
                    o.init_critic_diag = Some(vec![c * log_uniform(&mut rng, 0.2, 5.0), c]);
                    let a = log_uniform(&mut rng, 0.5, 20.0);
                    o.a_c = Some(vec![-a, -a]);
                    o.rho = Some(log_uniform(&mut rng, 1e-5, 1e-1));
                    let (lo, hi): (f64, f64) = std::env::var("UMAX")
                        .ok()
                        .and_then(|s| serde_json::from_str(&s).ok())
                        .unwrap_or((3.0, 50.0));
                    o.u_max = Some(UMax::One(log_uniform(&mut rng, lo, hi)));
                }
                let nseeds: u64 = std::env::var("SEEDS")
                    .ok()
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(2);
                let first: u64 = std::env::var("SEEDBASE")
                    .ok()
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(100);
                let (sc, worst) = score(&scenario, &o, first..first + nseeds);
                eprintln!("{i} {sc:.4} {worst}");
                results.lock().unwrap().push((sc, i, o));
            });
        }
    });
    let mut r = results.into_inner().unwrap();
    r.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (sc, i, o) in r.iter().take(8) {
        println!("{sc:.4} #{i} {}", serde_json::to_string(o).unwrap());
    }
}

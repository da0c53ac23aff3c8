//! Does the VSM keep synchronism and hold its power angle? The measurement
//! behind docs/controller.md's VSM section (issue 26, deliverable 2).
//!
//! For each condition and seed it runs the `vsm` preset (the AIC) and a
//! fixed linear baseline (PID on the angle: `u = −k_δ e_δ − k_ω e_ω −
//! k_i ∫e_δ`, the command of a lost sample computed on the last sample held)
//! through the same plant and links, and prints per condition the worst over
//! the development seeds 0–4 and over the held-out seeds 5–9 of: the
//! last-quarter max |ω − 50| (Hz), the last-quarter max |δ − δ_d| (rad), and
//! the runs that lost synchronism (|δ| past π, or a diverged run).
//!
//! `cargo run --locked --example vsm_hold -- [pairs|network|all] [--threads N]
//! [--duration S] [--seeds N] [--no-baseline] [--only NAME] [--first-seed N]`: `pairs` is the paper's five
//! Bernoulli pairs over 120 s, `swing` the same pairs over the paper's 10 s, `network` the conditions of `aic network`
//! (`network_conditions()`, comp on) over the preset's 10 s. A JSON object in
//! `VSM_PATCH` is merged into the controller's configuration (an experiment
//! knob: `VSM_PATCH='{"integral_rate":[0,0]}'`).

use std::sync::Mutex;

use aic_cosim::aic::AicConfig;
use aic_cosim::metrics::{rocof_max, ROCOF_WINDOW_S};
use aic_cosim::network::network_conditions;
use aic_cosim::scenario::{NetworkLinks, ResolvedRun, RunSpec};
use aic_cosim::sim::{simulate, PlantRunner};
use aic_cosim::table::PAPER_PAIRS;

/// Worst-case figures of one run.
#[derive(Debug, Clone, Copy, Default)]
struct Hold {
    /// Last-quarter max |ω − 50|, Hz.
    freq_hz: f64,
    /// Last-quarter max |δ − δ_d|, rad.
    angle_rad: f64,
    slipped: bool,
    /// The largest |δ| of the run, rad.
    peak_angle_rad: f64,
    /// The largest |ω − 50| of the run, Hz.
    peak_freq_hz: f64,
    /// The run's RoCoF (Hz/s), as `aic table` computes it.
    rocof_hz_s: f64,
    /// When the run's largest |ω − 50| happens, s.
    peak_freq_at_s: f64,
}

impl Hold {
    fn of(x: &[f64], x_d: &[f64], finished: bool, dt_s: f64) -> Self {
        let n = x.len() / 2;
        let t: Vec<f64> = (0..n).map(|k| k as f64 * dt_s).collect();
        let omega: Vec<f64> = (0..n).map(|k| x[2 * k + 1]).collect();
        let from = n - n / 4;
        let mut h = Hold {
            slipped: !finished,
            rocof_hz_s: rocof_max(&t, &omega, ROCOF_WINDOW_S),
            ..Hold::default()
        };
        for k in 0..n {
            let (d, w) = (x[2 * k], x[2 * k + 1]);
            h.peak_angle_rad = h.peak_angle_rad.max(d.abs());
            if (w - x_d[2 * k + 1]).abs() > h.peak_freq_hz {
                h.peak_freq_hz = (w - x_d[2 * k + 1]).abs();
                h.peak_freq_at_s = t[k];
            }
            if d.is_nan() || d.abs() >= std::f64::consts::PI || !w.is_finite() {
                h.slipped = true;
            }
            if k >= from {
                h.freq_hz = h.freq_hz.max((w - x_d[2 * k + 1]).abs());
                h.angle_rad = h.angle_rad.max((d - x_d[2 * k]).abs());
            }
        }
        h
    }

    fn worst(runs: &[Hold]) -> (f64, f64, usize) {
        runs.iter().fold((0.0, 0.0, 0), |(f, a, s), h| {
            (f.max(h.freq_hz), a.max(h.angle_rad), s + h.slipped as usize)
        })
    }

    /// The worst whole-run max |ω − 50| (Hz) and RoCoF (Hz/s): the first
    /// swing, which the last quarter does not see.
    fn worst_swing(runs: &[Hold]) -> (f64, f64) {
        runs.iter().fold((0.0, 0.0), |(f, r), h| {
            (f.max(h.peak_freq_hz), r.max(h.rocof_hz_s))
        })
    }
}

fn patched(mut run: ResolvedRun) -> ResolvedRun {
    if let Ok(patch) = std::env::var("VSM_PATCH") {
        let mut value = serde_json::to_value(&run.controller).expect("a config is JSON");
        let patch: serde_json::Value = serde_json::from_str(&patch).expect("VSM_PATCH: JSON");
        for (k, v) in patch.as_object().expect("VSM_PATCH: an object") {
            value[k] = v.clone();
        }
        run.controller = serde_json::from_value::<AicConfig>(value).expect("a valid patch");
    }
    run
}

fn resolve(links: NetworkLinks, seed: u64, duration: Option<f64>) -> ResolvedRun {
    let mut spec = RunSpec::new("vsm", 1.0, 1.0, seed).with_links(links);
    spec.duration = duration;
    patched(spec.resolve().expect("a valid spec"))
}

fn aic_run(links: NetworkLinks, seed: u64, duration: Option<f64>) -> Hold {
    let run = resolve(links, seed, duration);
    let result = simulate(&run).expect("an in-process run");
    let tr = &result.trajectory;
    if let Ok(path) = std::env::var("VSM_TRACE") {
        // t, δ, ω, û, applied, ĝ_δ, ĝ_ω every 5 ms: an experiment's view.
        let mut out = String::new();
        for k in (0..tr.t_s.len()).step_by(5) {
            let g = tr.g_hat.get(2 * k..2 * k + 2).unwrap_or(&[0.0, 0.0]);
            out += &format!(
                "{:.3} {:.4} {:.4} {:.3} {:.3} {:.4} {:.4}\n",
                tr.t_s[k],
                tr.x[2 * k],
                tr.x[2 * k + 1],
                tr.u[k],
                tr.u_applied[k],
                g[0],
                g[1]
            );
        }
        std::fs::write(format!("{path}.{seed}"), out).expect("a trace file");
    }
    Hold::of(
        &tr.x,
        &tr.x_d,
        result.ending.outcome == aic_cosim::run::Outcome::Finished,
        run.scenario.dt_s,
    )
}

/// The baseline's gains `(k_δ p.u./rad, k_ω p.u./Hz, k_i p.u./(rad s))`.
#[derive(Debug, Clone, Copy)]
struct Pid(f64, f64, f64);

fn baseline_run(links: NetworkLinks, seed: u64, duration: Option<f64>, pid: Pid) -> Hold {
    let run = resolve(links, seed, duration);
    let sc = &run.scenario;
    let plant = sc.plant.simulator().expect("the vsm simulates in process");
    let mut runner = PlantRunner::new(plant, &sc.reference, &sc.x0, sc.dt_s, run.links, seed);
    let u_max = 17.4;
    let (mut x, mut x_d) = (Vec::new(), Vec::new());
    let mut held = sc.x0.clone();
    let mut integral = 0.0;
    let mut reference = vec![0.0; 2];
    for _ in 0..run.steps {
        let t = runner.t_s();
        if let Some(s) = runner.sense() {
            held.copy_from_slice(s.x);
        }
        sc.reference.value_into(t, &mut reference);
        let (e_d, e_w) = (held[0] - reference[0], held[1] - reference[1]);
        let u = (-pid.0 * e_d - pid.1 * e_w - pid.2 * integral).clamp(-u_max, u_max);
        if u.abs() < u_max {
            integral += e_d * sc.dt_s;
        }
        let truth = runner.actuate(Some(&[u]));
        x.extend_from_slice(truth.x);
        x_d.extend_from_slice(truth.x_d);
        if !runner.x().iter().all(|v| v.is_finite() && v.abs() < 1e4) {
            return Hold::of(&x, &x_d, false, sc.dt_s);
        }
    }
    Hold::of(&x, &x_d, true, sc.dt_s)
}

struct Condition {
    name: String,
    links: NetworkLinks,
    /// The baseline's gains for it: chosen on seeds 0–4 by the research
    /// note's grid (vsm-research §4): high gains without delay, low with.
    pid: Pid,
}

fn conditions(which: &str) -> Vec<Condition> {
    let fast = Pid(60.0, 20.0, 200.0);
    let slow = Pid(1.7, 4.5, 4.5);
    let mut out = Vec::new();
    if which == "pairs" || which == "swing" || which == "all" {
        for (gs, gc) in PAPER_PAIRS {
            out.push(Condition {
                name: format!("bernoulli ({gs}, {gc})"),
                links: NetworkLinks::bernoulli(gs, gc),
                pid: fast,
            });
        }
    }
    if which == "network" || which == "all" {
        for c in network_conditions() {
            if !c.delay_compensation || c.name.starts_with("bernoulli") {
                continue;
            }
            let delayed = c.sensor.delay_steps() > 0;
            out.push(Condition {
                name: c.name.trim_end_matches(" / comp on").to_string(),
                links: NetworkLinks {
                    sensor: c.sensor,
                    actuator: c.actuator,
                },
                pid: if delayed { slow } else { fast },
            });
        }
    }
    out
}

fn arg<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    let i = args.iter().position(|a| a == name)?;
    args.get(i + 1)?.parse().ok()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let which = args
        .first()
        .filter(|a| !a.starts_with("--"))
        .cloned()
        .unwrap_or_else(|| "all".into());
    let threads: usize = arg(&args, "--threads").unwrap_or(2);
    let seeds: u64 = arg(&args, "--seeds").unwrap_or(10);
    // Other development seeds (the old tuning seeds 100–101 and on): the
    // columns then split at `first_seed + 5`.
    let first_seed: u64 = arg(&args, "--first-seed").unwrap_or(0);
    let baseline = !args.iter().any(|a| a == "--no-baseline");
    let started = std::time::Instant::now();
    println!("| condition | controller | seeds 0–4: max\\|ω−50\\| Hz, max\\|δ−δ_d\\| rad, slips | seeds 5–9: the same |");
    println!("|---|---|---|---|");
    let only: Option<String> = arg(&args, "--only");
    for c in conditions(&which)
        .into_iter()
        .filter(|c| only.as_ref().is_none_or(|o| c.name.contains(o.as_str())))
    {
        let duration = arg::<f64>(&args, "--duration")
            .or_else(|| (which != "swing" && c.name.starts_with("bernoulli")).then_some(120.0));
        let jobs: Vec<(u64, bool)> = (first_seed..first_seed + seeds)
            .flat_map(|s| [(s, true), (s, false)])
            .filter(|(_, aic)| *aic || baseline)
            .collect();
        let results = Mutex::new(Vec::new());
        let next = Mutex::new(0usize);
        std::thread::scope(|scope| {
            for _ in 0..threads {
                scope.spawn(|| loop {
                    let i = {
                        let mut n = next.lock().unwrap();
                        *n += 1;
                        *n - 1
                    };
                    let Some(&(seed, aic)) = jobs.get(i) else {
                        break;
                    };
                    let h = if aic {
                        aic_run(c.links, seed, duration)
                    } else {
                        baseline_run(c.links, seed, duration, c.pid)
                    };
                    if std::env::var_os("VSM_VERBOSE").is_some() {
                        eprintln!("{} seed {seed} aic {aic}: {h:?}", c.name);
                    }
                    results.lock().unwrap().push((seed, aic, h));
                });
            }
        });
        let results = results.into_inner().unwrap();
        for aic in [true, false].into_iter().filter(|a| *a || baseline) {
            let pick = |dev: bool| -> Vec<Hold> {
                results
                    .iter()
                    .filter(|(s, a, _)| *a == aic && (*s < first_seed + 5) == dev)
                    .map(|(_, _, h)| *h)
                    .collect()
            };
            let show = |runs: Vec<Hold>| {
                let (f, a, s) = Hold::worst(&runs);
                let (peak, rocof) = Hold::worst_swing(&runs);
                format!(
                    "{f:.4}, {a:.4}, {s}/{} (run: {peak:.3} Hz, {rocof:.2} Hz/s)",
                    runs.len()
                )
            };
            let who = if aic {
                "AIC".to_string()
            } else {
                format!("PID ({}, {}, {})", c.pid.0, c.pid.1, c.pid.2)
            };
            println!(
                "| {} | {who} | {} | {} |",
                c.name,
                show(pick(true)),
                show(pick(false))
            );
        }
    }
    eprintln!("wall {:.0} s", started.elapsed().as_secs_f64());
}

//! One plant-family member's run with the default controller, as a trace
//! per tenth of the run (error RMS per state, command RMS, ĝ), to see why a
//! member is missed: `cargo run --example family_trace -- test 17 0.8 0.7 0`
//! (`suite 1 …`: the suite's second plant).

use aic_cosim::model::family::{member, FamilyRange};
use aic_cosim::suite::run_default;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let range = match args.first().map(String::as_str) {
        Some("test") => FamilyRange::Test,
        _ => FamilyRange::Development,
    };
    let arg = |k: usize, d: f64| args.get(k).and_then(|v| v.parse().ok()).unwrap_or(d);
    let index = arg(1, 0.0) as usize;
    let (gs, gc, seed) = (arg(2, 1.0), arg(3, 1.0), arg(4, 0.0) as u64);
    // `suite K …`: the suite's K-th plant instead of a family member.
    let entry = match args.first().map(String::as_str) {
        Some("suite") => aic_cosim::model::suite::suite().swap_remove(index),
        _ => member(range, index).entry,
    };
    println!("{}\n{}", entry.model.name, entry.model.description);
    let run = run_default(&entry, gs, gc, seed).expect("a valid member");
    println!(
        "ending {:?}; metrics {:?}",
        run.ending.outcome, run.metrics.tracking
    );
    let tr = &run.trajectory;
    let (n, nu) = (tr.n_x, tr.n_u);
    let steps = tr.t_s.len();
    let chunk = (steps / 20).max(1);
    for c in 0..steps / chunk {
        let range = c * chunk..(c + 1) * chunk;
        let mut err = vec![0.0; n];
        let mut u = vec![0.0; nu];
        for k in range.clone() {
            for (j, e) in err.iter_mut().enumerate() {
                *e += (tr.x[k * n + j] - tr.x_d[k * n + j]).powi(2);
            }
            for (i, u) in u.iter_mut().enumerate() {
                *u += tr.u[k * nu + i].powi(2);
            }
        }
        let rms = |v: &[f64]| -> Vec<String> {
            v.iter()
                .map(|s| format!("{:9.4}", (s / chunk as f64).sqrt()))
                .collect()
        };
        let k = range.end - 1;
        let g_hat: Vec<String> = tr.g_hat[k * n * nu..(k + 1) * n * nu]
            .iter()
            .map(|v| format!("{v:7.3}"))
            .collect();
        let g: Vec<String> = tr.g[k * n * nu..(k + 1) * n * nu]
            .iter()
            .map(|v| format!("{v:7.3}"))
            .collect();
        println!(
            "t {:7.2}  e_rms [{}]  u_rms [{}]  ĝ [{}]  g [{}]",
            tr.t_s[k],
            rms(&err).join(" "),
            rms(&u).join(" "),
            g_hat.join(" "),
            g.join(" ")
        );
    }
}

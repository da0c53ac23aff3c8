//! Evaluates a variant of the default controller's rule on the unseen-plant
//! suite and on SIMO/MIMO: `RULE='{"eta_actor_w": 80}' cargo run --release
//! --example suite_rule -- REPS` (`FIRST_SEED=5`: seeds from 5; `NOPRESETS=1`: the
//! suite only). The rule is iterated as a whole, never per plant.

use aic_cosim::aic::defaults::DefaultRule;
use aic_cosim::suite::{run_suite, SuiteOptions};

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let rule = match std::env::var("RULE") {
        Ok(json) => DefaultRule::STANDARD.with_json(&json).expect("RULE"),
        Err(_) => DefaultRule::STANDARD,
    };
    let mut options = SuiteOptions::new(reps, 2);
    options.rule = rule;
    if let Some(first) = std::env::var("FIRST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        options.first_seed = first;
    }
    options.presets = std::env::var("NOPRESETS").is_err();
    let r = run_suite(&options, &|_, _| {}).unwrap();
    for row in &r.rows {
        let s = &row.stats;
        println!(
            "{:18} {}/{}  pcte nrmse {:.4} (max {:.4}) pcc {:.4} (min-ish {:.4})  ote {:.4}  settle {:6.2}  div {} {}",
            row.model, s.gamma_s, s.gamma_c, s.pcte.nrmse.mean, s.pcte.nrmse.max, s.pcte.pcc.mean,
            s.pcte.pcc.mean - s.pcte.pcc.std, s.ote.nrmse.mean, s.settle_s.mean, s.diverged,
            if row.meets_targets { "ok" } else { "MISS" }
        );
    }
    for p in &r.presets {
        println!(
            "{:18} {}/{}  default pcte {:.4} preset {:.4} ratio {:.2}  ote ratio {:.2} div {}",
            p.scenario,
            p.gamma_s,
            p.gamma_c,
            p.default.pcte.nrmse.mean,
            p.preset.pcte.nrmse.mean,
            p.pcte_nrmse_ratio,
            p.ote_nrmse_ratio,
            p.default.diverged
        );
    }
    println!("all {} wall {:.1}s", r.all_meet_targets, r.wall_s);
}

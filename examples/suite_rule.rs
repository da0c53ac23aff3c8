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
    let mut rule = DefaultRule::STANDARD;
    if let Ok(json) = std::env::var("RULE") {
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        for (k, x) in v.as_object().unwrap() {
            let x = x.as_f64().unwrap();
            match k.as_str() {
                "actor_hidden_per_input" => rule.actor_hidden_per_input = x as usize,
                "identifier_hidden_per_state" => rule.identifier_hidden_per_state = x as usize,
                "a_c_per_omega" => rule.a_c_per_omega = x,
                "a_c_min" => rule.a_c_min = x,
                "preview_cycles" => rule.preview_cycles = x,
                "preview_max_s" => rule.preview_max_s = x,
                "preview_steps" => rule.preview_steps = x as usize,
                "riccati_rate" => rule.riccati_rate = x,
                "u_scale_fraction" => rule.u_scale_fraction = x,
                "u_scale_per_rate" => rule.u_scale_per_rate = x,
                "eta_actor_w" => rule.eta_actor_w = x,
                "eta_actor_v" => rule.eta_actor_v = x,
                "eta_identifier_w" => rule.eta_identifier_w = x,
                "eta_identifier_v" => rule.eta_identifier_v = x,
                "eta_critic" => rule.eta_critic = x,
                "rho" => rule.rho = x,
                "init_actor_w" => rule.init_actor_w = x,
                "init_actor_v" => rule.init_actor_v = x,
                "init_identifier_w" => rule.init_identifier_w = x,
                "init_identifier_v" => rule.init_identifier_v = x,
                other => panic!("unknown rule field {other}"),
            }
        }
    }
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

//! The unseen-plant suite with a variant of the default rule, for
//! experiments with the rule as a whole (never per plant):
//! `cargo run --example rule_suite -- '{"preview_plant_cycles": 0.03}' [seeds] [first seed]`
//! (seeds 5 from 0 by default; the rule was iterated on 0–4, so 5 onwards are
//! held out).

use aic_cosim::aic::defaults::DefaultRule;
use aic_cosim::suite::{run_suite, SuiteOptions};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let rule = DefaultRule::STANDARD
        .with_json(args.first().map_or("{}", String::as_str))
        .expect("a rule's changes as a JSON object");
    let seeds = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let mut options = SuiteOptions::new(seeds, 2);
    options.first_seed = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    options.presets = false;
    options.rule = rule;
    let report = run_suite(&options, &|_, _| {}).expect("the suite runs");
    for row in &report.rows {
        let s = &row.stats;
        println!(
            "{:18} {}/{}  PCTE NRMSE mean {:.4} max {:.4}  PCC mean {:.4}  div {}  {}",
            row.model,
            s.gamma_s,
            s.gamma_c,
            s.pcte.nrmse.mean,
            s.pcte.nrmse.max,
            s.pcte.pcc.mean,
            s.diverged,
            if row.meets_targets { "ok" } else { "MISS" }
        );
    }
    let met = report.rows.iter().filter(|r| r.meets_targets).count();
    println!("{met}/{} rows meet the targets", report.rows.len());
}

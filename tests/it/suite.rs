//! The unseen-plant suite with the default controller and nothing else:
//! every suite plant at γ̄ (1, 1) and (0.8, 0.7) must meet the issue's
//! targets (PCTE NRMSE mean ≤ 0.05, PCTE PCC mean ≥ 0.99) with no run
//! diverging, except the rows listed in [`KNOWN_MISSES`], which the README
//! reports as unmet; those must still not diverge and stay within a bound.
//!
//! `aic suite`'s seeds 0–4 without the preset comparison (about 8 s in the
//! debug profile on 2 cores): it fails as soon as a row that met the targets
//! stops meeting them.

use aic_cosim::suite::{run_suite, SuiteOptions, TARGETS};

/// The rows that miss the targets, as the README's table shows, each with
/// the PCTE NRMSE mean it must stay under (none since the Riccati critic).
const KNOWN_MISSES: &[(&str, f64, f64, f64)] = &[];

#[test]
fn the_default_controller_meets_the_targets_on_every_suite_plant() {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let mut options = SuiteOptions::new(5, threads);
    options.presets = false;
    let report = run_suite(&options, &|_, _| {}).unwrap();
    assert_eq!(report.rows.len(), 12);
    let mut failures = Vec::new();
    for row in &report.rows {
        let s = &row.stats;
        let cell = format!("{} γ̄ = ({}, {})", row.model, s.gamma_s, s.gamma_c);
        if s.diverged > 0 {
            failures.push(format!("{cell}: {} runs diverged", s.diverged));
        }
        let known = KNOWN_MISSES
            .iter()
            .find(|(m, gs, gc, _)| *m == row.model && *gs == s.gamma_s && *gc == s.gamma_c);
        let within_known = |bound: f64| s.pcte.nrmse.mean <= bound;
        match known {
            Some((_, _, _, bound)) if !within_known(*bound) => failures.push(format!(
                "{cell} (a known miss): PCTE NRMSE mean {:.4} > {bound}",
                s.pcte.nrmse.mean
            )),
            Some(_) => {}
            None if !row.meets_targets => failures.push(format!(
                "{cell}: PCTE NRMSE mean {:.4} (≤ {}), PCC mean {:.4} (≥ {})",
                s.pcte.nrmse.mean,
                TARGETS.pcte_nrmse_mean_max,
                s.pcte.pcc.mean,
                TARGETS.pcte_pcc_mean_min
            )),
            None => {}
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

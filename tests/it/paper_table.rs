//! The paper's Table "tab:eval1" and the VSM case, run exactly as `aic table`
//! runs them (same seeds, same presets), checked against the paper's numbers.

use aic_cosim::table::{paper_rows, run_table, VSM_BAND_HZ};

#[test]
fn our_table_beats_the_papers_means() {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let table = run_table(5, 0, threads, &|_, _| {}).unwrap();
    let mut misses = Vec::new();
    for (system, rows) in &table.systems {
        let paper = paper_rows(system).unwrap();
        for (ours, theirs) in rows.iter().zip(paper.iter()) {
            let cell = format!("{system} γ̄_s={} γ̄_c={}", ours.gamma_s, ours.gamma_c);
            assert_eq!(
                (ours.gamma_s, ours.gamma_c),
                (theirs.gamma_s, theirs.gamma_c)
            );
            assert_eq!(ours.diverged, 0, "{cell}: a run diverged");
            assert_eq!(ours.unsettled, 0, "{cell}: a run never settled");
            let checks = [
                (
                    "OTE NRMSE",
                    ours.ote.nrmse.mean <= theirs.ote.nrmse.mean,
                    ours.ote.nrmse.mean,
                    theirs.ote.nrmse.mean,
                ),
                (
                    "PCTE NRMSE",
                    ours.pcte.nrmse.mean <= theirs.pcte.nrmse.mean,
                    ours.pcte.nrmse.mean,
                    theirs.pcte.nrmse.mean,
                ),
                (
                    "OTE PCC",
                    ours.ote.pcc.mean >= theirs.ote.pcc.mean,
                    ours.ote.pcc.mean,
                    theirs.ote.pcc.mean,
                ),
                (
                    "PCTE PCC",
                    ours.pcte.pcc.mean >= theirs.pcte.pcc.mean,
                    ours.pcte.pcc.mean,
                    theirs.pcte.pcc.mean,
                ),
                (
                    "settle s",
                    ours.settle_s.mean <= theirs.settle_s,
                    ours.settle_s.mean,
                    theirs.settle_s,
                ),
            ];
            for (what, ok, a, b) in checks {
                if !ok {
                    misses.push(format!("{cell} {what}: ours {a:.4}, paper {b:.4}"));
                }
            }
        }
    }
    let allowed = ALLOWED_MISSES;
    let unexpected: Vec<&String> = misses
        .iter()
        .filter(|m| !allowed.iter().any(|a| m.starts_with(a)))
        .collect();
    assert!(
        unexpected.is_empty(),
        "cells worse than the paper: {unexpected:#?}"
    );

    for row in &table.systems["mimo"] {
        assert!(
            row.settle_s.max < 25.0,
            "γ̄_s={} γ̄_c={}: {:?}",
            row.gamma_s,
            row.gamma_c,
            row.settle_s
        );
    }

    let vsm = table.vsm;
    assert!(
        vsm.no_control.max_dev_hz > 0.5,
        "uncontrolled ω stayed within 0.5 Hz: {vsm:?}"
    );
    assert!(vsm.no_control.settle_s.is_none());
    assert!(
        vsm.aic.final_dev_hz <= VSM_BAND_HZ,
        "AIC did not hold 50 ± 0.05 Hz: {vsm:?}"
    );
    assert!(vsm.aic.settle_s.is_some(), "AIC never settled: {vsm:?}");
}

/// Cells that the README reports as not beaten, with why: MIMO's `g₂₁ = 1 + x₁`
/// vanishes each time `x₁ = sin t` passes −1 (t ≈ 4.7, 11.0, 17.3, 23.6, 29.8 s),
/// and the settle time of DESIGN §4 (inside the 5 % band for the rest of the
/// run) is decided by whether every later passage stays inside it. Our mean is
/// still bounded: every MIMO run is inside the band for good by 25 s.
const ALLOWED_MISSES: &[&str] = &[
    "mimo γ̄_s=1 γ̄_c=1 settle s",
    "mimo γ̄_s=0.8 γ̄_c=1 settle s",
    "mimo γ̄_s=0.9 γ̄_c=0.9 settle s",
    "mimo γ̄_s=0.8 γ̄_c=0.7 settle s",
];

//! `aic family` as text: per seed range, the share of plants tracked at each
//! dropout pair (and per kind), then every miss with its parameters.

use std::io::{self, Write};

use crate::family::{FamilyCell, FamilyReport};

/// The report as text.
pub fn family(out: &mut impl Write, r: &FamilyReport) -> io::Result<()> {
    writeln!(
        out,
        "Plant family, default controller only — run seeds 0–{} per plant and pair (tracked: PCTE NRMSE mean ≤ 0.05, PCTE PCC mean ≥ 0.99, no divergence; target {:.0} % of the test range)",
        r.seeds.saturating_sub(1),
        100.0 * r.target_share
    )?;
    for range in &r.ranges {
        writeln!(
            out,
            "\n{} range: {} plants, member seeds {}–{}{}",
            range.range.name(),
            range.n,
            range.first_member_seed,
            range.first_member_seed + range.n as u64 - 1,
            match range.range {
                crate::model::family::FamilyRange::Development =>
                    " (the rule may be tuned on these)",
                crate::model::family::FamilyRange::Test => " (held out: never tuned on)",
            }
        )?;
        for s in &range.shares {
            let kinds: Vec<String> = s
                .by_kind
                .iter()
                .map(|(k, [t, n])| format!("{k} {t}/{n}"))
                .collect();
            writeln!(
                out,
                "  γ̄ {}/{}: {}/{} tracked ({:.1} %) — {}; by the last quarter's error {}/{}",
                s.gamma_s,
                s.gamma_c,
                s.tracked,
                s.plants,
                100.0 * s.share,
                kinds.join(", "),
                s.tracked_last_quarter,
                s.plants
            )?;
        }
        if !range.misses.is_empty() {
            writeln!(out, "  misses:")?;
            for m in &range.misses {
                miss(out, m)?;
            }
        }
    }
    if let Some(meets) = r.test_meets_target {
        writeln!(
            out,
            "\ntest range {} the target at every pair",
            if meets { "meets" } else { "misses" }
        )?;
    }
    writeln!(out, "{} runs, {:.1} s wall", r.runs, r.wall_s)
}

fn miss(out: &mut impl Write, m: &FamilyCell) -> io::Result<()> {
    let p = &m.params;
    let per_seed: Vec<String> = m.pcte_nrmse.iter().map(|v| format!("{v:.3}")).collect();
    let last_quarter: Vec<String> = m
        .last_quarter_nrmse
        .iter()
        .map(|v| format!("{v:.3}"))
        .collect();
    let extra: Vec<String> = p.extra.iter().map(|(k, v)| format!("{k} {v:.3}")).collect();
    writeln!(
        out,
        "    {:24} γ̄ {}/{}  PCTE NRMSE {:>8.4} (per seed {}; last quarter {}{})  PCC {:>7.4}  div {}  | ω_n {:.2} ζ {:.3} b {:.2} κ {:.2} ratio {:.2} a {:.2} {}",
        m.name,
        m.gamma_s,
        m.gamma_c,
        m.pcte_nrmse_mean,
        per_seed.join(" "),
        last_quarter.join(" "),
        if m.tracked_last_quarter { ", tracked there" } else { "" },
        m.pcte_pcc_mean,
        m.diverged,
        p.omega_n_rad_s,
        p.zeta,
        p.input_gain,
        p.gain_swing,
        p.reference_ratio,
        p.amplitude,
        extra.join(" ")
    )
}

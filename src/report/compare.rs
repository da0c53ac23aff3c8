//! `aic compare` as text: per system and network, one line per controller
//! and `on_loss` with its score (mean and 95 % interval), tracking figures,
//! effort and divergences, and against AIC the paired difference and win
//! rate.

use std::io::{self, Write};

use crate::compare::stats::MeanCi;
use crate::compare::{CompareCell, CompareReport};

fn ci(m: &MeanCi) -> String {
    if m.lo.is_finite() && m.hi.is_finite() {
        format!("{:.4} [{:.4}, {:.4}]", m.mean, m.lo, m.hi)
    } else {
        format!("{:.4}", m.mean)
    }
}

/// The report as text.
pub fn compare(out: &mut impl Write, r: &CompareReport) -> io::Result<()> {
    writeln!(
        out,
        "AIC against the baselines on the same links — seeds {}–{} per cell, paired by seed (95 % intervals: t for means, paired bootstrap of {} resamples for differences; a diverged run scores ≥ {})",
        r.first_seed,
        r.first_seed.saturating_add(r.seeds).saturating_sub(1),
        r.bootstrap_resamples,
        crate::compare::DIVERGED_SCORE
    )?;
    for system in &r.systems {
        writeln!(out, "\n{} (score: {})", system.name, system.score)?;
        let mut network = "";
        for c in &system.cells {
            if c.network != network {
                network = &c.network;
                writeln!(out, "  {network}")?;
            }
            line(out, c)?;
        }
    }
    writeln!(out, "\n{} runs, {:.1} s wall", r.runs, r.wall_s)
}

fn line(out: &mut impl Write, c: &CompareCell) -> io::Result<()> {
    let versus = match &c.versus_aic {
        Some(v) => format!(
            "  vs aic {:+.4} [{:+.4}, {:+.4}] wins {:.0} %",
            v.score_difference.mean,
            v.score_difference.lo,
            v.score_difference.hi,
            100.0 * v.win_rate
        ),
        None => String::new(),
    };
    let own = match &c.vsm {
        Some(v) => format!(
            "max |Δω| {:.3} Hz  lost sync {}",
            v.max_dev_hz.mean, v.lost_sync
        ),
        None => format!(
            "PCC {:.4}  OTE {:.4}  settle {:.2} s",
            c.pcte_pcc.mean, c.ote_nrmse.mean, c.settle_s.mean
        ),
    };
    writeln!(
        out,
        "    {:9} {:4}  score {:32} {}  effort {:.3}  div {}/{}{}",
        c.controller.name(),
        c.on_loss.name(),
        ci(&c.score_mean),
        own,
        c.effort.mean,
        c.diverged,
        c.runs,
        versus
    )
}

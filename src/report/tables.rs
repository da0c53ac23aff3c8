//! What the grid commands print for people, without `--json`: `aic table`
//! beside the paper's numbers, `aic network` and `aic suite`, each saying
//! which seeds its rules and constants were fitted on and setting the
//! held-out seeds' figures beside the asked ones; the VSM in its own terms
//! (frequency error, RoCoF, time in band, angle error, synchronism).

use std::io::{self, Write};

use crate::metrics::{Stat, VsmCase, ROCOF_WINDOW_S, VSM_BAND_HZ};
use crate::network::NetworkTable;
use crate::suite::SuiteReport;
use crate::table::{paper_rows, FittedOn, SeedRange, Table, TableRow};

fn seconds_or_never(s: Option<f64>) -> String {
    s.map_or("never".into(), |s| format!("{s:.3} s"))
}

/// `seeds 0–4`.
fn seeds_of(first: u64, reps: usize) -> String {
    format!("seeds {}", SeedRange::new(first, reps as u64))
}

/// One line per rule or constant: what, and the seeds it was fitted on.
fn fitted_lines(out: &mut impl Write, fitted: &[FittedOn]) -> io::Result<()> {
    writeln!(out, "Fitted on (development seeds):")?;
    for f in fitted {
        let seeds: Vec<String> = f.seeds.iter().map(|s| s.to_string()).collect();
        writeln!(out, "  {}: seeds {}", f.what, seeds.join(", "))?;
    }
    Ok(())
}

/// How the VSM's figures are read, under its lines.
fn vsm_legend(out: &mut impl Write) -> io::Result<()> {
    writeln!(
        out,
        "  (frequency error |ω − 50|; RoCoF max |dω/dt| over {} ms windows; in band: share of the run within ±{VSM_BAND_HZ} Hz; \
         angle error |δ − δ_d|; lost: a pole slip, |δ − δ_d| > π, or the run ended early)",
        ROCOF_WINDOW_S * 1000.0
    )
}

/// `aic network`: per system, one row per network condition (the held-out
/// seeds' PCTE NRMSE and divergences beside), the VSM in its own terms, then
/// the comparisons the table is for.
pub fn network(out: &mut impl Write, t: &NetworkTable) -> io::Result<()> {
    let held = t.held_out.as_deref();
    let held_label = held.map_or(String::new(), |h| {
        format!(", held-out {} beside", seeds_of(h.first_seed, h.reps))
    });
    for (sys, rows) in &t.systems {
        writeln!(
            out,
            "\n{} — {} seeds per condition (mean / max), {}{held_label}",
            sys.to_uppercase(),
            t.reps,
            seeds_of(t.first_seed, t.reps)
        )?;
        writeln!(
            out,
            "{:<38} {:>11} {:>17} {:>17} {:>17} {:>17} {:>9} {:>5} {:>23}",
            "network",
            "γ̄_s/γ̄_c",
            "OTE NRMSE",
            "OTE PCC",
            "PCTE NRMSE",
            "PCTE PCC",
            "settle s",
            "div",
            if held.is_some() {
                "held-out PCTE NRMSE div"
            } else {
                ""
            }
        )?;
        let held_rows = held.and_then(|h| h.systems.get(sys));
        for r in rows {
            let pair = |s: &Stat| format!("{:.4} / {:.4}", s.mean, s.max);
            let beside = held_rows
                .and_then(|hr| hr.iter().find(|h| h.network == r.network))
                .map_or(String::new(), |h| {
                    format!("{} {:>3}", pair(&h.pcte.nrmse), h.diverged)
                });
            writeln!(
                out,
                "{:<38} {:>11} {:>17} {:>17} {:>17} {:>17} {:>9.3} {:>5} {:>23}",
                r.network.as_deref().unwrap_or(""),
                format!("{:.3}/{:.3}", r.gamma_s, r.gamma_c),
                pair(&r.ote.nrmse),
                pair(&r.ote.pcc),
                pair(&r.pcte.nrmse),
                pair(&r.pcte.pcc),
                r.settle_s.mean,
                r.diverged,
                beside
            )?;
        }
    }
    network_vsm(out, t)?;
    writeln!(
        out,
        "\nPCTE NRMSE means set against each other (diverged runs: first, second)"
    )?;
    for c in &t.comparisons {
        writeln!(
            out,
            "{:<5} {:<52} {:.4} / {:.4} = {:>7.3}  ({}, {})",
            c.system, c.what, c.value, c.baseline, c.ratio, c.diverged[0], c.diverged[1]
        )?;
    }
    writeln!(out)?;
    fitted_lines(out, &t.fitted)?;
    let held_runs = held.map_or(0, |h| h.runs);
    let held_wall = held.map_or(0.0, |h| h.wall_s);
    writeln!(
        out,
        "\n{} runs in {:.1} s (+ {held_runs} held-out runs in {held_wall:.1} s)",
        t.runs, t.wall_s
    )
}

/// One VSM line: its worst case over the seeds, in its own terms, and how
/// many runs diverged when that is counted.
fn vsm_line(v: &VsmCase, diverged: Option<usize>) -> String {
    let status = if v.holds() {
        "ok"
    } else if v.lost_sync {
        "LOST"
    } else {
        "OUT"
    };
    let figures = format!(
        "|Δf| {:>7.3} / {:>7.4} Hz  RoCoF {:>7.2} Hz/s  in band {:>5.1} %  |δ−δ_d| {:>6.3} / {:>6.3} rad",
        v.max_dev_hz,
        v.final_dev_hz,
        v.rocof_max_hz_s,
        100.0 * v.in_band_share,
        v.angle_err_max_rad,
        v.angle_err_final_rad,
    );
    match diverged {
        Some(d) => format!("{figures}  {status:<4} div {d}"),
        None => format!("{figures}  {status}"),
    }
}

/// The VSM rows of `aic network`: the asked seeds, then the held-out ones.
fn network_vsm(out: &mut impl Write, t: &NetworkTable) -> io::Result<()> {
    let blocks = std::iter::once(t).chain(t.held_out.as_deref());
    for (k, block) in blocks.enumerate() {
        writeln!(
            out,
            "\nVSM, worst of {} seeds ({}{}); frequency error max / last quarter, angle error max / last quarter; ok = last quarter in band and in synchronism",
            block.reps,
            seeds_of(block.first_seed, block.reps),
            if k == 0 { "" } else { ", held out" }
        )?;
        for r in &block.vsm {
            writeln!(
                out,
                "{:<38} {}",
                r.network,
                vsm_line(&r.worst, Some(r.diverged))
            )?;
        }
    }
    vsm_legend(out)
}

/// One of a [`Stat`]'s figures.
type StatPick = fn(&Stat) -> f64;

/// `aic table`: ours beside the paper's, per system and dropout pair, then the VSM case.
pub fn table(out: &mut impl Write, t: &Table) -> io::Result<()> {
    for (sys, rows) in &t.systems {
        let paper = paper_rows(sys);
        writeln!(
            out,
            "\n{} — {} seeds per pair (ours | paper)",
            sys.to_uppercase(),
            t.reps
        )?;
        writeln!(
            out,
            "{:<12} {:>4} {:>22} {:>22} {:>22} {:>22} {:>16}",
            "γ̄_s/γ̄_c", "", "OTE NRMSE", "OTE PCC", "PCTE NRMSE", "PCTE PCC", "settle s (mean)"
        )?;
        for (i, row) in rows.iter().enumerate() {
            let p = paper.map(|p| p[i]);
            let label = format!("{}/{}", row.gamma_s, row.gamma_c);
            let stats: [(&str, StatPick); 3] =
                [("MAX", |s| s.max), ("MEAN", |s| s.mean), ("STD", |s| s.std)];
            for (name, pick) in stats {
                let cell = |ours: f64, theirs: Option<f64>| match theirs {
                    Some(v) => format!("{ours:.4} | {v:.4}"),
                    None => format!("{ours:.4}"),
                };
                // The paper gives the settle time's mean only.
                let settle = if name == "MEAN" {
                    cell(row.settle_s.mean, p.map(|p| p.settle_s))
                } else {
                    String::new()
                };
                writeln!(
                    out,
                    "{:<12} {:>4} {:>22} {:>22} {:>22} {:>22} {:>16}",
                    if name == "MAX" { label.as_str() } else { "" },
                    name,
                    cell(pick(&row.ote.nrmse), p.map(|p| pick(&p.ote.nrmse))),
                    cell(pick(&row.ote.pcc), p.map(|p| pick(&p.ote.pcc))),
                    cell(pick(&row.pcte.nrmse), p.map(|p| pick(&p.pcte.nrmse))),
                    cell(pick(&row.pcte.pcc), p.map(|p| pick(&p.pcte.pcc))),
                    settle
                )?;
            }
            warn_row(out, row)?;
        }
    }
    let v = &t.vsm;
    writeln!(
        out,
        "\nVSM — power step beyond P_max at t = 0; band 50 ± {VSM_BAND_HZ} Hz"
    )?;
    writeln!(
        out,
        "  no control:          {}, settles {}",
        vsm_line(&v.no_control, None),
        seconds_or_never(v.no_control.settle_s)
    )?;
    writeln!(
        out,
        "  AIC γ̄_s {} γ̄_c {}:   {}, settles {} (worst of {} seeds)",
        v.gamma_s,
        v.gamma_c,
        vsm_line(&v.aic, None),
        seconds_or_never(v.aic.settle_s),
        t.reps
    )?;
    vsm_legend(out)?;
    writeln!(out)?;
    fitted_lines(out, &t.fitted)?;
    writeln!(
        out,
        "  this table: {}, {}",
        seeds_of(t.first_seed, t.reps),
        if t.held_out {
            "held out from all of them"
        } else {
            "INCLUDING fitted seeds"
        }
    )?;
    writeln!(out, "\n{:.2} s wall", t.wall_s)?;
    Ok(())
}

/// Under a row whose runs diverged or never settled: how many, since the
/// statistics above count them too.
fn warn_row(out: &mut impl Write, row: &TableRow) -> io::Result<()> {
    if row.diverged > 0 || row.unsettled > 0 {
        writeln!(
            out,
            "{:<12} {} diverged, {} never settled (counted with the full run time)",
            "", row.diverged, row.unsettled
        )?;
    }
    Ok(())
}

/// `aic suite`: per suite plant and dropout pair (the held-out seeds' PCTE
/// NRMSE and PCC means beside), then the presets' systems with the default
/// controller beside their presets, then what was fitted where.
pub fn suite(out: &mut impl Write, r: &SuiteReport) -> io::Result<()> {
    let t = &r.targets;
    let held = r.held_out.as_deref();
    writeln!(
        out,
        "Unseen-plant suite, default controller only — {} seeds from {} (targets: PCTE NRMSE mean ≤ {}, PCTE PCC mean ≥ {}, no divergence){}",
        r.reps,
        r.first_seed,
        t.pcte_nrmse_mean_max,
        t.pcte_pcc_mean_min,
        held.map_or(String::new(), |h| format!(
            "; held-out {} beside",
            seeds_of(h.first_seed, h.reps)
        ))
    )?;
    writeln!(
        out,
        "{:18} {:>3} {:>3} {:>8}  {:>15}  {:>15}  {:>15}  {:>15}  {:>8} {:>4} {:>4}  {}",
        "model",
        "n_x",
        "n_u",
        "γ̄_s/γ̄_c",
        "PCTE NRMSE",
        "PCTE PCC",
        "OTE NRMSE",
        "OTE PCC",
        "settle s",
        "div",
        "",
        if held.is_some() {
            "held out: PCTE NRMSE  PCC   div"
        } else {
            ""
        }
    )?;
    writeln!(
        out,
        "{:18} {:>3} {:>3} {:>8}  {:>15}  {:>15}  {:>15}  {:>15}  {:>8}",
        "", "", "", "", "mean     max", "mean     min", "mean     max", "mean     min", "mean"
    )?;
    for (i, row) in r.rows.iter().enumerate() {
        let s = &row.stats;
        let beside = held.and_then(|h| h.rows.get(i)).map_or(String::new(), |h| {
            format!(
                "{:>8.4} {:>7.4} {:>4} {}",
                h.stats.pcte.nrmse.mean,
                h.stats.pcte.pcc.mean,
                h.stats.diverged,
                if h.meets_targets { "ok" } else { "MISS" }
            )
        });
        writeln!(
            out,
            "{:18} {:>3} {:>3} {:>8}  {:>7.4} {:>7.4}  {:>7.4} {:>7.4}  {:>7.4} {:>7.4}  {:>7.4} {:>7.4}  {:>8.2} {:>4} {:>4}  {beside}",
            row.model,
            row.n_x,
            row.n_u,
            format!("{}/{}", s.gamma_s, s.gamma_c),
            s.pcte.nrmse.mean,
            s.pcte.nrmse.max,
            s.pcte.pcc.mean,
            row.pcte_pcc_min,
            s.ote.nrmse.mean,
            s.ote.nrmse.max,
            s.ote.pcc.mean,
            row.ote_pcc_min,
            s.settle_s.mean,
            s.diverged,
            if row.meets_targets { "ok" } else { "MISS" }
        )?;
    }
    suite_presets(out, r)?;
    writeln!(out)?;
    fitted_lines(out, &r.fitted)?;
    let met = r.rows.iter().filter(|row| row.meets_targets).count();
    let held_met = held.map_or(String::new(), |h| {
        let met = h.rows.iter().filter(|row| row.meets_targets).count();
        format!(
            " ({}); held out ({}): {met}/{}, {:.2} s",
            seeds_of(r.first_seed, r.reps),
            seeds_of(h.first_seed, h.reps),
            h.rows.len(),
            h.wall_s
        )
    });
    writeln!(
        out,
        "\n{met}/{} rows meet the targets{held_met}; {:.2} s wall",
        r.rows.len(),
        r.wall_s
    )
}

/// The presets' systems with the default controller beside their presets.
fn suite_presets(out: &mut impl Write, r: &SuiteReport) -> io::Result<()> {
    if r.presets.is_empty() {
        return Ok(());
    }
    writeln!(
        out,
        "\nPresets' systems with the default controller (PCTE / OTE NRMSE mean; goal: within {}× of the preset)",
        r.targets.preset_ratio_goal
    )?;
    writeln!(
        out,
        "{:8} {:>8}  {:>17}  {:>17}  {:>13}  {:>4}",
        "system", "γ̄_s/γ̄_c", "default PCTE/OTE", "preset PCTE/OTE", "ratio PCTE/OTE", "div"
    )?;
    for p in &r.presets {
        writeln!(
            out,
            "{:8} {:>8}  {:>8.4} {:>8.4}  {:>8.4} {:>8.4}  {:>6.2} {:>6.2}  {:>4}",
            p.scenario,
            format!("{}/{}", p.gamma_s, p.gamma_c),
            p.default.pcte.nrmse.mean,
            p.default.ote.nrmse.mean,
            p.preset.pcte.nrmse.mean,
            p.preset.ote.nrmse.mean,
            p.pcte_nrmse_ratio,
            p.ote_nrmse_ratio,
            p.default.diverged
        )?;
    }
    Ok(())
}

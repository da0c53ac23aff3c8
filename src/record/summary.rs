//! The texts a run's recording shows in its summary panel and event log, as
//! Markdown: the run's spec at its start, and at its end the outcome, the
//! final metrics (a synchronous machine's in its own terms), the loop's
//! statistics and what the links did.

use crate::run::LoopStats;
use crate::sim::{LinksStats, RunMetrics};

use super::{RecordingMeta, RunEnd};

/// What the recorder itself took in and refused, for the end's text.
#[derive(Debug, Clone, Copy)]
pub(super) struct Recorded {
    pub(super) truth_steps: u64,
    pub(super) controller_steps: u64,
    pub(super) bad_payloads: u64,
}

/// The run's spec, and what it resolved to when known.
pub(super) fn spec_text(meta: &RecordingMeta) -> String {
    let mut spec = format!(
        "# Run `{}`: {}\n\n{} steps of {} s.\n\n```json\n{}\n```\n",
        meta.run, meta.scenario, meta.total_steps, meta.dt_s, meta.spec_json
    );
    if !meta.resolved_json.is_empty() {
        spec.push_str(&format!(
            "\n## Resolved\n\nStep, initial state, reference, machine and the exact \
             controller the run used.\n\n```json\n{}\n```\n",
            meta.resolved_json
        ));
    }
    spec
}

/// How the run ended, then its metrics, loop statistics and links when
/// known, then the spec's text.
pub(super) fn end_text(meta: &RecordingMeta, end: &RunEnd, recorded: Recorded) -> String {
    let mut text = format!(
        "# Run `{}`: {} — {}\n\n",
        meta.run, meta.scenario, end.outcome
    );
    if let Some(reason) = &end.reason {
        text += &format!("**Reason:** {reason}\n\n");
    }
    text += &format!(
        "{} of {} steps (Δt = {} s); {} recorded from the plant, {} from the controller; {} samples refused by the recorder.\n\n",
        end.steps,
        meta.total_steps,
        meta.dt_s,
        recorded.truth_steps,
        recorded.controller_steps,
        recorded.bad_payloads
    );
    if let Some(m) = &end.metrics {
        text += &metrics_text(m);
    }
    if let Some(s) = &end.stats {
        text += &stats_text(s);
    }
    if let Some(links) = &end.links {
        text += &links_text(links);
    }
    // The spec stays readable at the end, which replaces the start's text.
    text + "\n---\n\n" + &spec_text(meta)
}

/// The tracking errors' table, the settle time and the identifier's
/// alignment; a synchronous machine's own terms instead of the tracking errors.
fn metrics_text(m: &RunMetrics) -> String {
    if let Some(v) = &m.vsm {
        return vsm_text(v, m.alignment);
    }
    let t = &m.tracking;
    let mut text = String::from("| metric | NRMSE | PCC |\n|---|---|---|\n");
    text += &format!("| OTE | {:.5} | {:.5} |\n", t.ote.nrmse, t.ote.pcc);
    text += &format!("| PCTE | {:.5} | {:.5} |\n\n", t.pcte.nrmse, t.pcte.pcc);
    text += &format!(
        "Settle time: {}. Identifier alignment: {}.\n\n",
        t.settle_s.map_or("never".into(), |s| format!("{s:.3} s")),
        m.alignment.map_or("n/a".into(), |a| format!("{a:.4}"))
    );
    text
}

/// A synchronous machine's frequency and angle (the last quarter is the
/// run's last quarter of samples; RoCoF the change over 100 ms windows).
fn vsm_text(v: &crate::metrics::VsmCase, alignment: Option<f64>) -> String {
    let mut text = String::from("| machine | over the run | last quarter |\n|---|---|---|\n");
    text += &format!(
        "| frequency error \\|ω − ω₀\\| (Hz) | {:.4} | {:.4} |\n",
        v.max_dev_hz, v.final_dev_hz
    );
    text += &format!(
        "| angle error \\|δ − δ_d\\| (rad) | {:.4} | {:.4} |\n\n",
        v.angle_err_max_rad, v.angle_err_final_rad
    );
    text += &format!(
        "RoCoF max {:.3} Hz/s (over {} ms windows). In band ±{} Hz: {:.1} % of the run, for good from {}. {}. Identifier alignment: {}.\n\n",
        v.rocof_max_hz_s,
        crate::metrics::ROCOF_WINDOW_S * 1000.0,
        crate::metrics::VSM_BAND_HZ,
        100.0 * v.in_band_share,
        v.settle_s.map_or("never".into(), |s| format!("{s:.3} s")),
        if v.lost_sync {
            "**Lost synchronism** (a pole slip, |δ − δ_d| > π, or the run ended early)"
        } else {
            "In synchronism"
        },
        alignment.map_or("n/a".into(), |a| format!("{a:.4}"))
    );
    text
}

/// The loop's missing commands, deadline misses, bad payloads and latency.
fn stats_text(s: &LoopStats) -> String {
    format!(
        "Commands missing: {} (longest run {}), deadline misses: {}, bad payloads: {}, latency p50/p99: {} / {} µs.\n",
        s.commands_missing,
        s.max_consecutive_missing,
        s.deadline_misses,
        s.bad_payloads,
        s.latency_p50_us.map_or("n/a".into(), |v| format!("{v:.0}")),
        s.latency_p99_us.map_or("n/a".into(), |v| format!("{v:.0}")),
    )
}

/// What each link sent, lost, delayed and reordered.
fn links_text(links: &LinksStats) -> String {
    let mut text = String::from("\n| link | sent | lost | mean burst | late | out of order | stale | mean delay (steps) |\n|---|---|---|---|---|---|---|---|\n");
    for (name, l) in [("sensor", &links.sensor), ("actuator", &links.actuator)] {
        text += &format!(
            "| {name} | {} | {} | {:.2} | {} | {} | {} | {:.2} |\n",
            l.sent,
            l.lost,
            l.mean_burst_length,
            l.late,
            l.out_of_order,
            l.stale,
            l.mean_delay_steps
        );
    }
    text
}

/// The event log's last line: the run's outcome, its steps and the reason.
pub(super) fn end_event_text(meta: &RecordingMeta, end: &RunEnd) -> String {
    format!(
        "run {} {} after {} steps{}",
        meta.run,
        end.outcome,
        end.steps,
        end.reason
            .as_deref()
            .map(|r| format!(": {r}"))
            .unwrap_or_default()
    )
}

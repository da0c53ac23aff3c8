//! The texts a run's recording shows in its summary panel and event log, as
//! Markdown: the run's spec at its start, and at its end the outcome, the
//! final metrics, the loop's statistics and what the links did.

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

/// How the run ended, then its metrics, loop statistics and links when known.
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
    text
}

/// The tracking errors' table, the settle time and the identifier's alignment.
fn metrics_text(m: &RunMetrics) -> String {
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

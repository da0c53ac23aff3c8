//! The sweep recorder hookup: a sweep's Rerun recording (each ended run's
//! metrics, a line per controller in a sweep of controllers, then the
//! aggregated table as markdown), written as the sweep runs. A sweep that
//! cannot be recorded still runs; the failure is logged.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;

use crate::control::ControllerKind;
use crate::observe::lock;
use crate::record::SweepRecorder;
use crate::sweep::{SweepRun, SweepSpec, TableRow};

/// The recording of one sweep while it runs (none when it has no folder or
/// the recorder could not start).
pub(super) struct SweepRecording {
    sweep_id: String,
    /// Whether the sweep runs more than AIC: then each run's metrics go
    /// under its controller's name (AIC's too), a line per controller.
    per_controller: bool,
    recorder: Mutex<Option<SweepRecorder>>,
}

impl SweepRecording {
    /// The recording of sweep `sweep_id` of `spec` at `path` (`None`: not recorded).
    pub(super) fn create(path: Option<&Path>, sweep_id: &str, spec: &SweepSpec) -> Self {
        let recorder = path.and_then(|path| {
            SweepRecorder::create(
                path,
                sweep_id,
                &serde_json::to_string_pretty(spec).unwrap_or_default(),
            )
            .map_err(|e| tracing::warn!(sweep = %sweep_id, error = %e, "cannot record the sweep"))
            .ok()
        });
        Self {
            sweep_id: sweep_id.to_string(),
            per_controller: spec.compares_controllers(),
            recorder: Mutex::new(recorder),
        }
    }

    /// Records the ended run `r`, the `i`-th of the grid.
    pub(super) fn run(&self, i: usize, r: &SweepRun) {
        if let Some(rec) = lock(&self.recorder).as_mut() {
            let controller = self.per_controller.then(|| r.controller.name());
            let label = r.label();
            if let Err(e) = rec.run_of(i, &r.scenario, controller, &label, r.metrics.as_ref()) {
                tracing::warn!(error = %e, "recording a sweep run");
            }
        }
    }

    /// Closes the recording with the sweep's `table`; its path, once written.
    pub(super) fn finish(&self, table: &BTreeMap<String, Vec<TableRow>>) -> Option<String> {
        let sweep_id = &self.sweep_id;
        lock(&self.recorder)
            .take()
            .map(|r| r.finish(&table_markdown(sweep_id, table)))
            .and_then(|written| match written {
                Ok(path) => Some(path.display().to_string()),
                Err(e) => {
                    tracing::warn!(sweep = %sweep_id, error = %e, "finishing the sweep recording");
                    None
                }
            })
    }
}

/// The aggregated table as markdown, for the sweep recording's text panel;
/// a controller column when some row is not AIC's.
fn table_markdown(id: &str, table: &BTreeMap<String, Vec<TableRow>>) -> String {
    let per_controller = table
        .values()
        .flatten()
        .any(|r| r.controller != ControllerKind::Aic);
    let (head, rule) = match per_controller {
        true => ("| controller ", "|---"),
        false => ("", ""),
    };
    let mut md = format!("# Sweep `{id}`\n\n");
    for (system, rows) in table {
        md += &format!("## {}\n\n| network {head}| γ̄_s | γ̄_c | OTE NRMSE mean | OTE PCC mean | PCTE NRMSE mean | PCTE PCC mean | settle s mean | diverged |\n|---{rule}|---|---|---|---|---|---|---|---|\n", system.to_uppercase());
        for r in rows {
            let controller = match per_controller {
                true => format!("| {} ", r.controller),
                false => String::new(),
            };
            md += &format!(
                "| {} {controller}| {} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.3} | {} |\n",
                r.network.as_deref().unwrap_or("bernoulli"),
                r.gamma_s,
                r.gamma_c,
                r.ote.nrmse.mean,
                r.ote.pcc.mean,
                r.pcte.nrmse.mean,
                r.pcte.pcc.mean,
                r.settle_s.mean,
                r.diverged
            );
        }
        md += "\n";
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(controller: ControllerKind) -> TableRow {
        let mut row = crate::sweep::aggregate_metrics(0.8, 0.7, &[], 1.0);
        row.controller = controller;
        row
    }

    /// A sweep of AIC alone keeps the table text it had; a sweep of
    /// controllers names each row's.
    #[test]
    fn the_table_text_names_the_controller_only_in_a_sweep_of_controllers() {
        let aic = BTreeMap::from([("simo".to_string(), vec![row(ControllerKind::Aic)])]);
        let md = table_markdown("s", &aic);
        assert!(md.contains("| network | γ̄_s | γ̄_c |"), "{md}");
        assert!(md.contains("\n| bernoulli | 0.8 | 0.7 |"), "{md}");
        assert!(!md.contains("controller"), "{md}");
        let both = BTreeMap::from([(
            "simo".to_string(),
            vec![row(ControllerKind::Aic), row(ControllerKind::LqrKf)],
        )]);
        let md = table_markdown("s", &both);
        assert!(md.contains("| network | controller | γ̄_s |"), "{md}");
        assert!(
            md.contains("|---|---|---|---|---|---|---|---|---|---|\n"),
            "{md}"
        );
        assert!(md.contains("\n| bernoulli | aic | 0.8 |"), "{md}");
        assert!(md.contains("\n| bernoulli | lqr_kf | 0.8 |"), "{md}");
    }

    /// Each controller's metrics lie under the system's panel origin, a
    /// line each.
    #[test]
    fn a_controllers_metrics_lie_under_the_systems_panel() {
        let names = crate::record::SweepEntityNames;
        let origin = names.metric("simo", "pcte_nrmse");
        assert_eq!(
            names.controller_metric("simo", "pid", "pcte_nrmse"),
            format!("{origin}/pid")
        );
    }
}

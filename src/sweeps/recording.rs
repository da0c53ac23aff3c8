//! The sweep recorder hookup: a sweep's Rerun recording (each ended run's
//! metrics, then the aggregated table as markdown), written as the sweep
//! runs. A sweep that cannot be recorded still runs; the failure is logged.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;

use crate::observe::lock;
use crate::record::SweepRecorder;
use crate::sweep::{SweepRun, SweepSpec, TableRow};

/// The recording of one sweep while it runs (none when it has no folder or
/// the recorder could not start).
pub(super) struct SweepRecording {
    sweep_id: String,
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
            recorder: Mutex::new(recorder),
        }
    }

    /// Records the ended run `r`, the `i`-th of the grid.
    pub(super) fn run(&self, i: usize, r: &SweepRun) {
        if let Some(rec) = lock(&self.recorder).as_mut() {
            if let Err(e) = rec.run(i, &r.scenario, &r.label(), r.metrics.as_ref()) {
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

/// The aggregated table as markdown, for the sweep recording's text panel.
fn table_markdown(id: &str, table: &BTreeMap<String, Vec<TableRow>>) -> String {
    let mut md = format!("# Sweep `{id}`\n\n");
    for (system, rows) in table {
        md += &format!("## {}\n\n| network | γ̄_s | γ̄_c | OTE NRMSE mean | OTE PCC mean | PCTE NRMSE mean | PCTE PCC mean | settle s mean | diverged |\n|---|---|---|---|---|---|---|---|---|\n", system.to_uppercase());
        for r in rows {
            md += &format!(
                "| {} | {} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.3} | {} |\n",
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

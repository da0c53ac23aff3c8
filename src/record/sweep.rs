//! The sweep recorder ([`SweepRecorder`]): one recording per sweep, each
//! run's final metrics against its index in the grid (a line per system, or
//! per system and controller in a sweep of controllers) and the aggregated
//! table at the end.

use std::path::{Path, PathBuf};

use rerun::{Scalars, TextDocument, TextLog};

use crate::sim::RunMetrics;

use super::writer::RrdWriter;
use super::{dashboard, metric_scalars, open_rrd, write_blueprint, RecordError, SweepEntityNames};

/// The recording of a sweep: each run's final metrics against the run's index
/// in the grid (timeline `run`), and the aggregated table as text at the end,
/// laid out by [`dashboard::sweep_dashboard`].
pub struct SweepRecorder {
    rec: RrdWriter,
    path: PathBuf,
    /// The index of the last run logged: the table's place on the timeline.
    last_index: i64,
}

/// The point of run `index` on a sweep's `run` timeline.
fn at_run(index: i64) -> rerun::TimePoint {
    let mut at = rerun::TimePoint::default();
    at.insert_cell("run", rerun::TimeCell::from_sequence(index));
    at
}

impl SweepRecorder {
    pub fn create(path: &Path, sweep_id: &str, spec_json: &str) -> Result<Self, RecordError> {
        let dashboard = dashboard::sweep_dashboard();
        let mut rec = open_rrd(path, &dashboard.application_id, sweep_id)?;
        write_blueprint(&mut rec, &dashboard)?;
        rec.log_static(
            &SweepEntityNames.table(),
            &TextDocument::from_markdown(format!(
                "# Sweep `{sweep_id}`\n\nRunning.\n\n```json\n{spec_json}\n```\n"
            )),
        )?;
        Ok(Self {
            rec,
            path: path.to_path_buf(),
            last_index: 0,
        })
    }

    /// Logs one ended run of the grid.
    pub fn run(
        &mut self,
        index: usize,
        scenario: &str,
        label: &str,
        metrics: Option<&RunMetrics>,
    ) -> Result<(), RecordError> {
        self.run_of(index, scenario, None, label, metrics)
    }

    /// Logs one ended run of the grid, in a sweep of controllers under its
    /// `controller`'s name: one line per controller in each system's panel.
    pub fn run_of(
        &mut self,
        index: usize,
        scenario: &str,
        controller: Option<&str>,
        label: &str,
        metrics: Option<&RunMetrics>,
    ) -> Result<(), RecordError> {
        self.last_index = self.last_index.max(index as i64);
        let at = at_run(index as i64);
        if let Some(m) = metrics {
            for (name, v) in metric_scalars(m) {
                let entity = match controller {
                    Some(c) => SweepEntityNames.controller_metric(scenario, c, name),
                    None => SweepEntityNames.metric(scenario, name),
                };
                self.rec.log(&entity, &at, &Scalars::single(v))?;
            }
        }
        self.rec.log(
            &SweepEntityNames.events(),
            &at,
            &TextLog::new(format!("run {index}: {label}")).with_level("INFO"),
        )
    }

    /// Writes the table text, closes the file and moves it to its name.
    pub fn finish(mut self, table_markdown: &str) -> Result<PathBuf, RecordError> {
        self.rec.log(
            &SweepEntityNames.table(),
            &at_run(self.last_index),
            &TextDocument::from_markdown(table_markdown.to_string()),
        )?;
        self.rec.close(&self.path)
    }
}

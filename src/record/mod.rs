//! Rerun recordings of runs: every signal of every step, with the scenario's
//! dashboard embedded as the default blueprint. This module is the only place
//! that calls the Rerun API.
//!
//! A [`Recorder`] takes per-step records of the plant side ([`TruthSample`])
//! and of the controller side ([`Telemetry`]) in any interleaving and
//! buffers them as one struct component of one entity,
//! [`dashboard::STEP_COMPONENT`] of [`dashboard::SIGNALS`]: a row per step,
//! a field per signal (the plant's, the controller's, the present-state
//! estimate, `cos(ĝ, g)` and the link events, an event null at the steps it
//! did not happen). Every [`CHUNK_STEPS`] steps the oldest
//! rows go out as one Rerun chunk, never one log call per scalar nor a
//! chunk per side: one set of row ids and time columns for every signal of
//! a step. The error plane's end points and the value surface's snapshots
//! are gathered into chunks of their own. Chunks are encoded and appended to the file by the thread that
//! owns the recorder ([`writer`]: no `RecordingStream`). The file is written
//! as `….rrd.part` and renamed when [`Recorder::finish`] has closed it, so a
//! `recording.rrd` on disk is always complete; a stopped, failed or diverged
//! run finishes its file up to its last step like a finished one.
//!
//! Timelines: `step` (sequence) and `sim_time` (duration, `k Δt`).
//!
//! [`service`] is the recorder as an observer of the controller service (it
//! is told every step of a bus run, and records on a thread of its own); the
//! in-process `aic simulate --record` feeds the same recorder through
//! [`SimRecorder`], a [`crate::sim::StepObserver`] that copies each step for
//! a recorder thread ([`inprocess`]).
//!
//! The parts, a file each: the run recorder (`recorder.rs`), the signals'
//! layout (`signals.rs`) and the table they are buffered in
//! (`step_table.rs`), the summary's texts (`summary.rs`), the sweep recorder
//! (`sweep.rs`), blueprints (`blueprint.rs`), the file writer (`writer.rs`),
//! the error type (`error.rs`) and the dashboards ([`dashboard`]).

mod blueprint;
pub mod dashboard;
mod error;
mod inprocess;
mod recorder;
pub mod service;
mod signals;
mod step_table;
mod summary;
mod sweep;
mod writer;

use crate::run::{LoopStats, Outcome};
use crate::sim::RunMetrics;
pub(crate) use blueprint::blueprint_file_bytes;
use blueprint::write_blueprint;
pub use dashboard::{Dashboard, EntityNames, SeriesId, SweepEntityNames};
pub use error::RecordError;
pub use inprocess::{SimRecorder, SimRecording};
pub use recorder::Recorder;
pub use step_table::write_floor;
pub use sweep::SweepRecorder;
pub(crate) use writer::write_atomically;
use writer::{app_id, open_rrd};

/// Steps buffered before they go out as one chunk per entity. Measured
/// against 2048 and 4096: about as fast to write, and the smallest file —
/// LZ4 finds each component's offsets (0, 1, 2, …, the same in every
/// column) again within a chunk of 1000 rows, not in longer ones.
pub const CHUNK_STEPS: usize = 1000;
/// Steps per strip of the error-plane path.
pub const PATH_STEPS: usize = 1000;
/// Snapshots of the value surface over a run.
pub const VALUE_SURFACE_SNAPSHOTS: u64 = 20;

/// Distinct, readable colours for up to eight series.
const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// What a recording is of.
#[derive(Debug, Clone)]
pub struct RecordingMeta {
    pub run: String,
    pub scenario: String,
    pub n_x: usize,
    pub n_u: usize,
    pub dt_s: f64,
    pub total_steps: u64,
    /// The run spec as JSON, shown in the summary panel.
    pub spec_json: String,
    /// What the spec resolved to ([`crate::scenario::ResolvedValues`]) as
    /// JSON, shown below the spec; empty to leave it out.
    pub resolved_json: String,
    /// The run's controller: the dashboard shows what it has (a law that
    /// does not learn has no learning tab and no value surface).
    pub kind: crate::control::KindName,
}

/// The plant side of one step: the shared per-step record of the loop.
pub type TruthSample<'a> = crate::sim::TruthView<'a>;

/// How a run ended, for the last entries of its recording.
#[derive(Debug, Clone)]
pub struct RunEnd {
    pub outcome: Outcome,
    pub reason: Option<String>,
    pub steps: u64,
    pub metrics: Option<RunMetrics>,
    pub stats: Option<LoopStats>,
    /// What the links did, when known.
    pub links: Option<crate::sim::LinksStats>,
}

/// The final metrics every recording shows as scalars, by entity name (the
/// sweep dashboard draws one panel each); a run's summary adds the
/// identifier alignment.
pub const METRIC_NAMES: [&str; 5] = ["ote_nrmse", "ote_pcc", "pcte_nrmse", "pcte_pcc", "settle_s"];

/// [`METRIC_NAMES`] with their values; the settle time only when the run settled.
fn metric_scalars(m: &RunMetrics) -> impl Iterator<Item = (&'static str, f64)> {
    let t = &m.tracking;
    let values = [
        Some(t.ote.nrmse),
        Some(t.ote.pcc),
        Some(t.pcte.nrmse),
        Some(t.pcte.pcc),
        t.settle_s,
    ];
    METRIC_NAMES
        .into_iter()
        .zip(values)
        .filter_map(|(name, v)| v.map(|v| (name, v)))
}

/// The final metrics a synchronous machine's recording shows instead of
/// [`METRIC_NAMES`] (its reference is constant: NRMSE and PCC say nothing).
pub const VSM_METRIC_NAMES: [&str; 8] = [
    "freq_err_max_hz",
    "freq_err_last_quarter_hz",
    "rocof_max_hz_s",
    "in_band_share",
    "angle_err_max_rad",
    "angle_err_last_quarter_rad",
    "lost_sync",
    "settle_s",
];

/// The final metrics of one run's recording: a synchronous machine's own
/// terms ([`VSM_METRIC_NAMES`]), else the tracking ones.
fn run_metric_scalars(m: &RunMetrics) -> Vec<(&'static str, f64)> {
    let Some(v) = &m.vsm else {
        return metric_scalars(m).collect();
    };
    let values = [
        Some(v.max_dev_hz),
        Some(v.final_dev_hz),
        Some(v.rocof_max_hz_s),
        Some(v.in_band_share),
        Some(v.angle_err_max_rad),
        Some(v.angle_err_final_rad),
        Some(if v.lost_sync { 1.0 } else { 0.0 }),
        v.settle_s,
    ];
    VSM_METRIC_NAMES
        .into_iter()
        .zip(values)
        .filter_map(|(name, v)| v.map(|v| (name, v)))
        .collect()
}

#[cfg(test)]
mod tests;

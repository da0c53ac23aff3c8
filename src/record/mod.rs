//! Rerun recordings of runs: every signal of every step, with the scenario's
//! dashboard embedded as the default blueprint. This module is the only place
//! that calls the Rerun API.
//!
//! A [`Recorder`] takes per-step records of the plant side ([`TruthSample`])
//! and of the controller side ([`ControllerSample`]) in any interleaving, buffers
//! them in columns and writes one Rerun chunk per entity every [`CHUNK_STEPS`]
//! steps (`send_columns`), never one log call per scalar. The file is written
//! as `….rrd.part` and renamed when [`Recorder::finish`] has closed it, so a
//! `recording.rrd` on disk is always complete; a stopped, failed or diverged
//! run finishes its file up to its last step like a finished one.
//!
//! Timelines: `step` (sequence) and `sim_time` (duration, `k Δt`).
//!
//! [`service`] subscribes to a run's bus keys and feeds a recorder; the
//! in-process `aic simulate --record` feeds the same recorder through
//! [`SimRecorder`], a [`crate::sim::StepObserver`].

pub mod dashboard;
pub mod service;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use rerun::{
    LineStrips2D, Mesh3D, Points2D, RecordingStream, Scalars, SeriesLines, SeriesPoints,
    TextDocument, TextLog, TimeColumn,
};

use crate::aic::Telemetry;
use crate::run::{LoopStats, Outcome};
use crate::sim::RunMetrics;
pub use dashboard::{Dashboard, EntityNames};

/// Steps buffered before they go out as one chunk per entity.
pub const CHUNK_STEPS: usize = 1000;
/// Snapshots of the value surface over a run.
pub const VALUE_SURFACE_SNAPSHOTS: u64 = 20;
/// Grid points per side of the value surface.
const SURFACE_GRID: usize = 21;

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("rerun: {0}")]
    Rerun(String),
}

impl RecordError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    fn rerun(e: impl std::fmt::Display) -> Self {
        Self::Rerun(e.to_string())
    }
}

/// Writes a file through a temporary sibling and a rename: readers see the old
/// file or the new one, never half of one.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), RecordError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| RecordError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| RecordError::io(path, e))
}

/// Every blueprint here is shown at once and kept as its application's default.
const AS_DEFAULT: rerun::blueprint::BlueprintActivation = rerun::blueprint::BlueprintActivation {
    make_active: true,
    make_default: true,
};

fn app_id(id: &str) -> Result<rerun::external::re_log_types::ApplicationId, RecordError> {
    rerun::external::re_log_types::ApplicationId::try_new(id).map_err(RecordError::rerun)
}

/// Opens `path.rrd.part` for writing a recording whose default blueprint is
/// `dashboard`'s; [`close_rrd`] moves it to `path` once complete.
fn open_rrd(
    path: &Path,
    dashboard: &Dashboard,
    recording_id: &str,
) -> Result<(RecordingStream, PathBuf), RecordError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
    }
    let part_path = path.with_extension("rrd.part");
    let rec = rerun::RecordingStreamBuilder::new(app_id(&dashboard.application_id)?)
        .recording_id(recording_id)
        .save(&part_path)
        .map_err(RecordError::rerun)?;
    dashboard
        .blueprint()
        .send(&rec, AS_DEFAULT)
        .map_err(RecordError::rerun)?;
    Ok((rec, part_path))
}

/// Flushes and closes a recording opened by [`open_rrd`] and gives it its name.
fn close_rrd(rec: RecordingStream, part_path: &Path, path: &Path) -> Result<PathBuf, RecordError> {
    rec.flush_blocking().map_err(RecordError::rerun)?;
    // Dropping the last handle closes the sink, which writes the footer.
    drop(rec);
    std::fs::rename(part_path, path).map_err(|e| RecordError::io(path, e))?;
    Ok(path.to_path_buf())
}

/// A blueprint as the bytes of an `.rbl` file: the blueprint store alone,
/// marked as the application's default.
pub(crate) fn blueprint_file_bytes(
    application_id: &str,
    blueprint: &rerun::blueprint::Blueprint,
) -> Result<Vec<u8>, RecordError> {
    use rerun::external::re_log_encoding::Encoder;
    let (carrier, storage) = rerun::RecordingStreamBuilder::new(app_id(application_id)?)
        .blueprint()
        .memory()
        .map_err(RecordError::rerun)?;
    let carrier_store = carrier.store_info().map(|i| i.store_id);
    blueprint
        .send(&carrier, AS_DEFAULT)
        .map_err(RecordError::rerun)?;
    // The carrier stream announces an empty store of its own: leave it out.
    let messages: Vec<_> = storage
        .take()
        .into_iter()
        .filter(|m| Some(m.store_id()) != carrier_store.as_ref())
        .collect();
    Encoder::encode(messages.into_iter().map(Ok)).map_err(RecordError::rerun)
}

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
}

/// Scalar columns that share their steps (one chunk per entity on flush).
#[derive(Debug, Default)]
struct ColumnGroup {
    steps: Vec<i64>,
    times_s: Vec<f64>,
    entities: Vec<(String, Vec<f64>)>,
}

impl ColumnGroup {
    fn new(entities: impl IntoIterator<Item = String>) -> Self {
        Self {
            steps: Vec::with_capacity(CHUNK_STEPS),
            times_s: Vec::with_capacity(CHUNK_STEPS),
            entities: entities
                .into_iter()
                .map(|e| (e, Vec::with_capacity(CHUNK_STEPS)))
                .collect(),
        }
    }
    fn push_time(&mut self, step: u64, t_s: f64) {
        self.steps.push(step as i64);
        self.times_s.push(t_s);
    }
    fn len(&self) -> usize {
        self.steps.len()
    }
    fn flush(&mut self, rec: &RecordingStream) -> Result<(), RecordError> {
        if self.steps.is_empty() {
            return Ok(());
        }
        let step_col = TimeColumn::new_sequence("step", self.steps.drain(..));
        let time_col = TimeColumn::new_duration_secs("sim_time", self.times_s.drain(..));
        for (entity, values) in &mut self.entities {
            if values.is_empty() {
                continue;
            }
            let columns = Scalars::new(values.drain(..))
                .columns_of_unit_batches()
                .map_err(RecordError::rerun)?;
            rec.send_columns(
                entity.as_str(),
                [step_col.clone(), time_col.clone()],
                columns,
            )
            .map_err(RecordError::rerun)?;
        }
        Ok(())
    }
}

/// Sparse events (a dropout at some steps): one scalar entity each.
#[derive(Debug)]
struct EventColumn {
    entity: String,
    level: f64,
    steps: Vec<i64>,
    times_s: Vec<f64>,
}

impl EventColumn {
    fn new(entity: &str, level: f64) -> Self {
        Self {
            entity: entity.into(),
            level,
            steps: Vec::new(),
            times_s: Vec::new(),
        }
    }
    fn push(&mut self, step: u64, t_s: f64) {
        self.steps.push(step as i64);
        self.times_s.push(t_s);
    }
    fn flush(&mut self, rec: &RecordingStream) -> Result<(), RecordError> {
        if self.steps.is_empty() {
            return Ok(());
        }
        let n = self.steps.len();
        let columns = Scalars::new(std::iter::repeat_n(self.level, n))
            .columns_of_unit_batches()
            .map_err(RecordError::rerun)?;
        rec.send_columns(
            self.entity.as_str(),
            [
                TimeColumn::new_sequence("step", self.steps.drain(..)),
                TimeColumn::new_duration_secs("sim_time", self.times_s.drain(..)),
            ],
            columns,
        )
        .map_err(RecordError::rerun)
    }
}

/// A recording being written.
pub struct Recorder {
    rec: RecordingStream,
    names: EntityNames,
    meta: RecordingMeta,
    part_path: PathBuf,
    path: PathBuf,
    truth: ColumnGroup,
    controller: ColumnGroup,
    alignment: ColumnGroup,
    events: [EventColumn; 4],
    /// `g` of truth steps not yet matched with a controller step, and vice versa.
    g_pending: VecDeque<(u64, Vec<f64>)>,
    g_hat_pending: VecDeque<(u64, Vec<f64>)>,
    /// The error-plane path of the current chunk, `(e₁, e₂)`.
    path_segment: Vec<[f32; 2]>,
    path_segment_index: u64,
    /// The largest |e_i| seen, which scales the value surface.
    error_extent: f64,
    surface_every: u64,
    last_truth_step: Option<u64>,
    last_controller_step: Option<u64>,
    truth_steps: u64,
    controller_steps: u64,
}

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

impl Recorder {
    /// Starts a recording at `path` (written as `path.part` until finished).
    pub fn create(path: &Path, meta: RecordingMeta) -> Result<Self, RecordError> {
        let names = EntityNames::new(&meta.scenario, meta.n_x, meta.n_u);
        let (rec, part_path) = open_rrd(path, &names.dashboard(), &meta.run)?;
        let (n_x, n_u) = (meta.n_x, meta.n_u);
        let mut truth_entities = Vec::new();
        for i in 0..n_x {
            truth_entities.push(format!("{}/actual", names.tracking(i)));
            truth_entities.push(format!("{}/reference", names.tracking(i)));
            truth_entities.push(names.error(i));
        }
        for j in 0..n_u {
            truth_entities.push(format!("{}/applied", names.control(j)));
        }
        let mut controller_entities = Vec::new();
        for i in 0..n_x {
            controller_entities.push(format!("{}/controller_view", names.tracking(i)));
            controller_entities.push(names.identifier_error(i));
        }
        for j in 0..n_u {
            controller_entities.push(format!("{}/computed", names.control(j)));
        }
        controller_entities.extend(
            [
                "critic/td_error",
                "critic/value",
                "actor/objective",
                "actor/gradient_mean",
            ]
            .map(String::from),
        );
        for k in 0..names.critic_weights.len() {
            controller_entities.push(names.critic_weight(k));
        }
        let surface_every = (meta.total_steps / VALUE_SURFACE_SNAPSHOTS).max(1);
        let mut recorder = Self {
            rec,
            meta,
            part_path,
            path: path.to_path_buf(),
            truth: ColumnGroup::new(truth_entities),
            controller: ColumnGroup::new(controller_entities),
            alignment: ColumnGroup::new(["identifier/alignment".to_string()]),
            events: [
                EventColumn::new("links/sensor_dropped", 1.0),
                EventColumn::new("links/actuator_dropped", 2.0),
                EventColumn::new("links/command_missing", 3.0),
                EventColumn::new("links/state_estimated", 0.5),
            ],
            g_pending: VecDeque::new(),
            g_hat_pending: VecDeque::new(),
            path_segment: Vec::new(),
            path_segment_index: 0,
            error_extent: 0.0,
            surface_every,
            last_truth_step: None,
            last_controller_step: None,
            truth_steps: 0,
            controller_steps: 0,
            names,
        };
        recorder.log_styles()?;
        Ok(recorder)
    }

    pub fn names(&self) -> &EntityNames {
        &self.names
    }
    /// Steps recorded from the plant side so far.
    pub fn truth_steps(&self) -> u64 {
        self.truth_steps
    }
    /// Steps recorded from the controller side so far.
    pub fn controller_steps(&self) -> u64 {
        self.controller_steps
    }
    /// Where the finished file will be.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn lines(
        &self,
        entity: &str,
        name: &str,
        color: [u8; 3],
        width: f32,
    ) -> Result<(), RecordError> {
        self.rec
            .log_static(
                entity,
                &SeriesLines::new()
                    .with_names([name])
                    .with_colors([color])
                    .with_widths([width]),
            )
            .map_err(RecordError::rerun)
    }

    fn points(&self, entity: &str, name: &str, color: [u8; 3]) -> Result<(), RecordError> {
        self.rec
            .log_static(
                entity,
                &SeriesPoints::new()
                    .with_names([name])
                    .with_colors([color])
                    .with_marker_sizes([2.0]),
            )
            .map_err(RecordError::rerun)
    }

    /// Names and colours of every series, once, as static data.
    fn log_styles(&mut self) -> Result<(), RecordError> {
        let n = &self.names;
        let grey = [90, 90, 90];
        for i in 0..self.meta.n_x {
            let s = &n.states[i];
            let c = PALETTE[i % PALETTE.len()];
            self.lines(
                &format!("{}/actual", n.tracking(i)),
                &format!("{s} (plant)"),
                c,
                2.0,
            )?;
            self.lines(
                &format!("{}/reference", n.tracking(i)),
                &format!("{s}_d (reference)"),
                grey,
                1.5,
            )?;
            self.lines(
                &format!("{}/controller_view", n.tracking(i)),
                &format!("{s} as the controller saw it"),
                [c[0] / 2 + 100, c[1] / 2 + 100, c[2] / 2 + 100],
                1.0,
            )?;
            self.lines(&n.error(i), &format!("e_{s} = {s} − {s}_d"), c, 1.5)?;
            self.lines(&n.identifier_error(i), &format!("x̃_{s}"), c, 1.0)?;
        }
        for j in 0..self.meta.n_u {
            let u = &n.inputs[j];
            let c = PALETTE[(j + 3) % PALETTE.len()];
            self.lines(
                &format!("{}/computed", n.control(j)),
                &format!("{u} computed"),
                c,
                1.5,
            )?;
            self.lines(
                &format!("{}/applied", n.control(j)),
                &format!("{u} applied"),
                grey,
                1.0,
            )?;
        }
        self.points("links/sensor_dropped", "sensor sample lost", [214, 39, 40])?;
        self.points(
            "links/actuator_dropped",
            "command not applied",
            [255, 127, 14],
        )?;
        self.points(
            "links/command_missing",
            "command never arrived",
            [148, 103, 189],
        )?;
        self.points("links/state_estimated", "state estimated", [31, 119, 180])?;
        self.lines("critic/td_error", "δ", PALETTE[3], 1.0)?;
        self.lines("critic/value", "V̂(ê)", PALETTE[0], 1.5)?;
        self.lines("actor/objective", "J_a", PALETTE[4], 1.0)?;
        self.lines("actor/gradient_mean", "mean ∂J_a/∂W", PALETTE[5], 1.0)?;
        self.lines("identifier/alignment", "cos(ĝ, g)", PALETTE[2], 1.5)?;
        for k in 0..n.critic_weights.len() {
            let w = &n.critic_weights[k];
            self.lines(&n.critic_weight(k), w, PALETTE[k % PALETTE.len()], 1.5)?;
        }
        let spec = format!(
            "# Run `{}`: {}\n\n{} steps of {} s.\n\n```json\n{}\n```\n",
            self.meta.run,
            self.meta.scenario,
            self.meta.total_steps,
            self.meta.dt_s,
            self.meta.spec_json
        );
        self.rec
            .log_static("summary", &TextDocument::from_markdown(spec))
            .map_err(RecordError::rerun)?;
        self.rec
            .log_static(
                "error_plane/reference",
                &Points2D::new([[0.0f32, 0.0]])
                    .with_radii([0.004])
                    .with_colors([[0u8, 0, 0]])
                    .with_labels(["e = 0"]),
            )
            .map_err(RecordError::rerun)
    }

    /// Records the plant side of a step. Steps come in order; a repeated or
    /// older step is ignored.
    pub fn truth(&mut self, s: TruthSample<'_>) -> Result<(), RecordError> {
        if self.last_truth_step.is_some_and(|l| s.step <= l) {
            return Ok(());
        }
        self.last_truth_step = Some(s.step);
        self.truth_steps += 1;
        self.truth.push_time(s.step, s.t_s);
        let mut col = self.truth.entities.iter_mut();
        for i in 0..self.meta.n_x {
            col.next().expect("sized at creation").1.push(s.x[i]);
            col.next().expect("sized at creation").1.push(s.x_d[i]);
            col.next()
                .expect("sized at creation")
                .1
                .push(s.x[i] - s.x_d[i]);
        }
        for j in 0..self.meta.n_u {
            col.next()
                .expect("sized at creation")
                .1
                .push(s.u_applied[j]);
        }
        if s.sensor_dropped {
            self.events[0].push(s.step, s.t_s);
        }
        if s.actuator_dropped {
            self.events[1].push(s.step, s.t_s);
        }
        if s.command_missing {
            self.events[2].push(s.step, s.t_s);
        }
        if self.meta.n_x >= 2 {
            let e1 = s.x[0] - s.x_d[0];
            let e2 = s.x[1] - s.x_d[1];
            self.error_extent = self.error_extent.max(e1.abs()).max(e2.abs());
            self.path_segment.push([e1 as f32, e2 as f32]);
        }
        self.g_pending.push_back((s.step, s.g.to_vec()));
        self.match_alignment();
        if self.truth.len() >= CHUNK_STEPS {
            self.flush_truth()?;
        }
        Ok(())
    }

    /// Records the controller side of step `step` at `t_s`.
    pub fn controller(
        &mut self,
        step: u64,
        t_s: f64,
        s: &Telemetry<'_>,
    ) -> Result<(), RecordError> {
        if self.last_controller_step.is_some_and(|l| step <= l) {
            return Ok(());
        }
        self.last_controller_step = Some(step);
        self.controller_steps += 1;
        self.controller.push_time(step, t_s);
        let mut col = self.controller.entities.iter_mut();
        for i in 0..self.meta.n_x {
            col.next().expect("sized at creation").1.push(s.x_s[i]);
            col.next()
                .expect("sized at creation")
                .1
                .push(s.identifier_error[i]);
        }
        for j in 0..self.meta.n_u {
            col.next().expect("sized at creation").1.push(s.u[j]);
        }
        for v in [
            s.td_error,
            s.value,
            s.actor_objective,
            s.actor_gradient_mean,
        ] {
            col.next().expect("sized at creation").1.push(v);
        }
        for w in s.critic_weights {
            col.next().expect("sized at creation").1.push(*w);
        }
        if s.estimated {
            self.events[3].push(step, t_s);
        }
        self.g_hat_pending.push_back((step, s.g_hat.to_vec()));
        self.match_alignment();
        if step.is_multiple_of(self.surface_every) && self.meta.n_x >= 2 {
            self.value_surface(step, t_s, s.critic_weights)?;
        }
        if self.controller.len() >= CHUNK_STEPS {
            self.controller.flush(&self.rec)?;
            self.alignment.flush(&self.rec)?;
            self.events[3].flush(&self.rec)?;
        }
        Ok(())
    }

    /// Pairs `g` and `ĝ` of the same step into an alignment sample.
    fn match_alignment(&mut self) {
        while let (Some((sg, _)), Some((sh, _))) =
            (self.g_pending.front(), self.g_hat_pending.front())
        {
            match sg.cmp(sh) {
                std::cmp::Ordering::Less => {
                    self.g_pending.pop_front();
                }
                std::cmp::Ordering::Greater => {
                    self.g_hat_pending.pop_front();
                }
                std::cmp::Ordering::Equal => {
                    let (step, g) = self.g_pending.pop_front().expect("front exists");
                    let (_, g_hat) = self.g_hat_pending.pop_front().expect("front exists");
                    if let Some(cos) = crate::metrics::cosine(&g_hat, &g) {
                        self.alignment.push_time(step, step as f64 * self.meta.dt_s);
                        self.alignment.entities[0].1.push(cos);
                    }
                }
            }
        }
    }

    fn flush_truth(&mut self) -> Result<(), RecordError> {
        let last = self.truth.steps.last().copied();
        self.truth.flush(&self.rec)?;
        for e in &mut self.events[..3] {
            e.flush(&self.rec)?;
        }
        if let (Some(step), false) = (last, self.path_segment.is_empty()) {
            // One strip per chunk, each its own entity: scrubbing the time line
            // shows the path up to that chunk.
            self.rec.set_time_sequence("step", step);
            self.rec
                .set_duration_secs("sim_time", step as f64 * self.meta.dt_s);
            let segment = std::mem::take(&mut self.path_segment);
            let end = *segment.last().expect("not empty");
            self.rec
                .log(
                    format!("error_plane/path/{:05}", self.path_segment_index),
                    &LineStrips2D::new([segment.clone()])
                        .with_colors([PALETTE[0]])
                        .with_radii([0.002]),
                )
                .map_err(RecordError::rerun)?;
            self.rec
                .log(
                    "error_plane/now",
                    &Points2D::new([end])
                        .with_radii([0.006])
                        .with_colors([PALETTE[3]]),
                )
                .map_err(RecordError::rerun)?;
            self.path_segment_index += 1;
            // The next strip starts where this one ended: no gaps.
            self.path_segment.push(end);
        }
        Ok(())
    }

    /// `V̂(e) = Ŵ_c · Ψ(e)` over a grid of `(e₁, e₂)` (other errors zero), as a mesh.
    fn value_surface(&mut self, step: u64, t_s: f64, weights: &[f64]) -> Result<(), RecordError> {
        let n_x = self.meta.n_x;
        let extent = if self.error_extent > 0.0 {
            1.2 * self.error_extent
        } else {
            1.0
        };
        let mut e = vec![0.0; n_x];
        let mut positions = Vec::with_capacity(SURFACE_GRID * SURFACE_GRID);
        let mut values = Vec::with_capacity(SURFACE_GRID * SURFACE_GRID);
        for a in 0..SURFACE_GRID {
            for b in 0..SURFACE_GRID {
                e[0] = extent * (2.0 * a as f64 / (SURFACE_GRID - 1) as f64 - 1.0);
                e[1] = extent * (2.0 * b as f64 / (SURFACE_GRID - 1) as f64 - 1.0);
                let v = crate::aic::critic::quadratic_value(weights, &e);
                positions.push([e[0] as f32, e[1] as f32, v as f32]);
                values.push(v);
            }
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Ok(());
        }
        let (lo, hi) = values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                (l.min(*v), h.max(*v))
            });
        let colors: Vec<[u8; 3]> = values
            .iter()
            .map(|v| heat(if hi > lo { (v - lo) / (hi - lo) } else { 0.0 }))
            .collect();
        let mut triangles = Vec::with_capacity(2 * (SURFACE_GRID - 1) * (SURFACE_GRID - 1));
        let at = |a: usize, b: usize| (a * SURFACE_GRID + b) as u32;
        for a in 0..SURFACE_GRID - 1 {
            for b in 0..SURFACE_GRID - 1 {
                triangles.push([at(a, b), at(a + 1, b), at(a + 1, b + 1)]);
                triangles.push([at(a, b), at(a + 1, b + 1), at(a, b + 1)]);
            }
        }
        self.rec.set_time_sequence("step", step as i64);
        self.rec.set_duration_secs("sim_time", t_s);
        self.rec
            .log(
                "value_surface",
                &Mesh3D::new(positions)
                    .with_triangle_indices(triangles)
                    .with_vertex_colors(colors),
            )
            .map_err(RecordError::rerun)
    }

    /// Writes what is buffered, the run's end and final metrics, closes the
    /// file and moves it to its final name.
    pub fn finish(mut self, end: &RunEnd) -> Result<PathBuf, RecordError> {
        self.flush_truth()?;
        self.controller.flush(&self.rec)?;
        self.alignment.flush(&self.rec)?;
        self.events[3].flush(&self.rec)?;
        // At or after every event already logged, so that each entity stays in order.
        let last = self
            .last_truth_step
            .max(self.last_controller_step)
            .unwrap_or(0)
            .max(end.steps) as i64;
        self.rec.set_time_sequence("step", last);
        self.rec
            .set_duration_secs("sim_time", last as f64 * self.meta.dt_s);
        let mut text = format!(
            "# Run `{}`: {} — {}\n\n",
            self.meta.run, self.meta.scenario, end.outcome
        );
        if let Some(reason) = &end.reason {
            text += &format!("**Reason:** {reason}\n\n");
        }
        text += &format!(
            "{} of {} steps (Δt = {} s); {} recorded from the plant, {} from the controller.\n\n",
            end.steps,
            self.meta.total_steps,
            self.meta.dt_s,
            self.truth_steps,
            self.controller_steps
        );
        if let Some(m) = &end.metrics {
            let t = &m.tracking;
            text += "| metric | NRMSE | PCC |\n|---|---|---|\n";
            text += &format!("| OTE | {:.5} | {:.5} |\n", t.ote.nrmse, t.ote.pcc);
            text += &format!("| PCTE | {:.5} | {:.5} |\n\n", t.pcte.nrmse, t.pcte.pcc);
            text += &format!(
                "Settle time: {}. Identifier alignment: {}.\n\n",
                t.settle_s.map_or("never".into(), |s| format!("{s:.3} s")),
                m.alignment.map_or("n/a".into(), |a| format!("{a:.4}"))
            );
            let alignment = m.alignment.map(|a| ("alignment", a));
            for (name, v) in metric_scalars(m).chain(alignment) {
                let entity = format!("metrics/{name}");
                self.rec
                    .log(entity.as_str(), &Scalars::single(v))
                    .map_err(RecordError::rerun)?;
                self.points(&entity, name, PALETTE[0])?;
            }
        }
        if let Some(s) = &end.stats {
            text += &format!(
                "Commands missing: {} (longest run {}), deadline misses: {}, bad payloads: {}, latency p50/p99: {} / {} µs.\n",
                s.commands_missing,
                s.max_consecutive_missing,
                s.deadline_misses,
                s.bad_payloads,
                s.latency_p50_us.map_or("n/a".into(), |v| format!("{v:.0}")),
                s.latency_p99_us.map_or("n/a".into(), |v| format!("{v:.0}")),
            );
        }
        self.rec
            .log("summary", &TextDocument::from_markdown(text))
            .map_err(RecordError::rerun)?;
        let level = if end.outcome == Outcome::Finished {
            "INFO"
        } else {
            "WARN"
        };
        self.rec
            .log(
                "events",
                &TextLog::new(format!(
                    "run {} {} after {} steps{}",
                    self.meta.run,
                    end.outcome,
                    end.steps,
                    end.reason
                        .as_deref()
                        .map(|r| format!(": {r}"))
                        .unwrap_or_default()
                ))
                .with_level(level),
            )
            .map_err(RecordError::rerun)?;
        let Self {
            rec,
            part_path,
            path,
            ..
        } = self;
        close_rrd(rec, &part_path, &path)
    }

    /// Logs a status event (started, …) as a line of the event log.
    pub fn event(&mut self, step: u64, text: &str) -> Result<(), RecordError> {
        self.rec.set_time_sequence("step", step as i64);
        self.rec
            .set_duration_secs("sim_time", step as f64 * self.meta.dt_s);
        self.rec
            .log("events", &TextLog::new(text.to_string()).with_level("INFO"))
            .map_err(RecordError::rerun)
    }
}

/// The recording of a sweep: each run's final metrics against the run's index
/// in the grid (timeline `run`), and the aggregated table as text at the end,
/// laid out by [`dashboard::sweep_dashboard`].
pub struct SweepRecorder {
    rec: RecordingStream,
    part_path: PathBuf,
    path: PathBuf,
}

impl SweepRecorder {
    pub fn create(path: &Path, sweep_id: &str, spec_json: &str) -> Result<Self, RecordError> {
        let (rec, part_path) = open_rrd(path, &dashboard::sweep_dashboard(), sweep_id)?;
        rec.log_static(
            "table",
            &TextDocument::from_markdown(format!(
                "# Sweep `{sweep_id}`\n\nRunning.\n\n```json\n{spec_json}\n```\n"
            )),
        )
        .map_err(RecordError::rerun)?;
        Ok(Self {
            rec,
            part_path,
            path: path.to_path_buf(),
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
        self.rec.set_time_sequence("run", index as i64);
        if let Some(m) = metrics {
            for (name, v) in metric_scalars(m) {
                self.rec
                    .log(format!("sweep/{scenario}/{name}"), &Scalars::single(v))
                    .map_err(RecordError::rerun)?;
            }
        }
        self.rec
            .log(
                "events",
                &TextLog::new(format!("run {index}: {label}")).with_level("INFO"),
            )
            .map_err(RecordError::rerun)
    }

    /// Writes the table text, closes the file and moves it to its name.
    pub fn finish(self, table_markdown: &str) -> Result<PathBuf, RecordError> {
        self.rec
            .log(
                "table",
                &TextDocument::from_markdown(table_markdown.to_string()),
            )
            .map_err(RecordError::rerun)?;
        let Self {
            rec,
            part_path,
            path,
        } = self;
        close_rrd(rec, &part_path, &path)
    }
}

/// A blue → yellow colour ramp for `u ∈ [0, 1]`.
fn heat(u: f64) -> [u8; 3] {
    let u = u.clamp(0.0, 1.0);
    [
        (68.0 + u * (253.0 - 68.0)) as u8,
        (1.0 + u * (231.0 - 1.0)) as u8,
        (84.0 + u * (37.0 - 84.0)) as u8,
    ]
}

/// Records an in-process run: a [`crate::sim::StepObserver`] over a [`Recorder`].
/// The first error stops recording (the run goes on) and is kept for
/// [`SimRecorder::finish`].
pub struct SimRecorder {
    recorder: Recorder,
    error: Option<RecordError>,
}

impl SimRecorder {
    pub fn new(
        path: &Path,
        run: &crate::scenario::ResolvedRun,
        run_id: &str,
    ) -> Result<Self, RecordError> {
        let sc = &run.scenario;
        let meta = RecordingMeta {
            run: run_id.to_string(),
            scenario: run.spec.scenario.clone(),
            n_x: sc.x0.len(),
            n_u: run.controller.n_u,
            dt_s: sc.dt_s,
            total_steps: run.steps as u64,
            spec_json: serde_json::to_string_pretty(&run.spec).unwrap_or_default(),
        };
        Ok(Self {
            recorder: Recorder::create(path, meta)?,
            error: None,
        })
    }

    pub fn finish(self, result: &crate::sim::RunResult) -> Result<PathBuf, RecordError> {
        if let Some(e) = self.error {
            return Err(e);
        }
        self.recorder.finish(&RunEnd {
            outcome: result.ending.outcome,
            reason: result.ending.reason.clone(),
            steps: result.trajectory.steps() as u64,
            metrics: Some(result.metrics),
            stats: None,
        })
    }
}

impl crate::sim::StepObserver for SimRecorder {
    fn on_step(
        &mut self,
        truth: &crate::sim::TruthView<'_>,
        telemetry: Option<&crate::aic::Telemetry<'_>>,
    ) {
        if self.error.is_some() {
            return;
        }
        let mut result = self.recorder.truth(*truth);
        if let (Ok(()), Some(tel)) = (&result, telemetry) {
            result = self.recorder.controller(truth.step, truth.t_s, tel);
        }
        if let Err(e) = result {
            self.error = Some(e);
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_ramp_ends_at_its_colours() {
        assert_eq!(heat(0.0), [68, 1, 84]);
        assert_eq!(heat(1.0), [253, 231, 37]);
        assert_eq!(heat(7.0), heat(1.0));
    }

    #[test]
    fn a_recording_appears_only_when_finished() {
        let dir = std::env::temp_dir().join(format!("aic-rec-unit-{}", std::process::id()));
        let path = dir.join("r.rrd");
        let spec = crate::scenario::RunSpec::new("simo", 0.8, 0.7, 3);
        let mut run = spec.resolve().unwrap();
        run.steps = 2500;
        let mut rec = SimRecorder::new(&path, &run, "unit").unwrap();
        assert!(path.with_extension("rrd.part").exists());
        assert!(!path.exists());
        let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
        assert_eq!(rec.recorder.truth_steps(), 2500);
        assert_eq!(rec.recorder.controller_steps(), 2500);
        let written = rec.finish(&result).unwrap();
        assert_eq!(written, path);
        assert!(path.exists() && !path.with_extension("rrd.part").exists());
        assert!(std::fs::metadata(&path).unwrap().len() > 10_000);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn alignment_pairs_steps_whatever_the_order() {
        let dir = std::env::temp_dir().join(format!("aic-rec-align-{}", std::process::id()));
        let meta = RecordingMeta {
            run: "a".into(),
            scenario: "simo".into(),
            n_x: 2,
            n_u: 1,
            dt_s: 0.01,
            total_steps: 3,
            spec_json: "{}".into(),
        };
        let mut r = Recorder::create(&dir.join("a.rrd"), meta).unwrap();
        let g = [0.0, 1.0];
        let truth = |step| TruthSample {
            step,
            t_s: step as f64 * 0.01,
            x: &[1.0, 2.0],
            x_d: &[0.5, 0.5],
            u_applied: &[0.1],
            sensor_dropped: step == 1,
            actuator_dropped: false,
            command_missing: false,
            g: &g,
        };
        let tel = |g_hat: &'static [f64]| Telemetry {
            x_s: &[1.0, 2.0],
            x_d: &[0.5, 0.5],
            e: &[0.5, 1.5],
            u: &[0.1],
            estimated: false,
            td_error: 0.0,
            value: 1.0,
            actor_objective: 0.0,
            actor_gradient_mean: 0.0,
            identifier_error: &[0.0, 0.0],
            identifier_updated: true,
            critic_weights: &[1.0, 0.0, 1.0],
            g_hat,
            x_hat_next: &[],
        };
        r.controller(0, 0.0, &tel(&[0.0, 2.0])).unwrap();
        r.truth(truth(0)).unwrap();
        r.truth(truth(1)).unwrap();
        r.truth(truth(1)).unwrap(); // a repeat is ignored
        r.controller(1, 0.01, &tel(&[1.0, 1.0])).unwrap();
        assert_eq!(r.truth_steps(), 2);
        let cosines = &r.alignment.entities[0].1;
        assert_eq!(cosines.len(), 2);
        assert_eq!(cosines[0], 1.0);
        assert!((cosines[1] - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
        assert_eq!(r.alignment.steps, vec![0, 1]);
        r.finish(&RunEnd {
            outcome: Outcome::Stopped,
            reason: None,
            steps: 2,
            metrics: None,
            stats: None,
        })
        .unwrap();
        std::fs::remove_dir_all(&dir).ok();
    }
}

//! The run recorder ([`Recorder`]): takes the plant's and the controller's
//! records of each step in any interleaving, pairs `g` with `ĝ`, and writes
//! the signals, the error plane's path, the value surface's snapshots and,
//! at the end, the run's summary.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use rerun::{LineStrips2D, Mesh3D, Points2D, Scalars, SeriesPoints, TextDocument, TextLog};

use crate::aic::Telemetry;
use crate::run::Outcome;
use crate::sim::RunMetrics;

use super::signals::Signals;
use super::writer::{at_step, RrdWriter};
use super::{
    open_rrd, run_metric_scalars, summary, write_blueprint, EntityNames, RecordError,
    RecordingMeta, RunEnd, TruthSample, CHUNK_STEPS, PALETTE, PATH_STEPS, VALUE_SURFACE_SNAPSHOTS,
};

/// Grid points per side of the value surface.
const SURFACE_GRID: usize = 21;

/// Vectors of steps waiting for the other side's vector of the same step,
/// oldest first, stored flat so that a step costs no allocation.
#[derive(Debug, Default)]
struct Pending {
    /// Each step and the length of its vector.
    steps: VecDeque<(u64, usize)>,
    values: VecDeque<f64>,
}

impl Pending {
    fn push(&mut self, step: u64, values: &[f64]) {
        self.steps.push_back((step, values.len()));
        self.values.extend(values);
    }
    fn front(&self) -> Option<u64> {
        self.steps.front().map(|(step, _)| *step)
    }
    /// The oldest step's vector.
    fn front_values(&mut self) -> &[f64] {
        let len = self.steps.front().map_or(0, |(_, len)| *len);
        &self.values.make_contiguous()[..len]
    }
    fn pop_front(&mut self) {
        if let Some((_, len)) = self.steps.pop_front() {
            self.values.drain(..len);
        }
    }
}

/// A recording being written.
pub struct Recorder {
    rec: RrdWriter,
    names: EntityNames,
    meta: RecordingMeta,
    path: PathBuf,
    /// `pub(super)` for the tests, which look into its tables.
    pub(super) signals: Signals,
    /// `g` of truth steps not yet matched with a controller step, and vice versa.
    g_pending: Pending,
    /// The controller sends no estimate of `g` (a baseline): the true `g`
    /// has nothing to be paired with and is not kept.
    no_g_estimate: bool,
    g_hat_pending: Pending,
    /// Samples refused for their shape.
    bad_payloads: u64,
    /// The error-plane path of the current chunk, `(e₁, e₂)`.
    path_segment: Vec<[f32; 2]>,
    path_segment_index: u64,
    /// Steps in the current strip.
    path_steps: usize,
    /// Where the strips logged so far end, and when: the rows of one chunk
    /// (at the end, or once a chunk's worth).
    path_now: Vec<(rerun::TimePoint, [f32; 2])>,
    /// Value-surface snapshots not written yet.
    surfaces: Vec<(rerun::TimePoint, Mesh3D)>,
    /// The largest |e_i| seen, which scales the value surface.
    error_extent: f64,
    surface_every: u64,
    last_truth_step: Option<u64>,
    last_controller_step: Option<u64>,
    truth_steps: u64,
    controller_steps: u64,
}

impl Recorder {
    /// Starts a recording at `path` (written as `path.part` until finished).
    pub fn create(path: &Path, meta: RecordingMeta) -> Result<Self, RecordError> {
        let mut recorder = Self::open(path, meta)?;
        recorder.write_preamble()?;
        Ok(recorder)
    }

    /// Creates the file and its columns: what can fail at once. The
    /// blueprint and the styles follow with [`Self::write_preamble`],
    /// which the in-process recorder leaves to its own thread.
    pub(crate) fn open(path: &Path, meta: RecordingMeta) -> Result<Self, RecordError> {
        let names =
            EntityNames::new(&meta.scenario, meta.n_x, meta.n_u).with_kind(meta.kind.clone());
        let rec = open_rrd(path, &names.dashboard().application_id, &meta.run)?;
        let surface_every = (meta.total_steps / VALUE_SURFACE_SNAPSHOTS).max(1);
        let recorder = Self {
            rec,
            meta,
            path: path.to_path_buf(),
            signals: Signals::new(&names)?,
            g_pending: Pending::default(),
            no_g_estimate: false,
            g_hat_pending: Pending::default(),
            bad_payloads: 0,
            path_segment: Vec::new(),
            path_segment_index: 0,
            path_steps: 0,
            path_now: Vec::new(),
            error_extent: 0.0,
            surfaces: Vec::new(),
            surface_every,
            last_truth_step: None,
            last_controller_step: None,
            truth_steps: 0,
            controller_steps: 0,
            names,
        };
        Ok(recorder)
    }

    /// The recording's default blueprint, and the names and colours of its
    /// event series.
    pub(crate) fn write_preamble(&mut self) -> Result<(), RecordError> {
        write_blueprint(&mut self.rec, &self.names.dashboard())?;
        self.log_styles()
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
    /// Samples refused so far because their vectors did not fit the
    /// recording ([`RecordError::SampleShape`]): left out of the file.
    pub fn bad_payloads(&self) -> u64 {
        self.bad_payloads
    }
    /// Where the finished file will be.
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// The dense scalars it logs a step: the plant's and the controller's
    /// signals, the present-state estimate and `cos(ĝ, g)`.
    pub fn dense_signals_per_step(&self) -> usize {
        self.signals.layout.dense()
    }

    fn points(&mut self, entity: &str, name: &str, color: [u8; 3]) -> Result<(), RecordError> {
        self.rec.log_static(
            entity,
            &SeriesPoints::new()
                .with_names([name])
                .with_colors([color])
                .with_marker_sizes([2.0]),
        )
    }

    /// The run's spec (at step 0) and the error plane's origin (static), once
    /// (the signals get their names and colours from the dashboard's
    /// visualizers).
    fn log_styles(&mut self) -> Result<(), RecordError> {
        let n = self.names.clone();
        let spec = summary::spec_text(&self.meta);
        let summary = n.summary();
        // At step 0, not static: static data on an entity hides every later
        // value of it, and the end's text (outcome, metrics) must show.
        self.rec.log(
            &summary,
            &at_step(0, 0.0),
            &TextDocument::from_markdown(spec),
        )?;
        self.rec.log_static(
            &n.error_plane_reference(),
            &Points2D::new([[0.0f32, 0.0]])
                .with_radii([0.004])
                .with_colors([[0u8, 0, 0]])
                .with_labels(["e = 0"]),
        )
    }

    /// Records the plant side of a step. Steps come in order; a repeated or
    /// older step is ignored.
    pub fn truth(&mut self, s: TruthSample<'_>) -> Result<(), RecordError> {
        if self.last_truth_step.is_some_and(|l| s.step <= l) {
            return Ok(());
        }
        if let Err(e) = self.signals.truth(&s) {
            self.bad_payloads += 1;
            return Err(e);
        }
        self.last_truth_step = Some(s.step);
        self.truth_steps += 1;
        if self.meta.n_x >= 2 {
            let e1 = s.x[0] - s.x_d[0];
            let e2 = s.x[1] - s.x_d[1];
            self.error_extent = self.error_extent.max(e1.abs()).max(e2.abs());
            self.path_segment.push([e1 as f32, e2 as f32]);
            self.path_steps += 1;
            if self.path_steps >= PATH_STEPS {
                self.log_strip(s.step)?;
            }
        }
        if !self.no_g_estimate {
            self.g_pending.push(s.step, s.g);
        }
        self.match_alignment();
        self.flush(false)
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
        if let Err(e) = self.signals.controller(step, t_s, s) {
            self.bad_payloads += 1;
            return Err(e);
        }
        self.last_controller_step = Some(step);
        self.controller_steps += 1;
        if s.g_hat.is_empty() {
            self.no_g_estimate = true;
            while self.g_pending.front().is_some() {
                self.g_pending.pop_front();
            }
        } else {
            self.g_hat_pending.push(step, s.g_hat);
        }
        self.match_alignment();
        if step.is_multiple_of(self.surface_every)
            && self.meta.n_x >= 2
            && !s.critic_weights.is_empty()
        {
            self.value_surface(step, t_s, s.critic_weights)?;
        }
        self.flush(false)
    }

    /// Pairs `g` and `ĝ` of the same step into an alignment sample.
    fn match_alignment(&mut self) {
        while let (Some(sg), Some(sh)) = (self.g_pending.front(), self.g_hat_pending.front()) {
            match sg.cmp(&sh) {
                std::cmp::Ordering::Less => self.g_pending.pop_front(),
                std::cmp::Ordering::Greater => self.g_hat_pending.pop_front(),
                std::cmp::Ordering::Equal => {
                    let cos = crate::metrics::cosine(
                        self.g_hat_pending.front_values(),
                        self.g_pending.front_values(),
                    );
                    if let Some(cos) = cos {
                        self.signals.alignment(sg, sg as f64 * self.meta.dt_s, cos);
                    }
                    self.g_pending.pop_front();
                    self.g_hat_pending.pop_front();
                }
            }
        }
    }

    /// Writes the signals' chunks that are due (all when `all`), and the
    /// ends of the error plane's strips once a chunk's worth.
    fn flush(&mut self, all: bool) -> Result<(), RecordError> {
        self.signals.flush(&mut self.rec, all)?;
        // One point per strip: a chunk's worth only over a long run.
        if self.path_now.is_empty() || (!all && self.path_now.len() < CHUNK_STEPS) {
            return Ok(());
        }
        let now = self.names.error_plane_now();
        let chunk = self
            .path_now
            .drain(..)
            .fold(
                rerun::log::Chunk::builder(now.as_str()),
                |rows, (at, end)| {
                    rows.with_archetype(
                        rerun::log::RowId::new(),
                        at,
                        &Points2D::new([end])
                            .with_radii([0.006])
                            .with_colors([PALETTE[3]]),
                    )
                },
            )
            .build()
            .map_err(RecordError::chunk(&now))?;
        self.rec.send_chunk(chunk)
    }

    /// Logs the error-plane path of the last [`PATH_STEPS`] steps (or
    /// fewer, at the end) as a strip of its own, and where it ended.
    fn log_strip(&mut self, step: u64) -> Result<(), RecordError> {
        let Some(&end) = self.path_segment.last() else {
            return Ok(());
        };
        // One strip per PATH_STEPS steps, each its own entity: scrubbing
        // the time line shows the path up to that strip.
        let at = at_step(step as i64, step as f64 * self.meta.dt_s);
        let segment = std::mem::take(&mut self.path_segment);
        let strip = self.names.error_plane_path(self.path_segment_index);
        self.rec.log(
            &strip,
            &at,
            &LineStrips2D::new([segment])
                .with_colors([PALETTE[0]])
                .with_radii([0.002]),
        )?;
        // The points where strips end share an entity: gathered into one
        // chunk rather than a chunk each.
        self.path_now.push((at, end));
        self.path_segment_index += 1;
        self.path_steps = 0;
        // The next strip starts where this one ended: no gaps.
        self.path_segment.push(end);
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
        // Gathered into one chunk: the snapshots share their triangles and
        // most of their vertices, which compress away within a chunk and
        // not across chunks. Written with the run's last snapshot rather
        // than at its end, so that it is not left for after the loop.
        self.surfaces.push((
            at_step(step as i64, t_s),
            Mesh3D::new(positions)
                .with_triangle_indices(triangles)
                .with_vertex_colors(colors),
        ));
        if step + self.surface_every >= self.meta.total_steps {
            self.flush_surfaces()?;
        }
        Ok(())
    }

    fn flush_surfaces(&mut self) -> Result<(), RecordError> {
        if self.surfaces.is_empty() {
            return Ok(());
        }
        let entity = self.names.value_surface();
        let chunk = self
            .surfaces
            .drain(..)
            .fold(
                rerun::log::Chunk::builder(entity.as_str()),
                |rows, (at, mesh)| rows.with_archetype(rerun::log::RowId::new(), at, &mesh),
            )
            .build()
            .map_err(RecordError::chunk(&entity))?;
        self.rec.send_chunk(chunk)
    }

    /// Writes what is buffered, the run's end and final metrics, closes the
    /// file and moves it to its final name.
    pub fn finish(mut self, end: &RunEnd) -> Result<PathBuf, RecordError> {
        self.write_buffered()?;
        // At or after every event already logged, so that each entity stays in order.
        let last = self
            .last_truth_step
            .max(self.last_controller_step)
            .unwrap_or(0)
            .max(end.steps) as i64;
        let at = at_step(last, last as f64 * self.meta.dt_s);
        let recorded = summary::Recorded {
            truth_steps: self.truth_steps,
            controller_steps: self.controller_steps,
            bad_payloads: self.bad_payloads,
        };
        let text = summary::end_text(&self.meta, end, recorded);
        if let Some(m) = &end.metrics {
            self.log_final_metrics(&at, m)?;
        }
        self.rec.log(
            &self.names.summary(),
            &at,
            &TextDocument::from_markdown(text),
        )?;
        let level = if end.outcome == Outcome::Finished {
            "INFO"
        } else {
            "WARN"
        };
        self.rec.log(
            &self.names.events(),
            &at,
            &TextLog::new(summary::end_event_text(&self.meta, end)).with_level(level),
        )?;
        let Self { rec, path, .. } = self;
        rec.close(&path)
    }

    /// Closes the bursts and the error plane's strip going on, and writes
    /// every buffered signal and surface.
    fn write_buffered(&mut self) -> Result<(), RecordError> {
        self.signals.close_burst(0);
        self.signals.close_burst(1);
        if self.path_steps > 0 {
            if let Some(step) = self.last_truth_step {
                self.log_strip(step)?;
            }
        }
        self.flush(true)?;
        self.flush_surfaces()
    }

    /// The final metrics as scalars at `at`, one entity each, with the
    /// identifier's alignment when known.
    fn log_final_metrics(
        &mut self,
        at: &rerun::TimePoint,
        m: &RunMetrics,
    ) -> Result<(), RecordError> {
        let alignment = m.alignment.map(|a| ("alignment", a));
        for (name, v) in run_metric_scalars(m).into_iter().chain(alignment) {
            let entity = self.names.metric(name);
            self.rec.log(&entity, at, &Scalars::single(v))?;
            self.points(&entity, name, PALETTE[0])?;
        }
        Ok(())
    }

    /// Logs a status event (started, …) as a line of the event log.
    pub fn event(&mut self, step: u64, text: &str) -> Result<(), RecordError> {
        self.rec.log(
            &self.names.events(),
            &at_step(step as i64, step as f64 * self.meta.dt_s),
            &TextLog::new(text.to_string()).with_level("INFO"),
        )
    }
}

/// A blue → yellow colour ramp for `u ∈ [0, 1]`.
pub(super) fn heat(u: f64) -> [u8; 3] {
    let u = u.clamp(0.0, 1.0);
    [
        (68.0 + u * (253.0 - 68.0)) as u8,
        (1.0 + u * (231.0 - 1.0)) as u8,
        (84.0 + u * (37.0 - 84.0)) as u8,
    ]
}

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

pub mod dashboard;
mod inprocess;
pub mod service;
mod writer;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rerun::{
    LineStrips2D, Mesh3D, Points2D, Scalars, SeriesPoints, TextDocument, TextLog, TimeColumn,
};

use rerun::external::re_log_types::LogMsg;

use crate::aic::Telemetry;
use crate::run::{LoopStats, Outcome};
use crate::sim::RunMetrics;
pub use dashboard::{Dashboard, EntityNames, SeriesId, SweepEntityNames};
pub use inprocess::{SimRecorder, SimRecording};
use writer::{at_step, EncodedBlueprint, RrdWriter};

/// Steps buffered before they go out as one chunk per entity. Measured
/// against 2048 and 4096: about as fast to write, and the smallest file —
/// LZ4 finds each component's offsets (0, 1, 2, …, the same in every
/// column) again within a chunk of 1000 rows, not in longer ones.
pub const CHUNK_STEPS: usize = 1000;
/// Steps per strip of the error-plane path.
pub const PATH_STEPS: usize = 1000;
/// Snapshots of the value surface over a run.
pub const VALUE_SURFACE_SNAPSHOTS: u64 = 20;
/// Grid points per side of the value surface.
const SURFACE_GRID: usize = 21;

/// Why a recording, a blueprint or a dashboard file could not be written.
/// Each variant names what failed and keeps the underlying error as its
/// source; the message repeats the cause because callers pass it on as text.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{id:?} is not a Rerun application id: {source}")]
    ApplicationId {
        id: String,
        source: rerun::external::re_log_types::InvalidApplicationIdError,
    },
    #[error("opening a recording stream in memory: {source}")]
    OpenMemory { source: rerun::RecordingStreamError },
    #[error("sending the blueprint of {application_id}: {source}")]
    Blueprint {
        application_id: String,
        source: rerun::RecordingStreamError,
    },
    #[error("building a chunk of {entity}: {source}")]
    Chunk {
        entity: String,
        source: rerun::log::ChunkError,
    },
    #[error("writing the recording into {path}: {source}")]
    Write {
        path: PathBuf,
        source: rerun::external::re_log_encoding::EncodeError,
    },
    #[error("serialising the values of {entity}: {source}")]
    Serialize {
        entity: String,
        source: rerun::SerializationError,
    },
    #[error("encoding the blueprint file of {application_id}: {source}")]
    Encode {
        application_id: String,
        source: rerun::external::re_log_encoding::EncodeError,
    },
    #[error("{component:?} is not a Rerun component name")]
    Component { component: String },
    /// A panic's payload is no error value: its message is all there is.
    #[error("the recorder thread panicked: {0}")]
    RecorderPanicked(String),
    /// A blueprint is written as a file's first messages, or not at all.
    #[error("{path}: the blueprint must come before the recording's data")]
    BlueprintNotFirst { path: PathBuf },
    /// The recorder's thread was left without being told the run's end.
    #[error("{path}: the recording was dropped before the run ended")]
    NotFinished { path: PathBuf },
    /// A sample whose vectors do not have the lengths the recording was
    /// created for (a frame from a mismatched peer): the step is not recorded.
    #[error("step {step}: {what} has {found} values where the recording has {expected}")]
    SampleShape {
        step: u64,
        what: &'static str,
        expected: usize,
        found: usize,
    },
}

impl RecordError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// The error of building a chunk of `entity`, for `map_err`.
    fn chunk(entity: &str) -> impl FnOnce(rerun::log::ChunkError) -> Self + '_ {
        move |source| Self::Chunk {
            entity: entity.to_string(),
            source,
        }
    }
    /// The error of writing into the file at `path`, for `map_err`.
    fn write(
        path: &Path,
    ) -> impl FnOnce(rerun::external::re_log_encoding::EncodeError) -> Self + '_ {
        move |source| Self::Write {
            path: path.to_path_buf(),
            source,
        }
    }
    /// The error of serialising the values of `entity`, for `map_err`.
    fn serialize(entity: &str) -> impl FnOnce(rerun::SerializationError) -> Self + '_ {
        move |source| Self::Serialize {
            entity: entity.to_string(),
            source,
        }
    }
    fn blueprint(application_id: &str) -> impl FnOnce(rerun::RecordingStreamError) -> Self + '_ {
        move |source| Self::Blueprint {
            application_id: application_id.to_string(),
            source,
        }
    }
}

/// Checks that a sample's vector has the length the recording was made for.
fn check_len(
    step: u64,
    what: &'static str,
    values: &[f64],
    expected: usize,
) -> Result<(), RecordError> {
    if values.len() == expected {
        Ok(())
    } else {
        Err(RecordError::SampleShape {
            step,
            what,
            expected,
            found: values.len(),
        })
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
    rerun::external::re_log_types::ApplicationId::try_new(id).map_err(|source| {
        RecordError::ApplicationId {
            id: id.to_string(),
            source,
        }
    })
}

/// Opens `path.rrd.part` for writing a recording of `application_id`;
/// [`RrdWriter::close`] moves it to `path` once complete.
fn open_rrd(
    path: &Path,
    application_id: &str,
    recording_id: &str,
) -> Result<RrdWriter, RecordError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
    }
    let part_path = path.with_extension("rrd.part");
    let builder =
        rerun::RecordingStreamBuilder::new(app_id(application_id)?).recording_id(recording_id);
    RrdWriter::create(&part_path, builder)
}

/// Writes `dashboard`'s blueprint as the recording's default, as the
/// file's first messages: the store's messages first, the command that
/// makes it the default last (the viewer activates a blueprint once it has
/// all of it).
fn write_blueprint(writer: &mut RrdWriter, dashboard: &Dashboard) -> Result<(), RecordError> {
    writer.write_blueprint(&encoded_blueprint(dashboard)?)
}

/// A dashboard's blueprint as a recording carries it, built and encoded
/// once per process and dashboard: building one runs a recording stream of
/// its own, and encoding and indexing its chunks cost a recording about as
/// much as its data.
fn encoded_blueprint(dashboard: &Dashboard) -> Result<Arc<EncodedBlueprint>, RecordError> {
    type Cache = std::sync::Mutex<std::collections::HashMap<String, Arc<EncodedBlueprint>>>;
    static CACHE: std::sync::OnceLock<Cache> = std::sync::OnceLock::new();
    let cache = CACHE.get_or_init(Cache::default);
    let lock = || {
        cache
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    };
    let key = dashboard.to_json();
    if let Some(encoded) = lock().get(&key) {
        return Ok(Arc::clone(encoded));
    }
    let mut messages = blueprint_store(&dashboard.application_id, &dashboard.blueprint())?;
    // The activation last, after the store it activates.
    messages.sort_by_key(|m| matches!(m, LogMsg::BlueprintActivationCommand(_)));
    let encoded =
        Arc::new(
            EncodedBlueprint::encode(&messages).map_err(|source| RecordError::Encode {
                application_id: dashboard.application_id.clone(),
                source,
            })?,
        );
    lock().insert(key, Arc::clone(&encoded));
    Ok(encoded)
}

/// The messages of a blueprint's store, marked as the application's default.
fn blueprint_store(
    application_id: &str,
    blueprint: &rerun::blueprint::Blueprint,
) -> Result<Vec<LogMsg>, RecordError> {
    let (carrier, storage) = rerun::RecordingStreamBuilder::new(app_id(application_id)?)
        .blueprint()
        .memory()
        .map_err(|source| RecordError::OpenMemory { source })?;
    let carrier_store = carrier.store_info().map(|i| i.store_id);
    blueprint
        .send(&carrier, AS_DEFAULT)
        .map_err(RecordError::blueprint(application_id))?;
    // The carrier stream announces an empty store of its own: leave it out.
    Ok(storage
        .take()
        .into_iter()
        .filter(|m| Some(m.store_id()) != carrier_store.as_ref())
        .collect())
}

/// A blueprint as the bytes of an `.rbl` file: the blueprint store alone,
/// marked as the application's default.
pub(crate) fn blueprint_file_bytes(
    application_id: &str,
    blueprint: &rerun::blueprint::Blueprint,
) -> Result<Vec<u8>, RecordError> {
    use rerun::external::re_log_encoding::Encoder;
    let messages = blueprint_store(application_id, blueprint)?;
    Encoder::encode(messages.into_iter().map(Ok)).map_err(|source| RecordError::Encode {
        application_id: application_id.to_string(),
        source,
    })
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
    /// What the spec resolved to ([`crate::scenario::ResolvedValues`]) as
    /// JSON, shown below the spec; empty to leave it out.
    pub resolved_json: String,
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

/// One signal of a [`StepTable`]: a field of its struct component.
#[derive(Debug)]
struct Column {
    id: SeriesId,
}

impl Column {
    fn new(id: SeriesId) -> Result<Self, RecordError> {
        // A selector names the field bare: letters, digits, `_` and `-`.
        let field = id.field();
        let bare = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-';
        if field.is_empty() || !field.chars().all(bare) {
            return Err(RecordError::Component {
                component: id.component.clone(),
            });
        }
        Ok(Self { id })
    }
}

/// Rows buffered before a [`StepTable`] writes its oldest [`CHUNK_STEPS`]:
/// room for one side to run that far ahead of the other (over the bus the
/// truth and the telemetry of a step arrive apart) before a value comes
/// too late for its row.
const TABLE_SLACK: usize = CHUNK_STEPS / 8;
const TABLE_ROWS: usize = CHUNK_STEPS + TABLE_SLACK;

/// Signals by step: the fields of one struct component of one entity, a
/// row per step that any of them has a value at, rows in step order. Each
/// flush is one chunk, whose row ids and time columns all of them share; a
/// signal without a value at a row (an event that did not happen, a side
/// that did not report) is null there, which costs a bit, not a row.
///
/// Buffered row by row (a new row is one `resize`, a value one store) and
/// turned into columns when written.
#[derive(Debug)]
struct StepTable {
    entity: String,
    steps: Vec<i64>,
    times_s: Vec<f64>,
    columns: Vec<Column>,
    /// The component all of them are fields of, [`dashboard::STEP_COMPONENT`].
    descriptor: rerun::ComponentDescriptor,
    /// Row-major: `values[row * columns.len() + column]`, `0.0` where the
    /// row has none.
    values: Vec<f64>,
    /// Whether each value is there, laid out as `values`.
    present: Vec<bool>,
}

impl StepTable {
    fn new(entity: String, ids: impl IntoIterator<Item = SeriesId>) -> Result<Self, RecordError> {
        let columns: Vec<Column> = ids.into_iter().map(Column::new).collect::<Result<_, _>>()?;
        let cells = TABLE_ROWS * columns.len();
        let (archetype, _) = dashboard::STEP_COMPONENT
            .split_once(':')
            .unwrap_or_default();
        let descriptor = rerun::ComponentDescriptor::partial(dashboard::STEP_COMPONENT)
            .with_archetype(rerun::ArchetypeName::from(archetype));
        Ok(Self {
            entity,
            steps: Vec::with_capacity(TABLE_ROWS),
            times_s: Vec::with_capacity(TABLE_ROWS),
            columns,
            descriptor,
            values: Vec::with_capacity(cells),
            present: Vec::with_capacity(cells),
        })
    }

    fn len(&self) -> usize {
        self.steps.len()
    }

    fn width(&self) -> usize {
        self.columns.len()
    }

    /// The row of `step`, made (every signal absent) if there is none yet.
    fn row(&mut self, step: u64, t_s: f64) -> usize {
        let step = step as i64;
        let width = self.width();
        // Steps come in order, mostly: the last row first.
        let at = match self.steps.last() {
            Some(last) if *last == step => return self.steps.len() - 1,
            Some(last) if *last > step => match self.steps.binary_search(&step) {
                Ok(row) => return row,
                Err(at) => at,
            },
            _ => {
                self.steps.push(step);
                self.times_s.push(t_s);
                self.values.resize(self.values.len() + width, 0.0);
                self.present.resize(self.present.len() + width, false);
                return self.steps.len() - 1;
            }
        };
        self.steps.insert(at, step);
        self.times_s.insert(at, t_s);
        let cell = at * width;
        self.values
            .splice(cell..cell, std::iter::repeat_n(0.0, width));
        self.present
            .splice(cell..cell, std::iter::repeat_n(false, width));
        at
    }

    /// Sets signal `column` at `row`.
    fn set(&mut self, row: usize, column: usize, value: f64) {
        let cell = row * self.width() + column;
        self.values[cell] = value;
        self.present[cell] = true;
    }

    /// Signal `column` at `row`, if there.
    #[cfg(test)]
    fn get(&self, row: usize, column: usize) -> Option<f64> {
        let cell = row * self.width() + column;
        self.present[cell].then(|| self.values[cell])
    }

    /// The first `n` rows as one component: a struct per row with a field
    /// per signal ([`SeriesId::field`]), null where the row has no value.
    /// One column instead of one per signal: Rerun's encoder, its footer's
    /// index and its reader pay per top-level column, and the signals of a
    /// step are written together anyway. A panel picks a signal out of it
    /// with a selector (`.field!`).
    fn struct_column(&self, n: usize) -> Result<rerun::SerializedComponentColumn, RecordError> {
        use rerun::external::arrow::array::{
            Array as _, ArrayRef, Float64Array, ListArray, StructArray,
        };
        use rerun::external::arrow::buffer::{NullBuffer, OffsetBuffer};
        use rerun::external::arrow::datatypes::{DataType, Field, Fields};
        let width = self.width();
        let mut fields = Vec::with_capacity(width);
        let mut children: Vec<ArrayRef> = Vec::with_capacity(width);
        for (column, c) in self.columns.iter().enumerate() {
            let cells = || (0..n).map(|row| row * width + column);
            let values: Vec<f64> = cells().map(|cell| self.values[cell]).collect();
            let present: Vec<bool> = cells().map(|cell| self.present[cell]).collect();
            let nulls = present.contains(&false).then(|| NullBuffer::from(present));
            children.push(std::sync::Arc::new(Float64Array::new(values.into(), nulls)));
            fields.push(Field::new(c.id.field(), DataType::Float64, true));
        }
        let serialize = |e: rerun::external::arrow::error::ArrowError| {
            RecordError::serialize(&format!("/{}#{}", self.entity, dashboard::STEP_COMPONENT))(
                e.into(),
            )
        };
        let rows = StructArray::try_new(Fields::from(fields), children, None).map_err(serialize)?;
        let item = Field::new_list_field(rows.data_type().clone(), true);
        let list_array = ListArray::try_new(
            item.into(),
            OffsetBuffer::from_lengths(std::iter::repeat_n(1, n)),
            std::sync::Arc::new(rows),
            None,
        )
        .map_err(serialize)?;
        Ok(rerun::SerializedComponentColumn {
            list_array,
            descriptor: self.descriptor.clone(),
        })
    }

    /// Writes the oldest `n` rows (all when fewer) as one chunk.
    fn flush(&mut self, rec: &mut RrdWriter, n: usize) -> Result<(), RecordError> {
        let n = n.min(self.len());
        if n == 0 {
            return Ok(());
        }
        let columns = if self.width() == 0 {
            Vec::new()
        } else {
            vec![self.struct_column(n)?]
        };
        let cells = n * self.width();
        self.values.drain(..cells);
        self.present.drain(..cells);
        let times = [
            TimeColumn::new_sequence("step", self.steps.drain(..n)),
            TimeColumn::new_duration_secs("sim_time", self.times_s.drain(..n)),
        ];
        if columns.is_empty() {
            return Ok(());
        }
        rec.send_columns(&self.entity, times, columns)
    }
}

/// Where each signal sits among the columns of the recording's
/// [`StepTable`]: per state its value, reference and error from the plant
/// and the input it applied; per state the controller's view and the
/// identifier's error, the command, the learning signals and the critic
/// weights from the controller; the delay-compensated present state;
/// `cos(ĝ, g)`; the link events.
#[derive(Debug, Clone, Copy)]
struct Layout {
    n_x: usize,
    n_u: usize,
    n_w: usize,
}

/// The link events, in their columns' order after the dense signals.
#[derive(Debug, Clone, Copy)]
enum Event {
    SensorDropped,
    ActuatorDropped,
    CommandMissing,
    StateEstimated,
    SensorDelay,
    ActuatorDelay,
    SensorBurst,
    ActuatorBurst,
}

impl Event {
    /// The levels that keep the kinds of dropout on separate rows of their
    /// plot; an estimate follows a lost sample, below them.
    const SENSOR_DROPPED: f64 = 1.0;
    const ACTUATOR_DROPPED: f64 = 2.0;
    const COMMAND_MISSING: f64 = 3.0;
    const STATE_ESTIMATED: f64 = 0.5;
}

impl Layout {
    fn new(names: &EntityNames) -> Self {
        Self {
            n_x: names.states.len(),
            n_u: names.inputs.len(),
            n_w: names.critic_weights.len(),
        }
    }
    /// The plant's `x, x_d, e` of state 0, then of state 1, …, then `u` applied.
    fn plant(&self) -> usize {
        0
    }
    /// The controller's `x_s, x̃` of state 0, …, then `u`, `δ`, `V̂`, `J_a`,
    /// the mean actor gradient and the weights.
    fn controller(&self) -> usize {
        3 * self.n_x + self.n_u
    }
    fn present(&self) -> usize {
        self.controller() + 2 * self.n_x + self.n_u + 4 + self.n_w
    }
    fn alignment(&self) -> usize {
        self.present() + self.n_x
    }
    /// The signals every step has (some of them).
    fn dense(&self) -> usize {
        self.alignment() + 1
    }
    fn event(&self, event: Event) -> usize {
        self.dense() + event as usize
    }

    /// Every signal, in column order.
    fn ids(&self, names: &EntityNames) -> Vec<SeriesId> {
        let plant = (0..self.n_x)
            .flat_map(|i| {
                [
                    names.tracking_actual(i),
                    names.tracking_reference(i),
                    names.error(i),
                ]
            })
            .chain((0..self.n_u).map(|j| names.control_applied(j)));
        let controller = (0..self.n_x)
            .flat_map(|i| [names.tracking_controller_view(i), names.identifier_error(i)])
            .chain((0..self.n_u).map(|j| names.control_computed(j)))
            .chain([
                names.critic_td_error(),
                names.critic_value(),
                names.actor_objective(),
                names.actor_gradient_mean(),
            ])
            .chain((0..self.n_w).map(|k| names.critic_weight(k)));
        let present = (0..self.n_x).map(|i| names.tracking_present_estimate(i));
        let events = [
            names.links_sensor_dropped(),
            names.links_actuator_dropped(),
            names.links_command_missing(),
            names.links_state_estimated(),
            names.links_sensor_delay(),
            names.links_actuator_delay(),
            names.links_sensor_burst(),
            names.links_actuator_burst(),
        ];
        plant
            .chain(controller)
            .chain(present)
            .chain([names.identifier_alignment()])
            .chain(events)
            .collect()
    }
}

/// The recording's signals: a table of the steps not written yet, and one
/// of values that came after their step's row had been written (a loss
/// burst's length, known when it ends; a side far behind the other),
/// written once it holds a chunk's worth or at the end.
#[derive(Debug)]
struct Signals {
    layout: Layout,
    table: StepTable,
    late: StepTable,
    /// The last step written from `table`.
    written_through: Option<i64>,
    /// Per link, the burst of losses going on: its first step and time,
    /// and its length so far.
    open_bursts: [Option<(u64, f64, u64)>; 2],
}

impl Signals {
    fn new(names: &EntityNames) -> Result<Self, RecordError> {
        let layout = Layout::new(names);
        Ok(Self {
            layout,
            table: StepTable::new(names.signals(), layout.ids(names))?,
            late: StepTable::new(names.signals(), layout.ids(names))?,
            written_through: None,
            open_bursts: [None, None],
        })
    }

    /// The table that holds `step`'s row, and the row.
    fn row(&mut self, step: u64, t_s: f64) -> (&mut StepTable, usize) {
        let table = if self.written_through.is_some_and(|w| step as i64 <= w) {
            &mut self.late
        } else {
            &mut self.table
        };
        let row = table.row(step, t_s);
        (table, row)
    }

    /// Fails, recording nothing, when the sample's vectors do not fit.
    fn truth(&mut self, s: &TruthSample<'_>) -> Result<(), RecordError> {
        let Layout { n_x, n_u, .. } = self.layout;
        check_len(s.step, "x", s.x, n_x)?;
        check_len(s.step, "x_d", s.x_d, n_x)?;
        check_len(s.step, "u_applied", s.u_applied, n_u)?;
        let layout = self.layout;
        let (table, row) = self.row(s.step, s.t_s);
        let mut column = layout.plant();
        for (x, x_d) in s.x.iter().zip(s.x_d) {
            for v in [*x, *x_d, x - x_d] {
                table.set(row, column, v);
                column += 1;
            }
        }
        for u in s.u_applied {
            table.set(row, column, *u);
            column += 1;
        }
        for (happened, event, level) in [
            (
                s.sensor_dropped,
                Event::SensorDropped,
                Event::SENSOR_DROPPED,
            ),
            (
                s.actuator_dropped,
                Event::ActuatorDropped,
                Event::ACTUATOR_DROPPED,
            ),
            (
                s.command_missing,
                Event::CommandMissing,
                Event::COMMAND_MISSING,
            ),
        ] {
            if happened {
                table.set(row, layout.event(event), level);
            }
        }
        for (delay, event) in [
            (s.sensor_delay_steps, Event::SensorDelay),
            (s.actuator_delay_steps, Event::ActuatorDelay),
        ] {
            if delay > 0 {
                table.set(row, layout.event(event), delay as f64);
            }
        }
        for (link, lost) in [s.sensor_lost, s.actuator_lost].into_iter().enumerate() {
            match (lost, &mut self.open_bursts[link]) {
                (true, Some((_, _, length))) => *length += 1,
                (true, None) => self.open_bursts[link] = Some((s.step, s.t_s, 1)),
                (false, _) => self.close_burst(link),
            }
        }
        Ok(())
    }

    /// Logs the burst of link `link` (0 sensor, 1 actuator) going on, if
    /// any, at its first step.
    fn close_burst(&mut self, link: usize) {
        if let Some((step, t_s, length)) = self.open_bursts[link].take() {
            let event = [Event::SensorBurst, Event::ActuatorBurst][link];
            let column = self.layout.event(event);
            let (table, row) = self.row(step, t_s);
            table.set(row, column, length as f64);
        }
    }

    /// Fails, recording nothing, when the telemetry's vectors do not fit.
    fn controller(&mut self, step: u64, t_s: f64, s: &Telemetry<'_>) -> Result<(), RecordError> {
        let Layout { n_x, n_u, n_w } = self.layout;
        check_len(step, "x_s", s.x_s, n_x)?;
        check_len(step, "identifier_error", s.identifier_error, n_x)?;
        check_len(step, "u", s.u, n_u)?;
        check_len(step, "critic_weights", s.critic_weights, n_w)?;
        if !s.x_present.is_empty() {
            check_len(step, "x_present", s.x_present, n_x)?;
        }
        let layout = self.layout;
        let (table, row) = self.row(step, t_s);
        let mut column = layout.controller();
        let mut put = |v: f64| {
            table.set(row, column, v);
            column += 1;
        };
        for (x_s, x_tilde) in s.x_s.iter().zip(s.identifier_error) {
            put(*x_s);
            put(*x_tilde);
        }
        s.u.iter().for_each(|u| put(*u));
        put(s.td_error);
        put(s.value);
        put(s.actor_objective);
        put(s.actor_gradient_mean);
        s.critic_weights.iter().for_each(|w| put(*w));
        for (i, x) in s.x_present.iter().enumerate() {
            table.set(row, layout.present() + i, *x);
        }
        if s.estimated {
            table.set(
                row,
                layout.event(Event::StateEstimated),
                Event::STATE_ESTIMATED,
            );
        }
        Ok(())
    }

    /// `cos(ĝ, g)` of `step`.
    fn alignment(&mut self, step: u64, t_s: f64, cosine: f64) {
        let column = self.layout.alignment();
        let (table, row) = self.row(step, t_s);
        table.set(row, column, cosine);
    }

    /// Writes the oldest chunk's worth of rows once the table holds more
    /// than that and its slack, and the late values once they fill a chunk;
    /// everything when `all`.
    fn flush(&mut self, rec: &mut RrdWriter, all: bool) -> Result<(), RecordError> {
        while self.table.len() >= TABLE_ROWS || (all && self.table.len() > 0) {
            let n = CHUNK_STEPS.min(self.table.len());
            self.written_through = Some(self.table.steps[n - 1]);
            self.table.flush(rec, n)?;
        }
        if all || self.late.len() >= CHUNK_STEPS {
            while self.late.len() > 0 {
                self.late.flush(rec, CHUNK_STEPS)?;
            }
        }
        Ok(())
    }
}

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
    signals: Signals,
    /// `g` of truth steps not yet matched with a controller step, and vice versa.
    g_pending: Pending,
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
        let mut recorder = Self::open(path, meta)?;
        recorder.write_preamble()?;
        Ok(recorder)
    }

    /// Creates the file and its columns: what can fail at once. The
    /// blueprint and the styles follow with [`Self::write_preamble`],
    /// which the in-process recorder leaves to its own thread.
    pub(crate) fn open(path: &Path, meta: RecordingMeta) -> Result<Self, RecordError> {
        let names = EntityNames::new(&meta.scenario, meta.n_x, meta.n_u);
        let rec = open_rrd(path, &names.dashboard().application_id, &meta.run)?;
        let surface_every = (meta.total_steps / VALUE_SURFACE_SNAPSHOTS).max(1);
        let recorder = Self {
            rec,
            meta,
            path: path.to_path_buf(),
            signals: Signals::new(&names)?,
            g_pending: Pending::default(),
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

    /// The run's spec and the error plane's origin, once, as static data
    /// (the signals get their names and colours from the dashboard's
    /// visualizers).
    fn log_styles(&mut self) -> Result<(), RecordError> {
        let n = self.names.clone();
        let mut spec = format!(
            "# Run `{}`: {}\n\n{} steps of {} s.\n\n```json\n{}\n```\n",
            self.meta.run,
            self.meta.scenario,
            self.meta.total_steps,
            self.meta.dt_s,
            self.meta.spec_json
        );
        if !self.meta.resolved_json.is_empty() {
            spec.push_str(&format!(
                "\n## Resolved\n\nStep, initial state, reference, machine and the exact \
                 controller the run used.\n\n```json\n{}\n```\n",
                self.meta.resolved_json
            ));
        }
        let summary = n.summary();
        self.rec
            .log_static(&summary, &TextDocument::from_markdown(spec))?;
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
        self.g_pending.push(s.step, s.g);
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
        self.g_hat_pending.push(step, s.g_hat);
        self.match_alignment();
        if step.is_multiple_of(self.surface_every) && self.meta.n_x >= 2 {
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
        self.signals.close_burst(0);
        self.signals.close_burst(1);
        if self.path_steps > 0 {
            if let Some(step) = self.last_truth_step {
                self.log_strip(step)?;
            }
        }
        self.flush(true)?;
        self.flush_surfaces()?;
        // At or after every event already logged, so that each entity stays in order.
        let last = self
            .last_truth_step
            .max(self.last_controller_step)
            .unwrap_or(0)
            .max(end.steps) as i64;
        let at = at_step(last, last as f64 * self.meta.dt_s);
        let mut text = format!(
            "# Run `{}`: {} — {}\n\n",
            self.meta.run, self.meta.scenario, end.outcome
        );
        if let Some(reason) = &end.reason {
            text += &format!("**Reason:** {reason}\n\n");
        }
        text += &format!(
            "{} of {} steps (Δt = {} s); {} recorded from the plant, {} from the controller; {} samples refused by the recorder.\n\n",
            end.steps,
            self.meta.total_steps,
            self.meta.dt_s,
            self.truth_steps,
            self.controller_steps,
            self.bad_payloads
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
                let entity = self.names.metric(name);
                self.rec.log(&entity, &at, &Scalars::single(v))?;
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
        if let Some(links) = &end.links {
            text += "\n| link | sent | lost | mean burst | late | out of order | stale | mean delay (steps) |\n|---|---|---|---|---|---|---|---|\n";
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
        )?;
        let Self { rec, path, .. } = self;
        rec.close(&path)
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
        self.last_index = self.last_index.max(index as i64);
        let at = at_run(index as i64);
        if let Some(m) = metrics {
            for (name, v) in metric_scalars(m) {
                let entity = SweepEntityNames.metric(scenario, name);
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

/// A blue → yellow colour ramp for `u ∈ [0, 1]`.
fn heat(u: f64) -> [u8; 3] {
    let u = u.clamp(0.0, 1.0);
    [
        (68.0 + u * (253.0 - 68.0)) as u8,
        (1.0 + u * (231.0 - 1.0)) as u8,
        (84.0 + u * (37.0 - 84.0)) as u8,
    ]
}

/// The floor under a recording's cost: `signals` scalars a step for `steps`
/// steps written as the recorder writes its dense signals (components of
/// one entity, a chunk of [`CHUNK_STEPS`] rows at a time, the same
/// [`RrdWriter`]), on the calling thread, with nothing else to compute or
/// log: what rerun itself takes for that many values. Written to `path`,
/// closed.
pub fn write_floor(path: &Path, signals: usize, steps: usize) -> Result<PathBuf, RecordError> {
    let part_path = path.with_extension("rrd.part");
    let mut rec = RrdWriter::create(
        &part_path,
        rerun::RecordingStreamBuilder::new(app_id("aic-floor")?),
    )?;
    let ids = (0..signals).map(|i| SeriesId {
        entity: "floor".into(),
        component: format!("floor:s{i}"),
    });
    let mut table = StepTable::new("floor".into(), ids)?;
    for step in 0..steps {
        let row = table.row(step as u64, step as f64 * 1e-3);
        for i in 0..signals {
            table.set(row, i, (step * signals + i) as f64);
        }
        if table.len() == CHUNK_STEPS {
            table.flush(&mut rec, CHUNK_STEPS)?;
        }
    }
    table.flush(&mut rec, CHUNK_STEPS)?;
    rec.close(path)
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
    use std::collections::BTreeSet;

    /// The entities a recording file holds data for at some step (a style or
    /// a note logged once as static data shows nothing in a time panel), and
    /// the signals valued at some step among them as [`SeriesId::key`]s.
    fn timed_entities(path: &Path) -> BTreeSet<String> {
        use rerun::external::re_log_encoding::DecoderApp;
        use rerun::external::re_log_types::{LogMsg, StoreKind};
        let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
        let mut entities = BTreeSet::new();
        for msg in DecoderApp::decode_lazy(file) {
            if let LogMsg::ArrowMsg(store, arrow) = msg.unwrap() {
                let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).unwrap();
                if store.kind() == StoreKind::Recording && !chunk.is_static() {
                    let entity = chunk.entity_path().to_string();
                    // A signal counts where it has a value: every chunk
                    // holds every field of the step component, most of the
                    // events null.
                    use rerun::external::arrow::array::{Array as _, AsArray as _};
                    for component in chunk.components_identifiers() {
                        let Some(list) = chunk.components().get_array(component) else {
                            continue;
                        };
                        if component.as_str() == dashboard::STEP_COMPONENT {
                            let rows = list.values().as_struct();
                            for (field, values) in rows.fields().iter().zip(rows.columns()) {
                                if values.null_count() < values.len() {
                                    let name = field.name().replace("__", ":");
                                    entities.insert(format!("{entity}#{name}"));
                                }
                            }
                        } else if list.null_count() < list.len() {
                            entities.insert(format!("{entity}#{component}"));
                        }
                    }
                    entities.insert(entity);
                }
            }
        }
        entities
    }

    /// The panels of `dashboard` with no written entity at or under their
    /// origin (or one of their contents), or with a signal not written.
    fn panels_showing_nothing(dashboard: &Dashboard, written: &BTreeSet<String>) -> Vec<String> {
        let shows = |path: &str| {
            let path = format!("/{path}");
            written
                .iter()
                .any(|e| *e == path || e.starts_with(&format!("{path}/")))
        };
        let mut empty = Vec::new();
        for panel in dashboard.tabs.iter().flat_map(|t| &t.panels) {
            let (contents, series) = match panel {
                dashboard::Panel::TimeSeries {
                    contents, series, ..
                } => (contents.as_slice(), series.as_slice()),
                _ => (&[][..], &[][..]),
            };
            for path in std::iter::once(panel.origin()).chain(contents.iter().map(String::as_str)) {
                if !shows(path) {
                    empty.push(format!("{}: {path}", panel.name()));
                }
            }
            for s in series {
                if !written.contains(&s.id.key()) {
                    empty.push(format!("{}: {}", panel.name(), s.id.key()));
                }
            }
        }
        empty
    }

    #[test]
    fn no_two_signals_share_a_component() {
        for sc in crate::scenario::all_scenarios() {
            let names = EntityNames::new(&sc.name, sc.x0.len(), sc.controller.n_u);
            let signals = Signals::new(&names).unwrap();
            let ids: Vec<&SeriesId> = signals.table.columns.iter().map(|c| &c.id).collect();
            let distinct: BTreeSet<&SeriesId> = ids.iter().copied().collect();
            assert_eq!(distinct.len(), ids.len(), "{}: {ids:?}", sc.name);
            // Three per state and one per input from the plant, three per
            // state (with the present estimate), one per input, four learning
            // signals and the weights from the controller, the alignment;
            // then four kinds of event and each link's delays and bursts.
            let (n_x, n_u) = (names.states.len(), names.inputs.len());
            let dense = 3 * n_x + n_u + 3 * n_x + n_u + 4 + names.critic_weights.len() + 1;
            assert_eq!(signals.layout.dense(), dense, "{}", sc.name);
            assert_eq!(ids.len(), dense + 8, "{}", sc.name);
            // One entity holds them all: one chunk per flush.
            let entities: BTreeSet<&str> = ids.iter().map(|s| s.entity.as_str()).collect();
            assert_eq!(
                entities,
                BTreeSet::from([dashboard::SIGNALS]),
                "{}",
                sc.name
            );
            // Each signal's column is where the layout says.
            let layout = signals.layout;
            let at = |column: usize| ids[column].clone();
            assert_eq!(at(layout.plant() + 2), names.error(0));
            assert_eq!(at(layout.controller()), names.tracking_controller_view(0));
            assert_eq!(at(layout.present()), names.tracking_present_estimate(0));
            assert_eq!(at(layout.alignment()), names.identifier_alignment());
            assert_eq!(
                at(layout.event(Event::StateEstimated)),
                names.links_state_estimated()
            );
            assert_eq!(
                at(layout.event(Event::ActuatorBurst)),
                names.links_actuator_burst()
            );
        }
    }

    /// A table's values of `column` by step, from its buffered rows.
    fn buffered(table: &StepTable, column: usize) -> Vec<(i64, f64)> {
        (0..table.len())
            .filter_map(|row| table.get(row, column).map(|v| (table.steps[row], v)))
            .collect()
    }

    #[test]
    fn values_find_their_step_s_row_in_any_order_and_late_ones_a_row_of_their_own() {
        let names = EntityNames::new("simo", 2, 1);
        let mut signals = Signals::new(&names).unwrap();
        let cos = signals.layout.alignment();
        // The controller's side ahead of the truth's, then an older step.
        signals.alignment(5, 0.05, 0.5);
        signals.alignment(3, 0.03, 0.25);
        signals.alignment(5, 0.05, 0.75);
        signals.alignment(4, 0.04, 1.0);
        assert_eq!(signals.table.steps, vec![3, 4, 5]);
        assert_eq!(
            buffered(&signals.table, cos),
            vec![(3, 0.25), (4, 1.0), (5, 0.75)]
        );
        assert!(buffered(&signals.table, 0).is_empty());
        // Once step 4's row is written, a value of step 4 goes to the late table.
        signals.written_through = Some(4);
        signals.alignment(4, 0.04, 2.0);
        signals.alignment(6, 0.06, 3.0);
        assert_eq!(buffered(&signals.late, cos), vec![(4, 2.0)]);
        assert_eq!(
            buffered(&signals.table, cos),
            vec![(3, 0.25), (4, 1.0), (5, 0.75), (6, 3.0)]
        );
    }

    #[test]
    fn a_delayed_bursty_run_records_its_delays_bursts_and_present_estimates() {
        let dir = std::env::temp_dir().join(format!("aic-rec-delay-{}", std::process::id()));
        let path = dir.join("delayed.rrd");
        let links = crate::scenario::NetworkLinks {
            sensor: crate::network::bursty(0.8, 5),
            actuator: crate::link::LinkSpec::Delay {
                delay_steps: 3,
                jitter_steps: 2,
            },
        };
        let mut run = crate::scenario::RunSpec::new("simo", 1.0, 1.0, 3)
            .with_links(links)
            .resolve()
            .unwrap();
        run.steps = 600;
        let mut rec = SimRecorder::new(&path, &run, "delayed").unwrap();
        let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
        let names = rec.names().clone();
        rec.finish(&result).unwrap();
        let written = timed_entities(&path);
        for entity in [
            names.links_sensor_delay(),
            names.links_actuator_delay(),
            names.links_sensor_burst(),
            names.tracking_present_estimate(0),
            names.tracking_present_estimate(1),
        ]
        .map(|id| id.key())
        {
            assert!(written.contains(&entity), "{entity} not in {written:?}");
        }
        assert!(result.links.sensor.lost > 0 && result.links.actuator.late > 0);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn every_run_dashboard_panel_shows_what_the_recorder_writes() {
        let dir = std::env::temp_dir().join(format!("aic-rec-panels-{}", std::process::id()));
        for scenario in crate::scenario::SCENARIO_NAMES {
            let path = dir.join(format!("{scenario}.rrd"));
            let mut run = crate::scenario::RunSpec::new(scenario, 0.8, 0.7, 3)
                .resolve()
                .unwrap();
            run.steps = 400;
            let mut rec = SimRecorder::new(&path, &run, scenario).unwrap();
            let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
            let dashboard = rec.names().dashboard();
            let names = rec.names().clone();
            rec.finish(&result).unwrap();
            let written = timed_entities(&path);
            assert!(written.len() > 20, "{scenario}: {written:?}");
            // The present-state estimate and the delays exist only with
            // delay (the delayed run's test looks for them); without loss
            // at the actuator, no command goes missing.
            let absent: Vec<String> = (0..names.states.len())
                .map(|i| names.tracking_present_estimate(i))
                .chain([
                    names.links_sensor_delay(),
                    names.links_actuator_delay(),
                    names.links_command_missing(),
                ])
                .map(|id| id.key())
                .collect();
            let mut empty = panels_showing_nothing(&dashboard, &written);
            empty.retain(|e| !absent.iter().any(|a| e.ends_with(a.as_str())));
            assert!(empty.is_empty(), "{scenario}: {empty:?} of {written:?}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn every_sweep_dashboard_panel_shows_what_the_sweep_recorder_writes() {
        let dir = std::env::temp_dir().join(format!("aic-rec-sweep-{}", std::process::id()));
        let path = dir.join("sweep.rrd");
        let mut run = crate::scenario::RunSpec::new("simo", 0.8, 0.7, 3)
            .resolve()
            .unwrap();
        run.steps = 200;
        let mut metrics = crate::sim::simulate(&run).unwrap().metrics;
        // Every metric, the settle time too, has a panel.
        metrics.tracking.settle_s = Some(1.0);
        let mut rec = SweepRecorder::create(&path, "unit", "{}").unwrap();
        for (index, system) in crate::scenario::SCENARIO_NAMES.iter().enumerate() {
            rec.run(index, system, system, Some(&metrics)).unwrap();
        }
        rec.finish("| table |").unwrap();
        let written = timed_entities(&path);
        let empty = panels_showing_nothing(&dashboard::sweep_dashboard(), &written);
        assert!(empty.is_empty(), "{empty:?} of {written:?}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_sample_of_the_wrong_shape_is_refused_not_recorded() {
        let dir = std::env::temp_dir().join(format!("aic-rec-shape-{}", std::process::id()));
        let meta = RecordingMeta {
            run: "s".into(),
            scenario: "simo".into(),
            n_x: 2,
            n_u: 1,
            dt_s: 0.01,
            total_steps: 3,
            spec_json: "{}".into(),
            resolved_json: String::new(),
        };
        let mut r = Recorder::create(&dir.join("s.rrd"), meta).unwrap();
        let short = TruthSample {
            step: 0,
            t_s: 0.0,
            x: &[1.0],
            x_d: &[0.5, 0.5],
            u_applied: &[0.1],
            sensor_dropped: false,
            actuator_dropped: false,
            command_missing: false,
            g: &[0.0, 1.0],
            sensor_lost: false,
            actuator_lost: false,
            sensor_delay_steps: 0,
            actuator_delay_steps: 0,
        };
        let err = r.truth(short).unwrap_err();
        assert!(
            matches!(
                err,
                RecordError::SampleShape {
                    what: "x",
                    expected: 2,
                    found: 1,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(r.truth_steps(), 0);
        assert_eq!(r.bad_payloads(), 1);
        assert_eq!(r.signals.table.len(), 0);
        assert!(r.signals.table.values.is_empty() && r.signals.table.present.is_empty());
        r.finish(&RunEnd {
            outcome: Outcome::Stopped,
            reason: None,
            steps: 0,
            metrics: None,
            stats: None,
            links: None,
        })
        .unwrap();
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn rerun_errors_keep_their_cause() {
        use std::error::Error as _;
        let err = app_id("").unwrap_err();
        assert!(err.to_string().contains("\"\""), "{err}");
        let cause = err.source().expect("a source");
        assert_eq!(cause.to_string(), "Application ID must not be empty");
    }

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
        let written = rec.finish(&result).unwrap();
        assert_eq!(written.truth_steps, 2500);
        assert_eq!(written.controller_steps, 2500);
        assert_eq!(written.bad_payloads, 0);
        assert_eq!(written.path, path);
        assert!(path.exists() && !path.with_extension("rrd.part").exists());
        assert!(std::fs::metadata(&path).unwrap().len() > 10_000);
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The messages of a file in order: each as its store's kind and, for
    /// chunks, the chunk's id.
    fn message_order(
        path: &Path,
    ) -> Vec<(
        rerun::external::re_log_types::StoreKind,
        Option<rerun::log::ChunkId>,
    )> {
        use rerun::external::re_log_encoding::DecoderApp;
        let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
        DecoderApp::decode_lazy(file)
            .map(|msg| {
                let msg = msg.unwrap();
                let chunk = match &msg {
                    LogMsg::ArrowMsg(_, arrow) => {
                        Some(rerun::log::Chunk::from_arrow_msg(arrow).unwrap().id())
                    }
                    _ => None,
                };
                (msg.store_id().kind(), chunk)
            })
            .collect()
    }

    #[test]
    fn the_blueprint_is_encoded_once_and_goes_first_in_every_recording() {
        use rerun::external::re_log_types::StoreKind;
        let dir = std::env::temp_dir().join(format!("aic-rec-bp-{}", std::process::id()));
        let mut run = crate::scenario::RunSpec::new("mimo", 0.8, 0.7, 3)
            .resolve()
            .unwrap();
        run.steps = 300;
        let mut orders = Vec::new();
        for name in ["a", "b"] {
            let path = dir.join(format!("{name}.rrd"));
            let mut rec = SimRecorder::new(&path, &run, name).unwrap();
            let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
            rec.finish(&result).unwrap();
            orders.push(message_order(&path));
        }
        for order in &orders {
            let blueprint = order
                .iter()
                .take_while(|(kind, _)| *kind == StoreKind::Blueprint)
                .count();
            assert!(blueprint > 50, "{blueprint} blueprint messages first");
            assert!(
                order[blueprint..]
                    .iter()
                    .all(|(kind, _)| *kind == StoreKind::Recording),
                "the recording follows the whole blueprint"
            );
        }
        let blueprint_chunks = |order: &[(StoreKind, Option<rerun::log::ChunkId>)]| -> Vec<_> {
            order
                .iter()
                .filter(|(kind, _)| *kind == StoreKind::Blueprint)
                .map(|(_, chunk)| *chunk)
                .collect()
        };
        assert_eq!(blueprint_chunks(&orders[0]), blueprint_chunks(&orders[1]));
        // The footer, the blueprint's part encoded once and the recording's
        // joined to it, indexes every chunk of both stores in file order.
        for (name, order) in ["a", "b"].iter().zip(&orders) {
            let file = std::fs::File::open(dir.join(format!("{name}.rrd"))).unwrap();
            let footer = tokio::runtime::Builder::new_current_thread()
                .build()
                .unwrap()
                .block_on(rerun::external::re_log_encoding::read_rrd_footer(&file))
                .unwrap()
                .expect("a footer");
            assert_eq!(footer.manifests.len(), 2, "{name}: one manifest per store");
            for (store_id, manifest) in &footer.manifests {
                let in_file: Vec<_> = order
                    .iter()
                    .filter(|(kind, _)| *kind == store_id.kind())
                    .filter_map(|(_, chunk)| *chunk)
                    .collect();
                assert!(!in_file.is_empty(), "{name}: {store_id:?}");
                let indexed: Vec<_> = manifest.col_chunk_id().unwrap().collect();
                assert_eq!(indexed, in_file, "{name}: {store_id:?}");
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_blueprint_after_the_data_is_refused() {
        let dir = std::env::temp_dir().join(format!("aic-rec-bp-late-{}", std::process::id()));
        let path = dir.join("late.rrd");
        let mut rec = open_rrd(&path, "aic-unit", "late").unwrap();
        rec.log_static("note", &TextLog::new("first")).unwrap();
        let dashboard = EntityNames::new("simo", 2, 1).dashboard();
        let err = write_blueprint(&mut rec, &dashboard).unwrap_err();
        assert!(
            matches!(err, RecordError::BlueprintNotFirst { .. }),
            "{err}"
        );
        assert!(err.to_string().contains("late.rrd.part"), "{err}");
        rec.close(&path).unwrap();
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
            resolved_json: String::new(),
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
            sensor_lost: step == 1,
            actuator_lost: false,
            sensor_delay_steps: 0,
            actuator_delay_steps: 0,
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
            sample_age_steps: 0,
            x_present: &[],
        };
        r.controller(0, 0.0, &tel(&[0.0, 2.0])).unwrap();
        r.truth(truth(0)).unwrap();
        r.truth(truth(1)).unwrap();
        r.truth(truth(1)).unwrap(); // a repeat is ignored
        r.controller(1, 0.01, &tel(&[1.0, 1.0])).unwrap();
        assert_eq!(r.truth_steps(), 2);
        let cosines = buffered(&r.signals.table, r.signals.layout.alignment());
        assert_eq!(cosines.len(), 2);
        assert_eq!(cosines[0], (0, 1.0));
        assert_eq!(cosines[1].0, 1);
        assert!((cosines[1].1 - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
        r.finish(&RunEnd {
            outcome: Outcome::Stopped,
            reason: None,
            steps: 2,
            metrics: None,
            stats: None,
            links: None,
        })
        .unwrap();
        std::fs::remove_dir_all(&dir).ok();
    }
}

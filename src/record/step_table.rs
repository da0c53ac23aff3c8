//! The recorder's step table ([`StepTable`]): signals by step, a field of
//! one struct component each, buffered row by row and written a chunk at a
//! time; and the floor under a recording's cost ([`write_floor`]), which
//! writes through the same table with nothing else to do.

use std::path::{Path, PathBuf};

use rerun::TimeColumn;

use super::writer::RrdWriter;
use super::{app_id, dashboard, RecordError, SeriesId, CHUNK_STEPS};

/// One signal of a [`StepTable`]: a field of its struct component.
#[derive(Debug)]
pub(super) struct Column {
    pub(super) id: SeriesId,
}

impl Column {
    pub(super) fn new(id: SeriesId) -> Result<Self, RecordError> {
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
pub(super) const TABLE_ROWS: usize = CHUNK_STEPS + TABLE_SLACK;

/// Signals by step: the fields of one struct component of one entity, a
/// row per step that any of them has a value at, rows in step order. Each
/// flush is one chunk, whose row ids and time columns all of them share; a
/// signal without a value at a row (an event that did not happen, a side
/// that did not report) is null there, which costs a bit, not a row.
///
/// Buffered row by row (a new row is one `resize`, a value one store) and
/// turned into columns when written.
#[derive(Debug)]
pub(super) struct StepTable {
    pub(super) entity: String,
    pub(super) steps: Vec<i64>,
    pub(super) times_s: Vec<f64>,
    pub(super) columns: Vec<Column>,
    /// The component all of them are fields of, [`dashboard::STEP_COMPONENT`].
    pub(super) descriptor: rerun::ComponentDescriptor,
    /// Row-major: `values[row * columns.len() + column]`, `0.0` where the
    /// row has none.
    pub(super) values: Vec<f64>,
    /// Whether each value is there, laid out as `values`.
    pub(super) present: Vec<bool>,
}

impl StepTable {
    pub(super) fn new(
        entity: String,
        ids: impl IntoIterator<Item = SeriesId>,
    ) -> Result<Self, RecordError> {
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

    pub(super) fn len(&self) -> usize {
        self.steps.len()
    }

    pub(super) fn width(&self) -> usize {
        self.columns.len()
    }

    /// The row of `step`, made (every signal absent) if there is none yet.
    pub(super) fn row(&mut self, step: u64, t_s: f64) -> usize {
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
    pub(super) fn set(&mut self, row: usize, column: usize, value: f64) {
        let cell = row * self.width() + column;
        self.values[cell] = value;
        self.present[cell] = true;
    }

    /// Signal `column` at `row`, if there.
    #[cfg(test)]
    pub(super) fn get(&self, row: usize, column: usize) -> Option<f64> {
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
    pub(super) fn flush(&mut self, rec: &mut RrdWriter, n: usize) -> Result<(), RecordError> {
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

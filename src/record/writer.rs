//! The `.rrd` file of a recording, written by the thread that owns it: every
//! chunk is built and encoded there and appended to the file, with no
//! `RecordingStream` in between.
//!
//! Why not the SDK's `RecordingStream` with its file sink: that pipeline
//! hands each chunk through three threads of its own (batcher, forwarder,
//! file writer) before it is encoded, and on a machine with two cores those
//! threads compete with the simulation loop and with each other; for a
//! recording whose chunks are already built whole (one per entity per
//! [`super::CHUNK_STEPS`] steps) batching buys nothing. The messages are the
//! ones the SDK would write — its `StoreInfo` and recording properties (from
//! `RecordingStreamBuilder::into_args`), the blueprint, the chunks — through
//! the same `re_log_encoding::Encoder` and options as its file sink
//! (compressed, with the footer's manifest), so readers see the same kind of
//! file.
//!
//! Rows logged with [`RrdWriter::log`] carry the timepoint they are given
//! and nothing else: no `log_time`/`log_tick` timelines (the SDK adds them
//! to rows; they held the wall clock, which made two recordings of the same
//! run differ).

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};

use rerun::external::re_log_encoding::{Encoder, EncodingOptions};
use rerun::external::re_log_types::{LogMsg, SetStoreInfo, StoreId};
use rerun::log::{Chunk, ChunkId, RowId};
use rerun::{AsComponents, EntityPath, SerializedComponentColumn, TimeColumn, TimePoint};

use super::RecordError;

/// Whether to end the file with the footer's manifest of every chunk (what
/// the SDK's file sink does by default). On: `rerun rrd verify` fails a
/// file without one ("Missing RRD footer"), although the viewer and the
/// SDK's `RrdReader` read it. It is the dearest part of writing: measured
/// without it, the recorder's thread took a third less CPU time and the
/// file 13 kB less per 1000 steps (it parses every chunk back and indexes
/// each of its columns, the blueprint's too).
const WRITE_FOOTER: bool = true;

/// The file a recording is being written into, as `….rrd.part`.
pub(crate) struct RrdWriter {
    encoder: Encoder<BufWriter<File>>,
    store_id: StoreId,
    part_path: PathBuf,
}

impl RrdWriter {
    /// Creates `part_path` and writes the recording store's info and
    /// properties as `builder` makes them.
    pub(crate) fn create(
        part_path: &Path,
        builder: rerun::RecordingStreamBuilder,
    ) -> Result<Self, RecordError> {
        let file = File::create(part_path).map_err(|e| RecordError::io(part_path, e))?;
        let mut encoder = Encoder::new_eager(
            rerun::external::re_build_info::CrateVersion::LOCAL,
            EncodingOptions::PROTOBUF_COMPRESSED,
            BufWriter::with_capacity(1 << 16, file),
        )
        .map_err(RecordError::write(part_path))?;
        if !WRITE_FOOTER {
            encoder.do_not_emit_footer();
        }
        let (_, store_info, properties, ..) = builder.into_args();
        let mut writer = Self {
            encoder,
            store_id: store_info.store_id.clone(),
            part_path: part_path.to_path_buf(),
        };
        writer.append(&LogMsg::SetStoreInfo(SetStoreInfo {
            row_id: *RowId::new(),
            info: store_info,
        }))?;
        if let Some(properties) = properties {
            let entity = EntityPath::properties();
            let chunk = Chunk::builder(entity.clone())
                .with_archetype(RowId::new(), TimePoint::default(), &properties)
                .build()
                .map_err(RecordError::chunk(&entity.to_string()))?;
            writer.send_chunk(chunk)?;
        }
        Ok(writer)
    }

    /// Appends a message as it is (the blueprint's, which name their own store).
    pub(crate) fn append(&mut self, msg: &LogMsg) -> Result<(), RecordError> {
        self.encoder
            .append(msg)
            .map(|_| ())
            .map_err(RecordError::write(&self.part_path))
    }

    pub(crate) fn send_chunk(&mut self, chunk: Chunk) -> Result<(), RecordError> {
        let msg = chunk
            .to_arrow_msg()
            .map_err(RecordError::chunk(&chunk.entity_path().to_string()))?;
        self.append(&LogMsg::ArrowMsg(self.store_id.clone(), msg))
    }

    /// Columns of values at the steps of `times`, as one chunk (what
    /// `RecordingStream::send_columns` builds).
    pub(crate) fn send_columns(
        &mut self,
        entity: &str,
        times: impl IntoIterator<Item = TimeColumn>,
        columns: impl IntoIterator<Item = SerializedComponentColumn>,
    ) -> Result<(), RecordError> {
        let indexes = times
            .into_iter()
            .map(|col| (*col.timeline().name(), col))
            .collect();
        let components = columns
            .into_iter()
            .map(|column| (column.descriptor, column.list_array))
            .collect();
        let chunk = Chunk::from_auto_row_ids(ChunkId::new(), entity.into(), indexes, components)
            .map_err(RecordError::chunk(entity))?;
        self.send_chunk(chunk)
    }

    /// One row of `archetype` at `at` (empty: static).
    pub(crate) fn log(
        &mut self,
        entity: &str,
        at: &TimePoint,
        archetype: &dyn AsComponents,
    ) -> Result<(), RecordError> {
        let chunk = Chunk::builder(entity)
            .with_archetype(RowId::new(), at.clone(), archetype)
            .build()
            .map_err(RecordError::chunk(entity))?;
        self.send_chunk(chunk)
    }

    pub(crate) fn log_static(
        &mut self,
        entity: &str,
        archetype: &dyn AsComponents,
    ) -> Result<(), RecordError> {
        self.log(entity, &TimePoint::default(), archetype)
    }

    /// Writes the end of the stream (with its footer), closes the file and
    /// gives it its name: a file at `path` is always complete.
    pub(crate) fn close(mut self, path: &Path) -> Result<PathBuf, RecordError> {
        self.encoder
            .finish()
            .map_err(RecordError::write(&self.part_path))?;
        let mut file = self
            .encoder
            .into_inner()
            .map_err(RecordError::write(&self.part_path))?;
        file.flush()
            .map_err(|e| RecordError::io(&self.part_path, e))?;
        drop(file);
        std::fs::rename(&self.part_path, path).map_err(|e| RecordError::io(path, e))?;
        Ok(path.to_path_buf())
    }
}

/// The timepoint of step `step` at `t_s` on both timelines.
pub(crate) fn at_step(step: i64, t_s: f64) -> TimePoint {
    let mut at = TimePoint::default();
    at.insert_cell("step", rerun::TimeCell::from_sequence(step));
    if let Ok(duration) = std::time::Duration::try_from_secs_f64(t_s) {
        at.insert_cell("sim_time", rerun::TimeCell::from(duration));
    }
    at
}

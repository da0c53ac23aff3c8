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
//! (compressed, with the footer's manifest of every chunk), so readers see
//! the same kind of file.
//!
//! The footer is indexed here rather than by the encoder, with the
//! encoder's own [`RrdManifestBuilder`] fed the spans the encoder reports,
//! so that a blueprint can be encoded and indexed once per process
//! ([`EncodedBlueprint`]) and then copied into every recording: it is the
//! same for every run of a scenario, and encoding and indexing its hundred
//! one-row chunks anew cost a recording about as much as a run's worth of
//! signals. For its index to hold, the blueprint goes first, right after the
//! stream's header (then the recording's store info, then its data). The
//! blueprint's part of the footer is encoded once too (its index of 158
//! columns took 3.6 ms to encode, on the recording's last stretch after the
//! loop has ended), and the writer frames the end of the stream itself, as
//! `Encoder::finish` does. `rerun rrd verify` (the end-to-end tests, CI)
//! checks the footer and every index entry against the chunk it points at.
//!
//! Rows logged with [`RrdWriter::log`] carry the timepoint they are given
//! and nothing else: no `log_time`/`log_tick` timelines (the SDK adds them
//! to rows; they held the wall clock, which made two recordings of the same
//! run differ).
//!
//! A recording's file is opened here too ([`open_rrd`]: written as
//! `….rrd.part` until [`RrdWriter::close`] renames it), and the dashboard
//! files are written through [`write_atomically`].

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rerun::external::re_build_info::CrateVersion;
use rerun::external::re_log_encoding::{
    CodecError, Compression, Encodable as _, Encoder, EncodingOptions, MessageHeader, MessageKind,
    RawRrdManifest, RrdFooter, RrdManifestBuilder, StreamFooter, StreamHeader, ToTransport as _,
};
use rerun::external::re_log_types::{ArrowMsg, LogMsg, SetStoreInfo, StoreId};
use rerun::log::{Chunk, ChunkId, RowId};
use rerun::{AsComponents, EntityPath, SerializedComponentColumn, TimeColumn, TimePoint};

use super::RecordError;

/// The SDK file sink's: messages LZ4-compressed.
const OPTIONS: EncodingOptions = EncodingOptions::PROTOBUF_COMPRESSED;
const COMPRESSION: Compression = OPTIONS.compression;

/// A message as the encoder writes it (compressed with [`COMPRESSION`]).
type TransportMsg = <LogMsg as rerun::external::re_log_encoding::ToTransport>::Output;

/// Where each store's chunks sit in the file, for the footer: what the
/// encoder's built-in footer records, by the same builder, from the same
/// spans.
struct FooterIndex {
    building: HashMap<StoreId, RrdManifestBuilder>,
    /// The end of the last message appended, in bytes from the file's
    /// start: where the footer's frame will begin.
    end_offset: u64,
}

/// Appends an encoded message (`$transport`) to `$encoder`, keeping
/// `$index`'s end of the file; gives its span in the file and its
/// uncompressed size, for the index. A macro, as the span's type is not
/// one that can be named from here.
macro_rules! append_transport {
    ($encoder:expr, $index:expr, $transport:expr) => {{
        // SAFETY: every message appended is compressed as the encoder was
        // told to (`COMPRESSION` is `OPTIONS`' own), and the footer this
        // disables is written by `RrdWriter::close` from the index (and,
        // for a blueprint's messages, from the part encoded with them).
        let appended = unsafe { $encoder.append_transport_without_footer($transport) };
        if let Ok((span, _)) = &appended {
            $index.end_offset = span.start + span.len;
        }
        appended
    }};
}

/// Appends `msg` to `encoder` and indexes it (chunks only, as the
/// encoder's own footer does), parsing a chunk back from its message.
fn append_indexed<W: std::io::Write>(
    encoder: &mut Encoder<W>,
    index: &mut FooterIndex,
    msg: &LogMsg,
) -> Result<TransportMsg, rerun::external::re_log_encoding::EncodeError> {
    let transport = msg.to_transport(COMPRESSION)?;
    let (span, uncompressed) = append_transport!(encoder, index, &transport)?;
    if let LogMsg::ArrowMsg(store_id, arrow) = msg {
        let batch = Chunk::from_arrow_msg(arrow).and_then(|c| c.to_chunk_batch())?;
        index
            .building
            .entry(store_id.clone())
            .or_default()
            .append(&batch, span, uncompressed)?;
    }
    Ok(transport)
}

/// A blueprint's messages, encoded and indexed once at the place they take
/// in every recording: right after the stream's header.
pub(crate) struct EncodedBlueprint {
    messages: Vec<TransportMsg>,
    /// The blueprint store's part of the footer, encoded ([`footer_part`]).
    footer_part: Vec<u8>,
}

impl EncodedBlueprint {
    /// Encodes `messages` (a blueprint store's, its activation last) as they
    /// will be written.
    pub(crate) fn encode(
        messages: &[LogMsg],
    ) -> Result<Self, rerun::external::re_log_encoding::EncodeError> {
        let mut encoder = Encoder::new_eager(CrateVersion::LOCAL, OPTIONS, std::io::sink())?;
        let mut index = FooterIndex::new();
        let messages = messages
            .iter()
            .map(|msg| append_indexed(&mut encoder, &mut index, msg))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            messages,
            footer_part: footer_part(index.finish()?)?,
        })
    }
}

impl FooterIndex {
    /// The index of a file holding just the stream's header.
    fn new() -> Self {
        Self {
            building: HashMap::new(),
            end_offset: StreamHeader::ENCODED_SIZE_BYTES as u64,
        }
    }

    fn finish(self) -> Result<Vec<(StoreId, RawRrdManifest)>, CodecError> {
        self.building
            .into_iter()
            .map(|(store_id, builder)| Ok((store_id.clone(), builder.build(store_id)?)))
            .collect()
    }
}

/// The stores' manifests as an encoded part of the footer (a protobuf
/// `RrdFooter`). Parts are joined end to end: in protobuf, two encoded
/// messages one after the other decode as one, a repeated field holding
/// the elements of both, so the footer of a blueprint's store and a
/// recording's is the blueprint's part, encoded once, then the recording's.
fn footer_part(manifests: Vec<(StoreId, RawRrdManifest)>) -> Result<Vec<u8>, CodecError> {
    let footer = RrdFooter {
        manifests: manifests.into_iter().collect(),
    };
    let mut out = Vec::new();
    footer.to_transport(())?.to_rrd_bytes(&mut out)?;
    Ok(out)
}

/// The end of a stream whose footer is `footer` and whose messages end at
/// `end_offset`, as `Encoder::finish` frames it: an `End` message holding
/// the footer, then the stream footer that points back at it.
fn end_of_stream(end_offset: u64, footer: &[u8]) -> Result<Vec<u8>, CodecError> {
    let mut out = Vec::with_capacity(footer.len() + 2 * MessageHeader::ENCODED_SIZE_BYTES);
    MessageHeader {
        kind: MessageKind::End,
        len: footer.len() as u64,
    }
    .to_rrd_bytes(&mut out)?;
    let footer_start = end_offset + out.len() as u64;
    out.extend_from_slice(footer);
    StreamFooter::from_rrd_footer_bytes(footer_start, footer).to_rrd_bytes(&mut out)?;
    Ok(out)
}

/// A recording store's first messages, not yet written.
struct PendingStore {
    info: LogMsg,
    properties: Option<Chunk>,
}

/// The file a recording is being written into, as `….rrd.part`.
pub(crate) struct RrdWriter {
    encoder: Encoder<BufWriter<File>>,
    index: FooterIndex,
    store_id: StoreId,
    /// The store's info and properties, held back until the blueprint (if
    /// any) has gone first; `None` once written.
    pending_store: Option<PendingStore>,
    /// The blueprint written first, for its part of the footer.
    blueprint: Option<Arc<EncodedBlueprint>>,
    part_path: PathBuf,
}

impl RrdWriter {
    /// Creates `part_path` with the stream's header; the recording store's
    /// info and properties (as `builder` makes them) follow the blueprint
    /// ([`Self::write_blueprint`]) or the first chunk.
    pub(crate) fn create(
        part_path: &Path,
        builder: rerun::RecordingStreamBuilder,
    ) -> Result<Self, RecordError> {
        let file = File::create(part_path).map_err(|e| RecordError::io(part_path, e))?;
        let encoder = Encoder::new_eager(
            CrateVersion::LOCAL,
            OPTIONS,
            BufWriter::with_capacity(1 << 16, file),
        )
        .map_err(RecordError::write(part_path))?;
        let (_, store_info, properties, ..) = builder.into_args();
        let store_id = store_info.store_id.clone();
        let properties = properties
            .map(|properties| {
                let entity = EntityPath::properties();
                Chunk::builder(entity.clone())
                    .with_archetype(RowId::new(), TimePoint::default(), &properties)
                    .build()
                    .map_err(RecordError::chunk(&entity.to_string()))
            })
            .transpose()?;
        let info = LogMsg::SetStoreInfo(SetStoreInfo {
            row_id: *RowId::new(),
            info: store_info,
        });
        Ok(Self {
            encoder,
            index: FooterIndex::new(),
            store_id,
            pending_store: Some(PendingStore { info, properties }),
            blueprint: None,
            part_path: part_path.to_path_buf(),
        })
    }

    /// Writes `blueprint` as it was encoded: only as the file's first
    /// messages, where its index holds.
    pub(crate) fn write_blueprint(
        &mut self,
        blueprint: &Arc<EncodedBlueprint>,
    ) -> Result<(), RecordError> {
        if self.pending_store.is_none() {
            return Err(RecordError::BlueprintNotFirst {
                path: self.part_path.clone(),
            });
        }
        // Indexed by `EncodedBlueprint::encode` at this very place, right
        // after the stream's header.
        for msg in &blueprint.messages {
            append_transport!(self.encoder, self.index, msg)
                .map_err(RecordError::write(&self.part_path))?;
        }
        self.blueprint = Some(Arc::clone(blueprint));
        self.start_store()
    }

    /// Writes the store's info and properties, once.
    fn start_store(&mut self) -> Result<(), RecordError> {
        let Some(PendingStore { info, properties }) = self.pending_store.take() else {
            return Ok(());
        };
        append_indexed(&mut self.encoder, &mut self.index, &info)
            .map_err(RecordError::write(&self.part_path))?;
        properties.map_or(Ok(()), |chunk| self.append_chunk(chunk))
    }

    pub(crate) fn send_chunk(&mut self, chunk: Chunk) -> Result<(), RecordError> {
        self.start_store()?;
        self.append_chunk(chunk)
    }

    /// Encodes `chunk`, appends it and indexes it. Its Arrow batch is built
    /// once, for the message and for the index (`Chunk::to_arrow_msg` would
    /// build and check it again).
    fn append_chunk(&mut self, chunk: Chunk) -> Result<(), RecordError> {
        let batch = chunk
            .to_chunk_batch()
            .map_err(RecordError::chunk(&chunk.entity_path().to_string()))?;
        let msg = LogMsg::ArrowMsg(
            self.store_id.clone(),
            ArrowMsg {
                chunk_id: chunk.id().as_tuid(),
                batch: (&batch).into(),
                on_release: None,
            },
        );
        let write = |e| RecordError::write(&self.part_path)(e);
        let transport = msg.to_transport(COMPRESSION).map_err(|e| write(e.into()))?;
        let (span, uncompressed) =
            append_transport!(self.encoder, self.index, &transport).map_err(write)?;
        self.index
            .building
            .entry(self.store_id.clone())
            .or_default()
            .append(&batch, span, uncompressed)
            .map_err(|e| write(e.into()))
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

    /// Writes the end of the stream with its footer (the index of every
    /// chunk), closes the file and gives it its name: a file at `path` is
    /// always complete.
    pub(crate) fn close(mut self, path: &Path) -> Result<PathBuf, RecordError> {
        self.start_store()?;
        let codec = |e: CodecError| RecordError::write(&self.part_path)(e.into());
        let end_offset = self.index.end_offset;
        // The footer indexes every chunk of the file, by the encoder's own
        // builder from the spans the encoder reported.
        let mut footer = self
            .blueprint
            .as_ref()
            .map_or_else(Vec::new, |b| b.footer_part.clone());
        footer.extend(footer_part(self.index.finish().map_err(codec)?).map_err(codec)?);
        let end = end_of_stream(end_offset, &footer).map_err(codec)?;
        let mut file = self
            .encoder
            .into_inner()
            .map_err(RecordError::write(&self.part_path))?;
        file.write_all(&end)
            .and_then(|()| file.flush())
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

/// Writes a file through a temporary sibling and a rename: readers see the old
/// file or the new one, never half of one.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), RecordError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| RecordError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| RecordError::io(path, e))
}

/// `id` as a Rerun application id.
pub(super) fn app_id(
    id: &str,
) -> Result<rerun::external::re_log_types::ApplicationId, RecordError> {
    rerun::external::re_log_types::ApplicationId::try_new(id).map_err(|source| {
        RecordError::ApplicationId {
            id: id.to_string(),
            source,
        }
    })
}

/// Opens `path.rrd.part` for writing a recording of `application_id`;
/// [`RrdWriter::close`] moves it to `path` once complete.
pub(super) fn open_rrd(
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

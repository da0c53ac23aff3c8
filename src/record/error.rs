//! Why a recording, a blueprint or a dashboard file could not be written:
//! one error type for the module, each variant naming what failed.

use std::path::{Path, PathBuf};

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
    pub(super) fn chunk(entity: &str) -> impl FnOnce(rerun::log::ChunkError) -> Self + '_ {
        move |source| Self::Chunk {
            entity: entity.to_string(),
            source,
        }
    }
    /// The error of writing into the file at `path`, for `map_err`.
    pub(super) fn write(
        path: &Path,
    ) -> impl FnOnce(rerun::external::re_log_encoding::EncodeError) -> Self + '_ {
        move |source| Self::Write {
            path: path.to_path_buf(),
            source,
        }
    }
    /// The error of serialising the values of `entity`, for `map_err`.
    pub(super) fn serialize(entity: &str) -> impl FnOnce(rerun::SerializationError) -> Self + '_ {
        move |source| Self::Serialize {
            entity: entity.to_string(),
            source,
        }
    }
    pub(super) fn blueprint(
        application_id: &str,
    ) -> impl FnOnce(rerun::RecordingStreamError) -> Self + '_ {
        move |source| Self::Blueprint {
            application_id: application_id.to_string(),
            source,
        }
    }
}

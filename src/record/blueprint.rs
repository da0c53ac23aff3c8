//! A dashboard's blueprint as recordings and `.rbl` files carry it: its
//! store's messages, marked as the application's default, encoded once per
//! process and copied into every recording.

use std::sync::Arc;

use rerun::external::re_log_types::LogMsg;

use super::writer::{EncodedBlueprint, RrdWriter};
use super::{app_id, Dashboard, RecordError};

/// Every blueprint here is shown at once and kept as its application's default.
const AS_DEFAULT: rerun::blueprint::BlueprintActivation = rerun::blueprint::BlueprintActivation {
    make_active: true,
    make_default: true,
};

/// Writes `dashboard`'s blueprint as the recording's default, as the
/// file's first messages: the store's messages first, the command that
/// makes it the default last (the viewer activates a blueprint once it has
/// all of it).
pub(super) fn write_blueprint(
    writer: &mut RrdWriter,
    dashboard: &Dashboard,
) -> Result<(), RecordError> {
    writer.write_blueprint(&encoded_blueprint(dashboard)?)
}

/// A dashboard's blueprint as a recording carries it, built and encoded
/// once per process and dashboard: building one runs a recording stream of
/// its own, and encoding and indexing its chunks cost a recording about as
/// much as its data.
pub(super) fn encoded_blueprint(
    dashboard: &Dashboard,
) -> Result<Arc<EncodedBlueprint>, RecordError> {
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

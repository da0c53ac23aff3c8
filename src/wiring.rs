//! Where the services are put together, the one place that knows every
//! observer: a controller service with the run registry, the recorder and
//! the live progress the REST API reads ([`start_controller`]), and the
//! embedded default — a plant service and such a controller on one zenoh
//! session in this process ([`start_embedded`]: `aic demo`, `aic up`, and the
//! tests that need both services without a network).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use zenoh::Session;

use crate::bus::controller::ControllerService;
use crate::bus::plant::{serve_catalog, PlantOptions};
use crate::bus::{BusConfig, BusError, KeySpace};
use crate::model::PlantCatalog;
use crate::observe::{LiveRuns, RunObserver};
use crate::record::service::Recording;
use crate::registry::{self, RunFiles, RunFolders};

/// A controller service with its observers.
#[derive(Clone)]
pub struct ControllerStack {
    pub service: Arc<ControllerService>,
    /// Where each run is, for the REST API.
    pub live: Arc<LiveRuns>,
    /// Where the runs' files and recordings go; `None`: nowhere.
    pub runs_dir: Option<PathBuf>,
}

/// Starts the controller service `id` on `session`. With `runs_dir`, every
/// run leaves its files there (and its recording, unless asked not to);
/// runs left unfinished by an earlier service on that folder are marked
/// failed, and run ids continue after the highest there.
pub async fn start_controller(
    session: Session,
    keys: KeySpace,
    id: &str,
    runs_dir: Option<PathBuf>,
) -> Result<ControllerStack, BusError> {
    let live = Arc::new(LiveRuns::default());
    // The run's folder is claimed before anyone writes into it; then the
    // recorder: a run's files say it ended once its recording is complete.
    let mut observers: Vec<Arc<dyn RunObserver>> = Vec::new();
    let mut first_run_number = 1;
    if let Some(dir) = &runs_dir {
        for run in registry::recover(dir) {
            tracing::warn!(run = %run, "marked failed: it was running when its service stopped");
        }
        first_run_number = registry::first_free_run_number(dir, id);
        observers.push(Arc::new(RunFolders {
            runs_dir: dir.clone(),
        }));
        observers.push(Arc::new(Recording {
            runs_dir: dir.clone(),
        }));
        observers.push(Arc::new(RunFiles {
            runs_dir: dir.clone(),
        }));
    }
    observers.push(live.clone());
    let service =
        ControllerService::start(session, keys, id.to_string(), observers, first_run_number)
            .await?;
    Ok(ControllerStack {
        service,
        live,
        runs_dir,
    })
}

/// Both services, running.
pub struct Embedded {
    pub session: Session,
    pub controller: ControllerStack,
    plant: tokio::task::JoinHandle<Result<(), BusError>>,
    stop: tokio::sync::watch::Sender<bool>,
}

/// Opens a session with `config`, starts the plant service `plant_id` (of
/// the presets) and the controller service `controller_id` on it (its runs'
/// files in `runs_dir`), and waits until the controller sees the plant.
pub async fn start_embedded(
    config: &BusConfig,
    keys: KeySpace,
    plant_id: &str,
    controller_id: &str,
    runs_dir: Option<PathBuf>,
) -> Result<Embedded, BusError> {
    let catalog = Arc::new(PlantCatalog::presets());
    start_embedded_with(config, keys, plant_id, controller_id, runs_dir, catalog).await
}

/// [`start_embedded`] with the plant service serving `catalog`'s models.
pub async fn start_embedded_with(
    config: &BusConfig,
    keys: KeySpace,
    plant_id: &str,
    controller_id: &str,
    runs_dir: Option<PathBuf>,
    catalog: Arc<PlantCatalog>,
) -> Result<Embedded, BusError> {
    let session = config.open().await?;
    let (stop, mut stopped) = tokio::sync::watch::channel(false);
    let plant = tokio::spawn(serve_catalog(
        session.clone(),
        keys.clone(),
        plant_id.to_string(),
        catalog,
        PlantOptions::default(),
        Default::default(),
        async move {
            let _ = stopped.wait_for(|s| *s).await;
        },
    ));
    let controller = start_controller(session.clone(), keys, controller_id, runs_dir).await?;
    if controller
        .service
        .wait_for_plant(Duration::from_secs(10))
        .await?
        .is_empty()
    {
        return Err(BusError::Protocol(format!(
            "the embedded plant service `{plant_id}` did not come up"
        )));
    }
    Ok(Embedded {
        session,
        controller,
        plant,
        stop,
    })
}

impl Embedded {
    /// Stops the plant service (its runs end) and waits for it.
    pub async fn shutdown(self) -> Result<(), BusError> {
        let _ = self.stop.send(true);
        self.plant
            .await
            .map_err(|e| BusError::Protocol(format!("the plant service task: {e}")))?
    }
}

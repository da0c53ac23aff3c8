//! The embedded default: a plant service and a controller service on one
//! zenoh session in this process (`aic demo`, `aic up`, and the tests that
//! need both services without a network).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use zenoh::Session;

use super::controller::ControllerService;
use super::plant::{serve_plant, PlantOptions};
use super::{BusConfig, BusError, KeySpace};

/// Both services, running.
pub struct Embedded {
    pub session: Session,
    pub controller: Arc<ControllerService>,
    plant: tokio::task::JoinHandle<Result<(), BusError>>,
    stop: tokio::sync::watch::Sender<bool>,
}

/// Opens a session with `config`, starts the plant service `plant_id` and the
/// controller service `controller_id` on it (recording into `runs_dir`), and
/// waits until the controller sees the plant.
pub async fn start_embedded(
    config: &BusConfig,
    keys: KeySpace,
    plant_id: &str,
    controller_id: &str,
    runs_dir: Option<PathBuf>,
) -> Result<Embedded, BusError> {
    let session = config.open().await?;
    let (stop, mut stopped) = tokio::sync::watch::channel(false);
    let plant = tokio::spawn(serve_plant(
        session.clone(),
        keys.clone(),
        plant_id.to_string(),
        PlantOptions::default(),
        Default::default(),
        async move {
            let _ = stopped.wait_for(|s| *s).await;
        },
    ));
    let controller =
        ControllerService::start(session.clone(), keys, controller_id.to_string(), runs_dir)
            .await?;
    if controller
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

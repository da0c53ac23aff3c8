//! The controller service of one session: its liveliness token, its
//! observers, and the ids of its runs. A run's id is claimed in one step
//! under one lock ([`ControllerService::claim_id`]) before anything of the
//! run exists, so that of two starts with the same id one is refused before
//! it can touch the other's keys or files.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use zenoh::qos::CongestionControl;
use zenoh::Session;

use super::batches::BatchLink;
use super::error::StartError;
use super::handle::RunHandle;
use crate::bus::keys::{check_chunk, KeySpace};
use crate::bus::messages::{encode, ControlCommand, ControlEvent, VERSION};
use crate::bus::session::BusError;
use crate::bus::traffic::{FrameKey, Traffic};
use crate::error::FieldError;
use crate::observe::{lock, RunObserver};

/// How long a query to a plant may take.
pub const QUERY_TIMEOUT: Duration = Duration::from_secs(5);

/// Counters of the whole service.
#[derive(Debug, Default)]
pub struct ControllerCounters {
    pub bad_payloads: AtomicU64,
    pub runs_started: AtomicU64,
    /// What its runs put (command, telemetry, status, control) and received
    /// (sensor, truth, status; a served law's commands), per key.
    pub traffic: Traffic,
}

/// The runs of a service that have not ended, by id: `None` while a run is
/// starting (its id is taken), its handle once its plant took it.
pub(super) type Runs = Arc<Mutex<HashMap<String, Option<RunHandle>>>>;

/// The controller service of one session.
pub struct ControllerService {
    pub(super) session: Session,
    pub(super) keys: KeySpace,
    pub(super) id: String,
    pub(super) runs: Runs,
    next_run: AtomicU64,
    pub counters: Arc<ControllerCounters>,
    pub(super) observers: Vec<Arc<dyn RunObserver>>,
    /// Its batches on each plant that batches its runs, by plant id and lane.
    pub(super) batches: Mutex<HashMap<(String, usize), Arc<BatchLink>>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl ControllerService {
    /// Starts the service. Each run is told to `observers`, in this order;
    /// run ids it makes up are `{id}-{n}` from `first_run_number` on.
    pub async fn start(
        session: Session,
        keys: KeySpace,
        id: String,
        observers: Vec<Arc<dyn RunObserver>>,
        first_run_number: u64,
    ) -> Result<Arc<Self>, BusError> {
        check_chunk("controller id", &id)?;
        let token = session
            .liveliness()
            .declare_token(keys.alive_controller(&id))
            .await?;
        Ok(Arc::new(Self {
            session,
            keys,
            id,
            runs: Arc::default(),
            next_run: AtomicU64::new(first_run_number),
            counters: Arc::default(),
            observers,
            batches: Mutex::default(),
            _token: token,
        }))
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    /// The session it speaks on.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The key space it speaks.
    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

    /// The handle of a run this service started and that has not ended.
    pub fn run(&self, run: &str) -> Option<RunHandle> {
        lock(&self.runs).get(run).cloned().flatten()
    }

    /// Asks the plant to stop a run.
    pub async fn stop_run(&self, run: &str) -> Result<(), BusError> {
        let event = encode(&ControlEvent {
            v: VERSION,
            run: run.to_string(),
            command: ControlCommand::Stop,
        });
        let bytes = event.len();
        self.session
            .put(self.keys.control(run), event)
            .congestion_control(CongestionControl::Block)
            .await?;
        self.counters.traffic.sent(FrameKey::Control, bytes);
        Ok(())
    }

    /// Takes the run id `run_id` (or the next `{id}-{n}`) for a run about to
    /// start: refused when a run of this service that has not ended has it,
    /// or a start of one is under way.
    pub(super) fn claim_id(&self, run_id: Option<String>) -> Result<IdClaim, StartError> {
        let run = match run_id {
            Some(r) => r,
            None => format!(
                "{}-{}",
                self.id,
                self.next_run.fetch_add(1, Ordering::Relaxed)
            ),
        };
        check_chunk("run id", &run).map_err(|e| FieldError::new("run", e.to_string()))?;
        let mut runs = lock(&self.runs);
        if runs.contains_key(&run) {
            return Err(StartError::Duplicate(run));
        }
        runs.insert(run.clone(), None);
        Ok(IdClaim {
            runs: self.runs.clone(),
            run,
            kept: false,
        })
    }
}

/// A run id taken for a start: given back when the start fails (dropped),
/// kept with the run's handle when it succeeds ([`IdClaim::keep`]); the
/// run's task gives it back when the run has ended.
pub(super) struct IdClaim {
    runs: Runs,
    pub run: String,
    kept: bool,
}

impl IdClaim {
    pub fn keep(mut self, handle: RunHandle) {
        lock(&self.runs).insert(self.run.clone(), Some(handle));
        self.kept = true;
    }
}

impl Drop for IdClaim {
    fn drop(&mut self) {
        if !self.kept {
            lock(&self.runs).remove(&self.run);
        }
    }
}

//! The controller service: one AIC instance per run, driven only by the
//! run's `sensor` frames; it publishes `command` and `telemetry`, follows the
//! plant's `truth` and `status` to report the run's metrics, and watches the
//! plant's liveliness token. It tells each run's life to its observers
//! ([`crate::observe`]) — run files, recorder, live progress — and knows none
//! of them by name. [`ControllerService::start_run`] is the entry point the
//! REST API calls.
//!
//! The parts, in the order a run meets them: the service and its run ids
//! ([`service`]), what it asks the plants ([`plants`]), a run's start in its
//! steps — resolve, choose the plant, tell the observers, declare the keys,
//! request ([`start`], failing with a [`StartError`]), a law another
//! controller service serves ([`served`]) — the steps of a run in
//! the bus's callbacks ([`steps`]; a plant's batch of them, [`batches`]), the task that watches a run to its end
//! ([`watch`]), and the handle whoever started it holds ([`handle`]).

mod batches;
mod error;
mod handle;
mod plants;
mod served;
mod service;
mod start;
mod steps;
mod watch;

pub use error::StartError;
pub use handle::{RunHandle, RunProgress};
pub use plants::PlantInfo;
pub use service::{ControllerCounters, ControllerService, QUERY_TIMEOUT};
pub use watch::SENSOR_SILENCE;

//! The executor of a sweep over the bus ([`OverTheBus`]): each run of the
//! grid through the controller service on the least-loaded alive plant (of
//! the sweep's `plants`, when it names some), waiting while every plant is
//! full and trying a run again when its plant failed it.

use std::sync::Arc;

use crate::bus::controller::{ControllerService, StartError};
use crate::run::Outcome;
use crate::scenario::RunSpec;
use crate::sim::Trajectory;
use crate::sweep::{CellRun, Executor, MAX_ATTEMPTS};

/// Runs each spec over the bus through a controller service, from the
/// grid's own threads (each blocks on the runtime for its run).
pub struct OverTheBus {
    pub runtime: tokio::runtime::Handle,
    pub controller: Arc<ControllerService>,
    /// Whether each run is recorded.
    pub record: bool,
    /// The plants to run on; any alive one when empty.
    pub plants: Vec<String>,
}

/// How long a sweep waits between tries of a run, and for a plant to have
/// room when all are full.
const RETRY_PAUSE: std::time::Duration = std::time::Duration::from_millis(200);
/// How long a run may wait for a plant with room before it fails.
const BUSY_PATIENCE: std::time::Duration = std::time::Duration::from_secs(600);

impl OverTheBus {
    /// One try: the run on the least-loaded plant, to its end.
    async fn try_once(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> (CellRun, Option<String>) {
        let patience = tokio::time::Instant::now() + BUSY_PATIENCE;
        loop {
            let start = self
                .controller
                .start_run_among(spec.clone(), None, self.record, &self.plants)
                .await;
            match start {
                Ok(handle) => {
                    started(&handle.run);
                    let plant = handle.plant.clone();
                    let report = handle.wait().await;
                    // A sweep keeps metrics, not trajectories: up to a
                    // thousand runs of them would stay in memory to its end.
                    let run = CellRun {
                        id: Some(report.run.clone()),
                        ending: report.ending(),
                        metrics: report.metrics,
                        trajectory: Trajectory::default(),
                        links: report.links,
                        attempts: Vec::new(),
                    };
                    return (run, Some(plant));
                }
                // Every plant is full: runs end, so wait for room.
                Err(StartError::Busy(_)) if tokio::time::Instant::now() < patience => {
                    tokio::time::sleep(RETRY_PAUSE).await;
                }
                Err(e) => {
                    tracing::warn!(error = %e, "a sweep run did not start");
                    // The plant it was sent to, when the bus failed on the way.
                    let plant = match &e {
                        StartError::PlantFailed { plant, .. } => Some(plant.clone()),
                        _ => None,
                    };
                    return (CellRun::not_started(format!("did not start: {e}")), plant);
                }
            }
        }
    }
}

impl Executor for OverTheBus {
    /// Runs the spec; a run that fails (its plant went away, the bus to it
    /// broke, it could not start) is tried again, on whichever plant is then
    /// least loaded, up to [`MAX_ATTEMPTS`] times. A run that finishes,
    /// diverges or is stopped is kept: those are the run's own.
    fn run(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> CellRun {
        self.runtime.block_on(async {
            let mut attempts = Vec::new();
            loop {
                let (mut run, plant) = self.try_once(spec, started).await;
                let failed = run.ending.outcome == Outcome::Failed;
                attempts.push(run.attempt(plant));
                if !failed || attempts.len() >= MAX_ATTEMPTS {
                    run.attempts = attempts;
                    return run;
                }
                tracing::info!(attempt = attempts.len(), reason = ?run.ending.reason, "a sweep run failed; running it again");
                tokio::time::sleep(RETRY_PAUSE).await;
            }
        })
    }
}

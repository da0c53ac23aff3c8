//! Observers of the controller service: whatever follows runs — the
//! registry's run files, the recorder, the REST API's live progress —
//! implements [`RunObserver`], and the service tells each run's
//! [`RunWatcher`]s its life: started, running on a plant, every step's
//! records (the plant side's [`TruthView`], the controller's [`Telemetry`]),
//! progress, and how it ended. The service knows none of them by name; they
//! are wired together in one place ([`crate::wiring`]). No bus types here: an
//! observer sees the same per-step records as the in-process loop's.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use crate::aic::Telemetry;
use crate::run::{Phase, RunReport};
use crate::scenario::{ResolvedRun, RunSpec};
use crate::sim::TruthView;

/// Locks a mutex whose data stays usable after a panic elsewhere: every
/// mutex here guards plain bookkeeping that no half-done update can break,
/// so a poisoned lock is taken as it is rather than spreading the panic into
/// a service.
pub fn lock<T: ?Sized>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// What a run is, as its observers hear when it is about to start.
#[derive(Debug, Clone, Copy)]
pub struct RunStart<'a> {
    pub run: &'a str,
    pub spec: &'a RunSpec,
    pub resolved: &'a ResolvedRun,
    /// Whether the run is to be recorded.
    pub record: bool,
}

impl RunStart<'_> {
    pub fn n_x(&self) -> usize {
        self.resolved.scenario.x0.len()
    }
    pub fn n_u(&self) -> usize {
        self.resolved.controller.n_u
    }
    pub fn total_steps(&self) -> u64 {
        self.resolved.steps as u64
    }
}

/// An observer could not take a run on (its files cannot be written, …):
/// the run is not started.
pub type ObserverError = Box<dyn std::error::Error + Send + Sync>;

/// The error an observer gives when another run has the id (the run
/// registry, whose folder for the id exists): the start is refused as a
/// duplicate, not as a failure of the observer.
#[derive(Debug, thiserror::Error)]
#[error("run `{0}` exists already")]
pub struct RunIdTaken(pub String);

/// Follows the runs of a controller service.
pub trait RunObserver: Send + Sync {
    /// A name for logs and errors (`registry`, `recorder`, …).
    fn name(&self) -> &'static str;
    /// A run is about to be requested from its plant: a watcher for it, or
    /// `None` to leave it alone. An error refuses the run.
    fn starting(&self, start: &RunStart<'_>) -> Result<Option<Arc<dyn RunWatcher>>, ObserverError>;
}

/// Follows one run. The step methods are called on the bus's receive
/// threads, once a step: they must not block. [`RunWatcher::ended`] is called
/// off the async runtime and may block (a recording is complete on disk when
/// it returns); watchers are told in the order their observers were wired.
pub trait RunWatcher: Send + Sync {
    /// The plant accepted the run.
    fn running(&self, _plant: &str) {}
    /// The plant refused the run: it never started, leave nothing behind.
    fn refused(&self) {}
    /// The plant side of a step.
    fn truth(&self, _step: &TruthView<'_>) {}
    /// The controller side of step `step` at `t_s`.
    fn telemetry(&self, _step: u64, _t_s: f64, _telemetry: &Telemetry<'_>) {}
    /// Steps done so far, a few times a second.
    fn progress(&self, _steps: u64) {}
    /// The run is over; a watcher may add to the report (its recording).
    fn ended(&self, _report: &mut RunReport) {}
}

/// Live progress of the runs a service has started that have not ended, for
/// the REST API: an observer like any other.
#[derive(Debug, Default)]
pub struct LiveRuns {
    runs: Arc<Mutex<HashMap<String, Arc<LiveRun>>>>,
}

/// Where one run is, as [`LiveRuns`] last heard.
#[derive(Debug)]
pub struct LiveRun {
    steps: AtomicU64,
    total_steps: u64,
    phase: Mutex<Phase>,
}

impl LiveRun {
    pub fn steps(&self) -> u64 {
        self.steps.load(Ordering::Relaxed)
    }
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }
    pub fn phase(&self) -> Phase {
        *lock(&self.phase)
    }
}

impl LiveRuns {
    pub fn get(&self, run: &str) -> Option<Arc<LiveRun>> {
        lock(&self.runs).get(run).cloned()
    }
    /// Runs that have not ended.
    pub fn active(&self) -> usize {
        lock(&self.runs)
            .values()
            .filter(|r| !r.phase().is_final())
            .count()
    }
}

impl RunObserver for LiveRuns {
    fn name(&self) -> &'static str {
        "live progress"
    }
    fn starting(&self, start: &RunStart<'_>) -> Result<Option<Arc<dyn RunWatcher>>, ObserverError> {
        let live = Arc::new(LiveRun {
            steps: AtomicU64::new(0),
            total_steps: start.total_steps(),
            phase: Mutex::new(Phase::Queued),
        });
        lock(&self.runs).insert(start.run.to_string(), live.clone());
        Ok(Some(Arc::new(LiveWatcher {
            run: start.run.to_string(),
            live,
            runs: self.runs.clone(),
        })))
    }
}

struct LiveWatcher {
    run: String,
    live: Arc<LiveRun>,
    runs: Arc<Mutex<HashMap<String, Arc<LiveRun>>>>,
}

impl RunWatcher for LiveWatcher {
    fn running(&self, _plant: &str) {
        *lock(&self.live.phase) = Phase::Running;
    }
    fn refused(&self) {
        self.forget();
    }
    fn progress(&self, steps: u64) {
        self.live.steps.store(steps, Ordering::Relaxed);
    }
    fn ended(&self, report: &mut RunReport) {
        self.live.steps.store(report.steps, Ordering::Relaxed);
        *lock(&self.live.phase) = Phase::Ended(report.outcome);
        // An ended run is the registry's to show: kept here, a service that
        // runs for months would keep one entry for every run it ever ran.
        self.forget();
    }
}

impl LiveWatcher {
    /// Drops this run's entry (and only this one's: the id may be taken again).
    fn forget(&self) {
        let mut runs = lock(&self.runs);
        if runs
            .get(&self.run)
            .is_some_and(|live| Arc::ptr_eq(live, &self.live))
        {
            runs.remove(&self.run);
        }
    }
}

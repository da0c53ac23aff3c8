//! What whoever started a run holds: its progress while it goes, its report
//! once it has ended.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::sync::watch;

use crate::run::{Ending, RunReport};

/// Progress of a run, watched by whoever started it.
#[derive(Debug, Clone, PartialEq)]
pub enum RunProgress {
    Running { steps: u64, total_steps: u64 },
    Done(Box<RunReport>),
}

/// A started run.
#[derive(Clone)]
pub struct RunHandle {
    pub run: String,
    pub plant: String,
    /// Steps done, counted in the sensor callback: an atomic, because a
    /// watch channel there would wake every waiter once a step.
    pub(super) steps: Arc<AtomicU64>,
    pub(super) total_steps: u64,
    /// The run's report, sent once, when the run is over.
    pub(super) report: watch::Receiver<Option<Box<RunReport>>>,
}

impl RunHandle {
    pub fn progress(&self) -> RunProgress {
        match &*self.report.borrow() {
            Some(report) => RunProgress::Done(report.clone()),
            None => RunProgress::Running {
                steps: self.steps.load(Ordering::Relaxed),
                total_steps: self.total_steps,
            },
        }
    }
    /// Waits for the end of the run.
    pub async fn wait(mut self) -> RunReport {
        loop {
            if let Some(report) = &*self.report.borrow() {
                return (**report).clone();
            }
            if self.report.changed().await.is_err() {
                // The task is gone without a report: only a panic gets here.
                return RunReport::without_steps(
                    &self.run,
                    &self.plant,
                    Ending::failed("the run's task ended without a report"),
                );
            }
        }
    }
}

//! One sweep of a service ([`Sweep`]): its view, kept in its folder as it
//! changes, run through an executor, resumed after a restart (only the runs
//! that had not ended), or failed saying why.

use std::sync::Mutex;

use super::recording::SweepRecording;
use super::SweepDir;
use crate::observe::lock;
use crate::run::{Outcome, Phase};
use crate::scenario::RunSpec;
use crate::sweep::{aggregate, run_grid, Executor, SweepState, SweepView};

/// One sweep of a service: its view, kept in its folder as it changes.
pub struct Sweep {
    pub(super) view: Mutex<SweepView>,
    pub(super) dir: Option<SweepDir>,
}

impl Sweep {
    /// The current view, with the table over the cells that have ended.
    pub fn view(&self) -> SweepView {
        let mut v = lock(&self.view).clone();
        if v.state == SweepState::Running {
            v.table = aggregate(&v.spec, &v.models, &v.runs);
        }
        v
    }

    /// Changes the view and keeps it in the sweep's folder.
    pub(super) fn update(&self, change: impl FnOnce(&mut SweepView)) {
        let mut view = lock(&self.view);
        change(&mut view);
        if let Some(dir) = &self.dir {
            if let Err(e) = dir.write(&view) {
                tracing::warn!(sweep = %view.id, error = %e, "writing the sweep");
            }
        }
    }

    /// Runs the whole grid through `executor` (blocking), then records and
    /// aggregates it.
    pub fn run(&self, specs: &[RunSpec], executor: &dyn Executor) {
        let all: Vec<usize> = (0..specs.len()).collect();
        self.run_only(specs, &all, executor);
    }

    /// Runs what a restart of the service cut short (blocking): the runs
    /// that had not ended, the ended ones kept as they are.
    pub fn resume(&self, executor: &dyn Executor) {
        let (spec, pending, total, models) = {
            let v = lock(&self.view);
            let pending: Vec<usize> = (0..v.runs.len())
                .filter(|&i| !v.runs[i].state.is_final())
                .collect();
            (v.spec.clone(), pending, v.runs.len(), v.models.clone())
        };
        match spec.run_specs_among(&models) {
            Ok(specs) if specs.len() == total => self.run_only(&specs, &pending, executor),
            Ok(specs) => self.fail(format!(
                "cannot resume it: its spec now makes {} runs, it had {total}",
                specs.len()
            )),
            Err(e) => self.fail(format!("cannot resume it: {e}")),
        }
    }

    /// Whether some run has not ended.
    pub fn has_pending_runs(&self) -> bool {
        lock(&self.view).runs.iter().any(|r| !r.state.is_final())
    }

    /// Ends the sweep as failed for `reason`, each run that had not ended
    /// failed with it, the table over the runs that had.
    pub fn fail(&self, reason: String) {
        self.update(|v| {
            for r in v.runs.iter_mut().filter(|r| !r.state.is_final()) {
                r.state = Phase::Ended(Outcome::Failed);
                r.reason = Some(reason.clone());
                v.done += 1;
                v.failed += 1;
            }
            v.table = aggregate(&v.spec, &v.models, &v.runs);
            v.reason = Some(reason);
            v.state = SweepState::Failed;
        });
    }

    /// Runs `specs[i]` for each `i` of `indices` (the runs of the view with
    /// those indices), records every ended run, and aggregates the grid.
    fn run_only(&self, specs: &[RunSpec], indices: &[usize], executor: &dyn Executor) {
        let (sweep_id, spec) = {
            let v = lock(&self.view);
            (v.id.clone(), v.spec.clone())
        };
        let recording = SweepRecording::create(
            self.dir.as_ref().map(|d| d.recording_path()).as_deref(),
            &sweep_id,
            &spec,
        );
        // A resumed sweep's recording is written anew: the runs it keeps first.
        for (i, r) in lock(&self.view).runs.iter().enumerate() {
            if r.state.is_final() {
                recording.run(i, r);
            }
        }
        let pending: Vec<RunSpec> = indices.iter().map(|&i| specs[i].clone()).collect();
        run_grid(
            &pending,
            spec.max_concurrent,
            executor,
            &|j, id| {
                self.update(|v| {
                    v.runs[indices[j]].id = Some(id.to_string());
                    v.runs[indices[j]].state = Phase::Running;
                })
            },
            &|j, run| {
                self.update(|v| {
                    let r = &mut v.runs[indices[j]];
                    r.ended(run);
                    recording.run(indices[j], r);
                    let failed = r.state != Phase::FINISHED;
                    v.done += 1;
                    if failed {
                        v.failed += 1;
                    }
                })
            },
        );
        let table = {
            let v = lock(&self.view);
            aggregate(&v.spec, &v.models, &v.runs)
        };
        let recording = recording.finish(&table);
        self.update(|v| {
            v.table = table;
            v.recording = recording;
            v.state = SweepState::Finished;
        });
    }
}

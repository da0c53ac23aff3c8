//! Where a service keeps its sweeps: each in its folder of the registry
//! (`runs/sweeps/{id}/sweep.json`, rewritten as each run ends, beside its
//! recording), so a finished sweep is served again after a restart and one
//! that a restart cut short is queued to resume: its ended runs kept, the
//! others run again ([`Sweeps::load`], [`Sweep::resume`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use super::Sweep;
use crate::error::FieldError;
use crate::model::ModelDescription;
use crate::observe::lock;
use crate::registry::{self, RegistryError};
use crate::run::{Outcome, Phase};
use crate::scenario::RunSpec;
use crate::sweep::{Attempt, SweepSpec, SweepState, SweepView};

/// A sweep's folder in the registry: `{runs_dir}/sweeps/{id}/` with
/// `sweep.json` (its view) and `recording.rrd`.
#[derive(Debug, Clone)]
pub struct SweepDir {
    pub dir: PathBuf,
}

impl SweepDir {
    pub fn new(runs_dir: &Path, id: &str) -> Self {
        Self {
            dir: runs_dir.join("sweeps").join(id),
        }
    }
    pub fn view_path(&self) -> PathBuf {
        self.dir.join("sweep.json")
    }
    pub fn recording_path(&self) -> PathBuf {
        self.dir.join("recording.rrd")
    }
    pub fn write(&self, view: &SweepView) -> Result<(), RegistryError> {
        registry::create_dir(&self.dir)?;
        registry::write_json(&self.view_path(), view)
    }
    pub fn read(&self) -> Result<SweepView, RegistryError> {
        registry::read_json(&self.view_path())
    }
}

/// The sweeps of a service, kept in `{runs_dir}/sweeps/` when it has one.
#[derive(Default)]
pub struct Sweeps {
    next: AtomicU64,
    runs_dir: Option<PathBuf>,
    /// The controller service whose sweeps these are.
    owner: Option<String>,
    sweeps: Mutex<BTreeMap<String, Arc<Sweep>>>,
    unfinished: Mutex<Vec<Arc<Sweep>>>,
}

impl Sweeps {
    /// The sweeps in `runs_dir` (none without one), for the controller
    /// service `owner` (`None`: any). A sweep of `owner` that was running
    /// when the service stopped is to be resumed ([`Sweeps::take_unfinished`]):
    /// its ended runs are kept, the others queued again, each run that was
    /// in flight with a failed attempt saying so. Another service's running
    /// sweep is served as it is.
    pub fn load(runs_dir: Option<PathBuf>, owner: Option<&str>) -> Self {
        let mut sweeps = BTreeMap::new();
        let mut unfinished = Vec::new();
        if let Some(entries) = runs_dir
            .as_ref()
            .and_then(|d| std::fs::read_dir(d.join("sweeps")).ok())
        {
            for entry in entries.filter_map(Result::ok) {
                let dir = SweepDir { dir: entry.path() };
                let Ok(mut view) = dir.read() else { continue };
                let ours =
                    owner.is_none() || view.controller.as_deref().is_none_or(|c| Some(c) == owner);
                let cut_short = view.state == SweepState::Running && ours;
                if cut_short {
                    view.resumes += 1;
                    for r in view.runs.iter_mut().filter(|r| !r.state.is_final()) {
                        if let Some(run) = r.id.take() {
                            r.attempts.push(Attempt {
                                run: Some(run),
                                plant: None,
                                outcome: Outcome::Failed,
                                reason: Some(
                                    "the controller service stopped during the run".into(),
                                ),
                            });
                        }
                        (r.state, r.reason, r.metrics) = (Phase::Queued, None, None);
                    }
                    if let Err(e) = dir.write(&view) {
                        tracing::warn!(sweep = %view.id, error = %e, "queueing the sweep's runs again");
                    }
                }
                let id = view.id.clone();
                let sweep = Arc::new(Sweep {
                    view: Mutex::new(view),
                    dir: Some(dir),
                });
                if cut_short {
                    unfinished.push(sweep.clone());
                }
                sweeps.insert(id, sweep);
            }
        }
        Self {
            next: AtomicU64::new(0),
            runs_dir,
            owner: owner.map(str::to_string),
            sweeps: Mutex::new(sweeps),
            unfinished: Mutex::new(unfinished),
        }
    }

    /// The sweeps a restart cut short, once: whoever takes them resumes
    /// ([`Sweep::resume`]) or fails ([`Sweep::fail`]) each.
    pub fn take_unfinished(&self) -> Vec<Arc<Sweep>> {
        std::mem::take(&mut *lock(&self.unfinished))
    }

    pub fn get(&self, id: &str) -> Option<Arc<Sweep>> {
        lock(&self.sweeps).get(id).cloned()
    }

    /// Every sweep's view, newest first.
    pub fn list(&self) -> Vec<SweepView> {
        let mut views: Vec<SweepView> = lock(&self.sweeps).values().map(|s| s.view()).collect();
        views.reverse();
        views
    }

    /// A new sweep of `spec`, queued (nothing runs until [`Sweep::run`]),
    /// with its grid; `models` describe its scenarios that are not presets.
    pub fn create(
        &self,
        spec: SweepSpec,
        models: Vec<ModelDescription>,
    ) -> Result<(Arc<Sweep>, Vec<RunSpec>), FieldError> {
        let specs = spec.run_specs_among(&models)?;
        let n = self.next.fetch_add(1, Ordering::Relaxed) + 1;
        let id = format!("sweep-{}-{n}", registry::now_unix_ms());
        let view = SweepView {
            id: id.clone(),
            state: SweepState::Running,
            reason: None,
            total: specs.len(),
            done: 0,
            failed: 0,
            runs: spec.queued_runs(&specs),
            table: BTreeMap::new(),
            recording: None,
            resumes: 0,
            controller: self.owner.clone(),
            models,
            spec,
        };
        let dir = self.runs_dir.as_deref().map(|d| SweepDir::new(d, &id));
        let sweep = Arc::new(Sweep {
            view: Mutex::new(view),
            dir,
        });
        sweep.update(|_| {});
        lock(&self.sweeps).insert(id, sweep.clone());
        Ok((sweep, specs))
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicUsize;

    use super::*;
    use crate::sim::simulate;
    use crate::sweep::{CellRun, Executor, InProcess};

    /// Runs a short grid in process and keeps it; a second service on the
    /// same folder serves it again; a sweep cut short resumes (or fails).
    #[test]
    fn sweeps_are_kept_in_the_registry_and_survive_a_restart() {
        let dir = std::env::temp_dir().join(format!("aic-sweep-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut spec = SweepSpec::paper(1, 0);
        spec.pairs.truncate(2);
        spec.duration = Some(0.5);
        let sweeps = Sweeps::load(Some(dir.clone()), Some("c1"));
        let (sweep, specs) = sweeps.create(spec.clone(), Vec::new()).unwrap();
        sweep.run(&specs, &InProcess);
        let done = sweep.view();
        assert_eq!(done.state, SweepState::Finished);
        assert_eq!((done.total, done.done, done.failed), (4, 4, 0));
        assert_eq!(done.table["simo"].len(), 2);
        assert!(done.recording.is_some());
        // The same numbers as running each spec alone.
        for (run, spec) in done.runs.iter().zip(&specs) {
            let alone = simulate(&spec.resolve().unwrap()).unwrap();
            assert_eq!(run.metrics, Some(alone.metrics));
        }
        // Cut short by a restart: one run ended, one in flight, two queued.
        let cut_short = |sweeps: &Sweeps| {
            let (cut, specs) = sweeps.create(spec.clone(), Vec::new()).unwrap();
            cut.update(|v| {
                v.runs[0].ended(&InProcess.run(&specs[0], &|_| {}));
                v.done = 1;
                v.runs[1].id = Some("c1-7".into());
                v.runs[1].state = Phase::Running;
            });
            cut.view().id
        };
        let (resumable, failing) = (cut_short(&sweeps), cut_short(&sweeps));

        // Another service on the same folder leaves c1's running sweeps be.
        let other = Sweeps::load(Some(dir.clone()), Some("c2"));
        assert!(other.take_unfinished().is_empty());
        let untouched = other.get(&resumable).unwrap().view();
        assert_eq!(
            (untouched.state, untouched.resumes),
            (SweepState::Running, 0)
        );
        assert_eq!(untouched.runs[1].state, Phase::Running);
        assert_eq!(untouched.controller.as_deref(), Some("c1"));

        let again = Sweeps::load(Some(dir.clone()), Some("c1"));
        assert_eq!(again.get(&done.id).unwrap().view(), done);
        let unfinished = again.take_unfinished();
        assert_eq!(unfinished.len(), 2);
        assert!(again.take_unfinished().is_empty(), "taken once");
        let queued = again.get(&resumable).unwrap().view();
        assert_eq!((queued.state, queued.resumes), (SweepState::Running, 1));
        assert_eq!(queued.runs[0].state, Phase::FINISHED);
        assert_eq!(queued.runs[1].state, Phase::Queued);
        assert_eq!(queued.runs[1].id, None);
        assert_eq!(queued.runs[1].attempts[0].run.as_deref(), Some("c1-7"));
        assert_eq!(queued.runs[1].attempts[0].outcome, Outcome::Failed);

        // Resumed, only the runs that had not ended run; the result is the
        // undisturbed sweep's.
        struct Counting(AtomicUsize);
        impl Executor for Counting {
            fn run(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> CellRun {
                self.0.fetch_add(1, Ordering::Relaxed);
                InProcess.run(spec, started)
            }
        }
        let counting = Counting(AtomicUsize::new(0));
        again.get(&resumable).unwrap().resume(&counting);
        assert_eq!(counting.0.load(Ordering::Relaxed), 3);
        let resumed = again.get(&resumable).unwrap().view();
        assert_eq!(resumed.state, SweepState::Finished);
        assert_eq!((resumed.total, resumed.done, resumed.failed), (4, 4, 0));
        assert_eq!(resumed.table, done.table);
        assert!(resumed.recording.is_some());
        for (r, d) in resumed.runs.iter().zip(&done.runs) {
            assert_eq!(r.metrics, d.metrics);
        }
        let tries: Vec<Outcome> = resumed.runs[1].attempts.iter().map(|a| a.outcome).collect();
        assert_eq!(tries, [Outcome::Failed, Outcome::Finished]);
        assert!(resumed.runs[2].attempts.is_empty());

        // One that cannot be resumed ends failed, saying why.
        again.get(&failing).unwrap().fail("no plant came up".into());
        let failed = again.get(&failing).unwrap().view();
        assert_eq!(failed.state, SweepState::Failed);
        assert_eq!(failed.reason.as_deref(), Some("no plant came up"));
        assert_eq!((failed.done, failed.failed), (4, 3));
        assert_eq!(failed.runs[0].state, Phase::FINISHED);
        assert_eq!(failed.runs[1].state, Phase::Ended(Outcome::Failed));

        // A third start: nothing left to resume, both served as they ended.
        let third = Sweeps::load(Some(dir.clone()), Some("c1"));
        assert!(third.take_unfinished().is_empty());
        assert_eq!(third.get(&resumable).unwrap().view(), resumed);
        assert_eq!(third.get(&failing).unwrap().view(), failed);
        assert_eq!(third.list().len(), 3);
        std::fs::remove_dir_all(&dir).ok();
    }
}

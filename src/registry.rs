//! The run registry on disk (DESIGN §7): `runs/{id}/spec.json`, `state.json`,
//! `metrics.json` and `recording.rrd`. [`RunFiles`], an observer of the
//! controller service, writes a run's files as it goes; the REST API lists and
//! serves them, also after a restart. Every file is written through a
//! temporary sibling and a rename, so a reader never sees half of one.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::observe::{lock, ObserverError, RunIdTaken, RunObserver, RunStart, RunWatcher};
use crate::run::{LoopStats, Outcome, Phase, RunReport};
use crate::scenario::{ResolvedValues, RunSpec};
use crate::sim::RunMetrics;

/// `state.json`: where a run is in its life.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunRecord {
    pub id: String,
    pub scenario: String,
    pub state: Phase,
    #[serde(default)]
    pub reason: Option<String>,
    /// The plant service that runs it.
    #[serde(default)]
    pub plant: Option<String>,
    pub steps: u64,
    pub total_steps: u64,
    /// Samples the recorder could not use (absent from older runs: 0).
    #[serde(default)]
    pub recording_bad_payloads: u64,
    pub created_unix_ms: u64,
    pub updated_unix_ms: u64,
}

/// `metrics.json`: the final metrics and the plant's loop statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunOutcome {
    pub metrics: Option<RunMetrics>,
    pub stats: Option<LoopStats>,
    /// What the sensor and actuator links did (absent from older runs, and
    /// when the plant did not say).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub links: Option<crate::sim::LinksStats>,
    /// Samples the recorder could not use, left out of the recording
    /// (absent from older runs: 0).
    #[serde(default)]
    pub recording_bad_payloads: u64,
    /// Bit-level digest of the trajectory (equal digests: equal runs).
    pub digest: String,
}

#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
}

pub fn now_unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The files of one run.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub dir: PathBuf,
}

/// Writes `value` as pretty JSON through a temporary sibling and a rename.
pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RegistryError> {
    let text = serde_json::to_vec_pretty(value).map_err(|source| RegistryError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    let tmp = path.with_extension("json.tmp");
    let io = |source| RegistryError::Io {
        path: path.to_path_buf(),
        source,
    };
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, RegistryError> {
    let bytes = std::fs::read(path).map_err(|source| RegistryError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_slice(&bytes).map_err(|source| RegistryError::Json {
        path: path.to_path_buf(),
        source,
    })
}

pub(crate) fn create_dir(dir: &Path) -> Result<(), RegistryError> {
    std::fs::create_dir_all(dir).map_err(|source| RegistryError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

impl RunDir {
    pub fn new(runs_dir: &Path, id: &str) -> Self {
        Self {
            dir: runs_dir.join(id),
        }
    }
    pub fn create(&self) -> Result<(), RegistryError> {
        create_dir(&self.dir)
    }
    /// Makes the run's folder, which must not exist yet, in one step (the
    /// runs folder is made if missing): `false` when it exists already.
    pub fn claim(&self) -> Result<bool, RegistryError> {
        if let Some(runs_dir) = self.dir.parent() {
            create_dir(runs_dir)?;
        }
        match std::fs::create_dir(&self.dir) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
            Err(source) => Err(RegistryError::Io {
                path: self.dir.clone(),
                source,
            }),
        }
    }
    pub fn spec_path(&self) -> PathBuf {
        self.dir.join("spec.json")
    }
    pub fn state_path(&self) -> PathBuf {
        self.dir.join("state.json")
    }
    pub fn metrics_path(&self) -> PathBuf {
        self.dir.join("metrics.json")
    }
    pub fn recording_path(&self) -> PathBuf {
        self.dir.join("recording.rrd")
    }
    /// The values the run was resolved to (`resolved.json`).
    pub fn resolved_path(&self) -> PathBuf {
        self.dir.join("resolved.json")
    }
    pub fn write_resolved(&self, values: &ResolvedValues) -> Result<(), RegistryError> {
        write_json(&self.resolved_path(), values)
    }
    /// `None` for a run from before `resolved.json` was written.
    pub fn resolved(&self) -> Option<ResolvedValues> {
        read_json(&self.resolved_path()).ok()
    }
    pub fn write_spec(&self, spec: &RunSpec) -> Result<(), RegistryError> {
        write_json(&self.spec_path(), spec)
    }
    pub fn write_state(&self, state: &RunRecord) -> Result<(), RegistryError> {
        write_json(&self.state_path(), state)
    }
    pub fn write_outcome(&self, outcome: &RunOutcome) -> Result<(), RegistryError> {
        write_json(&self.metrics_path(), outcome)
    }
    pub fn spec(&self) -> Result<RunSpec, RegistryError> {
        read_json(&self.spec_path())
    }
    pub fn state(&self) -> Result<RunRecord, RegistryError> {
        read_json(&self.state_path())
    }
    /// `None` until the run has ended.
    pub fn outcome(&self) -> Option<RunOutcome> {
        read_json(&self.metrics_path()).ok()
    }
    /// A run that never started (its plant refused it) leaves nothing behind.
    pub fn discard(&self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The first `n` such that no run `{service}-{n}` or later is in `runs_dir`:
/// run ids stay unique across restarts of a service that keeps its runs on disk.
pub fn first_free_run_number(runs_dir: &Path, service: &str) -> u64 {
    let Ok(entries) = std::fs::read_dir(runs_dir) else {
        return 1;
    };
    let prefix = format!("{service}-");
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()?
                .strip_prefix(&prefix)?
                .parse::<u64>()
                .ok()
        })
        .max()
        .map_or(1, |n| n + 1)
}

/// Every run in `runs_dir` (folders with a readable `state.json`), newest first.
pub fn list(runs_dir: &Path) -> Vec<RunRecord> {
    let Ok(entries) = std::fs::read_dir(runs_dir) else {
        return Vec::new();
    };
    let mut runs: Vec<RunRecord> = entries
        .filter_map(Result::ok)
        .filter(|e| e.path().is_dir())
        .filter_map(|e| read_json::<RunRecord>(&e.path().join("state.json")).ok())
        .collect();
    runs.sort_by(|a, b| {
        b.created_unix_ms
            .cmp(&a.created_unix_ms)
            .then_with(|| b.id.cmp(&a.id))
    });
    runs
}

/// Marks every run that was queued or running as failed: the service that ran
/// it is gone (called when a service starts on a runs folder). Returns their ids.
pub fn recover(runs_dir: &Path) -> Vec<String> {
    let mut failed = Vec::new();
    for mut state in list(runs_dir) {
        if state.state.is_final() {
            continue;
        }
        let was = state.state.name();
        state.state = Phase::Ended(Outcome::Failed);
        state.reason = Some(format!(
            "the service stopped while the run was {was} (at step {} of {})",
            state.steps, state.total_steps
        ));
        state.updated_unix_ms = now_unix_ms();
        if RunDir::new(runs_dir, &state.id).write_state(&state).is_ok() {
            failed.push(state.id);
        }
    }
    failed
}

/// The registry's claim on each run's id, told before every other observer
/// writes into the run's folder: the folder, made in one step. Of two starts
/// with one id (two services on one runs folder, or an id an earlier run
/// has) only one makes it; the other is refused ([`RunIdTaken`]) and leaves
/// the folder alone. A run that never starts gives its folder back.
#[derive(Debug, Clone)]
pub struct RunFolders {
    pub runs_dir: PathBuf,
}

impl RunObserver for RunFolders {
    fn name(&self) -> &'static str {
        "run registry"
    }
    fn starting(&self, start: &RunStart<'_>) -> Result<Option<Arc<dyn RunWatcher>>, ObserverError> {
        let dir = RunDir::new(&self.runs_dir, start.run);
        match dir.claim()? {
            true => Ok(Some(Arc::new(ClaimedFolder(dir)))),
            false => Err(RunIdTaken(start.run.to_string()).into()),
        }
    }
}

/// A run's folder, this start's own.
struct ClaimedFolder(RunDir);

impl RunWatcher for ClaimedFolder {
    fn refused(&self) {
        self.0.discard();
    }
}

/// The registry as an observer of the controller service: each run's files
/// in `{runs_dir}/{run}/`, `state.json` kept within a second of the run.
#[derive(Debug, Clone)]
pub struct RunFiles {
    pub runs_dir: PathBuf,
}

impl RunObserver for RunFiles {
    fn name(&self) -> &'static str {
        "run registry"
    }
    fn starting(&self, start: &RunStart<'_>) -> Result<Option<Arc<dyn RunWatcher>>, ObserverError> {
        let dir = RunDir::new(&self.runs_dir, start.run);
        dir.create()?;
        dir.write_spec(start.spec)?;
        dir.write_resolved(&start.resolved.values())?;
        let now = now_unix_ms();
        let record = RunRecord {
            id: start.run.to_string(),
            scenario: start.spec.scenario.clone(),
            state: Phase::Queued,
            reason: None,
            plant: None,
            steps: 0,
            total_steps: start.total_steps(),
            recording_bad_payloads: 0,
            created_unix_ms: now,
            updated_unix_ms: now,
        };
        dir.write_state(&record)?;
        Ok(Some(Arc::new(RunFilesWatcher {
            dir,
            record: Mutex::new((record, Instant::now())),
        })))
    }
}

/// How often a running run's `state.json` is brought up to date.
const STATE_EVERY: Duration = Duration::from_secs(1);

struct RunFilesWatcher {
    dir: RunDir,
    /// `state.json` as last written, and when.
    record: Mutex<(RunRecord, Instant)>,
}

impl RunFilesWatcher {
    fn update(&self, change: impl FnOnce(&mut RunRecord)) {
        let mut guard = lock(&self.record);
        let (record, written) = &mut *guard;
        change(record);
        record.updated_unix_ms = now_unix_ms();
        if let Err(e) = self.dir.write_state(record) {
            tracing::warn!(error = %e, "writing the run state");
        }
        *written = Instant::now();
    }
}

impl RunWatcher for RunFilesWatcher {
    fn running(&self, plant: &str) {
        self.update(|r| {
            r.state = Phase::Running;
            r.plant = Some(plant.to_string());
        });
    }
    fn refused(&self) {
        self.dir.discard();
    }
    fn progress(&self, steps: u64) {
        let due = {
            let (record, written) = &*lock(&self.record);
            written.elapsed() >= STATE_EVERY && steps != record.steps
        };
        if due {
            self.update(|r| r.steps = steps);
        }
    }
    fn ended(&self, report: &mut RunReport) {
        let outcome = RunOutcome {
            metrics: report.metrics,
            stats: report.plant_stats,
            links: report.links,
            recording_bad_payloads: report.recording_bad_payloads,
            digest: report.trajectory.digest(),
        };
        if let Err(e) = self.dir.write_outcome(&outcome) {
            tracing::warn!(error = %e, "writing the run metrics");
        }
        self.update(|r| {
            r.state = Phase::Ended(report.outcome);
            r.reason = report.reason.clone();
            r.steps = report.steps;
            r.recording_bad_payloads = report.recording_bad_payloads;
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(id: &str, created: u64, status: Phase) -> RunRecord {
        RunRecord {
            id: id.into(),
            scenario: "simo".into(),
            state: status,
            reason: None,
            plant: None,
            steps: 10,
            total_steps: 100,
            recording_bad_payloads: 0,
            created_unix_ms: created,
            updated_unix_ms: created,
        }
    }

    #[test]
    fn run_numbers_continue_after_the_highest_on_disk() {
        let dir = std::env::temp_dir().join(format!("aic-registry-ids-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(first_free_run_number(&dir, "c1"), 1);
        for name in ["c1-3", "c1-12", "c2-40", "c1-x", "sweeps"] {
            std::fs::create_dir_all(dir.join(name)).unwrap();
        }
        assert_eq!(first_free_run_number(&dir, "c1"), 13);
        assert_eq!(first_free_run_number(&dir, "c2"), 41);
        assert_eq!(first_free_run_number(&dir, "c3"), 1);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn lists_newest_first_and_recovers_interrupted_runs() {
        let dir = std::env::temp_dir().join(format!("aic-registry-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for (id, t, s) in [
            ("a", 1, Phase::FINISHED),
            ("b", 3, Phase::Running),
            ("c", 2, Phase::Queued),
        ] {
            let d = RunDir::new(&dir, id);
            d.create().unwrap();
            d.write_state(&state(id, t, s)).unwrap();
        }
        std::fs::create_dir_all(dir.join("not-a-run")).unwrap();
        let ids: Vec<String> = list(&dir).into_iter().map(|s| s.id).collect();
        assert_eq!(ids, ["b", "c", "a"]);
        let mut failed = recover(&dir);
        failed.sort();
        assert_eq!(failed, ["b", "c"]);
        let b = RunDir::new(&dir, "b").state().unwrap();
        assert_eq!(b.state, Phase::Ended(Outcome::Failed));
        assert!(b.reason.unwrap().contains("service stopped"));
        assert_eq!(
            RunDir::new(&dir, "a").state().unwrap().state,
            Phase::FINISHED
        );
        assert!(recover(&dir).is_empty());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_run_folder_is_claimed_once_and_a_refused_claim_leaves_it() {
        let dir = std::env::temp_dir().join(format!("aic-registry-claim-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = RunSpec::new("simo", 1.0, 1.0, 0);
        let resolved = spec.resolve().unwrap();
        let start = RunStart {
            run: "r1",
            spec: &spec,
            resolved: &resolved,
            record: false,
        };
        let folders = RunFolders {
            runs_dir: dir.clone(),
        };
        let files = RunFiles {
            runs_dir: dir.clone(),
        };
        let first = folders.starting(&start).unwrap().unwrap();
        files.starting(&start).unwrap();
        let second = folders
            .starting(&start)
            .err()
            .expect("a second claim is refused");
        assert!(second.downcast_ref::<RunIdTaken>().is_some(), "{second}");
        assert!(
            RunDir::new(&dir, "r1").state().is_ok(),
            "the first run's files stay"
        );
        // A run that never started gives its folder back, and the id is free again.
        first.refused();
        assert!(!dir.join("r1").exists());
        assert!(folders.starting(&start).unwrap().is_some());
        std::fs::remove_dir_all(&dir).ok();
    }
}

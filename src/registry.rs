//! The run registry on disk (DESIGN §7): `runs/{id}/spec.json`, `state.json`,
//! `metrics.json` and `recording.rrd`. The controller service writes a run's
//! files as it goes; the REST API lists and serves them, also after a
//! restart. Every file is written through a temporary sibling and a rename,
//! so a reader never sees half of one.

use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::bus::messages::LoopStats;
use crate::scenario::RunSpec;
use crate::sim::RunMetrics;

/// Where a run is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Accepted here, not yet by a plant.
    Queued,
    Running,
    Finished,
    Stopped,
    Failed,
    Diverged,
}

impl RunStatus {
    pub fn is_final(self) -> bool {
        !matches!(self, RunStatus::Queued | RunStatus::Running)
    }
}

/// `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunState {
    pub id: String,
    pub scenario: String,
    pub state: RunStatus,
    #[serde(default)]
    pub reason: Option<String>,
    /// The plant service that runs it.
    #[serde(default)]
    pub plant: Option<String>,
    pub steps: u64,
    pub total_steps: u64,
    pub created_unix_ms: u64,
    pub updated_unix_ms: u64,
}

/// `metrics.json`: the final metrics and the plant's loop statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunOutcome {
    pub metrics: Option<RunMetrics>,
    pub stats: Option<LoopStats>,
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

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RegistryError> {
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

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, RegistryError> {
    let bytes = std::fs::read(path).map_err(|source| RegistryError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_slice(&bytes).map_err(|source| RegistryError::Json {
        path: path.to_path_buf(),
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
        std::fs::create_dir_all(&self.dir).map_err(|source| RegistryError::Io {
            path: self.dir.clone(),
            source,
        })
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
    pub fn write_spec(&self, spec: &RunSpec) -> Result<(), RegistryError> {
        write_json(&self.spec_path(), spec)
    }
    pub fn write_state(&self, state: &RunState) -> Result<(), RegistryError> {
        write_json(&self.state_path(), state)
    }
    pub fn write_outcome(&self, outcome: &RunOutcome) -> Result<(), RegistryError> {
        write_json(&self.metrics_path(), outcome)
    }
    pub fn spec(&self) -> Result<RunSpec, RegistryError> {
        read_json(&self.spec_path())
    }
    pub fn state(&self) -> Result<RunState, RegistryError> {
        read_json(&self.state_path())
    }
    /// `None` until the run has ended.
    pub fn outcome(&self) -> Option<RunOutcome> {
        read_json(&self.metrics_path()).ok()
    }
}

/// Every run in `runs_dir` (folders with a readable `state.json`), newest first.
pub fn list(runs_dir: &Path) -> Vec<RunState> {
    let Ok(entries) = std::fs::read_dir(runs_dir) else {
        return Vec::new();
    };
    let mut runs: Vec<RunState> = entries
        .filter_map(Result::ok)
        .filter(|e| e.path().is_dir())
        .filter_map(|e| read_json::<RunState>(&e.path().join("state.json")).ok())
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
        let was = if state.state == RunStatus::Queued {
            "queued"
        } else {
            "running"
        };
        state.state = RunStatus::Failed;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn state(id: &str, created: u64, status: RunStatus) -> RunState {
        RunState {
            id: id.into(),
            scenario: "simo".into(),
            state: status,
            reason: None,
            plant: None,
            steps: 10,
            total_steps: 100,
            created_unix_ms: created,
            updated_unix_ms: created,
        }
    }

    #[test]
    fn lists_newest_first_and_recovers_interrupted_runs() {
        let dir = std::env::temp_dir().join(format!("aic-registry-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for (id, t, s) in [
            ("a", 1, RunStatus::Finished),
            ("b", 3, RunStatus::Running),
            ("c", 2, RunStatus::Queued),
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
        assert_eq!(b.state, RunStatus::Failed);
        assert!(b.reason.unwrap().contains("service stopped"));
        assert_eq!(
            RunDir::new(&dir, "a").state().unwrap().state,
            RunStatus::Finished
        );
        assert!(recover(&dir).is_empty());
        std::fs::remove_dir_all(&dir).ok();
    }
}

//! The key space of the bus (DESIGN §5), under a configurable prefix
//! (default `aic`). Every key is built here, so a prefix or a layout change is
//! one edit.

use super::traffic::FrameKey;
pub use crate::error::{check_chunk, KeyError};

pub const DEFAULT_PREFIX: &str = "aic";

/// Builds every key of one deployment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeySpace {
    prefix: String,
}

impl Default for KeySpace {
    fn default() -> Self {
        Self {
            prefix: DEFAULT_PREFIX.to_string(),
        }
    }
}

impl KeySpace {
    /// A prefix is one or more `/`-separated chunks, e.g. `aic` or `lab/test-7`.
    pub fn new(prefix: &str) -> Result<Self, KeyError> {
        for chunk in prefix.split('/') {
            check_chunk("key prefix", chunk)?;
        }
        Ok(Self {
            prefix: prefix.to_string(),
        })
    }
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
    pub fn models(&self, plant_id: &str) -> String {
        format!("{}/plants/{plant_id}/models", self.prefix)
    }
    /// The plant's load: its active runs and its capacity (a queryable).
    pub fn load(&self, plant_id: &str) -> String {
        format!("{}/plants/{plant_id}/load", self.prefix)
    }
    pub fn runs(&self, plant_id: &str) -> String {
        format!("{}/plants/{plant_id}/runs", self.prefix)
    }
    /// The sensor batches a plant sends for the runs of batch `batch` (one
    /// controller's runs stepped together).
    pub fn batch_sensor(&self, plant_id: &str, batch: &str) -> String {
        format!("{}/plants/{plant_id}/batches/{batch}/sensor", self.prefix)
    }
    /// The command batches that answer them.
    pub fn batch_command(&self, plant_id: &str, batch: &str) -> String {
        format!("{}/plants/{plant_id}/batches/{batch}/command", self.prefix)
    }
    /// `{prefix}/runs/{run}/{key}`: one of a run's keys (the names
    /// [`FrameKey`] counts traffic under).
    pub fn run_key(&self, run: &str, key: FrameKey) -> String {
        format!("{}/runs/{run}/{}", self.prefix, key.as_str())
    }
    pub fn sensor(&self, run: &str) -> String {
        self.run_key(run, FrameKey::Sensor)
    }
    pub fn command(&self, run: &str) -> String {
        self.run_key(run, FrameKey::Command)
    }
    pub fn truth(&self, run: &str) -> String {
        self.run_key(run, FrameKey::Truth)
    }
    pub fn telemetry(&self, run: &str) -> String {
        self.run_key(run, FrameKey::Telemetry)
    }
    pub fn control(&self, run: &str) -> String {
        self.run_key(run, FrameKey::Control)
    }
    pub fn status(&self, run: &str) -> String {
        self.run_key(run, FrameKey::Status)
    }
    pub fn alive_plant(&self, id: &str) -> String {
        format!("{}/alive/plant/{id}", self.prefix)
    }
    pub fn alive_controller(&self, id: &str) -> String {
        format!("{}/alive/controller/{id}", self.prefix)
    }
    /// A served controller's kinds (a queryable): the laws it offers.
    pub fn controller_kinds(&self, id: &str) -> String {
        format!("{}/controllers/{id}/kinds", self.prefix)
    }
    /// Every served controller's kinds.
    pub fn all_controller_kinds(&self) -> String {
        format!("{}/controllers/*/kinds", self.prefix)
    }
    /// A served controller's runs (a queryable): a run's law handed to it.
    pub fn controller_runs(&self, id: &str) -> String {
        format!("{}/controllers/{id}/runs", self.prefix)
    }
    /// Every plant's liveliness token.
    pub fn alive_plants(&self) -> String {
        format!("{}/alive/plant/*", self.prefix)
    }
    /// The plant id of a liveliness key, if it is one of this key space.
    pub fn plant_of_alive_key(&self, key: &str) -> Option<String> {
        key.strip_prefix(&format!("{}/alive/plant/", self.prefix))
            .filter(|id| !id.contains('/'))
            .map(str::to_string)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_contract() {
        let k = KeySpace::default();
        assert_eq!(k.models("p1"), "aic/plants/p1/models");
        assert_eq!(k.runs("p1"), "aic/plants/p1/runs");
        assert_eq!(k.sensor("r7"), "aic/runs/r7/sensor");
        assert_eq!(k.command("r7"), "aic/runs/r7/command");
        assert_eq!(k.truth("r7"), "aic/runs/r7/truth");
        assert_eq!(k.telemetry("r7"), "aic/runs/r7/telemetry");
        assert_eq!(
            k.batch_sensor("p1", "c1"),
            "aic/plants/p1/batches/c1/sensor"
        );
        assert_eq!(
            k.batch_command("p1", "c1"),
            "aic/plants/p1/batches/c1/command"
        );
        assert_eq!(k.control("r7"), "aic/runs/r7/control");
        assert_eq!(k.status("r7"), "aic/runs/r7/status");
        assert_eq!(k.alive_plant("p1"), "aic/alive/plant/p1");
        assert_eq!(k.alive_controller("c"), "aic/alive/controller/c");
        assert_eq!(k.controller_kinds("c"), "aic/controllers/c/kinds");
        assert_eq!(k.all_controller_kinds(), "aic/controllers/*/kinds");
        assert_eq!(k.controller_runs("c"), "aic/controllers/c/runs");
        assert_eq!(
            k.plant_of_alive_key("aic/alive/plant/p1").as_deref(),
            Some("p1")
        );
        assert_eq!(k.plant_of_alive_key("aic/alive/controller/p1"), None);
        let k = KeySpace::new("lab/t-1").unwrap();
        assert_eq!(k.sensor("r"), "lab/t-1/runs/r/sensor");
    }

    #[test]
    fn bad_chunks_are_named() {
        assert!(KeySpace::new("").is_err());
        assert!(KeySpace::new("a//b").is_err());
        let e = check_chunk("run id", "a*b").unwrap_err();
        assert_eq!(e.what, "run id");
        assert!(check_chunk("run id", "ok-1_2.3").is_ok());
    }
}

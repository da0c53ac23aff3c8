//! What the controller service asks the plant services: who is alive, what
//! each simulates, how busy each is, and which of them may take a run of a
//! model (the least loaded first).

use std::sync::atomic::Ordering;
use std::time::Duration;

use tokio::time::timeout;

use super::error::StartError;
use super::service::{ControllerService, QUERY_TIMEOUT};
use crate::bus::messages::{decode, LoadReply, ModelInfo, ModelsReply};
use crate::bus::session::BusError;

/// An alive plant service as `GET /plants` shows it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct PlantInfo {
    pub id: String,
    /// Its models (empty when they could not be read: see `error`).
    pub models: Vec<ModelInfo>,
    /// Its load, when it reports one.
    pub load: Option<LoadReply>,
    /// Why its models could not be read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl ControllerService {
    /// The ids of the plant services whose liveliness token is up.
    pub async fn alive_plants(&self) -> Result<Vec<String>, BusError> {
        let replies = self
            .session
            .liveliness()
            .get(self.keys.alive_plants())
            .timeout(QUERY_TIMEOUT)
            .await?;
        let mut ids = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                if let Some(id) = self.keys.plant_of_alive_key(sample.key_expr().as_str()) {
                    ids.push(id);
                }
            }
        }
        ids.sort();
        ids.dedup();
        Ok(ids)
    }

    /// Waits until at least one plant service is alive (or `within` passes).
    pub async fn wait_for_plant(&self, within: Duration) -> Result<Vec<String>, BusError> {
        let until = tokio::time::Instant::now() + within;
        loop {
            let alive = self.alive_plants().await?;
            if !alive.is_empty() || tokio::time::Instant::now() >= until {
                return Ok(alive);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Sends `payload` (or nothing) to the queryable `key` of plant `plant`
    /// and decodes its one reply; `what` names the query in errors.
    pub(super) async fn query_plant<T: serde::de::DeserializeOwned>(
        &self,
        plant: &str,
        key: String,
        payload: Option<Vec<u8>>,
        what: &str,
    ) -> Result<T, BusError> {
        let mut query = self.session.get(key).timeout(QUERY_TIMEOUT);
        if let Some(payload) = payload {
            query = query.payload(payload);
        }
        let replies = query.await?;
        let reply = timeout(QUERY_TIMEOUT, replies.recv_async())
            .await
            .ok()
            .and_then(Result::ok)
            .ok_or_else(|| BusError::Protocol(format!("plant `{plant}` did not answer {what}")))?;
        let sample = reply.result().map_err(|e| {
            BusError::Protocol(format!(
                "plant `{plant}` answered {what} with an error: {e:?}"
            ))
        })?;
        decode(&sample.payload().to_bytes()).map_err(|source| BusError::Codec {
            what: format!("plant `{plant}`'s answer to {what}"),
            source,
        })
    }

    /// The models of a plant service.
    pub async fn models(&self, plant: &str) -> Result<ModelsReply, BusError> {
        self.query_plant(plant, self.keys.models(plant), None, "its models query")
            .await
    }

    /// How busy a plant service is. A plant that does not answer (an older
    /// one without the queryable) or answers garbage has no known load.
    pub async fn load(&self, plant: &str) -> Result<LoadReply, BusError> {
        let reply = self
            .query_plant(plant, self.keys.load(plant), None, "its load query")
            .await;
        if let Err(BusError::Codec { .. }) = &reply {
            self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
        }
        reply
    }

    /// Every alive plant service with its models and its load, as far as
    /// each answered.
    pub async fn plants(&self) -> Result<Vec<PlantInfo>, BusError> {
        let mut plants = Vec::new();
        for id in self.alive_plants().await? {
            let (models, load) = tokio::join!(self.models(&id), self.load(&id));
            let (models, error) = match models {
                Ok(m) => (m.models, None),
                Err(e) => (Vec::new(), Some(e.to_string())),
            };
            plants.push(PlantInfo {
                id,
                models,
                load: load.ok(),
                error,
            });
        }
        Ok(plants)
    }

    /// The alive plants that simulate `model`, the least loaded first (those
    /// whose load is unknown last, then by id); those at capacity are left
    /// out, and named in `Busy` if no other remains.
    pub(super) async fn plants_for(
        &self,
        model: &str,
        alive: &[String],
    ) -> Result<Vec<(String, ModelInfo)>, StartError> {
        let mut fitting = Vec::new();
        let mut busy = Vec::new();
        let mut known = std::collections::BTreeSet::new();
        for plant in alive {
            let Ok(models) = self.models(plant).await else {
                continue;
            };
            let Some(info) = models.models.iter().find(|m| m.name == model).cloned() else {
                known.extend(models.models.into_iter().map(|m| m.name));
                continue;
            };
            match self.load(plant).await.ok() {
                Some(load) if !load.has_room() => busy.push(format!(
                    "{plant}: {} of {} runs",
                    load.active_runs,
                    load.capacity.unwrap_or(0)
                )),
                load => fitting.push((load.map(|l| l.fill()), plant.clone(), info)),
            }
        }
        if fitting.is_empty() && !busy.is_empty() {
            return Err(StartError::Busy(busy.join("; ")));
        }
        if fitting.is_empty() {
            return Err(StartError::NoPlantWithModel {
                model: model.to_string(),
                known: known.into_iter().collect::<Vec<_>>().join(", "),
            });
        }
        fitting.sort_by(|(a, pa, _), (b, pb, _)| {
            let key = |f: &Option<f64>| f.unwrap_or(f64::INFINITY);
            key(a).total_cmp(&key(b)).then_with(|| pa.cmp(pb))
        });
        Ok(fitting.into_iter().map(|(_, p, m)| (p, m)).collect())
    }
}

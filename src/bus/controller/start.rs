//! A run's start, one step each: resolve the spec, claim the run's id,
//! choose the plant (the spec's, or the least loaded that simulates the
//! model), tell the observers, declare the run's keys, request the run from
//! each candidate plant in turn until one takes it, and hand the run to the
//! task that watches it ([`super::watch`]). A step that fails tells the
//! observers that heard of the run that it never started.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use tokio::sync::watch;
use zenoh::qos::CongestionControl;

use super::batches::BatchMembership;
use super::error::StartError;
use super::handle::RunHandle;
use super::served::ServedSteps;
use super::service::{ControllerService, IdClaim};
use super::steps::{RunLaw, SensorSide, TelemetryOut, TruthSide, Watchers};
use super::watch::{drive_run, FifoSub, LawServer, RunChannels, RunKeys, RunTask};
use crate::bus::messages::{encode, ModelInfo, RunReply, RunRequest, CONTRACT_VERSION, VERSION};
use crate::bus::session::BusError;
use crate::control::{ControlLaw, KindName};
use crate::error::FieldError;
use crate::model::PlantCatalog;
use crate::observe::{lock, RunIdTaken, RunStart, RunWatcher};
use crate::plants::Plant;
use crate::scenario::{scenario, Mode, ResolvedRun, RunSpec};
use crate::sim::{build_law, SimError};

/// Where a run's law is: built here, or served by the controller service
/// of this id.
enum LawChoice {
    Local(Box<dyn ControlLaw>),
    Served(String),
}

/// The plants that may take a run, in the order to ask them, and the run as
/// resolved against their model.
struct PlantChoice {
    candidates: Vec<String>,
    resolved: ResolvedRun,
    /// The model as the chosen plants describe it.
    advertised: ModelInfo,
}

impl ControllerService {
    /// Starts a run: picks the plant (the spec's, or any alive one), checks that
    /// it simulates the scenario, declares the run's keys, tells the observers,
    /// sends the spec and, once the plant accepts, drives the run in a task of
    /// its own.
    pub async fn start_run(
        self: &Arc<Self>,
        spec: RunSpec,
        run_id: Option<String>,
    ) -> Result<RunHandle, StartError> {
        self.start_run_with(spec, run_id, true).await
    }

    /// [`Self::start_run`]; `record: false` asks the observers not to record it.
    pub async fn start_run_with(
        self: &Arc<Self>,
        spec: RunSpec,
        run_id: Option<String>,
        record: bool,
    ) -> Result<RunHandle, StartError> {
        self.start_run_among(spec, run_id, record, &[]).await
    }

    /// [`Self::start_run_with`], a spec that names no plant going to one of
    /// `among` (any alive plant when empty).
    pub async fn start_run_among(
        self: &Arc<Self>,
        spec: RunSpec,
        run_id: Option<String>,
        record: bool,
        among: &[String],
    ) -> Result<RunHandle, StartError> {
        // A preset's spec is checked before the bus is asked anything; a
        // plant's model is resolved once the plant that advertises it is known.
        let preset = match scenario(&spec.scenario) {
            Some(_) => Some(spec.resolve()?),
            None => None,
        };
        // Held until the run ends; given back if the start fails.
        let claim = self.claim_id(run_id)?;
        let run = claim.run.clone();
        let choice = self.choose_plant(&spec, preset, among).await?;
        let law = match &choice.resolved.kind {
            KindName::Built(_) => LawChoice::Local(
                build_law(
                    &choice.resolved,
                    known_model(&choice.resolved, &choice.advertised),
                )
                .map_err(|e| match e {
                    SimError::Config(e) if !e.field.starts_with("controller") => {
                        FieldError::new(format!("controller.{}", e.field), e.reason)
                    }
                    SimError::Config(e) => e,
                    other => FieldError::new("controller", other.to_string()),
                })?,
            ),
            KindName::Served(kind) => LawChoice::Served(self.server_of(kind).await?),
        };
        // Every observer hears of the run before the plant does: no step goes unseen.
        let watchers = self.tell_starting(&run, &spec, &choice.resolved, record)?;
        let requested = async {
            let server = match &law {
                LawChoice::Served(server) => Some(server.clone()),
                LawChoice::Local(_) => None,
            };
            let served = server.is_some();
            let mut keys = self
                .declare_run_keys(&run, law, &choice.resolved, &watchers)
                .await?;
            if let Some(server) = server {
                // Its liveliness first: a server gone mid-run ends the run.
                keys.law_alive = Some(LawServer {
                    id: server.clone(),
                    alive: self
                        .session
                        .liveliness()
                        .declare_subscriber(self.keys.alive_controller(&server))
                        .await
                        .map_err(BusError::from)?,
                    control: self
                        .session
                        .declare_publisher(self.keys.control(&run))
                        .congestion_control(CongestionControl::Block)
                        .await
                        .map_err(BusError::from)?,
                });
                let plant = &choice.candidates[0];
                self.hand_over(&server, &run, plant, &choice.resolved, &choice.advertised)
                    .await?;
            }
            // A lockstep run of a law of this service's steps in its plant's batch.
            let batched = (!served && choice.resolved.spec.mode == Mode::Lockstep)
                .then_some(&keys.sensor_side);
            let (plant, plant_alive, batch) = self.request(&run, &spec, &choice, batched).await?;
            let steps_done = keys.steps_done.clone();
            Ok::<_, StartError>((plant, (keys.with_plant(plant_alive, batch), steps_done)))
        };
        let (plant, channels) = match requested.await {
            Ok(accepted) => accepted,
            Err(e) => {
                watchers.each(|w| w.refused());
                return Err(e);
            }
        };
        watchers.each(|w| w.running(&plant));
        Ok(self.launch(claim, plant, channels, &choice.resolved, watchers))
    }

    /// The plants that may take the run (the spec's, else the alive ones of
    /// `among` that simulate its model, the least loaded first) and the
    /// run resolved against the model they advertise.
    async fn choose_plant(
        &self,
        spec: &RunSpec,
        preset: Option<ResolvedRun>,
        among: &[String],
    ) -> Result<PlantChoice, StartError> {
        let mut alive = self.alive_plants().await?;
        if !among.is_empty() && spec.plant.is_none() {
            alive.retain(|p| among.contains(p));
        }
        let resolve = |model: &ModelInfo| match &preset {
            Some(run) => Ok(run.clone()),
            None => spec.resolve_model(model).map_err(StartError::from),
        };
        match &spec.plant {
            Some(p) if alive.contains(p) => {
                let models = self.models(p).await?;
                let Some(model) = models.models.iter().find(|m| m.name == spec.scenario) else {
                    return Err(StartError::UnknownModel {
                        plant: p.clone(),
                        model: spec.scenario.clone(),
                        known: models
                            .models
                            .iter()
                            .map(|m| m.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", "),
                    });
                };
                Ok(PlantChoice {
                    candidates: vec![p.clone()],
                    resolved: resolve(model)?,
                    advertised: model.clone(),
                })
            }
            Some(p) => Err(StartError::PlantNotAlive(p.clone())),
            None if alive.is_empty() => Err(StartError::NoPlant(self.keys.prefix().to_string())),
            None => {
                let fitting = self.plants_for(&spec.scenario, &alive).await?;
                // Plants that describe the model otherwise would run another
                // model under the same name: the first one's description rules.
                let model = fitting[0].1.clone();
                let candidates = fitting
                    .into_iter()
                    .filter(|(_, m)| preset.is_some() || *m == model)
                    .map(|(p, _)| p)
                    .collect();
                Ok(PlantChoice {
                    candidates,
                    resolved: resolve(&model)?,
                    advertised: model,
                })
            }
        }
    }

    /// Tells every observer that the run is about to start; their watchers.
    /// One that cannot take it on refuses the run (and those before it hear
    /// that it never started); one that says the id is taken makes it a
    /// duplicate.
    fn tell_starting(
        &self,
        run: &str,
        spec: &RunSpec,
        resolved: &ResolvedRun,
        record: bool,
    ) -> Result<Watchers, StartError> {
        let start = RunStart {
            run,
            spec,
            resolved,
            record,
        };
        let mut watchers: Vec<Arc<dyn RunWatcher>> = Vec::new();
        for observer in &self.observers {
            match observer.starting(&start) {
                Ok(Some(w)) => watchers.push(w),
                Ok(None) => {}
                Err(source) => {
                    watchers.iter().for_each(|w| w.refused());
                    if source.downcast_ref::<RunIdTaken>().is_some() {
                        return Err(StartError::Duplicate(run.to_string()));
                    }
                    return Err(StartError::Observer {
                        observer: observer.name(),
                        source,
                    });
                }
            }
        }
        Ok(Watchers(watchers.into()))
    }

    /// Declares the run's keys before its plant is asked, so that no frame
    /// of the plant's can be missed. Each step runs in zenoh's receive
    /// callback: no hop to another task between a sensor frame and its command.
    async fn declare_run_keys(
        &self,
        run: &str,
        law: LawChoice,
        resolved: &ResolvedRun,
        watchers: &Watchers,
    ) -> Result<RunKeys, BusError> {
        let (s, k) = (&self.session, &self.keys);
        let publisher = |key: String| async move {
            s.declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(BusError::from)
        };
        let steps_done = Arc::new(AtomicU64::new(0));
        let (law, served) = match law {
            LawChoice::Local(law) => (
                RunLaw::Local {
                    law,
                    command: publisher(k.command(run)).await?,
                },
                false,
            ),
            LawChoice::Served(_) => (RunLaw::Served(Box::new(ServedSteps::new(resolved))), true),
        };
        let telemetry = publisher(k.telemetry(run)).await?;
        let matched = Arc::new(AtomicBool::new(false));
        let listener_flag = matched.clone();
        telemetry
            .matching_listener()
            .callback(move |status| listener_flag.store(status.matching(), Ordering::Relaxed))
            .background()
            .await?;
        // The listener speaks of changes: the status at its start is read once.
        matched.store(
            telemetry.matching_status().await?.matching(),
            Ordering::Relaxed,
        );
        let sensor_side = Arc::new(Mutex::new(SensorSide::new(
            law,
            resolved,
            run,
            TelemetryOut::new(telemetry, matched),
            steps_done.clone(),
            self.counters.clone(),
            watchers.clone(),
        )));
        let truth_side = Arc::new(TruthSide::new(
            resolved,
            run,
            self.counters.clone(),
            watchers.clone(),
        ));
        let (sensor, truth) = (sensor_side.clone(), truth_side.clone());
        let command_in = match served {
            true => {
                let side = sensor_side.clone();
                Some(
                    s.declare_subscriber(k.command(run))
                        .callback(move |sample| lock(&side).on_command(&sample))
                        .await?,
                )
            }
            false => None,
        };
        Ok(RunKeys {
            command_in,
            law_alive: None,
            sensor: s
                .declare_subscriber(k.sensor(run))
                .callback(move |sample| lock(&sensor).on_frame(&sample))
                .await?,
            sensor_side,
            truth: s
                .declare_subscriber(k.truth(run))
                .callback(move |sample| truth.on_frame(&sample))
                .await?,
            truth_side,
            status_in: s.declare_subscriber(k.status(run)).await?,
            status: publisher(k.status(run)).await?,
            steps_done,
        })
    }

    /// Asks the candidate plants, the least loaded first, to take the run;
    /// one that refuses for its load (a race with another controller) passes
    /// the run to the next. The plant that took it, and its liveliness.
    /// A run whose steps are `batched` joins the candidate's batch first
    /// (and leaves it when the candidate refuses).
    async fn request(
        &self,
        run: &str,
        spec: &RunSpec,
        choice: &PlantChoice,
        batched: Option<&Arc<Mutex<SensorSide>>>,
    ) -> Result<(String, FifoSub, Option<BatchMembership>), StartError> {
        let mut refusals = Vec::new();
        for plant in &choice.candidates {
            let plant_alive = self
                .session
                .liveliness()
                .declare_subscriber(self.keys.alive_plant(plant))
                .await
                .map_err(BusError::from)?;
            let (batch, asked) = match batched {
                Some(side) => {
                    let (membership, name) = self.join_batch(plant, run, side).await?;
                    (Some(membership), Some(name))
                }
                None => (None, None),
            };
            match self
                .request_run(plant, run, &choice.resolved, asked.as_deref())
                .await
            {
                Ok(()) => return Ok((plant.clone(), plant_alive, batch)),
                Err(StartError::Rejected(e)) if e.field == "plant" && spec.plant.is_none() => {
                    refusals.push(format!("{plant}: {}", e.reason));
                }
                Err(StartError::Bus(source)) => {
                    return Err(StartError::PlantFailed {
                        plant: plant.clone(),
                        source,
                    })
                }
                Err(e) => return Err(e),
            }
        }
        Err(match refusals.is_empty() {
            true => StartError::NoPlant(self.keys.prefix().to_string()),
            false => StartError::Busy(refusals.join("; ")),
        })
    }

    /// Sends the run request to the plant (asking for batch `batch`, if
    /// any) and reads its answer.
    async fn request_run(
        &self,
        plant: &str,
        run: &str,
        resolved: &ResolvedRun,
        batch: Option<&str>,
    ) -> Result<(), StartError> {
        let request = RunRequest {
            v: VERSION,
            run: run.to_string(),
            spec: resolved.spec.clone(),
            resolved: Some(resolved.parameters()),
            contract: Some(CONTRACT_VERSION),
            batch: batch.map(str::to_string),
        };
        let answer: RunReply = self
            .query_plant(
                plant,
                self.keys.runs(plant),
                Some(encode(&request)),
                "the run request",
            )
            .await?;
        match answer.rejection() {
            Some(field_error) => Err(field_error.into()),
            None => Ok(()),
        }
    }

    /// The plant took the run: its handle, kept with its id, and the task
    /// that watches it to its end.
    fn launch(
        &self,
        claim: IdClaim,
        plant: String,
        channels: (RunChannels, Arc<AtomicU64>),
        resolved: &ResolvedRun,
        watchers: Watchers,
    ) -> RunHandle {
        let (channels, steps_done) = channels;
        let (report_tx, report_rx) = watch::channel(None);
        let handle = RunHandle {
            run: claim.run.clone(),
            plant: plant.clone(),
            steps: steps_done,
            total_steps: resolved.steps as u64,
            report: report_rx,
        };
        let task = RunTask {
            run: claim.run.clone(),
            plant,
            n_x: resolved.scenario.x0.len(),
            n_u: resolved.controller.n_u,
            total_steps: resolved.steps,
            metrics_kind: crate::sim::metrics_kind(&resolved.scenario.plant),
            report_tx,
            counters: self.counters.clone(),
            watchers,
            runs: self.runs.clone(),
        };
        claim.keep(handle.clone());
        self.counters.runs_started.fetch_add(1, Ordering::Relaxed);
        tokio::spawn(drive_run(channels, task));
        handle
    }
}

/// The plant's model as the controller side knows it, for the model-based
/// baselines: a preset's own, or a model of the unseen-plant suite when the
/// plant describes it exactly as the suite does (another model under a
/// suite name is not the suite's); `None` for a model only a plant has.
fn known_model(run: &ResolvedRun, advertised: &ModelInfo) -> Option<Arc<dyn Plant>> {
    run.scenario.plant.shared_simulator().or_else(|| {
        PlantCatalog::presets()
            .with_suite()
            .entry(&run.scenario.name)
            .filter(|e| e.model == *advertised)
            .map(|e| e.plant.clone())
    })
}

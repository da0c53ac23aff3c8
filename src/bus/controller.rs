//! The controller service: one AIC instance per run, driven only by the
//! run's `sensor` frames; it publishes `command` and `telemetry`, follows the
//! plant's `truth` and `status` to report the run's metrics, and watches the
//! plant's liveliness token. It tells each run's life to its observers
//! ([`crate::observe`]) — run files, recorder, live progress — and knows none
//! of them by name. [`ControllerService::start_run`] is the entry point the
//! REST API calls.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;
use tokio::time::timeout;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use super::keys::{check_chunk, KeySpace};
use super::messages::{
    decode, encode, CommandFrame, ControlCommand, ControlEvent, LoadReply, ModelInfo, ModelsReply,
    RunReply, RunRequest, SensorFrame, Side, StatusEvent, TelemetryFrame, TruthFrame, VERSION,
};
use super::session::BusError;
use crate::aic::Controller;
use crate::error::FieldError;
use crate::observe::{lock, ObserverError, RunObserver, RunStart, RunWatcher};
use crate::rng::{stream, Stream};
use crate::run::{EndOfStep, Ending, Outcome, Phase, RunReport};
use crate::scenario::{scenario, ResolvedRun, RunSpec};
use crate::sim::{RunMetrics, Trajectory};

/// The watchers of one run, told in the order their observers were wired.
#[derive(Clone, Default)]
struct Watchers(Arc<[Arc<dyn RunWatcher>]>);

impl Watchers {
    fn each(&self, mut tell: impl FnMut(&dyn RunWatcher)) {
        for w in self.0.iter() {
            tell(w.as_ref());
        }
    }
}

/// How long a query to a plant may take.
pub const QUERY_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("no plant service is alive on prefix `{0}`")]
    NoPlant(String),
    #[error("plant `{0}` is not alive")]
    PlantNotAlive(String),
    /// The spec (checked here, or by the plant) has a bad field.
    #[error(transparent)]
    Rejected(#[from] FieldError),
    #[error("plant `{plant}` does not simulate model `{model}` (it has: {known})")]
    UnknownModel {
        plant: String,
        model: String,
        known: String,
    },
    #[error(
        "unknown scenario `{model}`: no alive plant advertises it (they have: {known}; \
         the presets are simo, mimo, vsm)"
    )]
    NoPlantWithModel { model: String, known: String },
    /// Every plant that could take the run refused it for its load.
    #[error("every plant that simulates the model is at capacity ({0})")]
    Busy(String),
    #[error("run `{0}` exists already")]
    Duplicate(String),
    /// An observer could not take the run on (e.g. its files cannot be written).
    #[error("the {observer} cannot take the run on: {source}")]
    Observer {
        observer: &'static str,
        #[source]
        source: ObserverError,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The bus failed while asking `plant` to take the run (it went away,
    /// or did not answer in time).
    #[error("{source}")]
    PlantFailed { plant: String, source: BusError },
}

/// Counters of the whole service.
#[derive(Debug, Default)]
pub struct ControllerCounters {
    pub bad_payloads: AtomicU64,
    pub runs_started: AtomicU64,
}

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
    steps: Arc<AtomicU64>,
    total_steps: u64,
    /// The run's report, sent once, when the run is over.
    report: watch::Receiver<Option<Box<RunReport>>>,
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

/// The controller service of one session.
pub struct ControllerService {
    session: Session,
    keys: KeySpace,
    id: String,
    /// The runs of this service that have not ended.
    runs: Arc<Mutex<HashMap<String, RunHandle>>>,
    next_run: AtomicU64,
    pub counters: Arc<ControllerCounters>,
    observers: Vec<Arc<dyn RunObserver>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl ControllerService {
    /// Starts the service. Each run is told to `observers`, in this order;
    /// run ids it makes up are `{id}-{n}` from `first_run_number` on.
    pub async fn start(
        session: Session,
        keys: KeySpace,
        id: String,
        observers: Vec<Arc<dyn RunObserver>>,
        first_run_number: u64,
    ) -> Result<Arc<Self>, BusError> {
        check_chunk("controller id", &id)?;
        let token = session
            .liveliness()
            .declare_token(keys.alive_controller(&id))
            .await?;
        Ok(Arc::new(Self {
            session,
            keys,
            id,
            runs: Arc::default(),
            next_run: AtomicU64::new(first_run_number),
            counters: Arc::default(),
            observers,
            _token: token,
        }))
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    /// The key space it speaks.
    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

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
    async fn query_plant<T: serde::de::DeserializeOwned>(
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
    async fn plants_for(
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

    /// The handle of a run this service started and that has not ended.
    pub fn run(&self, run: &str) -> Option<RunHandle> {
        lock(&self.runs).get(run).cloned()
    }

    /// Asks the plant to stop a run.
    pub async fn stop_run(&self, run: &str) -> Result<(), BusError> {
        let event = ControlEvent {
            v: VERSION,
            run: run.to_string(),
            command: ControlCommand::Stop,
        };
        Ok(self
            .session
            .put(self.keys.control(run), encode(&event))
            .congestion_control(CongestionControl::Block)
            .await?)
    }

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
        let run = match run_id {
            Some(r) => r,
            None => format!(
                "{}-{}",
                self.id,
                self.next_run.fetch_add(1, Ordering::Relaxed)
            ),
        };
        check_chunk("run id", &run).map_err(|e| FieldError::new("run", e.to_string()))?;
        if self.run(&run).is_some() {
            return Err(StartError::Duplicate(run));
        }
        let mut alive = self.alive_plants().await?;
        if !among.is_empty() && spec.plant.is_none() {
            alive.retain(|p| among.contains(p));
        }
        let resolve = |model: &ModelInfo| match &preset {
            Some(run) => Ok(run.clone()),
            None => spec.resolve_model(model).map_err(StartError::from),
        };
        let (candidates, resolved) = match &spec.plant {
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
                (vec![p.clone()], resolve(model)?)
            }
            Some(p) => return Err(StartError::PlantNotAlive(p.clone())),
            None if alive.is_empty() => {
                return Err(StartError::NoPlant(self.keys.prefix().to_string()))
            }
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
                (candidates, resolve(&model)?)
            }
        };
        let controller = Controller::new(
            resolved.controller.clone(),
            resolved.scenario.reference.clone(),
            &mut stream(spec.seed, Stream::ControllerWeights),
        )
        .map_err(|e| FieldError::new(format!("controller.{}", e.field), e.reason))?;

        // Every observer hears of the run before the plant does: no step goes unseen.
        let start = RunStart {
            run: &run,
            spec: &spec,
            resolved: &resolved,
            record,
        };
        let mut watchers = Vec::new();
        for observer in &self.observers {
            match observer.starting(&start) {
                Ok(Some(w)) => watchers.push(w),
                Ok(None) => {}
                Err(source) => {
                    watchers
                        .iter()
                        .for_each(|w: &Arc<dyn RunWatcher>| w.refused());
                    return Err(StartError::Observer {
                        observer: observer.name(),
                        source,
                    });
                }
            }
        }
        let watchers = Watchers(watchers.into());

        let s = &self.session;
        let k = &self.keys;
        let publisher = |key: String| async move {
            s.declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(BusError::from)
        };
        let (report_tx, report_rx) = watch::channel(None);
        let steps_done = Arc::new(AtomicU64::new(0));
        let (n_x, n_u) = (resolved.scenario.x0.len(), resolved.controller.n_u);
        let channels = async {
            let sensor_side = Arc::new(Mutex::new(SensorSide {
                controller,
                end_of_step: EndOfStep::new(resolved.scenario.state_bound),
                run: run.clone(),
                next_step: 0,
                commands: Vec::with_capacity(resolved.steps * n_u),
                g_hats: Vec::with_capacity(resolved.steps * n_x * n_u),
                bad: 0,
                failure: None,
                last_frame: std::time::Instant::now(),
                closed: false,
                command: publisher(k.command(&run)).await?,
                telemetry: publisher(k.telemetry(&run)).await?,
                steps_done: steps_done.clone(),
                counters: self.counters.clone(),
                watchers: watchers.clone(),
            }));
            let side = sensor_side.clone();
            let truth_side = Arc::new(TruthSide {
                run: run.clone(),
                n_x,
                n_u,
                trajectory: Mutex::new(Trajectory::with_capacity(n_x, n_u, resolved.steps)),
                bad: AtomicU64::new(0),
                awaited_steps: AtomicU64::new(u64::MAX),
                complete: tokio::sync::Notify::new(),
                counters: self.counters.clone(),
                watchers: watchers.clone(),
            });
            Ok::<_, BusError>(RunKeys {
                // Each step runs in zenoh's receive callback: no hop to another task
                // between a sensor frame and its command.
                sensor: s
                    .declare_subscriber(k.sensor(&run))
                    .callback(move |sample| lock(&side).on_frame(&sample))
                    .await?,
                sensor_side,
                truth: {
                    let side = truth_side.clone();
                    s.declare_subscriber(k.truth(&run))
                        .callback(move |sample| side.on_frame(&sample))
                        .await?
                },
                truth_side,
                status_in: s.declare_subscriber(k.status(&run)).await?,
                status: publisher(k.status(&run)).await?,
            })
        }
        .await;
        let channels = match channels {
            Ok(c) => c,
            Err(e) => {
                watchers.each(|w| w.refused());
                return Err(e.into());
            }
        };

        // The least loaded plant first; one that refuses for its load (a
        // race with another controller) passes the run to the next.
        let mut refusals = Vec::new();
        let mut accepted = None;
        for plant in &candidates {
            let plant_alive = match s
                .liveliness()
                .declare_subscriber(k.alive_plant(plant))
                .await
            {
                Ok(sub) => sub,
                Err(e) => {
                    watchers.each(|w| w.refused());
                    return Err(BusError::from(e).into());
                }
            };
            match self.request_run(plant, &run, &resolved).await {
                Ok(()) => {
                    accepted = Some((plant.clone(), plant_alive));
                    break;
                }
                Err(StartError::Rejected(e)) if e.field == "plant" && spec.plant.is_none() => {
                    refusals.push(format!("{plant}: {}", e.reason));
                }
                Err(e) => {
                    watchers.each(|w| w.refused());
                    return Err(match e {
                        StartError::Bus(source) => StartError::PlantFailed {
                            plant: plant.clone(),
                            source,
                        },
                        e => e,
                    });
                }
            }
        }
        let Some((plant, plant_alive)) = accepted else {
            watchers.each(|w| w.refused());
            return Err(match refusals.is_empty() {
                true => StartError::NoPlant(self.keys.prefix().to_string()),
                false => StartError::Busy(refusals.join("; ")),
            });
        };
        let channels = channels.with_plant(plant_alive);
        watchers.each(|w| w.running(&plant));

        let handle = RunHandle {
            run: run.clone(),
            plant: plant.clone(),
            steps: steps_done,
            total_steps: resolved.steps as u64,
            report: report_rx,
        };
        lock(&self.runs).insert(run.clone(), handle.clone());
        self.counters.runs_started.fetch_add(1, Ordering::Relaxed);
        let task = RunTask {
            run,
            plant,
            n_x,
            n_u,
            total_steps: resolved.steps,
            report_tx,
            counters: self.counters.clone(),
            watchers,
            runs: self.runs.clone(),
        };
        tokio::spawn(drive_run(channels, task));
        Ok(handle)
    }

    /// Sends the run request to the plant and reads its answer.
    async fn request_run(
        &self,
        plant: &str,
        run: &str,
        resolved: &ResolvedRun,
    ) -> Result<(), StartError> {
        let request = RunRequest {
            v: VERSION,
            run: run.to_string(),
            spec: resolved.spec.clone(),
            resolved: Some(resolved.parameters()),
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
}

type FifoSub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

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

/// The controller side of one run's steps, driven from the sensor callback.
struct SensorSide {
    controller: Controller,
    end_of_step: EndOfStep,
    run: String,
    next_step: u64,
    commands: Vec<f64>,
    g_hats: Vec<f64>,
    bad: u64,
    failure: Option<String>,
    last_frame: std::time::Instant,
    /// The run is over: late frames are ignored.
    closed: bool,
    command: zenoh::pubsub::Publisher<'static>,
    telemetry: zenoh::pubsub::Publisher<'static>,
    steps_done: Arc<AtomicU64>,
    counters: Arc<ControllerCounters>,
    watchers: Watchers,
}

impl SensorSide {
    fn on_frame(&mut self, sample: &zenoh::sample::Sample) {
        if self.failure.is_some() || self.closed {
            return;
        }
        let frame = match decode::<SensorFrame>(&sample.payload().to_bytes()) {
            Ok(f) if f.run == self.run && f.step == self.next_step => f,
            _ => {
                self.bad += 1;
                self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
                return;
            }
        };
        self.next_step += 1;
        self.last_frame = std::time::Instant::now();
        if frame.measured_step.is_some_and(|m| m > frame.step) {
            // A sample from the future breaks the contract: counted, and the
            // step goes on as if it was lost.
            self.bad += 1;
            self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
        }
        let n_x = self.controller.config().n_x;
        let mut sample = frame.sample();
        if let Some(x) = frame.x.as_deref().filter(|x| x.len() != n_x) {
            // Counted and taken as lost; the first one of a run is named in the log.
            self.bad += 1;
            self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
            if self.bad == 1 {
                tracing::warn!(
                    run = %self.run,
                    step = frame.step,
                    "sensor frame refused: `x` has {} entries, the model has n_x = {n_x}",
                    x.len()
                );
            }
            sample = None;
        }
        let u = self.controller.step_sample(frame.t, sample);
        // The end-of-step rule, as in process: a non-finite command ends the
        // run before it acts; the plant is told so in place of the command.
        let diverged = self.end_of_step.command(u);
        let command = CommandFrame {
            v: VERSION,
            run: self.run.clone(),
            step: frame.step,
            u: if diverged.is_some() {
                Vec::new()
            } else {
                u.to_vec()
            },
            diverged,
        };
        if let Err(e) = self.command.put(encode(&command)).wait() {
            self.failure = Some(format!("publishing the command failed: {e}"));
            return;
        }
        if command.diverged.is_some() {
            // The run ends here: nothing after this step is the controller's.
            self.closed = true;
            self.steps_done.store(self.next_step, Ordering::Relaxed);
            return;
        }
        let tel = self.controller.telemetry();
        self.commands.extend_from_slice(&command.u);
        self.g_hats.extend_from_slice(tel.g_hat);
        self.watchers
            .each(|w| w.telemetry(frame.step, frame.t, &tel));
        let telemetry = TelemetryFrame::new(&self.run, frame.step, frame.t, &tel);
        let _ = self.telemetry.put(encode(&telemetry)).wait();
        self.steps_done.store(self.next_step, Ordering::Relaxed);
    }
}

/// The controller side's copy of the plant's truth, filled in the truth
/// callback (a task woken once a step would cost a thread hop per step).
struct TruthSide {
    run: String,
    n_x: usize,
    n_u: usize,
    trajectory: Mutex<Trajectory>,
    bad: AtomicU64,
    /// The step count the plant reported at its end (`u64::MAX` before that):
    /// the frame that completes it wakes the run's task.
    awaited_steps: AtomicU64,
    complete: tokio::sync::Notify,
    counters: Arc<ControllerCounters>,
    watchers: Watchers,
}

impl TruthSide {
    fn on_frame(&self, sample: &zenoh::sample::Sample) {
        let mut trajectory = lock(&self.trajectory);
        match decode::<TruthFrame>(&sample.payload().to_bytes()) {
            Ok(f)
                if f.run == self.run
                    && f.step == trajectory.steps() as u64
                    && f.x.len() == self.n_x
                    && f.x_d.len() == self.n_x
                    && f.u_applied.len() == self.n_u
                    && f.g.len() == self.n_x * self.n_u =>
            {
                let step = f.view();
                trajectory.push_truth(&step);
                self.watchers.each(|w| w.truth(&step));
                if trajectory.steps() as u64 >= self.awaited_steps.load(Ordering::Acquire) {
                    self.complete.notify_one();
                }
            }
            _ => {
                self.bad.fetch_add(1, Ordering::Relaxed);
                self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn steps(&self) -> usize {
        lock(&self.trajectory).steps()
    }
}

struct ControllerChannels {
    sensor: zenoh::pubsub::Subscriber<()>,
    sensor_side: Arc<Mutex<SensorSide>>,
    truth: zenoh::pubsub::Subscriber<()>,
    truth_side: Arc<TruthSide>,
    status_in: FifoSub,
    plant_alive: FifoSub,
    status: zenoh::pubsub::Publisher<'static>,
}

/// A run's keys, declared before its plant is chosen: [`ControllerChannels`]
/// but the chosen plant's liveliness.
struct RunKeys {
    sensor: zenoh::pubsub::Subscriber<()>,
    sensor_side: Arc<Mutex<SensorSide>>,
    truth: zenoh::pubsub::Subscriber<()>,
    truth_side: Arc<TruthSide>,
    status_in: FifoSub,
    status: zenoh::pubsub::Publisher<'static>,
}

impl RunKeys {
    fn with_plant(self, plant_alive: FifoSub) -> ControllerChannels {
        ControllerChannels {
            sensor: self.sensor,
            sensor_side: self.sensor_side,
            truth: self.truth,
            truth_side: self.truth_side,
            status_in: self.status_in,
            plant_alive,
            status: self.status,
        }
    }
}

/// How long to wait for the last truth frames after the plant's final status.
const TRUTH_GRACE: Duration = Duration::from_secs(2);

/// A plant that is alive but sends nothing for this long has hung, or the
/// bus between them is cut: a client session whose router goes away is not
/// told that the plant's token went with it.
pub const SENSOR_SILENCE: Duration = Duration::from_secs(10);

/// What the task that drives one run owns besides its channels.
struct RunTask {
    run: String,
    plant: String,
    n_x: usize,
    n_u: usize,
    total_steps: usize,
    report_tx: watch::Sender<Option<Box<RunReport>>>,
    counters: Arc<ControllerCounters>,
    watchers: Watchers,
    /// The service's runs, which forget this one when it has ended.
    runs: Arc<Mutex<HashMap<String, RunHandle>>>,
}

async fn drive_run(ch: ControllerChannels, task: RunTask) {
    let RunTask {
        run,
        plant,
        n_x,
        n_u,
        total_steps,
        report_tx,
        counters,
        watchers,
        runs,
    } = task;
    let truth = ch.truth_side.clone();
    let mut watchdog = tokio::time::interval(Duration::from_millis(250));
    let mut plant_final: Option<StatusEvent> = None;
    let mut failure: Option<String> = None;
    let mut grace_until: Option<tokio::time::Instant> = None;
    let mut bad = 0u64;
    loop {
        if let Some(end) = &plant_final {
            if truth.steps() as u64 >= end.steps {
                break;
            }
        }
        tokio::select! {
            _ = truth.complete.notified() => {}
            sample = ch.status_in.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode::<StatusEvent>(&sample.payload().to_bytes()) {
                    Ok(s) if s.from == Side::Plant && s.state.is_final() => {
                        grace_until = Some(tokio::time::Instant::now() + TRUTH_GRACE);
                        truth.awaited_steps.store(s.steps, Ordering::Release);
                        plant_final = Some(s);
                    }
                    Ok(_) => {}
                    Err(_) => { bad += 1; counters.bad_payloads.fetch_add(1, Ordering::Relaxed); }
                }
            }
            sample = ch.plant_alive.recv_async() => {
                if let Ok(s) = sample {
                    if s.kind() == SampleKind::Delete && plant_final.is_none() {
                        failure = Some(format!("plant `{plant}` disappeared (its liveliness token is gone)"));
                        break;
                    }
                }
            }
            _ = watchdog.tick() => {
                let steps = truth.steps() as u64;
                watchers.each(|w| w.progress(steps));
                let side = lock(&ch.sensor_side);
                if let Some(f) = &side.failure {
                    failure = Some(f.clone());
                    break;
                }
                if grace_until.is_some_and(|g| tokio::time::Instant::now() >= g) {
                    failure = Some("the plant's last truth frames did not arrive".into());
                    break;
                }
                if grace_until.is_none() && side.last_frame.elapsed() > SENSOR_SILENCE {
                    failure = Some(format!("no sensor frame for {} s: the plant has hung, or the bus to it is cut", SENSOR_SILENCE.as_secs()));
                    break;
                }
            }
        }
    }
    drop(ch.sensor);
    drop(ch.truth);
    let mut trajectory = std::mem::take(&mut *lock(&truth.trajectory));
    bad += truth.bad.load(Ordering::Relaxed);
    let (commands, g_hats) = {
        let mut side = lock(&ch.sensor_side);
        side.closed = true;
        bad += side.bad;
        (
            std::mem::take(&mut side.commands),
            std::mem::take(&mut side.g_hats),
        )
    };
    // Only the steps the plant reported are part of the run. A step the
    // plant did without a command of this controller's (its non-finite
    // command came after the plant's timeout) has no computed command: NaN.
    let steps = trajectory.steps();
    trajectory.u = commands;
    trajectory.u.resize(steps * n_u, f64::NAN);
    trajectory.g_hat = g_hats;
    trajectory.g_hat.resize(steps * n_x * n_u, f64::NAN);
    let metrics = (steps > 0).then(|| RunMetrics::of(&trajectory));
    let ending = match (failure, &plant_final) {
        (Some(f), _) => Ending::failed(f),
        (None, Some(p)) => Ending {
            // A plant that ended its run with a phase that is not an end was
            // checked for above (`is_final`).
            outcome: p.state.outcome().unwrap_or(Outcome::Failed),
            reason: p.reason.clone(),
        },
        (None, None) => Ending::failed("the bus closed"),
    };
    let mut report = RunReport {
        run: run.clone(),
        plant,
        outcome: ending.outcome,
        reason: ending.reason,
        steps: steps as u64,
        total_steps: total_steps as u64,
        trajectory,
        metrics,
        plant_stats: plant_final.as_ref().and_then(|p| p.stats),
        links: plant_final.as_ref().and_then(|p| p.links),
        bad_payloads: bad,
        recording_bad_payloads: 0,
        recording: None,
    };
    let event = StatusEvent {
        v: VERSION,
        run: run.clone(),
        from: Side::Controller,
        state: Phase::Ended(report.outcome),
        reason: report.reason.clone(),
        steps: steps as u64,
        total_steps: total_steps as u64,
        metrics,
        stats: report.plant_stats,
        links: report.links,
    };
    let _ = ch.status.put(encode(&event)).await;
    tracing::info!(run = %run, steps, outcome = %report.outcome, "controller run ended");
    // The observers may block (a recording is complete on disk when its
    // watcher returns): off the runtime's workers. One that panics is
    // logged; the others and whoever waits for the run still hear of its end.
    let ended_run = run.clone();
    let report = tokio::task::spawn_blocking(move || {
        watchers.each(|w| {
            let told =
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| w.ended(&mut report)));
            if told.is_err() {
                tracing::error!(run = %ended_run, "an observer panicked on the run's end");
            }
        });
        report
    })
    .await
    .unwrap_or_else(|e| {
        RunReport::without_steps(
            &run,
            "",
            Ending::failed(format!("the run's end was lost: {e}")),
        )
    });
    report_tx.send_replace(Some(Box::new(report)));
    // Whoever holds the handle keeps the report; the service forgets the run
    // (a sweep's runs would otherwise keep every trajectory for good).
    lock(&runs).remove(&run);
}

//! The controller service: one AIC instance per run, driven only by the
//! run's `sensor` frames; it publishes `command` and `telemetry`, follows the
//! plant's `truth` and `status` to report the run's metrics, and watches the
//! plant's liveliness token. [`ControllerService::start_run`] is the entry
//! point the REST API calls.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;
use tokio::time::timeout;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::Session;

use super::keys::{check_chunk, KeySpace};
use super::messages::{
    decode, encode, ControlCommand, ControlEvent, LoopStats, ModelsReply, RunReply, RunRequest,
    RunState, SensorFrame, Side, StatusEvent, TelemetryFrame, TruthFrame, VERSION,
};
use super::session::BusError;
use crate::aic::Controller;
use crate::rng::{stream, Stream};
use crate::scenario::RunSpec;
use crate::sim::{RunMetrics, Trajectory};

/// How long a query to a plant may take.
pub const QUERY_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("no plant service is alive on prefix `{0}`")]
    NoPlant(String),
    #[error("plant `{0}` is not alive")]
    PlantNotAlive(String),
    #[error("field `{field}`: {reason}")]
    Rejected { field: String, reason: String },
    #[error("plant `{plant}` does not simulate model `{model}` (it has: {known})")]
    UnknownModel {
        plant: String,
        model: String,
        known: String,
    },
    #[error("run `{0}` exists already")]
    Duplicate(String),
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Counters of the whole service.
#[derive(Debug, Default)]
pub struct ControllerCounters {
    pub bad_payloads: AtomicU64,
    pub runs_started: AtomicU64,
}

/// How a run ended, as the controller saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    pub run: String,
    pub plant: String,
    pub state: RunState,
    pub reason: Option<String>,
    pub steps: u64,
    pub total_steps: u64,
    pub trajectory: Trajectory,
    pub metrics: Option<RunMetrics>,
    pub plant_stats: Option<LoopStats>,
    pub bad_payloads: u64,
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
    progress: watch::Receiver<RunProgress>,
}

impl RunHandle {
    pub fn progress(&self) -> RunProgress {
        self.progress.borrow().clone()
    }
    /// Waits for the end of the run.
    pub async fn wait(mut self) -> RunReport {
        loop {
            if let RunProgress::Done(report) = &*self.progress.borrow() {
                return (**report).clone();
            }
            if self.progress.changed().await.is_err() {
                // The task is gone without a report: only a panic gets here.
                return RunReport {
                    run: self.run.clone(),
                    plant: self.plant.clone(),
                    state: RunState::Failed,
                    reason: Some("the run's task ended without a report".into()),
                    steps: 0,
                    total_steps: 0,
                    trajectory: Trajectory::default(),
                    metrics: None,
                    plant_stats: None,
                    bad_payloads: 0,
                };
            }
        }
    }
}

/// The controller service of one session.
pub struct ControllerService {
    session: Session,
    keys: KeySpace,
    id: String,
    runs: Mutex<HashMap<String, RunHandle>>,
    next_run: AtomicU64,
    pub counters: Arc<ControllerCounters>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl ControllerService {
    pub async fn start(
        session: Session,
        keys: KeySpace,
        id: String,
    ) -> Result<Arc<Self>, BusError> {
        check_chunk("controller id", &id).map_err(|e| BusError::Protocol(e.to_string()))?;
        let token = session
            .liveliness()
            .declare_token(keys.alive_controller(&id))
            .await
            .map_err(BusError::zenoh)?;
        Ok(Arc::new(Self {
            session,
            keys,
            id,
            runs: Mutex::default(),
            next_run: AtomicU64::new(1),
            counters: Arc::default(),
            _token: token,
        }))
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    /// The ids of the plant services whose liveliness token is up.
    pub async fn alive_plants(&self) -> Result<Vec<String>, BusError> {
        let replies = self
            .session
            .liveliness()
            .get(self.keys.alive_plants())
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(BusError::zenoh)?;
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

    /// The models of a plant service.
    pub async fn models(&self, plant: &str) -> Result<ModelsReply, BusError> {
        let replies = self
            .session
            .get(self.keys.models(plant))
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(BusError::zenoh)?;
        let reply = timeout(QUERY_TIMEOUT, replies.recv_async())
            .await
            .map_err(|_| {
                BusError::Protocol(format!("plant `{plant}` did not answer its models query"))
            })?
            .map_err(|_| {
                BusError::Protocol(format!("plant `{plant}` did not answer its models query"))
            })?;
        let sample = reply.result().map_err(|e| {
            BusError::Protocol(format!("plant `{plant}` answered with an error: {e:?}"))
        })?;
        decode(&sample.payload().to_bytes())
            .map_err(|e| BusError::Protocol(format!("models of `{plant}`: {e}")))
    }

    /// The handle of a run this service started.
    pub fn run(&self, run: &str) -> Option<RunHandle> {
        self.runs
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(run)
            .cloned()
    }

    /// Asks the plant to stop a run.
    pub async fn stop_run(&self, run: &str) -> Result<(), BusError> {
        let event = ControlEvent {
            v: VERSION,
            run: run.to_string(),
            command: ControlCommand::Stop,
        };
        self.session
            .put(self.keys.control(run), encode(&event))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(BusError::zenoh)
    }

    /// Starts a run: picks the plant (the spec's, or any alive one), checks that
    /// it simulates the scenario, declares the run's keys, sends the spec and,
    /// once the plant accepts, drives the run in a task of its own.
    pub async fn start_run(
        self: &Arc<Self>,
        spec: RunSpec,
        run_id: Option<String>,
    ) -> Result<RunHandle, StartError> {
        let resolved = spec.resolve().map_err(|e| StartError::Rejected {
            field: e.field_name().to_string(),
            reason: e.to_string(),
        })?;
        let run = match run_id {
            Some(r) => r,
            None => format!(
                "{}-{}",
                self.id,
                self.next_run.fetch_add(1, Ordering::Relaxed)
            ),
        };
        check_chunk("run id", &run).map_err(|e| StartError::Rejected {
            field: "run".into(),
            reason: e.to_string(),
        })?;
        if self.run(&run).is_some() {
            return Err(StartError::Duplicate(run));
        }
        let alive = self.alive_plants().await?;
        let plant = match &spec.plant {
            Some(p) if alive.contains(p) => p.clone(),
            Some(p) => return Err(StartError::PlantNotAlive(p.clone())),
            None => alive
                .first()
                .cloned()
                .ok_or_else(|| StartError::NoPlant(self.keys.prefix().to_string()))?,
        };
        let models = self.models(&plant).await?;
        if !models.models.iter().any(|m| m.name == spec.scenario) {
            return Err(StartError::UnknownModel {
                plant,
                model: spec.scenario.clone(),
                known: models
                    .models
                    .iter()
                    .map(|m| m.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        let controller = Controller::new(
            resolved.controller.clone(),
            resolved.scenario.reference.clone(),
            &mut stream(spec.seed, Stream::ControllerWeights),
        )
        .map_err(|e| StartError::Rejected {
            field: "controller".into(),
            reason: e.to_string(),
        })?;

        let s = &self.session;
        let k = &self.keys;
        let publisher = |key: String| async move {
            s.declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(BusError::zenoh)
        };
        let channels = ControllerChannels {
            sensor: s
                .declare_subscriber(k.sensor(&run))
                .await
                .map_err(BusError::zenoh)?,
            truth: s
                .declare_subscriber(k.truth(&run))
                .await
                .map_err(BusError::zenoh)?,
            status_in: s
                .declare_subscriber(k.status(&run))
                .await
                .map_err(BusError::zenoh)?,
            plant_alive: s
                .liveliness()
                .declare_subscriber(k.alive_plant(&plant))
                .await
                .map_err(BusError::zenoh)?,
            command: publisher(k.command(&run)).await?,
            telemetry: publisher(k.telemetry(&run)).await?,
            status: publisher(k.status(&run)).await?,
        };

        let request = RunRequest {
            v: VERSION,
            run: run.clone(),
            spec: spec.clone(),
        };
        let replies = s
            .get(k.runs(&plant))
            .payload(encode(&request))
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(BusError::zenoh)?;
        let reply = timeout(QUERY_TIMEOUT, replies.recv_async())
            .await
            .ok()
            .and_then(Result::ok)
            .ok_or_else(|| {
                BusError::Protocol(format!("plant `{plant}` did not answer the run request"))
            })?;
        let sample = reply.result().map_err(|e| {
            BusError::Protocol(format!("plant `{plant}` answered with an error: {e:?}"))
        })?;
        let answer: RunReply = decode(&sample.payload().to_bytes())
            .map_err(|e| BusError::Protocol(format!("run reply: {e}")))?;
        if !answer.accepted {
            return Err(StartError::Rejected {
                field: answer.field.unwrap_or_default(),
                reason: answer.reason.unwrap_or_default(),
            });
        }

        let (tx, rx) = watch::channel(RunProgress::Running {
            steps: 0,
            total_steps: resolved.steps as u64,
        });
        let handle = RunHandle {
            run: run.clone(),
            plant: plant.clone(),
            progress: rx,
        };
        self.runs
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(run.clone(), handle.clone());
        self.counters.runs_started.fetch_add(1, Ordering::Relaxed);
        let counters = self.counters.clone();
        let n = (
            resolved.scenario.x0.len(),
            resolved.controller.n_u,
            resolved.steps,
        );
        tokio::spawn(drive_run(channels, controller, run, plant, n, tx, counters));
        Ok(handle)
    }
}

type FifoSub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

struct ControllerChannels {
    sensor: FifoSub,
    truth: FifoSub,
    status_in: FifoSub,
    plant_alive: FifoSub,
    command: zenoh::pubsub::Publisher<'static>,
    telemetry: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
}

/// How long to wait for the last truth frames after the plant's final status.
const TRUTH_GRACE: Duration = Duration::from_secs(2);

/// A plant that is alive but sends nothing for this long has hung.
pub const SENSOR_SILENCE: Duration = Duration::from_secs(10);

async fn drive_run(
    ch: ControllerChannels,
    mut controller: Controller,
    run: String,
    plant: String,
    (n_x, n_u, total_steps): (usize, usize, usize),
    progress: watch::Sender<RunProgress>,
    counters: Arc<ControllerCounters>,
) {
    let mut trajectory = Trajectory::with_capacity(n_x, n_u, total_steps);
    let mut commands: Vec<f64> = Vec::with_capacity(total_steps * n_u);
    let mut g_hats: Vec<f64> = Vec::with_capacity(total_steps * n_x * n_u);
    let mut next_step = 0u64;
    let mut bad = 0u64;
    let mut plant_final: Option<StatusEvent> = None;
    let mut failure: Option<String> = None;
    let mut grace_until: Option<tokio::time::Instant> = None;
    let mut silence_until = tokio::time::Instant::now() + SENSOR_SILENCE;
    loop {
        if let Some(end) = &plant_final {
            if trajectory.steps() as u64 >= end.steps {
                break;
            }
        }
        tokio::select! {
            sample = ch.sensor.recv_async() => {
                let Ok(sample) = sample else { break };
                let frame = match decode::<SensorFrame>(&sample.payload().to_bytes()) {
                    Ok(f) if f.run == run && f.step == next_step => f,
                    _ => { bad += 1; counters.bad_payloads.fetch_add(1, Ordering::Relaxed); continue; }
                };
                next_step += 1;
                silence_until = tokio::time::Instant::now() + SENSOR_SILENCE;
                let u = controller.step(frame.t, frame.x.as_deref()).to_vec();
                let command = super::messages::CommandFrame { v: VERSION, run: run.clone(), step: frame.step, u };
                if let Err(e) = ch.command.put(encode(&command)).await {
                    failure = Some(format!("publishing the command failed: {e}"));
                    break;
                }
                let tel = controller.telemetry();
                commands.extend_from_slice(&command.u);
                g_hats.extend_from_slice(tel.g_hat);
                let telemetry = TelemetryFrame {
                    v: VERSION,
                    run: run.clone(),
                    step: frame.step,
                    t: frame.t,
                    x_s: tel.x_s.to_vec(),
                    x_d: tel.x_d.to_vec(),
                    e: tel.e.to_vec(),
                    u: tel.u.to_vec(),
                    estimated: tel.estimated,
                    td_error: tel.td_error,
                    value: tel.value,
                    actor_objective: tel.actor_objective,
                    actor_gradient_mean: tel.actor_gradient_mean,
                    identifier_error: tel.identifier_error.to_vec(),
                    identifier_updated: tel.identifier_updated,
                    critic_weights: tel.critic_weights.to_vec(),
                    g_hat: tel.g_hat.to_vec(),
                };
                let _ = ch.telemetry.put(encode(&telemetry)).await;
                progress.send_replace(RunProgress::Running { steps: next_step, total_steps: total_steps as u64 });
            }
            sample = ch.truth.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode::<TruthFrame>(&sample.payload().to_bytes()) {
                    Ok(f) if f.run == run && f.step == trajectory.steps() as u64 && f.x.len() == n_x => {
                        trajectory.t_s.push(f.t);
                        trajectory.x.extend_from_slice(&f.x);
                        trajectory.x_d.extend_from_slice(&f.x_d);
                        trajectory.u_applied.extend_from_slice(&f.u_applied);
                        trajectory.sensor_dropped.push(f.sensor_dropped);
                        trajectory.actuator_dropped.push(f.actuator_dropped);
                        trajectory.g.extend_from_slice(&f.g);
                    }
                    _ => { bad += 1; counters.bad_payloads.fetch_add(1, Ordering::Relaxed); }
                }
            }
            sample = ch.status_in.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode::<StatusEvent>(&sample.payload().to_bytes()) {
                    Ok(s) if s.from == Side::Plant && s.state != RunState::Started => {
                        grace_until = Some(tokio::time::Instant::now() + TRUTH_GRACE);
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
            _ = tokio::time::sleep_until(grace_until.unwrap_or(silence_until)) => {
                failure = Some(if grace_until.is_some() {
                    "the plant's last truth frames did not arrive".into()
                } else {
                    format!("no sensor frame for {} s: the plant has hung", SENSOR_SILENCE.as_secs())
                });
                break;
            }
        }
    }
    // Only the steps the plant reported are part of the run.
    let steps = trajectory.steps();
    trajectory.u = commands;
    trajectory.u.truncate(steps * n_u);
    trajectory.g_hat = g_hats;
    trajectory.g_hat.truncate(steps * n_x * n_u);
    let metrics = (steps > 0).then(|| RunMetrics::of(&trajectory));
    let (state, reason) = match (&failure, &plant_final) {
        (Some(f), _) => (RunState::Failed, Some(f.clone())),
        (None, Some(p)) => (p.state.clone(), p.reason.clone()),
        (None, None) => (RunState::Failed, Some("the bus closed".into())),
    };
    let report = RunReport {
        run: run.clone(),
        plant,
        state: state.clone(),
        reason: reason.clone(),
        steps: steps as u64,
        total_steps: total_steps as u64,
        trajectory,
        metrics,
        plant_stats: plant_final.as_ref().and_then(|p| p.stats),
        bad_payloads: bad,
    };
    let event = StatusEvent {
        v: VERSION,
        run: run.clone(),
        from: Side::Controller,
        state,
        reason,
        steps: steps as u64,
        total_steps: total_steps as u64,
        metrics,
        stats: report.plant_stats,
    };
    let _ = ch.status.put(encode(&event)).await;
    tracing::info!(run = %run, steps, state = ?report.state, "controller run ended");
    progress.send_replace(RunProgress::Done(Box::new(report)));
}

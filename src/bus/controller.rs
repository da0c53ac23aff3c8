//! The controller service: one AIC instance per run, driven only by the
//! run's `sensor` frames; it publishes `command` and `telemetry`, follows the
//! plant's `truth` and `status` to report the run's metrics, and watches the
//! plant's liveliness token. [`ControllerService::start_run`] is the entry
//! point the REST API calls.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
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
    decode, encode, CommandFrame, ControlCommand, ControlEvent, LoopStats, ModelsReply, RunReply,
    RunRequest, RunState, SensorFrame, Side, StatusEvent, TelemetryFrame, TruthFrame, VERSION,
};
use super::session::BusError;
use crate::aic::Controller;
use crate::record::service::RunRecorder;
use crate::record::RecordingMeta;
use crate::registry::{self, RunDir, RunOutcome, RunStatus};
use crate::rng::{stream, Stream};
use crate::scenario::RunSpec;
use crate::sim::{RunMetrics, Trajectory};

/// The first `n` such that no run `{id}-{n}` or later is in `runs_dir`: run ids
/// stay unique across restarts of a service that keeps its runs on disk.
fn first_free_run_number(runs_dir: Option<&Path>, id: &str) -> u64 {
    let Some(entries) = runs_dir.and_then(|d| std::fs::read_dir(d).ok()) else {
        return 1;
    };
    let prefix = format!("{id}-");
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

/// A run's files in the registry, kept up to date as it goes.
struct RunFiles {
    dir: RunDir,
    state: registry::RunState,
    recorder: Option<RunRecorder>,
    last_written: std::time::Instant,
}

impl RunFiles {
    fn create(
        runs_dir: &Path,
        run: &str,
        spec: &RunSpec,
        total_steps: u64,
    ) -> Result<Self, registry::RegistryError> {
        let dir = RunDir::new(runs_dir, run);
        dir.create()?;
        dir.write_spec(spec)?;
        let now = registry::now_unix_ms();
        let state = registry::RunState {
            id: run.to_string(),
            scenario: spec.scenario.clone(),
            state: RunStatus::Queued,
            reason: None,
            plant: None,
            steps: 0,
            total_steps,
            created_unix_ms: now,
            updated_unix_ms: now,
        };
        dir.write_state(&state)?;
        Ok(Self {
            dir,
            state,
            recorder: None,
            last_written: std::time::Instant::now(),
        })
    }

    fn write(&mut self) {
        self.state.updated_unix_ms = registry::now_unix_ms();
        if let Err(e) = self.dir.write_state(&self.state) {
            tracing::warn!(error = %e, "writing the run state");
        }
        self.last_written = std::time::Instant::now();
    }

    fn running(&mut self, plant: &str) {
        self.state.state = RunStatus::Running;
        self.state.plant = Some(plant.to_string());
        self.write();
    }

    /// Keeps `state.json` within a second of the run, for a restart to report.
    fn progress(&mut self, steps: u64) {
        if self.last_written.elapsed() >= Duration::from_secs(1) && steps != self.state.steps {
            self.state.steps = steps;
            self.write();
        }
    }

    /// A run the plant refused leaves nothing behind.
    fn discard(self) {
        let _ = std::fs::remove_dir_all(&self.dir.dir);
    }

    async fn finish(mut self, report: &mut RunReport) {
        if let Some(recorder) = self.recorder.take() {
            // The run is done when its recording is complete on disk.
            let end = crate::record::RunEnd {
                state: report.state.name().into(),
                reason: report.reason.clone(),
                steps: report.steps,
                metrics: report.metrics,
                stats: report.plant_stats,
            };
            report.recording = Some(match recorder.finish(end).await {
                Ok(summary) => Ok(summary.path),
                Err(e) => {
                    tracing::warn!(run = %report.run, error = %e, "recording failed");
                    Err(e.to_string())
                }
            });
        }
        let outcome = RunOutcome {
            metrics: report.metrics,
            stats: report.plant_stats,
            digest: report.trajectory.digest(),
        };
        if let Err(e) = self.dir.write_outcome(&outcome) {
            tracing::warn!(error = %e, "writing the run metrics");
        }
        self.state.state = match report.state {
            RunState::Started => RunStatus::Failed,
            RunState::Finished => RunStatus::Finished,
            RunState::Failed => RunStatus::Failed,
            RunState::Stopped => RunStatus::Stopped,
            RunState::Diverged => RunStatus::Diverged,
        };
        self.state.reason = report.reason.clone();
        self.state.steps = report.steps;
        self.write();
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
    #[error("cannot record the run: {0}")]
    Recording(String),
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
    /// The run's recording (when the service records): its path, or why it failed.
    pub recording: Option<Result<PathBuf, String>>,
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
                    recording: None,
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
    /// Where runs are recorded (`{runs_dir}/{run}/recording.rrd`); `None`: not at all.
    runs_dir: Option<PathBuf>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl ControllerService {
    /// Starts the service; with `runs_dir`, every run is recorded there.
    pub async fn start(
        session: Session,
        keys: KeySpace,
        id: String,
        runs_dir: Option<PathBuf>,
    ) -> Result<Arc<Self>, BusError> {
        check_chunk("controller id", &id).map_err(|e| BusError::Protocol(e.to_string()))?;
        let token = session
            .liveliness()
            .declare_token(keys.alive_controller(&id))
            .await
            .map_err(BusError::zenoh)?;
        let next_run = first_free_run_number(runs_dir.as_deref(), &id);
        if let Some(dir) = &runs_dir {
            for run in registry::recover(dir) {
                tracing::warn!(run = %run, "marked failed: it was running when its service stopped");
            }
        }
        Ok(Arc::new(Self {
            session,
            keys,
            id,
            runs: Mutex::default(),
            next_run: AtomicU64::new(next_run),
            counters: Arc::default(),
            runs_dir,
            _token: token,
        }))
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    /// Runs of this service that have not ended.
    pub fn active_runs(&self) -> usize {
        self.runs
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .values()
            .filter(|h| matches!(h.progress(), RunProgress::Running { .. }))
            .count()
    }

    /// Where this service records its runs.
    pub fn runs_dir(&self) -> Option<&Path> {
        self.runs_dir.as_deref()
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
        self.start_run_with(spec, run_id, true).await
    }

    /// [`Self::start_run`]; `record: false` keeps the run's files but no recording.
    pub async fn start_run_with(
        self: &Arc<Self>,
        spec: RunSpec,
        run_id: Option<String>,
        record: bool,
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
        let (report_tx, report_rx) = watch::channel(None);
        let steps_done = Arc::new(AtomicU64::new(0));
        let (n_x, n_u) = (resolved.scenario.x0.len(), resolved.controller.n_u);
        let sensor_side = Arc::new(Mutex::new(SensorSide {
            controller,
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
        }));
        let side = sensor_side.clone();
        let truth_side = Arc::new(TruthSide {
            run: run.clone(),
            n_x,
            trajectory: Mutex::new(Trajectory::with_capacity(n_x, n_u, resolved.steps)),
            bad: AtomicU64::new(0),
            awaited_steps: AtomicU64::new(u64::MAX),
            complete: tokio::sync::Notify::new(),
            counters: self.counters.clone(),
        });
        let channels = ControllerChannels {
            // Each step runs in zenoh's receive callback: no hop to another task
            // between a sensor frame and its command.
            sensor: s
                .declare_subscriber(k.sensor(&run))
                .callback(move |sample| {
                    side.lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .on_frame(&sample)
                })
                .await
                .map_err(BusError::zenoh)?,
            sensor_side,
            truth: {
                let side = truth_side.clone();
                s.declare_subscriber(k.truth(&run))
                    .callback(move |sample| side.on_frame(&sample))
                    .await
                    .map_err(BusError::zenoh)?
            },
            truth_side,
            status_in: s
                .declare_subscriber(k.status(&run))
                .await
                .map_err(BusError::zenoh)?,
            plant_alive: s
                .liveliness()
                .declare_subscriber(k.alive_plant(&plant))
                .await
                .map_err(BusError::zenoh)?,
            status: publisher(k.status(&run)).await?,
        };

        // Subscribed before the plant hears of the run: no step goes unrecorded.
        let mut files = match &self.runs_dir {
            Some(dir) => Some(
                RunFiles::create(dir, &run, &spec, resolved.steps as u64)
                    .map_err(|e| StartError::Recording(e.to_string()))?,
            ),
            None => None,
        };
        let recorder = match &self.runs_dir {
            Some(dir) if record => {
                let meta = RecordingMeta {
                    run: run.clone(),
                    scenario: spec.scenario.clone(),
                    n_x,
                    n_u,
                    dt_s: resolved.scenario.dt_s,
                    total_steps: resolved.steps as u64,
                    spec_json: serde_json::to_string_pretty(&spec).unwrap_or_default(),
                };
                let path = dir.join(&run).join("recording.rrd");
                Some(
                    RunRecorder::start(s, k, meta, path)
                        .await
                        .map_err(|e| StartError::Recording(e.to_string()))?,
                )
            }
            _ => None,
        };
        let accepted = self.request_run(&plant, &run, &spec).await;
        if let Err(e) = accepted {
            drop(recorder);
            if let Some(f) = files {
                f.discard();
            }
            return Err(e);
        }
        if let Some(f) = &mut files {
            f.recorder = recorder;
            f.running(&plant);
        }

        let handle = RunHandle {
            run: run.clone(),
            plant: plant.clone(),
            steps: steps_done,
            total_steps: resolved.steps as u64,
            report: report_rx,
        };
        self.runs
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(run.clone(), handle.clone());
        self.counters.runs_started.fetch_add(1, Ordering::Relaxed);
        let counters = self.counters.clone();
        let n = (n_x, n_u, resolved.steps);
        tokio::spawn(drive_run(
            channels, run, plant, n, report_tx, counters, files,
        ));
        Ok(handle)
    }

    /// Sends the run request to the plant and reads its answer.
    async fn request_run(&self, plant: &str, run: &str, spec: &RunSpec) -> Result<(), StartError> {
        let (s, k) = (&self.session, &self.keys);
        let request = RunRequest {
            v: VERSION,
            run: run.to_string(),
            spec: spec.clone(),
        };
        let replies = s
            .get(k.runs(plant))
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
        Ok(())
    }
}

type FifoSub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The controller side of one run's steps, driven from the sensor callback.
struct SensorSide {
    controller: Controller,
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
        let u = self.controller.step(frame.t, frame.x.as_deref()).to_vec();
        let command = CommandFrame {
            v: VERSION,
            run: self.run.clone(),
            step: frame.step,
            u,
        };
        if let Err(e) = self.command.put(encode(&command)).wait() {
            self.failure = Some(format!("publishing the command failed: {e}"));
            return;
        }
        let tel = self.controller.telemetry();
        self.commands.extend_from_slice(&command.u);
        self.g_hats.extend_from_slice(tel.g_hat);
        let telemetry = TelemetryFrame {
            v: VERSION,
            run: self.run.clone(),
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
        let _ = self.telemetry.put(encode(&telemetry)).wait();
        self.steps_done.store(self.next_step, Ordering::Relaxed);
    }
}

/// The controller side's copy of the plant's truth, filled in the truth
/// callback (a task woken once a step would cost a thread hop per step).
struct TruthSide {
    run: String,
    n_x: usize,
    trajectory: Mutex<Trajectory>,
    bad: AtomicU64,
    /// The step count the plant reported at its end (`u64::MAX` before that):
    /// the frame that completes it wakes the run's task.
    awaited_steps: AtomicU64,
    complete: tokio::sync::Notify,
    counters: Arc<ControllerCounters>,
}

impl TruthSide {
    fn on_frame(&self, sample: &zenoh::sample::Sample) {
        let mut trajectory = self.trajectory.lock().unwrap_or_else(|p| p.into_inner());
        match decode::<TruthFrame>(&sample.payload().to_bytes()) {
            Ok(f)
                if f.run == self.run
                    && f.step == trajectory.steps() as u64
                    && f.x.len() == self.n_x =>
            {
                trajectory.t_s.push(f.t);
                trajectory.x.extend_from_slice(&f.x);
                trajectory.x_d.extend_from_slice(&f.x_d);
                trajectory.u_applied.extend_from_slice(&f.u_applied);
                trajectory.sensor_dropped.push(f.sensor_dropped);
                trajectory.actuator_dropped.push(f.actuator_dropped);
                trajectory.g.extend_from_slice(&f.g);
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
        self.trajectory
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .steps()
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

/// How long to wait for the last truth frames after the plant's final status.
const TRUTH_GRACE: Duration = Duration::from_secs(2);

/// A plant that is alive but sends nothing for this long has hung.
pub const SENSOR_SILENCE: Duration = Duration::from_secs(10);

async fn drive_run(
    ch: ControllerChannels,
    run: String,
    plant: String,
    (n_x, n_u, total_steps): (usize, usize, usize),
    report_tx: watch::Sender<Option<Box<RunReport>>>,
    counters: Arc<ControllerCounters>,
    mut files: Option<RunFiles>,
) {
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
                    Ok(s) if s.from == Side::Plant && s.state != RunState::Started => {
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
                if let Some(f) = &mut files {
                    f.progress(truth.steps() as u64);
                }
                let side = ch.sensor_side.lock().unwrap_or_else(|p| p.into_inner());
                if let Some(f) = &side.failure {
                    failure = Some(f.clone());
                    break;
                }
                if grace_until.is_some_and(|g| tokio::time::Instant::now() >= g) {
                    failure = Some("the plant's last truth frames did not arrive".into());
                    break;
                }
                if grace_until.is_none() && side.last_frame.elapsed() > SENSOR_SILENCE {
                    failure = Some(format!("no sensor frame for {} s: the plant has hung", SENSOR_SILENCE.as_secs()));
                    break;
                }
            }
        }
    }
    drop(ch.sensor);
    drop(ch.truth);
    let mut trajectory =
        std::mem::take(&mut *truth.trajectory.lock().unwrap_or_else(|p| p.into_inner()));
    bad += truth.bad.load(Ordering::Relaxed);
    let (commands, g_hats) = {
        let mut side = ch.sensor_side.lock().unwrap_or_else(|p| p.into_inner());
        side.closed = true;
        bad += side.bad;
        (
            std::mem::take(&mut side.commands),
            std::mem::take(&mut side.g_hats),
        )
    };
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
        recording: None,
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
    let mut report = report;
    if let Some(files) = files {
        files.finish(&mut report).await;
    }
    report_tx.send_replace(Some(Box::new(report)));
}

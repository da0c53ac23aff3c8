//! The plant service: simulates the models of its [`PlantCatalog`] (the
//! presets by default, the unseen-plant suite, a library user's own plants)
//! for any number of concurrent runs, each with its own seeded links, and speaks the bus
//! contract (DESIGN §5). The stepping is [`PlantRunner`], the same code the
//! in-process loop uses, so a lockstep run over the bus reproduces it to the bit.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait as _};

use super::keys::{check_chunk, KeySpace};
use super::messages::{
    decode, encode, CommandFrame, ControlCommand, ControlEvent, LoadReply, ModelInfo, ModelsReply,
    RunReply, RunRequest, SensorFrame, Side, StatusEvent, TruthFrame, VERSION,
};
use super::session::BusError;
use super::traffic::{FrameKey, Traffic};
use crate::error::FieldError;
use crate::model::PlantCatalog;
use crate::observe::lock;
use crate::plants::Plant;
use crate::run::{EndOfStep, Ending, LoopStats, Outcome, Phase};
use crate::scenario::{Mode, ResolvedRun, Scenario};
use crate::sim::PlantRunner;

/// How patient the plant is with its controller.
#[derive(Debug, Clone, Copy)]
pub struct PlantOptions {
    /// Lockstep: how long to wait for a step's command before counting it lost.
    pub command_timeout: Duration,
    /// A run fails after this many consecutive missing commands.
    pub max_consecutive_missing: u64,
    /// Runs at once; a run past it is refused (naming `plant`). `None`: no limit.
    pub capacity: Option<usize>,
}

impl Default for PlantOptions {
    fn default() -> Self {
        Self {
            command_timeout: Duration::from_millis(500),
            max_consecutive_missing: 3,
            capacity: None,
        }
    }
}

/// Counters of the whole service, readable while it runs.
#[derive(Debug, Default)]
pub struct PlantCounters {
    pub bad_payloads: AtomicU64,
    pub runs_started: AtomicU64,
    pub runs_rejected: AtomicU64,
    /// What its runs put (sensor, truth, status) and received (command,
    /// control), per key; its load reply tells them.
    pub traffic: Traffic,
}

/// The models a plant service of the presets advertises.
pub fn model_infos() -> Vec<ModelInfo> {
    PlantCatalog::presets().models()
}

fn rejection(run: &str, field: &str, reason: impl Into<String>) -> RunReply {
    RunReply::rejected(run, FieldError::new(field, reason))
}

/// Runs the plant service of the presets until `shutdown` resolves.
pub async fn serve_plant(
    session: Session,
    keys: KeySpace,
    id: String,
    options: PlantOptions,
    counters: Arc<PlantCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<(), BusError> {
    let catalog = Arc::new(PlantCatalog::presets());
    serve_catalog(session, keys, id, catalog, options, counters, shutdown).await
}

/// Runs the plant service of `catalog`'s models until `shutdown` resolves.
pub async fn serve_catalog(
    session: Session,
    keys: KeySpace,
    id: String,
    catalog: Arc<PlantCatalog>,
    options: PlantOptions,
    counters: Arc<PlantCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<(), BusError> {
    check_chunk("plant id", &id)?;
    let models = catalog.models();
    let models_reply = encode(&ModelsReply {
        v: VERSION,
        plant: id.clone(),
        models,
    });
    let models_q = session.declare_queryable(keys.models(&id)).await?;
    let runs_q = session.declare_queryable(keys.runs(&id)).await?;
    let load_q = session.declare_queryable(keys.load(&id)).await?;
    // Declared last: a controller that sees the token can query at once.
    let _token = session
        .liveliness()
        .declare_token(keys.alive_plant(&id))
        .await?;
    let active: Arc<Mutex<HashMap<String, ActiveRun>>> = Arc::default();
    tracing::info!(plant = %id, prefix = keys.prefix(), "plant service up");
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            query = models_q.recv_async() => {
                let Ok(query) = query else { break };
                if let Err(e) = query.reply(query.key_expr().clone(), models_reply.clone()).await {
                    tracing::warn!("models reply failed: {e}");
                }
            }
            query = load_q.recv_async() => {
                let Ok(query) = query else { break };
                let load = LoadReply {
                    v: VERSION,
                    plant: id.clone(),
                    active_runs: running(&active) as u64,
                    capacity: options.capacity.map(|c| c as u64),
                    traffic: Some(counters.traffic.counts()),
                };
                if let Err(e) = query.reply(query.key_expr().clone(), encode(&load)).await {
                    tracing::warn!("load reply failed: {e}");
                }
            }
            query = runs_q.recv_async() => {
                let Ok(query) = query else { break };
                let payload = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                let reply = match decode::<RunRequest>(&payload) {
                    Err(e) => {
                        counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("bad run request: {e}");
                        rejection("", "payload", e.to_string())
                    }
                    Ok(request) => {
                        start_run(&session, &keys, &active, &catalog, request, options, &counters).await
                    }
                };
                if !reply.accepted {
                    counters.runs_rejected.fetch_add(1, Ordering::Relaxed);
                }
                if let Err(e) = query.reply(query.key_expr().clone(), encode(&reply)).await {
                    tracing::warn!("run reply failed: {e}");
                }
            }
        }
    }
    for (_, active_run) in lock(&active).drain() {
        active_run.task.abort();
    }
    tracing::info!(plant = %id, "plant service down");
    Ok(())
}

/// The runs still going (not ended, not letting go of their keys).
fn running(active: &Mutex<HashMap<String, ActiveRun>>) -> usize {
    lock(active)
        .values()
        .filter(|r| !r.task.is_finished() && !r.ended.load(Ordering::Acquire))
        .count()
}

/// A run this plant service is running.
struct ActiveRun {
    task: tokio::task::JoinHandle<()>,
    /// Set just before the run's final status goes out (see [`RunChannels::end`]).
    ended: Arc<AtomicBool>,
}

/// How long a new run with an ended run's id waits for that run to let go of
/// its keys (dropping them takes microseconds; this bounds a stuck one).
const ENDED_RUN_GRACE: Duration = Duration::from_secs(1);

/// Validates a request and, when it is good, starts its run; the reply says which.
async fn start_run(
    session: &Session,
    keys: &KeySpace,
    active: &Arc<Mutex<HashMap<String, ActiveRun>>>,
    catalog: &PlantCatalog,
    request: RunRequest,
    options: PlantOptions,
    counters: &Arc<PlantCounters>,
) -> RunReply {
    let run = request.run.clone();
    if let Err(e) = check_chunk("run id", &run) {
        return rejection(&run, "run", e.to_string());
    }
    let (resolved, plant) = match catalog.resolve(&request.spec) {
        Ok(r) => r,
        Err(e) => return RunReply::rejected(&run, e),
    };
    if let Some(theirs) = &request.resolved {
        let ours = resolved.parameters();
        if let Some(field) = ours.first_difference(theirs) {
            return rejection(
                &run,
                &format!("resolved.{field}"),
                format!(
                    "the controller resolved the spec to another `{field}` than this plant \
                     (different versions or models of the same name?)"
                ),
            );
        }
    }
    let ending = {
        let mut active = lock(active);
        active.retain(|_, r| !r.task.is_finished());
        match active.remove(&run) {
            // Its end is announced, so a controller may reuse the id at once:
            // the task is only letting go of the run's keys.
            Some(r) if r.ended.load(Ordering::Acquire) => Some(r.task),
            Some(r) => {
                active.insert(run.clone(), r);
                return rejection(&run, "run", format!("run `{run}` is already running here"));
            }
            None => None,
        }
    };
    if let Some(task) = ending {
        let _ = tokio::time::timeout(ENDED_RUN_GRACE, task).await;
    }
    if let Some(capacity) = options.capacity {
        let running = running(active);
        if running >= capacity {
            return rejection(
                &run,
                "plant",
                format!("plant at capacity: {running} of {capacity} runs running"),
            );
        }
    }
    let channels = match RunChannels::declare(session, keys, &run, counters.clone()).await {
        Ok(c) => c,
        Err(e) => {
            return rejection(
                &run,
                "run",
                format!("could not declare the run's keys: {e}"),
            )
        }
    };
    counters.runs_started.fetch_add(1, Ordering::Relaxed);
    let ended = channels.ended.clone();
    let task = tokio::spawn(run_plant(channels, resolved, plant, options, run.clone()));
    lock(active).insert(run.clone(), ActiveRun { task, ended });
    RunReply::accepted(&run)
}

/// The keys one run uses on the plant side, declared before the run is accepted
/// so that the controller's first command cannot be missed.
struct RunChannels {
    commands: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    control: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    sensor: zenoh::pubsub::Publisher<'static>,
    truth: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
    ended: Arc<AtomicBool>,
    counters: Arc<PlantCounters>,
}

impl RunChannels {
    /// Publishes the run's final status. The run counts as ended from just
    /// before: whoever sees the status may start a run with the same id.
    fn end(&self, final_status: Vec<u8>) {
        self.ended.store(true, Ordering::Release);
        let _ = self.put_status(final_status);
    }

    fn put_sensor(&self, frame: Vec<u8>) -> zenoh::Result<()> {
        self.put(&self.sensor, FrameKey::Sensor, frame)
    }
    fn put_truth(&self, frame: Vec<u8>) -> zenoh::Result<()> {
        self.put(&self.truth, FrameKey::Truth, frame)
    }
    fn put_status(&self, event: Vec<u8>) -> zenoh::Result<()> {
        self.put(&self.status, FrameKey::Status, event)
    }

    /// Puts `payload` with `publisher`, the run's `key`, counted once zenoh
    /// took it. A zenoh put completes without waiting on anything async (its
    /// `.await` is `ready(wait())`), so both loops use this.
    fn put(
        &self,
        publisher: &zenoh::pubsub::Publisher<'static>,
        key: FrameKey,
        payload: Vec<u8>,
    ) -> zenoh::Result<()> {
        let bytes = payload.len();
        publisher.put(payload).wait()?;
        self.counters.traffic.sent(key, bytes);
        Ok(())
    }

    /// Counts a sample that came on the run's `key` (command or control).
    fn received(&self, key: FrameKey, sample: &zenoh::sample::Sample) {
        self.counters.traffic.received(key, sample.payload().len());
    }

    async fn declare(
        session: &Session,
        keys: &KeySpace,
        run: &str,
        counters: Arc<PlantCounters>,
    ) -> Result<Self, BusError> {
        let publisher = |key: String| async move {
            session
                .declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(BusError::from)
        };
        Ok(Self {
            commands: session.declare_subscriber(keys.command(run)).await?,
            control: session.declare_subscriber(keys.control(run)).await?,
            sensor: publisher(keys.sensor(run)).await?,
            truth: publisher(keys.truth(run)).await?,
            status: publisher(keys.status(run)).await?,
            ended: Arc::default(),
            counters,
        })
    }
}

/// Percentile of sorted microseconds.
pub(crate) fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((sorted.len() - 1) as f64 * p).round() as usize;
    Some(sorted[rank])
}

/// How one step's wait for its command ended.
enum Wait {
    Command(Vec<f64>),
    /// The controller's command was not finite: the run ends here.
    Diverged(String),
    Missing,
    Stop,
}

/// How a run ended on the plant side.
type End = Ending;

/// The plant side of one run between the bus waits: it makes the frames,
/// judges the commands and keeps the loop statistics. The lockstep loop
/// (async, many runs share the runtime) and the real-time loop (a thread of
/// its own, on the wall clock) both drive it, so they cannot differ in what a
/// step does.
struct PlantLoop<'a> {
    run_id: String,
    runner: PlantRunner<'a>,
    scenario: &'a Scenario,
    end_of_step: EndOfStep,
    total_steps: usize,
    options: PlantOptions,
    realtime: bool,
    stats: LoopStats,
    consecutive_missing: u64,
    latencies_us: Vec<f64>,
    /// The truth frame of the last step, published just before the next
    /// sensor frame so that zenoh sends both in one batch.
    pending_truth: Option<Vec<u8>>,
}

impl<'a> PlantLoop<'a> {
    fn new(
        run: &'a ResolvedRun,
        plant: &'a dyn Plant,
        options: PlantOptions,
        run_id: String,
    ) -> Self {
        let sc = &run.scenario;
        Self {
            run_id,
            runner: PlantRunner::new(
                plant,
                &sc.reference,
                &sc.x0,
                sc.dt_s,
                run.links,
                run.spec.seed,
            ),
            scenario: sc,
            end_of_step: EndOfStep::new(sc.state_bound),
            total_steps: run.steps,
            options,
            realtime: run.spec.mode == Mode::Realtime,
            stats: LoopStats::default(),
            consecutive_missing: 0,
            latencies_us: Vec::with_capacity(run.steps),
            pending_truth: None,
        }
    }

    fn status(&self, state: Phase, reason: Option<String>, stats: Option<LoopStats>) -> Vec<u8> {
        encode(&StatusEvent {
            v: VERSION,
            run: self.run_id.clone(),
            from: Side::Plant,
            state,
            reason,
            steps: self.runner.step() as u64,
            total_steps: self.total_steps as u64,
            metrics: None,
            links: stats.is_some().then(|| self.runner.link_stats()),
            stats,
        })
    }

    /// The sensor frame of the current step (draws the sensor link).
    fn sensor_frame(&mut self) -> Vec<u8> {
        let step = self.runner.step() as u64;
        let t = self.runner.t_s();
        let u_applied_last_step = (step > 0).then(|| self.runner.u_applied().to_vec());
        let sample = self.runner.sense();
        let frame = SensorFrame {
            v: VERSION,
            run: self.run_id.clone(),
            step,
            t,
            measured_step: sample
                .filter(|s| s.age_steps > 0)
                .map(|s| step - s.age_steps),
            x: sample.map(|s| s.x.to_vec()),
            u_applied_last_step,
        };
        encode(&frame)
    }

    /// Publishes the last step's truth frame, then this step's sensor frame
    /// (drawing the sensor link). The truth waits in zenoh's batch and leaves
    /// with the express sensor frame in one write. Both loops use this.
    fn publish_step(&mut self, ch: &RunChannels) -> Result<(), End> {
        if let Some(truth) = self.pending_truth.take() {
            ch.put_truth(truth)
                .map_err(|e| publish_failed("truth", e))?;
        }
        ch.put_sensor(self.sensor_frame())
            .map_err(|e| publish_failed("sensor", e))
    }

    /// A payload on the command key: this step's command (or the
    /// controller's word that it diverged, even for an earlier step), or
    /// `None` (a late command for an earlier step is ignored, anything else
    /// is counted bad).
    fn command_of(&mut self, payload: &[u8]) -> Option<Wait> {
        let k = self.runner.step() as u64;
        let n_u = self.scenario.controller.n_u;
        match decode::<CommandFrame>(payload) {
            // Late or not: the controller has stopped computing commands.
            Ok(CommandFrame {
                run,
                step,
                diverged: Some(reason),
                ..
            }) if run == self.run_id && step <= k => Some(Wait::Diverged(reason)),
            Ok(c)
                if c.run == self.run_id
                    && c.step == k
                    && c.u.len() == n_u
                    && c.u.iter().all(|u| u.is_finite()) =>
            {
                Some(Wait::Command(c.u))
            }
            // A late answer to an earlier step: already counted as missing.
            Ok(c) if c.run == self.run_id && c.step < k => None,
            Ok(_) | Err(_) => {
                self.stats.bad_payloads += 1;
                None
            }
        }
    }

    /// A payload on the control key: whether it stops the run.
    fn is_stop(&mut self, payload: &[u8]) -> bool {
        match decode::<ControlEvent>(payload) {
            Ok(ControlEvent {
                command: ControlCommand::Stop,
                ..
            }) => true,
            Err(_) => {
                self.stats.bad_payloads += 1;
                false
            }
        }
    }

    /// Books how the wait ended; the command to apply, or how the run ends.
    fn judge(
        &mut self,
        wait: Wait,
        sent: Instant,
        deadline: Instant,
    ) -> Result<Option<Vec<f64>>, End> {
        let (run_id, k) = (&self.run_id, self.runner.step());
        let command = match wait {
            Wait::Stop => return Err(Ending::new(Outcome::Stopped, "stopped by the controller")),
            Wait::Diverged(reason) => return Err(Ending::diverged(reason)),
            // A timer may fire late: a command after the deadline is a miss all the same.
            Wait::Command(_) if self.realtime && Instant::now() > deadline => {
                tracing::debug!(run = %run_id, step = k, after_us = sent.elapsed().as_micros() as u64, "command after the deadline");
                self.latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
                self.stats.commands_missing += 1;
                self.stats.deadline_misses += 1;
                None
            }
            Wait::Command(u) => {
                self.latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
                self.consecutive_missing = 0;
                Some(u)
            }
            Wait::Missing => {
                tracing::debug!(run = %run_id, step = k, after_us = sent.elapsed().as_micros() as u64, "no command by the deadline");
                self.stats.commands_missing += 1;
                if self.realtime {
                    self.stats.deadline_misses += 1;
                }
                self.consecutive_missing += 1;
                self.stats.max_consecutive_missing = self
                    .stats
                    .max_consecutive_missing
                    .max(self.consecutive_missing);
                None
            }
        };
        if !self.realtime && self.consecutive_missing >= self.options.max_consecutive_missing {
            return Err(Ending::failed(format!(
                "no command for {} consecutive steps ({} ms each): the controller is gone",
                self.consecutive_missing,
                self.options.command_timeout.as_millis()
            )));
        }
        Ok(command)
    }

    /// Applies the command, integrates and keeps the step's truth frame for
    /// publishing; `Err` when the run diverged.
    fn actuate(&mut self, command: Option<Vec<f64>>) -> Result<(), End> {
        let truth = self.runner.actuate(command.as_deref());
        self.pending_truth = Some(encode(&TruthFrame::new(&self.run_id, &truth)));
        match self.end_of_step.state(self.runner.x()) {
            Some(reason) => Err(Ending::diverged(reason)),
            None => Ok(()),
        }
    }

    /// The run's last status event, with the loop statistics and the
    /// latency percentiles.
    fn final_status(&mut self, end: End) -> Vec<u8> {
        tracing::info!(run = %self.run_id, steps = self.runner.step(), outcome = %end.outcome, "plant run ended");
        self.latencies_us.sort_by(f64::total_cmp);
        let mut stats = self.stats;
        stats.latency_p50_us = percentile(&self.latencies_us, 0.5);
        stats.latency_p99_us = percentile(&self.latencies_us, 0.99);
        self.status(Phase::Ended(end.outcome), end.reason, Some(stats))
    }
}

fn publish_failed(what: &str, e: impl std::fmt::Display) -> End {
    Ending::failed(format!("publishing the {what} frame failed: {e}"))
}

/// How often a lockstep loop yields to the runtime; well below the capacity
/// of a subscriber queue (zenoh's default FIFO holds 256 samples).
const YIELD_EVERY_STEPS: usize = 16;

/// One run on the plant side.
async fn run_plant(
    ch: RunChannels,
    run: ResolvedRun,
    plant: Arc<dyn Plant>,
    options: PlantOptions,
    run_id: String,
) {
    if run.spec.mode == Mode::Realtime {
        // The wall clock wants a thread of its own: tokio's timer has a 1 ms
        // grain and its workers are shared with every other run.
        let cancel = Arc::new(AtomicBool::new(false));
        let _cancel_on_drop = CancelOnDrop(cancel.clone());
        let thread = tokio::task::spawn_blocking(move || {
            realtime_run(ch, run, plant.as_ref(), options, run_id, &cancel)
        });
        let _ = thread.await;
        return;
    }
    let mut lp = PlantLoop::new(&run, plant.as_ref(), options, run_id);
    let _ = ch.put_status(lp.status(Phase::Running, None, None));
    let timeout = tokio::time::sleep(options.command_timeout);
    tokio::pin!(timeout);
    let end = loop {
        if lp.runner.step() == lp.total_steps {
            break Ending::FINISHED;
        }
        if let Err(end) = lp.publish_step(&ch) {
            break end;
        }
        let sent = Instant::now();
        let deadline = sent + options.command_timeout;
        timeout.as_mut().reset(deadline.into());
        let wait = loop {
            tokio::select! {
                sample = ch.commands.recv_async() => {
                    let Ok(sample) = sample else { break Wait::Missing };
                    ch.received(FrameKey::Command, &sample);
                    if let Some(wait) = lp.command_of(&sample.payload().to_bytes()) {
                        break wait;
                    }
                }
                sample = ch.control.recv_async() => {
                    let Ok(sample) = sample else { break Wait::Missing };
                    ch.received(FrameKey::Control, &sample);
                    if lp.is_stop(&sample.payload().to_bytes()) {
                        break Wait::Stop;
                    }
                }
                _ = &mut timeout => break Wait::Missing,
            }
        };
        let step = lp.judge(wait, sent, deadline).and_then(|u| lp.actuate(u));
        if let Err(end) = step {
            break end;
        }
        // A controller in this same session answers inside our own `put`, so
        // this loop may never wait: yield now and then, or the tasks that
        // drain the local subscribers (woken onto this worker) never run and
        // a full subscriber queue blocks this thread for good. Not every
        // step: a yield costs a pass of the I/O driver, a syscall.
        if lp.runner.step().is_multiple_of(YIELD_EVERY_STEPS) {
            tokio::task::yield_now().await;
        }
    };
    let end = match lp.pending_truth.take() {
        Some(truth) => match ch.put_truth(truth) {
            Err(e) if end.outcome == Outcome::Finished => publish_failed("truth", e),
            _ => end,
        },
        None => end,
    };
    ch.end(lp.final_status(end));
}

/// Sets its flag when dropped: the async side of a real-time run was aborted.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A real-time run on its own thread: step k's sensor frame goes out at
/// `k Δt` after the start, its command must be back by `(k+1) Δt`.
fn realtime_run(
    ch: RunChannels,
    run: ResolvedRun,
    plant: &dyn Plant,
    options: PlantOptions,
    run_id: String,
    cancel: &AtomicBool,
) {
    let mut lp = PlantLoop::new(&run, plant, options, run_id);
    let _ = ch.put_status(lp.status(Phase::Running, None, None));
    let step_period = Duration::from_secs_f64(run.scenario.dt_s);
    let started = Instant::now();
    let end = loop {
        let k = lp.runner.step();
        if k == lp.total_steps {
            break Ending::FINISHED;
        }
        if cancel.load(Ordering::Relaxed) {
            break Ending::new(Outcome::Stopped, "the plant service is shutting down");
        }
        if let Err(end) = lp.publish_step(&ch) {
            break end;
        }
        let sent = Instant::now();
        let late = sent.saturating_duration_since(started + step_period * k as u32);
        if late > step_period / 4 {
            tracing::debug!(run = %lp.run_id, step = k, late_us = late.as_micros() as u64, "real-time step starts late");
        }
        let deadline = started + step_period * (k as u32 + 1);
        let mut wait = Wait::Missing;
        while let Ok(Some(sample)) = ch.control.try_recv() {
            ch.received(FrameKey::Control, &sample);
            if lp.is_stop(&sample.payload().to_bytes()) {
                wait = Wait::Stop;
            }
        }
        if !matches!(wait, Wait::Stop) {
            // Ok(None): the deadline passed; Err: the subscriber is gone.
            while let Ok(Some(sample)) = ch.commands.recv_deadline(deadline) {
                ch.received(FrameKey::Command, &sample);
                if let Some(command) = lp.command_of(&sample.payload().to_bytes()) {
                    wait = command;
                    break;
                }
            }
        }
        let step = lp.judge(wait, sent, deadline).and_then(|u| lp.actuate(u));
        if let Err(end) = step {
            break end;
        }
        // A command that came before the deadline still waits for it: the plant steps on the clock.
        precise_sleep_until(deadline);
    };
    if let Some(truth) = lp.pending_truth.take() {
        let _ = ch.put_truth(truth);
    }
    ch.end(lp.final_status(end));
}

/// Sleeps until `deadline` to within a few microseconds: a thread sleep for
/// the bulk (its wake-up is tens of µs late) and a spin for the last stretch.
pub(crate) fn precise_sleep_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(80);
    if let Some(bulk) = deadline
        .checked_duration_since(Instant::now())
        .and_then(|d| d.checked_sub(SPIN))
    {
        std::thread::sleep(bulk);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

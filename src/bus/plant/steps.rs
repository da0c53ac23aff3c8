//! One run on the plant side between the bus waits: its keys
//! ([`RunChannels`]) and what a step does ([`PlantLoop`]: make the frames,
//! judge the command, integrate, keep the truth for its block). The
//! per-run loops ([`super::single`]) and the batch that steps one
//! controller's runs together ([`super::batch`]) drive it, so they cannot
//! differ in what a step does.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait as _};

use crate::bus::keys::KeySpace;
use crate::bus::messages::{
    decode, encode, CommandFrame, ControlCommand, ControlEvent, SensorFrame, Side, StatusEvent,
    TruthBlock, TruthFrame, BLOCK_AGE, BLOCK_STEPS, CONTRACT_VERSION, VERSION,
};
use crate::bus::session::BusError;
use crate::bus::traffic::{FrameKey, Traffic};
use crate::run::{EndOfStep, Ending, LoopStats, Outcome, Phase};
use crate::scenario::{Mode, ResolvedRun};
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
    /// control), per key, a batch counted as one message; its load reply
    /// tells them.
    pub traffic: Traffic,
}

pub(super) type FifoSub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Where a batched run's control events go, as `(run, payload)`.
pub(super) type ControlSink = Arc<dyn Fn(String, Vec<u8>) + Send + Sync>;

/// Where a run's commands and control events come from.
pub(super) enum Reads {
    /// Its own `command` and `control` keys, read by its loop.
    Own,
    /// Its batch's command key; its `control` events go to the sink.
    Batch(ControlSink),
}

/// The run's own command and control keys, for a run with a loop of its own.
pub(super) struct Inbox {
    pub commands: FifoSub,
    pub control: FifoSub,
}

/// The keys one run uses on the plant side, declared before the run is accepted
/// so that the controller's first command cannot be missed.
pub(super) struct RunChannels {
    /// `None` for a batched run (its batch reads them).
    pub inbox: Option<Inbox>,
    /// A batched run's control key, handed to its batch.
    _control_to_batch: Option<zenoh::pubsub::Subscriber<()>>,
    /// `None` for a batched run: its sensor frames travel in its batch.
    sensor: Option<zenoh::pubsub::Publisher<'static>>,
    truth: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
    pub ended: Arc<AtomicBool>,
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
        match &self.sensor {
            Some(sensor) => self.put(sensor, FrameKey::Sensor, frame),
            None => Err("a batched run has no sensor key of its own".into()),
        }
    }
    fn put_truth(&self, payload: Vec<u8>) -> zenoh::Result<()> {
        self.put(&self.truth, FrameKey::Truth, payload)
    }
    pub fn put_status(&self, event: Vec<u8>) -> zenoh::Result<()> {
        self.put(&self.status, FrameKey::Status, event)
    }

    /// Puts `payload` with `publisher`, the run's `key`, counted once zenoh
    /// took it. A zenoh put completes without waiting on anything async (its
    /// `.await` is `ready(wait())`), so every loop uses this.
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
    pub fn received(&self, key: FrameKey, sample: &zenoh::sample::Sample) {
        self.counters.traffic.received(key, sample.payload().len());
    }

    pub async fn declare(
        session: &Session,
        keys: &KeySpace,
        run: &str,
        counters: Arc<PlantCounters>,
        reads: Reads,
    ) -> Result<Self, BusError> {
        let publisher = |key: String| async move {
            session
                .declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(BusError::from)
        };
        let (inbox, control_to_batch, sensor) = match reads {
            Reads::Own => (
                Some(Inbox {
                    commands: session.declare_subscriber(keys.command(run)).await?,
                    control: session.declare_subscriber(keys.control(run)).await?,
                }),
                None,
                Some(publisher(keys.sensor(run)).await?),
            ),
            Reads::Batch(to_batch) => {
                let run_id = run.to_string();
                let traffic_counters = counters.clone();
                let control = session
                    .declare_subscriber(keys.control(run))
                    .callback(move |sample| {
                        let payload = sample.payload().to_bytes().into_owned();
                        traffic_counters
                            .traffic
                            .received(FrameKey::Control, payload.len());
                        to_batch(run_id.clone(), payload);
                    })
                    .await?;
                (None, Some(control), None)
            }
        };
        Ok(Self {
            inbox,
            _control_to_batch: control_to_batch,
            sensor,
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
pub(super) enum Wait {
    Command(Vec<f64>),
    /// The controller's command was not finite: the run ends here.
    Diverged(String),
    Missing,
    Stop,
}

/// How a run ended on the plant side.
pub(super) type End = Ending;

/// The plant side of one run between the bus waits: it makes the frames,
/// judges the commands and keeps the loop statistics.
pub(super) struct PlantLoop<'a> {
    pub run_id: String,
    pub runner: PlantRunner<'a>,
    n_u: usize,
    end_of_step: EndOfStep,
    pub total_steps: usize,
    options: PlantOptions,
    realtime: bool,
    stats: LoopStats,
    consecutive_missing: u64,
    latencies_us: Vec<f64>,
    /// The truth of the steps not yet published: one frame for a
    /// controller of contract 1 (put just before the next sensor frame, so
    /// that zenoh sends both in one batch), up to a block for one of 2.
    pending_truth: Vec<TruthFrame>,
    /// When the first frame of `pending_truth` was made.
    truth_since: Instant,
    truth_blocks: bool,
}

impl<'a> PlantLoop<'a> {
    /// The plant side of `run`, stepping `runner`; its truth in blocks when
    /// the controller reads contract 2 (`truth_blocks`).
    pub fn new(
        run: &ResolvedRun,
        runner: PlantRunner<'a>,
        options: PlantOptions,
        run_id: String,
        truth_blocks: bool,
    ) -> Self {
        let sc = &run.scenario;
        Self {
            run_id,
            runner,
            n_u: sc.controller.n_u,
            end_of_step: EndOfStep::new(sc.state_bound),
            total_steps: run.steps,
            options,
            realtime: run.spec.mode == Mode::Realtime,
            stats: LoopStats::default(),
            consecutive_missing: 0,
            latencies_us: Vec::with_capacity(run.steps),
            pending_truth: Vec::with_capacity(if truth_blocks { BLOCK_STEPS } else { 1 }),
            truth_since: Instant::now(),
            truth_blocks,
        }
    }

    /// How long the run waits for a step's command.
    pub fn command_timeout(&self) -> Duration {
        self.options.command_timeout
    }

    pub fn status(
        &self,
        state: Phase,
        reason: Option<String>,
        stats: Option<LoopStats>,
    ) -> Vec<u8> {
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
    pub fn sensor_frame(&mut self) -> SensorFrame {
        let step = self.runner.step() as u64;
        let t = self.runner.t_s();
        let u_applied_last_step = (step > 0).then(|| self.runner.u_applied().to_vec());
        let sample = self.runner.sense();
        SensorFrame {
            v: VERSION,
            run: self.run_id.clone(),
            step,
            t,
            measured_step: sample
                .filter(|s| s.age_steps > 0)
                .map(|s| step - s.age_steps),
            x: sample.map(|s| s.x.to_vec()),
            u_applied_last_step,
        }
    }

    /// Publishes the truth kept so far when it is due: the last step's
    /// frame for a controller of contract 1, a block when it is full or
    /// [`BLOCK_AGE`] old, and everything when `all` (the run's end).
    pub fn publish_truth(&mut self, ch: &RunChannels, all: bool) -> Result<(), End> {
        if self.pending_truth.is_empty() {
            return Ok(());
        }
        let payload = if !self.truth_blocks {
            encode(&self.pending_truth[0])
        } else if all
            || self.pending_truth.len() >= BLOCK_STEPS
            || self.truth_since.elapsed() >= BLOCK_AGE
        {
            encode(&TruthBlock {
                v: CONTRACT_VERSION,
                run: self.run_id.clone(),
                frames: std::mem::take(&mut self.pending_truth),
            })
        } else {
            return Ok(());
        };
        self.pending_truth.clear();
        ch.put_truth(payload)
            .map_err(|e| publish_failed("truth", e))
    }

    /// Publishes the truth that is due, then this step's sensor frame
    /// (drawing the sensor link) on the run's own key. The truth waits in
    /// zenoh's batch and leaves with the express sensor frame in one write.
    pub fn publish_step(&mut self, ch: &RunChannels) -> Result<(), End> {
        self.publish_truth(ch, false)?;
        ch.put_sensor(encode(&self.sensor_frame()))
            .map_err(|e| publish_failed("sensor", e))
    }

    /// A payload on the command key: see [`Self::command_frame`].
    pub fn command_of(&mut self, payload: &[u8]) -> Option<Wait> {
        match decode::<CommandFrame>(payload) {
            Ok(frame) => self.command_frame(frame),
            Err(_) => {
                self.stats.bad_payloads += 1;
                None
            }
        }
    }

    /// A command frame for this run: this step's command (or the
    /// controller's word that it diverged, even for an earlier step), or
    /// `None` (a late command for an earlier step is ignored, anything else
    /// is counted bad).
    pub fn command_frame(&mut self, frame: CommandFrame) -> Option<Wait> {
        let k = self.runner.step() as u64;
        match frame {
            // Late or not: the controller has stopped computing commands.
            CommandFrame {
                run,
                step,
                diverged: Some(reason),
                ..
            } if run == self.run_id && step <= k => Some(Wait::Diverged(reason)),
            c if c.run == self.run_id
                && c.step == k
                && c.u.len() == self.n_u
                && c.u.iter().all(|u| u.is_finite()) =>
            {
                Some(Wait::Command(c.u))
            }
            // A late answer to an earlier step: already counted as missing.
            c if c.run == self.run_id && c.step < k => None,
            _ => {
                self.stats.bad_payloads += 1;
                None
            }
        }
    }

    /// A payload on the control key: whether it stops the run.
    pub fn is_stop(&mut self, payload: &[u8]) -> bool {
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
    pub fn judge(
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
    pub fn actuate(&mut self, command: Option<Vec<f64>>) -> Result<(), End> {
        let truth = self.runner.actuate(command.as_deref());
        if self.pending_truth.is_empty() {
            self.truth_since = Instant::now();
        }
        self.pending_truth
            .push(TruthFrame::new(&self.run_id, &truth));
        match self.end_of_step.state(self.runner.x()) {
            Some(reason) => Err(Ending::diverged(reason)),
            None => Ok(()),
        }
    }

    /// Ends the run: the truth not yet published (a run that finished but
    /// lost its last truth fails), then the last status event, with the
    /// loop statistics and the latency percentiles.
    pub fn finish(&mut self, ch: &RunChannels, end: End) {
        let end = match self.publish_truth(ch, true) {
            Err(failed) if end.outcome == Outcome::Finished => failed,
            _ => end,
        };
        tracing::info!(run = %self.run_id, steps = self.runner.step(), outcome = %end.outcome, "plant run ended");
        self.latencies_us.sort_by(f64::total_cmp);
        let mut stats = self.stats;
        stats.latency_p50_us = percentile(&self.latencies_us, 0.5);
        stats.latency_p99_us = percentile(&self.latencies_us, 0.99);
        ch.end(self.status(Phase::Ended(end.outcome), end.reason, Some(stats)));
    }
}

pub(super) fn publish_failed(what: &str, e: impl std::fmt::Display) -> End {
    Ending::failed(format!("publishing the {what} frame failed: {e}"))
}

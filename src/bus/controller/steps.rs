//! A run's steps on the controller side, in zenoh's receive callbacks: the
//! sensor callback steps the run's law and publishes its command and
//! telemetry (for a law served by another controller service, the command
//! callback pairs the law's command with the sensor frame it answered,
//! [`super::served`]); the truth callback keeps the plant's side of the
//! trajectory. Each tells the run's watchers each step; none waits on anything.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use zenoh::pubsub::Publisher;
use zenoh::Wait;

use super::served::{ServedStep, ServedSteps};
use super::service::ControllerCounters;
use crate::bus::messages::{
    decode, decode_truth, encode, CommandFrame, SensorFrame, TelemetryBlock, TelemetryFrame,
    BLOCK_AGE, BLOCK_STEPS, CONTRACT_VERSION, VERSION,
};
use crate::bus::traffic::FrameKey;
use crate::control::ControlLaw;
use crate::observe::{lock, RunWatcher};
use crate::run::EndOfStep;
use crate::scenario::ResolvedRun;
use crate::sim::Trajectory;

/// The watchers of one run, told in the order their observers were wired.
#[derive(Clone, Default)]
pub(super) struct Watchers(pub Arc<[Arc<dyn RunWatcher>]>);

impl Watchers {
    pub fn each(&self, mut tell: impl FnMut(&dyn RunWatcher)) {
        for w in self.0.iter() {
            tell(w.as_ref());
        }
    }
}

/// Where a run's commands come from.
pub(super) enum RunLaw {
    /// A law of this service's, stepped in the sensor callback; its
    /// commands go out on the run's `command` key.
    Local {
        law: Box<dyn ControlLaw>,
        command: Publisher<'static>,
    },
    /// A law another controller service serves: it puts the commands.
    Served(Box<ServedSteps>),
}

/// The controller side of one run's steps, driven from the sensor callback.
pub(super) struct SensorSide {
    law: RunLaw,
    n_x: usize,
    end_of_step: EndOfStep,
    run: String,
    next_step: u64,
    pub(super) commands: Vec<f64>,
    pub(super) g_hats: Vec<f64>,
    pub(super) bad: u64,
    pub(super) failure: Option<String>,
    pub(super) last_frame: std::time::Instant,
    /// The run is over: late frames are ignored.
    pub(super) closed: bool,
    telemetry: TelemetryOut,
    steps_done: Arc<AtomicU64>,
    counters: Arc<ControllerCounters>,
    watchers: Watchers,
}

impl SensorSide {
    /// The controller side of run `run` of `resolved`, its commands from
    /// `law`, its telemetry to `telemetry`, counting its steps in `steps_done`.
    pub fn new(
        law: RunLaw,
        resolved: &ResolvedRun,
        run: &str,
        telemetry: TelemetryOut,
        steps_done: Arc<AtomicU64>,
        counters: Arc<ControllerCounters>,
        watchers: Watchers,
    ) -> Self {
        let (n_x, n_u) = (resolved.scenario.x0.len(), resolved.controller.n_u);
        Self {
            law,
            n_x,
            end_of_step: EndOfStep::new(resolved.scenario.state_bound),
            run: run.to_string(),
            next_step: 0,
            commands: Vec::with_capacity(resolved.steps * n_u),
            g_hats: Vec::with_capacity(resolved.steps * n_x * n_u),
            bad: 0,
            failure: None,
            last_frame: std::time::Instant::now(),
            closed: false,
            telemetry,
            steps_done,
            counters,
            watchers,
        }
    }

    /// A sensor frame on the run's own key: its command goes out on the
    /// run's own `command` key.
    pub fn on_frame(&mut self, sample: &zenoh::sample::Sample) {
        let bytes = sample.payload().len();
        self.counters.traffic.received(FrameKey::Sensor, bytes);
        let Some(frame) = self.take_frame(decode::<SensorFrame>(&sample.payload().to_bytes()).ok())
        else {
            return;
        };
        let Some(command_frame) = self.answer(&frame) else {
            return;
        };
        let RunLaw::Local { command, .. } = &self.law else {
            return;
        };
        let payload = encode(&command_frame);
        let bytes = payload.len();
        if let Err(e) = command.put(payload).wait() {
            self.failure = Some(format!("publishing the command failed: {e}"));
            return;
        }
        self.counters.traffic.sent(FrameKey::Command, bytes);
        self.after_answer(&frame, &command_frame);
    }

    /// A sensor frame that came in its plant's batch: the command to send
    /// back in the batch's answer, if the frame takes one. Once the answer
    /// is out, [`Self::after_answer`].
    pub fn on_batched(&mut self, frame: SensorFrame) -> Option<(SensorFrame, CommandFrame)> {
        let frame = self.take_frame(Some(frame))?;
        let command = self.answer(&frame)?;
        Some((frame, command))
    }

    /// Publishing a batch's answer failed: the run has failed.
    pub fn answer_lost(&mut self, e: &str) {
        self.failure = Some(format!("publishing the command batch failed: {e}"));
    }

    /// The frame if it is this run's next one; anything else is counted bad.
    fn take_frame(&mut self, frame: Option<SensorFrame>) -> Option<SensorFrame> {
        if self.failure.is_some() || self.closed {
            return None;
        }
        let frame = match frame {
            Some(f) if f.run == self.run && f.step == self.next_step => f,
            _ => {
                self.bad += 1;
                self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
                return None;
            }
        };
        self.next_step += 1;
        self.last_frame = std::time::Instant::now();
        Some(frame)
    }

    /// Steps the law on a frame: the command to send (a local law's), or
    /// `None` (a served law's service answers).
    fn answer(&mut self, frame: &SensorFrame) -> Option<CommandFrame> {
        if frame.measured_step.is_some_and(|m| m > frame.step) {
            // A sample from the future breaks the contract: counted, and the
            // step goes on as if it was lost.
            self.bad += 1;
            self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
        }
        let n_x = self.n_x;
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
        let law = match &mut self.law {
            RunLaw::Local { law, .. } => law,
            RunLaw::Served(steps) => {
                steps.sensor(frame.step, frame.t, sample);
                self.tell_served();
                return None;
            }
        };
        if let (Some(last), Some(u_applied)) =
            (frame.step.checked_sub(1), &frame.u_applied_last_step)
        {
            law.acknowledge(last, u_applied);
        }
        let u = law.step_sample(frame.t, sample);
        // The end-of-step rule, as in process: a non-finite command ends the
        // run before it acts; the plant is told so in place of the command.
        let diverged = self.end_of_step.command(u);
        Some(CommandFrame {
            v: VERSION,
            run: self.run.clone(),
            step: frame.step,
            u: if diverged.is_some() {
                Vec::new()
            } else {
                u.to_vec()
            },
            diverged,
        })
    }

    /// What a step keeps and tells once its command is out (off the loop's
    /// critical path): the command, `ĝ`, the watchers' telemetry and the
    /// telemetry frames.
    pub fn after_answer(&mut self, frame: &SensorFrame, command_frame: &CommandFrame) {
        if command_frame.diverged.is_some() {
            // The run ends here: nothing after this step is the controller's.
            self.closed = true;
            self.flush_telemetry();
            self.steps_done.store(self.next_step, Ordering::Relaxed);
            return;
        }
        let RunLaw::Local { law, .. } = &mut self.law else {
            return;
        };
        let tel = law.telemetry();
        self.commands.extend_from_slice(&command_frame.u);
        // Only a law with an estimate of `g` (AIC's `ĝ`) has one to keep.
        if tel.g_hat.len() == self.n_x * command_frame.u.len() {
            self.g_hats.extend_from_slice(tel.g_hat);
        }
        self.watchers
            .each(|w| w.telemetry(frame.step, frame.t, &tel));
        self.telemetry
            .keep(&self.run, frame.step, frame.t, &tel, &self.counters);
        self.steps_done.store(self.next_step, Ordering::Relaxed);
    }

    /// Puts the telemetry frames kept so far (the run's end).
    pub fn flush_telemetry(&mut self) {
        self.telemetry.flush(&self.run, &self.counters);
    }

    /// A command frame of a served law (the command callback).
    pub fn on_command(&mut self, sample: &zenoh::sample::Sample) {
        let bytes = sample.payload().len();
        self.counters.traffic.received(FrameKey::Command, bytes);
        if self.failure.is_some() || self.closed {
            return;
        }
        let RunLaw::Served(steps) = &mut self.law else {
            return;
        };
        let taken = match decode::<CommandFrame>(&sample.payload().to_bytes()) {
            Ok(f) if f.run == self.run => steps.command(f),
            _ => false,
        };
        if !taken {
            self.bad += 1;
            self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
            return;
        }
        self.tell_served();
    }

    /// Tells the steps of a served law whose sample and command are both in.
    fn tell_served(&mut self) {
        let RunLaw::Served(steps) = &mut self.law else {
            return;
        };
        let (run, watchers, telemetry) = (&self.run, &self.watchers, &mut self.telemetry);
        let counters = &self.counters;
        let (commands, steps_done) = (&mut self.commands, &self.steps_done);
        let mut closed = false;
        while !closed
            && steps
                .next_paired(
                    |ServedStep {
                         step,
                         t_s,
                         age_steps,
                         command,
                         signals,
                     }| {
                        if command.diverged.is_some() {
                            // The plant ends the run at this step, before the command acts.
                            closed = true;
                            steps_done.store(step + 1, Ordering::Relaxed);
                            return;
                        }
                        commands.extend_from_slice(&command.u);
                        let mut tel = signals.telemetry();
                        tel.sample_age_steps = age_steps;
                        watchers.each(|w| w.telemetry(step, t_s, &tel));
                        telemetry.keep(run, step, t_s, &tel, counters);
                        steps_done.store(step + 1, Ordering::Relaxed);
                    },
                )
                .is_some()
        {}
        self.closed |= closed;
        if closed {
            self.flush_telemetry();
        }
    }
}

/// A run's telemetry frames on the bus: made only while a subscriber
/// matches the run's `telemetry` key (nobody pays for frames nobody reads),
/// and put in [`TelemetryBlock`]s.
pub(super) struct TelemetryOut {
    publisher: Publisher<'static>,
    /// Whether a subscriber matches, kept by the publisher's matching listener.
    matched: Arc<AtomicBool>,
    pending: Vec<TelemetryFrame>,
    /// When the first pending frame was made.
    since: Instant,
}

impl TelemetryOut {
    /// Telemetry on `publisher`, made while `matched` holds.
    pub fn new(publisher: Publisher<'static>, matched: Arc<AtomicBool>) -> Self {
        Self {
            publisher,
            matched,
            pending: Vec::new(),
            since: Instant::now(),
        }
    }

    /// Keeps a step's telemetry frame when someone listens, and puts the
    /// block when it is full or [`BLOCK_AGE`] old.
    fn keep(
        &mut self,
        run: &str,
        step: u64,
        t_s: f64,
        tel: &crate::aic::Telemetry<'_>,
        counters: &ControllerCounters,
    ) {
        if !self.matched.load(Ordering::Relaxed) {
            self.pending.clear();
            return;
        }
        if self.pending.is_empty() {
            self.since = Instant::now();
        }
        self.pending.push(TelemetryFrame::new(run, step, t_s, tel));
        if self.pending.len() >= BLOCK_STEPS || self.since.elapsed() >= BLOCK_AGE {
            self.flush(run, counters);
        }
    }

    /// Puts the frames kept so far, counted once zenoh took them. A lost
    /// block costs a viewer some steps' internals, not the run: no failure.
    fn flush(&mut self, run: &str, counters: &ControllerCounters) {
        if self.pending.is_empty() {
            return;
        }
        let payload = encode(&TelemetryBlock {
            v: CONTRACT_VERSION,
            run: run.to_string(),
            frames: std::mem::take(&mut self.pending),
        });
        let bytes = payload.len();
        if self.publisher.put(payload).wait().is_ok() {
            counters.traffic.sent(FrameKey::Telemetry, bytes);
        }
    }
}

/// The controller side's copy of the plant's truth, filled in the truth
/// callback (a task woken once a step would cost a thread hop per step).
pub(super) struct TruthSide {
    run: String,
    n_x: usize,
    n_u: usize,
    pub(super) trajectory: Mutex<Trajectory>,
    pub(super) bad: AtomicU64,
    /// The step count the plant reported at its end (`u64::MAX` before that):
    /// the frame that completes it wakes the run's task.
    pub(super) awaited_steps: AtomicU64,
    pub(super) complete: tokio::sync::Notify,
    counters: Arc<ControllerCounters>,
    watchers: Watchers,
}

impl TruthSide {
    pub fn new(
        resolved: &ResolvedRun,
        run: &str,
        counters: Arc<ControllerCounters>,
        watchers: Watchers,
    ) -> Self {
        let (n_x, n_u) = (resolved.scenario.x0.len(), resolved.controller.n_u);
        Self {
            run: run.to_string(),
            n_x,
            n_u,
            trajectory: Mutex::new(Trajectory::with_capacity(n_x, n_u, resolved.steps)),
            bad: AtomicU64::new(0),
            awaited_steps: AtomicU64::new(u64::MAX),
            complete: tokio::sync::Notify::new(),
            counters,
            watchers,
        }
    }

    /// A payload on the run's `truth` key: one frame or a block, each
    /// frame taken when it is the next step's and fits the model.
    pub fn on_frame(&self, sample: &zenoh::sample::Sample) {
        let bytes = sample.payload().len();
        self.counters.traffic.received(FrameKey::Truth, bytes);
        let Ok(frames) = decode_truth(&sample.payload().to_bytes()) else {
            self.bad.fetch_add(1, Ordering::Relaxed);
            self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let mut trajectory = lock(&self.trajectory);
        for f in &frames {
            if f.run == self.run
                && f.step == trajectory.steps() as u64
                && f.x.len() == self.n_x
                && f.x_d.len() == self.n_x
                && f.u_applied.len() == self.n_u
                && f.g.len() == self.n_x * self.n_u
            {
                let step = f.view();
                trajectory.push_truth(&step);
                self.watchers.each(|w| w.truth(&step));
            } else {
                self.bad.fetch_add(1, Ordering::Relaxed);
                self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
            }
        }
        if trajectory.steps() as u64 >= self.awaited_steps.load(Ordering::Acquire) {
            self.complete.notify_one();
        }
    }

    pub fn steps(&self) -> usize {
        lock(&self.trajectory).steps()
    }
}

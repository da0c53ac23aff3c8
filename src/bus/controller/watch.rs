//! The task that follows one run to its end: it waits for the plant's final
//! status and the truth frames it announces, and watches for a plant that
//! goes away or falls silent; then it puts the run's report together,
//! announces the controller's end, tells the observers, and gives the run's
//! id back to the service.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;
use zenoh::sample::SampleKind;

use super::batches::BatchMembership;
use super::service::{ControllerCounters, Runs};
use super::steps::{SensorSide, TruthSide, Watchers};
use crate::bus::messages::{
    decode, encode, ControlCommand, ControlEvent, Side, StatusEvent, VERSION,
};
use crate::bus::traffic::FrameKey;
use crate::observe::lock;
use crate::run::{Ending, Outcome, Phase, RunReport};
use crate::sim::RunMetrics;

pub(super) type FifoSub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A run's keys, declared before its plant is chosen: [`RunChannels`]
/// but the chosen plant's liveliness.
pub(super) struct RunKeys {
    pub sensor: zenoh::pubsub::Subscriber<()>,
    /// A served law's commands, as its controller service puts them.
    pub command_in: Option<zenoh::pubsub::Subscriber<()>>,
    /// The controller service that serves the run's law.
    pub law_alive: Option<LawServer>,
    pub sensor_side: Arc<Mutex<SensorSide>>,
    pub truth: zenoh::pubsub::Subscriber<()>,
    pub truth_side: Arc<TruthSide>,
    pub status_in: FifoSub,
    pub status: zenoh::pubsub::Publisher<'static>,
    /// Steps done, as the run's handle reads them.
    pub steps_done: Arc<AtomicU64>,
}

impl RunKeys {
    pub fn with_plant(self, plant_alive: FifoSub, batch: Option<BatchMembership>) -> RunChannels {
        RunChannels {
            sensor: self.sensor,
            batch,
            command_in: self.command_in,
            law_alive: self.law_alive,
            sensor_side: self.sensor_side,
            truth: self.truth,
            truth_side: self.truth_side,
            status_in: self.status_in,
            plant_alive,
            status: self.status,
        }
    }
}

/// The controller service that serves a run's law: its id, its liveliness,
/// and the run's `control` key, to stop the plant when the law fails.
pub(super) struct LawServer {
    pub id: String,
    pub alive: FifoSub,
    pub control: zenoh::pubsub::Publisher<'static>,
}

impl LawServer {
    async fn gone(server: Option<&LawServer>) -> Option<String> {
        let server = server?;
        while let Ok(s) = server.alive.recv_async().await {
            if s.kind() == SampleKind::Delete {
                return Some(format!(
                    "controller service `{}`, which serves the run's law, disappeared \
                     (its liveliness token is gone)",
                    server.id
                ));
            }
        }
        std::future::pending().await
    }

    /// Asks the plant to stop the run whose law has failed.
    async fn stop_plant(&self, run: &str, counters: &ControllerCounters) {
        let event = encode(&ControlEvent {
            v: VERSION,
            run: run.to_string(),
            command: ControlCommand::Stop,
        });
        let bytes = event.len();
        if self.control.put(event).await.is_ok() {
            counters.traffic.sent(FrameKey::Control, bytes);
        }
    }
}

/// Every key of a run the task that watches it uses.
pub(super) struct RunChannels {
    sensor: zenoh::pubsub::Subscriber<()>,
    /// Its place in its plant's batch, when the plant batches it.
    batch: Option<BatchMembership>,
    command_in: Option<zenoh::pubsub::Subscriber<()>>,
    law_alive: Option<LawServer>,
    sensor_side: Arc<Mutex<SensorSide>>,
    truth: zenoh::pubsub::Subscriber<()>,
    truth_side: Arc<TruthSide>,
    status_in: FifoSub,
    plant_alive: FifoSub,
    status: zenoh::pubsub::Publisher<'static>,
}

/// How long to wait for the last truth frames after the plant's final status.
const TRUTH_GRACE: Duration = Duration::from_secs(2);

/// A plant that is alive but sends nothing for this long has hung, or the
/// bus between them is cut: a client session whose router goes away is not
/// told that the plant's token went with it.
pub const SENSOR_SILENCE: Duration = Duration::from_secs(10);

/// What the task that drives one run owns besides its channels.
pub(super) struct RunTask {
    pub run: String,
    pub plant: String,
    pub n_x: usize,
    pub n_u: usize,
    pub total_steps: usize,
    /// Which terms the run's metrics are in.
    pub metrics_kind: crate::metrics::MetricsKind,
    pub report_tx: watch::Sender<Option<Box<RunReport>>>,
    pub counters: Arc<ControllerCounters>,
    pub watchers: Watchers,
    /// The service's runs, which forget this one when it has ended.
    pub runs: Runs,
}

/// How the watch of a run ended.
struct Watched {
    /// The plant's final status, if it sent one.
    plant_final: Option<StatusEvent>,
    /// Why the run failed on the controller's side.
    failure: Option<String>,
    /// Status payloads that did not decode.
    bad: u64,
}

pub(super) async fn drive_run(ch: RunChannels, task: RunTask) {
    let watched = watch_run(&ch, &task).await;
    // No step after this one is the run's.
    drop(ch.sensor);
    drop(ch.batch);
    drop(ch.command_in);
    drop(ch.truth);
    lock(&ch.sensor_side).flush_telemetry();
    let report = report_of(&ch.sensor_side, &ch.truth_side, &task, watched);
    let event = StatusEvent {
        v: VERSION,
        run: task.run.clone(),
        from: Side::Controller,
        state: Phase::Ended(report.outcome),
        reason: report.reason.clone(),
        steps: report.steps,
        total_steps: task.total_steps as u64,
        metrics: report.metrics,
        stats: report.plant_stats,
        links: report.links,
    };
    let event = encode(&event);
    let bytes = event.len();
    if ch.status.put(event).await.is_ok() {
        task.counters.traffic.sent(FrameKey::Status, bytes);
    }
    tracing::info!(run = %task.run, steps = report.steps, outcome = %report.outcome, "controller run ended");
    let RunTask {
        run,
        report_tx,
        watchers,
        runs,
        ..
    } = task;
    let report = tell_end(watchers, report, &run).await;
    report_tx.send_replace(Some(Box::new(report)));
    // Whoever holds the handle keeps the report; the service forgets the run
    // (a sweep's runs would otherwise keep every trajectory for good).
    lock(&runs).remove(&run);
}

/// Waits for the end of the run: the plant's final status and the truth
/// frames it counts, or a failure (the plant gone, silent, or its last
/// truth frames lost; a command that could not be published).
async fn watch_run(ch: &RunChannels, task: &RunTask) -> Watched {
    let truth = &ch.truth_side;
    let mut watchdog = tokio::time::interval(Duration::from_millis(250));
    let mut grace_until: Option<tokio::time::Instant> = None;
    let mut watched = Watched {
        plant_final: None,
        failure: None,
        bad: 0,
    };
    let failure = loop {
        if let Some(end) = &watched.plant_final {
            if truth.steps() as u64 >= end.steps {
                break None;
            }
        }
        tokio::select! {
            _ = truth.complete.notified() => {}
            sample = ch.status_in.recv_async() => {
                let Ok(sample) = sample else { break None };
                task.counters.traffic.received(FrameKey::Status, sample.payload().len());
                match decode::<StatusEvent>(&sample.payload().to_bytes()) {
                    Ok(s) if s.from == Side::Plant && s.state.is_final() => {
                        grace_until = Some(tokio::time::Instant::now() + TRUTH_GRACE);
                        truth.awaited_steps.store(s.steps, Ordering::Release);
                        watched.plant_final = Some(s);
                    }
                    // Only a served law's service speaks for the controller
                    // side besides this one, which has not ended yet.
                    Ok(s) if s.from == Side::Controller
                        && s.state.is_final()
                        && ch.law_alive.is_some()
                        && watched.plant_final.is_none() => {
                        let server = ch.law_alive.as_ref().map_or("", |l| l.id.as_str());
                        break Some(format!(
                            "controller service `{server}` ended the run's law ({}): {}",
                            s.state,
                            s.reason.as_deref().unwrap_or("no reason given")
                        ));
                    }
                    Ok(_) => {}
                    Err(_) => {
                        watched.bad += 1;
                        task.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            Some(gone) = LawServer::gone(ch.law_alive.as_ref()) => {
                if watched.plant_final.is_none() {
                    break Some(gone);
                }
            }
            sample = ch.plant_alive.recv_async() => {
                if let Ok(s) = sample {
                    if s.kind() == SampleKind::Delete && watched.plant_final.is_none() {
                        break Some(format!("plant `{}` disappeared (its liveliness token is gone)", task.plant));
                    }
                }
            }
            _ = watchdog.tick() => {
                let steps = truth.steps() as u64;
                task.watchers.each(|w| w.progress(steps));
                if let Some(failure) = check_alive(&lock(&ch.sensor_side), grace_until) {
                    break Some(failure);
                }
            }
        }
    };
    if let (Some(server), Some(_), None) = (&ch.law_alive, &failure, &watched.plant_final) {
        // The plant would otherwise wait out its command timeouts.
        server.stop_plant(&task.run, &task.counters).await;
    }
    watched.failure = failure;
    watched
}

/// The watchdog's look at a run: why it has failed, if it has.
fn check_alive(side: &SensorSide, grace_until: Option<tokio::time::Instant>) -> Option<String> {
    if let Some(f) = &side.failure {
        return Some(f.clone());
    }
    if grace_until.is_some_and(|g| tokio::time::Instant::now() >= g) {
        return Some("the plant's last truth frames did not arrive".into());
    }
    if grace_until.is_none() && side.last_frame.elapsed() > SENSOR_SILENCE {
        return Some(format!(
            "no sensor frame for {} s: the plant has hung, or the bus to it is cut",
            SENSOR_SILENCE.as_secs()
        ));
    }
    None
}

/// The run's report from both sides' records, once the watch has ended.
fn report_of(
    sensor_side: &Mutex<SensorSide>,
    truth: &TruthSide,
    task: &RunTask,
    watched: Watched,
) -> RunReport {
    let (n_x, n_u) = (task.n_x, task.n_u);
    let mut trajectory = std::mem::take(&mut *lock(&truth.trajectory));
    let mut bad = watched.bad + truth.bad.load(Ordering::Relaxed);
    let (commands, g_hats) = {
        let mut side = lock(sensor_side);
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
    if !trajectory.g_hat.is_empty() {
        trajectory.g_hat.resize(steps * n_x * n_u, f64::NAN);
    }
    let plant_final = watched.plant_final;
    let ending = match (watched.failure, &plant_final) {
        (Some(f), _) => Ending::failed(f),
        (None, Some(p)) => Ending {
            // A plant that ended its run with a phase that is not an end was
            // checked for above (`is_final`).
            outcome: p.state.outcome().unwrap_or(Outcome::Failed),
            reason: p.reason.clone(),
        },
        (None, None) => Ending::failed("the bus closed"),
    };
    let finished = ending.outcome == Outcome::Finished;
    let metrics = (steps > 0)
        .then(|| RunMetrics::of(&trajectory).judged_as(task.metrics_kind, &trajectory, finished));
    RunReport {
        run: task.run.clone(),
        plant: task.plant.clone(),
        outcome: ending.outcome,
        reason: ending.reason,
        steps: steps as u64,
        total_steps: task.total_steps as u64,
        trajectory,
        metrics,
        plant_stats: plant_final.as_ref().and_then(|p| p.stats),
        links: plant_final.as_ref().and_then(|p| p.links),
        bad_payloads: bad,
        recording_bad_payloads: 0,
        recording: None,
    }
}

/// Tells the watchers the run has ended; the report, as they left it.
async fn tell_end(watchers: Watchers, mut report: RunReport, run: &str) -> RunReport {
    // The observers may block (a recording is complete on disk when its
    // watcher returns): off the runtime's workers. One that panics is
    // logged; the others and whoever waits for the run still hear of its end.
    let ended_run = run.to_string();
    tokio::task::spawn_blocking(move || {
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
            run,
            "",
            Ending::failed(format!("the run's end was lost: {e}")),
        )
    })
}

//! The recorder as a bus component: subscribes to a run's `truth`,
//! `telemetry` and `status` keys and writes the run's recording on a thread
//! of its own, so that logging never delays the loop. It ends when the
//! controller's final status arrives and every step it counts has been
//! recorded (or a grace period passes), or when it is dropped.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use zenoh::Session;

use super::{telemetry_of, RecordError, Recorder, RecordingMeta, RunEnd, TruthSample};
use crate::bus::keys::KeySpace;
use crate::bus::messages::{decode, RunState, Side, StatusEvent, TelemetryFrame, TruthFrame};
use crate::bus::session::BusError;

/// How long the recorder waits for frames still in flight after the final status.
pub const DRAIN_GRACE: Duration = Duration::from_secs(2);

/// The keys the recorder follows.
#[derive(Debug, Clone, Copy)]
enum Key {
    Truth,
    Telemetry,
    Status,
}

enum Incoming {
    /// A payload as it came off the bus: decoding it is the recorder
    /// thread's work, not the receive callback's, which also steps the
    /// controller.
    Frame(Key, zenoh::bytes::ZBytes),
    /// The run's end as the controller service saw it: the recorder must not
    /// depend on the status event reaching it.
    End(RunEnd),
}

enum Decoded {
    Truth(TruthFrame),
    Telemetry(TelemetryFrame),
    Status(StatusEvent),
}

impl Decoded {
    /// `None` for a payload that does not decode or belongs to another run.
    fn of(key: Key, bytes: &[u8], run: &str) -> Option<Self> {
        match key {
            Key::Truth => decode::<TruthFrame>(bytes)
                .ok()
                .filter(|f| f.run == run)
                .map(Self::Truth),
            Key::Telemetry => decode::<TelemetryFrame>(bytes)
                .ok()
                .filter(|f| f.run == run)
                .map(Self::Telemetry),
            Key::Status => decode::<StatusEvent>(bytes)
                .ok()
                .filter(|f| f.run == run)
                .map(Self::Status),
        }
    }
}

/// What the recorder wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    pub path: PathBuf,
    pub truth_steps: u64,
    pub controller_steps: u64,
    pub bad_payloads: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("starting the recorder thread: {0}")]
    Spawn(#[source] std::io::Error),
    /// A panic's payload is no error value: its message is all there is.
    #[error("the recorder thread panicked: {0}")]
    Panicked(String),
    #[error("waiting for the recorder thread: {0}")]
    Join(#[from] tokio::task::JoinError),
    #[error("the recorder thread was already waited for")]
    Lost,
}

impl RecorderError {
    fn panicked(payload: Box<dyn std::any::Any + Send>) -> Self {
        let message = match payload.downcast::<String>() {
            Ok(message) => *message,
            Err(payload) => payload
                .downcast_ref::<&str>()
                .map_or_else(|| "(no message)".to_string(), |m| m.to_string()),
        };
        Self::Panicked(message)
    }
}

/// A recorder following one run on the bus.
pub struct RunRecorder {
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    tx: mpsc::Sender<Incoming>,
    thread: Option<std::thread::JoinHandle<Result<RecordingSummary, RecordError>>>,
}

impl RunRecorder {
    /// Creates the file and subscribes; call before the run starts so that no
    /// step is missed.
    pub async fn start(
        session: &Session,
        keys: &KeySpace,
        meta: RecordingMeta,
        path: PathBuf,
    ) -> Result<Self, RecorderError> {
        let run = meta.run.clone();
        let (tx, rx) = mpsc::channel::<Incoming>();
        let recorder = Recorder::create(&path, meta)?;
        let thread = std::thread::Builder::new()
            .name(format!("recorder-{run}"))
            .spawn({
                let run = run.clone();
                move || record_loop(recorder, &run, rx)
            })
            .map_err(RecorderError::Spawn)?;
        let mut subscribers = Vec::new();
        for (key, kind) in [
            (keys.truth(&run), Key::Truth),
            (keys.telemetry(&run), Key::Telemetry),
            (keys.status(&run), Key::Status),
        ] {
            let tx = tx.clone();
            let sub = session
                .declare_subscriber(key)
                .callback(move |sample| {
                    let _ = tx.send(Incoming::Frame(kind, sample.payload().clone()));
                })
                .await
                .map_err(BusError::zenoh)?;
            subscribers.push(sub);
        }
        Ok(Self {
            subscribers,
            tx,
            thread: Some(thread),
        })
    }

    /// Ends the recording with `end` (frames still in flight get [`DRAIN_GRACE`])
    /// and waits until the file is complete.
    pub async fn finish(mut self, end: RunEnd) -> Result<RecordingSummary, RecorderError> {
        let _ = self.tx.send(Incoming::End(end));
        let thread = self.thread.take().ok_or(RecorderError::Lost)?;
        let subscribers = std::mem::take(&mut self.subscribers);
        tokio::task::spawn_blocking(move || {
            let result = thread.join();
            drop(subscribers);
            result
        })
        .await?
        .map_err(RecorderError::panicked)?
        .map_err(RecorderError::from)
    }
}

fn record_loop(
    mut recorder: Recorder,
    run: &str,
    rx: mpsc::Receiver<Incoming>,
) -> Result<RecordingSummary, RecordError> {
    let mut end: Option<RunEnd> = None;
    let mut drain_until: Option<Instant> = None;
    let mut bad = 0u64;
    let mut first_error: Option<RecordError> = None;
    loop {
        if let Some(e) = &end {
            if recorder.truth_steps() >= e.steps && recorder.controller_steps() >= e.steps {
                break;
            }
        }
        let msg = match drain_until {
            Some(until) => {
                let left = until.saturating_duration_since(Instant::now());
                match rx.recv_timeout(left) {
                    Ok(m) => m,
                    Err(_) => break,
                }
            }
            None => match rx.recv() {
                Ok(m) => m,
                Err(_) => break,
            },
        };
        let result = match msg {
            Incoming::Frame(key, bytes) => match Decoded::of(key, &bytes.to_bytes(), run) {
                Some(Decoded::Truth(f)) => recorder.truth(TruthSample::from(&f)),
                Some(Decoded::Telemetry(f)) => recorder.controller(f.step, f.t, &telemetry_of(&f)),
                Some(Decoded::Status(s)) => {
                    let line = format!(
                        "{:?} side: {}{}",
                        s.from,
                        s.state.name(),
                        s.reason
                            .as_deref()
                            .map(|r| format!(" ({r})"))
                            .unwrap_or_default()
                    );
                    let logged = recorder.event(s.steps, &line);
                    if s.from == Side::Controller && s.state != RunState::Started {
                        end = Some(RunEnd {
                            state: s.state.name().into(),
                            reason: s.reason.clone(),
                            steps: s.steps,
                            metrics: s.metrics,
                            stats: s.stats,
                        });
                        drain_until = Some(Instant::now() + DRAIN_GRACE);
                    }
                    logged
                }
                None => {
                    bad += 1;
                    Ok(())
                }
            },
            Incoming::End(e) => {
                // The controller's own word wins over its status event.
                end = Some(e);
                drain_until.get_or_insert(Instant::now() + DRAIN_GRACE);
                Ok(())
            }
        };
        if let Err(e) = result {
            // Keep going: the file still gets closed properly below.
            first_error.get_or_insert(e);
        }
    }
    let end = end.unwrap_or_else(|| RunEnd {
        state: "failed".into(),
        reason: Some("the recorder stopped before the run ended".into()),
        steps: recorder.truth_steps(),
        metrics: None,
        stats: None,
    });
    let (truth_steps, controller_steps) = (recorder.truth_steps(), recorder.controller_steps());
    let path = recorder.finish(&end)?;
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(RecordingSummary {
        path,
        truth_steps,
        controller_steps,
        bad_payloads: bad,
    })
}

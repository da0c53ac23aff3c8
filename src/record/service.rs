//! The recorder as an observer of the controller service ([`Recording`]): it
//! hears every step of a run from the controller service — the plant's truth
//! as the controller received it, the controller's telemetry as it computed
//! it — and writes the run's recording on a thread of its own, so that
//! logging never delays the loop. The file is complete on disk when the
//! run's end has been told to it.

use std::path::PathBuf;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};

use super::{RecordError, Recorder, RecordingMeta, RunEnd};
use crate::aic::Telemetry;
use crate::bus::messages::{TelemetryFrame, TruthFrame};
use crate::observe::{lock, ObserverError, RunObserver, RunStart, RunWatcher};
use crate::run::{RecordingState, RunReport};
use crate::sim::TruthView;

/// What the recorder wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    pub path: PathBuf,
    pub truth_steps: u64,
    pub controller_steps: u64,
    /// Samples refused for their shape, left out of the file.
    pub bad_payloads: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("starting the recorder thread: {0}")]
    Spawn(#[source] std::io::Error),
    /// A panic's payload is no error value: its message is all there is.
    #[error("the recorder thread panicked: {0}")]
    Panicked(String),
    #[error("the recorder thread of `{0}` was already waited for")]
    Lost(String),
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

/// Records every run that asks to be recorded into `{runs_dir}/{run}/recording.rrd`.
#[derive(Debug, Clone)]
pub struct Recording {
    pub runs_dir: PathBuf,
}

impl RunObserver for Recording {
    fn name(&self) -> &'static str {
        "recorder"
    }
    fn starting(&self, start: &RunStart<'_>) -> Result<Option<Arc<dyn RunWatcher>>, ObserverError> {
        if !start.record {
            return Ok(None);
        }
        let meta = RecordingMeta {
            run: start.run.to_string(),
            scenario: start.spec.scenario.clone(),
            n_x: start.n_x(),
            n_u: start.n_u(),
            dt_s: start.resolved.scenario.dt_s,
            total_steps: start.total_steps(),
            spec_json: serde_json::to_string_pretty(start.spec)?,
            resolved_json: serde_json::to_string_pretty(&start.resolved.values())?,
            kind: start.resolved.kind.clone(),
        };
        let path = self.runs_dir.join(start.run).join("recording.rrd");
        Ok(Some(Arc::new(RunRecorder::start(meta, path)?)))
    }
}

/// What the recorder thread is told.
enum Incoming {
    Truth(TruthFrame),
    Telemetry(TelemetryFrame),
    /// A line for the run's event log at a step.
    Event(u64, String),
    End(RunEnd),
    /// The run never started: no file is left.
    Discard,
}

/// A recording being written on its own thread.
pub struct RunRecorder {
    run: String,
    tx: mpsc::Sender<Incoming>,
    thread: Mutex<Option<std::thread::JoinHandle<Result<RecordingSummary, RecordError>>>>,
}

impl RunRecorder {
    /// Creates the file (as `….rrd.part`) and the thread that writes it.
    pub fn start(meta: RecordingMeta, path: PathBuf) -> Result<Self, RecorderError> {
        let run = meta.run.clone();
        let (tx, rx) = mpsc::channel::<Incoming>();
        // The file is made here, so that one that cannot be fails the run's
        // start; its blueprint is written on the thread, beside the run.
        let recorder = Recorder::open(&path, meta)?;
        let thread = std::thread::Builder::new()
            .name(format!("recorder-{run}"))
            .spawn(move || record_loop(recorder, rx))
            .map_err(RecorderError::Spawn)?;
        Ok(Self {
            run,
            tx,
            thread: Mutex::new(Some(thread)),
        })
    }

    /// Ends the recording with `end` and waits until the file is complete.
    pub fn finish(&self, end: RunEnd) -> Result<RecordingSummary, RecorderError> {
        let _ = self.tx.send(Incoming::End(end));
        let thread = lock(&self.thread)
            .take()
            .ok_or_else(|| RecorderError::Lost(self.run.clone()))?;
        Ok(thread.join().map_err(RecorderError::panicked)??)
    }
}

impl RunWatcher for RunRecorder {
    fn refused(&self) {
        let _ = self.tx.send(Incoming::Discard);
    }
    fn running(&self, plant: &str) {
        let _ = self
            .tx
            .send(Incoming::Event(0, format!("running on plant `{plant}`")));
    }
    fn truth(&self, step: &TruthView<'_>) {
        let _ = self
            .tx
            .send(Incoming::Truth(TruthFrame::new(&self.run, step)));
    }
    fn telemetry(&self, step: u64, t_s: f64, telemetry: &Telemetry<'_>) {
        let frame = TelemetryFrame::new(&self.run, step, t_s, telemetry);
        let _ = self.tx.send(Incoming::Telemetry(frame));
    }
    fn ended(&self, report: &mut RunReport) {
        let end = RunEnd {
            outcome: report.outcome,
            reason: report.reason.clone(),
            steps: report.steps,
            metrics: report.metrics,
            stats: report.plant_stats,
            links: report.links,
        };
        report.recording = Some(match self.finish(end) {
            Ok(summary) => {
                report.recording_bad_payloads = summary.bad_payloads;
                RecordingState::Written(summary.path)
            }
            Err(e) => {
                tracing::warn!(run = %report.run, error = %e, "recording failed");
                RecordingState::Failed(e.to_string())
            }
        });
    }
}

fn record_loop(
    mut recorder: Recorder,
    rx: mpsc::Receiver<Incoming>,
) -> Result<RecordingSummary, RecordError> {
    let mut first_error: Option<RecordError> = recorder.write_preamble().err();
    let mut end = None;
    // The controller service tells the end after every step it saw: what
    // comes before it is the whole run.
    while let Ok(msg) = rx.recv() {
        let result = match msg {
            Incoming::Truth(f) => recorder.truth(f.view()),
            Incoming::Telemetry(f) => recorder.controller(f.step, f.t, &f.view()),
            Incoming::Event(step, line) => recorder.event(step, &line),
            Incoming::End(e) => {
                end = Some(e);
                break;
            }
            Incoming::Discard => {
                let part = recorder.path().with_extension("rrd.part");
                drop(recorder);
                std::fs::remove_file(&part).map_err(|e| RecordError::io(&part, e))?;
                return Ok(RecordingSummary {
                    path: part,
                    truth_steps: 0,
                    controller_steps: 0,
                    bad_payloads: 0,
                });
            }
        };
        match result {
            // Counted by the recorder and left out: the rest is still good.
            Ok(()) | Err(RecordError::SampleShape { .. }) => {}
            // Keep going: the file still gets closed properly below.
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    let end = end.unwrap_or_else(|| RunEnd {
        outcome: crate::run::Outcome::Failed,
        reason: Some("the recorder was dropped before the run ended".into()),
        steps: recorder.truth_steps(),
        metrics: None,
        stats: None,
        links: None,
    });
    let (truth_steps, controller_steps, bad_payloads) = (
        recorder.truth_steps(),
        recorder.controller_steps(),
        recorder.bad_payloads(),
    );
    let path = recorder.finish(&end)?;
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(RecordingSummary {
        path,
        truth_steps,
        controller_steps,
        bad_payloads,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sample of the wrong shape is counted and left out; the recording
    /// is still written, and the count reaches the run's report.
    #[test]
    fn refused_samples_are_counted_and_the_file_is_still_written() {
        let dir = std::env::temp_dir().join(format!("aic-rec-bad-{}", std::process::id()));
        let meta = RecordingMeta {
            run: "bad".into(),
            scenario: "simo".into(),
            n_x: 2,
            n_u: 1,
            dt_s: 0.01,
            total_steps: 2,
            spec_json: "{}".into(),
            resolved_json: String::new(),
            kind: Default::default(),
        };
        let recorder = RunRecorder::start(meta, dir.join("bad.rrd")).unwrap();
        let step = |step, x: &'static [f64]| TruthView {
            step,
            t_s: step as f64 * 0.01,
            x,
            x_d: &[0.5, 0.5],
            u_applied: &[0.1],
            sensor_dropped: false,
            actuator_dropped: false,
            command_missing: false,
            g: &[0.0, 1.0],
            sensor_lost: false,
            actuator_lost: false,
            sensor_delay_steps: 0,
            actuator_delay_steps: 0,
        };
        recorder.truth(&step(0, &[1.0, 2.0]));
        recorder.truth(&step(1, &[1.0, 2.0, 3.0]));
        let mut report = crate::run::RunReport::without_steps(
            "bad",
            "p1",
            crate::run::Ending::new(crate::run::Outcome::Stopped, "test"),
        );
        recorder.ended(&mut report);
        assert_eq!(report.recording_bad_payloads, 1);
        let Some(RecordingState::Written(path)) = &report.recording else {
            panic!("{:?}", report.recording);
        };
        assert!(path.exists());
        std::fs::remove_dir_all(&dir).ok();
    }
}

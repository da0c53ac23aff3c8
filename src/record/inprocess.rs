//! The recorder of an in-process run (`aic simulate --record`, `aic bench`),
//! off the loop's thread.
//!
//! In process a whole step of the loop costs 1–3 µs, less than Rerun takes
//! to encode its signals, so the loop only copies each step's numbers into a
//! [`StepBlock`] — flat vectors, no allocation per step — and hands the
//! block over every [`BLOCK_STEPS`] steps (one channel message per block,
//! not per step). A thread of its own owns the [`Recorder`]: it replays the
//! steps into the recorder's columns, builds and encodes the chunks and
//! writes the file. A bounded channel holds the memory of a recorder that
//! falls behind to [`BLOCKS_IN_FLIGHT`] blocks; the loop then waits for it.
//! Emptied blocks come back to the loop to be filled again.
//!
//! The recording is the one the recorder would write on the loop's thread:
//! the same samples in the same order, so the same contents for the same
//! run.

use std::path::{Path, PathBuf};
use std::sync::mpsc;

use super::{EntityNames, RecordError, Recorder, RecordingMeta, RunEnd};
use crate::aic::Telemetry;
use crate::sim::TruthView;

/// Steps copied before the block goes to the recorder's thread. Small
/// enough that the recorder is never far behind the loop: what it has not
/// been handed when the loop ends is work left for after the run.
pub const BLOCK_STEPS: usize = 256;
/// Blocks on their way to the recorder before the loop waits for it
/// (16 384 steps).
const BLOCKS_IN_FLIGHT: usize = 64;

/// What an in-process recording wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRecording {
    pub path: PathBuf,
    pub truth_steps: u64,
    pub controller_steps: u64,
    /// Samples refused for their shape, left out of the file.
    pub bad_payloads: u64,
    /// CPU seconds of the recorder's thread, from its start to the file's
    /// close (`None` where Linux's `/proc` is not there to tell).
    pub recorder_cpu_s: Option<f64>,
}

/// The lengths of one step's vectors, in the order they sit in
/// [`StepBlock::values`].
const VECTORS: usize = 10;

/// One step's scalars, flags and vector lengths.
#[derive(Debug, Clone, Copy)]
struct StepHead {
    step: u64,
    t_s: f64,
    sensor_dropped: bool,
    actuator_dropped: bool,
    command_missing: bool,
    sensor_lost: bool,
    actuator_lost: bool,
    sensor_delay_steps: u64,
    actuator_delay_steps: u64,
    /// The controller's scalars, when it ran this step.
    telemetry: Option<TelemetryHead>,
    /// `x, x_d, u_applied, g`, then `x_s, identifier_error, u,
    /// critic_weights, g_hat, x_present` (empty without telemetry).
    lens: [u32; VECTORS],
}

#[derive(Debug, Clone, Copy)]
struct TelemetryHead {
    estimated: bool,
    td_error: f64,
    value: f64,
    actor_objective: f64,
    actor_gradient_mean: f64,
}

/// Steps of a run as the loop saw them, with their vectors end to end.
#[derive(Debug, Default)]
pub(crate) struct StepBlock {
    heads: Vec<StepHead>,
    values: Vec<f64>,
}

impl StepBlock {
    fn with_capacity(steps: usize, values_per_step: usize) -> Self {
        Self {
            heads: Vec::with_capacity(steps),
            values: Vec::with_capacity(steps * values_per_step),
        }
    }

    fn len(&self) -> usize {
        self.heads.len()
    }

    fn clear(&mut self) {
        self.heads.clear();
        self.values.clear();
    }

    /// Copies a step: its truth and, when the controller ran, the part of
    /// its telemetry the recording holds.
    fn push(&mut self, truth: &TruthView<'_>, telemetry: Option<&Telemetry<'_>>) {
        let empty: &[f64] = &[];
        let vectors: [&[f64]; VECTORS] = [
            truth.x,
            truth.x_d,
            truth.u_applied,
            truth.g,
            telemetry.map_or(empty, |t| t.x_s),
            telemetry.map_or(empty, |t| t.identifier_error),
            telemetry.map_or(empty, |t| t.u),
            telemetry.map_or(empty, |t| t.critic_weights),
            telemetry.map_or(empty, |t| t.g_hat),
            telemetry.map_or(empty, |t| t.x_present),
        ];
        let mut lens = [0u32; VECTORS];
        for (len, v) in lens.iter_mut().zip(vectors) {
            *len = v.len() as u32;
            self.values.extend_from_slice(v);
        }
        self.heads.push(StepHead {
            step: truth.step,
            t_s: truth.t_s,
            sensor_dropped: truth.sensor_dropped,
            actuator_dropped: truth.actuator_dropped,
            command_missing: truth.command_missing,
            sensor_lost: truth.sensor_lost,
            actuator_lost: truth.actuator_lost,
            sensor_delay_steps: truth.sensor_delay_steps,
            actuator_delay_steps: truth.actuator_delay_steps,
            telemetry: telemetry.map(|t| TelemetryHead {
                estimated: t.estimated,
                td_error: t.td_error,
                value: t.value,
                actor_objective: t.actor_objective,
                actor_gradient_mean: t.actor_gradient_mean,
            }),
            lens,
        });
    }

    /// Tells `recorder` every step of the block, in order, as the loop
    /// would have: the truth of a step, then its telemetry. A sample of the
    /// wrong shape is counted by the recorder and left out; any other error
    /// ends the recording.
    fn replay(&self, recorder: &mut Recorder) -> Result<(), RecordError> {
        let mut at = 0;
        for head in &self.heads {
            let mut vectors: [&[f64]; VECTORS] = [&[]; VECTORS];
            for (v, len) in vectors.iter_mut().zip(head.lens) {
                let end = at + len as usize;
                *v = &self.values[at..end];
                at = end;
            }
            let [x, x_d, u_applied, g, x_s, identifier_error, u, critic_weights, g_hat, x_present] =
                vectors;
            let truth = TruthView {
                step: head.step,
                t_s: head.t_s,
                x,
                x_d,
                u_applied,
                sensor_dropped: head.sensor_dropped,
                actuator_dropped: head.actuator_dropped,
                command_missing: head.command_missing,
                g,
                sensor_lost: head.sensor_lost,
                actuator_lost: head.actuator_lost,
                sensor_delay_steps: head.sensor_delay_steps,
                actuator_delay_steps: head.actuator_delay_steps,
            };
            let mut result = recorder.truth(truth);
            if let (Ok(()), Some(t)) = (&result, head.telemetry) {
                // Only what the recorder reads: the rest stays empty.
                let telemetry = Telemetry {
                    x_s,
                    x_d: &[],
                    e: &[],
                    u,
                    estimated: t.estimated,
                    td_error: t.td_error,
                    value: t.value,
                    actor_objective: t.actor_objective,
                    actor_gradient_mean: t.actor_gradient_mean,
                    identifier_error,
                    identifier_updated: false,
                    critic_weights,
                    g_hat,
                    x_hat_next: &[],
                    sample_age_steps: 0,
                    x_present,
                };
                result = recorder.controller(head.step, head.t_s, &telemetry);
            }
            match result {
                Ok(()) | Err(RecordError::SampleShape { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

/// What the recorder's thread is told.
enum ToRecorder {
    Steps(StepBlock),
    /// Boxed: it is sent once and is far larger than a block's handles.
    End(Box<RunEnd>),
}

/// Records an in-process run: a [`crate::sim::StepObserver`] that copies
/// each step for a recorder on its own thread. The first error stops
/// recording (the run goes on) and is returned by [`SimRecorder::finish`].
pub struct SimRecorder {
    names: EntityNames,
    dense_signals: usize,
    block: StepBlock,
    values_per_step: usize,
    /// `None` once the recorder's thread has stopped listening (it failed).
    tx: Option<mpsc::SyncSender<ToRecorder>>,
    spare: mpsc::Receiver<StepBlock>,
    thread: std::thread::JoinHandle<Result<SimRecording, RecordError>>,
}

impl SimRecorder {
    /// Creates the file (as `….rrd.part`) and the thread that writes it.
    pub fn new(
        path: &Path,
        run: &crate::scenario::ResolvedRun,
        run_id: &str,
    ) -> Result<Self, RecordError> {
        let sc = &run.scenario;
        let meta = RecordingMeta {
            run: run_id.to_string(),
            scenario: run.spec.scenario.clone(),
            n_x: sc.x0.len(),
            n_u: run.controller.n_u,
            dt_s: sc.dt_s,
            total_steps: run.steps as u64,
            spec_json: serde_json::to_string_pretty(&run.spec).unwrap_or_default(),
            resolved_json: serde_json::to_string_pretty(&run.values()).unwrap_or_default(),
            kind: run.kind.clone(),
        };
        let (n_x, n_u) = (meta.n_x, meta.n_u);
        // Opened here, so that a file that cannot be made fails the call;
        // its blueprint is written on the recorder's thread, beside the run.
        let recorder = Recorder::open(path, meta)?;
        let names = recorder.names().clone();
        let dense_signals = recorder.dense_signals_per_step();
        let n_w = names.critic_weights.len();
        // x, x_d, g and the controller's x_s, x̃, x_present per state; u
        // applied and computed; the weights; ĝ.
        let values_per_step = 6 * n_x + 2 * n_u + n_w + 2 * n_x * n_u;
        let (tx, rx) = mpsc::sync_channel(BLOCKS_IN_FLIGHT);
        let (spare_tx, spare) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name(format!("recorder-{run_id}"))
            .spawn(move || record_blocks(recorder, rx, spare_tx))
            .map_err(|e| RecordError::io(path, e))?;
        Ok(Self {
            names,
            dense_signals,
            block: StepBlock::with_capacity(BLOCK_STEPS, values_per_step),
            values_per_step,
            tx: Some(tx),
            spare,
            thread,
        })
    }

    pub fn names(&self) -> &EntityNames {
        &self.names
    }

    /// The dense scalars it logs a step: the plant's and the controller's
    /// signals, the present-state estimate and `cos(ĝ, g)`.
    pub fn dense_signals_per_step(&self) -> usize {
        self.dense_signals
    }

    /// Hands the filled block to the recorder and starts another.
    fn send_block(&mut self) {
        let Some(tx) = &self.tx else {
            self.block.clear();
            return;
        };
        let next = match self.spare.try_recv() {
            Ok(mut block) => {
                block.clear();
                block
            }
            Err(_) => StepBlock::with_capacity(BLOCK_STEPS, self.values_per_step),
        };
        let block = std::mem::replace(&mut self.block, next);
        if tx.send(ToRecorder::Steps(block)).is_err() {
            // The recorder failed: its error comes back from `finish`.
            self.tx = None;
        }
    }

    /// Ends the recording with the run's end, waits until the file is
    /// complete and says what it holds.
    pub fn finish(mut self, result: &crate::sim::RunResult) -> Result<SimRecording, RecordError> {
        if !self.block.heads.is_empty() {
            self.send_block();
        }
        if let Some(tx) = self.tx.take() {
            // A recorder that failed has hung up: its error is in the join.
            let _ = tx.send(ToRecorder::End(Box::new(RunEnd {
                outcome: result.ending.outcome,
                reason: result.ending.reason.clone(),
                steps: result.trajectory.steps() as u64,
                metrics: Some(result.metrics),
                stats: None,
                links: Some(result.links),
            })));
        }
        self.thread
            .join()
            .map_err(|payload| RecordError::RecorderPanicked(panic_message(payload)))?
    }
}

impl crate::sim::StepObserver for SimRecorder {
    fn on_step(&mut self, truth: &TruthView<'_>, telemetry: Option<&Telemetry<'_>>) {
        if self.tx.is_none() {
            return;
        }
        self.block.push(truth, telemetry);
        if self.block.len() >= BLOCK_STEPS {
            self.send_block();
        }
    }
}

/// The recorder's thread: the blueprint, then every block as it comes,
/// then the end. Without an end (the [`SimRecorder`] was dropped) the file
/// stays a `.part`.
fn record_blocks(
    mut recorder: Recorder,
    rx: mpsc::Receiver<ToRecorder>,
    spare: mpsc::Sender<StepBlock>,
) -> Result<SimRecording, RecordError> {
    let cpu_at_start = crate::cpu::thread_cpu_s();
    recorder.write_preamble()?;
    while let Ok(msg) = rx.recv() {
        match msg {
            ToRecorder::Steps(block) => {
                block.replay(&mut recorder)?;
                // The loop may have gone: then the block is just freed.
                let _ = spare.send(block);
            }
            ToRecorder::End(end) => {
                let (truth_steps, controller_steps, bad_payloads) = (
                    recorder.truth_steps(),
                    recorder.controller_steps(),
                    recorder.bad_payloads(),
                );
                let path = recorder.finish(&end)?;
                let recorder_cpu_s = crate::cpu::thread_cpu_s()
                    .zip(cpu_at_start)
                    .map(|(now, start)| now - start);
                return Ok(SimRecording {
                    path,
                    truth_steps,
                    controller_steps,
                    bad_payloads,
                    recorder_cpu_s,
                });
            }
        }
    }
    Err(RecordError::NotFinished {
        path: recorder.path().to_path_buf(),
    })
}

/// A panic's message: its payload is no error value.
fn panic_message(payload: Box<dyn std::any::Any + Send>) -> String {
    match payload.downcast::<String>() {
        Ok(message) => *message,
        Err(payload) => payload
            .downcast_ref::<&str>()
            .map_or_else(|| "(no message)".to_string(), |m| m.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A block gives back each step's vectors and scalars as they were
    /// copied, with and without telemetry.
    #[test]
    fn a_block_replays_the_steps_it_copied() {
        let dir = std::env::temp_dir().join(format!("aic-rec-block-{}", std::process::id()));
        let meta = RecordingMeta {
            run: "b".into(),
            scenario: "simo".into(),
            n_x: 2,
            n_u: 1,
            dt_s: 0.01,
            total_steps: 3,
            spec_json: "{}".into(),
            resolved_json: String::new(),
            kind: Default::default(),
        };
        let mut recorder = Recorder::open(&dir.join("b.rrd"), meta).unwrap();
        let truth = |step| TruthView {
            step,
            t_s: step as f64 * 0.01,
            x: &[1.0, 2.0],
            x_d: &[0.5, 0.5],
            u_applied: &[0.1],
            sensor_dropped: step == 1,
            actuator_dropped: false,
            command_missing: false,
            g: &[0.0, 1.0],
            sensor_lost: step == 1,
            actuator_lost: false,
            sensor_delay_steps: 0,
            actuator_delay_steps: 0,
        };
        let telemetry = Telemetry {
            x_s: &[1.0, 2.0],
            x_d: &[0.5, 0.5],
            e: &[0.5, 1.5],
            u: &[0.25],
            estimated: false,
            td_error: 0.125,
            value: 1.0,
            actor_objective: 0.0,
            actor_gradient_mean: 0.0,
            identifier_error: &[0.0, 0.0],
            identifier_updated: true,
            critic_weights: &[1.0, 0.0, 1.0],
            g_hat: &[0.0, 2.0],
            x_hat_next: &[],
            sample_age_steps: 0,
            x_present: &[],
        };
        let mut block = StepBlock::default();
        block.push(&truth(0), Some(&telemetry));
        block.push(&truth(1), None);
        block.push(&truth(2), Some(&telemetry));
        assert_eq!(block.len(), 3);
        block.replay(&mut recorder).unwrap();
        assert_eq!(recorder.truth_steps(), 3);
        assert_eq!(recorder.controller_steps(), 2);
        assert_eq!(recorder.bad_payloads(), 0);
        // A wrong-sized vector is counted, not fatal.
        let mut bad = StepBlock::default();
        bad.push(
            &TruthView {
                x: &[1.0],
                ..truth(3)
            },
            None,
        );
        bad.replay(&mut recorder).unwrap();
        assert_eq!(recorder.bad_payloads(), 1);
        std::fs::remove_dir_all(&dir).ok();
    }
}

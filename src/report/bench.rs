//! The documents of `aic bench` (the controller step and whole in-process
//! runs, recorded and not: [`BenchReport`]) and of `aic bench --bus` (the
//! bus's round trips beside runs against a plant process: [`BusBenchReport`]),
//! with what one round of the bus bench measured ([`BusRound`]), which its
//! progress line prints. The benches fill them in (`crate::bench`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::run::Outcome;

/// One figure for each of the two benchmarked systems.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "PerSystem_of_{T}")]
pub struct PerSystem<T> {
    pub simo: T,
    pub mimo: T,
}

/// `aic bench --json`: the controller step and whole in-process runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BenchReport {
    /// Median nanoseconds per controller step over a whole run's samples.
    pub step_ns: PerSystem<f64>,
    /// Median wall milliseconds of a whole in-process run.
    pub run_ms: PerSystem<f64>,
    pub steps: PerSystem<usize>,
    /// The same runs recorded to a Rerun file.
    pub recording: PerSystem<RecordingBench>,
    /// Repetitions behind every median.
    pub repeats: usize,
}

/// A whole in-process run with and without recording it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RecordingBench {
    /// Median wall milliseconds without a recording.
    pub run_ms: f64,
    /// Median wall milliseconds of the same run recorded to a file, closed.
    pub recorded_run_ms: f64,
    /// `recorded_run_ms / run_ms`.
    pub ratio: f64,
    /// Median wall milliseconds of the recorded run spent before its loop:
    /// opening the file and starting the recorder's thread.
    pub open_ms: f64,
    /// Median wall milliseconds from the loop's end to the file closed:
    /// what the recorder still had to do once the run was over.
    pub tail_ms: f64,
    /// Size of the finished `.rrd` per 1000 steps.
    pub bytes_per_1000_steps: f64,
    pub steps: usize,
    /// The dense scalars the recorder logs a step.
    pub dense_signals: usize,
    /// Median CPU milliseconds of the loop's thread, plain.
    pub run_cpu_ms: Option<f64>,
    /// Median CPU milliseconds of the loop's thread, recorded: what the
    /// recording costs the loop itself (copying each step).
    pub recorded_loop_cpu_ms: Option<f64>,
    /// Median CPU milliseconds of the recorder's thread, from its start to
    /// the file's close: replaying the steps, encoding and writing.
    pub recorder_cpu_ms: Option<f64>,
    /// `max(run_cpu_ms, recorder_cpu_ms) / run_cpu_ms`: the best ratio the
    /// recorder allows, on a core of its own beside the loop — the recorded
    /// run cannot end before the recorder has done its work. From CPU times,
    /// so that the load of other processes does not move it.
    pub bound_ratio: Option<f64>,
    /// Median wall milliseconds of rerun writing just those scalars, as the
    /// recorder does, with nothing else ([`crate::record::write_floor`]), on
    /// the bench's thread.
    pub floor_ms: f64,
    /// Median CPU milliseconds of that thread for it (the floor runs on no
    /// other thread).
    pub floor_cpu_ms: Option<f64>,
    /// `(run_ms + floor_ms) / run_ms`: the ratio with a recorder that cost
    /// no more than rerun's own writing, on the run's thread.
    pub floor_ratio: f64,
    /// Size of the floor's `.rrd` per 1000 steps.
    pub floor_bytes_per_1000_steps: f64,
    /// Median wall milliseconds of the plain run while a second thread runs
    /// the same loop beside it: what a busy second core alone costs the
    /// loop on this machine (cores that share a physical core or its caches
    /// slow each other down), whatever that thread does.
    pub beside_busy_ms: f64,
    /// `beside_busy_ms / run_ms`: the best ratio any recorder that keeps a
    /// second core busy for the whole run can reach here.
    pub beside_busy_ratio: f64,
    /// The machine's 1-minute load average when the figures were taken
    /// (`/proc/loadavg`): the other processes the runs shared the cores with.
    pub load_1min: Option<f64>,
}

/// `aic bench --bus --json`: everything sits under `bus`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BusBenchReport {
    pub bus: BusBench,
}

/// Medians over the rounds of `aic bench --bus`; every ratio is taken within
/// a round, then its median over the rounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BusBench {
    pub repeats: usize,
    /// One lockstep run between this process and a plant process.
    pub lockstep_steps_per_s: f64,
    /// Zenoh round trips over one stream between the same two processes.
    pub pingpong_per_s: f64,
    pub lockstep_over_pingpong: f64,
    pub concurrent_runs: usize,
    /// Steps per second summed over `concurrent_runs` runs at once.
    pub concurrent_steps_per_s: f64,
    pub concurrent_over_single: f64,
    /// Round trips per second summed over `concurrent_runs` streams at once.
    pub pingpong_concurrent_per_s: f64,
    pub pingpong_concurrent_over_single: f64,
    pub recorded_lockstep_steps_per_s: f64,
    /// How many times longer the recorded run takes.
    pub recorded_over_plain_time: f64,
    pub recording_bytes_per_1000_steps: f64,
    pub realtime: RealtimeBench,
}

/// One real-time run at 1 ms, beside the transport paced on the same clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RealtimeBench {
    pub dt_s: f64,
    pub steps: u64,
    pub outcome: Outcome,
    pub deadline_misses: u64,
    pub miss_ratio: f64,
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
    /// Paced pongs not back by the next tick: the floor of `deadline_misses`.
    pub pingpong_late: usize,
    pub pingpong_late_ratio: f64,
    pub pingpong_p50_us: Option<f64>,
    pub pingpong_p99_us: Option<f64>,
}

/// What one round of `aic bench --bus` measured; every ratio is taken
/// within a round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusRound {
    pub pingpong_per_s: f64,
    pub concurrent_pingpong_per_s: f64,
    pub lockstep_steps_per_s: f64,
    pub recorded_lockstep_steps_per_s: f64,
    pub recording_bytes_per_1000_steps: f64,
    pub concurrent_steps_per_s: f64,
}

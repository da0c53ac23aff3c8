//! The timing harness behind `aic bench` and `cargo bench`: the controller's
//! step on a real trajectory, and whole in-process runs. Figures are medians
//! of repeated measurements taken in one process, so ratios between them are
//! meaningful on a busy machine. Over the bus: [`bus`] (`aic bench --bus`)
//! and [`sweep`] (`aic bench --sweep`), with [`cpu`] for where the time goes.

pub mod bus;
pub use crate::cpu;
pub mod sweep;

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::aic::Controller;
// The document is the report's; the bench fills it in.
pub use crate::report::RecordingBench;
use crate::report::{BenchReport, PerSystem};
use crate::rng::{stream, Stream};
use crate::scenario::{RunSpec, SpecError};
use crate::sim::{simulate, SimError};

/// The median of `samples` (sorted in place).
pub fn median(samples: &mut [f64]) -> f64 {
    samples.sort_by(f64::total_cmp);
    let n = samples.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        samples[n / 2]
    } else {
        0.5 * (samples[n / 2 - 1] + samples[n / 2])
    }
}

/// Per-scenario figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ScenarioBench {
    /// Median nanoseconds per controller step over a whole run's samples.
    pub step_ns: f64,
    /// Median wall milliseconds of a whole in-process run (plant, links, controller, metrics).
    pub run_ms: f64,
    pub steps: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Boxed: rerun's errors are large.
    #[error("recording: {0}")]
    Record(#[source] Box<crate::record::RecordError>),
    #[error("the loop run beside the timed one panicked")]
    NeighbourPanicked,
}

/// Times the controller of `scenario` on the sensor samples of a real run at
/// (γ̄_s, γ̄_c) = (0.8, 0.7): the same sequence of measured and lost samples
/// the controller meets in the table, replayed `repeats` times from the same
/// initial weights.
pub fn bench_scenario(scenario: &str, repeats: usize) -> Result<ScenarioBench, BenchError> {
    let spec = RunSpec::new(scenario, 0.8, 0.7, 0);
    let run = spec.resolve()?;
    let reference_run = simulate(&run)?;
    let tr = &reference_run.trajectory;
    let n_x = tr.n_x;
    let samples: Vec<Option<&[f64]>> = (0..tr.steps())
        .map(|k| (!tr.sensor_dropped[k]).then(|| &tr.x[k * n_x..(k + 1) * n_x]))
        .collect();
    let fresh = Controller::new(
        run.controller.clone(),
        run.scenario.reference.clone(),
        &mut stream(spec.seed, Stream::ControllerWeights),
    )
    .map_err(SimError::from)?;

    let mut step_ns = Vec::with_capacity(repeats);
    let mut sink = 0.0;
    for _ in 0..repeats.max(1) {
        let mut c = fresh.clone();
        let started = Instant::now();
        for (k, sample) in samples.iter().enumerate() {
            sink += c.step(tr.t_s[k], *sample)[0];
        }
        step_ns.push(started.elapsed().as_nanos() as f64 / samples.len() as f64);
    }
    std::hint::black_box(sink);

    let mut run_ms = Vec::with_capacity(repeats);
    for _ in 0..repeats.max(1) {
        let started = Instant::now();
        std::hint::black_box(simulate(&run)?);
        run_ms.push(started.elapsed().as_secs_f64() * 1e3);
    }
    Ok(ScenarioBench {
        step_ns: median(&mut step_ns),
        run_ms: median(&mut run_ms),
        steps: samples.len(),
    })
}

/// The 1-minute load average, where Linux's `/proc` tells it.
pub fn load_1min() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The median of samples that may be missing (no `/proc`): `None` unless all are there.
fn median_of_some(samples: &[Option<f64>]) -> Option<f64> {
    let mut all: Vec<f64> = samples.iter().copied().collect::<Option<_>>()?;
    (!all.is_empty()).then(|| median(&mut all))
}

/// Times the run of `scenario` at (0.8, 0.7), alternating plain and recorded
/// repetitions, and rerun's floor for as many scalars, so that all see the
/// same machine.
pub fn bench_recording(scenario: &str, repeats: usize) -> Result<RecordingBench, BenchError> {
    let run = RunSpec::new(scenario, 0.8, 0.7, 0).resolve()?;
    let dir = std::env::temp_dir().join(format!("aic-bench-rec-{}", std::process::id()));
    let path = dir.join(format!("{scenario}.rrd"));
    let record_error = |e| BenchError::Record(Box::new(e));
    let mut plain = Vec::with_capacity(repeats);
    let mut plain_cpu = Vec::with_capacity(repeats);
    let mut recorded = Vec::with_capacity(repeats);
    let mut open = Vec::with_capacity(repeats);
    let mut tail = Vec::with_capacity(repeats);
    let mut loop_cpu = Vec::with_capacity(repeats);
    let mut recorder_cpu = Vec::with_capacity(repeats);
    let mut bytes = 0u64;
    let mut floor = Vec::with_capacity(repeats);
    let mut floor_cpu = Vec::with_capacity(repeats);
    let mut floor_bytes = 0u64;
    let mut beside_busy = Vec::with_capacity(repeats);
    let mut dense_signals = 0;
    let floor_path = dir.join(format!("{scenario}-floor.rrd"));
    let thread_cpu = cpu::thread_cpu_s;
    let cpu_ms = |start: Option<f64>| Some((thread_cpu()? - start?) * 1e3);
    for _ in 0..repeats.max(1) {
        let (started, cpu_start) = (Instant::now(), thread_cpu());
        std::hint::black_box(simulate(&run)?);
        plain.push(started.elapsed().as_secs_f64() * 1e3);
        plain_cpu.push(cpu_ms(cpu_start));

        // A run writes a new file: replacing one would add the file
        // system's own work (ext4 writes the new file out before a rename
        // over an old one returns, about 5 ms here).
        let _ = std::fs::remove_file(&path);
        let (started, cpu_start) = (Instant::now(), thread_cpu());
        let mut recorder =
            crate::record::SimRecorder::new(&path, &run, "bench").map_err(record_error)?;
        open.push(started.elapsed().as_secs_f64() * 1e3);
        dense_signals = recorder.dense_signals_per_step();
        let result = crate::sim::simulate_observed(&run, &mut recorder)?;
        let loop_ended = Instant::now();
        let written = recorder.finish(&result).map_err(record_error)?;
        tail.push(loop_ended.elapsed().as_secs_f64() * 1e3);
        recorded.push(started.elapsed().as_secs_f64() * 1e3);
        loop_cpu.push(cpu_ms(cpu_start));
        recorder_cpu.push(written.recorder_cpu_s.map(|s| s * 1e3));
        bytes = std::fs::metadata(&path).map_or(0, |m| m.len());

        let _ = std::fs::remove_file(&floor_path);
        let (started, cpu_start) = (Instant::now(), thread_cpu());
        crate::record::write_floor(&floor_path, dense_signals, run.steps).map_err(record_error)?;
        floor.push(started.elapsed().as_secs_f64() * 1e3);
        floor_cpu.push(cpu_ms(cpu_start));
        floor_bytes = std::fs::metadata(&floor_path).map_or(0, |m| m.len());

        beside_busy.push(time_beside_busy(&run)?);
    }
    let _ = std::fs::remove_dir_all(&dir);
    let (run_ms, recorded_run_ms) = (median(&mut plain), median(&mut recorded));
    let floor_ms = median(&mut floor);
    let beside_busy_ms = median(&mut beside_busy);
    let recorder_cpu_ms = median_of_some(&recorder_cpu);
    let run_cpu_ms = median_of_some(&plain_cpu);
    let per_1000 = |b: u64| b as f64 * 1000.0 / run.steps as f64;
    Ok(RecordingBench {
        run_ms,
        recorded_run_ms,
        ratio: recorded_run_ms / run_ms,
        open_ms: median(&mut open),
        tail_ms: median(&mut tail),
        bytes_per_1000_steps: per_1000(bytes),
        steps: run.steps,
        dense_signals,
        run_cpu_ms,
        recorded_loop_cpu_ms: median_of_some(&loop_cpu),
        recorder_cpu_ms,
        bound_ratio: run_cpu_ms
            .zip(recorder_cpu_ms)
            .map(|(run, recorder)| run.max(recorder) / run),
        floor_ms,
        floor_cpu_ms: median_of_some(&floor_cpu),
        floor_ratio: (run_ms + floor_ms) / run_ms,
        floor_bytes_per_1000_steps: per_1000(floor_bytes),
        beside_busy_ms,
        beside_busy_ratio: beside_busy_ms / run_ms,
        load_1min: load_1min(),
    })
}

/// Wall milliseconds of one plain run of `run` while another thread runs
/// the same loop over and over, from before this one starts to after it
/// ends.
fn time_beside_busy(run: &crate::scenario::ResolvedRun) -> Result<f64, BenchError> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let (busy, stop) = (AtomicBool::new(false), AtomicBool::new(false));
    std::thread::scope(|scope| {
        let neighbour = scope.spawn(|| {
            busy.store(true, Ordering::Release);
            while !stop.load(Ordering::Acquire) {
                std::hint::black_box(simulate(run)?);
            }
            Ok::<_, BenchError>(())
        });
        while !busy.load(Ordering::Acquire) {
            std::hint::spin_loop();
        }
        let started = Instant::now();
        let timed = simulate(run).map(std::hint::black_box);
        let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
        stop.store(true, Ordering::Release);
        let neighbour = neighbour
            .join()
            .map_err(|_| BenchError::NeighbourPanicked)?;
        timed?;
        neighbour?;
        Ok(elapsed_ms)
    })
}

// `aic bench`'s document is filled in here, so that the report imports no bench.
impl BenchReport {
    /// Measures SIMO and MIMO, `repeats` times each (at least once).
    pub fn measure(repeats: usize) -> Result<Self, BenchError> {
        let repeats = repeats.max(1);
        let simo = bench_scenario("simo", repeats)?;
        let mimo = bench_scenario("mimo", repeats)?;
        Ok(Self {
            step_ns: PerSystem {
                simo: simo.step_ns,
                mimo: mimo.step_ns,
            },
            run_ms: PerSystem {
                simo: simo.run_ms,
                mimo: mimo.run_ms,
            },
            steps: PerSystem {
                simo: simo.steps,
                mimo: mimo.steps,
            },
            recording: PerSystem {
                simo: bench_recording("simo", repeats)?,
                mimo: bench_recording("mimo", repeats)?,
            },
            repeats,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recording_floor_is_a_closed_file_of_its_scalars() {
        let dir = std::env::temp_dir().join(format!("aic-floor-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("floor.rrd");
        let written = crate::record::write_floor(&path, 3, 2500).unwrap();
        assert_eq!(written, path);
        let bytes = std::fs::metadata(&path).unwrap().len();
        // 7 500 f64 values at the least, and no part file left.
        assert!(bytes > 7_500 * 8 / 4, "{bytes}");
        assert!(!path.with_extension("rrd.part").exists());
        let run = RunSpec::new("simo", 0.8, 0.7, 0).resolve().unwrap();
        let recorder = crate::record::SimRecorder::new(&dir.join("r.rrd"), &run, "t").unwrap();
        // Dropped unfinished: its file stays a part, the thread ends.
        // SIMO: x, x_d, e per state and u applied; the controller's view and
        // identifier error per state, u, 4 learning signals, the critic's
        // weights; the present state; cos(ĝ, g).
        assert!(recorder.dense_signals_per_step() > 10);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_median_of_some_needs_every_sample() {
        assert_eq!(
            median_of_some(&[Some(3.0), Some(1.0), Some(2.0)]),
            Some(2.0)
        );
        assert_eq!(median_of_some(&[Some(3.0), None]), None);
        assert_eq!(median_of_some(&[]), None);
    }

    #[test]
    fn median_of_odd_and_even_samples() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }
}

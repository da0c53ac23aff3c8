//! `aic bench --bus`: the bare zenoh round trips of [`crate::bus::bench`]
//! beside lockstep, recorded, concurrent and real-time runs against a plant
//! in another process, in the same minutes, reported as a [`BusBenchReport`].

use std::path::Path;
use std::process::{Child, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::bench::median;
use crate::bus::bench::{concurrent_pingpong_per_s, paced_pingpong, pingpong_per_s};
use crate::bus::controller::{ControllerService, StartError};
use crate::bus::keys::{KeyError, KeySpace};
use crate::bus::session::{BusConfig, BusError};
// Where the round was before it became the report's.
pub use crate::report::BusRound;
use crate::report::{text, BusBench, BusBenchReport, RealtimeBench};
use crate::run::{Outcome, RecordingState, RunReport};
use crate::scenario::{Mode, RunSpec};
use zenoh::Session;

/// Why `aic bench --bus` or `aic bench --sweep` ([`crate::bench::sweep`])
/// could not measure.
#[derive(Debug, thiserror::Error)]
pub enum BusBenchError {
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        source: std::io::Error,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Keys(#[from] KeyError),
    #[error(transparent)]
    Start(#[from] StartError),
    #[error("the plant process did not come up")]
    NoPlant,
    #[error("bench run {run} ended {outcome}: {reason:?}")]
    RunNotFinished {
        run: String,
        outcome: Outcome,
        reason: Option<String>,
    },
    #[error("the recorded bench run has no recording: {0}")]
    NoRecording(String),
    #[error("a concurrent bench run's task: {0}")]
    Task(#[from] tokio::task::JoinError),
    #[error("{wanted} plant processes were started, {alive} came up within {within:?}")]
    MissingPlants {
        wanted: usize,
        alive: usize,
        within: Duration,
    },
    #[error("the bench's zenoh session to {endpoints} did not open within {within:?} (the plant or router process there did not come up)")]
    SessionTimeout { endpoints: String, within: Duration },
    #[error("the bench's grid: {0}")]
    Grid(#[from] crate::error::FieldError),
    #[error("the plant counts: {0}")]
    PlantCounts(String),
    #[error("{failed} of {total} runs of the bench's sweep ({setup}) did not finish; the first: {reason}")]
    SweepFailed {
        setup: String,
        failed: usize,
        total: usize,
        reason: String,
    },
}

pub(crate) fn io_error(what: &'static str) -> impl FnOnce(std::io::Error) -> BusBenchError {
    move |source| BusBenchError::Io { what, source }
}

/// A child process of a bench — `aic plant`, `aic router` — killed when
/// dropped, so that no bench that fails half way leaves one behind.
pub(crate) struct BenchProcess(Child);

impl BenchProcess {
    /// `{aic_exe} {args…}`, its output discarded.
    pub(crate) fn spawn(
        aic_exe: &Path,
        args: &[&str],
        what: &'static str,
    ) -> Result<Self, BusBenchError> {
        std::process::Command::new(aic_exe)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map(Self)
            .map_err(io_error(what))
    }

    /// Its process id, for [`crate::bench::cpu::CpuSample::of`].
    pub(crate) fn pid(&self) -> u32 {
        self.0.id()
    }
}

impl Drop for BenchProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A tcp port on loopback that was free a moment ago, for a child process to
/// listen on.
pub(crate) fn free_port() -> Result<u16, BusBenchError> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(io_error("choosing a free port"))?
        .port())
}

/// How long a bench waits for its processes to come up.
pub(crate) const STARTUP: Duration = Duration::from_secs(30);

/// Opens `config`'s session, giving up after [`STARTUP`] (a peer waits for
/// every endpoint it connects to, a client for its router, however long);
/// the error names the endpoints. Every session a bench opens opens here.
pub(crate) async fn open_session(config: &BusConfig) -> Result<Session, BusBenchError> {
    tokio::time::timeout(STARTUP, config.open())
        .await
        .map_err(|_| BusBenchError::SessionTimeout {
            endpoints: config.connect.join(", "),
            within: STARTUP,
        })?
        .map_err(BusBenchError::from)
}

/// One bench run over the bus: its steps per second and its report. A run
/// that does not finish fails the bench.
pub(crate) async fn timed_run(
    controller: &Arc<ControllerService>,
    spec: RunSpec,
    record: bool,
) -> Result<(f64, RunReport), BusBenchError> {
    let started = Instant::now();
    let report = controller
        .start_run_with(spec, None, record)
        .await?
        .wait()
        .await;
    if report.outcome != Outcome::Finished {
        return Err(BusBenchError::RunNotFinished {
            run: report.run,
            outcome: report.outcome,
            reason: report.reason,
        });
    }
    Ok((
        report.steps as f64 / started.elapsed().as_secs_f64(),
        report,
    ))
}

/// Runs at once in each round of [`bench_bus`], as a sweep starts them.
const CONCURRENT_RUNS: usize = 16;

/// Round trips of each paced ping-pong stretch around the real-time run.
const PACED_ROUND_TRIPS: usize = 10_000;

/// One round: the ping-pong over one stream and over [`CONCURRENT_RUNS`] at
/// once, one lockstep run unrecorded and recorded, and [`CONCURRENT_RUNS`]
/// concurrent runs, back to back.
async fn bus_round(
    session: &Session,
    keys: &KeySpace,
    controller: &Arc<ControllerService>,
) -> Result<BusRound, BusBenchError> {
    let single = || {
        let mut spec = RunSpec::new("simo", 0.8, 0.7, 0);
        spec.duration = Some(5.0);
        spec
    };
    let pingpong_per_s = pingpong_per_s(session, keys, 3000).await?;
    // The transport's own scaling over as many streams: what the runs' scaling is read against.
    let concurrent_pingpong_per_s =
        concurrent_pingpong_per_s(session, keys, CONCURRENT_RUNS, 1000).await?;
    let (lockstep_steps_per_s, _) = timed_run(controller, single(), false).await?;
    // The same run recorded: the recorder observes it like any other run.
    let (recorded_lockstep_steps_per_s, recorded) = timed_run(controller, single(), true).await?;
    let recording_bytes_per_1000_steps = match &recorded.recording {
        Some(RecordingState::Written(p)) => {
            std::fs::metadata(p).map_or(0, |m| m.len()) as f64 * 1000.0
                / recorded.steps.max(1) as f64
        }
        other => return Err(BusBenchError::NoRecording(format!("{other:?}"))),
    };
    let started = Instant::now();
    let tasks: Vec<_> = (0..CONCURRENT_RUNS)
        .map(|i| {
            let (controller, mut spec) = (controller.clone(), single());
            spec.seed = i as u64;
            tokio::spawn(async move { timed_run(&controller, spec, false).await })
        })
        .collect();
    let mut steps = 0;
    for task in tasks {
        steps += task.await.map_err(BusBenchError::Task)??.1.steps;
    }
    Ok(BusRound {
        pingpong_per_s,
        concurrent_pingpong_per_s,
        lockstep_steps_per_s,
        recorded_lockstep_steps_per_s,
        recording_bytes_per_1000_steps,
        concurrent_steps_per_s: steps as f64 / started.elapsed().as_secs_f64(),
    })
}

/// `aic plant --pong` listening on `listen`, as `bench-plant` under `prefix`.
pub(super) fn pong_plant(
    aic_exe: &Path,
    prefix: &str,
    listen: &str,
) -> Result<BenchProcess, BusBenchError> {
    let args = ["plant", "--pong", "--id", "bench-plant", "--prefix", prefix];
    BenchProcess::spawn(
        aic_exe,
        &[&args[..], &["--listen", listen]].concat(),
        "starting the plant process",
    )
}

/// `aic bench --bus`: a plant process (`{aic_exe} plant --pong …`) on tcp
/// loopback and this process. Each of `repeats` rounds (at least one) is a
/// [`bus_round`], so that every ratio compares figures taken within seconds
/// of each other; the medians over the rounds are reported. Then one
/// real-time run, with the ping-pong paced on the same clock around it as
/// the floor of its misses. `progress` gets a line after each measurement.
pub async fn bench_bus(
    aic_exe: &Path,
    repeats: usize,
    mut progress: impl FnMut(&str),
) -> Result<BusBenchReport, BusBenchError> {
    let repeats = repeats.max(1);
    let port = free_port()?;
    let prefix = format!("bench-{}", std::process::id());
    let listen = format!("tcp/127.0.0.1:{port}");
    let _plant = pong_plant(aic_exe, &prefix, &listen)?;
    let session = open_session(&BusConfig::loopback(None, Some(listen.clone()))).await?;
    let keys = KeySpace::new(&prefix)?;
    let runs_dir = std::env::temp_dir().join(format!("aic-bench-bus-{}", std::process::id()));
    let controller = crate::wiring::start_controller(
        session.clone(),
        keys.clone(),
        "bench-controller",
        Some(runs_dir.clone()),
    )
    .await?
    .service;
    if controller
        .wait_for_plant(Duration::from_secs(10))
        .await?
        .is_empty()
    {
        return Err(BusBenchError::NoPlant);
    }

    let mut rounds = Vec::with_capacity(repeats);
    for round in 0..repeats {
        let r = bus_round(&session, &keys, &controller).await?;
        progress(&text::bus_round(round + 1, repeats, CONCURRENT_RUNS, &r));
        rounds.push(r);
    }
    let over_rounds =
        |figure: fn(&BusRound) -> f64| median(&mut rounds.iter().map(figure).collect::<Vec<_>>());

    // The same clock with nothing but the transport on it, the floor of the
    // run's misses, half just before the run and half just after: how often
    // this host wakes a thread late drifts from one minute to the next (it
    // is worst just after the heavy rounds above).
    let paced_stretch =
        || paced_pingpong(&session, &keys, Duration::from_millis(1), PACED_ROUND_TRIPS);
    let paced_before = paced_stretch().await?;
    let mut realtime = RunSpec::new("simo", 1.0, 1.0, 0);
    realtime.mode = Mode::Realtime;
    realtime.duration = Some(20.0);
    let rt = controller
        .start_run_with(realtime, None, false)
        .await?
        .wait()
        .await;
    let paced = paced_before.merge(paced_stretch().await?);
    let rt_stats = rt.plant_stats.unwrap_or_default();
    let realtime = RealtimeBench {
        dt_s: 0.001,
        steps: rt.steps,
        outcome: rt.outcome,
        deadline_misses: rt_stats.deadline_misses,
        miss_ratio: rt_stats.deadline_misses as f64 / rt.steps.max(1) as f64,
        latency_p50_us: rt_stats.latency_p50_us,
        latency_p99_us: rt_stats.latency_p99_us,
        pingpong_late: paced.late,
        pingpong_late_ratio: paced.late as f64 / paced.round_trips().max(1) as f64,
        pingpong_p50_us: paced.percentile_us(0.5),
        pingpong_p99_us: paced.percentile_us(0.99),
    };
    for line in text::bus_realtime(&realtime, paced.round_trips()) {
        progress(&line);
    }
    let _ = std::fs::remove_dir_all(&runs_dir);
    Ok(BusBenchReport {
        bus: BusBench {
            repeats,
            lockstep_steps_per_s: over_rounds(|r| r.lockstep_steps_per_s),
            pingpong_per_s: over_rounds(|r| r.pingpong_per_s),
            lockstep_over_pingpong: over_rounds(|r| r.lockstep_steps_per_s / r.pingpong_per_s),
            concurrent_runs: CONCURRENT_RUNS,
            concurrent_steps_per_s: over_rounds(|r| r.concurrent_steps_per_s),
            concurrent_over_single: over_rounds(|r| {
                r.concurrent_steps_per_s / r.lockstep_steps_per_s
            }),
            pingpong_concurrent_per_s: over_rounds(|r| r.concurrent_pingpong_per_s),
            pingpong_concurrent_over_single: over_rounds(|r| {
                r.concurrent_pingpong_per_s / r.pingpong_per_s
            }),
            recorded_lockstep_steps_per_s: over_rounds(|r| r.recorded_lockstep_steps_per_s),
            recorded_over_plain_time: over_rounds(|r| {
                r.lockstep_steps_per_s / r.recorded_lockstep_steps_per_s
            }),
            recording_bytes_per_1000_steps: over_rounds(|r| r.recording_bytes_per_1000_steps),
            realtime,
        },
    })
}

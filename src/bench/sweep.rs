//! `aic bench --sweep`: how fast a sweep runs over the bus, against how fast
//! the same grid runs without one, and what bounds it (issue 12, item 5).
//!
//! Each sweep round runs the grid (by default the paper's: SIMO and MIMO ×
//! five dropout pairs × seeds 0–4, 50 lockstep runs, unrecorded) first in this
//! process ([`InProcess`], `aic table`'s executor, on every core: the bound
//! without a bus), then over the bus with 1, 2 and 4 plant processes — `aic
//! plant` children of the `aic` binary, each its own process, listening on
//! tcp loopback, and this process's peer session connected to each of them,
//! with an in-process controller service driving the grid through the sweep
//! machinery of `POST /sweeps` ([`Sweep::run`] over [`OverTheBus`]). Each
//! setup is fresh (its own processes, session and key prefix) and gone before
//! the next starts.
//!
//! Over the bus the sweep runs [`BENCH_CONCURRENT`] runs at once, and each
//! plant process takes an even share of them (`aic plant --capacity`), so
//! that every plant is busy whatever their number: with capacities, the
//! controller's least-loaded choice cannot pile runs on one plant when
//! several start at the same instant.
//!
//! Around each bus sweep the CPU time (user + system) of every plant process
//! and of this process (the controller service, zenoh, the sweep's threads)
//! is read from `/proc` ([`crate::bench::cpu`]), with the busiest thread of
//! each side: that says whether the cores are full, and which process or
//! thread is the bound.
//!
//! Then one lockstep run (SIMO at (0.8, 0.7), 5 s) through a zenoh router —
//! an `aic router` child, the plant an `aic plant --mode client` child, this
//! process's controller a client too — against the same run between two
//! peers linked directly, alternating over `repeats` rounds.
//!
//! Every ratio is taken within a round (figures measured minutes apart on a
//! shared machine are not compared), then its median over the rounds is
//! reported in a [`SweepBenchReport`].

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::Session;

use super::bus::{free_port, pong_plant, timed_run, BenchProcess, BusBenchError};
use super::cpu::{CpuDelta, CpuSample, MachineSample, USER_HZ};
use super::median;
use crate::bus::bench::pingpong_per_s;
use crate::bus::controller::ControllerService;
use crate::bus::keys::KeySpace;
use crate::bus::session::BusConfig;
use crate::report::{text, SweepBench, SweepBenchReport, SweepProfile, SweepTargets, ThreadLoad};
use crate::scenario::RunSpec;
use crate::sweep::{Executor, InProcess, OverTheBus, Sweep, SweepSpec, Sweeps, MAX_CONCURRENT};

/// The plant process counts of `aic bench --sweep`.
pub const PAPER_PLANTS: [usize; 3] = [1, 2, 4];

/// Runs at once over the bus in `aic bench --sweep`: two per plant process
/// with four plants, so that each plant still has a run to step while the
/// other waits for its command, and half of [`MAX_CONCURRENT`].
pub const BENCH_CONCURRENT: usize = 8;

/// The targets of issue 12: through a router at least this fraction of the
/// peer-to-peer speed of one lockstep run…
pub const TARGET_ROUTER_OVER_DIRECT: f64 = 0.6;
/// …and the sweep with two plant processes at least this many times as fast
/// as with one.
pub const TARGET_TWO_PLANTS_OVER_ONE: f64 = 1.2;

/// How long the bench waits for its processes to come up.
const STARTUP: Duration = Duration::from_secs(30);

/// What `aic bench --sweep` measures; [`Self::paper`] is what the command runs.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepBenchOptions {
    /// Plant process counts, each ≥ 1; `over_one` divides by the first.
    pub plants: Vec<usize>,
    /// The grid, with the runs at once over the bus in its `max_concurrent`
    /// (its `record` and `plants` are ignored: the bench's runs are
    /// unrecorded, on its own plants).
    pub grid: SweepSpec,
    /// Rounds of the sweeps (the in-process one and one per plant count); at least one.
    pub sweep_rounds: usize,
    /// Rounds of the router-against-peer-to-peer comparison; at least one.
    pub repeats: usize,
    /// Seconds of the lockstep run of that comparison (SIMO at (0.8, 0.7)).
    pub lockstep_duration_s: f64,
}

impl SweepBenchOptions {
    /// The paper's grid (`SweepSpec::paper(5, 0)`, [`BENCH_CONCURRENT`] at
    /// once) with [`PAPER_PLANTS`], one sweep round, and `repeats` rounds of a
    /// 5 s lockstep run through the router and peer to peer.
    pub fn paper(repeats: usize) -> Self {
        let mut grid = SweepSpec::paper(5, 0);
        grid.max_concurrent = BENCH_CONCURRENT;
        Self {
            plants: PAPER_PLANTS.to_vec(),
            grid,
            sweep_rounds: 1,
            repeats,
            lockstep_duration_s: 5.0,
        }
    }
}

/// One sweep over the bus (or in process): how long it took and what CPU
/// each side spent.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepMeasure {
    pub wall_s: f64,
    /// This process: the controller service and the sweep's threads (in
    /// process: the runs themselves). `None` without `/proc`.
    pub controller_cpu: Option<CpuDelta>,
    /// Every plant process together; `None` in process or without `/proc`.
    pub plant_cpu: Option<CpuDelta>,
    /// The share of all the machine's core time that anyone used meanwhile
    /// (this bench, other processes, a hypervisor's steal); `None` without `/proc`.
    pub machine_busy: Option<f64>,
}

/// One round of sweeps: the grid in process, then with each plant count.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRound {
    pub in_process: SweepMeasure,
    /// In the order of [`SweepBenchOptions::plants`].
    pub over_bus: Vec<SweepMeasure>,
}

/// One round of the router comparison: steps/s of the same run both ways.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouterRound {
    pub router_steps_per_s: f64,
    pub direct_steps_per_s: f64,
    /// Bare zenoh round trips per second between the same two processes,
    /// through the router and directly: the transport's own ratio, the
    /// bound of the runs'.
    pub router_pingpong_per_s: f64,
    pub direct_pingpong_per_s: f64,
}

/// `values[i] / values[0]`: each figure over the first.
pub fn over_first(values: &[f64]) -> Vec<f64> {
    let first = values.first().copied().unwrap_or(f64::NAN);
    values.iter().map(|v| v / first).collect()
}

/// `Some` when finite (the median of no samples is NaN).
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The median over `rounds` of one figure per plant count.
fn per_count(
    rounds: &[SweepRound],
    counts: usize,
    figure: impl Fn(&SweepRound, usize) -> f64,
) -> Vec<f64> {
    (0..counts)
        .map(|i| median(&mut rounds.iter().map(|r| figure(r, i)).collect::<Vec<_>>()))
        .collect()
}

/// The report of the rounds: `runs` runs of `steps` steps in all per sweep,
/// `plants` the plant counts, `in_process_threads` the threads of the
/// in-process sweep, `cores` the machine's. Each figure is its median over
/// the rounds; each ratio is taken within a round, then its median. Give at
/// least one round of each, or the medians are NaN.
#[allow(clippy::too_many_arguments)]
pub fn summarise(
    sweeps: &[SweepRound],
    routers: &[RouterRound],
    plants: &[usize],
    runs: usize,
    steps: u64,
    max_concurrent: usize,
    in_process_threads: usize,
    cores: usize,
    lockstep_steps: u64,
) -> SweepBench {
    // Every round measures every count; any excess is left out rather than indexed past.
    let n = sweeps
        .iter()
        .map(|r| r.over_bus.len())
        .fold(plants.len(), usize::min);
    let plants = &plants[..n];
    let runs_f = runs as f64;
    let rate = |m: &SweepMeasure| runs_f / m.wall_s;
    let over_one_rounds: Vec<Vec<f64>> = sweeps
        .iter()
        .map(|r| over_first(&r.over_bus.iter().map(rate).collect::<Vec<_>>()))
        .collect();
    let over_one = (0..n)
        .map(|i| median(&mut over_one_rounds.iter().map(|r| r[i]).collect::<Vec<_>>()))
        .collect();
    let profile = sweeps
        .iter()
        .all(|r| {
            r.over_bus.iter().all(|m| {
                m.controller_cpu.is_some() && m.plant_cpu.is_some() && m.machine_busy.is_some()
            })
        })
        .then(|| {
            type Side = fn(&SweepMeasure) -> &Option<CpuDelta>;
            fn controller(m: &SweepMeasure) -> &Option<CpuDelta> {
                &m.controller_cpu
            }
            fn plant(m: &SweepMeasure) -> &Option<CpuDelta> {
                &m.plant_cpu
            }
            let cpu = |m: &SweepMeasure, side: Side| {
                side(m).as_ref().map_or(0.0, |d| d.process.total_s())
            };
            let sys =
                |m: &SweepMeasure, side: Side| side(m).as_ref().map_or(0.0, |d| d.process.sys_s);
            // The busiest thread of the last round: a name has no median.
            let busiest = |side: Side| -> Vec<Option<ThreadLoad>> {
                (0..n)
                    .map(|i| {
                        let m = &sweeps.last()?.over_bus[i];
                        let (name, cpu_s) = side(m).as_ref()?.busiest_thread.clone()?;
                        Some(ThreadLoad {
                            name,
                            cpu_s,
                            busy: cpu_s / m.wall_s,
                        })
                    })
                    .collect()
            };
            let in_process_cpu_s_per_run = median(
                &mut sweeps
                    .iter()
                    .filter_map(|r| r.in_process.controller_cpu.as_ref())
                    .map(|d| d.process.total_s() / runs_f)
                    .collect::<Vec<_>>(),
            );
            SweepProfile {
                plant_cpu_s: per_count(sweeps, n, |r, i| cpu(&r.over_bus[i], plant)),
                plant_sys_s: per_count(sweeps, n, |r, i| sys(&r.over_bus[i], plant)),
                controller_cpu_s: per_count(sweeps, n, |r, i| cpu(&r.over_bus[i], controller)),
                controller_sys_s: per_count(sweeps, n, |r, i| sys(&r.over_bus[i], controller)),
                cpu_s_per_run: per_count(sweeps, n, |r, i| {
                    let m = &r.over_bus[i];
                    (cpu(m, plant) + cpu(m, controller)) / runs_f
                }),
                cpu_bound_runs_per_s: per_count(sweeps, n, |r, i| {
                    let m = &r.over_bus[i];
                    // At least one tick, the resolution of `/proc`.
                    let cpu_s = (cpu(m, plant) + cpu(m, controller)).max(1.0 / USER_HZ);
                    cores as f64 * runs_f / cpu_s
                }),
                cpu_utilisation: per_count(sweeps, n, |r, i| {
                    let m = &r.over_bus[i];
                    (cpu(m, plant) + cpu(m, controller)) / (m.wall_s * cores as f64)
                }),
                in_process_cpu_s_per_run: finite(in_process_cpu_s_per_run),
                machine_busy: per_count(sweeps, n, |r, i| {
                    r.over_bus[i].machine_busy.unwrap_or(0.0)
                }),
                in_process_machine_busy: finite(median(
                    &mut sweeps
                        .iter()
                        .filter_map(|r| r.in_process.machine_busy)
                        .collect::<Vec<_>>(),
                )),
                controller_busiest: busiest(controller),
                plant_busiest: busiest(plant),
            }
        });
    let over_rounds = |figure: &dyn Fn(&RouterRound) -> f64| {
        median(&mut routers.iter().map(figure).collect::<Vec<_>>())
    };
    SweepBench {
        cores,
        runs,
        steps,
        max_concurrent,
        plant_capacity: plants.iter().map(|&p| max_concurrent.div_ceil(p)).collect(),
        sweep_rounds: sweeps.len(),
        plants: plants.to_vec(),
        runs_per_s: per_count(sweeps, n, |r, i| rate(&r.over_bus[i])),
        steps_per_s: per_count(sweeps, n, |r, i| steps as f64 / r.over_bus[i].wall_s),
        over_one,
        over_in_process: per_count(sweeps, n, |r, i| r.in_process.wall_s / r.over_bus[i].wall_s),
        wall_s: per_count(sweeps, n, |r, i| r.over_bus[i].wall_s),
        in_process_runs_per_s: median(
            &mut sweeps
                .iter()
                .map(|r| rate(&r.in_process))
                .collect::<Vec<_>>(),
        ),
        in_process_threads,
        profile,
        repeats: routers.len(),
        lockstep_steps,
        router_steps_per_s: over_rounds(&|r| r.router_steps_per_s),
        direct_steps_per_s: over_rounds(&|r| r.direct_steps_per_s),
        router_over_direct: over_rounds(&|r| r.router_steps_per_s / r.direct_steps_per_s),
        pingpong_router_over_direct: over_rounds(&|r| {
            r.router_pingpong_per_s / r.direct_pingpong_per_s
        }),
        router_over_direct_of_bound: over_rounds(&|r| {
            (r.router_steps_per_s / r.direct_steps_per_s)
                / (r.router_pingpong_per_s / r.direct_pingpong_per_s)
        }),
        targets: SweepTargets {
            router_over_direct: TARGET_ROUTER_OVER_DIRECT,
            two_plants_over_one: TARGET_TWO_PLANTS_OVER_ONE,
        },
    }
}

/// Runs the grid of `sweep` through `executor` on a blocking thread; the
/// wall time, and the first reason when a run did not finish.
async fn timed_sweep(
    sweep: Arc<Sweep>,
    specs: Vec<RunSpec>,
    executor: impl Executor + Send + 'static,
    setup: String,
) -> Result<f64, BusBenchError> {
    let started = Instant::now();
    let view = tokio::task::spawn_blocking(move || {
        sweep.run(&specs, &executor);
        sweep.view()
    })
    .await?;
    let wall_s = started.elapsed().as_secs_f64();
    if view.failed > 0 || view.done != view.total {
        let reason = view
            .runs
            .iter()
            .find(|r| r.state != crate::run::Phase::FINISHED)
            .map_or_else(String::new, |r| {
                format!(
                    "{} γ̄_s={} γ̄_c={} seed={}: {} {}",
                    r.scenario,
                    r.gamma_s,
                    r.gamma_c,
                    r.seed,
                    r.state,
                    r.reason.as_deref().unwrap_or("")
                )
            });
        return Err(BusBenchError::SweepFailed {
            setup,
            failed: view.failed.max(view.total - view.done),
            total: view.total,
            reason,
        });
    }
    Ok(wall_s)
}

/// The grid in this process on `threads` threads.
async fn in_process_sweep(grid: &SweepSpec, threads: usize) -> Result<SweepMeasure, BusBenchError> {
    let mut grid = grid.clone();
    grid.max_concurrent = threads.clamp(1, MAX_CONCURRENT);
    let (sweep, specs) = Sweeps::default().create(grid, Vec::new())?;
    let (before, machine_before) = (CpuSample::of_self(), MachineSample::now());
    let wall_s = timed_sweep(sweep, specs, InProcess, "in process".into()).await?;
    let (after, machine_after) = (CpuSample::of_self(), MachineSample::now());
    Ok(SweepMeasure {
        wall_s,
        // The runs' threads come and go within the sweep: no thread alive
        // at both samples did its work.
        controller_cpu: before.zip(after).map(|(b, a)| CpuDelta {
            busiest_thread: None,
            ..a.since(&b)
        }),
        plant_cpu: None,
        machine_busy: machine_before
            .zip(machine_after)
            .map(|(b, a)| a.busy_since(&b)),
    })
}

/// Opens `config`'s session, giving up after [`STARTUP`] (a peer waits for
/// every endpoint it connects to, a client for its router, however long).
async fn open_session(config: &BusConfig) -> Result<Session, BusBenchError> {
    tokio::time::timeout(STARTUP, config.open())
        .await
        .map_err(|_| BusBenchError::SessionTimeout(STARTUP))?
        .map_err(BusBenchError::from)
}

/// A controller service on `session`, once it sees `plants` plant services.
async fn controller_seeing(
    session: &Session,
    keys: &KeySpace,
    plants: usize,
) -> Result<Arc<ControllerService>, BusBenchError> {
    let controller =
        crate::wiring::start_controller(session.clone(), keys.clone(), "bench-controller", None)
            .await?
            .service;
    let until = Instant::now() + STARTUP;
    loop {
        let alive = controller.alive_plants().await?.len();
        if alive >= plants {
            return Ok(controller);
        }
        if Instant::now() >= until {
            return Err(BusBenchError::MissingPlants {
                wanted: plants,
                alive,
                within: STARTUP,
            });
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// A key prefix of this bench's own.
fn prefix(what: &str) -> String {
    format!("bench-{what}-{}", std::process::id())
}

/// The grid over the bus with `count` plant processes, each listening on its
/// own loopback port and taking `capacity` runs at once; this process's peer
/// session connects to all of them.
async fn bus_sweep(
    aic_exe: &Path,
    grid: &SweepSpec,
    count: usize,
    round: usize,
) -> Result<SweepMeasure, BusBenchError> {
    let prefix = prefix(&format!("sweep{round}-{count}p"));
    let capacity = grid.max_concurrent.div_ceil(count).to_string();
    let mut plants = Vec::with_capacity(count);
    let mut ids = Vec::with_capacity(count);
    let mut endpoints = Vec::with_capacity(count);
    for i in 1..=count {
        let (id, listen) = (
            format!("bench-plant-{i}"),
            format!("tcp/127.0.0.1:{}", free_port()?),
        );
        plants.push(BenchProcess::spawn(
            aic_exe,
            &[
                "plant",
                "--id",
                &id,
                "--prefix",
                &prefix,
                "--listen",
                &listen,
                "--capacity",
                &capacity,
            ],
            "starting a plant process",
        )?);
        ids.push(id);
        endpoints.push(listen);
    }
    let config = BusConfig {
        connect: endpoints,
        ..BusConfig::default()
    };
    let session = open_session(&config).await?;
    let keys = KeySpace::new(&prefix)?;
    let controller = controller_seeing(&session, &keys, count).await?;
    let mut grid = grid.clone();
    (grid.record, grid.plants) = (false, ids.clone());
    let (sweep, specs) = Sweeps::default().create(grid, Vec::new())?;
    let executor = OverTheBus {
        runtime: tokio::runtime::Handle::current(),
        controller: controller.clone(),
        record: false,
        plants: ids,
    };
    let pids: Vec<u32> = plants.iter().map(BenchProcess::pid).collect();
    let sample = || {
        let plants: Option<Vec<CpuSample>> = pids.iter().map(|&p| CpuSample::of(p)).collect();
        (CpuSample::of_self(), plants, MachineSample::now())
    };
    let (self_before, plants_before, machine_before) = sample();
    let setup = format!("{count} plant process(es)");
    let wall_s = timed_sweep(sweep, specs, executor, setup).await;
    let (self_after, plants_after, machine_after) = sample();
    drop(controller);
    let _ = session.close().await;
    drop(plants);
    let plant_cpu = plants_before.zip(plants_after).map(|(before, after)| {
        let deltas: Vec<CpuDelta> = after.iter().zip(&before).map(|(a, b)| a.since(b)).collect();
        CpuDelta::combine(&deltas)
    });
    Ok(SweepMeasure {
        wall_s: wall_s?,
        controller_cpu: self_before.zip(self_after).map(|(b, a)| a.since(&b)),
        plant_cpu,
        machine_busy: machine_before
            .zip(machine_after)
            .map(|(b, a)| a.busy_since(&b)),
    })
}

/// The run of the router comparison, as `aic bench --bus` times one run.
fn lockstep_spec(duration_s: f64) -> RunSpec {
    let mut spec = RunSpec::new("simo", 0.8, 0.7, 0);
    spec.duration = Some(duration_s);
    spec
}

/// A plant process and a controller service on this process's session that sees it.
struct Setup {
    _processes: Vec<BenchProcess>,
    session: Session,
    keys: KeySpace,
    controller: Arc<ControllerService>,
}

impl Setup {
    /// Peer to peer: the plant listens, this process connects to it.
    async fn direct(aic_exe: &Path) -> Result<Self, BusBenchError> {
        let prefix = prefix("direct");
        let listen = format!("tcp/127.0.0.1:{}", free_port()?);
        let plant = pong_plant(aic_exe, &prefix, &listen)?;
        let session = open_session(&BusConfig::loopback(None, Some(listen))).await?;
        let keys = KeySpace::new(&prefix)?;
        let controller = controller_seeing(&session, &keys, 1).await?;
        Ok(Self {
            _processes: vec![plant],
            session,
            keys,
            controller,
        })
    }

    /// Through a router: `aic router`, the plant and this process its clients.
    async fn routed(aic_exe: &Path) -> Result<Self, BusBenchError> {
        let prefix = prefix("routed");
        let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
        let router = BenchProcess::spawn(
            aic_exe,
            &["router", "--listen", &endpoint],
            "starting the router process",
        )?;
        let plant = BenchProcess::spawn(
            aic_exe,
            &[
                "plant",
                "--pong",
                "--mode",
                "client",
                "--connect",
                &endpoint,
                "--id",
                "bench-plant",
                "--prefix",
                &prefix,
            ],
            "starting the plant process",
        )?;
        let session = open_session(&BusConfig::client(endpoint)).await?;
        let keys = KeySpace::new(&prefix)?;
        let controller = controller_seeing(&session, &keys, 1).await?;
        Ok(Self {
            _processes: vec![plant, router],
            session,
            keys,
            controller,
        })
    }

    async fn steps_per_s(&self, duration_s: f64) -> Result<f64, BusBenchError> {
        let spec = lockstep_spec(duration_s);
        Ok(timed_run(&self.controller, spec, false).await?.0)
    }

    /// Bare zenoh round trips with the plant process (`--pong`), as many as
    /// the run has steps.
    async fn pingpong_per_s(&self, round_trips: usize) -> Result<f64, BusBenchError> {
        Ok(pingpong_per_s(&self.session, &self.keys, round_trips).await?)
    }

    async fn close(self) {
        let _ = self.session.close().await;
    }
}

/// `aic bench --sweep` with `options` (see the module doc), against the
/// `aic` binary at `aic_exe`. `progress` gets a line after each measurement.
pub async fn bench_sweep(
    aic_exe: &Path,
    options: &SweepBenchOptions,
    mut progress: impl FnMut(&str),
) -> Result<SweepBenchReport, BusBenchError> {
    let plants = &options.plants;
    if plants.is_empty() || plants.contains(&0) {
        return Err(BusBenchError::PlantCounts(format!(
            "give at least one, each at least 1; got {plants:?}"
        )));
    }
    let specs = options.grid.run_specs()?;
    let runs = specs.len();
    // Every spec resolved in `run_specs`.
    let steps: u64 = specs
        .iter()
        .map(|s| s.resolve().map_or(0, |r| r.steps as u64))
        .sum();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let max_concurrent = options.grid.max_concurrent;

    let mut sweeps = Vec::with_capacity(options.sweep_rounds.max(1));
    for round in 1..=options.sweep_rounds.max(1) {
        let in_process = in_process_sweep(&options.grid, cores).await?;
        progress(&text::sweep_measure(
            round,
            "in process",
            runs,
            &in_process,
            cores,
        ));
        let mut over_bus = Vec::with_capacity(plants.len());
        for &count in plants {
            let m = bus_sweep(aic_exe, &options.grid, count, round).await?;
            let label = format!("{count} plant process(es)");
            progress(&text::sweep_measure(round, &label, runs, &m, cores));
            over_bus.push(m);
        }
        sweeps.push(SweepRound {
            in_process,
            over_bus,
        });
    }

    let direct = Setup::direct(aic_exe).await?;
    let routed = Setup::routed(aic_exe).await?;
    // The first run of each pays for declaring keys and warming caches.
    let warm_up = options.lockstep_duration_s.min(1.0);
    direct.steps_per_s(warm_up).await?;
    routed.steps_per_s(warm_up).await?;
    let repeats = options.repeats.max(1);
    let mut routers = Vec::with_capacity(repeats);
    for round in 0..repeats {
        // Alternating which goes first, so that neither always follows the other.
        let duration = options.lockstep_duration_s;
        let round_trips = lockstep_spec(duration).resolve().map_or(1000, |r| r.steps);
        let (router_steps_per_s, direct_steps_per_s) = if round % 2 == 0 {
            let d = direct.steps_per_s(duration).await?;
            (routed.steps_per_s(duration).await?, d)
        } else {
            let r = routed.steps_per_s(duration).await?;
            (r, direct.steps_per_s(duration).await?)
        };
        let (router_pingpong_per_s, direct_pingpong_per_s) = if round % 2 == 0 {
            let d = direct.pingpong_per_s(round_trips).await?;
            (routed.pingpong_per_s(round_trips).await?, d)
        } else {
            let r = routed.pingpong_per_s(round_trips).await?;
            (r, direct.pingpong_per_s(round_trips).await?)
        };
        let r = RouterRound {
            router_steps_per_s,
            direct_steps_per_s,
            router_pingpong_per_s,
            direct_pingpong_per_s,
        };
        progress(&text::router_round(round + 1, repeats, &r));
        routers.push(r);
    }
    direct.close().await;
    routed.close().await;
    let lockstep_steps = lockstep_spec(options.lockstep_duration_s)
        .resolve()
        .map_or(0, |r| r.steps as u64);
    Ok(SweepBenchReport {
        sweep: summarise(
            &sweeps,
            &routers,
            plants,
            runs,
            steps,
            max_concurrent,
            cores.clamp(1, MAX_CONCURRENT),
            cores,
            lockstep_steps,
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::cpu::CpuTime;

    fn measure(wall_s: f64, controller_s: f64, plant_s: f64) -> SweepMeasure {
        let delta = |total: f64, thread: &str| CpuDelta {
            process: CpuTime {
                user_s: 0.75 * total,
                sys_s: 0.25 * total,
            },
            busiest_thread: Some((thread.into(), 0.5 * total)),
        };
        SweepMeasure {
            wall_s,
            controller_cpu: Some(delta(controller_s, "rx-0")),
            plant_cpu: Some(delta(plant_s, "tokio")),
            machine_busy: Some(0.125 * wall_s),
        }
    }

    #[test]
    fn ratios_are_over_the_first() {
        assert_eq!(over_first(&[2.0, 3.0, 5.0]), [1.0, 1.5, 2.5]);
        assert!(over_first(&[]).is_empty());
    }

    /// Three sweep rounds and three router rounds, every figure worked out by hand.
    #[test]
    fn the_summary_takes_ratios_within_rounds_then_medians() {
        // 10 runs of 1000 steps; plant counts 1 and 2.
        let sweeps = [
            SweepRound {
                in_process: measure(1.0, 2.0, 0.0),
                // 1 plant: 10 s (1 run/s); 2 plants: 5 s (2 runs/s): 2×.
                over_bus: vec![measure(10.0, 8.0, 4.0), measure(5.0, 6.0, 4.0)],
            },
            SweepRound {
                in_process: measure(2.0, 2.0, 0.0),
                // 0.5 and 2/3 runs/s: 4/3×.
                over_bus: vec![measure(20.0, 10.0, 6.0), measure(15.0, 8.0, 8.0)],
            },
            SweepRound {
                in_process: measure(4.0, 4.0, 0.0),
                // 1.25 and 1.25 runs/s: 1×.
                over_bus: vec![measure(8.0, 12.0, 2.0), measure(8.0, 9.0, 7.0)],
            },
        ];
        let routers = [
            // Bare zenoh: 0.75, 0.5 and 0.9 through the router.
            RouterRound {
                router_steps_per_s: 600.0,
                direct_steps_per_s: 1000.0,
                router_pingpong_per_s: 3000.0,
                direct_pingpong_per_s: 4000.0,
            },
            RouterRound {
                router_steps_per_s: 400.0,
                direct_steps_per_s: 500.0,
                router_pingpong_per_s: 1000.0,
                direct_pingpong_per_s: 2000.0,
            },
            RouterRound {
                router_steps_per_s: 900.0,
                direct_steps_per_s: 1000.0,
                router_pingpong_per_s: 4500.0,
                direct_pingpong_per_s: 5000.0,
            },
        ];
        let s = summarise(&sweeps, &routers, &[1, 2], 10, 10_000, 8, 2, 2, 5000);
        assert_eq!(s.plants, [1, 2]);
        assert_eq!(s.plant_capacity, [8, 4]);
        assert_eq!(
            (s.runs, s.steps, s.sweep_rounds, s.repeats),
            (10, 10_000, 3, 3)
        );
        // Medians of {1, 0.5, 1.25} and {2, 2/3, 1.25} runs/s.
        assert_eq!(s.runs_per_s, [1.0, 1.25]);
        assert_eq!(s.steps_per_s, [1000.0, 1250.0]);
        assert_eq!(s.wall_s, [10.0, 8.0]);
        // Within each round 2, 4/3, 1: the median is 4/3, not 1.25 / 1.
        assert_eq!(s.over_one[0], 1.0);
        assert!((s.over_one[1] - 4.0 / 3.0).abs() < 1e-12);
        // In-process walls over the bus walls: {0.1, 0.1, 0.5} and {0.2, 2/15, 0.5}.
        assert_eq!(s.over_in_process[0], 0.1);
        assert!((s.over_in_process[1] - 0.2).abs() < 1e-12);
        // Medians of 10, 5 and 2.5 runs/s.
        assert_eq!(s.in_process_runs_per_s, 5.0);
        // Router: ratios 0.6, 0.8, 0.9; steps/s medians 600 and 1000.
        assert_eq!(s.router_over_direct, 0.8);
        assert_eq!(
            (s.router_steps_per_s, s.direct_steps_per_s),
            (600.0, 1000.0)
        );
        assert_eq!(s.targets.router_over_direct, TARGET_ROUTER_OVER_DIRECT);
        // Bare zenoh medians of {0.75, 0.5, 0.9}; of the bound {0.8, 1.6, 1}.
        assert_eq!(s.pingpong_router_over_direct, 0.75);
        assert!((s.router_over_direct_of_bound - 1.0).abs() < 1e-12);

        let p = s.profile.expect("every measure has CPU figures");
        assert_eq!(p.plant_cpu_s, [4.0, 7.0]);
        assert_eq!(p.plant_sys_s, [1.0, 1.75]);
        assert_eq!(p.controller_cpu_s, [10.0, 8.0]);
        assert_eq!(p.controller_sys_s, [2.5, 2.0]);
        // (controller + plant) / runs: {1.2, 1.6, 1.4} and {1.0, 1.6, 1.6}.
        assert!((p.cpu_s_per_run[0] - 1.4).abs() < 1e-12);
        assert!((p.cpu_s_per_run[1] - 1.6).abs() < 1e-12);
        // 2 cores over those: {5/3, 1.25, 10/7} and {2, 1.25, 1.25}.
        assert!((p.cpu_bound_runs_per_s[0] - 10.0 / 7.0).abs() < 1e-12);
        assert!((p.cpu_bound_runs_per_s[1] - 1.25).abs() < 1e-12);
        // Over wall × 2 cores: {0.6, 0.4, 0.875} and {1.0, 16/30, 1.0}.
        assert!((p.cpu_utilisation[0] - 0.6).abs() < 1e-12);
        assert!((p.cpu_utilisation[1] - 1.0).abs() < 1e-12);
        // 2, 2 and 4 CPU seconds over 10 runs.
        assert!((p.in_process_cpu_s_per_run.unwrap() - 0.2).abs() < 1e-12);
        // An eighth of the wall times: {1.25, 2.5, 1} and {0.625, 1.875, 1}; in process {0.125, 0.25, 0.5}.
        assert_eq!(p.machine_busy, [1.25, 1.0]);
        assert_eq!(p.in_process_machine_busy, Some(0.25));
        // The last round's: half of 12 s over 8 s, half of 7 s over 8 s.
        let c = p.controller_busiest[0].as_ref().unwrap();
        assert_eq!((c.name.as_str(), c.cpu_s, c.busy), ("rx-0", 6.0, 0.75));
        let pl = p.plant_busiest[1].as_ref().unwrap();
        assert_eq!(
            (pl.name.as_str(), pl.cpu_s, pl.busy),
            ("tokio", 3.5, 0.4375)
        );

        // Without /proc there is no profile, and the rest is the same.
        let mut blind = sweeps.clone();
        blind[1].over_bus[0].plant_cpu = None;
        let s2 = summarise(&blind, &routers, &[1, 2], 10, 10_000, 8, 2, 2, 5000);
        assert!(s2.profile.is_none());
        assert_eq!(s2.runs_per_s, s.runs_per_s);
    }
}

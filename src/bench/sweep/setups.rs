//! The setups `aic bench --sweep` measures, each fresh and gone before the
//! next starts: the grid in this process, the grid over the bus with the
//! plant service on this process's session or in so many plant processes
//! (with the CPU each side spent and what each put on the bus and
//! received), and one plant process linked directly or through a router for
//! the router comparison.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::Session;

use crate::bench::bus::{
    free_port, open_session, pong_plant, timed_run, BenchProcess, BusBenchError, STARTUP,
};
use crate::bench::cpu::{CpuDelta, CpuSample, MachineSample};
use crate::bus::bench::pingpong_per_s;
use crate::bus::controller::ControllerService;
use crate::bus::keys::KeySpace;
use crate::bus::plant::{serve_plant, PlantOptions};
use crate::bus::session::BusConfig;
use crate::bus::traffic::TrafficCounts;
use crate::report::{CpuSpent, SweepMeasure, SweepTraffic};
use crate::scenario::RunSpec;
use crate::sweep::{Executor, InProcess, SweepSpec, MAX_CONCURRENT};
use crate::sweeps::{OverTheBus, Sweep, Sweeps};

/// What the report keeps of a CPU delta.
fn spent(d: CpuDelta) -> CpuSpent {
    CpuSpent {
        cpu_s: d.process.total_s(),
        sys_s: d.process.sys_s,
        busiest_thread: d.busiest_thread,
        switches: d.switches,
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
pub(super) async fn in_process_sweep(
    grid: &SweepSpec,
    threads: usize,
) -> Result<SweepMeasure, BusBenchError> {
    let mut grid = grid.clone();
    grid.max_concurrent = threads.clamp(1, MAX_CONCURRENT);
    let (sweep, specs) = Sweeps::default().create(grid, Vec::new())?;
    let (before, machine_before) = (CpuSample::of_self(), MachineSample::now());
    let wall_s = timed_sweep(sweep, specs, InProcess, "in process".into()).await?;
    let (after, machine_after) = (CpuSample::of_self(), MachineSample::now());
    Ok(SweepMeasure {
        wall_s,
        // The runs' threads come and go within the sweep: no thread alive
        // at both samples did its work, or its switching.
        controller_cpu: before.zip(after).map(|(b, a)| {
            spent(CpuDelta {
                busiest_thread: None,
                switches: None,
                ..a.since(&b)
            })
        }),
        plant_cpu: None,
        machine_busy: machine_before
            .zip(machine_after)
            .map(|(b, a)| a.busy_since(&b)),
        traffic: None,
    })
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
pub(super) async fn bus_sweep(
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
    let pids: Vec<u32> = plants.iter().map(BenchProcess::pid).collect();
    let setup = format!("{count} plant process(es)");
    let measured = match controller_seeing(&session, &keys, count).await {
        Ok(controller) => measured_sweep(&controller, grid, ids, &pids, setup).await,
        Err(e) => Err(e),
    };
    let _ = session.close().await;
    drop(plants);
    measured
}

/// How long the plant service of the one-process setup may take to stop
/// once its runs are done (it aborts any left).
const PLANT_STOP: Duration = Duration::from_secs(5);

/// The grid over the bus with the plant service on this process's own
/// session, as `aic up` runs it: plant and controller services share one
/// zenoh session and one runtime, and a frame goes from one to the other
/// without a socket.
pub(super) async fn one_process_sweep(
    grid: &SweepSpec,
    round: usize,
) -> Result<SweepMeasure, BusBenchError> {
    let prefix = prefix(&format!("sweep{round}-1process"));
    // On loopback only: zenoh's peer default listens on every interface,
    // and this session has nobody to talk to.
    let listen = format!("tcp/127.0.0.1:{}", free_port()?);
    let session = open_session(&BusConfig::loopback(Some(listen), None)).await?;
    let keys = KeySpace::new(&prefix)?;
    let id = "bench-plant-1".to_string();
    let options = PlantOptions {
        capacity: Some(grid.max_concurrent),
        ..PlantOptions::default()
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let mut plant = tokio::spawn(serve_plant(
        session.clone(),
        keys.clone(),
        id.clone(),
        options,
        Arc::default(),
        async move {
            let _ = stopped.await;
        },
    ));
    let measured = match controller_seeing(&session, &keys, 1).await {
        Ok(controller) => {
            measured_sweep(&controller, grid, vec![id], &[], "one process".into()).await
        }
        Err(e) => Err(e),
    };
    let _ = stop.send(());
    let ended = tokio::time::timeout(PLANT_STOP, &mut plant).await;
    if ended.is_err() {
        plant.abort();
    }
    let _ = session.close().await;
    let measure = measured?;
    match ended {
        Ok(served) => served?.map(|()| measure).map_err(BusBenchError::from),
        // Every run had ended; a service that is slow to stop costs no figure.
        Err(_) => Ok(measure),
    }
}

/// Both sides' traffic counts at an instant: the controller service's, and
/// the plant services' summed from their load replies (`None` when one does
/// not count).
async fn traffic_now(
    controller: &ControllerService,
    plants: &[String],
) -> Result<(TrafficCounts, Option<TrafficCounts>), BusBenchError> {
    let mut sum = Some(TrafficCounts::default());
    for plant in plants {
        let counted = controller.load(plant).await?.traffic;
        sum = sum.zip(counted).map(|(s, c)| s.plus(&c));
    }
    Ok((controller.counters.traffic.counts(), sum))
}

/// `grid` over the bus through `controller` on the plant services `plants`,
/// with the CPU of this process and of the plant processes `plant_pids`
/// (none: the plants are in this process) and both sides' traffic around it.
async fn measured_sweep(
    controller: &Arc<ControllerService>,
    grid: &SweepSpec,
    plants: Vec<String>,
    plant_pids: &[u32],
    setup: String,
) -> Result<SweepMeasure, BusBenchError> {
    let mut grid = grid.clone();
    (grid.record, grid.plants) = (false, plants.clone());
    let (sweep, specs) = Sweeps::default().create(grid, Vec::new())?;
    let executor = OverTheBus {
        runtime: tokio::runtime::Handle::current(),
        controller: controller.clone(),
        record: false,
        plants: plants.clone(),
    };
    let sample = || {
        let plants: Option<Vec<CpuSample>> = plant_pids.iter().map(|&p| CpuSample::of(p)).collect();
        (CpuSample::of_self(), plants, MachineSample::now())
    };
    // The load queries stay outside the CPU samples: no part of a step.
    let (controller_before, plants_before) = traffic_now(controller, &plants).await?;
    let (self_before, cpu_before, machine_before) = sample();
    let wall_s = timed_sweep(sweep, specs, executor, setup).await?;
    let (self_after, cpu_after, machine_after) = sample();
    let (controller_after, plants_after) = traffic_now(controller, &plants).await?;
    let plant_cpu = match plant_pids {
        [] => None,
        _ => cpu_before.zip(cpu_after).map(|(before, after)| {
            let deltas: Vec<CpuDelta> =
                after.iter().zip(&before).map(|(a, b)| a.since(b)).collect();
            spent(CpuDelta::combine(&deltas))
        }),
    };
    Ok(SweepMeasure {
        wall_s,
        controller_cpu: self_before.zip(self_after).map(|(b, a)| spent(a.since(&b))),
        plant_cpu,
        machine_busy: machine_before
            .zip(machine_after)
            .map(|(b, a)| a.busy_since(&b)),
        traffic: Some(SweepTraffic {
            controller: controller_after.since(&controller_before),
            plants: plants_before
                .zip(plants_after)
                .map(|(before, after)| after.since(&before)),
        }),
    })
}

/// The run of the router comparison, as `aic bench --bus` times one run.
pub(super) fn lockstep_spec(duration_s: f64) -> RunSpec {
    let mut spec = RunSpec::new("simo", 0.8, 0.7, 0);
    spec.duration = Some(duration_s);
    spec
}

/// A plant process and a controller service on this process's session that sees it.
pub(super) struct Setup {
    _processes: Vec<BenchProcess>,
    session: Session,
    keys: KeySpace,
    controller: Arc<ControllerService>,
}

impl Setup {
    /// Peer to peer: the plant listens, this process connects to it.
    pub(super) async fn direct(aic_exe: &Path) -> Result<Self, BusBenchError> {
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
    pub(super) async fn routed(aic_exe: &Path) -> Result<Self, BusBenchError> {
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

    pub(super) async fn steps_per_s(&self, duration_s: f64) -> Result<f64, BusBenchError> {
        let spec = lockstep_spec(duration_s);
        Ok(timed_run(&self.controller, spec, false).await?.0)
    }

    /// Bare zenoh round trips with the plant process (`--pong`), as many as
    /// the run has steps.
    pub(super) async fn pingpong_per_s(&self, round_trips: usize) -> Result<f64, BusBenchError> {
        Ok(pingpong_per_s(&self.session, &self.keys, round_trips).await?)
    }

    pub(super) async fn close(self) {
        let _ = self.session.close().await;
    }
}

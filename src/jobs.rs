//! The jobs behind `aic`'s commands that take more than one library call, so
//! that the binary is clap, dispatch and printing only (DESIGN §8): a run spec
//! read from a file, an in-process run with its CSV and recording, the plant
//! service with its bench pong, the REST API on an address, a batch of
//! spec files run over the bus, and a bare zenoh router. Each returns a typed result or a [`JobError`]
//! that names what failed, its cause as the error's source.

use std::future::Future;
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use zenoh::Session;

use crate::bus::controller::{ControllerService, StartError};
use crate::bus::plant::{serve_catalog, PlantCounters, PlantOptions};
use crate::bus::session::listen_endpoints;
use crate::bus::{BusConfig, BusError, BusMode, KeySpace};
use crate::model::PlantCatalog;
use crate::plants::Plant;
use crate::record::{RecordError, SimRecorder};
use crate::report::{BusRunReport, ControllerRunsReport, SimulateReport};
use crate::scenario::{ResolvedRun, RunSpec, SpecError};
use crate::sim::{simulate_plant, NoObserver, RunResult, SimError};
use crate::table::{Table, TableError};
use crate::wiring::ControllerStack;

#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("reading {}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("parsing the run spec {}", path.display())]
    ParseSpec {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("invalid run spec")]
    Spec(#[source] SpecError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("{what} the recording {}", path.display())]
    Record {
        what: &'static str,
        path: PathBuf,
        // Boxed: rerun's errors are large, and every job returns this type.
        source: Box<RecordError>,
    },
    #[error("writing {}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("binding the REST API to {addr}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("serving the REST API")]
    Serve(#[source] std::io::Error),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Start(#[from] StartError),
    #[error("no plant service appeared within {0} s")]
    NoPlant(f64),
    #[error("--threads must be ≥ 1")]
    NoThreads,
    #[error(transparent)]
    Table(#[from] TableError),
    #[error("the network table's grid")]
    Grid(#[source] crate::error::FieldError),
}

/// Resolves on Ctrl-C, the services' shutdown signal; at once if the signal
/// cannot be watched, so that a service never outlives its last way to stop.
pub async fn ctrl_c() {
    let _ = tokio::signal::ctrl_c().await;
}

/// Logs to stderr; `RUST_LOG` overrides `default` (zenoh's own logs stay at
/// warn). A second call keeps the first's.
pub fn init_logging(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("{default},zenoh=warn")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// `--threads`: all cores when `None`.
fn threads(requested: Option<usize>) -> Result<usize, JobError> {
    match requested {
        Some(0) => Err(JobError::NoThreads),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

/// `aic table`: [`run_table`](crate::table::run_table) on `threads` threads,
/// all cores when `None`.
pub fn run_table(
    reps: usize,
    first_seed: u64,
    threads: Option<usize>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Table, JobError> {
    let threads = self::threads(threads)?;
    Ok(crate::table::run_table(
        reps, first_seed, threads, progress,
    )?)
}

/// `aic network`: [`run_network`](crate::network::run_network) on `threads`
/// threads, all cores when `None`.
pub fn run_network(
    reps: usize,
    first_seed: u64,
    threads: Option<usize>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<crate::network::NetworkTable, JobError> {
    if reps == 0 {
        return Err(JobError::Table(TableError::NoReps));
    }
    let threads = self::threads(threads)?;
    crate::network::run_network(reps, first_seed, threads, progress).map_err(JobError::Grid)
}

/// Writes every file of `schemas/` into `out` (the bus messages and the run
/// spec, the REST API's OpenAPI document, and in `cli/` every `--json`
/// document of `aic`); returns their paths.
pub fn write_schemas(out: &Path) -> Result<Vec<PathBuf>, JobError> {
    let mut files = crate::bus::messages::schema_files();
    files.push(("openapi.json".into(), crate::api::openapi::document_text()));
    let cli = crate::report::schema_files().into_iter();
    files.extend(cli.map(|(name, text)| (format!("cli/{name}"), text)));
    let mut written = Vec::with_capacity(files.len());
    for (name, text) in files {
        let path = out.join(name);
        let dir = path.parent().unwrap_or(out);
        let write = std::fs::create_dir_all(dir).and_then(|()| std::fs::write(&path, text));
        write.map_err(|source| JobError::Write {
            path: path.clone(),
            source,
        })?;
        written.push(path);
    }
    Ok(written)
}

/// A [`RunSpec`] from a JSON file.
pub fn read_spec(path: &Path) -> Result<RunSpec, JobError> {
    let text = std::fs::read_to_string(path).map_err(|source| JobError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| JobError::ParseSpec {
        path: path.to_path_buf(),
        source,
    })
}

/// `aic simulate`: one in-process run, optionally recorded and written as CSV.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateJob {
    pub spec: RunSpec,
    /// A Rerun `.rrd` file to record the run into; its file stem is the run's id there.
    pub record: Option<PathBuf>,
    /// Every step's signals as CSV ([`crate::report::csv`]).
    pub csv: Option<PathBuf>,
}

/// What `aic simulate` prints.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateOutcome {
    pub report: SimulateReport,
}

/// Runs a job in process; its scenario is a preset or a model of the
/// unseen-plant suite (as `aic plant --models presets,suite` serves them).
pub fn run_simulate(job: &SimulateJob) -> Result<SimulateOutcome, JobError> {
    let catalog = PlantCatalog::presets().with_suite();
    let (run, plant) = catalog.resolve(&job.spec).map_err(JobError::Spec)?;
    let result = match &job.record {
        Some(path) => simulate_recorded(&run, plant.as_ref(), path)?,
        None => simulate_plant(&run, plant.as_ref(), &mut NoObserver)?,
    };
    if let Some(path) = &job.csv {
        write_csv(path, &result).map_err(|source| JobError::Write {
            path: path.clone(),
            source,
        })?;
    }
    Ok(SimulateOutcome {
        report: SimulateReport::new(&run, &result),
    })
}

fn simulate_recorded(
    run: &ResolvedRun,
    plant: &dyn Plant,
    path: &Path,
) -> Result<RunResult, JobError> {
    let record_error = |what| {
        move |source| JobError::Record {
            what,
            path: path.to_path_buf(),
            source: Box::new(source),
        }
    };
    let id = path
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy());
    let mut recorder = SimRecorder::new(path, run, &id).map_err(record_error("starting"))?;
    let result = simulate_plant(run, plant, &mut recorder)?;
    recorder.finish(&result).map_err(record_error("writing"))?;
    Ok(result)
}

fn write_csv(path: &Path, result: &RunResult) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    crate::report::csv::write_trajectory(&mut w, &result.trajectory)?;
    w.flush()
}

/// `aic plant`: the plant service until `shutdown`, with `pong` also the
/// answers to `aic bench --bus`'s pings; logs its counters when it stops.
pub async fn run_plant(
    session: Session,
    keys: KeySpace,
    id: String,
    catalog: Arc<PlantCatalog>,
    options: PlantOptions,
    pong: bool,
    shutdown: impl Future<Output = ()>,
) -> Result<(), JobError> {
    let counters = Arc::new(PlantCounters::default());
    if pong {
        // For as long as the process lives: the bench kills it when done.
        let pongs =
            crate::bus::bench::serve_pong(session.clone(), keys.clone(), std::future::pending());
        tokio::spawn(pongs);
    }
    serve_catalog(
        session,
        keys,
        id,
        catalog,
        options,
        counters.clone(),
        shutdown,
    )
    .await?;
    tracing::info!(
        bad_payloads = counters.bad_payloads.load(Ordering::Relaxed),
        "plant counters"
    );
    Ok(())
}

/// Hosts the REST API on `addr` until `shutdown`; `on_listening` gets the
/// bound address (port 0 picks a free one).
pub async fn serve_rest(
    addr: SocketAddr,
    controller: &ControllerStack,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_listening: impl FnOnce(SocketAddr),
) -> Result<(), JobError> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| JobError::Bind { addr, source })?;
    let local = listener.local_addr().map_err(JobError::Serve)?;
    tracing::info!(
        controller = controller.service.id(),
        "REST API on http://{local}"
    );
    on_listening(local);
    let state = crate::api::AppState::new(controller);
    // Sweeps a restart cut short go on where they were.
    crate::api::sweeps::resume_sweeps(&state);
    crate::api::serve(listener, state, shutdown)
        .await
        .map_err(JobError::Serve)
}

/// `aic controller` without `--run`: the service until `shutdown`, with the
/// REST API when `http` is given.
pub async fn serve_controller(
    controller: &ControllerStack,
    http: Option<SocketAddr>,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_listening: impl FnOnce(SocketAddr),
) -> Result<(), JobError> {
    match http {
        Some(addr) => serve_rest(addr, controller, shutdown, on_listening).await,
        None => {
            tracing::info!(
                controller = controller.service.id(),
                "controller service up (no REST: --http)"
            );
            shutdown.await;
            Ok(())
        }
    }
}

/// `aic controller --run …`: waits up to `wait_plant` for a plant service,
/// then runs every spec file at once (as a sweep's runs are) and waits for each.
pub async fn run_spec_files(
    controller: &Arc<ControllerService>,
    spec_files: &[PathBuf],
    wait_plant: Duration,
) -> Result<ControllerRunsReport, JobError> {
    if controller.wait_for_plant(wait_plant).await?.is_empty() {
        return Err(JobError::NoPlant(wait_plant.as_secs_f64()));
    }
    let specs = spec_files
        .iter()
        .map(|p| read_spec(p))
        .collect::<Result<Vec<_>, _>>()?;
    let mut handles = Vec::with_capacity(specs.len());
    for spec in &specs {
        handles.push(controller.start_run(spec.clone(), None).await?);
    }
    let mut runs = Vec::with_capacity(specs.len());
    for (spec, handle) in specs.iter().zip(handles) {
        runs.push(BusRunReport::new(spec, &handle.wait().await));
    }
    Ok(ControllerRunsReport { runs })
}

/// `aic router`: a zenoh router (zenoh's own router mode, what `zenohd` runs)
/// with nothing else on it, until `shutdown`; then its session is closed, so
/// that the sessions connected to it see it leave at once. `config`'s mode is
/// ignored; it needs an endpoint to listen on (`--listen`, or a config file).
/// `on_listening` gets the endpoints it listens on once they are bound.
pub async fn run_router(
    config: &BusConfig,
    shutdown: impl Future<Output = ()>,
    on_listening: impl FnOnce(&[String]),
) -> Result<(), JobError> {
    if config.listen.is_empty() && config.config_file.is_none() {
        return Err(BusError::Flag {
            flag: "--listen",
            reason: "a router needs an endpoint to listen on, e.g. --listen tcp/0.0.0.0:7447"
                .into(),
        }
        .into());
    }
    let config = BusConfig {
        mode: Some(BusMode::Router),
        ..config.clone()
    };
    let listening = listen_endpoints(&config.zenoh_config()?, BusMode::Router);
    let session = config.open().await?;
    tracing::info!(zid = %session.zid(), "zenoh router up");
    on_listening(&listening);
    shutdown.await;
    session.close().await.map_err(BusError::from)?;
    Ok(())
}

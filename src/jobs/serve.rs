//! The services' commands — `aic up`, `aic plant`, `aic controller`,
//! `aic router` — their flags (the bus flags they share among them), and the
//! jobs they run until Ctrl-C: the plant service with its bench pong, the REST
//! API on an address, a batch of spec files run over the bus, and a bare
//! zenoh router.

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use zenoh::Session;

use super::{read_spec, JobError};
use crate::api::auth::{load_tokens, Tokens};
use crate::bus::controller::ControllerService;
use crate::bus::keys::KeyError;
use crate::bus::plant::{serve_catalog, PlantCounters, PlantOptions};
use crate::bus::session::listen_endpoints;
use crate::bus::{BusConfig, BusError, BusMode, KeySpace};
use crate::model::PlantCatalog;
use crate::report::{BusRunReport, ControllerRunsReport};
use crate::wiring::ControllerStack;

/// `--mode`: one of [`BusMode::NAMES`], listed in `--help`.
fn mode_parser() -> impl clap::builder::TypedValueParser<Value = BusMode> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(BusMode::NAMES).try_map(|s| s.parse::<BusMode>())
}

// `//`, not `///`: clap makes an argument struct's doc comment its command's help.
#[derive(Debug, clap::Args, Clone)]
pub struct BusArgs {
    /// Zenoh mode: peer (talks to every session it reaches), client (talks only through
    /// the router it connects to, which --connect names), or router [default: peer, or
    /// the --zenoh-config file's].
    #[arg(long, value_parser = mode_parser())]
    pub mode: Option<BusMode>,
    /// Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to, e.g. tcp/ROUTER_HOST:7447 (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 config file; --mode/--listen/--connect apply on top.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    pub scouting: bool,
    /// Key prefix of every key.
    #[arg(long, default_value = crate::bus::keys::DEFAULT_PREFIX)]
    pub prefix: String,
}

impl BusArgs {
    pub fn config(&self) -> BusConfig {
        BusConfig {
            mode: self.mode,
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            multicast_scouting: self.scouting,
            config_file: self.zenoh_config.clone(),
        }
    }
    pub fn keys(&self) -> Result<KeySpace, KeyError> {
        KeySpace::new(&self.prefix)
    }
}

#[derive(Debug, clap::Args)]
pub struct RouterArgs {
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, required_unless_present = "zenoh_config")]
    pub listen: Vec<String>,
    /// Another router (or peer) to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 config file; --listen/--connect apply on top, the mode is router.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    pub scouting: bool,
}

impl RouterArgs {
    /// The router's session config: the flags, in router mode.
    pub fn config(self) -> BusConfig {
        BusConfig {
            mode: Some(BusMode::Router),
            listen: self.listen,
            connect: self.connect,
            multicast_scouting: self.scouting,
            config_file: self.zenoh_config,
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct UpArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Where each run's files and recording go (`{runs_dir}/{run}/`).
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// The REST API's address (loopback unless told otherwise).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: SocketAddr,
    #[command(flatten)]
    pub access: RestAccessArgs,
    #[arg(long, default_value = "plant-1")]
    pub plant_id: String,
    #[arg(long, default_value = "controller-1")]
    pub controller_id: String,
    /// The models the embedded plant serves.
    #[arg(long, value_delimiter = ',', default_value = "presets,suite")]
    pub models: Vec<ModelSet>,
}

/// A set of models a plant service can serve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelSet {
    /// SIMO, MIMO and VSM.
    Presets,
    /// The unseen-plant suite (`aic suite`).
    Suite,
}

impl ModelSet {
    /// The catalog of the models of `sets`.
    pub fn catalog(sets: &[ModelSet]) -> Arc<PlantCatalog> {
        let mut catalog = match sets.contains(&ModelSet::Presets) {
            true => PlantCatalog::presets(),
            false => PlantCatalog::empty(),
        };
        if sets.contains(&ModelSet::Suite) {
            catalog = catalog.with_suite();
        }
        Arc::new(catalog)
    }
}

#[derive(Debug, clap::Args)]
pub struct PlantArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    #[arg(long, default_value = "plant-1")]
    pub id: String,
    /// The models to serve.
    #[arg(long, value_delimiter = ',', default_value = "presets,suite")]
    pub models: Vec<ModelSet>,
    /// Lockstep: milliseconds to wait for a command before counting it lost.
    #[arg(long, default_value_t = 500)]
    pub command_timeout_ms: u64,
    /// Fail a run after this many consecutive lost commands.
    #[arg(long, default_value_t = 3)]
    pub max_missing: u64,
    /// Runs at once; more are refused, and a controller sends them to another
    /// plant (default: no limit).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub capacity: Option<u64>,
    /// Also answer `aic bench --bus` pings.
    #[arg(long, hide = true)]
    pub pong: bool,
}

impl PlantArgs {
    /// The service's lockstep and capacity options.
    pub fn options(&self) -> PlantOptions {
        PlantOptions {
            command_timeout: Duration::from_millis(self.command_timeout_ms),
            max_consecutive_missing: self.max_missing.max(1),
            capacity: self.capacity.map(|c| c as usize),
        }
    }
}

/// Who may use the REST API.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RestAccessArgs {
    /// The REST API takes only these tokens: a file of lines `read TOKEN` or
    /// `operate TOKEN` (at least 16 characters each; `#` comments), sent as
    /// `Authorization: Bearer TOKEN` or through the web page's sign-in form.
    #[arg(long, value_name = "FILE")]
    pub tokens: Option<PathBuf>,
    /// Serve the REST API without tokens on an address other than loopback
    /// (refused otherwise).
    #[arg(long)]
    pub insecure: bool,
}

impl RestAccessArgs {
    /// The tokens the API on `addr` takes; an API off loopback without
    /// tokens is refused unless `--insecure`.
    pub fn tokens_for(&self, addr: SocketAddr) -> Result<Option<Arc<Tokens>>, JobError> {
        let tokens = load_tokens(self.tokens.as_deref())?;
        if tokens.is_none() && !addr.ip().is_loopback() && !self.insecure {
            return Err(JobError::OpenRest(addr));
        }
        Ok(tokens)
    }
}

#[derive(Debug, clap::Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    #[arg(long, default_value = "controller-1")]
    pub id: String,
    /// Where each run's files and recording go (`{runs_dir}/{run}/`).
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Serve the REST API on this address (e.g. 127.0.0.1:8080).
    #[arg(long)]
    pub http: Option<SocketAddr>,
    #[command(flatten)]
    pub access: RestAccessArgs,
    /// A run spec (JSON file) to run; repeatable; all run concurrently.
    #[arg(long)]
    pub run: Vec<PathBuf>,
    /// Seconds to wait for a plant service to appear.
    #[arg(long, default_value_t = 10.0)]
    pub wait_plant_s: f64,
    #[arg(long)]
    pub json: bool,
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
    tokens: Option<Arc<Tokens>>,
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
    match &tokens {
        Some(t) => {
            let (read, operate) = t.counts();
            tracing::info!(read, operate, "the REST API takes tokens only");
        }
        None => tracing::info!("the REST API takes no tokens: open to whoever reaches it"),
    }
    on_listening(local);
    let state = crate::api::AppState::new(controller).with_tokens(tokens);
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
    http: Option<(SocketAddr, Option<Arc<Tokens>>)>,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_listening: impl FnOnce(SocketAddr),
) -> Result<(), JobError> {
    match http {
        Some((addr, tokens)) => serve_rest(addr, controller, tokens, shutdown, on_listening).await,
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

//! The `aic` command line: clap, dispatch to the library, and printing of
//! its typed results (DESIGN §8). `--json` writes one JSON document on stdout
//! (the types of `aic_cosim::report`); logs and progress go to stderr.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use aic_cosim::bench::bus::bench_bus;
use aic_cosim::bench::sweep::{bench_sweep, SweepBenchOptions};
use aic_cosim::bus::{BusConfig, BusMode, KeySpace};
use aic_cosim::demo::{run_demo, DemoOptions};
use aic_cosim::jobs::{self, ctrl_c, run_simulate, serve_rest, SimulateJob};
use aic_cosim::model::PlantCatalog;
use aic_cosim::record::dashboard::export_dashboards;
use aic_cosim::report::{text, BenchReport, DemoReport};
use aic_cosim::scenario::RunSpec;
use aic_cosim::wiring::{start_controller, start_embedded_with};

/// Actor-Identifier-Critic control over lossy networks
#[derive(Parser)]
#[command(name = "aic", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// One run in process, no bus.
    Simulate(SimulateArgs),
    /// The paper's Table "tab:eval1" (5 dropout pairs × seeds × SIMO/MIMO) and the VSM case.
    Table(TableArgs),
    /// SIMO, MIMO and VSM under bursty loss, delay and jitter, delay compensation on and off.
    Network(TableArgs),
    /// Speed of the controller step and of whole in-process runs.
    Bench(BenchArgs),
    /// The unseen-plant suite: six plants no preset was tuned on, with the default
    /// controller only (per plant and pair: OTE/PCTE NRMSE and PCC, settle time,
    /// diverged runs), and SIMO/MIMO with the default controller beside their presets.
    Suite(SuiteArgs),
    /// Every scenario preset with all its parameters, as JSON.
    Scenarios,
    /// The embedded default: zenoh, plant and controller services in one process;
    /// runs each scenario once over the bus and checks it against `aic simulate`.
    Demo(DemoArgs),
    /// The plant and controller services in one process, kept running.
    Up(UpArgs),
    /// The plant service alone.
    Plant(PlantArgs),
    /// The controller service alone; with `--run`, runs those specs and exits.
    Controller(ControllerArgs),
    /// A zenoh router and nothing else, for the services' `--mode client`
    /// (or peers) on other hosts to meet at, where there is no `zenohd`.
    Router(RouterArgs),
    /// Writes the JSON Schema of every bus message, of RunSpec and of every `--json` output
    /// (in cli/), and the OpenAPI document, into a folder.
    Schemas {
        #[arg(long, default_value = "schemas")]
        out: PathBuf,
    },
    /// Writes the Rerun blueprint of every scenario and of a sweep (.rbl, with a .json description).
    Dashboards {
        #[arg(long, default_value = "dashboards")]
        out: PathBuf,
    },
}

/// `--mode`: one of [`BusMode::NAMES`], listed in `--help`.
fn mode_parser() -> impl clap::builder::TypedValueParser<Value = BusMode> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(BusMode::NAMES).try_map(|s| s.parse::<BusMode>())
}

#[derive(clap::Args, Clone)]
struct BusArgs {
    /// Zenoh mode: peer (talks to every session it reaches), client (talks only through
    /// the router it connects to, which --connect names), or router [default: peer, or
    /// the --zenoh-config file's].
    #[arg(long, value_parser = mode_parser())]
    mode: Option<BusMode>,
    /// Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to, e.g. tcp/ROUTER_HOST:7447 (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// A zenoh JSON5 config file; --mode/--listen/--connect apply on top.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    scouting: bool,
    /// Key prefix of every key.
    #[arg(long, default_value = aic_cosim::bus::keys::DEFAULT_PREFIX)]
    prefix: String,
}

impl BusArgs {
    fn config(&self) -> BusConfig {
        BusConfig {
            mode: self.mode,
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            multicast_scouting: self.scouting,
            config_file: self.zenoh_config.clone(),
        }
    }
    fn keys(&self) -> Result<KeySpace> {
        Ok(KeySpace::new(&self.prefix)?)
    }
}

#[derive(clap::Args)]
struct RouterArgs {
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, required_unless_present = "zenoh_config")]
    listen: Vec<String>,
    /// Another router (or peer) to connect to (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// A zenoh JSON5 config file; --listen/--connect apply on top, the mode is router.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    scouting: bool,
}

#[derive(clap::Args)]
struct DemoArgs {
    #[arg(long, default_value_t = 0.8)]
    gamma_s: f64,
    #[arg(long, default_value_t = 0.7)]
    gamma_c: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where each run's recording goes (`{runs_dir}/{run}/recording.rrd`).
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Do not record.
    #[arg(long)]
    no_record: bool,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct UpArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Where each run's files and recording go (`{runs_dir}/{run}/`).
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// The REST API's address (loopback unless told otherwise).
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: std::net::SocketAddr,
    #[arg(long, default_value = "plant-1")]
    plant_id: String,
    #[arg(long, default_value = "controller-1")]
    controller_id: String,
    /// The models the embedded plant serves.
    #[arg(long, value_delimiter = ',', default_value = "presets,suite")]
    models: Vec<ModelSet>,
}

/// A set of models a plant service can serve.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ModelSet {
    /// SIMO, MIMO and VSM.
    Presets,
    /// The unseen-plant suite (`aic suite`).
    Suite,
}

fn catalog_of(sets: &[ModelSet]) -> Arc<PlantCatalog> {
    let mut catalog = match sets.contains(&ModelSet::Presets) {
        true => PlantCatalog::presets(),
        false => PlantCatalog::empty(),
    };
    if sets.contains(&ModelSet::Suite) {
        catalog = catalog.with_suite();
    }
    Arc::new(catalog)
}

#[derive(clap::Args)]
struct PlantArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long, default_value = "plant-1")]
    id: String,
    /// The models to serve.
    #[arg(long, value_delimiter = ',', default_value = "presets,suite")]
    models: Vec<ModelSet>,
    /// Lockstep: milliseconds to wait for a command before counting it lost.
    #[arg(long, default_value_t = 500)]
    command_timeout_ms: u64,
    /// Fail a run after this many consecutive lost commands.
    #[arg(long, default_value_t = 3)]
    max_missing: u64,
    /// Runs at once; more are refused, and a controller sends them to another
    /// plant (default: no limit).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    capacity: Option<u64>,
    /// Also answer `aic bench --bus` pings.
    #[arg(long, hide = true)]
    pong: bool,
}

#[derive(clap::Args)]
struct ControllerArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long, default_value = "controller-1")]
    id: String,
    /// Where each run's files and recording go (`{runs_dir}/{run}/`).
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Serve the REST API on this address (e.g. 127.0.0.1:8080).
    #[arg(long)]
    http: Option<std::net::SocketAddr>,
    /// A run spec (JSON file) to run; repeatable; all run concurrently.
    #[arg(long)]
    run: Vec<PathBuf>,
    /// Seconds to wait for a plant service to appear.
    #[arg(long, default_value_t = 10.0)]
    wait_plant_s: f64,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct SimulateArgs {
    /// A preset (simo, mimo, vsm) or a model of the unseen-plant suite (vanderpol, two_tank, …).
    #[arg(long, default_value = "simo")]
    scenario: String,
    /// Sensor link reliability γ̄_s in [0, 1].
    #[arg(long, default_value_t = 1.0)]
    gamma_s: f64,
    /// Actuator link reliability γ̄_c in [0, 1].
    #[arg(long, default_value_t = 1.0)]
    gamma_c: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Seconds (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// Control period in seconds (default: the scenario's).
    #[arg(long)]
    dt: Option<f64>,
    /// Controller overrides as JSON, e.g. '{"eta_actor_w": 50}'.
    #[arg(long)]
    controller: Option<String>,
    /// A whole run spec as a JSON file; replaces the flags above.
    #[arg(long)]
    spec: Option<PathBuf>,
    /// Run the plant without control.
    #[arg(long)]
    open_loop: bool,
    /// Write every step's signals as CSV.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Record the run into a Rerun `.rrd` file.
    #[arg(long)]
    record: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct TableArgs {
    /// Repetitions (seeds) per dropout pair.
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// The first seed; repetitions use seed, seed + 1, …
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct SuiteArgs {
    /// Seeds per plant and dropout pair (seeds 0, 1, …).
    #[arg(long, default_value_t = 5)]
    seeds: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Skip SIMO and MIMO's default-vs-preset rows.
    #[arg(long)]
    no_presets: bool,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Repetitions per figure, the median is reported (default 11 in process, 5 with --bus;
    /// with --sweep, the rounds of the router comparison, default 5).
    #[arg(long)]
    repeats: Option<usize>,
    /// Measure the bus instead: lockstep over two processes, zenoh ping-pong, 16 concurrent runs.
    #[arg(long)]
    bus: bool,
    /// Measure sweeps instead: the paper's 50-run sweep over the bus with 1, 2 and 4 plant
    /// processes beside the same grid in process, and one run through a router beside
    /// peer to peer.
    #[arg(long, conflicts_with = "bus")]
    sweep: bool,
    #[arg(long)]
    json: bool,
}

fn main() {
    let cli = Cli::parse();
    // Read by zenoh once, when its first session opens; set here, before any
    // other thread exists. A user's own ZENOH_RUNTIME wins.
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", aic_cosim::bus::session::ZENOH_RUNTIME);
    }
    let Err(e) = run(cli.command) else { return };
    // A closed pipe (`aic table | head`) is the reader's choice, not a failure.
    let broken_pipe = e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    });
    if !broken_pipe {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Simulate(a) => cmd_simulate(a),
        Command::Table(a) => cmd_table(a),
        Command::Network(a) => cmd_network(a),
        Command::Bench(a) => cmd_bench(a),
        Command::Suite(a) => cmd_suite(a),
        Command::Demo(a) => block_on(cmd_demo(a)),
        Command::Up(a) => block_on(cmd_up(a)),
        Command::Plant(a) => block_on(cmd_plant(a)),
        Command::Controller(a) => block_on(cmd_controller(a)),
        Command::Router(a) => block_on(cmd_router(a)),
        Command::Schemas { out } => print_written(jobs::write_schemas(&out)?),
        Command::Dashboards { out } => {
            print_written(export_dashboards(&out).context("writing the dashboards")?)
        }
        Command::Scenarios => print_json(&aic_cosim::scenario::all_scenarios()),
    }
}

/// On a multi-thread runtime, which zenoh needs.
fn block_on<T>(job: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    let runtime = tokio::runtime::Runtime::new().context("starting the tokio runtime")?;
    runtime.block_on(job)
}

/// Scripts starting `aic up --http 127.0.0.1:0` read the port from this line.
fn print_listening(addr: std::net::SocketAddr) {
    eprintln!("listening on http://{addr}");
}

/// `doc` as JSON with `--json`, else `text` on stdout.
fn emit(
    json: bool,
    doc: &impl serde::Serialize,
    text: impl FnOnce(&mut std::io::StdoutLock<'static>) -> std::io::Result<()>,
) -> Result<()> {
    if json {
        return print_json(doc);
    }
    Ok(text(&mut std::io::stdout().lock())?)
}

/// One document, pretty, on stdout.
fn print_json(doc: &impl serde::Serialize) -> Result<()> {
    let mut out = std::io::stdout().lock();
    // As an io::Error, a closed pipe is recognised in `main`.
    serde_json::to_writer_pretty(&mut out, doc).map_err(std::io::Error::from)?;
    Ok(writeln!(out)?)
}

async fn cmd_demo(a: DemoArgs) -> Result<()> {
    jobs::init_logging("warn");
    let options = DemoOptions {
        gamma_s: a.gamma_s,
        gamma_c: a.gamma_c,
        seed: a.seed,
        runs_dir: (!a.no_record).then(|| a.runs_dir.clone()),
    };
    let mut printed = Ok(());
    let runs = run_demo(&options, |run| {
        if !a.json && printed.is_ok() {
            printed = text::demo_run(&mut std::io::stdout().lock(), run);
        }
    });
    let report = DemoReport::of_runs(&runs.await?);
    printed?;
    if a.json {
        print_json(&report)?;
    } else if !a.no_record {
        println!("{}", text::OPEN_RECORDINGS_HINT);
    }
    Ok(report.check()?)
}

async fn cmd_up(a: UpArgs) -> Result<()> {
    jobs::init_logging("info");
    let (config, keys) = (a.bus.config(), a.bus.keys()?);
    let (plant_id, controller_id) = (&a.plant_id, &a.controller_id);
    let catalog = catalog_of(&a.models);
    let runs_dir = Some(a.runs_dir);
    let embedded =
        start_embedded_with(&config, keys, plant_id, controller_id, runs_dir, catalog).await?;
    serve_rest(a.http, &embedded.controller, ctrl_c(), print_listening).await?;
    Ok(embedded.shutdown().await?)
}

async fn cmd_plant(a: PlantArgs) -> Result<()> {
    jobs::init_logging("info");
    let session = a.bus.config().open().await?;
    let options = aic_cosim::bus::plant::PlantOptions {
        command_timeout: Duration::from_millis(a.command_timeout_ms),
        max_consecutive_missing: a.max_missing.max(1),
        capacity: a.capacity.map(|c| c as usize),
    };
    let catalog = catalog_of(&a.models);
    let keys = a.bus.keys()?;
    Ok(jobs::run_plant(session, keys, a.id, catalog, options, a.pong, ctrl_c()).await?)
}

async fn cmd_controller(a: ControllerArgs) -> Result<()> {
    jobs::init_logging("info");
    let session = a.bus.config().open().await?;
    let stack = start_controller(session, a.bus.keys()?, &a.id, Some(a.runs_dir)).await?;
    if a.run.is_empty() {
        return Ok(jobs::serve_controller(&stack, a.http, ctrl_c(), print_listening).await?);
    }
    let wait_plant = Duration::from_secs_f64(a.wait_plant_s);
    let report = jobs::run_spec_files(&stack.service, &a.run, wait_plant).await?;
    emit(a.json, &report, |out| text::runs_as_lines(out, &report))
}

async fn cmd_router(a: RouterArgs) -> Result<()> {
    jobs::init_logging("info");
    let config = BusConfig {
        mode: Some(BusMode::Router),
        listen: a.listen,
        connect: a.connect,
        multicast_scouting: a.scouting,
        config_file: a.zenoh_config,
    };
    let on_listening = |endpoints: &[String]| {
        endpoints
            .iter()
            .for_each(|e| eprintln!("zenoh router listening on {e}"));
    };
    Ok(jobs::run_router(&config, ctrl_c(), on_listening).await?)
}

fn print_written(paths: Vec<PathBuf>) -> Result<()> {
    paths
        .iter()
        .for_each(|p| eprintln!("wrote {}", p.display()));
    Ok(())
}

fn cmd_simulate(a: SimulateArgs) -> Result<()> {
    let spec = match &a.spec {
        Some(path) => jobs::read_spec(path)?,
        None => {
            let mut spec = RunSpec::new(&a.scenario, a.gamma_s, a.gamma_c, a.seed);
            (spec.duration, spec.dt, spec.open_loop) = (a.duration, a.dt, a.open_loop);
            if let Some(c) = &a.controller {
                spec.controller = Some(serde_json::from_str(c).context("parsing --controller")?);
            }
            spec
        }
    };
    let (record, csv) = (a.record, a.csv);
    let job = SimulateJob { spec, record, csv };
    let done = run_simulate(&job)?;
    if let Some(path) = job.record.as_ref().map(|p| p.display()) {
        eprintln!("recording: {path} (open with `rerun {path}`)");
    }
    emit(a.json, &done.report, |out| text::simulate(out, &done))
}

fn cmd_network(a: TableArgs) -> Result<()> {
    let progress = |done, total| drop(text::table_progress(&mut std::io::stderr(), done, total));
    let table = jobs::run_network(a.reps, a.seed, a.threads, &progress)?;
    emit(a.json, &table, |out| text::network(out, &table))
}

fn cmd_table(a: TableArgs) -> Result<()> {
    // Best effort: a closed stderr does not stop the table.
    let progress = |done, total| drop(text::table_progress(&mut std::io::stderr(), done, total));
    let table = jobs::run_table(a.reps, a.seed, a.threads, &progress)?;
    emit(a.json, &table, |out| text::table(out, &table))
}

fn cmd_suite(a: SuiteArgs) -> Result<()> {
    let threads = match a.threads {
        Some(0) => anyhow::bail!("--threads must be ≥ 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let mut options = aic_cosim::suite::SuiteOptions::new(a.seeds, threads);
    options.presets = !a.no_presets;
    let progress = |done, total| drop(text::table_progress(&mut std::io::stderr(), done, total));
    let report = aic_cosim::suite::run_suite(&options, &progress)?;
    emit(a.json, &report, |out| text::suite(out, &report))
}

fn cmd_bench(a: BenchArgs) -> Result<()> {
    if a.sweep {
        let aic = std::env::current_exe().context("locating the aic binary")?;
        let options = SweepBenchOptions::paper(a.repeats.unwrap_or(5));
        let bench = bench_sweep(&aic, &options, |line| eprintln!("{line}"));
        let report = block_on(async { Ok(bench.await?) })?;
        return emit(a.json, &report, |out| text::sweep_bench(out, &report.sweep));
    }
    if a.bus {
        let aic = std::env::current_exe().context("locating the aic binary")?;
        let bench = bench_bus(&aic, a.repeats.unwrap_or(5), |line| eprintln!("{line}"));
        // Pretty JSON is the text form too: the figures are many, and named.
        return print_json(&block_on(async { Ok(bench.await?) })?);
    }
    let report = BenchReport::measure(a.repeats.unwrap_or(11))?;
    emit(a.json, &report, |out| text::bench(out, &report))
}

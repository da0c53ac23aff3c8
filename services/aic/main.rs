//! The `aic` command line: the command list, dispatch to the library, and
//! printing of its typed results (DESIGN §8); each command's flags live beside
//! the job they configure, in `aic_cosim::jobs`. `--json` writes one JSON
//! document on stdout (the types of `aic_cosim::report`); logs and progress go
//! to stderr.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use aic_cosim::bench::bus::bench_bus;
use aic_cosim::bench::sweep::{bench_sweep, SweepBenchOptions};
use aic_cosim::demo::run_demo;
use aic_cosim::jobs::{self, ctrl_c, run_simulate, serve_rest};
use aic_cosim::jobs::{BenchArgs, CompareArgs, DemoArgs, FamilyArgs, SimulateArgs};
use aic_cosim::jobs::{ControllerArgs, ModelSet, PlantArgs, RouterArgs, UpArgs};
use aic_cosim::jobs::{SuiteArgs, TableArgs};
use aic_cosim::record::dashboard::export_dashboards;
use aic_cosim::report::{text, BenchReport, DemoReport};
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
    /// The default controller on a generated plant family it was not tuned on:
    /// N plants of the development and of the test seed range at (1, 1) and
    /// (0.8, 0.7), the share tracked per pair and kind, every miss with its
    /// parameters
    Family(FamilyArgs),
    /// AIC against the baselines (PID, LQR + Kalman filter, feedback
    /// linearisation with the true model, AIC holding the last sample, the
    /// VSM's droop law) on the same lossy links, paired by seed: per cell
    /// the tracking figures with 95 % intervals, effort and divergences, and
    /// each controller's paired difference from AIC and win rate
    Compare(CompareArgs),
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
    /// Writes a new tokens file for `--tokens` (fresh random tokens, one a
    /// line with its role; readable by its owner only; never overwrites).
    Tokens {
        #[arg(long)]
        out: PathBuf,
        /// Tokens that may only read (every GET).
        #[arg(long, default_value_t = 0)]
        read: usize,
        /// Tokens that may also start and stop runs and sweeps.
        #[arg(long, default_value_t = 1)]
        operate: usize,
    },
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
        Command::Family(a) => cmd_family(a),
        Command::Compare(a) => cmd_compare(a),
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
        Command::Tokens { out, read, operate } => {
            jobs::write_tokens(&out, read, operate)?;
            println!(
                "wrote {} (operate: {operate}, read: {read}; readable by its owner only): give it to --tokens",
                out.display()
            );
            Ok(())
        }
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
    let options = a.options();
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
    // Before any service starts: an API that would be open off loopback is refused.
    let tokens = a.access.tokens_for(a.http)?;
    let (config, keys) = (a.bus.config(), a.bus.keys()?);
    let (plant_id, controller_id) = (&a.plant_id, &a.controller_id);
    let catalog = ModelSet::catalog(&a.models);
    let runs_dir = Some(a.runs_dir);
    let embedded =
        start_embedded_with(&config, keys, plant_id, controller_id, runs_dir, catalog).await?;
    serve_rest(
        a.http,
        &embedded.controller,
        tokens,
        ctrl_c(),
        print_listening,
    )
    .await?;
    Ok(embedded.shutdown().await?)
}

async fn cmd_plant(a: PlantArgs) -> Result<()> {
    jobs::init_logging("info");
    let session = a.bus.config().open().await?;
    let (options, catalog) = (a.options(), ModelSet::catalog(&a.models));
    let keys = a.bus.keys()?;
    Ok(jobs::run_plant(session, keys, a.id, catalog, options, a.pong, ctrl_c()).await?)
}

async fn cmd_controller(a: ControllerArgs) -> Result<()> {
    jobs::init_logging("info");
    let http = match a.http {
        Some(addr) => Some((addr, a.access.tokens_for(addr)?)),
        None => None,
    };
    let session = a.bus.config().open().await?;
    let stack = start_controller(session, a.bus.keys()?, &a.id, Some(a.runs_dir)).await?;
    if a.run.is_empty() {
        return Ok(jobs::serve_controller(&stack, http, ctrl_c(), print_listening).await?);
    }
    let wait_plant = Duration::from_secs_f64(a.wait_plant_s);
    let report = jobs::run_spec_files(&stack.service, &a.run, wait_plant).await?;
    emit(a.json, &report, |out| text::runs_as_lines(out, &report))
}

async fn cmd_router(a: RouterArgs) -> Result<()> {
    jobs::init_logging("info");
    let config = a.config();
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
    let job = a.job()?;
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
    let options = a.options()?;
    let progress = |done, total| drop(text::table_progress(&mut std::io::stderr(), done, total));
    let report = aic_cosim::suite::run_suite(&options, &progress)?;
    emit(a.json, &report, |out| text::suite(out, &report))
}

fn cmd_family(a: FamilyArgs) -> Result<()> {
    let options = a.options()?;
    let progress = |done, total| drop(text::table_progress(&mut std::io::stderr(), done, total));
    let report = aic_cosim::family::run_family(&options, &progress)?;
    emit(a.json, &report, |out| {
        aic_cosim::report::family::family(out, &report)
    })
}

fn cmd_compare(a: CompareArgs) -> Result<()> {
    let options = a.options()?;
    let progress = |done, total| drop(text::table_progress(&mut std::io::stderr(), done, total));
    let report = aic_cosim::compare::run_compare(&options, &progress)?;
    emit(a.json, &report, |out| {
        aic_cosim::report::compare::compare(out, &report)
    })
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

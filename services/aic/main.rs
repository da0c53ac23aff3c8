//! The `aic` command line: thin adapters over the library (DESIGN §8).
//! `--json` writes one JSON document on stdout; logs and progress go to stderr.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use serde_json::{json, Value};

use std::time::Duration;

use aic_cosim::bench::{bench_recording, bench_scenario, median};
use aic_cosim::bus::controller::ControllerService;
use aic_cosim::bus::plant::{serve_plant, PlantOptions};
use aic_cosim::bus::{BusConfig, KeySpace};
use aic_cosim::record::SimRecorder;
use aic_cosim::run::{Outcome, RecordingState, RunReport};
use aic_cosim::scenario::SCENARIO_NAMES;
use aic_cosim::scenario::{ControllerOverrides, RunSpec};
use aic_cosim::sim::{simulate, simulate_observed, RunResult};
use aic_cosim::table::{paper_rows, run_table, Table, TableRow, VsmCase};
use aic_cosim::wiring::{start_controller, start_embedded, ControllerStack};

#[derive(Parser)]
#[command(
    name = "aic",
    version,
    about = "Actor-Identifier-Critic control over lossy networks"
)]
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
    /// Speed of the controller step and of whole in-process runs.
    Bench(BenchArgs),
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
    /// Writes the JSON Schema of every bus message and of RunSpec into a folder.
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

#[derive(clap::Args, Clone)]
struct BusArgs {
    /// Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// A zenoh JSON5 config file; --listen/--connect apply on top.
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
}

#[derive(clap::Args)]
struct PlantArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long, default_value = "plant-1")]
    id: String,
    /// Lockstep: milliseconds to wait for a command before counting it lost.
    #[arg(long, default_value_t = 500)]
    command_timeout_ms: u64,
    /// Fail a run after this many consecutive lost commands.
    #[arg(long, default_value_t = 3)]
    max_missing: u64,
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
    /// simo, mimo or vsm.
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
struct BenchArgs {
    /// Repetitions per figure, the median is reported (default 11 in process, 5 with --bus).
    #[arg(long)]
    repeats: Option<usize>,
    /// Measure the bus instead: lockstep over two processes, zenoh ping-pong, 16 concurrent runs.
    #[arg(long)]
    bus: bool,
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
    let result = match cli.command {
        Command::Simulate(a) => cmd_simulate(a),
        Command::Table(a) => cmd_table(a),
        Command::Bench(a) => cmd_bench(a),
        Command::Demo(a) => runtime().and_then(|rt| rt.block_on(cmd_demo(a))),
        Command::Up(a) => runtime().and_then(|rt| rt.block_on(cmd_up(a))),
        Command::Plant(a) => runtime().and_then(|rt| rt.block_on(cmd_plant(a))),
        Command::Controller(a) => runtime().and_then(|rt| rt.block_on(cmd_controller(a))),
        Command::Schemas { out } => write_schemas(&out),
        Command::Dashboards { out } => write_dashboards(&out),
        Command::Scenarios => print_json(
            &serde_json::to_value(aic_cosim::scenario::all_scenarios()).unwrap_or_default(),
        ),
    };
    if let Err(e) = result {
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
}

/// Zenoh needs a multi-thread runtime.
fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")
}

/// Logs to stderr; `RUST_LOG` overrides `default` (zenoh's own logs stay at warn).
fn init_logging(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("{default},zenoh=warn")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

async fn ctrl_c() {
    let _ = tokio::signal::ctrl_c().await;
}

/// One bus run as the `--json` outputs show it.
fn report_json(spec: &RunSpec, report: &RunReport) -> Value {
    json!({
        "scenario": spec.scenario,
        "gamma_s": spec.gamma_s,
        "gamma_c": spec.gamma_c,
        "seed": spec.seed,
        "run": report.run,
        "plant": report.plant,
        "outcome": report.outcome.name(),
        "reason": report.reason,
        "steps": report.steps,
        "metrics": report.metrics,
        "stats": report.plant_stats,
        "digest": report.trajectory.digest(),
        "recording": match &report.recording {
            Some(RecordingState::Written(path)) => json!(path),
            Some(RecordingState::Failed(e)) => json!({ "error": e }),
            None => Value::Null,
        },
    })
}

async fn cmd_demo(a: DemoArgs) -> Result<()> {
    init_logging("warn");
    // One session carries both services: the embedded default needs no network.
    let runs_dir = (!a.no_record).then(|| a.runs_dir.clone());
    let embedded = start_embedded(
        &BusConfig::default(),
        KeySpace::default(),
        "plant-1",
        "controller-1",
        runs_dir,
    )
    .await?;
    let controller = embedded.controller.service.clone();
    let mut runs = Vec::new();
    let mut mismatches = Vec::new();
    let mut recording_failures = Vec::new();
    for scenario in SCENARIO_NAMES {
        let spec = RunSpec::new(scenario, a.gamma_s, a.gamma_c, a.seed);
        let started = std::time::Instant::now();
        let report = controller.start_run(spec.clone(), None).await?.wait().await;
        let wall = started.elapsed();
        let reference = simulate(&spec.resolve()?)?;
        let same = reference.trajectory.digest() == report.trajectory.digest();
        if !same {
            mismatches.push(scenario);
        }
        if !a.json {
            let summary = if scenario == "vsm" {
                let v = VsmCase::of_trajectory(
                    &report.trajectory,
                    report.outcome == Outcome::Finished,
                    50.0,
                );
                format!(
                    "max |ω−50| {:.3} Hz, last quarter {:.4} Hz, inside 50 ± 0.05 Hz from {}",
                    v.max_dev_hz,
                    v.final_dev_hz,
                    v.settle_s.map_or("never".into(), |s| format!("{s:.3} s"))
                )
            } else {
                let m = report.metrics.map(|m| m.tracking);
                format!(
                    "OTE NRMSE {:.4}, PCTE NRMSE {:.4}, settle {}",
                    m.map_or(f64::NAN, |m| m.ote.nrmse),
                    m.map_or(f64::NAN, |m| m.pcte.nrmse),
                    m.and_then(|m| m.settle_s)
                        .map_or("never".into(), |s| format!("{s:.3} s"))
                )
            };
            println!(
                "{scenario} γ̄_s={} γ̄_c={} seed={}: {} after {} steps in {:.2} s over the bus; {summary}; {} `aic simulate`",
                a.gamma_s,
                a.gamma_c,
                a.seed,
                report.outcome.name(),
                report.steps,
                wall.as_secs_f64(),
                if same { "bit-identical to" } else { "DIFFERENT from" },
            );
        }
        if let Some(RecordingState::Failed(e)) = &report.recording {
            recording_failures.push(format!("{scenario}: {e}"));
        }
        if let (false, Some(RecordingState::Written(path))) = (a.json, &report.recording) {
            println!("  recording: {}", path.display());
        }
        let mut doc = report_json(&spec, &report);
        doc["matches_simulate"] = json!(same);
        runs.push(doc);
    }
    if !a.json && !a.no_record {
        println!(
            "Open a recording in the Rerun viewer: `pip install rerun-sdk==0.36.3`, then `rerun <path>`."
        );
    }
    embedded.shutdown().await?;
    if a.json {
        print_json(&json!({ "runs": runs }))?;
    }
    if !mismatches.is_empty() {
        bail!(
            "bus runs differ from the in-process runs: {}",
            mismatches.join(", ")
        );
    }
    if !recording_failures.is_empty() {
        bail!("recordings failed: {}", recording_failures.join("; "));
    }
    Ok(())
}

async fn cmd_up(a: UpArgs) -> Result<()> {
    init_logging("info");
    let embedded = start_embedded(
        &a.bus.config(),
        a.bus.keys()?,
        &a.plant_id,
        &a.controller_id,
        Some(a.runs_dir),
    )
    .await?;
    serve_http(a.http, &embedded.controller, ctrl_c()).await?;
    embedded.shutdown().await?;
    Ok(())
}

/// Hosts the REST API until `shutdown`.
async fn serve_http(
    addr: std::net::SocketAddr,
    controller: &ControllerStack,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<()> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding the REST API to {addr}"))?;
    let local = listener.local_addr()?;
    tracing::info!(
        controller = controller.service.id(),
        "REST API on http://{local}"
    );
    // Scripts starting `aic up --http 127.0.0.1:0` read the port from here.
    eprintln!("listening on http://{local}");
    aic_cosim::api::serve(
        listener,
        aic_cosim::api::AppState::new(controller),
        shutdown,
    )
    .await
    .context("serving the REST API")
}

async fn cmd_plant(a: PlantArgs) -> Result<()> {
    init_logging("info");
    let session = a.bus.config().open().await?;
    let options = PlantOptions {
        command_timeout: Duration::from_millis(a.command_timeout_ms),
        max_consecutive_missing: a.max_missing.max(1),
    };
    let counters = std::sync::Arc::new(aic_cosim::bus::plant::PlantCounters::default());
    let keys = a.bus.keys()?;
    if a.pong {
        tokio::spawn(aic_cosim::bus::bench::serve_pong(
            session.clone(),
            keys.clone(),
            std::future::pending(),
        ));
    }
    serve_plant(session, keys, a.id, options, counters.clone(), ctrl_c()).await?;
    tracing::info!(
        bad_payloads = counters
            .bad_payloads
            .load(std::sync::atomic::Ordering::Relaxed),
        "plant counters"
    );
    Ok(())
}

async fn cmd_controller(a: ControllerArgs) -> Result<()> {
    init_logging("info");
    let session = a.bus.config().open().await?;
    let stack = start_controller(session, a.bus.keys()?, &a.id, Some(a.runs_dir)).await?;
    let controller = stack.service.clone();
    if a.run.is_empty() {
        match a.http {
            Some(addr) => serve_http(addr, &stack, ctrl_c()).await?,
            None => {
                tracing::info!(
                    controller = controller.id(),
                    "controller service up (no REST: --http)"
                );
                ctrl_c().await;
            }
        }
        return Ok(());
    }
    let alive = controller
        .wait_for_plant(Duration::from_secs_f64(a.wait_plant_s))
        .await?;
    if alive.is_empty() {
        bail!("no plant service appeared within {} s", a.wait_plant_s);
    }
    let mut specs = Vec::new();
    for path in &a.run {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        specs.push(
            serde_json::from_str::<RunSpec>(&text)
                .with_context(|| format!("parsing {}", path.display()))?,
        );
    }
    let mut handles = Vec::new();
    for spec in &specs {
        handles.push(controller.start_run(spec.clone(), None).await?);
    }
    let mut runs = Vec::new();
    for (spec, handle) in specs.iter().zip(handles) {
        let report = handle.wait().await;
        runs.push(report_json(spec, &report));
    }
    if a.json {
        print_json(&json!({ "runs": runs }))?;
    } else {
        for r in &runs {
            println!("{}", serde_json::to_string(r)?);
        }
    }
    Ok(())
}

/// Kills a child process when dropped.
struct ChildGuard(std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One bench run over the bus: its steps per second and its report. A run
/// that does not finish fails the bench.
async fn timed_run(
    controller: &Arc<ControllerService>,
    spec: RunSpec,
    record: bool,
) -> Result<(f64, RunReport)> {
    let started = std::time::Instant::now();
    let report = controller
        .start_run_with(spec, None, record)
        .await?
        .wait()
        .await;
    if report.outcome != Outcome::Finished {
        bail!(
            "bench run {} ended {:?}: {:?}",
            report.run,
            report.outcome,
            report.reason
        );
    }
    Ok((
        report.steps as f64 / started.elapsed().as_secs_f64(),
        report,
    ))
}

/// What one round of `aic bench --bus` measured; every ratio is taken
/// within a round.
struct BusRound {
    pingpong_per_s: f64,
    concurrent_pingpong_per_s: f64,
    lockstep_steps_per_s: f64,
    recorded_lockstep_steps_per_s: f64,
    recording_bytes_per_1000_steps: f64,
    concurrent_steps_per_s: f64,
}

/// `aic bench --bus`: a plant process on tcp loopback and this process. Each
/// round measures the zenoh ping-pong over one stream and over 16 at once, one
/// lockstep run unrecorded and recorded, and 16 concurrent runs, back to back,
/// so that every ratio compares figures taken within seconds of each other;
/// the medians over the rounds are reported. Then one real-time run, with the
/// ping-pong paced on the same clock around it as the floor of its misses.
async fn bench_bus(repeats: usize, as_json: bool) -> Result<()> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let prefix = format!("bench-{}", std::process::id());
    let exe = std::env::current_exe().context("locating the aic binary")?;
    let _plant = ChildGuard(
        std::process::Command::new(exe)
            .args([
                "plant",
                "--pong",
                "--id",
                "bench-plant",
                "--prefix",
                &prefix,
            ])
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .context("starting the plant process")?,
    );
    let session = BusConfig::loopback(None, Some(format!("tcp/127.0.0.1:{port}")))
        .open()
        .await?;
    let keys = KeySpace::new(&prefix)?;
    let runs_dir = std::env::temp_dir().join(format!("aic-bench-bus-{}", std::process::id()));
    let controller = start_controller(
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
        bail!("the plant process did not come up");
    }

    let single = || {
        let mut spec = RunSpec::new("simo", 0.8, 0.7, 0);
        spec.duration = Some(5.0);
        spec
    };
    let concurrent_runs = 16;
    let mut rounds = Vec::with_capacity(repeats);
    for round in 0..repeats {
        let pingpong_per_s = aic_cosim::bus::bench::pingpong_per_s(&session, &keys, 3000).await?;
        // The transport's own scaling over as many streams: what the runs' scaling is read against.
        let concurrent_pingpong_per_s = aic_cosim::bus::bench::concurrent_pingpong_per_s(
            &session,
            &keys,
            concurrent_runs,
            1000,
        )
        .await?;
        let (lockstep_steps_per_s, _) = timed_run(&controller, single(), false).await?;
        // The same run recorded: the recorder subscribes like any other component.
        let (recorded_lockstep_steps_per_s, recorded) =
            timed_run(&controller, single(), true).await?;
        let recording_bytes_per_1000_steps = match &recorded.recording {
            Some(RecordingState::Written(p)) => {
                std::fs::metadata(p).map_or(0, |m| m.len()) as f64 * 1000.0
                    / recorded.steps.max(1) as f64
            }
            _ => bail!(
                "the recorded bench run has no recording: {:?}",
                recorded.recording
            ),
        };
        // All started at once, as a sweep does.
        let started = std::time::Instant::now();
        let tasks: Vec<_> = (0..concurrent_runs)
            .map(|i| {
                let (controller, mut spec) = (controller.clone(), single());
                spec.seed = i as u64;
                tokio::spawn(async move { timed_run(&controller, spec, false).await })
            })
            .collect();
        let mut steps = 0;
        for task in tasks {
            steps += task.await??.1.steps;
        }
        let r = BusRound {
            pingpong_per_s,
            concurrent_pingpong_per_s,
            lockstep_steps_per_s,
            recorded_lockstep_steps_per_s,
            recording_bytes_per_1000_steps,
            concurrent_steps_per_s: steps as f64 / started.elapsed().as_secs_f64(),
        };
        eprintln!(
            "round {}/{repeats}: ping-pong {:.0}/s, {concurrent_runs} at once {:.0}/s ({:.2}×); lockstep {:.0} steps/s ({:.2}×), recorded ({:.2}× the time), {concurrent_runs} concurrent {:.0} steps/s ({:.2}×)",
            round + 1,
            r.pingpong_per_s,
            r.concurrent_pingpong_per_s,
            r.concurrent_pingpong_per_s / r.pingpong_per_s,
            r.lockstep_steps_per_s,
            r.lockstep_steps_per_s / r.pingpong_per_s,
            r.lockstep_steps_per_s / r.recorded_lockstep_steps_per_s,
            r.concurrent_steps_per_s,
            r.concurrent_steps_per_s / r.lockstep_steps_per_s,
        );
        rounds.push(r);
    }
    let over_rounds =
        |figure: fn(&BusRound) -> f64| median(&mut rounds.iter().map(figure).collect::<Vec<_>>());

    // The same clock with nothing but the transport on it, the floor of the
    // run's misses, half just before the run and half just after: how often
    // this host wakes a thread late drifts from one minute to the next (it
    // is worst just after the heavy rounds above).
    let paced_stretch = |round_trips| {
        aic_cosim::bus::bench::paced_pingpong(
            &session,
            &keys,
            Duration::from_millis(1),
            round_trips,
        )
    };
    let paced_before = paced_stretch(10_000).await?;
    let mut realtime = RunSpec::new("simo", 1.0, 1.0, 0);
    realtime.mode = aic_cosim::scenario::Mode::Realtime;
    realtime.duration = Some(20.0);
    let rt = controller
        .start_run_with(realtime, None, false)
        .await?
        .wait()
        .await;
    let paced = paced_before.merge(paced_stretch(10_000).await?);
    let rt_stats = rt.plant_stats.unwrap_or_default();
    eprintln!(
        "real time at 1 ms: {} deadline misses in {} steps, latency p50 {:?} µs, p99 {:?} µs",
        rt_stats.deadline_misses, rt.steps, rt_stats.latency_p50_us, rt_stats.latency_p99_us
    );
    eprintln!(
        "ping-pong paced at 1 ms (around that run): {} late of {}, p50 {:?} µs, p99 {:?} µs",
        paced.late,
        paced.round_trips(),
        paced.percentile_us(0.5),
        paced.percentile_us(0.99)
    );
    let _ = std::fs::remove_dir_all(&runs_dir);
    let doc = json!({"bus": {
        "repeats": repeats,
        "lockstep_steps_per_s": over_rounds(|r| r.lockstep_steps_per_s),
        "pingpong_per_s": over_rounds(|r| r.pingpong_per_s),
        "lockstep_over_pingpong": over_rounds(|r| r.lockstep_steps_per_s / r.pingpong_per_s),
        "concurrent_runs": concurrent_runs,
        "concurrent_steps_per_s": over_rounds(|r| r.concurrent_steps_per_s),
        "concurrent_over_single": over_rounds(|r| r.concurrent_steps_per_s / r.lockstep_steps_per_s),
        "pingpong_concurrent_per_s": over_rounds(|r| r.concurrent_pingpong_per_s),
        "pingpong_concurrent_over_single": over_rounds(|r| r.concurrent_pingpong_per_s / r.pingpong_per_s),
        "recorded_lockstep_steps_per_s": over_rounds(|r| r.recorded_lockstep_steps_per_s),
        "recorded_over_plain_time": over_rounds(|r| r.lockstep_steps_per_s / r.recorded_lockstep_steps_per_s),
        "recording_bytes_per_1000_steps": over_rounds(|r| r.recording_bytes_per_1000_steps),
        "realtime": {
            "dt_s": 0.001,
            "steps": rt.steps,
            "outcome": rt.outcome.name(),
            "deadline_misses": rt_stats.deadline_misses,
            "miss_ratio": rt_stats.deadline_misses as f64 / rt.steps.max(1) as f64,
            "latency_p50_us": rt_stats.latency_p50_us,
            "latency_p99_us": rt_stats.latency_p99_us,
            "pingpong_late": paced.late,
            "pingpong_late_ratio": paced.late as f64 / paced.round_trips().max(1) as f64,
            "pingpong_p50_us": paced.percentile_us(0.5),
            "pingpong_p99_us": paced.percentile_us(0.99),
        },
    }});
    if as_json {
        print_json(&doc)?;
    } else {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    }
    Ok(())
}

fn write_schemas(out: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut files = aic_cosim::bus::messages::schema_files();
    files.push((
        "openapi.json".into(),
        aic_cosim::api::openapi::document_text(),
    ));
    for (name, text) in files {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn write_dashboards(out: &std::path::Path) -> Result<()> {
    for path in aic_cosim::record::dashboard::export_dashboards(out)
        .with_context(|| format!("writing dashboards into {}", out.display()))?
    {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn print_json(v: &Value) -> Result<()> {
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, v)?;
    writeln!(out)?;
    Ok(())
}

/// The `aic simulate --json` document.
fn run_json(spec: &RunSpec, steps: usize, r: &RunResult) -> Value {
    json!({
        "scenario": spec.scenario,
        "gamma_s": spec.gamma_s,
        "gamma_c": spec.gamma_c,
        "seed": spec.seed,
        "steps": steps,
        "outcome": r.ending.outcome.name(),
        "metrics": r.metrics,
        "digest": r.trajectory.digest(),
    })
}

fn cmd_simulate(a: SimulateArgs) -> Result<()> {
    let spec = match &a.spec {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str::<RunSpec>(&text)
                .with_context(|| format!("parsing the run spec {}", path.display()))?
        }
        None => {
            let mut spec = RunSpec::new(&a.scenario, a.gamma_s, a.gamma_c, a.seed);
            spec.duration = a.duration;
            spec.dt = a.dt;
            spec.open_loop = a.open_loop;
            if let Some(c) = &a.controller {
                spec.controller = Some(
                    serde_json::from_str::<ControllerOverrides>(c)
                        .context("parsing --controller")?,
                );
            }
            spec
        }
    };
    let run = spec.resolve().context("invalid run spec")?;
    let result = match &a.record {
        Some(path) => {
            let id = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "run".into());
            let mut recorder = SimRecorder::new(path, &run, &id)
                .with_context(|| format!("starting the recording {}", path.display()))?;
            let result = simulate_observed(&run, &mut recorder)?;
            recorder
                .finish(&result)
                .with_context(|| format!("writing the recording {}", path.display()))?;
            eprintln!(
                "recording: {} (open with `rerun {}`)",
                path.display(),
                path.display()
            );
            result
        }
        None => simulate(&run)?,
    };
    if let Some(path) = &a.csv {
        write_csv(path, &result).with_context(|| format!("writing {}", path.display()))?;
    }
    if a.json {
        return print_json(&run_json(&spec, run.steps, &result));
    }
    let m = &result.metrics.tracking;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{} γ̄_s={} γ̄_c={} seed={}: {} after {} of {} steps",
        spec.scenario,
        spec.gamma_s,
        spec.gamma_c,
        spec.seed,
        result.ending.outcome.name(),
        result.trajectory.steps(),
        run.steps
    )?;
    writeln!(
        out,
        "  OTE   NRMSE {:.4}  PCC {:.4}",
        m.ote.nrmse, m.ote.pcc
    )?;
    writeln!(
        out,
        "  PCTE  NRMSE {:.4}  PCC {:.4}",
        m.pcte.nrmse, m.pcte.pcc
    )?;
    match m.settle_s {
        Some(s) => writeln!(out, "  settle time {s:.3} s")?,
        None => writeln!(out, "  never settled (PCTE over the last half)")?,
    }
    if let Some(al) = result.metrics.alignment {
        writeln!(out, "  identifier alignment cos(ĝ, g) {al:.3}")?;
    }
    Ok(())
}

fn write_csv(path: &std::path::Path, r: &RunResult) -> Result<()> {
    let tr = &r.trajectory;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut header = vec!["step".to_string(), "t_s".to_string()];
    header.extend((0..tr.n_x).map(|j| format!("x{j}")));
    header.extend((0..tr.n_x).map(|j| format!("x_d{j}")));
    header.extend((0..tr.n_u).map(|i| format!("u{i}")));
    header.extend((0..tr.n_u).map(|i| format!("u_applied{i}")));
    header.push("sensor_dropped".into());
    header.push("actuator_dropped".into());
    writeln!(w, "{}", header.join(","))?;
    for k in 0..tr.steps() {
        let mut row = vec![k.to_string(), tr.t_s[k].to_string()];
        let (nx, nu) = (tr.n_x, tr.n_u);
        row.extend(tr.x[k * nx..(k + 1) * nx].iter().map(f64::to_string));
        row.extend(tr.x_d[k * nx..(k + 1) * nx].iter().map(f64::to_string));
        row.extend(tr.u[k * nu..(k + 1) * nu].iter().map(f64::to_string));
        row.extend(
            tr.u_applied[k * nu..(k + 1) * nu]
                .iter()
                .map(f64::to_string),
        );
        row.push((tr.sensor_dropped[k] as u8).to_string());
        row.push((tr.actuator_dropped[k] as u8).to_string());
        writeln!(w, "{}", row.join(","))?;
    }
    w.flush()?;
    Ok(())
}

fn cmd_table(a: TableArgs) -> Result<()> {
    let threads = a.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    if threads == 0 {
        bail!("--threads must be ≥ 1");
    }
    let progress = |done: usize, total: usize| {
        if done != total && !done.is_multiple_of((total / 20).max(1)) {
            return;
        }
        eprint!("\r[table] {done}/{total} runs");
        if done == total {
            eprintln!();
        }
    };
    let table = run_table(a.reps, a.seed, threads, &progress)?;
    if a.json {
        return print_json(&serde_json::to_value(&table)?);
    }
    print_table(&mut std::io::stdout().lock(), &table)
}

fn print_table(out: &mut impl Write, t: &Table) -> Result<()> {
    for (sys, rows) in &t.systems {
        let paper = paper_rows(sys);
        writeln!(
            out,
            "\n{} — {} seeds per pair (ours | paper)",
            sys.to_uppercase(),
            t.reps
        )?;
        writeln!(
            out,
            "{:<12} {:>4} {:>22} {:>22} {:>22} {:>22} {:>16}",
            "γ̄_s/γ̄_c", "", "OTE NRMSE", "OTE PCC", "PCTE NRMSE", "PCTE PCC", "settle s (mean)"
        )?;
        for (i, row) in rows.iter().enumerate() {
            let p = paper.map(|p| p[i]);
            let label = format!("{}/{}", row.gamma_s, row.gamma_c);
            for (stat, name) in [("max", "MAX"), ("mean", "MEAN"), ("std", "STD")] {
                let pick = |s: &aic_cosim::metrics::Stat| match stat {
                    "max" => s.max,
                    "mean" => s.mean,
                    _ => s.std,
                };
                let cell = |ours: f64, theirs: Option<f64>| match theirs {
                    Some(v) => format!("{ours:.4} | {v:.4}"),
                    None => format!("{ours:.4}"),
                };
                let settle = if stat == "mean" {
                    cell(row.settle_s.mean, p.map(|p| p.settle_s))
                } else {
                    String::new()
                };
                writeln!(
                    out,
                    "{:<12} {:>4} {:>22} {:>22} {:>22} {:>22} {:>16}",
                    if stat == "max" { label.as_str() } else { "" },
                    name,
                    cell(pick(&row.ote.nrmse), p.map(|p| pick(&p.ote.nrmse))),
                    cell(pick(&row.ote.pcc), p.map(|p| pick(&p.ote.pcc))),
                    cell(pick(&row.pcte.nrmse), p.map(|p| pick(&p.pcte.nrmse))),
                    cell(pick(&row.pcte.pcc), p.map(|p| pick(&p.pcte.pcc))),
                    settle
                )?;
            }
            warn_row(out, row)?;
        }
    }
    let v = &t.vsm;
    writeln!(
        out,
        "\nVSM — power step beyond P_max at t = 0; band 50 ± 0.05 Hz"
    )?;
    let settle = |s: Option<f64>| s.map_or("never".to_string(), |s| format!("{s:.3} s"));
    writeln!(
        out,
        "  no control:        max |ω−50| {:.3} Hz, last quarter {:.3} Hz, settles {}",
        v.no_control.max_dev_hz,
        v.no_control.final_dev_hz,
        settle(v.no_control.settle_s)
    )?;
    writeln!(out,
        "  AIC γ̄_s {} γ̄_c {}: max |ω−50| {:.3} Hz, last quarter {:.4} Hz, settles {} (worst of {} seeds)",
        v.gamma_s,
        v.gamma_c,
        v.aic.max_dev_hz,
        v.aic.final_dev_hz,
        settle(v.aic.settle_s),
        t.reps
    )?;
    writeln!(out, "\n{:.2} s wall", t.wall_s)?;
    Ok(())
}

fn warn_row(out: &mut impl Write, row: &TableRow) -> Result<()> {
    if row.diverged > 0 || row.unsettled > 0 {
        writeln!(
            out,
            "{:<12} {} diverged, {} never settled (counted with the full run time)",
            "", row.diverged, row.unsettled
        )?;
    }
    Ok(())
}

fn cmd_bench(a: BenchArgs) -> Result<()> {
    if a.bus {
        return runtime()?.block_on(bench_bus(a.repeats.unwrap_or(5).max(1), a.json));
    }
    let repeats = a.repeats.unwrap_or(11).max(1);
    let simo = bench_scenario("simo", repeats)?;
    let mimo = bench_scenario("mimo", repeats)?;
    let rec_simo = bench_recording("simo", repeats)?;
    let rec_mimo = bench_recording("mimo", repeats)?;
    let doc = json!({
        "step_ns": {"simo": simo.step_ns, "mimo": mimo.step_ns},
        "run_ms": {"simo": simo.run_ms, "mimo": mimo.run_ms},
        "steps": {"simo": simo.steps, "mimo": mimo.steps},
        "recording": {"simo": rec_simo, "mimo": rec_mimo},
        "repeats": repeats,
    });
    if a.json {
        return print_json(&doc);
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "controller step (median of {} replays of a whole run):",
        repeats
    )?;
    writeln!(
        out,
        "  simo  {:8.1} ns/step  ({} steps)",
        simo.step_ns, simo.steps
    )?;
    writeln!(
        out,
        "  mimo  {:8.1} ns/step  ({} steps)",
        mimo.step_ns, mimo.steps
    )?;
    writeln!(
        out,
        "whole in-process run (plant + links + controller + metrics):"
    )?;
    writeln!(out, "  simo  {:8.2} ms", simo.run_ms)?;
    writeln!(out, "  mimo  {:8.2} ms", mimo.run_ms)?;
    writeln!(out, "the same run recorded to a Rerun file (in process):")?;
    for (name, r) in [("simo", rec_simo), ("mimo", rec_mimo)] {
        writeln!(
            out,
            "  {name}  {:8.2} ms vs {:.2} ms plain: {:.2}×, {:.0} bytes per 1000 steps",
            r.recorded_run_ms, r.run_ms, r.ratio, r.bytes_per_1000_steps
        )?;
    }
    Ok(())
}

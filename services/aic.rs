//! The `aic` command line: thin adapters over the library (DESIGN §8).
//! `--json` writes one JSON document on stdout; logs and progress go to stderr.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use serde_json::{json, Value};

use aic_cosim::bench::bench_scenario;
use aic_cosim::scenario::{ControllerOverrides, RunSpec};
use aic_cosim::sim::{simulate, RunResult};
use aic_cosim::table::{paper_rows, run_table, Table, TableRow};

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
    /// Repetitions per figure (the median is reported).
    #[arg(long, default_value_t = 11)]
    repeats: usize,
    #[arg(long)]
    json: bool,
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(a) => cmd_simulate(a),
        Command::Table(a) => cmd_table(a),
        Command::Bench(a) => cmd_bench(a),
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
        "outcome": r.outcome.name(),
        "metrics": r.metrics,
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
    let result = simulate(&run)?;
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
        result.outcome.name(),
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
        if done != total && done % (total / 20).max(1) != 0 {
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
    let simo = bench_scenario("simo", a.repeats)?;
    let mimo = bench_scenario("mimo", a.repeats)?;
    let doc = json!({
        "step_ns": {"simo": simo.step_ns, "mimo": mimo.step_ns},
        "run_ms": {"simo": simo.run_ms, "mimo": mimo.run_ms},
        "steps": {"simo": simo.steps, "mimo": mimo.steps},
        "repeats": a.repeats,
    });
    if a.json {
        return print_json(&doc);
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "controller step (median of {} replays of a whole run):",
        a.repeats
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
    Ok(())
}

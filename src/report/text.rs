//! What the `aic` commands print for people, without `--json`: the same
//! documents as [`super`], laid out for a terminal, beside the paper's
//! numbers where the paper has them.

use std::io::{self, Write};

use super::{
    BenchReport, BusRound, ControllerRunsReport, CpuSpent, RealtimeBench, RouterRound, SweepBench,
    SweepMeasure, ThreadLoad, TrafficPerStep,
};
use crate::bus::messages::Side;
use crate::bus::traffic::Direction;
use crate::demo::DemoRun;
use crate::jobs::SimulateOutcome;

// The grids' tables are laid out in their own file.
pub use super::tables::{network, suite, table};

/// The line after `aic demo`'s runs when it recorded them.
pub const OPEN_RECORDINGS_HINT: &str =
    "Open a recording in the Rerun viewer: `pip install rerun-sdk==0.36.3`, then `rerun <path>`.";

fn seconds_or_never(s: Option<f64>) -> String {
    s.map_or("never".into(), |s| format!("{s:.3} s"))
}

/// `aic simulate`.
pub fn simulate(out: &mut impl Write, done: &SimulateOutcome) -> io::Result<()> {
    let r = &done.report;
    writeln!(
        out,
        "{} γ̄_s={} γ̄_c={} seed={}: {} after {} of {} steps",
        r.scenario, r.gamma_s, r.gamma_c, r.seed, r.outcome, r.steps_done, r.steps
    )?;
    if let Some(v) = &r.metrics.vsm {
        writeln!(out, "  {v}")?;
        match v.settle_s {
            Some(s) => writeln!(out, "  frequency in band for good from {s:.3} s")?,
            None => writeln!(out, "  frequency never in band for good")?,
        }
    } else {
        tracking_lines(out, &r.metrics.tracking)?;
    }
    if let Some(al) = r.metrics.alignment {
        writeln!(out, "  identifier alignment cos(ĝ, g) {al:.3}")?;
    }
    for (name, stats) in [("sensor", &r.links.sensor), ("actuator", &r.links.actuator)] {
        writeln!(
            out,
            "  {name:<8} link: {} sent, {} lost (mean burst {:.2}), {} late, {} out of order, {} stale, mean delay {:.2} steps",
            stats.sent,
            stats.lost,
            stats.mean_burst_length,
            stats.late,
            stats.out_of_order,
            stats.stale,
            stats.mean_delay_steps
        )?;
    }
    Ok(())
}

/// OTE and PCTE, and the settle time.
fn tracking_lines(out: &mut impl Write, m: &crate::metrics::TrackingMetrics) -> io::Result<()> {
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
        Some(s) => writeln!(out, "  settle time {s:.3} s"),
        None => writeln!(out, "  never settled (PCTE over the last half)"),
    }
}

/// `aic controller --run …` without `--json`: one run per line, each a
/// [`BusRunReport`](super::BusRunReport) document.
pub fn runs_as_lines(out: &mut impl Write, report: &ControllerRunsReport) -> io::Result<()> {
    for run in &report.runs {
        serde_json::to_writer(&mut *out, run)?;
        writeln!(out)?;
    }
    Ok(())
}

/// One run of `aic demo`, printed as soon as it ends.
pub fn demo_run(out: &mut impl Write, demo: &DemoRun) -> io::Result<()> {
    let r = &demo.report.run;
    let summary = match &demo.vsm {
        Some(v) => format!(
            "{v}, inside 50 ± 0.05 Hz from {}",
            seconds_or_never(v.settle_s)
        ),
        None => {
            let m = r.metrics.map(|m| m.tracking);
            format!(
                "OTE NRMSE {:.4}, PCTE NRMSE {:.4}, settle {}",
                m.map_or(f64::NAN, |m| m.ote.nrmse),
                m.map_or(f64::NAN, |m| m.pcte.nrmse),
                seconds_or_never(m.and_then(|m| m.settle_s))
            )
        }
    };
    writeln!(
        out,
        "{} γ̄_s={} γ̄_c={} seed={}: {} after {} steps in {:.2} s over the bus; {summary}; {} `aic simulate`",
        r.scenario,
        r.gamma_s,
        r.gamma_c,
        r.seed,
        r.outcome,
        r.steps,
        demo.wall_s,
        if demo.report.matches_simulate {
            "bit-identical to"
        } else {
            "DIFFERENT from"
        },
    )?;
    if let Some(path) = r.recording_path() {
        writeln!(out, "  recording: {path}")?;
    }
    Ok(())
}

/// `aic bench`.
pub fn bench(out: &mut impl Write, b: &BenchReport) -> io::Result<()> {
    writeln!(
        out,
        "controller step (median of {} replays of a whole run):",
        b.repeats
    )?;
    for (name, step_ns, steps) in [
        ("simo", b.step_ns.simo, b.steps.simo),
        ("mimo", b.step_ns.mimo, b.steps.mimo),
    ] {
        writeln!(out, "  {name}  {step_ns:8.1} ns/step  ({steps} steps)")?;
    }
    writeln!(
        out,
        "whole in-process run (plant + links + controller + metrics):"
    )?;
    writeln!(out, "  simo  {:8.2} ms", b.run_ms.simo)?;
    writeln!(out, "  mimo  {:8.2} ms", b.run_ms.mimo)?;
    writeln!(out, "the same run recorded to a Rerun file (in process):")?;
    for (name, r) in [("simo", b.recording.simo), ("mimo", b.recording.mimo)] {
        writeln!(
            out,
            "  {name}  {:8.2} ms vs {:.2} ms plain: {:.2}×, {:.0} bytes per 1000 steps",
            r.recorded_run_ms, r.run_ms, r.ratio, r.bytes_per_1000_steps
        )?;
        writeln!(
            out,
            "        of which {:.2} ms opening the file before the loop, {:.2} ms closing it after",
            r.open_ms, r.tail_ms
        )?;
        let ms = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2} ms"));
        writeln!(
            out,
            "        CPU: loop {} plain, {} recorded; recorder thread {}, so {} at best beside the loop",
            ms(r.run_cpu_ms),
            ms(r.recorded_loop_cpu_ms),
            ms(r.recorder_cpu_ms),
            r.bound_ratio
                .map_or("n/a".to_string(), |b| format!("{b:.2}×"))
        )?;
        writeln!(
            out,
            "        rerun alone writing its {} scalars a step: {:.2} ms (CPU {}; {:.2}× on the loop's thread), {:.0} bytes per 1000 steps",
            r.dense_signals,
            r.floor_ms,
            ms(r.floor_cpu_ms),
            r.floor_ratio,
            r.floor_bytes_per_1000_steps
        )?;
        writeln!(
            out,
            "        the plain run beside a second thread running the same loop: {:.2} ms, {:.2}× (the machine's own bound)",
            r.beside_busy_ms, r.beside_busy_ratio
        )?;
        if let Some(load) = r.load_1min {
            writeln!(out, "        load average {load:.2}")?;
        }
    }
    Ok(())
}

/// The progress line of one round of `aic bench --bus` (1-based `round`).
pub fn bus_round(round: usize, repeats: usize, concurrent_runs: usize, r: &BusRound) -> String {
    format!(
        "round {round}/{repeats}: ping-pong {:.0}/s, {concurrent_runs} at once {:.0}/s ({:.2}×); lockstep {:.0} steps/s ({:.2}×), recorded ({:.2}× the time), {concurrent_runs} concurrent {:.0} steps/s ({:.2}×)",
        r.pingpong_per_s,
        r.concurrent_pingpong_per_s,
        r.concurrent_pingpong_per_s / r.pingpong_per_s,
        r.lockstep_steps_per_s,
        r.lockstep_steps_per_s / r.pingpong_per_s,
        r.lockstep_steps_per_s / r.recorded_lockstep_steps_per_s,
        r.concurrent_steps_per_s,
        r.concurrent_steps_per_s / r.lockstep_steps_per_s,
    )
}

/// The progress lines of `aic bench --bus`'s real-time run and of the paced
/// ping-pong around it (`paced_round_trips` of them).
pub fn bus_realtime(rt: &RealtimeBench, paced_round_trips: usize) -> [String; 2] {
    [
        format!(
            "real time at 1 ms: {} deadline misses in {} steps, latency p50 {:?} µs, p99 {:?} µs",
            rt.deadline_misses, rt.steps, rt.latency_p50_us, rt.latency_p99_us
        ),
        format!(
            "ping-pong paced at 1 ms (around that run): {} late of {}, p50 {:?} µs, p99 {:?} µs",
            rt.pingpong_late, paced_round_trips, rt.pingpong_p50_us, rt.pingpong_p99_us
        ),
    ]
}

/// The progress line of one sweep of `aic bench --sweep` (`runs` runs,
/// `cores` cores), in round `round` (1-based).
pub fn sweep_measure(
    round: usize,
    label: &str,
    runs: usize,
    m: &SweepMeasure,
    cores: usize,
) -> String {
    let mut line = format!(
        "round {round}: the sweep {label}: {runs} runs in {:.1} s, {:.2} runs/s",
        m.wall_s,
        runs as f64 / m.wall_s
    );
    let side = |name: &str, d: &Option<CpuSpent>| {
        d.as_ref().map_or(String::new(), |d| {
            let busiest = d.busiest_thread.as_ref().map_or(String::new(), |(t, s)| {
                format!(", busiest thread `{t}` {:.0} %", 100.0 * s / m.wall_s)
            });
            format!(
                "; {name} CPU {:.1} s ({:.0} % system{busiest})",
                d.cpu_s,
                100.0 * d.sys_s / d.cpu_s.max(1e-9)
            )
        })
    };
    line += &side("plants'", &m.plant_cpu);
    line += &side("this process's", &m.controller_cpu);
    let total: f64 = [&m.plant_cpu, &m.controller_cpu]
        .iter()
        .filter_map(|d| d.as_ref())
        .map(|d| d.cpu_s)
        .sum();
    if total > 0.0 {
        line += &format!(
            "; {:.0} % of {cores} cores",
            100.0 * total / (m.wall_s * cores as f64)
        );
    }
    if let Some(busy) = m.machine_busy {
        line += &format!(" (the machine's cores {:.0} % busy)", 100.0 * busy);
    }
    line
}

/// The progress line of one round of `aic bench --sweep`'s router comparison.
pub fn router_round(round: usize, repeats: usize, r: &RouterRound) -> String {
    format!(
        "router round {round}/{repeats}: through a router {:.0} steps/s, peer to peer {:.0} steps/s ({:.2}×); bare zenoh {:.0} and {:.0} round trips/s ({:.2}×)",
        r.router_steps_per_s,
        r.direct_steps_per_s,
        r.router_steps_per_s / r.direct_steps_per_s,
        r.router_pingpong_per_s,
        r.direct_pingpong_per_s,
        r.router_pingpong_per_s / r.direct_pingpong_per_s
    )
}

/// `v[i]`, NaN when a document's arrays are shorter than its `plants`.
fn at(v: &[f64], i: usize) -> f64 {
    v.get(i).copied().unwrap_or(f64::NAN)
}

fn met(ok: bool) -> &'static str {
    if ok {
        "met"
    } else {
        "missed"
    }
}

/// A figure per step, readable whether it is a frame every step or a
/// status event every few thousand.
fn per_step(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 0.1 {
        format!("{v:.2}")
    } else {
        format!("{v:.1e}")
    }
}

/// The indented line of a setup's traffic: per key, who counted it which way.
fn traffic_line(out: &mut impl Write, traffic: &[TrafficPerStep]) -> io::Result<()> {
    if traffic.is_empty() {
        return Ok(());
    }
    let mut line = String::from("    per step on the bus, messages (payload bytes):");
    let mut key = None;
    for t in traffic {
        let who = match (t.side, t.direction) {
            (Side::Plant, Direction::Sent) => "plants sent",
            (Side::Plant, Direction::Received) => "plants received",
            (Side::Controller, Direction::Sent) => "controller sent",
            (Side::Controller, Direction::Received) => "controller received",
        };
        let sep = match key.replace(t.key) {
            None => format!(" {}", t.key.as_str()),
            Some(k) if k != t.key => format!("; {}", t.key.as_str()),
            Some(_) => ",".into(),
        };
        line += &format!(
            "{sep} {who} {} ({} B)",
            per_step(t.messages_per_step),
            per_step(t.bytes_per_step)
        );
    }
    writeln!(out, "{line}")
}

/// `aic bench --sweep`.
pub fn sweep_bench(out: &mut impl Write, b: &SweepBench) -> io::Result<()> {
    writeln!(
        out,
        "the sweep: {} lockstep runs ({} steps), unrecorded, {} at once over the bus; {} cores, {} sweep round(s)",
        b.runs, b.steps, b.max_concurrent, b.cores, b.sweep_rounds
    )?;
    writeln!(
        out,
        "  in process (no bus, {} threads): {:8.2} runs/s",
        b.in_process_threads, b.in_process_runs_per_s
    )?;
    writeln!(
        out,
        "  over the bus in one process (plant and controller services on one session): {:8.2} runs/s, {:.2}× in process",
        b.one_process_runs_per_s,
        b.one_process_runs_per_s / b.in_process_runs_per_s
    )?;
    traffic_line(out, &b.one_process_traffic)?;
    for (i, plants) in b.plants.iter().enumerate() {
        writeln!(
            out,
            "  {plants} plant process(es), {} runs each at most: {:8.2} runs/s, {:8.0} steps/s, {:.2}× {} plant(s), {:.2}× in process",
            b.plant_capacity.get(i).copied().unwrap_or(0),
            at(&b.runs_per_s, i),
            at(&b.steps_per_s, i),
            at(&b.over_one, i),
            b.plants[0],
            at(&b.over_in_process, i)
        )?;
        traffic_line(out, b.traffic.get(i).map_or(&[], Vec::as_slice))?;
    }
    if let Some(p) = &b.profile {
        writeln!(
            out,
            "where the CPU went (user + system seconds over each sweep):"
        )?;
        let thread = |t: &Option<ThreadLoad>| {
            t.as_ref().map_or("-".to_string(), |t| {
                format!("`{}` {:.0} %", t.name, 100.0 * t.busy)
            })
        };
        for (i, plants) in b.plants.iter().enumerate() {
            writeln!(
                out,
                "  {plants} plant(s): plants {:.1} s ({:.1} system), controller process {:.1} s ({:.1} system); {:.3} s per run (the cores allow {:.2} runs/s at that); {:.0} % of the cores (the machine {:.0} % busy); busiest threads: controller {}, plant {}",
                at(&p.plant_cpu_s, i),
                at(&p.plant_sys_s, i),
                at(&p.controller_cpu_s, i),
                at(&p.controller_sys_s, i),
                at(&p.cpu_s_per_run, i),
                at(&p.cpu_bound_runs_per_s, i),
                100.0 * at(&p.cpu_utilisation, i),
                100.0 * at(&p.machine_busy, i),
                thread(p.controller_busiest.get(i).unwrap_or(&None)),
                thread(p.plant_busiest.get(i).unwrap_or(&None)),
            )?;
            writeln!(
                out,
                "    per step: plants {:.1} µs user + {:.1} µs kernel, {} wake-ups ({} preempted); controller process {:.1} µs user + {:.1} µs kernel, {} wake-ups ({} preempted)",
                at(&p.plant_user_us_per_step, i),
                at(&p.plant_sys_us_per_step, i),
                per_step(at(&p.plant_wakeups_per_step, i)),
                per_step(at(&p.plant_preemptions_per_step, i)),
                at(&p.controller_user_us_per_step, i),
                at(&p.controller_sys_us_per_step, i),
                per_step(at(&p.controller_wakeups_per_step, i)),
                per_step(at(&p.controller_preemptions_per_step, i)),
            )?;
        }
        writeln!(
            out,
            "  one process: {:.1} s ({:.1} system); {:.3} s per run; {:.0} % of the cores (the machine {:.0} % busy); busiest thread {}",
            p.one_process_cpu_s,
            p.one_process_sys_s,
            p.one_process_cpu_s_per_run,
            100.0 * p.one_process_cpu_utilisation,
            100.0 * p.one_process_machine_busy,
            thread(&p.one_process_busiest),
        )?;
        writeln!(
            out,
            "    per step: {:.1} µs user + {:.1} µs kernel, {} wake-ups ({} preempted)",
            p.one_process_user_us_per_step,
            p.one_process_sys_us_per_step,
            per_step(p.one_process_wakeups_per_step),
            per_step(p.one_process_preemptions_per_step),
        )?;
        if let Some(per_run) = p.in_process_cpu_s_per_run {
            let busy = p.in_process_machine_busy.map_or(String::new(), |b| {
                format!(" (the machine {:.0} % busy)", 100.0 * b)
            });
            let per_step = match (p.in_process_user_us_per_step, p.in_process_sys_us_per_step) {
                (Some(user), Some(sys)) => {
                    format!("; per step {user:.1} µs user + {sys:.1} µs kernel")
                }
                _ => String::new(),
            };
            writeln!(out, "  in process: {per_run:.3} s per run{busy}{per_step}")?;
        }
    }
    writeln!(
        out,
        "one lockstep run ({} steps), median of {} rounds: through a router {:.0} steps/s, peer to peer {:.0} steps/s: {:.2}× (target ≥ {}: {})",
        b.lockstep_steps,
        b.repeats,
        b.router_steps_per_s,
        b.direct_steps_per_s,
        b.router_over_direct,
        b.targets.router_over_direct,
        met(b.router_over_direct >= b.targets.router_over_direct)
    )?;
    writeln!(
        out,
        "  bare zenoh between the same processes: through a router {:.2}× the direct round trips/s; the runs reach {:.2} of that bound",
        b.pingpong_router_over_direct, b.router_over_direct_of_bound
    )?;
    match b.plants.iter().position(|&p| p == 2) {
        Some(i) if b.plants.first() == Some(&1) => writeln!(
            out,
            "2 plant processes over one: {:.2}× (target ≥ {}: {})",
            at(&b.over_one, i),
            b.targets.two_plants_over_one,
            met(at(&b.over_one, i) >= b.targets.two_plants_over_one)
        ),
        _ => writeln!(
            out,
            "2 plant processes over one: not measured (target ≥ {})",
            b.targets.two_plants_over_one
        ),
    }
}

/// `aic table`'s progress on stderr: `done` of `total` runs, on one line
/// rewritten about twenty times.
pub fn table_progress(out: &mut impl Write, done: usize, total: usize) -> io::Result<()> {
    if done == total || done.is_multiple_of((total / 20).max(1)) {
        write!(out, "\r[table] {done}/{total} runs")?;
    }
    if done == total {
        writeln!(out)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::traffic::FrameKey;

    #[test]
    fn per_step_figures_stay_readable_however_rare() {
        assert_eq!(per_step(0.0), "0");
        assert_eq!(per_step(1.0), "1.00");
        assert_eq!(per_step(308.8217), "308.82");
        // Two status events per run of 25 000 steps.
        assert_eq!(per_step(8e-5), "8.0e-5");
    }

    #[test]
    fn the_traffic_line_groups_each_key() {
        let t = |key, side, direction, messages_per_step, bytes_per_step| TrafficPerStep {
            key,
            side,
            direction,
            messages_per_step,
            bytes_per_step,
        };
        let traffic = [
            t(FrameKey::Sensor, Side::Plant, Direction::Sent, 1.0, 101.0),
            t(
                FrameKey::Sensor,
                Side::Controller,
                Direction::Received,
                1.0,
                101.0,
            ),
            t(FrameKey::Status, Side::Plant, Direction::Sent, 8e-5, 0.03),
        ];
        let mut out = Vec::new();
        traffic_line(&mut out, &traffic).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "    per step on the bus, messages (payload bytes): sensor plants sent 1.00 (101.00 B), \
             controller received 1.00 (101.00 B); status plants sent 8.0e-5 (3.0e-2 B)\n"
        );
        let mut none = Vec::new();
        traffic_line(&mut none, &[]).unwrap();
        assert!(none.is_empty());
    }

    #[test]
    fn tmp_render() {
        let text = std::fs::read_to_string("/tmp/sweep_ab_after.json").unwrap();
        let r: crate::report::SweepBenchReport = serde_json::from_str(&text).unwrap();
        let mut out = Vec::new();
        sweep_bench(&mut out, &r.sweep).unwrap();
        println!("{}", String::from_utf8(out).unwrap());
    }
}

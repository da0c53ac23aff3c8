//! `aic bench --sweep` at a tiny scale against the real `aic` binary: plant
//! processes (`aic plant`), the plant service in this process, an `aic
//! router` and a plant as its client, driven by the sweep machinery of
//! `POST /sweeps` in this process. This checks that
//! the bench measures what it says and reports it in its shape; how fast a
//! sweep is on a machine is the bench's to measure, not the test's.

use std::path::Path;

use aic_cosim::bench::bus::BusBenchError;
use aic_cosim::bench::sweep::{bench_sweep, SweepBenchOptions};
use aic_cosim::bus::messages::Side;
use aic_cosim::bus::traffic::{Direction, FrameKey};
use aic_cosim::report::TrafficPerStep;
use aic_cosim::sweep::SweepSpec;

const AIC: &str = env!("CARGO_BIN_EXE_aic");

fn finite_positive(what: &str, v: f64) {
    assert!(v.is_finite() && v > 0.0, "{what} = {v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tiny_sweep_bench_reports_every_figure() {
    let _calm = crate::support::heavy().await;
    // SIMO × two dropout pairs × two seeds, 0.5 s each: four runs of 500 steps.
    let mut grid = SweepSpec::paper(2, 0);
    grid.scenarios = vec!["simo".into()];
    grid.pairs.truncate(2);
    grid.duration = Some(0.5);
    grid.max_concurrent = 2;
    let options = SweepBenchOptions {
        plants: vec![1, 2],
        grid,
        sweep_rounds: 1,
        repeats: 1,
        lockstep_duration_s: 0.5,
    };
    let mut lines = Vec::new();
    let report = tokio::time::timeout(
        std::time::Duration::from_secs(300),
        bench_sweep(Path::new(AIC), &options, |l| lines.push(l.to_string())),
    )
    .await
    .expect("the bench ends within 5 minutes")
    .unwrap();
    // In process, in one process, then each plant count; then the one router round.
    assert_eq!(lines.len(), 5, "{lines:#?}");

    let b = &report.sweep;
    assert_eq!(b.plants, [1, 2]);
    assert_eq!((b.runs, b.steps, b.max_concurrent), (4, 2000, 2));
    assert_eq!(b.plant_capacity, [2, 1]);
    assert_eq!((b.sweep_rounds, b.repeats, b.lockstep_steps), (1, 1, 500));
    assert!(b.cores >= 1 && b.in_process_threads >= 1);
    assert_eq!(b.over_one[0], 1.0);
    for (name, figures) in [
        ("runs_per_s", &b.runs_per_s),
        ("steps_per_s", &b.steps_per_s),
        ("over_one", &b.over_one),
        ("over_in_process", &b.over_in_process),
        ("wall_s", &b.wall_s),
    ] {
        assert_eq!(figures.len(), 2, "{name}");
        figures.iter().for_each(|&v| finite_positive(name, v));
    }
    for (name, v) in [
        ("in_process_runs_per_s", b.in_process_runs_per_s),
        ("one_process_runs_per_s", b.one_process_runs_per_s),
        ("router_steps_per_s", b.router_steps_per_s),
        ("direct_steps_per_s", b.direct_steps_per_s),
        ("router_over_direct", b.router_over_direct),
        ("targets.router_over_direct", b.targets.router_over_direct),
        ("targets.two_plants_over_one", b.targets.two_plants_over_one),
    ] {
        finite_positive(name, v);
    }

    // Linux has /proc: the CPU of both sides, per plant count. A short
    // sweep may spend less than a 10 ms tick in a kernel, so only the totals
    // over the bus must be above zero.
    let p = b.profile.as_ref().expect("a profile from /proc");
    for i in 0..2 {
        finite_positive("plant_cpu_s", p.plant_cpu_s[i]);
        finite_positive("controller_cpu_s", p.controller_cpu_s[i]);
        finite_positive("cpu_s_per_run", p.cpu_s_per_run[i]);
        finite_positive("cpu_bound_runs_per_s", p.cpu_bound_runs_per_s[i]);
        finite_positive("cpu_utilisation", p.cpu_utilisation[i]);
        finite_positive("machine_busy", p.machine_busy[i]);
        assert!(p.machine_busy[i] <= 1.0, "{}", p.machine_busy[i]);
        assert!(p.plant_sys_s[i] >= 0.0 && p.plant_sys_s[i] <= p.plant_cpu_s[i]);
        assert!(p.controller_sys_s[i] >= 0.0 && p.controller_sys_s[i] <= p.controller_cpu_s[i]);
        for t in [&p.controller_busiest[i], &p.plant_busiest[i]] {
            let t = t.as_ref().expect("a busiest thread");
            assert!(!t.name.is_empty());
            assert!(t.cpu_s.is_finite() && t.cpu_s >= 0.0 && t.busy.is_finite());
        }
    }
    // Four runs of 500 steps in process may all fit in one 10 ms tick.
    let in_process = p.in_process_cpu_s_per_run.expect("in-process CPU");
    assert!(in_process.is_finite() && in_process >= 0.0, "{in_process}");
    // Per step: CPU of each side and the wake-ups of their threads (every
    // step sleeps and wakes a thread on each side at least once).
    for i in 0..2 {
        for (name, v) in [
            ("plant_user_us_per_step", p.plant_user_us_per_step[i]),
            (
                "controller_user_us_per_step",
                p.controller_user_us_per_step[i],
            ),
            ("plant_wakeups_per_step", p.plant_wakeups_per_step[i]),
            (
                "controller_wakeups_per_step",
                p.controller_wakeups_per_step[i],
            ),
        ] {
            finite_positive(name, v);
        }
        for v in [
            p.plant_sys_us_per_step[i],
            p.controller_sys_us_per_step[i],
            p.plant_preemptions_per_step[i],
            p.controller_preemptions_per_step[i],
        ] {
            assert!(v.is_finite() && v >= 0.0, "{v}");
        }
    }
    finite_positive("one_process_cpu_s", p.one_process_cpu_s);
    finite_positive(
        "one_process_user_us_per_step",
        p.one_process_user_us_per_step,
    );
    finite_positive(
        "one_process_wakeups_per_step",
        p.one_process_wakeups_per_step,
    );
    assert!(p.one_process_busiest.is_some());

    // What crossed the bus, counted by both sides: the sensor frames and
    // commands in batches (at most one message a step, fewer with runs at
    // once), the truth in blocks of up to 64 steps, a status event or two
    // per run; no telemetry, which nobody subscribed to.
    let find = |traffic: &[TrafficPerStep], key, side, direction| {
        traffic
            .iter()
            .find(|t| (t.key, t.side, t.direction) == (key, side, direction))
            .map(|t| (t.messages_per_step, t.bytes_per_step))
            .unwrap_or_else(|| panic!("{key:?} {side:?} {direction:?} in {traffic:?}"))
    };
    assert_eq!(b.traffic.len(), 2);
    for traffic in b.traffic.iter().chain([&b.one_process_traffic]) {
        for (key, from, to, most) in [
            (FrameKey::Sensor, Side::Plant, Side::Controller, 1.0),
            (FrameKey::Truth, Side::Plant, Side::Controller, 0.1),
            (FrameKey::Command, Side::Controller, Side::Plant, 1.0),
        ] {
            let (sent, sent_bytes) = find(traffic, key, from, Direction::Sent);
            let (received, received_bytes) = find(traffic, key, to, Direction::Received);
            // A lockstep run loses none: what one side put, the other read.
            assert_eq!(sent, received, "{key:?} in {traffic:?}");
            assert!(sent > 0.0 && sent <= most, "{key:?} in {traffic:?}");
            assert_eq!(sent_bytes, received_bytes, "{key:?} in {traffic:?}");
            // Every step's frame is in them.
            assert!(sent_bytes > 20.0, "{key:?}: {sent_bytes} B");
        }
        let (status, _) = find(traffic, FrameKey::Status, Side::Plant, Direction::Sent);
        // Two (running, then finished) per run of 500 steps.
        assert_eq!(status, 2.0 / 500.0, "{traffic:?}");
        assert!(
            traffic
                .iter()
                .all(|t| t.key != FrameKey::Telemetry || t.messages_per_step == 0.0),
            "{traffic:?}"
        );
    }

    // The document scripts read.
    let doc = serde_json::to_value(&report).unwrap();
    for key in [
        "plants",
        "runs_per_s",
        "over_one",
        "router_over_direct",
        "cores",
        "one_process_runs_per_s",
        "traffic",
        "profile",
    ] {
        assert!(doc["sweep"].get(key).is_some(), "sweep.{key} in {doc}");
    }
}

#[tokio::test]
async fn bad_plant_counts_and_grids_are_refused_before_any_process_starts() {
    let mut options = SweepBenchOptions::paper(1);
    options.plants = vec![1, 0];
    // A binary that does not exist: nothing may be started.
    let nowhere = Path::new("/nonexistent/aic");
    let err = bench_sweep(nowhere, &options, |_| {}).await.unwrap_err();
    assert!(matches!(err, BusBenchError::PlantCounts(_)), "{err}");
    options.plants = vec![1];
    options.grid.max_concurrent = 0;
    let err = bench_sweep(nowhere, &options, |_| {}).await.unwrap_err();
    assert!(
        matches!(&err, BusBenchError::Grid(e) if e.field == "max_concurrent"),
        "{err}"
    );
}

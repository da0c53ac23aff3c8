//! Real-time mode over the bus: the plant steps on the wall clock, a command
//! after its step's deadline is an actuator drop, and the run's final status
//! carries the loop statistics. Two sessions on loopback, multicast scouting
//! off, a unique prefix per test, a deadline on every wait. These check what
//! holds on any machine, however loaded; how well the deadlines are met is
//! measured by `aic bench --bus`.

use crate::support;

use std::time::{Duration, Instant};

use aic_cosim::run::{Outcome, RunReport};
use aic_cosim::scenario::{Mode, RunSpec};
use tokio::time::timeout;

use support::{plant_and_controller, start, stop_and_wait, unique_keys, wait_for_steps};

const WAIT: Duration = Duration::from_secs(60);

fn realtime(duration_s: f64, dt_s: Option<f64>) -> RunSpec {
    let mut spec = RunSpec::new("simo", 1.0, 1.0, 0);
    spec.mode = Mode::Realtime;
    spec.duration = Some(duration_s);
    spec.dt = dt_s;
    spec
}

/// With lossless links, a step's actuator drop is exactly a missed deadline,
/// and the plant applied u = 0 there.
fn check_misses_are_drops(report: &RunReport) {
    let stats = report
        .plant_stats
        .expect("loop statistics in the final status");
    let t = &report.trajectory;
    let dropped = t.actuator_dropped.iter().filter(|d| **d).count() as u64;
    assert_eq!(stats.deadline_misses, stats.commands_missing);
    assert_eq!(dropped, stats.deadline_misses);
    for (k, d) in t.actuator_dropped.iter().enumerate() {
        if *d {
            assert_eq!(t.u_applied[k], 0.0, "step {k} missed its deadline");
        } else {
            assert_eq!(t.u_applied[k], t.u[k], "step {k} was on time");
        }
    }
    assert_eq!(report.bad_payloads, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_realtime_run_keeps_the_wall_clock_and_reports_its_loop() {
    let _calm = crate::support::heavy().await;
    let keys = unique_keys("rt");
    let (controller, _plant) = plant_and_controller(&keys).await;
    let started = Instant::now();
    let handle = start(&controller, realtime(1.0, None)).await;
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    let wall = started.elapsed();
    assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
    assert_eq!(report.steps, 1000);
    // The plant steps on the clock: 1000 steps of 1 ms cannot take less than 1 s.
    assert!(wall >= Duration::from_secs(1), "took only {wall:?}");
    let stats = report.plant_stats.unwrap();
    let (p50, p99) = (
        stats.latency_p50_us.expect("a p50 latency"),
        stats.latency_p99_us.expect("a p99 latency"),
    );
    assert!(0.0 < p50 && p50 <= p99, "p50 {p50} µs, p99 {p99} µs");
    check_misses_are_drops(&report);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_after_their_deadline_are_actuator_drops() {
    let _calm = crate::support::heavy().await;
    let keys = unique_keys("rtmiss");
    let (controller, _plant) = plant_and_controller(&keys).await;
    // 5 µs steps: no loopback round trip is that fast, so nearly every command is late.
    let handle = start(&controller, realtime(0.01, Some(5e-6))).await;
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
    assert_eq!(report.steps, 2000);
    let stats = report.plant_stats.unwrap();
    assert!(
        stats.deadline_misses >= 1800,
        "only {} of 2000 deadlines missed",
        stats.deadline_misses
    );
    check_misses_are_drops(&report);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_realtime_run_stops_when_asked() {
    let _calm = crate::support::heavy().await;
    let keys = unique_keys("rtstop");
    let (controller, _plant) = plant_and_controller(&keys).await;
    let handle = start(&controller, realtime(600.0, None)).await;
    wait_for_steps(&handle, 200).await;
    let asked = Instant::now();
    let report = stop_and_wait(&controller, handle).await;
    assert_eq!(report.outcome, Outcome::Stopped, "{:?}", report.reason);
    assert!(report.steps >= 200 && report.steps < 600_000);
    assert!(
        asked.elapsed() < Duration::from_secs(5),
        "stopped only after {:?}",
        asked.elapsed()
    );
    check_misses_are_drops(&report);
}

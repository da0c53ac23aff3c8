//! The summary of `aic bench --sweep`'s rounds ([`summarise`]): each figure
//! its median over the rounds, each ratio taken within a round before its
//! median, so that figures measured minutes apart on a shared machine are
//! never compared.

use super::{TARGET_ROUTER_OVER_DIRECT, TARGET_TWO_PLANTS_OVER_ONE};
use crate::bench::cpu::{ContextSwitches, USER_HZ};
use crate::bench::median;
use crate::bus::messages::Side;
use crate::bus::traffic::{Direction, FrameKey};
use crate::report::{
    CpuSpent, RouterRound, SweepBench, SweepMeasure, SweepProfile, SweepTargets, ThreadLoad,
    TrafficPerStep,
};

/// One round of sweeps: the grid in process, over the bus in one process,
/// then with each plant count.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRound {
    pub in_process: SweepMeasure,
    /// The plant service on this process's session.
    pub one_process: SweepMeasure,
    /// In the order of [`super::SweepBenchOptions::plants`].
    pub over_bus: Vec<SweepMeasure>,
}

/// `values[i] / values[0]`: each figure over the first.
pub fn over_first(values: &[f64]) -> Vec<f64> {
    let first = values.first().copied().unwrap_or(f64::NAN);
    values.iter().map(|v| v / first).collect()
}

/// `Some` when finite (the median of no samples is NaN).
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The median over `rounds` of one figure.
fn median_over(rounds: &[SweepRound], figure: impl Fn(&SweepRound) -> f64) -> f64 {
    median(&mut rounds.iter().map(figure).collect::<Vec<_>>())
}

/// The median over `rounds` of one figure per plant count.
fn per_count(
    rounds: &[SweepRound],
    counts: usize,
    figure: impl Fn(&SweepRound, usize) -> f64,
) -> Vec<f64> {
    (0..counts)
        .map(|i| median(&mut rounds.iter().map(|r| figure(r, i)).collect::<Vec<_>>()))
        .collect()
}

/// The grid's size and the machine the rounds ran on, for [`summarise`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepGrid {
    /// Runs per sweep.
    pub runs: usize,
    /// Their steps in all.
    pub steps: u64,
    /// Runs at once over the bus.
    pub max_concurrent: usize,
    /// Threads of the in-process sweep.
    pub in_process_threads: usize,
    /// The machine's cores.
    pub cores: usize,
    /// Steps of the router comparison's run.
    pub lockstep_steps: u64,
}

/// The report of the rounds, `plants` the plant counts. Each figure is its
/// median over the rounds; each ratio is taken within a round, then its
/// median. Give at least one round of each, or the medians are NaN.
pub fn summarise(
    sweeps: &[SweepRound],
    routers: &[RouterRound],
    plants: &[usize],
    grid: SweepGrid,
) -> SweepBench {
    // Every round measures every count; any excess is left out rather than indexed past.
    let n = sweeps
        .iter()
        .map(|r| r.over_bus.len())
        .fold(plants.len(), usize::min);
    let plants = &plants[..n];
    let SweepGrid {
        runs,
        steps,
        max_concurrent,
        ..
    } = grid;
    let rate = |m: &SweepMeasure| runs as f64 / m.wall_s;
    let over_one_rounds: Vec<Vec<f64>> = sweeps
        .iter()
        .map(|r| over_first(&r.over_bus.iter().map(rate).collect::<Vec<_>>()))
        .collect();
    let over_one = (0..n)
        .map(|i| median(&mut over_one_rounds.iter().map(|r| r[i]).collect::<Vec<_>>()))
        .collect();
    let over_rounds = |figure: &dyn Fn(&RouterRound) -> f64| {
        median(&mut routers.iter().map(figure).collect::<Vec<_>>())
    };
    SweepBench {
        cores: grid.cores,
        runs,
        steps,
        max_concurrent,
        plant_capacity: plants.iter().map(|&p| max_concurrent.div_ceil(p)).collect(),
        sweep_rounds: sweeps.len(),
        plants: plants.to_vec(),
        runs_per_s: per_count(sweeps, n, |r, i| rate(&r.over_bus[i])),
        steps_per_s: per_count(sweeps, n, |r, i| steps as f64 / r.over_bus[i].wall_s),
        over_one,
        over_in_process: per_count(sweeps, n, |r, i| r.in_process.wall_s / r.over_bus[i].wall_s),
        wall_s: per_count(sweeps, n, |r, i| r.over_bus[i].wall_s),
        in_process_runs_per_s: median(
            &mut sweeps
                .iter()
                .map(|r| rate(&r.in_process))
                .collect::<Vec<_>>(),
        ),
        in_process_threads: grid.in_process_threads,
        one_process_runs_per_s: median_over(sweeps, |r| rate(&r.one_process)),
        traffic: (0..n)
            .map(|i| traffic_per_step(sweeps, |r| &r.over_bus[i], steps))
            .collect(),
        one_process_traffic: traffic_per_step(sweeps, |r| &r.one_process, steps),
        profile: profile(sweeps, n, grid),
        repeats: routers.len(),
        lockstep_steps: grid.lockstep_steps,
        router_steps_per_s: over_rounds(&|r| r.router_steps_per_s),
        direct_steps_per_s: over_rounds(&|r| r.direct_steps_per_s),
        router_over_direct: over_rounds(&|r| r.router_steps_per_s / r.direct_steps_per_s),
        pingpong_router_over_direct: over_rounds(&|r| {
            r.router_pingpong_per_s / r.direct_pingpong_per_s
        }),
        router_over_direct_of_bound: over_rounds(&|r| {
            (r.router_steps_per_s / r.direct_steps_per_s)
                / (r.router_pingpong_per_s / r.direct_pingpong_per_s)
        }),
        targets: SweepTargets {
            router_over_direct: TARGET_ROUTER_OVER_DIRECT,
            two_plants_over_one: TARGET_TWO_PLANTS_OVER_ONE,
        },
    }
}

/// Each key's messages and bytes per step (over `steps`) of the sweeps
/// `measure` picks from each round, as each side counted them each way: the
/// median over the rounds that have the side's counts, the counts no round
/// saw left out.
fn traffic_per_step(
    sweeps: &[SweepRound],
    measure: impl Fn(&SweepRound) -> &SweepMeasure,
    steps: u64,
) -> Vec<TrafficPerStep> {
    let steps = steps.max(1) as f64;
    let mut figures = Vec::new();
    for key in FrameKey::ALL {
        for side in [Side::Plant, Side::Controller] {
            for direction in [Direction::Sent, Direction::Received] {
                let counts: Vec<_> = sweeps
                    .iter()
                    .filter_map(|r| {
                        let traffic = measure(r).traffic.as_ref()?;
                        let counted = match side {
                            Side::Plant => traffic.plants.as_ref()?,
                            Side::Controller => &traffic.controller,
                        };
                        Some(counted.of(direction).get(key))
                    })
                    .collect();
                if counts.iter().all(|c| c.messages == 0) {
                    continue;
                }
                let per_step = |of: fn(&crate::bus::traffic::Count) -> u64| {
                    median(
                        &mut counts
                            .iter()
                            .map(|c| of(c) as f64 / steps)
                            .collect::<Vec<_>>(),
                    )
                };
                figures.push(TrafficPerStep {
                    key,
                    side,
                    direction,
                    messages_per_step: per_step(|c| c.messages),
                    bytes_per_step: per_step(|c| c.bytes),
                });
            }
        }
    }
    figures
}

/// One side of a sweep: the plant processes or this one.
type CpuSide = fn(&SweepMeasure) -> &Option<CpuSpent>;

fn controller(m: &SweepMeasure) -> &Option<CpuSpent> {
    &m.controller_cpu
}

fn plant(m: &SweepMeasure) -> &Option<CpuSpent> {
    &m.plant_cpu
}

fn cpu(m: &SweepMeasure, side: CpuSide) -> f64 {
    side(m).as_ref().map_or(0.0, |d| d.cpu_s)
}

fn sys(m: &SweepMeasure, side: CpuSide) -> f64 {
    side(m).as_ref().map_or(0.0, |d| d.sys_s)
}

fn user(m: &SweepMeasure, side: CpuSide) -> f64 {
    cpu(m, side) - sys(m, side)
}

fn switches(m: &SweepMeasure, side: CpuSide) -> ContextSwitches {
    side(m)
        .as_ref()
        .and_then(|d| d.switches)
        .unwrap_or_default()
}

/// Whether `side` of `m` has every CPU figure `/proc` gives.
fn measured(m: &SweepMeasure, side: CpuSide) -> bool {
    side(m).as_ref().is_some_and(|d| d.switches.is_some()) && m.machine_busy.is_some()
}

/// `side`'s busiest thread over `m`.
fn busiest(m: &SweepMeasure, side: CpuSide) -> Option<ThreadLoad> {
    let (name, cpu_s) = side(m).as_ref()?.busiest_thread.clone()?;
    Some(ThreadLoad {
        name,
        cpu_s,
        busy: cpu_s / m.wall_s,
    })
}

/// Where the CPU went over the first `n` plant counts' sweeps and the
/// one-process sweep of `grid`; `None` unless every sweep over the bus has
/// its CPU figures (no `/proc`).
fn profile(sweeps: &[SweepRound], n: usize, grid: SweepGrid) -> Option<SweepProfile> {
    let complete = sweeps.iter().all(|r| {
        measured(&r.one_process, controller)
            && r.over_bus
                .iter()
                .all(|m| measured(m, controller) && measured(m, plant))
    });
    if !complete {
        return None;
    }
    let (runs, cores) = (grid.runs as f64, grid.cores);
    // Per step: µs of CPU, and switches.
    let steps = grid.steps.max(1) as f64;
    let us = 1e6 / steps;
    let both = |m: &SweepMeasure| cpu(m, plant) + cpu(m, controller);
    // The busiest thread of the last round: a name has no median.
    let busiest_per_count = |side: CpuSide| -> Vec<Option<ThreadLoad>> {
        (0..n)
            .map(|i| busiest(&sweeps.last()?.over_bus[i], side))
            .collect()
    };
    let in_process = |figure: &dyn Fn(&CpuSpent) -> f64| {
        finite(median(
            &mut sweeps
                .iter()
                .filter_map(|r| r.in_process.controller_cpu.as_ref())
                .map(figure)
                .collect::<Vec<_>>(),
        ))
    };
    fn one(r: &SweepRound) -> &SweepMeasure {
        &r.one_process
    }
    Some(SweepProfile {
        plant_cpu_s: per_count(sweeps, n, |r, i| cpu(&r.over_bus[i], plant)),
        plant_sys_s: per_count(sweeps, n, |r, i| sys(&r.over_bus[i], plant)),
        controller_cpu_s: per_count(sweeps, n, |r, i| cpu(&r.over_bus[i], controller)),
        controller_sys_s: per_count(sweeps, n, |r, i| sys(&r.over_bus[i], controller)),
        cpu_s_per_run: per_count(sweeps, n, |r, i| both(&r.over_bus[i]) / runs),
        cpu_bound_runs_per_s: per_count(sweeps, n, |r, i| {
            // At least one tick, the resolution of `/proc`.
            let cpu_s = both(&r.over_bus[i]).max(1.0 / USER_HZ);
            cores as f64 * runs / cpu_s
        }),
        cpu_utilisation: per_count(sweeps, n, |r, i| {
            let m = &r.over_bus[i];
            both(m) / (m.wall_s * cores as f64)
        }),
        in_process_cpu_s_per_run: in_process(&|d| d.cpu_s / runs),
        machine_busy: per_count(sweeps, n, |r, i| r.over_bus[i].machine_busy.unwrap_or(0.0)),
        in_process_machine_busy: finite(median(
            &mut sweeps
                .iter()
                .filter_map(|r| r.in_process.machine_busy)
                .collect::<Vec<_>>(),
        )),
        controller_busiest: busiest_per_count(controller),
        plant_busiest: busiest_per_count(plant),
        plant_user_us_per_step: per_count(sweeps, n, |r, i| us * user(&r.over_bus[i], plant)),
        plant_sys_us_per_step: per_count(sweeps, n, |r, i| us * sys(&r.over_bus[i], plant)),
        controller_user_us_per_step: per_count(sweeps, n, |r, i| {
            us * user(&r.over_bus[i], controller)
        }),
        controller_sys_us_per_step: per_count(sweeps, n, |r, i| {
            us * sys(&r.over_bus[i], controller)
        }),
        plant_wakeups_per_step: per_count(sweeps, n, |r, i| {
            switches(&r.over_bus[i], plant).voluntary as f64 / steps
        }),
        plant_preemptions_per_step: per_count(sweeps, n, |r, i| {
            switches(&r.over_bus[i], plant).involuntary as f64 / steps
        }),
        controller_wakeups_per_step: per_count(sweeps, n, |r, i| {
            switches(&r.over_bus[i], controller).voluntary as f64 / steps
        }),
        controller_preemptions_per_step: per_count(sweeps, n, |r, i| {
            switches(&r.over_bus[i], controller).involuntary as f64 / steps
        }),
        one_process_cpu_s: median_over(sweeps, |r| cpu(one(r), controller)),
        one_process_sys_s: median_over(sweeps, |r| sys(one(r), controller)),
        one_process_cpu_s_per_run: median_over(sweeps, |r| cpu(one(r), controller) / runs),
        one_process_user_us_per_step: median_over(sweeps, |r| us * user(one(r), controller)),
        one_process_sys_us_per_step: median_over(sweeps, |r| us * sys(one(r), controller)),
        one_process_wakeups_per_step: median_over(sweeps, |r| {
            switches(one(r), controller).voluntary as f64 / steps
        }),
        one_process_preemptions_per_step: median_over(sweeps, |r| {
            switches(one(r), controller).involuntary as f64 / steps
        }),
        one_process_cpu_utilisation: median_over(sweeps, |r| {
            cpu(one(r), controller) / (one(r).wall_s * cores as f64)
        }),
        one_process_machine_busy: median_over(sweeps, |r| one(r).machine_busy.unwrap_or(0.0)),
        one_process_busiest: sweeps.last().and_then(|r| busiest(one(r), controller)),
        in_process_user_us_per_step: in_process(&|d| d.cpu_s - d.sys_s).map(|s| us * s),
        in_process_sys_us_per_step: in_process(&|d| d.sys_s).map(|s| us * s),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::traffic::{Count, TrafficCounts};
    use crate::report::SweepTraffic;

    /// A quarter of each side's CPU in the kernel, half of it on its
    /// busiest thread; 1000 wake-ups and 100 preemptions per CPU second.
    fn measure(wall_s: f64, controller_s: f64, plant_s: f64) -> SweepMeasure {
        let delta = |total: f64, thread: &str| CpuSpent {
            cpu_s: total,
            sys_s: 0.25 * total,
            busiest_thread: Some((thread.into(), 0.5 * total)),
            switches: Some(ContextSwitches {
                voluntary: (1000.0 * total) as u64,
                involuntary: (100.0 * total) as u64,
            }),
        };
        SweepMeasure {
            wall_s,
            controller_cpu: Some(delta(controller_s, "rx-0")),
            plant_cpu: Some(delta(plant_s, "tokio")),
            machine_busy: Some(0.125 * wall_s),
            traffic: None,
        }
    }

    /// `m` over the bus with the plant service in this process.
    fn in_one_process(m: SweepMeasure) -> SweepMeasure {
        SweepMeasure {
            plant_cpu: None,
            ..m
        }
    }

    /// `m` with a sensor frame of `sensor_bytes` and a command of 50 bytes
    /// each of the grid's 10 000 steps, counted by both sides.
    fn with_traffic(m: SweepMeasure, sensor_bytes: u64) -> SweepMeasure {
        let frames = |bytes| Count {
            messages: 10_000,
            bytes: 10_000 * bytes,
        };
        let (mut plants, mut controller) = (TrafficCounts::default(), TrafficCounts::default());
        (plants.sent.sensor, controller.received.sensor) =
            (frames(sensor_bytes), frames(sensor_bytes));
        (controller.sent.command, plants.received.command) = (frames(50), frames(50));
        SweepMeasure {
            traffic: Some(SweepTraffic {
                controller,
                plants: Some(plants),
            }),
            ..m
        }
    }

    /// 10 runs of 1000 steps on 2 cores.
    const GRID: SweepGrid = SweepGrid {
        runs: 10,
        steps: 10_000,
        max_concurrent: 8,
        in_process_threads: 2,
        cores: 2,
        lockstep_steps: 5000,
    };

    #[test]
    fn ratios_are_over_the_first() {
        assert_eq!(over_first(&[2.0, 3.0, 5.0]), [1.0, 1.5, 2.5]);
        assert!(over_first(&[]).is_empty());
    }

    /// Three sweep rounds and three router rounds, every figure worked out by hand.
    #[test]
    fn the_summary_takes_ratios_within_rounds_then_medians() {
        // 10 runs of 1000 steps; plant counts 1 and 2.
        let sweeps = [
            SweepRound {
                in_process: measure(1.0, 2.0, 0.0),
                // 5 runs/s.
                one_process: with_traffic(in_one_process(measure(2.0, 3.0, 0.0)), 100),
                // 1 plant: 10 s (1 run/s); 2 plants: 5 s (2 runs/s): 2×.
                over_bus: vec![
                    with_traffic(measure(10.0, 8.0, 4.0), 100),
                    measure(5.0, 6.0, 4.0),
                ],
            },
            SweepRound {
                in_process: measure(2.0, 2.0, 0.0),
                // 2.5 runs/s.
                one_process: with_traffic(in_one_process(measure(4.0, 4.0, 0.0)), 100),
                // 0.5 and 2/3 runs/s: 4/3×.
                over_bus: vec![
                    with_traffic(measure(20.0, 10.0, 6.0), 120),
                    measure(15.0, 8.0, 8.0),
                ],
            },
            SweepRound {
                in_process: measure(4.0, 4.0, 0.0),
                // 2 runs/s.
                one_process: in_one_process(measure(5.0, 2.0, 0.0)),
                // 1.25 and 1.25 runs/s: 1×.
                over_bus: vec![
                    with_traffic(measure(8.0, 12.0, 2.0), 110),
                    measure(8.0, 9.0, 7.0),
                ],
            },
        ];
        let routers = [
            // Bare zenoh: 0.75, 0.5 and 0.9 through the router.
            RouterRound {
                router_steps_per_s: 600.0,
                direct_steps_per_s: 1000.0,
                router_pingpong_per_s: 3000.0,
                direct_pingpong_per_s: 4000.0,
            },
            RouterRound {
                router_steps_per_s: 400.0,
                direct_steps_per_s: 500.0,
                router_pingpong_per_s: 1000.0,
                direct_pingpong_per_s: 2000.0,
            },
            RouterRound {
                router_steps_per_s: 900.0,
                direct_steps_per_s: 1000.0,
                router_pingpong_per_s: 4500.0,
                direct_pingpong_per_s: 5000.0,
            },
        ];
        let s = summarise(&sweeps, &routers, &[1, 2], GRID);
        assert_eq!(s.plants, [1, 2]);
        assert_eq!(s.plant_capacity, [8, 4]);
        assert_eq!(
            (s.runs, s.steps, s.sweep_rounds, s.repeats),
            (10, 10_000, 3, 3)
        );
        // Medians of {1, 0.5, 1.25} and {2, 2/3, 1.25} runs/s.
        assert_eq!(s.runs_per_s, [1.0, 1.25]);
        assert_eq!(s.steps_per_s, [1000.0, 1250.0]);
        assert_eq!(s.wall_s, [10.0, 8.0]);
        // Within each round 2, 4/3, 1: the median is 4/3, not 1.25 / 1.
        assert_eq!(s.over_one[0], 1.0);
        assert!((s.over_one[1] - 4.0 / 3.0).abs() < 1e-12);
        // In-process walls over the bus walls: {0.1, 0.1, 0.5} and {0.2, 2/15, 0.5}.
        assert_eq!(s.over_in_process[0], 0.1);
        assert!((s.over_in_process[1] - 0.2).abs() < 1e-12);
        // Medians of 10, 5 and 2.5 runs/s.
        assert_eq!(s.in_process_runs_per_s, 5.0);
        // Router: ratios 0.6, 0.8, 0.9; steps/s medians 600 and 1000.
        assert_eq!(s.router_over_direct, 0.8);
        assert_eq!(
            (s.router_steps_per_s, s.direct_steps_per_s),
            (600.0, 1000.0)
        );
        assert_eq!(s.targets.router_over_direct, TARGET_ROUTER_OVER_DIRECT);
        // Bare zenoh medians of {0.75, 0.5, 0.9}; of the bound {0.8, 1.6, 1}.
        assert_eq!(s.pingpong_router_over_direct, 0.75);
        assert!((s.router_over_direct_of_bound - 1.0).abs() < 1e-12);

        let p = s.profile.expect("every measure has CPU figures");
        assert_eq!(p.plant_cpu_s, [4.0, 7.0]);
        assert_eq!(p.plant_sys_s, [1.0, 1.75]);
        assert_eq!(p.controller_cpu_s, [10.0, 8.0]);
        assert_eq!(p.controller_sys_s, [2.5, 2.0]);
        // (controller + plant) / runs: {1.2, 1.6, 1.4} and {1.0, 1.6, 1.6}.
        assert!((p.cpu_s_per_run[0] - 1.4).abs() < 1e-12);
        assert!((p.cpu_s_per_run[1] - 1.6).abs() < 1e-12);
        // 2 cores over those: {5/3, 1.25, 10/7} and {2, 1.25, 1.25}.
        assert!((p.cpu_bound_runs_per_s[0] - 10.0 / 7.0).abs() < 1e-12);
        assert!((p.cpu_bound_runs_per_s[1] - 1.25).abs() < 1e-12);
        // Over wall × 2 cores: {0.6, 0.4, 0.875} and {1.0, 16/30, 1.0}.
        assert!((p.cpu_utilisation[0] - 0.6).abs() < 1e-12);
        assert!((p.cpu_utilisation[1] - 1.0).abs() < 1e-12);
        // 2, 2 and 4 CPU seconds over 10 runs.
        assert!((p.in_process_cpu_s_per_run.unwrap() - 0.2).abs() < 1e-12);
        // An eighth of the wall times: {1.25, 2.5, 1} and {0.625, 1.875, 1}; in process {0.125, 0.25, 0.5}.
        assert_eq!(p.machine_busy, [1.25, 1.0]);
        assert_eq!(p.in_process_machine_busy, Some(0.25));
        // The last round's: half of 12 s over 8 s, half of 7 s over 8 s.
        let c = p.controller_busiest[0].as_ref().unwrap();
        assert_eq!((c.name.as_str(), c.cpu_s, c.busy), ("rx-0", 6.0, 0.75));
        let pl = p.plant_busiest[1].as_ref().unwrap();
        assert_eq!(
            (pl.name.as_str(), pl.cpu_s, pl.busy),
            ("tokio", 3.5, 0.4375)
        );

        // Per step of the 10 000: a quarter of the CPU in the kernel; of
        // 1 plant user {3, 4.5, 1.5} s, kernel {1, 1.5, 0.5}; of 2 plants
        // user {3, 6, 5.25} s, kernel {1, 2, 1.75}.
        assert_eq!(p.plant_user_us_per_step, [300.0, 525.0]);
        assert_eq!(p.plant_sys_us_per_step, [100.0, 175.0]);
        // The controller: user {6, 7.5, 9} and {4.5, 6, 6.75} s.
        assert_eq!(p.controller_user_us_per_step, [750.0, 600.0]);
        assert_eq!(p.controller_sys_us_per_step, [250.0, 200.0]);
        // 1000 wake-ups and 100 preemptions a CPU second: medians of 4 and 7 s, 10 and 8 s.
        assert_eq!(p.plant_wakeups_per_step, [0.4, 0.7]);
        assert_eq!(p.plant_preemptions_per_step, [0.04, 0.07]);
        assert_eq!(p.controller_wakeups_per_step, [1.0, 0.8]);
        assert_eq!(p.controller_preemptions_per_step, [0.1, 0.08]);
        // In process: user {1.5, 1.5, 3} s, kernel {0.5, 0.5, 1} s.
        assert_eq!(p.in_process_user_us_per_step, Some(150.0));
        assert_eq!(p.in_process_sys_us_per_step, Some(50.0));

        // In one process: walls {2, 4, 5} s, CPU {3, 4, 2} s, on 2 cores.
        assert_eq!(s.one_process_runs_per_s, 2.5);
        assert_eq!((p.one_process_cpu_s, p.one_process_sys_s), (3.0, 0.75));
        assert!((p.one_process_cpu_s_per_run - 0.3).abs() < 1e-12);
        assert_eq!(p.one_process_user_us_per_step, 225.0);
        assert_eq!(p.one_process_sys_us_per_step, 75.0);
        assert_eq!(p.one_process_wakeups_per_step, 0.3);
        assert_eq!(p.one_process_preemptions_per_step, 0.03);
        // {0.75, 0.5, 0.2} of the cores, the machine {0.25, 0.5, 0.625} busy.
        assert_eq!(p.one_process_cpu_utilisation, 0.5);
        assert_eq!(p.one_process_machine_busy, 0.5);
        // The last round's: half of 2 s over 5 s.
        let one = p.one_process_busiest.as_ref().unwrap();
        assert_eq!((one.name.as_str(), one.cpu_s, one.busy), ("rx-0", 1.0, 0.2));

        // Traffic: a sensor frame each step of {100, 120, 110} bytes with 1
        // plant, a 50-byte command; by key, then the plants' count before
        // the controller's.
        let entry = |t: &TrafficPerStep| {
            (
                t.key,
                t.side,
                t.direction,
                t.messages_per_step,
                t.bytes_per_step,
            )
        };
        let one_plant: Vec<_> = s.traffic[0].iter().map(entry).collect();
        assert_eq!(
            one_plant,
            [
                (FrameKey::Sensor, Side::Plant, Direction::Sent, 1.0, 110.0),
                (
                    FrameKey::Sensor,
                    Side::Controller,
                    Direction::Received,
                    1.0,
                    110.0
                ),
                (
                    FrameKey::Command,
                    Side::Plant,
                    Direction::Received,
                    1.0,
                    50.0
                ),
                (
                    FrameKey::Command,
                    Side::Controller,
                    Direction::Sent,
                    1.0,
                    50.0
                ),
            ]
        );
        // Not counted with 2 plants; in one process two rounds of three.
        assert!(s.traffic[1].is_empty());
        assert_eq!(s.one_process_traffic.len(), 4);
        assert_eq!(s.one_process_traffic[0].bytes_per_step, 100.0);

        // Without /proc there is no profile, and the rest is the same.
        let mut blind = sweeps.clone();
        blind[1].over_bus[0].plant_cpu = None;
        let s2 = summarise(&blind, &routers, &[1, 2], GRID);
        assert!(s2.profile.is_none());
        assert_eq!(s2.runs_per_s, s.runs_per_s);
        // Nor without the threads' context switches.
        let mut unswitched = sweeps.clone();
        if let Some(cpu) = &mut unswitched[0].one_process.controller_cpu {
            cpu.switches = None;
        }
        assert!(summarise(&unswitched, &routers, &[1, 2], GRID)
            .profile
            .is_none());
    }
}

//! `aic bench --sweep`: how fast a sweep runs over the bus, against how fast
//! the same grid runs without one, and what bounds it (issue 12, item 5).
//!
//! Each sweep round runs the grid (by default the paper's: SIMO and MIMO ×
//! five dropout pairs × seeds 0–4, 50 lockstep runs, unrecorded) first in this
//! process ([`InProcess`](crate::sweep::InProcess), `aic table`'s executor, on every core: the bound
//! without a bus), then over the bus in one process — the plant service on
//! the controller service's own zenoh session, as `aic up` runs them: the
//! bus's code without a socket or a second process — and with 1, 2 and 4
//! plant processes — `aic plant` children of the `aic` binary, each its own
//! process, listening on tcp loopback, and this process's peer session
//! connected to each of them. Over the bus a controller service in this
//! process drives the grid through the sweep machinery of `POST /sweeps`
//! ([`Sweep::run`](crate::sweeps::Sweep::run) over
//! [`OverTheBus`](crate::sweeps::OverTheBus)). Each setup is fresh (its own
//! processes, session and key prefix) and gone before the next starts.
//!
//! Over the bus the sweep runs [`BENCH_CONCURRENT`] runs at once, and each
//! plant process takes an even share of them (`aic plant --capacity`), so
//! that every plant is busy whatever their number: with capacities, the
//! controller's least-loaded choice cannot pile runs on one plant when
//! several start at the same instant.
//!
//! Around each bus sweep the CPU time (user + system) of every plant process
//! and of this process (the controller service, zenoh, the sweep's threads)
//! is read from `/proc` ([`crate::bench::cpu`]), with the busiest thread of
//! each side and the context switches of its threads: that says whether the
//! cores are full, which process or thread is the bound, and how often a
//! step wakes a thread. The services' traffic counters
//! ([`crate::bus::traffic`]; a plant process's through its load reply) say
//! what each step put on the bus, per key.
//!
//! Then one lockstep run (SIMO at (0.8, 0.7), 5 s) through a zenoh router —
//! an `aic router` child, the plant an `aic plant --mode client` child, this
//! process's controller a client too — against the same run between two
//! peers linked directly, alternating over `repeats` rounds.
//!
//! Every ratio is taken within a round (figures measured minutes apart on a
//! shared machine are not compared), then its median over the rounds is
//! reported in a [`SweepBenchReport`]. The setups are in [`setups`], the
//! summary of the rounds in [`summary`].

mod setups;
mod summary;

use std::path::Path;

use setups::{bus_sweep, in_process_sweep, lockstep_spec, one_process_sweep, Setup};
pub use summary::{over_first, summarise, SweepGrid, SweepRound};

use crate::bench::bus::BusBenchError;
use crate::report::{text, SweepBenchReport};
// Where these types were before they became the report's.
pub use crate::report::{CpuSpent, RouterRound, SweepMeasure, SweepTraffic};
use crate::sweep::{SweepSpec, MAX_CONCURRENT};

/// The plant process counts of `aic bench --sweep`.
pub const PAPER_PLANTS: [usize; 3] = [1, 2, 4];

/// Runs at once over the bus in `aic bench --sweep`: two per plant process
/// with four plants, so that each plant still has a run to step while the
/// other waits for its command, and half of [`MAX_CONCURRENT`].
pub const BENCH_CONCURRENT: usize = 8;

/// The targets of issue 12: through a router at least this fraction of the
/// peer-to-peer speed of one lockstep run…
pub const TARGET_ROUTER_OVER_DIRECT: f64 = 0.6;
/// …and the sweep with two plant processes at least this many times as fast
/// as with one.
pub const TARGET_TWO_PLANTS_OVER_ONE: f64 = 1.2;

/// What `aic bench --sweep` measures; [`Self::paper`] is what the command runs.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepBenchOptions {
    /// Plant process counts, each ≥ 1; `over_one` divides by the first.
    pub plants: Vec<usize>,
    /// The grid, with the runs at once over the bus in its `max_concurrent`
    /// (its `record` and `plants` are ignored: the bench's runs are
    /// unrecorded, on its own plants).
    pub grid: SweepSpec,
    /// Rounds of the sweeps (in process, in one process over the bus, and
    /// one per plant count); at least one.
    pub sweep_rounds: usize,
    /// Rounds of the router-against-peer-to-peer comparison; at least one.
    pub repeats: usize,
    /// Seconds of the lockstep run of that comparison (SIMO at (0.8, 0.7)).
    pub lockstep_duration_s: f64,
}

impl SweepBenchOptions {
    /// The paper's grid (`SweepSpec::paper(5, 0)`, [`BENCH_CONCURRENT`] at
    /// once) with [`PAPER_PLANTS`], one sweep round, and `repeats` rounds of a
    /// 5 s lockstep run through the router and peer to peer.
    pub fn paper(repeats: usize) -> Self {
        let mut grid = SweepSpec::paper(5, 0);
        grid.max_concurrent = BENCH_CONCURRENT;
        Self {
            plants: PAPER_PLANTS.to_vec(),
            grid,
            sweep_rounds: 1,
            repeats,
            lockstep_duration_s: 5.0,
        }
    }
}

/// `aic bench --sweep` with `options` (see the module doc), against the
/// `aic` binary at `aic_exe`. `progress` gets a line after each measurement.
pub async fn bench_sweep(
    aic_exe: &Path,
    options: &SweepBenchOptions,
    mut progress: impl FnMut(&str),
) -> Result<SweepBenchReport, BusBenchError> {
    let plants = &options.plants;
    if plants.is_empty() || plants.contains(&0) {
        return Err(BusBenchError::PlantCounts(format!(
            "give at least one, each at least 1; got {plants:?}"
        )));
    }
    let specs = options.grid.run_specs()?;
    // Every spec resolved in `run_specs`.
    let steps: u64 = specs
        .iter()
        .map(|s| s.resolve().map_or(0, |r| r.steps as u64))
        .sum();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let grid = SweepGrid {
        runs: specs.len(),
        steps,
        max_concurrent: options.grid.max_concurrent,
        in_process_threads: cores.clamp(1, MAX_CONCURRENT),
        cores,
        lockstep_steps: lockstep_spec(options.lockstep_duration_s)
            .resolve()
            .map_or(0, |r| r.steps as u64),
    };
    let sweeps = sweep_rounds(aic_exe, options, grid, &mut progress).await?;
    let routers = router_rounds(aic_exe, options, &mut progress).await?;
    Ok(SweepBenchReport {
        sweep: summarise(&sweeps, &routers, plants, grid),
    })
}

/// The sweep rounds: in each, the grid in process, then over the bus with
/// each plant count.
async fn sweep_rounds(
    aic_exe: &Path,
    options: &SweepBenchOptions,
    grid: SweepGrid,
    progress: &mut impl FnMut(&str),
) -> Result<Vec<SweepRound>, BusBenchError> {
    let (runs, cores) = (grid.runs, grid.cores);
    let mut sweeps = Vec::with_capacity(options.sweep_rounds.max(1));
    for round in 1..=options.sweep_rounds.max(1) {
        let in_process = in_process_sweep(&options.grid, cores).await?;
        progress(&text::sweep_measure(
            round,
            "in process",
            runs,
            &in_process,
            cores,
        ));
        let one_process = one_process_sweep(&options.grid, round).await?;
        progress(&text::sweep_measure(
            round,
            "over the bus in one process",
            runs,
            &one_process,
            cores,
        ));
        let mut over_bus = Vec::with_capacity(options.plants.len());
        for &count in &options.plants {
            let m = bus_sweep(aic_exe, &options.grid, count, round).await?;
            let label = format!("{count} plant process(es)");
            progress(&text::sweep_measure(round, &label, runs, &m, cores));
            over_bus.push(m);
        }
        sweeps.push(SweepRound {
            in_process,
            one_process,
            over_bus,
        });
    }
    Ok(sweeps)
}

/// The router comparison: the same lockstep run and the same bare round
/// trips through a router and peer to peer, alternating which goes first.
async fn router_rounds(
    aic_exe: &Path,
    options: &SweepBenchOptions,
    progress: &mut impl FnMut(&str),
) -> Result<Vec<RouterRound>, BusBenchError> {
    let direct = Setup::direct(aic_exe).await?;
    let routed = Setup::routed(aic_exe).await?;
    // The first run of each pays for declaring keys and warming caches.
    let warm_up = options.lockstep_duration_s.min(1.0);
    direct.steps_per_s(warm_up).await?;
    routed.steps_per_s(warm_up).await?;
    let repeats = options.repeats.max(1);
    let duration = options.lockstep_duration_s;
    let round_trips = lockstep_spec(duration).resolve().map_or(1000, |r| r.steps);
    let mut routers = Vec::with_capacity(repeats);
    for round in 0..repeats {
        // Alternating which goes first, so that neither always follows the other.
        let (router_steps_per_s, direct_steps_per_s) = if round % 2 == 0 {
            let d = direct.steps_per_s(duration).await?;
            (routed.steps_per_s(duration).await?, d)
        } else {
            let r = routed.steps_per_s(duration).await?;
            (r, direct.steps_per_s(duration).await?)
        };
        let (router_pingpong_per_s, direct_pingpong_per_s) = if round % 2 == 0 {
            let d = direct.pingpong_per_s(round_trips).await?;
            (routed.pingpong_per_s(round_trips).await?, d)
        } else {
            let r = routed.pingpong_per_s(round_trips).await?;
            (r, direct.pingpong_per_s(round_trips).await?)
        };
        let r = RouterRound {
            router_steps_per_s,
            direct_steps_per_s,
            router_pingpong_per_s,
            direct_pingpong_per_s,
        };
        progress(&text::router_round(round + 1, repeats, &r));
        routers.push(r);
    }
    direct.close().await;
    routed.close().await;
    Ok(routers)
}

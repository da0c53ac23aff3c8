//! The network table, `aic network`: SIMO, MIMO and VSM under a fixed set of
//! network conditions — the paper's Bernoulli pairs, bursty loss at the mean
//! loss of (0.8, 0.7), delays of 5, 20 and 50 steps with and without jitter,
//! delay plus burst — each delayed condition with delay compensation on and
//! off, over seeds. It is a sweep of conditions ([`network_sweep`]), run in
//! process by the one grid runner and aggregated by the one aggregator, so
//! the same grid runs over REST as `POST /sweeps` with its `links`.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::link::LinkSpec;
use crate::run::Phase;
use crate::sweep::{aggregate, run_grid, CellRun, InProcess, NetworkCondition, SweepSpec};
use crate::table::{
    fitted_on_any, held_out_seeds, presets_fitted, FittedOn, SeedRange, TableRow, VsmCase,
    PAPER_PAIRS,
};

/// The systems of the table.
pub const NETWORK_SCENARIOS: [&str; 3] = ["simo", "mimo", "vsm"];

/// The delays of the table, in steps; with jitter, each packet waits up to
/// half as long again.
pub const NETWORK_DELAYS: [u32; 3] = [5, 20, 50];

/// The mean stay in the bad state of the bursty links, in steps.
const BAD_SPELL_STEPS: f64 = 5.0;

/// A Gilbert–Elliott link that loses every packet in its bad state and none
/// in its good one, with the long-run delivery probability `gamma` and bad
/// spells of [`BAD_SPELL_STEPS`] on average: bursty loss at the mean loss of
/// a Bernoulli link of the same `gamma`.
pub fn bursty(gamma: f64, delay_steps: u32) -> LinkSpec {
    let p_bg = 1.0 / BAD_SPELL_STEPS;
    // π_bad = p_gb / (p_gb + p_bg) = 1 − γ.
    let p_gb = (1.0 - gamma) * p_bg / gamma;
    LinkSpec::GilbertElliott {
        on_loss: Default::default(),
        p_gb,
        p_bg,
        loss_good: 0.0,
        loss_bad: 1.0,
        delay_steps,
        jitter_steps: 0,
    }
}

fn delay(delay_steps: u32, jitter_steps: u32) -> LinkSpec {
    LinkSpec::Delay {
        on_loss: Default::default(),
        delay_steps,
        jitter_steps,
    }
}

/// The table's conditions, in its order. A condition without delay has
/// nothing to compensate, so it is run once (compensation on, which is then
/// the same run as off).
pub fn network_conditions() -> Vec<NetworkCondition> {
    let mut conditions = Vec::new();
    let plain = |name: String, sensor, actuator| NetworkCondition {
        name,
        sensor,
        actuator,
        delay_compensation: true,
    };
    for (gs, gc) in PAPER_PAIRS {
        conditions.push(plain(
            format!("bernoulli ({gs}, {gc})"),
            LinkSpec::bernoulli(gs),
            LinkSpec::bernoulli(gc),
        ));
    }
    conditions.push(plain(
        "burst (0.8, 0.7)".into(),
        bursty(0.8, 0),
        bursty(0.7, 0),
    ));
    let mut delayed = Vec::new();
    for d in NETWORK_DELAYS {
        delayed.push((format!("delay {d}"), delay(d, 0), delay(d, 0)));
        delayed.push((
            format!("delay {d} + jitter {}", d / 2),
            delay(d, d / 2),
            delay(d, d / 2),
        ));
    }
    delayed.push((
        "delay 20 + burst (0.8, 0.7)".into(),
        bursty(0.8, 20),
        bursty(0.7, 20),
    ));
    for (name, sensor, actuator) in delayed {
        for on in [true, false] {
            conditions.push(NetworkCondition {
                name: format!("{name} / comp {}", if on { "on" } else { "off" }),
                sensor,
                actuator,
                delay_compensation: on,
            });
        }
    }
    conditions
}

/// The table as a sweep spec: what `POST /sweeps` takes to run the same grid.
pub fn network_sweep(reps: usize, first_seed: u64) -> SweepSpec {
    SweepSpec {
        scenarios: NETWORK_SCENARIOS.iter().map(|s| s.to_string()).collect(),
        links: network_conditions(),
        ..SweepSpec::paper(reps, first_seed)
    }
}

/// One figure the table is for: `value` over `baseline` of PCTE NRMSE means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NetworkComparison {
    pub system: String,
    /// What is set against what, e.g. `delay 50: comp on / comp off`.
    pub what: String,
    /// PCTE NRMSE mean of the first.
    pub value: f64,
    /// PCTE NRMSE mean of the second.
    pub baseline: f64,
    /// `value / baseline`.
    pub ratio: f64,
    /// Runs that diverged in the first and the second.
    pub diverged: [usize; 2],
}

/// The VSM under one condition, in its own terms (its reference is constant,
/// so NRMSE and PCC say nothing): the worst of the seeds' frequency error,
/// RoCoF, time in band, angle error and loss of synchronism.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct VsmNetworkRow {
    pub network: String,
    #[serde(flatten)]
    pub worst: VsmCase,
    pub diverged: usize,
    /// Every seed in band over the last quarter and in synchronism ([`VsmCase::holds`]).
    pub holds: bool,
}

/// `aic network --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NetworkTable {
    /// Per tracking system (SIMO, MIMO), one row per condition (`network` names it).
    pub systems: BTreeMap<String, Vec<TableRow>>,
    /// The VSM's frequency per condition.
    pub vsm: Vec<VsmNetworkRow>,
    /// Compensation on against off per delayed condition, and bursty loss
    /// against Bernoulli loss at the same mean.
    pub comparisons: Vec<NetworkComparison>,
    pub reps: usize,
    /// Seeds `first_seed .. first_seed + reps`.
    pub first_seed: u64,
    /// The presets and the delay constant behind the rows, and the seeds
    /// they were fitted on.
    pub fitted: Vec<FittedOn>,
    /// The same grid on as many seeds that nothing was fitted on, when the
    /// asked seeds include fitted ones (its own `held_out` is `null`).
    pub held_out: Option<Box<NetworkTable>>,
    /// Runs in the grid (without the held-out grid's).
    pub runs: usize,
    pub wall_s: f64,
}

/// The seeds delay compensation's dead-time command weight
/// (`delay_detune_s`, [`crate::aic::delay`]) was chosen on: this grid's
/// seeds 0–4 (docs/networks.md).
pub const DELAY_DETUNE_FITTED: SeedRange = SeedRange::new(0, 5);

/// What the network table's figures rest on: the presets and the delay constant.
pub fn network_fitted() -> Vec<FittedOn> {
    let mut fitted = presets_fitted();
    fitted.push(FittedOn {
        what: "delay compensation's command weight delay_detune_s (src/aic/delay.rs), \
               chosen on this grid"
            .into(),
        seeds: vec![DELAY_DETUNE_FITTED],
    });
    fitted
}

/// A VSM run's own terms: from its metrics, or from its trajectory when it
/// has none (a run that did no step: nothing held).
fn vsm_case(cell: &CellRun, finished: bool) -> VsmCase {
    let nominal_hz = crate::scenario::vsm_params().omega_nom_hz;
    cell.metrics.and_then(|m| m.vsm).unwrap_or_else(|| {
        let tr = &cell.trajectory;
        VsmCase::of_signals(&tr.t_s, &tr.x, &tr.x_d, tr.n_x.max(2), finished, nominal_hz)
    })
}

/// Runs the table's grid in process on `threads` threads, and when the
/// seeds include ones a constant was fitted on, the same grid on as many
/// held-out seeds ([`NetworkTable::held_out`]).
pub fn run_network(
    reps: usize,
    first_seed: u64,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<NetworkTable, crate::error::FieldError> {
    let mut table = run_network_grid(reps, first_seed, threads, progress)?;
    let asked = SeedRange::new(first_seed, reps as u64);
    if fitted_on_any(&table.fitted, &asked) {
        let held = held_out_seeds(&asked, &table.fitted, reps as u64);
        let held_out = run_network_grid(reps, held.first, threads, progress)?;
        table.held_out = Some(Box::new(held_out));
    }
    Ok(table)
}

/// The table's grid on seeds `first_seed .. first_seed + reps` alone.
fn run_network_grid(
    reps: usize,
    first_seed: u64,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<NetworkTable, crate::error::FieldError> {
    let started = Instant::now();
    let spec = network_sweep(reps, first_seed);
    let specs = spec.run_specs()?;
    let mut runs = spec.queued_runs(&specs);
    let done = AtomicUsize::new(0);
    let cells = run_grid(&specs, threads, &InProcess, &|_, _| {}, &|_, _| {
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, specs.len())
    });
    for (run, cell) in runs.iter_mut().zip(&cells) {
        run.ended(cell);
    }
    let mut systems = aggregate(&spec, &[], &runs);
    // The VSM's reference is constant: its rows are in its own terms, below.
    systems.remove("vsm");
    let vsm = spec
        .links
        .iter()
        .map(|condition| {
            let in_cell = || {
                runs.iter().zip(&cells).filter(|(r, _)| {
                    r.scenario == "vsm" && r.network.as_deref() == Some(&condition.name)
                })
            };
            let cases: Vec<VsmCase> = in_cell()
                .map(|(r, c)| vsm_case(c, r.state == Phase::FINISHED))
                .collect();
            let worst = VsmCase::worst(&cases);
            VsmNetworkRow {
                network: condition.name.clone(),
                holds: worst.holds(),
                worst,
                diverged: in_cell()
                    .filter(|(r, _)| r.state != Phase::FINISHED)
                    .count(),
            }
        })
        .collect();
    Ok(NetworkTable {
        comparisons: comparisons(&systems),
        systems,
        vsm,
        reps,
        first_seed,
        fitted: network_fitted(),
        held_out: None,
        runs: specs.len(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// The figures of [`NetworkTable::comparisons`], from the rows.
pub fn comparisons(systems: &BTreeMap<String, Vec<TableRow>>) -> Vec<NetworkComparison> {
    let mut out = Vec::new();
    for (system, rows) in systems {
        let row = |name: &str| rows.iter().find(|r| r.network.as_deref() == Some(name));
        let mut compare = |what: String, a: Option<&TableRow>, b: Option<&TableRow>| {
            if let (Some(a), Some(b)) = (a, b) {
                out.push(NetworkComparison {
                    system: system.clone(),
                    what,
                    value: a.pcte.nrmse.mean,
                    baseline: b.pcte.nrmse.mean,
                    ratio: a.pcte.nrmse.mean / b.pcte.nrmse.mean,
                    diverged: [a.diverged, b.diverged],
                });
            }
        };
        for condition in network_conditions() {
            if let Some(base) = condition.name.strip_suffix(" / comp on") {
                compare(
                    format!("{base}: comp on / comp off"),
                    row(&condition.name),
                    row(&format!("{base} / comp off")),
                );
            }
        }
        compare(
            "burst (0.8, 0.7) / bernoulli (0.8, 0.7)".into(),
            row("burst (0.8, 0.7)"),
            row("bernoulli (0.8, 0.7)"),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bursty_links_lose_as_much_as_bernoulli_on_average() {
        for gamma in [0.7, 0.8] {
            let p = bursty(gamma, 0).delivery_probability();
            assert!((p - gamma).abs() < 1e-12, "{gamma}: {p}");
        }
    }

    /// The figure on two seeds: MIMO with 50 steps of delay on both
    /// links tracks with compensation (and its dead-time command weight) and
    /// falls apart without; seed 0 diverges off, seed 1 finishes off with a
    /// PCTE NRMSE in the thousands.
    #[test]
    fn mimo_with_fifty_steps_of_delay_tracks_only_with_compensation() {
        use crate::run::Outcome;
        let delay = delay(50, 0);
        let run = |seed: u64, compensation: bool| {
            let mut spec = crate::scenario::RunSpec::new("mimo", 1.0, 1.0, seed).with_links(
                crate::scenario::NetworkLinks {
                    sensor: delay,
                    actuator: delay,
                },
            );
            spec.controller = Some(crate::scenario::ControllerOverrides {
                delay_compensation: Some(compensation),
                ..Default::default()
            });
            crate::sim::simulate(&spec.resolve().unwrap()).unwrap()
        };
        for seed in [0, 1] {
            let on = run(seed, true);
            let off = run(seed, false);
            assert_eq!(
                on.ending.outcome,
                Outcome::Finished,
                "seed {seed}: {:?}",
                on.ending
            );
            let pcte_on = on.metrics.tracking.pcte.nrmse;
            assert!(
                pcte_on < 0.05,
                "seed {seed}: PCTE NRMSE {pcte_on} with compensation"
            );
            let off_tracks = off.ending.outcome == Outcome::Finished
                && off.metrics.tracking.pcte.nrmse <= 2.0 * pcte_on;
            assert!(
                !off_tracks,
                "seed {seed}: without compensation {:?}, {:?}",
                off.ending, off.metrics.tracking.pcte
            );
        }
    }

    #[test]
    fn the_grid_is_a_valid_sweep_with_unique_names() {
        let spec = network_sweep(5, 0);
        let specs = spec.run_specs().unwrap();
        let conditions = network_conditions();
        // 5 pairs, 1 burst, (3 delays × 2 jitters + delay+burst) × on/off.
        assert_eq!(conditions.len(), 5 + 1 + 7 * 2);
        assert_eq!(specs.len(), 3 * conditions.len() * 5);
        let runs = spec.queued_runs(&specs);
        assert_eq!(runs[0].network.as_deref(), Some("bernoulli (1, 1)"));
        assert_eq!(
            runs.last().unwrap().network.as_deref(),
            Some("delay 20 + burst (0.8, 0.7) / comp off")
        );
        // The Bernoulli cells are the paper's runs, bit for bit the same specs' links.
        let paper = crate::scenario::RunSpec::new("simo", 0.8, 0.7, 0)
            .resolve()
            .unwrap();
        let ours = specs
            .iter()
            .zip(&runs)
            .find(|(_, r)| r.network.as_deref() == Some("bernoulli (0.8, 0.7)"))
            .unwrap()
            .0
            .resolve()
            .unwrap();
        assert_eq!(ours.links, paper.links);
        assert_eq!(ours.controller, paper.controller);
    }
}

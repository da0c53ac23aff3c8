//! `aic compare`: AIC against the baselines ([`crate::control`]) on the
//! same lossy links — systems × networks × what a lost command does ×
//! controllers × seeds, every run in process.
//!
//! Common random numbers: a run's links and initial state come from its
//! seed alone (the link streams are apart from the controller's weights,
//! [`crate::rng`]), so for one seed every controller meets the same
//! losses, delays and start; the comparison is paired by seed.
//!
//! Per cell (system, network, `on_loss`, controller): OTE/PCTE NRMSE and
//! PCC with 95 % t intervals, settle time, control effort `∫‖u‖² dt` of the
//! commands applied, and how many runs diverged; for the VSM its own terms
//! (last-quarter and maximum |ω − 50|, loss of synchronism). Per
//! controller against AIC in the same cell: the mean paired difference of
//! the system's score with a 95 % paired bootstrap interval (seeded: the
//! table reproduces) and the win rate.
//!
//! The score is the PCTE NRMSE for a tracking system and the last-quarter
//! |ω − 50| (Hz) for the VSM. A run that diverged, or whose score is not a
//! number, scores at least [`DIVERGED_SCORE`] and at least the worst score
//! of any run that finished on the same system and network: it is counted,
//! never dropped, and does no better than any run that did not diverge.
//!
//! Runs that are the same by construction are run once: on a network
//! without actuator loss (`γ̄_c = 1`, no jitter) a lost command never
//! happens, so `hold` would repeat `zero`'s runs bit for bit and such a
//! network is run with `zero` only; on a sensor link that never loses or
//! delays a sample, `aic_hold` is AIC, and its cell shows AIC's runs (a test
//! checks the identity).

pub mod stats;

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::control::ControllerKind;
use crate::error::FieldError;
use crate::link::{LinkSpec, OnLoss};
use crate::model::family::{members, FamilyRange};
use crate::model::PlantCatalog;
use crate::run::Outcome;
use crate::scenario::{ControllerOverrides, NetworkLinks, RunSpec};
use crate::sweep::{parallel_map, PAPER_PAIRS};
use stats::{mean_ci95, paired_bootstrap_ci, win_rate, MeanCi, BOOTSTRAP_RESAMPLES};

/// The score of a run that diverged or has no finite score: no better than
/// an NRMSE of 1 (an error as large as the reference's range) or 1 Hz off.
pub const DIVERGED_SCORE: f64 = 1.0;

/// Members of the family's test range that `--all` adds.
pub const FAMILY_SAMPLE: usize = 8;

/// The systems of the default grid.
pub const DEFAULT_SYSTEMS: [&str; 3] = ["simo", "mimo", "vsm"];

/// How to run a comparison.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// Seeds `first_seed .. first_seed + seeds` per cell.
    pub seeds: u64,
    pub first_seed: u64,
    pub threads: usize,
    /// Also the unseen-plant suite and [`FAMILY_SAMPLE`] members of the
    /// family's test range.
    pub all: bool,
    /// What a lost command does, each crossed with every controller.
    pub on_loss: Vec<OnLoss>,
    /// The controllers (every one that applies to a system when empty).
    pub controllers: Vec<ControllerKind>,
    /// The systems ([`DEFAULT_SYSTEMS`], and with `all` the suite's and
    /// the family's sample, when empty).
    pub systems: Vec<String>,
    pub networks: CompareGrid,
}

/// Which networks a comparison runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum CompareGrid {
    /// The paper's pairs, a burst and a 20-step delay ([`compare_networks`]).
    #[default]
    Paper,
    /// The conditions of `aic network` ([`crate::network::network_conditions`]),
    /// delay compensation on (AIC's default): bursts, delays of 5, 20 and
    /// 50 steps with and without jitter, delay with bursts.
    Network,
}

impl CompareGrid {
    pub fn networks(self) -> Vec<CompareNetwork> {
        match self {
            CompareGrid::Paper => compare_networks(),
            CompareGrid::Network => crate::network::network_conditions()
                .into_iter()
                .filter(|c| c.delay_compensation)
                .map(|c| CompareNetwork {
                    name: c.name.trim_end_matches(" / comp on").to_string(),
                    links: NetworkLinks {
                        sensor: c.sensor,
                        actuator: c.actuator,
                    },
                })
                .collect(),
        }
    }
}

impl CompareOptions {
    pub fn new(seeds: u64, threads: usize) -> Self {
        Self {
            seeds,
            first_seed: 0,
            threads,
            all: false,
            on_loss: vec![OnLoss::Zero, OnLoss::Hold],
            controllers: Vec::new(),
            systems: Vec::new(),
            networks: CompareGrid::Paper,
        }
    }
}

/// One network of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct CompareNetwork {
    pub name: String,
    pub links: NetworkLinks,
}

/// The paper's five Bernoulli pairs, bursty loss at the mean of (0.8, 0.7)
/// and a 20-step delay on both links.
pub fn compare_networks() -> Vec<CompareNetwork> {
    let mut networks: Vec<CompareNetwork> = PAPER_PAIRS
        .iter()
        .map(|&(gs, gc)| CompareNetwork {
            name: format!("({gs}, {gc})"),
            links: NetworkLinks::bernoulli(gs, gc),
        })
        .collect();
    networks.push(CompareNetwork {
        name: "burst (0.8, 0.7)".into(),
        links: NetworkLinks {
            sensor: crate::network::bursty(0.8, 0),
            actuator: crate::network::bursty(0.7, 0),
        },
    });
    let delay = LinkSpec::Delay {
        on_loss: OnLoss::Zero,
        delay_steps: 20,
        jitter_steps: 0,
    };
    networks.push(CompareNetwork {
        name: "delay 20".into(),
        links: NetworkLinks {
            sensor: delay,
            actuator: delay,
        },
    });
    networks
}

/// The actuator link of `link` with `on_loss` set.
fn with_on_loss(link: LinkSpec, on_loss: OnLoss) -> LinkSpec {
    let mut link = link;
    match &mut link {
        LinkSpec::Bernoulli { on_loss: o, .. }
        | LinkSpec::GilbertElliott { on_loss: o, .. }
        | LinkSpec::Delay { on_loss: o, .. } => *o = on_loss,
    }
    link
}

/// Whether a command can go missing on `link` (else `hold` is `zero`).
fn commands_can_be_lost(link: &LinkSpec) -> bool {
    link.delivery_probability() < 1.0 || link.jitter_steps() > 0
}

/// Whether a sample can be missing on `link` (else `aic_hold` is `aic`).
fn samples_can_be_lost(link: &LinkSpec) -> bool {
    link.delivery_probability() < 1.0 || link.delay_steps() > 0 || link.jitter_steps() > 0
}

/// The controllers that apply to a system: `vsm_droop` only to the VSM.
fn controllers_for(system: &str, asked: &[ControllerKind]) -> Vec<ControllerKind> {
    let all: Vec<ControllerKind> = if asked.is_empty() {
        ControllerKind::ALL.to_vec()
    } else {
        asked.to_vec()
    };
    all.into_iter()
        .filter(|k| *k != ControllerKind::VsmDroop || system == "vsm")
        .collect()
}

/// Figures of one run, as the cell needs them.
#[derive(Debug, Clone, Copy)]
struct RunFigures {
    finished: bool,
    score: f64,
    ote_nrmse: f64,
    ote_pcc: f64,
    pcte_nrmse: f64,
    pcte_pcc: f64,
    settle_s: f64,
    effort: f64,
    vsm: Option<(f64, f64, bool)>,
}

/// The VSM's own figures of a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct VsmCellFigures {
    /// Last-quarter max |ω − 50|, Hz.
    pub final_dev_hz: MeanCi,
    /// Max |ω − 50| over the run, Hz.
    pub max_dev_hz: MeanCi,
    /// Runs that lost synchronism.
    pub lost_sync: usize,
}

/// A controller against AIC in one cell, paired by seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct VersusAic {
    /// Mean of (this controller's score − AIC's) with its 95 % paired
    /// bootstrap interval: below zero, this controller did better.
    pub score_difference: MeanCi,
    /// Share of seeds this controller scored lower than AIC (ties half).
    pub win_rate: f64,
}

/// One controller on one system, network and `on_loss`, over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CompareCell {
    pub network: String,
    pub on_loss: OnLoss,
    pub controller: ControllerKind,
    pub runs: usize,
    /// Runs that diverged (counted in every figure, never dropped).
    pub diverged: usize,
    /// The system's score (see `CompareSystem::score`), per seed.
    pub score: Vec<f64>,
    pub score_mean: MeanCi,
    /// The worst seed's score.
    pub score_max: f64,
    pub ote_nrmse: MeanCi,
    pub ote_pcc: MeanCi,
    pub pcte_nrmse: MeanCi,
    pub pcte_pcc: MeanCi,
    /// Settle time, s; a run that never settled counts with its full length.
    pub settle_s: MeanCi,
    /// `∫‖u‖² dt` of the commands the plant applied.
    pub effort: MeanCi,
    /// The VSM's own terms (its tracking figures above are of a constant
    /// reference and mean little).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vsm: Option<VsmCellFigures>,
    /// Against AIC in the same cell; absent for AIC itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub versus_aic: Option<VersusAic>,
}

/// One system's cells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CompareSystem {
    pub name: String,
    /// What a run is scored by: `pcte_nrmse` or, for the VSM,
    /// `final_dev_hz` (last-quarter |ω − 50|).
    pub score: String,
    pub cells: Vec<CompareCell>,
}

/// `aic compare --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CompareReport {
    pub systems: Vec<CompareSystem>,
    pub networks: Vec<String>,
    pub first_seed: u64,
    pub seeds: u64,
    /// The bootstrap's resamples (seeded by `first_seed`).
    pub bootstrap_resamples: usize,
    pub runs: usize,
    pub wall_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error("seeds must be ≥ 1")]
    NoSeeds,
    #[error("run of `{system}` with `{controller}` on `{network}`: {error}")]
    Run {
        system: String,
        controller: ControllerKind,
        network: String,
        error: String,
    },
    #[error(transparent)]
    Catalog(#[from] FieldError),
}

/// One run of the grid.
#[derive(Debug, Clone)]
struct Job {
    system: usize,
    network: usize,
    on_loss: OnLoss,
    controller: ControllerKind,
    seed: u64,
}

/// The spec of one run: the links with `on_loss`, the controller's kind
/// (none for AIC, so that its runs are the ones every other table has).
pub fn compare_spec(
    system: &str,
    links: NetworkLinks,
    on_loss: OnLoss,
    controller: ControllerKind,
    seed: u64,
) -> RunSpec {
    let links = NetworkLinks {
        sensor: links.sensor,
        actuator: with_on_loss(links.actuator, on_loss),
    };
    let mut spec = RunSpec::new(system, 1.0, 1.0, seed).with_links(links);
    if controller != ControllerKind::Aic {
        spec.controller = Some(ControllerOverrides {
            kind: Some(controller.into()),
            ..Default::default()
        });
    }
    spec
}

/// Runs the comparison.
pub fn run_compare(
    options: &CompareOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<CompareReport, CompareError> {
    if options.seeds == 0 {
        return Err(CompareError::NoSeeds);
    }
    let Some(end_seed) = options.first_seed.checked_add(options.seeds) else {
        return Err(CompareError::Catalog(FieldError::new(
            "first_seed",
            "first_seed + seeds must fit in 64 bits",
        )));
    };
    let started = Instant::now();
    let mut catalog = PlantCatalog::presets();
    let mut systems: Vec<String> = DEFAULT_SYSTEMS.iter().map(|s| s.to_string()).collect();
    if options.all || !options.systems.is_empty() {
        catalog = catalog.with_suite();
        systems.extend(
            crate::model::suite::suite()
                .iter()
                .map(|e| e.model.name.clone()),
        );
        for m in members(FamilyRange::Test, FAMILY_SAMPLE) {
            systems.push(m.entry.model.name.clone());
            catalog = catalog.with(m.entry)?;
        }
    }
    if !options.systems.is_empty() {
        if let Some(unknown) = options.systems.iter().find(|s| !systems.contains(s)) {
            return Err(CompareError::Catalog(FieldError::new(
                "system",
                format!("unknown system `{unknown}` (known: {})", systems.join(", ")),
            )));
        }
        systems = options.systems.clone();
    }
    let networks = options.networks.networks();
    let mut jobs = Vec::new();
    for (s, system) in systems.iter().enumerate() {
        for (n, network) in networks.iter().enumerate() {
            for &on_loss in &options.on_loss {
                if on_loss != OnLoss::Zero && !commands_can_be_lost(&network.links.actuator) {
                    continue;
                }
                for controller in controllers_for(system, &options.controllers) {
                    if controller == ControllerKind::AicHold
                        && !samples_can_be_lost(&network.links.sensor)
                    {
                        continue;
                    }
                    for seed in options.first_seed..end_seed {
                        jobs.push(Job {
                            system: s,
                            network: n,
                            on_loss,
                            controller,
                            seed,
                        });
                    }
                }
            }
        }
    }
    let results = parallel_map(
        &jobs,
        options.threads,
        |job| {
            let spec = compare_spec(
                &systems[job.system],
                networks[job.network].links,
                job.on_loss,
                job.controller,
                job.seed,
            );
            catalog
                .simulate(&spec)
                .map(|(run, result)| figures(&result, run.scenario.dt_s, run.scenario.duration_s))
                .map_err(|e| CompareError::Run {
                    system: systems[job.system].clone(),
                    controller: job.controller,
                    network: networks[job.network].name.clone(),
                    error: e.to_string(),
                })
        },
        progress,
    );
    let mut figures_of = Vec::with_capacity(jobs.len());
    for r in results {
        figures_of.push(r?);
    }
    score_diverged_runs_last(&jobs, &mut figures_of);
    let mut report_systems = Vec::new();
    for (s, system) in systems.iter().enumerate() {
        let mut cells = Vec::new();
        let mut synchronous = false;
        for (n, network) in networks.iter().enumerate() {
            for &on_loss in &options.on_loss {
                let in_cell = |j: &Job, c: ControllerKind| {
                    j.system == s && j.network == n && j.on_loss == on_loss && j.controller == c
                };
                let runs_of = |c: ControllerKind| -> Vec<RunFigures> {
                    jobs.iter()
                        .zip(&figures_of)
                        .filter(|(j, _)| in_cell(j, c))
                        .map(|(_, f)| *f)
                        .collect()
                };
                let aic = runs_of(ControllerKind::Aic);
                for controller in controllers_for(system, &options.controllers) {
                    let runs = match controller {
                        // Never a lost sample: the ablation's runs are AIC's, bit for bit.
                        ControllerKind::AicHold if !samples_can_be_lost(&network.links.sensor) => {
                            aic.clone()
                        }
                        _ => runs_of(controller),
                    };
                    if runs.is_empty() {
                        continue;
                    }
                    synchronous |= runs.iter().any(|r| r.vsm.is_some());
                    // A stream per cell: a cell's interval is the same whatever
                    // else the grid runs.
                    let mut bootstrap = crate::rng::stream(
                        cell_seed(
                            options.first_seed,
                            system,
                            &network.name,
                            on_loss,
                            controller,
                        ),
                        crate::rng::Stream::Comparison,
                    );
                    let versus_aic = (controller != ControllerKind::Aic && aic.len() == runs.len())
                        .then(|| versus(&runs, &aic, &mut bootstrap));
                    cells.push(cell(&network.name, on_loss, controller, &runs, versus_aic));
                }
            }
        }
        report_systems.push(CompareSystem {
            name: system.clone(),
            score: if synchronous {
                "final_dev_hz"
            } else {
                "pcte_nrmse"
            }
            .into(),
            cells,
        });
    }
    Ok(CompareReport {
        systems: report_systems,
        networks: networks.iter().map(|n| n.name.clone()).collect(),
        first_seed: options.first_seed,
        seeds: options.seeds,
        bootstrap_resamples: BOOTSTRAP_RESAMPLES,
        runs: jobs.len(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// The seed of a cell's bootstrap: the comparison's first seed and the
/// cell's names, hashed (FNV-1a, stable across platforms and releases).
fn cell_seed(
    first_seed: u64,
    system: &str,
    network: &str,
    on_loss: OnLoss,
    controller: ControllerKind,
) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325 ^ first_seed;
    for part in [system, network, on_loss.name(), controller.name()] {
        for byte in part.bytes().chain([0xff]) {
            hash = (hash ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    hash
}

/// A run that diverged, or has no finite score, scores no better than
/// [`DIVERGED_SCORE`] and than the worst run that finished on the same
/// system and network (any controller): it does no better than any run
/// that did not diverge, and is still counted.
fn score_diverged_runs_last(jobs: &[Job], figures: &mut [RunFigures]) {
    let mut worst: std::collections::HashMap<(usize, usize), f64> = Default::default();
    for (job, f) in jobs.iter().zip(figures.iter()) {
        if f.finished && f.score.is_finite() {
            let w = worst.entry((job.system, job.network)).or_insert(0.0);
            *w = w.max(f.score);
        }
    }
    for (job, f) in jobs.iter().zip(figures.iter_mut()) {
        if !(f.finished && f.score.is_finite()) {
            let floor = worst
                .get(&(job.system, job.network))
                .copied()
                .unwrap_or(0.0)
                .max(DIVERGED_SCORE);
            f.score = if f.score.is_finite() {
                f.score.max(floor)
            } else {
                floor
            };
        }
    }
}

/// The figures of one run; `dt_s` and `duration_s` are the run's.
fn figures(result: &crate::sim::RunResult, dt_s: f64, duration_s: f64) -> RunFigures {
    let finished = result.ending.outcome == Outcome::Finished;
    let m = &result.metrics;
    let vsm = m
        .vsm
        .as_ref()
        .map(|v| (v.final_dev_hz, v.max_dev_hz, v.lost_sync));
    let raw = match vsm {
        Some((final_dev, _, _)) => final_dev,
        None => m.tracking.pcte.nrmse,
    };
    // A diverged run's floor is set once the grid has run
    // ([`score_diverged_runs_last`]).
    let score = if raw.is_finite() { raw } else { f64::NAN };
    RunFigures {
        finished,
        score,
        ote_nrmse: m.tracking.ote.nrmse,
        ote_pcc: m.tracking.ote.pcc,
        pcte_nrmse: m.tracking.pcte.nrmse,
        pcte_pcc: m.tracking.pcte.pcc,
        settle_s: m.tracking.settle_s.unwrap_or(duration_s),
        effort: crate::metrics::control_effort(&result.trajectory.u_applied, dt_s),
        vsm,
    }
}

fn versus(runs: &[RunFigures], aic: &[RunFigures], rng: &mut crate::rng::StreamRng) -> VersusAic {
    let mine: Vec<f64> = runs.iter().map(|r| r.score).collect();
    let theirs: Vec<f64> = aic.iter().map(|r| r.score).collect();
    let d: Vec<f64> = mine.iter().zip(&theirs).map(|(a, b)| a - b).collect();
    VersusAic {
        score_difference: paired_bootstrap_ci(&d, BOOTSTRAP_RESAMPLES, rng),
        win_rate: win_rate(&mine, &theirs),
    }
}

fn cell(
    network: &str,
    on_loss: OnLoss,
    controller: ControllerKind,
    runs: &[RunFigures],
    versus_aic: Option<VersusAic>,
) -> CompareCell {
    let of = |f: &dyn Fn(&RunFigures) -> f64| mean_ci95(&runs.iter().map(f).collect::<Vec<_>>());
    let score: Vec<f64> = runs.iter().map(|r| r.score).collect();
    let vsm = runs
        .iter()
        .all(|r| r.vsm.is_some())
        .then(|| VsmCellFigures {
            final_dev_hz: of(&|r| r.vsm.map_or(f64::NAN, |v| v.0)),
            max_dev_hz: of(&|r| r.vsm.map_or(f64::NAN, |v| v.1)),
            lost_sync: runs.iter().filter(|r| r.vsm.is_some_and(|v| v.2)).count(),
        });
    CompareCell {
        network: network.to_string(),
        on_loss,
        controller,
        runs: runs.len(),
        diverged: runs.iter().filter(|r| !r.finished).count(),
        score_mean: mean_ci95(&score),
        score_max: score.iter().copied().fold(f64::NAN, f64::max),
        score,
        ote_nrmse: of(&|r| r.ote_nrmse),
        ote_pcc: of(&|r| r.ote_pcc),
        pcte_nrmse: of(&|r| r.pcte_nrmse),
        pcte_pcc: of(&|r| r.pcte_pcc),
        settle_s: of(&|r| r.settle_s),
        effort: of(&|r| r.effort),
        vsm,
        versus_aic,
    }
}

#[cfg(test)]
mod tests;

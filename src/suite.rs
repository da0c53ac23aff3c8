//! The unseen-plant suite run in process (`aic suite`): every suite plant
//! ([`crate::model::suite`]) × dropout pair × seed with the default
//! controller and nothing else, aggregated as the paper's table is (mean and
//! max of OTE and PCTE NRMSE/PCC, settle time, diverged runs); and SIMO and
//! MIMO with the default controller beside their presets.
//!
//! A run is seeded exactly as [`crate::sim::simulate_observed`] seeds one
//! (initial weights from the seed's `ControllerWeights` stream, links from
//! its link streams), so every figure is reproducible and a preset run here is
//! the same run, to the bit, as `aic simulate`'s. Runs are independent and
//! spread over threads; the result does not depend on their number.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::aic::defaults::DefaultRule;
use crate::aic::{AicConfig, Controller};
use crate::error::FieldError;
use crate::metrics::Stat;
use crate::model::suite::suite;
use crate::model::{ModelDescription, PlantEntry};
use crate::plants::Plant;
use crate::rng::{stream, Stream};
use crate::run::{EndOfStep, Outcome};
use crate::scenario::{scenario, NetworkLinks, RunSpec};
use crate::sim::{run_loop, NoObserver, RunResult};
use crate::table::{
    aggregate_metrics, fitted_on_any, held_out_seeds, presets_fitted, FittedOn, SeedRange, TableRow,
};

/// The dropout pairs `(γ̄_s, γ̄_c)` of the suite.
pub const SUITE_PAIRS: [(f64, f64); 2] = [(1.0, 1.0), (0.8, 0.7)];

/// The presets compared with the default controller.
pub const COMPARED_PRESETS: [&str; 2] = ["simo", "mimo"];

/// What the suite must reach on every plant and pair (mean over seeds), no
/// run diverging.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SuiteTargets {
    /// PCTE NRMSE mean at most this.
    pub pcte_nrmse_mean_max: f64,
    /// PCTE PCC mean at least this.
    pub pcte_pcc_mean_min: f64,
    /// The default controller's PCTE NRMSE mean on a preset's system at most
    /// this many times the preset's (a goal, not a requirement).
    pub preset_ratio_goal: f64,
}

/// The targets.
pub const TARGETS: SuiteTargets = SuiteTargets {
    pcte_nrmse_mean_max: 0.05,
    pcte_pcc_mean_min: 0.99,
    preset_ratio_goal: 2.0,
};

/// One suite plant at one dropout pair over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SuiteRow {
    pub model: String,
    pub n_x: usize,
    pub n_u: usize,
    #[serde(flatten)]
    pub stats: TableRow,
    /// The worst (lowest) PCTE PCC over the seeds.
    pub pcte_pcc_min: f64,
    /// The worst (lowest) OTE PCC over the seeds.
    pub ote_pcc_min: f64,
    /// Whether the row meets [`SuiteTargets`] (PCTE NRMSE and PCC means, no divergence).
    pub meets_targets: bool,
}

/// A preset's system at one dropout pair: the default controller beside the preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PresetComparison {
    pub scenario: String,
    pub gamma_s: f64,
    pub gamma_c: f64,
    /// With the default controller (built from the model's description alone).
    pub default: TableRow,
    /// With the scenario's tuned preset.
    pub preset: TableRow,
    /// Default's PCTE NRMSE mean over the preset's.
    pub pcte_nrmse_ratio: f64,
    /// Default's OTE NRMSE mean over the preset's.
    pub ote_nrmse_ratio: f64,
}

/// Everything `aic suite` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SuiteReport {
    /// Per plant and pair.
    pub rows: Vec<SuiteRow>,
    /// SIMO and MIMO: the default controller against the presets.
    pub presets: Vec<PresetComparison>,
    pub targets: SuiteTargets,
    /// Every row meets the targets.
    pub all_meet_targets: bool,
    pub reps: usize,
    /// Seeds `first_seed .. first_seed + reps`.
    pub first_seed: u64,
    /// The default rule (and the presets compared with it) and the seeds
    /// they were fitted on.
    pub fitted: Vec<FittedOn>,
    /// The same suite on seeds nothing was fitted on, when the asked seeds
    /// include fitted ones and held-out seeds were asked for (its own
    /// `held_out` is `null`).
    pub held_out: Option<Box<SuiteReport>>,
    pub wall_s: f64,
}

/// The seeds the default rule ([`DefaultRule::STANDARD`]) was iterated on:
/// `aic suite`'s seeds 0–4, the ones CI checks (docs/results.md).
pub const DEFAULT_RULE_FITTED: SeedRange = SeedRange::new(0, 5);

/// What the suite's figures rest on: the default rule, and the presets its
/// comparison rows set it against.
pub fn suite_fitted() -> Vec<FittedOn> {
    let mut fitted = vec![FittedOn {
        what: "the default controller's rule DefaultRule::STANDARD (src/aic/defaults.rs), \
               iterated on this suite"
            .into(),
        seeds: vec![DEFAULT_RULE_FITTED],
    }];
    fitted.extend(presets_fitted());
    fitted
}

#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("reps must be ≥ 1")]
    NoReps,
    /// A model or its controller is invalid (the field is named).
    #[error("model `{model}`: {error}")]
    Model { model: String, error: FieldError },
}

/// How to run the suite.
#[derive(Debug, Clone)]
pub struct SuiteOptions {
    pub reps: usize,
    pub first_seed: u64,
    pub threads: usize,
    /// Also run SIMO and MIMO with the default controller and their presets.
    pub presets: bool,
    /// The rule behind the default controller ([`DefaultRule::STANDARD`]
    /// but in experiments with the rule).
    pub rule: DefaultRule,
    /// When the seeds include ones the rule was fitted on, also run this
    /// many held-out seeds ([`SuiteReport::held_out`]); 0: none.
    pub held_out_seeds: u64,
}

impl SuiteOptions {
    /// Seeds `0..reps` with the default controller, on `threads` threads.
    pub fn new(reps: usize, threads: usize) -> Self {
        Self {
            reps,
            first_seed: 0,
            threads,
            presets: true,
            rule: DefaultRule::STANDARD,
            held_out_seeds: 0,
        }
    }
}

/// One run of `plant` as `model` describes it, with `config`, seeded as
/// [`crate::sim::simulate_observed`] seeds a run.
pub fn run_model(
    model: &ModelDescription,
    plant: &dyn Plant,
    config: AicConfig,
    links: NetworkLinks,
    seed: u64,
) -> Result<RunResult, FieldError> {
    let mut weights = stream(seed, Stream::ControllerWeights);
    let mut controller = crate::control::AicLaw::new(
        Controller::new(config, model.reference.clone(), &mut weights).map_err(|e| {
            let field = format!("controller.{}", e.field);
            e.at(field)
        })?,
    );
    Ok(run_loop(
        plant,
        &model.initial_state(),
        model.dt_s,
        model.steps(),
        links,
        seed,
        EndOfStep::new(model.divergence_bound()),
        &model.reference,
        Some(&mut controller),
        &mut NoObserver,
    ))
}

/// One run of the default controller (with the model's hints) on an entry.
pub fn run_default(
    entry: &PlantEntry,
    gamma_s: f64,
    gamma_c: f64,
    seed: u64,
) -> Result<RunResult, FieldError> {
    run_by_rule(entry, &DefaultRule::STANDARD, gamma_s, gamma_c, seed)
}

/// [`run_default`] with another rule.
pub fn run_by_rule(
    entry: &PlantEntry,
    rule: &DefaultRule,
    gamma_s: f64,
    gamma_c: f64,
    seed: u64,
) -> Result<RunResult, FieldError> {
    entry.validate()?;
    let config = entry.model.controller_by(rule, gamma_s, gamma_c)?;
    run_model(
        &entry.model,
        entry.plant.as_ref(),
        config,
        NetworkLinks::bernoulli(gamma_s, gamma_c),
        seed,
    )
}

/// The entry a preset's scenario describes: its plant with the description
/// a plant serving it advertises (no hints: the default controller).
pub fn scenario_entry(name: &str) -> Option<PlantEntry> {
    let sc = scenario(name)?;
    Some(PlantEntry {
        model: ModelDescription::of_scenario(&sc),
        plant: sc.plant.shared_simulator()?,
    })
}

/// Which controller a job runs.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Job {
    /// The default controller on suite entry / preset entry `i`.
    Default(usize),
    /// The preset of `COMPARED_PRESETS[i]`.
    Preset(usize),
}

/// One run of the suite: which controller on which entry, the dropout
/// pair, the seed.
type SuiteJob = (Job, (f64, f64), u64);

/// How each run ended: its metrics and whether it finished.
type JobOutcome = Option<(crate::sim::RunMetrics, bool)>;

/// Runs the suite (and the preset comparison), and the held-out suite when
/// asked for and the seeds include fitted ones.
pub fn run_suite(
    options: &SuiteOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SuiteReport, SuiteError> {
    let mut report = run_suite_seeds(options, progress)?;
    let asked = SeedRange::new(options.first_seed, options.reps as u64);
    if options.held_out_seeds > 0 && fitted_on_any(&report.fitted, &asked) {
        let held = held_out_seeds(&asked, &report.fitted, options.held_out_seeds);
        let held_options = SuiteOptions {
            reps: held.count as usize,
            first_seed: held.first,
            held_out_seeds: 0,
            ..options.clone()
        };
        report.held_out = Some(Box::new(run_suite_seeds(&held_options, progress)?));
    }
    Ok(report)
}

/// The suite on `options`' seeds alone.
fn run_suite_seeds(
    options: &SuiteOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SuiteReport, SuiteError> {
    if options.reps == 0 {
        return Err(SuiteError::NoReps);
    }
    let started = Instant::now();
    let mut entries = suite();
    let n_suite = entries.len();
    if options.presets {
        entries.extend(COMPARED_PRESETS.iter().filter_map(|n| scenario_entry(n)));
    }
    for e in &entries {
        e.validate()
            .and_then(|()| e.model.controller_by(&options.rule, 1.0, 1.0).map(drop))
            .map_err(|error| SuiteError::Model {
                model: e.model.name.clone(),
                error,
            })?;
    }
    let jobs = suite_jobs(options, entries.len(), n_suite);
    let outcomes = run_jobs(options, &entries, &jobs, progress);
    let cells = SuiteCells {
        jobs: &jobs,
        outcomes: &outcomes,
    };
    let rows = suite_rows(&cells, &entries[..n_suite]);
    let presets = preset_comparisons(&cells, &entries, n_suite);
    Ok(SuiteReport {
        all_meet_targets: rows.iter().all(|r| r.meets_targets),
        rows,
        presets,
        targets: TARGETS,
        reps: options.reps,
        first_seed: options.first_seed,
        fitted: suite_fitted(),
        held_out: None,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Every run of the suite: each of `n_entries` entries by the default rule
/// × pair × seed, and each of the entries from `n_suite` on (the compared
/// presets) with its preset controller too.
fn suite_jobs(options: &SuiteOptions, n_entries: usize, n_suite: usize) -> Vec<SuiteJob> {
    let seeds: Vec<u64> = (0..options.reps as u64)
        .map(|k| options.first_seed + k)
        .collect();
    let mut jobs = Vec::new();
    for i in 0..n_entries {
        for &pair in &SUITE_PAIRS {
            for &seed in &seeds {
                jobs.push((Job::Default(i), pair, seed));
                if i >= n_suite {
                    jobs.push((Job::Preset(i - n_suite), pair, seed));
                }
            }
        }
    }
    jobs
}

/// Runs `jobs` over `options.threads` threads, each entry and controller
/// checked beforehand; the outcomes in the jobs' order.
fn run_jobs(
    options: &SuiteOptions,
    entries: &[PlantEntry],
    jobs: &[SuiteJob],
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<JobOutcome> {
    let outcomes: Mutex<Vec<JobOutcome>> = Mutex::new(vec![None; jobs.len()]);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..options.threads.max(1) {
            s.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(&(job, (gs, gc), seed)) = jobs.get(k) else {
                    break;
                };
                let result = match job {
                    Job::Default(i) => run_by_rule(&entries[i], &options.rule, gs, gc, seed),
                    Job::Preset(i) => {
                        let run = RunSpec::new(COMPARED_PRESETS[i], gs, gc, seed).resolve();
                        run.and_then(|run| {
                            crate::sim::simulate(&run)
                                .map_err(|e| FieldError::new("controller", e.to_string()))
                        })
                    }
                };
                // Every model and controller was checked above.
                let result = result.expect("a checked run runs");
                let finished = result.ending.outcome == Outcome::Finished;
                outcomes.lock().expect("no run panics")[k] = Some((result.metrics, finished));
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
            });
        }
    });
    outcomes.into_inner().expect("no run panics")
}

/// The suite's runs and how they ended, read by cell (a controller on an
/// entry at a pair, over the seeds).
struct SuiteCells<'a> {
    jobs: &'a [SuiteJob],
    outcomes: &'a [JobOutcome],
}

impl SuiteCells<'_> {
    fn runs_of(&self, job: Job, pair: (f64, f64)) -> Vec<(crate::sim::RunMetrics, bool)> {
        self.jobs
            .iter()
            .zip(self.outcomes)
            .filter(|((j, p, _), _)| *j == job && *p == pair)
            .filter_map(|(_, o)| *o)
            .collect()
    }

    fn cell(&self, job: Job, pair: (f64, f64), duration_s: f64) -> TableRow {
        aggregate_metrics(pair.0, pair.1, &self.runs_of(job, pair), duration_s)
    }

    fn min_of(
        &self,
        job: Job,
        pair: (f64, f64),
        f: &dyn Fn(&crate::sim::RunMetrics) -> f64,
    ) -> f64 {
        self.runs_of(job, pair)
            .iter()
            .map(|(m, _)| f(m))
            .fold(f64::INFINITY, f64::min)
    }
}

/// One row per suite entry and pair, with the default controller.
fn suite_rows(cells: &SuiteCells, suite_entries: &[PlantEntry]) -> Vec<SuiteRow> {
    let mut rows = Vec::new();
    for (i, e) in suite_entries.iter().enumerate() {
        for &pair in &SUITE_PAIRS {
            let stats = cells.cell(Job::Default(i), pair, e.model.duration_s);
            let meets_targets = meets(&stats);
            rows.push(SuiteRow {
                model: e.model.name.clone(),
                n_x: e.model.n_x,
                n_u: e.model.n_u,
                stats,
                pcte_pcc_min: cells.min_of(Job::Default(i), pair, &|m| m.tracking.pcte.pcc),
                ote_pcc_min: cells.min_of(Job::Default(i), pair, &|m| m.tracking.ote.pcc),
                meets_targets,
            });
        }
    }
    rows
}

/// Each compared preset (the entries from `n_suite` on) at each pair: the
/// default controller beside its preset's.
fn preset_comparisons(
    cells: &SuiteCells,
    entries: &[PlantEntry],
    n_suite: usize,
) -> Vec<PresetComparison> {
    let mut presets = Vec::new();
    for (k, e) in entries.iter().enumerate().skip(n_suite) {
        for &pair in &SUITE_PAIRS {
            let default = cells.cell(Job::Default(k), pair, e.model.duration_s);
            let preset = cells.cell(Job::Preset(k - n_suite), pair, e.model.duration_s);
            presets.push(PresetComparison {
                scenario: e.model.name.clone(),
                gamma_s: pair.0,
                gamma_c: pair.1,
                pcte_nrmse_ratio: default.pcte.nrmse.mean / preset.pcte.nrmse.mean,
                ote_nrmse_ratio: default.ote.nrmse.mean / preset.ote.nrmse.mean,
                default,
                preset,
            });
        }
    }
    presets
}

/// Whether a row meets [`TARGETS`] (a NaN figure does not).
pub fn meets(row: &TableRow) -> bool {
    row.pcte.nrmse.mean <= TARGETS.pcte_nrmse_mean_max
        && row.pcte.pcc.mean >= TARGETS.pcte_pcc_mean_min
        && row.diverged == 0
}

/// The worst figures of a report's rows, for a one-line summary.
pub fn worst(rows: &[SuiteRow]) -> (Stat, Stat) {
    let nrmse: Vec<f64> = rows.iter().map(|r| r.stats.pcte.nrmse.mean).collect();
    let pcc: Vec<f64> = rows.iter().map(|r| r.stats.pcte.pcc.mean).collect();
    (Stat::of(&nrmse), Stat::of(&pcc))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A preset's controller run through [`run_model`] is `aic simulate`'s run, to the bit.
    #[test]
    fn run_model_is_simulate() {
        let spec = RunSpec::new("simo", 0.8, 0.7, 3);
        let run = spec.resolve().unwrap();
        let entry = scenario_entry("simo").unwrap();
        let mut short = entry.model.clone();
        short.duration_s = 2.0;
        let mut run_short = run.clone();
        run_short.steps = short.steps();
        let a = crate::sim::simulate(&run_short).unwrap();
        let b = run_model(
            &short,
            entry.plant.as_ref(),
            run.controller.clone(),
            run.links,
            3,
        )
        .unwrap();
        assert_eq!(a.trajectory.digest(), b.trajectory.digest());
    }
}

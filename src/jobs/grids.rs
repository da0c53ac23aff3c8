//! The grid commands — `aic table`, `aic network` (one set of flags),
//! `aic suite` and `aic family` — their flags and the worker count they
//! resolve to.

use super::JobError;
use crate::suite::SuiteOptions;
use crate::table::{Table, TableError};

// `//`, not `///`: clap makes an argument struct's doc comment its command's help.
#[derive(Debug, clap::Args)]
pub struct TableArgs {
    /// Repetitions (seeds) per dropout pair.
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// The first seed; repetitions use seed, seed + 1, …
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct SuiteArgs {
    /// Seeds per plant and dropout pair (seeds 0, 1, …).
    #[arg(long, default_value_t = 5)]
    pub seeds: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Skip SIMO and MIMO's default-vs-preset rows.
    #[arg(long)]
    pub no_presets: bool,
    /// Held-out seeds run beside the asked ones when those include seeds the
    /// default rule was fitted on (0–4); 0: none.
    #[arg(long, default_value_t = 10)]
    pub held_out_seeds: u64,
    #[arg(long)]
    pub json: bool,
}

impl SuiteArgs {
    /// The suite's grid: the seeds, the workers, with or without the presets' rows.
    pub fn options(&self) -> Result<SuiteOptions, JobError> {
        let mut options = SuiteOptions::new(self.seeds, threads(self.threads)?);
        options.presets = !self.no_presets;
        options.held_out_seeds = self.held_out_seeds;
        Ok(options)
    }
}

#[derive(Debug, clap::Args)]
pub struct FamilyArgs {
    /// Members of each seed range.
    #[arg(long, default_value_t = 100)]
    pub n: usize,
    /// A seed range to run (repeatable; default: development and test).
    #[arg(long, value_enum)]
    pub range: Vec<crate::model::family::FamilyRange>,
    /// Run seeds per member and dropout pair (seeds 0, 1, …).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Changes to the default rule's constants, as JSON (`{"a_c_min": 1}`):
    /// experiments with the rule as a whole, on the development range.
    #[arg(long)]
    pub rule: Option<String>,
    #[arg(long)]
    pub json: bool,
}

impl FamilyArgs {
    /// The family's grid: ranges, seeds, workers and the rule.
    pub fn options(&self) -> Result<crate::family::FamilyOptions, JobError> {
        use crate::model::family::FamilyRange;
        let rule = match &self.rule {
            Some(json) => crate::aic::defaults::DefaultRule::STANDARD
                .with_json(json)
                .map_err(JobError::Rule)?,
            None => crate::aic::defaults::DefaultRule::STANDARD,
        };
        Ok(crate::family::FamilyOptions {
            n: self.n,
            ranges: if self.range.is_empty() {
                vec![FamilyRange::Development, FamilyRange::Test]
            } else {
                self.range.clone()
            },
            seeds: self.seeds,
            threads: threads(self.threads)?,
            rule,
        })
    }
}

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Seeds per cell (seeds first, first + 1, …).
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    /// The first seed.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Also the unseen-plant suite and a sample of the plant family's test range.
    #[arg(long)]
    pub all: bool,
    /// Controllers to run (repeatable; default: every one that applies).
    #[arg(long, value_enum)]
    pub controller: Vec<crate::control::ControllerKind>,
    /// What a lost command does (repeatable; default: zero and hold).
    #[arg(long, value_enum)]
    pub on_loss: Vec<crate::link::OnLoss>,
    /// Systems to run (repeatable: simo, mimo, vsm, a suite model or a
    /// family member's name; default: simo, mimo, vsm, and with --all more).
    #[arg(long)]
    pub system: Vec<String>,
    /// The networks: the paper's pairs with a burst and a delay, or the
    /// conditions of `aic network`.
    #[arg(long, value_enum, default_value_t)]
    pub networks: crate::compare::CompareGrid,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long)]
    pub json: bool,
}

impl CompareArgs {
    pub fn options(&self) -> Result<crate::compare::CompareOptions, JobError> {
        let mut options = crate::compare::CompareOptions::new(self.seeds, threads(self.threads)?);
        options.first_seed = self.first_seed;
        options.all = self.all;
        options.controllers = self.controller.clone();
        options.systems = self.system.clone();
        options.networks = self.networks;
        if !self.on_loss.is_empty() {
            options.on_loss = self.on_loss.clone();
        }
        Ok(options)
    }
}

/// `--threads`: all cores when `None`.
fn threads(requested: Option<usize>) -> Result<usize, JobError> {
    match requested {
        Some(0) => Err(JobError::NoThreads),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

/// `aic table`: [`run_table`](crate::table::run_table) on `threads` threads,
/// all cores when `None`.
pub fn run_table(
    reps: usize,
    first_seed: u64,
    threads: Option<usize>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Table, JobError> {
    let threads = self::threads(threads)?;
    Ok(crate::table::run_table(
        reps, first_seed, threads, progress,
    )?)
}

/// `aic network`: [`run_network`](crate::network::run_network) on `threads`
/// threads, all cores when `None`.
pub fn run_network(
    reps: usize,
    first_seed: u64,
    threads: Option<usize>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<crate::network::NetworkTable, JobError> {
    if reps == 0 {
        return Err(JobError::Table(TableError::NoReps));
    }
    let threads = self::threads(threads)?;
    crate::network::run_network(reps, first_seed, threads, progress).map_err(JobError::Grid)
}

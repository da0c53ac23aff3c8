//! The paper's Table "tab:eval1" (five dropout pairs × repetitions × SIMO and
//! MIMO, MAX/MEAN/STD of NRMSE and PCC for OTE and PCTE, mean settle time),
//! the paper's own numbers to print beside ours, and the VSM case (no control
//! vs AIC). The table is a sweep ([`crate::sweep`]) run in process: the same
//! grid runner and the same aggregation as `POST /sweeps`. Runs are
//! independent, so they are spread over threads; the result does not depend
//! on the number of threads.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::metrics::Stat;
use crate::scenario::{RunSpec, SpecError};
use crate::sim::{RunResult, Trajectory};
use crate::sweep::{aggregate, run_grid, CellRun, InProcess, SweepRun, SweepSpec};
// The rows are a sweep's: the table's own paths for them stay.
pub use crate::sweep::{aggregate_metrics, AccuracyStats, TableRow, PAPER_PAIRS};

/// The VSM case's dropout pair.
pub const VSM_PAIR: (f64, f64) = (0.8, 0.7);

// The VSM's own terms are the core's.
pub use crate::metrics::{VsmCase, VSM_BAND_HZ};

/// The paper's published numbers for one column.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperRow {
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub ote: AccuracyStats,
    pub pcte: AccuracyStats,
    pub settle_s: f64,
}

const fn st(max: f64, mean: f64, std: f64) -> Stat {
    Stat { max, mean, std }
}

const fn acc(nrmse: Stat, pcc: Stat) -> AccuracyStats {
    AccuracyStats { nrmse, pcc }
}

/// Table "tab:eval1", SIMO rows, transcribed from the paper.
pub const PAPER_SIMO: [PaperRow; 5] = [
    PaperRow {
        gamma_s: 1.0,
        gamma_c: 1.0,
        ote: acc(st(0.2442, 0.1611, 0.0453), st(0.9868, 0.9725, 0.0127)),
        pcte: acc(st(0.0737, 0.0389, 0.0200), st(0.9999, 0.9988, 0.0009)),
        settle_s: 2.224,
    },
    PaperRow {
        gamma_s: 1.0,
        gamma_c: 0.8,
        ote: acc(st(0.2152, 0.1458, 0.0438), st(0.9917, 0.9756, 0.0108)),
        pcte: acc(st(0.0684, 0.0297, 0.0178), st(0.9997, 0.9993, 0.0006)),
        settle_s: 2.124,
    },
    PaperRow {
        gamma_s: 0.8,
        gamma_c: 1.0,
        ote: acc(st(0.1233, 0.0998, 0.0191), st(0.9945, 0.9885, 0.0036)),
        pcte: acc(st(0.0455, 0.0207, 0.0114), st(0.9999, 0.9998, 0.0001)),
        settle_s: 1.792,
    },
    PaperRow {
        gamma_s: 0.9,
        gamma_c: 0.9,
        ote: acc(st(0.1715, 0.1239, 0.0302), st(0.9927, 0.9815, 0.0080)),
        pcte: acc(st(0.0287, 0.0237, 0.0042), st(0.9998, 0.9996, 0.0001)),
        settle_s: 1.937,
    },
    PaperRow {
        gamma_s: 0.8,
        gamma_c: 0.7,
        ote: acc(st(0.1931, 0.1248, 0.0456), st(0.9916, 0.9799, 0.0124)),
        pcte: acc(st(0.0340, 0.0281, 0.0047), st(0.9997, 0.9995, 0.0001)),
        settle_s: 1.871,
    },
];

/// Table "tab:eval1", MIMO rows, transcribed from the paper.
pub const PAPER_MIMO: [PaperRow; 5] = [
    PaperRow {
        gamma_s: 1.0,
        gamma_c: 1.0,
        ote: acc(st(0.1404, 0.1125, 0.0183), st(0.9759, 0.9625, 0.0092)),
        pcte: acc(st(0.0599, 0.0449, 0.0075), st(0.9975, 0.9965, 0.0013)),
        settle_s: 5.796,
    },
    PaperRow {
        gamma_s: 1.0,
        gamma_c: 0.8,
        ote: acc(st(0.2447, 0.1745, 0.0629), st(0.9655, 0.9153, 0.0390)),
        pcte: acc(st(0.0695, 0.0551, 0.0135), st(0.9984, 0.9943, 0.0021)),
        settle_s: 6.231,
    },
    PaperRow {
        gamma_s: 0.8,
        gamma_c: 1.0,
        ote: acc(st(0.1895, 0.1729, 0.0162), st(0.9556, 0.9404, 0.0085)),
        pcte: acc(st(0.0823, 0.0666, 0.0144), st(0.9963, 0.9937, 0.0022)),
        settle_s: 6.424,
    },
    PaperRow {
        gamma_s: 0.9,
        gamma_c: 0.9,
        ote: acc(st(0.2651, 0.1935, 0.0383), st(0.9506, 0.9231, 0.0280)),
        pcte: acc(st(0.0766, 0.0512, 0.0198), st(0.9993, 0.9946, 0.0027)),
        settle_s: 5.037,
    },
    PaperRow {
        gamma_s: 0.8,
        gamma_c: 0.7,
        ote: acc(st(0.2837, 0.2301, 0.0300), st(0.9253, 0.8979, 0.0237)),
        pcte: acc(st(0.0774, 0.0670, 0.0101), st(0.9952, 0.9926, 0.0014)),
        settle_s: 5.278,
    },
];

/// The paper's rows of a system.
pub fn paper_rows(system: &str) -> Option<&'static [PaperRow; 5]> {
    match system {
        "simo" => Some(&PAPER_SIMO),
        "mimo" => Some(&PAPER_MIMO),
        _ => None,
    }
}

/// Seeds `first .. first + count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SeedRange {
    pub first: u64,
    pub count: u64,
}

impl SeedRange {
    pub const fn new(first: u64, count: u64) -> Self {
        Self { first, count }
    }
    /// One past the last seed.
    pub fn end(&self) -> u64 {
        self.first + self.count
    }
    pub fn overlaps(&self, other: &SeedRange) -> bool {
        self.first < other.end() && other.first < self.end()
    }
}

/// `0–4`, `7`, or `none`.
impl std::fmt::Display for SeedRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.count {
            0 => write!(f, "none"),
            1 => write!(f, "{}", self.first),
            _ => write!(f, "{}–{}", self.first, self.end() - 1),
        }
    }
}

/// A rule or constant a table's figures rest on, and the seeds it was fitted
/// on: the table's figures on those seeds are development figures, on any
/// other seeds held-out ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FittedOn {
    /// What was fitted, and where it is.
    pub what: String,
    /// The seeds it was fitted on.
    pub seeds: Vec<SeedRange>,
}

impl FittedOn {
    /// Whether any of `seeds` is one this was fitted on.
    pub fn overlaps(&self, seeds: &SeedRange) -> bool {
        self.seeds.iter().any(|s| s.overlaps(seeds))
    }
}

/// Whether anything in `fitted` was fitted on one of `seeds`.
pub fn fitted_on_any(fitted: &[FittedOn], seeds: &SeedRange) -> bool {
    fitted.iter().any(|f| f.overlaps(seeds))
}

/// The presets behind `aic table`'s rows and where they were fitted: the
/// random then local search of `examples/tune.rs`, scored on seeds 100–101
/// (its `SEEDBASE`, `SEEDS`), MIMO's best re-scored on 200–204 (its `EVAL`).
pub fn presets_fitted() -> Vec<FittedOn> {
    vec![
        FittedOn {
            what:
                "the simo and vsm presets (src/scenario/presets.rs, searched by examples/tune.rs)"
                    .into(),
            seeds: vec![SeedRange::new(100, 2)],
        },
        FittedOn {
            what:
                "the mimo preset (src/scenario/presets.rs, searched by examples/tune.rs, re-scored)"
                    .into(),
            seeds: vec![SeedRange::new(100, 2), SeedRange::new(200, 5)],
        },
    ]
}

/// `count` held-out seeds for a table asked on `asked`: the first range
/// after `asked` that meets no range in `fitted`.
pub fn held_out_seeds(asked: &SeedRange, fitted: &[FittedOn], count: u64) -> SeedRange {
    let mut candidate = SeedRange::new(asked.end(), count);
    while let Some(end) = fitted
        .iter()
        .flat_map(|f| f.seeds.iter())
        .filter(|s| s.overlaps(&candidate))
        .map(SeedRange::end)
        .max()
    {
        candidate.first = end;
    }
    candidate
}

/// The VSM case: the machine without control and with AIC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct VsmTable {
    pub no_control: VsmCase,
    /// The worst over the repetitions (largest deviations, latest settle).
    pub aic: VsmCase,
    pub gamma_s: f64,
    pub gamma_c: f64,
}

/// Everything `aic table` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Table {
    pub systems: std::collections::BTreeMap<String, Vec<TableRow>>,
    pub vsm: VsmTable,
    pub reps: usize,
    /// Seeds `first_seed .. first_seed + reps`.
    pub first_seed: u64,
    /// The presets behind the rows and the seeds they were fitted on.
    pub fitted: Vec<FittedOn>,
    /// None of the table's seeds is one a preset was fitted on: every
    /// figure is a held-out one.
    pub held_out: bool,
    pub wall_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// A run of the table could not run at all.
    #[error("run {scenario} γ̄_s={gamma_s} γ̄_c={gamma_c} seed={seed}: {reason}")]
    Run {
        scenario: String,
        gamma_s: f64,
        gamma_c: f64,
        seed: u64,
        reason: String,
    },
    #[error("reps must be ≥ 1")]
    NoReps,
}

/// Runs the whole table: SIMO and MIMO over the paper's pairs × `reps` seeds,
/// and the VSM case.
pub fn run_table(
    reps: usize,
    first_seed: u64,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Table, TableError> {
    if reps == 0 {
        return Err(TableError::NoReps);
    }
    let started = Instant::now();
    let paper = SweepSpec::paper(reps, first_seed);
    let mut specs = paper.run_specs()?;
    let at = specs.len();
    let mut open_loop = RunSpec::new("vsm", 1.0, 1.0, first_seed);
    open_loop.open_loop = true;
    specs.push(open_loop);
    for rep in 0..reps as u64 {
        specs.push(RunSpec::new(
            "vsm",
            VSM_PAIR.0,
            VSM_PAIR.1,
            first_seed + rep,
        ));
    }
    for spec in &specs {
        spec.resolve()?;
    }
    let done = AtomicUsize::new(0);
    let cells = run_grid(&specs, threads, &InProcess, &|_, _| {}, &|_, _| {
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, specs.len())
    });
    let mut results = Vec::with_capacity(cells.len());
    for (spec, cell) in specs.iter().zip(cells) {
        // In process, only a spec that does not resolve has no metrics; all resolved above.
        let Some(metrics) = cell.metrics else {
            return Err(TableError::Run {
                scenario: spec.scenario.clone(),
                gamma_s: spec.gamma_s,
                gamma_c: spec.gamma_c,
                seed: spec.seed,
                reason: cell.ending.reason.unwrap_or_default(),
            });
        };
        results.push(RunResult {
            ending: cell.ending,
            trajectory: cell.trajectory,
            metrics,
            links: cell.links.unwrap_or_default(),
        });
    }
    let paper_runs: Vec<SweepRun> = specs[..at]
        .iter()
        .zip(&results)
        .map(|(spec, r)| {
            let mut run = SweepRun::queued(spec, None);
            run.ended(&CellRun {
                id: None,
                ending: r.ending.clone(),
                metrics: Some(r.metrics),
                trajectory: Trajectory::default(),
                links: Some(r.links),
                attempts: Vec::new(),
            });
            run
        })
        .collect();
    let table_systems = aggregate(&paper, &[], &paper_runs);
    let vsm_of = |r: &RunResult| r.metrics.vsm.ok_or_else(|| not_judged_as_vsm(&specs[at]));
    let no_control = vsm_of(&results[at])?;
    let aic_cases = results[at + 1..]
        .iter()
        .map(vsm_of)
        .collect::<Result<Vec<VsmCase>, _>>()?;
    let worst = VsmCase::worst(&aic_cases);
    let fitted = presets_fitted();
    let seeds = SeedRange::new(first_seed, reps as u64);
    Ok(Table {
        systems: table_systems,
        vsm: VsmTable {
            no_control,
            aic: worst,
            gamma_s: VSM_PAIR.0,
            gamma_c: VSM_PAIR.1,
        },
        reps,
        first_seed,
        held_out: !fitted_on_any(&fitted, &seeds),
        fitted,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// A VSM run whose metrics lack the machine's terms: its plant was not
/// judged as a synchronous machine.
fn not_judged_as_vsm(spec: &RunSpec) -> TableError {
    TableError::Run {
        scenario: spec.scenario.clone(),
        gamma_s: spec.gamma_s,
        gamma_c: spec.gamma_c,
        seed: spec.seed,
        reason: "the run has no frequency metrics".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_out_seeds_start_past_the_fitted_ones() {
        let fitted = |seeds: Vec<SeedRange>| FittedOn {
            what: "rule".into(),
            seeds,
        };
        let dev = [fitted(vec![SeedRange::new(0, 5)])];
        let asked = SeedRange::new(0, 5);
        assert_eq!(held_out_seeds(&asked, &dev, 10), SeedRange::new(5, 10));
        assert!(dev[0].overlaps(&SeedRange::new(4, 2)));
        assert!(!dev[0].overlaps(&SeedRange::new(5, 10)));
        // Asked on seeds 0–4 with a rule fitted on 100–101: 5 on is held out.
        let far = [fitted(vec![SeedRange::new(100, 2)])];
        assert_eq!(held_out_seeds(&asked, &far, 5), SeedRange::new(5, 5));
        assert_eq!(SeedRange::new(5, 10).to_string(), "5–14");
        assert_eq!(SeedRange::new(7, 1).to_string(), "7");
    }

    #[test]
    fn paper_rows_follow_the_pairs() {
        for rows in [&PAPER_SIMO, &PAPER_MIMO] {
            for (row, pair) in rows.iter().zip(PAPER_PAIRS) {
                assert_eq!((row.gamma_s, row.gamma_c), pair);
                assert!(row.ote.nrmse.mean <= row.ote.nrmse.max);
            }
        }
    }
}

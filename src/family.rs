//! The default controller judged on the plant family (`aic family`): the
//! first `n` members of each seed range ([`crate::model::family`]) at the
//! suite's dropout pairs, run seeds `0..seeds`, with the default controller
//! and nothing else. Per range and pair it gives the share of plants tracked
//! (as the suite judges a row: over the run seeds, PCTE NRMSE mean ≤ 0.05,
//! PCTE PCC mean ≥ 0.99, no run diverged), the share per kind, and every
//! miss with its parameters.
//!
//! Beside that judgement it counts the plants tracked by the same bounds
//! over each run's last quarter. A run whose error leaves the settle band
//! once near its end gets a PCTE over its last few samples, divided by
//! their tiny range, and misses however closely it tracked before: the
//! second count tells those misses from runs that never tracked. It is a
//! diagnostic; the target is on the first.
//!
//! Runs are seeded as every in-process run is ([`crate::suite::run_by_rule`])
//! and spread over threads; the result does not depend on their number.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::aic::defaults::DefaultRule;
use crate::error::FieldError;
use crate::metrics::{last_quarter_start, Accuracy};
use crate::model::family::{members, FamilyMember, FamilyParams, FamilyRange};
use crate::run::Outcome;
use crate::suite::{run_by_rule, SUITE_PAIRS, TARGETS};
use crate::sweep::parallel_map;

/// How to run the family.
#[derive(Debug, Clone)]
pub struct FamilyOptions {
    /// Members of each range.
    pub n: usize,
    pub ranges: Vec<FamilyRange>,
    /// Run seeds `0..seeds` per member and pair.
    pub seeds: u64,
    pub threads: usize,
    pub rule: DefaultRule,
}

/// One member at one pair over the run seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FamilyCell {
    pub name: String,
    /// The member's seed (its range tells from it).
    pub member_seed: u64,
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub pcte_nrmse_mean: f64,
    pub pcte_pcc_mean: f64,
    /// Per run seed: PCTE NRMSE.
    pub pcte_nrmse: Vec<f64>,
    /// Per run seed: NRMSE over the run's last quarter.
    pub last_quarter_nrmse: Vec<f64>,
    pub diverged: usize,
    pub tracked: bool,
    /// Tracked by the same bounds on the last quarter's NRMSE and PCC means.
    pub tracked_last_quarter: bool,
    pub params: FamilyParams,
}

/// The share of a range tracked at one pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FamilyShare {
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub tracked: usize,
    pub plants: usize,
    /// `tracked / plants`.
    pub share: f64,
    /// Plants tracked by the last quarter's figures (a diagnostic: the
    /// target is on `tracked`).
    pub tracked_last_quarter: usize,
    /// Per kind: `[tracked, plants]`.
    pub by_kind: BTreeMap<String, [usize; 2]>,
}

/// One seed range's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FamilyRangeReport {
    pub range: FamilyRange,
    /// Seeds of its members: `first_member_seed ..+ n`.
    pub first_member_seed: u64,
    pub n: usize,
    pub shares: Vec<FamilyShare>,
    /// Every member and pair that was not tracked.
    pub misses: Vec<FamilyCell>,
}

/// `aic family --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FamilyReport {
    pub ranges: Vec<FamilyRangeReport>,
    /// Run seeds `0..seeds` per member and pair.
    pub seeds: u64,
    /// The share of test plants the rule is to track at every pair.
    pub target_share: f64,
    /// Every range that was run meets it at every pair (the test range is the
    /// one that counts: the rule may be tuned on development).
    pub test_meets_target: Option<bool>,
    pub runs: usize,
    pub wall_s: f64,
}

/// The share of test plants to track.
pub const TARGET_SHARE: f64 = 0.95;

#[derive(Debug, thiserror::Error)]
pub enum FamilyError {
    #[error("n and seeds must be ≥ 1")]
    Empty,
    #[error("model `{model}`: {error}")]
    Model { model: String, error: FieldError },
}

/// What a run gives its judge.
#[derive(Debug, Clone, Copy)]
struct RunOutcome {
    pcte: Accuracy,
    /// NRMSE and PCC over the run's last quarter.
    last_quarter: Accuracy,
    finished: bool,
}

/// Runs the family.
pub fn run_family(
    options: &FamilyOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<FamilyReport, FamilyError> {
    if options.n == 0 || options.seeds == 0 {
        return Err(FamilyError::Empty);
    }
    let started = Instant::now();
    let plants: Vec<FamilyMember> = options
        .ranges
        .iter()
        .flat_map(|r| members(*r, options.n))
        .collect();
    for m in &plants {
        m.entry
            .validate()
            .and_then(|()| {
                m.entry
                    .model
                    .controller_by(&options.rule, 1.0, 1.0)
                    .map(drop)
            })
            .map_err(|error| FamilyError::Model {
                model: m.entry.model.name.clone(),
                error,
            })?;
    }
    let jobs: Vec<(usize, (f64, f64), u64)> = (0..plants.len())
        .flat_map(|i| {
            SUITE_PAIRS
                .iter()
                .flat_map(move |&pair| (0..options.seeds).map(move |s| (i, pair, s)))
        })
        .collect();
    let outcomes = run_jobs(options, &plants, &jobs, progress);
    let ranges = options
        .ranges
        .iter()
        .enumerate()
        .map(|(k, range)| {
            let of_range = k * options.n..(k + 1) * options.n;
            range_report(*range, options.n, &plants, &jobs, &outcomes, of_range)
        })
        .collect::<Vec<_>>();
    let test_meets_target = ranges
        .iter()
        .find(|r| r.range == FamilyRange::Test)
        .map(|r| r.shares.iter().all(|s| s.share >= TARGET_SHARE));
    Ok(FamilyReport {
        ranges,
        seeds: options.seeds,
        target_share: TARGET_SHARE,
        test_meets_target,
        runs: jobs.len(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Every job's outcome, in the jobs' order.
fn run_jobs(
    options: &FamilyOptions,
    plants: &[FamilyMember],
    jobs: &[(usize, (f64, f64), u64)],
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<RunOutcome> {
    let run = |&(i, (gs, gc), seed): &(usize, (f64, f64), u64)| {
        match run_by_rule(&plants[i].entry, &options.rule, gs, gc, seed) {
            Ok(run) => {
                let tr = &run.trajectory;
                let from = last_quarter_start(tr.t_s.len()) * tr.n_x;
                RunOutcome {
                    pcte: run.metrics.tracking.pcte,
                    last_quarter: Accuracy::of(&tr.x[from..], &tr.x_d[from..], tr.n_x),
                    finished: run.ending.outcome == Outcome::Finished,
                }
            }
            // Every member and its controller were checked above.
            Err(_) => {
                let none = Accuracy {
                    nrmse: f64::NAN,
                    pcc: f64::NAN,
                };
                RunOutcome {
                    pcte: none,
                    last_quarter: none,
                    finished: false,
                }
            }
        }
    };
    parallel_map(jobs, options.threads, run, progress)
}

/// A range's shares and misses from the runs of its members (`of_range`).
fn range_report(
    range: FamilyRange,
    n: usize,
    plants: &[FamilyMember],
    jobs: &[(usize, (f64, f64), u64)],
    outcomes: &[RunOutcome],
    of_range: std::ops::Range<usize>,
) -> FamilyRangeReport {
    let mut shares = Vec::new();
    let mut misses = Vec::new();
    for &pair in &SUITE_PAIRS {
        let mut by_kind: BTreeMap<String, [usize; 2]> = BTreeMap::new();
        let mut tracked = 0;
        let mut tracked_last_quarter = 0;
        for i in of_range.clone() {
            let runs: Vec<RunOutcome> = jobs
                .iter()
                .zip(outcomes)
                .filter(|((j, p, _), _)| *j == i && *p == pair)
                .map(|(_, o)| *o)
                .collect();
            let cell = judge(&plants[i], pair, &runs);
            tracked_last_quarter += cell.tracked_last_quarter as usize;
            let count = by_kind.entry(cell.params.kind.clone()).or_default();
            count[1] += 1;
            if cell.tracked {
                tracked += 1;
                count[0] += 1;
            } else {
                misses.push(cell);
            }
        }
        shares.push(FamilyShare {
            gamma_s: pair.0,
            gamma_c: pair.1,
            tracked,
            plants: n,
            share: tracked as f64 / n as f64,
            tracked_last_quarter,
            by_kind,
        });
    }
    FamilyRangeReport {
        range,
        first_member_seed: range.seed(0),
        n,
        shares,
        misses,
    }
}

/// A member at a pair, judged as the suite judges a row.
fn judge(member: &FamilyMember, pair: (f64, f64), runs: &[RunOutcome]) -> FamilyCell {
    let k = runs.len().max(1) as f64;
    let mean = |of: fn(&RunOutcome) -> f64| runs.iter().map(of).sum::<f64>() / k;
    let pcte_nrmse_mean = mean(|r| r.pcte.nrmse);
    let pcte_pcc_mean = mean(|r| r.pcte.pcc);
    let diverged = runs.iter().filter(|r| !r.finished).count();
    // NaN compares false: a run without figures is not tracked.
    let within = |nrmse: f64, pcc: f64| {
        diverged == 0 && nrmse <= TARGETS.pcte_nrmse_mean_max && pcc >= TARGETS.pcte_pcc_mean_min
    };
    FamilyCell {
        name: member.entry.model.name.clone(),
        member_seed: member.seed,
        gamma_s: pair.0,
        gamma_c: pair.1,
        pcte_nrmse_mean,
        pcte_pcc_mean,
        pcte_nrmse: runs.iter().map(|r| r.pcte.nrmse).collect(),
        last_quarter_nrmse: runs.iter().map(|r| r.last_quarter.nrmse).collect(),
        diverged,
        tracked: within(pcte_nrmse_mean, pcte_pcc_mean),
        tracked_last_quarter: within(mean(|r| r.last_quarter.nrmse), mean(|r| r.last_quarter.pcc)),
        params: member.params.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::family::member;

    /// A run whose PCTE and last quarter have the same figures.
    fn run(nrmse: f64, pcc: f64, finished: bool) -> RunOutcome {
        let figures = Accuracy { nrmse, pcc };
        RunOutcome {
            pcte: figures,
            last_quarter: figures,
            finished,
        }
    }

    #[test]
    fn a_cell_is_judged_as_a_suite_row() {
        let m = member(FamilyRange::Development, 0);
        let good = judge(
            &m,
            (1.0, 1.0),
            &[run(0.01, 0.999, true), run(0.03, 0.995, true)],
        );
        assert!(good.tracked && good.tracked_last_quarter);
        assert!((good.pcte_nrmse_mean - 0.02).abs() < 1e-15);
        // A mean over the bound, a diverged run, a run without figures: missed.
        let missed = |runs: &[RunOutcome]| !judge(&m, (1.0, 1.0), runs).tracked;
        assert!(missed(&[run(0.01, 0.999, true), run(0.1, 0.999, true)]));
        assert!(missed(&[run(0.01, 0.999, true), run(0.01, 0.999, false)]));
        assert!(missed(&[run(f64::NAN, f64::NAN, false)]));
        assert!(missed(&[run(0.01, 0.98, true)]));
    }

    /// A run that settles in its last samples: its PCTE (0.39 over a few
    /// samples) misses, its last quarter (0.006) is tracked; one that never
    /// tracked misses both; a diverged one is never tracked.
    #[test]
    fn the_last_quarter_tells_a_late_settle_from_a_miss() {
        let m = member(FamilyRange::Development, 0);
        let late = RunOutcome {
            pcte: Accuracy {
                nrmse: 0.39,
                pcc: 0.87,
            },
            last_quarter: Accuracy {
                nrmse: 0.006,
                pcc: 0.9998,
            },
            finished: true,
        };
        let cell = judge(&m, (0.8, 0.7), &[late, run(0.007, 0.9999, true)]);
        assert!(!cell.tracked && cell.tracked_last_quarter);
        assert_eq!(cell.last_quarter_nrmse, vec![0.006, 0.007]);
        let cell = judge(&m, (0.8, 0.7), &[run(0.2, 0.9, true)]);
        assert!(!cell.tracked && !cell.tracked_last_quarter);
        let diverged = RunOutcome {
            finished: false,
            ..late
        };
        assert!(!judge(&m, (0.8, 0.7), &[diverged]).tracked_last_quarter);
    }

    #[test]
    fn shares_count_every_member_once_per_pair() {
        let plants = members(FamilyRange::Development, 2);
        let jobs: Vec<_> = (0..2)
            .flat_map(|i| SUITE_PAIRS.iter().map(move |&p| (i, p, 0)))
            .collect();
        // Member 0 tracked at both pairs, member 1 at neither.
        let outcomes: Vec<RunOutcome> = jobs
            .iter()
            .map(|(i, _, _)| {
                if *i == 0 {
                    run(0.01, 0.999, true)
                } else {
                    run(0.5, 0.5, true)
                }
            })
            .collect();
        let r = range_report(FamilyRange::Development, 2, &plants, &jobs, &outcomes, 0..2);
        assert_eq!(r.shares.len(), SUITE_PAIRS.len());
        for s in &r.shares {
            assert_eq!((s.tracked, s.plants, s.share), (1, 2, 0.5));
            assert_eq!(s.tracked_last_quarter, 1);
            assert_eq!(s.by_kind.values().map(|c| c[1]).sum::<usize>(), 2);
        }
        assert_eq!(r.misses.len(), SUITE_PAIRS.len());
        assert!(r.misses.iter().all(|m| m.member_seed == 1));
    }
}

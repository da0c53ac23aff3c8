//! Sweeps as grids: a grid of scenarios × dropout pairs (or network
//! conditions) × seeds ([`SweepSpec`]), run by one grid runner
//! ([`run_grid`]) over an [`Executor`] — in process ([`InProcess`], what
//! `aic table` uses) or over the bus (`crate::sweeps::OverTheBus`, what
//! `POST /sweeps` uses) — and aggregated into the paper's table shape by one
//! function ([`aggregate`]). Keeping a sweep in the registry, resuming it
//! after a restart and recording it are services, in `crate::sweeps`.

mod aggregate;
mod grid;
mod runs;
mod spec;

pub use aggregate::{aggregate, aggregate_metrics, AccuracyStats, TableRow};
pub use grid::{parallel_map, run_grid, Executor, InProcess};
pub use runs::{Attempt, CellRun, SweepRun, SweepState, SweepView, MAX_ATTEMPTS};
use spec::Cell;
pub use spec::{NetworkCondition, SweepSpec, MAX_CONCURRENT, MAX_SWEEP_RUNS, PAPER_PAIRS};

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::*;

    #[test]
    fn parallel_map_keeps_order_and_reports_progress() {
        let items: Vec<u64> = (0..50).collect();
        let calls = AtomicUsize::new(0);
        let out = parallel_map(&items, 3, |x| x * x, &|_, total| {
            assert_eq!(total, 50);
            calls.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(out, items.iter().map(|x| x * x).collect::<Vec<_>>());
        assert_eq!(calls.load(Ordering::Relaxed), 50);
    }

    #[test]
    fn bad_sweep_specs_name_their_place() {
        let mut spec = SweepSpec::paper(2, 0);
        spec.pairs[1][0] = 1.5;
        assert_eq!(spec.run_specs().unwrap_err().field, "pairs[1][0]");
        let mut spec = SweepSpec::paper(2, 0);
        spec.scenarios.push("nope".into());
        assert_eq!(spec.run_specs().unwrap_err().field, "scenarios[2]");
        let spec = SweepSpec::paper(1000, 0);
        assert_eq!(spec.run_specs().unwrap_err().field, "reps");
        let spec = SweepSpec::paper(5, u64::MAX - 1);
        assert_eq!(spec.run_specs().unwrap_err().field, "first_seed");
        assert_eq!(
            SweepSpec::paper(2, u64::MAX - 1).run_specs().unwrap().len(),
            20
        );
        assert_eq!(SweepSpec::paper(3, 7).run_specs().unwrap().len(), 30);
    }
}

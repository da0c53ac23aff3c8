//! The one grid runner ([`run_grid`]): every run spec of a grid through an
//! [`Executor`], so many at once, the results in the specs' order. In
//! process ([`InProcess`]) is what `aic table` uses; the executor over the
//! bus lives with the services (`crate::sweeps`).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard};

use super::CellRun;
use crate::scenario::RunSpec;
use crate::sim::simulate;

/// Runs one spec of a grid, blocking until it ends. `started(id)` is called
/// once the run has an id (bus runs), before it ends.
pub trait Executor: Sync {
    fn run(&self, spec: &RunSpec, started: &dyn Fn(&str)) -> CellRun;
}

/// Runs each spec in this process ([`simulate`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct InProcess;

impl Executor for InProcess {
    fn run(&self, spec: &RunSpec, _started: &dyn Fn(&str)) -> CellRun {
        match spec
            .resolve()
            .map_err(|e| e.to_string())
            .and_then(|run| simulate(&run).map_err(|e| e.to_string()))
        {
            Ok(result) => CellRun {
                id: None,
                ending: result.ending,
                metrics: Some(result.metrics),
                trajectory: result.trajectory,
                links: Some(result.links),
                attempts: Vec::new(),
            },
            Err(reason) => CellRun::not_started(reason),
        }
    }
}

/// Runs `f` on every item over `threads` threads, keeping the items' order;
/// `progress(done, total)` is called after each item.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1).min(items.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= items.len() {
                    break;
                }
                let r = f(&items[i]);
                lock(&results)[i] = Some(r);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, items.len());
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .map(|r| r.expect("every item was run"))
        .collect()
}

/// The one grid runner: every spec through `executor`, at most `concurrent`
/// at once, the longest runs first so that no thread is left with a long
/// tail. `started(i, id)` and `done(i, run)` are told per spec index `i` as
/// they happen; the results come back in the specs' order.
pub fn run_grid(
    specs: &[RunSpec],
    concurrent: usize,
    executor: &dyn Executor,
    started: &(dyn Fn(usize, &str) + Sync),
    done: &(dyn Fn(usize, &CellRun) + Sync),
) -> Vec<CellRun> {
    let cost = |spec: &RunSpec| {
        spec.resolve()
            .map_or(0, |r| r.steps * r.controller.actor_hidden)
    };
    let mut order: Vec<usize> = (0..specs.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(cost(&specs[i])));
    let results = parallel_map(
        &order,
        concurrent,
        |&i| {
            let run = executor.run(&specs[i], &|id| started(i, id));
            done(i, &run);
            run
        },
        &|_, _| {},
    );
    let mut by_index: Vec<Option<CellRun>> = (0..specs.len()).map(|_| None).collect();
    for (i, run) in order.into_iter().zip(results) {
        by_index[i] = Some(run);
    }
    by_index
        .into_iter()
        .map(|r| r.expect("every spec was run"))
        .collect()
}

/// A poisoned lock's data is still whole here (each slot is written once),
/// so a panicking run does not take the grid's other results with it.
fn lock<T: ?Sized>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

//! A sweep's table: per scenario, one row per cell (dropout pair or network
//! condition) and controller of MAX/MEAN/STD of NRMSE and PCC for OTE and PCTE and the mean
//! settle time, over the cells whose runs have all ended. `aic table`,
//! `aic network` and `aic suite` are rows of this shape too.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::runs::is_aic;
use super::{Cell, SweepRun, SweepSpec};
use crate::control::ControllerKind;
use crate::metrics::Stat;
use crate::model::ModelDescription;
use crate::run::Phase;
use crate::sim::RunMetrics;

/// One cell of the paper's table: MAX, MEAN, STD of NRMSE and PCC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct AccuracyStats {
    pub nrmse: Stat,
    pub pcc: Stat,
}

/// One column (dropout pair or network condition, and controller) of the
/// table for one system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TableRow {
    /// The network condition of the row, in a sweep of conditions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<String>,
    /// The controller of the row's runs (`aic` when absent).
    #[serde(default, skip_serializing_if = "is_aic")]
    pub controller: ControllerKind,
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub ote: AccuracyStats,
    pub pcte: AccuracyStats,
    /// Over repetitions; a run that never settled counts with the full run time.
    pub settle_s: Stat,
    /// Repetitions that never settled.
    pub unsettled: usize,
    /// Repetitions that diverged.
    pub diverged: usize,
}

/// Aggregates the repetitions of one dropout pair from each run's metrics and
/// whether it finished.
pub fn aggregate_metrics(
    gamma_s: f64,
    gamma_c: f64,
    runs: &[(RunMetrics, bool)],
    duration_s: f64,
) -> TableRow {
    let pick = |f: &dyn Fn(&RunMetrics) -> f64| {
        Stat::of(&runs.iter().map(|(m, _)| f(m)).collect::<Vec<_>>())
    };
    TableRow {
        network: None,
        controller: ControllerKind::Aic,
        gamma_s,
        gamma_c,
        ote: AccuracyStats {
            nrmse: pick(&|m| m.tracking.ote.nrmse),
            pcc: pick(&|m| m.tracking.ote.pcc),
        },
        pcte: AccuracyStats {
            nrmse: pick(&|m| m.tracking.pcte.nrmse),
            pcc: pick(&|m| m.tracking.pcte.pcc),
        },
        settle_s: pick(&|m| m.tracking.settle_s.unwrap_or(duration_s)),
        unsettled: runs.iter().filter(|(m, _)| !m.tracking.settled).count(),
        diverged: runs.iter().filter(|(_, finished)| !finished).count(),
    }
}

/// The table of a sweep's runs, per scenario one row per cell and
/// controller, over the cells whose runs have all ended with metrics (`aic
/// table` is this too).
pub fn aggregate(
    spec: &SweepSpec,
    models: &[ModelDescription],
    runs: &[SweepRun],
) -> BTreeMap<String, Vec<TableRow>> {
    let mut table = BTreeMap::new();
    for scenario in &spec.scenarios {
        let mut rows = Vec::new();
        for cell in spec.cells() {
            let network = cell.network();
            let in_cell = |r: &&SweepRun| match cell {
                Cell::Pair(gs, gc) => r.network.is_none() && r.gamma_s == gs && r.gamma_c == gc,
                Cell::Links(l) => r.network.as_deref() == Some(l.name.as_str()),
            };
            for controller in spec.controller_kinds() {
                let cell_runs: Vec<&SweepRun> = runs
                    .iter()
                    .filter(|r| &r.scenario == scenario && r.controller == controller)
                    .filter(in_cell)
                    .collect();
                let ended: Vec<(RunMetrics, bool)> = cell_runs
                    .iter()
                    .filter_map(|r| r.metrics.map(|m| (m, r.state == Phase::FINISHED)))
                    .collect();
                if !cell_runs.iter().all(|r| r.state.is_final()) || ended.is_empty() {
                    continue;
                }
                let run_spec = cell.spec(scenario, controller, 0, spec.duration);
                let duration_s = run_spec
                    .resolve_among(models)
                    .map_or(0.0, |r| r.scenario.duration_s);
                let (gs, gc) = cell_runs
                    .first()
                    .map_or((1.0, 1.0), |r| (r.gamma_s, r.gamma_c));
                let mut row = aggregate_metrics(gs, gc, &ended, duration_s);
                row.network = network.map(str::to_string);
                row.controller = controller;
                rows.push(row);
            }
        }
        table.insert(scenario.clone(), rows);
    }
    table
}

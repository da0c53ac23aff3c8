//! Sweeps as grids: a grid of scenarios × dropout pairs (or network
//! conditions) × controllers × seeds ([`SweepSpec`]), run by one grid runner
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
    use crate::control::ControllerKind;
    use crate::link::LinkSpec;
    use crate::scenario::{ControllerOverrides, NetworkLinks, RunSpec};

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

    /// A sweep spec as stored before sweeps had `controllers`: it reads,
    /// writes back without the field, and makes the run specs the grid made
    /// then (written out here as it built them), bit for bit.
    #[test]
    fn an_old_sweep_spec_makes_the_run_specs_it_made_before_controllers() {
        let old = r#"{"scenarios": ["simo", "mimo"], "pairs": [[1.0, 0.8], [0.8, 0.7]],
            "reps": 2, "first_seed": 3, "duration": 2.0, "max_concurrent": 4, "record": false}"#;
        let spec: SweepSpec = serde_json::from_str(old).unwrap();
        assert!(spec.controllers.is_empty());
        assert!(!serde_json::to_string(&spec)
            .unwrap()
            .contains("controllers"));
        let mut before = Vec::new();
        for scenario in ["simo", "mimo"] {
            for (gs, gc) in [(1.0, 0.8), (0.8, 0.7)] {
                for seed in 3..5 {
                    let mut s = RunSpec::new(scenario, gs, gc, seed);
                    s.duration = Some(2.0);
                    before.push(s);
                }
            }
        }
        let specs = spec.run_specs().unwrap();
        assert_eq!(specs, before);
        assert_eq!(
            serde_json::to_string(&specs).unwrap(),
            serde_json::to_string(&before).unwrap()
        );
        assert!(spec.queued_runs(&specs).iter().all(|r| {
            r.controller == ControllerKind::Aic
                && !serde_json::to_string(r).unwrap().contains("controller")
        }));

        let old = r#"{"scenarios": ["simo"], "reps": 1, "links": [{"name": "off",
            "sensor": {"model": "delay", "delay_steps": 4}, "actuator": {"model": "delay"},
            "delay_compensation": false}]}"#;
        let spec: SweepSpec = serde_json::from_str(old).unwrap();
        let l = &spec.links[0];
        let mut before = RunSpec::new("simo", 1.0, 1.0, 0).with_links(NetworkLinks {
            sensor: l.sensor,
            actuator: l.actuator,
        });
        before.controller = Some(ControllerOverrides {
            delay_compensation: Some(false),
            ..ControllerOverrides::default()
        });
        assert_eq!(spec.run_specs().unwrap(), [before]);
    }

    #[test]
    fn each_cell_runs_each_controller_on_the_same_seeds() {
        let mut spec = SweepSpec::paper(2, 5);
        spec.scenarios = vec!["simo".into()];
        spec.pairs = vec![[1.0, 1.0], [0.8, 0.7]];
        spec.controllers = vec![
            ControllerKind::Aic,
            ControllerKind::Pid,
            ControllerKind::LqrKf,
        ];
        let specs = spec.run_specs().unwrap();
        assert_eq!(specs.len(), 2 * 3 * 2);
        let kind = |s: &RunSpec| {
            s.controller
                .as_ref()
                .and_then(|c| c.kind.as_ref().and_then(crate::control::KindName::built))
        };
        // Cell, then controller, then seed; AIC's kind left absent.
        let got: Vec<_> = specs.iter().map(|s| (s.gamma_s, kind(s), s.seed)).collect();
        let (aic, pid, lqr) = (None, Some(ControllerKind::Pid), Some(ControllerKind::LqrKf));
        assert_eq!(
            got,
            [
                (1.0, aic, 5),
                (1.0, aic, 6),
                (1.0, pid, 5),
                (1.0, pid, 6),
                (1.0, lqr, 5),
                (1.0, lqr, 6),
                (0.8, aic, 5),
                (0.8, aic, 6),
                (0.8, pid, 5),
                (0.8, pid, 6),
                (0.8, lqr, 5),
                (0.8, lqr, 6),
            ]
        );
        assert!(specs[0].controller.is_none());
        let runs = spec.queued_runs(&specs);
        assert_eq!(runs[3].controller, ControllerKind::Pid);
        assert!(
            runs[3].label().starts_with("simo pid γ̄_s=1"),
            "{}",
            runs[3].label()
        );
        assert!(
            runs[0].label().starts_with("simo γ̄_s=1"),
            "{}",
            runs[0].label()
        );
        // A stored run without `controller` is AIC's.
        let mut json = serde_json::to_value(&runs[0]).unwrap();
        assert!(json.get("controller").is_none());
        json["seed"] = 9.into();
        let read: SweepRun = serde_json::from_value(json).unwrap();
        assert_eq!(read.controller, ControllerKind::Aic);
        assert_eq!(serde_json::to_value(&runs[3]).unwrap()["controller"], "pid");

        // Network conditions: delay compensation is AIC's (and aic_hold's)
        // override only; a baseline refuses it.
        spec.pairs = SweepSpec::paper(1, 0).pairs;
        spec.controllers = vec![ControllerKind::AicHold, ControllerKind::Pid];
        let delay: LinkSpec =
            serde_json::from_str(r#"{"model": "delay", "delay_steps": 3}"#).unwrap();
        spec.links = vec![NetworkCondition {
            name: "off".into(),
            sensor: delay,
            actuator: delay,
            delay_compensation: false,
        }];
        let specs = spec.run_specs().unwrap();
        let hold = specs[0].controller.clone().unwrap();
        assert_eq!(
            (hold.kind, hold.delay_compensation),
            (Some(ControllerKind::AicHold.into()), Some(false))
        );
        let pid = specs[2].controller.clone().unwrap();
        assert_eq!(
            pid,
            ControllerOverrides {
                kind: Some(ControllerKind::Pid.into()),
                ..ControllerOverrides::default()
            }
        );
        assert_eq!(spec.queued_runs(&specs)[2].network.as_deref(), Some("off"));
    }

    #[test]
    fn bad_controller_lists_name_the_field() {
        let mut spec = SweepSpec::paper(1, 0);
        spec.controllers = vec![
            ControllerKind::Pid,
            ControllerKind::Aic,
            ControllerKind::Pid,
        ];
        let e = spec.run_specs().unwrap_err();
        assert_eq!(e.field, "controllers[2]", "{e}");
        assert!(e.reason.contains("`pid`"), "{e}");
        // `vsm_droop` is the VSM's law: the run spec refuses it on SIMO, and
        // the sweep names its place in the list.
        spec.controllers = vec![ControllerKind::Aic, ControllerKind::VsmDroop];
        let e = spec.run_specs().unwrap_err();
        assert_eq!(e.field, "controllers[1]", "{e}");
        assert!(e.reason.contains("vsm"), "{e}");
        spec.scenarios = vec!["vsm".into()];
        spec.pairs = vec![[1.0, 1.0]];
        assert_eq!(spec.run_specs().unwrap().len(), 2);
        // The controllers count towards the grid's size.
        let mut spec = SweepSpec::paper(100, 0);
        assert_eq!(spec.run_specs().unwrap().len(), 1000);
        spec.controllers = vec![ControllerKind::Aic, ControllerKind::Pid];
        let e = spec.run_specs().unwrap_err();
        assert!(e.reason.contains("2000 runs"), "{e}");
    }

    #[test]
    fn the_table_has_a_row_per_cell_and_controller() {
        let mut spec = SweepSpec::paper(2, 0);
        spec.scenarios = vec!["simo".into()];
        spec.pairs = vec![[1.0, 1.0], [0.8, 0.7]];
        spec.duration = Some(0.5);
        spec.controllers = vec![ControllerKind::Aic, ControllerKind::Pid];
        let specs = spec.run_specs().unwrap();
        let mut runs = spec.queued_runs(&specs);
        // Only the first cell's runs have ended: its two rows, no others.
        for (run, s) in runs.iter_mut().zip(&specs).take(4) {
            run.ended(&Executor::run(&InProcess, s, &|_| {}));
        }
        let rows = &aggregate(&spec, &[], &runs)["simo"];
        let got: Vec<_> = rows.iter().map(|r| (r.gamma_s, r.controller)).collect();
        assert_eq!(
            got,
            [(1.0, ControllerKind::Aic), (1.0, ControllerKind::Pid)]
        );
        for (run, s) in runs.iter_mut().zip(&specs).skip(4) {
            run.ended(&Executor::run(&InProcess, s, &|_| {}));
        }
        let rows = &aggregate(&spec, &[], &runs)["simo"];
        assert_eq!(rows.len(), 4);
        // Each row is its own runs' aggregate.
        let pid_lossy: Vec<_> = runs[6..8]
            .iter()
            .map(|r| (r.metrics.unwrap(), r.state == crate::run::Phase::FINISHED))
            .collect();
        let mut expected = aggregate_metrics(0.8, 0.7, &pid_lossy, 0.5);
        expected.controller = ControllerKind::Pid;
        assert_eq!(rows[3], expected);
        assert_ne!(rows[3].pcte, rows[2].pcte);
        let json = serde_json::to_value(rows).unwrap();
        assert!(json[0].get("controller").is_none());
        assert_eq!(json[1]["controller"], "pid");
        let read: Vec<TableRow> = serde_json::from_value(json).unwrap();
        assert_eq!(&read, rows);
    }
}

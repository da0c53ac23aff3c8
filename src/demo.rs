//! The main job, `aic demo`: zenoh, the plant and the controller services in
//! one process (the embedded default, no network needed), every scenario run
//! once over that bus and checked against the in-process [`simulate`] of the
//! same spec, which it must equal to the bit (DESIGN §5).

use std::path::PathBuf;
use std::time::Instant;

use crate::bus::controller::StartError;
use crate::bus::{BusConfig, BusError, KeySpace};
use crate::report::{BusRunReport, DemoReport, DemoRunReport};
use crate::scenario::{RunSpec, SpecError, SCENARIO_NAMES};
use crate::sim::{simulate, SimError};
use crate::table::VsmCase;
use crate::wiring::start_embedded;

/// What `aic demo` runs: every scenario at one dropout pair and seed.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOptions {
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub seed: u64,
    /// Where each run's recording goes (`{runs_dir}/{run}/recording.rrd`);
    /// `None`: nothing is recorded.
    pub runs_dir: Option<PathBuf>,
}

/// One scenario's run over the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoRun {
    pub report: DemoRunReport,
    /// Wall seconds from the start request to the final status.
    pub wall_s: f64,
    /// The VSM's own terms (its run's metrics'); `None` for the tracking scenarios.
    pub vsm: Option<VsmCase>,
}

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Start(#[from] StartError),
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("bus runs differ from the in-process runs: {}", .0.join(", "))]
    Differ(Vec<String>),
    #[error("recordings failed: {}", .0.join("; "))]
    RecordingsFailed(Vec<String>),
}

/// Runs every scenario in turn, calling `on_run` as each one ends (so that
/// a person watching sees them come), and stops the services.
pub async fn run_demo(
    options: &DemoOptions,
    mut on_run: impl FnMut(&DemoRun),
) -> Result<Vec<DemoRun>, DemoError> {
    let embedded = start_embedded(
        &BusConfig::default(),
        KeySpace::default(),
        "plant-1",
        "controller-1",
        options.runs_dir.clone(),
    )
    .await?;
    let mut runs = Vec::with_capacity(SCENARIO_NAMES.len());
    for scenario in SCENARIO_NAMES {
        let spec = RunSpec::new(scenario, options.gamma_s, options.gamma_c, options.seed);
        let started = Instant::now();
        let report = embedded
            .controller
            .service
            .start_run(spec.clone(), None)
            .await?
            .wait()
            .await;
        let wall_s = started.elapsed().as_secs_f64();
        let reference = simulate(&spec.resolve()?)?;
        let matches_simulate = reference.trajectory.digest() == report.trajectory.digest();
        let vsm = report.metrics.and_then(|m| m.vsm);
        let run = DemoRun {
            report: DemoRunReport {
                run: BusRunReport::new(&spec, &report),
                matches_simulate,
            },
            wall_s,
            vsm,
        };
        on_run(&run);
        runs.push(run);
    }
    embedded.shutdown().await?;
    Ok(runs)
}

impl DemoReport {
    pub fn of_runs(runs: &[DemoRun]) -> Self {
        Self {
            runs: runs.iter().map(|r| r.report.clone()).collect(),
        }
    }

    /// Fails when a bus run differs from its in-process run, or else when a
    /// recording failed: the demo's verdict, its exit code.
    pub fn check(&self) -> Result<(), DemoError> {
        let mismatches = self.mismatches();
        if !mismatches.is_empty() {
            return Err(DemoError::Differ(mismatches));
        }
        let failures = self.recording_failures();
        if !failures.is_empty() {
            return Err(DemoError::RecordingsFailed(failures));
        }
        Ok(())
    }

    /// The scenarios whose bus run differs from the in-process run.
    pub fn mismatches(&self) -> Vec<String> {
        self.runs
            .iter()
            .filter(|r| !r.matches_simulate)
            .map(|r| r.run.scenario.clone())
            .collect()
    }

    /// `{scenario}: {why}` for each recording that failed.
    pub fn recording_failures(&self) -> Vec<String> {
        self.runs
            .iter()
            .filter_map(|r| {
                let error = r.run.recording_error()?;
                Some(format!("{}: {error}", r.run.scenario))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::Recording;
    use crate::run::Outcome;

    fn run(scenario: &str, matches_simulate: bool, recording: Option<Recording>) -> DemoRunReport {
        DemoRunReport {
            run: BusRunReport {
                scenario: scenario.into(),
                gamma_s: 0.8,
                gamma_c: 0.7,
                seed: 0,
                run: format!("controller-1-{scenario}"),
                plant: "plant-1".into(),
                outcome: Outcome::Finished,
                reason: None,
                steps: 10,
                metrics: None,
                stats: None,
                links: None,
                digest: "0".into(),
                recording,
            },
            matches_simulate,
        }
    }

    #[test]
    fn mismatches_and_failed_recordings_are_named_by_scenario() {
        let report = DemoReport {
            runs: vec![
                run("simo", true, Some(Recording::Path("runs/a.rrd".into()))),
                run(
                    "mimo",
                    false,
                    Some(Recording::Failed {
                        error: "disk full".into(),
                    }),
                ),
                run("vsm", true, None),
            ],
        };
        assert_eq!(report.mismatches(), ["mimo"]);
        assert_eq!(report.recording_failures(), ["mimo: disk full"]);
        // A mismatch is the worse news: it is the one the check reports.
        let verdict = report.check().unwrap_err().to_string();
        assert_eq!(verdict, "bus runs differ from the in-process runs: mimo");

        let recorded_badly = DemoReport {
            runs: vec![run(
                "vsm",
                true,
                Some(Recording::Failed {
                    error: "gone".into(),
                }),
            )],
        };
        let verdict = recorded_badly.check().unwrap_err().to_string();
        assert_eq!(verdict, "recordings failed: vsm: gone");

        let clean = DemoReport {
            runs: vec![run("simo", true, None)],
        };
        assert!(clean.check().is_ok());
    }
}

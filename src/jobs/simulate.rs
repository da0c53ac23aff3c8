//! `aic simulate`: one run in process, no bus — its flags, the spec they
//! make, and the run with its optional CSV and Rerun recording.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::{read_spec, JobError};
use crate::model::PlantCatalog;
use crate::plants::Plant;
use crate::record::SimRecorder;
use crate::report::SimulateReport;
use crate::scenario::{ResolvedRun, RunSpec};
use crate::sim::{simulate_plant, NoObserver, RunResult};

// `//`, not `///`: clap makes an argument struct's doc comment its command's help.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// A preset (simo, mimo, vsm) or a model of the unseen-plant suite (vanderpol, two_tank, …).
    #[arg(long, default_value = "simo")]
    pub scenario: String,
    /// Sensor link reliability γ̄_s in [0, 1].
    #[arg(long, default_value_t = 1.0)]
    pub gamma_s: f64,
    /// Actuator link reliability γ̄_c in [0, 1].
    #[arg(long, default_value_t = 1.0)]
    pub gamma_c: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seconds (default: the scenario's).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Control period in seconds (default: the scenario's).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Controller overrides as JSON, e.g. '{"eta_actor_w": 50}'.
    #[arg(long)]
    pub controller: Option<String>,
    /// A whole run spec as a JSON file; replaces the flags above.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    /// Run the plant without control.
    #[arg(long)]
    pub open_loop: bool,
    /// Write every step's signals as CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Record the run into a Rerun `.rrd` file.
    #[arg(long)]
    pub record: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

impl SimulateArgs {
    /// The job the flags describe: `--spec`'s file, else the spec the other
    /// flags make.
    pub fn job(&self) -> Result<SimulateJob, JobError> {
        let spec = match &self.spec {
            Some(path) => read_spec(path)?,
            None => {
                let mut spec = RunSpec::new(&self.scenario, self.gamma_s, self.gamma_c, self.seed);
                (spec.duration, spec.dt, spec.open_loop) = (self.duration, self.dt, self.open_loop);
                if let Some(c) = &self.controller {
                    let overrides = serde_json::from_str(c).map_err(JobError::ParseController)?;
                    spec.controller = Some(overrides);
                }
                spec
            }
        };
        let (record, csv) = (self.record.clone(), self.csv.clone());
        Ok(SimulateJob { spec, record, csv })
    }
}

/// `aic simulate`: one in-process run, optionally recorded and written as CSV.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateJob {
    pub spec: RunSpec,
    /// A Rerun `.rrd` file to record the run into; its file stem is the run's id there.
    pub record: Option<PathBuf>,
    /// Every step's signals as CSV ([`crate::report::csv`]).
    pub csv: Option<PathBuf>,
}

/// What `aic simulate` prints.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateOutcome {
    pub report: SimulateReport,
}

/// Runs a job in process; its scenario is a preset or a model of the
/// unseen-plant suite (as `aic plant --models presets,suite` serves them).
pub fn run_simulate(job: &SimulateJob) -> Result<SimulateOutcome, JobError> {
    let catalog = PlantCatalog::presets().with_suite();
    let (run, plant) = catalog.resolve(&job.spec).map_err(JobError::Spec)?;
    let result = match &job.record {
        Some(path) => simulate_recorded(&run, &plant, path)?,
        None => simulate_plant(&run, &plant, &mut NoObserver)?,
    };
    if let Some(path) = &job.csv {
        write_csv(path, &result).map_err(|source| JobError::Write {
            path: path.clone(),
            source,
        })?;
    }
    Ok(SimulateOutcome {
        report: SimulateReport::new(&run, &result),
    })
}

fn simulate_recorded(
    run: &ResolvedRun,
    plant: &std::sync::Arc<dyn Plant>,
    path: &Path,
) -> Result<RunResult, JobError> {
    let record_error = |what| {
        move |source| JobError::Record {
            what,
            path: path.to_path_buf(),
            source: Box::new(source),
        }
    };
    let id = path
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy());
    let mut recorder = SimRecorder::new(path, run, &id).map_err(record_error("starting"))?;
    let result = simulate_plant(run, plant, &mut recorder)?;
    recorder.finish(&result).map_err(record_error("writing"))?;
    Ok(result)
}

fn write_csv(path: &Path, result: &RunResult) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    crate::report::csv::write_trajectory(&mut w, &result.trajectory)?;
    w.flush()
}

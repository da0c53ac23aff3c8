//! What a sweep is: its spec ([`SweepSpec`], every field defaulting to the
//! paper's table), the cells of its grid (dropout pairs or named network
//! conditions), the controllers each cell runs, and the run specs it expands
//! to, each bad value named by its place in the spec.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::SweepRun;
use crate::control::ControllerKind;
use crate::error::FieldError;
use crate::link::LinkSpec;
use crate::model::ModelDescription;
use crate::scenario::{ControllerOverrides, NetworkLinks, RunSpec};

/// The paper's five dropout pairs `(γ̄_s, γ̄_c)`.
pub const PAPER_PAIRS: [(f64, f64); 5] =
    [(1.0, 1.0), (1.0, 0.8), (0.8, 1.0), (0.9, 0.9), (0.8, 0.7)];

pub const MAX_SWEEP_RUNS: usize = 1000;
pub const MAX_CONCURRENT: usize = 16;

fn paper_scenarios() -> Vec<String> {
    vec!["simo".into(), "mimo".into()]
}
fn paper_pairs() -> Vec<[f64; 2]> {
    PAPER_PAIRS.iter().map(|&(s, c)| [s, c]).collect()
}
fn five() -> usize {
    5
}
fn four() -> usize {
    4
}

/// A sweep: every field has the paper's table as its default (`POST /sweeps {}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    #[serde(default = "paper_scenarios")]
    pub scenarios: Vec<String>,
    /// Dropout pairs `[γ̄_s, γ̄_c]`.
    #[serde(default = "paper_pairs")]
    pub pairs: Vec<[f64; 2]>,
    /// Repetitions per cell, seeds `first_seed … first_seed + reps − 1`.
    #[serde(default = "five")]
    pub reps: usize,
    #[serde(default)]
    pub first_seed: u64,
    /// Seconds per run; each scenario's horizon when absent.
    #[serde(default)]
    pub duration: Option<f64>,
    /// Runs at once.
    #[serde(default = "four")]
    pub max_concurrent: usize,
    /// Record every run (a Rerun file each); off by default to save disk.
    #[serde(default)]
    pub record: bool,
    /// Network conditions, one grid cell each, in place of `pairs` (which
    /// must then stay at its default): named link models for both links,
    /// with delay compensation on or off.
    #[serde(
        default,
        skip_serializing_if = "Vec::is_empty",
        deserialize_with = "crate::scenario::objects"
    )]
    pub links: Vec<NetworkCondition>,
    /// The plant services to spread the runs over; every alive one when empty.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plants: Vec<String>,
    /// The controllers each cell runs, each with the same seeds (paired
    /// runs, as `aic compare`); AIC alone when empty. The table has a row
    /// per cell and controller.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub controllers: Vec<ControllerKind>,
}

/// One network condition of a sweep: a cell of its grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NetworkCondition {
    /// The condition's label in the table, unique in the sweep (1..=64 characters).
    #[schemars(length(min = 1, max = 64))]
    pub name: String,
    pub sensor: LinkSpec,
    pub actuator: LinkSpec,
    /// The controller's `delay_compensation` (on when absent).
    #[serde(default = "yes")]
    pub delay_compensation: bool,
}

fn yes() -> bool {
    true
}

/// One cell of a sweep's grid, before its seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Cell<'a> {
    /// A dropout pair: Bernoulli links without delay.
    Pair(f64, f64),
    Links(&'a NetworkCondition),
}

impl Cell<'_> {
    /// The cell's run of `scenario` with `controller` on `seed`. AIC's
    /// controller kind stays absent, so that a sweep without `controllers`
    /// makes the run specs it made before the field existed.
    pub(super) fn spec(
        &self,
        scenario: &str,
        controller: ControllerKind,
        seed: u64,
        duration: Option<f64>,
    ) -> RunSpec {
        let mut spec = match *self {
            Cell::Pair(gs, gc) => RunSpec::new(scenario, gs, gc, seed),
            Cell::Links(l) => RunSpec::new(scenario, 1.0, 1.0, seed).with_links(NetworkLinks {
                sensor: l.sensor,
                actuator: l.actuator,
            }),
        };
        let mut overrides = ControllerOverrides::default();
        if controller != ControllerKind::Aic {
            overrides.kind = Some(controller.into());
        }
        // Delay compensation is AIC's: a baseline refuses the field, and
        // handles delay (or not) by its own law.
        if let (Cell::Links(l), true) = (self, controller.is_aic()) {
            overrides.delay_compensation = Some(l.delay_compensation);
        }
        if overrides != ControllerOverrides::default() {
            spec.controller = Some(overrides);
        }
        spec.duration = duration;
        spec
    }
    pub(super) fn network(&self) -> Option<&str> {
        match self {
            Cell::Pair(..) => None,
            Cell::Links(l) => Some(&l.name),
        }
    }
}

impl SweepSpec {
    /// The paper's Table "tab:eval1": SIMO and MIMO × its five pairs × `reps` seeds.
    pub fn paper(reps: usize, first_seed: u64) -> Self {
        Self {
            scenarios: paper_scenarios(),
            pairs: paper_pairs(),
            reps,
            first_seed,
            duration: None,
            max_concurrent: four(),
            record: false,
            links: Vec::new(),
            plants: Vec::new(),
            controllers: Vec::new(),
        }
    }

    /// The controllers each cell runs: `controllers`, or AIC alone.
    pub fn controller_kinds(&self) -> Vec<ControllerKind> {
        if self.controllers.is_empty() {
            vec![ControllerKind::Aic]
        } else {
            self.controllers.clone()
        }
    }

    /// Whether the sweep runs a controller other than AIC (then its table,
    /// page and recording name the controller of each row and line).
    pub fn compares_controllers(&self) -> bool {
        self.controllers.iter().any(|&k| k != ControllerKind::Aic)
    }

    /// The runs of `specs` (what [`Self::run_specs`] gave) as queued, each
    /// with its cell's network condition (its controller is in its spec).
    pub fn queued_runs(&self, specs: &[RunSpec]) -> Vec<SweepRun> {
        let cells = self.cells();
        let per_cell = self.reps.max(1) * self.controller_kinds().len();
        specs
            .iter()
            .enumerate()
            .map(|(i, spec)| {
                let cell = cells.get((i / per_cell) % cells.len().max(1));
                SweepRun::queued(spec, cell.and_then(Cell::network))
            })
            .collect()
    }

    /// The grid's cells: the network conditions when there are any, else the pairs.
    pub(super) fn cells(&self) -> Vec<Cell<'_>> {
        if self.links.is_empty() {
            self.pairs
                .iter()
                .map(|&[gs, gc]| Cell::Pair(gs, gc))
                .collect()
        } else {
            self.links.iter().map(Cell::Links).collect()
        }
    }

    fn check_links(&self) -> Result<(), FieldError> {
        if self.links.is_empty() {
            return Ok(());
        }
        if self.pairs != paper_pairs() {
            return Err(FieldError::new(
                "pairs",
                "give the grid's cells either as `pairs` or as `links`, not both",
            ));
        }
        for (i, l) in self.links.iter().enumerate() {
            if l.name.is_empty() || l.name.chars().count() > 64 {
                return Err(FieldError::new(
                    format!("links[{i}].name"),
                    "must be 1..=64 characters",
                ));
            }
            if self.links[..i].iter().any(|other| other.name == l.name) {
                return Err(FieldError::new(
                    format!("links[{i}].name"),
                    format!("`{}` names two conditions", l.name),
                ));
            }
        }
        Ok(())
    }

    fn check_controllers(&self) -> Result<(), FieldError> {
        for (i, k) in self.controllers.iter().enumerate() {
            if self.controllers[..i].contains(k) {
                return Err(FieldError::new(
                    format!("controllers[{i}]"),
                    format!("`{k}` is named twice"),
                ));
            }
        }
        Ok(())
    }

    /// The grid's run specs, scenario-major, then cell (pair or network
    /// condition), then controller, then seed; checked, a bad value named by
    /// its place in the sweep spec. Scenarios are presets.
    pub fn run_specs(&self) -> Result<Vec<RunSpec>, FieldError> {
        self.run_specs_among(&[])
    }

    /// [`Self::run_specs`] where a scenario may also be one of `models`
    /// (what alive plants advertise).
    pub fn run_specs_among(&self, models: &[ModelDescription]) -> Result<Vec<RunSpec>, FieldError> {
        if self.scenarios.is_empty() {
            return Err(FieldError::new(
                "scenarios",
                "must name at least one scenario",
            ));
        }
        if self.pairs.is_empty() {
            return Err(FieldError::new(
                "pairs",
                "must hold at least one [gamma_s, gamma_c]",
            ));
        }
        self.check_links()?;
        self.check_controllers()?;
        let cells = self.cells();
        let controllers = self.controller_kinds();
        if self.reps == 0 {
            return Err(FieldError::new("reps", "must be ≥ 1"));
        }
        if self.max_concurrent == 0 || self.max_concurrent > MAX_CONCURRENT {
            return Err(FieldError::new(
                "max_concurrent",
                format!(
                    "must be in 1..={MAX_CONCURRENT}, got {}",
                    self.max_concurrent
                ),
            ));
        }
        if self.first_seed.checked_add(self.reps as u64 - 1).is_none() {
            return Err(FieldError::new(
                "first_seed",
                format!(
                    "the seeds first_seed … first_seed + reps − 1 must be ≤ {}; got first_seed {} and reps {}",
                    u64::MAX,
                    self.first_seed,
                    self.reps
                ),
            ));
        }
        let total = self
            .scenarios
            .len()
            .saturating_mul(cells.len())
            .saturating_mul(controllers.len())
            .saturating_mul(self.reps);
        if total > MAX_SWEEP_RUNS {
            return Err(FieldError::new(
                "reps",
                format!("the grid has {total} runs; at most {MAX_SWEEP_RUNS}"),
            ));
        }
        let mut specs = Vec::with_capacity(total);
        for (si, scenario) in self.scenarios.iter().enumerate() {
            for (ci, cell) in cells.iter().enumerate() {
                for (ki, &controller) in controllers.iter().enumerate() {
                    for rep in 0..self.reps as u64 {
                        let seed = self.first_seed + rep;
                        let spec = cell.spec(scenario, controller, seed, self.duration);
                        spec.resolve_among(models).map_err(|e| {
                            let field = match (e.field.as_str(), cell) {
                                ("scenario", _) => format!("scenarios[{si}]"),
                                // The kind is the sweep's `controllers[ki]`
                                // (`vsm_droop` on a plant that is not a vsm).
                                ("controller.kind", _) => format!("controllers[{ki}]"),
                                ("gamma_s", Cell::Pair(..)) => format!("pairs[{ci}][0]"),
                                ("gamma_c", Cell::Pair(..)) => format!("pairs[{ci}][1]"),
                                (other, Cell::Links(_)) => match other.strip_prefix("links.") {
                                    Some(rest) => format!("links[{ci}].{rest}"),
                                    None => other.to_string(),
                                },
                                (other, _) => other.to_string(),
                            };
                            e.at(field)
                        })?;
                        specs.push(spec);
                    }
                }
            }
        }
        Ok(specs)
    }
}

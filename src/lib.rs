//! aic-cosim: the Actor-Identifier-Critic controller against nonlinear plants
//! over lossy links.
//!
//! # Layout
//! The core — pure: no I/O, no async, time passed in:
//! - [`aic`]: the controller (actor, identifier, critic, one `step`) and its
//!   gradients, each checked against finite differences;
//!   [`aic::default_controller`] builds a controller from plain numbers
//!   (dimensions, step, cost, bound, the reference's scales).
//! - [`plants`]: SIMO, MIMO and VSM plants with RK4 integration, and the
//!   unseen-plant suite's six plants.
//! - [`link`]: seeded models of the sensor and actuator links: loss
//!   (Bernoulli, Gilbert–Elliott), then delay with jitter.
//! - [`metrics`]: NRMSE, PCC, settle time, OTE/PCTE, identifier alignment,
//!   statistics over repetitions.
//! - [`control`]: the interface every controller implements
//!   ([`control::ControlLaw`]) and the baselines AIC is compared with (PID,
//!   LQR with a Kalman filter, feedback linearisation with the true model,
//!   the VSM's droop law).
//! - [`reference`], [`rng`], [`error`]: reference trajectories, seeded
//!   streams, the field-level error.
//!
//! What a model is and what a run asks for, on the core (pure too):
//! - [`model`]: what a plant advertises about a model
//!   ([`model::ModelDescription`]), a catalog's unit ([`model::PlantEntry`]),
//!   the catalog ([`model::PlantCatalog`]) and the suite's entries
//!   ([`model::suite`]).
//! - [`scenario`]: the presets, the run spec and its resolution against a
//!   preset, a model or a catalog — in one place, [`scenario::resolve`].
//!
//! The loop, on those:
//! - [`run`]: a run's life — [`run::Phase`], [`run::Outcome`], the end-of-step
//!   rule, the report — one model on the wire, on disk, in recordings, sweeps
//!   and REST; and what a run records step by step ([`run::trajectory`]).
//! - [`sim`]: the in-process lockstep loop (also a catalog's in-process run,
//!   [`model::PlantCatalog::simulate`]) and the plant side's per-step record
//!   ([`sim::TruthView`]).
//!
//! Grids of runs, on the loop:
//! - [`sweep`]: a grid of run specs, its runner with bounded concurrency over
//!   an executor (in process here), and its aggregation.
//! - [`table`]: the paper's Table "tab:eval1" and the VSM case; [`network`]:
//!   the same systems under bursty loss, delay and jitter (`aic network`);
//!   [`suite`]: the unseen-plant suite (`aic suite`) with the default
//!   controller, and SIMO/MIMO with it beside their presets; [`family`]:
//!   the default controller on a generated plant family, development and
//!   test seeds apart (`aic family`); [`compare`]: AIC against the
//!   baselines on the same links, paired by seed (`aic compare`).
//!
//! Services, the adapters around all of it:
//! - [`bus`]: the Zenoh key space, the message types and codec, session
//!   config, and the plant and controller services (thin async adapters).
//! - [`observe`]: what follows a run of the controller service (the observer
//!   traits, the live progress); [`wiring`] puts the services and their
//!   observers together, the embedded default among them.
//! - [`registry`]: the runs on disk; [`sweeps`]: sweeps as a service (over
//!   the bus, on disk, resumed on their named plants, recorded).
//! - [`record`]: Rerun recordings and the dashboards (blueprints); the only
//!   module that calls the Rerun API. [`cpu`]: CPU time from `/proc`.
//! - [`api`]: the REST API (axum), the web page, the hosted viewer.
//!
//! Jobs and reports, on the services:
//! - [`jobs`]: what each of `aic`'s commands does, with its arguments.
//! - [`report`]: the typed `--json` documents of `aic`, their schemas, text
//!   and CSV printers (a printer reads a report; it imports no bench).
//! - [`bench`]: the timing harness behind `aic bench` and `cargo bench`.
//! - [`demo`]: the main job, `aic demo`: every scenario over the embedded
//!   bus, checked against `sim`.
//!
//! A module imports only its own layer or those listed before it, and no
//! two files import each other in a circle: `tests/it/layers.rs` fails
//! otherwise.
//!
//! The controller never reads a plant's `f` or `g`: it is driven only by
//! (possibly missing) state samples.

// Index loops mirror the subscripts of the equations they implement.
#![allow(clippy::needless_range_loop)]

pub mod aic;
pub mod api;
pub mod bench;
pub mod bus;
pub mod compare;
pub mod control;
pub mod cpu;
pub mod demo;
pub mod error;
pub mod family;
pub mod jobs;
pub mod link;
pub mod metrics;
pub mod model;
pub mod network;
pub mod observe;
pub mod plants;
pub mod record;
pub mod reference;
pub mod registry;
pub mod report;
pub mod rng;
pub mod run;
pub mod scenario;
pub mod sim;
pub mod suite;
pub mod sweep;
pub mod sweeps;
pub mod table;
pub mod wiring;

/// Schema files as checked in (`aic schemas`): `{name}.schema.json` and the
/// schema as pretty JSON, newline-terminated.
pub fn schema_files(schemas: Vec<(&'static str, schemars::Schema)>) -> Vec<(String, String)> {
    schemas
        .into_iter()
        .map(|(name, schema)| {
            // Plain data with string keys: serialising it cannot fail.
            let text = serde_json::to_string_pretty(&schema).expect("schemas serialise") + "\n";
            (format!("{name}.schema.json"), text)
        })
        .collect()
}

//! aic-cosim: the Actor-Identifier-Critic controller against nonlinear plants
//! over lossy links.
//!
//! # Layout
//! - [`aic`]: the controller core (actor, identifier, critic, one `step`); pure.
//! - [`plants`]: SIMO, MIMO and VSM plants with RK4 integration; pure.
//! - [`link`]: seeded packet-loss models of the sensor and actuator links; pure.
//! - [`metrics`]: NRMSE, PCC, settle time, OTE/PCTE, identifier alignment,
//!   statistics over repetitions; pure.
//! - [`sim`]: the in-process lockstep loop (plant, links, controller); pure.
//! - [`reference`]: reference trajectories as serialisable specs.
//! - [`scenario`]: the presets (plant + controller + run parameters) and the run spec.
//! - [`table`]: the paper's Table "tab:eval1" and the VSM case, run in parallel.
//! - [`bench`]: the timing harness behind `aic bench` and `cargo bench`.
//! - [`rng`]: seeded random streams derived from one run seed.
//! - [`bus`]: the Zenoh key space, the message types and codec, session
//!   config, and the plant and controller services (thin async adapters).
//! - [`registry`]: the runs on disk (`runs/{id}/spec.json`, `state.json`,
//!   `metrics.json`, `recording.rrd`).
//! - [`api`]: the REST API (axum): runs, sweeps, recordings, OpenAPI.
//! - [`record`]: Rerun recordings of runs and the dashboards (blueprints);
//!   the only module that calls the Rerun API.
//! - [`demo`]: the main job, `aic demo`: every scenario over the embedded bus, checked against `sim`.
//! - [`jobs`]: what `aic`'s commands do beyond one library call (a recorded run, the REST API, …).
//! - [`report`]: the typed `--json` documents of `aic`, their schemas, text and CSV printers.
//!
//! The core never reads a plant's `f` or `g` from the controller side: the
//! controller is driven only by (possibly missing) state samples.

// Index loops mirror the subscripts of the equations they implement.
#![allow(clippy::needless_range_loop)]

pub mod aic;
pub mod api;
pub mod bench;
pub mod bus;
pub mod demo;
pub mod jobs;
pub mod link;
pub mod metrics;
pub mod plants;
pub mod record;
pub mod reference;
pub mod registry;
pub mod report;
pub mod rng;
pub mod scenario;
pub mod sim;
pub mod table;

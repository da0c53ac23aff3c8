//! Scenario presets, the run spec and its resolution: what a user asks for
//! and the exact run it becomes.
//!
//! A [`RunSpec`] names a scenario (a preset, [`presets`]) or a model a plant
//! advertises ([`crate::model`]) and says what to change for one run;
//! [`resolve`] checks it and yields the exact parameters the run uses
//! ([`ResolvedRun`]). The files, bottom up:
//! - [`presets`]: SIMO, MIMO and VSM with their controller presets;
//! - [`overrides`]: the controller parameters a run or a model's hints change;
//! - [`spec`]: the run spec and its links, as they come over the wire;
//! - [`resolved`]: what a resolution yields;
//! - [`resolve`]: the resolution itself, in one place (it alone reads
//!   [`crate::model`], which reads the files above it here).

pub mod overrides;
pub mod presets;
pub mod resolve;
pub mod resolved;
pub mod spec;

pub use crate::error::FieldError;
pub use overrides::ControllerOverrides;
pub use presets::{all_scenarios, scenario, vsm_params, Scenario, SCENARIO_NAMES};
pub use resolve::unknown_scenario;
pub use resolved::{ResolvedRun, ResolvedValues, RunParameters, SpecError};
pub(crate) use spec::objects;
pub use spec::{LinksSpec, Mode, NetworkLinks, RunSpec, MAX_STEPS};

//! Sweeps as a service runs them: over the bus through its controller
//! service ([`OverTheBus`], what `POST /sweeps` uses), kept in the registry
//! and resumed after a restart ([`Sweeps`], [`Sweep`], [`wait_for_plants`]),
//! and recorded as they run. The grid itself — the spec, its cells, the
//! grid runner and the aggregation — is [`crate::sweep`]'s.

mod over_the_bus;
mod recording;
mod resume;
mod running;
mod store;

pub use over_the_bus::OverTheBus;
pub use resume::wait_for_plants;
pub use running::Sweep;
pub use store::{SweepDir, Sweeps};

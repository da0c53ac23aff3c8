//! The bus adapters (DESIGN §5): key expressions, the message types and their
//! codec, session configuration, and the two services. The services are thin:
//! the plant side steps [`crate::sim::PlantRunner`], the controller side steps
//! [`crate::aic::Controller`]; everything here is moving frames (and counting
//! them, [`traffic`]).

pub mod bench;
pub mod controller;
pub mod keys;
pub mod messages;
pub mod plant;
pub mod session;
pub mod traffic;

pub use keys::KeySpace;
pub use session::{BusConfig, BusError, BusMode};

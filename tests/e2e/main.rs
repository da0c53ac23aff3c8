//! The end-to-end tests: real services on loopback (zenoh sessions, child
//! processes, the REST API, the Python clients), in one binary. Tests whose
//! figures depend on the machine being calm take [`support::heavy`].

#[path = "../support/mod.rs"]
mod support;

mod api_e2e;
mod batches;
mod browser;
mod bus_bench;
mod bus_e2e;
mod bus_faults;
mod bus_realtime;
mod multihost;
mod own_plant;
mod plant_load;
mod python_controller;
mod python_plant;
mod recording;
mod router;
mod soak;
mod sweep_bench;
mod sweep_paper;

//! The in-process tests: one binary, no bus, no child processes.

mod determinism;
mod family;
mod layers;
mod model_free;
mod paper_table;
mod schemas;
mod suite;

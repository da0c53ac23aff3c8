//! The documents `aic … --json` writes (DESIGN §8), one type per document,
//! with their JSON Schemas for `schemas/cli/`: single runs ([`run`]), the
//! benches ([`bench`], [`sweep_bench`]), the grids' tables (their own
//! modules' types, named here). The text the commands print without
//! `--json` is in [`text`], the per-step CSV of `aic simulate --csv` in
//! [`csv`]. The commands fill the documents in; the printers only read them
//! (a report imports no bench).
//!
//! Scripts read these documents by key, so the key names and their nesting
//! are a contract: the tests pin the ones scripts use, and the checked-in
//! schemas fail the drift test when a type changes.

pub mod bench;
pub mod compare;
pub mod csv;
pub mod family;
pub mod run;
pub mod sweep_bench;
pub mod tables;
pub mod text;

#[cfg(test)]
mod tests;

pub use bench::{
    BenchReport, BusBench, BusBenchReport, BusRound, PerSystem, RealtimeBench, RecordingBench,
};
pub use run::{
    BusRunReport, ControllerRunsReport, DemoReport, DemoRunReport, Recording, SimulateReport,
};
pub use sweep_bench::{
    CpuSpent, RouterRound, SweepBench, SweepBenchReport, SweepMeasure, SweepProfile, SweepTargets,
    SweepTraffic, ThreadLoad, TrafficPerStep,
};

use crate::scenario::Scenario;
use crate::table::Table;

/// `aic table --json`.
pub type TableReport = Table;

/// `aic network --json`.
pub type NetworkReport = crate::network::NetworkTable;

/// `aic suite --json`.
pub type SuiteReport = crate::suite::SuiteReport;

/// `aic compare --json`.
pub type CompareReport = crate::compare::CompareReport;
/// `aic family --json`.
pub type FamilyReport = crate::family::FamilyReport;

/// `aic scenarios`: every preset with all its parameters.
pub type ScenariosReport = Vec<Scenario>;

/// Every document with its schema file name, for `schemas/cli/`.
pub fn schemas() -> Vec<(&'static str, schemars::Schema)> {
    vec![
        ("simulate", schemars::schema_for!(SimulateReport)),
        ("bus_run", schemars::schema_for!(BusRunReport)),
        ("demo", schemars::schema_for!(DemoReport)),
        (
            "controller_runs",
            schemars::schema_for!(ControllerRunsReport),
        ),
        ("bench", schemars::schema_for!(BenchReport)),
        ("bus_bench", schemars::schema_for!(BusBenchReport)),
        ("sweep_bench", schemars::schema_for!(SweepBenchReport)),
        ("table", schemars::schema_for!(TableReport)),
        ("network", schemars::schema_for!(NetworkReport)),
        ("scenarios", schemars::schema_for!(ScenariosReport)),
        ("suite", schemars::schema_for!(SuiteReport)),
        ("family", schemars::schema_for!(FamilyReport)),
        ("compare", schemars::schema_for!(CompareReport)),
    ]
}

/// The files of `schemas/cli/`: name and pretty JSON text, newline-terminated.
pub fn schema_files() -> Vec<(String, String)> {
    crate::schema_files(schemas())
}

//! The documents `aic … --json` writes (DESIGN §8), one type per document,
//! with their JSON Schemas for `schemas/cli/`; the text the commands print
//! without `--json` is in [`text`], the per-step CSV of `aic simulate --csv`
//! in [`csv`].
//!
//! Scripts read these documents by key, so the key names and their nesting
//! are a contract: the tests below pin the ones scripts use, and the checked-in
//! schemas fail the drift test when a type changes.

pub mod csv;
pub mod text;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::bench::{bench_recording, bench_scenario, BenchError, RecordingBench};
use crate::run::{LoopStats, Outcome, RecordingState, RunReport};
use crate::scenario::{NetworkLinks, ResolvedRun, RunSpec, Scenario};
use crate::sim::{LinksStats, RunMetrics, RunResult};
use crate::table::Table;

/// `aic simulate --json`: one in-process run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SimulateReport {
    pub scenario: String,
    /// The sensor link's long-run delivery probability (`γ̄_s`; the spec's
    /// `gamma_s` for a Bernoulli link).
    pub gamma_s: f64,
    /// The actuator link's long-run delivery probability (`γ̄_c`).
    pub gamma_c: f64,
    pub seed: u64,
    /// The steps the spec asks for; a diverged run stops before.
    pub steps: usize,
    /// The steps done (below `steps` when the run diverged).
    pub steps_done: usize,
    /// `finished` or `diverged`.
    pub outcome: Outcome,
    /// Why a run that did not finish ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub metrics: RunMetrics,
    /// The links the run used.
    pub network: NetworkLinks,
    /// What the links did.
    pub links: LinksStats,
    /// FNV-1a over every state and command: two runs with the same digest
    /// went through the same numbers.
    pub digest: String,
}

impl SimulateReport {
    /// `planned_steps`: the steps the resolved spec asks for.
    pub fn new(run: &ResolvedRun, result: &RunResult) -> Self {
        let spec = &run.spec;
        Self {
            scenario: spec.scenario.clone(),
            gamma_s: run.controller.gamma_s,
            gamma_c: run.controller.gamma_c,
            seed: spec.seed,
            steps: run.steps,
            steps_done: result.trajectory.steps(),
            outcome: result.ending.outcome,
            reason: result.ending.reason.clone(),
            metrics: result.metrics,
            network: run.links,
            links: result.links,
            digest: result.trajectory.digest(),
        }
    }
}

/// Where a bus run's recording went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum Recording {
    /// The `.rrd` file.
    Path(String),
    /// Why the recording failed (the run itself may have finished).
    Failed { error: String },
}

/// One run over the bus as the controller saw it: a line of
/// `aic controller --run …`, an element of its `--json` and of `aic demo --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BusRunReport {
    pub scenario: String,
    pub gamma_s: f64,
    pub gamma_c: f64,
    pub seed: u64,
    pub run: String,
    pub plant: String,
    /// The run's final state: `finished`, `failed`, `stopped`, `diverged`.
    pub outcome: Outcome,
    pub reason: Option<String>,
    pub steps: u64,
    pub metrics: Option<RunMetrics>,
    /// The plant side's loop statistics.
    pub stats: Option<LoopStats>,
    /// What the links did, as the plant reported it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub links: Option<LinksStats>,
    pub digest: String,
    /// `null` when the service does not record.
    pub recording: Option<Recording>,
}

impl BusRunReport {
    pub fn new(spec: &RunSpec, report: &RunReport) -> Self {
        Self {
            scenario: spec.scenario.clone(),
            gamma_s: spec.gamma_s,
            gamma_c: spec.gamma_c,
            seed: spec.seed,
            run: report.run.clone(),
            plant: report.plant.clone(),
            outcome: report.outcome,
            reason: report.reason.clone(),
            steps: report.steps,
            metrics: report.metrics,
            stats: report.plant_stats,
            links: report.links,
            digest: report.trajectory.digest(),
            recording: report.recording.as_ref().map(|r| match r {
                RecordingState::Written(path) => Recording::Path(path.display().to_string()),
                RecordingState::Failed(error) => Recording::Failed {
                    error: error.clone(),
                },
            }),
        }
    }

    /// The recording's path, when one was written.
    pub fn recording_path(&self) -> Option<&str> {
        match &self.recording {
            Some(Recording::Path(path)) => Some(path),
            _ => None,
        }
    }

    /// Why the recording failed, when it did.
    pub fn recording_error(&self) -> Option<&str> {
        match &self.recording {
            Some(Recording::Failed { error }) => Some(error),
            _ => None,
        }
    }
}

/// One run of `aic demo`: the bus run and whether it is bit-identical to
/// `aic simulate` of the same spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DemoRunReport {
    #[serde(flatten)]
    pub run: BusRunReport,
    pub matches_simulate: bool,
}

/// `aic demo --json`: every scenario once over the embedded bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DemoReport {
    pub runs: Vec<DemoRunReport>,
}

/// `aic controller --run … --json`: the given specs, run concurrently.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerRunsReport {
    pub runs: Vec<BusRunReport>,
}

/// One figure for each of the two benchmarked systems.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "PerSystem_of_{T}")]
pub struct PerSystem<T> {
    pub simo: T,
    pub mimo: T,
}

/// `aic bench --json`: the controller step and whole in-process runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BenchReport {
    /// Median nanoseconds per controller step over a whole run's samples.
    pub step_ns: PerSystem<f64>,
    /// Median wall milliseconds of a whole in-process run.
    pub run_ms: PerSystem<f64>,
    pub steps: PerSystem<usize>,
    /// The same runs recorded to a Rerun file.
    pub recording: PerSystem<RecordingBench>,
    /// Repetitions behind every median.
    pub repeats: usize,
}

impl BenchReport {
    /// Measures SIMO and MIMO, `repeats` times each (at least once).
    pub fn measure(repeats: usize) -> Result<Self, BenchError> {
        let repeats = repeats.max(1);
        let simo = bench_scenario("simo", repeats)?;
        let mimo = bench_scenario("mimo", repeats)?;
        Ok(Self {
            step_ns: PerSystem {
                simo: simo.step_ns,
                mimo: mimo.step_ns,
            },
            run_ms: PerSystem {
                simo: simo.run_ms,
                mimo: mimo.run_ms,
            },
            steps: PerSystem {
                simo: simo.steps,
                mimo: mimo.steps,
            },
            recording: PerSystem {
                simo: bench_recording("simo", repeats)?,
                mimo: bench_recording("mimo", repeats)?,
            },
            repeats,
        })
    }
}

/// `aic bench --bus --json`: everything sits under `bus`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BusBenchReport {
    pub bus: BusBench,
}

/// Medians over the rounds of `aic bench --bus`; every ratio is taken within
/// a round, then its median over the rounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BusBench {
    pub repeats: usize,
    /// One lockstep run between this process and a plant process.
    pub lockstep_steps_per_s: f64,
    /// Zenoh round trips over one stream between the same two processes.
    pub pingpong_per_s: f64,
    pub lockstep_over_pingpong: f64,
    pub concurrent_runs: usize,
    /// Steps per second summed over `concurrent_runs` runs at once.
    pub concurrent_steps_per_s: f64,
    pub concurrent_over_single: f64,
    /// Round trips per second summed over `concurrent_runs` streams at once.
    pub pingpong_concurrent_per_s: f64,
    pub pingpong_concurrent_over_single: f64,
    pub recorded_lockstep_steps_per_s: f64,
    /// How many times longer the recorded run takes.
    pub recorded_over_plain_time: f64,
    pub recording_bytes_per_1000_steps: f64,
    pub realtime: RealtimeBench,
}

/// One real-time run at 1 ms, beside the transport paced on the same clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RealtimeBench {
    pub dt_s: f64,
    pub steps: u64,
    pub outcome: Outcome,
    pub deadline_misses: u64,
    pub miss_ratio: f64,
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
    /// Paced pongs not back by the next tick: the floor of `deadline_misses`.
    pub pingpong_late: usize,
    pub pingpong_late_ratio: f64,
    pub pingpong_p50_us: Option<f64>,
    pub pingpong_p99_us: Option<f64>,
}

/// `aic bench --sweep --json`: everything sits under `sweep`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepBenchReport {
    pub sweep: SweepBench,
}

/// A sweep's runs per second over the bus with 1, 2 and 4 plant processes,
/// beside the same grid in process, and one lockstep run through a router
/// beside the same run peer to peer ([`crate::bench::sweep`]). The arrays
/// follow `plants`. Each figure is its median over the rounds
/// (`sweep_rounds` for the sweeps, `repeats` for the router), and each ratio
/// is taken within a round before its median.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepBench {
    /// Cores this process may use (`std::thread::available_parallelism`).
    pub cores: usize,
    /// Runs in the grid (the paper's: 50, all lockstep and unrecorded).
    pub runs: usize,
    /// Their steps in all.
    pub steps: u64,
    /// Runs at once over the bus (the sweep's `max_concurrent`).
    pub max_concurrent: usize,
    /// Runs each plant process takes at once (`aic plant --capacity`), per
    /// plant count: `max_concurrent` spread evenly.
    pub plant_capacity: Vec<usize>,
    pub sweep_rounds: usize,
    /// Plant processes, one count per sweep.
    pub plants: Vec<usize>,
    pub runs_per_s: Vec<f64>,
    pub steps_per_s: Vec<f64>,
    /// Each count's runs/s over the first count's (`runs_per_s[i] / runs_per_s[0]`).
    pub over_one: Vec<f64>,
    /// Each count's runs/s over the in-process runs/s: how far the bus is from
    /// what the cores do without it.
    pub over_in_process: Vec<f64>,
    /// Seconds each sweep took.
    pub wall_s: Vec<f64>,
    /// The same grid in this process, no bus (`aic table`'s executor), on
    /// `in_process_threads` threads.
    pub in_process_runs_per_s: f64,
    pub in_process_threads: usize,
    /// Where the CPU went; absent without Linux's `/proc`.
    pub profile: Option<SweepProfile>,
    /// Rounds of the router comparison.
    pub repeats: usize,
    /// Steps of its one lockstep run (SIMO at (0.8, 0.7)).
    pub lockstep_steps: u64,
    /// That run through a zenoh router: `aic router`, the plant and the
    /// controller its clients.
    pub router_steps_per_s: f64,
    /// The same run between a plant process and the controller as peers, linked directly.
    pub direct_steps_per_s: f64,
    pub router_over_direct: f64,
    /// Bare zenoh round trips between the same two processes through the
    /// router over directly, in the same rounds: the transport's own ratio,
    /// the bound of `router_over_direct`.
    pub pingpong_router_over_direct: f64,
    /// `router_over_direct / pingpong_router_over_direct` per round (median):
    /// 1 means the runs lose through the router just what zenoh itself does.
    pub router_over_direct_of_bound: f64,
    pub targets: SweepTargets,
}

/// The CPU time (user + system, from `/proc`) of each side over each sweep,
/// per plant count. The plant side is every plant process together; the
/// controller side is the bench process (the controller service, zenoh, the
/// sweep's threads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepProfile {
    pub plant_cpu_s: Vec<f64>,
    /// Of `plant_cpu_s`, in the kernel.
    pub plant_sys_s: Vec<f64>,
    pub controller_cpu_s: Vec<f64>,
    /// Of `controller_cpu_s`, in the kernel.
    pub controller_sys_s: Vec<f64>,
    /// Both sides' CPU seconds per run.
    pub cpu_s_per_run: Vec<f64>,
    /// `cores / cpu_s_per_run`: the runs/s the cores would allow at that
    /// cost if the bench had all of them and kept them busy.
    pub cpu_bound_runs_per_s: Vec<f64>,
    /// Both sides' CPU over wall time × cores: 1 when every core was busy
    /// for the whole sweep.
    pub cpu_utilisation: Vec<f64>,
    /// CPU seconds per run of the in-process sweep: a run's own work.
    pub in_process_cpu_s_per_run: Option<f64>,
    /// The share of all the machine's core time anyone used over each sweep
    /// (this bench, other processes, a hypervisor's steal): beside
    /// `cpu_utilisation`, how much of the machine the bench had.
    pub machine_busy: Vec<f64>,
    /// The same over the in-process sweep.
    pub in_process_machine_busy: Option<f64>,
    /// The controller process's busiest thread (in the last round).
    pub controller_busiest: Vec<Option<ThreadLoad>>,
    /// The busiest thread of all plant processes (in the last round).
    pub plant_busiest: Vec<Option<ThreadLoad>>,
}

/// One thread's CPU over a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ThreadLoad {
    /// Its name (`/proc/…/task/…/stat`).
    pub name: String,
    pub cpu_s: f64,
    /// `cpu_s` over the sweep's wall time: near 1, that thread is the bound.
    pub busy: f64,
}

/// The targets of issue 12 the figures are read against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepTargets {
    /// `router_over_direct` at least this.
    pub router_over_direct: f64,
    /// `over_one` of 2 plant processes at least this.
    pub two_plants_over_one: f64,
}

/// `aic table --json`.
pub type TableReport = Table;

/// `aic network --json`.
pub type NetworkReport = crate::network::NetworkTable;

/// `aic suite --json`.
pub type SuiteReport = crate::suite::SuiteReport;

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
    ]
}

/// The files of `schemas/cli/`: name and pretty JSON text, newline-terminated.
pub fn schema_files() -> Vec<(String, String)> {
    crate::schema_files(schemas())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use serde::de::DeserializeOwned;
    use serde_json::Value;

    use super::*;
    use crate::metrics::{Accuracy, Stat, TrackingMetrics};
    use crate::table::{AccuracyStats, TableRow, VsmCase, VsmTable};

    /// Every key path of a document: `a.b`, an array's elements as `a[].b`.
    fn key_paths(doc: &Value) -> BTreeSet<String> {
        fn walk(v: &Value, at: &str, out: &mut BTreeSet<String>) {
            match v {
                Value::Object(map) => {
                    for (key, v) in map {
                        let path = if at.is_empty() {
                            key.clone()
                        } else {
                            format!("{at}.{key}")
                        };
                        walk(v, &path, out);
                        out.insert(path);
                    }
                }
                Value::Array(items) => {
                    for item in items {
                        walk(item, &format!("{at}[]"), out);
                    }
                }
                _ => {}
            }
        }
        let mut out = BTreeSet::new();
        walk(doc, "", &mut out);
        out
    }

    /// Serialises `doc`, checks that it reads back the same, and returns its key paths.
    fn paths_of<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(
        doc: &T,
    ) -> BTreeSet<String> {
        let value = serde_json::to_value(doc).unwrap();
        let back: T = serde_json::from_value(value.clone()).unwrap();
        assert_eq!(&back, doc);
        key_paths(&value)
    }

    fn assert_keys(paths: &BTreeSet<String>, expected: &[&str]) {
        let missing: Vec<_> = expected.iter().filter(|k| !paths.contains(**k)).collect();
        assert!(missing.is_empty(), "missing {missing:?} in {paths:?}");
    }

    /// The keys directly under `at` ("" for the top).
    fn children<'a>(paths: &'a BTreeSet<String>, at: &str) -> BTreeSet<&'a str> {
        paths
            .iter()
            .filter_map(|p| match at {
                "" => Some(p.as_str()),
                _ => p.strip_prefix(at)?.strip_prefix('.'),
            })
            .filter(|rest| !rest.contains(['.', '[']))
            .collect()
    }

    fn metrics() -> RunMetrics {
        let accuracy = Accuracy {
            nrmse: 0.01,
            pcc: 0.99,
        };
        RunMetrics {
            tracking: TrackingMetrics {
                ote: accuracy,
                pcte: accuracy,
                settle_s: Some(2.5),
                settled: true,
            },
            alignment: Some(0.9),
        }
    }

    fn bus_run(recording: Option<Recording>) -> BusRunReport {
        BusRunReport {
            scenario: "simo".into(),
            gamma_s: 0.8,
            gamma_c: 0.7,
            seed: 3,
            run: "controller-1-1".into(),
            plant: "plant-1".into(),
            outcome: Outcome::Finished,
            reason: None,
            steps: 20_000,
            metrics: Some(metrics()),
            stats: Some(LoopStats::default()),
            links: None,
            digest: "0123456789abcdef".into(),
            recording,
        }
    }

    const BUS_RUN_KEYS: [&str; 13] = [
        "scenario",
        "gamma_s",
        "gamma_c",
        "seed",
        "run",
        "plant",
        "outcome",
        "reason",
        "steps",
        "metrics",
        "stats",
        "digest",
        "recording",
    ];

    #[test]
    fn simulate_keeps_its_keys() {
        let report = SimulateReport {
            scenario: "mimo".into(),
            gamma_s: 1.0,
            gamma_c: 0.8,
            seed: 0,
            steps: 20_000,
            steps_done: 20_000,
            outcome: Outcome::Finished,
            reason: None,
            metrics: metrics(),
            network: NetworkLinks::bernoulli(1.0, 0.8),
            links: LinksStats::default(),
            digest: "0123456789abcdef".into(),
        };
        let paths = paths_of(&report);
        let top = [
            "scenario",
            "gamma_s",
            "gamma_c",
            "seed",
            "steps",
            "steps_done",
            "outcome",
            "metrics",
            "network",
            "links",
            "digest",
        ];
        assert_eq!(children(&paths, ""), top.into());
        assert_keys(
            &paths,
            &[
                "metrics.ote.nrmse",
                "metrics.ote.pcc",
                "metrics.pcte.nrmse",
                "metrics.pcte.pcc",
                "metrics.settle_s",
                "metrics.settled",
                "metrics.alignment",
                "links.sensor.sent",
                "links.sensor.lost",
                "links.sensor.mean_burst_length",
                "links.sensor.mean_delay_steps",
                "links.actuator.late",
                "links.actuator.out_of_order",
                "links.actuator.stale",
            ],
        );
    }

    #[test]
    fn bus_runs_keep_their_keys_and_recording_shapes() {
        let written = bus_run(Some(Recording::Path("runs/r/recording.rrd".into())));
        let paths = paths_of(&written);
        assert_eq!(children(&paths, ""), BUS_RUN_KEYS.into());
        assert_keys(
            &paths,
            &[
                "metrics.ote.nrmse",
                "stats.commands_missing",
                "stats.deadline_misses",
                "stats.latency_p99_us",
            ],
        );
        let doc = serde_json::to_value(&written).unwrap();
        assert_eq!(doc["recording"], "runs/r/recording.rrd");
        assert_eq!(written.recording_path(), Some("runs/r/recording.rrd"));

        let failed = bus_run(Some(Recording::Failed {
            error: "disk full".into(),
        }));
        assert_eq!(
            serde_json::to_value(&failed).unwrap()["recording"],
            serde_json::json!({"error": "disk full"})
        );
        assert_eq!(paths_of(&failed).len(), paths.len() + 1);
        assert_eq!(failed.recording_error(), Some("disk full"));

        let unrecorded = serde_json::to_value(bus_run(None)).unwrap();
        assert_eq!(unrecorded["recording"], Value::Null);
    }

    #[test]
    fn demo_and_controller_runs_are_bus_runs_under_runs() {
        let demo = DemoReport {
            runs: vec![DemoRunReport {
                run: bus_run(None),
                matches_simulate: true,
            }],
        };
        let paths = paths_of(&demo);
        assert_eq!(children(&paths, ""), ["runs"].into());
        let mut expected: BTreeSet<&str> = BUS_RUN_KEYS.into();
        expected.insert("matches_simulate");
        assert_eq!(children(&paths, "runs[]"), expected);

        let controller = ControllerRunsReport {
            runs: vec![bus_run(None)],
        };
        let paths = paths_of(&controller);
        assert_eq!(children(&paths, "runs[]"), BUS_RUN_KEYS.into());
    }

    #[test]
    fn bench_keeps_its_keys() {
        let recording = RecordingBench {
            run_ms: 10.0,
            recorded_run_ms: 30.0,
            ratio: 3.0,
            open_ms: 1.0,
            tail_ms: 2.0,
            bytes_per_1000_steps: 1e5,
            steps: 20_000,
            dense_signals: 20,
            run_cpu_ms: Some(9.0),
            recorded_loop_cpu_ms: Some(10.0),
            recorder_cpu_ms: Some(15.0),
            bound_ratio: Some(1.5),
            floor_ms: 5.0,
            floor_cpu_ms: Some(5.0),
            floor_ratio: 1.5,
            floor_bytes_per_1000_steps: 9e4,
            beside_busy_ms: 12.0,
            beside_busy_ratio: 1.2,
            load_1min: Some(1.0),
        };
        let report = BenchReport {
            step_ns: PerSystem {
                simo: 900.0,
                mimo: 1500.0,
            },
            run_ms: PerSystem {
                simo: 20.0,
                mimo: 35.0,
            },
            steps: PerSystem {
                simo: 20_000,
                mimo: 20_000,
            },
            recording: PerSystem {
                simo: recording,
                mimo: recording,
            },
            repeats: 11,
        };
        let paths = paths_of(&report);
        let top = ["step_ns", "run_ms", "steps", "recording", "repeats"];
        assert_eq!(children(&paths, ""), top.into());
        for figure in ["step_ns", "run_ms", "steps", "recording"] {
            assert_eq!(children(&paths, figure), ["simo", "mimo"].into());
        }
        let per_recording = [
            "run_ms",
            "recorded_run_ms",
            "ratio",
            "open_ms",
            "tail_ms",
            "bytes_per_1000_steps",
            "steps",
            "dense_signals",
            "run_cpu_ms",
            "recorded_loop_cpu_ms",
            "recorder_cpu_ms",
            "bound_ratio",
            "floor_ms",
            "floor_cpu_ms",
            "floor_ratio",
            "floor_bytes_per_1000_steps",
            "beside_busy_ms",
            "beside_busy_ratio",
            "load_1min",
        ];
        assert_eq!(children(&paths, "recording.mimo"), per_recording.into());
    }

    #[test]
    fn bus_bench_keeps_its_keys() {
        let report = BusBenchReport {
            bus: BusBench {
                repeats: 5,
                lockstep_steps_per_s: 4000.0,
                pingpong_per_s: 8000.0,
                lockstep_over_pingpong: 0.5,
                concurrent_runs: 16,
                concurrent_steps_per_s: 12000.0,
                concurrent_over_single: 3.0,
                pingpong_concurrent_per_s: 30000.0,
                pingpong_concurrent_over_single: 3.75,
                recorded_lockstep_steps_per_s: 3000.0,
                recorded_over_plain_time: 1.33,
                recording_bytes_per_1000_steps: 1e5,
                realtime: RealtimeBench {
                    dt_s: 0.001,
                    steps: 20_000,
                    outcome: Outcome::Finished,
                    deadline_misses: 3,
                    miss_ratio: 1.5e-4,
                    latency_p50_us: Some(150.0),
                    latency_p99_us: Some(600.0),
                    pingpong_late: 2,
                    pingpong_late_ratio: 1e-4,
                    pingpong_p50_us: Some(100.0),
                    pingpong_p99_us: None,
                },
            },
        };
        let paths = paths_of(&report);
        assert_eq!(children(&paths, ""), ["bus"].into());
        let bus = [
            "repeats",
            "lockstep_steps_per_s",
            "pingpong_per_s",
            "lockstep_over_pingpong",
            "concurrent_runs",
            "concurrent_steps_per_s",
            "concurrent_over_single",
            "pingpong_concurrent_per_s",
            "pingpong_concurrent_over_single",
            "recorded_lockstep_steps_per_s",
            "recorded_over_plain_time",
            "recording_bytes_per_1000_steps",
            "realtime",
        ];
        assert_eq!(children(&paths, "bus"), bus.into());
        let realtime = [
            "dt_s",
            "steps",
            "outcome",
            "deadline_misses",
            "miss_ratio",
            "latency_p50_us",
            "latency_p99_us",
            "pingpong_late",
            "pingpong_late_ratio",
            "pingpong_p50_us",
            "pingpong_p99_us",
        ];
        assert_eq!(children(&paths, "bus.realtime"), realtime.into());
    }

    #[test]
    fn sweep_bench_keeps_its_keys() {
        let thread = Some(ThreadLoad {
            name: "rx-0".into(),
            cpu_s: 30.0,
            busy: 0.5,
        });
        let report = SweepBenchReport {
            sweep: SweepBench {
                cores: 2,
                runs: 50,
                steps: 1_250_000,
                max_concurrent: 8,
                plant_capacity: vec![8, 4],
                sweep_rounds: 1,
                plants: vec![1, 2],
                runs_per_s: vec![0.8, 1.0],
                steps_per_s: vec![20_000.0, 25_000.0],
                over_one: vec![1.0, 1.25],
                over_in_process: vec![0.05, 0.06],
                wall_s: vec![62.5, 50.0],
                in_process_runs_per_s: 16.0,
                in_process_threads: 2,
                profile: Some(SweepProfile {
                    plant_cpu_s: vec![40.0, 45.0],
                    plant_sys_s: vec![15.0, 17.0],
                    controller_cpu_s: vec![60.0, 50.0],
                    controller_sys_s: vec![25.0, 20.0],
                    cpu_s_per_run: vec![2.0, 1.9],
                    cpu_bound_runs_per_s: vec![1.0, 1.05],
                    cpu_utilisation: vec![0.8, 0.95],
                    in_process_cpu_s_per_run: Some(0.12),
                    machine_busy: vec![1.0, 1.0],
                    in_process_machine_busy: Some(0.99),
                    controller_busiest: vec![thread.clone(), thread.clone()],
                    plant_busiest: vec![thread.clone(), None],
                }),
                repeats: 5,
                lockstep_steps: 5000,
                router_steps_per_s: 6000.0,
                direct_steps_per_s: 9000.0,
                router_over_direct: 0.67,
                pingpong_router_over_direct: 0.7,
                router_over_direct_of_bound: 0.96,
                targets: SweepTargets {
                    router_over_direct: 0.6,
                    two_plants_over_one: 1.2,
                },
            },
        };
        let paths = paths_of(&report);
        assert_eq!(children(&paths, ""), ["sweep"].into());
        let sweep = [
            "cores",
            "runs",
            "steps",
            "max_concurrent",
            "plant_capacity",
            "sweep_rounds",
            "plants",
            "runs_per_s",
            "steps_per_s",
            "over_one",
            "over_in_process",
            "wall_s",
            "in_process_runs_per_s",
            "in_process_threads",
            "profile",
            "repeats",
            "lockstep_steps",
            "router_steps_per_s",
            "direct_steps_per_s",
            "router_over_direct",
            "pingpong_router_over_direct",
            "router_over_direct_of_bound",
            "targets",
        ];
        assert_eq!(children(&paths, "sweep"), sweep.into());
        assert_keys(
            &paths,
            &[
                "sweep.profile.plant_cpu_s",
                "sweep.profile.controller_cpu_s",
                "sweep.profile.cpu_utilisation",
                "sweep.profile.cpu_bound_runs_per_s",
                "sweep.profile.machine_busy",
                "sweep.profile.controller_busiest[].name",
                "sweep.profile.plant_busiest[].busy",
                "sweep.targets.router_over_direct",
                "sweep.targets.two_plants_over_one",
            ],
        );
    }

    #[test]
    fn table_keeps_its_keys() {
        let stat = Stat {
            max: 0.1,
            mean: 0.05,
            std: 0.01,
        };
        let accuracy = AccuracyStats {
            nrmse: stat,
            pcc: stat,
        };
        let row = TableRow {
            network: None,
            gamma_s: 0.8,
            gamma_c: 0.7,
            ote: accuracy,
            pcte: accuracy,
            settle_s: stat,
            unsettled: 0,
            diverged: 1,
        };
        let case = VsmCase {
            max_dev_hz: 1.0,
            final_dev_hz: 0.01,
            settle_s: None,
        };
        let table: TableReport = Table {
            systems: [("simo".to_string(), vec![row])].into(),
            vsm: VsmTable {
                no_control: case,
                aic: case,
                gamma_s: 0.8,
                gamma_c: 0.7,
            },
            reps: 5,
            first_seed: 0,
            wall_s: 12.0,
        };
        let paths = paths_of(&table);
        let top = ["systems", "vsm", "reps", "first_seed", "wall_s"];
        assert_eq!(children(&paths, ""), top.into());
        assert_keys(
            &paths,
            &[
                "systems.simo[].gamma_s",
                "systems.simo[].ote.nrmse.max",
                "systems.simo[].pcte.pcc.std",
                "systems.simo[].settle_s.mean",
                "systems.simo[].unsettled",
                "systems.simo[].diverged",
                "vsm.no_control.max_dev_hz",
                "vsm.aic.final_dev_hz",
                "vsm.aic.settle_s",
                "vsm.gamma_s",
            ],
        );
    }

    #[test]
    fn scenarios_are_the_presets_with_their_parameters() {
        let scenarios: ScenariosReport = crate::scenario::all_scenarios();
        let paths = paths_of(&scenarios);
        assert_keys(
            &paths,
            &[
                "[].name",
                "[].plant.model",
                "[].reference",
                "[].x0",
                "[].dt_s",
                "[].duration_s",
                "[].controller.eta_actor_w",
                "[].controller.gamma_s",
            ],
        );
    }

    #[test]
    fn every_document_has_a_schema_file() {
        let names: BTreeSet<String> = schema_files().into_iter().map(|(n, _)| n).collect();
        for doc in [
            "simulate",
            "bus_run",
            "demo",
            "controller_runs",
            "bench",
            "bus_bench",
            "sweep_bench",
            "table",
            "scenarios",
        ] {
            assert!(names.contains(&format!("{doc}.schema.json")), "{doc}");
        }
        for (name, text) in schema_files() {
            let schema: Value = serde_json::from_str(&text).unwrap();
            assert!(schema.get("title").is_some(), "{name} has no title");
        }
    }
}

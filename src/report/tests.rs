//! The key paths of every document that scripts read, pinned, and every
//! document with its schema file.

use std::collections::BTreeSet;

use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;

use super::*;
use crate::metrics::{Accuracy, Stat, TrackingMetrics};
use crate::run::{LoopStats, Outcome};
use crate::scenario::NetworkLinks;
use crate::sim::{LinksStats, RunMetrics};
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
        vsm: None,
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
    use crate::bus::messages::Side;
    use crate::bus::traffic::{Direction, FrameKey};
    let thread = Some(ThreadLoad {
        name: "rx-0".into(),
        cpu_s: 30.0,
        busy: 0.5,
    });
    let sensor = |side, direction| TrafficPerStep {
        key: FrameKey::Sensor,
        side,
        direction,
        messages_per_step: 1.0,
        bytes_per_step: 118.0,
    };
    let traffic = vec![
        sensor(Side::Plant, Direction::Sent),
        sensor(Side::Controller, Direction::Received),
    ];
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
            one_process_runs_per_s: 2.0,
            traffic: vec![traffic.clone(), traffic.clone()],
            one_process_traffic: traffic,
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
                plant_user_us_per_step: vec![20.0, 22.0],
                plant_sys_us_per_step: vec![12.0, 13.6],
                controller_user_us_per_step: vec![28.0, 24.0],
                controller_sys_us_per_step: vec![20.0, 16.0],
                plant_wakeups_per_step: vec![3.0, 3.5],
                plant_preemptions_per_step: vec![0.1, 0.2],
                controller_wakeups_per_step: vec![4.0, 4.5],
                controller_preemptions_per_step: vec![0.2, 0.3],
                one_process_cpu_s: 40.0,
                one_process_sys_s: 12.0,
                one_process_cpu_s_per_run: 0.8,
                one_process_user_us_per_step: 22.4,
                one_process_sys_us_per_step: 9.6,
                one_process_wakeups_per_step: 1.5,
                one_process_preemptions_per_step: 0.1,
                one_process_cpu_utilisation: 0.8,
                one_process_machine_busy: 1.0,
                one_process_busiest: thread.clone(),
                in_process_user_us_per_step: Some(4.6),
                in_process_sys_us_per_step: Some(0.2),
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
        "one_process_runs_per_s",
        "traffic",
        "one_process_traffic",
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
            "sweep.profile.plant_user_us_per_step",
            "sweep.profile.plant_sys_us_per_step",
            "sweep.profile.controller_user_us_per_step",
            "sweep.profile.controller_sys_us_per_step",
            "sweep.profile.plant_wakeups_per_step",
            "sweep.profile.plant_preemptions_per_step",
            "sweep.profile.controller_wakeups_per_step",
            "sweep.profile.controller_preemptions_per_step",
            "sweep.profile.one_process_cpu_s",
            "sweep.profile.one_process_user_us_per_step",
            "sweep.profile.one_process_sys_us_per_step",
            "sweep.profile.one_process_wakeups_per_step",
            "sweep.profile.one_process_preemptions_per_step",
            "sweep.profile.one_process_busiest.name",
            "sweep.profile.in_process_user_us_per_step",
            "sweep.profile.in_process_sys_us_per_step",
            "sweep.traffic[][].key",
            "sweep.traffic[][].side",
            "sweep.traffic[][].direction",
            "sweep.traffic[][].messages_per_step",
            "sweep.traffic[][].bytes_per_step",
            "sweep.one_process_traffic[].bytes_per_step",
            "sweep.targets.router_over_direct",
            "sweep.targets.two_plants_over_one",
        ],
    );
    // Scripts match the keys, sides and directions by these names.
    let doc = serde_json::to_value(&report).unwrap();
    let first = &doc["sweep"]["traffic"][0][0];
    assert_eq!(
        (&first["key"], &first["side"], &first["direction"]),
        (&"sensor".into(), &"plant".into(), &"sent".into())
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
        controller: crate::control::ControllerKind::Aic,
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
        rocof_max_hz_s: 3.0,
        in_band_share: 0.9,
        angle_err_max_rad: 0.2,
        angle_err_final_rad: 0.01,
        lost_sync: false,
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
        fitted: crate::table::presets_fitted(),
        held_out: true,
        wall_s: 12.0,
    };
    let paths = paths_of(&table);
    let top = [
        "systems",
        "vsm",
        "reps",
        "first_seed",
        "fitted",
        "held_out",
        "wall_s",
    ];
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
            "vsm.aic.rocof_max_hz_s",
            "vsm.aic.in_band_share",
            "vsm.aic.angle_err_final_rad",
            "vsm.aic.lost_sync",
            "vsm.gamma_s",
            "fitted[].what",
            "fitted[].seeds[].first",
            "fitted[].seeds[].count",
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

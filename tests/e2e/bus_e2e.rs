//! End to end over the bus: the plant and the controller services as two OS
//! processes on loopback (free ports, multicast scouting off, a unique key
//! prefix per test, a deadline on every wait).

use crate::support;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::simulate;
use serde_json::Value;

use support::{free_port, unique_prefix, Service};

const AIC: &str = env!("CARGO_BIN_EXE_aic");

fn start_plant(port: u16, prefix: &str, extra: &[&str]) -> Service {
    let child = Command::new(AIC)
        .args([
            "plant",
            "--id",
            "p1",
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--prefix",
            prefix,
        ])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start aic plant");
    Service(child)
}

fn write_specs(dir: &std::path::Path, specs: &[RunSpec]) -> Vec<PathBuf> {
    std::fs::create_dir_all(dir).unwrap();
    specs
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let path = dir.join(format!("spec-{i}.json"));
            std::fs::write(&path, serde_json::to_vec(s).unwrap()).unwrap();
            path
        })
        .collect()
}

/// Runs `aic controller --run …` to the end, or fails the test at `deadline`.
fn run_controller(port: u16, prefix: &str, specs: &[PathBuf], deadline: Duration) -> Value {
    let mut cmd = Command::new(AIC);
    cmd.args([
        "controller",
        "--json",
        "--connect",
        &format!("tcp/127.0.0.1:{port}"),
        "--prefix",
        prefix,
    ]);
    for s in specs {
        cmd.arg("--run").arg(s);
    }
    // Recorded, as every run of the service is, into the specs' own folder.
    if let Some(dir) = specs.first().and_then(|s| s.parent()) {
        cmd.arg("--runs-dir").arg(dir.join("runs"));
    }
    let mut child = Service(
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let (status, out, err) = child.wait_output(deadline, "aic controller");
    assert!(status.success(), "aic controller failed: {status}\n{err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("bad JSON ({e}): {out}\n{err}"))
}

fn tmp_dir(name: &str) -> PathBuf {
    std::env::temp_dir().join(unique_prefix(name))
}

/// Same spec and seed over the bus (two processes) as in process: the same
/// per-step states, commands and metrics, bit for bit.
#[test]
fn lockstep_over_the_bus_equals_the_in_process_run() {
    let (port, prefix) = (free_port(), unique_prefix("equal"));
    let _plant = start_plant(port, &prefix, &[]);
    let specs: Vec<RunSpec> = ["simo", "mimo", "vsm"]
        .iter()
        .map(|s| RunSpec::new(s, 0.8, 0.7, 3))
        .collect();
    let paths = write_specs(&tmp_dir("equal"), &specs);
    let out = run_controller(port, &prefix, &paths, Duration::from_secs(240));
    let runs = out["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3);
    for (spec, run) in specs.iter().zip(runs) {
        let reference = assert_equals_in_process(spec, run);
        assert_eq!(run["outcome"], "finished", "{run}");
        assert_eq!(
            run["metrics"],
            serde_json::to_value(reference.metrics).unwrap(),
            "{}",
            spec.scenario
        );
    }
}

/// Asserts that a bus run (a `BusRunReport` document) went through the same
/// steps as the in-process run of its spec, to the bit; the in-process run.
fn assert_equals_in_process(spec: &RunSpec, run: &Value) -> aic_cosim::sim::RunResult {
    let reference = simulate(&spec.resolve().unwrap()).unwrap();
    assert_eq!(
        run["outcome"],
        serde_json::to_value(reference.ending.outcome).unwrap(),
        "{run}"
    );
    assert_eq!(
        run["steps"].as_u64().unwrap() as usize,
        reference.trajectory.steps()
    );
    assert_eq!(
        run["digest"].as_str().unwrap(),
        reference.trajectory.digest(),
        "{}: states differ",
        spec.scenario
    );
    reference
}

/// Every controller kind over the bus, with the actuator holding its last
/// command on a loss (zeroing it for one `lqr_kf` run): the same steps as in
/// process, to the bit, the actuator's acknowledgements included.
#[test]
fn every_controller_kind_over_the_bus_equals_its_in_process_run() {
    use aic_cosim::compare::compare_spec;
    use aic_cosim::control::ControllerKind;
    use aic_cosim::link::OnLoss;
    use aic_cosim::scenario::NetworkLinks;
    let (port, prefix) = (free_port(), unique_prefix("kinds"));
    let _plant = start_plant(port, &prefix, &[]);
    let links = NetworkLinks::bernoulli(0.8, 0.7);
    let specs: Vec<RunSpec> = [
        ("simo", ControllerKind::Pid, OnLoss::Hold),
        // The filter re-predicts with what the actuator acknowledged it
        // applied: the held command here, zero on the suite model below.
        ("mimo", ControllerKind::LqrKf, OnLoss::Hold),
        ("simo", ControllerKind::OracleFl, OnLoss::Hold),
        ("vsm", ControllerKind::VsmDroop, OnLoss::Hold),
        ("mimo", ControllerKind::AicHold, OnLoss::Hold),
        // A suite model: the controller side knows it as the plant describes it.
        ("vanderpol", ControllerKind::LqrKf, OnLoss::Zero),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, (system, kind, on_loss))| {
        let mut s = compare_spec(system, links, on_loss, kind, 11 + i as u64);
        s.duration = Some(3.0);
        s
    })
    .collect();
    let paths = write_specs(&tmp_dir("kinds"), &specs);
    let out = run_controller(port, &prefix, &paths, Duration::from_secs(240));
    let runs = out["runs"].as_array().unwrap();
    assert_eq!(runs.len(), specs.len());
    let catalog = aic_cosim::model::PlantCatalog::presets().with_suite();
    for (spec, run) in specs.iter().zip(runs) {
        assert_eq!(run["outcome"], "finished", "{run}");
        let (_, reference) = catalog.simulate(spec).unwrap();
        assert_eq!(
            run["digest"].as_str().unwrap(),
            reference.trajectory.digest(),
            "{} with {:?}: states differ",
            spec.scenario,
            spec.controller
        );
    }
}

/// Sixteen runs at once, each identical to its own serial in-process run.
#[test]
fn sixteen_concurrent_runs_each_equal_their_serial_run() {
    let (port, prefix) = (free_port(), unique_prefix("concurrent"));
    let _plant = start_plant(port, &prefix, &[]);
    let specs: Vec<RunSpec> = (0..16)
        .map(|i| {
            let mut s = RunSpec::new(["simo", "mimo", "vsm"][i % 3], 0.8, 0.7, 100 + i as u64);
            s.duration = Some(2.0);
            s
        })
        .collect();
    let paths = write_specs(&tmp_dir("concurrent"), &specs);
    let out = run_controller(port, &prefix, &paths, Duration::from_secs(240));
    let runs = out["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 16);
    for (spec, run) in specs.iter().zip(runs) {
        let reference = simulate(&spec.resolve().unwrap()).unwrap();
        assert_eq!(run["outcome"], "finished", "{run}");
        assert_eq!(
            run["digest"].as_str().unwrap(),
            reference.trajectory.digest(),
            "seed {}",
            spec.seed
        );
    }
}

/// Bursty loss, delay and jitter on both links, with and without delay
/// compensation: over the bus as in process, to the bit, and the plant
/// reports the same link statistics.
#[test]
fn delayed_bursty_runs_over_the_bus_equal_the_in_process_runs() {
    use aic_cosim::link::LinkSpec;
    use aic_cosim::scenario::{ControllerOverrides, NetworkLinks};
    let (port, prefix) = (free_port(), unique_prefix("delayed"));
    let _plant = start_plant(port, &prefix, &[]);
    let bursty = LinkSpec::GilbertElliott {
        on_loss: Default::default(),
        p_gb: 0.05,
        p_bg: 0.25,
        loss_good: 0.0,
        loss_bad: 1.0,
        delay_steps: 3,
        jitter_steps: 0,
    };
    let jittered = LinkSpec::Bernoulli {
        on_loss: Default::default(),
        gamma: 0.8,
        delay_steps: 20,
        jitter_steps: 5,
    };
    let delayed = LinkSpec::Delay {
        on_loss: Default::default(),
        delay_steps: 10,
        jitter_steps: 4,
    };
    let specs: Vec<RunSpec> = [
        ("simo", bursty, jittered, true),
        ("mimo", delayed, bursty, true),
        ("vsm", jittered, delayed, true),
        ("simo", jittered, jittered, false),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, (scenario, sensor, actuator, compensation))| {
        let mut s = RunSpec::new(scenario, 1.0, 1.0, 7 + i as u64)
            .with_links(NetworkLinks { sensor, actuator });
        s.duration = Some(3.0);
        s.controller = Some(ControllerOverrides {
            delay_compensation: Some(compensation),
            ..ControllerOverrides::default()
        });
        s
    })
    .collect();
    let paths = write_specs(&tmp_dir("delayed"), &specs);
    let out = run_controller(port, &prefix, &paths, Duration::from_secs(240));
    let runs = out["runs"].as_array().unwrap();
    assert_eq!(runs.len(), specs.len());
    for (spec, run) in specs.iter().zip(runs) {
        let reference = assert_equals_in_process(spec, run);
        assert_eq!(
            run["links"],
            serde_json::to_value(reference.links).unwrap(),
            "{}",
            spec.scenario
        );
        // The links did what they were asked to: late, reordered, lost.
        let sensor = &reference.links.sensor;
        assert!(sensor.lost > 0 || sensor.late > 0, "{sensor:?}");
    }
}

//! A plant written in Python with the real `eclipse-zenoh` client, from the
//! README's bus table alone (`tests/support/py_plant.py`), drives the Rust
//! controller service: the contract is complete and language-neutral. With no
//! dropouts its SIMO run equals `aic simulate` to the bit. Its load report
//! is garbage: the controller counts it and still runs on the plant. Loopback, multicast
//! scouting off, a unique prefix, a deadline on every wait.

use crate::support;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::Duration;

use aic_cosim::bus::controller::StartError;
use aic_cosim::bus::BusConfig;
use aic_cosim::error::FieldError;
use aic_cosim::run::Outcome;
use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::simulate;
use tokio::time::timeout;

use support::{
    controller_with_plant, free_port, start, unique_keys, venv, wait_for_steps, Service,
};

const WAIT: Duration = Duration::from_secs(60);
const PLANT: &str = "py-plant";

/// Starts the Python plant against `endpoint` and waits for its "ready" line.
fn start_python_plant(endpoint: &str, prefix: &str) -> Service {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/py_plant.py");
    let mut child = Command::new(venv().join("bin/python"))
        .arg(script)
        .args(["--connect", endpoint, "--prefix", prefix, "--id", PLANT])
        // A load report the controller cannot read: counted, and the plant still used.
        .arg("--garbage-load")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting the Python plant");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx
        .recv_timeout(WAIT)
        .expect("the Python plant did not start within a minute");
    assert_eq!(line.trim(), "ready", "the Python plant said {line:?}");
    Service(child)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_plant_drives_the_rust_controller_to_the_same_bits() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let keys = unique_keys("pyplant");
    let session = BusConfig::loopback(Some(endpoint.clone()), None)
        .open()
        .await
        .unwrap();
    let _plant = start_python_plant(&endpoint, keys.prefix());
    let (controller, alive) = controller_with_plant(session, &keys).await;
    assert_eq!(alive, vec![PLANT.to_string()]);
    let bad_before = controller.counters.bad_payloads.load(Ordering::Relaxed);
    let plants = timeout(WAIT, controller.plants()).await.unwrap().unwrap();
    assert_eq!(plants.len(), 1);
    assert_eq!(plants[0].load, None, "a garbage load report is no load");
    assert_eq!(plants[0].models.len(), 1, "{:?}", plants[0]);
    assert_eq!(
        controller.counters.bad_payloads.load(Ordering::Relaxed),
        bad_before + 1,
        "the garbage load report is counted"
    );

    // A lockstep run with no dropouts: the Python plant's own RK4 and reference.
    let mut spec = RunSpec::new("simo", 1.0, 1.0, 3);
    spec.duration = Some(2.0);
    let handle = start(&controller, spec.clone()).await;
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
    assert_eq!(report.plant, PLANT);
    assert_eq!(report.bad_payloads, 0);
    let stats = report.plant_stats.expect("the plant's loop statistics");
    assert_eq!(stats.commands_missing, 0);

    let reference = simulate(&spec.resolve().unwrap()).unwrap();
    let (bus, local) = (&report.trajectory, &reference.trajectory);
    assert_eq!(bus.steps(), 2000);
    assert_eq!(bus.steps(), local.steps());
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (name, b, l) in [
        ("t", &bus.t_s, &local.t_s),
        ("x", &bus.x, &local.x),
        ("x_d", &bus.x_d, &local.x_d),
        ("u", &bus.u, &local.u),
        ("u_applied", &bus.u_applied, &local.u_applied),
        ("g", &bus.g, &local.g),
        ("g_hat", &bus.g_hat, &local.g_hat),
    ] {
        assert_eq!(
            bits(b),
            bits(l),
            "{name} differs from aic simulate's (first step: {:?})",
            b.iter()
                .zip(l.iter())
                .position(|(x, y)| x.to_bits() != y.to_bits())
        );
    }
    assert_eq!(bus.digest(), local.digest());
    assert_eq!(report.metrics, Some(reference.metrics));

    // What it does not simulate, it refuses with the field, or does not offer.
    let lossy = RunSpec::new("simo", 0.8, 1.0, 0);
    match timeout(WAIT, controller.start_run(lossy, None))
        .await
        .unwrap()
    {
        Err(StartError::Rejected(FieldError { field, reason })) => {
            assert_eq!(field, "gamma_s", "{reason}");
            assert!(reason.contains("no lossy links"), "{reason}");
        }
        other => panic!("a lossy run on the Python plant: {:?}", other.map(|_| ())),
    }
    match timeout(
        WAIT,
        controller.start_run(RunSpec::new("mimo", 1.0, 1.0, 0), None),
    )
    .await
    .unwrap()
    {
        // No alive plant simulates it: the error says what they do have.
        Err(StartError::NoPlantWithModel { model, known }) => {
            assert_eq!((model.as_str(), known.as_str()), ("mimo", "simo"));
        }
        other => panic!("a MIMO run on the Python plant: {:?}", other.map(|_| ())),
    }

    // Stopping a run reaches the Python plant's control key.
    let mut long = RunSpec::new("simo", 1.0, 1.0, 4);
    long.duration = Some(600.0);
    let handle = start(&controller, long).await;
    let run = handle.run.clone();
    wait_for_steps(&handle, 200).await;
    timeout(WAIT, controller.stop_run(&run))
        .await
        .unwrap()
        .unwrap();
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    assert_eq!(report.outcome, Outcome::Stopped, "{:?}", report.reason);
    assert!(
        report.steps >= 200 && report.steps < 600_000,
        "{}",
        report.steps
    );
}

//! A plant written in Python with the real `eclipse-zenoh` client
//! (`tests/support/py_plant.py`, a user of the bring-your-own-plant kit, the
//! `aic_plant` package of `services/python` installed in the test venv: the
//! SIMO benchmark as f, g and its model info) drives the Rust controller service: the contract is complete and
//! language-neutral. Its SIMO runs equal `aic simulate` to the bit, without
//! dropouts and with them, bursty or delayed (the kit draws its links from
//! the same seeded ChaCha8 streams as `src/link`, in pure Python). Its load report is
//! garbage: the controller counts it and still runs on the plant. Loopback,
//! multicast scouting off, a unique prefix, a deadline on every wait.

use crate::support;

use std::path::Path;
use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::Duration;

use aic_cosim::bus::controller::StartError;
use aic_cosim::bus::messages::{decode, RunReply};
use aic_cosim::bus::BusConfig;
use aic_cosim::error::FieldError;
use aic_cosim::link::LinkSpec;
use aic_cosim::rng::{stream, Stream};
use aic_cosim::run::{Outcome, RunReport};
use aic_cosim::scenario::{Mode, NetworkLinks, RunSpec};
use aic_cosim::sim::simulate;
use rand::RngCore;
use tokio::time::timeout;

use support::{
    controller_with_plant, free_port, start, start_python_script, unique_keys, venv,
    wait_for_steps, Service,
};

const WAIT: Duration = Duration::from_secs(60);
const PLANT: &str = "py-plant";

/// Starts the Python plant against `endpoint` and waits for its "ready" line.
fn start_python_plant(endpoint: &str, prefix: &str) -> Service {
    // A load report the controller cannot read: counted, and the plant still used.
    let flags = ["--id", PLANT, "--garbage-load", "--capacity", "1"];
    start_python_script("py_plant.py", endpoint, prefix, &flags)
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
    let (controller, alive) = controller_with_plant(session.clone(), &keys).await;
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

    assert_same_bits(&report, &spec);

    // What it does not simulate, it refuses with the field, or does not offer.
    // What the controller would not send, asked of the plant directly: each
    // refusal names the field.
    for (spec, field) in [
        (r#"{"scenario": "mimo"}"#, "scenario"),
        (r#"{"scenario": "simo", "mode": "fast"}"#, "mode"),
        (r#"{"scenario": "simo", "gama_s": 1}"#, "gama_s"),
        (
            r#"{"scenario": "simo", "links": {"sensor": {"model": "gilbert_elliott", "p_gb": 2, "p_bg": 0.2, "loss_good": 0, "loss_bad": 1}}}"#,
            "links.sensor.p_gb",
        ),
        (
            r#"{"scenario": "simo", "controller": {"r": [1.0, 2.0]}}"#,
            "controller.r",
        ),
    ] {
        let request = format!(r#"{{"v": 1, "run": "raw-1", "spec": {spec}}}"#);
        let replies = timeout(
            WAIT,
            session.get(keys.runs(PLANT)).payload(request).timeout(WAIT),
        )
        .await
        .unwrap()
        .unwrap();
        let reply = timeout(WAIT, replies.recv_async()).await.unwrap().unwrap();
        let payload = reply.result().unwrap().payload().to_bytes();
        let reply: RunReply = decode(&payload).unwrap();
        let FieldError { field: got, reason } = reply.rejection().expect("refused");
        assert_eq!(got, field, "{spec}: {reason}");
    }

    // Real time: the Python plant steps on the wall clock.
    let mut realtime = RunSpec::new("simo", 0.9, 0.9, 2);
    realtime.mode = Mode::Realtime;
    realtime.duration = Some(0.5);
    let started = std::time::Instant::now();
    let handle = start(&controller, realtime).await;
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    let took = started.elapsed();
    assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
    assert_eq!(report.steps, 500);
    let stats = report.plant_stats.expect("the plant's loop statistics");
    println!(
        "real time, 500 steps of 1 ms: {took:?}, {} deadline misses, latency p50 {:?} µs p99 {:?} µs",
        stats.deadline_misses, stats.latency_p50_us, stats.latency_p99_us
    );
    assert!(took >= Duration::from_millis(500), "{took:?}");
    assert_eq!(stats.deadline_misses, stats.commands_missing);
    assert!(stats.latency_p50_us.is_some());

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
    // Started with `--capacity 1`: it refuses a second run, naming `plant`.
    match timeout(
        WAIT,
        controller.start_run(RunSpec::new("simo", 1.0, 1.0, 5), None),
    )
    .await
    .unwrap()
    {
        Err(StartError::Busy(reasons)) => assert!(reasons.contains("capacity"), "{reasons}"),
        other => panic!("a second run on a full plant: {:?}", other.map(|_| ())),
    }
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

/// The run over the bus went through the same numbers as `aic simulate`.
fn assert_same_bits(report: &RunReport, spec: &RunSpec) {
    let reference = simulate(&spec.resolve().unwrap()).unwrap();
    let (bus, local) = (&report.trajectory, &reference.trajectory);
    assert_eq!(bus.steps(), spec.resolve().unwrap().steps);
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
    assert_eq!(bus.sensor_dropped, local.sensor_dropped, "sensor drops");
    assert_eq!(
        bus.actuator_dropped, local.actuator_dropped,
        "actuator drops"
    );
    assert_eq!(bus.digest(), local.digest());
    assert_eq!(report.metrics, Some(reference.metrics));
    assert_eq!(report.links, Some(reference.links), "the links' stats");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_plant_with_dropouts_and_delays_repeats_aic_simulate_to_the_bit() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let keys = unique_keys("pyplant-links");
    let session = BusConfig::loopback(Some(endpoint.clone()), None)
        .open()
        .await
        .unwrap();
    let _plant = start_python_plant(&endpoint, keys.prefix());
    let (controller, _) = controller_with_plant(session, &keys).await;
    // The paper's dropout pair, by the shorthand and as `links`.
    let mut spec = RunSpec::new("simo", 0.8, 0.7, 3);
    spec.duration = Some(5.0);
    let mut as_links = spec.clone().with_links(NetworkLinks::bernoulli(0.8, 0.7));
    as_links.seed = 11;
    // Bursty loss on the sensor link, delay and jitter on both (the issue's example, and more).
    let mut network = spec.clone().with_links(NetworkLinks {
        sensor: LinkSpec::GilbertElliott {
            on_loss: Default::default(),
            p_gb: 0.05,
            p_bg: 0.25,
            loss_good: 0.0,
            loss_bad: 1.0,
            delay_steps: 3,
            jitter_steps: 2,
        },
        actuator: LinkSpec::Bernoulli {
            on_loss: Default::default(),
            gamma: 0.8,
            delay_steps: 20,
            jitter_steps: 5,
        },
    });
    network.seed = 5;
    // An actuator that holds its last command on a loss.
    let mut held = spec.clone().with_links(NetworkLinks {
        sensor: LinkSpec::bernoulli(0.8),
        actuator: LinkSpec::Bernoulli {
            on_loss: aic_cosim::link::OnLoss::Hold,
            gamma: 0.7,
            delay_steps: 0,
            jitter_steps: 0,
        },
    });
    held.seed = 6;
    for spec in [spec, as_links, network, held] {
        let handle = start(&controller, spec.clone()).await;
        let report = timeout(WAIT, handle.wait()).await.unwrap();
        assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
        assert_eq!(report.plant, PLANT);
        assert_eq!(report.bad_payloads, 0);
        let links = report.links.expect("the plant reports its links");
        let sensor_lost = report
            .trajectory
            .sensor_dropped
            .iter()
            .filter(|d| **d)
            .count();
        println!(
            "seed {}: {} steps, sensor lost {} ({sensor_lost} steps without a sample), actuator lost {}, out of order {} / {}, digest {}",
            spec.seed,
            report.steps,
            links.sensor.lost,
            links.actuator.lost,
            links.sensor.out_of_order,
            links.actuator.out_of_order,
            report.trajectory.digest()
        );
        assert!(
            links.sensor.lost > 500 && links.actuator.lost > 500,
            "{links:?}"
        );
        assert_same_bits(&report, &spec);
    }
}

/// The kit's pure-Python ChaCha8 streams are `rng::stream`'s, draw for draw
/// (past the 64-word buffer, and for a word-odd position as well).
#[test]
fn the_kits_random_streams_are_the_rust_streams() {
    let cases = [
        (0u64, Stream::SensorLink),
        (3, Stream::ActuatorLink),
        (u64::MAX, Stream::ControllerWeights),
    ];
    // The installed package (support::venv installs the working tree's kit).
    let mut script = String::from("import aic_plant as k\n");
    for (seed, which) in cases {
        script += &format!(
            "r = k.stream({seed}, {}); print(','.join(str(r.next_u64()) for _ in range(100)))\n",
            which as u64
        );
    }
    script += "r = k.ChaCha8.seed_from_u64(7); a = r.next_u32(); print(','.join(str(v) for v in [a] + [r.next_u64() for _ in range(40)]))\n";
    let out = Command::new(venv().join("bin/python"))
        .args(["-c", &script])
        .output()
        .expect("running the kit");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    for (i, (seed, which)) in cases.into_iter().enumerate() {
        let mut rng = stream(seed, which);
        let expected: Vec<String> = (0..100).map(|_| rng.next_u64().to_string()).collect();
        assert_eq!(lines[i], expected.join(","), "seed {seed} {which:?}");
    }
    use rand::SeedableRng;
    let mut odd = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut expected = vec![u64::from(odd.next_u32()).to_string()];
    expected.extend((0..40).map(|_| odd.next_u64().to_string()));
    assert_eq!(lines[3], expected.join(","));
}

/// The installed kit speaks a bus contract this side reads: its
/// `CONTRACT_VERSION` (the `"v"` of its messages) is `bus::messages::VERSION`,
/// contract 1 (this side speaks 1 and 2, and sends 2's blocks and batches
/// only to a peer that asks for them), its package version says so, and it
/// is the installed package, not the source folder.
/// (Its own unit tests run in CI's pytest stage, against the installed
/// package: `pytest services/python/tests`.)
#[test]
fn the_kits_contract_version_is_the_rusts() {
    let out = Command::new(venv().join("bin/python"))
        .args([
            "-c",
            "import aic_plant as k; print(k.CONTRACT_VERSION, k.VERSION); print(k.__version__); print(k.__file__)",
        ])
        .output()
        .expect("running the kit");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = out.lines().collect();
    let v = aic_cosim::bus::messages::VERSION;
    assert_eq!(lines[0], format!("{v} {v}"));
    assert!(v < aic_cosim::bus::messages::CONTRACT_VERSION);
    assert!(lines[1].ends_with(&format!("+contract.{v}")), "{out}");
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("services/python");
    assert!(!Path::new(lines[2]).starts_with(&source), "{out}");
}

//! Faults on the bus: garbage payloads, a plant process killed mid-run, a
//! controller process killed mid-run. Real sessions on loopback, multicast
//! scouting off, a unique prefix per test, a deadline on every wait.

use crate::support;

use std::process::{Command, Stdio};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use aic_cosim::bus::messages::{decode, Side, StatusEvent};
use aic_cosim::bus::plant::{serve_plant, PlantCounters, PlantOptions};
use aic_cosim::bus::BusConfig;
use aic_cosim::run::{Outcome, Phase};
use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::simulate;
use tokio::time::timeout;
use zenoh::qos::CongestionControl;

use support::{
    controller_with_plant, free_port, plant_and_controller, session_pair, start, unique_keys,
    wait_for_steps, Service,
};

const AIC: &str = env!("CARGO_BIN_EXE_aic");

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

const WAIT: Duration = Duration::from_secs(60);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_payloads_are_counted_and_change_nothing() {
    let port = free_port();
    let keys = unique_keys("garbage");
    let plant_session = BusConfig::loopback(Some(endpoint(port)), None)
        .open()
        .await
        .unwrap();
    let counters = Arc::new(PlantCounters::default());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let plant = tokio::spawn(serve_plant(
        plant_session,
        keys.clone(),
        "p1".into(),
        PlantOptions::default(),
        counters.clone(),
        async {
            let _ = stop_rx.await;
        },
    ));
    // The controller listens too, so that the vandal below reaches it directly.
    let controller_port = free_port();
    let controller_session =
        BusConfig::loopback(Some(endpoint(controller_port)), Some(endpoint(port)))
            .open()
            .await
            .unwrap();
    let (controller, _) = controller_with_plant(controller_session, &keys).await;

    let mut spec = RunSpec::new("simo", 0.8, 0.7, 5);
    spec.duration = Some(600.0);
    let handle = timeout(WAIT, controller.start_run(spec.clone(), Some("g1".into())))
        .await
        .unwrap()
        .unwrap();

    // A third party, connected to both services, floods the run's keys and the
    // plant's queryable with garbage.
    let vandal = BusConfig {
        connect: vec![endpoint(port), endpoint(controller_port)],
        ..BusConfig::default()
    }
    .open()
    .await
    .unwrap();
    let garbage: [&[u8]; 4] = [
        b"\xff\xfe not json",
        br#"{"v":2,"run":"g1","step":0,"u":[1]}"#,
        br#"{"v":1}"#,
        b"",
    ];
    // The run's steps cross in its plant's batch (the controller `c1`'s first,
    // `c1-0`); its own command key has no reader on the plant's side.
    let (batch_command, batch_sensor) = (
        keys.batch_command("p1", "c1-0"),
        keys.batch_sensor("p1", "c1-0"),
    );
    for i in 0..1000 {
        let payload = garbage[i % garbage.len()].to_vec();
        for key in [
            keys.command("g1"),
            keys.sensor("g1"),
            batch_command.clone(),
            batch_sensor.clone(),
        ] {
            vandal
                .put(key, payload.clone())
                .congestion_control(CongestionControl::Block)
                .await
                .unwrap();
        }
    }
    for i in 0..250 {
        let replies = vandal
            .get(keys.runs("p1"))
            .payload(garbage[i % garbage.len()].to_vec())
            .timeout(Duration::from_secs(5))
            .await
            .unwrap();
        let _ = timeout(WAIT, replies.recv_async()).await.unwrap();
    }
    // Let both sides drain what was sent, and the run step past the flood
    // (slower on a loaded machine), then end the run.
    tokio::time::sleep(Duration::from_millis(500)).await;
    wait_for_steps(&handle, 1001).await;
    timeout(WAIT, controller.stop_run("g1"))
        .await
        .unwrap()
        .unwrap();
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    assert_eq!(report.outcome, Outcome::Stopped, "{:?}", report.reason);

    // Every step the run made is the in-process run's step, to the bit.
    let reference = simulate(&spec.resolve().unwrap()).unwrap().trajectory;
    let steps = report.trajectory.steps();
    assert!(steps > 1000, "only {steps} steps");
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&report.trajectory.x),
        bits(&reference.x[..steps * 2]),
        "garbage changed the states"
    );
    assert_eq!(
        bits(&report.trajectory.u),
        bits(&reference.u[..steps]),
        "garbage changed the commands"
    );
    // The plant service counts the bad batches and the bad run requests; the
    // controller the bad frames on the run's own key (in the run's report)
    // and the bad batches (in its service's counters).
    let plant_bad = counters.bad_payloads.load(Ordering::Relaxed);
    assert!(
        plant_bad >= 1000 + 250,
        "the plant counted {plant_bad} bad payloads of 1250"
    );
    assert!(
        report.bad_payloads >= 1000,
        "the controller counted {} bad frames of 1000",
        report.bad_payloads
    );
    let controller_bad = controller.counters.bad_payloads.load(Ordering::Relaxed);
    assert!(
        controller_bad >= 2000,
        "the controller counted {controller_bad} of 2000"
    );
    // Still serving: a second run starts and finishes.
    let mut short = RunSpec::new("vsm", 1.0, 1.0, 1);
    short.duration = Some(0.5);
    let again = start(&controller, short).await;
    assert_eq!(
        timeout(WAIT, again.wait()).await.unwrap().outcome,
        Outcome::Finished
    );
    stop_tx.send(()).unwrap();
    timeout(WAIT, plant).await.unwrap().unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_plant_fails_its_runs_within_two_seconds() {
    let port = free_port();
    let keys = unique_keys("killplant");
    let mut plant = Service(
        Command::new(AIC)
            .args([
                "plant",
                "--id",
                "p1",
                "--listen",
                &endpoint(port),
                "--prefix",
                keys.prefix(),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let session = BusConfig::loopback(None, Some(endpoint(port)))
        .open()
        .await
        .unwrap();
    let (controller, _) = controller_with_plant(session, &keys).await;
    let mut spec = RunSpec::new("simo", 1.0, 1.0, 0);
    spec.duration = Some(600.0);
    let handle = start(&controller, spec).await;
    wait_for_steps(&handle, 500).await;
    plant.0.kill().unwrap();
    let killed = Instant::now();
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    let after = killed.elapsed();
    assert_eq!(report.outcome, Outcome::Failed);
    assert!(
        report
            .reason
            .as_deref()
            .unwrap_or("")
            .contains("disappeared"),
        "{:?}",
        report.reason
    );
    assert!(
        after < Duration::from_secs(2),
        "failed only after {after:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_controller_makes_the_plant_end_the_run() {
    let port = free_port();
    let keys = unique_keys("killctl");
    let plant_session = BusConfig::loopback(Some(endpoint(port)), None)
        .open()
        .await
        .unwrap();
    let options = PlantOptions {
        command_timeout: Duration::from_millis(300),
        max_consecutive_missing: 3,
        capacity: None,
    };
    let watcher = plant_session
        .declare_subscriber(format!("{}/runs/*/status", keys.prefix()))
        .await
        .unwrap();
    let plant = tokio::spawn(serve_plant(
        plant_session.clone(),
        keys.clone(),
        "p1".into(),
        options,
        Default::default(),
        std::future::pending(),
    ));
    let dir = std::env::temp_dir().join(format!("{}-spec", keys.prefix()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut spec = RunSpec::new("simo", 1.0, 1.0, 0);
    spec.duration = Some(600.0);
    let spec_path = dir.join("long.json");
    std::fs::write(&spec_path, serde_json::to_vec(&spec).unwrap()).unwrap();
    let mut controller = Service(
        Command::new(AIC)
            .args([
                "controller",
                "--id",
                "c1",
                "--connect",
                &endpoint(port),
                "--prefix",
                keys.prefix(),
            ])
            .arg("--run")
            .arg(&spec_path)
            .arg("--runs-dir")
            .arg(dir.join("runs"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // Wait for the plant's `started`, let it run, then kill the controller.
    loop {
        let sample = timeout(WAIT, watcher.recv_async())
            .await
            .expect("no status")
            .unwrap();
        if let Ok(s) = decode::<StatusEvent>(&sample.payload().to_bytes()) {
            if s.from == Side::Plant && s.state == Phase::Running {
                break;
            }
        }
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    controller.0.kill().unwrap();
    let killed = Instant::now();
    let end = loop {
        let sample = timeout(WAIT, watcher.recv_async())
            .await
            .expect("the plant never ended the run")
            .unwrap();
        if let Ok(s) = decode::<StatusEvent>(&sample.payload().to_bytes()) {
            if s.from == Side::Plant && s.state.is_final() {
                break s;
            }
        }
    };
    assert_eq!(end.state, Phase::Ended(Outcome::Failed), "{end:?}");
    assert!(
        end.reason
            .as_deref()
            .unwrap_or("")
            .contains("controller is gone"),
        "{end:?}"
    );
    assert!(
        killed.elapsed() < Duration::from_secs(3),
        "took {:?}",
        killed.elapsed()
    );
    plant.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stopping_a_run_frees_it_on_both_sides() {
    let keys = unique_keys("stop");
    let (plant_session, session) = session_pair().await;
    let plant = tokio::spawn(serve_plant(
        plant_session,
        keys.clone(),
        "p1".into(),
        PlantOptions::default(),
        Default::default(),
        std::future::pending(),
    ));
    let (controller, _) = controller_with_plant(session.clone(), &keys).await;
    let mut spec = RunSpec::new("mimo", 1.0, 1.0, 0);
    spec.duration = Some(600.0);
    let handle = timeout(WAIT, controller.start_run(spec.clone(), Some("s1".into())))
        .await
        .unwrap()
        .unwrap();
    // A second run with the same id is refused while the first one runs, and
    // the refused run leaves no files behind (nor its recording).
    let runs_dir = std::env::temp_dir().join(format!("{}-runs", keys.prefix()));
    let other = aic_cosim::wiring::start_controller(
        session.clone(),
        keys.clone(),
        "c2",
        Some(runs_dir.clone()),
    )
    .await
    .unwrap()
    .service;
    let refused = timeout(WAIT, other.start_run(spec.clone(), Some("s1".into())))
        .await
        .unwrap();
    assert!(refused.is_err(), "a duplicate run id was accepted");
    let leftovers = || std::fs::read_dir(&runs_dir).map_or(0, |d| d.count());
    let deadline = Instant::now() + Duration::from_secs(5);
    while leftovers() > 0 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(
        leftovers(),
        0,
        "a refused run left files in {}",
        runs_dir.display()
    );
    tokio::time::sleep(Duration::from_millis(200)).await;
    timeout(WAIT, controller.stop_run("s1"))
        .await
        .unwrap()
        .unwrap();
    let stopped_at = Instant::now();
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    assert_eq!(report.outcome, Outcome::Stopped, "{:?}", report.reason);
    assert!(stopped_at.elapsed() < Duration::from_secs(2));
    assert!(report.steps > 0 && report.steps < report.total_steps);
    assert!(
        report.metrics.is_some(),
        "a stopped run still reports metrics up to its last step"
    );
    // The plant freed the id: the same id starts again.
    spec.duration = Some(0.2);
    let again = timeout(WAIT, other.start_run(spec, Some("s1".into())))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        timeout(WAIT, again.wait()).await.unwrap().outcome,
        Outcome::Finished
    );
    let state = aic_cosim::registry::RunDir::new(&runs_dir, "s1")
        .state()
        .unwrap();
    assert_eq!(state.state, Phase::FINISHED);
    plant.abort();
    std::fs::remove_dir_all(&runs_dir).ok();
}

/// One end-of-step rule for both loops: a command that is not finite (here
/// from a critic started at 1e308, whose TD error is inf − inf) ends the run
/// `diverged` before it acts, in process and over the bus alike — with the
/// same steps, to the bit. JSON cannot carry NaN: over the bus the
/// controller says so in the command frame, and the plant ends the run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_non_finite_command_ends_the_run_diverged_in_process_and_over_the_bus() {
    let mut spec = RunSpec::new("simo", 1.0, 1.0, 0);
    spec.duration = Some(2.0);
    spec.controller = Some(aic_cosim::scenario::ControllerOverrides {
        init_critic_diag: Some(vec![1e308, 1e308]),
        ..Default::default()
    });
    let local = simulate(&spec.resolve().unwrap()).unwrap();
    assert_eq!(
        local.ending,
        aic_cosim::run::Ending::diverged("non-finite command")
    );
    assert!(local.trajectory.steps() < 2000);

    let keys = unique_keys("nonfinite");
    let (controller, _plant) = plant_and_controller(&keys).await;
    let handle = start(&controller, spec).await;
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    assert_eq!(report.outcome, Outcome::Diverged, "{:?}", report.reason);
    assert_eq!(report.reason.as_deref(), Some("non-finite command"));
    assert_eq!(report.steps as usize, local.trajectory.steps());
    assert_eq!(report.trajectory.digest(), local.trajectory.digest());
    assert_eq!(report.plant_stats.unwrap().bad_payloads, 0);
}

//! Runs spread over plants: each plant service reports its load, a run that
//! names no plant goes to the least-loaded one that simulates its model, a
//! plant at capacity refuses and the run goes elsewhere, and `GET /plants`
//! (here the service call behind it) shows every plant's load.

use crate::support;

use std::time::Duration;

use aic_cosim::bus::controller::StartError;
use aic_cosim::bus::plant::{serve_plant, PlantOptions};
use aic_cosim::bus::BusConfig;
use aic_cosim::scenario::RunSpec;

use support::{controller_with_plant, free_port, start, stop_and_wait, unique_keys};

const WAIT: Duration = Duration::from_secs(60);

/// Plant services `pa` and `pb` (each taking `capacity` runs), each on a
/// session of its own, and a controller service that sees both; a plant goes
/// away when its sender is sent to or dropped.
async fn two_plants(
    keys: &aic_cosim::bus::KeySpace,
    capacity: usize,
) -> (
    std::sync::Arc<aic_cosim::bus::controller::ControllerService>,
    Vec<tokio::sync::oneshot::Sender<()>>,
) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let controller_session = BusConfig::loopback(Some(endpoint.clone()), None)
        .open()
        .await
        .unwrap();
    let mut stops = Vec::new();
    for id in ["pa", "pb"] {
        let session = BusConfig::loopback(None, Some(endpoint.clone()))
            .open()
            .await
            .unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        stops.push(tx);
        let options = PlantOptions {
            capacity: Some(capacity),
            ..PlantOptions::default()
        };
        tokio::spawn(serve_plant(
            session,
            keys.clone(),
            id.into(),
            options,
            Default::default(),
            async {
                let _ = rx.await;
            },
        ));
    }
    let (controller, _) = controller_with_plant(controller_session, keys).await;
    tokio::time::timeout(WAIT, async {
        while controller.alive_plants().await.unwrap().len() < 2 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("both plants came up");
    (controller, stops)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn runs_go_to_the_least_loaded_plant_and_full_plants_refuse() {
    let _heavy = support::heavy().await;
    let keys = unique_keys("load");
    let (controller, _stops) = two_plants(&keys, 1).await;
    let plants = controller.plants().await.unwrap();
    assert_eq!(plants.len(), 2);
    for p in &plants {
        let load = p.load.as_ref().unwrap();
        assert_eq!((load.active_runs, load.capacity), (0, Some(1)), "{p:?}");
        assert!(p.models.iter().any(|m| m.name == "simo"), "{p:?}");
    }

    let mut long = RunSpec::new("simo", 0.8, 0.7, 1);
    long.duration = Some(600.0);
    let first = start(&controller, long.clone()).await;
    let second = start(&controller, long.clone()).await;
    // One run each: the second went to the plant the first left empty.
    assert_ne!(
        first.plant, second.plant,
        "{} {}",
        first.plant, second.plant
    );
    let loads = controller.plants().await.unwrap();
    assert!(
        loads
            .iter()
            .all(|p| p.load.as_ref().unwrap().active_runs == 1),
        "{loads:?}"
    );
    // Both full: a third run is refused with the plants' word for it.
    match tokio::time::timeout(WAIT, controller.start_run(long.clone(), None))
        .await
        .unwrap()
    {
        Err(StartError::Busy(why)) => assert!(why.contains("pa") && why.contains("pb"), "{why}"),
        other => panic!("expected Busy, got {:?}", other.map(|h| h.run)),
    }
    // Naming a full plant gets the plant's refusal, naming the field.
    let mut named = long.clone();
    named.plant = Some(first.plant.clone());
    match tokio::time::timeout(WAIT, controller.start_run(named, None))
        .await
        .unwrap()
    {
        Err(StartError::Rejected(e)) => {
            assert_eq!(e.field, "plant", "{e}");
            assert!(e.reason.contains("capacity"), "{e}");
        }
        other => panic!("expected a refusal, got {:?}", other.map(|h| h.run)),
    }
    // A run that ends frees its plant: the next run goes there.
    let freed = first.plant.clone();
    stop_and_wait(&controller, first).await;
    let mut short = long.clone();
    short.duration = Some(0.5);
    let third = start(&controller, short).await;
    assert_eq!(third.plant, freed);
    let report = tokio::time::timeout(WAIT, third.wait()).await.unwrap();
    assert_eq!(
        report.outcome,
        aic_cosim::run::Outcome::Finished,
        "{:?}",
        report.reason
    );
    // Its load reply counts what it put and received on the runs' keys: the
    // stopped run's frames, the finished run's 500 steps (its truth in
    // blocks of at most 64), the one stop.
    let traffic = controller
        .load(&freed)
        .await
        .unwrap()
        .traffic
        .expect("a Rust plant counts its traffic");
    let (sent, received) = (traffic.sent, traffic.received);
    assert!(sent.sensor.messages >= 500, "{traffic:?}");
    let blocks = aic_cosim::bus::messages::BLOCK_STEPS as u64;
    assert!(
        (500 / blocks..500).contains(&sent.truth.messages),
        "{traffic:?}"
    );
    assert!(sent.sensor.bytes > 20 * sent.sensor.messages, "{traffic:?}");
    assert!(received.command.messages >= 500, "{traffic:?}");
    assert_eq!(received.control.messages, 1, "{traffic:?}");
    // A plant puts no commands; the controller put the stop.
    assert_eq!(
        sent.command.messages + sent.telemetry.messages,
        0,
        "{traffic:?}"
    );
    let ours = controller.counters.traffic.counts();
    assert_eq!(ours.sent.control.messages, 1, "{ours:?}");
    assert!(ours.sent.command.messages >= 500, "{ours:?}");
    stop_and_wait(&controller, second).await;
}

/// A sweep spread over two plants, one of which goes away mid-sweep: every
/// run still ends, each equal to its in-process run, and the runs the lost
/// plant had are re-run elsewhere with their attempts kept.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_sweep_loses_nothing_when_a_plant_goes_away() {
    use aic_cosim::sweep::{Executor, InProcess, SweepSpec};
    use aic_cosim::sweeps::{OverTheBus, Sweeps};
    let _heavy = support::heavy().await;
    let keys = unique_keys("sweeploss");
    let (controller, stops) = two_plants(&keys, 2).await;
    let mut stops: Vec<_> = stops.into_iter().map(Some).collect();
    let spec = SweepSpec {
        scenarios: vec!["simo".into(), "mimo".into()],
        pairs: vec![[0.8, 0.7]],
        duration: Some(6.0),
        ..SweepSpec::paper(4, 20)
    };
    let sweeps = Sweeps::load(None, None);
    let (sweep, specs) = sweeps.create(spec, Vec::new()).unwrap();
    let executor = OverTheBus {
        runtime: tokio::runtime::Handle::current(),
        controller: controller.clone(),
        record: false,
        plants: Vec::new(),
    };
    let running = sweep.clone();
    let grid = specs.clone();
    let task = tokio::task::spawn_blocking(move || running.run(&grid, &executor));
    // Once plant `pa` has runs going, it goes away with them.
    tokio::time::timeout(WAIT, async {
        loop {
            let plants = controller.plants().await.unwrap();
            let busy = plants
                .iter()
                .find(|p| p.id == "pa")
                .and_then(|p| p.load.as_ref())
                .is_some_and(|l| l.active_runs > 0);
            if busy {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
    .expect("plant pa took a run");
    let _ = stops[0].take().unwrap().send(());
    tokio::time::timeout(Duration::from_secs(300), task)
        .await
        .expect("the sweep ended within 5 minutes")
        .unwrap();
    let view = sweep.view();
    assert_eq!(view.done, specs.len(), "{view:?}");
    assert_eq!(view.failed, 0, "{:?}", view.runs);
    let rerun: Vec<_> = view.runs.iter().filter(|r| r.attempts.len() > 1).collect();
    assert!(!rerun.is_empty(), "no run was re-run: {:?}", view.runs);
    for r in &rerun {
        let first = &r.attempts[0];
        assert_eq!(first.plant.as_deref(), Some("pa"), "{r:?}");
        assert_eq!(first.outcome, aic_cosim::run::Outcome::Failed, "{r:?}");
        let last = r.attempts.last().unwrap();
        assert_eq!(last.plant.as_deref(), Some("pb"), "{r:?}");
        assert_eq!(last.outcome, aic_cosim::run::Outcome::Finished, "{r:?}");
    }
    // Runs are deterministic: every one, re-run or not, equals its in-process run.
    for (run, spec) in view.runs.iter().zip(&specs) {
        let expected = InProcess.run(spec, &|_| {});
        assert_eq!(run.metrics, expected.metrics, "{run:?}");
    }
    drop(stops);
}

//! Contract 2's batches and blocks: a controller's lockstep runs on one
//! plant step together, their sensor frames and commands crossing in one
//! message a round and their truth in blocks, and each run is still its
//! in-process run to the bit; a telemetry subscriber gets every step's
//! frame, in blocks.

use crate::support;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aic_cosim::bus::messages::{decode_telemetry, BLOCK_STEPS};
use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::simulate;

use support::{plant_and_controller, start, unique_keys};

const WAIT: Duration = Duration::from_secs(120);

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_runs_cross_in_batches_and_each_equals_its_in_process_run() {
    let keys = unique_keys("batches");
    let (controller, _plant) = plant_and_controller(&keys).await;
    let specs: Vec<RunSpec> = (0..6)
        .map(|i| {
            let mut s = RunSpec::new(["simo", "mimo"][i % 2], 0.8, 0.7, 40 + i as u64);
            s.duration = Some(3.0);
            s
        })
        .collect();
    // A subscriber on the first run's telemetry (the run ids are the
    // service's `c1-{n}` from 1): its frames, every step, once each.
    let telemetry_steps: Arc<Mutex<Vec<u64>>> = Arc::default();
    let blocks = Arc::new(AtomicU64::new(0));
    let (steps_seen, blocks_seen) = (telemetry_steps.clone(), blocks.clone());
    let _telemetry = controller
        .session()
        .declare_subscriber(keys.telemetry("c1-1"))
        .callback(move |sample| {
            let frames = decode_telemetry(&sample.payload().to_bytes()).unwrap();
            blocks_seen.fetch_add(1, Ordering::Relaxed);
            lock_push(&steps_seen, frames.iter().map(|f| f.step));
        })
        .await
        .unwrap();
    let before = controller.counters.traffic.counts();
    let mut handles = Vec::new();
    for spec in &specs {
        handles.push(start(&controller, spec.clone()).await);
    }
    assert_eq!(handles[0].run, "c1-1");
    let mut steps = 0;
    for (spec, handle) in specs.iter().zip(handles) {
        let report = tokio::time::timeout(WAIT, handle.wait())
            .await
            .expect("every run ended within its deadline");
        assert_eq!(
            report.outcome,
            aic_cosim::run::Outcome::Finished,
            "{:?}",
            report.reason
        );
        let reference = simulate(&spec.resolve().unwrap()).unwrap();
        assert_eq!(
            report.trajectory.digest(),
            reference.trajectory.digest(),
            "seed {}",
            spec.seed
        );
        steps += report.steps;
    }
    let after = controller.counters.traffic.counts();
    let received = |c: &aic_cosim::bus::traffic::TrafficCounts| c.received.sensor.messages;
    let sensor_messages = received(&after) - received(&before);
    let truth_messages = after.received.truth.messages - before.received.truth.messages;
    let command_messages = after.sent.command.messages - before.sent.command.messages;
    // Six runs at once on two batches: about three frames a message (the
    // first and last rounds of a batch may carry fewer).
    assert!(
        sensor_messages * 2 < steps,
        "{sensor_messages} sensor messages for {steps} steps"
    );
    assert_eq!(command_messages, sensor_messages);
    assert!(
        truth_messages * (BLOCK_STEPS as u64 / 2) < steps,
        "{truth_messages} truth messages for {steps} steps"
    );
    let seen = telemetry_steps.lock().unwrap().clone();
    let first_run_steps = (specs[0].resolve().unwrap().steps) as u64;
    assert_eq!(seen, (0..first_run_steps).collect::<Vec<_>>());
    assert!(
        blocks.load(Ordering::Relaxed) * 2 < first_run_steps,
        "{blocks:?}"
    );
}

fn lock_push(steps: &Mutex<Vec<u64>>, new: impl Iterator<Item = u64>) {
    steps.lock().unwrap().extend(new);
}

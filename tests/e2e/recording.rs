//! Recordings read back with the real Rerun tools: `rerun rrd verify` on a
//! finished and a stopped run, the logged steps and states against the run's
//! trajectory (the Python SDK's reader), and the dashboards' `.rbl` files
//! against their descriptions.
//!
//! The tools come from `rerun-sdk==0.36.3` in a virtualenv (see `support::venv`).

#![allow(clippy::needless_range_loop)] // `k` is the step index of several arrays at once.

use crate::support;

use std::path::{Path, PathBuf};
use std::time::Duration;

use aic_cosim::bus::BusConfig;
use aic_cosim::record::dashboard::all_dashboards;
use aic_cosim::record::{EntityNames, SimRecorder};
use aic_cosim::run::Outcome;
use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::{simulate, simulate_observed, Trajectory};
use aic_cosim::wiring::start_embedded;
use support::{read_back, rrd_verify, start, stop_and_wait, unique_keys, wait_for_steps};
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(120);

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("aic-recording-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The recording holds exactly the run's steps, and each state and reference
/// sample equals the trajectory's to the bit.
/// The values `read_rrd.py scalars` read back for the signal `entity` (a
/// [`aic_cosim::record::dashboard::SeriesId::key`]).
fn logged_values(doc: &serde_json::Value, entity: &str) -> Vec<f64> {
    serde_json::from_value(doc["scalars"][entity]["value"].clone())
        .unwrap_or_else(|_| panic!("{entity} is missing"))
}

fn assert_recording_matches(path: &Path, scenario: &str, tr: &Trajectory) {
    let doc = read_back("scalars", path);
    assert_eq!(doc["application_id"], format!("aic-cosim-{scenario}"));
    assert_eq!(doc["blueprints"], 1, "the default blueprint is embedded");
    let names = EntityNames::new(scenario, tr.n_x, tr.n_u);
    let steps = tr.steps();
    for i in 0..tr.n_x {
        for (id, data) in [
            (names.tracking_actual(i), &tr.x),
            (names.tracking_reference(i), &tr.x_d),
        ] {
            let entity = id.key();
            let series = &doc["scalars"][&entity];
            let logged: Vec<u64> = serde_json::from_value(series["step"].clone())
                .unwrap_or_else(|_| panic!("{entity} is missing"));
            assert_eq!(logged.len(), steps, "{entity}: logged steps");
            assert!(logged.iter().enumerate().all(|(k, s)| *s == k as u64));
            let values = logged_values(&doc, &entity);
            for k in 0..steps {
                assert_eq!(
                    values[k].to_bits(),
                    data[k * tr.n_x + i].to_bits(),
                    "{entity} at step {k}"
                );
            }
        }
    }
    for j in 0..tr.n_u {
        let entity = names.control_computed(j).key();
        let values = logged_values(&doc, &entity);
        assert!(values.len() >= steps, "{entity}");
        for k in 0..steps {
            assert_eq!(
                values[k].to_bits(),
                tr.u[k * tr.n_u + j].to_bits(),
                "{entity} at {k}"
            );
        }
    }
    // The error, derived in the recorder, to the bit too; the applied input.
    for i in 0..tr.n_x {
        let entity = names.error(i).key();
        let values = logged_values(&doc, &entity);
        assert_eq!(values.len(), steps, "{entity}");
        for k in 0..steps {
            let e = tr.x[k * tr.n_x + i] - tr.x_d[k * tr.n_x + i];
            assert_eq!(values[k].to_bits(), e.to_bits(), "{entity} at {k}");
        }
    }
    for j in 0..tr.n_u {
        let entity = names.control_applied(j).key();
        let values = logged_values(&doc, &entity);
        assert_eq!(values.len(), steps, "{entity}");
        for k in 0..steps {
            assert_eq!(
                values[k].to_bits(),
                tr.u_applied[k * tr.n_u + j].to_bits(),
                "{entity} at {k}"
            );
        }
    }
    // Each dropout event at exactly the steps of the trajectory's drops.
    for (id, dropped) in [
        (names.links_sensor_dropped(), &tr.sensor_dropped),
        (names.links_actuator_dropped(), &tr.actuator_dropped),
    ] {
        let entity = id.key();
        let logged: Vec<u64> =
            serde_json::from_value(doc["scalars"][&entity]["step"].clone()).unwrap_or_default();
        let expected: Vec<u64> = (0..steps as u64).filter(|k| dropped[*k as usize]).collect();
        assert_eq!(logged, expected, "{entity}: dropout events");
    }
    for entity in [
        names.critic_td_error(),
        names.critic_value(),
        names.actor_objective(),
        names.actor_gradient_mean(),
        names.identifier_alignment(),
    ]
    .map(|id| id.key())
    {
        let n = doc["scalars"][&entity]["step"]
            .as_array()
            .map_or(0, Vec::len);
        assert!(
            n >= steps.saturating_sub(1) && n > 0,
            "{entity}: {n} samples of {steps}"
        );
    }
}

#[test]
fn an_in_process_recording_holds_the_trajectory() {
    let dir = scratch("sim");
    let path = dir.join("simo.rrd");
    let mut spec = RunSpec::new("simo", 0.8, 0.7, 5);
    spec.duration = Some(5.0);
    let run = spec.resolve().unwrap();
    let mut recorder = SimRecorder::new(&path, &run, "sim-simo").unwrap();
    let result = simulate_observed(&run, &mut recorder).unwrap();
    recorder.finish(&result).unwrap();
    // Recording does not change the run.
    assert_eq!(
        simulate(&run).unwrap().trajectory.digest(),
        result.trajectory.digest()
    );
    rrd_verify(&path);
    assert_recording_matches(&path, "simo", &result.trajectory);
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bus_runs_record_whether_finished_or_stopped_half_way() {
    let dir = scratch("bus");
    let keys = unique_keys("rec");
    let embedded = start_embedded(&BusConfig::default(), keys, "p1", "c1", Some(dir.clone()))
        .await
        .unwrap();
    let controller = &embedded.controller.service;

    // Finished: the recording equals the in-process run of the same spec.
    let mut spec = RunSpec::new("mimo", 0.9, 0.9, 2);
    spec.duration = Some(3.0);
    let report = timeout(WAIT, async {
        controller
            .start_run(spec.clone(), None)
            .await
            .unwrap()
            .wait()
            .await
    })
    .await
    .unwrap();
    assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
    let path = written(&report.recording);
    assert_eq!(path, dir.join(&report.run).join("recording.rrd"));
    rrd_verify(&path);
    let reference = simulate(&spec.resolve().unwrap()).unwrap();
    assert_eq!(reference.trajectory.digest(), report.trajectory.digest());
    assert_recording_matches(&path, "mimo", &report.trajectory);

    // Stopped half way: still a valid file, up to the last step.
    let mut long = RunSpec::new("vsm", 0.8, 0.7, 1);
    long.duration = Some(600.0);
    let handle = start(controller, long).await;
    wait_for_steps(&handle, 2000).await;
    let stopped = stop_and_wait(controller, handle).await;
    assert_eq!(stopped.outcome, Outcome::Stopped, "{:?}", stopped.reason);
    assert!(stopped.steps >= 2000 && stopped.steps < stopped.total_steps);
    let path = written(&stopped.recording);
    assert!(!path.with_extension("rrd.part").exists());
    rrd_verify(&path);
    assert_recording_matches(&path, "vsm", &stopped.trajectory);
    embedded.shutdown().await.unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn checked_in_blueprints_hold_the_dashboards_views() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("dashboards");
    for d in all_dashboards() {
        let rbl = dir.join(format!("{}.rbl", d.name));
        rrd_verify(&rbl);
        let doc = read_back("views", &rbl);
        assert_eq!(
            doc["application_id"],
            d.application_id.as_str(),
            "{}",
            rbl.display()
        );
        let mut expected: Vec<(String, String)> = d
            .tabs
            .iter()
            .flat_map(|t| &t.panels)
            .map(|p| (p.name().to_string(), format!("/{}", p.origin())))
            .collect();
        expected.sort();
        let mut found: Vec<(String, String)> = doc["views"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| {
                (
                    v["name"].as_str().unwrap_or_default().to_string(),
                    v["origin"].as_str().unwrap_or_default().to_string(),
                )
            })
            .collect();
        found.sort();
        assert_eq!(
            found,
            expected,
            "{} drifted from the code; run `aic dashboards --out dashboards`",
            rbl.display()
        );
    }
}

/// Payloads on a run's truth key that the controller service cannot use
/// (garbage, another run's frame, a wrong-sized state) are counted in the
/// run's report and left out of its recording, which is still complete.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unusable_truth_payloads_are_counted_and_left_out_of_the_recording() {
    use aic_cosim::bus::messages::{encode, TruthFrame, VERSION};
    use zenoh::Wait;

    let dir = scratch("bad-truth");
    let keys = unique_keys("bad-truth");
    let embedded = start_embedded(
        &BusConfig::default(),
        keys.clone(),
        "p1",
        "c1",
        Some(dir.clone()),
    )
    .await
    .unwrap();
    let controller = &embedded.controller.service;
    let mut long = RunSpec::new("simo", 0.8, 0.7, 4);
    long.duration = Some(600.0);
    let handle = start(controller, long).await;
    wait_for_steps(&handle, 500).await;
    let frame = |run: &str, x: Vec<f64>| TruthFrame {
        v: VERSION,
        run: run.into(),
        step: 0,
        t: 0.0,
        x,
        x_d: vec![0.0, 0.0],
        u_applied: vec![0.5],
        sensor_dropped: false,
        actuator_dropped: false,
        command_missing: false,
        g: vec![0.0, 1.0],
        sensor_lost: None,
        actuator_lost: None,
        sensor_delay_steps: 0,
        actuator_delay_steps: 0,
    };
    let put = |payload: Vec<u8>| {
        embedded
            .session
            .put(keys.truth(&handle.run), payload)
            .wait()
            .unwrap()
    };
    put(b"not json".to_vec());
    put(encode(&frame("another-run", vec![0.1, 0.2])));
    put(encode(&frame(&handle.run, vec![0.1, 0.2, 0.3])));
    let report = stop_and_wait(controller, handle).await;
    assert_eq!(report.outcome, Outcome::Stopped, "{:?}", report.reason);
    assert_eq!(report.bad_payloads, 3);
    let path = written(&report.recording);
    rrd_verify(&path);
    assert_recording_matches(&path, "simo", &report.trajectory);
    embedded.shutdown().await.unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

/// The recording a run's report names, which must have been written.
fn written(recording: &Option<aic_cosim::run::RecordingState>) -> PathBuf {
    match recording {
        Some(aic_cosim::run::RecordingState::Written(path)) => path.clone(),
        other => panic!("no recording written: {other:?}"),
    }
}

//! Plants the controller was never told about. A Python plant of a new
//! system (`tests/support/py_pendulum.py`, through the kit), started as its
//! own process, is listed by `GET /scenarios`, run over REST on `aic up`
//! with the default controller, tracked and recorded; a sweep of it runs
//! too. The unseen-plant suite served by a Rust plant service repeats its
//! in-process runs to the bit, and a plant refuses a run request whose
//! resolved values are not its own. Loopback, multicast scouting off, a
//! unique prefix, a deadline on every wait.

use crate::support;

use std::sync::Arc;
use std::time::Duration;

use aic_cosim::bus::messages::{decode, encode, RunReply, RunRequest, VERSION};
use aic_cosim::bus::BusConfig;
use aic_cosim::model::PlantCatalog;
use aic_cosim::run::Outcome;
use aic_cosim::scenario::RunSpec;
use aic_cosim::wiring::start_embedded_with;
use tokio::time::timeout;
use zenoh::Wait as _;

use support::{
    free_port, http_json, post_run, rrd_verify, start, start_python_script, start_up_with,
    unique_keys, unique_prefix, wait_until,
};

const WAIT: Duration = Duration::from_secs(60);

#[test]
fn a_python_plant_of_a_new_system_is_listed_run_tracked_and_recorded_over_rest() {
    let _calm = support::heavy_blocking();
    let prefix = unique_prefix("own-plant");
    let runs = std::env::temp_dir().join(format!("aic-own-plant-{prefix}"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let (_up, addr) = start_up_with(&runs, &prefix, &["--listen", &endpoint]);
    let _plant = start_python_script(
        "py_pendulum.py",
        &endpoint,
        &prefix,
        &["--id", "py-pendulum"],
    );

    // Listed, with the plant that advertises it and its model.
    let list = wait_until(&addr, "/scenarios", WAIT, |l| {
        l["scenarios"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s["name"] == "pendulum")
    });
    let entry = list["scenarios"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == "pendulum")
        .unwrap();
    assert_eq!(entry["source"], "plant", "{entry}");
    assert_eq!(
        entry["plants"],
        serde_json::json!(["py-pendulum"]),
        "{entry}"
    );
    assert_eq!(entry["model"]["n_x"], 2, "{entry}");

    // Refused with the names a run may use, the plant's among them.
    let (status, err) = http_json(&addr, "POST", "/runs", Some(r#"{"scenario": "pendullum"}"#));
    assert_eq!(status, 422, "{err}");
    assert_eq!(err["field"], "scenario", "{err}");
    let message = err["error"].as_str().unwrap_or_default().to_string() + &err.to_string();
    assert!(
        message.contains("pendulum") && message.contains("simo"),
        "{err}"
    );
    let (status, err) = http_json(
        &addr,
        "POST",
        "/runs",
        Some(r#"{"scenario": "pendulum", "plant_params": {"h": 1}}"#),
    );
    assert_eq!(
        (status, err["field"].as_str()),
        (422, Some("plant_params")),
        "{err}"
    );

    // Run with the dropouts of the paper, the default controller and nothing else.
    let id = post_run(
        &addr,
        r#"{"scenario": "pendulum", "gamma_s": 0.8, "gamma_c": 0.7, "seed": 1}"#,
    );
    let run = wait_until(
        &addr,
        &format!("/runs/{id}"),
        Duration::from_secs(300),
        |r| r["state"] != "running" && r["state"] != "queued",
    );
    assert_eq!(run["state"], "finished", "{run}");
    assert_eq!(run["plant"], "py-pendulum", "{run}");
    let pcte = &run["outcome"]["metrics"]["pcte"];
    let nrmse = pcte["nrmse"].as_f64().unwrap();
    assert!(nrmse <= 0.05, "PCTE NRMSE {nrmse} > 0.05: {pcte}");
    // What the run was resolved to: the model's values and the default controller.
    let resolved = &run["resolved"];
    assert_eq!(resolved["x0"], serde_json::json!([0.0, 0.0]), "{resolved}");
    assert_eq!(resolved["steps"], 20_000, "{resolved}");
    assert_eq!(resolved["controller"]["gamma_c"], 0.7, "{resolved}");
    rrd_verify(&runs.join(&id).join("recording.rrd"));

    // A sweep of it: the grid is checked against the advertised model.
    let (status, created) = http_json(
        &addr,
        "POST",
        "/sweeps",
        Some(r#"{"scenarios": ["pendulum"], "pairs": [[1, 1]], "reps": 2, "duration": 2}"#),
    );
    assert_eq!(status, 201, "{created}");
    let sweep = wait_until(
        &addr,
        &format!("/sweeps/{}", created["id"].as_str().unwrap()),
        Duration::from_secs(300),
        |s| s["state"] != "running",
    );
    assert_eq!(sweep["state"], "finished", "{sweep}");
    assert_eq!(sweep["done"], 2, "{sweep}");
    assert_eq!(sweep["models"][0]["name"], "pendulum", "{sweep}");
    assert_eq!(
        sweep["table"]["pendulum"].as_array().unwrap().len(),
        1,
        "{sweep}"
    );
    let (status, err) = http_json(
        &addr,
        "POST",
        "/sweeps",
        Some(r#"{"scenarios": ["simo", "nope"], "pairs": [[1, 1]], "reps": 1}"#),
    );
    assert_eq!(
        (status, err["field"].as_str()),
        (422, Some("scenarios[1]")),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&runs);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn suite_models_over_the_bus_repeat_the_catalog_in_process() {
    let keys = unique_keys("suite-bus");
    let catalog = Arc::new(PlantCatalog::presets().with_suite());
    let embedded = timeout(
        WAIT,
        start_embedded_with(
            &BusConfig::loopback(None, None),
            keys.clone(),
            "p1",
            "c1",
            None,
            catalog.clone(),
        ),
    )
    .await
    .unwrap()
    .unwrap();
    let controller = embedded.controller.service.clone();
    for (model, seed) in [("chain3", 2), ("two_tank", 3)] {
        let mut spec = RunSpec::new(model, 0.8, 0.7, seed);
        spec.duration = Some(4.0);
        let handle = start(&controller, spec.clone()).await;
        let report = timeout(WAIT, handle.wait()).await.unwrap();
        assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
        let (_, local) = catalog.simulate(&spec).unwrap();
        assert_eq!(
            report.trajectory.digest(),
            local.trajectory.digest(),
            "{model}"
        );
        assert_eq!(report.metrics, Some(local.metrics), "{model}");
    }

    // A request whose resolved values are not the plant's own is refused, naming the value.
    let spec = RunSpec::new("vanderpol", 1.0, 1.0, 0);
    let (run, _) = catalog.resolve(&spec).unwrap();
    let mut resolved = run.parameters();
    resolved.x0[0] += 0.5;
    let request = RunRequest {
        v: VERSION,
        run: "mismatch".into(),
        spec,
        resolved: Some(resolved),
        contract: None,
        batch: None,
    };
    let replies = embedded
        .session
        .get(keys.runs("p1"))
        .payload(encode(&request))
        .timeout(WAIT)
        .await
        .unwrap();
    let reply = timeout(WAIT, replies.recv_async()).await.unwrap().unwrap();
    let reply: RunReply = decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert!(!reply.accepted);
    assert_eq!(reply.field.as_deref(), Some("resolved.x0"), "{reply:?}");
    timeout(WAIT, embedded.shutdown()).await.unwrap().unwrap();
}

/// A plant of its own making (this test, speaking the bus by hand) whose
/// sensor frames carry an `x` of the wrong length: each is counted as a bad
/// payload and taken as a lost sample, the controller keeps answering (a
/// command per step, no panic), and the run fails once the plant is gone.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sensor_frames_of_the_wrong_size_are_counted_and_taken_as_lost() {
    use aic_cosim::bus::messages::{CommandFrame, ModelInfo, ModelsReply, SensorFrame};
    use aic_cosim::reference::{ReferenceSpec, SignalSpec};

    let keys = unique_keys("wrong-size");
    let config = BusConfig::loopback(None, None);
    // One session for both sides: zenoh delivers locally.
    let session = timeout(WAIT, config.open()).await.unwrap().unwrap();
    let model = ModelInfo {
        name: "lag".into(),
        description: "ẋ = −x + u, twice".into(),
        n_x: 2,
        n_u: 1,
        dt_s: 0.01,
        duration_s: 1.0,
        reference: ReferenceSpec::new(vec![SignalSpec::constant(1.0), SignalSpec::constant(0.5)]),
        q: vec![1.0, 1.0],
        r: vec![1e-3],
        x0: None,
        u_max: None,
        state_bound: None,
        controller: None,
    };
    let models = encode(&ModelsReply {
        v: VERSION,
        plant: "by-hand".into(),
        models: vec![model],
    });
    let models_q = session
        .declare_queryable(keys.models("by-hand"))
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), models.clone()).wait();
        })
        .await
        .unwrap();
    let runs_q = session
        .declare_queryable(keys.runs("by-hand"))
        .callback(|q| {
            let request: RunRequest =
                decode(&q.payload().unwrap().to_bytes()).expect("a run request");
            let reply = encode(&RunReply::accepted(&request.run));
            let _ = q.reply(q.key_expr().clone(), reply).wait();
        })
        .await
        .unwrap();
    let commands = session
        .declare_subscriber(keys.command("w1"))
        .await
        .unwrap();
    let token = session
        .liveliness()
        .declare_token(keys.alive_plant("by-hand"))
        .await
        .unwrap();

    let (controller, _) = support::controller_with_plant(session.clone(), &keys).await;
    let handle = timeout(
        WAIT,
        controller.start_run(RunSpec::new("lag", 1.0, 1.0, 0), Some("w1".into())),
    )
    .await
    .unwrap()
    .unwrap();
    for step in 0..10u64 {
        let frame = SensorFrame {
            v: VERSION,
            run: "w1".into(),
            step,
            t: step as f64 * 0.01,
            measured_step: None,
            x: Some(vec![1.0, 2.0, 3.0]),
            u_applied_last_step: None,
        };
        session
            .put(keys.sensor("w1"), encode(&frame))
            .await
            .unwrap();
        let sample = timeout(WAIT, commands.recv_async()).await.unwrap().unwrap();
        let command: CommandFrame = decode(&sample.payload().to_bytes()).unwrap();
        assert_eq!((command.step, command.u.len()), (step, 1), "{command:?}");
        assert!(command.u.iter().all(|u| u.is_finite()), "{command:?}");
    }
    drop(token);
    let report = timeout(WAIT, handle.wait()).await.unwrap();
    assert_eq!(report.outcome, Outcome::Failed, "{:?}", report.reason);
    assert_eq!(report.bad_payloads, 10, "{report:?}");
    drop((models_q, runs_q));
}

//! A controller written in Python with the bring-your-own-controller kit
//! (`tests/support/py_controller.py`, a user of the `aic_controller`
//! package of `services/python` installed in the test venv) closes the loop
//! on the Rust plant: a run whose spec names `"kind": "my_mpc"` goes to the
//! service that serves it, and every command it computed is the one the
//! plant applied, to the bit, on lossy links with the actuator zeroing and
//! holding. Through `aic up`'s REST API: `GET /controllers` lists the kind,
//! `POST /runs` with it runs, a kind nobody serves is a 422 naming what is
//! served, and a served controller that goes away mid-run ends the run
//! `failed` with that reason. Loopback, multicast scouting off, a unique
//! prefix, a deadline on every wait.

use crate::support;

use std::time::Duration;

use aic_cosim::bus::plant::{serve_plant, PlantOptions};
use aic_cosim::bus::BusConfig;
use aic_cosim::control::KindName;
use aic_cosim::link::{LinkSpec, OnLoss};
use aic_cosim::run::{Outcome, RunReport};
use aic_cosim::scenario::{ControllerOverrides, NetworkLinks, RunSpec};
use tokio::time::timeout;

use support::{
    controller_with_plant, free_port, http_json, post_run, start, start_python_script, unique_keys,
    wait_until,
};

const WAIT: Duration = Duration::from_secs(60);
const SERVER: &str = "py-ctl";

/// The law of `py_controller.py`, recomputed here from what the plant
/// recorded: per input `i`, `-(20 e_i)` clamped into `±u_max`, with
/// `e_i = x_i − x_d,i` of the sample the law was sent; the last command on
/// a lost sample.
fn my_mpc_commands(report: &RunReport, u_max: &[f64]) -> Vec<f64> {
    let tr = &report.trajectory;
    let (n_x, n_u) = (tr.n_x, tr.n_u);
    let mut last = vec![0.0; n_u];
    let mut commands = Vec::with_capacity(tr.steps() * n_u);
    for k in 0..tr.steps() {
        if !tr.sensor_dropped[k] {
            for (i, u) in last.iter_mut().enumerate() {
                let e_i = tr.x[k * n_x + i] - tr.x_d[k * n_x + i];
                let u_i = -(20.0 * e_i);
                *u = (-u_max[i]).max(u_max[i].min(u_i));
            }
        }
        commands.extend_from_slice(&last);
    }
    commands
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn served(spec: &mut RunSpec, kind: &str) {
    spec.controller = Some(ControllerOverrides {
        kind: Some(KindName::parse(kind).unwrap()),
        ..Default::default()
    });
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_controller_s_commands_are_applied_by_the_rust_plant_to_the_bit() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let keys = unique_keys("pyctl");
    let session = BusConfig::loopback(Some(endpoint.clone()), None)
        .open()
        .await
        .unwrap();
    // The plant shares the controller service's session, as in `aic up`.
    let (stop_plant, plant_stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(serve_plant(
        session.clone(),
        keys.clone(),
        "p1".into(),
        PlantOptions::default(),
        Default::default(),
        async {
            let _ = plant_stopped.await;
        },
    ));
    let (controller, _) = controller_with_plant(session, &keys).await;
    let _python = start_python_script(
        "py_controller.py",
        &endpoint,
        keys.prefix(),
        &["--id", SERVER],
    );
    // The Python service declares its queryable some time after it starts:
    // ask until it answers.
    let served_kinds = timeout(WAIT, async {
        loop {
            let kinds = controller.served_kinds().await.unwrap();
            if !kinds.is_empty() {
                break kinds;
            }
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
    })
    .await
    .expect("the Python controller announces its kinds");
    assert_eq!(served_kinds.len(), 1, "{served_kinds:?}");
    assert_eq!(served_kinds[0].controller, SERVER);
    assert_eq!(served_kinds[0].kinds[0].name, "my_mpc");

    for on_loss in [OnLoss::Zero, OnLoss::Hold] {
        let mut spec = RunSpec::new("simo", 1.0, 1.0, 4).with_links(NetworkLinks {
            sensor: LinkSpec::bernoulli(0.8),
            actuator: LinkSpec::Bernoulli {
                gamma: 0.7,
                delay_steps: 0,
                jitter_steps: 0,
                on_loss,
            },
        });
        spec.duration = Some(1.0);
        served(&mut spec, "my_mpc");
        let resolved = spec.resolve().unwrap();
        let u_max: Vec<f64> = (0..resolved.controller.n_u)
            .map(|i| {
                resolved
                    .controller
                    .u_max
                    .as_ref()
                    .map_or(f64::INFINITY, |u| u.of(i))
            })
            .collect();
        let handle = start(&controller, spec.clone()).await;
        let report = timeout(WAIT, handle.wait()).await.unwrap();
        assert_eq!(
            report.outcome,
            Outcome::Finished,
            "{on_loss:?}: {:?}",
            report.reason
        );
        assert_eq!(report.steps, resolved.steps as u64);
        assert_eq!(report.bad_payloads, 0);
        let tr = &report.trajectory;
        let (dropped_s, dropped_c) = (
            tr.sensor_dropped.iter().filter(|d| **d).count(),
            tr.actuator_dropped.iter().filter(|d| **d).count(),
        );
        assert!(
            dropped_s > 100 && dropped_c > 100,
            "{dropped_s} {dropped_c}"
        );
        let stats = report.plant_stats.expect("the plant's loop statistics");
        assert_eq!(stats.commands_missing, 0, "{on_loss:?}");

        // The commands that crossed are the Python law's, computed on the
        // samples the plant's sensor link delivered and its reference.
        assert_eq!(
            bits(&tr.u),
            bits(&my_mpc_commands(&report, &u_max)),
            "{on_loss:?}"
        );
        // And the plant applied each one that its actuator link delivered.
        let mut held = vec![0.0; tr.n_u];
        for k in 0..tr.steps() {
            let (sent, applied) = (
                &tr.u[k * tr.n_u..][..tr.n_u],
                &tr.u_applied[k * tr.n_u..][..tr.n_u],
            );
            let expected = match (tr.actuator_dropped[k], on_loss) {
                (false, _) => sent.to_vec(),
                (true, OnLoss::Zero) => vec![0.0; tr.n_u],
                (true, OnLoss::Hold) => held.clone(),
            };
            assert_eq!(bits(applied), bits(&expected), "{on_loss:?} step {k}");
            held = applied.to_vec();
        }
    }

    // An AIC override on a served kind is refused by name before anything runs.
    let mut spec = RunSpec::new("simo", 1.0, 1.0, 0);
    spec.controller = Some(ControllerOverrides {
        kind: Some(KindName::parse("my_mpc").unwrap()),
        eta_critic: Some(1.0),
        ..Default::default()
    });
    let refused = timeout(WAIT, controller.start_run(spec, None))
        .await
        .unwrap();
    let Err(aic_cosim::bus::controller::StartError::Rejected(e)) = refused else {
        panic!("an AIC parameter on my_mpc is refused");
    };
    assert_eq!(e.field, "controller.eta_critic");
    let _ = stop_plant.send(());
}

#[test]
fn through_the_rest_api_a_run_names_the_served_kind_and_ends_when_its_server_goes() {
    let prefix = support::unique_prefix("pyctl-up");
    let runs = std::env::temp_dir().join(format!("aic-pyctl-{prefix}"));
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let listen = format!("--listen={endpoint}");
    let (_up, addr) = support::start_up_with(&runs, &prefix, &[listen.as_str()]);
    let mut python = start_python_script("py_controller.py", &endpoint, &prefix, &["--id", SERVER]);

    let listed = wait_until(&addr, "/controllers", WAIT, |v| {
        v["served"].as_array().is_some_and(|s| !s.is_empty())
    });
    assert_eq!(listed["served"][0]["controller"], SERVER, "{listed}");
    assert_eq!(
        listed["served"][0]["kinds"][0]["name"], "my_mpc",
        "{listed}"
    );
    assert!(listed["built_in"]
        .as_array()
        .unwrap()
        .iter()
        .any(|k| k == "pid"));

    let id = post_run(
        &addr,
        r#"{"scenario": "simo", "gamma_s": 0.9, "gamma_c": 0.9, "seed": 2, "duration": 1.0,
            "controller": {"kind": "my_mpc"}}"#,
    );
    let done = wait_until(&addr, &format!("/runs/{id}"), WAIT, |v| {
        v["state"] != "running" && v["state"] != "queued"
    });
    assert_eq!(done["state"], "finished", "{done}");
    assert_eq!(done["resolved"]["controller_kind"], "my_mpc", "{done}");
    assert!(done["outcome"].is_object(), "{done}");

    // A kind nobody serves: 422 on the field, naming what is served.
    let (status, body) = http_json(
        &addr,
        "POST",
        "/runs",
        Some(r#"{"scenario": "simo", "controller": {"kind": "nobody_serves"}}"#),
    );
    assert_eq!(status, 422, "{body}");
    assert_eq!(body["field"], "controller.kind", "{body}");
    let detail = body["detail"].as_str().unwrap_or_default();
    assert!(
        detail.contains("my_mpc by py-ctl") && detail.contains("pid"),
        "{body}"
    );
    // A name that cannot be a kind at all.
    let (status, body) = http_json(
        &addr,
        "POST",
        "/runs",
        Some(r#"{"scenario": "simo", "controller": {"kind": "a/b"}}"#),
    );
    assert_eq!(status, 422, "{body}");

    // The server goes away mid-run: the run ends failed, saying so.
    let id = post_run(
        &addr,
        r#"{"scenario": "simo", "seed": 3, "duration": 30.0, "controller": {"kind": "my_mpc"}}"#,
    );
    wait_until(&addr, &format!("/runs/{id}"), WAIT, |v| {
        v["steps"].as_u64().is_some_and(|s| s > 100) || v["state"] != "running"
    });
    let _ = python.0.kill();
    let done = wait_until(&addr, &format!("/runs/{id}"), WAIT, |v| {
        v["state"] != "running"
    });
    assert_eq!(done["state"], "failed", "{done}");
    let reason = done["reason"].as_str().unwrap_or_default();
    assert!(reason.contains(SERVER), "{done}");
}

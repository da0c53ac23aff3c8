//! Zenoh's modes: the plant and controller services as clients of a zenoh
//! router and of nothing else (a router session in this process, or the
//! `aic router` command), what happens when that router goes away and comes
//! back, and a wrong `--mode` or endpoint refused naming its flag. Loopback,
//! free ports, multicast scouting off, a unique key prefix per test, a
//! deadline on every wait.

use crate::support;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use aic_cosim::bus::controller::ControllerService;
use aic_cosim::bus::plant::{serve_plant, PlantOptions};
use aic_cosim::bus::BusConfig;
use aic_cosim::jobs::run_router;
use aic_cosim::run::Outcome;
use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::simulate;
use tokio::time::timeout;

use support::{controller_with_plant, free_port, start, unique_keys, wait_for_steps, Service};

const AIC: &str = env!("CARGO_BIN_EXE_aic");

const WAIT: Duration = Duration::from_secs(60);

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A client session of the router at `router`, once it answers.
async fn client(router: &str) -> zenoh::Session {
    timeout(WAIT, BusConfig::client(router).open())
        .await
        .expect("the router answered within a minute")
        .unwrap()
}

/// Runs a short lockstep `scenario` to its end on `controller` and checks it
/// against the in-process run of the same spec, to the bit.
async fn run_equal_to_in_process(controller: &Arc<ControllerService>, scenario: &str, seed: u64) {
    let mut spec = RunSpec::new(scenario, 0.8, 0.7, seed);
    spec.duration = Some(2.0);
    let handle = start(controller, spec.clone()).await;
    let report = timeout(WAIT, handle.wait())
        .await
        .expect("the run ended within a minute");
    assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.reason);
    let reference = simulate(&spec.resolve().unwrap()).unwrap();
    assert_eq!(
        report.trajectory.digest(),
        reference.trajectory.digest(),
        "{scenario} seed {seed}: states differ"
    );
    assert_eq!(report.metrics, Some(reference.metrics), "{scenario}");
}

/// `aic router --listen ENDPOINT`, once it says it listens there.
fn router_process(endpoint: &str) -> Service {
    let mut child = Service(
        Command::new(AIC)
            .args(["router", "--listen", endpoint])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start aic router"),
    );
    let stderr = child.0.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        // Read to the end, so that the router never blocks on a full pipe.
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let expected = format!("zenoh router listening on {endpoint}");
    let until = Instant::now() + WAIT;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(line) if line == expected => return child,
            Ok(_) => {}
            Err(e) => panic!("aic router did not print `{expected}`: {e}"),
        }
    }
}

/// A router session in this process, a plant service and a controller
/// service each in client mode connected only to it: a lockstep run goes
/// through the router and equals the in-process run to the bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_of_a_router_run_lockstep_equal_to_the_in_process_run() {
    let router_endpoint = endpoint(free_port());
    let keys = unique_keys("router-clients");
    let (stop_router, router_stopped) = tokio::sync::oneshot::channel::<()>();
    let router_config = BusConfig {
        listen: vec![router_endpoint.clone()],
        ..BusConfig::default()
    };
    let (listening_tx, listening_rx) = tokio::sync::oneshot::channel();
    let router = tokio::spawn(async move {
        let shutdown = async {
            let _ = router_stopped.await;
        };
        run_router(&router_config, shutdown, |endpoints: &[String]| {
            let _ = listening_tx.send(endpoints.to_vec());
        })
        .await
    });
    let listening = timeout(WAIT, listening_rx).await.unwrap().unwrap();
    assert_eq!(listening, std::slice::from_ref(&router_endpoint));

    let plant_session = client(&router_endpoint).await;
    let (stop_plant, plant_stopped) = tokio::sync::oneshot::channel::<()>();
    let plant = tokio::spawn(serve_plant(
        plant_session,
        keys.clone(),
        "p1".into(),
        PlantOptions::default(),
        Default::default(),
        async {
            let _ = plant_stopped.await;
        },
    ));
    let session = client(&router_endpoint).await;
    let (controller, alive) = controller_with_plant(session.clone(), &keys).await;
    assert_eq!(alive, ["p1"]);
    // A client has its router and no peer: every frame goes through the router.
    assert_eq!(session.info().routers_zid().await.count(), 1);
    assert_eq!(session.info().peers_zid().await.count(), 0);

    for scenario in ["simo", "mimo", "vsm"] {
        run_equal_to_in_process(&controller, scenario, 3).await;
    }

    stop_plant.send(()).unwrap();
    timeout(WAIT, plant).await.unwrap().unwrap().unwrap();
    stop_router.send(()).unwrap();
    timeout(WAIT, router).await.unwrap().unwrap().unwrap();
}

/// The router (`aic router`) starts after the plant (`aic plant --mode
/// client`), which waits for it; a run goes through; the router is killed
/// in the middle of a second run, which fails instead of hanging; a new
/// router on the same endpoint, and both services are back on their own:
/// a new run goes through and equals the in-process run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn services_reconnect_when_their_router_comes_back() {
    let router_endpoint = endpoint(free_port());
    let keys = unique_keys("router-back");
    let _plant = Service(
        Command::new(AIC)
            .args(["plant", "--mode", "client", "--connect", &router_endpoint])
            .args(["--id", "p1", "--prefix", keys.prefix()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start aic plant"),
    );
    std::thread::sleep(Duration::from_millis(300));
    let mut router = router_process(&router_endpoint);
    let session = client(&router_endpoint).await;
    let (controller, _) = controller_with_plant(session, &keys).await;
    run_equal_to_in_process(&controller, "simo", 1).await;

    let mut long = RunSpec::new("simo", 1.0, 1.0, 0);
    long.duration = Some(600.0);
    let handle = start(&controller, long).await;
    wait_for_steps(&handle, 200).await;
    router.0.kill().unwrap();
    router.0.wait().unwrap();
    let killed = Instant::now();
    let report = timeout(WAIT, handle.wait())
        .await
        .expect("the run ended within a minute of its router");
    assert_eq!(report.outcome, Outcome::Failed, "{:?}", report.reason);
    // A client is not told that the plant's token went with its router:
    // the controller's watchdog on silent sensors ends the run.
    let reason = report.reason.as_deref().unwrap_or("");
    assert!(reason.contains("no sensor frame"), "{reason}");
    eprintln!(
        "run failed {:?} after the router was killed",
        killed.elapsed()
    );

    // The services have been redialling for 10 s: 2 s apart by now, their longest.
    let restart = Instant::now();
    let _router = router_process(&router_endpoint);
    let up = restart.elapsed();
    let alive = timeout(WAIT, controller.wait_for_plant(WAIT))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(alive, ["p1"], "the plant did not come back within a minute");
    eprintln!(
        "plant alive again {:?} after the router was restarted (its start took {up:?})",
        restart.elapsed()
    );
    run_equal_to_in_process(&controller, "mimo", 2).await;
}

/// Runs `aic ARGS` to its end (at most a minute); its status and stderr.
fn run_aic(args: &[&str]) -> (std::process::ExitStatus, String) {
    let mut child = Service(
        Command::new(AIC)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let (status, _, err) = child.wait_output(WAIT, &format!("aic {args:?}"));
    (status, err)
}

#[test]
fn a_wrong_mode_or_endpoint_is_refused_naming_its_flag() {
    let port = free_port().to_string();
    let cases: [(&[&str], &str, &str); 8] = [
        (&["plant", "--mode", "server"], "--mode", "possible values"),
        (&["plant", "--mode", "client"], "--connect", "router"),
        (
            &[
                "controller",
                "--mode",
                "client",
                "--connect",
                "tcp/localhost",
            ],
            "--connect",
            "HOST:PORT",
        ),
        (
            &["plant", "--connect", "quic/127.0.0.1:7447"],
            "--connect",
            "tcp and udp",
        ),
        (
            &["up", "--listen", "127.0.0.1:7447"],
            "--listen",
            "PROTOCOL/",
        ),
        (&["router"], "--listen", "required"),
        (
            &["router", "--listen", "tcp/127.0.0.1"],
            "--listen",
            "HOST:PORT",
        ),
        // Not on this host: zenoh cannot bind it.
        (
            &["router", "--listen", &format!("tcp/192.0.2.1:{port}")],
            "--listen",
            "192.0.2.1",
        ),
    ];
    for (args, flag, why) in cases {
        let (status, stderr) = run_aic(args);
        assert!(!status.success(), "aic {args:?} succeeded");
        assert!(
            stderr.contains(flag) && stderr.contains(why),
            "aic {args:?}: expected {flag} and `{why}` in:\n{stderr}"
        );
    }
}

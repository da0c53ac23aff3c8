//! The REST API end to end: `aic up` as a process on loopback, runs posted
//! over HTTP, polled to their end, their recordings downloaded and verified
//! with `rerun rrd verify`; a long run stopped half way; the service killed
//! mid-run and restarted, and every run still listed (the killed one failed,
//! with its reason).

use crate::support;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use support::{http, http_json, rrd_verify, unique_prefix, Service};

const AIC: &str = env!("CARGO_BIN_EXE_aic");

/// Starts `aic up` on a free port and returns it with its address.
fn start_up(runs: &Path, prefix: &str) -> (Service, String) {
    let mut child = Command::new(AIC)
        .args([
            "up",
            "--http",
            "127.0.0.1:0",
            "--prefix",
            prefix,
            "--runs-dir",
        ])
        .arg(runs)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting aic up");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(addr) = line.strip_prefix("listening on http://") {
                let _ = tx.send(addr.trim().to_string());
            }
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("aic up prints its address");
    let service = Service(child);
    // The plant service is in the same process: wait until it is seen alive.
    wait_for(Duration::from_secs(30), || {
        http_json(&addr, "GET", "/healthz", None).0 == 200
    });
    (service, addr)
}

fn wait_for(within: Duration, mut ok: impl FnMut() -> bool) {
    let until = Instant::now() + within;
    while !ok() {
        assert!(Instant::now() < until, "timed out");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn wait_state(addr: &str, id: &str, pred: impl Fn(&Value) -> bool) -> Value {
    let until = Instant::now() + Duration::from_secs(120);
    loop {
        let (status, run) = http_json(addr, "GET", &format!("/runs/{id}"), None);
        assert_eq!(status, 200, "{run}");
        if pred(&run) {
            return run;
        }
        assert!(Instant::now() < until, "run {id} stuck: {run}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn post_run(addr: &str, spec: &str) -> String {
    let (status, created) = http_json(addr, "POST", "/runs", Some(spec));
    assert_eq!(status, 201, "{created}");
    created["id"].as_str().unwrap().to_string()
}

fn download(addr: &str, id: &str, dir: &Path) -> std::path::PathBuf {
    let (status, bytes) = http(addr, "GET", &format!("/runs/{id}/recording"), None);
    assert_eq!(status, 200);
    let path = dir.join(format!("{id}.rrd"));
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn runs_over_rest_survive_a_restart() {
    let prefix = unique_prefix("e2e");
    let root = std::env::temp_dir().join(format!("aic-api-{prefix}"));
    let runs = root.join("runs");
    let downloads = root.join("downloads");
    std::fs::create_dir_all(&downloads).unwrap();

    let (service, addr) = start_up(&runs, &prefix);
    let finished = post_run(
        &addr,
        r#"{"scenario": "simo", "gamma_s": 0.8, "gamma_c": 0.7, "seed": 1, "duration": 3}"#,
    );
    let run = wait_state(&addr, &finished, |r| {
        r["state"] != "running" && r["state"] != "queued"
    });
    assert_eq!(run["state"], "finished", "{run}");
    rrd_verify(&download(&addr, &finished, &downloads));

    let stopped = post_run(&addr, r#"{"scenario": "mimo", "duration": 600}"#);
    wait_state(&addr, &stopped, |r| r["steps"].as_u64().unwrap_or(0) > 1000);
    let (status, body) = http_json(&addr, "POST", &format!("/runs/{stopped}/stop"), None);
    assert_eq!(status, 202, "{body}");
    let run = wait_state(&addr, &stopped, |r| r["state"] != "running");
    assert_eq!(run["state"], "stopped", "{run}");
    rrd_verify(&download(&addr, &stopped, &downloads));

    // Killed mid-run: no chance to write anything more.
    let killed = post_run(&addr, r#"{"scenario": "vsm", "duration": 600}"#);
    wait_state(&addr, &killed, |r| r["steps"].as_u64().unwrap_or(0) > 2000);
    drop(service);

    let (_service, addr) = start_up(&runs, &prefix);
    let (status, list) = http_json(&addr, "GET", "/runs", None);
    assert_eq!(status, 200);
    assert_eq!(list["total"], 3, "{list}");
    let ids: Vec<&str> = list["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        ids,
        [killed.as_str(), stopped.as_str(), finished.as_str()],
        "newest first"
    );
    let states: Vec<&str> = list["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["state"].as_str().unwrap())
        .collect();
    assert_eq!(states, ["failed", "stopped", "finished"]);
    let reason = list["runs"][0]["reason"].as_str().unwrap();
    assert!(
        reason.contains("service stopped while the run was running"),
        "{reason}"
    );
    // Earlier recordings are still served, byte for byte.
    let again = download(&addr, &finished, &root);
    assert_eq!(
        std::fs::read(&again).unwrap(),
        std::fs::read(downloads.join(format!("{finished}.rrd"))).unwrap()
    );
    // A new run gets a fresh id.
    let next = post_run(&addr, r#"{"scenario": "simo", "duration": 0.5}"#);
    assert!(![&finished, &stopped, &killed].contains(&&next), "{next}");
    std::fs::remove_dir_all(&root).ok();
}

//! The REST API end to end: `aic up` as a process on loopback, runs posted
//! over HTTP, polled to their end, their recordings downloaded and verified
//! with `rerun rrd verify`; a long run stopped half way; the service killed
//! mid-run and restarted, and every run still listed (the killed one failed,
//! with its reason).

use crate::support;

use std::path::Path;
use std::time::Duration;

use serde_json::Value;
use support::{http, http_json, post_run, rrd_verify, start_up, unique_prefix, wait_until};

fn wait_state(addr: &str, id: &str, pred: impl Fn(&Value) -> bool) -> Value {
    wait_until(addr, &format!("/runs/{id}"), Duration::from_secs(120), pred)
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

fn wait_sweep(addr: &str, path: &str, pred: impl Fn(&Value) -> bool) -> Value {
    wait_until(addr, path, Duration::from_secs(300), pred)
}

/// `aic up` killed in the middle of a sweep and started again on the same
/// runs folder: the sweep resumes, keeps the runs that had ended, runs the
/// others (the one in flight with its lost attempt kept) and ends equal to
/// the undisturbed runs in process.
#[test]
fn a_sweep_cut_short_by_a_restart_resumes() {
    use aic_cosim::scenario::RunSpec;
    use aic_cosim::sim::simulate;

    let prefix = unique_prefix("e2e-resume");
    let root = std::env::temp_dir().join(format!("aic-api-{prefix}"));
    let runs = root.join("runs");
    let (service, addr) = start_up(&runs, &prefix);
    let spec = r#"{"scenarios": ["simo", "mimo"], "pairs": [[0.8, 0.7]], "reps": 3,
                   "duration": 3, "max_concurrent": 1}"#;
    let (status, created) = http_json(&addr, "POST", "/sweeps", Some(spec));
    assert_eq!(status, 201, "{created}");
    let path = format!("/sweeps/{}", created["id"].as_str().unwrap());
    wait_sweep(&addr, &path, |s| {
        s["done"].as_u64().unwrap_or(0) >= 2
            && s["runs"]
                .as_array()
                .unwrap()
                .iter()
                .any(|r| r["state"] == "running")
    });
    // Killed: no chance to write anything more. What it left on disk is
    // what the restart finds.
    drop(service);
    let id = created["id"].as_str().unwrap();
    let on_disk = runs.join("sweeps").join(id).join("sweep.json");
    let before: Value = serde_json::from_slice(&std::fs::read(on_disk).unwrap()).unwrap();
    let in_flight: Vec<String> = before["runs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["state"] == "running")
        .map(|r| r["id"].as_str().unwrap().to_string())
        .collect();

    let (_service, addr) = start_up(&runs, &prefix);
    let after = wait_sweep(&addr, &path, |s| s["state"] != "running");
    assert_eq!(after["state"], "finished", "{after}");
    assert_eq!(after["resumes"], 1, "{after}");
    assert_eq!((&after["done"], &after["failed"]), (&6.into(), &0.into()));
    let after_runs = after["runs"].as_array().unwrap();
    for (old, new) in before["runs"].as_array().unwrap().iter().zip(after_runs) {
        if old["state"] == "finished" {
            assert_eq!(old, new, "an ended run is kept as it was");
        }
    }
    for r in after_runs {
        let mut spec = RunSpec::new(
            r["scenario"].as_str().unwrap(),
            r["gamma_s"].as_f64().unwrap(),
            r["gamma_c"].as_f64().unwrap(),
            r["seed"].as_u64().unwrap(),
        );
        spec.duration = Some(3.0);
        let reference = simulate(&spec.resolve().unwrap()).unwrap();
        assert_eq!(
            r["metrics"],
            serde_json::to_value(reference.metrics).unwrap(),
            "{r}"
        );
        let (status, run) = http_json(
            &addr,
            "GET",
            &format!("/runs/{}", r["id"].as_str().unwrap()),
            None,
        );
        assert_eq!(status, 200, "{run}");
        assert_eq!(
            run["outcome"]["digest"],
            reference.trajectory.digest(),
            "{r}"
        );
    }
    // The run that was in flight: its lost try, then the one that finished.
    let resumed: Vec<&Value> = after_runs
        .iter()
        .filter(|r| r["attempts"].as_array().is_some_and(|a| a.len() == 2))
        .collect();
    assert_eq!(resumed.len(), in_flight.len(), "{after}");
    for r in resumed {
        let attempts = r["attempts"].as_array().unwrap();
        assert!(
            in_flight.iter().any(|id| attempts[0]["run"] == id.as_str()),
            "{r}"
        );
        assert_eq!(attempts[0]["outcome"], "failed", "{r}");
        assert_eq!(attempts[1]["outcome"], "finished", "{r}");
        assert_eq!(attempts[1]["run"], r["id"], "{r}");
    }
    std::fs::remove_dir_all(&root).ok();
}

/// The API beside a batch of lockstep runs in one process answers at once:
/// a batch's rounds, once a controller in the same process answers inside
/// the plant's put, go on a blocking thread, not a runtime worker (whose
/// long polls kept the runtime from its sockets: with eight runs the health
/// check took 0.25–0.4 s, and schemathesis's requests timed out on CI).
#[test]
fn the_api_answers_at_once_while_runs_step_in_the_same_process() {
    let _calm = support::heavy_blocking();
    let prefix = unique_prefix("busy");
    let runs = std::env::temp_dir().join(format!("aic-api-{prefix}"));
    let (_service, addr) = start_up(&runs, &prefix);
    let ids: Vec<String> = (1..=8)
        .map(|seed| {
            post_run(
                &addr,
                &format!(r#"{{"scenario": "mimo", "seed": {seed}, "duration": 600}}"#),
            )
        })
        .collect();
    for id in &ids {
        wait_state(&addr, id, |r| r["steps"].as_u64().unwrap_or(0) > 500);
    }
    let mut slowest = Duration::ZERO;
    for _ in 0..40 {
        let asked = std::time::Instant::now();
        let (status, _) = http(&addr, "GET", "/healthz", None);
        assert_eq!(status, 200);
        slowest = slowest.max(asked.elapsed());
        std::thread::sleep(Duration::from_millis(25));
    }
    // Still stepping: the figure is of a busy service.
    for id in &ids {
        let (_, run) = http_json(&addr, "GET", &format!("/runs/{id}"), None);
        assert_eq!(run["state"], "running", "{run}");
    }
    assert!(
        slowest < Duration::from_millis(250),
        "the slowest of 40 health checks took {slowest:?} while 8 runs stepped"
    );
    std::fs::remove_dir_all(&runs).ok();
}

/// Off loopback, `aic up` without tokens refuses to start, saying what to
/// add; with a tokens file it serves, and a request without the token is 401.
#[test]
fn an_api_off_loopback_needs_tokens_or_insecure() {
    let prefix = unique_prefix("open");
    let runs = std::env::temp_dir().join(format!("aic-api-{prefix}"));
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_aic"))
        .args([
            "up",
            "--http",
            "0.0.0.0:0",
            "--prefix",
            &prefix,
            "--runs-dir",
        ])
        .arg(&runs)
        .output()
        .expect("running aic up");
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{stderr}");
    assert!(
        stderr.contains("would answer anyone")
            && stderr.contains("--tokens FILE")
            && stderr.contains("--insecure"),
        "{stderr}"
    );
    assert!(!runs.exists(), "nothing started: no runs folder");

    let token = "operate-token-for-the-e2e-test-0123";
    std::fs::create_dir_all(&runs).unwrap();
    let tokens = runs.join("tokens");
    std::fs::write(&tokens, format!("operate {token}\n")).unwrap();
    let (_service, addr) = support::start_up_with(
        &runs.join("runs"),
        &prefix,
        &["--tokens", tokens.to_str().unwrap()],
    );
    let (status, body) = http_json(&addr, "GET", "/runs", None);
    assert_eq!(status, 401, "{body}");
    assert_eq!(body["error"], "unauthorized");
    std::fs::remove_dir_all(&runs).ok();
}

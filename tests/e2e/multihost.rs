//! Several hosts on one machine: each service in its own network namespace
//! (its own interfaces, addresses and loopback), the namespaces joined by a
//! bridge in a fifth one, as hosts on a lab switch. A zenoh router
//! (`aic router`) on one host, two plant services (`aic plant --mode
//! client`) on two others, the controller with its REST API (`aic controller
//! --mode client --http`) on a fourth; every service connects to the router
//! and to nothing else. This process is the user's workstation on the same
//! switch: it starts the paper's sweep over REST (two seeds a cell: 20 runs,
//! so that CI's cold run keeps its time), kills every process of one plant
//! host mid-sweep, and checks that the sweep still ends with all 20 runs, each
//! equal to the in-process run to the bit, the table equal to `aic table
//! --reps 2`, and the lost runs' attempts kept.
//!
//! The namespaces and everything in them go when the test ends, however it
//! ends. Where namespaces cannot be made (not root, no `ip`), the test says
//! why on stderr and is skipped, unless `AIC_REQUIRE_NETNS` is set: `.ci/run`
//! sets it where it could make a namespace itself, and says so, or why not.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use aic_cosim::scenario::RunSpec;
use aic_cosim::sim::simulate;
use aic_cosim::table::run_table;

use crate::support::{self, http_json, unique_prefix, Service};

const AIC: &str = env!("CARGO_BIN_EXE_aic");

/// The hosts of the lab, by the last byte of their address.
const ROUTER: (&str, u8) = ("router", 1);
const PLANT_A: (&str, u8) = ("plant-a", 2);
const PLANT_B: (&str, u8) = ("plant-b", 3);
const CONTROLLER: (&str, u8) = ("ctl", 4);
const HOSTS: [(&str, u8); 4] = [ROUTER, PLANT_A, PLANT_B, CONTROLLER];
/// This process's address on the switch.
const WORKSTATION: u8 = 254;

const ZENOH_PORT: u16 = 7447;
const HTTP_PORT: u16 = 8080;

/// `ip ARGS`; its stderr when it fails.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("running `ip`: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}`: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn must(result: Result<(), String>) {
    if let Err(e) = result {
        panic!("setting up the lab network: {e}");
    }
}

/// The namespaces, the processes started in them and their logs. Dropping
/// it kills every process in every namespace and deletes the namespaces
/// (which takes their veth pairs and the bridge with them).
struct Lab {
    tag: String,
    subnet: String,
    namespaces: Vec<String>,
    dir: PathBuf,
    services: Vec<(String, Service)>,
}

impl Lab {
    /// The switch, the four hosts and the workstation's link. `Err`: why
    /// namespaces cannot be made here.
    fn new() -> Result<Lab, String> {
        // Short: interface names have at most 15 bytes.
        let tag = format!("aic{}", std::process::id() % 100_000);
        // In 198.18.0.0/15, set aside for benchmarking networks: no real one here.
        let subnet = format!("198.18.{}", std::process::id() % 250 + 1);
        let dir = std::env::temp_dir().join(unique_prefix("multihost"));
        std::fs::create_dir_all(&dir).unwrap();
        let switch = format!("{tag}-switch");
        // A lab left by a killed test process of the same tag is gone first.
        for host in HOSTS.iter().map(|(host, _)| host).chain(&["switch"]) {
            let stale = format!("{tag}-{host}");
            if Path::new("/run/netns").join(&stale).exists() {
                kill_namespace(&stale);
                let _ = ip(&["netns", "del", &stale]);
            }
        }
        ip(&["netns", "add", &switch])?;
        let mut lab = Lab {
            tag,
            subnet,
            namespaces: vec![switch.clone()],
            dir,
            services: Vec::new(),
        };
        must(ip(&["-n", &switch, "link", "add", "br0", "type", "bridge"]));
        must(ip(&["-n", &switch, "link", "set", "br0", "up"]));
        for (i, (host, last)) in HOSTS.into_iter().enumerate() {
            let ns = lab.ns(host);
            must(ip(&["netns", "add", &ns]));
            lab.namespaces.push(ns.clone());
            let (host_end, switch_end) = (format!("{}h{i}", lab.tag), format!("{}s{i}", lab.tag));
            lab.cable(&host_end, &switch_end, &switch);
            must(ip(&[
                "link", "set", &host_end, "netns", &ns, "name", "eth0",
            ]));
            let addr = format!("{}.{last}/24", lab.subnet);
            must(ip(&["-n", &ns, "addr", "add", &addr, "dev", "eth0"]));
            must(ip(&["-n", &ns, "link", "set", "eth0", "up"]));
            must(ip(&["-n", &ns, "link", "set", "lo", "up"]));
        }
        // The workstation's end stays here; it goes with its peer in the switch.
        let (here, switch_end) = (format!("{}w", lab.tag), format!("{}sw", lab.tag));
        lab.cable(&here, &switch_end, &switch);
        let addr = format!("{}.{WORKSTATION}/24", lab.subnet);
        must(ip(&["addr", "add", &addr, "dev", &here]));
        must(ip(&["link", "set", &here, "up"]));
        Ok(lab)
    }

    /// A veth pair with `switch_end` plugged into the bridge.
    fn cable(&self, host_end: &str, switch_end: &str, switch: &str) {
        must(ip(&[
            "link", "add", host_end, "type", "veth", "peer", "name", switch_end,
        ]));
        must(ip(&["link", "set", switch_end, "netns", switch]));
        must(ip(&[
            "-n", switch, "link", "set", switch_end, "master", "br0",
        ]));
        must(ip(&["-n", switch, "link", "set", switch_end, "up"]));
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.tag)
    }

    fn addr(&self, last: u8) -> String {
        format!("{}.{last}", self.subnet)
    }

    fn router_endpoint(&self) -> String {
        format!("tcp/{}:{ZENOH_PORT}", self.addr(ROUTER.1))
    }

    fn log(&self, host: &str) -> PathBuf {
        self.dir.join(format!("{host}.log"))
    }

    /// `aic ARGS` on `host`, its stderr in the host's log.
    fn start(&mut self, host: &str, args: &[&str]) {
        let log = std::fs::File::create(self.log(host)).unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", &self.ns(host), AIC])
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("starting a service in its namespace");
        self.services.push((host.to_string(), Service(child)));
    }

    /// Waits for `line` in `host`'s log; the whole log when it does not come.
    fn wait_for_line(&self, host: &str, line: &str, deadline: Duration) {
        let until = Instant::now() + deadline;
        loop {
            let log = std::fs::read_to_string(self.log(host)).unwrap_or_default();
            if log.contains(line) {
                return;
            }
            assert!(
                Instant::now() < until,
                "{host} did not log `{line}` within {deadline:?}:\n{log}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Every process in `host`'s namespace, killed at once, as a host whose
    /// services crash together: no process ends cleanly, no liveliness token
    /// is undeclared (the kernel still closes their connections).
    fn kill_host(&self, host: &str) -> usize {
        kill_namespace(&self.ns(host))
    }

    fn logs(&self) -> String {
        HOSTS
            .iter()
            .map(|(host, _)| {
                let log = std::fs::read_to_string(self.log(host)).unwrap_or_default();
                format!("--- {host}\n{log}")
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// SIGKILL to every process in the namespace; how many there were.
fn kill_namespace(ns: &str) -> usize {
    let Ok(out) = Command::new("ip").args(["netns", "pids", ns]).output() else {
        return 0;
    };
    let pids: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .map(str::to_string)
        .collect();
    if !pids.is_empty() {
        let _ = Command::new("kill").arg("-9").args(&pids).status();
    }
    pids.len()
}

impl Drop for Lab {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("multihost: the services' logs:\n{}", self.logs());
        }
        self.services.clear();
        for ns in self.namespaces.iter().rev() {
            kill_namespace(ns);
            let _ = ip(&["netns", "del", ns]);
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// GET `path` until `done` says yes; the last answer.
fn poll(
    api: &str,
    path: &str,
    deadline: Duration,
    what: &str,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let until = Instant::now() + deadline;
    loop {
        let (status, value) = http_json(api, "GET", path, None);
        assert_eq!(status, 200, "GET {path}: {value}");
        if done(&value) {
            return value;
        }
        assert!(
            Instant::now() < until,
            "{what} within {deadline:?}; last: {value}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn plant_load(plants: &serde_json::Value, id: &str) -> Option<u64> {
    plants["plants"]
        .as_array()?
        .iter()
        .find(|p| p["id"] == id)?["load"]["active_runs"]
        .as_u64()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_over_hosts_behind_a_router_survives_losing_a_plant_host() {
    let _calm = support::heavy().await;
    tokio::task::spawn_blocking(sweep_over_hosts).await.unwrap();
}

fn sweep_over_hosts() {
    let mut lab = match Lab::new() {
        Ok(lab) => lab,
        Err(why) if std::env::var_os("AIC_REQUIRE_NETNS").is_some() => {
            panic!("AIC_REQUIRE_NETNS is set, but network namespaces cannot be made: {why}")
        }
        Err(why) => {
            eprintln!("multihost: skipped: network namespaces cannot be made here: {why}");
            return;
        }
    };
    let prefix = unique_prefix("multihost");
    let router = lab.router_endpoint();
    lab.start(ROUTER.0, &["router", "--listen", &router]);
    lab.wait_for_line(
        ROUTER.0,
        &format!("zenoh router listening on {router}"),
        Duration::from_secs(60),
    );
    let client = [
        "--mode",
        "client",
        "--connect",
        &router,
        "--prefix",
        &prefix,
    ];
    for (host, _) in [PLANT_A, PLANT_B] {
        let mut args = vec!["plant", "--id", host, "--capacity", "4"];
        args.extend_from_slice(&client);
        lab.start(host, &args);
    }
    let runs_dir = lab.dir.join("runs");
    let http_addr = format!("{}:{HTTP_PORT}", lab.addr(CONTROLLER.1));
    let runs_dir_arg = runs_dir.display().to_string();
    let mut args = vec!["controller", "--id", "ctl", "--runs-dir", &runs_dir_arg];
    // Off loopback an API needs tokens; this lab is about losing a host,
    // so it is served open (`--insecure`), as a lab behind its own link may be.
    args.extend_from_slice(&["--http", &http_addr, "--insecure"]);
    args.extend_from_slice(&client);
    lab.start(CONTROLLER.0, &args);
    lab.wait_for_line(
        CONTROLLER.0,
        &format!("listening on http://{http_addr}"),
        Duration::from_secs(60),
    );
    let api = http_addr.as_str();
    poll(
        api,
        "/plants",
        Duration::from_secs(60),
        "both plants alive through the router",
        |p| plant_load(p, PLANT_A.0).is_some() && plant_load(p, PLANT_B.0).is_some(),
    );

    let (status, created) = http_json(
        api,
        "POST",
        "/sweeps",
        Some(r#"{"max_concurrent": 8, "reps": 2}"#),
    );
    assert_eq!(status, 201, "{created}");
    assert_eq!(created["total"], 20, "{created}");
    let sweep_path = format!("/sweeps/{}", created["id"].as_str().unwrap());

    // Mid-sweep, with runs going on plant-b: its host goes down.
    let started = Instant::now();
    poll(
        api,
        &sweep_path,
        Duration::from_secs(600),
        "a fifth of the sweep done",
        |s| s["done"].as_u64().is_some_and(|n| n >= 4),
    );
    poll(
        api,
        "/plants",
        Duration::from_secs(120),
        "plant-b has runs",
        |p| plant_load(p, PLANT_B.0).is_some_and(|n| n > 0),
    );
    let before = http_json(api, "GET", &sweep_path, None).1;
    let killed_after = started.elapsed();
    assert!(
        before["done"].as_u64().unwrap() < 20,
        "the sweep ended before plant-b went down: {before}"
    );
    assert!(lab.kill_host(PLANT_B.0) > 0, "no process on plant-b");

    // Meanwhile, the same grid in process.
    let table = run_table(2, 0, 1, &|_, _| {}).unwrap();

    let sweep = poll(
        api,
        &sweep_path,
        Duration::from_secs(1200),
        "the sweep ended",
        |s| s["state"] != "running",
    );
    assert_eq!(sweep["state"], "finished", "{sweep}");
    assert_eq!(sweep["done"], 20, "{sweep}");
    assert_eq!(sweep["failed"], 0, "{}", sweep["runs"]);
    for system in ["simo", "mimo"] {
        assert_eq!(
            sweep["table"][system],
            serde_json::to_value(&table.systems[system]).unwrap(),
            "{system}: the sweep's table is not `aic table`'s"
        );
    }
    // Run for run, to the bit: each run's trajectory digest and metrics.
    let runs = sweep["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 20);
    for r in runs {
        let spec = RunSpec::new(
            r["scenario"].as_str().unwrap(),
            r["gamma_s"].as_f64().unwrap(),
            r["gamma_c"].as_f64().unwrap(),
            r["seed"].as_u64().unwrap(),
        );
        let reference = simulate(&spec.resolve().unwrap()).unwrap();
        let run_path = format!("/runs/{}", r["id"].as_str().unwrap());
        let (status, run) = http_json(api, "GET", &run_path, None);
        assert_eq!(status, 200, "{run}");
        assert_eq!(
            run["outcome"]["digest"],
            reference.trajectory.digest(),
            "{r}"
        );
        assert_eq!(
            run["outcome"]["metrics"],
            serde_json::to_value(reference.metrics).unwrap(),
            "{r}"
        );
        assert_eq!(r["metrics"], run["outcome"]["metrics"], "{r}");
    }
    // The runs plant-b had when it went down were run again on plant-a.
    let rerun: Vec<_> = runs
        .iter()
        .filter(|r| r["attempts"].as_array().is_some_and(|a| a.len() > 1))
        .collect();
    assert!(!rerun.is_empty(), "no run was re-run: {}", sweep["runs"]);
    for r in &rerun {
        let attempts = r["attempts"].as_array().unwrap();
        assert_eq!(attempts[0]["plant"], PLANT_B.0, "{r}");
        assert_eq!(attempts[0]["outcome"], "failed", "{r}");
        let last = attempts.last().unwrap();
        assert_eq!(last["plant"], PLANT_A.0, "{r}");
        assert_eq!(last["outcome"], "finished", "{r}");
    }
    eprintln!(
        "multihost: 20 runs over 2 plant hosts behind a router in {:.0?}; plant-b killed after {:.0?} at {} done; {} runs re-run on plant-a",
        started.elapsed(),
        killed_after,
        before["done"],
        rerun.len()
    );
    assert_lab_gone_after(lab);
}

/// Dropping the lab leaves no namespace of it behind.
fn assert_lab_gone_after(lab: Lab) {
    let namespaces = lab.namespaces.clone();
    drop(lab);
    let out = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let left = String::from_utf8_lossy(&out.stdout);
    for ns in namespaces {
        assert!(
            !left.split_whitespace().any(|n| n == ns),
            "{ns} is still there"
        );
    }
}

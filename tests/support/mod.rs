//! Helpers shared by the end-to-end tests: child processes that die with the
//! test, free ports and unique key prefixes, the pinned Rerun tools, and a
//! minimal HTTP/1.1 client (no second HTTP stack in the build).

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The real Python clients the tests check against, pinned to the Rust crates' versions.
pub const PY_CLIENTS: [&str; 2] = ["rerun-sdk==0.36.3", "eclipse-zenoh==1.10.0"];

/// Kills the process when the test ends, however it ends.
pub struct Service(pub std::process::Child);

impl Drop for Service {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Service {
    /// Waits for the process to exit (failing the test after `deadline`);
    /// its status, stdout and stderr (empty for a stream not piped).
    pub fn wait_output(
        &mut self,
        deadline: Duration,
        what: &str,
    ) -> (std::process::ExitStatus, String, String) {
        let started = std::time::Instant::now();
        loop {
            if let Some(status) = self.0.try_wait().unwrap() {
                let (mut out, mut err) = (String::new(), String::new());
                if let Some(mut s) = self.0.stdout.take() {
                    s.read_to_string(&mut out).unwrap();
                }
                if let Some(mut s) = self.0.stderr.take() {
                    s.read_to_string(&mut err).unwrap();
                }
                return (status, out, err);
            }
            assert!(
                started.elapsed() < deadline,
                "{what} did not exit within {deadline:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A key prefix no other test (or test run) uses.
pub fn unique_prefix(test: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    format!("t{}-{test}-{nanos}", std::process::id())
}

/// Two sessions on loopback, multicast scouting off: the first listens on a
/// free port, the second is connected to it.
pub async fn session_pair() -> (zenoh::Session, zenoh::Session) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let listening = aic_cosim::bus::BusConfig::loopback(Some(endpoint.clone()), None)
        .open()
        .await
        .unwrap();
    let connected = aic_cosim::bus::BusConfig::loopback(None, Some(endpoint))
        .open()
        .await
        .unwrap();
    (listening, connected)
}

pub fn unique_keys(test: &str) -> aic_cosim::bus::KeySpace {
    aic_cosim::bus::KeySpace::new(&unique_prefix(test)).unwrap()
}

/// The virtualenv with the [`PY_CLIENTS`] and the Python kit (the
/// `aic_plant` package of `services/python`): `$AIC_PY_VENV`, else
/// `target/py-venv`, created with pip when missing or broken (`.ci/run`
/// creates it up front). The kit is reinstalled from the working tree once
/// per test process, so the tests use the kit as it is now, not as it was
/// when the venv was made.
pub fn venv() -> &'static Path {
    static VENV: OnceLock<PathBuf> = OnceLock::new();
    VENV.get_or_init(|| {
        let dir = std::env::var_os("AIC_PY_VENV")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target/py-venv"));
        let runs = Command::new(dir.join("bin/rerun"))
            .arg("--version")
            .env("RERUN_ANALYTICS", "0")
            .output()
            .is_ok_and(|o| o.status.success())
            && Command::new(dir.join("bin/python"))
                .args(["-c", "import zenoh"])
                .output()
                .is_ok_and(|o| o.status.success());
        if !runs {
            // Moved or half installed: make it anew.
            let _ = std::fs::remove_dir_all(&dir);
            let ok = Command::new("python3")
                .args(["-m", "venv"])
                .arg(&dir)
                .status()
                .is_ok_and(|s| s.success())
                && Command::new(dir.join("bin/pip"))
                    .args(["install", "-q"])
                    .args(PY_CLIENTS)
                    .status()
                    .is_ok_and(|s| s.success());
            assert!(
                ok,
                "could not install {1} into {0}: these tests need them (python3 -m venv {0} && {0}/bin/pip install {1})",
                dir.display(),
                PY_CLIENTS.join(" ")
            );
        }
        // Its dependency (eclipse-zenoh) is one of the PY_CLIENTS: only the kit.
        let kit = Path::new(env!("CARGO_MANIFEST_DIR")).join("services/python");
        let installed = Command::new(dir.join("bin/pip"))
            .args(["install", "-q", "--no-deps", "--force-reinstall"])
            .arg(&kit)
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            installed,
            "could not install the Python kit into {0}: these tests need it ({0}/bin/pip install {1})",
            dir.display(),
            kit.display()
        );
        dir
    })
}

/// `rerun rrd verify PATH` must pass.
pub fn rrd_verify(path: &Path) {
    let out = Command::new(venv().join("bin/rerun"))
        .args(["rrd", "verify"])
        .arg(path)
        .env("RERUN_ANALYTICS", "0")
        .output()
        .expect("running rerun rrd verify");
    assert!(
        out.status.success(),
        "rerun rrd verify {} failed:\n{}\n{}",
        path.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs `tests/support/read_rrd.py MODE PATH` and parses its JSON.
pub fn read_back(mode: &str, path: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/read_rrd.py");
    let out = Command::new(venv().join("bin/python"))
        .arg(script)
        .arg(mode)
        .arg(path)
        .env("RERUN_ANALYTICS", "0")
        .output()
        .expect("running the reader");
    assert!(
        out.status.success(),
        "reading {} failed: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the reader prints JSON")
}

/// One HTTP/1.1 exchange with `Connection: close`; returns status and body.
pub fn http(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, Vec<u8>) {
    let mut stream = std::net::TcpStream::connect(addr).expect("connecting to the API");
    stream
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let body = body.unwrap_or("");
    write!(
        stream,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut raw = Vec::new();
    stream.read_to_end(&mut raw).expect("reading the response");
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a response head");
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut payload = raw[split + 4..].to_vec();
    let status: u16 = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("a status code");
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        payload = dechunk(&payload);
    }
    (status, payload)
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line_end = data.windows(2).position(|w| w == b"\r\n").unwrap();
        let size =
            usize::from_str_radix(std::str::from_utf8(&data[..line_end]).unwrap().trim(), 16)
                .unwrap();
        data = &data[line_end + 2..];
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&data[..size]);
        data = &data[size + 2..];
    }
}

pub fn http_json(
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
) -> (u16, serde_json::Value) {
    let (status, bytes) = http(addr, method, path, body);
    let value = serde_json::from_slice(&bytes).unwrap_or_else(|e| {
        panic!(
            "{method} {path}: not JSON ({e}): {}",
            String::from_utf8_lossy(&bytes)
        )
    });
    (status, value)
}

/// A controller service on `session` (no run files), once a plant is alive
/// on its prefix; also the plants it found.
pub async fn controller_with_plant(
    session: zenoh::Session,
    keys: &aic_cosim::bus::KeySpace,
) -> (
    std::sync::Arc<aic_cosim::bus::controller::ControllerService>,
    Vec<String>,
) {
    let wait = Duration::from_secs(60);
    let controller = tokio::time::timeout(
        wait,
        aic_cosim::bus::controller::ControllerService::start(
            session,
            keys.clone(),
            "c1".into(),
            vec![],
            1,
        ),
    )
    .await
    .expect("the controller started within a minute")
    .unwrap();
    let alive = tokio::time::timeout(wait, controller.wait_for_plant(wait))
        .await
        .expect("the plant query answered within a minute")
        .unwrap();
    assert!(!alive.is_empty(), "no plant came up on {}", keys.prefix());
    (controller, alive)
}

/// A plant service (the built-in models, default options) on a session of
/// its own and a controller service connected to it; the plant stops when
/// the sender is dropped or sent to.
pub async fn plant_and_controller(
    keys: &aic_cosim::bus::KeySpace,
) -> (
    std::sync::Arc<aic_cosim::bus::controller::ControllerService>,
    tokio::sync::oneshot::Sender<()>,
) {
    let (plant_session, session) = session_pair().await;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(aic_cosim::bus::plant::serve_plant(
        plant_session,
        keys.clone(),
        "p1".into(),
        aic_cosim::bus::plant::PlantOptions::default(),
        Default::default(),
        async {
            let _ = stop_rx.await;
        },
    ));
    let (controller, _) = controller_with_plant(session, keys).await;
    (controller, stop_tx)
}

/// Starts `spec` on `controller` (at most a minute to be accepted).
pub async fn start(
    controller: &std::sync::Arc<aic_cosim::bus::controller::ControllerService>,
    spec: aic_cosim::scenario::RunSpec,
) -> aic_cosim::bus::controller::RunHandle {
    tokio::time::timeout(Duration::from_secs(60), controller.start_run(spec, None))
        .await
        .expect("the run started within a minute")
        .unwrap()
}

/// Asks the plant to stop a run and waits (at most a minute) for its report.
pub async fn stop_and_wait(
    controller: &std::sync::Arc<aic_cosim::bus::controller::ControllerService>,
    handle: aic_cosim::bus::controller::RunHandle,
) -> aic_cosim::run::RunReport {
    let wait = Duration::from_secs(60);
    tokio::time::timeout(wait, controller.stop_run(&handle.run))
        .await
        .expect("the stop went out within a minute")
        .unwrap();
    tokio::time::timeout(wait, handle.wait())
        .await
        .expect("the stopped run ended within a minute")
}

/// Waits (at most a minute) until a run has made `steps` steps.
pub async fn wait_for_steps(handle: &aic_cosim::bus::controller::RunHandle, steps: u64) {
    use aic_cosim::bus::controller::RunProgress;
    tokio::time::timeout(Duration::from_secs(60), async {
        while !matches!(handle.progress(), RunProgress::Running { steps: s, .. } if s >= steps) {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await
    .unwrap_or_else(|_| {
        panic!(
            "run `{}` did not reach {steps} steps within a minute",
            handle.run
        )
    });
}

/// Tests whose figures depend on a calm machine (real-time deadlines, paced
/// round trips, a 50-run lockstep sweep with its command timeout) hold this
/// for their whole length, so that no two of them load the machine at once
/// now that every end-to-end test shares one binary.
pub async fn heavy() -> tokio::sync::MutexGuard<'static, ()> {
    HEAVY.lock().await
}

/// [`heavy`] for a test without a runtime.
pub fn heavy_blocking() -> tokio::sync::MutexGuard<'static, ()> {
    HEAVY.blocking_lock()
}

static HEAVY: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// Starts `aic up` on a free port and returns it with its address.
pub fn start_up(runs: &Path, prefix: &str) -> (Service, String) {
    start_up_with(runs, prefix, &[])
}

/// [`start_up`] with more of `aic up`'s flags (`--listen`, `--models`, …).
pub fn start_up_with(runs: &Path, prefix: &str, flags: &[&str]) -> (Service, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_aic"))
        .args([
            "up",
            "--http",
            "127.0.0.1:0",
            "--prefix",
            prefix,
            "--runs-dir",
        ])
        .arg(runs)
        .args(flags)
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

pub fn wait_for(within: Duration, mut ok: impl FnMut() -> bool) {
    let until = Instant::now() + within;
    while !ok() {
        assert!(Instant::now() < until, "timed out");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// GET `path` until `pred` holds (failing after `within`); the last answer.
pub fn wait_until(
    addr: &str,
    path: &str,
    within: Duration,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let until = Instant::now() + within;
    loop {
        let (status, value) = http_json(addr, "GET", path, None);
        assert_eq!(status, 200, "{value}");
        if pred(&value) {
            return value;
        }
        assert!(Instant::now() < until, "{path} stuck: {value}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// POST /runs with `spec` (it must be created); the run's id.
pub fn post_run(addr: &str, spec: &str) -> String {
    let (status, created) = http_json(addr, "POST", "/runs", Some(spec));
    assert_eq!(status, 201, "{created}");
    created["id"].as_str().unwrap().to_string()
}

/// Starts a Python plant script of `tests/support` against `endpoint` with
/// `flags`, and waits (a minute at most) for its "ready" line.
pub fn start_python_script(script: &str, endpoint: &str, prefix: &str, flags: &[&str]) -> Service {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/support")
        .join(script);
    let mut child = Command::new(venv().join("bin/python"))
        // No __pycache__ next to the kit in the source tree.
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .arg(&script)
        .args(["--connect", endpoint, "--prefix", prefix])
        .args(flags)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting the Python plant");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the Python plant did not start within a minute");
    assert_eq!(line.trim(), "ready", "{} said {line:?}", script.display());
    Service(child)
}

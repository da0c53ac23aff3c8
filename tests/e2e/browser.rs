//! The web page and the hosted Rerun viewer in a real browser: headless
//! Chromium (driven by `tests/support/browser.js` through playwright-core)
//! against `aic up` opens `/`, starts a SIMO run from the form, sees it
//! reach `finished` on the page, opens the viewer from the run's link and
//! checks that it loaded the whole recording and drew it, then watches a
//! real-time run live and stops it from the page. The script's report is
//! printed.
//!
//! It needs node, Chromium and playwright-core (`AIC_NODE_MODULES`, the
//! `node_modules` folder holding it); `.ci/run` installs them and sets
//! `AIC_REQUIRE_BROWSER=1`, so that in CI it runs rather than skips.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use support::{start_up, unique_prefix};

/// Where playwright-core is, or why the test cannot run here.
fn browser_tools() -> Result<(PathBuf, PathBuf), String> {
    let modules = std::env::var_os("AIC_NODE_MODULES")
        .map(PathBuf::from)
        .ok_or("AIC_NODE_MODULES is not set")?;
    if !modules.join("playwright-core").is_dir() {
        return Err(format!("no playwright-core in {}", modules.display()));
    }
    let chromium = PathBuf::from(std::env::var("CHROMIUM").unwrap_or("/usr/bin/chromium".into()));
    if !chromium.exists() {
        return Err(format!("no Chromium at {}", chromium.display()));
    }
    match Command::new("node").arg("--version").output() {
        Ok(o) if o.status.success() => Ok((modules, chromium)),
        _ => Err("no node on PATH".into()),
    }
}

#[test]
fn the_page_starts_a_run_and_the_hosted_viewer_shows_it_finished_and_live() {
    let (modules, chromium) = match browser_tools() {
        Ok(tools) => tools,
        Err(why) if std::env::var_os("AIC_REQUIRE_BROWSER").is_none() => {
            eprintln!("skipped: {why}");
            return;
        }
        Err(why) => panic!("AIC_REQUIRE_BROWSER is set, but {why}"),
    };
    let _calm = support::heavy_blocking();
    let dir = std::env::temp_dir().join(unique_prefix("browser"));
    let runs = dir.join("runs");
    let shots = dir.join("shots");
    let (_service, addr) = start_up(&runs, &unique_prefix("browser"));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/browser.js");
    let mut child = support::Service(
        Command::new("node")
            .arg(&script)
            .arg(format!("http://{addr}"))
            .arg(&shots)
            .env("NODE_PATH", &modules)
            .env("CHROMIUM", &chromium)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("starting node"),
    );
    let (status, out, err) = child.wait_output(Duration::from_secs(1200), "the browser script");
    eprintln!("{err}");
    assert!(status.success(), "the browser script failed: {err}\n{out}");
    let report: serde_json::Value =
        serde_json::from_str(out.lines().last().unwrap_or_default()).expect("its report");
    println!("{}", serde_json::to_string_pretty(&report).unwrap());
    // What the script checked, seen from here too.
    assert_eq!(report["live_view"]["state_at_screenshot"], "running");
    assert_eq!(report["live_view"]["state_after_stop"], "stopped");
    assert_eq!(report["missing"]["status"], 404);
    for shot in ["page.png", "viewer.png", "viewer-live.png"] {
        assert!(
            shots.join(shot).metadata().is_ok_and(|m| m.len() > 10_000),
            "{shot}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

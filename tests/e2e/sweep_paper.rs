//! The paper's table as one REST request: `POST /sweeps {}` (the default grid:
//! SIMO and MIMO × the five dropout pairs × seeds 0–4) over the bus, through
//! the router, must give the same aggregated numbers as `aic table` (the
//! in-process `run_table`) with the same seeds, to the bit.

use std::time::Duration;

use aic_cosim::api::{app, AppState};
use aic_cosim::bus::{BusConfig, KeySpace};
use aic_cosim::table::run_table;
use aic_cosim::wiring::start_embedded;
use axum::body::Body;
use axum::http::Request;
use tower::ServiceExt;

async fn call(router: &axum::Router, method: &str, uri: &str, body: &str) -> serde_json::Value {
    let request = Request::builder()
        .method(method)
        .uri(uri)
        .header("content-type", "application/json")
        .body(Body::from(body.to_string()))
        .unwrap();
    let response = tokio::time::timeout(Duration::from_secs(30), router.clone().oneshot(request))
        .await
        .unwrap()
        .unwrap();
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    serde_json::from_slice(&bytes).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_paper_table_through_rest_equals_aic_table() {
    let _calm = crate::support::heavy().await;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    let keys = KeySpace::new(&format!("sweep{}-{nanos}", std::process::id())).unwrap();
    let dir = std::env::temp_dir().join(format!("aic-sweep-{}-{nanos}", std::process::id()));
    let embedded = start_embedded(&BusConfig::default(), keys, "p1", "c1", Some(dir.clone()))
        .await
        .unwrap();
    let router = app(AppState::new(&embedded.controller));
    let created = call(&router, "POST", "/sweeps", r#"{"max_concurrent": 4}"#).await;
    assert_eq!(created["total"], 50, "{created}");
    let id = created["id"].as_str().unwrap().to_string();

    // Meanwhile, the table in process.
    let table = tokio::task::spawn_blocking(|| run_table(5, 0, 1, &|_, _| {}))
        .await
        .unwrap()
        .unwrap();

    let sweep = tokio::time::timeout(Duration::from_secs(1800), async {
        loop {
            let s = call(&router, "GET", &format!("/sweeps/{id}"), "").await;
            if s["state"] == "finished" {
                return s;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    })
    .await
    .expect("the sweep finishes");
    assert_eq!(sweep["done"], 50);
    assert_eq!(sweep["failed"], 0, "{}", sweep["runs"]);
    for system in ["simo", "mimo"] {
        assert_eq!(
            sweep["table"][system],
            serde_json::to_value(&table.systems[system]).unwrap(),
            "{system}"
        );
    }
    embedded.shutdown().await.unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

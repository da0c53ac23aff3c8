//! The transport references of `aic bench --bus`: ping-pong over one stream,
//! many streams at once, and one stream paced on a clock, between two sessions
//! on loopback (multicast scouting off, a unique prefix, a deadline on every
//! wait). These check that the references count what they say; how fast the
//! bus is on a machine is the bench's to measure.

use crate::support;

use std::time::{Duration, Instant};

use aic_cosim::bus::bench::{
    concurrent_pingpong_per_s, paced_pingpong, pingpong_per_s, serve_pong,
};
use aic_cosim::bus::KeySpace;
use tokio::time::timeout;
use zenoh::Session;

use support::{session_pair, unique_keys};

const WAIT: Duration = Duration::from_secs(60);

/// A pong server on its own session, and the session that pings it.
async fn sessions(keys: &KeySpace) -> (Session, tokio::sync::oneshot::Sender<()>) {
    let (pong_session, session) = session_pair().await;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(serve_pong(pong_session, keys.clone(), async {
        let _ = stop_rx.await;
    }));
    (session, stop_tx)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_stream_gets_its_own_pongs() {
    let _calm = crate::support::heavy().await;
    let keys = unique_keys("bench-streams");
    let (session, _stop) = sessions(&keys).await;
    let one = timeout(WAIT, pingpong_per_s(&session, &keys, 300))
        .await
        .unwrap()
        .unwrap();
    assert!(one.is_finite() && one > 0.0, "{one}");
    // A stream that got another stream's pong would be left waiting for its
    // own, and the bench would fail on its pong timeout.
    let many = timeout(WAIT, concurrent_pingpong_per_s(&session, &keys, 8, 300))
        .await
        .unwrap()
        .unwrap();
    assert!(many.is_finite() && many > 0.0, "{many}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_paced_pong_after_the_next_tick_is_late() {
    let _calm = crate::support::heavy().await;
    let keys = unique_keys("bench-paced");
    let (session, _stop) = sessions(&keys).await;
    let (session, keys) = (&session, &keys);
    let paced_400 = |period| async move {
        timeout(WAIT, paced_pingpong(session, keys, period, 400))
            .await
            .unwrap()
            .unwrap()
    };
    // No loopback round trip takes less than 5 µs: (nearly) every pong is late,
    // and every late pong is still waited for, not taken for the next one.
    let tight = paced_400(Duration::from_micros(5)).await;
    assert_eq!(tight.round_trips(), 400);
    assert!(tight.late >= 360, "{tight:?}");
    let (p50, p99) = (
        tight.percentile_us(0.5).unwrap(),
        tight.percentile_us(0.99).unwrap(),
    );
    assert!(5.0 < p50 && p50 <= p99, "{tight:?}");

    // At 1 ms most pongs are back in time on any machine that runs the tests,
    // and 400 round trips take at least 0.4 s: the pacing is real.
    let started = Instant::now();
    let relaxed = paced_400(Duration::from_millis(1)).await;
    assert!(started.elapsed() >= Duration::from_millis(400));
    assert!(relaxed.late < 200, "{relaxed:?}");
    assert!(relaxed.percentile_us(0.5).unwrap() < 1000.0, "{relaxed:?}");
    let both = tight.merge(relaxed);
    assert_eq!(both.round_trips(), 800);
    assert!(both.late >= 360, "{both:?}");
}

//! The raw zenoh round trip that bounds a lockstep run: one session puts a
//! ping, another answers with a pong from its receive callback (as the
//! controller answers a sensor frame), the first waits for it on a channel
//! (as the plant waits for a command). `aic bench --bus`
//! measures it beside lockstep runs, in the same process and the same minute.

use std::future::Future;
use std::time::Instant;

use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use super::keys::KeySpace;
use super::session::BusError;

fn ping_key(keys: &KeySpace) -> String {
    format!("{}/bench/ping", keys.prefix())
}

fn pong_key(keys: &KeySpace) -> String {
    format!("{}/bench/pong", keys.prefix())
}

/// Answers every ping with a pong carrying the same bytes, until `shutdown`.
/// It answers inside zenoh's receive callback, as the controller steps.
pub async fn serve_pong(
    session: Session,
    keys: KeySpace,
    shutdown: impl Future<Output = ()>,
) -> Result<(), BusError> {
    let pong = session
        .declare_publisher(pong_key(&keys))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(BusError::zenoh)?;
    let _pings = session
        .declare_subscriber(ping_key(&keys))
        .callback(move |sample| {
            let _ = pong.put(sample.payload().clone()).wait();
        })
        .await
        .map_err(BusError::zenoh)?;
    shutdown.await;
    Ok(())
}

/// Round trips per second over `round_trips` pings of a sensor-frame-sized payload.
/// The first pings warm the route up and are not counted.
pub async fn pingpong_per_s(
    session: &Session,
    keys: &KeySpace,
    round_trips: usize,
) -> Result<f64, BusError> {
    let pongs = session
        .declare_subscriber(pong_key(keys))
        .await
        .map_err(BusError::zenoh)?;
    let ping = session
        .declare_publisher(ping_key(keys))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(BusError::zenoh)?;
    let payload = br#"{"v":1,"run":"bench-1","step":12345,"t":12.345,"x":[0.123456789012345,-0.98765432109876]}"#.to_vec();
    let warmup = 200.min(round_trips);
    let mut started = Instant::now();
    for i in 0..warmup + round_trips {
        if i == warmup {
            started = Instant::now();
        }
        ping.put(payload.clone()).await.map_err(BusError::zenoh)?;
        let wait = tokio::time::timeout(std::time::Duration::from_secs(5), pongs.recv_async());
        wait.await
            .map_err(|_| BusError::Protocol("no pong within 5 s".into()))?
            .map_err(|_| BusError::Protocol("pong subscriber closed".into()))?;
    }
    Ok(round_trips as f64 / started.elapsed().as_secs_f64())
}

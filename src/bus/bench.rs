//! The raw zenoh round trips that bound lockstep and real-time runs: one
//! session puts a ping, another answers with a pong from its receive callback
//! (as the controller answers a sensor frame), the first waits for it on a
//! channel (as the plant waits for a command). `aic bench --bus` measures them
//! beside the runs, in the same process and the same minute: one stream
//! flat out (the lockstep bound), many streams at once (the concurrency
//! bound) and one stream paced on a clock (the real-time bound).
//!
//! [`crate::bench::bus`] measures the runs beside them (`aic bench --bus`).

use std::collections::HashMap;
use std::future::Future;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use super::keys::KeySpace;
use super::plant::{percentile, precise_sleep_until};
use super::session::BusError;

/// How long a round trip may take before the bench gives up on the bus.
const PONG_TIMEOUT: Duration = Duration::from_secs(5);

/// A sensor-frame-sized payload.
const PAYLOAD: &[u8] =
    br#"{"v":1,"run":"bench-1","step":12345,"t":12.345,"x":[0.123456789012345,-0.98765432109876]}"#;

/// `{prefix}/bench/{direction}/`: a stream's key is this and its number.
fn stream_prefix(keys: &KeySpace, direction: &str) -> String {
    format!("{}/bench/{direction}/", keys.prefix())
}

fn ping_key(keys: &KeySpace, stream: usize) -> String {
    format!("{}{stream}", stream_prefix(keys, "ping"))
}

fn pong_key(keys: &KeySpace, stream: usize) -> String {
    format!("{}{stream}", stream_prefix(keys, "pong"))
}

fn no_pong() -> BusError {
    BusError::Protocol(format!("no pong within {PONG_TIMEOUT:?}"))
}

fn pongs_closed() -> BusError {
    BusError::Protocol("pong subscriber closed".into())
}

/// Answers every ping on any stream with a pong carrying the same bytes, until
/// `shutdown`. It answers inside zenoh's receive callback, as the controller
/// steps, through one declared publisher per stream, as the controller has
/// one per run.
pub async fn serve_pong(
    session: Session,
    keys: KeySpace,
    shutdown: impl Future<Output = ()>,
) -> Result<(), BusError> {
    let publishers: Mutex<HashMap<String, Publisher<'static>>> = Mutex::default();
    let pong_session = session.clone();
    let (ping_prefix, pong_prefix) = (stream_prefix(&keys, "ping"), stream_prefix(&keys, "pong"));
    let _pings = session
        .declare_subscriber(format!("{ping_prefix}*"))
        .callback(move |sample| {
            let Some(stream) = sample.key_expr().as_str().strip_prefix(&ping_prefix) else {
                return;
            };
            let mut publishers = crate::observe::lock(&publishers);
            if !publishers.contains_key(stream) {
                match pong_session
                    .declare_publisher(format!("{pong_prefix}{stream}"))
                    .congestion_control(CongestionControl::Block)
                    .wait()
                {
                    Ok(p) => publishers.insert(stream.to_string(), p),
                    Err(e) => {
                        tracing::warn!(error = %e, "declaring a pong publisher");
                        return;
                    }
                };
            }
            let _ = publishers[stream].put(sample.payload().clone()).wait();
        })
        .await?;
    shutdown.await;
    Ok(())
}

/// One ping stream: its publisher and the subscriber its pongs come back on.
struct Pinger {
    ping: Publisher<'static>,
    pongs: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

impl Pinger {
    async fn declare(session: &Session, keys: &KeySpace, stream: usize) -> Result<Self, BusError> {
        let pongs = session.declare_subscriber(pong_key(keys, stream)).await?;
        let ping = session
            .declare_publisher(ping_key(keys, stream))
            .congestion_control(CongestionControl::Block)
            .await?;
        // A ping put before the pong server's subscriber is known here goes
        // nowhere; the pong server learns of `pongs` before the first ping,
        // which follows it on the same link.
        let since = Instant::now();
        while !ping.matching_status().await?.matching() {
            if since.elapsed() > PONG_TIMEOUT {
                return Err(BusError::Protocol(format!(
                    "no pong server on {} within {PONG_TIMEOUT:?}",
                    ping.key_expr()
                )));
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        Ok(Self { ping, pongs })
    }

    async fn round_trip(&self) -> Result<(), BusError> {
        self.ping.put(PAYLOAD).await?;
        tokio::time::timeout(PONG_TIMEOUT, self.pongs.recv_async())
            .await
            .map_err(|_| no_pong())?
            .map_err(|_| pongs_closed())?;
        Ok(())
    }

    /// Round trips before the measured ones: the first pongs pay for
    /// declaring the routes and the pong publisher.
    async fn warm_up(&self, round_trips: usize) -> Result<(), BusError> {
        for _ in 0..round_trips {
            self.round_trip().await?;
        }
        Ok(())
    }
}

/// Round trips per second of one stream over `round_trips` pings.
/// The first pings warm the route up and are not counted.
pub async fn pingpong_per_s(
    session: &Session,
    keys: &KeySpace,
    round_trips: usize,
) -> Result<f64, BusError> {
    concurrent_pingpong_per_s(session, keys, 1, round_trips).await
}

/// Round trips per second summed over `streams` ping streams running at once,
/// each doing `round_trips`: what the transport gives many lockstep runs.
pub async fn concurrent_pingpong_per_s(
    session: &Session,
    keys: &KeySpace,
    streams: usize,
    round_trips: usize,
) -> Result<f64, BusError> {
    let mut pingers = Vec::with_capacity(streams);
    for stream in 0..streams {
        let pinger = Pinger::declare(session, keys, stream).await?;
        pinger.warm_up(200.min(round_trips)).await?;
        pingers.push(pinger);
    }
    let started = Instant::now();
    let tasks: Vec<_> = pingers
        .into_iter()
        .map(|pinger| {
            tokio::spawn(async move {
                for _ in 0..round_trips {
                    pinger.round_trip().await?;
                }
                Ok::<_, BusError>(())
            })
        })
        .collect();
    for task in tasks {
        task.await
            .map_err(|e| BusError::Protocol(format!("a ping stream panicked: {e}")))??;
    }
    Ok((streams * round_trips) as f64 / started.elapsed().as_secs_f64())
}

/// One ping stream paced on the clock, as a real-time run is.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PacedPingPong {
    /// Pongs not back by the next tick: what would be a deadline miss.
    pub late: usize,
    /// Every round trip's time, late ones included, in µs.
    pub latencies_us: Vec<f64>,
}

impl PacedPingPong {
    pub fn round_trips(&self) -> usize {
        self.latencies_us.len()
    }

    /// `p` in [0, 1]; `None` before any round trip.
    pub fn percentile_us(&self, p: f64) -> Option<f64> {
        let mut sorted = self.latencies_us.clone();
        sorted.sort_by(f64::total_cmp);
        percentile(&sorted, p)
    }

    /// Both stretches as one.
    pub fn merge(mut self, other: Self) -> Self {
        self.late += other.late;
        self.latencies_us.extend(other.latencies_us);
        self
    }
}

/// Sends ping k at `k × period` after the start (on a thread of its own, with
/// the real-time plant's sleep) and counts the pongs not back by tick k + 1.
pub async fn paced_pingpong(
    session: &Session,
    keys: &KeySpace,
    period: Duration,
    round_trips: usize,
) -> Result<PacedPingPong, BusError> {
    // A stream of its own, so that no late pong of another measurement lands here.
    let pinger = Pinger::declare(session, keys, usize::MAX).await?;
    pinger.warm_up(200).await?;
    tokio::task::spawn_blocking(move || {
        let mut latencies_us = Vec::with_capacity(round_trips);
        let mut late = 0;
        let started = Instant::now();
        for k in 0..round_trips {
            let sent = Instant::now();
            pinger.ping.put(PAYLOAD).wait()?;
            let next_tick = started + period * (k as u32 + 1);
            let back = pinger
                .pongs
                .recv_deadline(next_tick)
                .map_err(|_| pongs_closed())?
                .is_some();
            if !back {
                late += 1;
                // The late pong must not be taken for the next one.
                pinger
                    .pongs
                    .recv_timeout(PONG_TIMEOUT)
                    .map_err(|_| pongs_closed())?
                    .ok_or_else(no_pong)?;
            } else if Instant::now() > next_tick {
                // Behind the schedule (a stalled thread), a deadline already
                // past still hands over a pong that is waiting: it came back
                // after its tick all the same.
                late += 1;
            }
            latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
            precise_sleep_until(next_tick);
        }
        Ok(PacedPingPong { late, latencies_us })
    })
    .await
    .map_err(|e| BusError::Protocol(format!("the paced ping thread panicked: {e}")))?
}

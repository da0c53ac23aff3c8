//! The raw zenoh round trips that bound lockstep and real-time runs: one
//! session puts a ping, another answers with a pong from its receive callback
//! (as the controller answers a sensor frame), the first waits for it on a
//! channel (as the plant waits for a command). `aic bench --bus` measures them
//! beside the runs, in the same process and the same minute: one stream
//! flat out (the lockstep bound), many streams at once (the concurrency
//! bound) and one stream paced on a clock (the real-time bound).
//!
//! [`bench_bus`] is the whole of `aic bench --bus`: those round trips beside
//! lockstep, recorded, concurrent and real-time runs against a plant in
//! another process, reported as a [`BusBenchReport`].

use std::collections::HashMap;
use std::future::Future;
use std::path::Path;
use std::process::{Child, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use super::controller::{ControllerService, RunReport, StartError};
use super::keys::{KeyError, KeySpace};
use super::plant::{percentile, precise_sleep_until};
use super::session::{BusConfig, BusError};
use crate::bench::median;
use crate::report::{text, BusBench, BusBenchReport, RealtimeBench};
use crate::scenario::{Mode, RunSpec};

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
            let mut publishers = publishers.lock().unwrap_or_else(|p| p.into_inner());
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
        .await
        .map_err(BusError::zenoh)?;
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
        let pongs = session
            .declare_subscriber(pong_key(keys, stream))
            .await
            .map_err(BusError::zenoh)?;
        let ping = session
            .declare_publisher(ping_key(keys, stream))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(BusError::zenoh)?;
        // A ping put before the pong server's subscriber is known here goes
        // nowhere; the pong server learns of `pongs` before the first ping,
        // which follows it on the same link.
        let since = Instant::now();
        while !ping
            .matching_status()
            .await
            .map_err(BusError::zenoh)?
            .matching()
        {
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
        self.ping.put(PAYLOAD).await.map_err(BusError::zenoh)?;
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
            pinger.ping.put(PAYLOAD).wait().map_err(BusError::zenoh)?;
            let next_tick = started + period * (k as u32 + 1);
            let on_time = pinger
                .pongs
                .recv_deadline(next_tick)
                .map_err(|_| pongs_closed())?
                .is_some();
            if !on_time {
                late += 1;
                // The late pong must not be taken for the next one.
                pinger
                    .pongs
                    .recv_timeout(PONG_TIMEOUT)
                    .map_err(|_| pongs_closed())?
                    .ok_or_else(no_pong)?;
            }
            latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
            precise_sleep_until(next_tick);
        }
        Ok(PacedPingPong { late, latencies_us })
    })
    .await
    .map_err(|e| BusError::Protocol(format!("the paced ping thread panicked: {e}")))?
}

/// Why `aic bench --bus` could not measure.
#[derive(Debug, thiserror::Error)]
pub enum BusBenchError {
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        source: std::io::Error,
    },
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Keys(#[from] KeyError),
    #[error(transparent)]
    Start(#[from] StartError),
    #[error("the plant process did not come up")]
    NoPlant,
    #[error("bench run {run} ended {outcome}: {reason:?}")]
    RunNotFinished {
        run: String,
        outcome: String,
        reason: Option<String>,
    },
    #[error("the recorded bench run has no recording: {0}")]
    NoRecording(String),
    #[error("a concurrent bench run's task: {0}")]
    Task(String),
}

fn io_error(what: &'static str) -> impl FnOnce(std::io::Error) -> BusBenchError {
    move |source| BusBenchError::Io { what, source }
}

/// The plant process of the bench, killed when dropped, so that no bench
/// that fails half way leaves it behind.
struct PlantProcess(Child);

impl Drop for PlantProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// What one round of `aic bench --bus` measured; every ratio is taken
/// within a round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusRound {
    pub pingpong_per_s: f64,
    pub concurrent_pingpong_per_s: f64,
    pub lockstep_steps_per_s: f64,
    pub recorded_lockstep_steps_per_s: f64,
    pub recording_bytes_per_1000_steps: f64,
    pub concurrent_steps_per_s: f64,
}

/// One bench run over the bus: its steps per second and its report. A run
/// that does not finish fails the bench.
async fn timed_run(
    controller: &Arc<ControllerService>,
    spec: RunSpec,
    record: bool,
) -> Result<(f64, RunReport), BusBenchError> {
    let started = Instant::now();
    let report = controller
        .start_run_with(spec, None, record)
        .await?
        .wait()
        .await;
    if report.state.name() != "finished" {
        return Err(BusBenchError::RunNotFinished {
            run: report.run,
            outcome: report.state.name().to_string(),
            reason: report.reason,
        });
    }
    Ok((
        report.steps as f64 / started.elapsed().as_secs_f64(),
        report,
    ))
}

/// Runs at once in each round of [`bench_bus`], as a sweep starts them.
const CONCURRENT_RUNS: usize = 16;

/// Round trips of each paced ping-pong stretch around the real-time run.
const PACED_ROUND_TRIPS: usize = 10_000;

/// One round: the ping-pong over one stream and over [`CONCURRENT_RUNS`] at
/// once, one lockstep run unrecorded and recorded, and [`CONCURRENT_RUNS`]
/// concurrent runs, back to back.
async fn bus_round(
    session: &Session,
    keys: &KeySpace,
    controller: &Arc<ControllerService>,
) -> Result<BusRound, BusBenchError> {
    let single = || {
        let mut spec = RunSpec::new("simo", 0.8, 0.7, 0);
        spec.duration = Some(5.0);
        spec
    };
    let pingpong_per_s = pingpong_per_s(session, keys, 3000).await?;
    // The transport's own scaling over as many streams: what the runs' scaling is read against.
    let concurrent_pingpong_per_s =
        concurrent_pingpong_per_s(session, keys, CONCURRENT_RUNS, 1000).await?;
    let (lockstep_steps_per_s, _) = timed_run(controller, single(), false).await?;
    // The same run recorded: the recorder subscribes like any other component.
    let (recorded_lockstep_steps_per_s, recorded) = timed_run(controller, single(), true).await?;
    let recording_bytes_per_1000_steps = match &recorded.recording {
        Some(Ok(p)) => {
            std::fs::metadata(p).map_or(0, |m| m.len()) as f64 * 1000.0
                / recorded.steps.max(1) as f64
        }
        other => return Err(BusBenchError::NoRecording(format!("{other:?}"))),
    };
    let started = Instant::now();
    let tasks: Vec<_> = (0..CONCURRENT_RUNS)
        .map(|i| {
            let (controller, mut spec) = (controller.clone(), single());
            spec.seed = i as u64;
            tokio::spawn(async move { timed_run(&controller, spec, false).await })
        })
        .collect();
    let mut steps = 0;
    for task in tasks {
        steps += task
            .await
            .map_err(|e| BusBenchError::Task(e.to_string()))??
            .1
            .steps;
    }
    Ok(BusRound {
        pingpong_per_s,
        concurrent_pingpong_per_s,
        lockstep_steps_per_s,
        recorded_lockstep_steps_per_s,
        recording_bytes_per_1000_steps,
        concurrent_steps_per_s: steps as f64 / started.elapsed().as_secs_f64(),
    })
}

/// `aic bench --bus`: a plant process (`{aic_exe} plant --pong …`) on tcp
/// loopback and this process. Each of `repeats` rounds (at least one) is a
/// [`bus_round`], so that every ratio compares figures taken within seconds
/// of each other; the medians over the rounds are reported. Then one
/// real-time run, with the ping-pong paced on the same clock around it as
/// the floor of its misses. `progress` gets a line after each measurement.
pub async fn bench_bus(
    aic_exe: &Path,
    repeats: usize,
    mut progress: impl FnMut(&str),
) -> Result<BusBenchReport, BusBenchError> {
    let repeats = repeats.max(1);
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(io_error("choosing a free port"))?
        .port();
    let prefix = format!("bench-{}", std::process::id());
    let _plant = PlantProcess(
        std::process::Command::new(aic_exe)
            .args([
                "plant",
                "--pong",
                "--id",
                "bench-plant",
                "--prefix",
                &prefix,
            ])
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(io_error("starting the plant process"))?,
    );
    let session = BusConfig::loopback(None, Some(format!("tcp/127.0.0.1:{port}")))
        .open()
        .await?;
    let keys = KeySpace::new(&prefix)?;
    let runs_dir = std::env::temp_dir().join(format!("aic-bench-bus-{}", std::process::id()));
    let controller = ControllerService::start(
        session.clone(),
        keys.clone(),
        "bench-controller".into(),
        Some(runs_dir.clone()),
    )
    .await?;
    if controller
        .wait_for_plant(Duration::from_secs(10))
        .await?
        .is_empty()
    {
        return Err(BusBenchError::NoPlant);
    }

    let mut rounds = Vec::with_capacity(repeats);
    for round in 0..repeats {
        let r = bus_round(&session, &keys, &controller).await?;
        progress(&text::bus_round(round + 1, repeats, CONCURRENT_RUNS, &r));
        rounds.push(r);
    }
    let over_rounds =
        |figure: fn(&BusRound) -> f64| median(&mut rounds.iter().map(figure).collect::<Vec<_>>());

    // The same clock with nothing but the transport on it, the floor of the
    // run's misses, half just before the run and half just after: how often
    // this host wakes a thread late drifts from one minute to the next (it
    // is worst just after the heavy rounds above).
    let paced_stretch =
        || paced_pingpong(&session, &keys, Duration::from_millis(1), PACED_ROUND_TRIPS);
    let paced_before = paced_stretch().await?;
    let mut realtime = RunSpec::new("simo", 1.0, 1.0, 0);
    realtime.mode = Mode::Realtime;
    realtime.duration = Some(20.0);
    let rt = controller
        .start_run_with(realtime, None, false)
        .await?
        .wait()
        .await;
    let paced = paced_before.merge(paced_stretch().await?);
    let rt_stats = rt.plant_stats.unwrap_or_default();
    let realtime = RealtimeBench {
        dt_s: 0.001,
        steps: rt.steps,
        outcome: rt.state.name().to_string(),
        deadline_misses: rt_stats.deadline_misses,
        miss_ratio: rt_stats.deadline_misses as f64 / rt.steps.max(1) as f64,
        latency_p50_us: rt_stats.latency_p50_us,
        latency_p99_us: rt_stats.latency_p99_us,
        pingpong_late: paced.late,
        pingpong_late_ratio: paced.late as f64 / paced.round_trips().max(1) as f64,
        pingpong_p50_us: paced.percentile_us(0.5),
        pingpong_p99_us: paced.percentile_us(0.99),
    };
    for line in text::bus_realtime(&realtime, paced.round_trips()) {
        progress(&line);
    }
    let _ = std::fs::remove_dir_all(&runs_dir);
    Ok(BusBenchReport {
        bus: BusBench {
            repeats,
            lockstep_steps_per_s: over_rounds(|r| r.lockstep_steps_per_s),
            pingpong_per_s: over_rounds(|r| r.pingpong_per_s),
            lockstep_over_pingpong: over_rounds(|r| r.lockstep_steps_per_s / r.pingpong_per_s),
            concurrent_runs: CONCURRENT_RUNS,
            concurrent_steps_per_s: over_rounds(|r| r.concurrent_steps_per_s),
            concurrent_over_single: over_rounds(|r| {
                r.concurrent_steps_per_s / r.lockstep_steps_per_s
            }),
            pingpong_concurrent_per_s: over_rounds(|r| r.concurrent_pingpong_per_s),
            pingpong_concurrent_over_single: over_rounds(|r| {
                r.concurrent_pingpong_per_s / r.pingpong_per_s
            }),
            recorded_lockstep_steps_per_s: over_rounds(|r| r.recorded_lockstep_steps_per_s),
            recorded_over_plain_time: over_rounds(|r| {
                r.lockstep_steps_per_s / r.recorded_lockstep_steps_per_s
            }),
            recording_bytes_per_1000_steps: over_rounds(|r| r.recording_bytes_per_1000_steps),
            realtime,
        },
    })
}

//! The plant service: simulates the built-in models for any number of
//! concurrent runs, each with its own seeded links, and speaks the bus
//! contract (DESIGN §5). The stepping is [`PlantRunner`], the same code the
//! in-process loop uses, so a lockstep run over the bus reproduces it to the bit.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::time::sleep_until;
use zenoh::qos::CongestionControl;
use zenoh::Session;

use super::keys::{check_chunk, KeySpace};
use super::messages::{
    decode, encode, CommandFrame, ControlCommand, ControlEvent, LoopStats, ModelInfo, ModelsReply,
    RunReply, RunRequest, RunState, SensorFrame, Side, StatusEvent, TruthFrame, VERSION,
};
use super::session::BusError;
use crate::link::LinkModel;
use crate::scenario::{all_scenarios, Mode, ResolvedRun};
use crate::sim::{divergence, PlantRunner};

/// How patient the plant is with its controller.
#[derive(Debug, Clone, Copy)]
pub struct PlantOptions {
    /// Lockstep: how long to wait for a step's command before counting it lost.
    pub command_timeout: Duration,
    /// A run fails after this many consecutive missing commands.
    pub max_consecutive_missing: u64,
}

impl Default for PlantOptions {
    fn default() -> Self {
        Self {
            command_timeout: Duration::from_millis(500),
            max_consecutive_missing: 3,
        }
    }
}

/// Counters of the whole service, readable while it runs.
#[derive(Debug, Default)]
pub struct PlantCounters {
    pub bad_payloads: AtomicU64,
    pub runs_started: AtomicU64,
    pub runs_rejected: AtomicU64,
}

/// The models this service simulates.
pub fn model_infos() -> Vec<ModelInfo> {
    all_scenarios()
        .into_iter()
        .map(|s| ModelInfo {
            n_x: s.x0.len(),
            n_u: s.controller.n_u,
            dt_s: s.dt_s,
            duration_s: s.duration_s,
            reference: s.reference.clone(),
            q: s.controller.q.clone(),
            r: s.controller.r.clone(),
            description: s.description,
            name: s.name,
        })
        .collect()
}

fn rejection(run: &str, field: &str, reason: impl Into<String>) -> RunReply {
    RunReply {
        v: VERSION,
        run: run.to_string(),
        accepted: false,
        field: Some(field.to_string()),
        reason: Some(reason.into()),
    }
}

/// Runs the plant service until `shutdown` resolves.
pub async fn serve_plant(
    session: Session,
    keys: KeySpace,
    id: String,
    options: PlantOptions,
    counters: Arc<PlantCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<(), BusError> {
    check_chunk("plant id", &id).map_err(|e| BusError::Protocol(e.to_string()))?;
    let models = model_infos();
    let models_reply = encode(&ModelsReply {
        v: VERSION,
        plant: id.clone(),
        models,
    });
    let models_q = session
        .declare_queryable(keys.models(&id))
        .await
        .map_err(BusError::zenoh)?;
    let runs_q = session
        .declare_queryable(keys.runs(&id))
        .await
        .map_err(BusError::zenoh)?;
    // Declared last: a controller that sees the token can query at once.
    let _token = session
        .liveliness()
        .declare_token(keys.alive_plant(&id))
        .await
        .map_err(BusError::zenoh)?;
    let active: Arc<Mutex<HashMap<String, tokio::task::JoinHandle<()>>>> = Arc::default();
    tracing::info!(plant = %id, prefix = keys.prefix(), "plant service up");
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            query = models_q.recv_async() => {
                let Ok(query) = query else { break };
                if let Err(e) = query.reply(query.key_expr().clone(), models_reply.clone()).await {
                    tracing::warn!("models reply failed: {e}");
                }
            }
            query = runs_q.recv_async() => {
                let Ok(query) = query else { break };
                let payload = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                let reply = match decode::<RunRequest>(&payload) {
                    Err(e) => {
                        counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("bad run request: {e}");
                        rejection("", "payload", e.to_string())
                    }
                    Ok(request) => {
                        start_run(&session, &keys, &active, request, options, &counters).await
                    }
                };
                if !reply.accepted {
                    counters.runs_rejected.fetch_add(1, Ordering::Relaxed);
                }
                if let Err(e) = query.reply(query.key_expr().clone(), encode(&reply)).await {
                    tracing::warn!("run reply failed: {e}");
                }
            }
        }
    }
    for (_, task) in active.lock().unwrap_or_else(|p| p.into_inner()).drain() {
        task.abort();
    }
    tracing::info!(plant = %id, "plant service down");
    Ok(())
}

/// Validates a request and, when it is good, starts its run; the reply says which.
async fn start_run(
    session: &Session,
    keys: &KeySpace,
    active: &Arc<Mutex<HashMap<String, tokio::task::JoinHandle<()>>>>,
    request: RunRequest,
    options: PlantOptions,
    counters: &Arc<PlantCounters>,
) -> RunReply {
    let run = request.run.clone();
    if let Err(e) = check_chunk("run id", &run) {
        return rejection(&run, "run", e.to_string());
    }
    let resolved = match request.spec.resolve() {
        Ok(r) => r,
        Err(e) => return rejection(&run, e.field_name(), e.to_string()),
    };
    {
        let mut active = active.lock().unwrap_or_else(|p| p.into_inner());
        active.retain(|_, task| !task.is_finished());
        if active.contains_key(&run) {
            return rejection(&run, "run", format!("run `{run}` is already running here"));
        }
    }
    let channels = match RunChannels::declare(session, keys, &run).await {
        Ok(c) => c,
        Err(e) => {
            return rejection(
                &run,
                "run",
                format!("could not declare the run's keys: {e}"),
            )
        }
    };
    counters.runs_started.fetch_add(1, Ordering::Relaxed);
    let task = tokio::spawn(run_plant(channels, resolved, options, run.clone()));
    active
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .insert(run.clone(), task);
    RunReply {
        v: VERSION,
        run,
        accepted: true,
        field: None,
        reason: None,
    }
}

/// The keys one run uses on the plant side, declared before the run is accepted
/// so that the controller's first command cannot be missed.
struct RunChannels {
    commands: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    control: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    sensor: zenoh::pubsub::Publisher<'static>,
    truth: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
}

impl RunChannels {
    async fn declare(session: &Session, keys: &KeySpace, run: &str) -> Result<Self, BusError> {
        let publisher = |key: String| async move {
            session
                .declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(BusError::zenoh)
        };
        Ok(Self {
            commands: session
                .declare_subscriber(keys.command(run))
                .await
                .map_err(BusError::zenoh)?,
            control: session
                .declare_subscriber(keys.control(run))
                .await
                .map_err(BusError::zenoh)?,
            sensor: publisher(keys.sensor(run)).await?,
            truth: publisher(keys.truth(run)).await?,
            status: publisher(keys.status(run)).await?,
        })
    }
}

/// Percentile of sorted microseconds.
fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((sorted.len() - 1) as f64 * p).round() as usize;
    Some(sorted[rank])
}

enum Wait {
    Command(Vec<f64>),
    Missing,
    Stop,
}

/// One run on the plant side.
async fn run_plant(ch: RunChannels, run: ResolvedRun, options: PlantOptions, run_id: String) {
    let sc = &run.scenario;
    let plant = sc.plant.clone();
    let n_u = sc.controller.n_u;
    let mut runner = PlantRunner::new(
        &plant,
        &sc.x0,
        sc.dt_s,
        LinkModel::bernoulli(run.spec.gamma_s),
        LinkModel::bernoulli(run.spec.gamma_c),
        run.spec.seed,
    );
    let realtime = run.spec.mode == Mode::Realtime;
    let mut stats = LoopStats::default();
    let mut consecutive_missing = 0u64;
    let mut latencies_us = Vec::with_capacity(run.steps);
    let mut x_d = vec![0.0; sc.x0.len()];
    let status = |state: RunState,
                  reason: Option<String>,
                  steps: usize,
                  stats: Option<LoopStats>| StatusEvent {
        v: VERSION,
        run: run_id.clone(),
        from: Side::Plant,
        state,
        reason,
        steps: steps as u64,
        total_steps: run.steps as u64,
        metrics: None,
        stats,
    };
    let _ = ch
        .status
        .put(encode(&status(RunState::Started, None, 0, None)))
        .await;
    let started = Instant::now();
    let step_period = Duration::from_secs_f64(sc.dt_s);
    let mut end = (RunState::Finished, None);
    for k in 0..run.steps {
        let t_s = runner.t_s();
        let frame = SensorFrame {
            v: VERSION,
            run: run_id.clone(),
            step: k as u64,
            t: t_s,
            x: runner.sense().map(<[f64]>::to_vec),
        };
        if let Err(e) = ch.sensor.put(encode(&frame)).await {
            end = (
                RunState::Failed,
                Some(format!("publishing the sensor frame failed: {e}")),
            );
            break;
        }
        let sent = Instant::now();
        if realtime {
            let late = sent.saturating_duration_since(started + step_period * k as u32);
            if late > step_period / 4 {
                tracing::debug!(run = %run_id, step = k, late_us = late.as_micros() as u64, "real-time step starts late");
            }
        }
        let deadline = if realtime {
            started + step_period * (k as u32 + 1)
        } else {
            sent + options.command_timeout
        };
        let wait = loop {
            tokio::select! {
                sample = ch.commands.recv_async() => {
                    let Ok(sample) = sample else { break Wait::Missing };
                    match decode::<CommandFrame>(&sample.payload().to_bytes()) {
                        Ok(c) if c.run == run_id && c.step == k as u64 && c.u.len() == n_u && c.u.iter().all(|u| u.is_finite()) => {
                            break Wait::Command(c.u);
                        }
                        // A late answer to an earlier step: already counted as missing.
                        Ok(c) if c.run == run_id && c.step < k as u64 => continue,
                        Ok(_) | Err(_) => {
                            stats.bad_payloads += 1;
                            continue;
                        }
                    }
                }
                sample = ch.control.recv_async() => {
                    match sample.ok().map(|s| decode::<ControlEvent>(&s.payload().to_bytes())) {
                        Some(Ok(ControlEvent { command: ControlCommand::Stop, .. })) => break Wait::Stop,
                        Some(Err(_)) => { stats.bad_payloads += 1; continue; }
                        None => break Wait::Missing,
                    }
                }
                _ = sleep_until(deadline.into()) => break Wait::Missing,
            }
        };
        let command = match wait {
            Wait::Stop => {
                end = (RunState::Stopped, Some("stopped by the controller".into()));
                break;
            }
            // tokio's timer may fire late: a command after the deadline is a miss all the same.
            Wait::Command(_) if realtime && Instant::now() > deadline => {
                tracing::debug!(run = %run_id, step = k, after_us = sent.elapsed().as_micros() as u64, "command after the deadline");
                latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
                stats.commands_missing += 1;
                stats.deadline_misses += 1;
                None
            }
            Wait::Command(u) => {
                latencies_us.push(sent.elapsed().as_secs_f64() * 1e6);
                consecutive_missing = 0;
                Some(u)
            }
            Wait::Missing => {
                tracing::debug!(run = %run_id, step = k, after_us = sent.elapsed().as_micros() as u64, "no command by the deadline");
                stats.commands_missing += 1;
                if realtime {
                    stats.deadline_misses += 1;
                }
                consecutive_missing += 1;
                stats.max_consecutive_missing =
                    stats.max_consecutive_missing.max(consecutive_missing);
                None
            }
        };
        if !realtime && consecutive_missing >= options.max_consecutive_missing {
            end = (
                RunState::Failed,
                Some(format!(
                    "no command for {consecutive_missing} consecutive steps ({} ms each): the controller is gone",
                    options.command_timeout.as_millis()
                )),
            );
            break;
        }
        sc.reference.value_into(t_s, &mut x_d);
        let truth = runner.actuate(command.as_deref());
        let frame = TruthFrame {
            v: VERSION,
            run: run_id.clone(),
            step: truth.step as u64,
            t: truth.t_s,
            x: truth.x.to_vec(),
            x_d: x_d.clone(),
            u_applied: truth.u_applied.to_vec(),
            sensor_dropped: truth.sensor_dropped,
            actuator_dropped: truth.actuator_dropped,
            command_missing: command.is_none(),
            g: truth.g.to_vec(),
        };
        if let Err(e) = ch.truth.put(encode(&frame)).await {
            end = (
                RunState::Failed,
                Some(format!("publishing the truth frame failed: {e}")),
            );
            break;
        }
        if let Some(reason) = divergence(
            runner.x(),
            truth_u(&command, n_u).as_slice(),
            sc.state_bound,
        ) {
            end = (RunState::Diverged, Some(reason));
            break;
        }
        if realtime {
            // A command that came before the deadline still waits for it: the plant steps on the clock.
            precise_sleep_until(deadline).await;
        } else {
            // A controller in this same session answers inside our own `put`, so
            // this loop may never wait: yield once a step, or the tasks that
            // drain the local subscribers (woken onto this worker) never run
            // and a full subscriber queue blocks this thread for good.
            tokio::task::yield_now().await;
        }
    }
    latencies_us.sort_by(f64::total_cmp);
    stats.latency_p50_us = percentile(&latencies_us, 0.5);
    stats.latency_p99_us = percentile(&latencies_us, 0.99);
    let steps = runner.step();
    tracing::info!(run = %run_id, steps, state = ?end.0, "plant run ended");
    let _ = ch
        .status
        .put(encode(&status(end.0, end.1, steps, Some(stats))))
        .await;
}

/// Sleeps until `deadline` to within a few microseconds. tokio's timer has a
/// 1 ms grain, too coarse for a 1 ms step, so the bulk of the wait is a
/// thread sleep (tens of µs of slack) on the blocking pool and only the last
/// stretch is spent yielding.
async fn precise_sleep_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(80);
    if let Some(bulk) = deadline
        .checked_duration_since(Instant::now())
        .and_then(|d| d.checked_sub(SPIN))
    {
        if bulk > Duration::from_micros(50) {
            let _ = tokio::task::spawn_blocking(move || std::thread::sleep(bulk)).await;
        }
    }
    while Instant::now() < deadline {
        tokio::task::yield_now().await;
    }
}

fn truth_u(command: &Option<Vec<f64>>, n_u: usize) -> Vec<f64> {
    command.clone().unwrap_or_else(|| vec![0.0; n_u])
}

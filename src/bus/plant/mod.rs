//! The plant service: simulates the models of its [`PlantCatalog`] (the
//! presets by default, the unseen-plant suite, a library user's own plants)
//! for any number of concurrent runs, each with its own seeded links, and speaks the bus
//! contract (DESIGN §5). The stepping is [`PlantRunner`], the same code the
//! in-process loop uses, so a lockstep run over the bus reproduces it to the bit.

mod batch;
mod single;
mod steps;

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use zenoh::Session;

use self::batch::{Batch, Member};
pub(crate) use self::single::precise_sleep_until;
use self::single::run_plant;
pub(crate) use self::steps::percentile;
pub use self::steps::{PlantCounters, PlantOptions};
use self::steps::{PlantLoop, Reads, RunChannels};
use super::keys::{check_chunk, KeySpace};
use super::messages::{
    decode, encode, LoadReply, ModelInfo, ModelsReply, RunReply, RunRequest, VERSION,
};
use super::session::BusError;
use crate::error::FieldError;
use crate::model::PlantCatalog;
use crate::observe::lock;
use crate::scenario::Mode;
use crate::sim::PlantRunner;

/// The models a plant service of the presets advertises.
pub fn model_infos() -> Vec<ModelInfo> {
    PlantCatalog::presets().models()
}

fn rejection(run: &str, field: &str, reason: impl Into<String>) -> RunReply {
    RunReply::rejected(run, FieldError::new(field, reason))
}

/// Runs the plant service of the presets until `shutdown` resolves.
pub async fn serve_plant(
    session: Session,
    keys: KeySpace,
    id: String,
    options: PlantOptions,
    counters: Arc<PlantCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<(), BusError> {
    let catalog = Arc::new(PlantCatalog::presets());
    serve_catalog(session, keys, id, catalog, options, counters, shutdown).await
}

/// Runs the plant service of `catalog`'s models until `shutdown` resolves.
pub async fn serve_catalog(
    session: Session,
    keys: KeySpace,
    id: String,
    catalog: Arc<PlantCatalog>,
    options: PlantOptions,
    counters: Arc<PlantCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<(), BusError> {
    check_chunk("plant id", &id)?;
    let models = catalog.models();
    let models_reply = encode(&ModelsReply {
        v: VERSION,
        plant: id.clone(),
        models,
    });
    let models_q = session.declare_queryable(keys.models(&id)).await?;
    let runs_q = session.declare_queryable(keys.runs(&id)).await?;
    let load_q = session.declare_queryable(keys.load(&id)).await?;
    // Declared last: a controller that sees the token can query at once.
    let _token = session
        .liveliness()
        .declare_token(keys.alive_plant(&id))
        .await?;
    let active: Arc<Mutex<HashMap<String, ActiveRun>>> = Arc::default();
    // By the batch a controller named: its runs stepped together.
    let mut batches: HashMap<String, Batch> = HashMap::new();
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
            query = load_q.recv_async() => {
                let Ok(query) = query else { break };
                let load = LoadReply {
                    v: VERSION,
                    plant: id.clone(),
                    active_runs: running(&active) as u64,
                    capacity: options.capacity.map(|c| c as u64),
                    traffic: Some(counters.traffic.counts()),
                };
                if let Err(e) = query.reply(query.key_expr().clone(), encode(&load)).await {
                    tracing::warn!("load reply failed: {e}");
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
                        let service = Service { session: &session, keys: &keys, id: &id, options, counters: &counters };
                        start_run(&service, &active, &mut batches, &catalog, request).await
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
    for (_, active_run) in lock(&active).drain() {
        active_run.task.abort();
    }
    // Their tasks end with them.
    drop(batches);
    tracing::info!(plant = %id, "plant service down");
    Ok(())
}

/// The runs still going (not ended, not letting go of their keys).
fn running(active: &Mutex<HashMap<String, ActiveRun>>) -> usize {
    lock(active)
        .values()
        .filter(|r| !r.task.is_finished() && !r.ended.load(Ordering::Acquire))
        .count()
}

/// A run this plant service is running.
struct ActiveRun {
    task: tokio::task::JoinHandle<()>,
    /// Set just before the run's final status goes out (see [`RunChannels::end`]).
    ended: Arc<AtomicBool>,
}

/// How long a new run with an ended run's id waits for that run to let go of
/// its keys (dropping them takes microseconds; this bounds a stuck one).
const ENDED_RUN_GRACE: Duration = Duration::from_secs(1);

/// Validates a request and, when it is good, starts its run; the reply says which.
async fn start_run(
    service: &Service<'_>,
    active: &Arc<Mutex<HashMap<String, ActiveRun>>>,
    batches: &mut HashMap<String, Batch>,
    catalog: &PlantCatalog,
    request: RunRequest,
) -> RunReply {
    let Service {
        session,
        keys,
        options,
        counters,
        ..
    } = *service;
    let run = request.run.clone();
    if let Err(e) = check_chunk("run id", &run) {
        return rejection(&run, "run", e.to_string());
    }
    let (resolved, plant) = match catalog.resolve(&request.spec) {
        Ok(r) => r,
        Err(e) => return RunReply::rejected(&run, e),
    };
    if let Some(theirs) = &request.resolved {
        let ours = resolved.parameters();
        if let Some(field) = ours.first_difference(theirs) {
            return rejection(
                &run,
                &format!("resolved.{field}"),
                format!(
                    "the controller resolved the spec to another `{field}` than this plant \
                     (different versions or models of the same name?)"
                ),
            );
        }
    }
    let ending = {
        let mut active = lock(active);
        active.retain(|_, r| !r.task.is_finished());
        match active.remove(&run) {
            // Its end is announced, so a controller may reuse the id at once:
            // the task is only letting go of the run's keys.
            Some(r) if r.ended.load(Ordering::Acquire) => Some(r.task),
            Some(r) => {
                active.insert(run.clone(), r);
                return rejection(&run, "run", format!("run `{run}` is already running here"));
            }
            None => None,
        }
    };
    if let Some(task) = ending {
        let _ = tokio::time::timeout(ENDED_RUN_GRACE, task).await;
    }
    if let Some(capacity) = options.capacity {
        let running = running(active);
        if running >= capacity {
            return rejection(
                &run,
                "plant",
                format!("plant at capacity: {running} of {capacity} runs running"),
            );
        }
    }
    let truth_blocks = request.reads_contract_2();
    // Only a lockstep run of a controller of contract 2 is batched; a
    // real-time run keeps the wall clock on a thread of its own.
    let batch = match &request.batch {
        Some(name) if truth_blocks && resolved.spec.mode == Mode::Lockstep => {
            if let Err(e) = check_chunk("batch", name) {
                return rejection(&run, "batch", e.to_string());
            }
            match batch_of(service, batches, name).await {
                Ok(batch) => Some(batch),
                Err(e) => {
                    return rejection(
                        &run,
                        "batch",
                        format!("could not declare the batch's keys: {e}"),
                    )
                }
            }
        }
        _ => None,
    };
    let reads = match batch {
        Some(batch) => Reads::Batch(batch.control_sink()),
        None => Reads::Own,
    };
    let channels = match RunChannels::declare(session, keys, &run, counters.clone(), reads).await {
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
    let ended = channels.ended.clone();
    let task = match batch {
        Some(batch) => {
            let sc = &resolved.scenario;
            let runner = PlantRunner::shared(
                plant,
                sc.reference.clone(),
                &sc.x0,
                sc.dt_s,
                resolved.links,
                resolved.spec.seed,
            );
            let lp = PlantLoop::new(&resolved, runner, options, run.clone(), true);
            let (member, gone) = Member::new(lp, channels);
            batch.join(member);
            tokio::spawn(async move {
                let _ = gone.await;
            })
        }
        None => tokio::spawn(run_plant(
            channels,
            resolved,
            plant,
            options,
            run.clone(),
            truth_blocks,
        )),
    };
    lock(active).insert(run.clone(), ActiveRun { task, ended });
    RunReply::accepted(&run)
}

/// What every run of a plant service shares.
struct Service<'a> {
    session: &'a Session,
    keys: &'a KeySpace,
    id: &'a str,
    options: PlantOptions,
    counters: &'a Arc<PlantCounters>,
}

/// Batch `name` of the service, declared on its first run.
async fn batch_of<'b>(
    service: &Service<'_>,
    batches: &'b mut HashMap<String, Batch>,
    name: &str,
) -> Result<&'b Batch, BusError> {
    if !batches.get(name).is_some_and(Batch::is_alive) {
        let batch = Batch::declare(
            service.session,
            service.keys,
            service.id,
            name,
            service.counters.clone(),
            service.options.command_timeout,
        )
        .await?;
        batches.insert(name.to_string(), batch);
    }
    Ok(&batches[name])
}

//! The controller's end of a plant's batches (contract 2): one subscriber
//! per plant for the [`SensorBatch`]es of this service's runs there, whose
//! callback steps each run's law on its frame and answers them all in one
//! [`crate::bus::messages::CommandBatch`]. A run joins its plant's batch before the plant is
//! asked to take it, so its first frame cannot be missed, and leaves when
//! its watch ends.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use zenoh::qos::CongestionControl;
use zenoh::Wait as _;

use super::service::{ControllerCounters, ControllerService};
use super::steps::SensorSide;
use crate::bus::messages::{decode_v2, encode, CommandFrame, SensorBatch, CONTRACT_VERSION};
use crate::bus::session::BusError;
use crate::bus::traffic::FrameKey;
use crate::observe::lock;

type Sides = Arc<Mutex<HashMap<String, Arc<Mutex<SensorSide>>>>>;

/// This service's end of its batch on one plant.
pub(super) struct BatchLink {
    sides: Sides,
    _sensor: zenoh::pubsub::Subscriber<()>,
}

/// A run's place in its plant's batch; dropping it takes the run out.
pub(super) struct BatchMembership {
    sides: Sides,
    run: String,
}

impl Drop for BatchMembership {
    fn drop(&mut self) {
        lock(&self.sides).remove(&self.run);
    }
}

/// Batches a service keeps on each plant, its runs spread over them (the
/// one with fewer runs takes the next): while the controller steps one
/// batch's laws, the plant can step the other's runs, so both sides' cores
/// work at once instead of taking turns.
pub const BATCH_LANES: usize = 2;

/// The name of this service's batch `lane`, as its run requests say it.
fn batch_name(service: &ControllerService, lane: usize) -> String {
    format!("{}-{lane}", service.id)
}

impl ControllerService {
    /// Puts run `run`'s steps in one of this service's batches on `plant`
    /// (declaring the batch's keys on its first run); the membership, and
    /// the batch's name for the run request.
    pub(super) async fn join_batch(
        &self,
        plant: &str,
        run: &str,
        side: &Arc<Mutex<SensorSide>>,
    ) -> Result<(BatchMembership, String), BusError> {
        let (lane, existing) = {
            let batches = lock(&self.batches);
            let runs_in = |lane: usize| {
                batches
                    .get(&(plant.to_string(), lane))
                    .map_or(0, |l| lock(&l.sides).len())
            };
            let lane = (0..BATCH_LANES).min_by_key(|&l| runs_in(l)).unwrap_or(0);
            let existing = batches
                .get(&(plant.to_string(), lane))
                .map(|l| l.sides.clone());
            (lane, existing)
        };
        let sides = match existing {
            Some(sides) => sides,
            None => {
                let link = Arc::new(self.declare_batch(plant, lane).await?);
                let mut batches = lock(&self.batches);
                // Another start may have declared it meanwhile: one link per batch.
                batches
                    .entry((plant.to_string(), lane))
                    .or_insert(link)
                    .sides
                    .clone()
            }
        };
        lock(&sides).insert(run.to_string(), side.clone());
        let membership = BatchMembership {
            sides,
            run: run.to_string(),
        };
        Ok((membership, batch_name(self, lane)))
    }

    async fn declare_batch(&self, plant: &str, lane: usize) -> Result<BatchLink, BusError> {
        let batch = &batch_name(self, lane);
        let commands = self
            .session
            .declare_publisher(self.keys.batch_command(plant, batch))
            .congestion_control(CongestionControl::Block)
            .await?;
        let sides: Sides = Arc::default();
        let (callback_sides, counters) = (sides.clone(), self.counters.clone());
        let sensor = self
            .session
            .declare_subscriber(self.keys.batch_sensor(plant, batch))
            .callback(move |sample| {
                on_sensor_batch(&sample, &callback_sides, &commands, &counters);
            })
            .await?;
        Ok(BatchLink {
            sides,
            _sensor: sensor,
        })
    }
}

/// A [`crate::bus::messages::CommandBatch`] as it is written, of the
/// commands it borrows (each is kept after it went out).
#[derive(serde::Serialize)]
struct CommandBatchOut<'a> {
    v: u32,
    frames: Vec<&'a CommandFrame>,
}

/// A sensor batch: each frame to its run's law, the commands back in one
/// batch, then what each step keeps and tells.
fn on_sensor_batch(
    sample: &zenoh::sample::Sample,
    sides: &Sides,
    commands: &zenoh::pubsub::Publisher<'static>,
    counters: &ControllerCounters,
) {
    let payload = sample.payload().to_bytes();
    counters.traffic.received(FrameKey::Sensor, payload.len());
    let Ok(batch) = decode_v2::<SensorBatch>(&payload) else {
        counters
            .bad_payloads
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        return;
    };
    let mut answered = Vec::with_capacity(batch.frames.len());
    for frame in batch.frames {
        // A run that has ended (or another service's) is not here: a late frame.
        let Some(side) = lock(sides).get(&frame.run).cloned() else {
            continue;
        };
        let taken = lock(&side).on_batched(frame);
        if let Some((frame, command)) = taken {
            answered.push((side, frame, command));
        }
    }
    if answered.is_empty() {
        return;
    }
    let payload = encode(&CommandBatchOut {
        v: CONTRACT_VERSION,
        frames: answered.iter().map(|(_, _, c)| c).collect(),
    });
    let bytes = payload.len();
    let put = commands.put(payload).wait();
    if put.is_ok() {
        counters.traffic.sent(FrameKey::Command, bytes);
    }
    for (side, frame, command) in answered {
        let mut side = lock(&side);
        match &put {
            Ok(()) => side.after_answer(&frame, &command),
            Err(e) => side.answer_lost(&e.to_string()),
        }
    }
}

//! The runs of one controller stepped together (contract 2): one task steps
//! every run of the batch that has its command, then sends the next step's
//! sensor frames of all of them in one [`SensorBatch`] and reads their
//! commands from one [`CommandBatch`]. Across processes that is one wake-up
//! of each side a round instead of one a step; each run keeps its own
//! command deadline, statistics, truth, status and control keys, and steps
//! exactly as it would alone ([`PlantLoop`]).

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::{mpsc, oneshot};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait as _};

use super::steps::{publish_failed, FifoSub, PlantCounters, PlantLoop, RunChannels, Wait};
use crate::bus::keys::KeySpace;
use crate::bus::messages::{decode, encode, CommandBatch, SensorBatch, CONTRACT_VERSION};
use crate::bus::session::BusError;
use crate::bus::traffic::FrameKey;
use crate::run::{Ending, Outcome};
use std::sync::atomic::Ordering;

/// How often the batch's task yields to the runtime.
const YIELD_EVERY_ROUNDS: usize = 16;

/// One run of a batch: its plant side and its keys.
pub(super) struct Member {
    lp: PlantLoop<'static>,
    ch: RunChannels,
    /// When its sensor frame went out and when its command is due; `None`
    /// before its first round.
    awaiting: Option<(Instant, Instant)>,
    /// How its wait ended, once it has.
    answer: Option<Wait>,
    /// Dropped with the member: the run's task on the service ends.
    _gone: oneshot::Sender<()>,
}

impl Member {
    /// A run joining a batch; `gone` fires when it has ended and let go of its keys.
    pub fn new(lp: PlantLoop<'static>, ch: RunChannels) -> (Self, oneshot::Receiver<()>) {
        let (gone, gone_rx) = oneshot::channel();
        let member = Self {
            lp,
            ch,
            awaiting: None,
            answer: None,
            _gone: gone,
        };
        (member, gone_rx)
    }

    fn waits(&self) -> bool {
        self.awaiting.is_some() && self.answer.is_none()
    }
}

/// A batch of the plant service: its task, and how runs join it and hear
/// their control events.
pub(super) struct Batch {
    joins: mpsc::UnboundedSender<Member>,
    /// `(run, payload)` of a control event on a member's `control` key.
    pub control: mpsc::UnboundedSender<(String, Vec<u8>)>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Batch {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl Batch {
    /// Declares batch `batch`'s keys on plant `plant` and starts its task.
    pub async fn declare(
        session: &Session,
        keys: &KeySpace,
        plant: &str,
        batch: &str,
        counters: Arc<PlantCounters>,
    ) -> Result<Self, BusError> {
        let commands = session
            .declare_subscriber(keys.batch_command(plant, batch))
            .await?;
        let sensor = session
            .declare_publisher(keys.batch_sensor(plant, batch))
            .congestion_control(CongestionControl::Block)
            .await?;
        let (joins, joins_rx) = mpsc::unbounded_channel();
        let (control, control_rx) = mpsc::unbounded_channel();
        let group = Group {
            members: Vec::new(),
            sensor,
            counters,
            rounds_since_yield: 0,
        };
        let task = tokio::spawn(group.run(commands, joins_rx, control_rx));
        Ok(Self {
            joins,
            control,
            task,
        })
    }

    /// Whether its task still runs (it ends only if it panicked).
    pub fn is_alive(&self) -> bool {
        !self.task.is_finished()
    }

    /// Hands a run to the batch; `false` when the batch's task is gone.
    pub fn join(&self, member: Member) -> bool {
        self.joins.send(member).is_ok()
    }
}

/// The batch's task's state.
struct Group {
    members: Vec<Member>,
    sensor: zenoh::pubsub::Publisher<'static>,
    counters: Arc<PlantCounters>,
    rounds_since_yield: usize,
}

impl Group {
    async fn run(
        mut self,
        commands: FifoSub,
        mut joins: mpsc::UnboundedReceiver<Member>,
        mut control: mpsc::UnboundedReceiver<(String, Vec<u8>)>,
    ) {
        loop {
            self.settle();
            let deadline = self
                .members
                .iter()
                .filter(|m| m.waits())
                .filter_map(|m| m.awaiting.map(|(_, due)| due))
                .min();
            let due = async {
                match deadline {
                    Some(due) => tokio::time::sleep_until(due.into()).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                member = joins.recv() => match member {
                    Some(member) => self.join(member),
                    None => break,
                },
                sample = commands.recv_async() => match sample {
                    Ok(sample) => self.on_commands(&sample),
                    Err(_) => break,
                },
                event = control.recv() => {
                    if let Some((run, payload)) = event {
                        self.on_control(&run, &payload);
                    }
                }
                _ = due => self.on_deadline(Instant::now()),
            }
            // A controller in this same session answers inside our own
            // `put`: yield now and then (see `single::run_plant`), every 16
            // rounds (a yield costs a syscall; each round reads the queue).
            if self.rounds_since_yield >= YIELD_EVERY_ROUNDS {
                self.rounds_since_yield = 0;
                tokio::task::yield_now().await;
            }
        }
        for mut member in self.members.drain(..) {
            let end = Ending::new(Outcome::Stopped, "the plant service is shutting down");
            member.lp.finish(&member.ch, end);
        }
    }

    fn join(&mut self, member: Member) {
        let _ = member
            .ch
            .put_status(member.lp.status(crate::run::Phase::Running, None, None));
        self.members.push(member);
    }

    /// A command batch: each frame to the member it answers.
    fn on_commands(&mut self, sample: &zenoh::sample::Sample) {
        let payload = sample.payload().to_bytes();
        self.counters
            .traffic
            .received(FrameKey::Command, payload.len());
        let Ok(batch) = decode::<CommandBatch>(&payload) else {
            self.counters.bad_payloads.fetch_add(1, Ordering::Relaxed);
            return;
        };
        for frame in batch.frames {
            // A member that has ended (or another batch's run) is not here:
            // a late answer, dropped as one would be on a run's own key.
            let Some(member) = self.members.iter_mut().find(|m| m.lp.run_id == frame.run) else {
                continue;
            };
            if !member.waits() {
                continue;
            }
            member.answer = member.lp.command_frame(frame);
        }
    }

    fn on_control(&mut self, run: &str, payload: &[u8]) {
        if let Some(member) = self.members.iter_mut().find(|m| m.lp.run_id == run) {
            if member.lp.is_stop(payload) {
                member.answer = Some(Wait::Stop);
            }
        }
    }

    fn on_deadline(&mut self, now: Instant) {
        for member in self.members.iter_mut().filter(|m| m.waits()) {
            if member.awaiting.is_some_and(|(_, due)| due <= now) {
                member.answer = Some(Wait::Missing);
            }
        }
    }

    /// Once no member waits for its command: steps each that has its
    /// answer, ends those that are done, and sends the next round.
    fn settle(&mut self) {
        if self.members.is_empty() || self.members.iter().any(Member::waits) {
            return;
        }
        let mut i = 0;
        while i < self.members.len() {
            let member = &mut self.members[i];
            let stepped = match member.answer.take() {
                Some(wait) => {
                    let now = Instant::now();
                    let (sent, due) = member.awaiting.take().unwrap_or((now, now));
                    member
                        .lp
                        .judge(wait, sent, due)
                        .and_then(|u| member.lp.actuate(u))
                }
                None => Ok(()),
            };
            let end = match stepped {
                Err(end) => Some(end),
                Ok(()) if member.lp.runner.step() == member.lp.total_steps => {
                    Some(Ending::FINISHED)
                }
                Ok(()) => member.lp.publish_truth(&member.ch, false).err(),
            };
            match end {
                Some(end) => {
                    let mut member = self.members.remove(i);
                    member.lp.finish(&member.ch, end);
                }
                None => i += 1,
            }
        }
        if self.members.is_empty() {
            return;
        }
        let frames = self
            .members
            .iter_mut()
            .map(|m| m.lp.sensor_frame())
            .collect();
        let payload = encode(&SensorBatch {
            v: CONTRACT_VERSION,
            frames,
        });
        let bytes = payload.len();
        if let Err(e) = self.sensor.put(payload).wait() {
            for mut member in self.members.drain(..) {
                member
                    .lp
                    .finish(&member.ch, publish_failed("sensor batch", &e));
            }
            return;
        }
        self.counters.traffic.sent(FrameKey::Sensor, bytes);
        self.rounds_since_yield += 1;
        let sent = Instant::now();
        let due = sent + self.members[0].lp.command_timeout();
        for member in &mut self.members {
            member.awaiting = Some((sent, due));
        }
    }
}

//! The runs of one controller stepped together (contract 2): every run of
//! the batch that has its command is stepped, then the next step's sensor
//! frames of all of them go in one [`SensorBatch`], and their commands come
//! back in one [`CommandBatch`]. The batch steps in the command key's zenoh
//! callback, on the thread that read the batch: no hop to another task, so
//! across processes a round wakes one thread a side instead of one a step
//! and a task. Each run keeps its own command deadline, statistics, truth,
//! status and control keys, and steps exactly as it would alone
//! ([`PlantLoop`]).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

use tokio::sync::oneshot;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait as _};

use super::steps::{publish_failed, ControlSink, PlantCounters, PlantLoop, RunChannels, Wait};
use crate::bus::keys::KeySpace;
use crate::bus::messages::{decode_v2, encode, CommandBatch, SensorBatch, CONTRACT_VERSION};
use crate::bus::session::BusError;
use crate::bus::traffic::FrameKey;
use crate::observe::lock;
use crate::run::Ending;

/// At most this many events are handled on the thread that delivered the
/// first: a controller in this same session answers inside our own `put`,
/// so a run would otherwise go to its end inside one callback, and the
/// thread it was delivered on never gets back to its own work. The rest go
/// on on a blocking thread of the service's runtime, until the queue is
/// empty: on a worker, polls that long keep the runtime from its I/O (it
/// looks for events once every 61 polls), and the REST API beside it
/// answered in 0.25–0.4 s instead of 5–8 ms with eight runs going.
const INLINE_EVENTS: usize = 16;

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

/// What happens to a batch.
enum Event {
    Join(Box<Member>),
    Commands(ZBytes),
    Control(String, Vec<u8>),
    /// The clock: commands past their deadline are missing.
    Tick,
}

/// A batch's state and the events not yet handled. Whoever delivers an
/// event handles the queue unless another thread (or this one, further up
/// its stack) already does; that one then handles it too.
struct Shared {
    group: Mutex<Group>,
    inbox: Mutex<VecDeque<Event>>,
    busy: AtomicBool,
    runtime: tokio::runtime::Handle,
}

impl Shared {
    fn deliver(self: &Arc<Self>, event: Event) {
        lock(&self.inbox).push_back(event);
        self.drain(INLINE_EVENTS);
    }

    /// Handles the queue, at most `limit` events here before the rest go to
    /// a blocking thread.
    fn drain(self: &Arc<Self>, limit: usize) {
        let mut handled = 0;
        loop {
            if self.busy.swap(true, Ordering::AcqRel) {
                return;
            }
            loop {
                // Not in the loop's condition: its guard would live through
                // the body, where a controller in this process delivers again.
                let next = lock(&self.inbox).pop_front();
                let Some(event) = next else { break };
                lock(&self.group).handle(event);
                handled += 1;
                if handled >= limit {
                    self.busy.store(false, Ordering::Release);
                    let shared = self.clone();
                    self.runtime
                        .spawn_blocking(move || shared.drain(usize::MAX));
                    return;
                }
            }
            self.busy.store(false, Ordering::Release);
            // An event that came after the queue looked empty, and before
            // `busy` was let go, has nobody else to handle it.
            if lock(&self.inbox).is_empty() {
                return;
            }
        }
    }
}

/// A batch of the plant service: its command key and its clock.
pub(super) struct Batch {
    shared: Arc<Shared>,
    _commands: zenoh::pubsub::Subscriber<()>,
    clock: tokio::task::JoinHandle<()>,
}

impl Drop for Batch {
    fn drop(&mut self) {
        self.clock.abort();
    }
}

impl Batch {
    /// Declares batch `batch`'s keys on plant `plant`; its clock ticks every
    /// tenth of `command_timeout` (a missing command is declared at most
    /// that late).
    pub async fn declare(
        session: &Session,
        keys: &KeySpace,
        plant: &str,
        batch: &str,
        counters: Arc<PlantCounters>,
        command_timeout: Duration,
    ) -> Result<Self, BusError> {
        let sensor = session
            .declare_publisher(keys.batch_sensor(plant, batch))
            .congestion_control(CongestionControl::Block)
            .await?;
        let shared = Arc::new(Shared {
            group: Mutex::new(Group {
                members: Vec::new(),
                sensor,
                counters,
            }),
            inbox: Mutex::default(),
            busy: AtomicBool::new(false),
            runtime: tokio::runtime::Handle::current(),
        });
        let to_batch = Arc::downgrade(&shared);
        let commands = session
            .declare_subscriber(keys.batch_command(plant, batch))
            .callback(move |sample| {
                if let Some(shared) = to_batch.upgrade() {
                    shared.deliver(Event::Commands(sample.payload().clone()));
                }
            })
            .await?;
        let ticking = Arc::downgrade(&shared);
        let clock = tokio::spawn(async move {
            let mut tick =
                tokio::time::interval((command_timeout / 10).max(Duration::from_millis(1)));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tick.tick().await;
                match ticking.upgrade() {
                    Some(shared) => shared.deliver(Event::Tick),
                    None => break,
                }
            }
        });
        Ok(Self {
            shared,
            _commands: commands,
            clock,
        })
    }

    /// Whether its clock still runs (it stops only if it panicked).
    pub fn is_alive(&self) -> bool {
        !self.clock.is_finished()
    }

    /// Where a member's control events go (it holds the batch weakly: a
    /// member's keys are the batch's own).
    pub fn control_sink(&self) -> ControlSink {
        let shared: Weak<Shared> = Arc::downgrade(&self.shared);
        Arc::new(move |run, payload| {
            if let Some(shared) = shared.upgrade() {
                shared.deliver(Event::Control(run, payload));
            }
        })
    }

    /// Hands a run to the batch.
    pub fn join(&self, member: Member) {
        self.shared.deliver(Event::Join(Box::new(member)));
    }
}

/// A batch's state.
struct Group {
    members: Vec<Member>,
    sensor: zenoh::pubsub::Publisher<'static>,
    counters: Arc<PlantCounters>,
}

impl Group {
    /// An event, then the round it completes.
    fn handle(&mut self, event: Event) {
        match event {
            Event::Join(member) => self.join(*member),
            Event::Commands(payload) => self.on_commands(&payload.to_bytes()),
            Event::Control(run, payload) => self.on_control(&run, &payload),
            Event::Tick => self.on_deadline(Instant::now()),
        }
        self.settle();
    }

    fn join(&mut self, member: Member) {
        let _ = member
            .ch
            .put_status(member.lp.status(crate::run::Phase::Running, None, None));
        self.members.push(member);
    }

    /// A command batch: each frame to the member it answers.
    fn on_commands(&mut self, payload: &[u8]) {
        self.counters
            .traffic
            .received(FrameKey::Command, payload.len());
        let Ok(batch) = decode_v2::<CommandBatch>(payload) else {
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
                Ok(()) => None,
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
        let sent = Instant::now();
        let due = sent + self.members[0].lp.command_timeout();
        for member in &mut self.members {
            member.awaiting = Some((sent, due));
        }
        // The truth that is due goes while the controller steps the laws:
        // off the round's critical path. A run that cannot publish it ends
        // here (its frame of this round is answered to nobody).
        let mut i = 0;
        while i < self.members.len() {
            let member = &mut self.members[i];
            match member.lp.publish_truth(&member.ch, false) {
                Ok(()) => i += 1,
                Err(end) => {
                    let mut member = self.members.remove(i);
                    member.lp.finish(&member.ch, end);
                }
            }
        }
    }
}

//! Laws served by other controller services on the bus: a kind no built-in
//! law has (`"my_mpc"`, a user's own, e.g. from the Python controller kit)
//! runs on the service that offers it. This service still orchestrates the
//! run — it chooses the plant, tells the observers, watches the run and
//! keeps its report — but the served controller closes the loop: it reads
//! the run's `sensor` frames and puts its `command` frames itself, so a
//! step costs no extra hop. This side pairs each sensor frame with the
//! command that answered it ([`ServedSteps`]), for the run's record and
//! telemetry.
//!
//! The hand-over, in order: who serves the kind ([`ControllerService::served_kinds`]),
//! the law request to the first that does (by id), whose reply comes once
//! it has declared its sensor subscriber; only then is the plant asked.

use std::collections::{BTreeMap, VecDeque};

use super::error::StartError;
use super::service::{ControllerService, QUERY_TIMEOUT};
use crate::bus::messages::{
    decode, encode, CommandFrame, KindsReply, LawRequest, ModelInfo, RunReply, VERSION,
};
use crate::bus::session::BusError;
use crate::control::{ControllerKind, LawSignals};
use crate::error::FieldError;
use crate::reference::ReferenceSpec;
use crate::scenario::ResolvedRun;

impl ControllerService {
    /// Every controller service on the bus that serves kinds, with its
    /// kinds, by id. A reply that does not decode is counted and left out.
    pub async fn served_kinds(&self) -> Result<Vec<KindsReply>, BusError> {
        let replies = self
            .session
            .get(self.keys.all_controller_kinds())
            .timeout(QUERY_TIMEOUT)
            .await?;
        let mut served = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else { continue };
            match decode::<KindsReply>(&sample.payload().to_bytes()) {
                Ok(kinds) => served.push(kinds),
                Err(_) => {
                    self.counters
                        .bad_payloads
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
        }
        served.sort_by(|a, b| a.controller.cmp(&b.controller));
        served.dedup_by(|a, b| a.controller == b.controller);
        Ok(served)
    }

    /// The controller service that serves `kind`: the first by id of those
    /// that offer it; else an error that names what is offered.
    pub(super) async fn server_of(&self, kind: &str) -> Result<String, StartError> {
        let served = self.served_kinds().await?;
        if let Some(s) = served
            .iter()
            .find(|s| s.kinds.iter().any(|k| k.name == kind))
        {
            return Ok(s.controller.clone());
        }
        let offered: Vec<String> = served
            .iter()
            .flat_map(|s| {
                s.kinds
                    .iter()
                    .map(move |k| format!("{} by {}", k.name, s.controller))
            })
            .collect();
        Err(StartError::NoServedKind {
            kind: kind.to_string(),
            prefix: self.keys.prefix().to_string(),
            built: ControllerKind::ALL.map(|k| k.name()).join(", "),
            served: match offered.is_empty() {
                true => "none".to_string(),
                false => offered.join(", "),
            },
        })
    }

    /// Hands run `run`'s law to `server`; its refusal names the field
    /// (under `controller.` unless it is the run's id).
    pub(super) async fn hand_over(
        &self,
        server: &str,
        run: &str,
        plant: &str,
        resolved: &ResolvedRun,
        model: &ModelInfo,
    ) -> Result<(), StartError> {
        let request = law_request(run, plant, resolved, model);
        let failed = |source| StartError::LawFailed {
            controller: server.to_string(),
            source,
        };
        let replies = self
            .session
            .get(self.keys.controller_runs(server))
            .payload(encode(&request))
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(|e| failed(e.into()))?;
        let reply = tokio::time::timeout(QUERY_TIMEOUT, replies.recv_async())
            .await
            .ok()
            .and_then(Result::ok)
            .ok_or_else(|| {
                failed(BusError::Protocol(format!(
                    "controller service `{server}` did not answer the law request"
                )))
            })?;
        let sample = reply.result().map_err(|e| {
            failed(BusError::Protocol(format!(
                "controller service `{server}` answered the law request with an error: {e:?}"
            )))
        })?;
        let answer: RunReply = decode(&sample.payload().to_bytes()).map_err(|source| {
            failed(BusError::Codec {
                what: format!("controller service `{server}`'s answer to the law request"),
                source,
            })
        })?;
        match answer.rejection() {
            None => {
                self.until_law_listens(run).await?;
                Ok(())
            }
            Some(e) if e.field == "run" || e.field.starts_with("controller") => Err(e.into()),
            Some(e) => Err(FieldError::new(
                format!("controller.{}", e.field),
                format!("controller service `{server}`: {}", e.reason),
            )
            .into()),
        }
    }
}

impl ControllerService {
    /// Waits (at most [`LISTEN_WAIT`]) until this session sees a subscriber
    /// of another session on the run's sensor key: the served law's, which
    /// it declared before it replied. Where the plant shares this session
    /// (`aic up`), the plant's first frame then cannot miss it; elsewhere a
    /// first frame it missed is a command the plant counts as missing.
    async fn until_law_listens(&self, run: &str) -> Result<(), StartError> {
        let probe = self
            .session
            .declare_publisher(self.keys.sensor(run))
            .allowed_destination(zenoh::sample::Locality::Remote)
            .await
            .map_err(BusError::from)?;
        let until = tokio::time::Instant::now() + LISTEN_WAIT;
        while tokio::time::Instant::now() < until {
            if probe.matching_status().await.is_ok_and(|m| m.matching()) {
                return Ok(());
            }
            tokio::time::sleep(std::time::Duration::from_millis(2)).await;
        }
        tracing::warn!(
            run,
            "the served law's sensor subscriber is not seen here yet"
        );
        Ok(())
    }
}

/// How long a start waits to see the served law's sensor subscriber.
const LISTEN_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// What a served law is told of its run.
fn law_request(run: &str, plant: &str, resolved: &ResolvedRun, model: &ModelInfo) -> LawRequest {
    let p = resolved.parameters();
    let c = &resolved.controller;
    LawRequest {
        v: VERSION,
        run: run.to_string(),
        kind: resolved.kind.to_string(),
        plant: plant.to_string(),
        model: model.name.clone(),
        n_x: c.n_x,
        n_u: c.n_u,
        dt_s: p.dt_s,
        steps: p.steps,
        x0: p.x0,
        reference: p.reference,
        state_bound: p.state_bound,
        q: c.q.clone(),
        r: c.r.clone(),
        u_max: c.u_max.clone(),
        spec: resolved.spec.clone(),
    }
}

/// One sensor frame's step, waiting for its command.
struct Awaiting {
    step: u64,
    t_s: f64,
    x: Option<Vec<f64>>,
    age_steps: u64,
}

/// A step of a served run, paired: the sample the law was sent and the command it answered with.
pub(super) struct ServedStep<'a> {
    pub step: u64,
    pub t_s: f64,
    /// How old the sample the law was sent is (0 when fresh or lost).
    pub age_steps: u64,
    pub command: CommandFrame,
    pub signals: &'a LawSignals,
}

/// This side's view of a served law's steps: sensor frames (from the
/// plant) and command frames (from the served controller) arrive on two
/// links in either order; each step is told once both are in, in step order.
pub(super) struct ServedSteps {
    n_u: usize,
    reference: ReferenceSpec,
    awaiting: VecDeque<Awaiting>,
    commands: BTreeMap<u64, CommandFrame>,
    /// The last sample the law was sent (what it acts on while samples are lost).
    held: Option<Vec<f64>>,
    signals: LawSignals,
    /// The next step a command may be for.
    next_command: u64,
}

impl ServedSteps {
    pub fn new(resolved: &ResolvedRun) -> Self {
        let (n_x, n_u) = (resolved.scenario.x0.len(), resolved.controller.n_u);
        Self {
            n_u,
            reference: resolved.scenario.reference.clone(),
            awaiting: VecDeque::new(),
            commands: BTreeMap::new(),
            held: None,
            signals: LawSignals::new(n_x, n_u),
            next_command: 0,
        }
    }

    /// The sensor frame of `step` as the law was sent it.
    pub fn sensor(&mut self, step: u64, t_s: f64, sample: Option<crate::aic::Sample<'_>>) {
        self.awaiting.push_back(Awaiting {
            step,
            t_s,
            x: sample.map(|s| s.x.to_vec()),
            age_steps: sample.map_or(0, |s| s.age_steps),
        });
    }

    /// A command frame of the law; `false` when it cannot be one (a step
    /// answered already, or one no sensor frame can still come for soon).
    pub fn command(&mut self, frame: CommandFrame) -> bool {
        if frame.step < self.next_command || self.commands.contains_key(&frame.step) {
            return false;
        }
        self.commands.insert(frame.step, frame);
        true
    }

    /// The next step whose sample and command are both in, if any; `told`
    /// sees it with the signals the law acted on (a lost sample's are the
    /// last one's, marked estimated). A command of the wrong length, or
    /// one that never came, is recorded as NaN: the plant did not apply it.
    pub fn next_paired(&mut self, mut told: impl FnMut(ServedStep<'_>)) -> Option<()> {
        let step = self.awaiting.front()?.step;
        let mut command = match self.commands.remove(&step) {
            Some(command) => command,
            // The law answers in step order: a command for a later step
            // means this one's never came (the plant went on without it).
            None if self
                .commands
                .keys()
                .next()
                .is_some_and(|&later| later > step) =>
            {
                CommandFrame {
                    v: VERSION,
                    run: String::new(),
                    step,
                    u: Vec::new(),
                    diverged: None,
                }
            }
            None => return None,
        };
        let awaiting = self.awaiting.pop_front()?;
        self.next_command = step + 1;
        let estimated = awaiting.x.is_none();
        if let Some(x) = awaiting.x {
            self.held = Some(x);
        }
        match &self.held {
            Some(x) => self
                .signals
                .observe(x, &self.reference, awaiting.t_s, estimated),
            None => {
                let zeros = vec![0.0; self.signals.x_s.len()];
                self.signals
                    .observe(&zeros, &self.reference, awaiting.t_s, true)
            }
        }
        if command.diverged.is_none() && command.u.len() != self.n_u {
            command.u = vec![f64::NAN; self.n_u];
        }
        match command.u.len() == self.n_u {
            true => self.signals.u.copy_from_slice(&command.u),
            // A diverged step's command is empty: nothing acted.
            false => self.signals.u.fill(f64::NAN),
        }
        told(ServedStep {
            step,
            t_s: awaiting.t_s,
            age_steps: awaiting.age_steps,
            command,
            signals: &self.signals,
        });
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aic::Sample;
    use crate::scenario::RunSpec;

    fn frame(step: u64, u: Vec<f64>) -> CommandFrame {
        CommandFrame {
            v: VERSION,
            run: "r".into(),
            step,
            u,
            diverged: None,
        }
    }

    #[test]
    fn steps_pair_in_step_order_whichever_frame_comes_first() {
        let resolved = RunSpec::new("simo", 1.0, 1.0, 0).resolve().unwrap();
        let mut steps = ServedSteps::new(&resolved);
        let mut told = Vec::new();
        // The command of step 0 before its sensor frame; step 1's sample lost.
        assert!(steps.command(frame(0, vec![1.5])));
        assert!(steps.next_paired(|_| ()).is_none());
        steps.sensor(
            0,
            0.0,
            Some(Sample {
                x: &[0.25, -0.5],
                age_steps: 0,
            }),
        );
        steps.sensor(1, 0.001, None);
        while steps
            .next_paired(|s| {
                told.push((
                    s.step,
                    s.signals.x_s.clone(),
                    s.signals.estimated,
                    s.command.u.clone(),
                ))
            })
            .is_some()
        {}
        assert_eq!(told, vec![(0, vec![0.25, -0.5], false, vec![1.5])]);
        // A second command for a step: refused; a wrong length: NaN.
        assert!(!steps.command(frame(0, vec![2.0])));
        assert!(steps.command(frame(1, vec![1.0, 2.0])));
        steps.next_paired(|s| {
            told.push((
                s.step,
                s.signals.x_s.clone(),
                s.signals.estimated,
                s.command.u.clone(),
            ))
        });
        let (step, x_s, estimated, u) = &told[1];
        assert_eq!(
            (*step, x_s.as_slice(), *estimated),
            (1, &[0.25, -0.5][..], true)
        );
        assert!(u.len() == 1 && u[0].is_nan());
        // Step 2's command never came; step 3's did: step 2 is told as NaN.
        steps.sensor(2, 0.002, None);
        steps.sensor(3, 0.003, None);
        assert!(steps.command(frame(3, vec![0.5])));
        let mut late = Vec::new();
        while steps
            .next_paired(|s| late.push((s.step, s.command.u.clone())))
            .is_some()
        {}
        assert_eq!(late.len(), 2);
        assert!(late[0].0 == 2 && late[0].1[0].is_nan());
        assert_eq!(late[1], (3, vec![0.5]));
        let x_d = resolved.scenario.reference.value(0.001);
        let mut signals = LawSignals::new(2, 1);
        signals.observe(&[0.25, -0.5], &resolved.scenario.reference, 0.001, true);
        assert_eq!(signals.x_d, x_d);
    }
}

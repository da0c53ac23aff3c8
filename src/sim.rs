//! The in-process lockstep loop: plant, links and controller in one thread, no
//! bus. It is the reference every other path must reproduce to the bit, and
//! the fastest way to run an experiment.
//!
//! The plant side ([`PlantRunner`]) and the controller side are kept apart
//! exactly as they are over the bus: the plant draws its links, produces a
//! sensor frame (`None` when the sensor link dropped it), takes the command
//! (or a lost command) and integrates. The controller only sees the frame.

use std::sync::Arc;

use crate::aic::{Sample, Telemetry};
use crate::control::{ControlLaw, LawContext};
use crate::link::{Fate, Link, LinkSpec, OnLoss};
use crate::model::PlantCatalog;
use crate::plants::{Plant, Rk4};
use crate::reference::ReferenceSpec;
use crate::rng::{stream, Stream};
use crate::run::{EndOfStep, Ending, Outcome};
use crate::scenario::{FieldError, NetworkLinks, ResolvedRun, RunSpec};

pub use crate::run::trajectory::{metrics_kind, LinksStats, RunMetrics, Trajectory, TruthView};

/// The packets a link has in flight, by the step they were sent: a ring of
/// `delay_steps + jitter_steps + 1` slots of `width` numbers each, so the
/// link itself carries only the step (and a packet arriving late is read
/// from here). A slot may hold nothing (a step without a command).
#[derive(Debug, Clone)]
struct SentRing {
    width: usize,
    values: Vec<f64>,
    present: Vec<bool>,
}

impl SentRing {
    fn new(spec: &LinkSpec, width: usize) -> Self {
        let slots = spec.delay_steps() as usize + spec.jitter_steps() as usize + 1;
        Self {
            width,
            values: vec![0.0; slots * width],
            present: vec![false; slots],
        }
    }
    fn slot(&self, step: u64) -> usize {
        (step % self.present.len() as u64) as usize
    }
    fn put(&mut self, step: u64, value: Option<&[f64]>) {
        let i = self.slot(step);
        self.present[i] = value.is_some();
        if let Some(v) = value {
            self.values[i * self.width..(i + 1) * self.width].copy_from_slice(v);
        }
    }
    /// The value sent at `step` (at most `slots − 1` steps ago).
    fn get(&self, step: u64) -> Option<&[f64]> {
        let i = self.slot(step);
        self.present[i].then(|| &self.values[i * self.width..(i + 1) * self.width])
    }
}

/// The plant a [`PlantRunner`] steps: borrowed for a loop that owns it
/// (in process), or shared for a runner that outlives its caller's borrow
/// (a plant service stepping many runs on one task).
enum PlantRef<'p> {
    Borrowed(&'p dyn Plant),
    Shared(Arc<dyn Plant>),
}

impl<'p> std::ops::Deref for PlantRef<'p> {
    type Target = dyn Plant + 'p;
    fn deref(&self) -> &Self::Target {
        match self {
            Self::Borrowed(plant) => *plant,
            Self::Shared(plant) => plant.as_ref(),
        }
    }
}

/// The plant side of one run: state, integrator and both links.
pub struct PlantRunner<'p> {
    plant: PlantRef<'p>,
    reference: std::borrow::Cow<'p, ReferenceSpec>,
    x: Vec<f64>,
    x_d: Vec<f64>,
    rk4: Rk4,
    sensor_link: Link,
    actuator_link: Link,
    sensor_sent: SentRing,
    actuator_sent: SentRing,
    dt_s: f64,
    step: usize,
    u_applied: Vec<f64>,
    g: Vec<f64>,
    x_before: Vec<f64>,
    /// The sample the sensor link delivered this step: its step and its state.
    sensor_delivery: Option<u64>,
    sensor_sample: Vec<f64>,
    sensor_lost: bool,
    /// What the actuator applies on a step without a fresh command.
    actuator_on_loss: OnLoss,
}

impl PlantRunner<'static> {
    /// A runner that owns what it steps (the same steps as [`PlantRunner::new`]).
    pub fn shared(
        plant: Arc<dyn Plant>,
        reference: ReferenceSpec,
        x0: &[f64],
        dt_s: f64,
        links: NetworkLinks,
        seed: u64,
    ) -> Self {
        let reference = std::borrow::Cow::Owned(reference);
        PlantRunner::build(PlantRef::Shared(plant), reference, x0, dt_s, links, seed)
    }
}

impl<'p> PlantRunner<'p> {
    pub fn new(
        plant: &'p dyn Plant,
        reference: &'p ReferenceSpec,
        x0: &[f64],
        dt_s: f64,
        links: NetworkLinks,
        seed: u64,
    ) -> Self {
        let reference = std::borrow::Cow::Borrowed(reference);
        Self::build(PlantRef::Borrowed(plant), reference, x0, dt_s, links, seed)
    }

    fn build(
        plant: PlantRef<'p>,
        reference: std::borrow::Cow<'p, ReferenceSpec>,
        x0: &[f64],
        dt_s: f64,
        links: NetworkLinks,
        seed: u64,
    ) -> Self {
        let (n_x, n_u) = (plant.n_x(), plant.n_u());
        Self {
            plant,
            reference,
            x: x0.to_vec(),
            x_d: vec![0.0; x0.len()],
            rk4: Rk4::new(n_x, n_u),
            sensor_link: Link::sensor(links.sensor, seed),
            actuator_link: Link::actuator(links.actuator, seed),
            sensor_sent: SentRing::new(&links.sensor, n_x),
            actuator_sent: SentRing::new(&links.actuator, n_u),
            dt_s,
            step: 0,
            u_applied: vec![0.0; n_u],
            g: vec![0.0; n_x * n_u],
            x_before: x0.to_vec(),
            sensor_delivery: None,
            sensor_sample: x0.to_vec(),
            sensor_lost: false,
            actuator_on_loss: links.actuator.on_loss(),
        }
    }

    pub fn step(&self) -> usize {
        self.step
    }
    /// Time of the current step, `k Δt` (multiplied, not accumulated, so that
    /// every side computes the same bits).
    pub fn t_s(&self) -> f64 {
        self.step as f64 * self.dt_s
    }
    pub fn x(&self) -> &[f64] {
        &self.x
    }
    /// The command the actuator applied at the last step (zeros before the first).
    pub fn u_applied(&self) -> &[f64] {
        &self.u_applied
    }

    /// What the sensor link delivers to the controller this step: the
    /// freshest sample that arrived, with its age, or `None` (lost, or
    /// nothing new due). Sends this step's state into the link first.
    pub fn sense(&mut self) -> Option<Sample<'_>> {
        let k = self.step as u64;
        self.sensor_sent.put(k, Some(&self.x));
        self.sensor_lost = self.sensor_link.send(k, ()) == Fate::Lost;
        self.sensor_delivery = self.sensor_link.receive(k).map(|d| d.sent_step);
        let measured = self.sensor_delivery?;
        let x = self.sensor_sent.get(measured)?;
        self.sensor_sample.copy_from_slice(x);
        Some(Sample {
            x: &self.sensor_sample,
            age_steps: k - measured,
        })
    }

    /// Sends the command of the current step (`None`: it never came) into
    /// the actuator link, applies what the link delivers (when nothing fresh
    /// arrives: zero, as after a dropout in the paper, or the last command
    /// applied with the link's `on_loss: hold`), integrates to the
    /// next step and reports the step.
    pub fn actuate(&mut self, command: Option<&[f64]>) -> TruthView<'_> {
        let k = self.step as u64;
        let n_u = self.u_applied.len();
        self.actuator_sent
            .put(k, command.filter(|u| u.len() == n_u));
        let actuator_lost = self.actuator_link.send(k, ()) == Fate::Lost;
        let delivery = self.actuator_link.receive(k).map(|d| d.sent_step);
        let applied = delivery.and_then(|sent| self.actuator_sent.get(sent).map(|u| (sent, u)));
        let actuator_delay_steps = match applied {
            Some((sent, u)) => {
                self.u_applied.copy_from_slice(u);
                k - sent
            }
            None => {
                // `hold` keeps `u_applied` as the last step left it.
                if self.actuator_on_loss == OnLoss::Zero {
                    self.u_applied.fill(0.0);
                }
                0
            }
        };
        let t_s = self.t_s();
        self.reference.value_into(t_s, &mut self.x_d);
        self.plant.g(t_s, &self.x, &mut self.g);
        self.x_before.copy_from_slice(&self.x);
        self.rk4
            .step(&*self.plant, t_s, self.dt_s, &mut self.x, &self.u_applied);
        self.step += 1;
        TruthView {
            step: k,
            t_s,
            x: &self.x_before,
            x_d: &self.x_d,
            u_applied: &self.u_applied,
            sensor_dropped: self.sensor_delivery.is_none(),
            actuator_dropped: applied.is_none(),
            command_missing: command.is_none(),
            g: &self.g,
            sensor_lost: self.sensor_lost,
            actuator_lost,
            sensor_delay_steps: self.sensor_delivery.map_or(0, |m| k - m),
            actuator_delay_steps,
        }
    }

    /// What both links did so far.
    pub fn link_stats(&self) -> LinksStats {
        LinksStats {
            sensor: self.sensor_link.stats(),
            actuator: self.actuator_link.stats(),
        }
    }
}

/// Sees every step of an in-process run (the recorder hooks in here).
pub trait StepObserver {
    fn on_step(&mut self, truth: &TruthView<'_>, telemetry: Option<&Telemetry<'_>>);
}

/// An observer that does nothing.
pub struct NoObserver;
impl StepObserver for NoObserver {
    fn on_step(&mut self, _: &TruthView<'_>, _: Option<&Telemetry<'_>>) {}
}

#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// `finished`, or `diverged` with the reason (nothing else ends a run in process).
    pub ending: Ending,
    pub links: LinksStats,
    pub trajectory: Trajectory,
    pub metrics: RunMetrics,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Config(#[from] crate::aic::ConfigError),
    /// The run's model is one a plant service advertises: only that service,
    /// or a catalog holding the plant ([`simulate_plant`],
    /// [`PlantCatalog::simulate`]), can simulate it.
    #[error("model `{0}` is simulated by the plant service that advertises it, not here")]
    NoSimulator(String),
}

/// Runs a resolved spec in process.
pub fn simulate(run: &ResolvedRun) -> Result<RunResult, SimError> {
    simulate_observed(run, &mut NoObserver)
}

/// Runs a resolved spec in process, showing every step to `observer`.
pub fn simulate_observed(
    run: &ResolvedRun,
    observer: &mut dyn StepObserver,
) -> Result<RunResult, SimError> {
    let sc = &run.scenario;
    let plant = sc
        .plant
        .shared_simulator()
        .ok_or_else(|| SimError::NoSimulator(sc.name.clone()))?;
    simulate_plant(run, &plant, observer)
}

/// The controller a resolved run asks for, its weights (AIC's) drawn from
/// the run's seed; `None` for an open-loop run. `model` is the plant as the
/// controller side knows it, for the model-based baselines.
pub fn build_controller(
    run: &ResolvedRun,
    model: Option<Arc<dyn Plant>>,
) -> Result<Option<Box<dyn ControlLaw>>, SimError> {
    if run.spec.open_loop {
        return Ok(None);
    }
    build_law(run, model).map(Some)
}

/// The controller a resolved run asks for (open loop or not: the bus's
/// controller service always runs one), its weights drawn from the run's seed.
pub fn build_law(
    run: &ResolvedRun,
    model: Option<Arc<dyn Plant>>,
) -> Result<Box<dyn ControlLaw>, SimError> {
    let sc = &run.scenario;
    let c = &run.controller;
    let default_u_max = crate::aic::UMax::One(f64::INFINITY);
    let ctx = LawContext {
        n_x: c.n_x,
        n_u: c.n_u,
        dt_s: sc.dt_s,
        reference: &sc.reference,
        x0: &sc.x0,
        q: &c.q,
        r: &c.r,
        u_max: c.u_max.as_ref().unwrap_or(&default_u_max),
        // A held command is not a zero one: a law that plans for lost
        // commands acting as zero plans for none when the actuator holds.
        gamma_c: match run.links.actuator.on_loss() {
            crate::link::OnLoss::Zero => c.gamma_c,
            crate::link::OnLoss::Hold => 1.0,
        },
        actuator_delay_steps: c.actuator_delay_steps,
        model,
        vsm: match &sc.plant {
            crate::plants::PlantModel::Vsm(p) => Some(p.clone()),
            _ => None,
        },
    };
    let kind = match &run.kind {
        crate::control::KindName::Built(kind) => *kind,
        crate::control::KindName::Served(name) => {
            return Err(SimError::Config(FieldError::new(
                "controller.kind",
                format!(
                    "`{name}` is no built-in controller ({}): a controller service on the bus \
                     serves it, so it runs only over the bus (`aic up`, `POST /runs`)",
                    crate::control::ControllerKind::ALL
                        .map(|k| k.name())
                        .join(", ")
                ),
            )))
        }
    };
    let mut weights = stream(run.spec.seed, Stream::ControllerWeights);
    Ok(crate::control::build(kind, c, &ctx, &mut weights)?)
}

/// Runs a resolved spec in process on `plant` (which must have the run's
/// dimensions: a catalog's entry for an advertised model).
pub fn simulate_plant(
    run: &ResolvedRun,
    plant: &Arc<dyn Plant>,
    observer: &mut dyn StepObserver,
) -> Result<RunResult, SimError> {
    let sc = &run.scenario;
    let mut controller = build_controller(run, Some(plant.clone()))?;
    let mut result = run_loop(
        plant.as_ref(),
        &sc.x0,
        sc.dt_s,
        run.steps,
        run.links,
        run.spec.seed,
        EndOfStep::new(sc.state_bound),
        &sc.reference,
        controller.as_deref_mut().map(|c| c as &mut dyn ControlLaw),
        observer,
    );
    let finished = result.ending.outcome == Outcome::Finished;
    result.metrics =
        result
            .metrics
            .judged_as(metrics_kind(&sc.plant), &result.trajectory, finished);
    Ok(result)
}

/// The lockstep loop over any plant; `controller: None` runs open loop.
#[allow(clippy::too_many_arguments)]
pub fn run_loop(
    plant: &dyn Plant,
    x0: &[f64],
    dt_s: f64,
    steps: usize,
    links: NetworkLinks,
    seed: u64,
    end_of_step: EndOfStep,
    reference: &ReferenceSpec,
    mut controller: Option<&mut dyn ControlLaw>,
    observer: &mut dyn StepObserver,
) -> RunResult {
    let (n_x, n_u) = (plant.n_x(), plant.n_u());
    let mut runner = PlantRunner::new(plant, reference, x0, dt_s, links, seed);
    let mut tr = Trajectory::with_capacity(n_x, n_u, steps);
    let mut command = vec![0.0; n_u];
    let mut ending = Ending::FINISHED;
    for _ in 0..steps {
        let t_s = runner.t_s();
        let sample = runner.sense();
        if let Some(c) = controller.as_deref_mut() {
            let u = c.step_sample(t_s, sample);
            // A law's command of the wrong length is a bug in the law; the
            // loop sends zeros rather than panic.
            if u.len() == n_u {
                command.copy_from_slice(u);
            } else {
                command.fill(0.0);
            }
        }
        if let Some(reason) = end_of_step.command(&command) {
            ending = Ending::diverged(reason);
            break;
        }
        let truth = runner.actuate(Some(&command));
        tr.push_truth(&truth);
        tr.u.extend_from_slice(&command);
        match controller.as_deref_mut() {
            Some(c) => {
                let tel = c.telemetry();
                // Only a law with an estimate of `g` (AIC's `ĝ`) has one to keep.
                if tel.g_hat.len() == n_x * n_u {
                    tr.g_hat.extend_from_slice(tel.g_hat);
                }
                observer.on_step(&truth, Some(&tel));
            }
            None => observer.on_step(&truth, None),
        }
        if let Some(c) = controller.as_deref_mut() {
            c.acknowledge(truth.step, truth.u_applied);
        }
        if let Some(reason) = end_of_step.state(runner.x()) {
            ending = Ending::diverged(reason);
            break;
        }
    }
    let metrics = RunMetrics::of(&tr);
    RunResult {
        ending,
        links: runner.link_stats(),
        trajectory: tr,
        metrics,
    }
}

impl PlantCatalog {
    /// Runs a spec of any model of the catalog in this process, showing
    /// every step to `observer` (bit-identical to the same run over the bus).
    pub fn simulate_observed(
        &self,
        spec: &RunSpec,
        observer: &mut dyn StepObserver,
    ) -> Result<(ResolvedRun, RunResult), CatalogRunError> {
        let (run, plant) = self.resolve(spec)?;
        let result = simulate_plant(&run, &plant, observer)?;
        Ok((run, result))
    }

    /// [`Self::simulate_observed`] without an observer.
    pub fn simulate(&self, spec: &RunSpec) -> Result<(ResolvedRun, RunResult), CatalogRunError> {
        self.simulate_observed(spec, &mut NoObserver)
    }
}

/// Why a catalog run could not run.
#[derive(Debug, thiserror::Error)]
pub enum CatalogRunError {
    #[error(transparent)]
    Spec(#[from] FieldError),
    #[error(transparent)]
    Sim(#[from] SimError),
}

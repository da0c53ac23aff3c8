//! Controllers to hold AIC against: one interface ([`ControlLaw`]) that AIC
//! and every baseline implement, the kinds a run spec may name
//! ([`ControllerKind`]), and what a law is built from ([`LawContext`]).
//!
//! Pure like the rest of the core: a law sees, per step, the time, what
//! crossed the sensor link (a sample with its age, or nothing) and returns
//! the command; the reference it tracks was given at construction. Laws
//! that need a model (`lqr_kf`, `oracle_fl`, `vsm_droop`) get it in the
//! context and say so; AIC and `aic_hold` never see it.
//!
//! The baselines, a file each: [`pid`], [`lqr_kf`], [`oracle_fl`],
//! [`droop`]. AIC itself is [`crate::aic::Controller`]; `aic_hold` is AIC
//! with [`crate::aic::AicConfig::hold_on_loss`].

pub mod droop;
pub mod lqr_kf;
pub mod oracle_fl;
pub mod pid;

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::aic::{Sample, Telemetry, UMax};
use crate::error::FieldError;
use crate::plants::{Plant, VsmParams};
use crate::reference::ReferenceSpec;

/// Which controller a run uses. Absent in a spec: `aic`.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Default,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
    clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum ControllerKind {
    /// The paper's Actor-Identifier-Critic (model-free).
    #[default]
    Aic,
    /// AIC that holds the last sample on a lost one instead of using the
    /// identifier's prediction: the ablation of the paper's dropout handling.
    AicHold,
    /// A PID per input with anti-windup, the last sample held on a lost one.
    Pid,
    /// LQR on the model's linearisation along the reference, with a Kalman
    /// filter that predicts on a lost sample (model-based).
    LqrKf,
    /// Feedback linearisation with the true model: an upper bound, not a
    /// controller one could deploy without the model.
    OracleFl,
    /// The VSM's droop and damping law (virtual synchronous generator).
    VsmDroop,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 6] = [
        ControllerKind::Aic,
        ControllerKind::AicHold,
        ControllerKind::Pid,
        ControllerKind::LqrKf,
        ControllerKind::OracleFl,
        ControllerKind::VsmDroop,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Aic => "aic",
            ControllerKind::AicHold => "aic_hold",
            ControllerKind::Pid => "pid",
            ControllerKind::LqrKf => "lqr_kf",
            ControllerKind::OracleFl => "oracle_fl",
            ControllerKind::VsmDroop => "vsm_droop",
        }
    }

    /// Whether the law is built on the AIC controller (and takes its overrides).
    pub fn is_aic(self) -> bool {
        matches!(self, ControllerKind::Aic | ControllerKind::AicHold)
    }

    /// Whether the law needs the plant's true model on the controller side.
    pub fn needs_model(self) -> bool {
        matches!(
            self,
            ControllerKind::LqrKf | ControllerKind::OracleFl | ControllerKind::VsmDroop
        )
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = ();
    fn from_str(name: &str) -> Result<Self, ()> {
        Self::ALL.into_iter().find(|k| k.name() == name).ok_or(())
    }
}

/// The kind a run spec names: a built-in law, or one a controller service
/// on the bus serves (`"my_mpc"`: the run goes to the service that offers
/// it, see `bus::controller`). Written as the one name either way.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum KindName {
    Built(ControllerKind),
    /// A name no built-in law has, checked as a key chunk (the served
    /// controller's keys carry it).
    Served(String),
}

impl Default for KindName {
    fn default() -> Self {
        KindName::Built(ControllerKind::Aic)
    }
}

impl KindName {
    /// The built-in name, or a served kind's name once it is a valid key chunk.
    pub fn parse(name: &str) -> Result<Self, String> {
        if let Ok(kind) = name.parse::<ControllerKind>() {
            return Ok(KindName::Built(kind));
        }
        crate::error::check_chunk("controller kind", name).map_err(|e| e.to_string())?;
        Ok(KindName::Served(name.to_string()))
    }
    pub fn name(&self) -> &str {
        match self {
            KindName::Built(k) => k.name(),
            KindName::Served(name) => name,
        }
    }
    /// The built-in law, `None` for a served kind.
    pub fn built(&self) -> Option<ControllerKind> {
        match self {
            KindName::Built(k) => Some(*k),
            KindName::Served(_) => None,
        }
    }
    /// Whether the law is AIC's (and takes its overrides).
    pub fn is_aic(&self) -> bool {
        self.built().is_some_and(ControllerKind::is_aic)
    }
}

impl From<ControllerKind> for KindName {
    fn from(kind: ControllerKind) -> Self {
        KindName::Built(kind)
    }
}

impl std::fmt::Display for KindName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Serialize for KindName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for KindName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        KindName::parse(&name).map_err(serde::de::Error::custom)
    }
}

impl schemars::JsonSchema for KindName {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "KindName".into()
    }
    fn json_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let built = generator.subschema_for::<ControllerKind>();
        schemars::json_schema!({
            "description": "A built-in controller, or a kind a controller service on the bus serves.",
            "anyOf": [
                built,
                {
                    "description": "A kind no built-in law has, served by a controller service on the \
                                    bus (a key chunk: no `/ * $ ? #` or whitespace)",
                    "type": "string",
                    "minLength": 1,
                    "maxLength": 128,
                    "pattern": "^[^/*$?#\\s]+$",
                },
            ],
        })
    }
}

/// One controller of a run: per step, what crossed the sensor link in, the
/// command out.
pub trait ControlLaw: Send {
    /// One step at `t_s` (the law's next step, counted from 0) with the
    /// sample the sensor link delivered, or `None`. Returns the command.
    /// Must not panic on any sample: a wrong length or a non-finite entry
    /// counts as lost.
    fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64];
    /// What the law shows of itself after the last step. Fields a law does
    /// not have are empty slices (`g_hat`, `critic_weights`, …) or zero.
    fn telemetry(&mut self) -> Telemetry<'_>;
    /// The actuator's acknowledgement of step `step`: the command it applied
    /// then (the one sent, an older one a delay let through, zero or the
    /// held one when nothing arrived). It comes after the step and before
    /// the next one, in process from the simulator and over the bus on the
    /// next sensor frame (`u_applied_last_step`), so both run the same law.
    /// Only a law that models the plant uses it (`lqr_kf`'s filter); the
    /// rest keep this default, which ignores it.
    fn acknowledge(&mut self, _step: u64, _u_applied: &[f64]) {}
    /// Back to the state it was built in: the same steps give the same
    /// commands again.
    fn reset(&mut self);
    fn kind(&self) -> ControllerKind;
}

/// What a baseline is built from: the run's dimensions, step, reference,
/// cost and bound, and (for the model-based ones) the model.
#[derive(Clone)]
pub struct LawContext<'a> {
    pub n_x: usize,
    pub n_u: usize,
    pub dt_s: f64,
    pub reference: &'a ReferenceSpec,
    /// The run's initial state (where a rule linearises when it must pick
    /// a point before any sample arrived).
    pub x0: &'a [f64],
    /// State weights `Q` (diagonal, `n_x`) and command weights `R` (`n_u`),
    /// the ones the run's AIC would use.
    pub q: &'a [f64],
    pub r: &'a [f64],
    pub u_max: &'a UMax,
    /// The probability that a command acts, zero acting otherwise: the
    /// actuator link's mean delivery probability, or 1 when the actuator
    /// holds its last command (`lqr_kf` plans its gain for it).
    pub gamma_c: f64,
    /// The steps a command takes to act, as the actuator link is known to
    /// delay it (the run's assumed actuator delay; 0 without delay).
    pub actuator_delay_steps: u32,
    /// The true model, where the controller side knows it (presets, the
    /// suite, catalog plants); `None` for an advertised model.
    pub model: Option<Arc<dyn Plant>>,
    /// The machine of a VSM run.
    pub vsm: Option<VsmParams>,
}

impl LawContext<'_> {
    /// The model, or an error naming the law that needs it.
    pub fn require_model(&self, kind: ControllerKind) -> Result<Arc<dyn Plant>, FieldError> {
        self.model.clone().ok_or_else(|| {
            FieldError::new(
                "controller.kind",
                format!(
                    "`{kind}` needs the plant's model on the controller side; \
                     this run's model is only advertised by a plant service"
                ),
            )
        })
    }
}

/// The signals every baseline shows, kept in one place so that each law
/// fills them the same way, and its [`Telemetry`] (the AIC-only fields empty).
#[derive(Debug, Clone)]
pub struct LawSignals {
    /// The state the law acted on (the sample, or its estimate when lost).
    pub x_s: Vec<f64>,
    pub x_d: Vec<f64>,
    pub e: Vec<f64>,
    pub u: Vec<f64>,
    /// Whether `x_s` is an estimate (or a held sample) because the sample was lost.
    pub estimated: bool,
    /// The law's own objective this step (e.g. `êᵀQê + ûᵀRû`), shown where
    /// AIC shows its actor objective.
    pub objective: f64,
}

impl LawSignals {
    pub fn new(n_x: usize, n_u: usize) -> Self {
        Self {
            x_s: vec![0.0; n_x],
            x_d: vec![0.0; n_x],
            e: vec![0.0; n_x],
            u: vec![0.0; n_u],
            estimated: false,
            objective: 0.0,
        }
    }

    /// Sets `x_s`, `x_d(t)` and `e = x_s − x_d` from a state and the reference.
    pub fn observe(&mut self, x: &[f64], reference: &ReferenceSpec, t_s: f64, estimated: bool) {
        self.x_s.copy_from_slice(x);
        reference.value_into(t_s, &mut self.x_d);
        for ((e, x), d) in self.e.iter_mut().zip(&self.x_s).zip(&self.x_d) {
            *e = x - d;
        }
        self.estimated = estimated;
    }

    /// The stage cost `êᵀQê + ûᵀRû` of the last step into `objective`.
    pub fn stage_cost(&mut self, q: &[f64], r: &[f64]) {
        let qe: f64 = q.iter().zip(&self.e).map(|(q, e)| q * e * e).sum();
        let ru: f64 = r.iter().zip(&self.u).map(|(r, u)| r * u * u).sum();
        self.objective = qe + ru;
    }

    pub fn telemetry(&self) -> Telemetry<'_> {
        Telemetry {
            x_s: &self.x_s,
            x_d: &self.x_d,
            e: &self.e,
            u: &self.u,
            estimated: self.estimated,
            td_error: 0.0,
            value: 0.0,
            actor_objective: self.objective,
            actor_gradient_mean: 0.0,
            identifier_error: &[],
            identifier_updated: false,
            critic_weights: &[],
            g_hat: &[],
            x_hat_next: &[],
            sample_age_steps: 0,
            x_present: &[],
        }
    }
}

/// A sample the laws may use: the right length and finite (else lost).
pub fn usable<'s>(sample: Option<Sample<'s>>, n_x: usize) -> Option<Sample<'s>> {
    sample.filter(|s| s.x.len() == n_x && s.x.iter().all(|v| v.is_finite()))
}

/// `u` clipped into `±u_max` per input.
pub fn clip(u: &mut [f64], u_max: &UMax) {
    for (i, ui) in u.iter_mut().enumerate() {
        let b = u_max.of(i);
        *ui = ui.clamp(-b, b);
    }
}

/// AIC behind the [`ControlLaw`] interface, with the fresh controller kept
/// so that [`ControlLaw::reset`] restores its initial weights.
#[derive(Debug, Clone)]
pub struct AicLaw {
    controller: crate::aic::Controller,
    fresh: crate::aic::Controller,
}

impl AicLaw {
    pub fn new(controller: crate::aic::Controller) -> Self {
        Self {
            fresh: controller.clone(),
            controller,
        }
    }
    pub fn controller(&self) -> &crate::aic::Controller {
        &self.controller
    }
}

impl ControlLaw for AicLaw {
    fn step_sample(&mut self, t_s: f64, sample: Option<Sample<'_>>) -> &[f64] {
        self.controller.step_sample(t_s, sample)
    }
    fn telemetry(&mut self) -> Telemetry<'_> {
        self.controller.telemetry()
    }
    fn reset(&mut self) {
        self.controller.clone_from(&self.fresh);
    }
    fn kind(&self) -> ControllerKind {
        if self.controller.config().hold_on_loss {
            ControllerKind::AicHold
        } else {
            ControllerKind::Aic
        }
    }
}

/// Builds the law of `kind`. The AIC kinds take `aic` (already resolved,
/// with `hold_on_loss` set for `aic_hold`) and draw their weights from
/// `weight_rng`; the baselines are built from `ctx`.
pub fn build(
    kind: ControllerKind,
    aic: &crate::aic::AicConfig,
    ctx: &LawContext<'_>,
    weight_rng: &mut crate::rng::StreamRng,
) -> Result<Box<dyn ControlLaw>, FieldError> {
    Ok(match kind {
        ControllerKind::Aic | ControllerKind::AicHold => {
            let mut config = aic.clone();
            config.hold_on_loss = kind == ControllerKind::AicHold;
            Box::new(AicLaw::new(crate::aic::Controller::new(
                config,
                ctx.reference.clone(),
                weight_rng,
            )?))
        }
        ControllerKind::Pid => Box::new(pid::Pid::new(ctx)?),
        ControllerKind::LqrKf => Box::new(lqr_kf::LqrKf::new(ctx)?),
        ControllerKind::OracleFl => Box::new(oracle_fl::OracleFl::new(ctx)?),
        ControllerKind::VsmDroop => Box::new(droop::VsmDroop::new(ctx)?),
    })
}

//! What a run asks of one link, [`LinkSpec`]: a loss model (Bernoulli,
//! Gilbert–Elliott, or none) followed by a delay stage, as written in a run
//! spec's `"links"`, with its validation and its JSON Schema.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::FieldError;

/// Upper bound of `delay_steps`. A link queues every packet in flight, so the
/// bound also bounds the queue; 1000 steps is longer than any scenario's
/// settling horizon, so nothing a control study needs is refused.
pub const MAX_DELAY_STEPS: u32 = 1000;

/// Upper bound of `jitter_steps`, for the same reason as [`MAX_DELAY_STEPS`].
pub const MAX_JITTER_STEPS: u32 = 1000;

/// One link of a run: a loss stage, then a delay stage.
///
/// A packet sent at step `k` is either lost or arrives at step
/// `k + delay_steps + j`, `j` uniform in `0..=jitter_steps`. Each variant
/// carries the two delay fields itself (rather than sharing a flattened
/// struct) because serde cannot refuse unknown fields through `flatten`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum LinkSpec {
    /// Each packet gets through independently with probability `gamma`.
    Bernoulli {
        /// Probability that a packet gets through (the reliability `γ̄`), in [0, 1].
        #[schemars(range(min = 0.0, max = 1.0))]
        gamma: f64,
        /// Fixed delay of every packet that gets through, in control steps,
        /// 0..=1000 (`MAX_DELAY_STEPS`); 0 when absent.
        #[serde(default)]
        #[schemars(range(max = MAX_DELAY_STEPS))]
        delay_steps: u32,
        /// Extra delay drawn uniformly from 0..=`jitter_steps` per packet, so
        /// packets can overtake each other; 0..=1000 (`MAX_JITTER_STEPS`); 0 when absent.
        #[serde(default)]
        #[schemars(range(max = MAX_JITTER_STEPS))]
        jitter_steps: u32,
        /// What the actuator applies when no fresh command arrives this step:
        /// `zero` (the paper's) or `hold` (the last command applied, as
        /// most real actuators do). Only an actuator link has it.
        #[serde(default, skip_serializing_if = "OnLoss::is_zero")]
        on_loss: OnLoss,
    },
    /// Bursty loss: a two-state Markov chain (good, bad) with a loss
    /// probability in each state. The link starts in the good state; each
    /// step the packet is lost with the current state's probability, then the
    /// state moves on.
    GilbertElliott {
        /// Probability of moving from the good to the bad state in one step, in [0, 1].
        #[schemars(range(min = 0.0, max = 1.0))]
        p_gb: f64,
        /// Probability of moving from the bad to the good state in one step, in
        /// [0, 1]; a bad spell lasts `1 / p_bg` steps on average.
        #[schemars(range(min = 0.0, max = 1.0))]
        p_bg: f64,
        /// Probability that a packet is lost in the good state, in [0, 1].
        #[schemars(range(min = 0.0, max = 1.0))]
        loss_good: f64,
        /// Probability that a packet is lost in the bad state, in [0, 1].
        #[schemars(range(min = 0.0, max = 1.0))]
        loss_bad: f64,
        /// Fixed delay of every packet that gets through, in control steps,
        /// 0..=1000 (`MAX_DELAY_STEPS`); 0 when absent.
        #[serde(default)]
        #[schemars(range(max = MAX_DELAY_STEPS))]
        delay_steps: u32,
        /// Extra delay drawn uniformly from 0..=`jitter_steps` per packet, so
        /// packets can overtake each other; 0..=1000 (`MAX_JITTER_STEPS`); 0 when absent.
        #[serde(default)]
        #[schemars(range(max = MAX_JITTER_STEPS))]
        jitter_steps: u32,
        /// What the actuator applies when no fresh command arrives this step:
        /// `zero` (the paper's) or `hold` (the last command applied, as
        /// most real actuators do). Only an actuator link has it.
        #[serde(default, skip_serializing_if = "OnLoss::is_zero")]
        on_loss: OnLoss,
    },
    /// No loss, only delay.
    Delay {
        /// Fixed delay of every packet, in control steps, 0..=1000
        /// (`MAX_DELAY_STEPS`); 0 when absent.
        #[serde(default)]
        #[schemars(range(max = MAX_DELAY_STEPS))]
        delay_steps: u32,
        /// Extra delay drawn uniformly from 0..=`jitter_steps` per packet, so
        /// packets can overtake each other; 0..=1000 (`MAX_JITTER_STEPS`); 0 when absent.
        #[serde(default)]
        #[schemars(range(max = MAX_JITTER_STEPS))]
        jitter_steps: u32,
        /// What the actuator applies when no fresh command arrives this step:
        /// `zero` (the paper's) or `hold` (the last command applied, as
        /// most real actuators do). Only an actuator link has it.
        #[serde(default, skip_serializing_if = "OnLoss::is_zero")]
        on_loss: OnLoss,
    },
}

/// What an actuator applies on a step without a fresh command.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum OnLoss {
    /// Zero (the paper's actuator).
    #[default]
    Zero,
    /// The last command applied (zero before any arrived).
    Hold,
}

impl OnLoss {
    pub fn is_zero(&self) -> bool {
        *self == OnLoss::Zero
    }
    pub fn name(self) -> &'static str {
        match self {
            OnLoss::Zero => "zero",
            OnLoss::Hold => "hold",
        }
    }
}

/// What reaches a freshest-packet receiver per step ([`LinkSpec::fresh_delivery`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FreshDelivery {
    /// The long-run share of steps in which a fresh packet arrives.
    pub share: f64,
    /// The mean jitter, in steps, of the packets that arrive fresh.
    pub mean_jitter_steps: f64,
}

impl LinkSpec {
    /// Today's link: independent losses, no delay (what `gamma_s`/`gamma_c`
    /// stand for).
    pub fn bernoulli(gamma: f64) -> Self {
        LinkSpec::Bernoulli {
            on_loss: Default::default(),
            gamma,
            delay_steps: 0,
            jitter_steps: 0,
        }
    }

    /// The fixed part of the delay, in steps.
    pub fn delay_steps(&self) -> u32 {
        match *self {
            LinkSpec::Bernoulli { delay_steps, .. }
            | LinkSpec::GilbertElliott { delay_steps, .. }
            | LinkSpec::Delay { delay_steps, .. } => delay_steps,
        }
    }

    /// The largest extra delay a packet can draw, in steps.
    pub fn jitter_steps(&self) -> u32 {
        match *self {
            LinkSpec::Bernoulli { jitter_steps, .. }
            | LinkSpec::GilbertElliott { jitter_steps, .. }
            | LinkSpec::Delay { jitter_steps, .. } => jitter_steps,
        }
    }

    /// What the link's receiver applies on a step without a fresh packet
    /// (only an actuator's is anything but `zero`).
    pub fn on_loss(&self) -> OnLoss {
        match *self {
            LinkSpec::Bernoulli { on_loss, .. }
            | LinkSpec::GilbertElliott { on_loss, .. }
            | LinkSpec::Delay { on_loss, .. } => on_loss,
        }
    }

    /// The long-run probability that a packet gets through the loss stage:
    /// what a controller should be configured with as its `γ̄` for this link.
    /// For Gilbert–Elliott this is the stationary rate
    /// `1 − (π_good·loss_good + π_bad·loss_bad)`, `π_bad = p_gb / (p_gb + p_bg)`;
    /// a chain that never moves stays in its initial, good, state.
    pub fn delivery_probability(&self) -> f64 {
        match *self {
            LinkSpec::Bernoulli { gamma, .. } => gamma,
            LinkSpec::GilbertElliott {
                p_gb,
                p_bg,
                loss_good,
                loss_bad,
                ..
            } => {
                let pi_bad = if p_gb + p_bg > 0.0 {
                    p_gb / (p_gb + p_bg)
                } else {
                    0.0
                };
                1.0 - ((1.0 - pi_bad) * loss_good + pi_bad * loss_bad)
            }
            LinkSpec::Delay { .. } => 1.0,
        }
    }

    /// What a receiver that takes only the freshest packet ([`super::DelayLine`])
    /// gets from this link per step, in the long run: the share of steps in
    /// which a fresh packet arrives, and that packet's mean jitter.
    ///
    /// At step `n`, with `m = n − delay_steps`, the packet taken is the one
    /// sent at `m − j` with jitter `j`, if every packet sent after it (at
    /// `m − i`, `i < j`) is lost or still in flight (its jitter above `i`).
    /// With a loss independent of the jitter, jitter uniform in `0..=J` and
    /// `γ` the delivery probability,
    /// `P(j) = γ/(J+1) · ∏_{i<j} (1 − γ(i+1)/(J+1))`; the share is `Σ P(j)`
    /// and the mean jitter `Σ j P(j) / Σ P(j)`. Without jitter it is `γ` and
    /// 0. For Gilbert–Elliott the loss is taken as independent at its
    /// stationary rate (its bursts change which steps, not how many).
    pub fn fresh_delivery(&self) -> FreshDelivery {
        let gamma = self.delivery_probability();
        let slots = f64::from(self.jitter_steps()) + 1.0;
        let (mut share, mut jitter_sum, mut none_newer) = (0.0, 0.0, 1.0);
        for j in 0..=self.jitter_steps() {
            let p = gamma / slots * none_newer;
            share += p;
            jitter_sum += f64::from(j) * p;
            none_newer *= 1.0 - gamma * (f64::from(j) + 1.0) / slots;
        }
        FreshDelivery {
            share,
            mean_jitter_steps: if share > 0.0 { jitter_sum / share } else { 0.0 },
        }
    }

    /// How many 64-bit draws the link takes from its stream per step,
    /// whatever happens to the packet: one for a Bernoulli loss, two for
    /// Gilbert–Elliott (the loss in the current state, then the state's
    /// move), none for `delay`; plus one for the jitter when
    /// `jitter_steps > 0`. A fixed count keeps the pattern a function of the
    /// seed and the step index alone.
    pub fn draws_per_step(&self) -> u32 {
        let loss = match self {
            LinkSpec::Bernoulli { .. } => 1,
            LinkSpec::GilbertElliott { .. } => 2,
            LinkSpec::Delay { .. } => 0,
        };
        loss + u32::from(self.jitter_steps() > 0)
    }

    /// Checks every field; the error names it as it is spelled in the JSON.
    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            LinkSpec::Bernoulli { gamma, .. } => probability("gamma", gamma)?,
            LinkSpec::GilbertElliott {
                p_gb,
                p_bg,
                loss_good,
                loss_bad,
                ..
            } => {
                probability("p_gb", p_gb)?;
                probability("p_bg", p_bg)?;
                probability("loss_good", loss_good)?;
                probability("loss_bad", loss_bad)?;
            }
            LinkSpec::Delay { .. } => {}
        }
        at_most("delay_steps", self.delay_steps(), MAX_DELAY_STEPS)?;
        at_most("jitter_steps", self.jitter_steps(), MAX_JITTER_STEPS)
    }
}

fn probability(field: &str, p: f64) -> Result<(), FieldError> {
    // NaN fails `contains`, so this also refuses non-finite values.
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be a probability in [0, 1], got {p}"),
        ))
    }
}

fn at_most(field: &str, steps: u32, max: u32) -> Result<(), FieldError> {
    if steps <= max {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be at most {max} steps, got {steps}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_issue_example_parses_with_delays_defaulting_to_zero() {
        let links: std::collections::BTreeMap<String, LinkSpec> = serde_json::from_str(
            r#"{"sensor": {"model": "gilbert_elliott", "p_gb": 0.05, "p_bg": 0.25,
                           "loss_good": 0.0, "loss_bad": 1.0},
                "actuator": {"model": "bernoulli", "gamma": 0.8,
                             "delay_steps": 20, "jitter_steps": 5}}"#,
        )
        .unwrap();
        assert_eq!(
            links["sensor"],
            LinkSpec::GilbertElliott {
                on_loss: Default::default(),
                p_gb: 0.05,
                p_bg: 0.25,
                loss_good: 0.0,
                loss_bad: 1.0,
                delay_steps: 0,
                jitter_steps: 0,
            }
        );
        assert_eq!(
            links["actuator"],
            LinkSpec::Bernoulli {
                on_loss: Default::default(),
                gamma: 0.8,
                delay_steps: 20,
                jitter_steps: 5,
            }
        );
        for spec in links.values() {
            spec.validate().unwrap();
            let back: LinkSpec =
                serde_json::from_str(&serde_json::to_string(spec).unwrap()).unwrap();
            assert_eq!(&back, spec);
        }
        let delay: LinkSpec =
            serde_json::from_str(r#"{"model": "delay", "delay_steps": 3}"#).unwrap();
        assert_eq!(
            delay,
            LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: 3,
                jitter_steps: 0
            }
        );
    }

    #[test]
    fn unknown_fields_models_and_missing_fields_are_refused() {
        for (json, expected) in [
            (r#"{"model": "bernoulli", "gamma": 0.8, "gama": 1}"#, "gama"),
            (r#"{"model": "delay", "delay": 3}"#, "delay"),
            (r#"{"model": "bernouli", "gamma": 0.8}"#, "bernouli"),
            (
                r#"{"model": "gilbert_elliott", "p_gb": 0.1, "p_bg": 0.2, "loss_good": 0}"#,
                "loss_bad",
            ),
            (r#"{"gamma": 0.8}"#, "model"),
            (r#"{"model": "delay", "delay_steps": -1}"#, "-1"),
        ] {
            let err = serde_json::from_str::<LinkSpec>(json)
                .unwrap_err()
                .to_string();
            assert!(err.contains(expected), "{json}: {err}");
        }
    }

    #[test]
    fn validation_names_the_offending_field() {
        let ge = |p_gb, p_bg, loss_good, loss_bad| LinkSpec::GilbertElliott {
            on_loss: Default::default(),
            p_gb,
            p_bg,
            loss_good,
            loss_bad,
            delay_steps: 0,
            jitter_steps: 0,
        };
        let cases = [
            (LinkSpec::bernoulli(1.5), "gamma"),
            (LinkSpec::bernoulli(-0.0001), "gamma"),
            (LinkSpec::bernoulli(f64::NAN), "gamma"),
            (ge(f64::INFINITY, 0.2, 0.0, 1.0), "p_gb"),
            (ge(0.1, -1.0, 0.0, 1.0), "p_bg"),
            (ge(0.1, 0.2, 1.01, 1.0), "loss_good"),
            (ge(0.1, 0.2, 0.0, f64::NAN), "loss_bad"),
            (
                LinkSpec::Delay {
                    on_loss: Default::default(),
                    delay_steps: MAX_DELAY_STEPS + 1,
                    jitter_steps: 0,
                },
                "delay_steps",
            ),
            (
                LinkSpec::Bernoulli {
                    on_loss: Default::default(),
                    gamma: 0.5,
                    delay_steps: 0,
                    jitter_steps: MAX_JITTER_STEPS + 1,
                },
                "jitter_steps",
            ),
        ];
        for (spec, field) in cases {
            let err = spec.validate().unwrap_err();
            assert_eq!(err.field, field, "{spec:?}: {err}");
        }
        for fine in [
            LinkSpec::bernoulli(0.0),
            LinkSpec::bernoulli(1.0),
            ge(0.0, 1.0, 0.0, 1.0),
            LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: MAX_DELAY_STEPS,
                jitter_steps: MAX_JITTER_STEPS,
            },
        ] {
            assert_eq!(fine.validate(), Ok(()), "{fine:?}");
        }
    }

    #[test]
    fn the_schema_names_every_model_bounds_the_fields_and_refuses_extra_ones() {
        let schema = serde_json::to_value(schemars::schema_for!(LinkSpec)).unwrap();
        let variants = schema["oneOf"].as_array().expect("one schema per model");
        let model = |v: &serde_json::Value| v["properties"]["model"]["const"].clone();
        let names: Vec<_> = variants.iter().map(model).collect();
        assert_eq!(names, ["bernoulli", "gilbert_elliott", "delay"]);
        for v in variants {
            assert_eq!(v["additionalProperties"], false, "{v}");
            assert_eq!(
                v["properties"]["delay_steps"]["maximum"], MAX_DELAY_STEPS,
                "{v}"
            );
            assert_eq!(
                v["properties"]["jitter_steps"]["maximum"], MAX_JITTER_STEPS,
                "{v}"
            );
        }
        assert_eq!(variants[1]["properties"]["p_bg"]["maximum"], 1.0);
        assert_eq!(variants[1]["properties"]["p_bg"]["minimum"], 0.0);
        let required = &variants[1]["required"];
        for field in ["p_gb", "p_bg", "loss_good", "loss_bad", "model"] {
            assert!(
                required.as_array().unwrap().contains(&field.into()),
                "{required}"
            );
        }
    }

    #[test]
    fn the_stationary_delivery_probability_and_draw_counts() {
        let ge = LinkSpec::GilbertElliott {
            on_loss: Default::default(),
            p_gb: 0.05,
            p_bg: 0.25,
            loss_good: 0.1,
            loss_bad: 0.7,
            delay_steps: 0,
            jitter_steps: 2,
        };
        // π_bad = 0.05 / 0.30 = 1/6; loss = 5/6·0.1 + 1/6·0.7 = 0.2.
        assert!((ge.delivery_probability() - 0.8).abs() < 1e-12);
        assert_eq!(ge.draws_per_step(), 3);
        assert_eq!(LinkSpec::bernoulli(0.3).delivery_probability(), 0.3);
        assert_eq!(LinkSpec::bernoulli(0.3).draws_per_step(), 1);
        let frozen = LinkSpec::GilbertElliott {
            on_loss: Default::default(),
            p_gb: 0.0,
            p_bg: 0.0,
            loss_good: 0.25,
            loss_bad: 1.0,
            delay_steps: 0,
            jitter_steps: 0,
        };
        assert_eq!(frozen.delivery_probability(), 0.75);
        let delay = LinkSpec::Delay {
            on_loss: Default::default(),
            delay_steps: 4,
            jitter_steps: 0,
        };
        assert_eq!(
            (delay.delivery_probability(), delay.draws_per_step()),
            (1.0, 0)
        );
    }
}

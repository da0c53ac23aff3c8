//! The two network links of a run, pure and seeded: a loss stage
//! (Bernoulli, Gilbert–Elliott, or none) then a delay stage, as a run spec
//! describes them ([`LinkSpec`]), run step by step ([`Link`]) and reported
//! ([`LinkStats`]).
//!
//! A link draws a fixed number of numbers from its own stream each step
//! ([`LinkSpec::draws_per_step`]), whatever happens to the packet, so a
//! run's loss and delay pattern depends only on its seed and the step index,
//! and changing one link's model never moves the other link's pattern.

mod delay_line;
mod spec;

pub use delay_line::{DelayCounts, DelayLine, Delivery};
pub use spec::{FreshDelivery, LinkSpec, OnLoss, MAX_DELAY_STEPS, MAX_JITTER_STEPS};

use rand::RngCore;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::rng::{stream, uniform, Stream, StreamRng};

/// The Bernoulli shorthand the callers of `gamma_s`/`gamma_c` build; it
/// converts into the [`LinkSpec`] without delay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LinkModel {
    /// Each packet arrives independently with probability `reliability` (`γ̄`).
    Bernoulli { reliability: f64 },
}

impl LinkModel {
    pub fn bernoulli(reliability: f64) -> Self {
        LinkModel::Bernoulli { reliability }
    }
    pub fn reliability(&self) -> f64 {
        match self {
            LinkModel::Bernoulli { reliability } => *reliability,
        }
    }
}

impl From<LinkModel> for LinkSpec {
    fn from(model: LinkModel) -> Self {
        LinkSpec::bernoulli(model.reliability())
    }
}

/// What happened to one packet at the sender's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    Lost,
    /// It will reach the receiver at this step.
    Arrives {
        at_step: u64,
    },
}

/// What a link did over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinkStats {
    /// Packets offered to the link, one per step.
    pub sent: u64,
    /// Packets the loss stage dropped.
    pub lost: u64,
    /// Packets that reached the receiver, fresh or stale.
    pub delivered: u64,
    /// Packets still in flight when the stats were taken:
    /// `sent = lost + delivered + in_flight`.
    pub in_flight: u64,
    /// Delivered packets whose delay was above zero steps.
    pub late: u64,
    /// Delivered packets that overtook a packet sent before them.
    pub out_of_order: u64,
    /// Delivered packets never used as fresh: a packet sent after them had
    /// reached the receiver before them or in the same step.
    pub stale: u64,
    /// Mean length, in steps, of the runs of consecutive losses (a run still
    /// going at the end counts as it stands); 0 when nothing was lost.
    pub mean_burst_length: f64,
    /// Mean delay of the delivered packets, in steps; 0 when none arrived.
    pub mean_delay_steps: f64,
}

/// One link of a run, carrying packets of type `T` (`()` for a caller that
/// only asks whether each step's packet gets through, [`Link::delivers`]).
///
/// The caller owns time: each step `k` it [`send`](Self::send)s that step's
/// packet, then [`receive`](Self::receive)s at `k`; see [`DelayLine`] for
/// what the receiver gets. The spec is used as given: validate it first.
#[derive(Debug, Clone)]
pub struct Link<T = ()> {
    spec: LinkSpec,
    rng: StreamRng,
    /// Gilbert–Elliott: whether the chain is in its bad state.
    bad_state: bool,
    line: DelayLine<T>,
    sent: u64,
    lost: u64,
    bursts: u64,
    last_lost: bool,
}

impl<T> Link<T> {
    pub fn new(spec: impl Into<LinkSpec>, rng: StreamRng) -> Self {
        Self {
            spec: spec.into(),
            rng,
            bad_state: false,
            line: DelayLine::new(),
            sent: 0,
            lost: 0,
            bursts: 0,
            last_lost: false,
        }
    }

    /// The sensor link (plant → controller) of the run seeded with `seed`.
    pub fn sensor(spec: impl Into<LinkSpec>, seed: u64) -> Self {
        Self::new(spec, stream(seed, Stream::SensorLink))
    }

    /// The actuator link (controller → plant) of the run seeded with `seed`.
    pub fn actuator(spec: impl Into<LinkSpec>, seed: u64) -> Self {
        Self::new(spec, stream(seed, Stream::ActuatorLink))
    }

    pub fn spec(&self) -> &LinkSpec {
        &self.spec
    }

    /// Offers the packet of step `step` (one call per step, steps increasing):
    /// the loss stage decides whether it is lost, the delay stage when it
    /// arrives. Takes exactly [`LinkSpec::draws_per_step`] draws.
    pub fn send(&mut self, step: u64, packet: T) -> Fate {
        let lost = self.loss_stage();
        let jitter = self.jitter();
        self.sent += 1;
        if lost {
            self.lost += 1;
            self.bursts += u64::from(!self.last_lost);
            self.last_lost = true;
            return Fate::Lost;
        }
        self.last_lost = false;
        let delay = u64::from(self.spec.delay_steps()) + jitter;
        let at_step = step.saturating_add(delay);
        self.line.offer(step, at_step, packet);
        Fate::Arrives { at_step }
    }

    /// What the receiver gets at step `now`: the freshest packet that has
    /// arrived, if it is newer than every packet it got before; `None` when
    /// nothing new arrived.
    pub fn receive(&mut self, now: u64) -> Option<Delivery<T>> {
        self.line.receive(now)
    }

    pub fn stats(&self) -> LinkStats {
        let counts = self.line.counts();
        let mean = |total: u64, n: u64| if n == 0 { 0.0 } else { total as f64 / n as f64 };
        LinkStats {
            sent: self.sent,
            lost: self.lost,
            delivered: counts.delivered,
            in_flight: self.line.in_flight() as u64,
            late: counts.late,
            out_of_order: counts.out_of_order,
            stale: counts.stale,
            mean_burst_length: mean(self.lost, self.bursts),
            mean_delay_steps: mean(counts.delay_steps_total, counts.delivered),
        }
    }

    /// Whether this step's packet is lost. The Bernoulli arm is the link of
    /// every run before delays existed: one draw, delivered iff
    /// `uniform(draw) < gamma`; it must stay so for those runs to repeat.
    fn loss_stage(&mut self) -> bool {
        match self.spec {
            LinkSpec::Bernoulli { gamma, .. } => {
                let delivered = uniform(self.rng.next_u64()) < gamma;
                !delivered
            }
            LinkSpec::GilbertElliott {
                p_gb,
                p_bg,
                loss_good,
                loss_bad,
                ..
            } => {
                let loss = if self.bad_state { loss_bad } else { loss_good };
                let lost = uniform(self.rng.next_u64()) < loss;
                let leave = if self.bad_state { p_bg } else { p_gb };
                if uniform(self.rng.next_u64()) < leave {
                    self.bad_state = !self.bad_state;
                }
                lost
            }
            LinkSpec::Delay { .. } => false,
        }
    }

    /// This step's extra delay, uniform in `0..=jitter_steps`; drawn even for
    /// a lost packet so the draw count stays fixed.
    fn jitter(&mut self) -> u64 {
        let jitter_steps = u64::from(self.spec.jitter_steps());
        if jitter_steps == 0 {
            return 0;
        }
        // Multiply-shift rather than rejection sampling: exactly one draw per
        // step, at a bias below (jitter_steps + 1) / 2⁶⁴.
        ((u128::from(self.rng.next_u64()) * u128::from(jitter_steps + 1)) >> 64) as u64
    }
}

impl Link<()> {
    /// Whether a fresh packet reaches the receiver this step, for callers
    /// that send one packet per step and number steps by the packets sent.
    /// On a link without delay (every run's link before delays existed) this
    /// is "this step's packet gets through".
    pub fn delivers(&mut self) -> bool {
        let step = self.sent;
        self.send(step, ());
        self.receive(step).is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STEPS: u64 = 100_000;

    fn ge(p_gb: f64, p_bg: f64, loss_good: f64, loss_bad: f64) -> LinkSpec {
        LinkSpec::GilbertElliott {
            on_loss: Default::default(),
            p_gb,
            p_bg,
            loss_good,
            loss_bad,
            delay_steps: 0,
            jitter_steps: 0,
        }
    }

    /// The loss pattern of `steps` steps (true = lost).
    fn losses(link: &mut Link<u64>, steps: u64) -> Vec<bool> {
        (0..steps)
            .map(|k| {
                let fate = link.send(k, k);
                link.receive(k);
                fate == Fate::Lost
            })
            .collect()
    }

    #[test]
    fn a_bernoulli_link_without_delay_draws_exactly_as_before() {
        for seed in [0, 7, 12345] {
            for gamma in [0.0, 0.3, 0.8, 1.0] {
                for (which, mut link) in [
                    (
                        Stream::SensorLink,
                        Link::sensor(LinkModel::bernoulli(gamma), seed),
                    ),
                    (
                        Stream::ActuatorLink,
                        Link::actuator(LinkModel::bernoulli(gamma), seed),
                    ),
                ] {
                    let mut rng = stream(seed, which);
                    for k in 0..10_000 {
                        let before = uniform(rng.next_u64()) < gamma;
                        assert_eq!(
                            link.delivers(),
                            before,
                            "seed {seed} γ {gamma} {which:?} step {k}"
                        );
                    }
                    // No hidden extra draw: both streams are at the same place.
                    assert_eq!(link.rng.next_u64(), rng.next_u64());
                }
            }
        }
    }

    #[test]
    fn each_model_takes_its_fixed_number_of_draws_per_step() {
        let with_jitter = |spec: LinkSpec| match spec {
            LinkSpec::Bernoulli { gamma, .. } => LinkSpec::Bernoulli {
                on_loss: Default::default(),
                gamma,
                delay_steps: 3,
                jitter_steps: 4,
            },
            LinkSpec::GilbertElliott {
                p_gb,
                p_bg,
                loss_good,
                loss_bad,
                ..
            } => LinkSpec::GilbertElliott {
                on_loss: Default::default(),
                p_gb,
                p_bg,
                loss_good,
                loss_bad,
                delay_steps: 3,
                jitter_steps: 4,
            },
            LinkSpec::Delay { .. } => LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: 3,
                jitter_steps: 4,
            },
        };
        let plain = [
            LinkSpec::bernoulli(0.5),
            ge(0.3, 0.4, 0.2, 0.9),
            LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: 2,
                jitter_steps: 0,
            },
        ];
        for spec in plain.into_iter().flat_map(|s| [s, with_jitter(s)]) {
            let mut link: Link<()> = Link::sensor(spec, 9);
            let steps = 1000;
            for k in 0..steps {
                link.send(k, ());
                link.receive(k);
            }
            let mut expected = stream(9, Stream::SensorLink);
            for _ in 0..steps * u64::from(spec.draws_per_step()) {
                expected.next_u64();
            }
            assert_eq!(link.rng.next_u64(), expected.next_u64(), "{spec:?}");
        }
    }

    #[test]
    fn bernoulli_loss_rate_is_within_three_standard_errors() {
        for (seed, gamma) in [(1, 0.0), (2, 0.7), (3, 0.8), (4, 0.9), (5, 1.0)] {
            let mut link = Link::sensor(LinkSpec::bernoulli(gamma), seed);
            losses(&mut link, STEPS);
            let stats = link.stats();
            let loss = 1.0 - gamma;
            let measured = stats.lost as f64 / STEPS as f64;
            let se = (loss * (1.0 - loss) / STEPS as f64).sqrt();
            println!("bernoulli γ={gamma}: loss {measured:.5} (spec {loss:.5}, SE {se:.5})");
            assert!(
                (measured - loss).abs() <= 3.0 * se,
                "γ={gamma}: loss {measured}"
            );
            assert_eq!(stats.sent, STEPS);
            assert_eq!(stats.lost + stats.delivered, STEPS);
        }
    }

    #[test]
    fn bernoulli_losses_are_independent_between_steps() {
        // P(loss at k+1 | loss at k) must equal P(loss) for a Bernoulli link.
        let mut link = Link::actuator(LinkSpec::bernoulli(0.7), 5);
        let seq = losses(&mut link, STEPS);
        let lost = seq[..seq.len() - 1].iter().filter(|l| **l).count() as f64;
        let pairs = seq.windows(2).filter(|w| w[0] && w[1]).count() as f64;
        let conditional = pairs / lost;
        let se = (0.3 * 0.7 / lost).sqrt();
        println!("bernoulli γ=0.7: P(loss|loss) {conditional:.5} (spec 0.3, SE {se:.5})");
        assert!(
            (conditional - 0.3).abs() <= 3.0 * se,
            "P(loss|loss) = {conditional}"
        );
    }

    #[test]
    fn gilbert_elliott_loss_rate_is_within_three_standard_errors_of_the_stationary_rate() {
        let (p_gb, p_bg, loss_good, loss_bad) = (0.05, 0.25, 0.1, 0.7);
        let spec = ge(p_gb, p_bg, loss_good, loss_bad);
        let mut link = Link::sensor(spec, 11);
        let seq = losses(&mut link, STEPS);
        let measured = link.stats().lost as f64 / STEPS as f64;
        let pi_bad = p_gb / (p_gb + p_bg);
        let loss = 1.0 - spec.delivery_probability();
        assert!((loss - ((1.0 - pi_bad) * loss_good + pi_bad * loss_bad)).abs() < 1e-15);
        // Losses are correlated through the state, so the i.i.d. standard
        // error would be too small. The chain's own asymptotic variance:
        // Cov(L_0, L_t) = (loss_bad − loss_good)² π_good π_bad λ^t with
        // λ = 1 − p_gb − p_bg, so n·Var(mean) = p(1−p) + 2 Δ² π_g π_b λ/(1−λ).
        let lambda = 1.0 - p_gb - p_bg;
        let delta = loss_bad - loss_good;
        let variance = loss * (1.0 - loss)
            + 2.0 * delta * delta * (1.0 - pi_bad) * pi_bad * lambda / (1.0 - lambda);
        let se = (variance / STEPS as f64).sqrt();
        // Batch means (100 batches of 1000 steps, far longer than the
        // correlation time 1/(p_gb+p_bg) ≈ 3 steps) estimate the same error
        // from the data: a check that the pattern is correlated as specified.
        let batch_means: Vec<f64> = seq
            .chunks(1000)
            .map(|b| b.iter().filter(|l| **l).count() as f64 / b.len() as f64)
            .collect();
        let batches = batch_means.len() as f64;
        let grand = batch_means.iter().sum::<f64>() / batches;
        let batch_var =
            batch_means.iter().map(|m| (m - grand).powi(2)).sum::<f64>() / (batches - 1.0);
        let batch_se = (batch_var / batches).sqrt();
        let iid_se = (loss * (1.0 - loss) / STEPS as f64).sqrt();
        println!(
            "gilbert_elliott: loss {measured:.5} (spec {loss:.5}, SE {se:.5}; batch-means SE {batch_se:.5}; i.i.d. SE would be {iid_se:.5})"
        );
        assert!((measured - loss).abs() <= 3.0 * se, "loss {measured}");
        // With 100 batches the estimate of the SE is itself ±7 %; 25 % is a
        // generous band, yet the i.i.d. value (40 % below) falls outside it.
        assert!(
            (batch_se / se - 1.0).abs() < 0.25,
            "batch SE {batch_se} vs {se}"
        );
    }

    #[test]
    fn gilbert_elliott_mean_burst_length_is_within_three_standard_errors_of_one_over_p_bg() {
        let (p_gb, p_bg) = (0.05, 0.25);
        let mut link = Link::actuator(ge(p_gb, p_bg, 0.0, 1.0), 13);
        losses(&mut link, STEPS);
        let stats = link.stats();
        // With loss only in the bad state a burst is a bad spell: geometric,
        // mean 1/p_bg, variance (1−p_bg)/p_bg², and spells are independent.
        let bursts = stats.lost as f64 / stats.mean_burst_length;
        let expected = 1.0 / p_bg;
        let se = ((1.0 - p_bg) / (p_bg * p_bg) / bursts).sqrt();
        let pi_bad = p_gb / (p_gb + p_bg);
        let loss = stats.lost as f64 / STEPS as f64;
        println!(
            "gilbert_elliott: mean burst {:.4} over {bursts} bursts (spec {expected}, SE {se:.4}); loss {loss:.5} (π_bad {pi_bad:.5})",
            stats.mean_burst_length
        );
        assert!((stats.mean_burst_length - expected).abs() <= 3.0 * se);
    }

    #[test]
    fn link_stats_count_losses_bursts_and_delays_exactly_on_a_deterministic_link() {
        // p_gb = p_bg = 1 alternates good, bad, good, … from the good state,
        // and loss probabilities 0 and 1 never depend on the draws.
        let mut link: Link<u64> = Link::sensor(
            LinkSpec::GilbertElliott {
                on_loss: Default::default(),
                p_gb: 1.0,
                p_bg: 1.0,
                loss_good: 0.0,
                loss_bad: 1.0,
                delay_steps: 2,
                jitter_steps: 0,
            },
            3,
        );
        let mut got = Vec::new();
        for k in 0..10 {
            let fate = link.send(k, k * 100);
            let expected_fate = if k % 2 == 0 {
                Fate::Arrives { at_step: k + 2 }
            } else {
                Fate::Lost
            };
            assert_eq!(fate, expected_fate, "step {k}");
            got.push(link.receive(k).map(|d| (d.sent_step, d.packet)));
        }
        let expected: Vec<_> = (0..10)
            .map(|k| (k >= 2 && k % 2 == 0).then(|| (k - 2, (k - 2) * 100)))
            .collect();
        assert_eq!(got, expected);
        assert_eq!(
            link.stats(),
            LinkStats {
                sent: 10,
                lost: 5,
                delivered: 4,
                in_flight: 1,
                late: 4,
                out_of_order: 0,
                stale: 0,
                mean_burst_length: 1.0,
                mean_delay_steps: 2.0,
            }
        );
        let mut never: Link<()> = Link::sensor(LinkSpec::bernoulli(0.0), 3);
        (0..7).for_each(|_| assert!(!never.delivers()));
        let stats = never.stats();
        assert_eq!(
            (stats.lost, stats.mean_burst_length, stats.mean_delay_steps),
            (7, 7.0, 0.0)
        );
    }

    #[test]
    fn delay_is_uniform_over_its_range_within_three_standard_errors() {
        let (d, j) = (20u32, 5u32);
        for spec in [
            LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: d,
                jitter_steps: j,
            },
            // The actuator: the loss stage must not bend the delays.
            LinkSpec::Bernoulli {
                on_loss: Default::default(),
                gamma: 0.8,
                delay_steps: d,
                jitter_steps: j,
            },
        ] {
            let mut link: Link<()> = Link::actuator(spec, 17);
            let mut counts = vec![0u64; (j + 1) as usize];
            for k in 0..STEPS {
                if let Fate::Arrives { at_step } = link.send(k, ()) {
                    counts[(at_step - k - u64::from(d)) as usize] += 1;
                }
                link.receive(k);
            }
            let arrived = counts.iter().sum::<u64>() as f64;
            let width = f64::from(j + 1);
            let expected_mean = f64::from(d) + f64::from(j) / 2.0;
            let mean_se = ((width * width - 1.0) / 12.0 / arrived).sqrt();
            let freq_se = ((1.0 / width) * (1.0 - 1.0 / width) / arrived).sqrt();
            let stats = link.stats();
            let frequencies: Vec<String> = counts
                .iter()
                .map(|c| format!("{:.4}", *c as f64 / arrived))
                .collect();
            println!(
                "{spec:?}: mean delay {:.4} (spec {expected_mean}, SE {mean_se:.4}); frequencies of d..=d+J {frequencies:?} (spec {:.4}, SE {freq_se:.4}); late {} out of order {} stale {} of {} delivered",
                stats.mean_delay_steps, 1.0 / width, stats.late, stats.out_of_order, stats.stale, stats.delivered
            );
            assert!((stats.mean_delay_steps - expected_mean).abs() <= 3.0 * mean_se);
            for (value, c) in counts.iter().enumerate() {
                let freq = *c as f64 / arrived;
                assert!(
                    (freq - 1.0 / width).abs() <= 3.0 * freq_se,
                    "delay {}: {freq}",
                    d as usize + value
                );
            }
            assert_eq!(stats.late, stats.delivered);
            assert_eq!(stats.lost + stats.delivered + stats.in_flight, STEPS);
            assert!(stats.in_flight <= u64::from(d + j));
            // Jitter reorders: some packets overtake, and what they overtook is stale.
            assert!(stats.out_of_order > 0 && stats.stale > 0);
        }
    }

    #[test]
    fn same_seed_same_pattern_and_links_are_independent_streams() {
        for spec in [
            LinkSpec::bernoulli(0.5),
            ge(0.2, 0.3, 0.1, 0.9),
            LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: 1,
                jitter_steps: 3,
            },
        ] {
            let pattern = |seed, sensor: bool| -> Vec<Fate> {
                let mut link: Link<()> = if sensor {
                    Link::sensor(spec, seed)
                } else {
                    Link::actuator(spec, seed)
                };
                (0..256).map(|k| link.send(k, ())).collect()
            };
            assert_eq!(pattern(3, true), pattern(3, true), "{spec:?}");
            assert_ne!(pattern(3, true), pattern(4, true), "{spec:?}");
            assert_ne!(pattern(3, true), pattern(3, false), "{spec:?}");
        }
    }

    /// The fresh share and mean jitter of `LinkSpec::fresh_delivery`, by
    /// hand for one case and against the link itself for others.
    #[test]
    fn the_fresh_share_is_what_a_freshest_packet_receiver_gets() {
        // J = 2, no loss: P(0) = 1/3, P(1) = 1/3·2/3, P(2) = 1/3·2/3·1/3.
        let by_hand = LinkSpec::Delay {
            on_loss: Default::default(),
            delay_steps: 5,
            jitter_steps: 2,
        }
        .fresh_delivery();
        assert!((by_hand.share - 17.0 / 27.0).abs() < 1e-12, "{by_hand:?}");
        assert!((by_hand.mean_jitter_steps - 10.0 / 17.0).abs() < 1e-12);
        let plain = LinkSpec::Bernoulli {
            on_loss: Default::default(),
            gamma: 0.7,
            delay_steps: 20,
            jitter_steps: 0,
        }
        .fresh_delivery();
        assert_eq!((plain.share, plain.mean_jitter_steps), (0.7, 0.0));
        let cases = [
            LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: 20,
                jitter_steps: 10,
            },
            LinkSpec::Delay {
                on_loss: Default::default(),
                delay_steps: 50,
                jitter_steps: 25,
            },
            LinkSpec::Bernoulli {
                on_loss: Default::default(),
                gamma: 0.7,
                delay_steps: 5,
                jitter_steps: 6,
            },
        ];
        for spec in cases {
            let mut link: Link<()> = Link::actuator(spec, 3);
            let (mut fresh, mut jitter) = (0u64, 0u64);
            for k in 0..STEPS {
                link.send(k, ());
                if let Some(d) = link.receive(k) {
                    fresh += 1;
                    jitter += d.delay_steps() - u64::from(spec.delay_steps());
                }
            }
            let want = spec.fresh_delivery();
            let share = fresh as f64 / STEPS as f64;
            let mean = jitter as f64 / fresh as f64;
            assert!(
                (share - want.share).abs() < 0.01,
                "{spec:?}: {share} vs {want:?}"
            );
            assert!(
                (mean - want.mean_jitter_steps).abs() < 0.05 * (1.0 + want.mean_jitter_steps),
                "{spec:?}: {mean} vs {want:?}"
            );
        }
    }
}

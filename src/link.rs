//! Packet-loss models of the two network links. A link makes exactly one draw
//! per control step, whether or not anything else happens, so a run's loss
//! pattern depends only on its seed and the step index.

use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::rng::{stream, uniform, Stream, StreamRng};

/// How a link loses packets.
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

/// A seeded link.
#[derive(Debug, Clone)]
pub struct Link {
    model: LinkModel,
    rng: StreamRng,
}

impl Link {
    pub fn new(model: LinkModel, rng: StreamRng) -> Self {
        Self { model, rng }
    }

    /// The sensor link (plant → controller) of the run seeded with `seed`.
    pub fn sensor(model: LinkModel, seed: u64) -> Self {
        Self::new(model, stream(seed, Stream::SensorLink))
    }

    /// The actuator link (controller → plant) of the run seeded with `seed`.
    pub fn actuator(model: LinkModel, seed: u64) -> Self {
        Self::new(model, stream(seed, Stream::ActuatorLink))
    }

    /// Whether this step's packet gets through.
    pub fn delivers(&mut self) -> bool {
        let draw = uniform(self.rng.next_u64());
        match self.model {
            LinkModel::Bernoulli { reliability } => draw < reliability,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delivery_rate_is_within_five_sigma_of_the_reliability() {
        let n = 200_000;
        for p in [0.0, 0.7, 0.8, 0.9, 1.0] {
            let mut link = Link::sensor(LinkModel::bernoulli(p), 42);
            let delivered = (0..n).filter(|_| link.delivers()).count() as f64;
            let sigma = (n as f64 * p * (1.0 - p)).sqrt();
            assert!(
                (delivered - n as f64 * p).abs() <= 5.0 * sigma + 1e-9,
                "p={p}: {delivered} of {n}"
            );
        }
    }

    #[test]
    fn losses_are_independent_between_steps() {
        // P(drop at k+1 | drop at k) must equal P(drop) for a Bernoulli link.
        let mut link = Link::actuator(LinkModel::bernoulli(0.7), 5);
        let seq: Vec<bool> = (0..200_000).map(|_| link.delivers()).collect();
        let drops = seq.iter().filter(|d| !**d).count() as f64;
        let pairs = seq.windows(2).filter(|w| !w[0] && !w[1]).count() as f64;
        let conditional = pairs / drops;
        assert!(
            (conditional - 0.3).abs() < 0.01,
            "P(drop|drop) = {conditional}"
        );
    }

    #[test]
    fn same_seed_same_pattern_and_links_are_independent_streams() {
        let pattern = |seed, sensor: bool| -> Vec<bool> {
            let model = LinkModel::bernoulli(0.5);
            let mut l = if sensor {
                Link::sensor(model, seed)
            } else {
                Link::actuator(model, seed)
            };
            (0..256).map(|_| l.delivers()).collect()
        };
        assert_eq!(pattern(3, true), pattern(3, true));
        assert_ne!(pattern(3, true), pattern(4, true));
        assert_ne!(pattern(3, true), pattern(3, false));
    }
}

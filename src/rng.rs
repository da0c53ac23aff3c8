//! Seeded random streams. Every random draw of a run comes from one run seed,
//! split into independent streams (sensor link, actuator link, initial
//! weights) so that changing how one stream is used never shifts another.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The generator behind every stream: ChaCha8, portable and reproducible.
pub type StreamRng = ChaCha8Rng;

/// The purpose of a stream; its number is part of the derived seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    SensorLink = 1,
    ActuatorLink = 2,
    ControllerWeights = 3,
    /// The parameters of a plant-family member (its seed is the member's).
    FamilyPlant = 4,
    /// A comparison's bootstrap resampling (its seed is the comparison's).
    Comparison = 5,
}

/// SplitMix64 finaliser: spreads nearby seeds over the whole 64-bit space.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The stream `which` of the run seeded with `seed`.
pub fn stream(seed: u64, which: Stream) -> StreamRng {
    let derived = splitmix64(splitmix64(seed) ^ (which as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
    ChaCha8Rng::seed_from_u64(derived)
}

/// Maps 64 random bits to a uniform number in [0, 1) with 53 bits of precision.
#[inline]
pub fn uniform(bits: u64) -> f64 {
    (bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngCore;

    #[test]
    fn streams_repeat_per_seed_and_differ_between_purposes() {
        let a: Vec<u64> = (0..4)
            .map(|_| stream(7, Stream::SensorLink).next_u64())
            .collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        let mut s = stream(7, Stream::SensorLink);
        let mut c = stream(7, Stream::ActuatorLink);
        let mut other_seed = stream(8, Stream::SensorLink);
        let (x, y, z) = (s.next_u64(), c.next_u64(), other_seed.next_u64());
        assert_ne!(x, y);
        assert_ne!(x, z);
    }

    #[test]
    fn uniform_covers_the_unit_interval() {
        assert_eq!(uniform(0), 0.0);
        assert!(uniform(u64::MAX) < 1.0);
        assert!((uniform(1 << 63) - 0.5).abs() < 1e-15);
    }
}

"""The kit's seeded streams are the Rust ones (``src/rng.rs``), draw for
draw; tests/e2e/python_plant.rs checks more of them against ``rng::stream``
itself."""

from __future__ import annotations

import unittest

import aic_plant as k

# Printed by a tiny Rust program with rand_chacha 0.9.0 / rand_core 0.9.5:
# `rng::stream(3, SensorLink / ActuatorLink)` draws 0–2, 31–33 and 69 (past
# the first 64-word refill), and ChaCha8Rng::seed_from_u64(7) read as
# next_u32, next_u64, 30 × next_u64, next_u64, next_u32.
STREAM_3 = {
    k.SENSOR_LINK: (
        [9002633118386404277, 7344447425641236227, 5321617205225894267],
        [14862881024569427108, 378708681677469376, 796840011464125924],
        6867084640695981684,
    ),
    k.ACTUATOR_LINK: (
        [13842663690948672229, 4949589723167686235, 6913993752388841956],
        [3987818442316948896, 4396261066435367231, 4320330258321048038],
        2087478684067757589,
    ),
}
MIXED_7 = (601310139, 3358323276897407796, 17926089783235162354, 2462388141)


class Streams(unittest.TestCase):
    def test_chacha8_streams_equal_the_rust_streams(self) -> None:
        for which, (first, middle, seventieth) in STREAM_3.items():
            r = k.stream(3, which)
            draws = [r.next_u64() for _ in range(70)]
            self.assertEqual(draws[:3], first)
            self.assertEqual(draws[31:34], middle)
            self.assertEqual(draws[69], seventieth)

    def test_an_odd_word_position_reads_across_the_refill(self) -> None:
        r = k.ChaCha8.seed_from_u64(7)
        a, b = r.next_u32(), r.next_u64()
        for _ in range(30):
            r.next_u64()
        self.assertEqual((a, b, r.next_u64(), r.next_u32()), MIXED_7)

    def test_uniform_covers_the_unit_interval(self) -> None:
        self.assertEqual(k.uniform(0), 0.0)
        self.assertLess(k.uniform(2**64 - 1), 1.0)
        self.assertEqual(k.uniform(1 << 63), 0.5)

"""Links as ``src/link`` has them: the draws a step takes, what a
Bernoulli, Gilbert–Elliott or delay link counts, and jitter reordering."""

from __future__ import annotations

import math
import unittest

import aic_plant as k


class Links(unittest.TestCase):
    def test_bernoulli_links_draw_once_a_step_and_count(self) -> None:
        link = k.Link.sensor(k.LinkSpec.bernoulli(0.8), 3)
        rng = k.stream(3, k.SENSOR_LINK)
        pattern = [link.send(i) and link.receive(i) is not None for i in range(10_000)]
        self.assertEqual(pattern, [k.uniform(rng.next_u64()) < 0.8 for _ in range(10_000)])
        stats = link.stats()
        self.assertEqual(stats["sent"], 10_000)
        self.assertEqual(stats["lost"], pattern.count(False))
        self.assertAlmostEqual(stats["lost"] / 10_000, 0.2, delta=3 * math.sqrt(0.16 / 10_000))
        self.assertGreaterEqual(stats["mean_burst_length"], 1.0)
        never = k.Link.actuator(k.LinkSpec.bernoulli(0.0), 1)
        for i in range(7):
            self.assertFalse(never.send(i))
            self.assertIsNone(never.receive(i))
        self.assertEqual(never.stats()["mean_burst_length"], 7.0)

    def test_each_model_takes_its_fixed_number_of_draws_per_step(self) -> None:
        for spec in [
            k.LinkSpec.bernoulli(0.5),
            k.LinkSpec("gilbert_elliott", p_gb=0.3, p_bg=0.4, loss_good=0.2, loss_bad=0.9),
            k.LinkSpec("delay", delay_steps=2),
            k.LinkSpec("bernoulli", gamma=0.5, delay_steps=3, jitter_steps=4),
            k.LinkSpec("gilbert_elliott", p_gb=0.3, p_bg=0.4, loss_good=0.2, loss_bad=0.9, jitter_steps=4),
            k.LinkSpec("delay", delay_steps=3, jitter_steps=4),
        ]:
            link = k.Link.sensor(spec, 9)
            for i in range(1000):
                link.send(i, i)
                link.receive(i)
            expected = k.stream(9, k.SENSOR_LINK)
            for _ in range(1000 * spec.draws_per_step()):
                expected.next_u64()
            self.assertEqual(link._rng.next_u64(), expected.next_u64(), spec)

    def test_a_deterministic_link_counts_losses_bursts_and_delays_exactly(self) -> None:
        # p_gb = p_bg = 1 alternates good, bad, …; loss 0 and 1 do not depend on the draws.
        spec = k.LinkSpec("gilbert_elliott", p_gb=1.0, p_bg=1.0, loss_good=0.0, loss_bad=1.0, delay_steps=2)
        link = k.Link.sensor(spec, 3)
        got = []
        for i in range(10):
            self.assertEqual(link.send(i, i * 100), i % 2 == 0)
            got.append(link.receive(i))
        self.assertEqual(got, [(i - 2, (i - 2) * 100) if i >= 2 and i % 2 == 0 else None for i in range(10)])
        self.assertEqual(
            link.stats(),
            {"sent": 10, "lost": 5, "delivered": 4, "in_flight": 1, "late": 4, "out_of_order": 0, "stale": 0,
             "mean_burst_length": 1.0, "mean_delay_steps": 2.0},
        )

    def test_jitter_reorders_and_the_overtaken_are_stale(self) -> None:
        link = k.Link.actuator(k.LinkSpec("delay", delay_steps=20, jitter_steps=5), 17)
        for i in range(100_000):
            link.send(i, i)
            got = link.receive(i)
            self.assertTrue(got is None or got[0] == got[1])
        stats = link.stats()
        self.assertAlmostEqual(stats["mean_delay_steps"], 22.5, delta=0.05)
        self.assertTrue(stats["out_of_order"] > 0 and stats["stale"] > 0)
        self.assertEqual(stats["delivered"] + stats["in_flight"], 100_000)

"""Messages: floats read back to the same bits, other versions refused."""

from __future__ import annotations

import math
import unittest

import aic_plant as k


class Messages(unittest.TestCase):
    def test_messages_round_trip_floats_and_refuse_other_versions(self) -> None:
        xs = [0.1, 1.0 / 3.0, -2.718281828459045e-300, 5e-324, 1.7976931348623157e308, 12345.678901234567]
        back = k.decode(k.encode({"x": xs}))
        self.assertEqual([v.hex() for v in back["x"]], [v.hex() for v in xs])
        for bad in [b'{"v":2}', b'{"run":"r"}', b"\xff garbage", b"[1]"]:
            with self.assertRaises(ValueError):
                k.decode(bad)
        with self.assertRaises(ValueError):
            k.encode({"x": [math.nan]})

"""Run requests: the controller's ``resolved`` values used in place of the
plant's own, and a malformed one refused naming ``resolved.<name>``."""

from __future__ import annotations

import json
import math
import unittest
from typing import Any

import aic_plant as k
from samples import first_order, simo_resolved


class Requests(unittest.TestCase):
    models = {"simo": k.simo_example(), "lag": first_order()}
    spec = {"scenario": "simo", "duration": 2.0, "seed": 3}

    def field_of(self, resolved: Any, spec: Any = None) -> tuple[str, str]:
        request = {"v": 1, "run": "r", "spec": spec or self.spec, "resolved": resolved}
        with self.assertRaises(k.FieldError) as e:
            k.plan_of_request(request, self.models)
        return e.exception.field, e.exception.reason

    def test_without_resolved_the_plant_resolves_the_spec(self) -> None:
        for request in ({"v": 1, "run": "r", "spec": self.spec}, {"v": 1, "run": "r", "spec": self.spec, "resolved": None}):
            self.assertEqual(k.plan_of_request(request, self.models), k.resolve(self.spec, self.models))

    def test_the_controllers_resolved_values_are_used(self) -> None:
        ours = k.resolve(self.spec, self.models)
        plan = k.plan_of_request({"v": 1, "run": "r", "spec": self.spec, "resolved": simo_resolved()}, self.models)
        # The preset's values: the same step, horizon, x0 and reference; its bound (1e3, not 2e3).
        self.assertEqual((plan.dt_s, plan.steps, plan.x0, plan.reference), (ours.dt_s, ours.steps, ours.x0, ours.reference))
        self.assertEqual((ours.state_bound, plan.state_bound), (2e3, 1e3))
        self.assertEqual((plan.seed, plan.sensor, plan.actuator, plan.model), (3, ours.sensor, ours.actuator, ours.model))
        # Other values than the plant's own: the controller's rule.
        theirs = {
            "dt_s": 0.01, "steps": 7, "x0": [1, -2.5], "state_bound": 42,
            "reference": [{"constant": 3.0}, {"sinusoids": [{"amplitude": 2.0, "omega_rad_s": 5.0}]}],
            "controller": {"ignored": True},
        }
        plan = k.plan_of_request({"v": 1, "run": "r", "spec": self.spec, "resolved": theirs}, self.models)
        self.assertEqual((plan.dt_s, plan.steps, plan.x0, plan.state_bound), (0.01, 7, (1.0, -2.5), 42.0))
        self.assertEqual(plan.reference_at(0.1), [3.0, 2.0 * math.sin(0.5)])
        self.assertIsInstance(plan.steps, int)

    def test_a_malformed_resolved_names_the_field(self) -> None:
        good = simo_resolved()
        sig = good["reference"][0]
        for change, field in [
            ({"dt_s": 0.0}, "resolved.dt_s"),
            ({"dt_s": -0.001}, "resolved.dt_s"),
            ({"dt_s": math.inf}, "resolved.dt_s"),
            ({"dt_s": "0.001"}, "resolved.dt_s"),
            ({"steps": 0}, "resolved.steps"),
            ({"steps": 2000.0}, "resolved.steps"),
            ({"steps": True}, "resolved.steps"),
            ({"steps": k.MAX_STEPS + 1}, "resolved.steps"),
            ({"x0": [0.5]}, "resolved.x0"),
            ({"x0": [0.5, math.nan]}, "resolved.x0"),
            ({"x0": [0.5, None]}, "resolved.x0"),
            ({"x0": 0.5}, "resolved.x0"),
            ({"reference": [sig]}, "resolved.reference"),
            ({"reference": [sig, {"constant": math.inf}]}, "resolved.reference"),
            ({"reference": [sig, {"sinusoids": [{"amplitude": 1.0}]}]}, "resolved.reference"),
            ({"reference": "sin"}, "resolved.reference"),
            ({"state_bound": 0.0}, "resolved.state_bound"),
            ({"state_bound": -1e3}, "resolved.state_bound"),
            ({"state_bound": math.nan}, "resolved.state_bound"),
            ({"plant_params": {"h_s": 5.0}}, "resolved.plant_params"),
        ]:
            self.assertEqual(self.field_of({**good, **change})[0], field, change)
        for missing in ("dt_s", "steps", "x0", "reference", "state_bound"):
            resolved = {key: v for key, v in good.items() if key != missing}
            self.assertEqual(self.field_of(resolved), (f"resolved.{missing}", "missing"))
        self.assertEqual(self.field_of({**good, "x0": [0.5, 0.5, 0.5]}), ("resolved.x0", "needs 2 entries, got 3"))
        self.assertEqual(self.field_of({**good, "x0": [0.5, math.inf]}), ("resolved.x0", "entry 1 must be finite, got inf"))
        self.assertEqual(
            self.field_of({**good, "reference": [sig] * 3}), ("resolved.reference", "needs one signal per state (2), got 3")
        )
        self.assertEqual(self.field_of([good])[0], "resolved")
        # A null plant_params is absent.
        plan = k.plan_of_request({"spec": self.spec, "resolved": {**good, "plant_params": None}}, self.models)
        self.assertEqual(plan.state_bound, 1e3)
        # The spec is checked first, whatever the controller resolved it to.
        self.assertEqual(self.field_of(good, {"scenario": "simo", "x0": [1.0]})[0], "x0")
        self.assertEqual(self.field_of(good, {"scenario": "simo", "plant_params": {}})[0], "plant_params")

    def test_the_service_refuses_a_malformed_resolved_naming_it(self) -> None:
        # Refusals never reach the bus: no session needed.
        service = k.PlantService(None, self.models.values(), "p1")
        request = {"v": 1, "run": "r1", "spec": self.spec, "resolved": {**simo_resolved(), "x0": [1.0]}}
        reply = service._start_run(json.dumps(request).encode())
        self.assertEqual(
            reply, {"run": "r1", "accepted": False, "field": "resolved.x0", "reason": "needs 2 entries, got 1"}
        )
        reply = service._start_run(json.dumps({"v": 1, "run": "r1", "spec": {"scenario": "lag", "plant_params": {}}}).encode())
        self.assertEqual((reply["field"], reply["reason"]), ("plant_params", "model `lag` has no parameters a run may set (only `vsm` has)"))
        reply = service._start_run(b'{"v": 1, "run": "r1"}')
        self.assertEqual(reply["field"], "payload")

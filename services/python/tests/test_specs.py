"""Run specs resolved against a plant's models as the Rust plant resolves
them, each refusal naming the field at fault."""

from __future__ import annotations

import math
import unittest
from typing import Any

import aic_plant as k
from samples import first_order


class Specs(unittest.TestCase):
    models = {"simo": k.simo_example()}

    def field_of(self, spec: dict[str, Any]) -> str:
        with self.assertRaises(k.FieldError) as e:
            k.resolve(spec, self.models)
        return e.exception.field

    def test_good_specs_resolve(self) -> None:
        plan = k.resolve({"scenario": "simo", "gamma_s": 0.8, "gamma_c": 0.7, "seed": 3, "duration": 2.0}, self.models)
        self.assertEqual((plan.sensor, plan.actuator), (k.LinkSpec.bernoulli(0.8), k.LinkSpec.bernoulli(0.7)))
        self.assertEqual((plan.seed, plan.steps, plan.dt_s), (3, 2000, 0.001))
        links = {
            "sensor": {"model": "gilbert_elliott", "p_gb": 0.05, "p_bg": 0.25, "loss_good": 0.0, "loss_bad": 1.0},
            "actuator": {"model": "bernoulli", "gamma": 0.8, "delay_steps": 20, "jitter_steps": 5},
        }
        plan = k.resolve({"scenario": "simo", "links": links, "mode": "lockstep", "controller": {"q": [1.0, 1.0]}}, self.models)
        self.assertEqual(plan.sensor, k.LinkSpec("gilbert_elliott", p_gb=0.05, p_bg=0.25, loss_good=0.0, loss_bad=1.0))
        self.assertEqual(plan.actuator, k.LinkSpec("bernoulli", gamma=0.8, delay_steps=20, jitter_steps=5))
        self.assertEqual(plan.actuator.to_json(), links["actuator"])
        self.assertEqual(plan.steps, 20000)

    def test_the_actuator_may_hold_its_last_command(self) -> None:
        actuator = {"model": "bernoulli", "gamma": 0.7, "on_loss": "hold"}
        plan = k.resolve({"scenario": "simo", "links": {"actuator": actuator}}, self.models)
        self.assertEqual(plan.actuator.on_loss, "hold")
        self.assertEqual(plan.actuator.to_json()["on_loss"], "hold")
        self.assertEqual(k.LinkSpec.bernoulli(0.7).on_loss, "zero")
        self.assertNotIn("on_loss", k.LinkSpec.bernoulli(0.7).to_json())
        for links, field in [
            ({"actuator": {"model": "bernoulli", "gamma": 0.7, "on_loss": "keep"}}, "links.actuator.on_loss"),
            ({"sensor": {"model": "bernoulli", "gamma": 0.7, "on_loss": "hold"}}, "links.sensor.on_loss"),
        ]:
            self.assertEqual(self.field_of({"scenario": "simo", "links": links}), field)

    def test_bad_specs_name_the_field(self) -> None:
        for spec, field in [
            ({"scenario": "mimo"}, "scenario"),
            ({"scenario": "simo", "gama_s": 1}, "gama_s"),
            ({"scenario": "simo", "gamma_s": 1.5}, "gamma_s"),
            ({"scenario": "simo", "gamma_c": -0.1}, "gamma_c"),
            ({"scenario": "simo", "dt": 0}, "dt"),
            ({"scenario": "simo", "duration": 1e12}, "duration"),
            ({"scenario": "simo", "mode": "fast"}, "mode"),
            ({"scenario": "simo", "seed": -1}, "seed"),
            ({"scenario": "simo", "controller": {"q": [1.0]}}, "controller.q"),
            ({"scenario": "simo", "controller": {"r": [1.0, 2.0]}}, "controller.r"),
            ({"scenario": "simo", "links": {"sensor": {"model": "bernouli", "gamma": 1}}}, "links.sensor.model"),
            ({"scenario": "simo", "links": {"sensor": {"gamma": 1}}}, "links.sensor.model"),
            ({"scenario": "simo", "links": {"sensor": {"model": "bernoulli", "gamma": 2}}}, "links.sensor.gamma"),
            ({"scenario": "simo", "links": {"sensor": {"model": "gilbert_elliott", "p_gb": -1, "p_bg": 0.2, "loss_good": 0, "loss_bad": 1}}}, "links.sensor.p_gb"),
            ({"scenario": "simo", "links": {"sensor": {"model": "gilbert_elliott", "p_gb": 0.1, "p_bg": 0.2, "loss_good": 0}}}, "links.sensor.loss_bad"),
            ({"scenario": "simo", "links": {"actuator": {"model": "delay", "delay_steps": 5000}}}, "links.actuator.delay_steps"),
            ({"scenario": "simo", "links": {"actuator": {"model": "delay", "jitter_steps": -1}}}, "links.actuator.jitter_steps"),
            ({"scenario": "simo", "links": {"actuator": {"model": "bernoulli", "gamma": 1, "gama": 1}}}, "links.actuator.gama"),
            ({"scenario": "simo", "gamma_s": 0.8, "links": {"sensor": {"model": "bernoulli", "gamma": 0.8}}}, "gamma_s"),
            ({"scenario": "simo", "links": {"radio": {}}}, "links.radio"),
        ]:
            self.assertEqual(self.field_of(spec), field, spec)

    def reason_of(self, spec: dict[str, Any]) -> tuple[str, str]:
        with self.assertRaises(k.FieldError) as e:
            k.resolve(spec, self.models)
        return e.exception.field, e.exception.reason

    def test_x0_and_reference_of_a_spec(self) -> None:
        models = {"simo": k.simo_example(), "lag": first_order()}
        reference = [{"constant": 1.5}, {"sinusoids": [{"amplitude": 2, "omega_rad_s": 3.0, "phase_rad": 0.5}]}]
        plan = k.resolve({"scenario": "simo", "x0": [0.25, -1], "reference": reference}, models)
        self.assertEqual(plan.x0, (0.25, -1.0))
        self.assertEqual(plan.reference, (k.constant(1.5), k.sin(2.0, 3.0, 0.5)))
        self.assertEqual(plan.reference_at(0.1), [1.5, 2.0 * math.sin(3.0 * 0.1 + 0.5)])
        # The bound stays the model's: of its own reference, not the run's.
        self.assertEqual(plan.state_bound, 2e3)
        # The model's x0 stands when the spec gives none, even with a new reference.
        plan = k.resolve({"scenario": "simo", "reference": reference}, models)
        self.assertEqual(plan.x0, (0.5, 0.5))
        # A model without x0 starts at the run's reference at 0: the spec's, else its own.
        lag = k.resolve({"scenario": "lag", "reference": [{"constant": -2.0}]}, models)
        self.assertEqual((lag.x0, lag.reference, lag.state_bound), ((-2.0,), (k.constant(-2.0),), 1e3))
        lag = k.resolve({"scenario": "lag"}, models)
        self.assertEqual((lag.x0, lag.reference), ((1.0,), (k.constant(1.0),)))
        # Null is absent.
        plan = k.resolve({"scenario": "simo", "x0": None, "reference": None, "plant_params": None}, models)
        self.assertEqual((plan.x0, plan.reference), ((0.5, 0.5), models["simo"].signals))

    def test_bad_x0_reference_and_plant_params_name_the_field(self) -> None:
        sig = {"constant": 0.0, "sinusoids": []}
        for spec, expected in [
            ({"scenario": "simo", "x0": [0.0, 1.0, 2.0]}, ("x0", "needs 2 entries, got 3")),
            ({"scenario": "simo", "x0": [0.0]}, ("x0", "needs 2 entries, got 1")),
            ({"scenario": "simo", "x0": [0.0, math.nan]}, ("x0[1]", "must be finite, got NaN")),
            ({"scenario": "simo", "x0": [-math.inf, 0.0]}, ("x0[0]", "must be finite, got -inf")),
            ({"scenario": "simo", "x0": [0.0, "1"]}, ("x0[1]", 'must be finite, got "1"')),
            ({"scenario": "simo", "x0": [True, 0.0]}, ("x0[0]", "must be finite, got true")),
            ({"scenario": "simo", "reference": [sig, sig, sig]}, ("reference", "needs one signal per state (2), got 3")),
            ({"scenario": "simo", "reference": [{"constant": math.inf}, sig]}, ("reference", "entries must be finite")),
            ({"scenario": "simo", "reference": [sig, {"sinusoids": [{"amplitude": 1.0, "omega_rad_s": math.nan}]}]},
             ("reference", "entries must be finite")),
            ({"scenario": "simo", "plant_params": {}},
             ("plant_params", "model `simo` has no parameters a run may set (only `vsm` has)")),
            ({"scenario": "simo", "plant_params": {"h_s": 5.0}},
             ("plant_params", "model `simo` has no parameters a run may set (only `vsm` has)")),
        ]:
            self.assertEqual(self.reason_of(spec), expected, spec)
        for spec in [
            {"scenario": "simo", "x0": "0.5"},
            {"scenario": "simo", "reference": {"constant": 1.0}},
            {"scenario": "simo", "reference": [1.0, 2.0]},
            {"scenario": "simo", "reference": [sig, {"sinusoids": [{"omega_rad_s": 1.0}]}]},
            {"scenario": "simo", "reference": [sig, {"constant": "1"}]},
            {"scenario": "simo", "reference": [sig, {"sinusoids": {"amplitude": 1.0}}]},
        ]:
            self.assertEqual(self.field_of(spec), "x0" if "x0" in spec else "reference", spec)

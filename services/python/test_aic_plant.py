"""Unit tests of aic_plant (standard library only; the bus tests need
eclipse-zenoh and are skipped without it).

    python -m unittest discover -s services/python -v

The Rust side checks the same kit against its own streams and runs in
tests/e2e/python_plant.rs (`cargo test --test e2e python_plant`).
"""

from __future__ import annotations

import json
import math
import queue
import time
import unittest
import uuid
from typing import Any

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


def _first_order() -> k.Model:
    return k.Model(
        name="lag",
        n_x=1,
        n_u=1,
        dt_s=0.1,
        duration_s=1.0,
        reference=[k.constant(1.0)],
        q=[1.0],
        r=[0.1],
        f=lambda t, x: [-x[0]],
        g=lambda t, x: [1.0],
    )


class Models(unittest.TestCase):
    def test_rk4_is_fourth_order_accurate(self) -> None:
        model = _first_order()
        exact = 2.0 + (1.0 - 2.0) * math.exp(-1.0)
        errors = []
        for steps in (10, 20):
            dt = 1.0 / steps
            x = [1.0]
            for i in range(steps):
                x = model.advance_by(i * dt, dt, x, [2.0])
            errors.append(abs(x[0] - exact))
        self.assertAlmostEqual(math.log2(errors[0] / errors[1]), 4.0, delta=0.2)

    def test_g_as_rows_or_flat(self) -> None:
        rows = k.simo_example()
        self.assertEqual(rows.input_matrix(0.0, [0.0, 1.0]), [0.0, 3.0])
        # ẋ₂ = −0.5·1·(1 − 9) = 4 at x = (0, 1), as src/plants/simo.rs by hand.
        self.assertEqual(rows.f(0.0, [0.0, 1.0]), [1.0, 4.0])

    def test_a_step_model(self) -> None:
        model = k.Model(
            name="integrator",
            n_x=1,
            n_u=1,
            dt_s=0.5,
            duration_s=1.0,
            reference=[0.0],
            q=[1.0],
            r=[1.0],
            step=lambda t, x, u, dt: [x[0] + dt * u[0]],
        )
        self.assertEqual(model.advance(0.0, [1.0], [2.0]), [2.0])
        self.assertEqual(model.input_matrix(0.0, [1.0]), [0.0])

    def test_model_info_sends_only_the_optional_fields_that_are_set(self) -> None:
        info = _first_order().info()
        self.assertEqual(
            sorted(info), ["description", "dt_s", "duration_s", "n_u", "n_x", "name", "q", "r", "reference"]
        )
        self.assertEqual(info["reference"], [{"constant": 1.0, "sinusoids": []}])
        simo = k.simo_example()
        full = k.Model(**{**_fields(simo), "u_max": 15.7, "state_bound": 1e3, "controller": {"actor_hidden": 8}}).info()
        self.assertEqual(full["x0"], [0.5, 0.5])
        self.assertEqual((full["u_max"], full["state_bound"], full["controller"]), (15.7, 1e3, {"actor_hidden": 8}))

    def test_bad_models_name_the_field(self) -> None:
        base = _fields(_first_order())
        for change, word in [
            ({"name": "a/b"}, "Model.name"),
            ({"n_x": 0}, "Model.n_x"),
            ({"dt_s": -1.0}, "Model.dt_s"),
            ({"q": [1.0, 2.0]}, "Model.q"),
            ({"reference": []}, "Model.reference"),
            ({"x0": [1.0, 2.0]}, "Model.x0"),
            ({"g": None}, "either f and g"),
        ]:
            with self.assertRaises(ValueError) as e:
                k.Model(**{**base, **change})
            self.assertIn(word, str(e.exception))

    def test_without_x0_a_run_starts_at_the_reference_at_zero(self) -> None:
        lag = _first_order()
        self.assertEqual(lag.initial_state(), [1.0])
        waves = k.Model(**{**_fields(lag), "reference": [k.constant(0.5) + k.sin(2.0, 3.0, 0.25)]})
        self.assertEqual(waves.initial_state(), [0.5 + 2.0 * math.sin(0.25)])
        # A run's own reference moves it; a model's x0 does not move.
        self.assertEqual(lag.initial_state([k.constant(-3.0)]), [-3.0])
        self.assertEqual(k.simo_example().initial_state([k.constant(7.0), k.constant(7.0)]), [0.5, 0.5])
        self.assertEqual(k.simo_example().initial_state(), [0.5, 0.5])

    def test_the_default_state_bound_follows_the_reference(self) -> None:
        # 1e3 · max(1, max_i |c_i| + Σ|a|): the SIMO reference is 2 in size.
        self.assertEqual(k.simo_example().divergence_bound(), 2e3)
        self.assertEqual(k.default_state_bound(k.simo_example().signals), 2e3)
        self.assertEqual(k.default_state_bound([k.constant(-5.0) + k.sin(-3.0, 1.0), k.constant(1.0)]), 8e3)
        self.assertEqual(k.default_state_bound([k.constant(0.25) + k.sin(0.5, 9.0)]), k.DEFAULT_STATE_BOUND)
        self.assertEqual(k.default_state_bound([{"constant": 0.0, "sinusoids": []}]), 1e3)
        self.assertEqual(_first_order().divergence_bound(), 1e3)
        bounded = k.Model(**{**_fields(k.simo_example()), "state_bound": 50.0})
        self.assertEqual(bounded.divergence_bound(), 50.0)

    def test_a_run_plan_defaults_to_the_models_values(self) -> None:
        simo = k.simo_example()
        plan = k.RunPlan(simo, 0, k.LinkSpec(), k.LinkSpec(), 0.001, 10)
        self.assertEqual((plan.x0, plan.reference, plan.state_bound), ((0.5, 0.5), simo.signals, 2e3))
        self.assertEqual(plan.reference_at(1.0), simo.reference_at(1.0))
        lag = k.RunPlan(_first_order(), 0, k.LinkSpec(), k.LinkSpec(), 0.1, 10, reference=(k.constant(4.0),))
        self.assertEqual((lag.x0, lag.state_bound), ((4.0,), 1e3))

    def test_the_reference_sums_as_rust_does(self) -> None:
        simo = k.simo_example()
        t = 1.234
        self.assertEqual(simo.reference_at(t), [math.sin(t), math.sin(t) + math.sin(t + math.pi / 2)])
        parsed = k.Signal.parse({"constant": 0.5, "sinusoids": [{"amplitude": 2.0, "omega_rad_s": 3.0}]})
        self.assertEqual(parsed, k.constant(0.5) + k.sin(2.0, 3.0))


def _fields(model: k.Model) -> dict[str, Any]:
    names = ["name", "n_x", "n_u", "dt_s", "duration_s", "reference", "q", "r", "f", "g", "step", "x0",
             "u_max", "state_bound", "controller", "description"]
    return {n: getattr(model, n) for n in names}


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
        models = {"simo": k.simo_example(), "lag": _first_order()}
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

    def test_messages_round_trip_floats_and_refuse_other_versions(self) -> None:
        xs = [0.1, 1.0 / 3.0, -2.718281828459045e-300, 5e-324, 1.7976931348623157e308, 12345.678901234567]
        back = k.decode(k.encode({"x": xs}))
        self.assertEqual([v.hex() for v in back["x"]], [v.hex() for v in xs])
        for bad in [b'{"v":2}', b'{"run":"r"}', b"\xff garbage", b"[1]"]:
            with self.assertRaises(ValueError):
                k.decode(bad)
        with self.assertRaises(ValueError):
            k.encode({"x": [math.nan]})


def _simo_resolved() -> dict[str, Any]:
    """What a Rust controller sends with a `simo` run of 2 s (the preset's values)."""
    return {
        "dt_s": 0.001,
        "steps": 2000,
        "x0": [0.5, 0.5],
        "reference": [
            {"constant": 0.0, "sinusoids": [{"amplitude": 1.0, "omega_rad_s": 1.0, "phase_rad": 0.0}]},
            {"constant": 0.0, "sinusoids": [{"amplitude": 1.0, "omega_rad_s": 1.0, "phase_rad": 0.0},
                                            {"amplitude": 1.0, "omega_rad_s": 1.0, "phase_rad": math.pi / 2}]},
        ],
        "state_bound": 1000.0,
    }


class Requests(unittest.TestCase):
    models = {"simo": k.simo_example(), "lag": _first_order()}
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
        plan = k.plan_of_request({"v": 1, "run": "r", "spec": self.spec, "resolved": _simo_resolved()}, self.models)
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
        good = _simo_resolved()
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
        request = {"v": 1, "run": "r1", "spec": self.spec, "resolved": {**_simo_resolved(), "x0": [1.0]}}
        reply = service._start_run(json.dumps(request).encode())
        self.assertEqual(
            reply, {"run": "r1", "accepted": False, "field": "resolved.x0", "reason": "needs 2 entries, got 1"}
        )
        reply = service._start_run(json.dumps({"v": 1, "run": "r1", "spec": {"scenario": "lag", "plant_params": {}}}).encode())
        self.assertEqual((reply["field"], reply["reason"]), ("plant_params", "model `lag` has no parameters a run may set (only `vsm` has)"))
        reply = service._start_run(b'{"v": 1, "run": "r1"}')
        self.assertEqual(reply["field"], "payload")


try:
    import zenoh  # noqa: F401

    HAVE_ZENOH = True
except ImportError:
    HAVE_ZENOH = False


Frames = dict[str, "queue.Queue[dict[str, Any]]"]


@unittest.skipUnless(HAVE_ZENOH, "needs eclipse-zenoh")
class OverTheBus(unittest.TestCase):
    """The service on one session, a hand-written controller on another (loopback, no scouting)."""

    def setUp(self) -> None:
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        endpoint = f"tcp/127.0.0.1:{port}"
        self.prefix = f"test-{uuid.uuid4().hex[:12]}"
        self.plant_session = k.open_session(listen=[endpoint])
        self.session = k.open_session(connect=[endpoint])
        self.service = k.PlantService(
            self.plant_session, [k.simo_example(), _first_order()], "p1", self.prefix, capacity=1,
            command_timeout_s=0.1, max_missing=2,
        ).start()
        deadline = time.time() + 10
        while not self.get("alive/plant/p1", liveliness=True):
            self.assertLess(time.time(), deadline, "the plant's token did not show")
            time.sleep(0.05)

    def tearDown(self) -> None:
        self.service.close()
        self.session.close()
        self.plant_session.close()

    def key(self, *parts: str) -> str:
        return "/".join([self.prefix, *parts])

    def get(self, key: str, payload: Any = None, liveliness: bool = False) -> list[Any]:
        if liveliness:
            return list(self.session.liveliness().get(self.key(key), timeout=2.0))
        replies = self.session.get(self.key(key), payload=None if payload is None else json.dumps(payload), timeout=5.0)
        return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    def start_run(self, run: str, spec: dict[str, Any]) -> tuple[dict[str, Any], Frames]:
        return self.start_run_with(run, spec)

    def next_of(self, frames: Frames, kind: str) -> dict[str, Any]:
        return frames[kind].get(timeout=10)

    def final_status(self, frames: Frames) -> dict[str, Any]:
        while True:
            status = self.next_of(frames, "status")
            if status["state"] not in ("running", "started"):
                return status

    def test_models_load_and_refusals(self) -> None:
        [models] = self.get("plants/p1/models")
        self.assertEqual([m["name"] for m in models["models"]], ["simo", "lag"])
        self.assertEqual(models["models"][0]["x0"], [0.5, 0.5])
        self.assertNotIn("x0", models["models"][1])
        [load] = self.get("plants/p1/load")
        self.assertEqual(load, {"v": 1, "plant": "p1", "active_runs": 0, "capacity": 1})
        reply, _ = self.start_run("r0", {"scenario": "nope"})
        self.assertEqual((reply["accepted"], reply["field"]), (False, "scenario"))
        [reply] = self.get("plants/p1/runs", {"v": 2, "run": "x", "spec": {}})
        self.assertEqual(reply["field"], "payload")

    def test_a_lockstep_run_with_timeouts_stop_and_capacity(self) -> None:
        command = self.session.declare_publisher(self.key("runs", "r1", "command"))
        control = self.session.declare_publisher(self.key("runs", "r1", "control"))
        self.addCleanup(command.undeclare)
        self.addCleanup(control.undeclare)
        reply, frames = self.start_run("r1", {"scenario": "lag", "duration": 100.0, "gamma_s": 0.5, "seed": 1})
        self.assertTrue(reply["accepted"], reply)
        self.assertEqual(self.next_of(frames, "status")["state"], "running")
        # At capacity, the next run is refused naming `plant`.
        busy, _ = self.start_run("r2", {"scenario": "lag"})
        self.assertEqual((busy["accepted"], busy["field"]), (False, "plant"))
        link = k.Link.sensor(k.LinkSpec.bernoulli(0.5), 1)
        # No x0: the run starts at the reference at t = 0.
        x = [1.0]
        for step in range(5):
            sensor = self.next_of(frames, "sensor")
            self.assertEqual(sensor["step"], step)
            self.assertEqual(sensor["x"], x if link.send(step) else None)
            command.put(json.dumps({"v": 1, "run": "r1", "step": step, "u": [1.0]}))
            if step:
                truth = self.next_of(frames, "truth")
                self.assertEqual((truth["step"], truth["u_applied"]), (step - 1, [1.0]))
            x = _first_order().advance(step * 0.1, x, [1.0])
        self.assertEqual(self.next_of(frames, "sensor")["step"], 5)
        control.put(json.dumps({"v": 1, "run": "r1", "command": "stop"}))
        status = self.final_status(frames)
        self.assertEqual(status["state"], "stopped", status)
        self.assertEqual(status["links"]["sensor"]["sent"], 6)
        # A run whose controller never answers fails after max_missing timeouts.
        reply, frames = self.start_run("r3", {"scenario": "lag"})
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        self.assertEqual((status["state"], status["steps"]), ("failed", 1), status)
        self.assertEqual(status["stats"]["commands_missing"], 2)
        self.assertIn("the controller is gone", status["reason"])

    def answer_with_zeros(self, run: str) -> None:
        command = self.session.declare_publisher(self.key("runs", run, "command"))
        self.addCleanup(command.undeclare)
        answer = lambda s: command.put(json.dumps({"v": 1, "run": run, "step": json.loads(s.payload.to_bytes())["step"], "u": [0.0]}))  # noqa: E731
        sub = self.session.declare_subscriber(self.key("runs", run, "sensor"), answer)
        self.addCleanup(sub.undeclare)

    def test_a_run_uses_the_resolved_values_else_the_specs(self) -> None:
        self.answer_with_zeros("res")
        resolved = {"dt_s": 0.05, "steps": 3, "x0": [3.0], "reference": [{"constant": 2.0}], "state_bound": 1e6}
        reply, frames = self.start_run_with("res", {"scenario": "lag", "x0": [9.0]}, resolved)
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        self.assertEqual((status["state"], status["steps"], status["total_steps"]), ("finished", 3, 3), status)
        truths = [self.next_of(frames, "truth") for _ in range(3)]
        self.assertEqual([t["t"] for t in truths], [0.0, 0.05, 0.1])
        self.assertEqual([t["x_d"] for t in truths], [[2.0]] * 3)
        x = [3.0]
        for step, truth in enumerate(truths):
            self.assertEqual(truth["x"], x)
            x = _first_order().advance_by(step * 0.05, 0.05, x, [0.0])
        # Without `resolved`: the spec's x0 and reference.
        self.answer_with_zeros("own")
        reply, frames = self.start_run_with("own", {"scenario": "lag", "x0": [9.0], "reference": [{"constant": -1.0}], "duration": 0.2})
        self.assertTrue(reply["accepted"], reply)
        self.assertEqual(self.final_status(frames)["state"], "finished")
        truth = self.next_of(frames, "truth")
        self.assertEqual((truth["step"], truth["x"], truth["x_d"]), (0, [9.0], [-1.0]))
        # The resolved bound is the run's: x0 past it diverges at the first step.
        self.answer_with_zeros("tight")
        reply, frames = self.start_run_with("tight", {"scenario": "lag"}, {**resolved, "state_bound": 1.0})
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        self.assertEqual(status["state"], "diverged", status)
        self.assertIn("exceeds the bound 1.000e0", status["reason"])

    def start_run_with(self, run: str, spec: dict[str, Any], resolved: Any = None) -> tuple[dict[str, Any], Frames]:
        frames: Frames = {name: queue.Queue() for name in ("sensor", "truth", "status")}
        subs = [
            self.session.declare_subscriber(self.key("runs", run, name), lambda s, q=q: q.put(json.loads(s.payload.to_bytes())))
            for name, q in frames.items()
        ]
        self.addCleanup(lambda: [s.undeclare() for s in subs])
        request: dict[str, Any] = {"v": 1, "run": run, "spec": spec}
        if resolved is not None:
            request["resolved"] = resolved
        [reply] = self.get("plants/p1/runs", request)
        return reply, frames

    def test_a_real_time_run_steps_on_the_clock(self) -> None:
        command = self.session.declare_publisher(self.key("runs", "rt", "command"))
        self.addCleanup(command.undeclare)
        answer = lambda s: command.put(json.dumps({"v": 1, "run": "rt", "step": json.loads(s.payload.to_bytes())["step"], "u": [0.0]}))  # noqa: E731
        sub = self.session.declare_subscriber(self.key("runs", "rt", "sensor"), answer)
        self.addCleanup(sub.undeclare)
        started = time.perf_counter()
        reply, frames = self.start_run("rt", {"scenario": "lag", "mode": "realtime", "dt": 0.01, "duration": 0.3})
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        took = time.perf_counter() - started
        self.assertEqual((status["state"], status["steps"]), ("finished", 30), status)
        self.assertGreaterEqual(took, 0.3)
        self.assertLessEqual(status["stats"]["deadline_misses"], 3, status)
        self.assertEqual(status["stats"]["deadline_misses"], status["stats"]["commands_missing"])


if __name__ == "__main__":
    unittest.main()

"""Models: RK4, g as rows or flat, step models, what a model advertises,
its refusals, its initial state, its divergence bound and its reference."""

from __future__ import annotations

import math
import unittest

import aic_plant as k
from samples import fields, first_order


class Models(unittest.TestCase):
    def test_rk4_is_fourth_order_accurate(self) -> None:
        model = first_order()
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
        info = first_order().info()
        self.assertEqual(
            sorted(info), ["description", "dt_s", "duration_s", "n_u", "n_x", "name", "q", "r", "reference"]
        )
        self.assertEqual(info["reference"], [{"constant": 1.0, "sinusoids": []}])
        simo = k.simo_example()
        full = k.Model(**{**fields(simo), "u_max": 15.7, "state_bound": 1e3, "controller": {"actor_hidden": 8}}).info()
        self.assertEqual(full["x0"], [0.5, 0.5])
        self.assertEqual((full["u_max"], full["state_bound"], full["controller"]), (15.7, 1e3, {"actor_hidden": 8}))

    def test_bad_models_name_the_field(self) -> None:
        base = fields(first_order())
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
        lag = first_order()
        self.assertEqual(lag.initial_state(), [1.0])
        waves = k.Model(**{**fields(lag), "reference": [k.constant(0.5) + k.sin(2.0, 3.0, 0.25)]})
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
        self.assertEqual(first_order().divergence_bound(), 1e3)
        bounded = k.Model(**{**fields(k.simo_example()), "state_bound": 50.0})
        self.assertEqual(bounded.divergence_bound(), 50.0)

    def test_a_run_plan_defaults_to_the_models_values(self) -> None:
        simo = k.simo_example()
        plan = k.RunPlan(simo, 0, k.LinkSpec(), k.LinkSpec(), 0.001, 10)
        self.assertEqual((plan.x0, plan.reference, plan.state_bound), ((0.5, 0.5), simo.signals, 2e3))
        self.assertEqual(plan.reference_at(1.0), simo.reference_at(1.0))
        lag = k.RunPlan(first_order(), 0, k.LinkSpec(), k.LinkSpec(), 0.1, 10, reference=(k.constant(4.0),))
        self.assertEqual((lag.x0, lag.state_bound), ((4.0,), 1e3))

    def test_the_reference_sums_as_rust_does(self) -> None:
        simo = k.simo_example()
        t = 1.234
        self.assertEqual(simo.reference_at(t), [math.sin(t), math.sin(t) + math.sin(t + math.pi / 2)])
        parsed = k.Signal.parse({"constant": 0.5, "sinusoids": [{"amplitude": 2.0, "omega_rad_s": 3.0}]})
        self.assertEqual(parsed, k.constant(0.5) + k.sin(2.0, 3.0))

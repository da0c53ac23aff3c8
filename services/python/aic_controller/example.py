"""A model-free law to copy, ``py_pd``: what ``python -m aic_controller`` serves."""

from __future__ import annotations

import math
from typing import Optional

from aic_plant.messages import FieldError

from .laws import RunInfo


class SaturatedPD:
    """Saturated PD per input on the first n_u states; holds its last command on a lost sample.

    Input i tracks state i: ``u_i = clamp(-(k_p e_i + k_d ė_i), ±u_max_i)``
    with ``e = x - x_d``. The gains follow from the run alone (the law knows
    no model): ``k_p = u_max_i`` (an error of one unit saturates the input;
    1 when the input is unbounded) and ``k_d = k_p · 20 Δt`` (the slope of
    the error looked at over 20 steps). ``ė`` is the error's slope between
    the last two samples, each taken when it was measured (``age_steps``).
    """

    def __init__(self, run: RunInfo) -> None:
        if run.n_u > run.n_x:
            raise FieldError(
                "controller.kind",
                f"py_pd drives input i from state i: it needs n_u ≤ n_x, model `{run.model}` has "
                f"n_u = {run.n_u}, n_x = {run.n_x}",
            )
        self.dt_s = run.dt_s
        self.u_max = run.u_max
        self.k_p = [m if math.isfinite(m) else 1.0 for m in run.u_max]
        self.k_d = [k * 20.0 * run.dt_s for k in self.k_p]
        self.u = [0.0] * run.n_u
        self.last: Optional[tuple[float, list[float]]] = None  # (measured at, e)

    def control(self, x: Optional[list[float]], t: float, reference: list[float], age_steps: int) -> list[float]:
        if x is None:
            return self.u
        measured_at = t - age_steps * self.dt_s
        e = [x[i] - reference[i] for i in range(len(self.u))]
        slope = [0.0] * len(e)
        if self.last is not None and measured_at > self.last[0]:
            span = measured_at - self.last[0]
            slope = [(a - b) / span for a, b in zip(e, self.last[1])]
        self.last = (measured_at, e)
        self.u = [
            max(-m, min(m, -(kp * ei + kd * di)))
            for m, kp, kd, ei, di in zip(self.u_max, self.k_p, self.k_d, e, slope)
        ]
        return self.u


def example_kinds() -> dict[str, type]:
    """The kinds ``python -m aic_controller`` serves: ``py_pd``."""
    return {"py_pd": SaturatedPD}

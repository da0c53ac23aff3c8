"""The paper's SIMO benchmark (section IV-A) as a ``Model``, the preset's
values exactly: what ``python -m aic_plant`` serves, and a model to copy."""

from __future__ import annotations

import math

from .model import Model
from .reference import sin


def _simo_f(t: float, x: list[float]) -> list[float]:
    c = math.cos(2.0 * x[0]) + 2.0
    return [-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c)]


def _simo_g(t: float, x: list[float]) -> list[list[float]]:
    return [[0.0], [math.cos(2.0 * x[0]) + 2.0]]


def simo_example() -> Model:
    """The SIMO benchmark as the ``simo`` preset has it (same reference,
    x0, Q, R, step and horizon): runs of it reproduce ``aic simulate``."""
    return Model(
        name="simo",
        description="SIMO benchmark (paper IV-A), simulated by a Python plant (aic_plant)",
        n_x=2,
        n_u=1,
        dt_s=0.001,
        duration_s=20.0,
        reference=[sin(1.0, 1.0), sin(1.0, 1.0) + sin(1.0, 1.0, math.pi / 2)],
        q=[0.5, 1.0],
        r=[5e-4],
        x0=[0.5, 0.5],
        f=_simo_f,
        g=_simo_g,
    )

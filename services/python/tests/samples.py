"""Models and requests several test files share: a first-order lag, a
model's fields as keyword arguments, and what a Rust controller resolves a
2 s `simo` run to. (On sys.path through pyproject.toml's pytest
`pythonpath`; the kit itself comes from the installed package.)"""

from __future__ import annotations

import math
from typing import Any

import aic_plant as k


def first_order() -> k.Model:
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


def fields(model: k.Model) -> dict[str, Any]:
    names = ["name", "n_x", "n_u", "dt_s", "duration_s", "reference", "q", "r", "f", "g", "step", "x0",
             "u_max", "state_bound", "controller", "description"]
    return {n: getattr(model, n) for n in names}


def simo_resolved() -> dict[str, Any]:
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

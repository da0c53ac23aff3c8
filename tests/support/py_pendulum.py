"""A plant of a system aic-cosim has never seen, in Python, through the
bring-your-own-plant kit (the installed `aic_plant` package of
services/python): a damped pendulum driven by a torque,
``θ̈ = −(g/l) sin θ − b θ̇ + τ / (m l²)``, state ``[θ (rad), θ̇ (rad/s)]``.
It is in neither the presets nor the unseen-plant suite;
tests/e2e/own_plant.rs runs it over REST on `aic up`.

usage: py_pendulum.py --connect tcp/127.0.0.1:PORT --prefix P --id PLANT
       (and every other flag of aic_plant.argument_parser)

It prints "ready" once its keys are declared and serves until its stdin closes.
"""

from __future__ import annotations

import math
import sys

import aic_plant

G_OVER_L, DAMPING, INERTIA = 9.81, 0.2, 0.5


def f(t: float, x: list[float]) -> list[float]:
    return [x[1], -G_OVER_L * math.sin(x[0]) - DAMPING * x[1]]


def g(t: float, x: list[float]) -> list[list[float]]:
    return [[0.0], [1.0 / INERTIA]]


# Swing ±0.5 rad at 2 rad/s: θ_d = 0.5 sin 2t, θ̇_d = cos 2t.
PENDULUM = aic_plant.Model(
    name="pendulum",
    description="Damped pendulum, torque input (a Python plant)",
    n_x=2,
    n_u=1,
    dt_s=0.001,
    duration_s=20.0,
    reference=[aic_plant.sin(0.5, 2.0), aic_plant.sin(1.0, 2.0, math.pi / 2)],
    q=[1.0, 0.2],
    r=[1e-3],
    x0=[0.0, 0.0],
    u_max=20.0,
    f=f,
    g=g,
)


def main() -> None:
    args = aic_plant.argument_parser(__doc__).parse_args()
    session = aic_plant.open_session(args.connect, args.listen, args.mode, args.scouting)
    service = aic_plant.PlantService(session, [PENDULUM], plant_id=args.id, prefix=args.prefix)
    with service:
        print("ready", flush=True)
        sys.stdin.read()  # until the test closes our stdin
    session.close()


if __name__ == "__main__":
    main()

"""A plant service in Python, a user of the bring-your-own-plant kit (the
installed `aic_plant` package, `pip install ./services/python`): the SIMO
benchmark (paper IV-A) given as f, g and its model info.
tests/e2e/python_plant.rs starts it against the Rust controller and checks
that its runs, with and without dropouts, reproduce `aic simulate` to the
bit.

usage: py_plant.py --connect tcp/127.0.0.1:PORT --prefix P --id PLANT [--garbage-load]
       (and every other flag of aic_plant.argument_parser)

It prints "ready" once its keys are declared and serves until its stdin closes.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import aic_plant


def f(t: float, x: list[float]) -> list[float]:
    """SIMO drift."""
    c = math.cos(2.0 * x[0]) + 2.0
    return [-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c)]


def g(t: float, x: list[float]) -> list[list[float]]:
    """SIMO input matrix, 2 × 1."""
    return [[0.0], [math.cos(2.0 * x[0]) + 2.0]]


SIMO = aic_plant.Model(
    name="simo",
    description="SIMO benchmark, simulated by a Python plant",
    n_x=2,
    n_u=1,
    dt_s=0.001,
    duration_s=20.0,
    reference=[aic_plant.sin(1.0, 1.0), aic_plant.sin(1.0, 1.0) + aic_plant.sin(1.0, 1.0, math.pi / 2)],
    q=[0.5, 1.0],
    r=[5e-4],
    x0=[0.5, 0.5],
    f=f,
    g=g,
)


class GarbageLoad(aic_plant.PlantService):
    """Answers `plants/{id}/load` with bytes that are not a load reply."""

    def load_payload(self) -> bytes:
        return b"\xff{not a load reply"


def main() -> None:
    parser = aic_plant.argument_parser(__doc__)
    parser.add_argument("--garbage-load", action="store_true", help="answer the load query with garbage")
    args = parser.parse_args()
    session = aic_plant.open_session(args.connect, args.listen, args.mode, args.scouting)
    kind: Any = GarbageLoad if args.garbage_load else aic_plant.PlantService
    service = kind(
        session,
        [SIMO],
        plant_id=args.id,
        prefix=args.prefix,
        capacity=args.capacity,
        command_timeout_s=args.command_timeout_ms / 1000.0,
        max_missing=args.max_missing,
    )
    with service:
        print("ready", flush=True)
        # Until the test closes our stdin.
        sys.stdin.read()
    session.close()


if __name__ == "__main__":
    main()

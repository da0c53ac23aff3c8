"""A controller service in Python, a user of the bring-your-own-controller
kit (the installed `aic_controller` package, `pip install ./services/python`):
it serves the kind `my_mpc`, a clamped proportional law.
tests/e2e/python_controller.rs starts it next to the Rust controller
service, names `my_mpc` in `POST /runs`, and recomputes every command of
the run bit for bit from the recorded samples, so keep the arithmetic as
it is (same operations, same order):

    for each input i < n_u:  e_i = x[i] - reference[i]
                             u_i = -(k_p * e_i),  k_p = 20.0
                             u_i = max(-m_i, min(m_i, u_i)),  m_i = u_max[i] (inf: unbounded)
    a lost sample (x is None): the last command again (at first, n_u zeros)

usage: py_controller.py --connect tcp/127.0.0.1:PORT --prefix P --id CONTROLLER
       (and every other flag of aic_controller.argument_parser)

It prints "ready" once its keys are declared and serves until its stdin closes.
"""

from __future__ import annotations

from typing import Optional

import aic_controller

K_P = 20.0


class MyMpc:
    """Clamped proportional law on the first n_u states (a stand-in for an MPC)."""

    def __init__(self, run: aic_controller.RunInfo) -> None:
        if run.n_u > run.n_x:
            raise aic_controller.FieldError(
                "controller.kind", f"my_mpc drives input i from state i: it needs n_u ≤ n_x, got n_u = {run.n_u}, n_x = {run.n_x}"
            )
        self.u_max = run.u_max
        self.u = [0.0] * run.n_u

    def control(self, x: Optional[list[float]], t: float, reference: list[float]) -> list[float]:
        if x is None:
            return self.u
        u = []
        for i in range(len(self.u)):
            e_i = x[i] - reference[i]
            u_i = -(K_P * e_i)
            m = self.u_max[i]
            u.append(max(-m, min(m, u_i)))
        self.u = u
        return u


if __name__ == "__main__":
    aic_controller.main({"my_mpc": MyMpc})

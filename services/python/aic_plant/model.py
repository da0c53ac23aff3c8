"""What a plant simulates: a ``Model`` is what it advertises on
``…/models`` (``ModelInfo``: dimensions, step, horizon, reference, Q, R,
the optional x0, u_max, state bound and controller parameters) and its
dynamics (``f`` and ``g``, or a ``step``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence, Union

from .integration import DriftFn, InputFn, StepFn, Vector, _flat_g, rk4_step
from .reference import Signal, default_state_bound
from .values import _chunk_problem, _is_number

@dataclass
class Model:
    """One model a plant simulates: what it advertises on ``…/models``
    (``ModelInfo``) and its dynamics.

    Dynamics: ``f(t, x)`` (length ``n_x``) and ``g(t, x)`` (``n_x × n_u``, as
    rows or row-major flat) for ``ẋ = f + g u``, integrated with RK4; or
    ``step(t, x, u, dt_s)`` returning the state after one step with ``u``
    held (then ``g``, if given, is only reported in the truth frames, for the
    identifier-alignment metric; without it the truth frames carry zeros and
    the alignment metric is meaningless).

    ``x0`` is the initial state (when absent, the run's reference at t = 0:
    the model's, or the one the run spec gives); ``state_bound`` the state
    norm past which a run has diverged (when absent,
    ``default_state_bound(reference)`` of the model's reference: 10³ × its
    size, at least 10³). ``x0``, ``u_max``, ``state_bound`` and
    ``controller`` (a mapping of controller parameters) are advertised only
    when set.
    """

    name: str
    n_x: int
    n_u: int
    dt_s: float
    duration_s: float
    reference: Sequence[Union[Signal, Mapping[str, Any], float]]
    q: Vector
    r: Vector
    f: Optional[DriftFn] = None
    g: Optional[InputFn] = None
    step: Optional[StepFn] = None
    x0: Optional[Vector] = None
    u_max: Optional[float] = None
    state_bound: Optional[float] = None
    controller: Optional[Mapping[str, Any]] = None
    description: str = ""
    signals: tuple[Signal, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        problem = _chunk_problem(self.name)
        if problem:
            raise ValueError(f"Model.name: `{self.name}` {problem}")
        for name in ("n_x", "n_u"):
            n = getattr(self, name)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"Model.{name}: must be an integer ≥ 1, got {n!r}")
        for name in ("dt_s", "duration_s"):
            v = getattr(self, name)
            if not (_is_number(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"Model.{name}: must be a number of seconds > 0, got {v!r}")
        self.signals = tuple(Signal.parse(s) for s in self.reference)
        for name, expected in (("reference", self.n_x), ("q", self.n_x), ("r", self.n_u)):
            got = len(self.signals) if name == "reference" else len(getattr(self, name))
            if got != expected:
                raise ValueError(f"Model.{name}: has {got} entries, the model has {expected}")
        if self.x0 is not None and len(self.x0) != self.n_x:
            raise ValueError(f"Model.x0: has {len(self.x0)} entries, n_x is {self.n_x}")
        if self.step is None and (self.f is None or self.g is None):
            raise ValueError("Model: give either f and g, or step")
        if self.step is not None and self.f is not None:
            raise ValueError("Model: give either f and g, or step, not both")

    def info(self) -> dict[str, Any]:
        """The model as advertised on ``…/plants/{id}/models``: the optional
        fields only when set."""
        info: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "n_x": self.n_x,
            "n_u": self.n_u,
            "dt_s": float(self.dt_s),
            "duration_s": float(self.duration_s),
            "reference": [s.to_json() for s in self.signals],
            "q": [float(v) for v in self.q],
            "r": [float(v) for v in self.r],
        }
        if self.x0 is not None:
            info["x0"] = [float(v) for v in self.x0]
        if self.u_max is not None:
            info["u_max"] = float(self.u_max)
        if self.state_bound is not None:
            info["state_bound"] = float(self.state_bound)
        if self.controller is not None:
            info["controller"] = dict(self.controller)
        return info

    def initial_state(self, reference: Optional[Sequence[Signal]] = None) -> list[float]:
        """``x0``, or the reference at t = 0: ``reference`` (a run's own)
        when given, else the model's (``ModelDescription::initial_state``)."""
        if self.x0 is not None:
            return [float(v) for v in self.x0]
        return [s.value(0.0) for s in (self.signals if reference is None else reference)]

    def divergence_bound(self) -> float:
        """``state_bound``, or ``default_state_bound`` of the model's reference."""
        if self.state_bound is not None:
            return float(self.state_bound)
        return default_state_bound(self.signals)

    def reference_at(self, t_s: float) -> list[float]:
        """``x_d(t)``."""
        return [s.value(t_s) for s in self.signals]

    def input_matrix(self, t_s: float, x: list[float]) -> list[float]:
        """``g(t, x)`` row-major flat (zeros for a ``step`` model without ``g``)."""
        if self.g is None:
            return [0.0] * (self.n_x * self.n_u)
        return _flat_g(self.g(t_s, x), self.n_x, self.n_u)

    def advance(self, t_s: float, x: list[float], u: list[float]) -> list[float]:
        """The state one step of ``dt_s`` after ``x`` at ``t_s`` with ``u`` held."""
        return self.advance_by(t_s, self.dt_s, x, u)

    def advance_by(self, t_s: float, dt_s: float, x: list[float], u: list[float]) -> list[float]:
        """The state ``dt_s`` after ``x`` at ``t_s`` with ``u`` held."""
        if self.step is not None:
            nxt = [float(v) for v in self.step(t_s, list(x), list(u), dt_s)]
            if len(nxt) != self.n_x:
                raise ValueError(f"step returned {len(nxt)} states, n_x is {self.n_x}")
            return nxt
        assert self.f is not None and self.g is not None
        return rk4_step(self.f, self.g, t_s, dt_s, x, u, self.n_x, self.n_u)

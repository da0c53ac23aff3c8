"""What a served controller is given: the kinds a user offers (a function
or a class per kind name, checked once), a run's law request parsed into a
``RunInfo`` with each refusal naming the field at fault, and whether a law
takes the sample's age (a fourth parameter ``age_steps``)."""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Optional, Union

from aic_plant.messages import FieldError
from aic_plant.reference import Signal
from aic_plant.specs import MAX_STEPS, _parse_reference, _parse_x0
from aic_plant.values import _as_float, _chunk_problem, _is_number, _shown

#: The kinds the Rust controller service has laws of (``ControllerKind::ALL``):
#: a run naming one never reaches a served controller, so none may be served.
BUILTIN_KINDS = ("aic", "aic_hold", "pid", "lqr_kf", "oracle_fl", "vsm_droop")

#: A kind as the user gives it: ``control(x, t, reference[, age_steps])``, or
#: a class instantiated once per run with its ``RunInfo`` whose ``control``
#: has that signature.
Law = Union[Callable[..., Any], type]


@dataclass(frozen=True)
class RunInfo:
    """One run as the Rust controller service resolved it (the law
    request): what a controller class is constructed with.

    ``reference`` holds one signal per state (``reference_at(t)`` is x_d(t),
    bit-identical to the Rust side's); ``u_max`` one bound per input,
    ``inf`` where the input is unbounded; ``spec`` the user's run spec as
    given to ``POST /runs``."""

    run: str
    kind: str
    plant: str
    model: str
    n_x: int
    n_u: int
    dt_s: float
    steps: int
    x0: tuple[float, ...]
    reference: tuple[Signal, ...]
    state_bound: float
    q: tuple[float, ...]
    r: tuple[float, ...]
    u_max: tuple[float, ...]
    spec: dict[str, Any] = field(default_factory=dict)

    def reference_at(self, t_s: float) -> list[float]:
        """x_d(t): what ``control`` is given as ``reference`` at ``t_s``."""
        return [s.value(t_s) for s in self.reference]


@dataclass(frozen=True)
class Kind:
    """One offered kind, checked: its law, whether it is a class, whether
    its ``control`` takes ``age_steps``, and its one-line description."""

    name: str
    law: Law
    is_class: bool
    description: str

    def info(self) -> dict[str, str]:
        """As on ``…/kinds``."""
        return {"name": self.name, "description": self.description}


def check_kinds(kinds: Mapping[str, Law]) -> dict[str, Kind]:
    """The kinds a controller service offers, checked: each name a key chunk
    and none of ``BUILTIN_KINDS``, each law a callable or a class with a
    ``control`` method. ``ValueError`` naming the kind otherwise."""
    if not isinstance(kinds, Mapping):
        raise ValueError(f"kinds must be a mapping of kind name to function or class, got {type(kinds).__name__}")
    checked: dict[str, Kind] = {}
    for name, law in kinds.items():
        problem = _chunk_problem(name)
        if problem:
            raise ValueError(f"controller kind `{name}` {problem}")
        if name in BUILTIN_KINDS:
            raise ValueError(
                f"controller kind `{name}` is a built-in kind of the Rust controller service "
                f"({', '.join(BUILTIN_KINDS)}): a run naming it would never reach this one"
            )
        is_class = inspect.isclass(law)
        if is_class and not callable(getattr(law, "control", None)):
            raise ValueError(f"controller kind `{name}`: class {law.__name__} has no method control(x, t, reference)")
        if not is_class and not callable(law):
            raise ValueError(f"controller kind `{name}`: {law!r} is neither a function nor a class")
        checked[name] = Kind(name, law, is_class, _first_line(law.__doc__))
    if not checked:
        raise ValueError("a controller service needs at least one kind")
    return checked


def _first_line(doc: Optional[str]) -> str:
    lines = inspect.cleandoc(doc).splitlines() if doc else []
    return lines[0].strip() if lines else ""


def takes_age(law: Callable[..., Any]) -> bool:
    """Whether ``law`` (a function or a bound method) accepts a fourth
    parameter named ``age_steps`` (positional or keyword-only): then it is
    called as ``law(x, t, reference, age_steps)``, else with three."""
    try:
        params = list(inspect.signature(law).parameters.values())
    except (TypeError, ValueError):  # builtins without a signature: three arguments
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if len(positional) >= 4 and positional[3].name == "age_steps":
        return True
    return any(p.name == "age_steps" and p.kind == p.KEYWORD_ONLY for p in params)


def _payload(reason: str) -> FieldError:
    return FieldError("payload", f"malformed law request: {reason}")


def _count(request: Mapping[str, Any], key: str, most: Optional[int] = None) -> int:
    v = request.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1 or (most is not None and v > most):
        allowed = f"1..={most}" if most is not None else "≥ 1"
        raise _payload(f"`{key}` must be a whole number in {allowed}, got {_shown(v)}")
    return v


def _positive(request: Mapping[str, Any], key: str) -> float:
    v = _as_float(request.get(key))
    if v is None or not (math.isfinite(v) and v > 0):
        raise _payload(f"`{key}` must be a finite number > 0, got {_shown(request.get(key))}")
    return v


def _string(request: Mapping[str, Any], key: str) -> str:
    v = request.get(key)
    if not isinstance(v, str):
        raise _payload(f"`{key}` must be a string, got {_shown(v)}")
    return v


def _vector(request: Mapping[str, Any], key: str, n: int) -> tuple[float, ...]:
    try:
        return _parse_x0(request.get(key), n, key, index_in_field=False)
    except FieldError as e:
        raise _payload(f"`{key}` {e.reason}") from None


def _u_max(value: Any, n_u: int) -> tuple[float, ...]:
    """``UMax`` as Rust reads it: one bound for every input, one per input,
    or none (``null`` or absent); each finite and > 0."""
    if value is None:
        return (math.inf,) * n_u
    bounds = [value] * n_u if _is_number(value) else value
    if not isinstance(bounds, list) or len(bounds) != n_u:
        raise _payload(f"`u_max` must be a number, a list of n_u = {n_u} numbers or null, got {_shown(value)}")
    out = tuple(_as_float(b) for b in bounds)
    if not all(b is not None and math.isfinite(b) and b > 0 for b in out):
        raise _payload(f"`u_max` must be finite numbers > 0, got {_shown(value)}")
    return out  # type: ignore[return-value]  # every entry checked above


def parse_law_request(request: Any, offered: Mapping[str, Any]) -> RunInfo:
    """A law request (the payload on ``…/controllers/{id}/runs``, decoded)
    as a ``RunInfo``, its kind one of ``offered``. Raises ``FieldError``:
    at ``run`` for an id that is no key chunk, at ``kind`` for a kind not
    offered (naming those that are), at ``payload`` for anything else
    malformed (naming the entry)."""
    if not isinstance(request, Mapping):
        raise _payload(f"not a JSON object: {_shown(request)}")
    run = _string(request, "run")
    problem = _chunk_problem(run)
    if problem:
        raise FieldError("run", f"run id `{run}` {problem}")
    kind = _string(request, "kind")
    if kind not in offered:
        raise FieldError("kind", f"controller kind `{kind}` is not offered here (offered: {', '.join(offered)})")
    plant, model = _string(request, "plant"), _string(request, "model")
    n_x, n_u = _count(request, "n_x"), _count(request, "n_u")
    dt_s, steps = _positive(request, "dt_s"), _count(request, "steps", MAX_STEPS)
    x0 = _vector(request, "x0", n_x)
    try:
        reference = _parse_reference(request.get("reference"), n_x, "reference")
    except FieldError as e:
        raise _payload(f"`reference` {e.reason}") from None
    state_bound = _positive(request, "state_bound")
    q, r = _vector(request, "q", n_x), _vector(request, "r", n_u)
    u_max = _u_max(request.get("u_max"), n_u)
    spec = request.get("spec")
    if not isinstance(spec, dict):
        raise _payload(f"`spec` must be an object (the run spec), got {_shown(spec)}")
    return RunInfo(run, kind, plant, model, n_x, n_u, dt_s, steps, x0, reference, state_bound, q, r, u_max, spec)

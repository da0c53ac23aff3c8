"""A run request checked against the models of a plant: its spec resolved
as the Rust plant resolves it (``RunSpec::resolve_model``), each refusal
naming the field at fault, and the controller's ``resolved`` values taken
in place of the plant's own when the request carries them."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, Optional

from .links import LinkSpec
from .messages import FieldError
from .model import Model
from .reference import Signal, Sinusoid
from .streams import _M64
from .values import _as_float, _is_number, _round_half_away, _shown

_SPEC_FIELDS = {
    "scenario", "gamma_s", "gamma_c", "seed", "duration", "dt", "mode", "plant", "open_loop", "controller", "links",
    "x0", "reference", "plant_params",
}
#: Longest run a spec may ask for, in steps (``scenario::MAX_STEPS``).
MAX_STEPS = 10_000_000
#: Controller overrides that are vectors, with the dimension each must have.
_OVERRIDE_DIMS = {"a_c": "n_x", "q": "n_x", "r": "n_u", "init_critic_diag": "n_x", "identifier_origin": "n_x"}


@dataclass(frozen=True)
class RunPlan:
    """A checked run spec: what the plant side of the run needs.

    ``x0``, ``reference`` (the signals of the truth frames' ``x_d``) and
    ``state_bound`` are the run's own; left out, they are the model's
    (``x0`` then the reference at t = 0, ``state_bound`` then
    ``Model.divergence_bound``)."""

    model: Model
    seed: int
    sensor: LinkSpec
    actuator: LinkSpec
    dt_s: float
    steps: int
    realtime: bool = False
    x0: Optional[tuple[float, ...]] = None
    reference: Optional[tuple[Signal, ...]] = None
    state_bound: Optional[float] = None

    def __post_init__(self) -> None:
        reference = self.model.signals if self.reference is None else tuple(Signal.parse(s) for s in self.reference)
        object.__setattr__(self, "reference", reference)
        x0 = self.model.initial_state(reference) if self.x0 is None else self.x0
        object.__setattr__(self, "x0", tuple(float(v) for v in x0))
        bound = self.model.divergence_bound() if self.state_bound is None else self.state_bound
        object.__setattr__(self, "state_bound", float(bound))

    def reference_at(self, t_s: float) -> list[float]:
        """The run's ``x_d(t)``."""
        assert self.reference is not None
        return [s.value(t_s) for s in self.reference]


def _link(spec: Mapping[str, Any], name: str, shorthand: str, links: Mapping[str, Any]) -> LinkSpec:
    gamma = spec.get(shorthand, 1.0)
    if not (_is_number(gamma) and 0.0 <= gamma <= 1.0):
        raise FieldError(shorthand, f"must be in [0, 1], got {gamma}")
    given = links.get(name)
    if given is None:
        return LinkSpec.bernoulli(gamma)
    if gamma != 1.0:
        raise FieldError(shorthand, f"give the {name} link either as `{shorthand}` or as `links.{name}`, not both")
    return LinkSpec.parse(given, f"links.{name}")


def _parse_x0(value: Any, n_x: int, at: str, index_in_field: bool = True) -> tuple[float, ...]:
    """An initial state of ``n_x`` finite numbers (``RunSpec::set_run_values``):
    ``FieldError`` at ``at`` (``at[i]`` for entry i, or ``at`` naming the
    entry in the reason when ``index_in_field`` is false)."""
    if not isinstance(value, (list, tuple)):
        raise FieldError(at, f"must be a list of {n_x} numbers, got {_shown(value)}")
    if len(value) != n_x:
        raise FieldError(at, f"needs {n_x} entries, got {len(value)}")
    out = []
    for i, v in enumerate(value):
        x = _as_float(v)
        if x is None or not math.isfinite(x):
            shown = _shown(v if x is None else x)
            if index_in_field:
                raise FieldError(f"{at}[{i}]", f"must be finite, got {shown}")
            raise FieldError(at, f"entry {i} must be finite, got {shown}")
        out.append(x)
    return tuple(out)


def _parse_reference(value: Any, n_x: int, at: str) -> tuple[Signal, ...]:
    """A reference of ``n_x`` signals, as JSON (``ReferenceSpec``): each
    ``{"constant": c, "sinusoids": [{"amplitude": a, "omega_rad_s": w,
    "phase_rad": p}]}``, ``constant``, ``sinusoids`` and ``phase_rad``
    defaulting to 0, [] and 0; every ``FieldError`` is at ``at``."""
    if not isinstance(value, (list, tuple)):
        raise FieldError(at, f"must be a list of {n_x} signals, got {_shown(value)}")
    signals: list[Signal] = []
    finite = True
    for i, signal in enumerate(value):
        if not isinstance(signal, Mapping):
            raise FieldError(at, f"signal {i} must be an object {{constant, sinusoids}}, got {_shown(signal)}")
        c = _as_float(signal.get("constant", 0.0))
        if c is None:
            raise FieldError(at, f"signal {i}: `constant` must be a number, got {_shown(signal.get('constant'))}")
        waves = signal.get("sinusoids", [])
        if not isinstance(waves, (list, tuple)):
            raise FieldError(at, f"signal {i}: `sinusoids` must be a list, got {_shown(waves)}")
        parsed: list[Sinusoid] = []
        for j, w in enumerate(waves):
            if not isinstance(w, Mapping):
                raise FieldError(at, f"signal {i}: sinusoid {j} must be an object, got {_shown(w)}")
            numbers = []
            for key in ("amplitude", "omega_rad_s", "phase_rad"):
                if key not in w and key != "phase_rad":
                    raise FieldError(at, f"signal {i}: sinusoid {j} has no `{key}`")
                v = _as_float(w.get(key, 0.0))
                if v is None:
                    raise FieldError(at, f"signal {i}: sinusoid {j}: `{key}` must be a number, got {_shown(w.get(key))}")
                numbers.append(v)
            parsed.append(Sinusoid(*numbers))
        s = Signal(c, tuple(parsed))
        finite = finite and math.isfinite(s.constant) and all(
            math.isfinite(w.amplitude) and math.isfinite(w.omega_rad_s) and math.isfinite(w.phase_rad) for w in s.sinusoids
        )
        signals.append(s)
    if len(signals) != n_x:
        raise FieldError(at, f"needs one signal per state ({n_x}), got {len(signals)}")
    if not finite:
        raise FieldError(at, "entries must be finite")
    return tuple(signals)


def _no_plant_params(model: Model) -> FieldError:
    return FieldError("plant_params", f"model `{model.name}` has no parameters a run may set (only `vsm` has)")


def resolve(spec: Any, models: Mapping[str, Model]) -> RunPlan:
    """Checks a run spec as the Rust plant does (``RunSpec::resolve_model``)
    against the models this plant simulates; ``FieldError`` names what is
    wrong. The plan's ``x0`` is the spec's, else the model's, else the
    run's reference (the spec's, else the model's) at t = 0; its
    ``reference`` the spec's, else the model's; its ``state_bound`` the
    model's ``divergence_bound()`` (of the model's reference, whatever the
    spec's)."""
    if not isinstance(spec, Mapping):
        raise FieldError("spec", "must be an object")
    for key in spec:
        if key not in _SPEC_FIELDS:
            raise FieldError(key, f"unknown field of a run spec (known: {', '.join(sorted(_SPEC_FIELDS))})")
    name = spec.get("scenario")
    model = models.get(name) if isinstance(name, str) else None
    if model is None:
        raise FieldError("scenario", f"unknown scenario `{name}` (known: {', '.join(models)})")
    links = spec.get("links") or {}
    if not isinstance(links, Mapping):
        raise FieldError("links", "must be an object")
    for key in links:
        if key not in ("sensor", "actuator"):
            raise FieldError(f"links.{key}", "unknown link (known: sensor, actuator)")
    sensor = _link(spec, "sensor", "gamma_s", links)
    actuator = _link(spec, "actuator", "gamma_c", links)
    if sensor.on_loss != "zero":
        raise FieldError("links.sensor.on_loss", "only the actuator link has `on_loss`")
    seed = spec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= _M64:
        raise FieldError("seed", f"must be a whole number in 0..2^64, got {seed}")
    mode = spec.get("mode", "lockstep")
    if mode not in ("lockstep", "realtime"):
        raise FieldError("mode", f"unknown mode `{mode}` (known: lockstep, realtime)")
    if spec.get("plant_params") is not None:
        raise _no_plant_params(model)
    dt = spec.get("dt")
    dt_s = float(model.dt_s)
    if dt is not None:
        if not (_is_number(dt) and math.isfinite(dt) and dt > 0):
            raise FieldError("dt", f"must be a number of seconds > 0, got {dt}")
        if dt > 1.0:
            raise FieldError("dt", f"must be ≤ 1 s, got {dt}")
        dt_s = float(dt)
    duration = spec.get("duration")
    duration_s = float(model.duration_s)
    if duration is not None:
        if not (_is_number(duration) and math.isfinite(duration) and duration > 0):
            raise FieldError("duration", f"must be a number of seconds > 0, got {duration}")
        duration_s = float(duration)
    reference: Optional[tuple[Signal, ...]] = None
    if spec.get("reference") is not None:
        reference = _parse_reference(spec["reference"], model.n_x, "reference")
    x0: Optional[tuple[float, ...]] = None
    if spec.get("x0") is not None:
        x0 = _parse_x0(spec["x0"], model.n_x, "x0")
    steps = _round_half_away(duration_s / dt_s)
    if steps < 1 or steps > MAX_STEPS:
        raise FieldError("duration", f"gives {steps} steps of dt = {dt_s} s; allowed 1..={MAX_STEPS}")
    overrides = spec.get("controller") or {}
    if not isinstance(overrides, Mapping):
        raise FieldError("controller", "must be an object")
    for key, dim in _OVERRIDE_DIMS.items():
        value = overrides.get(key)
        expected = getattr(model, dim)
        if value is None or (key == "identifier_origin" and value == []):
            continue
        if not isinstance(value, list) or len(value) != expected:
            got = len(value) if isinstance(value, list) else value
            raise FieldError(f"controller.{key}", f"must have {dim} = {expected} entries for model `{model.name}`, got {got}")
    return RunPlan(
        model, seed, sensor, actuator, dt_s, int(steps), mode == "realtime",
        x0=x0, reference=reference, state_bound=model.divergence_bound(),
    )


def _resolved_number(resolved: Mapping[str, Any], key: str) -> float:
    if key not in resolved or resolved[key] is None:
        raise FieldError(f"resolved.{key}", "missing")
    v = _as_float(resolved[key])
    if v is None or not (math.isfinite(v) and v > 0):
        raise FieldError(f"resolved.{key}", f"must be a finite number > 0, got {_shown(resolved[key])}")
    return v


def plan_of_request(request: Mapping[str, Any], models: Mapping[str, Model]) -> RunPlan:
    """The plan of a run request (``{"v": 1, "run": …, "spec": {…},
    "resolved": {…}}``): its spec checked by ``resolve``, then, when the
    request carries ``resolved`` (the values the controller resolved the
    spec to: ``dt_s``, ``steps``, ``x0``, ``reference``, ``state_bound``),
    those values in place of the plant's own, so that the run uses the
    controller's step, horizon, initial state, reference and bound.
    A malformed ``resolved`` is a ``FieldError`` at ``resolved.<name>``;
    an absent (or null) one leaves the plant's own resolution."""
    plan = resolve(request.get("spec"), models)
    resolved = request.get("resolved")
    if resolved is None:
        return plan
    if not isinstance(resolved, Mapping):
        raise FieldError("resolved", f"must be an object, got {_shown(resolved)}")
    model = plan.model
    dt_s = _resolved_number(resolved, "dt_s")
    if "steps" not in resolved or resolved["steps"] is None:
        raise FieldError("resolved.steps", "missing")
    steps = resolved["steps"]
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
        raise FieldError("resolved.steps", f"must be a whole number of steps in 1..={MAX_STEPS}, got {_shown(steps)}")
    if "x0" not in resolved or resolved["x0"] is None:
        raise FieldError("resolved.x0", "missing")
    x0 = _parse_x0(resolved["x0"], model.n_x, "resolved.x0", index_in_field=False)
    if "reference" not in resolved or resolved["reference"] is None:
        raise FieldError("resolved.reference", "missing")
    reference = _parse_reference(resolved["reference"], model.n_x, "resolved.reference")
    state_bound = _resolved_number(resolved, "state_bound")
    if resolved.get("plant_params") is not None:
        raise FieldError("resolved.plant_params", _no_plant_params(model).reason)
    return replace(plan, dt_s=dt_s, steps=steps, x0=x0, reference=reference, state_bound=state_bound)

"""aic_plant: bring your own plant to aic-cosim, in Python.

An installable package (``pip install ./services/python``), no dependency
but ``eclipse-zenoh`` (1.10) and the standard library. Describe a model —
its dynamics and what the controller needs to know of it — and this
package turns it into a plant service that speaks the whole bus contract
of aic-cosim (contract version ``CONTRACT_VERSION``; ``docs/``, "The bus";
``schemas/``), as the Rust plant service (``src/bus/plant.rs``) does:

- a liveliness token ``{prefix}/alive/plant/{id}`` and the queryables
  ``{prefix}/plants/{id}/models``, ``…/runs`` and ``…/load``;
- run requests, accepted or refused with the field at fault (unknown model,
  wrong dimensions, link models it does not simulate, capacity);
- lockstep runs: the sensor frame of step k, then the command k (or its
  timeout), then the step; real-time runs on the wall clock; truth frames, status events (``running``, then
  ``finished`` / ``stopped`` / ``failed`` / ``diverged`` with the loop
  statistics and what the links did), ``stop`` on the control key;
- seeded links, as ``src/link`` has them — a loss stage (Bernoulli,
  Gilbert–Elliott, none) then a delay with jitter — drawn from the same
  random streams as the Rust side (SplitMix64 → ``rand_core``'s PCG32 seed
  expansion → ChaCha8, in pure Python) in the same order, so that a run
  with dropouts and delays repeats ``aic simulate`` to the bit.

A model is given either as ``f(t, x)`` and ``g(t, x)`` (``ẋ = f + g u``,
integrated with classic RK4, the input held over the step, in the same
order of floating-point operations as ``src/plants/mod.rs``) or as a
``step(t, x, u, dt_s)`` that returns the next state::

    import math, aic_plant

    def f(t, x):
        c = math.cos(2.0 * x[0]) + 2.0
        return [-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c)]

    def g(t, x):                      # n_x × n_u, rows or row-major flat
        return [[0.0], [math.cos(2.0 * x[0]) + 2.0]]

    simo = aic_plant.Model(
        name="simo", n_x=2, n_u=1, dt_s=0.001, duration_s=20.0,
        reference=[aic_plant.sin(1.0, 1.0),
                   aic_plant.sin(1.0, 1.0) + aic_plant.sin(1.0, 1.0, math.pi / 2)],
        q=[0.5, 1.0], r=[5e-4], x0=[0.5, 0.5], f=f, g=g)

    aic_plant.main([simo])            # --connect/--listen/--prefix/--id/--capacity …

``python -m aic_plant`` serves that SIMO model (``python -m aic_plant
--connect tcp/127.0.0.1:7447``).

A run spec (``spec`` of a request on ``…/runs``) may set, besides the
scenario, links, seed, step, horizon, mode and controller overrides, the
run's initial state ``x0`` (``n_x`` finite numbers) and its ``reference``
(one signal per state, ``{"constant": c, "sinusoids": [{"amplitude": a,
"omega_rad_s": w, "phase_rad": p}]}``); ``plant_params`` is refused (only
the Rust ``vsm`` preset has parameters). As in Rust's ``ModelDescription``,
a run without ``x0`` (neither the spec's nor the model's) starts at the
run's reference at t = 0, and a model without ``state_bound`` diverges past
``default_state_bound`` of its reference (10³ × the reference's size, at
least 10³; the size is the largest ``|constant| + Σ |amplitude|`` of a
state). A run request may carry ``resolved``: the ``dt_s``, ``steps``,
``x0``, ``reference`` and ``state_bound`` the controller resolved the spec
to. When it does, the run uses those values (so both sides share one
reference and bound), and a malformed one is refused naming
``resolved.<name>``; without it (older controllers) the plant resolves the
spec itself (``resolve``, ``plan_of_request``).

Real time (``"mode": "realtime"``) steps on the wall clock every Δt as the
Rust plant does; a command after its deadline counts as an actuator drop.
Python's clock and threads make misses likelier than in Rust at Δt = 1 ms
(the final status counts them: ``deadline_misses``).

The modules, lowest first: ``values`` (JSON values as Rust reads them),
``streams`` (the seeded ChaCha8 streams), ``messages`` (the contract version,
encoding, ``FieldError``), ``links``, ``reference``, ``integration`` (RK4),
``model``, ``specs`` (run specs and requests), ``plant_loop`` (one run),
``service`` (``PlantService``), ``cli`` (``argument_parser``, ``serve``,
``main``) and ``example`` (the SIMO benchmark). Every public name is here.
"""

from __future__ import annotations

from .cli import argument_parser, main, serve
from .example import simo_example
from .integration import DriftFn, InputFn, StepFn, Vector, rk4_step
from .links import MAX_DELAY_STEPS, MAX_JITTER_STEPS, Link, LinkSpec
from .messages import CONTRACT_VERSION, VERSION, FieldError, decode, encode
from .model import Model
from .reference import DEFAULT_STATE_BOUND, Signal, Sinusoid, constant, default_state_bound, sin
from .service import Counters, PlantService, open_session
from .specs import MAX_STEPS, RunPlan, plan_of_request, resolve
from .streams import (
    ACTUATOR_LINK,
    CONTROLLER_WEIGHTS,
    SENSOR_LINK,
    ChaCha8,
    splitmix64,
    stream,
    stream_seed,
    uniform,
)

#: The package's version; its local part names the bus contract it speaks
#: (``CONTRACT_VERSION``, the ``"v"`` of every message). pyproject.toml reads it.
__version__ = "0.1.0+contract.1"

__all__ = [
    "__version__",
    "CONTRACT_VERSION",
    "VERSION",
    "Model",
    "Signal",
    "Sinusoid",
    "sin",
    "constant",
    "FieldError",
    "PlantService",
    "Counters",
    "open_session",
    "serve",
    "main",
    "argument_parser",
    "ChaCha8",
    "splitmix64",
    "stream_seed",
    "stream",
    "uniform",
    "Link",
    "LinkSpec",
    "MAX_DELAY_STEPS",
    "MAX_JITTER_STEPS",
    "rk4_step",
    "Vector",
    "DriftFn",
    "InputFn",
    "StepFn",
    "SENSOR_LINK",
    "ACTUATOR_LINK",
    "CONTROLLER_WEIGHTS",
    "DEFAULT_STATE_BOUND",
    "default_state_bound",
    "MAX_STEPS",
    "RunPlan",
    "resolve",
    "plan_of_request",
    "encode",
    "decode",
    "simo_example",
]

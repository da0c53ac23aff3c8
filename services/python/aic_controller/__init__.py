"""aic_controller: bring your own controller to aic-cosim, in Python.

The second kit of the ``aic-plant`` distribution (``pip install
./services/python``), beside ``aic_plant``, whose messages, references and
sessions it uses. Write a law — ``control(x, t, reference) -> u`` — and
this package serves it as a controller service on the bus, which the Rust
controller service (the REST API) sends every run whose spec names the
law's kind (``POST /runs {"controller": {"kind": "my_law"}, …}``, a kind no
built-in law has)::

    import aic_controller

    def my_law(x, t, reference):          # x: list of n_x floats, or None (lost)
        if x is None:
            return [0.0]
        return [max(-10.0, min(10.0, -20.0 * (x[0] - reference[0])))]

    aic_controller.main({"my_law": my_law})   # --connect/--listen/--prefix/--id/--capacity …

A kind is a function (stateless: one call per step) or a class,
constructed once per run with its ``RunInfo`` (step, horizon, x0,
reference, Q, R, u_max, the run spec …; it may raise ``FieldError`` to
refuse the run), whose ``control(x, t, reference)`` is called per step and
whose ``close()``, if any, when the run ends. A law with a fourth
parameter ``age_steps`` is also given the sample's age in steps (0 when
fresh; the sensor link may deliver an older sample).

On the bus (contract version ``CONTRACT_VERSION``): the liveliness token
``{prefix}/alive/controller/{id}``, the queryables
``{prefix}/controllers/{id}/kinds`` and ``…/runs`` (a law request,
accepted once the run's keys are declared, or refused naming the field at
fault), then per run the sensor frames in and the commands out, each
command put on zenoh's callback thread as the frame arrives. A command
that is not finite ends the run ``diverged``; a law that raises or answers
no command ends it ``failed`` (a status event naming the step and why).

The modules: ``laws`` (``RunInfo``, the law request, the kinds),
``run_loop`` (one run), ``service`` (``ControllerService``), ``cli``
(``argument_parser``, ``serve``, ``main``) and ``example`` (``py_pd``, a
saturated PD; ``python -m aic_controller`` serves it). Every public name
is here.
"""

from __future__ import annotations

# One distribution, one version: aic_plant's, whose local part names the bus contract.
from aic_plant import __version__
from aic_plant.messages import CONTRACT_VERSION, FieldError
from aic_plant.service import open_session

from .cli import argument_parser, main, serve
from .example import SaturatedPD, example_kinds
from .laws import BUILTIN_KINDS, Law, RunInfo, parse_law_request, takes_age
from .service import ControllerService, Counters

__all__ = [
    "__version__",
    "CONTRACT_VERSION",
    "BUILTIN_KINDS",
    "ControllerService",
    "Counters",
    "FieldError",
    "Law",
    "RunInfo",
    "SaturatedPD",
    "argument_parser",
    "example_kinds",
    "main",
    "open_session",
    "parse_law_request",
    "serve",
    "takes_age",
]

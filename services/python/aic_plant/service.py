"""A plant service on a zenoh session: its liveliness token and the
queryables ``…/models``, ``…/runs`` and ``…/load``, run requests accepted
or refused with the field at fault, and any number of concurrent runs."""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from typing import Any, Iterable, Optional

from .messages import FieldError, decode, encode
from .model import Model
from .plant_loop import _Run
from .specs import plan_of_request
from .values import _chunk_problem


def open_session(
    connect: Iterable[str] = (), listen: Iterable[str] = (), mode: str = "peer", scouting: bool = False
) -> Any:
    """A zenoh session as the aic services open theirs: peer mode (or
    ``client``/``router``), multicast scouting off unless asked for."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    connect, listen = list(connect), list(listen)
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
    return zenoh.open(conf)


@dataclass
class Counters:
    """Counters of the whole service."""

    bad_payloads: int = 0
    runs_started: int = 0
    runs_rejected: int = 0


class PlantService:
    """A plant service on a zenoh session, hosting ``models`` for any number
    of concurrent lockstep runs (each on a thread of its own).

    ``start()`` declares its keys (the liveliness token last, so that a
    controller that sees it can query at once); ``close()`` ends the runs
    still going (``failed``: the service is shutting down) and undeclares
    them. Also a context manager. Override ``models_payload`` or
    ``load_payload`` to change what those queryables answer.
    """

    def __init__(
        self,
        session: Any,
        models: Iterable[Model],
        plant_id: str = "py-plant",
        prefix: str = "aic",
        capacity: Optional[int] = None,
        command_timeout_s: float = 0.5,
        max_missing: int = 3,
    ) -> None:
        problem = _chunk_problem(plant_id)
        if problem:
            raise ValueError(f"plant id `{plant_id}` {problem}")
        self.session = session
        self.models: dict[str, Model] = {}
        for m in models:
            if m.name in self.models:
                raise ValueError(f"two models named `{m.name}`")
            self.models[m.name] = m
        if not self.models:
            raise ValueError("a plant service needs at least one model")
        self.id = plant_id
        self.prefix = prefix.rstrip("/")
        self.capacity = capacity
        self.command_timeout_s = command_timeout_s
        self.max_missing = max_missing
        self.counters = Counters()
        self._runs: dict[str, _Run] = {}
        self._lock = threading.Lock()
        self._declared: list[Any] = []
        self._closing = threading.Event()

    def key(self, *parts: str) -> str:
        """A key under this service's prefix."""
        return "/".join([self.prefix, *parts])

    def start(self) -> "PlantService":
        """Declares the queryables, then the liveliness token."""
        s = self.session
        self._declared = [
            s.declare_queryable(self.key("plants", self.id, "models"), self._on_models),
            s.declare_queryable(self.key("plants", self.id, "runs"), self._on_run),
            s.declare_queryable(self.key("plants", self.id, "load"), self._on_load),
        ]
        self._declared.append(s.liveliness().declare_token(self.key("alive", "plant", self.id)))
        return self

    def close(self, timeout_s: float = 5.0) -> None:
        """Ends every run still going and undeclares the service's keys."""
        self._closing.set()
        with self._lock:
            runs = list(self._runs.values())
        for run in runs:
            run.thread.join(timeout_s)
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 — already gone with its session
                pass
        self._declared = []

    def __enter__(self) -> "PlantService":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def active_runs(self) -> int:
        """Runs going now (not ended)."""
        with self._lock:
            return sum(1 for r in self._runs.values() if not r.ended.is_set())

    def models_payload(self) -> bytes:
        """The reply on ``…/models``."""
        return encode({"plant": self.id, "models": [m.info() for m in self.models.values()]})

    def load_payload(self) -> bytes:
        """The reply on ``…/load``."""
        return encode({"plant": self.id, "active_runs": self.active_runs(), "capacity": self.capacity})

    # Queryable callbacks (zenoh's threads).

    def _on_models(self, query: Any) -> None:
        query.reply(query.key_expr, self.models_payload())

    def _on_load(self, query: Any) -> None:
        query.reply(query.key_expr, self.load_payload())

    def _on_run(self, query: Any) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        reply = self._start_run(payload)
        if not reply.get("accepted"):
            self.counters.runs_rejected += 1
        query.reply(query.key_expr, encode(reply))

    def _start_run(self, payload: bytes) -> dict[str, Any]:
        try:
            request = decode(payload)
            run_id = request["run"]
            if "spec" not in request:
                raise KeyError("spec")
            if not isinstance(run_id, str):
                raise ValueError("`run` is not a string")
        except (ValueError, KeyError, TypeError) as e:
            self.counters.bad_payloads += 1
            return _rejection("", "payload", f"malformed payload: {e}")
        problem = _chunk_problem(run_id)
        if problem:
            return _rejection(run_id, "run", f"run id `{run_id}` {problem}")
        try:
            plan = plan_of_request(request, self.models)
        except FieldError as e:
            return _rejection(run_id, e.field, e.reason)
        with self._lock:
            old = self._runs.get(run_id)
        if old is not None:
            if not old.ended.is_set():
                return _rejection(run_id, "run", f"run `{run_id}` is already running here")
            # Its end is announced: it is only letting go of its keys.
            old.thread.join(1.0)
        with self._lock:
            self._runs = {k: r for k, r in self._runs.items() if not r.ended.is_set() or r.thread.is_alive()}
            running = sum(1 for r in self._runs.values() if not r.ended.is_set())
            if self.capacity is not None and running >= self.capacity:
                return _rejection(run_id, "plant", f"plant at capacity: {running} of {self.capacity} runs running")
            if self._closing.is_set():
                return _rejection(run_id, "plant", "the plant service is shutting down")
            try:
                run = _Run(self, run_id, plan)
            except Exception as e:  # noqa: BLE001 — zenoh's declaration errors
                return _rejection(run_id, "run", f"could not declare the run's keys: {e}")
            self._runs[run_id] = run
            run.thread.start()
        self.counters.runs_started += 1
        return {"run": run_id, "accepted": True}


def _rejection(run: str, field_name: str, reason: str) -> dict[str, Any]:
    return {"run": run, "accepted": False, "field": field_name, "reason": reason}

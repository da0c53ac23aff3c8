"""A controller service on a zenoh session: its liveliness token and the
queryables ``…/controllers/{id}/kinds`` and ``…/runs``, law requests
accepted (once the run's keys are declared) or refused with the field at
fault, and any number of concurrent runs, each closing its loop in zenoh's
callbacks."""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Mapping, Optional

from aic_plant.messages import FieldError, decode, encode
from aic_plant.values import _chunk_problem

from .laws import Law, check_kinds, parse_law_request
from .run_loop import _Run

log = logging.getLogger("aic_controller")


@dataclass
class Counters:
    """Counters of the whole service. ``bad_payloads``: messages that broke
    the contract (a sensor frame of another run or out of order, a sample
    of the wrong length or not finite, an undecodable payload);
    ``runs_failed``: runs this side ended ``failed`` (the law raised or
    answered no command, or the service closed during the run)."""

    bad_payloads: int = 0
    runs_started: int = 0
    runs_rejected: int = 0
    runs_failed: int = 0


class ControllerService:
    """A controller service on a zenoh session, serving ``kinds`` (a kind
    name → a function ``control(x, t, reference)`` or a class constructed
    with each run's ``RunInfo`` whose ``control`` has that signature) to
    the Rust controller service, which sends it the runs that name them.

    ``start()`` declares its queryables, then the liveliness token (so that
    whoever sees the token can query at once); ``close()`` ends the runs
    still going (``failed``: the service is shutting down) and undeclares
    everything. Also a context manager. A run with no sensor frame for
    ``silence_s`` ends here (its plant is gone).
    """

    def __init__(
        self,
        session: Any,
        kinds: Mapping[str, Law],
        controller_id: str = "py-controller",
        prefix: str = "aic",
        capacity: Optional[int] = None,
        silence_s: float = 30.0,
    ) -> None:
        problem = _chunk_problem(controller_id)
        if problem:
            raise ValueError(f"controller id `{controller_id}` {problem}")
        if capacity is not None and capacity < 1:
            raise ValueError(f"capacity must be ≥ 1 (or None: no limit), got {capacity}")
        if not silence_s > 0:
            raise ValueError(f"silence_s must be > 0, got {silence_s}")
        self.session = session
        self.kinds = check_kinds(kinds)
        self.id = controller_id
        self.prefix = prefix.rstrip("/")
        self.capacity = capacity
        self.silence_s = float(silence_s)
        self.counters = Counters()
        self._runs: dict[str, _Run] = {}
        self._lock = threading.Lock()
        self._counters_lock = threading.Lock()
        self._declared: list[Any] = []
        self._closing = threading.Event()
        # Runs that ended, for the housekeeper to let go of their keys.
        self._ending: "queue.Queue[Optional[_Run]]" = queue.Queue()
        self._housekeeper: Optional[threading.Thread] = None

    def key(self, *parts: str) -> str:
        """A key under this service's prefix."""
        return "/".join([self.prefix, *parts])

    def start(self) -> "ControllerService":
        """Declares the queryables, then the liveliness token."""
        self._housekeeper = threading.Thread(target=self._keep_house, name=f"aic-controller-{self.id}", daemon=True)
        self._housekeeper.start()
        s = self.session
        self._declared = [
            s.declare_queryable(self.key("controllers", self.id, "kinds"), self._on_kinds),
            s.declare_queryable(self.key("controllers", self.id, "runs"), self._on_run),
        ]
        self._declared.append(s.liveliness().declare_token(self.key("alive", "controller", self.id)))
        return self

    def close(self) -> None:
        """Undeclares the service's keys, ends every run still going (a
        ``failed`` status: the service is shutting down) and lets go of them."""
        self._closing.set()
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 — already gone with its session
                pass
        self._declared = []
        with self._lock:
            runs = list(self._runs.values())
            self._runs = {}
        for run in runs:
            run.fail(f"the controller service `{self.id}` is shutting down")
        if self._housekeeper is not None:
            self._ending.put(None)
            self._housekeeper.join(5.0)
            self._housekeeper = None
        for run in runs:
            run.release()

    def __enter__(self) -> "ControllerService":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def active_runs(self) -> int:
        """Runs going now (not ended)."""
        with self._lock:
            return sum(1 for r in self._runs.values() if not r.ended.is_set())

    def kinds_payload(self) -> bytes:
        """The reply on ``…/kinds``."""
        return encode({"controller": self.id, "kinds": [k.info() for k in self.kinds.values()]})

    # Queryable callbacks (zenoh's threads).

    def _on_kinds(self, query: Any) -> None:
        # Our own key, not the query's (which may be a wildcard).
        query.reply(self.key("controllers", self.id, "kinds"), self.kinds_payload())

    def _on_run(self, query: Any) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        reply = self._start_run(payload)
        if not reply.get("accepted"):
            self._count("runs_rejected")
        query.reply(self.key("controllers", self.id, "runs"), encode(reply))

    def _start_run(self, payload: bytes) -> dict[str, Any]:
        """Accepts a law request (its run's keys declared) or says why not."""
        try:
            request = decode(payload)
        except ValueError as e:
            self._count("bad_payloads")
            return _rejection("", "payload", f"malformed payload: {e}")
        given = request.get("run")
        run_id = given if isinstance(given, str) else ""
        try:
            info = parse_law_request(request, self.kinds)
        except FieldError as e:
            if e.field == "payload":
                self._count("bad_payloads")
            return _rejection(run_id, e.field, e.reason)
        with self._lock:
            old = self._runs.get(run_id)
            if old is not None and not old.ended.is_set():
                return _rejection(run_id, "run", f"run `{run_id}` is already running here")
            if self._closing.is_set():
                return _rejection(run_id, "controller", f"the controller service `{self.id}` is shutting down")
            running = sum(1 for r in self._runs.values() if not r.ended.is_set())
            if self.capacity is not None and running >= self.capacity:
                return _rejection(
                    run_id, "controller", f"controller `{self.id}` at capacity: {running} of {self.capacity} runs running"
                )
            if old is not None:
                # Ended: the housekeeper is letting go of its keys.
                old.released.wait(1.0)
            try:
                run = _Run(self, info, self.kinds[info.kind])
            except FieldError as e:
                return _rejection(run_id, e.field, e.reason)
            except Exception as e:  # noqa: BLE001 — the user's constructor, or zenoh's declarations
                log.exception("run `%s`: controller `%s` could not start", run_id, info.kind)
                return _rejection(run_id, "controller", f"controller `{info.kind}` could not start: {type(e).__name__}: {e}")
            self._runs[run_id] = run
        self._count("runs_started")
        return {"run": run_id, "accepted": True}

    # The runs' ends.

    def _count(self, name: str) -> None:
        with self._counters_lock:
            setattr(self.counters, name, getattr(self.counters, name) + 1)

    def _ended(self, run: _Run) -> None:
        """A run ended (on whichever thread): the housekeeper lets go of it."""
        self._ending.put(run)

    def _keep_house(self) -> None:
        """Lets go of ended runs, and ends those silent for ``silence_s``."""
        tick = min(1.0, self.silence_s / 4)
        while True:
            try:
                run = self._ending.get(timeout=tick)
            except queue.Empty:
                run = None
            else:
                if run is None:
                    return
                run.release()
                with self._lock:
                    if self._runs.get(run.id) is run:
                        del self._runs[run.id]
            now = time.monotonic()
            with self._lock:
                silent = [r for r in self._runs.values() if not r.ended.is_set() and now - r.last_heard > self.silence_s]
            for r in silent:
                log.warning("run `%s`: no sensor frame for %.3g s, ended here", r.id, self.silence_s)
                r.end()


def _rejection(run: str, field_name: str, reason: str) -> dict[str, Any]:
    return {"run": run, "accepted": False, "field": field_name, "reason": reason}

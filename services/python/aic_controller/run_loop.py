"""The controller side of one run, in zenoh's callbacks: each sensor frame
in, the user's law at the frame's time and reference, its command out on
the thread zenoh called us on (no hop of ours per step), until a final
status event, the watchdog's silence, a law that fails or diverges, or the
service's close."""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import TYPE_CHECKING, Any, Callable, Optional

from aic_plant.messages import decode, encode
from aic_plant.values import _as_float, _is_number, _shown

from .laws import Kind, RunInfo, takes_age

if TYPE_CHECKING:
    from .service import ControllerService

log = logging.getLogger("aic_controller")

#: The states of a status event that end a run, whichever side sends it.
FINAL_STATES = frozenset({"finished", "stopped", "failed", "diverged"})


class _LawFailed(Exception):
    """The user's law raised or returned something that is not a command."""


class _Run:
    """One accepted run: its law (a fresh instance of a class kind), the
    keys it declared before the reply, and where its steps are."""

    def __init__(self, service: ControllerService, info: RunInfo, kind: Kind) -> None:
        import zenoh

        self.service = service
        self.info = info
        self.id = info.run
        self.kind = kind
        # A class kind: one instance per run (its constructor may raise
        # FieldError to refuse the run; the service replies with its field).
        self.instance: Any = None
        self.law: Callable[..., Any] = kind.law
        if kind.is_class:
            self.instance = kind.law(info)
            self.law = self.instance.control
        self.with_age = takes_age(self.law)
        self.signals = info.reference
        self.next_step = 0
        self.last_heard = time.monotonic()
        self.ended = threading.Event()
        # Set once the keys are undeclared and the user's close() has run:
        # the run id may then be declared anew.
        self.released = threading.Event()
        self._release_lock = threading.Lock()
        # Reentrant: a status put may be delivered to this run's own status
        # subscriber on the putting thread, which then ends the run.
        self.lock = threading.RLock()
        self.declared: list[Any] = []
        s = service.session
        key = lambda name: service.key("runs", self.id, name)  # noqa: E731
        block = zenoh.CongestionControl.BLOCK
        try:
            # Express, as the Rust services send commands: out at once, not
            # held for a batch (which adds up to a millisecond per step).
            self.command = s.declare_publisher(key("command"), congestion_control=block, express=True)
            self.declared.append(self.command)
            self.status = s.declare_publisher(key("status"), congestion_control=block)
            self.declared.append(self.status)
            # Declared before the reply: the plant starts only after it, so
            # frame 0 cannot come before this subscriber exists.
            self.declared.append(s.declare_subscriber(key("sensor"), self._on_sensor))
            self.declared.append(s.declare_subscriber(key("status"), self._on_status))
        except BaseException:
            self.release()
            raise

    # Zenoh's callbacks.

    def _on_sensor(self, sample: Any) -> None:
        self.last_heard = time.monotonic()
        with self.lock:
            if self.ended.is_set():
                return
            try:
                self._step(sample.payload.to_bytes())
            except _LawFailed as e:
                self.fail(str(e))
            except Exception as e:  # noqa: BLE001 — a put failed: the session is going
                log.exception("run `%s`: the step failed", self.id)
                self.fail(f"the controller service `{self.service.id}` failed at step {self.next_step}: {e!r}")

    def _on_status(self, sample: Any) -> None:
        try:
            message = decode(sample.payload.to_bytes())
        except ValueError:
            self.service._count("bad_payloads")
            return
        if message.get("run") == self.id and message.get("state") in FINAL_STATES:
            self.end()

    # One step.

    def _step(self, payload: bytes) -> None:
        """Answers one sensor frame with its command; a frame that breaks the
        contract counts in ``bad_payloads`` (and is dropped, but for a lost
        sample, which is answered as one)."""
        service, info = self.service, self.info
        try:
            frame = decode(payload)
        except ValueError:
            service._count("bad_payloads")
            return
        step, t = frame.get("step"), _as_float(frame.get("t"))
        if (
            frame.get("run") != self.id
            or not isinstance(step, int) or isinstance(step, bool) or step < self.next_step
            or t is None or not math.isfinite(t)
        ):
            service._count("bad_payloads")
            return
        if step > self.next_step:
            # A frame never came (or came garbled) and the plant went on
            # without our command: answer this one, and go on from it.
            service._count("bad_payloads")
        x, age = self._sample(frame, step)
        reference = [s.value(t) for s in self.signals]
        try:
            out = self.law(x, t, reference, age) if self.with_age else self.law(x, t, reference)
        except Exception as e:  # noqa: BLE001 — the user's law
            log.exception("run `%s`: controller `%s` raised at step %d", self.id, info.kind, step)
            raise _LawFailed(f"controller `{info.kind}` raised at step {step}: {type(e).__name__}: {e}") from e
        u = self._command_of(out, step)
        try:
            message = encode({"run": self.id, "step": step, "u": u})
        except ValueError:
            # JSON cannot carry it: the plant ends the run diverged at this step.
            shown = "[" + ", ".join(_shown(v) for v in u) + "]"
            self.command.put(encode({
                "run": self.id, "step": step, "u": [],
                "diverged": f"the command is not finite at step {step}: {shown}",
            }))
            self.next_step = step + 1
            self._end_locally()
            return
        self.command.put(message)
        self.next_step = step + 1

    def _sample(self, frame: dict[str, Any], step: int) -> tuple[Optional[list[float]], int]:
        """The frame's sample and its age in steps; a malformed one is lost
        (``None``) and counted."""
        x = frame.get("x")
        if x is None:
            return None, 0
        measured = frame.get("measured_step")
        if measured is None:  # absent (or null): measured at this step
            measured = step
        if (
            isinstance(x, list) and len(x) == self.info.n_x and all(_is_number(v) for v in x)
            and isinstance(measured, int) and not isinstance(measured, bool) and 0 <= measured <= step
        ):
            try:
                xs = [float(v) for v in x]
            except OverflowError:  # an integer too large for a float: not finite
                xs = [math.inf]
            if all(math.isfinite(v) for v in xs):
                return xs, step - measured
        self.service._count("bad_payloads")
        return None, 0

    def _command_of(self, out: Any, step: int) -> list[float]:
        """The law's answer as ``n_u`` floats, else ``_LawFailed`` saying what it was."""
        kind, n_u = self.info.kind, self.info.n_u
        try:
            # float() takes numbers of any kind (numpy's too) but also strings: refused.
            if isinstance(out, (str, bytes)):
                raise TypeError
            u = []
            for v in out:
                if isinstance(v, (str, bytes)):
                    raise TypeError
                u.append(float(v))
        except (TypeError, ValueError, OverflowError):
            raise _LawFailed(
                f"controller `{kind}` returned {_shown_briefly(out)} at step {step}, "
                f"not a sequence of n_u = {n_u} numbers"
            ) from None
        if len(u) != n_u:
            raise _LawFailed(f"controller `{kind}` returned {len(u)} entries at step {step}, the model has n_u = {n_u}")
        return u

    # The run's end.

    def fail(self, reason: str) -> None:
        """Says the run failed (the Rust side then stops the plant), and ends it here."""
        with self.lock:
            if self.ended.is_set():
                return
            self.service._count("runs_failed")
            self.put_status("failed", reason)
            self._end_locally()

    def put_status(self, state: str, reason: Optional[str]) -> None:
        event = {
            "run": self.id, "from": "controller", "state": state, "reason": reason,
            "steps": self.next_step, "total_steps": self.info.steps,
        }
        try:
            self.status.put(encode(event))
        except Exception:  # noqa: BLE001 — the session is closing
            log.exception("run `%s`: could not put its status", self.id)

    def end(self) -> None:
        """Ends the run here (from any thread): no more commands; its keys
        are let go by the service's housekeeper."""
        with self.lock:
            self._end_locally()

    def _end_locally(self) -> None:
        # Under self.lock. Undeclaring from inside zenoh's own callback is
        # not safe, so that (and the user's close) is the housekeeper's.
        if not self.ended.is_set():
            self.ended.set()
            self.service._ended(self)

    def release(self) -> None:
        """Undeclares the run's keys and calls the user's ``close()``, once."""
        # Not self.lock: a sensor callback may be waiting on it while its
        # subscriber is undeclared.
        with self._release_lock:
            if self.released.is_set():
                return
            for d in reversed(self.declared):
                try:
                    d.undeclare()
                except Exception:  # noqa: BLE001 — already gone with its session
                    pass
            self.declared = []
            close = getattr(self.instance, "close", None)
            if callable(close):
                try:
                    close()
                except Exception:  # noqa: BLE001 — the user's code; the run is over anyway
                    log.exception("run `%s`: controller `%s`'s close() raised", self.id, self.info.kind)
            self.released.set()


def _shown_briefly(v: Any) -> str:
    """A Python value in a reason, as the law's author wrote it: its repr, cut short."""
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."

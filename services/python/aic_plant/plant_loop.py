"""The plant side of one run (``PlantLoop`` in Rust), on a thread of its
own: sensor frame, command (or its timeout, or its deadline in real time),
the links, the step, the truth frame and the status events, until the run
finishes, is stopped, fails or diverges."""

from __future__ import annotations

import math
import queue
import threading
import time
from typing import TYPE_CHECKING, Any, Optional, Sequence, Union

from .links import Link
from .messages import decode, encode
from .specs import RunPlan
from .values import _is_number, _round_half_away, _rust_exp

if TYPE_CHECKING:
    from .service import PlantService


def _percentile(sorted_values: Sequence[float], p: float) -> Optional[float]:
    if not sorted_values:
        return None
    return sorted_values[int(_round_half_away((len(sorted_values) - 1) * p))]


class _End(Exception):
    """How a run ends: its outcome and reason."""

    def __init__(self, outcome: str, reason: Optional[str]) -> None:
        super().__init__(reason or outcome)
        self.outcome = outcome
        self.reason = reason


class _Run:
    """The plant side of one run, lockstep or real time (``PlantLoop`` in Rust)."""

    def __init__(self, service: PlantService, run_id: str, plan: RunPlan) -> None:
        import zenoh

        self.service = service
        self.id = run_id
        self.plan = plan
        self.model = plan.model
        self.inbox: "queue.Queue[tuple[str, bytes]]" = queue.Queue()
        self.ended = threading.Event()
        s = service.session
        key = lambda name: service.key("runs", run_id, name)  # noqa: E731
        # Declared before the reply: the controller's first command cannot be missed.
        self.subscribers = [
            s.declare_subscriber(key("command"), lambda sample: self.inbox.put(("command", sample.payload.to_bytes()))),
            s.declare_subscriber(key("control"), lambda sample: self.inbox.put(("control", sample.payload.to_bytes()))),
        ]
        block = zenoh.CongestionControl.BLOCK
        self.sensor = s.declare_publisher(key("sensor"), congestion_control=block)
        self.truth = s.declare_publisher(key("truth"), congestion_control=block)
        self.status = s.declare_publisher(key("status"), congestion_control=block)
        self.sensor_link = Link.sensor(plan.sensor, plan.seed)
        self.actuator_link = Link.actuator(plan.actuator, plan.seed)
        self.last_applied: list[float] = [0.0] * plan.model.n_u
        self.stats: dict[str, Any] = {
            "commands_missing": 0,
            "max_consecutive_missing": 0,
            "bad_payloads": 0,
            "deadline_misses": 0,
        }
        self.latencies_us: list[float] = []
        self.consecutive_missing = 0
        self.k = 0
        self.thread = threading.Thread(target=self._run, name=f"aic-run-{run_id}", daemon=True)

    def _status(self, state: str, reason: Optional[str] = None, final: bool = False) -> bytes:
        event: dict[str, Any] = {
            "run": self.id,
            "from": "plant",
            "state": state,
            "reason": reason,
            "steps": self.k,
            "total_steps": self.plan.steps,
        }
        if final:
            self.latencies_us.sort()
            event["stats"] = {
                **self.stats,
                "latency_p50_us": _percentile(self.latencies_us, 0.5),
                "latency_p99_us": _percentile(self.latencies_us, 0.99),
            }
            event["links"] = {"sensor": self.sensor_link.stats(), "actuator": self.actuator_link.stats()}
        return encode(event)

    def _wait_command(self, deadline: float) -> Union[list[float], str, None]:
        """This step's command, ``"stop"``, or ``None`` (none by the deadline);
        raises ``_End`` when the controller says it diverged."""
        k, n_u = self.k, self.model.n_u
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return None
            try:
                kind, payload = self.inbox.get(timeout=remaining)
            except queue.Empty:
                return None
            try:
                message = decode(payload)
            except ValueError:
                self.stats["bad_payloads"] += 1
                continue
            if kind == "control":
                if isinstance(message.get("run"), str) and message.get("command") == "stop":
                    return "stop"
                self.stats["bad_payloads"] += 1
                continue
            run, step, u = message.get("run"), message.get("step"), message.get("u")
            if not (isinstance(run, str) and isinstance(step, int) and not isinstance(step, bool) and isinstance(u, list)):
                self.stats["bad_payloads"] += 1
                continue
            diverged = message.get("diverged")
            if isinstance(diverged, str) and run == self.id and step <= k:
                raise _End("diverged", diverged)
            if run == self.id and step == k and len(u) == n_u and all(_is_number(v) and math.isfinite(v) for v in u):
                return [float(v) for v in u]
            if run == self.id and step < k:
                continue  # a late answer to an earlier step: already counted as missing
            self.stats["bad_payloads"] += 1

    def _run(self) -> None:
        plan = self.plan
        assert plan.x0 is not None and plan.state_bound is not None
        x = list(plan.x0)
        pending_truth: Optional[bytes] = None
        end = _End("finished", None)
        self.status.put(self._status("running"))
        started = time.perf_counter()
        try:
            while self.k < plan.steps:
                if self.service._closing.is_set():
                    raise _End("stopped" if plan.realtime else "failed", "the plant service is shutting down")
                if pending_truth is not None:
                    self.truth.put(pending_truth)
                    pending_truth = None
                x, pending_truth, deadline = self._step(x, started)
                self.k += 1
                reason = _state_problem(x, plan.state_bound)
                if reason:
                    raise _End("diverged", reason)
                if plan.realtime:
                    # A command that came before the deadline still waits for it.
                    _sleep_until(deadline)
        except _End as e:
            end = e
        except Exception as e:  # noqa: BLE001 — a publish failed
            end = _End("failed", f"the plant's run loop failed: {e!r}")
        if pending_truth is not None:
            try:
                self.truth.put(pending_truth)
            except Exception as e:  # noqa: BLE001
                if end.outcome == "finished":
                    end = _End("failed", f"publishing the truth frame failed: {e}")
        final = self._status(end.outcome, end.reason, final=True)
        # Counted as ended from just before: whoever sees the status may reuse the run id.
        self.ended.set()
        try:
            self.status.put(final)
        finally:
            for d in (*self.subscribers, self.sensor, self.truth, self.status):
                try:
                    d.undeclare()
                except Exception:  # noqa: BLE001
                    pass

    def _step(self, x: list[float], started: float) -> tuple[list[float], bytes, float]:
        """Step ``self.k`` from ``x``: the sensor frame out, the command in,
        the links, the model's step. Returns the next state, the step's truth
        frame (published at the start of the next step, or at the end) and
        the step's real-time deadline."""
        model, plan = self.model, self.plan
        k = self.k
        t = k * plan.dt_s
        # The sensor link: this step's state in, the freshest fresh sample out.
        sensor_lost = not self.sensor_link.send(k, x)
        sample = self.sensor_link.receive(k)
        frame: dict[str, Any] = {"run": self.id, "step": k, "t": t, "x": None}
        if k > 0:
            # The actuator's acknowledgement of the last step's command (what it applied).
            frame["u_applied_last_step"] = list(self.last_applied)
        if sample is not None:
            measured, frame["x"] = sample
            if measured < k:
                frame["measured_step"] = measured
        self.sensor.put(encode(frame))
        sent = time.perf_counter()
        # Lockstep: wait for the command up to the timeout. Real time:
        # step k's command must be back by (k+1)·Δt after the start.
        deadline = started + (k + 1) * plan.dt_s if plan.realtime else sent + self.service.command_timeout_s
        command = self._command_of(sent, deadline)
        # The actuator link: this step's command in (None when it never
        # came), the freshest fresh one out; when none, zero (the paper's dropout)
        # or, with `on_loss: hold`, the last one applied.
        actuator_lost = not self.actuator_link.send(k, command)
        delivery = self.actuator_link.receive(k)
        applied_delay: Optional[int] = None
        # `hold` keeps the last command applied (zero before any arrived).
        applied = list(self.last_applied) if plan.actuator.on_loss == "hold" else [0.0] * model.n_u
        if delivery is not None and delivery[1] is not None:
            applied_delay, applied = k - delivery[0], delivery[1]
        self.last_applied = applied
        try:
            x_d = plan.reference_at(t)
            g = model.input_matrix(t, x)
            x_next = model.advance_by(t, plan.dt_s, x, applied)
        except Exception as e:  # noqa: BLE001 — the user's model
            raise _End("failed", f"the model `{model.name}` raised at step {k}: {e!r}") from e
        truth = {
            "run": self.id,
            "step": k,
            "t": t,
            "x": x,
            "x_d": x_d,
            "u_applied": applied,
            "sensor_dropped": sample is None,
            "actuator_dropped": applied_delay is None,
            "command_missing": command is None,
            "g": g,
        }
        # As the Rust truth frame: each only when it says something new.
        if sensor_lost != (sample is None):
            truth["sensor_lost"] = sensor_lost
        if actuator_lost != (applied_delay is None):
            truth["actuator_lost"] = actuator_lost
        if sample is not None and sample[0] < k:
            truth["sensor_delay_steps"] = k - sample[0]
        if applied_delay:
            truth["actuator_delay_steps"] = applied_delay
        try:
            return x_next, encode(truth), deadline
        except ValueError as e:
            raise _End("failed", f"the truth frame of step {k} is not finite: {e}") from e

    def _command_of(self, sent: float, deadline: float) -> Optional[list[float]]:
        """Step ``self.k``'s command (its sensor frame went out at ``sent``),
        or ``None`` when none came by ``deadline``, counted in the loop
        statistics; raises ``_End`` when the controller stops the run, says
        it diverged, or (lockstep) has been silent ``max_missing`` steps."""
        realtime = self.plan.realtime
        command = self._wait_command(deadline)
        if command == "stop":
            raise _End("stopped", "stopped by the controller")
        if isinstance(command, list) and realtime and time.perf_counter() > deadline:
            # After the deadline: a miss all the same.
            self.latencies_us.append((time.perf_counter() - sent) * 1e6)
            self.stats["commands_missing"] += 1
            self.stats["deadline_misses"] += 1
            command = None
        elif command is None:
            self.stats["commands_missing"] += 1
            self.stats["deadline_misses"] += 1 if realtime else 0
            self.consecutive_missing += 1
            self.stats["max_consecutive_missing"] = max(
                self.stats["max_consecutive_missing"], self.consecutive_missing
            )
        else:
            self.latencies_us.append((time.perf_counter() - sent) * 1e6)
            self.consecutive_missing = 0
        if not realtime and self.consecutive_missing >= self.service.max_missing:
            raise _End(
                "failed",
                f"no command for {self.consecutive_missing} consecutive steps "
                f"({round(self.service.command_timeout_s * 1000)} ms each): the controller is gone",
            )
        return command if isinstance(command, list) else None

def _sleep_until(deadline: float) -> None:
    """Sleeps until ``time.perf_counter()`` reaches ``deadline``: a thread
    sleep for the bulk, a spin for the last 200 µs."""
    remaining = deadline - time.perf_counter()
    if remaining > 200e-6:
        time.sleep(remaining - 200e-6)
    while time.perf_counter() < deadline:
        pass


def _state_problem(x: Sequence[float], bound: float) -> Optional[str]:
    """``EndOfStep::state``: why the state ends the run, if it does."""
    if not all(math.isfinite(v) for v in x):
        return "non-finite state"
    s = -0.0
    for v in x:
        s += v * v
    norm = math.sqrt(s)
    if norm > bound:
        return f"state norm {_rust_exp(norm)} exceeds the bound {_rust_exp(bound)}"
    return None

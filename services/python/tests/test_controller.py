"""The controller kit, ``aic_controller``: law requests parsed and every
refusal's field, the kinds a service may offer, which laws take the
sample's age; runs on an in-process stand-in for a zenoh session (every
refusal of the service, a step's arithmetic, ends), then over the bus
with real sessions on loopback, the test playing the Rust controller
service: kinds, a law request, frames step by step and each command to
the bit, divergence, a failing law, a final status, refusals; and
``python -m aic_controller`` as the Rust tests start such a script."""

from __future__ import annotations

import json
import math
import queue
import select
import socket
import struct
import subprocess
import sys
import time
import unittest
import uuid
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Optional

import aic_controller as c
from aic_controller.laws import check_kinds


def request(**changes: Any) -> dict[str, Any]:
    """A law request as the Rust controller service sends one."""
    base: dict[str, Any] = {
        "v": 1, "run": "ctl-0-3", "kind": "lin", "plant": "plant-a", "model": "simo",
        "n_x": 2, "n_u": 1, "dt_s": 0.001, "steps": 2000, "x0": [0.5, -0.2],
        "reference": [
            {"constant": 0.0, "sinusoids": [{"amplitude": 1.0, "omega_rad_s": 1.0, "phase_rad": 0.0}]},
            {"sinusoids": [{"amplitude": 2.0, "omega_rad_s": 3.0}]},
        ],
        "state_bound": 1000.0, "q": [1.0, 1.0], "r": [0.001], "u_max": 10.0,
        "spec": {"scenario": "simo", "controller": {"kind": "lin"}},
    }
    base.update(changes)
    return {k: v for k, v in base.items() if v is not ...}


def lin(x: Optional[list[float]], t: float, reference: list[float], age_steps: int) -> list[float]:
    """u = -3 (x₀ - x_d₀) + t/7 - age, or t/7 when the sample is lost."""
    if x is None:
        return [t / 7.0]
    return [-3.0 * (x[0] - reference[0]) + t / 7.0 - age_steps]


def boom(x: Any, t: float, reference: Any) -> list[float]:
    if t > 0.0015:
        raise ValueError("no solution")
    return [0.0]


def not_finite(x: Any, t: float, reference: Any) -> list[float]:
    return [math.inf if t > 0 else 1.0]


class Refuses:
    """Refuses every run, naming the spec field."""

    def __init__(self, run: c.RunInfo) -> None:
        raise c.FieldError("spec.horizon", "too short for this MPC")

    def control(self, x: Any, t: float, reference: Any) -> list[float]:
        return [0.0]


class Counting:
    """Counts its steps, and its closes."""

    closed: list[str] = []

    def __init__(self, run: c.RunInfo) -> None:
        self.run = run
        self.n = 0

    def control(self, x: Any, t: float, reference: Any) -> list[float]:
        self.n += 1
        return [float(self.n), -float(self.n)][: self.run.n_u]

    def close(self) -> None:
        Counting.closed.append(self.run.run)


KINDS: dict[str, Any] = {"lin": lin, "boom": boom, "not_finite": not_finite, "refuses": Refuses, "counting": Counting}


def bits(v: float) -> bytes:
    return struct.pack("<d", v)


class LawRequests(unittest.TestCase):
    def test_a_law_request_is_a_run_info(self) -> None:
        info = c.parse_law_request(request(), KINDS)
        self.assertEqual((info.run, info.kind, info.plant, info.model), ("ctl-0-3", "lin", "plant-a", "simo"))
        self.assertEqual((info.n_x, info.n_u, info.dt_s, info.steps, info.state_bound), (2, 1, 0.001, 2000, 1000.0))
        self.assertEqual((info.x0, info.q, info.r, info.u_max), ((0.5, -0.2), (1.0, 1.0), (0.001,), (10.0,)))
        self.assertEqual(info.spec, {"scenario": "simo", "controller": {"kind": "lin"}})
        # The absent constant and phase are 0: x_d(t) as the Rust side sums it.
        self.assertEqual(info.reference_at(0.25), [math.sin(0.25), 2.0 * math.sin(3.0 * 0.25)])
        self.assertEqual(c.parse_law_request(request(u_max=None), KINDS).u_max, (math.inf,))
        self.assertEqual(c.parse_law_request(request(u_max=...), KINDS).u_max, (math.inf,))
        two = request(n_u=2, r=[1.0, 2.0], u_max=[10.0, 5])
        self.assertEqual(c.parse_law_request(two, KINDS).u_max, (10.0, 5.0))
        self.assertEqual(c.parse_law_request({**two, "u_max": 3.0}, KINDS).u_max, (3.0, 3.0))

    def field_of(self, **changes: Any) -> tuple[str, str]:
        with self.assertRaises(c.FieldError) as e:
            c.parse_law_request(request(**changes), KINDS)
        return e.exception.field, e.exception.reason

    def test_every_refusal_names_its_field(self) -> None:
        self.assertEqual(self.field_of(run="a/b")[0], "run")
        self.assertEqual(self.field_of(run="")[0], "run")
        field, reason = self.field_of(kind="my_mpc")
        self.assertEqual(field, "kind")
        self.assertIn("`my_mpc`", reason)
        self.assertIn("lin, boom, not_finite, refuses, counting", reason)
        cases: list[tuple[dict[str, Any], str]] = [
            ({"run": 7}, "`run`"), ({"run": ...}, "`run`"), ({"kind": None}, "`kind`"), ({"plant": ...}, "`plant`"),
            ({"model": 1}, "`model`"), ({"n_x": 0}, "`n_x`"), ({"n_x": 2.0}, "`n_x`"), ({"n_u": True}, "`n_u`"),
            ({"dt_s": 0.0}, "`dt_s`"), ({"dt_s": "1"}, "`dt_s`"), ({"steps": 0}, "`steps`"),
            ({"steps": 10_000_001}, "`steps`"), ({"x0": [0.5]}, "`x0`"), ({"x0": [0.5, None]}, "`x0`"),
            ({"x0": ...}, "`x0`"), ({"reference": [{"constant": 1.0}]}, "`reference`"),
            ({"reference": [{}, {"sinusoids": [{"amplitude": 1.0}]}]}, "`reference`"),
            ({"state_bound": -1.0}, "`state_bound`"), ({"q": [1.0]}, "`q`"), ({"r": []}, "`r`"),
            ({"u_max": 0.0}, "`u_max`"), ({"u_max": [1.0, 2.0]}, "`u_max`"), ({"u_max": "big"}, "`u_max`"),
            ({"spec": None}, "`spec`"), ({"spec": [1]}, "`spec`"),
        ]
        for change, named in cases:
            field, reason = self.field_of(**change)
            self.assertEqual(field, "payload", (change, reason))
            self.assertIn(named, reason, change)

    def test_the_kinds_a_service_may_offer(self) -> None:
        kinds = check_kinds(KINDS)
        self.assertEqual(kinds["lin"].description, "u = -3 (x₀ - x_d₀) + t/7 - age, or t/7 when the sample is lost.")
        self.assertEqual(kinds["boom"].description, "")
        self.assertEqual(kinds["counting"].description, "Counts its steps, and its closes.")
        self.assertEqual(check_kinds(c.example_kinds())["py_pd"].description.split(";")[0],
                         "Saturated PD per input on the first n_u states")
        for builtin in c.BUILTIN_KINDS:
            with self.assertRaisesRegex(ValueError, f"`{builtin}`"):
                check_kinds({builtin: lin})
        bads: list[tuple[dict[str, Any], str]] = [
            ({"my mpc": lin}, "whitespace"), ({"a/b": lin}, "/"), ({"": lin}, "empty"), ({"x" * 129: lin}, "128"),
            ({"k": 3}, "neither"), ({"k": int}, "no method control"), ({}, "at least one"),
        ]
        for bad, says in bads:
            with self.assertRaisesRegex(ValueError, says):
                check_kinds(bad)

    def test_which_laws_take_the_samples_age(self) -> None:
        class Law:
            def control(self, x: Any, t: Any, reference: Any, age_steps: int = 0) -> None: ...

            def other(self, x: Any, t: Any, reference: Any, age: int) -> None: ...

        def keyword(x: Any, t: Any, reference: Any, *, age_steps: int) -> None: ...

        def star(*args: Any) -> None: ...

        def far(x: Any, t: Any, reference: Any, scale: Any, age_steps: Any) -> None: ...

        self.assertTrue(c.takes_age(lin))
        self.assertTrue(c.takes_age(Law().control))
        self.assertTrue(c.takes_age(keyword))
        self.assertFalse(c.takes_age(boom))
        self.assertFalse(c.takes_age(Law().other))
        self.assertFalse(c.takes_age(star))
        self.assertFalse(c.takes_age(far))
        self.assertFalse(c.takes_age(max))


# An in-process stand-in for the zenoh session: puts reach the matching
# subscribers at once, on the putting thread (as zenoh's local delivery may).


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


class _Decl:
    def __init__(self, session: "FakeSession", key: str, callback: Optional[Callable[[Any], None]] = None) -> None:
        self.session, self.key, self.callback = session, key, callback
        session.declared.append(self)

    def put(self, data: Any) -> None:
        self.session.put(self.key, data)

    def undeclare(self) -> None:
        self.session.declared.remove(self)


class FakeSession:
    def __init__(self) -> None:
        self.declared: list[_Decl] = []
        self.puts: list[tuple[str, dict[str, Any]]] = []

    def declare_publisher(self, key: str, **_: Any) -> _Decl:
        return _Decl(self, key)

    def declare_subscriber(self, key: str, callback: Callable[[Any], None]) -> _Decl:
        return _Decl(self, key, callback)

    def declare_queryable(self, key: str, callback: Any) -> _Decl:
        return _Decl(self, key)

    def liveliness(self) -> "FakeSession":
        return self

    def declare_token(self, key: str) -> _Decl:
        return _Decl(self, key)

    def put(self, key: str, data: Any) -> None:
        data = data.encode() if isinstance(data, str) else data
        try:
            self.puts.append((key, json.loads(data)))
        except ValueError:
            pass
        for d in list(self.declared):
            if d.key == key and d.callback is not None:
                d.callback(_Sample(data))

    def keys(self) -> list[str]:
        return sorted(d.key for d in self.declared)


class OnAStandIn(unittest.TestCase):
    def setUp(self) -> None:
        self.session = FakeSession()
        self.service = c.ControllerService(self.session, KINDS, "c1", "t", capacity=2, silence_s=0.3).start()
        self.addCleanup(self.service.close)

    def accept(self, **changes: Any) -> dict[str, Any]:
        return self.service._start_run(json.dumps(request(**changes)).encode())

    def frame(self, run: str, step: int, x: Any, **extra: Any) -> None:
        self.session.put(f"t/runs/{run}/sensor", json.dumps({"v": 1, "run": run, "step": step, "t": step * 0.001, "x": x, **extra}))

    def sent(self, run: str, name: str) -> list[dict[str, Any]]:
        return [m for k, m in self.session.puts if k == f"t/runs/{run}/{name}"]

    def wait_for(self, what: Callable[[], bool]) -> None:
        deadline = time.monotonic() + 5
        while not what():
            self.assertLess(time.monotonic(), deadline)
            time.sleep(0.01)

    def test_every_refusal_of_the_service(self) -> None:
        reply = self.service._start_run(b"\xff not json")
        self.assertEqual((reply["accepted"], reply["field"]), (False, "payload"))
        reply = self.service._start_run(b'{"v": 2, "run": "x"}')
        self.assertEqual(reply["field"], "payload")
        self.assertEqual(self.accept(kind="my_mpc")["field"], "kind")
        self.assertEqual(self.accept(run="r 1")["field"], "run")
        reply = self.accept(run="r1", kind="refuses")
        self.assertEqual((reply["field"], reply["reason"]), ("spec.horizon", "too short for this MPC"))
        self.assertEqual(self.accept(run="r1"), {"run": "r1", "accepted": True})
        reply = self.accept(run="r1")
        self.assertEqual((reply["field"], reply["reason"]), ("run", "run `r1` is already running here"))
        self.assertEqual(self.accept(run="r2")["accepted"], True)
        reply = self.accept(run="r3")
        self.assertEqual(reply["field"], "controller")
        self.assertIn("capacity: 2 of 2", reply["reason"])
        self.service._closing.set()
        reply = self.accept(run="r3")
        self.assertEqual(reply["field"], "controller")
        self.assertIn("shutting down", reply["reason"])
        self.assertEqual((self.service.counters.runs_started, self.service.counters.bad_payloads), (2, 2))

    def test_a_constructor_that_raises_refuses_naming_the_controller(self) -> None:
        class Crashes:
            def __init__(self, run: c.RunInfo) -> None:
                raise RuntimeError("no solver")

            def control(self, x: Any, t: float, reference: Any) -> list[float]:
                return [0.0]

        service = c.ControllerService(self.session, {"crashes": Crashes}, "c3", "t")
        with self.assertLogs("aic_controller", "ERROR"):
            reply = service._start_run(json.dumps(request(kind="crashes")).encode())
        self.assertEqual((reply["field"], reply["reason"]), ("controller", "controller `crashes` could not start: RuntimeError: no solver"))
        self.assertEqual(service.active_runs(), 0)
        self.assertNotIn("t/runs/ctl-0-3/sensor", self.session.keys())

    def test_a_run_on_the_stand_in(self) -> None:
        Counting.closed.clear()
        self.assertTrue(self.accept(run="r1", kind="counting", n_u=2, r=[1.0, 1.0], u_max=[1.0, 2.0])["accepted"])
        self.assertIn("t/runs/r1/sensor", self.session.keys())
        self.frame("r1", 0, [1.0, 2.0])
        self.frame("r1", 0, [1.0, 2.0])  # again: dropped
        self.session.put("t/runs/r1/sensor", json.dumps({"v": 1, "run": "other", "step": 1, "t": 0.001, "x": None}))  # dropped
        self.frame("r1", 1, [1.0])  # a wrong length: a lost sample, answered
        self.frame("r1", 3, [1.0, 2.0])  # step 2 never came: answered all the same
        self.frame("r1", 4, [1.0, 2.0], measured_step=9)  # measured after it was sent: lost
        self.session.put("t/runs/r1/sensor", b"{not json")
        self.session.put("t/runs/r1/sensor", json.dumps({"v": 1, "run": "r1", "step": 5, "t": None, "x": None}))  # no time: dropped
        self.assertEqual([(m["step"], m["u"]) for m in self.sent("r1", "command")],
                         [(0, [1.0, -1.0]), (1, [2.0, -2.0]), (3, [3.0, -3.0]), (4, [4.0, -4.0])])
        self.assertEqual(self.service.counters.bad_payloads, 7)
        self.session.put("t/runs/r1/status", json.dumps({"v": 1, "run": "r1", "from": "plant", "state": "running", "steps": 0, "total_steps": 1}))
        self.assertEqual(self.service.active_runs(), 1)
        self.session.put("t/runs/r1/status", json.dumps({"v": 1, "run": "r1", "from": "plant", "state": "stopped", "steps": 5, "total_steps": 9}))
        self.assertEqual(self.service.active_runs(), 0)
        self.frame("r1", 5, [1.0, 2.0])
        self.assertEqual(len(self.sent("r1", "command")), 4)
        self.wait_for(lambda: Counting.closed == ["r1"])
        self.assertNotIn("t/runs/r1/sensor", self.session.keys())
        # Its id may run again; a run whose plant falls silent ends here.
        self.assertTrue(self.accept(run="r1", kind="counting")["accepted"])
        self.wait_for(lambda: Counting.closed == ["r1", "r1"])
        self.assertEqual(self.service.active_runs(), 0)

    def test_a_law_that_returns_no_command(self) -> None:
        def two(x: Any, t: Any, reference: Any) -> list[float]:
            return [1.0, 2.0]

        def text(x: Any, t: Any, reference: Any) -> Any:
            return ["1.0"]

        def scalar(x: Any, t: Any, reference: Any) -> Any:
            return 1.0

        service = c.ControllerService(self.session, {"two": two, "text": text, "scalar": scalar}, "c2", "t").start()
        self.addCleanup(service.close)
        for kind, says in [("two", "returned 2 entries at step 0, the model has n_u = 1"),
                           ("text", "returned ['1.0'] at step 0, not a sequence of n_u = 1 numbers"),
                           ("scalar", "returned 1.0 at step 0, not a sequence of n_u = 1 numbers")]:
            reply = service._start_run(json.dumps(request(run=kind, kind=kind)).encode())
            self.assertTrue(reply["accepted"], reply)
            self.frame(kind, 0, [0.0, 0.0])
            self.assertEqual(self.sent(kind, "command"), [])
            [status] = self.sent(kind, "status")
            self.assertEqual(status, {"v": 1, "run": kind, "from": "controller", "state": "failed",
                                      "reason": f"controller `{kind}` {says}", "steps": 0, "total_steps": 2000})
        self.assertEqual((service.active_runs(), service.counters.runs_failed), (0, 3))

    def test_the_example_law(self) -> None:
        info = c.parse_law_request(request(kind="py_pd", u_max=2.0), c.example_kinds())
        pd = c.SaturatedPD(info)
        self.assertEqual(pd.control([0.1, 0.0], 0.0, [0.0, 0.0], 0), [-0.2])
        # The slope over the time between the measurements: 2 steps later, measured 1 step late.
        u = pd.control([0.1001, 0.0], 0.002, [0.0, 0.0], 1)
        span = (0.002 - 1 * 0.001) - 0.0
        self.assertEqual(u, [-(2.0 * 0.1001 + 2.0 * 20.0 * 0.001 * ((0.1001 - 0.1) / span))])
        self.assertEqual(pd.control(None, 0.003, [0.0, 0.0], 0), u)
        self.assertEqual(pd.control([-9.0, 0.0], 0.004, [0.0, 0.0], 0), [2.0])
        with self.assertRaises(c.FieldError) as e:
            c.SaturatedPD(c.parse_law_request(request(kind="py_pd", n_u=3, r=[1.0] * 3), c.example_kinds()))
        self.assertEqual(e.exception.field, "controller.kind")


Frames = queue.Queue[dict[str, Any]]


class OverTheBus(unittest.TestCase):
    """The service on one session, the test as the Rust controller service on another (loopback, no scouting)."""

    def setUp(self) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        endpoint = f"tcp/127.0.0.1:{port}"
        self.prefix = f"test-{uuid.uuid4().hex[:12]}"
        self.session = c.open_session(listen=[endpoint])
        self.addCleanup(self.session.close)
        self.service_session = c.open_session(connect=[endpoint])
        self.addCleanup(self.service_session.close)
        self.service = c.ControllerService(self.service_session, KINDS, "c1", self.prefix, silence_s=10.0).start()
        self.addCleanup(self.service.close)
        deadline = time.time() + 10
        while not list(self.session.liveliness().get(self.key("alive/controller/c1"), timeout=2.0)):
            self.assertLess(time.time(), deadline, "the controller's token did not show")
            time.sleep(0.05)

    def key(self, *parts: str) -> str:
        return "/".join([self.prefix, *parts])

    def get(self, key: str, payload: Any = None) -> list[dict[str, Any]]:
        replies = self.session.get(self.key(key), payload=None if payload is None else json.dumps(payload), timeout=5.0)
        return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    def listen(self, run: str, name: str) -> Frames:
        q: Frames = queue.Queue()
        sub = self.session.declare_subscriber(self.key("runs", run, name), lambda s: q.put(json.loads(s.payload.to_bytes())))
        self.addCleanup(sub.undeclare)
        return q

    def publisher(self, run: str, name: str) -> Any:
        pub = self.session.declare_publisher(self.key("runs", run, name))
        self.addCleanup(pub.undeclare)
        return pub

    def start(self, run: str, kind: str) -> tuple[dict[str, Any], Frames, Frames, Any]:
        commands, statuses = self.listen(run, "command"), self.listen(run, "status")
        sensor = self.publisher(run, "sensor")
        [reply] = self.get("controllers/c1/runs", request(run=run, kind=kind))
        return reply, commands, statuses, sensor

    def wait_for(self, what: Callable[[], bool]) -> None:
        deadline = time.monotonic() + 10
        while not what():
            self.assertLess(time.monotonic(), deadline)
            time.sleep(0.01)

    def test_kinds_a_run_to_the_bit_and_its_end(self) -> None:
        [kinds] = self.get("controllers/c1/kinds")
        self.assertEqual(kinds["controller"], "c1")
        self.assertEqual(kinds["kinds"][0], {"name": "lin", "description": lin.__doc__})
        self.assertEqual([k["name"] for k in kinds["kinds"]], list(KINDS))
        reply, commands, statuses, sensor = self.start("ctl-0-3", "lin")
        self.assertEqual(reply, {"v": 1, "run": "ctl-0-3", "accepted": True})
        self.assertEqual(self.service.active_runs(), 1)
        # The keys were declared before the reply: frame 0 right after it is answered.
        info = c.parse_law_request(request(), KINDS)
        x = [0.5, -0.2]
        for step in range(40):
            t = step * 0.001
            frame: dict[str, Any] = {"v": 1, "run": "ctl-0-3", "step": step, "t": t, "x": x}
            age = 0
            if step % 7 == 3:
                frame["x"] = None
            if step == 5:
                frame["measured_step"], age = 3, 2
            sensor.put(json.dumps(frame))
            command = commands.get(timeout=10)
            self.assertEqual((command["run"], command["step"]), ("ctl-0-3", step))
            [u] = lin(frame["x"], t, info.reference_at(t), age)
            self.assertEqual(bits(command["u"][0]), bits(u), step)
            x = [x[0] + 0.01 * u, math.cos(x[1] * 3.7)]
        # A second request for the running run.
        [again] = self.get("controllers/c1/runs", request(run="ctl-0-3"))
        self.assertEqual((again["accepted"], again["field"]), (False, "run"))
        [unknown] = self.get("controllers/c1/runs", request(run="other", kind="my_mpc"))
        self.assertEqual((unknown["accepted"], unknown["field"]), (False, "kind"))
        self.assertIn("offered: lin, boom", unknown["reason"])
        # The plant's final status ends it here; its id may run again.
        self.publisher("ctl-0-3", "status").put(json.dumps(
            {"v": 1, "run": "ctl-0-3", "from": "plant", "state": "finished", "steps": 40, "total_steps": 40}))
        self.wait_for(lambda: self.service.active_runs() == 0)
        [again] = self.get("controllers/c1/runs", request(run="ctl-0-3"))
        self.assertTrue(again["accepted"], again)
        self.assertEqual(self.service.counters.runs_started, 2)

    def test_a_command_not_finite_and_a_law_that_raises(self) -> None:
        reply, commands, _, sensor = self.start("nf", "not_finite")
        self.assertTrue(reply["accepted"], reply)
        for step in range(2):
            sensor.put(json.dumps({"v": 1, "run": "nf", "step": step, "t": step * 0.001, "x": [0.0, 0.0]}))
        self.assertEqual(commands.get(timeout=10)["u"], [1.0])
        self.assertEqual(commands.get(timeout=10), {
            "v": 1, "run": "nf", "step": 1, "u": [], "diverged": "the command is not finite at step 1: [inf]"})
        self.wait_for(lambda: self.service.active_runs() == 0)

        reply, commands, statuses, sensor = self.start("bo", "boom")
        self.assertTrue(reply["accepted"], reply)
        for step in range(3):
            sensor.put(json.dumps({"v": 1, "run": "bo", "step": step, "t": step * 0.001, "x": None}))
        self.assertEqual([commands.get(timeout=10)["step"] for _ in range(2)], [0, 1])
        status = statuses.get(timeout=10)
        self.assertEqual(status, {"v": 1, "run": "bo", "from": "controller", "state": "failed",
                                  "reason": "controller `boom` raised at step 2: ValueError: no solution",
                                  "steps": 2, "total_steps": 2000})
        self.wait_for(lambda: self.service.active_runs() == 0)
        self.assertTrue(commands.empty())
        self.assertEqual((self.service.counters.runs_failed, self.service.counters.runs_started), (1, 2))


class Package(unittest.TestCase):
    def test_the_kit_is_the_installed_one_and_its_names(self) -> None:
        imported = Path(c.__file__).resolve()
        self.assertFalse(imported.is_relative_to(Path(__file__).resolve().parents[1]), imported)
        self.assertEqual(c.__version__, metadata.version("aic-plant"))
        for name in c.__all__:
            self.assertTrue(hasattr(c, name), name)

    def test_python_m_aic_controller_says_ready_and_ends_with_its_stdin(self) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        args = ["--listen", f"tcp/127.0.0.1:{port}", "--prefix", f"test-{uuid.uuid4().hex[:12]}", "--id", "pyc"]
        out = subprocess.run([sys.executable, "-m", "aic_controller", "--help"], capture_output=True, text=True, timeout=60, cwd="/")
        self.assertEqual(out.returncode, 0, out.stderr)
        for flag in ("--connect", "--listen", "--mode", "--prefix", "--id", "--capacity", "--silence-s"):
            self.assertIn(flag, out.stdout)
        p = subprocess.Popen([sys.executable, "-m", "aic_controller", *args], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd="/")
        self.addCleanup(p.kill)
        assert p.stdout is not None and p.stdin is not None
        ready, _, _ = select.select([p.stdout], [], [], 30)
        self.assertTrue(ready, "no `ready` within 30 s")
        self.assertEqual(p.stdout.readline(), b"ready\n")
        p.stdin.close()
        self.assertEqual(p.wait(timeout=10), 0)
        self.assertIn(b"serving py_pd", p.stderr.read() if p.stderr else b"")


if __name__ == "__main__":
    unittest.main()

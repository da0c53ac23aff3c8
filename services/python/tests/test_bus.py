"""The service on one zenoh session, a hand-written controller on another
(loopback, no scouting): models, load, refusals, lockstep runs with
timeouts, stop and capacity, resolved values, real time. eclipse-zenoh is
a dependency of the package, so these run wherever it is installed."""

from __future__ import annotations

import json
import queue
import time
import unittest
import uuid
from typing import Any

import aic_plant as k
from samples import first_order

Frames = dict[str, "queue.Queue[dict[str, Any]]"]


class OverTheBus(unittest.TestCase):
    """The service on one session, a hand-written controller on another (loopback, no scouting)."""

    def setUp(self) -> None:
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        endpoint = f"tcp/127.0.0.1:{port}"
        self.prefix = f"test-{uuid.uuid4().hex[:12]}"
        self.plant_session = k.open_session(listen=[endpoint])
        self.session = k.open_session(connect=[endpoint])
        self.service = k.PlantService(
            self.plant_session, [k.simo_example(), first_order()], "p1", self.prefix, capacity=1,
            command_timeout_s=0.1, max_missing=2,
        ).start()
        deadline = time.time() + 10
        while not self.get("alive/plant/p1", liveliness=True):
            self.assertLess(time.time(), deadline, "the plant's token did not show")
            time.sleep(0.05)

    def tearDown(self) -> None:
        self.service.close()
        self.session.close()
        self.plant_session.close()

    def key(self, *parts: str) -> str:
        return "/".join([self.prefix, *parts])

    def get(self, key: str, payload: Any = None, liveliness: bool = False) -> list[Any]:
        if liveliness:
            return list(self.session.liveliness().get(self.key(key), timeout=2.0))
        replies = self.session.get(self.key(key), payload=None if payload is None else json.dumps(payload), timeout=5.0)
        return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    def start_run(self, run: str, spec: dict[str, Any]) -> tuple[dict[str, Any], Frames]:
        return self.start_run_with(run, spec)

    def next_of(self, frames: Frames, kind: str) -> dict[str, Any]:
        return frames[kind].get(timeout=10)

    def final_status(self, frames: Frames) -> dict[str, Any]:
        while True:
            status = self.next_of(frames, "status")
            if status["state"] not in ("running", "started"):
                return status

    def test_models_load_and_refusals(self) -> None:
        [models] = self.get("plants/p1/models")
        self.assertEqual([m["name"] for m in models["models"]], ["simo", "lag"])
        self.assertEqual(models["models"][0]["x0"], [0.5, 0.5])
        self.assertNotIn("x0", models["models"][1])
        [load] = self.get("plants/p1/load")
        self.assertEqual(load, {"v": 1, "plant": "p1", "active_runs": 0, "capacity": 1})
        reply, _ = self.start_run("r0", {"scenario": "nope"})
        self.assertEqual((reply["accepted"], reply["field"]), (False, "scenario"))
        [reply] = self.get("plants/p1/runs", {"v": 2, "run": "x", "spec": {}})
        self.assertEqual(reply["field"], "payload")

    def test_a_lockstep_run_with_timeouts_stop_and_capacity(self) -> None:
        command = self.session.declare_publisher(self.key("runs", "r1", "command"))
        control = self.session.declare_publisher(self.key("runs", "r1", "control"))
        self.addCleanup(command.undeclare)
        self.addCleanup(control.undeclare)
        reply, frames = self.start_run("r1", {"scenario": "lag", "duration": 100.0, "gamma_s": 0.5, "seed": 1})
        self.assertTrue(reply["accepted"], reply)
        self.assertEqual(self.next_of(frames, "status")["state"], "running")
        # At capacity, the next run is refused naming `plant`.
        busy, _ = self.start_run("r2", {"scenario": "lag"})
        self.assertEqual((busy["accepted"], busy["field"]), (False, "plant"))
        link = k.Link.sensor(k.LinkSpec.bernoulli(0.5), 1)
        # No x0: the run starts at the reference at t = 0.
        x = [1.0]
        for step in range(5):
            sensor = self.next_of(frames, "sensor")
            self.assertEqual(sensor["step"], step)
            self.assertEqual(sensor["x"], x if link.send(step) else None)
            command.put(json.dumps({"v": 1, "run": "r1", "step": step, "u": [1.0]}))
            if step:
                truth = self.next_of(frames, "truth")
                self.assertEqual((truth["step"], truth["u_applied"]), (step - 1, [1.0]))
            x = first_order().advance(step * 0.1, x, [1.0])
        self.assertEqual(self.next_of(frames, "sensor")["step"], 5)
        control.put(json.dumps({"v": 1, "run": "r1", "command": "stop"}))
        status = self.final_status(frames)
        self.assertEqual(status["state"], "stopped", status)
        self.assertEqual(status["links"]["sensor"]["sent"], 6)
        # A run whose controller never answers fails after max_missing timeouts.
        reply, frames = self.start_run("r3", {"scenario": "lag"})
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        self.assertEqual((status["state"], status["steps"]), ("failed", 1), status)
        self.assertEqual(status["stats"]["commands_missing"], 2)
        self.assertIn("the controller is gone", status["reason"])

    def answer_with_zeros(self, run: str) -> None:
        command = self.session.declare_publisher(self.key("runs", run, "command"))
        self.addCleanup(command.undeclare)
        answer = lambda s: command.put(json.dumps({"v": 1, "run": run, "step": json.loads(s.payload.to_bytes())["step"], "u": [0.0]}))  # noqa: E731
        sub = self.session.declare_subscriber(self.key("runs", run, "sensor"), answer)
        self.addCleanup(sub.undeclare)

    def test_a_run_uses_the_resolved_values_else_the_specs(self) -> None:
        self.answer_with_zeros("res")
        resolved = {"dt_s": 0.05, "steps": 3, "x0": [3.0], "reference": [{"constant": 2.0}], "state_bound": 1e6}
        reply, frames = self.start_run_with("res", {"scenario": "lag", "x0": [9.0]}, resolved)
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        self.assertEqual((status["state"], status["steps"], status["total_steps"]), ("finished", 3, 3), status)
        truths = [self.next_of(frames, "truth") for _ in range(3)]
        self.assertEqual([t["t"] for t in truths], [0.0, 0.05, 0.1])
        self.assertEqual([t["x_d"] for t in truths], [[2.0]] * 3)
        x = [3.0]
        for step, truth in enumerate(truths):
            self.assertEqual(truth["x"], x)
            x = first_order().advance_by(step * 0.05, 0.05, x, [0.0])
        # Without `resolved`: the spec's x0 and reference.
        self.answer_with_zeros("own")
        reply, frames = self.start_run_with("own", {"scenario": "lag", "x0": [9.0], "reference": [{"constant": -1.0}], "duration": 0.2})
        self.assertTrue(reply["accepted"], reply)
        self.assertEqual(self.final_status(frames)["state"], "finished")
        truth = self.next_of(frames, "truth")
        self.assertEqual((truth["step"], truth["x"], truth["x_d"]), (0, [9.0], [-1.0]))
        # The resolved bound is the run's: x0 past it diverges at the first step.
        self.answer_with_zeros("tight")
        reply, frames = self.start_run_with("tight", {"scenario": "lag"}, {**resolved, "state_bound": 1.0})
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        self.assertEqual(status["state"], "diverged", status)
        self.assertIn("exceeds the bound 1.000e0", status["reason"])

    def start_run_with(self, run: str, spec: dict[str, Any], resolved: Any = None) -> tuple[dict[str, Any], Frames]:
        frames: Frames = {name: queue.Queue() for name in ("sensor", "truth", "status")}
        subs = [
            self.session.declare_subscriber(self.key("runs", run, name), lambda s, q=q: q.put(json.loads(s.payload.to_bytes())))
            for name, q in frames.items()
        ]
        self.addCleanup(lambda: [s.undeclare() for s in subs])
        request: dict[str, Any] = {"v": 1, "run": run, "spec": spec}
        if resolved is not None:
            request["resolved"] = resolved
        [reply] = self.get("plants/p1/runs", request)
        return reply, frames

    def test_a_real_time_run_steps_on_the_clock(self) -> None:
        command = self.session.declare_publisher(self.key("runs", "rt", "command"))
        self.addCleanup(command.undeclare)
        answer = lambda s: command.put(json.dumps({"v": 1, "run": "rt", "step": json.loads(s.payload.to_bytes())["step"], "u": [0.0]}))  # noqa: E731
        sub = self.session.declare_subscriber(self.key("runs", "rt", "sensor"), answer)
        self.addCleanup(sub.undeclare)
        started = time.perf_counter()
        reply, frames = self.start_run("rt", {"scenario": "lag", "mode": "realtime", "dt": 0.01, "duration": 0.3})
        self.assertTrue(reply["accepted"], reply)
        status = self.final_status(frames)
        took = time.perf_counter() - started
        self.assertEqual((status["state"], status["steps"]), ("finished", 30), status)
        self.assertGreaterEqual(took, 0.3)
        self.assertLessEqual(status["stats"]["deadline_misses"], 3, status)
        self.assertEqual(status["stats"]["deadline_misses"], status["stats"]["commands_missing"])

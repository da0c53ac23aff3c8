"""A plant service written from the README's bus table alone, in Python with
eclipse-zenoh: the proof that the contract is enough for a client in another
language. tests/python_plant.rs starts it against the Rust controller.

It simulates the SIMO benchmark (paper IV-A) with its own RK4, in the same
order of floating-point operations as src/plants, so that a lockstep run with
no dropouts reproduces `aic simulate` to the bit. It has no Bernoulli links:
a run asking for dropouts is rejected, naming the field, as the contract says.

usage: py_plant.py --connect tcp/127.0.0.1:PORT --prefix P --id PLANT
"""

import argparse
import json
import math
import queue
import sys
import threading

import zenoh

VERSION = 1
COMMAND_TIMEOUT_S = 0.5
MAX_MISSING = 3

SIMO = {
    "name": "simo",
    "description": "SIMO benchmark, simulated by a Python plant",
    "n_x": 2,
    "n_u": 1,
    "dt_s": 0.001,
    "duration_s": 20.0,
    "reference": [
        {"constant": 0.0, "sinusoids": [{"amplitude": 1.0, "omega_rad_s": 1.0, "phase_rad": 0.0}]},
        {
            "constant": 0.0,
            "sinusoids": [
                {"amplitude": 1.0, "omega_rad_s": 1.0, "phase_rad": 0.0},
                {"amplitude": 1.0, "omega_rad_s": 1.0, "phase_rad": math.pi / 2},
            ],
        },
    ],
    "q": [0.5, 1.0],
    "r": [5e-4],
}
X0 = [0.5, 0.5]


def f(x):
    c = math.cos(2.0 * x[0]) + 2.0
    return [-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c)]


def g(x):
    return [0.0, math.cos(2.0 * x[0]) + 2.0]


def rate(x, u):
    fx, gx = f(x), g(x)
    return [fx[j] + gx[j] * u[0] for j in range(2)]


def rk4(x, dt, u):
    half = 0.5 * dt
    k0 = rate(x, u)
    k1 = rate([x[j] + half * k0[j] for j in range(2)], u)
    k2 = rate([x[j] + half * k1[j] for j in range(2)], u)
    k3 = rate([x[j] + dt * k2[j] for j in range(2)], u)
    return [x[j] + dt / 6.0 * (k0[j] + 2.0 * k1[j] + 2.0 * k2[j] + k3[j]) for j in range(2)]


def reference(t):
    out = []
    for state in SIMO["reference"]:
        s = -0.0  # Rust's f64 sum starts from -0.0
        for w in state["sinusoids"]:
            s += w["amplitude"] * math.sin(w["omega_rad_s"] * t + w["phase_rad"])
        out.append(state["constant"] + s)
    return out


def encode(message):
    return json.dumps(dict(v=VERSION, **message)).encode()


class Plant:
    def __init__(self, session, prefix, plant_id):
        self.session = session
        self.prefix = prefix
        self.id = plant_id
        self.runs = {}

    def key(self, *parts):
        return "/".join([self.prefix, *parts])

    def on_models(self, query):
        reply = {"plant": self.id, "models": [SIMO]}
        query.reply(query.key_expr, encode(reply))

    def on_run(self, query):
        try:
            request = json.loads(query.payload.to_bytes())
            run, spec = request["run"], request["spec"]
        except (ValueError, KeyError, AttributeError) as e:
            query.reply(query.key_expr, encode({"run": "", "accepted": False, "field": "payload", "reason": str(e)}))
            return
        problem = self.check(spec)
        if problem:
            field, reason = problem
            query.reply(query.key_expr, encode({"run": run, "accepted": False, "field": field, "reason": reason}))
            return
        dt = spec.get("dt") or SIMO["dt_s"]
        duration = spec.get("duration") or SIMO["duration_s"]
        steps = int(math.floor(duration / dt + 0.5))
        # Declared before the reply: the controller's first command cannot be missed.
        commands = queue.Queue()
        control = queue.Queue()
        subs = [
            self.session.declare_subscriber(self.key("runs", run, "command"), commands.put),
            self.session.declare_subscriber(self.key("runs", run, "control"), control.put),
        ]
        pubs = {name: self.session.declare_publisher(self.key("runs", run, name)) for name in ("sensor", "truth", "status")}
        thread = threading.Thread(target=self.run, args=(run, dt, steps, commands, control, subs, pubs), daemon=True)
        self.runs[run] = thread
        query.reply(query.key_expr, encode({"run": run, "accepted": True}))
        thread.start()

    @staticmethod
    def check(spec):
        if spec.get("scenario") != "simo":
            return "scenario", f"this plant simulates simo only, not {spec.get('scenario')!r}"
        for field in ("gamma_s", "gamma_c"):
            if spec.get(field, 1.0) != 1.0:
                return field, f"this plant has no lossy links: {field} must be 1, got {spec[field]}"
        if spec.get("mode", "lockstep") != "lockstep":
            return "mode", "this plant steps in lockstep only"
        return None

    def run(self, run, dt, steps, commands, control, subs, pubs):
        def status(state, steps_done, reason=None, stats=None):
            event = {"run": run, "from": "plant", "state": state, "steps": steps_done, "total_steps": steps}
            if reason:
                event["reason"] = reason
            if stats:
                event["stats"] = stats
            pubs["status"].put(encode(event))

        status("started", 0)
        x = list(X0)
        missing = consecutive = max_consecutive = bad = 0
        end, reason, k = "finished", None, 0
        while k < steps:
            if not control.empty():
                end, reason = "stopped", "stopped by the controller"
                break
            t = k * dt
            pubs["sensor"].put(encode({"run": run, "step": k, "t": t, "x": x}))
            u = None
            try:
                while u is None:
                    frame = json.loads(commands.get(timeout=COMMAND_TIMEOUT_S).payload.to_bytes())
                    if frame.get("run") == run and frame.get("step") == k and len(frame.get("u", [])) == 1:
                        u = frame["u"]
                    elif frame.get("step", k) >= k:
                        bad += 1
            except queue.Empty:
                pass
            if u is None:
                missing += 1
                consecutive += 1
                max_consecutive = max(max_consecutive, consecutive)
                if consecutive >= MAX_MISSING:
                    end, reason = "failed", f"no command for {consecutive} consecutive steps"
                    break
            else:
                consecutive = 0
            applied = u if u is not None else [0.0]
            truth = {
                "run": run,
                "step": k,
                "t": t,
                "x": x,
                "x_d": reference(t),
                "u_applied": applied,
                "sensor_dropped": False,
                "actuator_dropped": u is None,
                "command_missing": u is None,
                "g": g(x),
            }
            x = rk4(x, dt, applied)
            pubs["truth"].put(encode(truth))
            k += 1
        status(end, k, reason, {"commands_missing": missing, "deadline_misses": 0, "max_consecutive_missing": max_consecutive, "bad_payloads": bad})
        for s in subs:
            s.undeclare()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--prefix", required=True)
    parser.add_argument("--id", required=True)
    # Answers `plants/{id}/load` with bytes that are not a load reply.
    parser.add_argument("--garbage-load", action="store_true")
    args = parser.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    plant = Plant(session, args.prefix, args.id)
    queryables = [
        session.declare_queryable(plant.key("plants", args.id, "models"), plant.on_models),
        session.declare_queryable(plant.key("plants", args.id, "runs"), plant.on_run),
    ]
    if args.garbage_load:
        garbage = lambda query: query.reply(query.key_expr, b"\xff{not a load reply")
        queryables.append(session.declare_queryable(plant.key("plants", args.id, "load"), garbage))
    # Declared last: a controller that sees the token can query at once.
    token = session.liveliness().declare_token(plant.key("alive", "plant", args.id))
    print("ready", flush=True)
    # Until the test closes our stdin.
    sys.stdin.read()
    token.undeclare()
    for q in queryables:
        q.undeclare()
    session.close()


if __name__ == "__main__":
    main()

"""aic_plant: bring your own plant to aic-cosim, in Python.

One file, no dependency but ``eclipse-zenoh`` (1.10) and the standard
library. Describe a model — its dynamics and what the controller needs to
know of it — and this module turns it into a plant service that speaks the
whole bus contract of aic-cosim (README, "The bus"; ``schemas/``), as the
Rust plant service (``src/bus/plant.rs``) does:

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

Running this file itself serves that SIMO model (``python aic_plant.py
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
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence, Union

__all__ = [
    "VERSION",
    "Model",
    "Signal",
    "Sinusoid",
    "sin",
    "constant",
    "FieldError",
    "PlantService",
    "open_session",
    "serve",
    "main",
    "argument_parser",
    "ChaCha8",
    "stream",
    "uniform",
    "Link",
    "LinkSpec",
    "rk4_step",
    "SENSOR_LINK",
    "ACTUATOR_LINK",
    "CONTROLLER_WEIGHTS",
    "DEFAULT_STATE_BOUND",
    "default_state_bound",
    "RunPlan",
    "resolve",
    "plan_of_request",
    "encode",
    "decode",
    "simo_example",
]

#: The version every message carries in ``"v"``.
VERSION = 1

_M32 = 0xFFFF_FFFF
_M64 = 0xFFFF_FFFF_FFFF_FFFF

# --------------------------------------------------------------------------
# Seeded streams, bit for bit as src/rng.rs (rand_chacha 0.9, rand_core 0.9)
# --------------------------------------------------------------------------

#: Stream purposes, numbered as ``rng::Stream`` in Rust.
SENSOR_LINK = 1
ACTUATOR_LINK = 2
CONTROLLER_WEIGHTS = 3


def splitmix64(z: int) -> int:
    """The SplitMix64 finaliser of ``src/rng.rs``."""
    z = (z + 0x9E37_79B9_7F4A_7C15) & _M64
    z = ((z ^ (z >> 30)) * 0xBF58_476D_1CE4_E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D0_49BB_1331_11EB) & _M64
    return z ^ (z >> 31)


def stream_seed(seed: int, which: int) -> int:
    """The 64-bit seed of stream ``which`` of the run seeded with ``seed``."""
    return splitmix64(splitmix64(seed & _M64) ^ ((which * 0xD1B5_4A32_D192_ED03) & _M64))


def _pcg32_words(state: int, n: int) -> list[int]:
    """``rand_core``'s ``seed_from_u64`` seed expansion: ``n`` PCG32 outputs,
    each written little-endian into the seed (so each is one key word)."""
    mul, inc = 6364136223846793005, 11634580027462260723
    words = []
    for _ in range(n):
        state = (state * mul + inc) & _M64
        xorshifted = (((state >> 18) ^ state) >> 27) & _M32
        rot = state >> 59
        words.append(((xorshifted >> rot) | (xorshifted << ((32 - rot) & 31))) & _M32)
    return words


def _chacha_blocks(key: Sequence[int], counter: int, blocks: int, double_rounds: int) -> list[int]:
    """``blocks`` consecutive ChaCha blocks from the 64-bit block ``counter``
    (state words 12–13; the nonce, words 14–15, is 0), each 16 words."""
    out: list[int] = []
    for b in range(blocks):
        ctr = (counter + b) & _M64
        s = [0x6170_7865, 0x3320_646E, 0x7962_2D32, 0x6B20_6574, *key, ctr & _M32, ctr >> 32, 0, 0]
        x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12, x13, x14, x15 = s
        for _ in range(double_rounds):
            # Columns.
            x0 = (x0 + x4) & _M32; x12 ^= x0; x12 = ((x12 << 16) | (x12 >> 16)) & _M32  # noqa: E702
            x8 = (x8 + x12) & _M32; x4 ^= x8; x4 = ((x4 << 12) | (x4 >> 20)) & _M32  # noqa: E702
            x0 = (x0 + x4) & _M32; x12 ^= x0; x12 = ((x12 << 8) | (x12 >> 24)) & _M32  # noqa: E702
            x8 = (x8 + x12) & _M32; x4 ^= x8; x4 = ((x4 << 7) | (x4 >> 25)) & _M32  # noqa: E702
            x1 = (x1 + x5) & _M32; x13 ^= x1; x13 = ((x13 << 16) | (x13 >> 16)) & _M32  # noqa: E702
            x9 = (x9 + x13) & _M32; x5 ^= x9; x5 = ((x5 << 12) | (x5 >> 20)) & _M32  # noqa: E702
            x1 = (x1 + x5) & _M32; x13 ^= x1; x13 = ((x13 << 8) | (x13 >> 24)) & _M32  # noqa: E702
            x9 = (x9 + x13) & _M32; x5 ^= x9; x5 = ((x5 << 7) | (x5 >> 25)) & _M32  # noqa: E702
            x2 = (x2 + x6) & _M32; x14 ^= x2; x14 = ((x14 << 16) | (x14 >> 16)) & _M32  # noqa: E702
            x10 = (x10 + x14) & _M32; x6 ^= x10; x6 = ((x6 << 12) | (x6 >> 20)) & _M32  # noqa: E702
            x2 = (x2 + x6) & _M32; x14 ^= x2; x14 = ((x14 << 8) | (x14 >> 24)) & _M32  # noqa: E702
            x10 = (x10 + x14) & _M32; x6 ^= x10; x6 = ((x6 << 7) | (x6 >> 25)) & _M32  # noqa: E702
            x3 = (x3 + x7) & _M32; x15 ^= x3; x15 = ((x15 << 16) | (x15 >> 16)) & _M32  # noqa: E702
            x11 = (x11 + x15) & _M32; x7 ^= x11; x7 = ((x7 << 12) | (x7 >> 20)) & _M32  # noqa: E702
            x3 = (x3 + x7) & _M32; x15 ^= x3; x15 = ((x15 << 8) | (x15 >> 24)) & _M32  # noqa: E702
            x11 = (x11 + x15) & _M32; x7 ^= x11; x7 = ((x7 << 7) | (x7 >> 25)) & _M32  # noqa: E702
            # Diagonals.
            x0 = (x0 + x5) & _M32; x15 ^= x0; x15 = ((x15 << 16) | (x15 >> 16)) & _M32  # noqa: E702
            x10 = (x10 + x15) & _M32; x5 ^= x10; x5 = ((x5 << 12) | (x5 >> 20)) & _M32  # noqa: E702
            x0 = (x0 + x5) & _M32; x15 ^= x0; x15 = ((x15 << 8) | (x15 >> 24)) & _M32  # noqa: E702
            x10 = (x10 + x15) & _M32; x5 ^= x10; x5 = ((x5 << 7) | (x5 >> 25)) & _M32  # noqa: E702
            x1 = (x1 + x6) & _M32; x12 ^= x1; x12 = ((x12 << 16) | (x12 >> 16)) & _M32  # noqa: E702
            x11 = (x11 + x12) & _M32; x6 ^= x11; x6 = ((x6 << 12) | (x6 >> 20)) & _M32  # noqa: E702
            x1 = (x1 + x6) & _M32; x12 ^= x1; x12 = ((x12 << 8) | (x12 >> 24)) & _M32  # noqa: E702
            x11 = (x11 + x12) & _M32; x6 ^= x11; x6 = ((x6 << 7) | (x6 >> 25)) & _M32  # noqa: E702
            x2 = (x2 + x7) & _M32; x13 ^= x2; x13 = ((x13 << 16) | (x13 >> 16)) & _M32  # noqa: E702
            x8 = (x8 + x13) & _M32; x7 ^= x8; x7 = ((x7 << 12) | (x7 >> 20)) & _M32  # noqa: E702
            x2 = (x2 + x7) & _M32; x13 ^= x2; x13 = ((x13 << 8) | (x13 >> 24)) & _M32  # noqa: E702
            x8 = (x8 + x13) & _M32; x7 ^= x8; x7 = ((x7 << 7) | (x7 >> 25)) & _M32  # noqa: E702
            x3 = (x3 + x4) & _M32; x14 ^= x3; x14 = ((x14 << 16) | (x14 >> 16)) & _M32  # noqa: E702
            x9 = (x9 + x14) & _M32; x4 ^= x9; x4 = ((x4 << 12) | (x4 >> 20)) & _M32  # noqa: E702
            x3 = (x3 + x4) & _M32; x14 ^= x3; x14 = ((x14 << 8) | (x14 >> 24)) & _M32  # noqa: E702
            x9 = (x9 + x14) & _M32; x4 ^= x9; x4 = ((x4 << 7) | (x4 >> 25)) & _M32  # noqa: E702
        mixed = (x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12, x13, x14, x15)
        out.extend((m + i) & _M32 for m, i in zip(mixed, s))
    return out


class ChaCha8:
    """``rand_chacha::ChaCha8Rng``: ChaCha with 8 rounds, a 64-bit block
    counter and nonce 0, its output read as little-endian 32-bit words in
    block order, four blocks per refill (rand_core's ``BlockRng`` over 64
    words, whose ``next_u64`` is the next two words, low first)."""

    _BUF_BLOCKS = 4

    def __init__(self, key: Sequence[int]) -> None:
        if len(key) != 8:
            raise ValueError("a ChaCha key is 8 words")
        self._key = [k & _M32 for k in key]
        self._block = 0
        self._results: list[int] = []
        self._index = 0

    @classmethod
    def seed_from_u64(cls, state: int) -> "ChaCha8":
        """``SeedableRng::seed_from_u64``: the key from PCG32 (rand_core 0.9)."""
        return cls(_pcg32_words(state & _M64, 8))

    def _generate(self) -> None:
        self._results = _chacha_blocks(self._key, self._block, self._BUF_BLOCKS, 4)
        self._block = (self._block + self._BUF_BLOCKS) & _M64

    def next_u32(self) -> int:
        """The next 32 random bits."""
        if self._index >= len(self._results):
            self._generate()
            self._index = 0
        value = self._results[self._index]
        self._index += 1
        return value

    def next_u64(self) -> int:
        """The next 64 random bits, as ``BlockRng::next_u64``."""
        n = len(self._results)
        i = self._index
        if i < n - 1:
            self._index += 2
            return self._results[i] | (self._results[i + 1] << 32)
        if i >= n:
            self._generate()
            self._index = 2
            return self._results[0] | (self._results[1] << 32)
        low = self._results[n - 1]
        self._generate()
        self._index = 1
        return low | (self._results[0] << 32)


def stream(seed: int, which: int) -> ChaCha8:
    """The stream ``which`` (``SENSOR_LINK``, ``ACTUATOR_LINK``, …) of the
    run seeded with ``seed``: ``rng::stream`` of the Rust side."""
    return ChaCha8.seed_from_u64(stream_seed(seed, which))


_TWO_POW_M53 = 1.0 / float(1 << 53)


def uniform(bits: int) -> float:
    """64 random bits to a uniform number in [0, 1), 53 bits of precision."""
    return float(bits >> 11) * _TWO_POW_M53


#: Upper bounds of ``delay_steps`` and ``jitter_steps`` (``link::MAX_DELAY_STEPS``, ``MAX_JITTER_STEPS``).
MAX_DELAY_STEPS = 1000
MAX_JITTER_STEPS = 1000

_LINK_FIELDS = {
    "bernoulli": ("gamma",),
    "gilbert_elliott": ("p_gb", "p_bg", "loss_good", "loss_bad"),
    "delay": (),
}


@dataclass(frozen=True)
class LinkSpec:
    """One link of a run (``link::LinkSpec``): a loss stage — ``bernoulli``
    (``gamma``), ``gilbert_elliott`` (``p_gb``, ``p_bg``, ``loss_good``,
    ``loss_bad``) or ``delay`` (none) — then a delay of ``delay_steps`` plus
    a jitter drawn uniformly from ``0..=jitter_steps``."""

    model: str = "bernoulli"
    gamma: float = 1.0
    p_gb: float = 0.0
    p_bg: float = 0.0
    loss_good: float = 0.0
    loss_bad: float = 0.0
    delay_steps: int = 0
    jitter_steps: int = 0

    @classmethod
    def bernoulli(cls, gamma: float) -> "LinkSpec":
        """Independent losses, no delay: what ``gamma_s``/``gamma_c`` stand for."""
        return cls("bernoulli", gamma=float(gamma))

    @classmethod
    def parse(cls, value: Any, at: str) -> "LinkSpec":
        """A link as a run spec writes it; ``FieldError`` names the field
        (``{at}.gamma``, …) as ``RunSpec::resolve_links`` does."""
        if not isinstance(value, Mapping):
            raise FieldError(at, "must be an object")
        model = value.get("model")
        if model is None:
            raise FieldError(f"{at}.model", "missing: the link's model (bernoulli, gilbert_elliott or delay)")
        if model not in _LINK_FIELDS:
            raise FieldError(f"{at}.model", f"unknown link model `{model}` (known: bernoulli, gilbert_elliott, delay)")
        probabilities = _LINK_FIELDS[model]
        for key in value:
            if key != "model" and key not in probabilities and key not in ("delay_steps", "jitter_steps"):
                raise FieldError(f"{at}.{key}", f"unknown field of a `{model}` link")
        given: dict[str, Any] = {}
        for key in probabilities:
            if key not in value:
                raise FieldError(f"{at}.{key}", "missing")
            p = value[key]
            # NaN fails the comparison too.
            if not (_is_number(p) and 0.0 <= p <= 1.0):
                raise FieldError(f"{at}.{key}", f"must be a probability in [0, 1], got {p}")
            given[key] = float(p)
        for key, most in (("delay_steps", MAX_DELAY_STEPS), ("jitter_steps", MAX_JITTER_STEPS)):
            steps = value.get(key, 0)
            if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
                raise FieldError(f"{at}.{key}", f"must be a whole number of steps ≥ 0, got {steps}")
            if steps > most:
                raise FieldError(f"{at}.{key}", f"must be at most {most} steps, got {steps}")
            given[key] = steps
        return cls(model, **given)

    def draws_per_step(self) -> int:
        """64-bit draws a step takes, whatever happens to the packet."""
        loss = {"bernoulli": 1, "gilbert_elliott": 2, "delay": 0}[self.model]
        return loss + (1 if self.jitter_steps > 0 else 0)

    def to_json(self) -> dict[str, Any]:
        """As in a run spec."""
        out: dict[str, Any] = {"model": self.model}
        for key in _LINK_FIELDS[self.model]:
            out[key] = getattr(self, key)
        out["delay_steps"] = self.delay_steps
        out["jitter_steps"] = self.jitter_steps
        return out


class Link:
    """One link of a run, as ``link::Link``: each step ``send(k, packet)``
    (the loss stage, then the delay stage; exactly ``draws_per_step`` draws),
    then ``receive(k)``: the freshest packet that has arrived, if it is newer
    than every packet handed out before, as ``(sent_step, packet)``; else
    ``None``. A packet is any value (the plant sends its state, or the
    command, ``None`` for a command that never came)."""

    def __init__(self, spec: LinkSpec, rng: ChaCha8) -> None:
        self.spec = spec
        self._rng = rng
        self._bad_state = False
        # In flight: [sent_step, arrival_step, packet].
        self._in_flight: list[list[Any]] = []
        self._freshest_taken: Optional[int] = None
        self.sent = 0
        self.lost = 0
        self._bursts = 0
        self._last_lost = False
        self._delivered = 0
        self._late = 0
        self._out_of_order = 0
        self._stale = 0
        self._delay_total = 0

    @classmethod
    def sensor(cls, spec: LinkSpec, seed: int) -> "Link":
        """The sensor link (plant → controller) of the run seeded with ``seed``."""
        return cls(spec, stream(seed, SENSOR_LINK))

    @classmethod
    def actuator(cls, spec: LinkSpec, seed: int) -> "Link":
        """The actuator link (controller → plant) of the run seeded with ``seed``."""
        return cls(spec, stream(seed, ACTUATOR_LINK))

    def _loss_stage(self) -> bool:
        spec = self.spec
        if spec.model == "bernoulli":
            return not uniform(self._rng.next_u64()) < spec.gamma
        if spec.model == "gilbert_elliott":
            loss = spec.loss_bad if self._bad_state else spec.loss_good
            lost = uniform(self._rng.next_u64()) < loss
            leave = spec.p_bg if self._bad_state else spec.p_gb
            if uniform(self._rng.next_u64()) < leave:
                self._bad_state = not self._bad_state
            return lost
        return False

    def _jitter(self) -> int:
        j = self.spec.jitter_steps
        if j == 0:
            return 0
        # Multiply-shift: one draw per step.
        return (self._rng.next_u64() * (j + 1)) >> 64

    def send(self, step: int, packet: Any = None) -> bool:
        """Offers the packet of ``step``; ``False`` when the loss stage drops it."""
        lost = self._loss_stage()
        jitter = self._jitter()
        self.sent += 1
        if lost:
            self.lost += 1
            self._bursts += 0 if self._last_lost else 1
            self._last_lost = True
            return False
        self._last_lost = False
        self._in_flight.append([step, step + self.spec.delay_steps + jitter, packet])
        return True

    def receive(self, now: int) -> Optional[tuple[int, Any]]:
        """What the receiver gets at ``now`` (``DelayLine::receive``)."""
        waiting = [p[0] for p in self._in_flight if p[1] > now]
        oldest_waiting = min(waiting) if waiting else None
        arrivals = 0
        freshest: Optional[list[Any]] = None
        for p in self._in_flight:
            if p[1] > now:
                continue
            arrivals += 1
            delay = p[1] - p[0]
            self._delivered += 1
            self._delay_total += delay
            self._late += 1 if delay > 0 else 0
            self._out_of_order += 1 if oldest_waiting is not None and oldest_waiting < p[0] else 0
            if freshest is None or p[0] > freshest[0]:
                freshest = p
        if freshest is None:
            return None
        self._in_flight = [p for p in self._in_flight if p[1] > now]
        fresh = self._freshest_taken is None or freshest[0] > self._freshest_taken
        self._stale += arrivals - (1 if fresh else 0)
        if not fresh:
            return None
        self._freshest_taken = freshest[0]
        return freshest[0], freshest[2]

    def stats(self) -> dict[str, Any]:
        """What the link did (``LinkStats``), for the final status event."""
        return {
            "sent": self.sent,
            "lost": self.lost,
            "delivered": self._delivered,
            "in_flight": len(self._in_flight),
            "late": self._late,
            "out_of_order": self._out_of_order,
            "stale": self._stale,
            "mean_burst_length": self.lost / self._bursts if self._bursts else 0.0,
            "mean_delay_steps": self._delay_total / self._delivered if self._delivered else 0.0,
        }


# --------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Sinusoid:
    """``amplitude · sin(omega_rad_s · t + phase_rad)``."""

    amplitude: float
    omega_rad_s: float
    phase_rad: float = 0.0


@dataclass(frozen=True)
class Signal:
    """One state's reference: ``constant + Σ sinusoids`` (``SignalSpec``).
    Signals add: ``sin(1, 1) + sin(1, 1, math.pi / 2) + constant(0.5)``."""

    constant: float = 0.0
    sinusoids: tuple[Sinusoid, ...] = ()

    def __add__(self, other: "Signal") -> "Signal":
        return Signal(self.constant + other.constant, self.sinusoids + other.sinusoids)

    def value(self, t_s: float) -> float:
        """``x_d(t)``, summed in the Rust side's order (a float sum starts at −0)."""
        s = -0.0
        for w in self.sinusoids:
            s += w.amplitude * math.sin(w.omega_rad_s * t_s + w.phase_rad)
        return self.constant + s

    def to_json(self) -> dict[str, Any]:
        """As on the bus."""
        return {
            "constant": float(self.constant),
            "sinusoids": [
                {"amplitude": float(w.amplitude), "omega_rad_s": float(w.omega_rad_s), "phase_rad": float(w.phase_rad)}
                for w in self.sinusoids
            ],
        }

    @classmethod
    def parse(cls, value: Union["Signal", Mapping[str, Any], float, int]) -> "Signal":
        """A signal, its JSON form (``{"constant": …, "sinusoids": [...]}``) or a number."""
        if isinstance(value, Signal):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return cls(float(value))
        if isinstance(value, Mapping):
            waves = tuple(
                Sinusoid(float(w["amplitude"]), float(w["omega_rad_s"]), float(w.get("phase_rad", 0.0)))
                for w in value.get("sinusoids", [])
            )
            return cls(float(value.get("constant", 0.0)), waves)
        raise TypeError(f"not a reference signal: {value!r}")


def sin(amplitude: float, omega_rad_s: float, phase_rad: float = 0.0) -> Signal:
    """The reference ``amplitude · sin(omega_rad_s · t + phase_rad)``."""
    return Signal(0.0, (Sinusoid(float(amplitude), float(omega_rad_s), float(phase_rad)),))


def constant(value: float) -> Signal:
    """A constant reference."""
    return Signal(float(value))


Vector = Sequence[float]
DriftFn = Callable[[float, list[float]], Vector]
InputFn = Callable[[float, list[float]], Sequence[Any]]
StepFn = Callable[[float, list[float], list[float], float], Vector]

#: The least state bound of a model that gives none: ``default_state_bound``
#: is this times the reference's size, and at least this.
DEFAULT_STATE_BOUND = 1e3


def default_state_bound(reference: Iterable[Union[Signal, Mapping[str, Any], float]]) -> float:
    """The divergence bound of a model that advertises none, as Rust's
    ``model::default_state_bound``: ``1e3 · max(1, max over states of
    (|constant| + Σ |amplitude|))`` of ``reference``."""
    size = 1.0
    for signal in reference:
        s = Signal.parse(signal)
        amplitudes = -0.0
        for w in s.sinusoids:
            amplitudes += abs(w.amplitude)
        size = max(size, abs(s.constant) + amplitudes)
    return DEFAULT_STATE_BOUND * size


@dataclass
class Model:
    """One model a plant simulates: what it advertises on ``…/models``
    (``ModelInfo``) and its dynamics.

    Dynamics: ``f(t, x)`` (length ``n_x``) and ``g(t, x)`` (``n_x × n_u``, as
    rows or row-major flat) for ``ẋ = f + g u``, integrated with RK4; or
    ``step(t, x, u, dt_s)`` returning the state after one step with ``u``
    held (then ``g``, if given, is only reported in the truth frames, for the
    identifier-alignment metric; without it the truth frames carry zeros and
    the alignment metric is meaningless).

    ``x0`` is the initial state (when absent, the run's reference at t = 0:
    the model's, or the one the run spec gives); ``state_bound`` the state
    norm past which a run has diverged (when absent,
    ``default_state_bound(reference)`` of the model's reference: 10³ × its
    size, at least 10³). ``x0``, ``u_max``, ``state_bound`` and
    ``controller`` (a mapping of controller parameters) are advertised only
    when set.
    """

    name: str
    n_x: int
    n_u: int
    dt_s: float
    duration_s: float
    reference: Sequence[Union[Signal, Mapping[str, Any], float]]
    q: Vector
    r: Vector
    f: Optional[DriftFn] = None
    g: Optional[InputFn] = None
    step: Optional[StepFn] = None
    x0: Optional[Vector] = None
    u_max: Optional[float] = None
    state_bound: Optional[float] = None
    controller: Optional[Mapping[str, Any]] = None
    description: str = ""
    signals: tuple[Signal, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        problem = _chunk_problem(self.name)
        if problem:
            raise ValueError(f"Model.name: `{self.name}` {problem}")
        for name in ("n_x", "n_u"):
            n = getattr(self, name)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"Model.{name}: must be an integer ≥ 1, got {n!r}")
        for name in ("dt_s", "duration_s"):
            v = getattr(self, name)
            if not (_is_number(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"Model.{name}: must be a number of seconds > 0, got {v!r}")
        self.signals = tuple(Signal.parse(s) for s in self.reference)
        for name, expected in (("reference", self.n_x), ("q", self.n_x), ("r", self.n_u)):
            got = len(self.signals) if name == "reference" else len(getattr(self, name))
            if got != expected:
                raise ValueError(f"Model.{name}: has {got} entries, the model has {expected}")
        if self.x0 is not None and len(self.x0) != self.n_x:
            raise ValueError(f"Model.x0: has {len(self.x0)} entries, n_x is {self.n_x}")
        if self.step is None and (self.f is None or self.g is None):
            raise ValueError("Model: give either f and g, or step")
        if self.step is not None and self.f is not None:
            raise ValueError("Model: give either f and g, or step, not both")

    def info(self) -> dict[str, Any]:
        """The model as advertised on ``…/plants/{id}/models``: the optional
        fields only when set."""
        info: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "n_x": self.n_x,
            "n_u": self.n_u,
            "dt_s": float(self.dt_s),
            "duration_s": float(self.duration_s),
            "reference": [s.to_json() for s in self.signals],
            "q": [float(v) for v in self.q],
            "r": [float(v) for v in self.r],
        }
        if self.x0 is not None:
            info["x0"] = [float(v) for v in self.x0]
        if self.u_max is not None:
            info["u_max"] = float(self.u_max)
        if self.state_bound is not None:
            info["state_bound"] = float(self.state_bound)
        if self.controller is not None:
            info["controller"] = dict(self.controller)
        return info

    def initial_state(self, reference: Optional[Sequence[Signal]] = None) -> list[float]:
        """``x0``, or the reference at t = 0: ``reference`` (a run's own)
        when given, else the model's (``ModelDescription::initial_state``)."""
        if self.x0 is not None:
            return [float(v) for v in self.x0]
        return [s.value(0.0) for s in (self.signals if reference is None else reference)]

    def divergence_bound(self) -> float:
        """``state_bound``, or ``default_state_bound`` of the model's reference."""
        if self.state_bound is not None:
            return float(self.state_bound)
        return default_state_bound(self.signals)

    def reference_at(self, t_s: float) -> list[float]:
        """``x_d(t)``."""
        return [s.value(t_s) for s in self.signals]

    def input_matrix(self, t_s: float, x: list[float]) -> list[float]:
        """``g(t, x)`` row-major flat (zeros for a ``step`` model without ``g``)."""
        if self.g is None:
            return [0.0] * (self.n_x * self.n_u)
        return _flat_g(self.g(t_s, x), self.n_x, self.n_u)

    def advance(self, t_s: float, x: list[float], u: list[float]) -> list[float]:
        """The state one step of ``dt_s`` after ``x`` at ``t_s`` with ``u`` held."""
        return self.advance_by(t_s, self.dt_s, x, u)

    def advance_by(self, t_s: float, dt_s: float, x: list[float], u: list[float]) -> list[float]:
        """The state ``dt_s`` after ``x`` at ``t_s`` with ``u`` held."""
        if self.step is not None:
            nxt = [float(v) for v in self.step(t_s, list(x), list(u), dt_s)]
            if len(nxt) != self.n_x:
                raise ValueError(f"step returned {len(nxt)} states, n_x is {self.n_x}")
            return nxt
        assert self.f is not None and self.g is not None
        return rk4_step(self.f, self.g, t_s, dt_s, x, u, self.n_x, self.n_u)


def _flat_g(g: Sequence[Any], n_x: int, n_u: int) -> list[float]:
    """``g`` as rows or row-major flat, checked, flat."""
    if len(g) == n_x and n_x > 0 and isinstance(g[0], (list, tuple)):
        flat = [float(v) for row in g for v in row]
    else:
        flat = [float(v) for v in g]
    if len(flat) != n_x * n_u:
        raise ValueError(f"g returned {len(flat)} entries, n_x × n_u is {n_x * n_u}")
    return flat


def _rate(f: DriftFn, g: InputFn, t_s: float, x: list[float], u: list[float], n_x: int, n_u: int) -> list[float]:
    fx = [float(v) for v in f(t_s, list(x))]
    if len(fx) != n_x:
        raise ValueError(f"f returned {len(fx)} entries, n_x is {n_x}")
    gx = _flat_g(g(t_s, list(x)), n_x, n_u)
    out = []
    for j in range(n_x):
        gu = -0.0  # Rust's f64 sum starts from −0
        for i in range(n_u):
            gu += gx[j * n_u + i] * u[i]
        out.append(fx[j] + gu)
    return out


def rk4_step(
    f: DriftFn, g: InputFn, t_s: float, dt_s: float, x: Vector, u: Vector, n_x: int, n_u: int
) -> list[float]:
    """Classic RK4 of ``ẋ = f(t, x) + g(t, x) u`` over one step with ``u``
    held, in ``plants::Rk4``'s order of floating-point operations."""
    x = [float(v) for v in x]
    u = [float(v) for v in u]
    half = 0.5 * dt_s
    k0 = _rate(f, g, t_s, x, u, n_x, n_u)
    k1 = _rate(f, g, t_s + half, [x[j] + half * k0[j] for j in range(n_x)], u, n_x, n_u)
    k2 = _rate(f, g, t_s + half, [x[j] + half * k1[j] for j in range(n_x)], u, n_x, n_u)
    k3 = _rate(f, g, t_s + dt_s, [x[j] + dt_s * k2[j] for j in range(n_x)], u, n_x, n_u)
    return [x[j] + dt_s / 6.0 * (k0[j] + 2.0 * k1[j] + 2.0 * k2[j] + k3[j]) for j in range(n_x)]


# --------------------------------------------------------------------------
# Messages and run specs
# --------------------------------------------------------------------------


class FieldError(Exception):
    """A request the plant refuses: the field at fault and why."""

    def __init__(self, field_name: str, reason: str) -> None:
        super().__init__(f"{field_name}: {reason}")
        self.field = field_name
        self.reason = reason


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _chunk_problem(value: Any) -> Optional[str]:
    """Why ``value`` cannot be one chunk of a key (``keys::check_chunk``), or ``None``."""
    if not isinstance(value, str):
        return "is not a string"
    if not value:
        return "is empty"
    if len(value.encode()) > 128:
        return "is longer than 128 characters"
    if any(c in "/*$?#" or c.isspace() for c in value):
        return "contains one of / * $ ? # or whitespace"
    return None


def encode(message: Mapping[str, Any]) -> bytes:
    """A message as JSON with ``"v": 1``. Python writes every float so that
    it reads back to the same bits, as serde_json does; non-finite numbers
    (which JSON cannot carry) raise ``ValueError``."""
    return json.dumps({"v": VERSION, **message}, allow_nan=False, separators=(",", ":")).encode()


def decode(payload: bytes) -> dict[str, Any]:
    """A message: a JSON object with ``"v": 1``; ``ValueError`` otherwise."""
    message = json.loads(payload)
    if not isinstance(message, dict):
        raise ValueError("not a JSON object")
    if "v" not in message:
        raise ValueError("payload has no version field `v`")
    if message["v"] != VERSION or isinstance(message["v"], bool):
        raise ValueError(f"payload has version {message['v']}, this side speaks {VERSION}")
    return message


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


def _round_half_away(v: float) -> float:
    return math.floor(v + 0.5) if v >= 0 else -math.floor(-v + 0.5)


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


def _as_float(v: Any) -> Optional[float]:
    """``v`` as a float, if it is a JSON number (ints too large for a float are infinite)."""
    if not _is_number(v):
        return None
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def _shown(v: Any) -> str:
    """A value in a reason: non-finite floats as Rust writes them (``inf``, ``NaN``)."""
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    try:
        return json.dumps(v)
    except (TypeError, ValueError):
        return repr(v)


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


def _percentile(sorted_values: Sequence[float], p: float) -> Optional[float]:
    if not sorted_values:
        return None
    return sorted_values[int(_round_half_away((len(sorted_values) - 1) * p))]


def _rust_exp(v: float) -> str:
    """``{:.3e}`` as Rust writes it (``1.234e3``)."""
    mantissa, exponent = f"{v:.3e}".split("e")
    return f"{mantissa}e{int(exponent)}"


# --------------------------------------------------------------------------
# The service
# --------------------------------------------------------------------------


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
        model, plan = self.model, self.plan
        assert plan.x0 is not None and plan.state_bound is not None
        x = list(plan.x0)
        bound = plan.state_bound
        timeout = self.service.command_timeout_s
        realtime = plan.realtime
        pending_truth: Optional[bytes] = None
        end = _End("finished", None)
        self.status.put(self._status("running"))
        started = time.perf_counter()
        try:
            while self.k < plan.steps:
                if self.service._closing.is_set():
                    raise _End("stopped" if realtime else "failed", "the plant service is shutting down")
                k = self.k
                t = k * plan.dt_s
                if pending_truth is not None:
                    self.truth.put(pending_truth)
                    pending_truth = None
                # The sensor link: this step's state in, the freshest fresh sample out.
                sensor_lost = not self.sensor_link.send(k, x)
                sample = self.sensor_link.receive(k)
                frame: dict[str, Any] = {"run": self.id, "step": k, "t": t, "x": None}
                if sample is not None:
                    measured, frame["x"] = sample
                    if measured < k:
                        frame["measured_step"] = measured
                self.sensor.put(encode(frame))
                sent = time.perf_counter()
                # Lockstep: wait for the command up to the timeout. Real time:
                # step k's command must be back by (k+1)·Δt after the start.
                deadline = started + (k + 1) * plan.dt_s if realtime else sent + timeout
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
                        f"({round(timeout * 1000)} ms each): the controller is gone",
                    )
                # The actuator link: this step's command in (None when it never
                # came), the freshest fresh one out; zero when none (the paper's dropout).
                actuator_lost = not self.actuator_link.send(k, command if isinstance(command, list) else None)
                delivery = self.actuator_link.receive(k)
                applied_delay: Optional[int] = None
                applied = [0.0] * model.n_u
                if delivery is not None and delivery[1] is not None:
                    applied_delay, applied = k - delivery[0], delivery[1]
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
                    pending_truth = encode(truth)
                except ValueError as e:
                    raise _End("failed", f"the truth frame of step {k} is not finite: {e}") from e
                x = x_next
                self.k += 1
                reason = _state_problem(x, bound)
                if reason:
                    raise _End("diverged", reason)
                if realtime:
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


# --------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------


def argument_parser(description: Optional[str] = None) -> argparse.ArgumentParser:
    """The flags of a plant service, as ``aic plant`` spells them."""
    p = argparse.ArgumentParser(description=description or "An aic-cosim plant service in Python.")
    p.add_argument("--connect", action="append", default=[], help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--mode", default="peer", choices=["peer", "client", "router"], help="zenoh mode (default peer)")
    p.add_argument("--scouting", action="store_true", help="multicast scouting on (off by default)")
    p.add_argument("--prefix", default="aic", help="key prefix (default aic)")
    p.add_argument("--id", default="py-plant", help="plant service id (default py-plant)")
    p.add_argument("--capacity", type=int, default=None, help="runs at once; more are refused (default: no limit)")
    p.add_argument("--command-timeout-ms", type=int, default=500, help="lockstep: wait this long for a command (default 500)")
    p.add_argument("--max-missing", type=int, default=3, help="fail a run after this many missing commands in a row (default 3)")
    return p


def serve(
    models: Iterable[Model],
    *,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    mode: str = "peer",
    scouting: bool = False,
    prefix: str = "aic",
    plant_id: str = "py-plant",
    capacity: Optional[int] = None,
    command_timeout_s: float = 0.5,
    max_missing: int = 3,
    until: Optional[threading.Event] = None,
) -> None:
    """Opens a session and serves ``models`` until ``until`` is set, or Ctrl-C."""
    session = open_session(connect, listen, mode, scouting)
    try:
        service = PlantService(session, models, plant_id, prefix, capacity, command_timeout_s, max_missing)
        with service:
            names = ", ".join(service.models)
            print(f"aic_plant: plant `{plant_id}` serving {names} on prefix `{prefix}`", file=sys.stderr, flush=True)
            try:
                (until or threading.Event()).wait()
            except KeyboardInterrupt:
                pass
    finally:
        session.close()


def main(models: Iterable[Model], argv: Optional[Sequence[str]] = None) -> None:
    """Serves ``models`` with the flags of ``argument_parser`` (``--help``)."""
    args = argument_parser().parse_args(argv)
    serve(
        models,
        connect=args.connect,
        listen=args.listen,
        mode=args.mode,
        scouting=args.scouting,
        prefix=args.prefix,
        plant_id=args.id,
        capacity=args.capacity,
        command_timeout_s=args.command_timeout_ms / 1000.0,
        max_missing=args.max_missing,
    )


# --------------------------------------------------------------------------
# The example: the paper's SIMO benchmark (section IV-A)
# --------------------------------------------------------------------------


def _simo_f(t: float, x: list[float]) -> list[float]:
    c = math.cos(2.0 * x[0]) + 2.0
    return [-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c)]


def _simo_g(t: float, x: list[float]) -> list[list[float]]:
    return [[0.0], [math.cos(2.0 * x[0]) + 2.0]]


def simo_example() -> Model:
    """The SIMO benchmark as the ``simo`` preset has it (same reference,
    x0, Q, R, step and horizon): runs of it reproduce ``aic simulate``."""
    return Model(
        name="simo",
        description="SIMO benchmark (paper IV-A), simulated by a Python plant (aic_plant)",
        n_x=2,
        n_u=1,
        dt_s=0.001,
        duration_s=20.0,
        reference=[sin(1.0, 1.0), sin(1.0, 1.0) + sin(1.0, 1.0, math.pi / 2)],
        q=[0.5, 1.0],
        r=[5e-4],
        x0=[0.5, 0.5],
        f=_simo_f,
        g=_simo_g,
    )


if __name__ == "__main__":
    main([simo_example()])

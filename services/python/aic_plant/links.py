"""The links of a run as ``src/link`` has them: a loss stage (Bernoulli,
Gilbert–Elliott, none) then a delay with jitter, drawing from the run's
seeded streams in the Rust order (a fixed number of draws a step), with
the statistics the final status event reports."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Optional

from .messages import FieldError
from .streams import ACTUATOR_LINK, SENSOR_LINK, ChaCha8, stream, uniform
from .values import _is_number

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
    #: What the actuator applies on a step without a fresh command: ``zero``
    #: (the paper's) or ``hold`` (the last command applied).
    on_loss: str = "zero"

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
            if key != "model" and key not in probabilities and key not in ("delay_steps", "jitter_steps", "on_loss"):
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
        on_loss = value.get("on_loss", "zero")
        if on_loss not in ("zero", "hold"):
            raise FieldError(f"{at}.on_loss", f"unknown `{on_loss}` (known: zero, hold)")
        given["on_loss"] = on_loss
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
        if self.on_loss != "zero":
            out["on_loss"] = self.on_loss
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

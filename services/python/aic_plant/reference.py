"""A model's reference ``x_d(t)``: one signal per state, a constant plus
sinusoids (``SignalSpec`` in Rust), summed in the Rust order, and the
divergence bound that follows from its size when a model gives none."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Union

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

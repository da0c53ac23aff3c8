"""JSON values as the Rust side reads and writes them: what counts as a
number, a key chunk, a float in a reason, Rust's rounding and ``{:.3e}``.
Shared by the links, the models, the run specs and the run loop, so that
each refuses and words a value as ``src/`` does."""

from __future__ import annotations

import json
import math
from typing import Any, Optional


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


def _round_half_away(v: float) -> float:
    return math.floor(v + 0.5) if v >= 0 else -math.floor(-v + 0.5)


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


def _rust_exp(v: float) -> str:
    """``{:.3e}`` as Rust writes it (``1.234e3``)."""
    mantissa, exponent = f"{v:.3e}".split("e")
    return f"{mantissa}e{int(exponent)}"

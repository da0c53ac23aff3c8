"""One step of ``ẋ = f(t, x) + g(t, x) u``: classic RK4 with the input
held, in ``plants::Rk4``'s order of floating-point operations, so that a
Python plant's trajectory equals the Rust one to the bit."""

from __future__ import annotations

from typing import Any, Callable, Sequence

Vector = Sequence[float]
DriftFn = Callable[[float, list[float]], Vector]
InputFn = Callable[[float, list[float]], Sequence[Any]]
StepFn = Callable[[float, list[float], list[float], float], Vector]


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

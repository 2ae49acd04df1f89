"""The one independent NumPy transcription of the seed's model, for tests and benchmarks.

Written from the paper (``shared/seed/nmpc-quadcopter-paper.md``), not from the Rust code, and
importing nothing from ``quadnmpc._core``: it is the yardstick the Rust plant is checked against
(``tests/test_dynamics.py``, ``tests/test_plant.py``) and the NumPy peer the benchmarks time
(``benchmarks/bench_plant.py``, and through :mod:`oracles.numpy_env` ``benchmarks/bench_env.py``).
Keep it that way: a second copy of these formulas in a test or a benchmark is a bug.

The model (the seed's equations; z up, as they are written, so gravity acts along -z)::

    F_z = α Σ U_i,  M_x = Lα (U_4 − U_2),  M_y = Lα (U_1 − U_3),  M_z = β (U_1 − U_2 + U_3 − U_4)
    ẍ = [cφ sθ cψ + sφ sψ] F_z / m        φ̈ = [θ̇ ψ̇ (I_y − I_z) + M_x] / I_x
    ÿ = [cφ sθ sψ − sφ cψ] F_z / m        θ̈ = [φ̇ ψ̇ (I_z − I_x) + M_y] / I_y
    z̈ = [cφ cθ] F_z / m − g               ψ̈ = [φ̇ θ̇ (I_x − I_y) + M_z] / I_z

with state ``X = [x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]`` and input ``U = [w₁², …, w₄²]``, plus
an optional external force (inertial frame, added as ``F/m``) and torque (body axes, added to
``M``), as the Rust plant's wrench. The integrators hold ``U`` and the wrench constant over the
step (zero-order hold): explicit Euler (the seed's) and classic RK4, each with substeps.

Every function takes one state ``(12,)`` or a batch ``[n, 12]`` (inputs ``(4,)`` / ``[n, 4]``,
forces and torques ``(3,)`` / ``[n, 3]`` alike or ``(3,)`` for all) and returns a fresh array of
the state's shape. Parameters come as a dict with the :class:`quadnmpc.QuadParams` field names;
missing keys take the seed's values (:data:`SEED_PARAMS`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "NU",
    "NX",
    "SEED_PARAMS",
    "euler",
    "figure8",
    "hover_input",
    "resolve_params",
    "rhs",
    "rk4",
    "spiral",
    "thrust_direction",
]

#: Number of states and of inputs.
NX, NU = 12, 4

#: The seed's parameter table (``QuadParams`` field names; SI units).
SEED_PARAMS: dict[str, float] = {
    "mass": 2.0,  # m [kg]
    "gravity": 9.81,  # g [m/s²]
    "ixx": 1.2,  # I_x [kg·m²]
    "iyy": 1.2,  # I_y [kg·m²]
    "izz": 2.3,  # I_z [kg·m²]
    "arm_length": 0.25,  # L [m]
    "thrust_coeff": 1.0,  # α [N·s²]
    "drag_coeff": 0.2,  # β [N·m·s²]
}

Params = Mapping[str, float]


def resolve_params(params: Params | None = None) -> Params:
    """The seed's parameters overridden by ``params`` (unknown keys are an error); read-only."""
    if params is None:
        return SEED_PARAMS
    unknown = set(params) - set(SEED_PARAMS)
    if unknown:
        raise KeyError(f"unknown parameter(s) {sorted(unknown)}; expected {sorted(SEED_PARAMS)}")
    return {**SEED_PARAMS, **params}


def hover_input(params: Params | None = None) -> float:
    """Per-rotor input ``m g / (4 α)`` [rad²/s²] that holds the vehicle level at rest."""
    p = resolve_params(params)
    return p["mass"] * p["gravity"] / (4.0 * p["thrust_coeff"])


def thrust_direction(phi: Any, theta: Any, psi: Any) -> tuple[Any, Any, Any]:
    """Thrust direction per unit thrust in the inertial frame, the seed's brackets
    ``(cφ sθ cψ + sφ sψ, cφ sθ sψ − sφ cψ, cφ cθ)``, for angles [rad] (scalars or arrays)."""
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    return (cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth)


def _rhs(x: NDArray, u: NDArray, p: Params, force, torque) -> NDArray:
    # Columns first (x.T[i] is entry i of one state, or column i of a batch), so that the same
    # lines serve one state (scalars: fast) and a batch (vectors).
    m, g = p["mass"], p["gravity"]
    ix, iy, iz = p["ixx"], p["iyy"], p["izz"]
    arm, alpha, beta = p["arm_length"], p["thrust_coeff"], p["drag_coeff"]
    x, u = x.T, u.T
    fz = alpha * (u[0] + u[1] + u[2] + u[3])
    mx = arm * alpha * (u[3] - u[1])
    my = arm * alpha * (u[0] - u[2])
    mz = beta * (u[0] - u[1] + u[2] - u[3])
    phi, th, psi = x[3], x[4], x[5]
    phid, thd, psid = x[9], x[10], x[11]
    # Total force along x, y, z (inertial) [N] and moments (body) [N·m].
    dx, dy, dz = thrust_direction(phi, th, psi)
    fx, fy, fzi = dx * fz, dy * fz, dz * fz
    if force is not None:
        f = np.asarray(force, dtype=float).T
        fx, fy, fzi = fx + f[0], fy + f[1], fzi + f[2]
    if torque is not None:
        t = np.asarray(torque, dtype=float).T
        mx, my, mz = mx + t[0], my + t[1], mz + t[2]
    out = np.empty(x.shape)
    out[0:6] = x[6:12]
    out[6] = fx / m
    out[7] = fy / m
    out[8] = fzi / m - g
    out[9] = (thd * psid * (iy - iz) + mx) / ix
    out[10] = (phid * psid * (iz - ix) + my) / iy
    out[11] = (phid * thd * (ix - iy) + mz) / iz
    return out.T


def _check(x: ArrayLike, u: ArrayLike) -> tuple[NDArray, NDArray]:
    xs = np.asarray(x, dtype=float)
    us = np.asarray(u, dtype=float)
    if xs.shape[-1:] != (NX,) or us.shape[-1:] != (NU,) or xs.shape[:-1] != us.shape[:-1]:
        raise ValueError(
            f"expected states [..., 12] and inputs [..., 4] alike, got {xs.shape}, {us.shape}"
        )
    return xs, us


def rhs(
    x: ArrayLike,
    u: ArrayLike,
    params: Params | None = None,
    force: ArrayLike | None = None,
    torque: ArrayLike | None = None,
) -> NDArray:
    """``Ẋ = f(X, U, w)`` of the seed's model.

    Args:
        x: state(s) ``(12,)`` or ``[n, 12]`` ([m], [rad], [m/s], [rad/s]).
        u: input(s) ``(4,)`` or ``[n, 4]`` [rad²/s²].
        params: parameter overrides (see :data:`SEED_PARAMS`).
        force: external force, inertial frame [N], ``(3,)`` or ``[n, 3]``.
        torque: external torque, body axes [N·m], ``(3,)`` or ``[n, 3]``.

    Returns:
        ``Ẋ``, a fresh array of the state's shape.
    """
    xs, us = _check(x, u)
    return _rhs(xs, us, resolve_params(params), force, torque)


def rk4(
    x: ArrayLike,
    u: ArrayLike,
    dt: float,
    substeps: int = 1,
    params: Params | None = None,
    force: ArrayLike | None = None,
    torque: ArrayLike | None = None,
) -> NDArray:
    """``substeps`` classic RK4 steps of length ``dt / substeps`` [s], ``u`` and the wrench held.

    Arguments as :func:`rhs`; returns the state(s) after ``dt``.
    """
    xs, us = _check(x, u)
    p = resolve_params(params)
    h = dt / substeps
    for _ in range(substeps):
        k1 = _rhs(xs, us, p, force, torque)
        k2 = _rhs(xs + 0.5 * h * k1, us, p, force, torque)
        k3 = _rhs(xs + 0.5 * h * k2, us, p, force, torque)
        k4 = _rhs(xs + h * k3, us, p, force, torque)
        xs = xs + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return xs


def euler(
    x: ArrayLike,
    u: ArrayLike,
    dt: float,
    substeps: int = 1,
    params: Params | None = None,
    force: ArrayLike | None = None,
    torque: ArrayLike | None = None,
) -> NDArray:
    """``substeps`` explicit Euler steps ``X + h f(X, U)`` (the seed's discretisation) of length
    ``h = dt / substeps`` [s]. Arguments as :func:`rhs`; returns the state(s) after ``dt``."""
    xs, us = _check(x, u)
    p = resolve_params(params)
    h = dt / substeps
    for _ in range(substeps):
        xs = xs + h * _rhs(xs, us, p, force, torque)
    return xs


def _times(t: ArrayLike) -> tuple[Any, Any]:
    """``t`` [s] and a matching one: floats for a scalar ``t`` (fast), else transposed arrays
    (so that ``np.array([...]).T`` puts the three components last)."""
    if isinstance(t, float) or np.ndim(t) == 0:
        return float(t), 1.0  # type: ignore[arg-type]
    ts = np.asarray(t, dtype=float).T
    return ts, np.ones_like(ts)


def spiral(t: ArrayLike) -> tuple[NDArray, NDArray]:
    """The seed's spiral ``(sin t, cos t, t)``: position [m] and velocity [m/s] at ``t`` [s],
    ``(3,)`` each for a scalar ``t``, ``[..., 3]`` for an array."""
    ts, one = _times(t)
    s, c = np.sin(ts), np.cos(ts)
    return np.array([s, c, ts]).T, np.array([c, -s, one]).T


def figure8(t: ArrayLike) -> tuple[NDArray, NDArray]:
    """The seed's figure-8 ``(sin t, sin t cos t, 1)``: position [m] and velocity [m/s] at ``t``
    [s], ``(3,)`` each for a scalar ``t``, ``[..., 3]`` for an array."""
    ts, one = _times(t)
    s, c = np.sin(ts), np.cos(ts)
    return np.array([s, s * c, one]).T, np.array([c, np.cos(2.0 * ts), 0.0 * one]).T

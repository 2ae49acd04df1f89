"""The leaderboard's scenario suites: ``seed`` (the seed's three, the default table) and ``full``.

``full`` adds what a learned controller meets beyond the seed's runs: hover; the 5 N step along
±x, ±y and ±z at 10 s and 20 s; plants with mass, inertia and thrust coefficient 20 % off the
model; the measurement noise σ of the NMPC issue (1 cm, 0.01 rad, 2 cm/s, 0.02 rad/s); and
references none of the policies trains on (a climbing helix, a larger and slower lemniscate, a
faster one, and a smooth random reference from a fixed evaluation seed,
:meth:`quadnmpc.Reference.random`).

A scenario with a ``reference`` is flown on that reference by every policy: a learned one sees it
as its env would (``QuadEnv(task=reference)``); its ``task`` is the task a learned policy was
trained on that is nearest to it (its env's other settings).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadnmpc._core import Disturbance, Plant, QuadParams, Reference
from quadnmpc.benchmark import SCENARIOS

__all__ = ["NOISE_SIGMA", "SUITES", "Case", "cases", "random_reference"]

#: σ of the measurement noise per state component (m, rad, m/s, rad/s).
NOISE_SIGMA = np.repeat([0.01, 0.01, 0.02, 0.02], 3)
#: Seed of the suite's random reference (fixed: the same reference for every run).
EVAL_SEED = 20261223


@dataclass(frozen=True)
class Case:
    """One leaderboard scenario: what is flown, on which plant, with what the controller sees."""

    task: str
    disturbance: Callable[[], Disturbance]
    label: str
    #: Flown instead of the task's reference (a reference no policy trains on).
    reference: Callable[[], Reference] | None = None
    #: Factors of the plant's parameters against the model every controller assumes.
    scale: dict[str, float] = field(default_factory=dict)
    #: Measurement noise σ (12,), or none.
    noise: tuple[float, ...] | None = None

    def plant(self) -> Plant:
        """The simulated plant (the benchmark's, its parameters scaled)."""
        if not self.scale:
            return Plant()
        base = QuadParams()
        return Plant(QuadParams(**{k: getattr(base, k) * f for k, f in self.scale.items()}))

    def simulate_kwargs(self) -> dict[str, Any]:
        """What :func:`quadnmpc.simulate` takes besides the controller and the duration."""
        kw: dict[str, Any] = {"disturbance": self.disturbance(), "plant": self.plant()}
        if self.noise is not None:
            kw["measurement_noise"] = list(self.noise)
        return kw

    def flown(self) -> str | Reference:
        """The task name or the reference to fly."""
        return self.task if self.reference is None else self.reference()


def _step(axis: int, sign: float, t: float) -> Callable[[], Disturbance]:
    force = [0.0, 0.0, 0.0]
    force[axis] = 5.0 * sign
    return lambda: Disturbance.piecewise([(t, force)])


def _sampled(f: Callable[[np.ndarray], np.ndarray], duration: float = 40.0) -> Reference:
    t = np.arange(0.0, duration + 1e-9, 0.05)
    return Reference.from_samples(t, f(t))


def helix() -> Reference:
    """A climbing helix of radius 1.5 m at 0.5 rad/s, rising 0.1 m/s from (0, 1.5, 1)."""
    return _sampled(lambda t: np.c_[1.5 * np.sin(0.5 * t), 1.5 * np.cos(0.5 * t), 1 + 0.1 * t])


def lemniscate(size: float, rate: float) -> Callable[[], Reference]:
    """The seed's figure-8 shape scaled by ``size`` and flown at ``rate`` times its speed."""
    return lambda: _sampled(
        lambda t: np.c_[
            size * np.sin(rate * t),
            size * np.sin(rate * t) * np.cos(rate * t),
            np.ones_like(t),
        ]
    )


def random_reference(seed: int = EVAL_SEED) -> Reference:
    """The suite's smooth random reference: :meth:`quadnmpc.Reference.random` of ``seed``
    (speed ≤ 1.5 m/s, acceleration ≤ 2.5 m/s², jerk ≤ 5 m/s³, from (0, 0, 1))."""
    return Reference.random(seed)


def _full() -> dict[str, Case]:
    cases = {name: Case(sc.task, sc.disturbance, sc.label) for name, sc in SCENARIOS.items()}
    cases["hover"] = Case("hover", Disturbance.none, "hover at (0, 0, 1)")
    for axis, name in enumerate("xyz"):
        for sign, t in ((1.0, 10.0), (-1.0, 20.0)):
            s = "+" if sign > 0 else "-"
            cases[f"figure8-step{s}{name}@{t:.0f}s"] = Case(
                "figure8", _step(axis, sign, t), f"figure-8, 5 N step along {s}{name} at {t:.0f} s"
            )
    for key, what in (("mass", "mass"), ("ixx", "inertia"), ("thrust_coeff", "thrust coeff.")):
        for f in (0.8, 1.2):
            keys = ("ixx", "iyy", "izz") if key == "ixx" else (key,)
            cases[f"figure8-{what.split()[0]}x{f}"] = Case(
                "figure8", Disturbance.none, f"figure-8, plant {what} x{f}",
                scale={k: f for k in keys},
            )  # fmt: skip
    cases["figure8-noise"] = Case(
        "figure8", Disturbance.none, "figure-8, measurement noise (1 cm, 0.01 rad, 2 cm/s, "
        "0.02 rad/s)", noise=tuple(NOISE_SIGMA),
    )  # fmt: skip
    cases["helix"] = Case("figure8", Disturbance.none, "held out: climbing helix r 1.5 m",
                          reference=helix)  # fmt: skip
    cases["lemniscate-1.5x-slow"] = Case(
        "figure8", Disturbance.none, "held out: figure-8 1.5x as large at 0.6x the rate",
        reference=lemniscate(1.5, 0.6),
    )
    cases["lemniscate-fast"] = Case(
        "figure8", Disturbance.none, "held out: figure-8 at 1.3x the rate",
        reference=lemniscate(1.0, 1.3),
    )
    cases["random-reference"] = Case(
        "figure8", Disturbance.none, f"held out: smooth random reference (seed {EVAL_SEED})",
        reference=random_reference,
    )
    return cases


def _seed() -> dict[str, Case]:
    return {name: Case(sc.task, sc.disturbance, sc.label) for name, sc in SCENARIOS.items()}


def cases(suite: str) -> dict[str, Case]:
    """The scenarios of ``suite``, built afresh: ``"seed"`` (the seed's three, the default) or
    ``"full"`` (everything above).

    Raises:
        KeyError: another name."""
    builders = {"seed": _seed, "full": _full}
    if suite not in builders:
        raise KeyError(f"unknown suite {suite!r}: one of {sorted(builders)}")
    return builders[suite]()


#: name -> scenarios (:func:`cases` of each suite, built at import).
SUITES: dict[str, dict[str, Case]] = {"seed": cases("seed"), "full": cases("full")}

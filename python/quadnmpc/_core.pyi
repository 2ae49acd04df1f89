# Type stubs of the native module, hand-written: mypy.stubtest checks them against the module, and
# their docstrings are the module's own (tools/sync_docs.py copies them into the Rust bindings'
# `///` comments, which pyo3 turns into `__doc__`; tests/test_runtime_docs.py checks both).
"""The native module of quadnmpc: the Rust simulator, controllers and environments, via pyo3.

Conventions: state ``X = [x, y, z, phi, theta, psi, x_dot, y_dot, z_dot, phi_dot, theta_dot,
psi_dot]`` (inertial frame, z up, Z-Y-X Euler angles, SI units); input ``U = [w1^2, w2^2, w3^2,
w4^2]`` [rad^2/s^2]. Array arguments accept any array-like of floats (NumPy float64 arrays are read
without a copy); returned arrays are fresh float64 arrays owned by the caller.
"""

from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal, TypeAlias, final

import numpy as np
import numpy.typing as npt

_ArrayLike: TypeAlias = npt.ArrayLike
_FloatArray: TypeAlias = npt.NDArray[np.float64]
_Policy: TypeAlias = Callable[[float, _FloatArray, Reference], _ArrayLike]

_NmpcPreset: TypeAlias = Literal["paper", "tuned"]
_ExpertName: TypeAlias = Literal[
    "paper", "tuned", "tuned-steady", "pid", "paper-privileged", "tuned-privileged",
    "tuned-steady-privileged", "pid-privileged"
]
_TaskName: TypeAlias = Literal["spiral", "figure8", "hover"]
"""The seed's tasks (names are also accepted case-insensitively and as ``"figure-8"``)."""
_Integrator: TypeAlias = Literal["rk4", "euler"]
_AttitudeRef: TypeAlias = Literal["zero", "flat"]
"""Experts of the envs: the NMPC presets and the PID baseline."""
_AutoresetName: TypeAlias = Literal["disabled", "next_step", "same_step"]
"""Autoreset modes of a ``BatchEnv``."""
_DoneReason: TypeAlias = Literal[
    "none", "non_finite", "tilt", "position_error", "overflow", "time_limit", "collision",
    "partner"
]
"""Why an episode ended (``"none"``: it goes on)."""
"""Presets of :class:`Nmpc`."""
_NmpcMode: TypeAlias = Literal["full", "rti"]
"""Values of the ``mode`` setting of :class:`Nmpc`."""
_NmpcName: TypeAlias = Literal[
    "nmpc-paper", "nmpc-tuned", "nmpc-paper-rti", "nmpc-tuned-rti", "nmpc-custom"
]
"""Values of :attr:`Nmpc.name`."""
_NmpcStatus: TypeAlias = Literal[
    "converged",
    "rti_step",
    "max_iterations",
    "insufficient_decrease",
    "qp_failure",
    "non_finite_data",
    "invalid_reference",
    "interrupted",
]
"""How an NMPC solve ended (:attr:`NmpcResult.status`):

- ``"converged"``: KKT or step tolerance met;
- ``"rti_step"``: RTI mode, the one QP of the step solved and its full step taken;
- ``"max_iterations"``: ``max_sqp_iterations`` reached, the last iterate is used;
- ``"insufficient_decrease"``: the solve ended right after a step that the line search accepted
  at ``min_step`` without the Armijo sufficient decrease (the iterate is used, not a fallback);
- ``"qp_failure"``: a QP failed; a fallback if it was the first QP of the solve, else the last
  accepted iterate (``fallback`` tells which);
- ``"non_finite_data"``: NaN or infinity in the state, time or reference: fallback;
- ``"invalid_reference"``: (Rust API) a reference window without ``N`` entries: fallback;
- ``"interrupted"``: stopped between SQP iterations (never returned to Python: the solve raises
  ``KeyboardInterrupt`` instead).
"""

__all__ = [
    "BatchEnv",
    "MlpPolicy",
    "QuadnmpcError",
    "InfoSnapshot",
    "InvalidParameterError",
    "ShapeError",
    "NonFiniteError",
    "InvalidReferenceError",
    "ControllerError",
    "QuadParams",
    "Plant",
    "Reference",
    "Scene",
    "Disturbance",
    "Pid",
    "Nmpc",
    "NmpcResult",
    "NmpcBatchResult",
    "SimResult",
    "simulate",
    "dynamics",
    "dynamics_jacobians",
    "step_jacobians",
    "_params_from_dict",
    "_bench_step_batch",
    "__version__",
    "DEFAULT_SUBSTEPS",
    "DEFAULT_PARALLEL_THRESHOLD",
    "ENV_DEFAULTS",
    "INFO_KEYS",
    "SEED_STEP",
    "DEFAULT_WIND_RANGE",
    "DONE_REASONS",
    "MAX_ENVS",
    "MAX_EPISODE_STEPS_LIMIT",
    "StateError",
    "IndexOutOfRangeError",
    "OutOfMemoryError",
    "ServerError",
    "ServerLimitError",
    "ShmReply",
    "ShmBatchEnv",
    "ShmExpert",
    "ShmStream",
    "serve",
    "cleanup",
    "_shm_request",
    "SHM_MAX_LIVE",
    "SHM_PROTOCOL_VERSION",
]

__version__: str
DEFAULT_SUBSTEPS: int
"""RK4 substeps per step of a default ``Plant``."""
DEFAULT_PARALLEL_THRESHOLD: int
"""Batch size from which a default ``Plant`` steps on all cores."""
ENV_DEFAULTS: dict[str, Any]
"""The env's default configuration (``EnvConfig::default()`` in Rust), as a dict."""
INFO_KEYS: tuple[str, ...]
"""Every key of a batched env info (without the ``_key`` masks), in the order built."""
SEED_STEP: tuple[float, tuple[float, float, float]]
"""The seed's disturbance: start [s] and force [N] of the step, ``(15, (5, 0, 0))``."""
DEFAULT_WIND_RANGE: tuple[float, float]
"""Wind magnitude range [N] used when wind is switched on without a range."""
DONE_REASONS: list[str]
"""Every ``done_reason``, in order."""
MAX_ENVS: int
"""Largest ``num_envs`` of a ``BatchEnv``."""
MAX_EPISODE_STEPS_LIMIT: int
"""Largest episode length."""
SHM_MAX_LIVE: int
"""Responses one shared-memory client (a :class:`ShmBatchEnv`) may hold at once: the latest
step, one in flight and those still referenced by views (8)."""
SHM_PROTOCOL_VERSION: int
"""Version of the shared-memory protocol between :func:`serve` and its clients."""

class QuadnmpcError(Exception):
    """Base class of every error raised by quadnmpc."""

class InvalidParameterError(QuadnmpcError, ValueError):
    """A parameter is out of its domain (e.g. negative mass, unknown keyword, bad dt)."""

class ShapeError(QuadnmpcError, ValueError):
    """An array has the wrong shape, dtype or memory layout."""

class NonFiniteError(QuadnmpcError, ValueError):
    """An input contains NaN or infinity."""

class InvalidReferenceError(QuadnmpcError, ValueError):
    """A reference trajectory cannot be built, or a task name is unknown."""

class ControllerError(QuadnmpcError, RuntimeError):
    """A controller failed to produce an input."""

class StateError(QuadnmpcError, RuntimeError):
    """A call out of order: before reset(), after close(), or while another thread uses the
    same object (quadnmpc objects are not shared between threads)."""

class IndexOutOfRangeError(QuadnmpcError, IndexError):
    """An index (e.g. a sub-environment's) is out of range."""

class OutOfMemoryError(QuadnmpcError, MemoryError):
    """An allocation the machine cannot satisfy (e.g. a huge batch)."""

class ServerError(QuadnmpcError, ConnectionError):
    """The shared-memory server is not running, did not answer within the timeout, died, or
    refused a malformed request."""

class ServerLimitError(ServerError):
    """A limit of the shared-memory server (clients, sessions, envs, payload size, live
    responses) would be exceeded."""

@final
class QuadParams:
    """Physical parameters of the quadcopter, immutable; defaults are the seed's table.

    Arguments:
        **overrides: any of ``mass`` [kg] (2.0), ``gravity`` [m/s^2] (9.81), ``ixx``, ``iyy``,
            ``izz`` [kg m^2] (1.2, 1.2, 2.3), ``arm_length`` [m] (0.25), ``thrust_coeff``
            [N s^2] (1.0), ``drag_coeff`` [N m s^2] (0.2).

    Raises:
        InvalidParameterError: unknown keyword, non-float value, or a value out of its domain
            (mass, inertias, arm length, thrust coefficient must be finite and > 0; gravity and
            drag coefficient finite and >= 0).
    """

    fields: ClassVar[list[str]]
    def __new__(cls, **overrides: float) -> QuadParams: ...
    def replace(self, **overrides: float) -> QuadParams:
        """A copy with some fields replaced (validated as in the constructor).

        Raises:
            InvalidParameterError: as for the constructor.
        """
    @property
    def mass(self) -> float:
        """Mass m [kg]."""
    @property
    def gravity(self) -> float:
        """Gravitational acceleration g [m/s^2] (acts along -z)."""
    @property
    def ixx(self) -> float:
        """Moment of inertia about body x [kg m^2]."""
    @property
    def iyy(self) -> float:
        """Moment of inertia about body y [kg m^2]."""
    @property
    def izz(self) -> float:
        """Moment of inertia about body z [kg m^2]."""
    @property
    def arm_length(self) -> float:
        """Rotor-to-centre distance L [m]."""
    @property
    def thrust_coeff(self) -> float:
        """Thrust coefficient alpha [N s^2]."""
    @property
    def drag_coeff(self) -> float:
        """Drag coefficient beta [N m s^2]."""
    @property
    def hover_input(self) -> float:
        """Per-rotor input that holds hover, m g / (4 alpha) [rad^2/s^2]."""
    def to_dict(self) -> dict[str, float]:
        """Returns:
        every field by name, in ``QuadParams.fields`` order."""
    def __reduce__(self) -> tuple[Any, tuple[dict[str, float]]]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __ne__(self, value: object, /) -> bool: ...

def _params_from_dict(d: dict[str, float]) -> QuadParams:
    """Rebuild ``QuadParams`` from ``to_dict()`` (pickle support)."""

def dynamics(
    state: _ArrayLike,
    u: _ArrayLike,
    params: QuadParams | None = None,
    force: _ArrayLike | None = None,
) -> _FloatArray:
    """Continuous dynamics of the seed's model, ``X_dot = f(X, U, w)``.

    Arguments:
        state: ``(12,)`` state.
        u: ``(4,)`` input.
        params: vehicle parameters (default: the seed's).
        force: external force ``(3,)`` [N] in the inertial frame, or wrench ``(6,)``
            ``[Fx, Fy, Fz, tau_x, tau_y, tau_z]`` (torque [N m] about the body axes); None = 0.

    Returns:
        ``(12,)`` state derivative.

    Raises:
        ShapeError: an argument has the wrong shape or is not numeric.
        NonFiniteError: an argument contains NaN or infinity.
    """

def dynamics_jacobians(
    state: _ArrayLike, u: _ArrayLike, params: QuadParams | None = None
) -> tuple[_FloatArray, _FloatArray]:
    """Analytic Jacobians of :func:`dynamics` (independent of the external wrench).

    Arguments:
        state: ``(12,)`` state.
        u: ``(4,)`` input.
        params: vehicle parameters (default: the seed's).

    Returns:
        ``(A, B)``: ``A = df/dX`` ``(12, 12)`` and ``B = df/dU`` ``(12, 4)``.

    Raises:
        ShapeError: wrong shape.
        NonFiniteError: NaN or infinity.
    """

def step_jacobians(
    state: _ArrayLike,
    u: _ArrayLike,
    dt: float,
    params: QuadParams | None = None,
    method: _Integrator = "rk4",
    force: _ArrayLike | None = None,
    substeps: int = 1,
) -> tuple[_FloatArray, _FloatArray, _FloatArray]:
    """One discrete step (zero-order hold on ``u`` and ``force``) with its Jacobians.

    Arguments:
        state: ``(12,)`` state.
        u: ``(4,)`` input.
        dt: step length [s], > 0.
        params: vehicle parameters (default: the seed's).
        method: ``"rk4"`` or ``"euler"`` (the seed's discretisation).
        force: ``(3,)`` force [N] or ``(6,)`` wrench, held over the step; None = 0.
        substeps: equal substeps of ``dt / substeps``, in 1..=10000.

    Returns:
        ``(X_next (12,), dX_next/dX (12, 12), dX_next/dU (12, 4))``.

    Raises:
        ShapeError: wrong shape.
        NonFiniteError: NaN or infinity.
        InvalidParameterError: ``dt <= 0``, unknown ``method``, ``substeps`` out of range.
    """

@final
class Plant:
    """The simulated quadcopter: RK4 substeps per step under a zero-order hold.

    Arguments:
        params: vehicle parameters (default: the seed's).
        substeps: integration substeps per step, 1..=10000 (default ``DEFAULT_SUBSTEPS``).
        integrator: ``"rk4"`` (default) or ``"euler"`` per substep.
        parallel_threshold: batches of at least this many plants are stepped on all cores
            (default ``DEFAULT_PARALLEL_THRESHOLD``).

    Raises:
        InvalidParameterError: bad ``substeps``, ``integrator`` or ``parallel_threshold``.
    """

    def __new__(
        cls,
        params: QuadParams | None = None,
        substeps: int | None = None,
        integrator: _Integrator = "rk4",
        parallel_threshold: int | None = None,
    ) -> Plant: ...
    @property
    def params(self) -> QuadParams:
        """The vehicle parameters."""
    @property
    def substeps(self) -> int:
        """Integration substeps per step."""
    @property
    def integrator(self) -> str:
        """``"rk4"`` or ``"euler"``."""
    def step(
        self, state: _ArrayLike, u: _ArrayLike, dt: float, force: _ArrayLike | None = None
    ) -> _FloatArray:
        """Advance by ``dt`` with ``u`` and ``force`` held; returns a fresh array.

        Arguments:
            state: ``(12,)`` for one plant or ``(n, 12)`` for a batch (not modified).
            u: ``(4,)`` or ``(n, 4)``.
            dt: step length [s], > 0.
            force: None, or ``(3,)`` / ``(n, 3)`` inertial force [N].

        Returns:
            the next state(s), same shape as ``state``. Batched and single calls give identical
            results bit for bit. The GIL is released during batched steps of at least 8
            plants.

        Raises:
            ShapeError: shapes disagree.
            NonFiniteError: NaN or infinity in any argument (``dt`` included).
            InvalidParameterError: ``dt <= 0``.
            OutOfMemoryError: the output batch cannot be allocated.
        """
    def step_inplace(
        self, states: _FloatArray, u: _ArrayLike, dt: float, force: _ArrayLike | None = None
    ) -> None:
        """Advance ``states`` in place (no copy); the GIL is released for batches of at least 8.

        Arguments:
            states: writeable, C-contiguous ``numpy.float64`` array, ``(n, 12)`` or ``(12,)``.
            u: ``(n, 4)`` (or ``(4,)``).
            dt: step length [s], > 0.
            force: None, or ``(n, 3)`` (or ``(3,)``) inertial force [N].

        Raises:
            ShapeError: ``states`` not a float64 ndarray, not C-contiguous, read-only, or shapes
                disagree.
            NonFiniteError: NaN or infinity in any argument (``dt`` included).
            InvalidParameterError: ``dt <= 0``. On any error ``states`` is left unchanged.
        """

def _bench_step_batch(
    n: int,
    iters: int,
    states: _ArrayLike | None = None,
    u: _ArrayLike | None = None,
    dt: float = 0.01,
    plant: Plant | None = None,
) -> float:
    """Time ``iters`` calls of the Rust ``Plant::step_batch`` on ``n`` plants inside Rust (no
    Python per iteration, GIL released); for ``benchmarks/bench_plant.py``.

    Arguments:
        n: number of plants.
        iters: number of batch steps.
        states: ``(n, 12)`` initial states (copied; default zeros).
        u: ``(n, 4)`` inputs (default hover).
        dt: step length [s].
        plant: the plant (default ``Plant()``).

    Returns:
        elapsed wall time [s].

    Raises:
        ShapeError: wrong shapes.
        NonFiniteError: NaN or infinity.
        InvalidParameterError: bad ``dt``.
    """

@final
class Reference:
    """A reference trajectory; build it with one of the static constructors.

    Every evaluation method takes ``t`` as a float (returning ``(k,)`` or a float) or a 1-D array
    of times (returning ``(len(t), k)`` or ``(len(t),)``).

    Pickling (``pickle``, ``copy``, Ray, multiprocessing) rebuilds it through the constructor
    that made it, from the same numbers: the copy evaluates bit for bit as the original.
    Two references compare equal when they are the same trajectory (the same kind and the same
    numbers).
    """

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]: ...
    def __eq__(self, value: object, /) -> bool: ...
    @staticmethod
    def spiral() -> Reference:
        """The seed's spiral ``x = sin t, y = cos t, z = t`` (climbs at 1 m/s; z up)."""
    @staticmethod
    def figure8() -> Reference:
        """The seed's figure-8 ``x = sin t, y = sin t cos t, z = 1``."""
    @staticmethod
    def hover(position: _ArrayLike | None = None, yaw: float = 0.0) -> Reference:
        """Hold ``position`` ``(3,)`` [m] (default ``(0, 0, 1)``) with ``yaw`` [rad].

        Raises:
            ShapeError: ``position`` is not ``(3,)``.
            NonFiniteError: NaN or infinity.
        """
    @staticmethod
    def random(seed: int, **limits: float | Sequence[float]) -> Reference:
        """A smooth random reference from ``seed`` (same seed, same reference): from ``start``,
        on each axis a sum of three sinusoids with random frequencies (0.2-1.0 rad/s), phases
        and amplitudes, scaled so that its speed, acceleration and jerk stay within the limits;
        sampled every 0.02 s from -2 s to ``duration`` + 2 s (a :meth:`from_samples` spline,
        held outside that).

        Arguments:
            seed: the generator's seed.
            **limits: ``duration`` (40 s), ``max_speed`` (1.5 m/s), ``max_accel`` (2.5 m/s^2),
                ``max_jerk`` (5 m/s^3), ``start`` ((0, 0, 1) m), ``vertical_scale`` (0.4, the
                z amplitudes' factor). The defaults cover the seed's spiral and figure-8.

        Raises:
            InvalidParameterError: an unknown or invalid limit.
        """
    @staticmethod
    def line(start: _ArrayLike, velocity: _ArrayLike, duration: float) -> Reference:
        """A straight line from ``start`` ``(3,)`` [m] at constant ``velocity`` ``(3,)`` [m/s] for
        ``duration`` [s] (zero yaw), held at its end afterwards: a sampled reference (one sample
        per second), so it pickles and flies as :meth:`from_samples` does.

        Raises:
            ShapeError: ``start`` or ``velocity`` is not ``(3,)``.
            NonFiniteError: NaN or infinity.
            InvalidParameterError: ``duration`` not in (0, 86400] s.
        """
    @staticmethod
    def from_samples(
        times: _ArrayLike, positions: _ArrayLike, yaw: _ArrayLike | None = None
    ) -> Reference:
        """A natural cubic spline through samples (held constant outside their span).

        Arguments:
            times: ``(n,)`` strictly increasing times [s], n >= 2.
            positions: ``(n, 3)`` positions [m].
            yaw: optional ``(n,)`` yaw [rad], linearly interpolated (default 0).

        Raises:
            ShapeError: shapes disagree.
            InvalidReferenceError: fewer than 2 samples, non-increasing times, non-finite values.
        """
    @staticmethod
    def by_name(name: _TaskName | str) -> Reference:
        """``"spiral"``, ``"figure8"`` or ``"hover"`` (at (0, 0, 1)).

        Raises:
            InvalidReferenceError: unknown name.
        """
    @property
    def name(self) -> str:
        """``"spiral"``, ``"figure8"``, ``"hover"``, ``"samples"`` or ``"offset"``."""
    def shifted(self, offset: _ArrayLike) -> Reference:
        """This reference translated by ``offset`` [m] (same velocity, acceleration and yaw): one
        vehicle's place in a formation. A hover moves its target; a zero offset returns an equal
        reference.

        Raises:
            ShapeError: ``offset`` is not ``(3,)``.
            NonFiniteError: NaN or infinity.
        """
    def position(self, t: float | _ArrayLike) -> _FloatArray:
        """Position [m]: ``(3,)`` or ``(len(t), 3)``.

        Raises:
            ShapeError: ``t`` is not a float or 1-D.
            NonFiniteError: ``t`` is not finite.
        """
    def velocity(self, t: float | _ArrayLike) -> _FloatArray:
        """Velocity [m/s]: ``(3,)`` or ``(len(t), 3)``."""
    def acceleration(self, t: float | _ArrayLike) -> _FloatArray:
        """Acceleration [m/s^2]: ``(3,)`` or ``(len(t), 3)``."""
    def yaw(self, t: float | _ArrayLike) -> Any:
        """Yaw [rad]: a float, or ``(len(t),)`` for an array of times."""
    def state(
        self,
        t: float | _ArrayLike,
        attitude: _AttitudeRef = "zero",
        params: QuadParams | None = None,
    ) -> _FloatArray:
        """Full 12-state reference: ``(12,)`` or ``(len(t), 12)``.

        Arguments:
            t: time(s) [s].
            attitude: ``"zero"`` (the seed's: roll = pitch = 0, rates 0) or ``"flat"`` (roll and
                pitch whose thrust direction produces the reference acceleration).
            params: vehicle parameters for ``"flat"`` (gravity); default the seed's.

        Raises:
            InvalidParameterError: unknown ``attitude``.
        """

@final
class Scene:
    """Obstacles (spheres, vertical cylinders, axis-aligned boxes), an optional ground plane and the
    vehicle's radius; build one from obstacle mappings or with a generator.

    An obstacle is a mapping with a ``kind``: ``{"kind": "sphere", "center": (x, y, z),
    "radius": r}``, ``{"kind": "cylinder", "center": (x, y), "radius": r, "height": (z_min,
    z_max) or None}`` (a vertical pillar; None: unbounded) or ``{"kind": "box", "min": (x, y,
    z), "max": (x, y, z), "rounding": 0.0}`` [m]. The vehicle is a sphere of ``vehicle_radius``
    around its centre of mass; its **clearance** to a surface is the signed distance minus that
    radius (negative: collision).

    Scenes are immutable, compare by value, and pickle (the copy is equal to the original).

    Arguments:
        obstacles: a sequence of obstacle mappings.
        ground: height of the ground plane [m] (None: no ground).
        vehicle_radius: the vehicle's radius [m] (default 0.3: the seed's 0.25 m arm plus
            0.05 m of rotor tip).

    Raises:
        InvalidParameterError: an unknown kind or key, a non-positive radius or side, a box
            rounding out of range (the message names the field, e.g. ``obstacles[2].radius``).
        NonFiniteError: a NaN or infinite field.
    """

    def __new__(
        cls,
        obstacles: Sequence[Mapping[str, Any]] | None = None,
        ground: float | None = None,
        vehicle_radius: float = 0.3,
    ) -> Scene: ...
    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]: ...
    def __eq__(self, value: object, /) -> bool: ...
    def __len__(self) -> int: ...
    @staticmethod
    def from_dict(mapping: Mapping[str, Any]) -> Scene:
        """A scene from its mapping form (:meth:`to_dict`): ``obstacles``, ``ground`` and
        ``vehicle_radius``, each optional.

        Raises:
            InvalidParameterError: an unknown key or an invalid field.
            NonFiniteError: a NaN or infinite field.
        """
    @staticmethod
    def forest(reference: Reference, seed: int, **spec: Any) -> Scene:
        """A pillar forest across the path of ``reference``: unbounded vertical cylinders at random
        times of its ``span``, offset across the path by up to ``band``, at least ``gap`` apart
        and ``keep_out`` from the start and end positions. Same seed, same forest.

        Arguments:
            reference: the task whose path the forest crosses.
            seed: the generator's seed.
            **spec: ``count`` (20), ``span`` ((2, 20) s), ``band`` (1.5 m), ``radius`` ((0.15,
                0.35) m), ``gap`` (1.0 m), ``keep_out`` (1.0 m), ``ground`` (0.0 m; None: no
                ground), ``vehicle_radius`` (0.3 m).

        Raises:
            InvalidParameterError: an unknown or invalid setting.
            NonFiniteError: a NaN or infinite setting.
        """
    @staticmethod
    def pillars_on(
        reference: Reference,
        times: Sequence[float],
        radius: float = 0.1,
        ground: float | None = 0.0,
        vehicle_radius: float = 0.3,
    ) -> Scene:
        """Unbounded pillars of ``radius`` [m] standing on the path of ``reference`` at ``times``
        [s]: the reference passes through them.

        Raises:
            InvalidParameterError: a non-positive radius.
            NonFiniteError: a NaN or infinite time or size.
        """
    @staticmethod
    def random_pillars_on(
        reference: Reference,
        seed: int,
        count: int = 2,
        span: tuple[float, float] | None = None,
        radius: float = 0.1,
        gap: float = 0.5,
        keep_out: float = 0.5,
        ground: float | None = 0.0,
        vehicle_radius: float = 0.3,
    ) -> Scene:
        """``count`` pillars of ``radius`` on the path of ``reference`` at random times of ``span``
        [s] (default (0.5, 6.0)), at least ``gap`` apart and ``keep_out`` from the start position
        [m] (fewer if they do not fit). Same seed, same pillars.

        Raises:
            InvalidParameterError: an invalid setting.
            NonFiniteError: a NaN or infinite setting.
        """
    @staticmethod
    def gates(reference: Reference, times: Sequence[float], **spec: Any) -> Scene:
        """A gate at each of ``times`` [s] on the path of ``reference``: a frame of four boxes
        centred on the reference, facing the horizontal axis nearest its direction of travel.

        Arguments:
            reference: the task the gates stand on.
            times: when the reference passes each gate [s].
            **spec: ``width`` (1.0 m), ``height`` (1.0 m) of the opening, ``frame`` (0.1 m) bar
                thickness, ``depth`` (0.1 m), ``ground`` (0.0 m; the posts stand on it; None: no
                ground), ``vehicle_radius`` (0.3 m).

        Raises:
            InvalidParameterError: an unknown or invalid setting.
            NonFiniteError: a NaN or infinite setting or time.
        """
    @property
    def obstacles(self) -> list[dict[str, Any]]:
        """The obstacles, as mappings (the constructor's form)."""
    @property
    def ground(self) -> float | None:
        """Height of the ground plane [m], or None."""
    @property
    def vehicle_radius(self) -> float:
        """Vehicle radius [m]."""
    def to_dict(self) -> dict[str, Any]:
        """The scene as a mapping (``obstacles``, ``ground``, ``vehicle_radius``) that
        :meth:`from_dict` reads back, e.g. for an env config or JSON.
        """
    def merged(self, other: Scene) -> Scene:
        """This scene with ``other``'s obstacles added (``other``'s ground if this one has none;
        this scene's vehicle radius).
        """
    def clearance(self, position: _ArrayLike) -> Any:
        """Vehicle clearance [m] at ``position`` ``(3,)`` (a float) or ``(n, 3)`` (``(n,)``): the
        signed distance to the nearest surface minus the vehicle radius (+inf for an empty
        scene).

        Raises:
            ShapeError: not ``(3,)`` or ``(n, 3)``.
            NonFiniteError: NaN or infinity.
        """
    def gradient(self, position: _ArrayLike) -> _FloatArray:
        """Gradient of :meth:`clearance` with respect to the position: a unit vector ``(3,)`` or
        ``(n, 3)`` (zeros for an empty scene).

        Raises:
            ShapeError: not ``(3,)`` or ``(n, 3)``.
            NonFiniteError: NaN or infinity.
        """
    def nearest(
        self, position: _ArrayLike, k: int = 8, reach: float = ...
    ) -> tuple[npt.NDArray[np.int64], _FloatArray, _FloatArray]:
        """The at most ``k`` surfaces nearest to ``position`` ``(3,)`` with clearance below
        ``reach`` [m], nearest first: a tuple ``(index, clearance, gradient)`` of arrays
        ``(m,)`` int64, ``(m,)`` and ``(m, 3)``. Index ``len(scene)`` is the ground plane.

        Raises:
            ShapeError: ``position`` is not ``(3,)``.
            NonFiniteError: NaN or infinity in ``position``.
            InvalidParameterError: ``reach`` is NaN.
        """
    def safety(self, positions: _ArrayLike, margin: float = 0.0) -> dict[str, Any]:
        """Safety metrics of a flight's positions ``(n, 3)`` (or one ``(3,)``) [m]: ``samples``,
        ``collision_samples`` (clearance < 0), ``collided``, ``violation_samples`` (clearance <
        ``margin``), ``max_violation_depth_m`` (``max(0, margin - clearance)``) and
        ``min_clearance_m`` (+inf for an empty scene).

        Raises:
            ShapeError: not ``(3,)`` or ``(n, 3)``.
            NonFiniteError: NaN or infinity in ``positions``.
            InvalidParameterError: ``margin`` negative or not finite.
        """
    def check_free(self, position: _ArrayLike) -> None:
        """Raise ``InvalidParameterError`` if ``position`` ``(3,)`` is inside an obstacle
        (negative clearance).
        """

@final
class Disturbance:
    """A piecewise-constant external wrench: force [N] (inertial frame) and torque [N m] (body)."""

    @staticmethod
    def none() -> Disturbance:
        """No disturbance."""
    @staticmethod
    def seed_step(
        axis: _ArrayLike | None = None, amplitude: float = 5.0, t_start: float = 15.0
    ) -> Disturbance:
        """A force step of ``amplitude`` [N] along the unit ``axis`` (default +x) from
        ``t_start`` [s]: the seed's "step of amplitude 5 at 15 s".

        Raises:
            InvalidParameterError: zero or non-finite axis, non-finite amplitude.
            NonFiniteError: non-finite ``t_start``.
        """
    @staticmethod
    def constant(force: _ArrayLike, torque: _ArrayLike | None = None) -> Disturbance:
        """A constant force ``(3,)`` [N] and optional torque ``(3,)`` [N m] for all time.

        Raises:
            ShapeError: wrong shape.
            NonFiniteError: NaN or infinity.
        """
    @staticmethod
    def piecewise(segments: Sequence[tuple[float, _ArrayLike]]) -> Disturbance:
        """From ``[(t_start, force (3,) or wrench (6,)), ...]``; each applies until the next start.

        Raises:
            InvalidParameterError: empty list or non-increasing times.
            ShapeError: wrong shape.
            NonFiniteError: NaN or infinity.
        """
    def wrench_at(self, t: float | _ArrayLike) -> _FloatArray:
        """``[Fx, Fy, Fz, tau_x, tau_y, tau_z]`` at ``t``: ``(6,)`` or ``(len(t), 6)``."""
    def force_at(self, t: float | _ArrayLike) -> _FloatArray:
        """Force [N] at ``t``: ``(3,)`` or ``(len(t), 3)``."""
    @property
    def onset(self) -> float | None:
        """First time [s] at which the wrench becomes non-zero."""
    def is_none(self) -> bool:
        """True if the schedule never applies a wrench."""
    @property
    def segments(self) -> list[tuple[float, _FloatArray]]:
        """``[(t_start, wrench (6,)), ...]``."""

@final
class Pid:
    """The cascaded PID baseline (position PID -> flat attitude -> attitude PD -> mixer).

    Arguments:
        params: the vehicle model the controller assumes (default: the seed's).
        **gains: overrides of the default gains (``kp_xy``, ``ki_xy``, ``kd_xy``, ``kp_z``,
            ``ki_z``, ``kd_z``, ``integral_limit``, ``max_tilt``, ``kp_att``, ``kd_att``,
            ``kp_yaw``, ``kd_yaw``, ``lead_s``, ``attitude_feedforward``, ``u_min``, ``u_max``);
            see ``Pid().gains``.

    Raises:
        InvalidParameterError: unknown gain or value out of its domain.
    """

    def __new__(cls, params: QuadParams | None = None, **gains: float | bool) -> Pid: ...
    @property
    def name(self) -> str:
        """``"pid"``."""
    @property
    def gains(self) -> dict[str, float | bool]:
        """Every gain by name."""
    @property
    def params(self) -> QuadParams:
        """The model parameters the controller assumes."""
    def reset(self) -> None:
        """Clear the integrator and timing state."""
    def control(self, t: float, state: _ArrayLike, reference: Reference) -> _FloatArray:
        """The input ``(4,)`` for ``state`` ``(12,)`` at ``t`` [s] along ``reference``.

        Raises:
            ShapeError: wrong shape.
            NonFiniteError: NaN or infinity.
        """
    def __call__(self, t: float, state: _ArrayLike, reference: Reference) -> _FloatArray:
        """Same as :meth:`control`."""

@final
class NmpcResult:
    """One NMPC solve. Whatever the status, ``u`` is finite and within ``[u_min, u_max]``."""

    @property
    def u(self) -> _FloatArray:
        """The input to apply now, ``(4,)``."""
    @property
    def status(self) -> _NmpcStatus:
        """How the solve ended (see ``_NmpcStatus``)."""
    @property
    def cost(self) -> float:
        """OCP cost ``J`` of the returned plan (NaN for a fallback)."""
    @property
    def iterations(self) -> int:
        """SQP iterations (QPs solved) in this call."""
    @property
    def qp_iterations(self) -> int:
        """Clarabel interior-point iterations, summed over the QPs (0 for a QP solved by the
        shortcut, see ``qp.unconstrained_shortcut``)."""
    @property
    def solve_time(self) -> float:
        """Wall time of the solve [s], measured in Rust."""
    @property
    def kkt_residual(self) -> float:
        """Scaled KKT residual of the returned iterate (NaN for a fallback)."""
    @property
    def fallback(self) -> bool:
        """True if ``u`` is a fallback (the shifted previous plan, else hover thrust)."""
    @property
    def x_pred(self) -> _FloatArray:
        """Predicted states ``X(k) .. X(k+N)``, ``(N + 1, 12)``."""
    @property
    def u_pred(self) -> _FloatArray:
        """Planned inputs ``U(k) .. U(k+N-1)``, ``(N, 4)``."""
    @property
    def disturbance(self) -> _FloatArray:
        """Wrench ``[F, tau]`` fed to the prediction model (the disturbance estimate), ``(6,)``."""

@final
class NmpcBatchResult:
    """A batch solve of ``n`` independent OCPs."""

    @property
    def u(self) -> _FloatArray:
        """Inputs ``(n, 4)``, finite and within the bounds."""
    @property
    def status(self) -> list[_NmpcStatus]:
        """Status of each item (as :attr:`NmpcResult.status`)."""
    @property
    def fallback(self) -> npt.NDArray[np.bool_]:
        """``(n,)``: the item's input is a fallback — the solver's own flag, as
        :attr:`NmpcResult.fallback` of the same solve (a QP failure after the first SQP iteration
        keeps the iterate: status ``"qp_failure"``, no fallback)."""
    @property
    def cost(self) -> _FloatArray:
        """``(n,)`` float64: each item's OCP cost ``J`` (``NaN`` for a fallback)."""
    @property
    def iterations(self) -> npt.NDArray[np.int64]:
        """``(n,)`` int64: each item's SQP iterations."""
    def __len__(self) -> int: ...

@final
class Nmpc:
    """The NMPC expert: SQP (exact or Gauss-Newton Hessian, multiple shooting) whose QPs are
    solved with a verified bound working set (a Riccati recursion, ``qp.shortcut_solver``), else
    by Clarabel.

    Arguments:
        preset: ``"paper"`` (the seed's OCP exactly: N = 18, T = 0.1 s, Euler model,
            Q = diag(5,5,5,1,1,1,0..), R = 0.1 I on absolute U, 0 <= U <= 100, zero attitude
            reference) or ``"tuned"`` (see ``rust/nmpc/ABLATION.md``).
        params: the vehicle model the controller assumes (default: the seed's table).
        reference: default reference (a :class:`Reference` or task name) for :meth:`solve`
            calls without one.
        scene: obstacles the plans keep out of (a :class:`Scene`): every predicted position
            keeps a clearance of ``soft.obstacles.margin`` (0.1 m) from the surfaces in reach
            (``soft.obstacles.reach``, 1.5 m; at most ``soft.obstacles.slots``, 4, per stage),
            as soft constraints linearised at each SQP iteration (one slack per stage, weights
            ``soft.obstacles.l1_weight`` and ``l2_weight``, 1e5 and 1e4), tightened for the
            path between the stages (``soft.obstacles.between_samples``). The reference may run
            through the obstacles: the controller leaves it and comes back. Default None (no
            obstacle rows at all).
        **overrides: any field of ``quadnmpc_nmpc::NmpcSettings`` (see :attr:`settings`), e.g.
            ``mode="rti"``, ``horizon=20``, ``q_diag=[...]``; nested settings as dicts, merged
            into the preset's: ``qp={"max_iter": 30}``, ``estimator={"enabled": True}``.
            NumPy scalars and 0-d arrays are read as the Python values they hold.
            ``mode="rti"`` (see ``_NmpcMode``) starts from the preset's real-time-iteration
            variant (``NmpcSettings::rti``: Gauss-Newton Hessian, no input trust region, QP
            tolerances 1e-5); the other overrides apply on top of it. Solves are bounded:
            ``max_sqp_iterations`` and ``qp.max_iter`` at most 1000, tolerances at least 1e-12
            (``tol_step`` 1e-14). ``qp={"fail_at_iteration": k}`` is a testing hook: the QP of SQP
            iteration ``k`` (0-based) of every solve fails as a Clarabel failure would.

    Thread safety: an ``Nmpc`` is one control loop's state (warm start, plan, disturbance
    estimate). It must not be shared between threads: any call made while :meth:`solve` or
    :meth:`control` runs on the same object (with the GIL released) raises
    :class:`StateError`, as does a solve started while another call holds the object.
    Give each thread its own copy (``copy.deepcopy``). :meth:`solve_batch` reads only the
    settings and holds the object just long enough to copy them.

    Pickling: ``pickle`` and ``copy.deepcopy`` keep the configuration and the full state (plan,
    multipliers, estimator, working set, Hessian memory, last solution), so a copy solves bit for
    bit as the original would on the same calls.

    Raises:
        InvalidParameterError: unknown preset or setting, or a value out of its domain.
    """

    def __new__(
        cls,
        preset: _NmpcPreset = "paper",
        params: QuadParams | None = None,
        reference: Reference | _TaskName | None = None,
        scene: Scene | None = None,
        **overrides: Any,
    ) -> Nmpc: ...
    @property
    def scene(self) -> Scene | None:
        """The scene the plans keep out of (None: built without one)."""
    def set_scene(self, scene: Scene) -> None:
        """Replace the scene (e.g. for a new episode); the warm start is kept.

        Raises:
            InvalidParameterError: the controller was built without a scene (it has no
                obstacle rows; build it with ``scene=``).
            StateError: another call holds the object.
        """
    def set_moving_planes(self, points: _ArrayLike, normals: _ArrayLike) -> None:
        """Keep the plans on one side of moving planes too (vehicle–vehicle separation: the planes
        between this vehicle's and its neighbours' plans): ``points`` and ``normals``
        ``(K, N, 3)`` (or ``(K·N, 3)``), plane ``j`` at stage ``k = 1..N`` through
        ``points[j, k − 1]`` with that normal; a predicted position ``p`` has the clearance
        ``n̂·(p − a)`` from it, constrained softly like an obstacle surface's (margin, slots,
        reach and weights of ``soft.obstacles``). They apply to every later solve until replaced;
        ``K = 0`` (empty arrays) removes them. They are not pickled.

        Raises:
            InvalidParameterError: the controller was built without a scene (build it with
                ``scene=Scene()`` for planes only), or a zero normal.
            ShapeError: arrays of other shapes.
            NonFiniteError: NaN or infinity.
            StateError: another call holds the object.
        """
    def solve(
        self,
        state: _ArrayLike,
        t: float,
        reference: Reference | _TaskName | _ArrayLike | None = None,
    ) -> NmpcResult:
        """Solve the OCP from ``state`` ``(12,)`` at time ``t`` [s] (GIL released), warm-started
        from the previous solve. Ctrl-C is checked between SQP iterations.

        Arguments:
            state: the measured state. NaN or infinity is not an error: the result is a flagged
                fallback (status ``"non_finite_data"``).
            t: current time [s].
            reference: a :class:`Reference` or task name (sampled at ``t + T .. t + N T``), an
                ``(N, 3)`` array of positions or an ``(N, 12)`` array of states; default the
                constructor's ``reference``.

        Raises:
            ShapeError: a state or reference array of the wrong shape.
            NonFiniteError: a reference array with NaN or infinity.
            InvalidReferenceError: no reference given and none set at construction.
            StateError: another call on this object is running (see the class docs).
            KeyboardInterrupt: Ctrl-C during the solve (the controller keeps the last iterate
                as its plan and stays usable).
        """
    def solve_batch(
        self,
        states: _ArrayLike,
        t: float | _ArrayLike,
        reference: Reference | _TaskName | _ArrayLike | None = None,
    ) -> NmpcBatchResult:
        """Solve ``n`` independent OCPs in parallel on all cores (GIL released; Ctrl-C checked
        every 50 ms, raising ``KeyboardInterrupt``). Each item starts cold (no warm start, no
        disturbance estimate); this object's own state is untouched.

        Arguments:
            states: ``(n, 12)``.
            t: one time for all, or ``(n,)``.
            reference: a :class:`Reference` or task name, or ``(n, N, 3)`` / ``(n, N, 12)``.

        Raises:
            ShapeError: wrong shapes.
            NonFiniteError: NaN or infinity in ``t`` or a reference array.
            StateError: a solve on this object is running (see the class docs).
            KeyboardInterrupt: Ctrl-C during the batch.
        """
    def label_trajectory(
        self,
        states: _ArrayLike,
        t: _ArrayLike,
        reference: Reference | _TaskName | _ArrayLike | None = None,
    ) -> NmpcBatchResult:
        """Label the states ``(n, 12)`` of one trajectory at times ``t`` ``(n,)`` (a rollout, a
        stored episode), each solve warm-started from the previous state's solution shifted in
        time (GIL released; Ctrl-C checked every 50 ms). The labels are those of
        :meth:`solve_batch` to the solver's tolerance, not bit for bit: the disturbance estimate
        stays zero and the applied input is forgotten between states, as in a cold solve; only
        the initial guess carries over (``tests/test_label_trajectory.py``: first inputs within
        1e-4 relative at ``tol_kkt=1e-6``). A time that does not follow the previous one (back
        in time, or a horizon or more ahead) starts cold. This object's own state is untouched.

        Arguments and errors as :meth:`solve_batch`.
        """
    def label_trajectories(
        self,
        states: _ArrayLike,
        t: _ArrayLike,
        lengths: _ArrayLike,
        reference: Reference | _TaskName | _ArrayLike | None = None,
    ) -> NmpcBatchResult:
        """:meth:`label_trajectory` for consecutive trajectories of ``lengths`` rows each (summing
        to ``n``; zeros allowed), in parallel across trajectories on all cores. Equal, bit for
        bit, to labelling each trajectory alone.

        Raises:
            ShapeError: wrong shapes, or ``lengths`` not summing to ``n``.
            InvalidParameterError: a length that is not a non-negative integer.
            (and as :meth:`solve_batch`)
        """
    def reset(self) -> None:
        """Forget the warm start, the previous plan and the disturbance estimate."""
    def control(self, t: float, state: _ArrayLike, reference: Reference) -> _FloatArray:
        """The input ``(4,)`` for ``state`` at ``t`` (the policy interface of :func:`simulate`;
        Ctrl-C checked between SQP iterations, as :meth:`solve`)."""
    def __call__(self, t: float, state: _ArrayLike, reference: Reference) -> _FloatArray:
        """Same as :meth:`control`."""
    @property
    def name(self) -> _NmpcName:
        """``"nmpc-paper"``, ``"nmpc-tuned"``, ``"nmpc-paper-rti"``, ``"nmpc-tuned-rti"`` or
        ``"nmpc-custom"``."""
    @property
    def horizon(self) -> int:
        """Prediction horizon N."""
    @property
    def dt(self) -> float:
        """Sampling time T [s]."""
    @property
    def settings(self) -> dict[str, Any]:
        """Every setting (the preset with the overrides applied)."""
    @property
    def params(self) -> QuadParams:
        """The model parameters the controller assumes."""
    @property
    def disturbance_estimate(self) -> _FloatArray:
        """The wrench ``[F, tau]`` ``(6,)`` the prediction model uses."""
    @property
    def input_gains(self) -> _FloatArray:
        """The estimator's input-gain factors ``[k_T, k_x, k_y, k_z]`` ``(4,)`` (thrust over mass,
        moments over inertia, relative to the model; all 1 unless the estimator estimates them)."""
    @property
    def transient_weights_on(self) -> bool:
        """Whether the peak-aware transient weights (setting ``transient``) were on in the last
        solve."""
    @property
    def transient_deadline_stage(self) -> int | None:
        """First stage of the last solve's OCP weighed with the transient deadline's weights
        (``transient.deadline_q_diag``), or None: set for ``transient.hold`` s after a confirmed
        jump of the force estimate, while the deadline is inside the horizon."""
    @property
    def model_params(self) -> QuadParams:
        """The parameters the prediction model uses now: ``params`` with mass and inertias
        divided by the input-gain factors."""
    def set_disturbance_estimate(self, wrench: _ArrayLike) -> None:
        """Set the wrench ``(6,)`` the prediction model uses (overwritten by the estimator when
        offset-free tracking is on).

        Raises:
            ShapeError: not ``(6,)``.
            NonFiniteError: NaN or infinity.
        """
    def __reduce__(self) -> tuple[type[Nmpc], tuple[()], bytes]:
        """Pickle support: ``(Nmpc, (), state)``, the state being the configuration and the full
        solver state as bytes (used by ``copy.deepcopy`` too)."""
    def __setstate__(self, state: bytes) -> None:
        """Restore a state from :meth:`__reduce__`.

        Raises:
            InvalidParameterError: not a state saved by ``__reduce__``, or its settings are
                invalid.
        """

@final
class MlpPolicy:
    """The deterministic forward pass of a trained MLP policy, in Rust (no torch): optional
    ``VecNormalize`` statistics (``z = clip((o - mean) / sqrt(var + epsilon), -clip_obs,
    clip_obs)``, in float64), hidden layers ``h = act(W h + b)``, a linear output layer, and
    optional clipping to ``[low, high]`` — what SB3's ``predict(obs, deterministic=True)`` computes
    for an MLP ``ActorCriticPolicy`` (see ``quadnmpc.train.mlp_from_sb3``). Non-finite
    observations give non-finite actions.

    Args:
        weights: one ``(out, in)`` array per layer, the first taking the observation.
        biases: one ``(out,)`` array per layer.
        activation: ``"tanh"`` or ``"relu"`` (hidden layers only).
        obs_mean, obs_var: ``(obs_dim,)`` statistics, both or neither.
        epsilon, clip_obs: ``VecNormalize``'s.
        low, high: ``(action_dim,)`` action bounds, both or neither.

    Raises:
        ShapeError: layer sizes that do not chain, statistics or bounds of the wrong length.
        InvalidParameterError: non-finite weights, a negative variance, ``low > high``, an
            unknown activation, or only one of a pair given.
    """

    def __new__(
        cls,
        weights: Sequence[_ArrayLike],
        biases: Sequence[_ArrayLike],
        activation: Literal["tanh", "relu"] = "tanh",
        obs_mean: _ArrayLike | None = None,
        obs_var: _ArrayLike | None = None,
        epsilon: float = 1e-8,
        clip_obs: float = 10.0,
        low: _ArrayLike | None = None,
        high: _ArrayLike | None = None,
    ) -> MlpPolicy: ...
    @property
    def obs_dim(self) -> int:
        """Observation size."""
    @property
    def action_dim(self) -> int:
        """Action size."""
    def __call__(self, obs: _ArrayLike) -> npt.NDArray[np.float32]:
        """Float32 actions: ``(obs_dim,)`` → ``(action_dim,)``, ``(n, obs_dim)`` →
        ``(n, action_dim)`` (large batches on all cores, without the GIL).

        Raises:
            ShapeError: ``obs`` is not ``(obs_dim,)`` or ``(n, obs_dim)``.
        """

@final
class SimResult:
    """The recorded run of :func:`simulate` (``K`` control periods). Arrays are fresh copies."""

    @property
    def t(self) -> _FloatArray:
        """Sample times ``k dt`` [s], ``(K + 1,)``."""
    @property
    def states(self) -> _FloatArray:
        """States at the samples, ``(K + 1, 12)``."""
    @property
    def inputs(self) -> _FloatArray:
        """Inputs held over each period, ``(K, 4)``."""
    @property
    def reference(self) -> _FloatArray:
        """12-state reference at the samples (zero attitude), ``(K + 1, 12)``."""
    @property
    def wrench(self) -> _FloatArray:
        """External wrench held over each period, ``(K, 6)``."""
    @property
    def control_time(self) -> _FloatArray:
        """Wall time of each control call [s], ``(K,)``."""
    @property
    def position_errors(self) -> _FloatArray:
        """Position error [m] at each sample, ``(K + 1,)``."""
    def max_error_from(self, t0: float) -> float:
        """The largest position error [m] at the samples from ``t0`` [s] on (a grid time within
        1e-9 s counts): the one definition of "max error from t₀ on" (``metrics.rs``) that the
        leaderboard and the benchmarks use. NaN if the run ended before ``t0`` or one of those
        errors is NaN."""
    @property
    def info(self) -> dict[str, _FloatArray]:
        """Controller diagnostics per call: ``iterations``, ``qp_iterations``, ``fallback``,
        ``converged``, each ``(K,)``."""
    @property
    def controller(self) -> str:
        """Controller name."""
    @property
    def reference_name(self) -> str:
        """Reference name."""
    @property
    def diverged(self) -> bool:
        """True if the run stopped early because the state became non-finite."""
    @property
    def dt(self) -> float:
        """Control period [s]."""
    @property
    def duration(self) -> float:
        """Requested duration [s]."""
    def metrics(self, **settings: float | None) -> dict[str, Any]:
        """The run's metrics (definitions in ``quadnmpc_plant::metrics``).

        Arguments:
            **settings: overrides of ``threshold`` (0.05 m), ``recovery_threshold`` (0.03 m),
                ``transient_s`` (3.0 s), ``u_lo`` (0), ``u_hi`` (100), ``box_m`` (5.0 m),
                ``disturbance_onset``.

        Returns:
            ``max_error_after_settling_m``, ``settled``, ``settling_time_s`` (before the
            disturbance), ``rms_error_m``, ``max_error_m``, ``final_error_m``,
            ``final_settling_time_s``, ``settled_at_end``, ``max_error_after_final_settling_m``
            (the whole flight: settled from its last entry into the band on, or not at all),
            ``left_box_time_s`` (the first time the error reached ``box_m``, or the last sample
            of a diverged run), ``peak_error_after_disturbance_m``,
            ``recovery_time_s``, ``effort_mean_norm``, ``effort_frobenius``, ``effort_integral``,
            ``u_min``, ``u_max``, ``bound_violations``, ``steps``, ``diverged`` (absent values are
            None).

        Raises:
            InvalidParameterError: unknown or invalid setting.
        """
    def __len__(self) -> int: ...

def simulate(
    controller: Pid | Nmpc | _Policy,
    task: _TaskName | Reference,
    disturbance: Disturbance | None = None,
    duration: float = 30.0,
    dt: float = 0.1,
    initial_state: _ArrayLike | None = None,
    plant: Plant | None = None,
    metrics: dict[str, float | None] | None = None,
    measurement_noise: float | _ArrayLike | None = None,
    noise_seed: int = 0,
) -> SimResult:
    """Fly ``controller`` along ``task`` in closed loop (zero-order hold, GIL released for Rust
    controllers).

    Arguments:
        controller: a :class:`Pid`, an :class:`Nmpc`, or any callable
            ``policy(t, state (12,), reference) -> u (4,)`` (called with the GIL held; a
            ``reset()`` method, if present, is called first).
        task: ``"spiral"``, ``"figure8"``, ``"hover"`` or a :class:`Reference`.
        disturbance: external wrench schedule (default none).
        duration: simulated time [s] (default 30, the seed's).
        dt: control period [s] (default 0.1, the seed's).
        initial_state: ``(12,)`` (default zeros, the seed's).
        plant: the simulated plant (default ``Plant()``).
        metrics: metric settings (as :meth:`SimResult.metrics`).
        measurement_noise: σ of zero-mean Gaussian noise added at every period to the state the
            controller measures: one float for all 12 components or 12 floats, in each
            component's unit (m, rad, m/s, rad/s). The plant's true state (and ``states``) is
            unaffected. Default none.
        noise_seed: seed of the noise generator (same seed, same noise).

    Returns:
        the recorded :class:`SimResult`.

    Raises:
        InvalidReferenceError: unknown task name.
        InvalidParameterError: bad duration, dt or metric setting.
        ControllerError: the controller failed or is not a controller.
        NonFiniteError: the controller returned NaN or infinity.
        Exception: whatever a Python policy raised, unchanged.
    """

_F32Array: TypeAlias = npt.NDArray[np.float32]

@final
class BatchEnv:
    """``num_envs`` quadcopter tracking environments stepped together in Rust (the core of
    ``quadnmpc.envs.QuadEnv``, ``quadnmpc.vector.QuadVectorEnv`` and ``quadnmpc.sb3.QuadVecEnv``;
    see ``QuadEnv``'s docstring for the observation, action, reward and termination).

    Arguments:
        config: an ``EnvConfig`` as a mapping (missing keys take their defaults, see
            :data:`ENV_DEFAULTS`; ``quadnmpc.envs._config.build_config`` builds it from the env
            arguments). Crosses into Rust through serde.
        num_envs: number of environments, ``1 ..= MAX_ENVS``.

    Raises:
        InvalidParameterError: an invalid or unknown setting.
        OutOfMemoryError: the machine cannot hold the batch's buffers.

    Every returned array is fresh. Methods raise :class:`StateError` after :meth:`close`, and
    when another thread is inside a call on the same batch (a ``BatchEnv`` is not shared between
    threads: give each thread its own). ``pickle`` / ``copy.deepcopy`` copy the complete state
    (see :meth:`to_bytes`).
    """

    def __new__(cls, config: Mapping[str, Any] | None = None, num_envs: int = 1) -> BatchEnv: ...
    @property
    def num_envs(self) -> int:
        """Number of environments."""
    @property
    def obs_dim(self) -> int:
        """Length of one observation row, ``12 + 3 * lookahead``."""
    @property
    def hover_input(self) -> float:
        """Nominal hover input [rad^2/s^2] (action 0 in normalized mode)."""
    @property
    def input_bounds(self) -> tuple[float, float]:
        """The rotor inputs ``(lo, hi)`` [rad²/s²] the action map reaches: ``[u_min, u_max]``, or
        ``U_hover·(1 ± action_scale)`` within it in relative mode (the bounds the env's NMPC
        experts plan within)."""
    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
    def config(self) -> dict[str, Any]:
        """The configuration in force as a dict (defaults filled in)."""
    def seed(self, seeds: Sequence[int]) -> None:
        """Seed every env's generator (one ``u64`` per env); used by the next reset."""
    def seed_env(self, i: int, seed: int) -> None:
        """Seed env ``i``'s generator; used by its next reset."""
    def reset(self, mask: _ArrayLike | None = None) -> _F32Array:
        """Reset the envs where ``mask`` (bools, ``(n,)``) is true (all if None), continuing
        their generators.

        Returns:
            all observations ``(n, obs_dim)`` float32.
        """
    def reset1(self) -> tuple[_F32Array, dict[str, Any]]:
        """Reset a batch of one; returns ``(obs (obs_dim,), info)``."""
    def step(
        self, actions: _ArrayLike
    ) -> tuple[_F32Array, _FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
        """Step every env (GIL released from 8 envs; parallel from ``parallel_threshold``).

        Arguments:
            actions: ``(n, 4)`` float32 or float64 (integer and bool arrays are converted to
                float64, as lists are), any memory layout, strides or byte order (read by
                index); a nested list of numbers.

        Returns:
            ``(obs (n, obs_dim) float32, rewards (n,) float64, terminated (n,), truncated (n,))``.

        Raises:
            ShapeError: wrong shape, a ragged list or a non-float dtype.
            NonFiniteError: NaN or infinity. On any error no env changes.
            StateError: before the first reset.
        """
    def step1(self, action: _ArrayLike) -> tuple[_F32Array, float, bool, bool, dict[str, Any]]:
        """Step a batch of one with ``action`` ``(4,)``: Gymnasium's 5-tuple with Python
        ``float``/``bool`` and the info dict of :meth:`info`.

        Raises:
            ShapeError, NonFiniteError, StateError: as :meth:`step`.
        """
    def info(self, i: int, terminal: bool = False) -> dict[str, Any]:
        """The info dict of env ``i``: ``time``, ``step``, ``state``, ``reference``, ``u``,
        ``cost_position``, ``cost_attitude``, ``cost_input``, ``reward_position``,
        ``reward_attitude``, ``reward_input``, ``reward_termination`` (summing, in this order, to
        the reward) and ``done_reason``. ``terminal=True``: the env's terminal info of the last
        same-step autoreset.

        Raises:
            IndexOutOfRangeError: ``i >= num_envs``.
            StateError: ``terminal=True`` outside the same-step mode.
        """
    def infos(
        self,
        terminal: bool = False,
        mask: _ArrayLike | None = None,
        keys: Sequence[str] | None = None,
    ) -> dict[str, Any]:
        """The infos of every env as batched arrays with Gymnasium's ``_key`` masks, exactly as
        ``SyncVectorEnv`` assembles the single envs' infos (``time`` float64, ``step`` int64,
        ``done_reason`` object, ...). ``terminal=True``: the terminal infos; rows outside
        ``mask`` are zero (``None``) and masked out. ``keys``: build only these keys (and their
        masks; see ``INFO_KEYS``); ``None``: all.

        Raises:
            InvalidParameterError: an unknown key.
        """
    def info_snapshot(
        self,
        terminal: bool = False,
        mask: _ArrayLike | None = None,
        keys: Sequence[str] | None = None,
    ) -> InfoSnapshot:
        """The infos of every env copied for building later, key by key (an ``InfoSnapshot``;
        arguments as :meth:`infos`).

        Raises:
            InvalidParameterError: an unknown key.
        """
    def info_list(self, terminal: bool = False) -> list[dict[str, Any]]:
        """The infos of every env as a list of per-env dicts (as :meth:`info`)."""
    def observations(self) -> _F32Array:
        """Observations ``(n, obs_dim)``."""
    def final_observations(self) -> _F32Array:
        """Terminal observations ``(n, obs_dim)`` of the last same-step autoreset (stale rows
        for envs that did not end).

        Raises:
            StateError: outside the same-step mode.
        """
    def final_states(self) -> _FloatArray:
        """Terminal states ``(n, 12)`` of the last same-step autoreset."""
    def states(self) -> _FloatArray:
        """States ``(n, 12)``."""
    def rewards(self) -> _FloatArray:
        """Rewards ``(n,)`` of the last step."""
    def reward_terms(self) -> _FloatArray:
        """Signed, scaled reward terms ``(n, 4)``: position, attitude, input, termination."""
    def terminated(self) -> npt.NDArray[np.bool_]:
        """Terminated flags ``(n,)`` of the last step."""
    def truncated(self) -> npt.NDArray[np.bool_]:
        """Truncated flags ``(n,)`` of the last step."""
    def times(self) -> _FloatArray:
        """Episode times ``(n,)`` [s]."""
    def step_counts(self) -> npt.NDArray[np.uint32]:
        """Steps in the current episode ``(n,)``."""
    def costs(self) -> _FloatArray:
        """Cost columns ``(n, 5)`` of the last step: the unscaled position, attitude and input
        costs, the safety cost (1 if the step ended in collision, else 0) and the clearance to
        the nearest obstacle surface [m] (+inf without obstacles)."""
    def inputs(self) -> _FloatArray:
        """Applied rotor inputs ``(n, 4)`` [rad^2/s^2] of the last step."""
    def reference_states(self) -> _FloatArray:
        """12-state references ``(n, 12)`` at each env's current time."""
    def reference_positions(self, i: int, times: Sequence[float]) -> _FloatArray:
        """Reference positions ``(m, 3)`` of env ``i`` at episode times ``times`` [s]."""
    def scene(self, i: int) -> Scene | None:
        """The obstacles of env ``i``'s episode (None without ``obstacles``).

        Raises:
            IndexOutOfRangeError: ``i >= num_envs``.
        """
    def episode_reference(self, i: int) -> Reference:
        """The reference env ``i``'s episode flies (in reference time ``phase(i) + t``): the task's,
        or the one a ``"track"`` task drew at the env's last reset.

        Raises:
            IndexOutOfRangeError: ``i >= num_envs``.
        """
    def done_reasons(self) -> list[_DoneReason]:
        """Why each env's episode ended in its last step (``"none"`` while it goes on)."""
    def params(self, i: int) -> dict[str, float]:
        """Parameters of env ``i``'s episode (after domain randomisation) as a dict."""
    def phase(self, i: int) -> float:
        """Trajectory phase of env ``i`` [s]."""
    def disturbance_forces(self) -> _FloatArray:
        """External forces ``(n, 3)`` [N] acting during each env's next step."""
    def set_state(self, i: int, state: _ArrayLike) -> None:
        """Overwrite env ``i``'s state (12 finite floats) and recompute its observation.

        Raises:
            ShapeError, NonFiniteError: a bad state.
            InvalidParameterError: a state whose observation does not fit in float32.
        """
    def set_autoreset(self, mode: _AutoresetName) -> None:
        """Change the autoreset mode (pending next-step resets are dropped)."""
    def set_max_episode_steps(self, steps: int | None) -> None:
        """Change the episode length (``None``: no limit); applies to the running episodes."""
    def action_to_input(self, action: _ArrayLike) -> list[float]:
        """Rotor inputs [rad^2/s^2] of one action (clipped as in :meth:`step`)."""
    def input_to_action(self, u: _ArrayLike) -> list[float]:
        """The action that maps onto rotor inputs ``u`` (clipped to the bounds)."""
    def expert_actions(self, kind: _ExpertName = "tuned") -> _F32Array:
        """Actions ``(n, 4)`` of the expert ``kind`` (``"tuned"``, the default, / ``"paper"``
        NMPC, ``"tuned-steady"``: the tuned NMPC without its transient weights, so its action
        holds no timer since the last force step, or ``"pid"``) for every env's current state,
        solved in parallel with the GIL released; from 32 envs Ctrl-C is checked every 50 ms
        (``KeyboardInterrupt``; the interrupted kind's controllers start afresh at the next
        call). Each call advances the kind's controllers (an NMPC is warm-started from its
        previous answer): asked twice at the same state, an NMPC expert's second answer comes
        from its first's warm start and may differ from it.
        With the suffix ``-privileged`` (``"tuned-privileged"`` …) each env's controller uses
        that env's true, domain-randomised parameters (rebuilt at every episode start) instead
        of the nominal ones: a privileged expert for imitation under domain randomisation.

        Raises:
            InvalidParameterError: unknown ``kind``.
            StateError: before the first reset.
        """
    def expert_inputs(self, kind: _ExpertName = "tuned") -> _FloatArray:
        """Rotor inputs ``(n, 4)`` of the last :meth:`expert_actions` call of ``kind``.

        Raises:
            StateError: ``kind`` has not been queried yet.
        """
    def expert_solve_times(self, kind: _ExpertName = "tuned") -> _FloatArray:
        """Wall time [s] of each env's NMPC solve in the last :meth:`expert_actions` call of
        ``kind`` ``(n,)`` (NaN for the PID).

        Raises:
            StateError: ``kind`` has not been queried yet.
        """
    def close(self) -> None:
        """Release the batch."""
    def to_bytes(self) -> bytes:
        """The complete state (configuration, buffers, generators, schedules, experts with their
        warm starts): :meth:`from_bytes` rebuilds a batch that steps exactly as this one."""
    @staticmethod
    def from_bytes(data: bytes) -> BatchEnv:
        """Rebuild a batch from :meth:`to_bytes`.

        Raises:
            InvalidParameterError: bytes that are not a consistent snapshot of this version.
        """
    def __reduce__(self) -> tuple[Any, tuple[bytes]]: ...

_ShmStep: TypeAlias = tuple[_F32Array, _FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]

@final
class InfoSnapshot:
    """One step's info, copied out of a batch's buffers: each key's batched array (and its
    ``_key`` mask) is built from the copy when asked for, equal to what ``BatchEnv.infos``
    builds at once. What ``quadnmpc.vector``'s lazy info dicts read; a copy costs a few percent
    of building every key."""

    @property
    def keys(self) -> tuple[str, ...]:
        """The keys it holds, in ``BatchEnv.infos``' order (without their ``_key`` masks)."""
    @property
    def num_envs(self) -> int:
        """Number of rows (envs)."""
    def value(self, key: str) -> Any:
        """The batched array of ``key`` (fresh on every call).

        Raises:
            InvalidParameterError: an unknown key, or one it does not hold.
        """
    def mask(self) -> npt.NDArray[np.bool_]:
        """The ``_key`` mask: the rows it covers (a fresh bool array)."""

@final
class ShmReply:
    """A response of the server held in shared memory: the ``.base`` of the read-only views
    that :class:`ShmBatchEnv` returns. It keeps its sample mapped and unchanged for as long as
    it lives, and counts against the client's :data:`SHM_MAX_LIVE` responses. Not constructible
    from Python."""

    @property
    def nbytes(self) -> int:
        """Size of the payload [bytes]."""

@final
class ShmBatchEnv:
    """``num_envs`` environments stepped by a :func:`serve` process (``quadnmpc serve``), with
    the methods of :class:`BatchEnv` (the core of ``quadnmpc.shm.ShmVectorEnv`` and
    ``ShmVecEnv``). Same configuration, seeds and actions give the same observations, rewards,
    flags and infos as :class:`BatchEnv`, bit for bit.

    Arguments:
        config: an ``EnvConfig`` as a mapping (as for :class:`BatchEnv`); validated here, then
            sent to the server.
        num_envs: number of environments, ``1 ..= MAX_ENVS`` (and within the server's
            ``max_envs_per_session``).
        server: name of the server to connect to (``"default"``: a plain ``quadnmpc serve``).
        timeout: seconds to wait for each response, in ``(0, 86400]``.
        copy: return private arrays instead of shared-memory views (see below).

    Raises:
        InvalidParameterError: an invalid or unknown setting, ``num_envs`` or ``timeout`` out of
            range.
        ServerError: no server of that name runs for this user, or it did not answer in time.
        ServerLimitError: the server's limits of clients, sessions or envs would be exceeded.

    **Zero copy.** The arrays that :meth:`reset`, :meth:`step`, :meth:`recv` and
    :meth:`observations` return are read-only NumPy views of the response in shared memory
    (``flags.writeable`` and ``flags.owndata`` false; ``.base`` is the :class:`ShmReply`). A view
    keeps its response alive for as long as it exists, so reading the previous step's arrays
    after the next step is safe; but a client holds at most :data:`SHM_MAX_LIVE` responses at
    once, and beyond that a request raises :class:`ServerLimitError`. Copy what you store
    (``np.array(obs)``), or pass ``copy=True``: then every array is a private copy. Every other
    returned array is fresh.

    **Round trips.** :meth:`reset`, :meth:`step` (:meth:`send` + :meth:`recv`), :meth:`params`,
    :meth:`phase`, :meth:`disturbance_forces`, the setters, :meth:`expert_actions`,
    :meth:`expert_inputs` and :meth:`close` ask the server; the other accessors read the latest
    response, and :meth:`config`, :meth:`action_to_input`, :meth:`input_to_action` and
    :attr:`hover_input` are answered locally. A request may raise :class:`ServerError` (timeout,
    the server died) besides the errors of the matching :class:`BatchEnv` method.

    Methods that reach the envs raise :class:`StateError` after :meth:`close`; requests raise
    it between :meth:`send` and :meth:`recv`; every method raises it when another thread is
    inside a call on the same object (an ``ShmBatchEnv`` is not shared between threads).
    Dropping the object closes its session; the server also frees the sessions of a client
    process that dies. Not picklable.
    """

    def __new__(
        cls,
        config: Mapping[str, Any] | None = None,
        num_envs: int = 1,
        *,
        server: str = "default",
        timeout: float = 5.0,
        copy: bool = False,
    ) -> ShmBatchEnv: ...
    @property
    def num_envs(self) -> int:
        """Number of environments."""
    @property
    def obs_dim(self) -> int:
        """Length of one observation row, ``12 + 3 * lookahead``."""
    @property
    def hover_input(self) -> float:
        """Nominal hover input [rad^2/s^2] (action 0 in normalized mode)."""
    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
    @property
    def session(self) -> int:
        """The id of this batch's session on the server."""
    @property
    def server(self) -> str:
        """The server's name."""
    @property
    def timeout(self) -> float:
        """Seconds to wait for each response; settable, in ``(0, 86400]``
        (:class:`InvalidParameterError` otherwise)."""
    @timeout.setter
    def timeout(self, seconds: float) -> None: ...
    @property
    def copy(self) -> bool:
        """True if returned arrays are private copies, False if they are read-only views of
        shared memory."""
    def config(self) -> dict[str, Any]:
        """The configuration in force as a dict (defaults filled in)."""
    def seed(self, seeds: Sequence[int]) -> None:
        """Seed every env's generator (one ``u64`` per env); sent with the next :meth:`reset`.

        Raises:
            ShapeError: not one seed per env.
        """
    def seed_env(self, i: int, seed: int) -> None:
        """Seed env ``i``'s generator; sent with its next :meth:`reset` (no round trip).

        Raises:
            IndexOutOfRangeError: ``i >= num_envs``.
        """
    def reset(self, mask: _ArrayLike | None = None) -> _F32Array:
        """Reset the envs where ``mask`` (bools, ``(n,)``) is true (all if None), continuing
        their generators (as :meth:`BatchEnv.reset`).

        Returns:
            all observations ``(n, obs_dim)`` float32: a read-only view unless ``copy=True``.
        """
    def step(self, actions: _ArrayLike) -> _ShmStep:
        """Step every env: :meth:`send` then :meth:`recv`.

        Arguments:
            actions: ``(n, 4)`` float32 or float64 (integer and bool arrays are converted to
                float64, as lists are), any memory layout, strides or byte order; a nested list
                of numbers (checked here, before anything is sent).

        Returns:
            ``(obs (n, obs_dim) float32, rewards (n,) float64, terminated (n,), truncated (n,))``:
            read-only views unless ``copy=True``.

        Raises:
            ShapeError: wrong shape, a ragged list or a non-float dtype.
            NonFiniteError: NaN or infinity. On any error no env changes.
            StateError: before the first reset, or a step sent and not received.
            ServerLimitError: :data:`SHM_MAX_LIVE` responses are still alive.
            ServerError: no answer within :attr:`timeout`, or the server is gone.
        """
    def send(self, actions: _ArrayLike, expert: _ExpertName | None = None) -> None:
        """Send a step with ``actions`` and return at once; :meth:`recv` waits for its result
        (so the caller can work while the server steps).

        Arguments:
            actions: as for :meth:`step` (checked here, before anything is sent).
            expert: ``"paper"``, ``"tuned"`` or ``"pid"``: the response also carries that
                expert's actions for the new states, and :meth:`expert_actions` of the same
                ``kind`` then answers without a round trip.

        Raises:
            ShapeError, NonFiniteError: a bad action (nothing is sent).
            InvalidParameterError: unknown ``expert``.
            StateError: before the first reset, or a step already sent and not received.
            ServerLimitError: :data:`SHM_MAX_LIVE` responses are still alive.
            ServerError: the server is gone.
        """
    def recv(self) -> _ShmStep:
        """Wait for the step sent by :meth:`send`.

        Returns:
            what :meth:`step` returns.

        Raises:
            StateError: no step was sent.
            ServerError: no answer within :attr:`timeout`, or the server is gone.
            ControllerError: the expert requested by :meth:`send` failed.
        """
    def info(self, i: int, terminal: bool = False) -> dict[str, Any]:
        """The info dict of env ``i`` (as :meth:`BatchEnv.info`), from the latest response.

        Raises:
            IndexOutOfRangeError: ``i >= num_envs``.
            StateError: ``terminal=True`` outside the same-step mode.
        """
    def infos(
        self,
        terminal: bool = False,
        mask: _ArrayLike | None = None,
        keys: Sequence[str] | None = None,
    ) -> dict[str, Any]:
        """The infos of every env as batched arrays with Gymnasium's ``_key`` masks (as
        :meth:`BatchEnv.infos`, ``keys`` too).

        Raises:
            InvalidParameterError: an unknown key.
        """
    def info_snapshot(
        self,
        terminal: bool = False,
        mask: _ArrayLike | None = None,
        keys: Sequence[str] | None = None,
    ) -> InfoSnapshot:
        """The infos of every env copied for building later, key by key (as
        :meth:`BatchEnv.info_snapshot`).

        Raises:
            InvalidParameterError: an unknown key.
        """
    def info_list(self, terminal: bool = False) -> list[dict[str, Any]]:
        """The infos of every env as a list of per-env dicts (as :meth:`info`)."""
    def observations(self) -> _F32Array:
        """Observations ``(n, obs_dim)``: a read-only view unless ``copy=True``."""
    def final_observations(self) -> _F32Array:
        """Terminal observations ``(n, obs_dim)`` of the last same-step autoreset (stale rows
        for envs that did not end).

        Raises:
            StateError: outside the same-step mode.
        """
    def final_states(self) -> _FloatArray:
        """Terminal states ``(n, 12)`` of the last same-step autoreset."""
    def states(self) -> _FloatArray:
        """States ``(n, 12)``."""
    def rewards(self) -> _FloatArray:
        """Rewards ``(n,)`` of the last step."""
    def reward_terms(self) -> _FloatArray:
        """Signed, scaled reward terms ``(n, 4)``: position, attitude, input, termination."""
    def terminated(self) -> npt.NDArray[np.bool_]:
        """Terminated flags ``(n,)`` of the last step."""
    def truncated(self) -> npt.NDArray[np.bool_]:
        """Truncated flags ``(n,)`` of the last step."""
    def times(self) -> _FloatArray:
        """Episode times ``(n,)`` [s]."""
    def step_counts(self) -> npt.NDArray[np.uint32]:
        """Steps in the current episode ``(n,)``."""
    def costs(self) -> _FloatArray:
        """Cost columns ``(n, 5)`` of the last step: the unscaled position, attitude and input
        costs, the safety cost (1 if the step ended in collision, else 0) and the clearance to
        the nearest obstacle surface [m] (+inf without obstacles)."""
    def inputs(self) -> _FloatArray:
        """Applied rotor inputs ``(n, 4)`` [rad^2/s^2] of the last step."""
    def reference_states(self) -> _FloatArray:
        """12-state references ``(n, 12)`` at each env's current time."""
    def done_reasons(self) -> list[_DoneReason]:
        """Why each env's episode ended in its last step (``"none"`` while it goes on)."""
    def params(self, i: int) -> dict[str, float]:
        """Parameters of env ``i``'s episode (after domain randomisation) as a dict."""
    def phase(self, i: int) -> float:
        """Trajectory phase of env ``i`` [s]."""
    def disturbance_forces(self) -> _FloatArray:
        """External forces ``(n, 3)`` [N] acting during each env's next step."""
    def set_state(self, i: int, state: _ArrayLike) -> None:
        """Overwrite env ``i``'s state (12 finite floats) and recompute its observation.

        Raises:
            ShapeError, NonFiniteError: a bad state.
            InvalidParameterError: a state whose observation does not fit in float32.
        """
    def set_autoreset(self, mode: _AutoresetName) -> None:
        """Change the autoreset mode (pending next-step resets are dropped)."""
    def set_max_episode_steps(self, steps: int | None) -> None:
        """Change the episode length (``None``: no limit); applies to the running episodes."""
    def action_to_input(self, action: _ArrayLike) -> list[float]:
        """Rotor inputs [rad^2/s^2] of one action (as :meth:`BatchEnv.action_to_input`)."""
    def input_to_action(self, u: _ArrayLike) -> list[float]:
        """The action that maps onto rotor inputs ``u`` (as :meth:`BatchEnv.input_to_action`)."""
    def expert_actions(self, kind: _ExpertName = "tuned") -> _F32Array:
        """Actions ``(n, 4)`` of the expert ``kind`` (default ``"tuned"``) for every env's
        current state, solved on the server; taken from the latest response without a round
        trip if its step was sent with ``expert=kind`` (see :meth:`send`).

        Raises:
            InvalidParameterError: unknown ``kind``.
            StateError: before the first reset.
        """
    def expert_inputs(self, kind: _ExpertName = "tuned") -> _FloatArray:
        """Rotor inputs ``(n, 4)`` of the last :meth:`expert_actions` call of ``kind`` (or of the
        last step sent with ``expert=kind``), as :meth:`BatchEnv.expert_inputs`: read from the
        server's expert without a new solve (one round trip).

        Raises:
            InvalidParameterError: unknown ``kind``.
            StateError: ``kind`` has not been queried yet.
        """
    def close(self) -> None:
        """Close the session on the server (idempotent; a server that is gone is not an
        error)."""

@final
class ShmExpert:
    """NMPC labels solved on the cores of a :func:`serve` process (the core of
    ``quadnmpc.shm.ExpertClient``).

    Arguments:
        server: name of the server to connect to (``"default"``: a plain ``quadnmpc serve``).
        timeout: seconds to wait for each response, in ``(0, 86400]``.

    Raises:
        InvalidParameterError: ``timeout`` out of range.
        ServerError: no server of that name runs for this user, or it did not answer in time.
        ServerLimitError: the server's limit of clients would be exceeded.

    Methods raise :class:`StateError` when another thread is inside a call on the same object.
    """

    def __new__(cls, *, server: str = "default", timeout: float = 30.0) -> ShmExpert: ...
    def server_info(self) -> dict[str, Any]:
        """A fresh ping of the server's step service: ``protocol``, ``version``, ``name``,
        ``limits``, ``node``, ``pid``, ``max_active_requests`` and its current load,
        ``sessions`` (open sessions and streams) and ``envs`` (their envs)."""
    def label(
        self,
        states: _ArrayLike,
        times: _ArrayLike,
        nmpc: Nmpc,
        reference: _TaskName | str | _ArrayLike | None = None,
    ) -> tuple[
        _FloatArray,
        list[_NmpcStatus],
        npt.NDArray[np.bool_],
        _FloatArray,
        npt.NDArray[np.int64],
    ]:
        """Solve ``n`` independent OCPs on the server with the settings and model of ``nmpc``,
        each from a cold start: bit for bit what ``nmpc.solve_batch(states, times, reference)``
        returns (``nmpc``'s own state is neither used nor changed).

        Arguments:
            states: ``(n, 12)``.
            times: ``(n,)`` [s].
            reference: a task name (``None``: ``"figure8"``, not ``nmpc``'s default reference),
                or windows ``(n, N, 3)`` of positions / ``(n, N, 12)`` of states.

        Returns:
            ``(u (n, 4), status (list of n), fallback (n,) bool, cost (n,) float64,
            iterations (n,) int64)``, as the fields of :class:`NmpcBatchResult`.

        Raises:
            ShapeError: wrong shapes.
            NonFiniteError: NaN or infinity in an array.
            InvalidReferenceError: unknown task name (as ``solve_batch``).
            ServerLimitError: more items (``max_label_items``) or bytes than the server takes.
            ServerError: no answer within the timeout, or the server is gone.
        """

@final
class ShmStream:
    """A rollout stream of a :func:`serve` process (the core of
    ``quadnmpc.shm.RolloutStream``): the server flies ``num_envs`` envs closed loop with the
    expert ``expert`` and publishes ``chunk_steps`` steps of every env at a time; :meth:`next`
    reads them chunk by chunk.

    Arguments:
        config: an ``EnvConfig`` as a mapping (as for :class:`BatchEnv`; the autoreset mode is
            forced to ``"same_step"``); validated here, then sent to the server.
        num_envs: number of environments, >= 1 (and within the server's limits).
        expert: ``"paper"``, ``"tuned"`` or ``"pid"``.
        chunk_steps: steps per chunk, ``1 ..= 65536``.
        noise: std of the Gaussian noise added to the expert's action (action units, clipped
            to the action space; DART-style), finite and >= 0.
        seed: env ``i`` is seeded with ``seed + i``; the noise generator with ``seed``.
        max_chunks: the stream stops after this many chunks (``None``: when closed).
        server: name of the server to connect to (``"default"``: a plain ``quadnmpc serve``).
        timeout: seconds to wait for each response and chunk, in ``(0, 86400]``.
        copy: return private arrays instead of shared-memory views.

    Raises:
        InvalidParameterError: an invalid or unknown setting, ``expert``, ``num_envs``,
            ``chunk_steps``, ``noise`` or ``timeout``.
        ServerError: no server of that name runs for this user, or it did not answer in time.
        ServerLimitError: the server's limits of clients, sessions, envs or payload bytes (a
            chunk) would be exceeded.

    The arrays of a chunk are read-only views of shared memory (their ``.base`` is a
    :class:`ShmReply`) unless ``copy=True``; a reader holds at most 4 chunks at once. Dropping
    the object stops a stream it opened (the server frees the streams of a client that is
    gone). Methods raise :class:`StateError` when another thread is inside a call on the same
    object. Not picklable.
    """

    def __new__(
        cls,
        config: Mapping[str, Any] | None = None,
        num_envs: int = 1,
        *,
        expert: _ExpertName = "tuned",
        chunk_steps: int = 64,
        noise: float = 0.0,
        seed: int = 0,
        max_chunks: int | None = None,
        server: str = "default",
        timeout: float = 30.0,
        copy: bool = False,
    ) -> ShmStream: ...
    @staticmethod
    def attach(
        stream: int, *, server: str = "default", timeout: float = 30.0, copy: bool = False
    ) -> ShmStream:
        """Subscribe to the stream of id ``stream`` that another client opened (its chunks from
        now on); :meth:`close` then only unsubscribes.

        Raises:
            InvalidParameterError: ``timeout`` out of range.
            ServerError: no server of that name, or no stream of that id on it.
            ServerLimitError: the stream has its maximum of subscribers (8), or the server its
                maximum of clients.
        """
    @property
    def stream(self) -> int:
        """The stream's id on the server (what :meth:`attach` takes).

        Raises:
            StateError: after :meth:`close`.
        """
    @property
    def finished(self) -> bool:
        """True once the last chunk (of ``max_chunks``) was read, or after :meth:`close`."""
    def next(self) -> dict[str, Any] | None:
        """The next chunk (waiting at most the timeout), or ``None`` after the last one.

        Returns:
            a dict of ``[T, n, ...]`` arrays (``T = chunk_steps``): ``obs`` (float32, before
            the action), ``next_obs`` (float32, after it; the terminal observation where an
            episode ended), ``action`` (float32, applied), ``expert_action`` (float32),
            ``reward`` (float64), ``terminated``, ``truncated`` (bool), ``state`` (float64
            ``[T, n, 12]``) and ``time`` (float64 [s]; true state and episode time before the
            action), ``episode`` (uint32, per-env episode index), and ``chunk``: the chunk's
            index from 0 (a gap means a chunk this reader missed).

        Raises:
            StateError: after :meth:`close`.
            ServerLimitError: 4 chunks of this reader are still alive.
            ServerError: no chunk within the timeout, or the server is gone.
        """
    def close(self) -> None:
        """Stop the stream (if this client opened it) and unsubscribe; idempotent."""

def serve(
    name: str = "default",
    threads: int = 0,
    *,
    max_clients: int | None = None,
    max_envs_per_session: int | None = None,
    max_total_envs: int | None = None,
    max_payload_bytes: int | None = None,
    spin_us: int | None = None,
    ready: Callable[[], object] | None = None,
) -> None:
    """Run a shared-memory server of envs and NMPC labels (what ``quadnmpc serve`` runs) until
    the process gets SIGINT or SIGTERM, with the GIL released; then return after a clean
    shutdown that removes its shared memory.

    Arguments:
        name: server name, 1-64 of letters, digits, ``-``, ``_``, ``.`` (unique per user).
        threads: label threads (0: every core).
        max_clients: client processes at once (default 16), >= 1.
        max_envs_per_session: envs of one :class:`ShmBatchEnv` (default 65536).
        max_total_envs: envs of all sessions together (default 262144).
        max_payload_bytes: largest request or response payload (default 256 MiB).
        spin_us: how long a service polls after a request before it blocks, in µs (default
            400, at most 100000).
        ready: called (with the GIL, its result and exceptions ignored) once the server serves.

    Raises:
        InvalidParameterError: a bad name or setting.
        ServerError: a server of that name is already running for this user, or iceoryx2
            failed.
    """

def cleanup() -> tuple[int, int]:
    """Remove the shared memory and service files that killed iceoryx2 processes (servers and
    clients) of this user left behind (``quadnmpc serve --cleanup``).

    Returns:
        ``(cleaned, failed)`` node counts.
    """

def _shm_request(
    server: str, payload: bytes, label: bool = False, timeout: float = 5.0
) -> tuple[int, bytes]:
    """Send ``payload`` to the server ``server`` exactly as given (no request header is filled
    in) and wait for its response: for tests of malformed requests.

    Arguments:
        label: send to the label service (:class:`ShmExpert`'s) instead of the step service.
        timeout: seconds to wait for the response, in ``(0, 86400]``.

    Returns:
        ``(status, body)``: ``0`` and the response body, or the protocol's status code of a
        refused request (``1`` bad request, ``2`` unknown session, ``3`` invalid parameter,
        ...) and the server's message.

    Raises:
        InvalidParameterError: ``timeout`` out of range.
        ServerError: no server of that name, no answer within the timeout, or a response
            that is not valid.
    """

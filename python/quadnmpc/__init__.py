"""quadnmpc: the seed paper's quadcopter simulator and nonlinear MPC, in Rust, from Python.

State order everywhere: ``X = [x, y, z, phi, theta, psi, x_dot, y_dot, z_dot, phi_dot,
theta_dot, psi_dot]`` (inertial frame, z up, Z-Y-X Euler angles); input ``U = [w1^2, w2^2, w3^2,
w4^2]`` (squared rotor speeds). See ``quadnmpc._core`` (and its stub ``_core.pyi``) for every
function's arguments, returns and errors.
"""

from quadnmpc._core import (
    ControllerError,
    Disturbance,
    IndexOutOfRangeError,
    InvalidParameterError,
    InvalidReferenceError,
    MlpPolicy,
    Nmpc,
    NmpcBatchResult,
    NmpcResult,
    NonFiniteError,
    OutOfMemoryError,
    Pid,
    Plant,
    QuadnmpcError,
    QuadParams,
    Reference,
    Scene,
    ServerError,
    ServerLimitError,
    ShapeError,
    SimResult,
    StateError,
    __version__,
    dynamics,
    dynamics_jacobians,
    simulate,
    step_jacobians,
)
from quadnmpc.envs import QuadEnv, register_envs

register_envs()

__all__ = [
    "ControllerError",
    "Disturbance",
    "InvalidParameterError",
    "InvalidReferenceError",
    "IndexOutOfRangeError",
    "MlpPolicy",
    "Nmpc",
    "NmpcBatchResult",
    "NmpcResult",
    "NonFiniteError",
    "OutOfMemoryError",
    "Pid",
    "Plant",
    "QuadEnv",
    "QuadParams",
    "QuadnmpcError",
    "Reference",
    "Scene",
    "ServerError",
    "ServerLimitError",
    "ShapeError",
    "SimResult",
    "StateError",
    "__version__",
    "dynamics",
    "dynamics_jacobians",
    "register_envs",
    "simulate",
    "step_jacobians",
]

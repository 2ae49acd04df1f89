"""The NMPC expert and the PID baseline as policies with Stable-Baselines3's ``predict`` interface.

Both are usable wherever an SB3 model is (``evaluate_policy``, rollout loops, DAgger): ::

    env = gym.make("quadnmpc/Figure8-v0")
    policy = NmpcPolicy(env)  # the tuned preset; or NmpcPolicy(env, preset="paper"), PidPolicy(env)
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs)

**How they see the vehicle.** A controller needs the true 12-state and the reference time, which
the observation does not fully carry (e.g. the trajectory phase). So a policy is bound to an
environment at construction and, on every ``predict``, reads the current state of that
environment's Rust batch (``BatchEnv.expert_actions``): the observation argument is used only for
its batch shape. Bind the policy to the environment you step: a :class:`~quadnmpc.envs.QuadEnv`
(wrapped or not), a :class:`~quadnmpc.vector.QuadVectorEnv`, a :class:`~quadnmpc.sb3.QuadVecEnv`
(also under ``VecNormalize`` / ``VecMonitor``) or an SB3 ``DummyVecEnv`` of ``QuadEnv``s.

The controllers run in Rust, one per sub-env, with the env's nominal parameters, ``dt`` and input
bounds; they keep their warm start (and the tuned preset's disturbance estimate) within an
episode and reset on the env's reset. The returned action is the controller's input ``U`` mapped
into the env's action space (the inverse of the env's piecewise-linear map; ``U`` itself in raw
mode), so ``env.step(action)`` applies exactly ``U``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadnmpc._core import InvalidParameterError, ShapeError

__all__ = ["ExpertPolicy", "NmpcPolicy", "PidPolicy", "find_cores"]


def find_cores(env: Any) -> list[Any]:
    """The Rust batches behind ``env``, in sub-env order (one for a vector env, one per
    ``QuadEnv`` of a ``DummyVecEnv``).

    Raises:
        TypeError: if no quadnmpc environment is found.
    """
    from quadnmpc.envs.quad_env import QuadEnv
    from quadnmpc.vector import QuadVectorEnv

    seen: set[int] = set()
    node = env
    while node is not None and id(node) not in seen:
        seen.add(id(node))
        if isinstance(node, QuadEnv | QuadVectorEnv):
            return [node.core]
        if type(node).__name__ == "QuadVecEnv" and hasattr(node, "core"):
            return [node.core]
        unwrapped = getattr(node, "unwrapped", None)
        if isinstance(unwrapped, QuadEnv | QuadVectorEnv):
            return [unwrapped.core]
        envs = getattr(node, "envs", None)  # SB3 DummyVecEnv
        if isinstance(envs, list) and envs:
            cores = []
            for sub in envs:
                cores.extend(find_cores(sub))
            return cores
        node = getattr(node, "venv", None) or getattr(node, "env", None)
    raise InvalidParameterError(
        f"{type(env).__name__} is not (a wrapper of) a quadnmpc environment; pass the QuadEnv, "
        "QuadVectorEnv, QuadVecEnv or DummyVecEnv of QuadEnvs that you step"
    )


class ExpertPolicy:
    """A controller of ``quadnmpc._core.BatchEnv.expert_actions`` as an SB3-style policy.

    Args:
        env: the environment this policy flies (see the module docstring).
        kind: ``"paper"`` / ``"tuned"`` (NMPC presets) or ``"pid"``.
    """

    def __init__(self, env: Any, kind: str) -> None:
        self.env = env
        self.kind = kind
        self._cores = find_cores(env)
        self.observation_space = getattr(env, "single_observation_space", None) or getattr(
            env, "observation_space", None
        )
        self.action_space = getattr(env, "single_action_space", None) or getattr(
            env, "action_space", None
        )

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The controller's action for the bound env's current state(s).

        Args:
            observation: the current observation ``(obs_dim,)`` or batch ``(n, obs_dim)``; only
                its shape is used.
            state: returned unchanged (the controllers keep their memory in Rust).
            episode_start: ignored (the controllers reset with their env).
            deterministic: ignored (the controllers are deterministic).

        Returns:
            ``(action, state)``: ``(4,)`` for a single observation, ``(n, 4)`` for a batch,
            float32.
        """
        actions = np.concatenate([core.expert_actions(self.kind) for core in self._cores])
        obs = np.asarray(observation)
        if obs.ndim == 1:
            if len(actions) != 1:
                raise ShapeError(
                    f"single observation given but the bound env has {len(actions)} sub-envs"
                )
            return actions[0], state
        if obs.shape[0] != len(actions):
            raise ShapeError(
                f"batch of {obs.shape[0]} observations but the bound env has {len(actions)} "
                "sub-envs"
            )
        return actions, state

    def __call__(self, observation: Any) -> np.ndarray:
        return self.predict(observation)[0]

    def __repr__(self) -> str:
        n = sum(core.num_envs for core in self._cores)
        return f"{type(self).__name__}(kind={self.kind!r}, num_envs={n})"


class NmpcPolicy(ExpertPolicy):
    """The project's NMPC (``preset="tuned"``, the default: the tuned preset; ``"paper"``: the
    seed's OCP)."""

    def __init__(self, env: Any, preset: str = "tuned") -> None:
        if preset not in ("paper", "tuned"):
            raise InvalidParameterError(f"preset must be 'paper' or 'tuned', got {preset!r}")
        super().__init__(env, preset)
        self.preset = preset


class PidPolicy(ExpertPolicy):
    """The plant crate's cascaded PID baseline (default gains)."""

    def __init__(self, env: Any) -> None:
        super().__init__(env, "pid")

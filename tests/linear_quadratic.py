"""A one-dimensional linear-quadratic task whose value under a linear policy is known in closed form.

``s' = A s + B a``, ``r = -(q s^2 + rho a^2)``, ``s_0 ~ U(-1, 1)``. Under ``a = k s`` the state shrinks by
``c = A + B k`` each step and ``V(s) = -P s^2`` with ``P = (q + rho k^2) / (1 - gamma c^2)``; the expected
initial value is ``-P E[s_0^2] = -P / 3``. Episodes are cut by a time limit (a truncation, not a terminal
state), so the infinite-horizon value is the one fitted Q evaluation estimates.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

ENV_ID = "sb3_bcql_tests/LinearQuadratic-v0"
A, B, Q, RHO = 0.9, 0.5, 1.0, 0.1


class LinearQuadratic(gym.Env):
    observation_space = spaces.Box(-10.0, 10.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-1.0, 1.0, size=1).astype(np.float32)
        return self.state.copy(), {}

    def step(self, action):
        a = float(np.clip(action, -1.0, 1.0)[0])
        s = float(self.state[0])
        reward = -(Q * s**2 + RHO * a**2)
        self.state = np.clip(np.array([A * s + B * a], dtype=np.float32), -10.0, 10.0)
        return self.state.copy(), reward, False, False, {}


def register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="linear_quadratic:LinearQuadratic", max_episode_steps=50)


def initial_value(gain: float, gamma: float) -> float:
    """``E[V^pi(s_0)]`` of ``a = gain * s``, in closed form."""
    shrink = A + B * gain
    return -(Q + RHO * gain**2) / (1.0 - gamma * shrink**2) / 3.0


class LinearPolicy(BasePolicy):
    """``a = gain * s``, clipped to ``[-1, 1]`` (an SB3 policy with no parameters to train)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, gain: float = -0.6, **_: Any):
        super().__init__(observation_space, action_space, squash_output=True)
        self.gain = gain
        self.register_buffer("gain_tensor", th.tensor(gain, dtype=th.float32))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "gain": self.gain}

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: Any, deterministic: bool = True) -> th.Tensor:
        return th.clamp(self.gain_tensor * observation.float(), -1.0, 1.0)

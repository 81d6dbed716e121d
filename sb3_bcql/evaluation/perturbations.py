"""Gymnasium wrappers that perturb an env, to measure robustness at states the dataset never showed.

Each wrapper draws its noise from its own generator: seeded by ``seed=`` at construction and re-seeded
by ``reset(seed=...)`` (from a stream independent of the env's own), so a seeded evaluation is
reproducible and the unperturbed parts of the env are unchanged.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_bcql.common.data import DatasetLike, load_transitions, resolve_dataset
from sb3_bcql.common.validation import check_number


def dataset_observation_std(dataset: DatasetLike) -> np.ndarray:
    """Per-dimension standard deviation of a dataset's observations (the unit of ``ObservationNoise``)."""
    return load_transitions(resolve_dataset(dataset)).observations.std(axis=0).astype(np.float64)


class _SeededWrapper(gym.Wrapper):
    """A wrapper with its own noise generator, re-seeded at ``reset(seed=...)``."""

    #: distinguishes the wrappers' noise streams from each other and from the env's
    _stream: int = 0

    def __init__(self, env: gym.Env, seed: int | None = None):
        super().__init__(env)
        self._seed_noise(seed)

    def _seed_noise(self, seed: int | None) -> None:
        self.noise_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x5B3, self._stream)))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._seed_noise(seed)
        return self.env.reset(seed=seed, options=options)


def _mujoco(env: gym.Env, wrapper: str) -> Any:
    unwrapped = env.unwrapped
    if not (hasattr(unwrapped, "set_state") and hasattr(unwrapped, "data") and hasattr(unwrapped, "_get_obs")):
        raise TypeError(
            f"{wrapper} perturbs MuJoCo states (qpos/qvel) and needs a Gymnasium MuJoCo env, "
            f"not {type(unwrapped).__name__}. Use ObservationNoise or ActuatorNoise for other envs."
        )
    return unwrapped


def _check_scale_and_probability(scale: float, probability: float) -> None:
    check_number("scale", scale, low=0.0)  # NaN or inf would turn every score NaN silently
    check_number("probability", probability, low=0.0, high=1.0)


class ObservationNoise(_SeededWrapper):
    """Adds Gaussian noise to every observation the agent sees: ``obs + scale * std * N(0, 1)``.

    The env's own state is untouched; only what the policy observes is noisy.

    :param env: the env to wrap (a ``Box`` observation space)
    :param scale: the noise's standard deviation, in units of ``std``
    :param std: per-dimension unit of the noise (e.g. :func:`dataset_observation_std` of the dataset);
        ``None``: absolute (unit 1 in every dimension)
    :param seed: seed of the noise generator (``reset(seed=...)`` re-seeds it)
    """

    _stream = 1

    def __init__(self, env: gym.Env, scale: float, std: np.ndarray | None = None, seed: int | None = None):
        if not isinstance(env.observation_space, spaces.Box):
            raise TypeError(f"ObservationNoise needs a Box observation space, not {env.observation_space}.")
        check_number("scale", scale, low=0.0)
        shape = env.observation_space.shape
        unit = np.ones(shape) if std is None else np.asarray(std, dtype=np.float64)
        if unit.shape != shape:
            raise ValueError(f"`std` has shape {unit.shape}, the observations {shape}.")
        if not (np.all(np.isfinite(unit)) and np.all(unit >= 0)):
            raise ValueError(f"`std` must be finite and >= 0 in every dimension, got {unit}.")
        super().__init__(env, seed)
        self.scale = float(scale)
        self.std = unit

    def _noisy(self, obs: np.ndarray) -> np.ndarray:
        noise = self.scale * self.std * self.noise_rng.standard_normal(self.std.shape)
        return (obs + noise).astype(obs.dtype)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return self._noisy(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._noisy(obs), reward, terminated, truncated, info


class InitialStateNoise(_SeededWrapper):
    """Perturbs the initial MuJoCo state at every reset: ``qpos += qpos_scale * N(0, 1)``, same for ``qvel``.

    On top of the env's own reset noise; the observation returned by ``reset`` is the perturbed state's.
    Wrap the env made by ``gym.make`` directly (the observation is recomputed by the MuJoCo env).

    :param env: a Gymnasium MuJoCo env
    :param qpos_scale: standard deviation of the noise added to the joint positions
    :param qvel_scale: standard deviation of the noise added to the joint velocities (default: ``qpos_scale``)
    :param seed: seed of the noise generator (``reset(seed=...)`` re-seeds it)
    """

    _stream = 2

    def __init__(self, env: gym.Env, qpos_scale: float, qvel_scale: float | None = None, seed: int | None = None):
        _mujoco(env, "InitialStateNoise")
        qvel_scale = qpos_scale if qvel_scale is None else qvel_scale
        check_number("qpos_scale", qpos_scale, low=0.0)
        check_number("qvel_scale", qvel_scale, low=0.0)
        super().__init__(env, seed)
        self.qpos_scale, self.qvel_scale = float(qpos_scale), float(qvel_scale)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = super().reset(seed=seed, options=options)
        mujoco_env = _mujoco(self.env, "InitialStateNoise")
        qpos = mujoco_env.data.qpos + self.qpos_scale * self.noise_rng.standard_normal(mujoco_env.model.nq)
        qvel = mujoco_env.data.qvel + self.qvel_scale * self.noise_rng.standard_normal(mujoco_env.model.nv)
        mujoco_env.set_state(qpos, qvel)
        return mujoco_env._get_obs(), info


class InitialStateShift(gym.Wrapper):
    """Starts every episode with joint position ``qpos[index]`` set to ``value`` (the env's own reset noise on the
    rest): episodes that begin at a chosen place, e.g. inside a region a dataset does not cover.

    Wrap the env made by ``gym.make`` directly (the observation is recomputed by the MuJoCo env).

    :param env: a Gymnasium MuJoCo env
    :param index: the joint position coordinate set
    :param value: its value at every reset
    """

    def __init__(self, env: gym.Env, index: int, value: float):
        mujoco_env = _mujoco(env, "InitialStateShift")
        if not (isinstance(index, (int, np.integer)) and 0 <= index < mujoco_env.model.nq):
            raise ValueError(f"`index` must index the {mujoco_env.model.nq} joint positions, got {index!r}.")
        check_number("value", value)
        super().__init__(env)
        self.index, self.value = int(index), float(value)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = self.env.reset(seed=seed, options=options)
        mujoco_env = _mujoco(self.env, "InitialStateShift")
        qpos = mujoco_env.data.qpos.copy()
        qpos[self.index] = self.value
        mujoco_env.set_state(qpos, mujoco_env.data.qvel.copy())
        return mujoco_env._get_obs(), info


class RandomPush(_SeededWrapper):
    """Random pushes during the episode: with probability ``probability`` before a step, ``qvel += scale * N(0, 1)``.

    A push changes the velocities of the joints in ``dofs`` (all by default) and is marked ``info["pushed"]``.

    :param env: a Gymnasium MuJoCo env
    :param scale: standard deviation of the velocity kick
    :param probability: chance of a push at each step
    :param dofs: indices of the velocity coordinates pushed (``None``: all; e.g. ``[0, 1]`` for a planar root)
    :param seed: seed of the noise generator (``reset(seed=...)`` re-seeds it)
    """

    _stream = 3

    def __init__(
        self,
        env: gym.Env,
        scale: float,
        probability: float = 0.1,
        dofs: list[int] | None = None,
        seed: int | None = None,
    ):
        mujoco_env = _mujoco(env, "RandomPush")
        _check_scale_and_probability(scale, probability)
        self.dofs = np.arange(mujoco_env.model.nv) if dofs is None else np.asarray(dofs, dtype=int)
        if self.dofs.size and (self.dofs.min() < 0 or self.dofs.max() >= mujoco_env.model.nv):
            raise ValueError(f"`dofs` must index the {mujoco_env.model.nv} velocity coordinates, got {dofs}.")
        super().__init__(env, seed)
        self.scale, self.probability = float(scale), float(probability)

    def step(self, action):
        pushed = bool(self.noise_rng.random() < self.probability)
        if pushed:
            mujoco_env = _mujoco(self.env, "RandomPush")
            qvel = mujoco_env.data.qvel.copy()
            qvel[self.dofs] += self.scale * self.noise_rng.standard_normal(len(self.dofs))
            mujoco_env.set_state(mujoco_env.data.qpos.copy(), qvel)
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "pushed": pushed}


class ActuatorNoise(_SeededWrapper):
    """Perturbs the agent's actions: ``a + scale * (high - low) / 2 * N(0, 1)``, clipped to the bounds.

    Works on any ``Box`` action space (not only MuJoCo): actuator noise as a stand-in for pushes.

    :param env: the env to wrap (a bounded ``Box`` action space)
    :param scale: the noise's standard deviation, as a fraction of the half-range of each action dimension
    :param probability: chance that a step's action is perturbed
    :param seed: seed of the noise generator (``reset(seed=...)`` re-seeds it)
    """

    _stream = 4

    def __init__(self, env: gym.Env, scale: float, probability: float = 1.0, seed: int | None = None):
        space = env.action_space
        if not (isinstance(space, spaces.Box) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise TypeError(f"ActuatorNoise needs a bounded Box action space, not {space}.")
        _check_scale_and_probability(scale, probability)
        super().__init__(env, seed)
        self.scale, self.probability = float(scale), float(probability)
        self._half_range = (space.high - space.low) / 2.0

    def step(self, action):
        space = self.env.action_space
        if self.noise_rng.random() < self.probability:
            noise = self.scale * self._half_range * self.noise_rng.standard_normal(space.shape)
            action = np.clip(np.asarray(action) + noise, space.low, space.high).astype(space.dtype)
        return self.env.step(action)

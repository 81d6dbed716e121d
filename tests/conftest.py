"""Shared fixtures: every test reads and writes datasets under one tmp MINARI_DATASETS_PATH."""

from __future__ import annotations

import os

import gymnasium as gym
import linear_quadratic as lq
import minari
import numpy as np
import pytest
import torch as th
from hypothesis import settings as hypothesis_settings
from minari.data_collector import EpisodeBuffer

from sb3_bcql.datasets import build_datasets

# the fuzz tests draw the same examples on every run (a test suite that passes or fails on its own), unless
# SB3_BCQL_HYPOTHESIS=explore asks for new ones
hypothesis_settings.register_profile("repeatable", derandomize=True)
hypothesis_settings.register_profile("explore", derandomize=False)
hypothesis_settings.load_profile(os.environ.get("SB3_BCQL_HYPOTHESIS", "repeatable"))

th.set_num_threads(1)

#: reference returns used for the test datasets (arbitrary but fixed)
PENDULUM_REF = (-1200.0, -150.0)


@pytest.fixture(scope="session", autouse=True)
def minari_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    yield root
    if old is None:
        os.environ.pop("MINARI_DATASETS_PATH", None)
    else:
        os.environ["MINARI_DATASETS_PATH"] = old


@pytest.fixture(scope="session")
def pendulum_random(minari_root):
    """2000 random-policy steps on Pendulum-v1 (10 truncated episodes), built by the package's builder."""
    return build_datasets("Pendulum-v1", ["random"], n_steps=2000, ref_scores=PENDULUM_REF, progress=False)["random"]


@pytest.fixture(scope="session")
def inverted_pendulum_random(minari_root):
    """5000 random-policy steps on InvertedPendulum-v5 (short terminated episodes): the learning tests' task."""
    return build_datasets("InvertedPendulum-v5", ["random"], n_steps=5000, namespace="learn", progress=False)["random"]


@pytest.fixture(scope="session")
def lq_random(minari_root):
    """10000 uniform-random steps of the linear-quadratic task (200 truncated episodes of 50 steps)."""
    lq.register()
    return build_datasets(lq.ENV_ID, ["random"], n_steps=10_000, ref_scores=(-100.0, 0.0), progress=False)["random"]


def make_episode(index, obs, actions, terminated, truncated):
    n = len(actions)
    term = np.zeros(n, dtype=bool)
    trunc = np.zeros(n, dtype=bool)
    term[-1], trunc[-1] = terminated, truncated
    return EpisodeBuffer(
        id=index,
        observations=np.asarray(obs, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        rewards=np.arange(n, dtype=np.float64) + 10 * index,
        terminations=term,
        truncations=trunc,
    )


def pendulum_buffers(episodes_spec):
    """Episodes on Pendulum-v1 spaces whose observations encode (episode, step)."""
    episodes = []
    for index, (length, terminated) in enumerate(episodes_spec):
        obs = [[index, t, 0.5] for t in range(length + 1)]
        actions = [[(t % 5 - 2) * 0.9] for t in range(length)]
        episodes.append(make_episode(index, obs, actions, terminated, not terminated))
    return episodes


@pytest.fixture(scope="session")
def handmade(minari_root):
    """Three episodes with known contents: 4 steps terminated, 3 steps truncated, 5 steps terminated."""
    env = gym.make("Pendulum-v1")
    return minari.create_dataset_from_buffers(
        "test/pendulum/handmade-v0",
        pendulum_buffers([(4, True), (3, False), (5, True)]),
        env=env,
        eval_env="Pendulum-v1",
        ref_min_score=PENDULUM_REF[0],
        ref_max_score=PENDULUM_REF[1],
        author="tests",
        author_email="tests@localhost",
        code_permalink="tests",
    )


@pytest.fixture(scope="session")
def cartpole_random(minari_root):
    """3000 uniform-random steps on CartPole-v1 (Discrete actions), built by the package's builder."""
    return build_datasets("CartPole-v1", ["random"], n_steps=3000, progress=False)["random"]


def cartpole_controller(obs: np.ndarray) -> np.ndarray:
    """A hand-made CartPole controller that balances for the full 500 steps: push towards the pole's fall."""
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


@pytest.fixture(scope="session")
def cartpole_noisy(minari_root):
    """5000 steps of :func:`cartpole_controller` with a uniform random action half the time (its episodes return
    about 146 of a possible 500): the discrete learning tests' task."""
    from sb3_bcql.datasets import record_dataset

    return record_dataset(
        cartpole_controller, "CartPole-v1", 5000, "learn/cartpole/noisy-v0", epsilon=0.5, seed=0, progress=False
    )
